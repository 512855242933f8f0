"""PlanRequest validation: every bad field is named; PlanResult JSON."""

import math

import numpy as np
import pytest

from servoplan.contract.errors import InvalidRequest, InvalidRobot, ServoplanError
from servoplan.planners.problem import STATUSES, PlanRequest, PlanResult

ARM = {"robot": "hp20d", "scene": {"obstacles": [{"name": "b", "shape": "box", "size": [0.2, 0.2, 0.2],
                                                 "pose": {"xyz": [1.0, 0.0, 0.5]}}]},
       "start": [0, 0, 0, 0, 0, 0], "goal": [0.5, 0.2, 0, 0, 0, 0]}
P2D = {"robot": "point2d", "bounds": [[0, 10], [0, 10]], "scene": {"polygons": [[[2, 2], [4, 2], [3, 4]]]},
       "start": [1, 1], "goal": [9, 9]}


def field_of(data):
    with pytest.raises(ServoplanError) as err:
        PlanRequest.from_json(data)
    return err.value.field


def test_valid_requests():
    r = PlanRequest.from_json({**ARM, "planner": "RRTConnect", "allowed_planning_time": 2, "seed": 3})
    assert r.planner == "rrtconnect" and r.seed == 3 and r.allowed_planning_time == 2.0 and not r.planar
    assert r.start.shape == (6,) and r.goal is not None
    p = PlanRequest.from_json(P2D)
    assert p.planar and p.planner == "lazyprm" and p.bounds.shape == (2, 2)
    q = PlanRequest.from_json({**ARM, "planner_options": {"initial_nodes": 100, "vertex_seeds": False}})
    assert q.planner_options == {"initial_nodes": 100, "vertex_seeds": False}
    g = PlanRequest.from_json({**{k: v for k, v in ARM.items() if k != "goal"},
                               "goal_pose": {"link": "tool0", "xyz": [1, 0, 1], "rpy": [0, 0, 0]}})
    assert g.goal is None and g.goal_pose.T.shape == (4, 4)


@pytest.mark.parametrize(
    "patch, field",
    [
        ({"colour": "red"}, "colour"),
        ({"start": [0, 0, 0]}, "start"),
        ({"goal": [0, 0, math.nan, 0, 0, 0]}, "goal"),
        ({"goal": [0, 0, 0, 0, 0, 99]}, "goal[5]"),
        ({"planner": "magic"}, "planner"),
        ({"allowed_planning_time": 0}, "allowed_planning_time"),
        ({"allowed_planning_time": "5"}, "allowed_planning_time"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"planner_options": {"initial_nodes": 0}}, "planner_options.initial_nodes"),
        ({"planner_options": {"bogus": 1}}, "planner_options.bogus"),
        ({"planner_options": 3}, "planner_options"),
        ({"simplify": "yes"}, "simplify"),
        ({"goal_pose": {"xyz": [1, 0, 1]}}, "goal_pose"),
        ({"bounds": [[0, 1]]}, "bounds"),
        ({"scene": {"obstacles": [{"name": "b", "shape": "box"}]}}, "scene.obstacles[0]"),
    ],
)
def test_bad_arm_fields_are_named(patch, field):
    assert field_of({**ARM, **patch}).startswith(field)


def test_goal_and_robot_errors():
    no_goal = {k: v for k, v in ARM.items() if k != "goal"}
    assert field_of(no_goal) == "goal"
    assert field_of({k: v for k, v in ARM.items() if k != "start"}) == "start"
    assert field_of({**no_goal, "goal_pose": {"link": "nope", "xyz": [1, 0, 1]}}) == "goal_pose.link"
    assert field_of({**no_goal, "goal_pose": {"xyz": [1, 0], "rpy": [0, 0, 0]}}) == "goal_pose.xyz"
    assert field_of({**no_goal, "goal_pose": {"xyz": [1, 0, 1], "extra": 1}}) == "goal_pose.extra"
    with pytest.raises(InvalidRobot):
        PlanRequest.from_json({**ARM, "robot": "r2d2"})
    assert field_of({**ARM, "robot": {"urdf": "/nonexistent.urdf"}}).startswith("robot")
    with pytest.raises(InvalidRequest):
        PlanRequest.from_json([1, 2])


@pytest.mark.parametrize(
    "patch, field",
    [
        ({"bounds": None}, "bounds"),
        ({"bounds": [[0, 10], [5, 1]]}, "bounds[1]"),
        ({"start": [11, 1]}, "start[0]"),
        ({"goal": [1, 1, 1]}, "goal"),
        ({"scene": {"polygons": [[[0, 0], [0, 1], [1, 0]]]}}, "scene.polygons[0]"),
        ({"scene": {"polygons": [[[0, 0], [1, 0]]]}}, "scene.polygons[0]"),
        ({"goal_pose": {"xyz": [1, 1, 1]}}, "goal_pose"),
    ],
)
def test_bad_planar_fields_are_named(patch, field):
    assert field_of({**P2D, **patch}).startswith(field)


def test_result_json():
    res = PlanResult("SUCCESS", "", np.array([[0.0, 1.0], [2.0, 3.0]]), {"planner": "lazyprm", "n": np.int64(3)})
    out = res.to_json()
    assert out["path"] == [[0.0, 1.0], [2.0, 3.0]] and out["stats"]["n"] == 3 and isinstance(out["stats"]["n"], int)
    assert PlanResult("TIMED_OUT").to_json()["path"] == []
    assert "NO_IK_SOLUTION" in STATUSES and len(STATUSES) == 9
