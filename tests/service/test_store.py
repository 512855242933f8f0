"""The store on SQLite and on a real PostgreSQL server: migrations, CRUD, conflicts, recovery, leases."""

from __future__ import annotations

import sqlite3
import threading
import time

import pytest
from sqlalchemy import text

from servoplan.contract.errors import Conflict, NotFound
from servoplan.service.store import SCHEMA_VERSION, Store


@pytest.fixture(params=["sqlite", "postgresql"])
def target(request, tmp_path):
    """Where a fresh store lives: a SQLite file or a new database on the session's PostgreSQL server."""
    if request.param == "sqlite":
        return tmp_path / "db.sqlite3"
    return request.getfixturevalue("pg_url")


def test_fresh_store_is_at_the_latest_version(target):
    store = Store(target)
    assert store.version() == SCHEMA_VERSION == 3
    if store.dialect == "sqlite":
        mode = sqlite3.connect(target).execute("PRAGMA journal_mode").fetchone()[0]
        assert mode == "wal"
    else:
        assert store.dialect == "postgresql"
    store.close()


def _open_at(target, version):
    """A store as servoplan with schema ``version`` left it."""
    from sqlalchemy import create_engine

    from servoplan.service.store import database_url

    store = Store.__new__(Store)
    store.url = database_url(target)
    store.dialect = store.url.split(":", 1)[0].split("+", 1)[0]
    store.path = None
    store.engine = create_engine(store.url)
    store.migrate(target=version)
    return store


def test_migrations_from_version_1_keep_rows(target):
    s1 = _open_at(target, 1)
    with s1.engine.begin() as conn:
        conn.execute(text("INSERT INTO jobs (id, kind, state, progress, stage, log, request, created_at) "
                          "VALUES ('j1', 'sleep', 'DONE', 100, 'done', '[]', '{}', 1.0)"))
        assert conn.execute(text("SELECT version FROM schema_version")).scalar() == 1
    s1.engine.dispose()
    store = Store(target)  # migrates 1 -> 2 -> 3
    assert store.version() == 3
    job = store.get_job("j1")
    assert job["state"] == "DONE" and job["scene_id"] is None
    assert store.job_meta("j1")["attempts"] == 0
    store.close()


