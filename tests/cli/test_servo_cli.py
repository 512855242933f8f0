"""``servoplan servo`` as a user runs it (real subprocesses)."""

import json
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _servoplan(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "servoplan.cli", *args], capture_output=True, text=True, timeout=300)


def test_servo_converges_with_plots(tmp_path):
    body = json.loads((EXAMPLES / "servo_camera.json").read_text())
    body["features"] = "truth"
    f = tmp_path / "servo.json"
    f.write_text(json.dumps(body))
    out = tmp_path / "plots"
    proc = _servoplan("servo", str(f), "--plot", str(out), "--out", str(tmp_path / "r.json"))
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert res["status"] == "CONVERGED" and res["final_error_px"] < 0.5
    assert json.loads((tmp_path / "r.json").read_text())["status"] == "CONVERGED"
    names = sorted(p.name for p in out.glob("*.png"))
    for fig in ("fig12_frames", "fig13_features", "fig14_joint_velocities", "fig15_feature_error"):
        assert any(fig in n for n in names), names
    assert all((out / n).stat().st_size > 5000 for n in names)


def test_servo_not_converged_exits_1(tmp_path):
    body = json.loads((EXAMPLES / "servo_camera.json").read_text())
    body.update(features="truth", max_iterations=3)
    f = tmp_path / "servo.json"
    f.write_text(json.dumps(body))
    proc = _servoplan("servo", str(f))
    assert proc.returncode == 1
    assert json.loads(proc.stdout)["status"] == "MAX_ITERATIONS"


def test_bad_servo_file_exits_2_naming_the_field(tmp_path):
    body = json.loads((EXAMPLES / "servo_camera.json").read_text())
    body["camera"]["fx"] = "wide"
    f = tmp_path / "servo.json"
    f.write_text(json.dumps(body))
    proc = _servoplan("servo", str(f))
    assert proc.returncode == 2
    err = json.loads(proc.stdout)
    assert err["status"] == "INVALID_REQUEST" and err["field"] == "camera.fx"
    assert "Traceback" not in proc.stderr
    (tmp_path / "broken.json").write_text("{not json")
    proc = _servoplan("servo", str(tmp_path / "broken.json"))
    assert proc.returncode == 2 and json.loads(proc.stdout)["field"] == "file"
    proc = _servoplan("servo", str(tmp_path / "missing.json"))
    assert proc.returncode == 2


def test_ur5_and_urdf_robots_with_a_camera_mount(tmp_path):
    import shutil

    from servoplan.robot.model import ur5_paths
    from tests.test_mission_robots import UR5_MISSION
    from tests.vision.test_servo import UR5_SCENE, UR5_SIDE_MOUNT, _ur5_start

    body = {"robot": "ur5", "camera_mount": UR5_SIDE_MOUNT, "scene": UR5_SCENE, "start": _ur5_start(UR5_SIDE_MOUNT),
            "desired": {"height": 0.40}, "features": "truth", "max_iterations": 500, "seed": 1}
    f = tmp_path / "servo.json"
    f.write_text(json.dumps(body))
    proc = _servoplan("servo", str(f))
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert res["status"] == "CONVERGED" and res["final_error_px"] < 1.0
    # the mission of the same robot, by the CLI, with its default camera
    m = tmp_path / "mission.json"
    m.write_text(json.dumps(UR5_MISSION))
    proc = _servoplan("mission", str(m))
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["status"] == "CONVERGED"
    # a robot by files next to the request (relative paths): no camera_mount -> exit 2 naming it
    urdf, srdf, _ = ur5_paths()
    shutil.copy(srdf, tmp_path / "ur5.srdf")
    (tmp_path / "ur5.urdf").write_text(urdf.read_text())
    no_mount = {**body, "robot": {"urdf": "ur5.urdf", "srdf": "ur5.srdf"}}
    no_mount.pop("camera_mount")
    f.write_text(json.dumps(no_mount))
    proc = _servoplan("servo", str(f))
    assert proc.returncode == 2
    err = json.loads(proc.stdout)
    assert err["field"] == "camera_mount" and err["status"] == "INVALID_REQUEST"
    f.write_text(json.dumps({**no_mount, "camera_mount": UR5_SIDE_MOUNT}))
    proc = _servoplan("servo", str(f))
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["status"] == "CONVERGED"


def test_ur5_examples_run(tmp_path):
    """``examples/servo_ur5.json`` (SIFT, a camera beside the flange) and ``examples/mission_ur5.json``."""
    proc = _servoplan("servo", str(EXAMPLES / "servo_ur5.json"))
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert res["status"] == "CONVERGED" and res["final_error_px"] < 1.0
    proc = _servoplan("mission", str(EXAMPLES / "mission_ur5.json"), "--out", str(tmp_path / "m.json"))
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["status"] == "CONVERGED"
