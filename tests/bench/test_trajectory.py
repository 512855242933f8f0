"""``servoplan bench trajectory --quick`` end to end: its outputs, its counts, and its refusal of bad options."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from PIL import Image

from servoplan.cli import main


def test_bench_trajectory_quick(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "trajectory", "--quick", "--robots", "hp20d", "--rate", "50", "--out", str(tmp_path)]) == 0
    summary = json.loads([ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("{")][-1])
    assert summary["targets_met"] is True and summary["rate_hz"] == 50 and list(summary["robots"]) == ["hp20d"]
    s = summary["robots"]["hp20d"]
    assert s["problems"] == 4 and s["timed"] == 4  # one per compare family
    assert s["violations"] == s["colliding_samples"] == s["colliding_motions"] == 0
    assert 0 < s["median_ratio"] < 1.0  # blends beat stopping at every waypoint
    assert s["max_qd_ratio"] <= 1.0 + 1e-9 and s["max_qdd_ratio"] <= 1.01
    rows = list(csv.DictReader((tmp_path / "trajectory_runs.csv").open()))
    assert len(rows) == 4 and all(int(r["samples"]) > 2 for r in rows)
    for r in rows:  # the samples are k / rate: duration = (samples - 1) / 50
        assert float(r["duration_s"]) == pytest.approx((int(r["samples"]) - 1) / 50)
    md = (tmp_path / "trajectory.md").read_text()
    assert md.startswith("Machine:") and "| hp20d | 4 | 4 | 0 | 0 | 0 |" in md
    with Image.open(tmp_path / "trajectory.png") as im:
        assert im.format == "PNG" and im.size[0] >= 400


def test_bench_trajectory_refuses_an_unknown_robot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "trajectory", "--quick", "--robots", "kuka", "--out", str(tmp_path)]) == 2
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["field"] == "robots"
