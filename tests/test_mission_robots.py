"""Missions on other robots: the camera mount in the mission file, the UR5 and Panda defaults, URDF robots."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from servoplan.contract.errors import InvalidRequest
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


PANDA_START = [-1.2, -0.3, 0.0, -2.2, 0.0, 1.9, 0.8]


def test_plain_panda_urdf_plans_servos_and_completes_a_mission(plain_panda_urdf):
    """The Panda as a plain URDF (fingers fixed, no SRDF): its SRDF is generated, the camera is mounted on
    ``panda_hand`` by the request, and planning, servoing and a whole mission work."""
    from servoplan.planners.api import plan
    from servoplan.vision.servo import CONVERGED, run_servo

    robot_spec = {"urdf": plain_panda_urdf.name}
    base = plain_panda_urdf.parent
    mount = DEFAULT_CAMERA_MOUNTS["panda"].model_dump()
    res = plan(PlanRequest.from_json({"robot": robot_spec, "scene": SCENE, "start": PANDA_START,
                                      "goal": [-0.4, -0.3, 0.3, -1.7, 0.1, 1.4, 0.5], "camera_mount": mount,
                                      "seed": 1}, base_dir=base))
    assert res.status == "SUCCESS", res.message
    mission = {**copy.deepcopy(UR5_MISSION), "robot": robot_spec, "camera_mount": mount, "start": PANDA_START}
    result = run_mission(mission, base_dir=base)
    assert result.status == "CONVERGED", result.message
    assert result.to_json()["final_error_px"] < 1.0
    req = MissionRequest.from_json(mission, base_dir=base)
    assert req.robot.srdf_generated and req.robot.camera_mount.parent == "panda_hand"
    # and a servo on its own, from a view beside the reference, in the real image pipeline (SIFT + tracking)
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.kinematics import ik, view_pose
    from servoplan.robot.scene import matrix_from_xyz_rpy

    T = view_pose(req.scene.target, 0.5) @ matrix_from_xyz_rpy([0.03, -0.02, 0.0], [0.04, -0.03, 0.12])
    start = ik(req.robot, T, req.robot.camera_frame, rng=np.random.default_rng(0),
               is_valid=CollisionChecker(req.robot, req.scene).is_valid)
    assert start.success
    servo = {"robot": robot_spec, "camera_mount": mount, "scene": SCENE, "start": [float(v) for v in start.q],
             "desired": {"height": 0.4}, "features": "track", "max_iterations": 500, "seed": 2}
    from servoplan.vision.servo import ServoRequest

    out = run_servo(ServoRequest.from_json(servo, base_dir=base))
    assert out.status == CONVERGED and out.final_error_px < 1.0, out.message
