"""``POST /servo`` and ``POST /missions`` on the UR5, the Panda and a robot by files, against a real server."""

from __future__ import annotations

import copy

import pytest

from servoplan.robot.model import ur5_paths
from tests.service.conftest import Server, wait_state
from tests.test_mission_robots import UR5_MISSION
from tests.vision.test_servo import UR5_SCENE, UR5_SIDE_MOUNT, _ur5_start


@pytest.fixture(scope="module")
def files_server(tmp_path_factory):
    """A server that accepts robots by file (``SERVOPLAN_ALLOW_ROBOT_FILES``), with its own generated-file cache."""
    root = tmp_path_factory.mktemp("svc_files")
    srv = Server(root, workers=1, env={"SERVOPLAN_ALLOW_ROBOT_FILES": "1", "SERVOPLAN_MAX_JOB_TIME": "120",
                                        "SERVOPLAN_CACHE_DIR": str(root / "cache")}).start()
    yield srv
    srv.stop()


def test_servo_and_mission_jobs_on_the_ur5(files_server):
    with files_server.client() as client:
        body = {"robot": "ur5", "camera_mount": UR5_SIDE_MOUNT, "scene": UR5_SCENE,
                "start": _ur5_start(UR5_SIDE_MOUNT), "desired": {"height": 0.40}, "features": "truth",
                "max_iterations": 500, "seed": 1}
        r = client.post("/servo", json=body)
        assert r.status_code == 202, r.text
        job = wait_state(client, r.json()["url"], {"DONE", "FAILED"}, timeout=120)
        assert job["state"] == "DONE" and job["result"]["status"] == "CONVERGED", job
        assert job["result"]["final_error_px"] < 1.0
        r = client.post("/missions", json=copy.deepcopy(UR5_MISSION))  # the UR5's default camera on tool0
        assert r.status_code == 202, r.text
        job = wait_state(client, r.json()["url"], {"DONE", "FAILED"}, timeout=120)
        assert job["state"] == "DONE" and job["result"]["status"] == "CONVERGED", job


def test_camera_mount_errors_are_422_naming_the_field(files_server, client):
    urdf, srdf, _ = ur5_paths()
    by_files = {"robot": {"urdf": str(urdf), "srdf": str(srdf)}, "scene": UR5_SCENE, "start": [0.0] * 6}
    with files_server.client() as c:
        for route in ("/servo", "/missions"):
            r = c.post(route, json=by_files)
            assert r.status_code == 422 and r.json()["field"] == "camera_mount", r.text
            assert "camera_mount" in r.json()["message"]
            bad = {**by_files, "camera_mount": {"parent": "no_such_link", "xyz": [0, 0, 0]}}
            r = c.post(route, json=bad)
            assert r.status_code == 422 and r.json()["field"] == "camera_mount.parent", r.text
            r = c.post(route, json={**by_files, "camera_mount": {"parent": "tool0", "xyz": [0, 0]}})
            assert r.status_code == 422 and r.json()["field"].startswith("camera_mount.xyz"), r.text
    # the shared server does not read robot files at all
    r = client.post("/servo", json={**by_files, "camera_mount": UR5_SIDE_MOUNT})
    assert r.status_code == 422 and r.json()["field"] == "robot"
