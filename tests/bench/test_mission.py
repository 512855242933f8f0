"""The mission bench's generator: user-style scenes, drawn once per seed (never redrawn), and its outcome rules."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from servoplan.bench.mission import PROFILES, classify, random_mission, random_scene, write_hexplate
from servoplan.mission import MissionResult, Stage
from servoplan.robot.scene import Scene


@pytest.fixture(scope="module")
def mesh_path(tmp_path_factory):
    return str(write_hexplate(tmp_path_factory.mktemp("meshes") / "hexplate.obj"))


def _draw(n: int, seed: int, mesh_path: str) -> list[dict]:
    return [random_mission(i, seed, "truth", i % 4 == 3, 600, "hp20d", i % 3 == 0, mesh_path) for i in range(n)]


def test_same_seed_same_missions_and_one_draw_each(mesh_path):
    a = _draw(12, 77, mesh_path)
    assert len(a) == 12
    assert json.dumps(a, sort_keys=True) == json.dumps(_draw(12, 77, mesh_path), sort_keys=True)
    assert json.dumps(a, sort_keys=True) != json.dumps(_draw(12, 78, mesh_path), sort_keys=True)
    # never redrawn: the scene is the first one the mission's own generator gives, whatever its reachability
    for i, data in enumerate(a):
        rng = np.random.default_rng(77 + i)
        height = float(rng.uniform(*PROFILES["hp20d"]["height"]))
        scene, _, _ = random_scene(rng, "hp20d", i % 3 == 0, mesh_path, height)
        assert data["scene"] == scene.to_json()
        assert data["desired"]["height"] == height


def test_scenes_are_built_the_way_users_build_them(mesh_path):
    missions = _draw(30, 2022, mesh_path)
    yaws, tilts = [], []
    for i, data in enumerate(missions):
        scene = Scene.from_json(data["scene"])
        assert scene.floor is None
        names = [ob.name for ob in scene.obstacles]
        floor_box = scene.obstacles[names.index("floor_box")]
        top = floor_box.pose.xyz[2] + floor_box.size[2] / 2
        assert -0.05 <= top <= -0.01  # a few cm under the base
        assert any(n.startswith("crate_") for n in names) and "table" in names
        assert ("mesh_plate" in names) == (i % 3 == 0)
        assert ("disturbance" in data) == (i % 4 == 3)
        rpy = scene.target.pose.rpy
        assert max(abs(rpy[0]), abs(rpy[1])) <= math.radians(15.0) + 1e-9
        yaws.append(rpy[2])
        tilts.append(max(abs(rpy[0]), abs(rpy[1])))
        f = data["_features"]
        assert f["mesh"] == int(i % 3 == 0) and f["crates"] >= 1
    assert np.ptp(yaws) > math.radians(300)  # any yaw
    assert sum(t > math.radians(5) for t in tilts) >= 5 and sum(t == 0 for t in tilts) >= 5


def _result(status: str, stages: list, error: float = float("nan")) -> MissionResult:
    return MissionResult(status=status, stages=stages, final_error_px=error)


def test_outcomes_count_unreachable_only_with_a_proof():
    unreachable = {"reference": {"reachable": False, "proof_residual": 0.2}}
    assert classify(_result("CONVERGED", [Stage("servo", "CONVERGED", 1.0)], 0.3)) == ("CONVERGED", "", None)
    assert classify(_result("CONVERGED", [Stage("servo", "CONVERGED", 1.0)], 1.5)) == ("FAILED", "servo", None)
    assert classify(_result("NO_IK_SOLUTION", [Stage("plan", "NO_IK_SOLUTION", 0.1, unreachable)])) == (
        "UNREACHABLE", "reference", 0.2)
    assert classify(_result("NO_IK_SOLUTION", [Stage("plan", "NO_IK_SOLUTION", 0.1, {
        "reference": {"reachable": True}, "view_candidates": 0})])) == ("FAILED", "views", None)
    assert classify(_result("PLANNING_FAILED", [Stage("plan", "PLANNING_FAILED", 0.1, {
        "reference": {"reachable": True}, "view_candidates": 3})])) == ("FAILED", "plan", None)
    executed = [Stage("plan", "SUCCESS", 0.1), Stage("execute", "IN_COLLISION", 0.1)]
    assert classify(_result("IN_COLLISION", executed)) == ("FAILED", "execute", None)
    assert classify(_result("START_STATE_IN_COLLISION", [])) == ("FAILED", "start", None)


@pytest.mark.parametrize("robot", ["hp20d", "ur5", "panda"])
def test_the_floor_box_goes_under_the_lowest_point_of_each_base(robot):
    from servoplan.bench.mission import base_bottom
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.model import camera_robot
    from servoplan.robot.scene import Obstacle, Pose

    model = camera_robot(robot)
    z = base_bottom(robot)

    def floor_box(top: float) -> Scene:
        return Scene(obstacles=[Obstacle(name="floor_box", shape="box", size=[3.0, 3.0, 0.1],
                                         pose=Pose(xyz=[0.0, 0.0, top - 0.05]))])

    assert CollisionChecker(model, floor_box(z - 0.01)).static_collision is None
    assert CollisionChecker(model, floor_box(z + 0.01)).static_collision is not None or not CollisionChecker(
        model, floor_box(z + 0.01)).is_valid((model.lower + model.upper) / 2)
