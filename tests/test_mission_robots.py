"""Missions on other robots: the camera mount in the mission file, the UR5 and Panda defaults, URDF robots."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from servoplan.errors import InvalidRequest
from servoplan.mission import MissionRequest, run_mission
from servoplan.planners.problem import PlanRequest
from servoplan.robot.model import DEFAULT_CAMERA_MOUNTS, CameraMount, load_robot, ur5_paths

SCENE = {
    "obstacles": [
        {"name": "table", "shape": "box", "size": [0.4, 0.6, 0.05], "pose": {"xyz": [0.5, 0.0, -0.025]}},
        {"name": "post", "shape": "box", "size": [0.05, 0.05, 0.5], "pose": {"xyz": [0.3, 0.35, 0.25]}},
    ],
    "target": {"size": [0.30, 0.20, 0.12], "pose": {"xyz": [0.5, 0.0, 0.06], "rpy": [0, 0, 0.3]}},
}
UR5_MISSION = {
    "robot": "ur5", "scene": SCENE, "start": [1.5, -1.6, 1.6, -1.6, -1.57, 0.0], "desired": {"height": 0.4},
    "features": "truth", "max_iterations": 600, "seed": 3, "planner": "lazyprm", "allowed_planning_time": 5.0,
    # the UR5's wrist_2_link / ee_link pair stays 2 cm apart at every configuration: below the default 3 cm
    "view": {"min_clearance": 0.01},
}


def test_mission_robot_gets_its_default_camera():
    req = MissionRequest.from_json(copy.deepcopy(UR5_MISSION))
    assert req.robot.camera_mount == DEFAULT_CAMERA_MOUNTS["ur5"]
    panda = MissionRequest.from_json({**copy.deepcopy(UR5_MISSION), "robot": "panda",
                                      "start": [-1.2, -0.3, 0.0, -2.2, 0.0, 1.9, 0.8]})
    assert panda.robot.camera_mount.parent == "panda_hand"


def test_mission_camera_mount_is_validated_and_used():
    mount = {"parent": "wrist_3_link", "xyz": [0.0, 0.05, 0.1], "rpy": [0.0, 0.0, 0.0]}
    req = MissionRequest.from_json({**copy.deepcopy(UR5_MISSION), "camera_mount": mount})
    assert req.robot.camera_mount == CameraMount(**mount)
    with pytest.raises(InvalidRequest) as e:
        MissionRequest.from_json({**copy.deepcopy(UR5_MISSION), "camera_mount": {"parent": "tool0"}})
    assert e.value.field == "camera_mount.xyz"
    urdf, srdf, _ = ur5_paths()
    with pytest.raises(InvalidRequest) as e:
        MissionRequest.from_json({**copy.deepcopy(UR5_MISSION), "robot": {"urdf": str(urdf), "srdf": str(srdf)}})
    assert e.value.field == "camera_mount"


def test_plan_requests_carry_the_camera_body():
    base = {"robot": "ur5", "scene": {}, "start": [0.0, -1.2, 1.2, 0.0, 0.0, 0.0], "goal": [0.5, -1.2, 1.2, 0, 0, 0]}
    plain = PlanRequest.from_json(base)
    mounted = PlanRequest.from_json({**base, "camera_mount": DEFAULT_CAMERA_MOUNTS["ur5"].model_dump()})
    assert plain.robot is load_robot("ur5") and mounted.robot.camera_mount == DEFAULT_CAMERA_MOUNTS["ur5"]
    assert plain.robot_key != mounted.robot_key  # roadmaps are not shared between the two geometries
    with pytest.raises(InvalidRequest) as e:
        PlanRequest.from_json({**base, "camera_mount": {"parent": "nowhere", "xyz": [0, 0, 0]}})
    assert e.value.field == "camera_mount.parent"


def test_ur5_mission_with_its_default_camera_converges():
    res = run_mission(copy.deepcopy(UR5_MISSION))
    assert res.status == "CONVERGED", res.message
    body = res.to_json()
    assert body["final_error_px"] < 1.0
    assert [s["name"] for s in body["stages"]][:3] == ["plan", "execute", "servo"]
    assert np.isfinite(res.final).all()
