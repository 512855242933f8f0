"""Queue-full 503 + Retry-After, and persistence across ``kill -9``: scenes and finished jobs survive,
jobs that were running come back ``ABORTED`` (real uvicorn processes on one data dir)."""

from __future__ import annotations

import os
import time

import pytest

from tests.service.conftest import Server, wait_state


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    srv = Server(tmp_path_factory.mktemp("small"), workers=1,
                 env={"SERVOPLAN_QUEUE_SIZE": "1", "SERVOPLAN_RETRY_AFTER_S": "3"}).start()
    yield srv
    srv.stop()


def test_queue_full_answers_503_with_retry_after(small):
    with small.client() as c:
        running = c.post("/jobs/sleep", json={"seconds": 20, "steps": 100}).json()
        wait_state(c, running["url"], {"RUNNING"})
        queued = c.post("/jobs/sleep", json={"seconds": 20, "steps": 100})
        assert queued.status_code == 202
        full = c.post("/jobs/sleep", json={"seconds": 1})
        assert full.status_code == 503
        assert full.headers["retry-after"] == "3" and full.json()["status"] == "BUSY"
        assert c.get("/health").json()["pool"]["rejected"] >= 1
        # the refused job left no row behind
        ids = [j["id"] for j in c.get("/jobs").json()["data"]]
        assert len(ids) == 2
        # a queued job cancels without ever starting
        r = c.delete(queued.json()["url"])
        assert r.json()["state"] == "CANCELLED" and r.json()["started_at"] is None
        assert c.delete(running["url"]).json()["state"] == "CANCELLED"
        assert c.post("/jobs/sleep", json={"seconds": 0.01, "steps": 1}).status_code == 202


def test_kill9_then_restart_keeps_scenes_and_finished_jobs_and_aborts_running(small):
    with small.client() as c:
        sid = c.post("/scenes", json={"name": "survivor", "scene": {"obstacles": []}}).json()["id"]
        done = c.post("/jobs/sleep", json={"seconds": 0.05, "steps": 1}).json()
        wait_state(c, done["url"], {"DONE"})
        running = c.post("/jobs/sleep", json={"seconds": 60, "steps": 600, "verbose": True}).json()
        job = wait_state(c, running["url"], {"RUNNING"})
        time.sleep(0.8)  # let some progress reach the store
        pids = c.get("/health").json()["pool"]["worker_pids"]
    small.kill9()
    # the orphaned worker notices its parent is gone and exits by itself
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    assert not any(_alive(p) for p in pids), "worker outlived the killed server"
    small.start()
    with small.client() as c:
        assert c.get(f"/scenes/{sid}").json()["name"] == "survivor"
        assert c.get(done["url"]).json()["state"] == "DONE"
        job = c.get(running["url"]).json()
        assert job["state"] == "ABORTED" and job["error"]["status"] == "ABORTED" and job["finished_at"]
        assert job["started_at"] is not None
        listed = {j["id"]: j["state"] for j in c.get("/jobs").json()["data"]}
        assert listed[done["id"]] == "DONE" and listed[running["id"]] == "ABORTED"
        assert "RUNNING" not in listed.values() and "QUEUED" not in listed.values()


def _alive(pid: int | None) -> bool:
    if pid is None:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead for our purpose
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False
