"""Mechanics of the Lazy PRM: per-edge resumed steps, final min-step check, seeds, multi-query, ptc, statuses."""

import math

import numpy as np
import pytest
from ompl import base as ob
from ompl import util as ou

from servoplan.contract.errors import InvalidRequest
from servoplan.planners.api import plan
from servoplan.planners.events import VALID, NullEvents
from servoplan.planners.lazy_prm import LazyPRM, LazyPRMOptions
from servoplan.planners.lazy_prm.engine import LazyPRMEngine
from servoplan.planners.lazy_prm.graph import Graph
from servoplan.planners.lazy_prm.search import astar, dijkstra, resolve_search
from servoplan.planners.ompl_bridge import make_context, path_array
from servoplan.planners.problem import PlanRequest
from servoplan.robot.checking.planar import PlanarChecker
from tests.support.planar import BOUNDS, planar_setup

ou.setLogLevel(ou.LOG_WARN)
WALLS = [[[2, 0], [4, 0], [4, 8], [2, 8]], [[6, 2], [8, 2], [8, 10], [6, 10]]]


def exact_ok(checker, P, step=0.01):
    return all(checker.check_motion(P[i], P[i + 1], step) for i in range(len(P) - 1))


def test_step_levels_are_the_distinct_steps_of_the_schedule():
    for o in (LazyPRMOptions(), LazyPRMOptions(step_decay=0.7, initial_step=0.3), LazyPRMOptions(step_decay=1.0)):
        for n in range(40):
            assert o.levels_upto(n) == sorted({o.step_for(i) for i in range(n + 1)}, reverse=True)
    assert LazyPRMOptions(variable_step=False, min_step=0.01).levels_upto(7) == [0.01]


def test_a_path_step_over_no_roadmap_edge_is_refused():
    """An edge id of -1 would index the last edge's arrays and verify the wrong segment: ``_path_edges`` raises."""
    _, _, planner, _ = planar_setup([], [1, 1], [9, 9], LazyPRMOptions(initial_nodes=20))
    g = planner.roadmap
    u = g.add_nodes(np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]]))
    g.add_edges(u[:1], u[1:2])
    assert planner.engine.path_edges([int(u[0]), int(u[1])]) == [(g.edge_id(int(u[0]), int(u[1])), True)]
    with pytest.raises(RuntimeError, match="step 1 is not a roadmap edge"):
        planner.engine.path_edges([int(u[0]), int(u[1]), int(u[2])])


def test_options_defaults_within_ranges_and_validation():
    o = LazyPRMOptions()
    assert o.step_for(0) == o.initial_step and o.step_for(100) == o.min_step
    assert o.step_for(1) == pytest.approx(o.initial_step * o.step_decay)
    assert LazyPRMOptions(variable_step=False).step_for(0) == o.min_step
    for bad in ({"initial_nodes": 1}, {"max_nearest_neighbors": 0}, {"step_decay": 0}, {"min_step": -1},
                {"heuristic": "manhattan"}, {"initial_step": 0.001}, {"variable_step": "yes"}, {"range": math.nan},
                {"node_neighbourhood": -1}, {"node_neighbourhood": 1.5}, {"pull": 1}, {"pull_min_gain": 0},
                {"pull_min_gain": 1.0}):
        with pytest.raises(InvalidRequest) as err:
            LazyPRMOptions(**bad)
        assert err.value.field == f"planner_options.{next(iter(bad))}"
    with pytest.raises(InvalidRequest, match=r"must be in \(0.0, 1.0\), got 1.0"):
        LazyPRMOptions(pull_min_gain=1.0)
    with pytest.raises(InvalidRequest) as err:
        LazyPRMOptions.from_json({"nodes": 3})
    assert err.value.field == "planner_options.nodes"


