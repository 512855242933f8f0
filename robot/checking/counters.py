"""Counters every checker keeps: what it spent, reported by planners and benchmarks."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass
class CheckCounters:
    """What a checker has spent: configurations checked, motion checks, distance queries, seconds inside."""

    configs: int = 0
    motions: int = 0
    distances: int = 0
    time_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        """The counters as a JSON object."""
        return {"configs": self.configs, "motions": self.motions, "distances": self.distances,
                "time_s": self.time_s}


__all__ = ["CheckCounters"]
