"""The planner's event interface: the viewer (or a logger) subscribes, the planner calls.

Planners never import the viewer; they call these hooks with plain numpy arrays. Every hook is optional
in spirit: ``NullEvents`` is the default and costs nothing.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

#: edge/vertex states in ``roadmap(..., state)``
UNCHECKED, VALID, IN_COLLISION = 0, 1, 2


class PlannerEvents(Protocol):
    """Callbacks a planner makes while it works (all arrays are copies the receiver may keep)."""

    def roadmap(self, vertices: np.ndarray, edges: np.ndarray, edge_state: np.ndarray) -> None:
        """The roadmap changed: vertices (V, nq), edges (E, 2) vertex indices, edge_state (E,) int8."""

    def candidate(self, path: np.ndarray, valid: bool) -> None:
        """A candidate path (k, nq) from the graph search, and whether it survived checking."""

    def seeds(self, points: np.ndarray, kind: str) -> None:
        """Enhancement nodes (s, nq) added around seeds; ``kind`` is ``collision``, ``vertex``, ``uniform`` or
        ``endpoint`` (around the start's or goal's island when the search found no path)."""

    def solution(self, path: np.ndarray) -> None:
        """The final (smoothed, certified) path (k, nq)."""


class NullEvents:
    """Events nobody listens to."""

    def roadmap(self, vertices: np.ndarray, edges: np.ndarray, edge_state: np.ndarray) -> None:
        """Ignore a roadmap update."""

    def candidate(self, path: np.ndarray, valid: bool) -> None:
        """Ignore a candidate path."""

    def seeds(self, points: np.ndarray, kind: str) -> None:
        """Ignore enhancement nodes."""

    def solution(self, path: np.ndarray) -> None:
        """Ignore the solution."""