def test_step_is_stored_per_edge_shrinks_and_resumes_without_overshoot():
    opts = LazyPRMOptions(initial_nodes=20, min_step=0.01, certify_step=0.002)
    checker, ctx, planner, ss = planar_setup([], [1, 1], [9, 9], opts)
    g = planner.roadmap
    u = g.add_nodes(np.array([[1.0, 1.0], [3.37, 1.0]]))
    e = int(g.add_edges(u[:1], u[1:])[0])
    N = planner.engine.nfine(e)
    assert math.ceil(2.37 / 0.002) == N  # the finest level: ceil(length / certify_step)
    ptc = ob.PlannerTerminationCondition(lambda: False)
    checker.reset_counters()
    steps, counts = [], []
    for s in (0.16, 0.08, 0.04, 0.02, 0.01, 0.005, 0.002):
        ok, hit, _ = planner.engine.check_edge(e, s, True, ptc)
        assert ok and hit is None
        steps.append(planner.edge_info(int(u[0]), int(u[1]))["step"])
        counts.append(checker.counters.configs)
    assert all(a > b for a, b in zip(steps, steps[1:], strict=False))  # finest verified step shrinks
    assert steps[0] <= 0.16 and steps[-1] <= 0.002
    assert checker.counters.configs == N - 1  # every interior point exactly once over all levels
    assert g.estate[e] == VALID
    planner.engine.check_edge(e, 0.002, True, ptc)  # resumed: nothing left to check
    assert checker.counters.configs == N - 1


def test_failed_edge_seeds_at_first_collision_point():
    checker, ctx, planner, ss = planar_setup(WALLS, [1, 1], [9, 1])
    g = planner.roadmap
    u = g.add_nodes(np.array([[1.0, 5.0], [9.0, 5.0]]))
    e = int(g.add_edges(u[:1], u[1:])[0])
    ok, hit, _ = planner.engine.check_edge(e, 0.002, True, ob.PlannerTerminationCondition(lambda: False))
    assert not ok and not checker.is_valid(hit)
    assert hit == pytest.approx([2.0, 5.0], abs=0.003)  # the first colliding point walking from the start
    ok, hit, _ = planner.engine.check_edge(e, 0.002, False, ob.PlannerTerminationCondition(lambda: False))
    assert hit == pytest.approx([8.0, 5.0], abs=0.003)  # walking the other way


def test_a_candidate_rejected_on_its_nodes_does_not_refine_the_step():
    """f_ss(n): n counts the candidates whose edges were checked. A candidate rejected on an invalid node checked
    no edge, so the next one starts again from the coarsest level (sampled edge checks: final check off)."""
    o = LazyPRMOptions(initial_nodes=80, final_min_step_check=False, shortcut=False, initial_step=0.8,
                       step_decay=0.5, min_step=0.05, node_neighbourhood=0)
    # small squares: nodes inside them are common, edges often pass the coarse level
    corners = [(x, y) for x in (1.5, 4.5, 7.5) for y in (1.5, 4.5, 7.5)]
    squares = [[[x, y], [x + 0.7, y], [x + 0.7, y + 0.7], [x, y + 0.7]] for x, y in corners]
    rounds, multi = [], False
    for seed in range(6):
        _, _, planner, ss = planar_setup(squares, [0.5, 0.5], [9.5, 9.5], o, seed=seed)
        levels: list[list[float]] = []
        search, points = planner.engine.search, planner.engine.level_points

        def spy_search(s, t, ptc, search=search, levels=levels):
            levels.append([])
            return search(s, t, ptc)

        def spy_points(E, F, step, above=-1.0, points=points, levels=levels):
            pts = points(E, F, step, above)
            if pts.E.size and levels:  # a level at which some edge of the candidate was checked
                levels[-1].append(step)
            return pts

        planner.engine.search, planner.engine.level_points = spy_search, spy_points
        assert ss.solve(5.0)
        n = 0
        for i, got in enumerate(levels):
            if got:  # coarse to fine, never finer than f_ss(n) (levels already verified are skipped)
                assert got == sorted(got, reverse=True) and set(got) <= set(o.levels_upto(n)), (seed, i, got, n)
                multi |= len(got) > 1
                n += 1
            rounds.append((bool(got), i))
    # the case that matters happened: candidates rejected on their nodes before one whose edges went past f_ss(0)
    assert any(not got and i < 3 for got, i in rounds) and multi


