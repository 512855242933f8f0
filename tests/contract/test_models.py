"""The contract's models: each field's rule and its error, a robot required everywhere, the fields the runtime
does not implement yet refused by name, one error table, and the package importing nothing else of ours."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from servoplan.contract import DOCUMENTS, json_schema, model_of
from servoplan.contract.errors import (
    ERROR_STATUSES,
    HTTP_NAMES,
    InvalidRequest,
    NotImplementedField,
    ServoplanError,
    exit_code,
)
from servoplan.contract.mission import MissionSpec
from servoplan.contract.problem import PlanProblem
from servoplan.contract.scene import Scene
from servoplan.contract.servo import ServoSpec
from servoplan.contract.validation import parse

ROOT = Path(__file__).resolve().parents[2]
TARGET = {"size": [0.3, 0.2, 0.12], "pose": {"xyz": [1.1, 0.0, 0.06], "rpy": [0, 0, 0.3]}}
PROBLEM = {"robot": "hp20d", "start": [0] * 6, "goal": [0.1] * 6}
SERVO = {"robot": "hp20d", "scene": {"target": TARGET}, "start": [0.1, 0.3, -0.2, 0.0, -1.2, 0.0]}


def field_of(model, data) -> str:
    with pytest.raises(InvalidRequest) as err:
        parse(model, data)
    return err.value.field


@pytest.mark.parametrize("model, data", [(PlanProblem, PROBLEM), (ServoSpec, SERVO), (MissionSpec, SERVO)])
def test_robot_is_required(model, data):
    parse(model, data)
    assert field_of(model, {k: v for k, v in data.items() if k != "robot"}) == "robot"


@pytest.mark.parametrize("patch, field", [
    ({"seed": 1.0}, "seed"),  # strict JSON types: no float for an integer
    ({"seed": True}, "seed"),
    ({"seed": -1}, "seed"),
    ({"allowed_planning_time": "5"}, "allowed_planning_time"),
    ({"allowed_planning_time": 3601}, "allowed_planning_time"),
    ({"start": [0, float("nan")]}, "start[1]"),
    ({"start": []}, "start"),
    ({"goal_pose": {"xyz": [1, 0, 1]}}, "goal_pose"),  # both goals
    ({"goal": None}, "goal"),  # no goal
    ({"trajectory": {"rate_hz": 0}}, "trajectory.rate_hz"),
    ({"trajectory": True}, "trajectory"),
    ({"limits": {"acceleration": [1.0, -2.0]}}, "limits.acceleration[1]"),
    ({"limits": {"jerk": [1.0]}}, "limits.jerk"),
    ({"stop_at_waypoints": "yes"}, "stop_at_waypoints"),
    ({"colour": "red"}, "colour"),
    ({"robot": {"urdf": ""}}, "robot.urdf"),
    ({"scene": {"obstacles": [{"name": "b", "shape": "box", "size": [1, 1, 0]}]}}, "scene.obstacles[0].size[2]"),
])
def test_problem_fields_are_named(patch, field):
    data = {k: v for k, v in {**PROBLEM, **patch}.items() if v is not None}
    assert field_of(PlanProblem, data) == field


def test_problem_accepts_the_contract_extensions():
    p = parse(PlanProblem, {**PROBLEM, "trajectory": {"rate_hz": 100}, "stop_at_waypoints": True,
                            "limits": {"acceleration": [1.0] * 6}})
    assert p.trajectory.rate_hz == 100 and p.stop_at_waypoints and p.limits.acceleration == [1.0] * 6
    assert parse(PlanProblem, {**PROBLEM, "trajectory": False}).trajectory is False


@pytest.mark.parametrize("patch, field", [
    ({"camera_mount": {"parent": "tool0"}}, "camera_mount.xyz"),
    ({"camera_mount": {"parent": "tool0", "xyz": [0, 0, 0.1], "rpy": [0, 0, 0], "size": [0.1, 0, 0.1]}},
     "camera_mount.size[1]"),
    ({"depth": "stereo"}, "depth"),
    ({"reference": "guess"}, "reference"),
    ({"desired": {}}, "desired"),
    ({"desired": {"height": 0.4, "camera_pose": {"xyz": [0, 0, 0.4]}}}, "desired"),
    ({"gain": {"adaptive": [1, 2]}}, "gain.adaptive"),
    ({"stop": {"error_px": 1, "sum_sq_error": 0.1}}, "stop"),
    ({"camera": {"width": 8}}, "camera.width"),
    ({"start": {"camera_pose": {"xyz": [0, 0]}}}, "start.camera_pose.xyz"),
    ({"scene": {}, "start": None}, "start"),
])
def test_servo_fields_are_named(patch, field):
    data = {k: v for k, v in {**SERVO, **patch}.items() if v is not None}
    assert field_of(ServoSpec, data) == field


def test_servo_accepts_the_contract_extensions():
    s = parse(ServoSpec, {**SERVO, "camera_mount": {"parent": "tool0", "xyz": [0, 0, 0.05], "rpy": [0, 0, 0]},
                          "depth": "decomposition", "reference": "image"})
    assert s.camera_mount.parent == "tool0" and s.depth == "decomposition"
    assert s.camera_mount.size == [0.06, 0.06, 0.08]  # the contract holds the camera body's default


@pytest.mark.parametrize("patch, field", [
    ({"max_recoveries": 21}, "max_recoveries"),
    ({"view": {"tilts_deg": [90]}}, "view.tilts_deg[0]"),
    ({"view": {"bogus": 1}}, "view.bogus"),
    ({"initial": "fly"}, "initial"),
    ({"disturbance": {"after_iterations": 0, "target_pose": {"xyz": [0, 0, 0]}}}, "disturbance.after_iterations"),
])
def test_mission_fields_are_named(patch, field):
    assert field_of(MissionSpec, {**SERVO, **patch}) == field


def test_scene_rules():
    assert field_of(Scene, {"obstacles": [{"name": "a", "shape": "sphere"}]}) == "obstacles[0]"
    assert field_of(Scene, {"obstacles": [{"name": "a", "shape": "box", "size": [1, 1, 1]}] * 2}) == "obstacles"
    assert field_of(Scene, {"floor": {"z": "0"}}) == "floor.z"
    s = parse(Scene, {"obstacles": [{"name": "a", "shape": "box", "size": [1, 1, 1], "pose": {"xyz": [1, 2, 3]}}]})
    assert s.obstacles[0].pose.matrix()[:3, 3].tolist() == [1, 2, 3]


def test_robot_scene_reexports_the_contract_models():
    from servoplan.robot import scene as robot_scene

    assert robot_scene.Scene is Scene and robot_scene.paper_workspace().target is not None


def test_not_implemented_fields_are_invalid_requests():
    err = NotImplementedField("trajectory", "timed trajectories")
    assert isinstance(err, InvalidRequest) and err.field == "trajectory" and err.status == "INVALID_REQUEST"
    assert exit_code(err) == 2 and err.http_status == 422


def test_one_error_table():
    classes = {c for c in vars(__import__("servoplan.contract.errors", fromlist=["x"])).values()
               if isinstance(c, type) and issubclass(c, ServoplanError)}
    for cls in classes:
        if cls.__name__ == "RemoteError":
            continue
        assert cls.status in ERROR_STATUSES, cls
        assert ERROR_STATUSES[cls.status][0] == cls.http_status, cls
    for code, name in HTTP_NAMES.items():
        assert ERROR_STATUSES[name][0] == code


def test_no_error_class_outside_the_contract():
    """Every exception class of the code base lives in contract/errors.py."""
    offenders = []
    for folder in ("servoplan", "robot", "planners", "vision", "service", "web", "bench", "contract"):
        for path in (ROOT / folder).rglob("*.py"):
            if path == ROOT / "contract" / "errors.py":
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ClassDef) and any(
                        (isinstance(b, ast.Name) and (b.id.endswith(("Error", "Exception")) or b.id in {
                            "InvalidRequest", "ServoplanError", "Busy", "NotFound", "Conflict"}))
                        for b in node.bases):
                    offenders.append(f"{path.relative_to(ROOT)}:{node.name}")
    assert not offenders, offenders


def test_contract_imports_nothing_else_of_servoplan():
    for path in (ROOT / "contract").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                assert not node.module.startswith("servoplan"), (path.name, node.module)
            if isinstance(node, ast.Import):
                assert not any(a.name.startswith("servoplan") for a in node.names), path.name


@pytest.mark.parametrize("name", DOCUMENTS)
def test_schemas_are_json(name):
    schema = json_schema(name)
    assert json.loads(json.dumps(schema)) == schema and schema["type"] == "object"
    assert set(model_of(name).model_fields) <= set(schema["properties"])


def test_the_doc_names_every_field_of_every_document():
    """docs/contract.md describes each model field (a new field without its documentation fails here)."""
    from servoplan.contract.mission import MissionFields, MissionResultModel, ViewOptions
    from servoplan.contract.problem import PlanResultModel
    from servoplan.contract.servo import CameraMount, CameraSpec, ServoResultModel

    doc = (ROOT / "docs" / "contract.md").read_text()
    for model in (PlanProblem, PlanResultModel, Scene, ServoSpec, ServoResultModel, MissionFields,
                  MissionResultModel):
        for name in model.model_fields:
            assert f"`{name}`" in doc or f"`{name}." in doc, f"{model.__name__}.{name} is not in docs/contract.md"
    for prefix, model in (("view", ViewOptions), ("camera", CameraSpec)):
        for name in model.model_fields:
            assert f"{prefix}.{name}" in doc, f"{prefix}.{name} is not in docs/contract.md"
    for name in CameraMount.model_fields:
        assert f'"{name}"' in doc, f"camera_mount.{name} is not in docs/contract.md"
    for document in DOCUMENTS:
        assert f"`{document}`" in doc, document
