"""The contract as an outside user sees it: every plan status reachable with its exit code, pure JSON stdout,
bad input named by field (regressions found by the contract audit)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from servoplan.cli import main

ROOT = Path(__file__).resolve().parents[2]
ARM = {"robot": "hp20d",
       "scene": {"obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.1, "pose": {"xyz": [0.6, 0.0, 1.7]}}]},
       "start": [0, 0, 0, 0, 0, 0], "goal": [0.8, 0.4, -0.2, 0.0, 0.6, 0.0], "allowed_planning_time": 2.0, "seed": 7}
WALL = {"robot": "point2d", "bounds": [[0, 10], [0, 10]], "scene": {"polygons": [[[0, 4], [10, 4], [10, 6], [0, 6]]]},
        "start": [1, 1], "goal": [5, 9], "allowed_planning_time": 0.3}


def _cli(tmp_path: Path, capsys, command: str, data: dict) -> tuple[int, dict]:
    f = tmp_path / "problem.json"
    f.write_text(json.dumps(data))
    code = main([command, str(f)])
    return code, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("name, patch, status, code, field", [
    ("success", {}, "SUCCESS", 0, None),
    ("start in collision", {"scene": {"obstacles": [
        {"name": "ball", "shape": "sphere", "radius": 0.1, "pose": {"xyz": [0.6, 0.0, 1.6]}}]}},
     "START_STATE_IN_COLLISION", 1, None),
    ("goal in collision", {"goal": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "start": [0.8, 0.4, -0.2, 0.0, 0.6, 0.0],
                           "scene": {"obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.1,
                                                    "pose": {"xyz": [0.6, 0.0, 1.6]}}]}},
     "GOAL_IN_COLLISION", 1, None),
    ("goal outside the limits", {"goal": [0, 0, 0, 0, 0, 7.0]}, "GOAL_STATE_INVALID", 2, "goal[5]"),
    ("unreachable pose", {"goal": None, "goal_pose": {"link": "tool0", "xyz": [5.0, 0.0, 1.0]}},
     "NO_IK_SOLUTION", 1, None),
    ("unknown robot", {"robot": "r2d2"}, "INVALID_ROBOT", 2, "robot"),
    ("unknown key", {"colour": "red"}, "INVALID_REQUEST", 2, "colour"),
])
def test_every_arm_status_is_reachable_with_its_exit_code(tmp_path, capsys, name, patch, status, code, field):
    data = {**ARM, **patch}
    data = {k: v for k, v in data.items() if v is not None}
    got_code, res = _cli(tmp_path, capsys, "plan", data)
    assert (res["status"], got_code) == (status, code), (name, res)
    if field is not None:
        assert res["field"] == field
    else:
        assert set(res) == {"status", "message", "path", "stats"}
        assert {"planner", "time_s", "collision_checks", "path_nodes", "path_length", "stages_s"} <= set(res["stats"])


def test_planar_failures_and_bounds(tmp_path, capsys):
    code, res = _cli(tmp_path, capsys, "plan", WALL)
    assert (res["status"], code) == ("TIMED_OUT", 1)
    code, res = _cli(tmp_path, capsys, "plan", {**WALL, "allowed_planning_time": 5.0,
                                                "planner_options": {"max_iterations": 5}})
    assert (res["status"], code) == ("PLANNING_FAILED", 1)
    code, res = _cli(tmp_path, capsys, "plan", {**WALL, "goal": [5, 11]})
    assert (res["status"], code, res["field"]) == ("GOAL_STATE_INVALID", 2, "goal[1]")
    code, res = _cli(tmp_path, capsys, "plan", {**WALL, "start": [-1, 1]})
    assert (res["status"], code, res["field"]) == ("INVALID_REQUEST", 2, "start[0]")


def test_check_rejects_planar_configs_outside_the_bounds(tmp_path, capsys):
    code, res = _cli(tmp_path, capsys, "check", {**WALL, "configs": [[1, 1], [5, 5]]})
    assert (code, res) == (0, [False, True])
    code, res = _cli(tmp_path, capsys, "check", {**WALL, "configs": [[1, 1], [11, 1]]})
    assert (code, res["status"], res["field"]) == (2, "INVALID_REQUEST", "configs[1][0]")


def test_plan_stdout_is_one_json_document(tmp_path):
    """No OMPL ``Info:`` lines (they go to the C++ stdout) mixed into the result."""
    f = tmp_path / "p.json"
    f.write_text(json.dumps({**WALL, "scene": {"polygons": [[[2, 0], [4, 0], [4, 8], [2, 8]]]}, "goal": [9, 1],
                             "allowed_planning_time": 2.0}))
    for planner in ("lazyprm", "rrtconnect"):
        p = subprocess.run([sys.executable, "-m", "servoplan.cli", "plan", str(f), "--planner", planner],
                           capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert p.returncode == 0, p.stderr
        assert json.loads(p.stdout)["status"] == "SUCCESS"  # the whole stdout, not its last line


def test_servo_gain_errors_name_the_field_not_the_union_member():
    from servoplan.contract.errors import InvalidRequest
    from servoplan.vision.servo import ServoRequest

    body = json.loads((ROOT / "examples" / "servo_camera.json").read_text())
    for gain, field in [({"adaptive": [4.0, 0.4]}, "gain.adaptive"), ({"adaptive": [4, 0.4, 30], "x": 1}, "gain.x"),
                        ("fast", "gain"), (-1.0, "gain")]:
        with pytest.raises(InvalidRequest) as err:
            ServoRequest.from_json({**body, "gain": gain})
        assert err.value.field == field, (gain, err.value.field)


def test_progress_ticker_never_stops_and_stays_off_a_pipe(capsys):
    from servoplan.cli import progress_ticker

    with progress_ticker("servo", total=3) as tick:
        assert [tick(), tick(), tick()] == [False, False, False]
    assert tick.calls == 3
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""  # not a terminal: no bar, nothing on stdout


# ------------------------------------------------------------------------------------------ the JSON Schemas
def _document_of(name: str) -> str:
    """The document an example file is, by its name: ``*_problem.json``, ``servo_*.json``, ``mission_*.json``."""
    if name.endswith("_problem.json"):
        return "problem"
    for prefix in ("servo", "mission"):
        if name.startswith(prefix + "_"):
            return prefix
    raise AssertionError(f"examples/{name}: name it *_problem.json, servo_*.json or mission_*.json")


def _schema(capsys, name: str) -> dict:
    assert main(["schema", name]) == 0
    return json.loads(capsys.readouterr().out)


def _validator(schema: dict):
    import jsonschema_rs  # a dependency of schemathesis (the test extra)

    return jsonschema_rs.validator_for(schema)


def test_every_example_validates_against_its_schema(capsys):
    files = sorted(p.name for p in (ROOT / "examples").glob("*.json"))
    assert {_document_of(f) for f in files} == {"problem", "servo", "mission"}
    for name in files:
        document = _document_of(name)
        data = json.loads((ROOT / "examples" / name).read_text())
        errors = [e.message for e in _validator(_schema(capsys, document)).iter_errors(data)]
        assert not errors, (name, errors)
        # and the schema is not vacuous: the same file without its robot, or with a stray key, does not validate
        assert not _validator(_schema(capsys, document)).is_valid({k: v for k, v in data.items() if k != "robot"})
        assert not _validator(_schema(capsys, document)).is_valid({**data, "colour": "red"})


def test_a_real_plan_result_validates_against_the_result_schema(tmp_path, capsys):
    validator = _validator(_schema(capsys, "result"))
    code, res = _cli(tmp_path, capsys, "plan", {**WALL, "scene": {"polygons": [[[2, 0], [4, 0], [4, 8], [2, 8]]]},
                                                "goal": [9, 1], "allowed_planning_time": 2.0})
    assert code == 0 and res["status"] == "SUCCESS" and len(res["path"]) >= 2
    assert not [e.message for e in validator.iter_errors(res)]
    code, res = _cli(tmp_path, capsys, "plan", ARM)  # an arm, with stats of every stage
    assert code == 0 and not [e.message for e in validator.iter_errors(res)]
    code, res = _cli(tmp_path, capsys, "plan", {**ARM, "goal": [0, 0, 0, 0, 0, 7.0]})  # an error answer
    assert code == 2 and not [e.message for e in validator.iter_errors(res)]
    assert not validator.is_valid({**res, "status": "MAYBE"})


def test_planner_options_schema_is_the_options_dataclass(capsys):
    from dataclasses import fields

    from servoplan.planners.lazy_prm import LazyPRMOptions

    schema = _schema(capsys, "planner_options")
    assert set(schema["properties"]) == {f.name for f in fields(LazyPRMOptions)}
    assert schema.get("additionalProperties") is False


@pytest.mark.parametrize("command, example", [("plan", "hp20d_problem.json"), ("servo", "servo_hp20d.json"),
                                              ("mission", "mission_paper.json")])
def test_a_request_without_robot_exits_2_naming_it(tmp_path, capsys, command, example):
    data = json.loads((ROOT / "examples" / example).read_text())
    del data["robot"]
    code, res = _cli(tmp_path, capsys, command, data)
    assert (code, res["status"], res["field"]) == (2, "INVALID_REQUEST", "robot")
