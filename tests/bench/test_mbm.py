"""MBM problems planned through the plan API on the fast checker; every returned path re-checked at 0.005 rad."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servoplan.bench.mbm import (
    MOTION_STEP,
    SCENARIOS,
    FastScenes,
    default_mbm_dir,
    load_problem,
    planner_fields,
    problem_ids,
    recheck_path,
    summarize,
    target_verdicts,
)
from servoplan.planners.api import plan
from servoplan.planners.problem import PlanRequest
from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions

MBM = default_mbm_dir()
#: every scenario once, split over the two robots to keep the suite short
CASES = [("ur5", "table_pick"), ("ur5", "box"), ("ur5", "bookshelf_small"), ("ur5", "cage"),
         ("panda", "table_under_pick"), ("panda", "bookshelf_tall"), ("panda", "bookshelf_thin")]


@pytest.fixture(scope="module")
def scenes() -> FastScenes:
    return FastScenes()


@pytest.mark.parametrize(("robot", "scenario"), CASES)
def test_lazy_prm_paths_survive_the_dense_exact_recheck(robot: str, scenario: str, scenes: FastScenes) -> None:
    pid = problem_ids(MBM, robot, scenario, 1, seed=5)[0]
    data, base = load_problem(MBM, robot, scenario, pid)
    req = PlanRequest.from_json({**data, **planner_fields("lazyprm", 5.0, 3)}, base_dir=base)
    assert req.robot.nq == (6 if robot == "ur5" else 7)
    cache = scenes.cache()
    res = plan(req, cache=cache)
    assert type(cache.scene(req).checker).__name__ == "SphereCollisionChecker"  # the plan API's default checker
    assert res.stats["collision_checks"] > 0
    assert res.status in ("SUCCESS", "TIMED_OUT"), res.message
    if res.status != "SUCCESS":
        pytest.xfail(f"{robot}/{scenario}/{pid} not solved in 5 s on this shared machine")
    P = np.asarray(res.path, dtype=float)
    assert np.allclose(P[0], data["start"]) and np.allclose(P[-1], data["goal"])
    plain = CollisionChecker(req.robot, req.scene, CollisionOptions(broad_phase=False))
    ok, checks = recheck_path(plain, P, MOTION_STEP)
    assert ok, f"{robot}/{scenario}/{pid}: returned path collides at {MOTION_STEP} rad"
    assert checks >= P.shape[0] - 1


def test_servoplan_plan_runs_an_mbm_file_as_given(tmp_path: Path) -> None:
    problem = MBM / "panda" / "table_pick" / "0001.json"
    out = tmp_path / "result.json"
    proc = subprocess.run([sys.executable, "-m", "servoplan.cli", "plan", str(problem), "--planner", "rrtconnect",
                           "--time", "5", "--seed", "1", "--out", str(out)], capture_output=True, text=True,
                          timeout=180, cwd=tmp_path)
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    result = json.loads(out.read_text() if out.is_file() else proc.stdout)
    assert result["status"] in ("SUCCESS", "TIMED_OUT")
    if result["status"] == "SUCCESS":
        data, base = load_problem(MBM, "panda", "table_pick", "0001")
        req = PlanRequest.from_json(data, base_dir=base)
        plain = CollisionChecker(req.robot, req.scene, CollisionOptions(broad_phase=False))
        ok, _ = recheck_path(plain, np.asarray(result["path"], dtype=float), 0.01)
        assert ok


def test_problem_sampling_is_seeded_and_complete() -> None:
    a = problem_ids(MBM, "ur5", "cage", 5, seed=1)
    assert a == problem_ids(MBM, "ur5", "cage", 5, seed=1) and len(set(a)) == 5
    assert a != problem_ids(MBM, "ur5", "cage", 5, seed=2)
    assert len(problem_ids(MBM, "panda", "box", 100, seed=1)) == 100
    assert set(SCENARIOS) == {p.name for p in (MBM / "ur5").iterdir() if p.is_dir()}


def test_summary_and_targets_from_rows() -> None:
    rows = []
    for planner, times in (("lazyprm", [0.1, 0.2, None]), ("rrtconnect", [0.3, None, None])):
        for i, t in enumerate(times):
            rows.append({"robot": "ur5", "scenario": "cage", "problem": f"{i:04d}", "planner": planner,
                         "status": "SUCCESS" if t is not None else "TIMED_OUT", "solved": t is not None,
                         "time_s": t if t is not None else 10.0, "collision_checks": 10,
                         "path_length": 1.0 if t is not None else math.nan, "recheck_ok": True if t else None})
    summary = summarize(rows, 10.0)
    cage = {r["planner"]: r for r in summary if r["scenario"] == "cage"}
    assert cage["lazyprm"]["solved"] == 2 and cage["rrtconnect"]["solved"] == 1
    assert cage["lazyprm"]["median_s"] == pytest.approx(0.15)
    assert cage["rrtconnect"]["median_s_fail_as_limit"] == pytest.approx(10.0)
    verdicts = {v["target"]: v["met"] for v in target_verdicts(summary, ["ur5"])}
    assert verdicts["Lazy PRM solves >= 95 % of the problems"] is False
    assert verdicts["ur5: Lazy PRM solves >= RRTConnect on every scenario"] is True
    assert verdicts["ur5: Lazy PRM median <= RRTConnect median"] is True


def test_a_graze_between_certification_points_is_not_returned(scenes: FastScenes) -> None:
    """UR5 bookshelf_small 0025, seed 1000: certified at the 0.002 rad points alone, the Lazy PRM returned a path
    whose finger tip clips the shelf's top over 0.3 mrad between two of them, found by the 0.005 rad re-check. Its
    continuous certificate (the default) rejects that edge: the path it returns passes the re-check."""
    data, base = load_problem(MBM, "ur5", "bookshelf_small", "0025")
    req = PlanRequest.from_json({**data, **planner_fields("lazyprm", 10.0, 1000)}, base_dir=base)
    res = plan(req, cache=scenes.cache())
    assert res.status == "SUCCESS", res.message
    assert res.stats["continuous"] is True and res.stats["resolution"] == 0.002
    ok, _ = recheck_path(CollisionChecker(req.robot, req.scene), np.asarray(res.path))
    assert ok


def test_a_goal_in_a_tight_spot_is_reached(scenes: FastScenes) -> None:
    """Panda table_pick 0003: every first edge to the goal (a grasp near the table) collides; before endpoint
    reconnection the planner grew 20 000 nodes elsewhere and timed out after 10 s (now ~0.1 s)."""
    data, base = load_problem(MBM, "panda", "table_pick", "0003")
    req = PlanRequest.from_json({**data, **planner_fields("lazyprm", 5.0, 1000)}, base_dir=base)
    res = plan(req, cache=scenes.cache())
    assert res.status == "SUCCESS", res.message
    assert res.stats["enhancements"] >= 1


def test_the_lazy_prm_runs_with_its_defaults() -> None:
    """The bench adds no planner options to the Lazy PRM's request: its roadmap, neighbours, search steps and
    certification grid (0.002 rad: finer than the 0.005 rad re-check, mostly on other points) are a user's
    defaults."""
    from servoplan.planners.lazy_prm import LazyPRMOptions

    fields = planner_fields("lazyprm", 5.0, 7)
    assert "planner_options" not in fields and "planner_options" not in planner_fields("rrtconnect", 5.0, 7)
    data, base = load_problem(MBM, "ur5", "box", problem_ids(MBM, "ur5", "box", 1, seed=5)[0])
    req = PlanRequest.from_json({**data, **fields}, base_dir=base)
    opts = LazyPRMOptions.from_json(req.planner_options)
    assert opts == LazyPRMOptions()
    assert opts.certify_step < MOTION_STEP and (MOTION_STEP / opts.certify_step) % 1 != 0
