"""The compiled lane of the lazy loop (``lane``) on MotionBenchMaker problems: every verdict it records on the roadmap
is the exact checker's, the configurations the spheres leave undecided reach coal, and the engine falls back to its
Python steps when the lane cannot take its arrays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from ompl import base as ob
from ompl import geometric as og

from servoplan.bench.mbm import MOTION_STEP, FastScenes, default_mbm_dir, load_problem, recheck_path
from servoplan.contract.errors import InvalidRequest
from servoplan.planners.events import IN_COLLISION, VALID
from servoplan.planners.lazy_prm import LazyPRM, LazyPRMOptions, lane, load_kernels
from servoplan.planners.ompl_bridge import make_context, path_array
from servoplan.planners.problem import PlanRequest
from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions

MBM = default_mbm_dir()
#: a cluttered Panda problem (many candidates, many settles) and a UR5 one over a table, with the lane's first level
#: checking neighbouring edges too (``edge_neighbourhood``) on one of them
CASES = [("panda", "box", "0004", 0), ("ur5", "table_pick", "0045", 0), ("panda", "box", "0004", 8)]


@pytest.fixture(scope="module")
def scenes() -> FastScenes:
    load_kernels()
    return FastScenes()


Solved = tuple[LazyPRM, object, CollisionChecker, np.ndarray | None, PlanRequest]


def _solve(scenes: FastScenes, robot: str, scenario: str, pid: str, seed: int = 3, tiny_masks: bool = False,
           compiled_lane: bool = True, edge_neighbourhood: int = 0) -> Solved:
    data, base = load_problem(MBM, robot, scenario, pid)
    req = PlanRequest.from_json(data, base_dir=base)
    checker = scenes.cache().scene(req).checker
    assert checker.sphere_tables() is not None
    ctx = make_context(checker)
    options = LazyPRMOptions(certify_step=0.005, compiled_lane=compiled_lane, edge_neighbourhood=edge_neighbourhood)
    planner = LazyPRM(ctx.si, options, rng=np.random.default_rng(seed))
    if tiny_masks:  # the lane then runs out of verified-point room mid-level, more than once
        planner.roadmap.vbuf = np.zeros(8, dtype=bool)
    ss = og.SimpleSetup(ctx.si)
    ss.setPlanner(planner)
    ss.setStartAndGoalStates(ctx.state(np.asarray(data["start"])), ctx.state(np.asarray(data["goal"])))
    status = ss.solve(10.0)
    path = path_array(ss.getSolutionPath(), req.robot.nq) if status == ob.PlannerStatus.EXACT_SOLUTION else None
    plain = CollisionChecker(req.robot, req.scene, CollisionOptions(broad_phase=False))
    return planner, checker, plain, path, req


def _fine_points(g, e: int, step: float) -> np.ndarray:
    a, b = g.Q[g.ea[e]], g.Q[g.eb[e]]
    n = max(1, int(np.ceil(float(g.elen[e]) / step - 1e-9)))
    return a + (np.arange(1, n) / n)[:, None] * (b - a)


@pytest.mark.parametrize(("robot", "scenario", "pid", "edge_neighbourhood"), CASES)
def test_the_lanes_verdicts_are_the_exact_checkers(scenes: FastScenes, robot: str, scenario: str, pid: str,
                                                   edge_neighbourhood: int) -> None:
    planner, checker, plain, path, _ = _solve(scenes, robot, scenario, pid, edge_neighbourhood=edge_neighbourhood)
    assert path is not None, f"{robot}/{scenario}/{pid} not solved"
    eng = planner.engine
    assert eng.stats.extra.get("lane_rounds", 0) > 0, "the lane did not run"
    assert checker.sphere_counters.exact_configs > 0, "no configuration reached coal"
    ok, _ = recheck_path(plain, path, MOTION_STEP)
    assert ok, "the returned path collides"
    g = eng.roadmap
    n, ne = g.n, g.ne
    valid_nodes = np.flatnonzero(g.node_state[:n] == VALID)
    bad_nodes = np.flatnonzero(g.node_state[:n] == IN_COLLISION)
    assert valid_nodes.size > 10 and bad_nodes.size > 0
    assert plain.is_valid_batch(g.Q[valid_nodes]).all(), "a node marked valid collides"
    assert not plain.is_valid_batch(g.Q[bad_nodes]).any(), "a node marked colliding is free"
    rng = np.random.default_rng(0)
    valid_edges = np.flatnonzero(g.ealive[:ne] & (g.estate[:ne] == VALID))
    hit_edges = np.flatnonzero(~g.ealive[:ne] & (g.estate[:ne] == IN_COLLISION))
    assert valid_edges.size > 0 and hit_edges.size > 0
    for e in rng.permutation(valid_edges)[:40].tolist():
        assert plain.is_valid_batch(_fine_points(g, e, 0.005)).all(), f"edge {e} marked valid collides"
    for e in rng.permutation(hit_edges)[:40].tolist():
        assert not plain.is_valid_batch(_fine_points(g, e, 0.005)).all(), f"edge {e} marked colliding is free"


def test_a_candidate_proven_colliding_leaves_its_undecided_checks_to_later(scenes: FastScenes) -> None:
    # (the verdicts the lane records in these runs are checked by test_the_lanes_verdicts_are_the_exact_checkers)
    planner, checker, plain, path, _ = _solve(scenes, "panda", "box", "0004")
    assert planner.engine.stats.extra.get("lane_deferred", 0) > 0, \
        "no candidate failed on a proven collision while coal had rows to settle"
    assert path is not None and recheck_path(plain, path, MOTION_STEP)[0]
    planner, _, _, _, _ = _solve(scenes, "panda", "box", "0004", compiled_lane=False)
    assert "lane_deferred" not in planner.engine.stats.extra


def test_the_lane_grows_the_verified_point_masks_it_needs(scenes: FastScenes) -> None:
    planner, _, plain, path, _ = _solve(scenes, "panda", "box", "0004", tiny_masks=True)
    assert path is not None
    assert planner.engine.stats.extra.get("lane_rounds", 0) > 0
    assert planner.roadmap.vbuf.shape[0] >= planner.roadmap.vused > 8
    assert recheck_path(plain, path, MOTION_STEP)[0]


def test_without_the_lane_the_python_steps_solve_the_same_problem(scenes: FastScenes,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args):
        return None

    monkeypatch.setattr(lane, "run", refuse)
    planner, checker, plain, path, _ = _solve(scenes, "panda", "box", "0004")
    assert path is not None
    assert planner.engine.stats.extra.get("lane_rounds", 0) == 0
    assert planner.engine.stats.candidates > 1
    assert recheck_path(plain, path, MOTION_STEP)[0]


def test_compiled_lane_is_an_option(scenes: FastScenes) -> None:
    planner, _, plain, path, _ = _solve(scenes, "ur5", "table_pick", "0045", compiled_lane=False)
    assert path is not None and recheck_path(plain, path, MOTION_STEP)[0]
    assert planner.engine.stats.extra.get("lane_rounds", 0) == 0
    with pytest.raises(InvalidRequest) as err:
        LazyPRMOptions.from_json({"compiled_lane": "yes"})
    assert err.value.field == "planner_options.compiled_lane"


def test_the_lane_refuses_argument_types_it_was_not_compiled_for(scenes: FastScenes) -> None:
    assert lane.compiled() is not None
    assert lane.run(*([np.zeros(3, dtype=np.float32)] * 50)) is None


def test_a_stale_lane_cache_is_dropped(tmp_path: Path) -> None:
    src = tmp_path / "kernel.py"
    src.write_text("a = 1\n")
    cache = tmp_path / "__pycache__"
    assert lane.drop_stale_cache(cache, [src])  # no stamp yet
    cached = cache / "lane.lane_run-1.py311.nbi"
    cached.write_bytes(b"x")
    assert not lane.drop_stale_cache(cache, [src]) and cached.exists()
    src.write_text("a = 2\n")
    assert lane.drop_stale_cache(cache, [src]) and not cached.exists()
