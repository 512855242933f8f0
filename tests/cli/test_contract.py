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
