"""Scale-out on real servers: two ``servoplan serve`` replicas and two ``servoplan worker`` processes sharing one
Redis queue and one PostgreSQL store; cancel across replicas; ``kill -9`` of the worker running a mission;
a restart of everything with the results still there."""

from __future__ import annotations

import json
import os
import time

import pytest

from servoplan.service.store import Store
from tests.service.conftest import Server, Worker, wait_state


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


class Cluster:
    """Redis + PostgreSQL + 2 services + 2 workers; every piece restartable."""

    def __init__(self, tmp, pg_server) -> None:
        from tests.support.localservers import RedisServer

        self.pg = pg_server
        self.db_url = pg_server.create_database(f"cluster_{os.getpid()}_{time.monotonic_ns()}")
        self.redis = RedisServer(tmp / "redis").start()
        self.env = {"SERVOPLAN_QUEUE_URL": self.redis.url, "SERVOPLAN_DATABASE_URL": self.db_url,
                    "SERVOPLAN_LEASE_S": "2", "SERVOPLAN_REAP_INTERVAL_S": "0.5", "SERVOPLAN_MAX_ATTEMPTS": "2",
                    "SERVOPLAN_MAX_PLANNING_TIME": "5", "SERVOPLAN_CANCEL_GRACE_S": "2"}
        self.services = [Server(tmp / f"svc{i}", workers=1, env=self.env) for i in range(2)]
        self.workers = [Worker(tmp / "workers", self.env) for _ in range(2)]

    def start(self) -> Cluster:
        for s in self.services:
            s.start()
        for w in self.workers:
            w.start()
        return self

    def stop(self) -> None:
        for w in self.workers:
            w.stop()
        for s in self.services:
            s.stop()
        self.redis.stop()

    def store(self) -> Store:
        return Store(self.db_url)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory, pg_server):
    c = Cluster(tmp_path_factory.mktemp("cluster"), pg_server)
    try:
        yield c.start()
    finally:
        c.stop()


def test_jobs_from_either_service_run_on_both_workers_and_show_on_both(cluster):
    a, b = cluster.services
    with a.client() as ca, b.client() as cb:
        first = ca.post("/jobs/sleep", json={"seconds": 2.0, "steps": 10, "verbose": True})
        assert first.status_code == 202 and first.headers["location"] == first.json()["url"]
        accepted = [first.json()] + [(ca if i % 2 else cb).post("/jobs/sleep", json={"seconds": 0.6, "steps": 6}).json()
                                     for i in range(1, 6)]
        assert all(acc["state"] == "QUEUED" for acc in accepted)
        # progress of a running job flows through the store to the replica that did not submit it, live (SSE)
        with cb.stream("GET", accepted[0]["events_url"]) as stream:
            events, progress = [], []
            for line in stream.iter_lines():
                if line.startswith("event: "):
                    events.append(line[7:])
                elif line.startswith("data: "):
                    data = json.loads(line[6:])
                    if events[-1] == "end":
                        final = data
                        break
                    progress.append((data["state"], data["progress"]))
        assert events[-1] == "end" and final["state"] == "DONE" and final["result"]["steps_done"] == 10
        assert any(state == "RUNNING" and 0 < pct < 100 for state, pct in progress), progress
        assert [p for _, p in progress] == sorted(p for _, p in progress)  # never goes back
        pids = set()
        for i, acc in enumerate(accepted):
            other = ca if i % 2 == 0 else cb  # read back from the other replica
            job = wait_state(other, acc["url"], {"DONE", "FAILED"}, timeout=60)
            assert job["state"] == "DONE", job
            assert job["result"]["status"] == "DONE" and job["progress"] == 100.0
            pids.add(job["result"]["pid"])
        assert len(pids) == 2, f"both workers should have run jobs: {pids}"
        # the same JSON as the embedded service: GET, the SSE end event and the list carry the same fields
        assert set(final) == set(ca.get(accepted[0]["url"]).json()) and "step 9" in final["log"]
        ids = {acc["id"] for acc in accepted}
        for c in (ca, cb):
            listed = {j["id"]: j["state"] for j in c.get("/jobs", params={"limit": 1000}).json()["data"]}
            assert ids <= set(listed) and {listed[i] for i in ids} == {"DONE"}
        health = cb.get("/health").json()
        assert health["status"] == "ok" and health["schema_version"] == 3


