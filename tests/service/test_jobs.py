"""The worker pool directly (real spawned processes; the tests' ``sleep`` job kind from the plugin in
``tests/support/jobs.py``): affinity, crash, timeout, queue, job plugins, the shipped ``plan`` kind."""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from servoplan.contract.errors import Busy
from servoplan.service import jobs
from servoplan.service.jobs import JobEvents, JobManager, clean_json
from servoplan.service.store import Store
from tests.support.jobs import PLUGIN, WARMUP_ENV


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    store = Store(tmp_path_factory.mktemp("jobs") / "db.sqlite3")
    jm = JobManager(workers=2, queue_size=2, store=store, cancel_grace_s=0.5, plugins=[PLUGIN])
    jm.start()
    assert jm.wait_ready(120)
    yield jm
    jm.shutdown()


def _wait(task, timeout=30.0):
    return task.future.result(timeout=timeout)


def test_same_scene_goes_to_the_same_idle_worker(pool):
    a = [_wait(pool.submit("sleep", {"seconds": 0.01, "steps": 1}, affinity="scene-A")) for _ in range(4)]
    b = [_wait(pool.submit("sleep", {"seconds": 0.01, "steps": 1}, affinity="scene-B")) for _ in range(4)]
    workers_a = {r["result"]["worker"] for r in a}
    workers_b = {r["result"]["worker"] for r in b}
    assert len(workers_a) == 1 and len(workers_b) == 1


def test_crashing_job_fails_and_the_worker_is_replaced(pool):
    pids = pool.status()["worker_pids"]
    out = _wait(pool.submit("sleep", {"seconds": 0.01, "steps": 1, "crash": True}))
    assert out["state"] == "FAILED" and out["error"]["status"] == "INTERNAL"
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and pool.status()["alive"] < 2:
        time.sleep(0.05)
    assert pool.status()["alive"] == 2 and pool.status()["worker_pids"] != pids
    assert _wait(pool.submit("sleep", {"seconds": 0.01, "steps": 1}))["state"] == "DONE"


def test_over_budget_task_is_stopped(pool):
    t0 = time.monotonic()
    out = _wait(pool.submit("sleep", {"seconds": 30, "steps": 300}, budget_s=0.5))
    assert time.monotonic() - t0 < 5
    # the job saw should_stop() and returned early
    assert out["state"] == "DONE" and out["result"]["status"] == "CANCELLED"
    hard = _wait(pool.submit("sleep", {"seconds": 30, "steps": 3, "ignore_cancel": True}, budget_s=0.3))
    assert hard["state"] == "FAILED" and hard["error"]["status"] == "TIMED_OUT"


@contextlib.contextmanager
def _warming_pool(monkeypatch: pytest.MonkeyPatch, store: Store | None = None) -> Iterator[JobManager]:
    """A one-worker pool whose worker has imported the planning stack and is in a 3 s warm-up (the plugin's)."""
    monkeypatch.setenv(WARMUP_ENV, "3")
    jm = JobManager(workers=1, queue_size=4, store=store, cancel_grace_s=0.5, plugins=[PLUGIN])
    jm.start()
    try:
        deadline = time.monotonic() + 120
        while jm.status()["ready"] < 1:
            assert time.monotonic() < deadline, "the worker never imported the planning stack"
            time.sleep(0.05)
        yield jm
    finally:
        jm.shutdown()


def test_a_task_queued_while_its_worker_warms_up_keeps_its_whole_budget(monkeypatch):
    # a worker as slow to warm up as one compiling numba's kernels on a fresh machine: the task waits for it, and
    # its budget starts when it starts (it used to start at dispatch: the task timed out and the worker was killed
    # mid-warm-up, over and over)
    with _warming_pool(monkeypatch) as jm:
        assert jm.status()["warm"] == 0
        t0 = time.monotonic()
        out = _wait(jm.submit("sleep", {"seconds": 0.2, "steps": 2}, budget_s=1.0), timeout=180)
        assert out["state"] == "DONE" and out["result"]["status"] == "DONE", out
        assert time.monotonic() - t0 > 2.5  # it did wait for the warm-up
        status = jm.status()
        assert status["warm"] == 1 and status["killed"] == 0
        hard = _wait(jm.submit("sleep", {"seconds": 30, "steps": 3, "ignore_cancel": True}, budget_s=0.3))
        assert hard["state"] == "FAILED" and hard["error"]["status"] == "TIMED_OUT"  # the budget holds once started


def test_a_job_cancelled_while_its_worker_warms_up_stops_without_a_kill(monkeypatch, tmp_path):
    # the cancel reaches the job on its first poll once the worker starts it; its grace counts from that start, so
    # the warming worker is not killed for a job that stops by itself
    with _warming_pool(monkeypatch, store=Store(tmp_path / "db.sqlite3")) as jm:
        job_id = jm.store.create_job(kind="sleep", request={"seconds": 5, "steps": 50})["id"]
        task = jm.submit("sleep", {"seconds": 5, "steps": 50}, job_id=job_id, budget_s=30)
        time.sleep(1.0)  # dispatched to the warming worker, not started
        assert task.worker is not None and task.started is None
        assert jm.cancel(job_id)
        out = _wait(task, timeout=180)
        assert out["state"] == "CANCELLED", out
        assert jm.status()["killed"] == 0


