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
