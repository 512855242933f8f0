"""Every route against a real uvicorn process: happy path, 404 with the exact detail, 422 naming the field."""

from __future__ import annotations

import json
import time

import httpx
import pytest

from servoplan.robot.model import NAMED_ROBOTS
from tests.service.conftest import wait_state

SCENE = {
    "obstacles": [{"name": "crate", "shape": "box", "size": [0.4, 0.4, 0.6],
                   "pose": {"xyz": [1.0, 0.3, 0.3], "rpy": [0, 0, 0]}}],
    "target": {"size": [0.30, 0.20, 0.12], "pose": {"xyz": [1.1, 0.0, 0.06], "rpy": [0, 0, 0.3]}},
}
SERVO = {
    "robot": "hp20d",
    "scene": {"obstacles": [], "target": {"size": [0.30, 0.20, 0.12], "pose": {"xyz": [1.1, 0.0, 0.06],
                                                                                "rpy": [0, 0, 0.3]}}},
    "start": [0.1, 0.3, -0.2, 0.0, -1.2, 0.0],
    "desired": {"height": 0.40},
    "features": "truth",
    "max_iterations": 400,
    "seed": 3,
}


def test_health_reports_version_robots_and_pool(client):
    r = client.get("/health")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ok" and body["version"]
    assert body["robots"] == [*NAMED_ROBOTS, "point2d"] and "hp20d" in body["robots"]
    assert body["pool"]["workers"] == 2 and body["pool"]["alive"] == 2
    assert body["schema_version"] >= 2 and body["auth"] is False
    assert r.headers["x-request-id"]


def test_request_id_is_echoed_and_logged(server, client):
    r = client.get("/robots", headers={"X-Request-ID": "test-rid-42"})
    assert r.headers["x-request-id"] == "test-rid-42"
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        lines = [json.loads(x) for x in server.log().splitlines() if x.startswith("{")]
        hit = [x for x in lines if x.get("request_id") == "test-rid-42" and x.get("path") == "/robots"]
        if hit:
            assert hit[0]["status"] == 200 and hit[0]["duration_ms"] >= 0
            return
        time.sleep(0.1)
    raise AssertionError("no JSON access-log line carries the request id")


def test_robots_list_and_detail(client):
    r = client.get("/robots")
    assert r.status_code == 200
    names = [x["name"] for x in r.json()["data"]]
    assert names == [*NAMED_ROBOTS, "point2d"] and r.json()["count"] == len(NAMED_ROBOTS) + 1
    hp = client.get("/robots/hp20d").json()
    assert hp["nq"] == 6 and len(hp["joints"]) == 6
    assert all(j["lower"] < j["upper"] for j in hp["joints"])
    assert "tool0" in hp["frames"] and hp["camera_frame"] == "camera_optical"
    urdf = client.get(hp["urdf_url"])
    assert urdf.status_code == 200 and urdf.headers["content-type"].startswith("application/xml")
    assert "<robot" in urdf.text
    assert client.get("/robots/point2d").json()["bounds"] == [[0.0, 10.0], [0.0, 10.0]]
    missing = client.get("/robots/nope")
    assert missing.status_code == 404 and missing.json()["message"] == "Robot not found"
    assert client.get("/robots/nope/urdf").status_code == 404