def test_final_min_step_check_catches_a_thin_wall_the_coarse_step_jumps():
    thin = [[[5.0, 0.0], [5.004, 0.0], [5.004, 8.0], [5.0, 8.0]]]
    coarse = {"initial_step": 0.5, "step_decay": 1.0, "min_step": 0.01, "initial_nodes": 60, "shortcut": False}
    c1, _, p1, ss1 = planar_setup(thin, [1, 1], [9, 1], LazyPRMOptions(final_min_step_check=False, **coarse), seed=4)
    assert ss1.solve(2.0).getStatus() == ob.PlannerStatus.PlannerStatusType.EXACT_SOLUTION
    assert not exact_ok(c1, path_array(ss1.getSolutionPath(), 2))  # jumped the wall
    c2, _, p2, ss2 = planar_setup(thin, [1, 1], [9, 1], LazyPRMOptions(final_min_step_check=True, **coarse), seed=4)
    assert ss2.solve(5.0).getStatus() == ob.PlannerStatus.PlannerStatusType.EXACT_SOLUTION
    assert exact_ok(c2, path_array(ss2.getSolutionPath(), 2))
    assert p2.stats.removed_edges > 0


def test_enhancement_seeds_at_collision_points_and_vertices():
    checker, ctx, planner, ss = planar_setup(WALLS, [1, 1], [9, 1], LazyPRMOptions(initial_nodes=12), seed=1)
    got = []

    class Rec(NullEvents):
        def seeds(self, points, kind):
            got.append(kind)

    planner.set_events(Rec())
    assert ss.solve(5.0).getStatus() == ob.PlannerStatus.PlannerStatusType.EXACT_SOLUTION
    assert planner.stats.enhancements >= 1
    kinds = {k for k, _ in planner.seed_history}
    assert {"collision", "vertex"} <= kinds and {"uniform", "collision", "vertex"} <= set(got)
    for kind, centres in planner.seed_history:
        if kind == "vertex":
            np.testing.assert_array_equal(centres, checker.obstacle_vertices())
        else:  # first-collision points: each lies in (or on) an obstacle
            assert not checker.is_valid_batch(centres).any()
    # switched off: no such seeds
    _, _, p2, ss2 = planar_setup(WALLS, [1, 1], [9, 1], LazyPRMOptions(initial_nodes=12, vertex_seeds=False,
                                                                  collision_seeds=False), seed=1)
    ss2.solve(5.0)
    assert not p2.seed_history


def test_clear_query_keeps_the_roadmap_and_its_flags():
    checker, ctx, planner, ss = planar_setup(WALLS, [1, 1], [9, 1], LazyPRMOptions(initial_nodes=200))
    assert ss.solve(2.0)
    nodes, edges = planner.roadmap_size
    cold_checks = planner.stats.collision_checks
    _, states, _, _ = planner.roadmap_arrays()
    planner.clearQuery()
    ss.setStartAndGoalStates(ctx.state([1, 1]), ctx.state([9, 2]))
    assert ss.solve(2.0)
    assert planner.stats.reused_roadmap and planner.roadmap_size[0] >= nodes - planner.stats.removed_nodes
    assert planner.stats.collision_checks < cold_checks
    _, states2, _, _ = planner.roadmap_arrays()
    assert (states2 == VALID).sum() >= (states == VALID).sum()
    # repeated query: answered from the certified path, no collision checks beyond start/goal
    planner.clearQuery()
    ss.setStartAndGoalStates(ctx.state([1, 1]), ctx.state([9, 2]))
    # start, goal (twice: OMPL checks the input states too), nothing else
    assert ss.solve(2.0) and planner.stats.collision_checks <= 4 and planner.stats.candidates == 0
    pd = ob.PlannerData(ctx.si)
    planner.getPlannerData(pd)
    assert pd.numVertices() == planner.roadmap_size[0] and pd.numEdges() > 0
    tags = {pd.getVertex(i).getTag() for i in range(pd.numVertices())}
    assert tags == {0, 1}
    planner.clear()
    assert planner.roadmap_size == (0, 0)