def test_replicas_opening_together_migrate_once(pg_url):
    """Four stores opened at once on an empty PostgreSQL database migrate once (the advisory lock)."""
    target = pg_url
    errors, stores = [], []

    def open_one():
        try:
            stores.append(Store(target))
        except Exception as exc:
            errors.append(exc)

    threads = [threading.Thread(target=open_one) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors, errors
    assert all(s.version() == SCHEMA_VERSION for s in stores)
    with stores[0].engine.connect() as conn:
        assert conn.execute(text("SELECT count(*) FROM schema_version")).scalar() == 1
    for s in stores:
        s.close()


def test_newer_database_is_refused(target):
    store = Store(target)
    with store.engine.begin() as conn:
        conn.execute(text("UPDATE schema_version SET version = 99"))
    store.close()
    with pytest.raises(RuntimeError, match="newer"):
        Store(target)


def test_scene_crud_and_conflicts(target):
    store = Store(target)
    a = store.create_scene(name="a", scene={"obstacles": []}, digest="d1")
    with pytest.raises(Conflict):
        store.create_scene(name="a", scene={}, digest="d2")
    b = store.create_scene(name="b", scene={}, digest="d3")
    with pytest.raises(Conflict):
        store.update_scene(b["id"], name="a")
    assert store.update_scene(a["id"], scene={"obstacles": [1]}, digest="d4")["digest"] == "d4"
    data, count = store.list_scenes(limit=1)
    assert count == 2 and len(data) == 1 and data[0]["id"] == a["id"]
    store.delete_scene(a["id"])
    with pytest.raises(NotFound, match="Scene not found"):
        store.get_scene(a["id"])
    with pytest.raises(Conflict):
        store.create_scene(name="c", scene={}, digest="x", max_scenes=1)
    store.close()


def test_recover_marks_running_and_queued_jobs_aborted(target):
    store = Store(target)
    done = store.create_job(kind="sleep", request={})
    store.update_job(done["id"], state="DONE", result={"ok": True})
    running = store.create_job(kind="sleep", request={})
    store.update_job(running["id"], state="RUNNING")
    queued = store.create_job(kind="servo", request={"a": 1})
    assert store.recover() == 2
    assert store.get_job(done["id"])["state"] == "DONE"
    assert store.get_job(running["id"])["state"] == "ABORTED"
    assert store.get_job(queued["id"])["error"]["status"] == "ABORTED"
    assert store.job_request(queued["id"]) == {"a": 1}
    assert store.recover() == 0
    assert store.list_jobs(state="ABORTED")[1] == 2 and store.list_jobs(kind="servo")[1] == 1
    # with the queue: only old jobs without a lease (an embedded service's leftovers) are aborted
    leased = store.create_job(kind="sleep", request={})["id"]
    store.enqueue_job(leased, budget_s=5, requeue_after_s=600)
    fresh = store.create_job(kind="sleep", request={})["id"]
    old = store.create_job(kind="sleep", request={})["id"]
    store.update_job(old, created_at=time.time() - 120)
    assert store.recover(unleased_before=time.time() - 60) == 1
    assert [store.get_job(j)["state"] for j in (leased, fresh, old)] == ["QUEUED", "QUEUED", "ABORTED"]
    store.close()


def test_nan_never_reaches_the_database(target):
    store = Store(target)
    job = store.create_job(kind="sleep", request={})
    with pytest.raises(ValueError):
        store.update_job(job["id"], result={"x": float("nan")})
    assert store.get_job(job["id"])["result"] is None
    store.close()


def test_one_claim_wins_and_an_expired_lease_is_retried_then_failed(target):
    store = Store(target)
    job = store.create_job(kind="sleep", request={})["id"]
    store.enqueue_job(job, budget_s=5.0, requeue_after_s=600)
    claims = [store.claim_job(job, w, lease_s=0.3) for w in ("w1", "w2")]
    assert claims[0]["attempts"] == 1 and claims[0]["worker"] == "w1" and claims[1] is None
    assert store.heartbeat_job(job, "w1", 1, 0.3, progress=40.0, stage="sleep", log=["step"]) == (True, False)
    assert store.heartbeat_job(job, "w2", 1, 0.3) == (False, False)  # not w2's
    time.sleep(0.4)
    assert store.reap(max_attempts=2, requeue_after_s=600) == [(job, "sleep", 5.0)]
    assert store.get_job(job)["state"] == "QUEUED"
    assert store.heartbeat_job(job, "w1", 1, 0.3)[0] is False  # w1 lost it
    assert not store.finish_job(job, "w1", 1, state="DONE")  # and may not write a result
    assert store.claim_job(job, "w2", lease_s=0.3)["attempts"] == 2
    time.sleep(0.4)
    assert store.reap(max_attempts=2, requeue_after_s=600) == []
    failed = store.get_job(job)
    assert failed["state"] == "FAILED" and failed["error"]["status"] == "WORKER_LOST"
    assert any("retrying, attempt 2 of 2" in line for line in failed["log"])
    store.close()


def test_cancel_flags_a_running_job_and_cancels_a_queued_one(target):
    store = Store(target)
    queued = store.create_job(kind="sleep", request={})["id"]
    running = store.create_job(kind="sleep", request={})["id"]
    store.claim_job(running, "w1", lease_s=30)
    assert store.request_cancel(queued) == "CANCELLED"
    assert store.get_job(queued)["state"] == "CANCELLED" and store.claim_job(queued, "w2", 30) is None
    assert store.request_cancel(running) == "RUNNING"
    assert store.heartbeat_job(running, "w1", 1, 30) == (True, True)
    assert store.finish_job(running, "w1", 1, state="CANCELLED", stage="cancelled", finished_at=time.time())
    assert store.request_cancel(running) is None
    store.close()
