"""The direct motion (``LazyPRMOptions.direct``): a free straight motion is answered without a roadmap and certified
like every returned path; a straight motion that clips an obstacle is refused, its collision kept for the search."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from ompl import geometric as og

from servoplan.planners.api import RoadmapCache, plan
from servoplan.planners.lazy_prm import LazyPRM
from servoplan.planners.problem import PlanRequest
from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Scene
from tests.support.ompl_space import user_space

CRATE = {"obstacles": [{"name": "crate", "shape": "box", "size": [0.4, 0.4, 0.6], "pose": {"xyz": [1.2, 0.3, 0.3]}}]}
WALLS = [[[2.0, 0.0], [4.0, 0.0], [4.0, 8.0], [2.0, 8.0]], [[6.0, 2.0], [8.0, 2.0], [8.0, 10.0], [6.0, 10.0]]]


def _hp(start, goal, **kw) -> PlanRequest:
    return PlanRequest.from_json({"robot": "hp20d", "scene": CRATE, "start": list(start), "goal": list(goal),
                                  "seed": 1, **kw})


def _fine_free(checker: CollisionChecker, a: np.ndarray, b: np.ndarray, step: float = 0.002) -> bool:
    n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
    return bool(np.all(checker.is_valid_batch(a + (np.arange(n + 1) / n)[:, None] * (b - a))))


def _search_pair(plain: CollisionChecker, seed: int, spread: float, tries: int,
                 accept: Callable[[np.ndarray, np.ndarray], bool]) -> tuple[np.ndarray, np.ndarray] | None:
    """A valid start and goal within ``spread`` rad of each other (each joint) that ``accept`` takes, or ``None``."""
    lo, hi = np.asarray(plain.lower, dtype=float), np.asarray(plain.upper, dtype=float)
    rng = np.random.default_rng(seed)
    for _ in range(tries):
        a = rng.uniform(lo, hi)
        b = np.clip(a + rng.uniform(-spread, spread, a.size), lo, hi)
        if plain.is_valid(a) and plain.is_valid(b) and accept(a, b):
            return a, b
    return None


def _assert_refused_and_gone_round(plain: CollisionChecker, pair: tuple[np.ndarray, np.ndarray]) -> None:
    """The query ``pair`` is not answered by its direct motion: its path (if any) goes round, free on the 0.002 grid,
    and the direct edge has left the roadmap (removed as colliding)."""
    cache = RoadmapCache()
    res = plan(_hp(*pair, allowed_planning_time=5.0), cache=cache)
    assert res.stats["direct"] is False
    if res.status == "SUCCESS":
        P = np.asarray(res.path)
        assert len(P) > 2 and all(_fine_free(plain, P[i], P[i + 1]) for i in range(len(P) - 1))
    planner = cache.planner(_hp(*pair)).planner
    V, _, E, _ = planner.roadmap_arrays()
    s, t = (int(np.nonzero(np.all(q == V, axis=1))[0][0]) for q in pair)
    assert not any({int(u), int(v)} == {s, t} for u, v in E)


def test_a_free_arm_motion_is_answered_directly_and_certified_at_the_claimed_resolution():
    start, goal = np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0]), np.array([-0.6, 0.5, -0.2, 0.4, 0.3, -0.5])
    res = plan(_hp(start, goal))
    assert res.status == "SUCCESS" and res.stats["direct"] is True
    assert len(res.path) == 2 and res.stats["roadmap_nodes"] == 2 and res.stats["candidates"] == 0
    assert res.stats["resolution"] == 0.002
    plain = CollisionChecker(load_robot("hp20d"), Scene.from_json(CRATE), CollisionOptions(broad_phase=False))
    assert _fine_free(plain, np.asarray(res.path[0]), np.asarray(res.path[1]))
    off = plan(_hp(start, goal, planner_options={"direct": False}))  # the same query through the roadmap
    assert off.status == "SUCCESS" and off.stats["direct"] is False and off.stats["roadmap_nodes"] > 2


def test_a_direct_motion_that_clips_the_crate_between_coarse_points_is_refused():
    """A straight motion whose points at the first coarse step (0.32 rad) are all free but which collides on the
    0.002 grid: never returned as the answer; the planner goes round and its path is free on the fine grid."""
    plain = CollisionChecker(load_robot("hp20d"), Scene.from_json(CRATE), CollisionOptions(broad_phase=False))

    def clips(a: np.ndarray, b: np.ndarray) -> bool:
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / 0.32)))
        coarse = a + (np.arange(1, n) / n)[:, None] * (b - a)
        return (coarse.size == 0 or bool(plain.is_valid_batch(coarse).all())) and not _fine_free(plain, a, b)

    pair = _search_pair(plain, 4, 0.7, 4000, clips)
    assert pair is not None, "no clipping motion found"
    _assert_refused_and_gone_round(plain, pair)


def test_point2d_direct_motion_is_exact_and_a_blocked_one_searches():
    free = plan(PlanRequest.from_json({"robot": "point2d", "bounds": [[0, 10], [0, 10]],
                                       "scene": {"polygons": WALLS}, "start": [1, 9], "goal": [5, 9.5]}))
    assert free.status == "SUCCESS" and free.stats["direct"] and len(free.path) == 2
    blocked = plan(PlanRequest.from_json({"robot": "point2d", "bounds": [[0, 10], [0, 10]],
                                          "scene": {"polygons": WALLS}, "start": [1, 1], "goal": [9, 1]}))
    assert blocked.status == "SUCCESS" and not blocked.stats["direct"] and len(blocked.path) > 2


def test_on_a_user_space_a_thin_wall_the_coarse_steps_jump_is_caught_by_the_certification():
    """A wall 1.5 longest-valid-segments thick with a gap: the coarse levels (8x, 4x, 2x that length) can step over
    it, the certification at the space's resolution cannot. The answer is never the direct motion, and every
    segment passes OMPL's own ``si.checkMotion``."""
    si = user_space(lambda s: True)
    thick = 1.5 * si.getStateSpace().getLongestValidSegmentLength()
    si = user_space(lambda s: abs(s[0]) > thick / 2 or abs(s[1]) < 0.2)
    for seed in range(3):
        ss = og.SimpleSetup(si)
        a, b = si.allocState(), si.allocState()
        a[0], a[1], b[0], b[1] = -0.7, 0.6 + 0.01 * seed, 0.7, 0.6
        ss.setStartAndGoalStates(a, b)
        planner = LazyPRM(si, rng=np.random.default_rng(seed))
        ss.setPlanner(planner)
        assert ss.solve(5.0)
        assert not planner.stats.direct
        states = ss.getSolutionPath().getStates()
        assert len(states) > 2 and all(si.checkMotion(u, v) for u, v in zip(states[:-1], states[1:], strict=True))