def test_nodes_of_exactly_free_edges_are_marked_valid_and_are_free():
    """point2d: a free closed segment has free ends, so after a query every end of an exactly verified live edge
    is marked valid (no point test of its own on later candidates), and the checker agrees with each mark."""
    checker, ctx, planner, ss = planar_setup(WALLS, [1, 1], [9, 9], LazyPRMOptions(initial_nodes=60), seed=3)
    assert ss.solve(2.0)
    g = planner.roadmap
    E = np.nonzero(g.ealive[: g.ne] & g.eexact[: g.ne])[0]
    ends = np.unique(np.concatenate([g.ea[E], g.eb[E]]))
    assert E.size > 20 and ends.size > 10
    assert (g.node_state[ends] == VALID).all()
    assert checker.is_valid_batch(g.Q[ends]).all()
    # a second query on the roadmap point-tests none of those nodes again
    seen = []
    validity = ctx.validity  # the planner's numpy view of the checker (``ompl_bridge.numpy_validity``)
    original = validity.exact_nodes_and_edges

    def spy(P, Q0, Q1):
        seen.extend(map(tuple, np.asarray(P).tolist()))
        return original(P, Q0, Q1)

    validity.exact_nodes_and_edges = spy
    planner.clearQuery()
    ss.setStartAndGoalStates(ctx.state([1, 1]), ctx.state([9, 8]))
    assert ss.solve(2.0)
    assert not set(seen) & set(map(tuple, g.Q[ends].tolist()))


def test_invalid_start_and_goal_statuses():
    _, _, _, ss = planar_setup(WALLS, [3, 3], [9, 1])
    assert ss.solve(1.0).getStatus() == ob.PlannerStatus.PlannerStatusType.INVALID_START
    _, _, _, ss = planar_setup(WALLS, [1, 1], [7, 5])
    assert ss.solve(1.0).getStatus() == ob.PlannerStatus.PlannerStatusType.INVALID_GOAL


def _p2d(start, goal, polys=WALLS, **kw):
    return PlanRequest.from_json({"robot": "point2d", "bounds": BOUNDS, "scene": {"polygons": polys},
                                  "start": start, "goal": goal, **kw})


def test_api_statuses_for_invalid_endpoints():
    assert plan(_p2d([3, 3], [9, 1])).status == "START_STATE_IN_COLLISION"
    assert plan(_p2d([1, 1], [7, 5])).status == "GOAL_IN_COLLISION"


def test_ptc_honoured_on_an_impossible_problem():
    ring = [[[4, 4], [6, 4], [6, 4.5], [4, 4.5]], [[4, 5.5], [6, 5.5], [6, 6], [4, 6]],
            [[4, 4.5], [4.5, 4.5], [4.5, 5.5], [4, 5.5]], [[5.5, 4.5], [6, 4.5], [6, 5.5], [5.5, 5.5]]]
    # the goal is caged: without the time limit the planner would enhance until max_iterations (ABORT)
    res = plan(_p2d([1, 1], [5, 5], polys=ring, allowed_planning_time=0.05))
    assert res.status == "TIMED_OUT" and res.message == "no solution within 0.05 s", res.message
    stop = {"n": 0}

    def should_stop():
        stop["n"] += 1
        return stop["n"] > 5

    res = plan(_p2d([1, 1], [5, 5], polys=ring, allowed_planning_time=10.0), should_stop=should_stop)
    assert res.status == "TIMED_OUT" and res.message == "cancelled"
    assert stop["n"] <= 7  # the planner returns at the first poll that says stop (plan() asks once more)


def test_determinism_under_seed():
    a = plan(_p2d([1, 1], [9, 1], seed=5)).path
    b = plan(_p2d([1, 1], [9, 1], seed=5)).path
    np.testing.assert_array_equal(a, b)


