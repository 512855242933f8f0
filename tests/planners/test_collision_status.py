"""START_STATE_IN_COLLISION / GOAL_IN_COLLISION name the colliding pairs (Lazy PRM and OMPL planners)."""

from __future__ import annotations

import numpy as np
import pytest

from servoplan.planners.api import plan
from servoplan.planners.problem import PlanRequest
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.model import load_robot

BALL = {"obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.1, "pose": {"xyz": [0.6, 0.0, 1.6]}}]}
FREE = [0.8, 0.4, -0.2, 0.0, 0.6, 0.0]


@pytest.mark.parametrize("planner", ["lazyprm", "rrtconnect"])
def test_start_and_goal_collisions_name_the_pair(planner):
    robot = load_robot("hp20d")
    base = {"robot": "hp20d", "scene": BALL, "planner": planner, "allowed_planning_time": 2.0}
    req = PlanRequest.from_json({**base, "start": [0.0] * 6, "goal": FREE})
    pairs = CollisionChecker(robot, req.scene).colliding_pairs(np.zeros(6))
    assert pairs and all(p.second == "obstacle/ball" for p in pairs)
    res = plan(req)
    assert res.status == "START_STATE_IN_COLLISION"
    assert res.message.startswith("the start configuration is in collision: ")
    for p in pairs:
        assert f"{p.first_link} vs obstacle/ball" in res.message
    res = plan(PlanRequest.from_json({**base, "start": FREE, "goal": [0.0] * 6}))
    assert res.status == "GOAL_IN_COLLISION"
    assert res.message.startswith("the goal configuration is in collision: ") and "vs obstacle/ball" in res.message


def test_self_collision_of_a_urdf_robot_names_both_links(plain_panda_urdf):
    robot = load_robot({"urdf": str(plain_panda_urdf)})
    from servoplan.robot.scene import Scene

    checker = CollisionChecker(robot, Scene.from_json({}))
    rng = np.random.default_rng(0)
    bad = next(q for q in robot.random_configurations(rng, 2000)
               if checker.colliding_pairs(q) and all(p.kind == "self" for p in checker.colliding_pairs(q)))
    good = next(q for q in robot.random_configurations(rng, 200) if checker.is_valid(q))
    p = checker.colliding_pairs(bad)[0]
    res = plan(PlanRequest.from_json({"robot": {"urdf": str(plain_panda_urdf)}, "scene": {},
                                      "start": bad.tolist(), "goal": good.tolist()}))
    assert res.status == "START_STATE_IN_COLLISION"
    assert f"{p.first_link} vs {p.second_link}" in res.message
