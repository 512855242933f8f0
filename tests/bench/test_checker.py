"""``servoplan bench checker``: a small run writes its table, CSV and plot, with the sphere checker's rows and 0
disagreements between the sphere checker and the exact reference."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from servoplan.cli import main


def test_bench_checker_small_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["bench", "checker", "--quick", "--robots", "hp20d", "--configs", "300", "--timed", "60", "--reps",
                 "1", "--no-mbm", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0
    summary = json.loads(out[out.index("{"):])
    s = summary["robots"]["hp20d"]
    assert s["disagreements"]["spheres_batch"] == 0 and s["disagreements"]["spheres_near_boundary"] == 0
    assert s["cpu_us_per_config"]["batch/spheres/1t/free"] > 0 and s["motion_cpu_us_per_point"]["spheres"] > 0
    assert summary["met"]["zero_disagreements"] is True
    rows = list(csv.DictReader((tmp_path / "checker.csv").open()))
    assert {r["method"] for r in rows} >= {"spheres", "broad", "plain"}
    assert (tmp_path / "checker.png").read_bytes()[:4] == b"\x89PNG"
    md = (tmp_path / "checker.md").read_text()
    assert "The sphere checker (opt-in" in md and "| hp20d | free |" in md
