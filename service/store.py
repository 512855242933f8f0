"""The service's persistent state: scenes, jobs and results in SQLite (WAL) via SQLAlchemy Core.

Every write is one transaction, so a ``kill -9`` leaves either the old or the new row, never half of one.
The schema is versioned in ``schema_version``; ``MIGRATIONS`` lists the steps that bring an older file up
to date, applied in order at open. Jobs that were ``QUEUED``/``RUNNING`` when the last process died are
marked ``ABORTED`` by ``recover()``.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy import (
    Column,
    Connection,
    Float,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    create_engine,
    delete,
    event,
    func,
    insert,
    select,
    text,
    update,
)
from sqlalchemy.exc import IntegrityError

from servoplan.errors import Conflict, NotFound

metadata = MetaData()

schema_version = Table("schema_version", metadata, Column("version", Integer, nullable=False))

scenes = Table(
    "scenes",
    metadata,
    Column("id", String(32), primary_key=True),
    Column("name", String(128), nullable=False, unique=True),
    Column("scene", Text, nullable=False),
    Column("digest", String(32), nullable=False),
    Column("created_at", Float, nullable=False),
    Column("updated_at", Float, nullable=False),
)

jobs = Table(
    "jobs",
    metadata,
    Column("id", String(32), primary_key=True),
    Column("kind", String(32), nullable=False),
    Column("state", String(16), nullable=False, index=True),
    Column("progress", Float, nullable=False, default=0.0),
    Column("stage", String(64), nullable=False, default=""),
    Column("log", Text, nullable=False, default="[]"),
    Column("request", Text, nullable=False),
    Column("result", Text, nullable=True),
    Column("error", Text, nullable=True),
    Column("created_at", Float, nullable=False),
    Column("started_at", Float, nullable=True),
    Column("finished_at", Float, nullable=True),
    # added by migration 2
    Column("scene_id", String(32), nullable=True),
)

#: job states; the last four are terminal
QUEUED, RUNNING, DONE, FAILED, CANCELLED, ABORTED = "QUEUED", "RUNNING", "DONE", "FAILED", "CANCELLED", "ABORTED"
TERMINAL = frozenset({DONE, FAILED, CANCELLED, ABORTED})


def _m1(conn: Connection) -> None:
    """Version 1: scenes and jobs."""
    conn.execute(text(
        "CREATE TABLE scenes (id VARCHAR(32) PRIMARY KEY, name VARCHAR(128) NOT NULL UNIQUE, scene TEXT NOT NULL,"
        " digest VARCHAR(32) NOT NULL, created_at FLOAT NOT NULL, updated_at FLOAT NOT NULL)"
    ))
    conn.execute(text(
        "CREATE TABLE jobs (id VARCHAR(32) PRIMARY KEY, kind VARCHAR(32) NOT NULL, state VARCHAR(16) NOT NULL,"
        " progress FLOAT NOT NULL DEFAULT 0, stage VARCHAR(64) NOT NULL DEFAULT '', log TEXT NOT NULL DEFAULT '[]',"
        " request TEXT NOT NULL, result TEXT, error TEXT, created_at FLOAT NOT NULL, started_at FLOAT,"
        " finished_at FLOAT)"
    ))
    conn.execute(text("CREATE INDEX ix_jobs_state ON jobs (state)"))


def _m2(conn: Connection) -> None:
    """Version 2: jobs remember the stored scene they ran against."""
    conn.execute(text("ALTER TABLE jobs ADD COLUMN scene_id VARCHAR(32)"))
    conn.execute(text("CREATE INDEX ix_jobs_created ON jobs (created_at)"))


#: (version, step) in order; a step moves the schema from version-1 to version
MIGRATIONS: list[tuple[int, Callable[[Connection], None]]] = [(1, _m1), (2, _m2)]
SCHEMA_VERSION = MIGRATIONS[-1][0]


def _now() -> float:
    return time.time()


def _new_id() -> str:
    return uuid.uuid4().hex


class Store:
    """Scenes and jobs in one SQLite file. Thread-safe (one connection per operation from the pool)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.engine = create_engine(
            f"sqlite:///{self.path}", connect_args={"check_same_thread": False, "timeout": 30}
        )

        @event.listens_for(self.engine, "connect")
        def _pragmas(dbapi_conn: Any, _record: Any) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: safe against process crashes
            cur.execute("PRAGMA foreign_keys=ON")
            cur.close()

        self.migrate()

    # ----------------------------------------------------------------- schema
    def version(self) -> int:
        """The schema version of the open file (0 = empty)."""
        with self.engine.connect() as conn:
            has = conn.execute(text("SELECT name FROM sqlite_master WHERE type='table' AND name='schema_version'"))
            if has.first() is None:
                return 0
            row = conn.execute(select(schema_version.c.version)).first()
            return int(row[0]) if row else 0

    def migrate(self, target: int | None = None) -> int:
        """Apply the pending migrations (each in its own transaction, with the version bump); return the version."""
        target = SCHEMA_VERSION if target is None else target
        with self.engine.begin() as conn:
            conn.execute(text("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)"))
            if conn.execute(select(schema_version.c.version)).first() is None:
                conn.execute(insert(schema_version).values(version=0))
        current = self.version()
        if current > SCHEMA_VERSION:
            raise RuntimeError(f"database {self.path} has schema {current}, newer than servoplan's {SCHEMA_VERSION}")
        for version, step in MIGRATIONS:
            if current < version <= target:
                with self.engine.begin() as conn:
                    step(conn)
                    conn.execute(update(schema_version).values(version=version))
                current = version
        return current

    def close(self) -> None:
        """Release the connections."""
        self.engine.dispose()

    # ----------------------------------------------------------------- scenes
    @staticmethod
    def _scene_row(row: Any) -> dict[str, Any]:
        return {
            "id": row.id,
            "name": row.name,
            "scene": json.loads(row.scene),
            "digest": row.digest,
            "created_at": row.created_at,
            "updated_at": row.updated_at,
        }

    def create_scene(self, *, name: str, scene: dict[str, Any], digest: str, max_scenes: int = 10_000) -> dict:
        """Insert a scene; ``Conflict`` if the name is taken or the store is full."""
        now = _now()
        row = {"id": _new_id(), "name": name, "scene": json.dumps(scene), "digest": digest,
               "created_at": now, "updated_at": now}
        try:
            with self.engine.begin() as conn:
                count = conn.execute(select(func.count()).select_from(scenes)).scalar_one()
                if count >= max_scenes:
                    raise Conflict(f"the store holds {count} scenes (limit {max_scenes})", field="name")
                conn.execute(insert(scenes).values(**row))
        except IntegrityError:
            raise Conflict(f"a scene named '{name}' exists", field="name") from None
        return self.get_scene(row["id"])

    def get_scene(self, scene_id: str) -> dict[str, Any]:
        """One scene by id, or ``NotFound``."""
        with self.engine.connect() as conn:
            row = conn.execute(select(scenes).where(scenes.c.id == scene_id)).first()
        if row is None:
            raise NotFound("Scene not found", field="scene_id")
        return self._scene_row(row)

    def list_scenes(self, *, offset: int = 0, limit: int = 100) -> tuple[list[dict[str, Any]], int]:
        """A page of scenes (oldest first) and the total count."""
        with self.engine.connect() as conn:
            rows = conn.execute(select(scenes).order_by(scenes.c.created_at, scenes.c.id).offset(offset).limit(limit))
            out = [self._scene_row(r) for r in rows]
            count = conn.execute(select(func.count()).select_from(scenes)).scalar_one()
        return out, int(count)

    def update_scene(self, scene_id: str, *, name: str | None = None, scene: dict[str, Any] | None = None,
                     digest: str | None = None) -> dict[str, Any]:
        """Change a scene's name and/or content; ``NotFound`` / ``Conflict``."""
        values: dict[str, Any] = {"updated_at": _now()}
        if name is not None:
            values["name"] = name
        if scene is not None:
            values["scene"] = json.dumps(scene)
            values["digest"] = digest or ""
        try:
            with self.engine.begin() as conn:
                res = conn.execute(update(scenes).where(scenes.c.id == scene_id).values(**values))
        except IntegrityError:
            raise Conflict(f"a scene named '{name}' exists", field="name") from None
        if res.rowcount == 0:
            raise NotFound("Scene not found", field="scene_id")
        return self.get_scene(scene_id)

    def delete_scene(self, scene_id: str) -> None:
        """Remove a scene, or ``NotFound``."""
        with self.engine.begin() as conn:
            res = conn.execute(delete(scenes).where(scenes.c.id == scene_id))
        if res.rowcount == 0:
            raise NotFound("Scene not found", field="scene_id")

    # ------------------------------------------------------------------- jobs
    @staticmethod
    def _job_row(row: Any) -> dict[str, Any]:
        return {
            "id": row.id,
            "kind": row.kind,
            "state": row.state,
            "progress": row.progress,
            "stage": row.stage,
            "log": json.loads(row.log),
            "result": json.loads(row.result) if row.result is not None else None,
            "error": json.loads(row.error) if row.error is not None else None,
            "created_at": row.created_at,
            "started_at": row.started_at,
            "finished_at": row.finished_at,
            "scene_id": row.scene_id,
        }

    def create_job(self, *, kind: str, request: dict[str, Any], scene_id: str | None = None,
                   job_id: str | None = None) -> dict[str, Any]:
        """Insert a ``QUEUED`` job."""
        row = {"id": job_id or _new_id(), "kind": kind, "state": QUEUED, "progress": 0.0, "stage": "queued",
               "log": "[]", "request": json.dumps(request), "created_at": _now(), "scene_id": scene_id}
        with self.engine.begin() as conn:
            conn.execute(insert(jobs).values(**row))
        return self.get_job(row["id"])

    def get_job(self, job_id: str) -> dict[str, Any]:
        """One job by id, or ``NotFound``."""
        with self.engine.connect() as conn:
            row = conn.execute(select(jobs).where(jobs.c.id == job_id)).first()
        if row is None:
            raise NotFound("Job not found", field="job_id")
        return self._job_row(row)

    def job_request(self, job_id: str) -> dict[str, Any]:
        """The request body a job was created with."""
        with self.engine.connect() as conn:
            row = conn.execute(select(jobs.c.request).where(jobs.c.id == job_id)).first()
        if row is None:
            raise NotFound("Job not found", field="job_id")
        return json.loads(row[0])

    def list_jobs(self, *, kind: str | None = None, state: str | None = None, offset: int = 0,
                  limit: int = 100) -> tuple[list[dict[str, Any]], int]:
        """A page of jobs (newest first) and the total count matching the filters."""
        cond = []
        if kind is not None:
            cond.append(jobs.c.kind == kind)
        if state is not None:
            cond.append(jobs.c.state == state)
        with self.engine.connect() as conn:
            q = select(jobs).where(*cond).order_by(jobs.c.created_at.desc(), jobs.c.id).offset(offset).limit(limit)
            out = [self._job_row(r) for r in conn.execute(q)]
            count = conn.execute(select(func.count()).select_from(jobs).where(*cond)).scalar_one()
        return out, int(count)

    def update_job(self, job_id: str, **values: Any) -> None:
        """Write some of a job's columns in one transaction (``log``/``result``/``error`` as JSON values)."""
        for key in ("log", "result", "error"):
            if key in values and values[key] is not None:
                values[key] = json.dumps(values[key], allow_nan=False)
        with self.engine.begin() as conn:
            conn.execute(update(jobs).where(jobs.c.id == job_id).values(**values))

    def recover(self) -> int:
        """Mark every job left ``QUEUED``/``RUNNING`` by a dead process as ``ABORTED``; return how many."""
        err = json.dumps({"status": ABORTED, "message": "the service stopped while this job was pending"})
        with self.engine.begin() as conn:
            res = conn.execute(
                update(jobs).where(jobs.c.state.in_([QUEUED, RUNNING]))
                .values(state=ABORTED, stage="aborted", error=err, finished_at=_now())
            )
        return int(res.rowcount)

    def delete_job(self, job_id: str) -> None:
        """Remove a job row (used when the queue refused it right after it was recorded)."""
        with self.engine.begin() as conn:
            conn.execute(delete(jobs).where(jobs.c.id == job_id))
