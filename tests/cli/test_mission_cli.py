"""``servoplan mission`` and ``servoplan bench mission`` as a user runs them (real subprocesses)."""

from __future__ import annotations

import copy
import csv
import json
import subprocess
import sys
from pathlib import Path

from servoplan.mission import default_mission

ROOT = Path(__file__).resolve().parents[2]


def _servoplan(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "servoplan.cli", *args], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=300)


def _write(tmp_path: Path, data: dict, name: str = "mission.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def test_mission_converges_prints_json_and_plots(tmp_path):
    data = copy.deepcopy(default_mission())
    data["features"] = "truth"
    out = tmp_path / "plots"
    proc = _servoplan("mission", str(_write(tmp_path, data)), "--plot", str(out), "--out", str(tmp_path / "r.json"))
    assert proc.returncode == 0, proc.stderr
    body = json.loads(proc.stdout)
    assert body["status"] == "CONVERGED"
    assert body["final_error_px"] < 1.0
    assert [s["name"] for s in body["stages"]] == ["plan", "execute", "servo"]
    assert body["recoveries"] == 0 and len(body["final"]) == 6
    assert set(body["pose_error"]) == {"translation_m", "rotation_deg"}
    for name in ("joints.png", "error.png", "stages.png"):
        assert (out / name).stat().st_size > 1000
    assert json.loads((tmp_path / "r.json").read_text())["status"] == "CONVERGED"


def test_mission_that_gives_up_exits_1(tmp_path):
    data = copy.deepcopy(default_mission())
    data["features"] = "truth"
    z = data["scene"]["target"]["pose"]["xyz"][2]
    data["disturbance"] = {"after_iterations": 5, "target_pose": {"xyz": [1.3, 0.4, z]}}
    data["max_recoveries"] = 0
    proc = _servoplan("mission", str(_write(tmp_path, data)))
    assert proc.returncode == 1, proc.stderr
    body = json.loads(proc.stdout)
    assert body["status"] == "TARGET_LOST" and body["recoveries"] == 0


def test_bad_mission_file_exits_2_naming_the_field(tmp_path):
    data = {**default_mission(), "max_recoveries": "many"}
    proc = _servoplan("mission", str(_write(tmp_path, data)))
    assert proc.returncode == 2
    body = json.loads(proc.stdout)
    assert body["status"] == "INVALID_REQUEST" and body["field"] == "max_recoveries"
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    proc = _servoplan("mission", str(broken))
    assert proc.returncode == 2 and json.loads(proc.stdout)["field"] == "mission"
    assert "Traceback" not in proc.stderr


def test_bench_mission_quick_writes_csv_plots_and_table(tmp_path):
    proc = _servoplan("bench", "mission", "--quick", "--missions", "3", "--features", "truth", "--disturb-every", "2",
                      "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["missions"] == 3 and summary["disturbed"] == 1
    rows = list(csv.DictReader((tmp_path / "mission.csv").open()))
    assert len(rows) == 3
    assert all(r["collision_free"] == "1" for r in rows)
    assert rows[1]["disturbed"] == "1"
    table = (tmp_path / "mission.md").read_text()
    assert "| missions at the reference view (< 1 px) |" in table
    assert (tmp_path / "mission_stages.png").stat().st_size > 1000