def test_scenes_crud(client):
    r = client.post("/scenes", json={"name": "routes-crud", "scene": SCENE})
    assert r.status_code == 201, r.text
    scene = r.json()
    sid = scene["id"]
    assert scene["scene"]["obstacles"][0]["name"] == "crate" and len(scene["digest"]) == 16
    assert client.get(f"/scenes/{sid}").json() == scene
    listed = client.get("/scenes", params={"limit": 1000}).json()
    assert sid in [s["id"] for s in listed["data"]] and listed["count"] >= 1
    dup = client.post("/scenes", json={"name": "routes-crud", "scene": {}})
    assert dup.status_code == 409 and dup.json()["field"] == "name"
    upd = client.put(f"/scenes/{sid}", json={"name": "routes-crud-2", "scene": {"obstacles": []}})
    assert upd.status_code == 200 and upd.json()["name"] == "routes-crud-2"
    assert upd.json()["scene"]["obstacles"] == [] and upd.json()["digest"] != scene["digest"]
    bad = client.put(f"/scenes/{sid}", json={"scene": {"obstacles": [{"name": "x", "shape": "box"}]}})
    assert bad.status_code == 422 and bad.json()["field"].startswith("scene.obstacles[0]")
    assert client.delete(f"/scenes/{sid}").status_code == 204
    gone = client.get(f"/scenes/{sid}")
    assert gone.status_code == 404 and gone.json()["message"] == "Scene not found"
    assert client.delete(f"/scenes/{sid}").status_code == 404
    assert client.put(f"/scenes/{sid}", json={"name": "zz"}).status_code == 404
    page = client.get("/scenes", params={"limit": 0})
    assert page.status_code == 422 and page.json()["field"] == "limit"


def test_ik_route(client):
    body = {"robot": "hp20d", "target": {"xyz": [1.0, 0.0, 1.2], "rpy": [0.0, 1.5708, 0.0]}, "seed": 1}
    r = client.post("/ik", json=body)
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["status"] == "SUCCESS" and len(res["q"]) == 6 and res["residual"] < 1e-4
    far = client.post("/ik", json={**body, "target": {"xyz": [9.0, 0.0, 0.0]}, "restarts": 2, "time_limit": 0.5})
    assert far.status_code == 200 and far.json()["status"] == "NO_IK_SOLUTION"
    bad = client.post("/ik", json={**body, "target": {"xyz": [1, 0], "rpy": [0, 0, 0]}})
    assert bad.status_code == 422 and bad.json()["field"] == "target.xyz"
    link = client.post("/ik", json={**body, "target": {"link": "no_such_link", "xyz": [1, 0, 1]}})
    assert link.status_code == 422 and link.json()["field"] == "target.link"
    planar = client.post("/ik", json={**body, "robot": "point2d"})
    assert planar.status_code == 422 and planar.json()["field"] == "robot" and "arms" in planar.json()["message"]
    assert client.post("/ik", json={**body, "scene_id": "f" * 32}).status_code == 404


def test_sleep_job_progress_log_result_and_events(client):
    r = client.post("/jobs/sleep", json={"seconds": 0.6, "steps": 6, "verbose": True})
    assert r.status_code == 202 and r.headers["location"] == r.json()["url"]
    acc = r.json()
    with client.stream("GET", acc["events_url"]) as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        events = []
        for line in stream.iter_lines():
            if line.startswith("event: "):
                events.append(line[7:])
            if line.startswith("data: ") and events[-1] == "end":
                final = json.loads(line[6:])
                break
    assert events[0] == "progress" and events[-1] == "end" and events.count("progress") >= 2
    assert final["state"] == "DONE" and final["result"]["steps_done"] == 6
    job = client.get(acc["url"]).json()
    assert job["state"] == "DONE" and job["progress"] == 100.0 and "step 5" in job["log"]
    assert job["started_at"] <= job["finished_at"]
    listed = client.get("/jobs", params={"state": "DONE"}).json()
    assert acc["id"] in [j["id"] for j in listed["data"]]
    again = client.delete(acc["url"])
    assert again.status_code == 409 and again.json()["field"] == "job_id"


def test_job_cancel_reaches_the_worker(client):
    acc = client.post("/jobs/sleep", json={"seconds": 20, "steps": 200}).json()
    wait_state(client, acc["url"], {"RUNNING"})
    r = client.delete(acc["url"])
    assert r.status_code == 200 and r.json()["state"] == "CANCELLED"
    assert r.json()["result"]["status"] == "CANCELLED" and r.json()["result"]["steps_done"] < 200


