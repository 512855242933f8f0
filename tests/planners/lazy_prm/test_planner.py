"""``LazyPRM(si)`` as a plain OMPL planner on a user's own space (``og.SimpleSetup``, a Python validity function):
it solves, its paths pass OMPL's own motion check, it sizes itself from the space, it spends no more validity calls
than RRTConnect on a free problem, and it keeps its roadmap for a new goal."""

from __future__ import annotations

import numpy as np
import pytest
from ompl import geometric as og

from servoplan.bench.ompl_user import space_information, user_map
from servoplan.planners.api import seed_ompl
from servoplan.planners.lazy_prm import LazyPRM, LazyPRMOptions


def _setup(si, start, goal):
    ss = og.SimpleSetup(si)
    a, b = si.allocState(), si.allocState()
    for i, v in enumerate(start):
        a[i] = v
    for i, v in enumerate(goal):
        b[i] = v
    ss.setStartAndGoalStates(a, b)
    return ss


def _check_motion_ok(si, path) -> bool:
    states = path.getStates()
    return all(si.checkMotion(u, v) for u, v in zip(states[:-1], states[1:], strict=True))


@pytest.mark.parametrize("name", ["wall2d", "wall3d"])
def test_lazy_prm_solves_the_wall_with_a_gap_in_a_user_simple_setup(name):
    m = user_map(name)
    si, counter = space_information(m)
    for seed in range(3):
        ss = _setup(si, m.start, m.goal)
        planner = LazyPRM(si, rng=np.random.default_rng(seed))
        ss.setPlanner(planner)
        assert ss.solve(5.0) and ss.haveExactSolutionPath()
        path = ss.getSolutionPath()
        P = np.array([[s[i] for i in range(m.dim)] for s in path.getStates()])
        assert np.allclose(P[0], m.start) and np.allclose(P[-1], m.goal) and len(P) > 2
        assert all(m.valid(tuple(q)) for q in P.tolist())
        assert all(abs(q[0]) > 0.05 or abs(q[1]) <= 0.25 for q in P.tolist())
        assert _check_motion_ok(si, path)  # certified at the points OMPL's motion validator checks
        assert not planner.stats.direct


def test_a_user_space_sizes_the_planner_and_its_certificate_names_the_resolution():
    si, _ = space_information(user_map("wall2d"))
    planner = LazyPRM(si)
    o = planner.options
    lvs = si.getStateSpace().getLongestValidSegmentLength()
    assert o == LazyPRMOptions.for_space(2, si.getStateSpace().getMaximumExtent(), lvs)
    assert o.certify_step == pytest.approx(lvs) and o.initial_nodes == 50 and o.max_nearest_neighbors == 6
    assert planner.certificate == {"exact": False, "resolution": pytest.approx(lvs), "norm": "l2", "swept": False,
                                   "continuous": False}
    si3, _ = space_information(user_map("wall3d"))
    assert LazyPRM(si3).options.initial_nodes == 150
    explicit = LazyPRM(si, LazyPRMOptions(initial_nodes=20))  # given options are used as given
    assert explicit.options.initial_nodes == 20 and explicit.options.certify_step == 0.002


def test_on_a_free_problem_it_spends_no_more_validity_calls_than_rrtconnect():
    """OMPL's geo_env.py problem (without its 1 ms sleep) with a counting validity function, seeded (the Lazy PRM's
    count is exact; RRTConnect's cannot go below ~51 here: its tree edges join start to goal, >= 1.41 long, checked
    every 0.028)."""
    m = user_map("free2d")
    calls = {}
    for name in ("lazyprm", "rrtconnect"):
        si, counter = space_information(m, sleep=0.0)
        seed_ompl(7)
        ss = _setup(si, m.start, m.goal)
        planner = LazyPRM(si, rng=np.random.default_rng(7)) if name == "lazyprm" else og.RRTConnect(si)
        ss.setPlanner(planner)
        assert ss.solve(5.0)
        calls[name] = counter.calls
        assert _check_motion_ok(si, ss.getSolutionPath())
        if name == "lazyprm":
            assert planner.stats.direct and planner.stats.nodes == 2  # no roadmap was built
    # start + goal + the 49 interior points of OMPL's own 50-segment discretisation of the direct motion
    assert calls["lazyprm"] == 51
    assert calls["lazyprm"] <= calls["rrtconnect"], calls


def test_a_new_goal_on_the_kept_roadmap_reuses_it_and_costs_fewer_calls():
    m = user_map("boxes2d")
    si, counter = space_information(m)
    ss = _setup(si, m.start, m.goal)
    planner = LazyPRM(si, rng=np.random.default_rng(3))
    ss.setPlanner(planner)
    c0 = counter.calls
    assert ss.solve(5.0)
    cold = counter.calls - c0
    ss.getProblemDefinition().clearSolutionPaths()
    ss = _setup(si, m.start, m.goal2)
    ss.setPlanner(planner)
    planner.clearQuery()
    c1 = counter.calls
    assert ss.solve(5.0) and _check_motion_ok(si, ss.getSolutionPath())
    assert planner.stats.reused_roadmap and counter.calls - c1 < cold
