"""``servoplan check`` / ``urdf`` / ``srdf``: verdicts per configuration, JSON errors with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servoplan.cli import main
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.model import load_robot
from servoplan.robot.scene import paper_workspace

FREE = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
FLOOR_HIT = [0.0, 1.3, 0.0, 0.0, 0.0, 0.0]  # wrist below the floor


def _problem(tmp_path: Path, **overrides) -> Path:
    data = {"robot": "hp20d", "scene": paper_workspace().to_json(), "configs": [FREE, FLOOR_HIT],
            "start": FREE, "planner": "lazyprm", "seed": 1}
    data.update(overrides)
    path = tmp_path / "problem.json"
    path.write_text(json.dumps(data))
    return path


def _run(capsys, *argv) -> tuple[int, str, str]:
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_check_prints_collision_flags(tmp_path, capsys):
    rc, out, _ = _run(capsys, "check", str(_problem(tmp_path)))
    assert rc == 0 and json.loads(out) == [False, True]
    rc, out, _ = _run(capsys, "check", str(_problem(tmp_path)), "--valid")
    assert rc == 0 and json.loads(out) == [True, False]


def test_check_agrees_with_the_checker_on_random_configs(tmp_path, capsys):
    robot = load_robot("hp20d")
    Q = robot.random_configurations(np.random.default_rng(8), 200)
    rc, out, _ = _run(capsys, "check", str(_problem(tmp_path, configs=Q.tolist())))
    expected = ~CollisionChecker(robot, paper_workspace()).is_valid_batch(Q)
    assert rc == 0 and json.loads(out) == expected.tolist()
    assert 0 < expected.sum() < 200


def test_check_without_configs_uses_start_and_goal(tmp_path, capsys):
    path = _problem(tmp_path, goal=FLOOR_HIT)
    data = json.loads(path.read_text())
    del data["configs"]
    path.write_text(json.dumps(data))
    rc, out, _ = _run(capsys, "check", str(path))
    assert rc == 0 and json.loads(out) == [False, True]


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"robot": "r2d2"}, "robot"),
        ({"configs": [[0, 0, 0]]}, "configs[0]"),
        ({"configs": [FREE, [0, 0, "x", 0, 0, 0]]}, "configs[1]"),
        ({"configs": [[0, 0, 0, 0, 4.0, 0]]}, "configs[0][4]"),
        ({"configs": "all"}, "configs"),
        ({"scene": {"obstacles": [{"name": "b", "shape": "box", "size": [0.1, -0.2, 0.1],
                                   "pose": {"xyz": [1, 0, 0]}}]}}, "scene.obstacles[0].size[1]"),
        ({"scene": {"obstacles": [{"name": "b", "shape": "cone", "pose": {"xyz": [1, 0, 0]}}]}},
         "scene.obstacles[0].shape"),
        ({"robot": {"urdf": "missing.urdf"}}, "robot.urdf"),
    ],
)
def test_check_bad_input_is_a_json_error(tmp_path, capsys, overrides, field):
    rc, out, err = _run(capsys, "check", str(_problem(tmp_path, **overrides)))
    assert rc == 2
    body = json.loads(out)
    assert body["status"] in ("INVALID_REQUEST", "INVALID_ROBOT")
    assert body["field"] == field, body
    assert "Traceback" not in err


def test_check_nan_and_malformed_files(tmp_path, capsys):
    path = tmp_path / "nan.json"
    path.write_text('{"robot": "hp20d", "configs": [[0, NaN, 0, 0, 0, 0]]}')
    rc, out, _ = _run(capsys, "check", str(path))
    assert rc == 2 and json.loads(out)["field"] == "configs[0]"
    path.write_text('{"robot": "hp20d", "configs": [[0, 0')
    rc, out, _ = _run(capsys, "check", str(path))
    assert rc == 2 and json.loads(out)["field"] == "problem"
    rc, out, _ = _run(capsys, "check", str(tmp_path / "absent.json"))
    assert rc == 2 and json.loads(out)["field"] == "problem"
    bad_urdf = tmp_path / "bad.urdf"
    bad_urdf.write_text("<robot name='x'><link name='a'>")
    rc, out, _ = _run(capsys, "check", str(_problem(tmp_path, robot={"urdf": "bad.urdf"})))
    body = json.loads(out)
    assert rc == 2 and body["status"] == "INVALID_ROBOT" and body["field"] == "robot.urdf"


def test_urdf_and_srdf_commands(capsys):
    rc, out, _ = _run(capsys, "urdf", "hp20d")
    assert rc == 0 and '<robot name="motoman_hp20d">' in out and "camera_optical" in out
    rc, out, _ = _run(capsys, "srdf", "hp20d")
    assert rc == 0 and 'reason="Adjacent"' in out and "seed=" in out
    rc, out, _ = _run(capsys, "urdf", "ur5")
    assert rc == 0 and "shoulder_pan_joint" in out
    rc, out, _ = _run(capsys, "srdf", "ur5")
    assert rc == 0 and "disable_collisions" in out
    rc, out, _ = _run(capsys, "urdf", "point2d")
    assert rc == 2 and json.loads(out)["status"] == "INVALID_ROBOT"


def test_console_script_end_to_end(tmp_path):
    exe = Path(sys.executable).parent / "servoplan"
    proc = subprocess.run([str(exe), "check", str(_problem(tmp_path))], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and json.loads(proc.stdout) == [False, True]
    proc = subprocess.run([str(exe), "check", str(_problem(tmp_path, configs=[[1, 2]]))], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and json.loads(proc.stdout)["field"] == "configs[0]"
    assert "Traceback" not in proc.stderr


def test_check_point2d(tmp_path, capsys):
    data = {"robot": "point2d", "bounds": [[0, 10], [0, 10]],
            "scene": {"polygons": [[[4, 4], [6, 4], [6, 6], [4, 6]]]}, "configs": [[1, 1], [5, 5]]}
    path = tmp_path / "p2.json"
    path.write_text(json.dumps(data))
    rc, out, _ = _run(capsys, "check", str(path))
    assert rc == 0 and json.loads(out) == [False, True]