def test_job_that_ignores_cancel_is_killed_and_worker_respawned(client):
    before = client.get("/health").json()["pool"]
    acc = client.post("/jobs/sleep", json={"seconds": 30, "steps": 3, "ignore_cancel": True}).json()
    wait_state(client, acc["url"], {"RUNNING"})
    r = client.delete(acc["url"])
    assert r.json()["state"] == "CANCELLED" and r.json()["error"]["status"] == "CANCELLED"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        pool = client.get("/health").json()["pool"]
        if pool["alive"] == 2 and pool["killed"] == before["killed"] + 1:
            break
        time.sleep(0.1)
    assert pool["alive"] == 2 and pool["worker_pids"] != before["worker_pids"]


def test_failed_job_and_unknown_ids(client):
    acc = client.post("/jobs/sleep", json={"seconds": 0.01, "steps": 1, "fail": True}).json()
    job = wait_state(client, acc["url"], {"FAILED"})
    assert job["error"]["field"] == "fail"
    for url in ("/jobs/0123", "/missions/0123", "/servo/0123", "/missions/0123/events"):
        r = client.get(url)
        assert r.status_code == 404 and r.json()["message"] == "Job not found", url
    assert client.delete("/missions/0123").status_code == 404
    # a sleep job is not a mission
    assert client.get(f"/missions/{acc['id']}").status_code == 404


def test_viewer_redirect_absent_with_no_viewer(client):
    r = client.get("/viewer", follow_redirects=False)
    assert r.status_code == 404 and r.json()["message"] == "Viewer not running"


def test_unknown_route_and_method(client):
    assert client.get("/nope").status_code == 404
    r = client.delete("/robots")
    assert r.status_code == 405 and r.json()["status"] == "METHOD_NOT_ALLOWED"


def test_plan_inline_scene_and_scene_id(client):
    problem = {"robot": "hp20d", "scene": SCENE, "start": [0, 0, 0, 0, 0, 0], "goal": [0.3, 0.2, -0.1, 0, 0.3, 0],
               "allowed_planning_time": 2.0, "seed": 7}
    r = client.post("/plan", json=problem)
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["status"] == "SUCCESS"
    assert res["path"][0] == pytest.approx(problem["start"]) and res["path"][-1] == pytest.approx(problem["goal"])
    sid = client.post("/scenes", json={"name": "plan-scene", "scene": SCENE}).json()["id"]
    by_id = client.post("/plan", json={**{k: v for k, v in problem.items() if k != "scene"}, "scene_id": sid})
    assert by_id.status_code == 200 and by_id.json()["status"] == "SUCCESS"
    both = client.post("/plan", json={**problem, "scene_id": sid})
    assert both.status_code == 422 and both.json()["field"] == "scene_id"
    assert client.post("/plan", json={**problem, "scene": None, "scene_id": "0" * 32}).status_code == 404
    short = client.post("/plan", json={**problem, "goal": [0, 0, 0]})
    assert short.status_code == 422 and short.json()["field"].startswith("goal")
    slow = client.post("/plan", json={**problem, "allowed_planning_time": 50})
    assert slow.status_code == 422 and slow.json()["field"] == "allowed_planning_time"
    files = client.post("/plan", json={**problem, "robot": {"urdf": "/etc/passwd"}})
    assert files.status_code == 422 and files.json()["field"] == "robot"