def test_trivial_case_gives_two_waypoints():
    res = plan(_p2d([1, 1], [1.01, 1.0]))
    assert res.status == "SUCCESS" and len(res.path) == 2
    assert res.path[0] == pytest.approx([1, 1]) and res.path[-1] == pytest.approx([1.01, 1.0])


def test_weighted_heuristic_and_plain_variant_solve():
    for opts in ({"heuristic": "weighted"}, {"heuristic": "weighted", "joint_weights": [1.0, 3.0]}):
        res = plan(_p2d([1, 1], [9, 1], planner_options=opts))
        assert res.status == "SUCCESS"
        assert exact_ok(PlanarChecker(BOUNDS, WALLS), res.path)
    res = plan(_p2d([1, 1], [9, 1], planner="lazyprm_plain"))
    assert res.status == "SUCCESS" and exact_ok(PlanarChecker(BOUNDS, WALLS), res.path)


def test_both_searches_follow_the_kept_matrix_through_additions_then_removals():
    """The search matrix, built once, follows later node and edge additions and removals: A* and Dijkstra on it
    find paths over live edges only, of the cost of a search on a graph rebuilt from scratch."""
    from scipy.sparse import csr_matrix

    _, _, p, _ = planar_setup(WALLS, [1, 1], [9, 1], LazyPRMOptions(initial_nodes=40), seed=6)
    g = p.roadmap
    g.add_nodes(np.random.default_rng(6).uniform(0, 10, (40, 2)))
    p.engine.connect(np.arange(g.n))
    g.sparse(csr_matrix)  # built before the additions below
    new = g.add_nodes(np.random.default_rng(7).uniform(0, 10, (5, 2)))
    p.engine.connect(new)
    g.remove_nodes([int(new[0]), 3])
    g.remove_edges(np.array([g.ne - 1, 0]))
    fresh = Graph(2, g.w)
    fresh.add_nodes(g.Q[: g.n])
    live = np.nonzero(g.ealive[: g.ne])[0]
    fresh.add_edges(g.ea[live], g.eb[live])
    found = 0
    for t in range(1, g.n, 7):
        a, d, r = astar(g, 0, t), dijkstra(g, 0, t), dijkstra(fresh, 0, t)
        assert (a.path is None) == (d.path is None) == (r.path is None)
        if r.path is not None:
            found += 1
            for path in (a.path, d.path):
                assert all(g.edge_id(u, v) >= 0 for u, v in zip(path[:-1], path[1:], strict=True))
            assert d.dist[t] == pytest.approx(r.dist[t]) and a.dist[t] == pytest.approx(r.dist[t])
    assert found >= 3


def test_removing_nodes_in_one_call_equals_removing_them_one_by_one():
    from scipy.sparse import csr_matrix

    X = np.random.default_rng(5).uniform(0, 10, (80, 2))
    graphs = []
    for batch in (True, False):
        _, _, p, _ = planar_setup(WALLS, [1, 1], [9, 1], LazyPRMOptions(initial_nodes=80), seed=5)
        g = p.roadmap
        g.add_nodes(X)
        p.engine.connect(np.arange(g.n))
        g.sparse(csr_matrix)  # the search matrix is kept up to date on removal, not rebuilt
        V = [3, 17, 40, 41]
        dropped = g.remove_nodes(V) if batch else sum(g.remove_node(v) for v in V)
        graphs.append((g, dropped))
    (a, da), (b, db) = graphs
    assert da == db > 0
    for name in ("alive", "node_state"):
        assert np.array_equal(getattr(a, name)[: a.n], getattr(b, name)[: b.n])
    assert np.array_equal(a.ealive[: a.ne], b.ealive[: b.ne])
    assert np.array_equal(dijkstra(a, 0, 1).dist, dijkstra(b, 0, 1).dist)
    assert not np.isfinite(dijkstra(a, 0, 1).dist[[3, 17, 40, 41]]).any()


