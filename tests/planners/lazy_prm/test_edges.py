"""Edge checks in batches (``EdgeChecking.check_edges_batch``, the final check's ``_certify_points``) against the
per-edge walk (``check_edge``), the candidate's edge neighbourhood (``near_edges``)."""

import numpy as np
import pytest
from ompl import base as ob
from ompl import geometric as og

from servoplan.planners.events import IN_COLLISION, VALID
from servoplan.planners.lazy_prm import LazyPRM, LazyPRMOptions, kernels
from servoplan.planners.ompl_bridge import make_context, path_array
from servoplan.robot.checking.planar import PlanarChecker

BOUNDS = [[0, 10], [0, 10]]
POLYS = [[[2, 0], [4, 0], [4, 8], [2, 8]], [[6, 2], [8, 2], [8, 10], [6, 10]], [[4.6, 8.6], [5.4, 8.6], [5, 9.4]]]
#: point2d with its segments sampled like an arm's (the exact segment test hidden)
SAMPLED = {"sampled_segments": True, "min_step": 0.04, "certify_step": 0.01, "swept_certify": False}
NEVER = ob.PlannerTerminationCondition(lambda: False)


@pytest.fixture(params=["compiled", "numpy"])
def kernel_mode(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Both implementations of the level points and verdict marking: the compiled kernels and the numpy fallback."""
    kernels.load()
    if request.param == "numpy":
        monkeypatch.setattr(kernels, "_JIT", None)
    return request.param


def _planner(checker: PlanarChecker, **options: object) -> LazyPRM:
    return LazyPRM(make_context(checker).si, LazyPRMOptions(**{**SAMPLED, **options}), rng=np.random.default_rng(0))


def _random_edges(planner: LazyPRM, rng: np.random.Generator, m: int) -> list[tuple[int, bool]]:
    """``m`` roadmap edges between random valid points, up to 4 long (some cross an obstacle), random walking
    directions."""
    checker_ok = planner.engine.validity.valid
    g = planner.roadmap
    out = []
    while len(out) < m:
        a = rng.uniform(0.0, 10.0, 2)
        b = np.clip(a + rng.uniform(-4.0, 4.0, 2), 0.0, 10.0)
        if not (checker_ok(a) and checker_ok(b)):
            continue
        u = g.add_nodes(np.array([a, b]))
        out.append((int(g.add_edges(u[:1], u[1:])[0]), bool(rng.random() < 0.5)))
    return out


def _edge_state(planner: LazyPRM, e: int) -> tuple[int, float, int]:
    g = planner.roadmap
    return int(g.estate[e]), float(g.estep[e]), g.verified_count(e, planner.engine.nfine(e))


@pytest.mark.parametrize("size", [30, 2, 1])
def test_a_batch_finds_the_same_first_collisions_as_the_walk_edge_by_edge(size: int, kernel_mode: str) -> None:
    """Two levels over 30 random edges: batches of ``size`` edges per level (the compiled pass) vs ``check_edge``
    per edge, on twin roadmaps. Same failed edges, same first colliding point (walking in each edge's direction),
    same verified points and steps."""
    rng = np.random.default_rng(3)
    batch, walk = _planner(PlanarChecker(BOUNDS, POLYS)), _planner(PlanarChecker(BOUNDS, POLYS))
    edges = _random_edges(batch, np.random.default_rng(5), 30)
    assert _random_edges(walk, np.random.default_rng(5), 30) == edges
    o = batch.options
    failed_any = 0
    for step in (o.step_for(0), o.step_for(2)):
        live = [(e, fw) for e, fw in edges if batch.roadmap.ealive[e]]
        got = {e: hit for i in range(0, len(live), size) for e, hit in
               batch.engine.check_edges_batch(live[i: i + size], step)}
        for e, fw in live:
            ok, hit, _ = walk.engine.check_edge(e, step, fw, NEVER)
            assert ok == (e not in got)
            if not ok:
                np.testing.assert_array_equal(got[e], hit)
                batch.roadmap.remove_edge(e)
                walk.roadmap.remove_edge(e)
                failed_any += 1
            else:
                assert _edge_state(batch, e) == _edge_state(walk, e)
        rng.shuffle(edges)
    assert 3 <= failed_any <= 27  # both outcomes exercised


def test_the_batched_final_check_gives_the_walks_verdict_on_every_edge_of_a_path(kernel_mode: str) -> None:
    """The final check of several edges in chunked batch calls vs the per-edge walk at ``certify_step``: the edges
    up to the first failing one get the same verdicts and the same first colliding point."""
    for seed in range(4):
        batch, walk = _planner(PlanarChecker(BOUNDS, POLYS)), _planner(PlanarChecker(BOUNDS, POLYS))
        edges = _random_edges(batch, np.random.default_rng(seed), 6)
        _random_edges(walk, np.random.default_rng(seed), 6)
        for e, fw in edges:  # the search's coarse level first, as on a real candidate
            batch.engine.check_edges_batch([(e, fw)], batch.options.initial_step)
            walk.engine.check_edges_batch([(e, fw)], walk.options.initial_step)
        todo = [(e, fw) for e, fw in edges if batch.roadmap.ealive[e] and batch.roadmap.estate[e] != IN_COLLISION]
        failed, stopped = batch.engine.certify_edges(todo, NEVER)
        assert not stopped
        got = dict(failed)
        for e, fw in todo:
            ok, hit, _ = walk.engine.check_edge(e, batch.options.certify_step, fw, NEVER)
            if not ok:
                np.testing.assert_array_equal(got[e], hit)
                break  # the batch stops after the call that found a collision: later edges may be unchecked
            assert e not in got and batch.roadmap.estate[e] == VALID
            assert _edge_state(batch, e) == _edge_state(walk, e)


def test_near_edges_are_one_hop_off_the_path_most_promising_first() -> None:
    checker = PlanarChecker(BOUNDS, POLYS)
    planner = _planner(checker, initial_nodes=80, edge_neighbourhood=12)
    eng, g = planner.engine, planner.roadmap
    s, t = eng.query_roadmap(np.array([1.0, 1.0]), np.array([9.0, 9.0]))
    path, _ = eng.search(s, t, NEVER)
    assert path is not None
    pedges = eng.path_edges(path)
    near = eng.near_edges(path, pedges, t, 0.32)
    assert len(near) == planner.options.edge_neighbourhood == 12
    on = set(path)
    own = {e for e, _ in pedges}
    f = []
    for e, fw in near:
        assert e not in own and g.ealive[e]
        a, b = (int(g.ea[e]), int(g.eb[e])) if fw else (int(g.eb[e]), int(g.ea[e]))
        assert a in on  # walked away from the path
        f.append(eng.last_dist[a] + g.ecost[e] + float(np.linalg.norm(g.Q[b] - g.Q[t])))
    assert f == sorted(f)
    assert eng.near_edges(path, pedges, t, 0.32) == near  # a rule, not a timing: seeded runs do the same work


def test_a_small_first_roadmap_still_finds_the_narrow_passage() -> None:
    """The default 100-node roadmap with k = 10 through a 0.3-wide gap in a wall: enhancement grows it where the
    search fails; the path passes the exact segment test."""
    wall = [[[4.8, 0.0], [5.2, 0.0], [5.2, 4.85], [4.8, 4.85]], [[4.8, 5.15], [5.2, 5.15], [5.2, 10.0], [4.8, 10.0]]]
    solved_with_enhancement = 0
    for seed in range(3):
        checker = PlanarChecker(BOUNDS, wall)
        ctx = make_context(checker)
        planner = LazyPRM(ctx.si, LazyPRMOptions(), rng=np.random.default_rng(seed))
        planner.set_vertex_seeds(checker.obstacle_vertices())
        assert planner.options.initial_nodes == 100 and planner.options.max_nearest_neighbors == 10
        ss = og.SimpleSetup(ctx.si)
        ss.setPlanner(planner)
        ss.setStartAndGoalStates(ctx.state([1.0, 8.0]), ctx.state([9.0, 2.0]))
        assert ss.solve(10.0).getStatus() == ob.PlannerStatus.PlannerStatusType.EXACT_SOLUTION
        P = path_array(ss.getSolutionPath(), 2)
        assert all(checker.check_motion(P[i], P[i + 1]) for i in range(len(P) - 1))
        solved_with_enhancement += planner.stats.enhancements > 0
    assert solved_with_enhancement >= 1  # the first roadmap alone does not always find the gap
