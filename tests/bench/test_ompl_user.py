"""``servoplan bench ompl-user --quick`` on two maps: its outputs, its rows, and every returned path passing OMPL's
own motion check."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from servoplan.cli import main


def test_bench_ompl_user_quick_on_two_maps(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["bench", "ompl-user", "--quick", "--maps", "wall2d,free2d", "--repeats", "2", "--first-runs", "1",
               "--out", str(tmp_path)])
    out = capsys.readouterr().out
    summary = json.loads(next(x for x in out.splitlines() if x.startswith("{")))
    assert rc == 0
    rows = {(r["map"], r["planner"]): r for r in summary["rows"]}
    assert set(rows) == {(m, p) for m in ("wall2d", "free2d")
                         for p in ("lazyprm", "lazyprm_numpy", "rrtconnect", "prm")}
    for r in rows.values():
        assert r["solved"] == 1.0 and r["valid_paths"] == r["returned_paths"] > 0
    # the free map: a direct answer, 51 calls (start, goal, OMPL's 49 interior points), no more than RRTConnect
    assert rows[("free2d", "lazyprm")]["cold_calls"] == 51
    assert rows[("free2d", "lazyprm")]["calls_vs_rrtconnect"] <= 1.0
    floor = summary["ss_solve_thread"]  # OMPL's ss.solve(seconds) measured beside the thread-free solves
    assert floor["threaded_s"] > 0 and floor["thread_free_s"] > 0
    assert math.isclose(floor["floor_s"], floor["threaded_s"] - floor["thread_free_s"])
    with (tmp_path / "ompl_user.csv").open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == 8 and {"first_imports_scipy", "cold_cpu_s", "fine_valid_cold"} <= set(table[0])
    assert all(row["first_imports_scipy"] == "False" for row in table if row["planner"].startswith("lazyprm"))
    # the kernels load at the first construction, and the numpy row's fresh processes never start numba
    loads = {(row["map"], row["planner"]): row["first_loads_numba"] for row in table}
    assert all(loads[(m, "lazyprm")] == "True" and loads[(m, "lazyprm_numpy")] == "False" for m in ("wall2d", "free2d"))
    # the same planner and seeds: switching the kernels off changes no answer, only its speed
    assert rows[("wall2d", "lazyprm_numpy")]["cold_calls"] == rows[("wall2d", "lazyprm")]["cold_calls"]
    assert all(float(row["first_construct_s"]) > 0 for row in table)
    assert (tmp_path / "ompl_user.png").stat().st_size > 0
    md = (tmp_path / "ompl_user.md").read_text()
    assert md.startswith("Machine: ") and "| wall2d | lazyprm |" in md
