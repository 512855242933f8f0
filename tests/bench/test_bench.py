"""The planner benchmarks: problem generation, the OMPL log writer, and each bench's ``--quick`` run end-to-end."""

from __future__ import annotations

import math
import shutil
import sqlite3
import subprocess
from pathlib import Path

import numpy as np
import pytest

from servoplan.bench import common as C
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.model import load_robot
from tests.support.benchio import assert_plot, read_csv, run_bench

STATS = shutil.which("ompl_benchmark_statistics") or str(Path(__file__).resolve().parents[2]
                                                          / ".venv" / "bin" / "ompl_benchmark_statistics")


def _parse_log(logs: list[Path], db: Path) -> sqlite3.Connection:
    proc = subprocess.run([STATS, *map(str, logs), "-d", str(db)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return sqlite3.connect(db)





# ------------------------------------------------------------------------------------------------ unit parts


def test_ompl_log_writer_round_trips_through_ompl_benchmark_statistics(tmp_path: Path) -> None:
    ok = C.Run("lazyprm", "SUCCESS", 0.012, 0.02, 340, 5, 2.5)
    ok.extra.update(problem=0, path_valid=True)
    late = C.Run("lazyprm", "TIMED_OUT", 1.0, 1.01, 9000, 0, math.nan)
    late.extra.update(problem=1)
    other = C.Run("rrtconnect", "START_STATE_IN_COLLISION", 0.0, 0.001, 1, 0, math.nan)
    other.extra.update(problem=0)
    log = C.write_ompl_log(
        tmp_path / "x.log", "unit", [C.PlannerRuns("servoplan_lazyprm", [ok, late], {"k": 5}, {"problem": "INTEGER"}),
                                     C.PlannerRuns("servoplan_rrtconnect", [other])],
        time_limit=1.0, seed=3, setup="two lines\nof set-up", total_time=2.0,
        properties={"robot": ("VARCHAR(32)", "ur5")})
    con = _parse_log([log], tmp_path / "x.db")
    rows = con.execute("SELECT plannerConfigs.name, time, solved, status, simplified_solution_length, "
                       "collision_checks, problem FROM runs JOIN plannerConfigs ON runs.plannerid = "
                       "plannerConfigs.id ORDER BY runs.id").fetchall()
    assert rows == [("servoplan_lazyprm", 0.012, 1, 6, 2.5, 340, 0), ("servoplan_lazyprm", 1.0, 0, 4, None, 9000, 1),
                    ("servoplan_rrtconnect", 0.0, 0, 1, None, 1, None)]
    exp = con.execute("SELECT name, timelimit, seed, robot, runcount FROM experiments").fetchall()
    assert exp == [("unit", 1.0, "3", "ur5", 2)]
    assert con.execute("SELECT description FROM enums WHERE name='status' AND value=6").fetchone() == (
        "Exact solution",)


@pytest.mark.parametrize("robot", ["hp20d", "ur5"])
def test_arm_problems_are_reproducible_valid_and_non_trivial(robot: str) -> None:
    model = load_robot(robot)
    fams = ("easy", "narrow", "cluttered") + (("paper",) if robot == "hp20d" else ())
    for fam in fams:
        a = C.arm_problem(robot, fam, seed=5)
        b = C.arm_problem(robot, fam, seed=5)
        assert a == b  # same seed, same problem (scene included)
        assert a != C.arm_problem(robot, fam, seed=6)
        checker = CollisionChecker(model, a.scene)
        assert checker.is_valid(np.array(a.start)) and checker.is_valid(np.array(a.goal))
        assert checker.is_valid(np.array(a.alt_goal))
        assert not checker.check_motion(np.array(a.start), np.array(a.goal), 0.01)
        if fam != "paper":
            assert a.scene.obstacles and all(ob.shape == "box" for ob in a.scene.obstacles)
    narrow = C.arm_problem(robot, "narrow", seed=1)
    assert len(narrow.scene.obstacles) == 4  # divider wall around a window


def test_problem_request_is_a_contract_problem_file() -> None:
    from servoplan.planners.problem import PlanRequest

    prob = C.paper2d_problem()
    data = prob.request("rrtconnect", 0.5, seed=3)
    assert data["bounds"] == [[0.0, 10.0], [0.0, 10.0]] and data["robot"] == "point2d"
    PlanRequest.from_json(data)  # accepted as is
    arm = C.arm_problem("ur5", "easy", seed=0)
    PlanRequest.from_json(arm.request("lazyprm", 1.0, seed=1, options=C.lazy_options(initial_nodes=100)))


# ------------------------------------------------------------------------------------------------ benches


def test_bench_compare_quick_writes_parseable_logs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary = run_bench(capsys, "compare", "--quick", "--out", str(tmp_path))
    rows = read_csv(tmp_path / "compare_runs.csv")
    from servoplan.bench.compare import CONFIGS

    assert len(rows) == 2 * len(CONFIGS)  # one easy problem per robot
    # no returned path collides (re-checked at 0.01 rad) unless the final min-step check is switched off
    for r in rows:
        if r["status"] == "SUCCESS" and r["config"] != "lazyprm-no_final_min_step_check":
            assert r["path_valid"] == "True", r
    assert all(r["status"] == "SUCCESS" for r in rows if r["config"] in ("lazyprm", "lazyprm_repeat"))
    logs = sorted(tmp_path.glob("compare_*.log"))
    assert [p.name for p in logs] == ["compare_hp20d_easy.log", "compare_ur5_easy.log"]
    con = _parse_log(logs, tmp_path / "compare.db")
    assert con.execute("SELECT COUNT(*) FROM experiments").fetchone() == (2,)
    assert con.execute("SELECT COUNT(*) FROM runs").fetchone() == (2 * len(CONFIGS),)
    names = {n for (n,) in con.execute("SELECT name FROM plannerConfigs")}
    assert names == {f"servoplan_{c}" for c in CONFIGS}
    solved_db = con.execute("SELECT SUM(solved) FROM runs").fetchone()[0]
    assert solved_db == sum(r["status"] == "SUCCESS" for r in rows)
    assert con.execute("SELECT COUNT(*) FROM bestPlannerConfigs").fetchone()[0] == len(CONFIGS)
    for robot in ("hp20d", "ur5"):  # one figure per robot (main configurations), the ablations in their own
        assert_plot(tmp_path / f"compare_{robot}.png")
    assert not (tmp_path / "compare.png").exists()
    assert "rrtconnect" in (tmp_path / "compare.md").read_text()
    assert set(summary["per_robot"]) == {"hp20d", "ur5"}
    assert summary["targets_hp20d"]["cold_median_ms"]["measured"] > 0
    for robot in ("hp20d", "ur5"):  # one problem: the median of the per-problem ratios is the ratio of the times
        t = {r["config"]: float(r["time_s"]) for r in rows if r["robot"] == robot}
        paired = summary["per_robot"][robot]["ratios"]["lazyprm_over_rrtconnect_per_problem_median"]
        assert paired == pytest.approx(t["lazyprm"] / t["rrtconnect"], rel=1e-4)  # the CSV keeps 6 digits
    # the free direct motion of each start: both planners solve it, the Lazy PRM by the direct motion alone, with
    # far fewer checks than RRTConnect; every path re-checks valid
    free = read_csv(tmp_path / "compare_free_direct.csv")
    assert sorted((r["robot"], r["planner"]) for r in free) == [
        ("hp20d", "lazyprm"), ("hp20d", "rrtconnect"), ("ur5", "lazyprm"), ("ur5", "rrtconnect")]
    assert all(r["status"] == "SUCCESS" and r["path_valid"] == "True" for r in free)
    for robot in ("hp20d", "ur5"):
        block = summary["free_direct"][robot]
        assert block["lazyprm"]["direct"] == 1 and block["rrtconnect"]["direct"] == 0
        assert block["lazyprm"]["median_checks"] < block["rrtconnect"]["median_checks"]
        assert 0 < block["lazyprm"]["median_planner_ms"] <= block["lazyprm"]["median_time_ms"]
    assert "Free direct motion" in (tmp_path / "compare.md").read_text()


def test_bench_compare_repeats_record_the_median_of_identical_runs(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """``--repeats 3``: every configuration (warm and repeat ones from a freshly warmed roadmap each time) runs three
    times per problem, the seeded runs do the same work (same check counts) and the recorded time is their median."""
    summary = run_bench(capsys, "compare", "--quick", "--robots", "hp20d", "--repeats", "3", "--out", str(tmp_path),
                     "--planners", "lazyprm,lazyprm_warm,lazyprm_repeat,rrtconnect")
    rows = read_csv(tmp_path / "compare_runs.csv")
    assert [r["config"] for r in rows] == ["lazyprm", "lazyprm_warm", "lazyprm_repeat", "rrtconnect"]
    for r in rows:
        times = [float(t) for t in r["repeat_times_s"].split()]
        assert r["repeats"] == "3" and len(times) == 3
        assert r["repeats_same_checks"] == "True", r
        assert float(r["time_s"]) == pytest.approx(sorted(times)[1], rel=1e-3)
    assert int(rows[0]["candidates"]) >= 1 and rows[-1]["candidates"] == ""
    assert float(rows[2]["collision_checks"]) == 0  # the repeated query is answered from the cache every time
    assert summary["repeats"] == 3 and summary["repeats_with_different_checks"] == 0