def test_cancel_through_b_of_jobs_submitted_through_a(cluster):
    a, b = cluster.services
    with a.client() as ca, b.client() as cb:
        long = [ca.post("/jobs/sleep", json={"seconds": 30, "steps": 300}).json() for _ in range(2)]
        for acc in long:
            wait_state(cb, acc["url"], {"RUNNING"}, timeout=30)
        queued = ca.post("/jobs/sleep", json={"seconds": 30, "steps": 300}).json()
        time.sleep(0.5)
        assert cb.get(queued["url"]).json()["state"] == "QUEUED"  # both workers busy
        r = cb.delete(queued["url"])
        assert r.status_code == 200 and r.json()["state"] == "CANCELLED" and r.json()["started_at"] is None
        for acc in long:
            job = cb.delete(acc["url"]).json()
            assert job["state"] == "CANCELLED", job
            assert job["result"]["status"] == "CANCELLED" and job["result"]["steps_done"] < 300
        assert ca.delete(long[0]["url"]).status_code == 409
        assert ca.get(long[1]["url"]).json()["state"] == "CANCELLED"


def test_a_bench_grid_fans_out_over_the_queue_as_plan_jobs_and_matches_in_process(cluster):
    from servoplan.bench import common as C
    from servoplan.bench.fanout import FanOut, plan_job_run

    problems = C.arm_problem_set("hp20d", 1, seed=0, families=("easy", "narrow"))
    grid = [(p.request(planner, 5.0, 11), planner) for p in problems for planner in ("lazyprm", "rrtconnect")]
    seen = []
    with FanOut(cluster.redis.url, cluster.db_url) as fan:
        jobs = fan.run("plan", [req for req, _ in grid], budget_s=60, on_done=lambda i, job: seen.append(i),
                       timeout_s=90)
    assert sorted(seen) == list(range(len(grid)))
    assert all(j["state"] == "DONE" and j["kind"] == "plan" for j in jobs)
    runs = [plan_job_run(j, label) for j, (_, label) in zip(jobs, grid, strict=True)]
    assert [r.planner for r in runs] == [label for _, label in grid]
    for run, (req, label) in zip(runs, grid, strict=True):
        local = C.run_plan(req, label=label)
        assert run.status == local.status == "SUCCESS"
        assert run.path_nodes >= 2 and run.collision_checks > 0


def test_worker_command_refuses_bad_options():
    import json
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith("SERVOPLAN_")}
    for args, field in ((["--concurrency", "0", "--queue-url", "redis://127.0.0.1:1/0"], "concurrency"),
                        ([], "queue_url"), (["--queue-url", "http://x"], "queue_url")):
        r = subprocess.run([sys.executable, "-m", "servoplan.cli", "worker", *args], env=env, capture_output=True,
                           text=True, timeout=60, stdin=subprocess.DEVNULL)
        assert r.returncode == 2, r.stderr
        assert json.loads(r.stdout)["field"] == field


def test_sigterm_drains_a_worker_its_running_job_finishes_on_the_other(cluster):
    a, b = cluster.services
    with a.client() as ca:
        acc = ca.post("/jobs/sleep", json={"seconds": 3.0, "steps": 30}).json()
        wait_state(ca, acc["url"], {"RUNNING"}, timeout=30)
        store = cluster.store()
        try:
            pid = int(store.job_meta(acc["id"])["worker"].rsplit(":", 1)[1])
            stopping = next(w for w in cluster.workers if w.pid == pid)
            other = next(w for w in cluster.workers if w is not stopping)
            assert stopping.stop() == 0
            job = wait_state(ca, acc["url"], {"DONE", "FAILED"}, timeout=60)
            meta = store.job_meta(acc["id"])
        finally:
            store.close()
        assert job["state"] == "DONE" and job["result"]["steps_done"] == 30
        assert meta["attempts"] == 1 and meta["worker"].endswith(f":{other.pid}")  # the drained run is not counted
        assert any("handed back to the queue" in line for line in job["log"]), job["log"]
    stopping.start()


