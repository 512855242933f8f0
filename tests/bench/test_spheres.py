"""``servoplan bench spheres``: a small run writes its table, CSV and plot with 0 disagreements; bad options exit 2."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from servoplan.cli import main


def test_bench_spheres_small_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["bench", "spheres", "--quick", "--robots", "hp20d", "--configs", "300", "--reps", "1",
                 "--no-first-call", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0
    summary = json.loads(out[out.index("{"):])
    row = summary["robots"]["hp20d"]
    assert row["configs"] == 300 and row["disagreements"] == 0 and row["false_free"] == 0
    assert 0 < row["settled_by_spheres"] < 1 and row["exact_us"] > 0 and row["kernel_us"] > 0
    rows = list(csv.DictReader((tmp_path / "spheres.csv").open()))
    assert len(rows) == 1 and rows[0]["robot"] == "hp20d"
    assert (tmp_path / "spheres.png").read_bytes()[:4] == b"\x89PNG"
    assert "| hp20d |" in (tmp_path / "spheres.md").read_text()


@pytest.mark.parametrize("args", [["--robots", "kuka"], ["--configs", "3"], ["--scenarios", "kitchen"]])
def test_bench_spheres_bad_options_exit_2(tmp_path: Path, args: list[str], capsys) -> None:
    assert main(["bench", "spheres", "--no-first-call", "--out", str(tmp_path), *args]) == 2
    assert "bench spheres:" in capsys.readouterr().err


def test_first_build_costs_time_a_robots_first_checker_in_fresh_processes() -> None:
    """A fresh process on an empty cover cache fits the covers and writes them there; a second one on that cache
    reads them and writes nothing."""
    from servoplan.bench.spheres import cases, first_build_costs

    todo = cases(["hp20d"], None, [], seed=1)
    out = first_build_costs(todo + todo)  # (one entry per robot)
    assert list(out) == ["hp20d"]
    row = out["hp20d"]
    assert row["cold_s"] > 0 and row["cached_s"] > 0
    assert row["cache_files"] > 0 and row["new_files_cached"] == 0
