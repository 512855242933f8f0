"""The SQLite store: migrations, CRUD, conflicts, recovery of jobs left running."""

from __future__ import annotations

import sqlite3

import pytest

from servoplan.errors import Conflict, NotFound
from servoplan.service.store import SCHEMA_VERSION, Store


def test_fresh_store_is_at_the_latest_version_in_wal_mode(tmp_path):
    store = Store(tmp_path / "db.sqlite3")
    assert store.version() == SCHEMA_VERSION == 2
    mode = sqlite3.connect(tmp_path / "db.sqlite3").execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"


def test_migration_from_version_1_keeps_rows(tmp_path):
    path = tmp_path / "old.sqlite3"
    s1 = _open_at(path, 1)  # a file as servoplan with schema 1 left it
    s1.engine.dispose()
    con = sqlite3.connect(path)
    con.execute("INSERT INTO jobs (id, kind, state, progress, stage, log, request, created_at) "
                "VALUES ('j1', 'sleep', 'DONE', 100, 'done', '[]', '{}', 1.0)")
    con.commit()
    cols = [r[1] for r in con.execute("PRAGMA table_info(jobs)")]
    assert "scene_id" not in cols and con.execute("SELECT version FROM schema_version").fetchone()[0] == 1
    con.close()
    store = Store(path)  # migrates 1 -> 2
    assert store.version() == 2
    job = store.get_job("j1")
    assert job["state"] == "DONE" and job["scene_id"] is None


def _open_at(path, version):
    from sqlalchemy import create_engine

    store = Store.__new__(Store)
    store.path = path
    store.engine = create_engine(f"sqlite:///{path}")
    store.migrate(target=version)
    return store


def test_newer_database_is_refused(tmp_path):
    path = tmp_path / "new.sqlite3"
    Store(path).close()
    con = sqlite3.connect(path)
    con.execute("UPDATE schema_version SET version = 99")
    con.commit()
    con.close()
    with pytest.raises(RuntimeError, match="newer"):
        Store(path)


def test_scene_crud_and_conflicts(tmp_path):
    store = Store(tmp_path / "db.sqlite3")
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


def test_recover_marks_running_and_queued_jobs_aborted(tmp_path):
    store = Store(tmp_path / "db.sqlite3")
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


def test_nan_never_reaches_the_database(tmp_path):
    store = Store(tmp_path / "db.sqlite3")
    job = store.create_job(kind="sleep", request={})
    with pytest.raises(ValueError):
        store.update_job(job["id"], result={"x": float("nan")})
    assert store.get_job(job["id"])["result"] is None
