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
