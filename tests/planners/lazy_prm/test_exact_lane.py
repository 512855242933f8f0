"""The compiled exact lane (``lane.exact_lane_run``) on point2d maps: the same paths, checks and roadmap verdicts as
the engine's Python steps (``_check_candidate_exact``), each verdict the exact checker's."""

from __future__ import annotations

import numpy as np
import pytest
from ompl import base as ob
from ompl import geometric as og

from servoplan.bench.common import PAPER2D_BOUNDS, PAPER2D_GOAL, PAPER2D_POLYGONS, PAPER2D_START
from servoplan.planners.events import IN_COLLISION, VALID
from servoplan.planners.lazy_prm import LazyPRM, LazyPRMOptions, lane, load_kernels
from servoplan.planners.ompl_bridge import make_context, path_array
from servoplan.robot.checking.planar import PlanarChecker


def _maze() -> tuple[list, list, list]:
    """Walls with narrow gaps, as a user draws a floor plan, and rotated boxes of clutter between them."""
    polys = []
    for i, x in enumerate((2.0, 4.0, 6.0, 8.0)):
        gap = 1.0 + 2.0 * (i % 4)  # gaps at different heights: the path must weave
        polys.append([[x, 0.0], [x + 0.2, 0.0], [x + 0.2, gap], [x, gap]])
        polys.append([[x, gap + 0.6], [x + 0.2, gap + 0.6], [x + 0.2, 10.0], [x, 10.0]])
    rng = np.random.default_rng(7)
    for _ in range(10):
        c = np.array([rng.uniform(2.5, 7.5), rng.uniform(0.5, 9.5)])
        a = rng.uniform(0, np.pi)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        box = np.array([[-0.25, -0.12], [0.25, -0.12], [0.25, 0.12], [-0.25, 0.12]]) @ R.T + c
        polys.append(box.tolist())
    return [[0, 10], [0, 10]], polys, [[0.5, 5.0], [9.5, 5.0]]


MAPS = {
    "paper": ([list(b) for b in PAPER2D_BOUNDS], [[list(v) for v in p] for p in PAPER2D_POLYGONS],
              [list(PAPER2D_START), list(PAPER2D_GOAL)]),
    "maze": _maze(),
}


@pytest.fixture(scope="module", autouse=True)
def _kernels() -> None:
    load_kernels()
    assert lane.compiled_exact() is not None


def _solve(name: str, seed: int, compiled_lane: bool, hops: int) -> tuple[LazyPRM, PlanarChecker, np.ndarray | None]:
    bounds, polys, (start, goal) = MAPS[name]
    checker = PlanarChecker(bounds, polys)
    ctx = make_context(checker)
    options = LazyPRMOptions(initial_nodes=60, compiled_lane=compiled_lane, exact_neighbourhood=hops)
    planner = LazyPRM(ctx.si, options, rng=np.random.default_rng(seed))
    planner.set_vertex_seeds(checker.obstacle_vertices())
    ss = og.SimpleSetup(ctx.si)
    ss.setPlanner(planner)
    ss.setStartAndGoalStates(ctx.state(np.asarray(start, float)), ctx.state(np.asarray(goal, float)))
    status = ss.solve(ob.timedPlannerTerminationCondition(10.0))
    path = path_array(ss.getSolutionPath(), 2) if status == ob.PlannerStatus.EXACT_SOLUTION else None
    return planner, checker, path


@pytest.mark.parametrize("name", sorted(MAPS))
@pytest.mark.parametrize("hops", [0, 2])
def test_the_exact_lane_gives_the_python_steps_answers(name: str, hops: int) -> None:
    enhanced = 0
    for seed in range(6):
        lp, lc, lpath = _solve(name, seed, True, hops)
        pp, pc, ppath = _solve(name, seed, False, hops)
        assert lpath is not None and ppath is not None, f"{name} seed {seed} not solved"
        assert lp.engine.stats.extra.get("lane_rounds", 0) > 0, "the lane did not run"
        assert pp.engine.stats.extra.get("lane_rounds", 0) == 0
        np.testing.assert_array_equal(lpath, ppath)
        assert (lc.counters.configs, lc.counters.motions) == (pc.counters.configs, pc.counters.motions)
        ls, ps = lp.engine.stats, pp.engine.stats
        assert (ls.candidates, ls.removed_nodes, ls.removed_edges, ls.enhancements) == \
            (ps.candidates, ps.removed_nodes, ps.removed_edges, ps.enhancements)
        enhanced += ls.enhancements > 0
    if name == "maze":
        assert enhanced > 0, "no run needed enhancement: the maze does not exercise the lane's NO_PATH return"


def test_the_exact_lanes_verdicts_are_the_checkers() -> None:
    planner, checker, path = _solve("maze", 1, True, 2)
    assert path is not None
    assert checker.segments_free(path[:-1], path[1:]).all(), "the returned path collides"
    g = planner.engine.roadmap
    n, ne = g.n, g.ne
    valid_nodes = np.flatnonzero(g.node_state[:n] == VALID)
    bad_nodes = np.flatnonzero(g.node_state[:n] == IN_COLLISION)
    assert checker.is_valid_batch(g.Q[valid_nodes]).all(), "a node marked valid collides"
    assert not checker.is_valid_batch(g.Q[bad_nodes]).any(), "a node marked colliding is free"
    exact = np.flatnonzero(g.ealive[:ne] & g.eexact[:ne])
    hit = np.flatnonzero(~g.ealive[:ne] & (g.estate[:ne] == IN_COLLISION))
    assert exact.size > 20 and hit.size > 5
    assert checker.segments_free(g.Q[g.ea[exact]], g.Q[g.eb[exact]]).all(), "an edge verified free collides"
    assert not checker.segments_free(g.Q[g.ea[hit]], g.Q[g.eb[hit]]).any(), "an edge removed as colliding is free"


def test_the_exact_lane_refuses_argument_types_it_was_not_compiled_for() -> None:
    assert lane.run_exact(*([np.zeros(3, dtype=np.float32)] * 32)) is None
