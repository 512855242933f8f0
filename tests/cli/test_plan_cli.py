"""``servoplan plan`` end to end in a subprocess: exit codes 0/1/2 and the result JSON on stdout."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run(*args: str) -> tuple[int, dict]:
    p = subprocess.run([sys.executable, "-m", "servoplan.cli", "plan", *args], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    return p.returncode, json.loads(p.stdout.strip().splitlines()[-1])


def test_plan_point2d_example_and_out_file(tmp_path):
    out = tmp_path / "result.json"
    code, res = run(str(ROOT / "examples" / "point2d_problem.json"), "--seed", "2", "--out", str(out))
    assert code == 0 and res["status"] == "SUCCESS"
    assert res["path"][0] == [1.0, 1.0] and res["path"][-1] == [9.0, 1.0]
    assert json.loads(out.read_text()) == res


def test_plan_hp20d_example_with_rrtconnect():
    code, res = run(str(ROOT / "examples" / "hp20d_problem.json"), "--planner", "rrtconnect", "--time", "5")
    assert code == 0 and res["status"] == "SUCCESS" and res["stats"]["planner"] == "rrtconnect"


def test_failure_and_bad_request_exit_codes(tmp_path):
    data = json.loads((ROOT / "examples" / "point2d_problem.json").read_text())
    blocked = {**data, "goal": [3.0, 4.0]}  # inside the first wall
    f = tmp_path / "blocked.json"
    f.write_text(json.dumps(blocked))
    code, res = run(str(f))
    assert code == 1 and res["status"] == "GOAL_IN_COLLISION"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**data, "start": [1.0]}))
    code, res = run(str(bad))
    assert code == 2 and res["field"] == "start"
    code, res = run(str(f), "--planner", "nope")
    assert code == 2 and res["field"] == "planner"
    code, res = run(str(tmp_path / "missing.json"))
    assert code == 2 and res["field"] == "problem"


def test_trajectory_csv_and_joint_trajectory_exports(tmp_path):
    from servoplan.planners.trajectory import read_csv

    example = str(ROOT / "examples" / "hp20d_trajectory_problem.json")
    csv_path, out = tmp_path / "traj.csv", tmp_path / "result.json"
    code, msg = run(example, "--trajectory-csv", str(csv_path), "--format", "joint-trajectory", "--out", str(out))
    res = json.loads(out.read_text())
    assert code == 0 and res["status"] == "SUCCESS"
    traj = res["trajectory"]
    assert traj["rate_hz"] == 100 and traj["certified"] is True
    assert msg["joint_names"] == traj["joint_names"] and len(msg["points"]) == len(traj["t"])
    last = msg["points"][-1]
    assert last["positions"] == traj["q"][-1] and last["velocities"] == [0.0] * 6
    stamp = last["time_from_start"]
    assert stamp["sec"] * 10**9 + stamp["nanosec"] == round(traj["duration"] * 1e9)
    back = read_csv(csv_path)
    assert back["joint_names"] == traj["joint_names"]
    for key in ("t", "q", "qd", "qdd"):
        assert back[key].tolist() == traj[key]


def test_export_flags_ask_for_a_trajectory_and_bad_fields_exit_2(tmp_path):
    example = str(ROOT / "examples" / "hp20d_problem.json")  # no trajectory in the file
    code, res = run(example, "--trajectory-csv", str(tmp_path / "t.csv"), "--rate", "50")
    assert code == 0 and res["trajectory"]["rate_hz"] == 50 and (tmp_path / "t.csv").exists()
    code, res = run(example, "--rate", "0")
    assert (code, res["status"], res["field"]) == (2, "INVALID_REQUEST", "trajectory.rate_hz")
    data = {**json.loads(Path(example).read_text()), "trajectory": {"rate_hz": 100},
            "limits": {"acceleration": [1.0, 2.0]}}
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(data))
    code, res = run(str(f))
    assert (code, res["field"]) == (2, "limits.acceleration") and "6 values" in res["message"]
