"""Every registered planner through OMPL's PlannerTest shape: solve -> clear -> solve -> solve; stop at once."""

import numpy as np
import pytest
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from servoplan.contract.errors import InvalidRequest
from servoplan.planners import registry
from servoplan.planners.lazy_prm import LazyPRM, LazyPRMOptions
from servoplan.planners.ompl_bridge import make_context, path_array
from servoplan.robot.checking.planar import PlanarChecker

ou.setLogLevel(ou.LOG_ERROR)
WALLS = [[[2, 0], [4, 0], [4, 7], [2, 7]], [[6, 3], [8, 3], [8, 10], [6, 10]]]
PS = ob.PlannerStatus.PlannerStatusType


def test_available_names_and_unknown_name():
    names = registry.available()
    assert names[0] == "lazyprm"
    assert {"lazyprm_plain", "rrtconnect", "prm", "prmstar", "rrtstar", "bitstar", "kpiece1", "fmt"} <= set(names)
    assert "lazyprmstar" not in names  # not in this OMPL wheel
    ctx = make_context(PlanarChecker([[0, 10], [0, 10]], WALLS))
    with pytest.raises(InvalidRequest) as err:
        registry.make_planner("nope", ctx.si)
    assert err.value.field == "planner"
    with pytest.raises(InvalidRequest) as err:
        registry.make_planner("rrtconnect", ctx.si, {"no_such_param": 1})
    assert err.value.field == "planner_options.no_such_param"
    p = registry.make_planner("rrtconnect", ctx.si, {"range": 0.5})
    assert p.getRange() == 0.5
    plain = registry.make_planner("lazyprm_plain", ctx.si)
    assert isinstance(plain, LazyPRM) and not plain.options.variable_step and not plain.options.vertex_seeds
    # Bohlin-Kavraki checks every edge at the contract's 0.01 whatever our own search floor is
    assert plain.options.min_step == plain.options.certify_step == 0.01 < LazyPRMOptions().min_step


@pytest.mark.parametrize("name", registry.available())
def test_planner_contract(name):
    checker = PlanarChecker([[0, 10], [0, 10]], WALLS)
    ctx = make_context(checker)
    planner = registry.make_planner(name, ctx.si, rng=np.random.default_rng(0))
    ss = og.SimpleSetup(ctx.si)
    ss.setPlanner(planner)
    ss.setStartAndGoalStates(ctx.state([1, 1]), ctx.state([9, 9]))
    info = registry.info(name)
    budget = 0.3 if info.optimizing else 1.0

    def solve_once():
        ptc = ob.timedPlannerTerminationCondition(budget)
        status = ss.solve(ptc)
        if name in ("fmt", "bfmt") and status.getStatus() == PS.INVALID_START:
            return False  # single-shot planners: a second solve without clear() is refused
        assert status.getStatus() in (PS.EXACT_SOLUTION, PS.APPROXIMATE_SOLUTION, PS.TIMEOUT)
        if status.getStatus() == PS.EXACT_SOLUTION:
            P = path_array(ss.getSolutionPath(), 2)
            assert P[0] == pytest.approx([1, 1]) and P[-1] == pytest.approx([9, 9])
            assert all(checker.check_motion(P[i], P[i + 1]) for i in range(len(P) - 1))
            return True
        return False

    solved = [solve_once()]
    ss.clear()
    solved.append(solve_once())
    solved.append(solve_once())
    if info.lazy or name in ("rrtconnect", "prm", "rrt", "bitstar"):
        assert all(solved), solved
    # an always-true termination condition: a timeout status, not a crash (C++ ptc for multi-threaded ones)
    ss.clear()
    stop_now = ob.PlannerTerminationCondition(lambda: True) if info.python_ptc else \
        ob.timedPlannerTerminationCondition(0.0)
    status = ss.solve(stop_now)
    assert status.getStatus() in (PS.TIMEOUT, PS.APPROXIMATE_SOLUTION, PS.EXACT_SOLUTION)
    if info.lazy:
        assert status.getStatus() == PS.TIMEOUT
    pd = ob.PlannerData(ctx.si)
    planner.getPlannerData(pd)


def test_lazy_options_from_json_are_parsed_once_and_keep_types_apart():
    """Equal JSON option objects give the same (frozen) options object; a value's type is part of the key, so
    ``1`` is not taken for ``true`` (nor ``30.0`` for ``30``) and each still fails validation naming its field."""
    from servoplan.planners.registry import lazy_options

    a = lazy_options("lazyprm", {"initial_nodes": 30, "shortcut": True})
    assert lazy_options("lazyprm", {"shortcut": True, "initial_nodes": 30}) is a
    assert lazy_options("lazyprm_plain", {"initial_nodes": 30, "shortcut": True}) is not a
    assert not lazy_options("lazyprm_plain", {"initial_nodes": 30}).variable_step
    for bad, field in (({"shortcut": 1}, "shortcut"), ({"initial_nodes": 30.0}, "initial_nodes"),
                       ({"initial_nodes": True}, "initial_nodes")):
        with pytest.raises(InvalidRequest) as err:
            lazy_options("lazyprm", bad)
        assert err.value.field == f"planner_options.{field}"
    w = lazy_options("lazyprm", {"heuristic": "weighted", "joint_weights": [1, 2]})  # a list: parsed as usual
    assert w.joint_weights == (1.0, 2.0)
