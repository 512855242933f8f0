"""The engine's check steps as the paper runs them on point2d (``sampled_segments``: edges checked at the step stored
per edge from f_ss(n), then the final check at the minimum step), and the searched path's node count
(``raw_path_nodes``) against the returned one."""

import numpy as np
import pytest
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from servoplan.contract.problem import PlanResultModel
from servoplan.planners.api import plan
from servoplan.planners.events import VALID
from servoplan.planners.lazy_prm import LazyPRM, LazyPRMOptions
from servoplan.planners.ompl_bridge import make_context, path_array
from servoplan.planners.problem import PlanRequest
from servoplan.robot.checking.planar import PlanarChecker

ou.setLogLevel(ou.LOG_WARN)
_PS = ob.PlannerStatus.PlannerStatusType
BOUNDS = [[0, 10], [0, 10]]
#: an obstacle away from the segment used below (point2d without polygons would need no checks at all)
FAR = [[[6.0, 6.0], [8.0, 6.0], [8.0, 8.0], [6.0, 8.0]]]
PAPER = {"sampled_segments": True, "min_step": 0.01, "certify_step": 0.01, "swept_certify": False, "shortcut": False,
         "pull": False, "node_neighbourhood": 0}


def _one_edge(options: LazyPRMOptions, a: list[float], b: list[float]) -> tuple[PlanarChecker, LazyPRM,
                                                                               og.SimpleSetup, int]:
    """A planner whose roadmap is the single edge a -> b (the query's start and goal), and that edge's id."""
    checker = PlanarChecker(BOUNDS, FAR)
    ctx = make_context(checker)
    planner = LazyPRM(ctx.si, options, rng=np.random.default_rng(0))
    g = planner.roadmap
    u = g.add_nodes(np.array([a, b], dtype=float))
    e = int(g.add_edges(u[:1], u[1:])[0])
    ss = og.SimpleSetup(ctx.si)
    ss.setPlanner(planner)
    ss.setStartAndGoalStates(ctx.state(a), ctx.state(b))
    return checker, planner, ss, e


def _spy(planner: LazyPRM, checker: PlanarChecker) -> list[tuple[str, float, int]]:
    """Record (stage, step, points the checker evaluated) for every edge-check batch and every final check."""
    eng = planner.engine
    calls: list[tuple[str, float, int]] = []
    batch, certify = eng.check_edges_batch, eng.certify_edge

    def spy_batch(todo, step):
        c0 = checker.counters.configs
        out = batch(todo, step)
        if todo:
            calls.append(("search", step, checker.counters.configs - c0))
        return out

    def spy_certify(e, forward, ptc):
        c0 = checker.counters.configs
        out = certify(e, forward, ptc)
        calls.append(("final", planner.options.certify_step, checker.counters.configs - c0))
        return out

    eng.check_edges_batch, eng.certify_edge = spy_batch, spy_certify
    return calls


def test_paper_mode_checks_at_the_stored_variable_step_then_the_final_check_at_the_minimum_step() -> None:
    a, b = [1.0, 1.0], [4.37, 1.0]  # a 3.37-long edge: N = 337 intervals of 0.01
    o = LazyPRMOptions(**PAPER)
    checker, planner, ss, e = _one_edge(o, a, b)
    calls = _spy(planner, checker)
    motions0 = checker.counters.motions
    assert ss.solve(5.0).getStatus() == _PS.EXACT_SOLUTION
    N = planner.engine.nfine(e)
    assert N == 337
    k = int(o.initial_step / (3.37 / N) + 1e-9)  # f_ss(0) = 0.32 -> every 32nd fine point
    coarse = len(range(k, N, k))
    # the first candidate (n = 0) is checked at f_ss(0) only, the accepted path then at the minimum step
    assert calls == [("search", o.step_for(0), coarse), ("final", o.min_step, N - 1 - coarse)]
    info = planner.edge_info(0, 1)
    assert info["state"] == VALID and info["points_checked"] == N - 1 and info["step"] == pytest.approx(3.37 / N)
    assert checker.counters.motions == motions0  # no exact segment test: every check is a sampled point
    # the stored step between the two: the edge records f_ss(0)'s spacing until the final check refines it
    checker2, planner2, _, e2 = _one_edge(o, a, b)
    planner2.engine.check_edges_batch([(e2, True)], o.step_for(0))
    assert planner2.edge_info(0, 1)["step"] == pytest.approx(k * 3.37 / N)
    assert planner2.edge_info(0, 1)["points_checked"] == coarse


def test_fixed_step_ablation_checks_every_point_at_the_minimum_step_during_the_search() -> None:
    o = LazyPRMOptions(variable_step=False, **PAPER)
    checker, planner, ss, e = _one_edge(o, [1.0, 1.0], [4.37, 1.0])
    calls = _spy(planner, checker)
    assert ss.solve(5.0).getStatus() == _PS.EXACT_SOLUTION
    N = planner.engine.nfine(e)
    assert calls == [("search", o.min_step, N - 1), ("final", o.min_step, 0)]  # nothing left for the final check


def test_exact_mode_tests_the_segment_exactly_instead() -> None:
    checker, planner, ss, _ = _one_edge(LazyPRMOptions(), [1.0, 1.0], [4.37, 1.0])
    configs0, motions0 = checker.counters.configs, checker.counters.motions
    assert ss.solve(5.0).getStatus() == _PS.EXACT_SOLUTION
    assert checker.counters.motions - motions0 >= 1
    assert checker.counters.configs - configs0 <= 2  # the start and goal themselves, no sampled segment point