def test_jobs_keep_a_worker_free_for_sync_calls_and_the_queue_is_bounded(pool):
    ids = [pool.store.create_job(kind="sleep", request={})["id"] for _ in range(3)]
    tasks = [pool.submit("sleep", {"seconds": 5, "steps": 50}, job_id=i) for i in ids]
    # 2 workers: one runs a job, the other stays for synchronous calls; 2 jobs wait (queue_size 2)
    assert pool.status()["busy"] == 1 and pool.status()["pending"] == 2
    with pytest.raises(Busy):
        pool.submit("sleep", {"seconds": 5}, job_id=pool.store.create_job(kind="sleep", request={})["id"])
    t0 = time.monotonic()
    assert _wait(pool.submit("sleep", {"seconds": 0.01, "steps": 1}))["state"] == "DONE"
    assert time.monotonic() - t0 < 3
    for i in ids:
        assert pool.cancel(i)
    for t in tasks:
        assert _wait(t)["state"] == "CANCELLED"
    assert pool.status()["pending"] == 0 and not pool.cancel(ids[0])
    assert [pool.store.get_job(i)["state"] for i in ids] == ["CANCELLED"] * 3


def test_persisted_job_progress_reaches_the_store(pool):
    rec = pool.store.create_job(kind="sleep", request={})
    task = pool.submit("sleep", {"seconds": 1.2, "steps": 12, "verbose": True}, job_id=rec["id"])
    time.sleep(0.9)
    mid = pool.store.get_job(rec["id"])
    assert mid["state"] == "RUNNING" and 0 < mid["progress"] < 100 and mid["log"]
    _wait(task)
    end = pool.store.get_job(rec["id"])
    assert end["state"] == "DONE" and end["progress"] == 100 and end["result"]["steps_done"] == 12


def test_job_events_protocol_throttles_and_clamps():
    sent = []
    ev = JobEvents(sent.append, seq=7, budget_s=None)
    ev.progress("plan", 10.0)
    ev.progress("plan", 11.0)  # same stage within the interval: dropped
    ev.progress("plan", 250.0, message="note")  # a message always goes; percent clamped
    ev.progress("search")
    ev.roadmap(np.zeros((5, 6)), np.zeros((3, 2), int), np.zeros(3, np.int8))
    ev.candidate(np.zeros((4, 6)), True)
    ev.solution(np.zeros((3, 6)))
    ev.stage({"name": "servo", "status": "CONVERGED", "time_s": 1.5})
    ev.log("hello")
    assert sent[0] == ("progress", 7, "plan", 10.0, None)
    assert sent[1] == ("progress", 7, "plan", 100.0, "note")
    assert ("log", 7, "hello") in sent
    assert any(m[0] == "progress" and m[4] and "CONVERGED" in m[4] for m in sent)


def test_clean_json_removes_nan_and_numpy():
    out = clean_json({"a": np.float64("nan"), "b": np.arange(3), "c": (1, math.inf), "d": np.int32(4)})
    assert out == {"a": None, "b": [0, 1, 2], "c": [1, None], "d": 4}


def test_the_shipped_job_table_has_only_product_kinds():
    assert {"plan", "ik", "servo", "mission"} == jobs.BUILTIN_KINDS
    with pytest.raises(ValueError, match="built in"):
        jobs.register_kind("plan", lambda *a: {})
    with pytest.raises(ValueError, match="no such file"):
        jobs.load_plugins(["/nonexistent/plugin.py"])


def test_a_plugin_reaches_the_workers_and_settings_name_plugins(tmp_path, monkeypatch):
    from servoplan.service.settings import Settings

    plugin = tmp_path / "echo_plugin.py"
    plugin.write_text(
        "import os\n"
        "from servoplan.service.jobs import register_kind\n"
        "register_kind('echo', lambda payload, events, should_stop, state: {'echo': payload, 'pid': os.getpid()})\n")
    monkeypatch.setenv("SERVOPLAN_JOB_PLUGINS", f" {plugin} , {PLUGIN},{plugin}")
    plugins = jobs.split_plugins(Settings().job_plugins)
    assert plugins == [str(plugin), PLUGIN] and jobs.split_plugins(None) == []
    jm = JobManager(workers=1, queue_size=1, plugins=plugins)
    try:
        assert "echo" in jobs.KINDS and jm.plugins == plugins
        jm.start()
        assert jm.wait_ready(120)
        out = _wait(jm.submit("echo", {"x": 1}))
        assert out["state"] == "DONE" and out["result"]["echo"] == {"x": 1}
        assert out["result"]["pid"] in jm.status()["worker_pids"]
    finally:
        jm.shutdown()
        jobs.KINDS.pop("echo", None)


def test_a_plan_job_takes_a_plan_request_and_answers_a_plan_result(pool):
    request = json.loads((Path(__file__).resolve().parents[2] / "examples" / "point2d_problem.json").read_text())
    out = _wait(pool.submit("plan", request), timeout=120)
    assert out["state"] == "DONE", out
    result = out["result"]
    assert result["status"] == "SUCCESS"
    path = np.asarray(result["path"], float)
    assert np.allclose(path[0], request["start"]) and np.allclose(path[-1], request["goal"])
    bad = _wait(pool.submit("plan", {**request, "start": [0.1]}), timeout=60)
    assert bad["state"] == "FAILED" and bad["error"]["field"] == "start"