def test_pull_moves_a_node_towards_its_neighbours_midpoint_only_when_that_pays_and_stays_free():
    """``_pull`` (sampled checkers): an interior node moves to v + f (m - v), m the midpoint of its neighbours, for
    the first f of ``PULL_FRACTIONS`` whose node is valid, whose two new edges pass the coarse levels and which
    shortens the path's max-norm length by at least ``pull_min_gain``; otherwise the path is unchanged."""
    from servoplan.planners.lazy_prm.shortcut import PULL_FRACTIONS

    ptc = ob.PlannerTerminationCondition(lambda: False)
    u, v, w = np.array([1.0, 1.0]), np.array([5.0, 8.0]), np.array([9.0, 1.0])
    mid = 0.5 * (u + w)

    def pulled(polys, nodes, **opts):
        _, _, planner, _ = planar_setup(polys, [1, 1], [9, 1], LazyPRMOptions(initial_nodes=10, **opts))
        g = planner.roadmap
        ids = [int(i) for i in g.add_nodes(np.array(nodes), VALID)]
        out = planner.engine.pull(ids, ptc)
        assert out[0] == ids[0] and out[-1] == ids[-1] and len(out) == 3
        return g.Q[out[1]], out[1] != ids[1], planner

    # free space: the first fraction wins
    q, moved, planner = pulled([], [u, v, w])
    assert moved and np.allclose(q, v + PULL_FRACTIONS[0] * (mid - v))
    g = planner.roadmap
    for a, b in ((0, 3), (3, 2)):  # the new node's edges exist, verified at the coarse levels
        e = g.edge_id(a, b)
        assert e >= 0 and g.estep[e] <= planner.options.levels_upto(1)[-1]
    # every candidate position inside an obstacle (a bar from v down to the midpoint): unchanged
    bar = [[[4.8, 1.5], [5.2, 1.5], [5.2, 7.5], [4.8, 7.5]]]
    q, moved, _ = pulled(bar, [u, v, w])
    assert not moved and np.allclose(q, v)
    # a nearly straight path: no fraction saves pull_min_gain of the max-norm length, unchanged
    q, moved, _ = pulled([], [u, np.array([5.0, 1.2]), w])
    assert not moved
    # every fraction saves 20 % (10 -> 8): moved for the default 10 % gain, not for 40 %
    assert LazyPRMOptions().pull_min_gain == 0.1
    assert not pulled([], [u, np.array([5.0, 6.0]), w], pull_min_gain=0.4)[1]
    q, moved, _ = pulled([], [u, np.array([5.0, 6.0]), w])
    assert moved and np.allclose(q, [5.0, 2.25])


def test_pull_switch_decides_whether_the_shortened_arm_path_is_pulled(monkeypatch):
    """``pull`` (default on) runs ``_pull`` after the shortcut on a sampled checker; off, the shortened path is
    certified as it is. Both paths pass the 0.002 rad re-check."""
    from servoplan.bench.common import arm_problem_set
    from servoplan.robot.checking.exact import CollisionChecker

    calls = []
    original = LazyPRMEngine.pull

    def spy(self, path, ptc):
        calls.append(len(path))
        return original(self, path, ptc)

    monkeypatch.setattr(LazyPRMEngine, "pull", spy)
    pulled = 0
    for i, prob in enumerate(arm_problem_set("hp20d", 1, seed=0, families=("easy", "narrow", "cluttered"))):
        runs = {}
        for pull in (True, False):
            calls.clear()
            req = PlanRequest.from_json(prob.request("lazyprm", 5.0, i, options={"pull": pull}))
            res = plan(req)
            assert res.status == "SUCCESS"
            runs[pull] = (list(calls), np.asarray(res.path))
        assert not runs[False][0]  # off: never called
        pulled += bool(runs[True][0])
        checker = CollisionChecker(req.robot, req.scene)
        for _, P in runs.values():
            assert checker.is_valid(P[0]) and exact_ok(checker, P, 0.002)
    assert pulled  # on: called after the shortcut (paths of more than two nodes)


