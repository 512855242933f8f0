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


def _hexplate(path: Path) -> None:
    """A closed hexagonal prism, unit circumradius and height (the bench's plate file format)."""
    from servoplan.bench.mission import write_hexplate

    write_hexplate(path)


def test_mission_with_a_mesh_plate_before_a_view_picks_another_one(tmp_path):
    """The plate hangs in front of the view the plain mission picks: the mission refuses that view for its line
    of sight, picks another, converges, and no ray of any chosen view crosses the plate."""
    import numpy as np

    from servoplan.robot.scene import Obstacle, Scene, rpy_from_matrix
    from servoplan.robot.visibility import mesh_triangles, segments_hit_mesh

    data = copy.deepcopy(default_mission())
    data["features"] = "truth"
    data["view"] = {"heights": [0.0], "tilts_deg": [25.0], "azimuths": 4, "yaws_deg": [0.0]}
    proc = _servoplan("mission", str(_write(tmp_path, data, "plain.json")))
    assert proc.returncode == 0, proc.stderr
    first = json.loads(proc.stdout)["views"][0]
    scene = Scene.from_json(data["scene"])
    centre = scene.target.top_face_matrix()[:3, 3]
    cam = np.asarray(first["camera_pose"]["xyz"])
    axis = (cam - centre) / np.linalg.norm(cam - centre)
    x = np.cross([0.0, 1.0, 0.0], axis)
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(axis, x), axis])  # the plate faces the view
    _hexplate(tmp_path / "plate.obj")
    plate = {"name": "plate", "shape": "mesh", "mesh": "plate.obj", "scale": [0.06, 0.06, 0.01],
             "pose": {"xyz": [float(v) for v in centre + 0.8 * (cam - centre)],
                      "rpy": [float(v) for v in rpy_from_matrix(R)]}}
    blocked = copy.deepcopy(data)
    blocked["scene"]["obstacles"].append(plate)
    proc = _servoplan("mission", str(_write(tmp_path, blocked, "plate.json")))
    assert proc.returncode == 0, proc.stderr
    body = json.loads(proc.stdout)
    assert body["status"] == "CONVERGED" and body["final_error_px"] < 1.0
    assert body["views"][0]["azimuth_deg"] != first["azimuth_deg"]
    refused = body["stages"][0]["views_refused"]
    assert refused["refused"]["line_of_sight"] >= 1 and "plate" in refused["occluders"]
    ob = Obstacle.model_validate({**plate, "mesh": str(tmp_path / "plate.obj")})
    V, F = mesh_triangles(ob)
    aims = np.vstack([scene.target.top_corners(), centre])
    for view in body["views"]:
        eye = np.asarray(view["camera_pose"]["xyz"])
        assert not segments_hit_mesh(np.repeat(eye[None], 5, axis=0), aims, ob.pose.matrix(), V, F).any()
    # the same plate straight in front of the first view does block it
    assert segments_hit_mesh(np.repeat(cam[None], 5, axis=0), aims, ob.pose.matrix(), V, F).any()


def test_bench_mission_quick_writes_csv_plot_and_table(tmp_path):
    proc = _servoplan("bench", "mission", "--quick", "--missions", "3", "--features", "truth", "--disturb-every", "2",
                      "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["missions"] == 3 and summary["disturbed"] == 1 and summary["robot"] == "hp20d"
    rows = list(csv.DictReader((tmp_path / "mission_hp20d.csv").open()))
    assert [int(r["mission"]) for r in rows] == [0, 1, 2]
    assert all(r["collision_free"] == "1" for r in rows)
    assert rows[1]["disturbed"] == "1" and rows[0]["mesh"] == "1"
    assert all(r["outcome"] in ("CONVERGED", "UNREACHABLE", "FAILED") for r in rows)
    for r in rows:
        assert (r["outcome"] == "UNREACHABLE") == (r["proof_residual"] != "")
        assert (r["outcome"] == "FAILED") == (r["stage_failed"] != "")
        assert float(r["floor_box_gap_m"]) > 0 and r["crate_stacks"]
    assert summary["converged"] + summary["unreachable"] + summary["failed"] == 3
    table = (tmp_path / "mission.md").read_text()
    assert "### hp20d" in table and "| drawn (none redrawn) | 3 |" in table
    assert "| failed, by stage |" in table and "| unreachable (no IK even without margins) |" in table
    assert (tmp_path / "mission_hp20d.png").stat().st_size > 1000
    assert json.loads((tmp_path / "mission_hp20d.json").read_text())["missions"] == 3
    assert (tmp_path / "meshes" / "hexplate.obj").is_file()