def test_on_a_warm_roadmap_a_free_direct_motion_leaves_the_roadmap_alone_and_a_blocked_one_joins_it():
    """Warm roadmap (a first query searched round a wall with a gap): a new goal in plain view is answered by the
    direct motion with no new roadmap edge but the direct one (its goal node waits unjoined); a later query to that
    goal that needs the roadmap joins the node to its nearest neighbours and solves through them."""
    si = user_space(lambda s: abs(s[0]) > 0.05 or abs(s[1]) < 0.2)

    def state(x: float, y: float):
        s = si.allocState()
        s[0], s[1] = x, y
        return s

    ss = og.SimpleSetup(si)
    ss.setStartAndGoalStates(state(-0.8, 0.6), state(0.8, 0.6))
    planner = LazyPRM(si, rng=np.random.default_rng(0))
    ss.setPlanner(planner)
    assert ss.solve(5.0) and not planner.stats.direct
    g = planner.roadmap
    ne0 = g.ne
    ss.getProblemDefinition().clearSolutionPaths()
    ss.setStartAndGoalStates(state(-0.8, 0.6), state(0.7, -0.7))  # the line crosses x = 0 inside the gap
    planner.clearQuery()
    assert ss.solve(5.0) and planner.stats.direct
    assert g.ne == ne0 + 1  # the direct edge only
    goal = g.find(np.array([0.7, -0.7]))
    assert goal in planner.engine.unjoined
    ss.getProblemDefinition().clearSolutionPaths()
    ss.setStartAndGoalStates(state(-0.8, -0.6), state(0.7, -0.7))  # blocked by the wall below the gap
    planner.clearQuery()
    assert ss.solve(5.0) and not planner.stats.direct
    assert goal not in planner.engine.unjoined
    deg = np.count_nonzero((g.ea[: g.ne] == goal) | (g.eb[: g.ne] == goal))
    assert deg >= planner.options.max_nearest_neighbors  # joined to its k nearest (plus the direct edge)
    states = ss.getSolutionPath().getStates()
    assert len(states) > 2 and all(si.checkMotion(u, v) for u, v in zip(states[:-1], states[1:], strict=True))