def test_node_neighbourhood_picks_unchecked_neighbours_of_the_path_most_promising_first():
    """The nodes checked with a candidate's own: live, unchecked roadmap neighbours of its nodes (not on it), at
    most ``node_neighbourhood`` of them, those with the smallest cost-from-start + distance-to-goal."""
    opts = LazyPRMOptions(initial_nodes=120, node_neighbourhood=6, final_min_step_check=False)
    checker, ctx, planner, ss = planar_setup(WALLS, [1, 1], [9, 1], opts, seed=3)
    g = planner.roadmap
    g.add_nodes(np.random.default_rng(3).uniform(0, 10, (120, 2)))
    planner.engine.connect(np.arange(g.n))
    g.node_state[[5, 6]] = VALID
    g.remove_node(7)
    ptc = ob.PlannerTerminationCondition(lambda: False)
    path, _ = planner.engine.search(0, 1, ptc)
    assert path is not None and len(path) >= 3
    near = planner.engine.near_unchecked(path, 1)
    ne = g.ne
    adjacent = set()
    for e in np.nonzero(g.ealive[:ne])[0].tolist():
        a, b = int(g.ea[e]), int(g.eb[e])
        if a in path:
            adjacent.add(b)
        if b in path:
            adjacent.add(a)
    pool = sorted(v for v in adjacent - set(path) if g.node_state[v] == 0 and g.alive[v])
    assert len(pool) > 6 and len(near) == 6 and set(near) <= set(pool)
    f = {v: planner.engine.last_dist[v] + float(g.metric(g.Q[v], g.Q[1])) for v in pool}
    assert max(f[v] for v in near) <= min(f[v] for v in set(pool) - set(near))
    assert 7 not in near and not {5, 6} & set(near)


def test_node_neighbourhood_cuts_search_rounds_and_keeps_paths_valid():
    """On seeded UR5 bench problems (cluttered, narrow: many roadmap nodes collide): the same success, paths that
    pass the plain re-check at 0.002 rad, and far fewer candidate paths than the paper's rule (the candidate's
    nodes only: one search round per colliding node found)."""
    from servoplan.bench.common import arm_problem
    from servoplan.planners.problem import PlanRequest
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.model import load_robot

    robot = load_robot("ur5")
    candidates = {0: 0, 16: 0}
    for i in range(5):
        prob = arm_problem("ur5", ("cluttered", "narrow")[i % 2], seed=11, index=i)
        plain = CollisionChecker(robot, prob.scene)
        for m in candidates:
            res = plan(PlanRequest.from_json(prob.request("lazyprm", 5.0, i, options={"node_neighbourhood": m})))
            assert res.status == "SUCCESS"
            P = np.asarray(res.path)
            assert all(plain.check_motion(P[j], P[j + 1], 0.002) for j in range(len(P) - 1))
            candidates[m] += res.stats["candidates"]
    assert candidates[16] < 0.6 * candidates[0], candidates


def test_swept_certification_gives_the_fine_walks_verdict_with_fewer_checks():
    """Padded interval tests (``swept_certify``) vs the point-by-point walk at ``certify_step``, edge by edge on the
    HP20D among a cluttered bench scene: same verdict, same first colliding point, a fraction of the checks."""
    from servoplan.bench.common import arm_problem
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.model import load_robot

    robot = load_robot("hp20d")
    checker = CollisionChecker(robot, arm_problem("hp20d", "cluttered", seed=3).scene)
    ctx = make_context(checker)
    swept = LazyPRM(ctx.si, LazyPRMOptions(), rng=np.random.default_rng(0))
    walk = LazyPRM(ctx.si, LazyPRMOptions(swept_certify=False), rng=np.random.default_rng(0))
    ptc = ob.PlannerTerminationCondition(lambda: False)
    rng = np.random.default_rng(7)
    counts = {"swept": 0, "walk": 0}
    verdicts = []
    while len(verdicts) < 40:
        Q = robot.random_configurations(rng, 2)
        Q[1] = Q[0] + np.clip(Q[1] - Q[0], -1.0, 1.0)
        if not (checker.is_valid(Q[0]) and checker.is_valid(Q[1])):
            continue
        forward = bool(rng.random() < 0.5)
        results = {}
        for name, planner in (("swept", swept), ("walk", walk)):
            u = planner.roadmap.add_nodes(Q)
            e = int(planner.roadmap.add_edges(u[:1], u[1:])[0])
            c0 = checker.counters.configs
            results[name] = planner.engine.certify_edge(e, forward, ptc)
            counts[name] += checker.counters.configs - c0
        (ok_s, hit_s, _), (ok_w, hit_w, _) = results["swept"], results["walk"]
        assert ok_s == ok_w
        if not ok_w:
            assert np.array_equal(hit_s, hit_w)  # the same first colliding fine point
        verdicts.append(ok_w)
    assert 5 <= sum(verdicts) <= 35  # both outcomes exercised
    assert counts["swept"] < 0.5 * counts["walk"], counts


