"""Concurrent requests against the real uvicorn process: every answer right, none lost or crossed."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np

from servoplan.robot.kinematics import fk
from servoplan.robot.model import load_robot


def test_concurrent_ik_requests_each_get_their_own_answer(server):
    robot = load_robot("hp20d")
    rng = np.random.default_rng(5)
    qs = robot.random_configurations(rng, 24) * 0.5
    targets = [fk(robot, q) for q in qs]

    def one(i: int) -> tuple[int, dict]:
        T = targets[i]
        from servoplan.robot.scene import rpy_from_matrix

        body = {"robot": "hp20d", "q0": list(qs[i] * 0.9), "seed": i,
                "target": {"xyz": list(T[:3, 3]), "rpy": list(rpy_from_matrix(T[:3, :3]))}}
        with httpx.Client(base_url=server.url, timeout=60) as c:
            r = c.post("/ik", json=body)
            return r.status_code, r.json()

    with ThreadPoolExecutor(12) as ex:
        results = list(ex.map(one, range(len(qs))))
    assert all(code == 200 for code, _ in results), results
    for i, (_, res) in enumerate(results):
        assert res["status"] == "SUCCESS", res
        reached = fk(robot, np.array(res["q"]))
        assert np.allclose(reached[:3, 3], targets[i][:3, 3], atol=1e-4), i


def test_concurrent_scene_writes_and_job_submissions(server):
    def make(i: int) -> int:
        with httpx.Client(base_url=server.url, timeout=60) as c:
            return c.post("/scenes", json={"name": f"conc-{i}", "scene": {"obstacles": []}}).status_code

    def job(i: int) -> str:
        with httpx.Client(base_url=server.url, timeout=60) as c:
            return c.post("/jobs/sleep", json={"seconds": 0.02, "steps": 1}).json()["id"]

    with ThreadPoolExecutor(16) as ex:
        codes = list(ex.map(make, range(40)))
        ids = list(ex.map(job, range(30)))
    assert codes == [201] * 40
    with httpx.Client(base_url=server.url, timeout=60) as c:
        names = {s["name"] for s in c.get("/scenes", params={"limit": 1000}).json()["data"]}
        assert {f"conc-{i}" for i in range(40)} <= names
        # duplicates raced from many clients: exactly one wins
        with ThreadPoolExecutor(8) as ex:
            dup = list(ex.map(lambda _: c.post("/scenes", json={"name": "race", "scene": {}}).status_code, range(8)))
        assert sorted(dup) == [201] + [409] * 7
        import time

        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            states = [c.get(f"/jobs/{i}").json()["state"] for i in ids]
            if all(s == "DONE" for s in states):
                break
            time.sleep(0.2)
        assert states == ["DONE"] * 30