def test_paper_mode_variable_step_checks_fewer_points_than_fixed_on_the_same_seeds() -> None:
    """Over whole queries on a map with obstacles: the coarse levels reject colliding edges cheaply."""
    polys = [[[2, 0], [4, 0], [4, 8], [2, 8]], [[6, 2], [8, 2], [8, 10], [6, 10]]]
    totals = {}
    for variable in (True, False):
        total = 0
        for seed in range(4):
            checker = PlanarChecker(BOUNDS, polys)
            ctx = make_context(checker)
            # (k = 15 pinned: paper mode certifies at sampled 0.01 points, and k = 10's roadmap on seed 0 has a
            # segment clipping a polygon corner by ~6e-3 between two of them, which the exact check_motion rejects)
            planner = LazyPRM(ctx.si, LazyPRMOptions(initial_nodes=60, max_nearest_neighbors=15, variable_step=variable,
                                                     **PAPER),
                              rng=np.random.default_rng(seed))
            planner.set_vertex_seeds(checker.obstacle_vertices())
            ss = og.SimpleSetup(ctx.si)
            ss.setPlanner(planner)
            ss.setStartAndGoalStates(ctx.state([1.0, 1.0]), ctx.state([9.0, 9.0]))
            assert ss.solve(10.0).getStatus() == _PS.EXACT_SOLUTION
            P = path_array(ss.getSolutionPath(), 2)
            assert all(checker.check_motion(P[i], P[i + 1], 0.01) for i in range(len(P) - 1))
            total += planner.stats.collision_checks
        totals[variable] = total
    assert totals[True] < 0.7 * totals[False]


def _searched_paths(planner: LazyPRM) -> list[list[int]]:
    """Every path the graph search returned (``None`` results skipped), in order."""
    eng = planner.engine
    found: list[list[int]] = []
    search = eng.search

    def spy(s, t, ptc):
        path, stopped = search(s, t, ptc)
        if path is not None:
            found.append(list(path))
        return path, stopped

    eng.search = spy
    return found


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_raw_path_nodes_is_the_searched_paths_count_and_at_least_the_returned_one(mode: str) -> None:
    polys = [[[2, 0], [4, 0], [4, 8], [2, 8]], [[6, 2], [8, 2], [8, 10], [6, 10]]]
    shortened = 0
    for seed in range(4):
        checker = PlanarChecker(BOUNDS, polys)
        ctx = make_context(checker)
        # (the Python steps' searches, which the spy sees: the compiled lanes search in compiled code)
        opts = LazyPRMOptions(initial_nodes=150, compiled_lane=False,
                              **({**PAPER, "shortcut": True} if mode == "paper" else {}))
        planner = LazyPRM(ctx.si, opts, rng=np.random.default_rng(seed))
        planner.set_vertex_seeds(checker.obstacle_vertices())
        found = _searched_paths(planner)
        ss = og.SimpleSetup(ctx.si)
        ss.setPlanner(planner)
        ss.setStartAndGoalStates(ctx.state([1.0, 1.0]), ctx.state([9.0, 9.0]))
        assert ss.solve(10.0).getStatus() == _PS.EXACT_SOLUTION
        raw = planner.stats.extra["raw_path_nodes"]
        returned = path_array(ss.getSolutionPath(), 2).shape[0]
        assert raw == len(found[-1])  # the last search's path is the accepted candidate
        assert raw >= returned
        shortened += raw > returned
    assert shortened > 0  # the shortcut did remove nodes somewhere (the comparison can fail)


def test_raw_path_nodes_reaches_the_plan_result_and_its_contract_model() -> None:
    data = {"robot": "point2d", "bounds": BOUNDS, "scene": {"polygons": [[[2, 0], [4, 0], [4, 8], [2, 8]]]},
            "start": [1.0, 1.0], "goal": [9.0, 1.0], "planner": "lazyprm", "seed": 3,
            "planner_options": {"initial_nodes": 100}}
    result = plan(PlanRequest.from_json(data)).to_json()
    assert result["status"] == "SUCCESS"
    stats = result["stats"]
    assert stats["raw_path_nodes"] >= stats["path_nodes"] == len(result["path"])
    model = PlanResultModel.model_validate(result)
    assert model.stats.raw_path_nodes == stats["raw_path_nodes"]
    with pytest.raises(ValueError, match="raw_path_nodes"):
        PlanResultModel.model_validate({**result, "stats": {**stats, "raw_path_nodes": -1}})
    # OMPL's planners have no searched path of their own: the field is absent, not guessed
    other_data = {k: v for k, v in data.items() if k != "planner_options"}
    other = plan(PlanRequest.from_json({**other_data, "planner": "rrtconnect"})).to_json()
    assert other["status"] == "SUCCESS" and "raw_path_nodes" not in other["stats"]


def test_the_paper_mode_and_enhancement_switches_are_strict_json_booleans() -> None:
    from servoplan.contract.errors import InvalidRequest
    from servoplan.planners.registry import parse_lazy_options

    assert parse_lazy_options({"sampled_segments": True, "enhance": False}).sampled_segments is True
    for key in ("sampled_segments", "enhance"):
        with pytest.raises(InvalidRequest) as err:
            parse_lazy_options({key: 1})
        assert err.value.field == f"planner_options.{key}"