def _degree(planner: LazyPRM, v: int) -> int:
    g, ne = planner.roadmap, planner.roadmap.ne
    return int(np.count_nonzero(g.ealive[:ne] & ((g.ea[:ne] == v) | (g.eb[:ne] == v))))


def test_an_isolated_goal_gets_nodes_around_it_and_new_edges():
    """A goal whose every edge was removed (a tight spot) is an island: the next enhancement rounds sample around
    it and join it to nodes it was never joined to, until it is back in the start's component."""
    checker, ctx, planner, ss = planar_setup(WALLS, [1, 1], [9, 9], LazyPRMOptions(initial_nodes=40), seed=2)
    g = planner.roadmap
    X = np.random.default_rng(0).uniform(0, 10, size=(40, 2))
    g.add_nodes(X)
    planner.engine.connect(np.arange(g.n))
    s, t = planner.engine.query_nodes([np.array([1.0, 1.0]), np.array([9.0, 9.0])])
    for e in np.nonzero(g.ealive[: g.ne] & ((g.ea[: g.ne] == t) | (g.eb[: g.ne] == t)))[0].tolist():
        g.remove_edge(e)  # as if every edge to the goal had collided
    assert _degree(planner, t) == 0
    assert planner.engine.island(s, t).tolist() == [t]
    seen = []

    class Seeds(NullEvents):
        def seeds(self, points, kind):
            seen.append((kind, points))

    planner.set_events(Seeds())
    planner.engine.enhance((s, t))
    assert _degree(planner, t) > 0
    near = [P for kind, P in seen if kind == "endpoint"]
    assert near and np.median(np.linalg.norm(near[0] - [9.0, 9.0], axis=1)) < 1.5
    for _ in range(5):
        if not planner.engine.island(s, t).size:
            break
        planner.engine.enhance((s, t))
    assert planner.engine.island(s, t).size == 0  # joined again
    rounds = sum(kind == "endpoint" for kind, _ in seen)
    planner.engine.enhance((s, t))
    assert sum(kind == "endpoint" for kind, _ in seen) == rounds  # no island: no endpoint nodes


def test_the_search_option_selects_astar_with_the_same_answer():
    """``planner_options.search``: ``astar`` plans the same seeded point2d query to the same path (equal-cost
    searches, no ties on random nodes); ``auto`` (the default) is A* in 2-D and 3-D, above only when compiled, else
    Dijkstra; an unknown search names the field."""
    runs = {s: plan(_p2d([1, 1], [9, 1], seed=3, planner_options={"search": s})) for s in ("dijkstra", "astar")}
    assert all(r.status == "SUCCESS" for r in runs.values())
    np.testing.assert_array_equal(runs["dijkstra"].path, runs["astar"].path)
    assert LazyPRMOptions().search == "auto"
    assert [resolve_search("auto", d) for d in (2, 3)] == ["astar", "astar"]
    from servoplan.planners.lazy_prm import kernels

    assert resolve_search("auto", 6) == ("astar" if kernels.compiled() is not None else "dijkstra")
    assert resolve_search("dijkstra", 2) == "dijkstra"
    with pytest.raises(InvalidRequest) as err:
        LazyPRMOptions.from_json({"search": "bfs"})
    assert err.value.field == "planner_options.search"