def test_kill9_of_the_worker_running_a_mission_retries_it_elsewhere(cluster):
    from servoplan.mission import default_mission

    a, b = cluster.services
    mission = {**default_mission(), "allowed_planning_time": 2.0}
    with a.client() as ca, b.client() as cb:
        acc = ca.post("/missions", json=mission)
        assert acc.status_code == 202, acc.text
        acc = acc.json()
        wait_state(cb, acc["url"], {"RUNNING"}, timeout=30)
        time.sleep(1.0)  # mid-mission
        store = cluster.store()
        try:
            meta = store.job_meta(acc["id"])
            assert meta["state"] == "RUNNING" and meta["attempts"] == 1
            pid = int(meta["worker"].rsplit(":", 1)[1])
            victim = next(w for w in cluster.workers if w.pid == pid)
            survivor = next(w for w in cluster.workers if w is not victim)
            victim.kill9()
            assert not _alive(pid)
            # never lost, never stuck RUNNING: retried on the survivor (attempt 2) or FAILED with a reason
            job = wait_state(cb, acc["url"], {"DONE", "FAILED"}, timeout=60)
            meta = store.job_meta(acc["id"])
        finally:
            store.close()
        assert any("lost (lease expired); retrying, attempt 2 of 2" in line for line in job["log"]), job["log"]
        if job["state"] == "DONE":  # the survivor ran attempt 2 to its end
            assert meta["attempts"] == 2 and meta["worker"].endswith(f":{survivor.pid}")
            assert isinstance(job["result"]["status"], str) and "stages" in job["result"]
        else:
            assert job["error"]["status"] and job["error"]["message"]
        assert ca.get(acc["url"]).json()["state"] == job["state"]
        victim.start()  # back to two workers for the next test


def test_restart_of_everything_keeps_scenes_results_and_queued_jobs(cluster):
    a, b = cluster.services
    with a.client() as ca, b.client() as cb:
        sid = ca.post("/scenes", json={"name": f"survivor-{time.monotonic_ns()}", "scene": {"obstacles": []}}).json()
        done = cb.post("/jobs/sleep", json={"seconds": 0.1, "steps": 2}).json()
        finished = wait_state(ca, done["url"], {"DONE"}, timeout=30)
    for w in cluster.workers:
        assert w.stop() == 0  # SIGTERM: a clean exit
    with a.client() as ca:  # no worker now: this job waits in Redis across the restart
        waiting = ca.post("/jobs/sleep", json={"seconds": 0.1, "steps": 2}).json()
        assert ca.get(waiting["url"]).json()["state"] == "QUEUED"
    for s in cluster.services:
        s.stop()
    cluster.redis.stop()
    cluster.pg.stop()
    cluster.pg.start()
    cluster.redis.start()
    cluster.start()
    a, b = cluster.services
    with a.client() as ca, b.client() as cb:
        for c in (ca, cb):
            assert c.get(f"/scenes/{sid['id']}").json()["name"] == sid["name"]
            again = c.get(done["url"]).json()
            assert again["state"] == "DONE" and again["result"] == finished["result"]
        job = wait_state(cb, waiting["url"], {"DONE", "FAILED"}, timeout=60)
        assert job["state"] == "DONE", job
        listed = [j["state"] for j in ca.get("/jobs", params={"limit": 1000}).json()["data"]]
        assert "RUNNING" not in listed and "QUEUED" not in listed