def test_plan_returns_the_timed_trajectory_when_asked(client):
    problem = {"robot": "hp20d", "scene": SCENE, "start": [0, 0, 0, 0, 0, 0], "goal": [0.3, 0.2, -0.1, 0, 0.3, 0],
               "allowed_planning_time": 2.0, "seed": 7, "trajectory": {"rate_hz": 50}}
    r = client.post("/plan", json=problem)
    assert r.status_code == 200, r.text
    res = r.json()
    traj = res["trajectory"]
    assert res["status"] == "SUCCESS" and traj["rate_hz"] == 50 and traj["certified"] is True
    assert len(traj["t"]) == len(traj["q"]) == len(traj["qd"]) == len(traj["qdd"]) > 2
    assert traj["q"][0] == pytest.approx(problem["start"]) and traj["q"][-1] == pytest.approx(problem["goal"])
    assert traj["qd"][0] == [0.0] * 6 and traj["qd"][-1] == [0.0] * 6
    assert client.post("/plan", json={**problem, "trajectory": False}).json().get("trajectory") is None
    for patch, field in [({"trajectory": {"rate_hz": 0}}, "trajectory.rate_hz"),
                         ({"limits": {"acceleration": [1.0] * 5}}, "limits.acceleration"),
                         ({"limits": {"acceleration": [1.0, 1, 1, 1, 1, -2]}}, "limits.acceleration[5]")]:
        bad = client.post("/plan", json={**problem, **patch})
        assert bad.status_code == 422 and bad.json()["field"] == field, bad.text

def test_servo_job(client):
    r = client.post("/servo", json=SERVO)
    assert r.status_code == 202, r.text
    acc = r.json()
    job = wait_state(client, acc["url"], {"DONE", "FAILED"}, timeout=60)
    assert job["state"] == "DONE", job
    assert job["result"]["status"] == "CONVERGED" and job["progress"] == 100.0
    assert client.get(f"/missions/{acc['id']}").status_code == 404  # kind-specific view
    assert acc["id"] in [j["id"] for j in client.get("/servo").json()["data"]]
    bad = client.post("/servo", json={**SERVO, "features": "magic"})
    assert bad.status_code == 422 and bad.json()["field"] == "features"


def test_mission_job_and_cancel(client):
    from servoplan.mission import default_mission

    mission = {**default_mission(), "allowed_planning_time": 2.0}
    over = client.post("/missions", json=default_mission())  # 5 s of planning: over this server's 2 s cap
    assert over.status_code == 422 and over.json()["field"] == "allowed_planning_time"
    r = client.post("/missions", json=mission)
    assert r.status_code == 202, r.text
    acc = r.json()
    wait_state(client, acc["url"], {"RUNNING"}, timeout=30)
    time.sleep(0.5)
    job = client.delete(acc["url"]).json()
    assert job["state"] in {"CANCELLED", "DONE"}
    bad = client.post("/missions", json={**mission, "start": [0, 0]})
    assert bad.status_code == 422 and bad.json()["field"].startswith("start")


def test_openapi_documents_every_route_with_examples(client):
    spec = client.get("/openapi.json").json()
    paths = set(spec["paths"])
    for p in ("/health", "/robots", "/robots/{name}", "/scenes", "/scenes/{scene_id}", "/plan", "/ik", "/servo",
              "/missions", "/missions/{job_id}", "/missions/{job_id}/events", "/viewer"):
        assert p in paths, p
    plan_schema = spec["components"]["schemas"]["PlanBody"]
    assert plan_schema["examples"][0]["robot"] == "hp20d"
    assert httpx.get(client.base_url.join("/docs")).status_code == 200


def test_client_disconnect_cancels_the_synchronous_plan(server, client):
    # RRT* keeps optimising for its whole time budget unless stopped
    blocked = {"robot": "hp20d", "scene": SCENE, "start": [0, 0, 0, 0, 0, 0], "goal": [0.3, 0.2, -0.1, 0, 0.3, 0],
               "allowed_planning_time": 2.0, "seed": 1, "planner": "rrtstar"}
    before = client.get("/health").json()["pool"]["cancelled"]
    with pytest.raises(httpx.ReadTimeout):
        httpx.post(server.url + "/plan", json=blocked, timeout=0.4)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and client.get("/health").json()["pool"]["cancelled"] == before:
        time.sleep(0.1)
    assert client.get("/health").json()["pool"]["cancelled"] == before + 1