def test_the_direct_coarse_check_finds_the_first_collision_of_the_edge_batch():
    """``_coarse_hit`` (a new direct edge's coarse points in one call, no marks) against ``check_edges_batch`` on a
    twin edge: the same first colliding point walking either way, on edges with two or more coarse points; fewer are
    left to the certificate (``None``)."""
    from servoplan.planners.lazy_prm.direct import COARSE_MIN_POINTS
    from servoplan.planners.lazy_prm.options import LazyPRMOptions
    from servoplan.planners.ompl_bridge import make_context
    from servoplan.robot.checking.planar import PlanarChecker

    checker = PlanarChecker([[0, 10], [0, 10]], WALLS)
    planner = LazyPRM(make_context(checker).si, LazyPRMOptions(sampled_segments=True, min_step=0.04,
                                                               certify_step=0.01, swept_certify=False),
                      rng=np.random.default_rng(0))
    eng, g = planner.engine, planner.roadmap
    step = eng.options.levels_upto(0)[0]
    rng = np.random.default_rng(5)
    hits = short = 0
    while hits < 12 or short < 3:
        a = rng.uniform(0.0, 10.0, 2)
        b = np.clip(a + rng.uniform(-6.0, 6.0, 2), 0.0, 10.0)
        if not (checker.is_valid(a) and checker.is_valid(b)):
            continue
        u = g.add_nodes(np.array([a, b, a, b]))
        e1, e2 = (int(x) for x in g.add_edges(u[[0, 2]], u[[1, 3]]))
        forward = bool(rng.random() < 0.5)
        lean = eng._coarse_hit(e1, forward, step)
        N = eng.nfine(e1)
        k = max(1, int(step / (float(g.elen[e1]) / N) + 1e-9))
        if len(range(k, N, k)) < COARSE_MIN_POINTS:
            assert lean is None
            short += 1
            continue
        batch = eng.check_edges_batch([(e2, forward)], step)
        assert (lean is None) == (not batch)
        if batch:
            assert np.array_equal(lean, batch[0][1])
            hits += 1


def test_a_short_direct_motion_that_collides_is_refused_by_its_certificate():
    """A straight motion of less than two coarse points (< 0.64 rad) through the crate: no coarse check, the
    certificate refuses it, the direct edge leaves the roadmap and the answer goes round on the fine grid."""
    plain = CollisionChecker(load_robot("hp20d"), Scene.from_json(CRATE), CollisionOptions(broad_phase=False))
    pair = _search_pair(plain, 11, 0.3, 20000, lambda a, b: not plain.is_valid(0.5 * (a + b)))
    assert pair is not None, "no short colliding motion found"
    _assert_refused_and_gone_round(plain, pair)
