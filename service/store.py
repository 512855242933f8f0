"""The service's persistent state: scenes, jobs and results via SQLAlchemy Core, in SQLite (WAL) or PostgreSQL.

``Store(path)`` opens the embedded SQLite file; ``Store("postgresql+psycopg://...")`` (any SQLAlchemy URL)
opens a server database shared by several service replicas and queue workers. Every write is one transaction,
so a ``kill -9`` leaves either the old or the new row, never half of one. The schema is versioned in
``schema_version``; ``MIGRATIONS`` lists the steps that bring an older database up to date, applied in order
at open (the same portable SQL on both engines; on PostgreSQL under an advisory lock, so replicas starting
together do not race). Jobs that were ``QUEUED``/``RUNNING`` when the last single process died are marked
``ABORTED`` by ``recover()``; with the distributed queue, leases (``claim_job``/``heartbeat_job``/``reap``)
replace that: a job whose worker stopped renewing its lease is re-queued a bounded number of times, then
``FAILED``.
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
    inspect,
    select,
    text,
    update,
)
from sqlalchemy.exc import IntegrityError

from servoplan.contract.errors import Conflict, NotFound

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
    # added by migration 3 (the distributed queue: who runs it, until when, how often it was tried)
    Column("attempts", Integer, nullable=False, default=0),
    Column("worker", String(128), nullable=True),
    Column("lease_until", Float, nullable=True),
    Column("budget_s", Float, nullable=True),
    Column("cancel_requested", Integer, nullable=False, default=0),
)

#: job states; the last four are terminal
QUEUED, RUNNING, DONE, FAILED, CANCELLED, ABORTED = "QUEUED", "RUNNING", "DONE", "FAILED", "CANCELLED", "ABORTED"
TERMINAL = frozenset({DONE, FAILED, CANCELLED, ABORTED})
#: lines of a job's log the store keeps when it appends one itself
MAX_LOG = 200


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


def _m3(conn: Connection) -> None:
    """Version 3: leases for the distributed queue (worker, lease deadline, attempts, budget, cancel flag)."""
    conn.execute(text("ALTER TABLE jobs ADD COLUMN attempts INTEGER NOT NULL DEFAULT 0"))
    conn.execute(text("ALTER TABLE jobs ADD COLUMN worker VARCHAR(128)"))
    conn.execute(text("ALTER TABLE jobs ADD COLUMN lease_until FLOAT"))
    conn.execute(text("ALTER TABLE jobs ADD COLUMN budget_s FLOAT"))
    conn.execute(text("ALTER TABLE jobs ADD COLUMN cancel_requested INTEGER NOT NULL DEFAULT 0"))


#: (version, step) in order; a step moves the schema from version-1 to version
MIGRATIONS: list[tuple[int, Callable[[Connection], None]]] = [(1, _m1), (2, _m2), (3, _m3)]
#: PostgreSQL advisory-lock key held while migrating (any constant; "servoplan" in ASCII, truncated)
MIGRATION_LOCK_KEY = 0x736572766F706C61
SCHEMA_VERSION = MIGRATIONS[-1][0]


def _now() -> float:
    return time.time()


def _new_id() -> str:
    return uuid.uuid4().hex


def database_url(target: str | Path) -> str:
    """The SQLAlchemy URL for ``target``: a URL (``sqlite:///...``, ``postgresql+psycopg://...``) as given,
    a file path as ``sqlite:///<path>``; a bare ``postgresql://`` gets the psycopg 3 driver."""
    text_ = str(target)
    if "://" not in text_:
        return f"sqlite:///{Path(text_)}"
    if text_.startswith(("postgresql://", "postgres://")):
        return "postgresql+psycopg://" + text_.split("://", 1)[1]
    return text_


class Store:
    """Scenes and jobs in SQLite (a file path) or PostgreSQL (a URL). Thread-safe (pooled connections).

    Parameters
    ----------
    target : a SQLite file path, or a SQLAlchemy database URL (``sqlite:///file``, ``postgresql+psycopg://...``).
    """

    def __init__(self, target: str | Path) -> None:
        self.url = database_url(target)
        self.dialect = self.url.split(":", 1)[0].split("+", 1)[0]
        if self.dialect == "sqlite":
            self.path = Path(self.url[len("sqlite:///"):])
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.engine = create_engine(self.url, connect_args={"check_same_thread": False, "timeout": 30})

            @event.listens_for(self.engine, "connect")
            def _pragmas(dbapi_conn: Any, _record: Any) -> None:
                cur = dbapi_conn.cursor()
                cur.execute("PRAGMA journal_mode=WAL")
                cur.execute("PRAGMA synchronous=NORMAL")  # WAL + NORMAL: safe against process crashes
                cur.execute("PRAGMA foreign_keys=ON")
                cur.close()
        else:
            self.path = None
            # pre-ping: a replica outlives a database restart (stale pooled connections are replaced)
            self.engine = create_engine(self.url, pool_pre_ping=True, pool_size=5, max_overflow=10)
        self.migrate()

    @property
    def where(self) -> str:
        """The database without credentials (for logs)."""
        return str(self.path) if self.path is not None else self.engine.url.render_as_string(hide_password=True)

    # ----------------------------------------------------------------- schema
    def version(self) -> int:
        """The schema version of the open database (0 = empty)."""
        with self.engine.connect() as conn:
            return self._version(conn)

    @staticmethod
    def _version(conn: Connection) -> int:
        if not inspect(conn).has_table("schema_version"):
            return 0
        row = conn.execute(select(schema_version.c.version)).first()
        return int(row[0]) if row else 0

    def migrate(self, target: int | None = None) -> int:
        """Apply the pending migrations (each in its own transaction, with the version bump); return the version.

        On PostgreSQL the whole run holds an advisory lock, so service replicas and workers that start at the
        same time migrate once, one after the other (the second finds nothing to do).
        """
        target = SCHEMA_VERSION if target is None else target
        with self.engine.connect() as conn:
            locked = self.dialect == "postgresql"
            if locked:
                conn.execute(text("SELECT pg_advisory_lock(:k)"), {"k": MIGRATION_LOCK_KEY})
                conn.commit()
            try:
                with conn.begin():
                    conn.execute(text("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)"))
                    if conn.execute(select(schema_version.c.version)).first() is None:
                        conn.execute(insert(schema_version).values(version=0))
                with conn.begin():
                    current = self._version(conn)
                if current > SCHEMA_VERSION:
                    raise RuntimeError(f"database {self.where} has schema {current}, newer than servoplan's "
                                       f"{SCHEMA_VERSION}")
                for version, step in MIGRATIONS:
                    if current < version <= target:
                        with conn.begin():
                            step(conn)
                            conn.execute(update(schema_version).values(version=version))
                        current = version
            finally:
                if locked:
                    conn.rollback()
                    conn.execute(text("SELECT pg_advisory_unlock(:k)"), {"k": MIGRATION_LOCK_KEY})
                    conn.commit()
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

    def recover(self, unleased_before: float | None = None) -> int:
        """Mark every job left ``QUEUED``/``RUNNING`` by a dead process as ``ABORTED``; return how many.

        With ``unleased_before`` (a time, s): only jobs without a queue lease created before it — what an
        embedded (local-pool) service left behind in a database now shared through the queue, whose own jobs
        always carry a lease and are handled by ``reap``.
        """
        err = json.dumps({"status": ABORTED, "message": "the service stopped while this job was pending"})
        cond = [jobs.c.state.in_([QUEUED, RUNNING])]
        if unleased_before is not None:
            cond += [jobs.c.lease_until.is_(None), jobs.c.created_at < unleased_before]
        with self.engine.begin() as conn:
            res = conn.execute(
                update(jobs).where(*cond).values(state=ABORTED, stage="aborted", error=err, finished_at=_now())
            )
        return int(res.rowcount)

    def delete_job(self, job_id: str) -> None:
        """Remove a job row (used when the queue refused it right after it was recorded)."""
        with self.engine.begin() as conn:
            conn.execute(delete(jobs).where(jobs.c.id == job_id))

    # ------------------------------------------------------- distributed queue: leases, retries, cancel flags
    def job_meta(self, job_id: str) -> dict[str, Any]:
        """The queue's bookkeeping of a job: ``state``, ``kind``, ``attempts``, ``worker``, ``lease_until``,
        ``budget_s``, ``cancel_requested`` (not part of the public job JSON)."""
        cols = [jobs.c.state, jobs.c.kind, jobs.c.attempts, jobs.c.worker, jobs.c.lease_until, jobs.c.budget_s,
                jobs.c.cancel_requested]
        with self.engine.connect() as conn:
            row = conn.execute(select(*cols).where(jobs.c.id == job_id)).first()
        if row is None:
            raise NotFound("Job not found", field="job_id")
        return dict(row._mapping)

    def jobs_state(self, job_ids: list[str]) -> dict[str, dict[str, Any]]:
        """Public rows of several jobs in one query (ids that do not exist are left out)."""
        if not job_ids:
            return {}
        with self.engine.connect() as conn:
            rows = conn.execute(select(jobs).where(jobs.c.id.in_(job_ids))).all()
        return {r.id: self._job_row(r) for r in rows}

    def count_jobs(self, state: str) -> int:
        """How many jobs are in ``state``."""
        with self.engine.connect() as conn:
            return int(conn.execute(select(func.count()).select_from(jobs).where(jobs.c.state == state)).scalar_one())

    def enqueue_job(self, job_id: str, *, budget_s: float, requeue_after_s: float) -> None:
        """Record a queued job's time budget and the time after which ``reap`` sends its message again."""
        with self.engine.begin() as conn:
            conn.execute(update(jobs).where(jobs.c.id == job_id)
                         .values(budget_s=budget_s, lease_until=_now() + requeue_after_s))

    def claim_job(self, job_id: str, worker: str, lease_s: float) -> dict[str, Any] | None:
        """Take a ``QUEUED`` job for ``worker`` (atomic: of two workers given the same message, one wins).

        Returns ``job_meta`` after the claim (``attempts`` counts this one), or ``None`` when the job is not
        queued (already running elsewhere, finished, cancelled, deleted): the message is then dropped.
        """
        now = _now()
        with self.engine.begin() as conn:
            res = conn.execute(
                update(jobs).where(jobs.c.id == job_id, jobs.c.state == QUEUED, jobs.c.cancel_requested == 0)
                .values(state=RUNNING, stage="started", attempts=jobs.c.attempts + 1, worker=worker,
                        lease_until=now + lease_s, started_at=func.coalesce(jobs.c.started_at, now))
            )
        if res.rowcount != 1:
            return None
        return self.job_meta(job_id)

    def heartbeat_job(self, job_id: str, worker: str, attempt: int, lease_s: float,
                      **values: Any) -> tuple[bool, bool]:
        """Renew a running job's lease (and write ``values``: progress, stage, log) if ``worker`` still holds it.

        Returns ``(held, cancel_requested)``: ``held`` is false once the lease was lost (the job was re-queued
        by ``reap`` or finished by someone else); the worker must then stop it and not write a result.
        """
        if "log" in values and values["log"] is not None:
            values["log"] = json.dumps(values["log"], allow_nan=False)
        with self.engine.begin() as conn:
            res = conn.execute(
                update(jobs).where(jobs.c.id == job_id, jobs.c.state == RUNNING, jobs.c.worker == worker,
                                   jobs.c.attempts == attempt)
                .values(lease_until=_now() + lease_s, **values)
            )
            flag = conn.execute(select(jobs.c.cancel_requested).where(jobs.c.id == job_id)).scalar()
        return res.rowcount == 1, bool(flag)

    def finish_job(self, job_id: str, worker: str, attempt: int, **values: Any) -> bool:
        """Write a job's final state if ``worker`` still holds its lease (``False``: someone else owns it now)."""
        for key in ("log", "result", "error"):
            if key in values and values[key] is not None:
                values[key] = json.dumps(values[key], allow_nan=False)
        with self.engine.begin() as conn:
            res = conn.execute(
                update(jobs).where(jobs.c.id == job_id, jobs.c.state == RUNNING, jobs.c.worker == worker,
                                   jobs.c.attempts == attempt)
                .values(lease_until=None, **values)
            )
        return res.rowcount == 1

    def release_job(self, job_id: str, worker: str, attempt: int, requeue_after_s: float, reason: str) -> bool:
        """Give a running job back to the queue (a worker stopping cleanly): ``QUEUED`` again, attempt not counted."""
        with self.engine.begin() as conn:
            row = conn.execute(select(jobs.c.log).where(jobs.c.id == job_id)).first()
            log_ = (json.loads(row[0]) if row else [])[-(MAX_LOG - 1):] + [reason]
            res = conn.execute(
                update(jobs).where(jobs.c.id == job_id, jobs.c.state == RUNNING, jobs.c.worker == worker,
                                   jobs.c.attempts == attempt)
                .values(state=QUEUED, stage="queued", worker=None, attempts=jobs.c.attempts - 1, progress=0.0,
                        lease_until=_now() + requeue_after_s, log=json.dumps(log_))
            )
        return res.rowcount == 1

    def request_cancel(self, job_id: str) -> str | None:
        """Flag a job for cancellation; a queued one becomes ``CANCELLED`` at once.

        Returns ``"CANCELLED"`` (it was queued, now cancelled), ``"RUNNING"`` (its worker will stop it) or
        ``None`` (it had already finished).
        """
        now = _now()
        err = json.dumps({"status": CANCELLED, "message": "cancelled before it started"})
        with self.engine.begin() as conn:
            res = conn.execute(
                update(jobs).where(jobs.c.id == job_id, jobs.c.state == QUEUED)
                .values(state=CANCELLED, stage="cancelled", cancel_requested=1, error=err, finished_at=now,
                        lease_until=None)
            )
            if res.rowcount == 1:
                return CANCELLED
            res = conn.execute(update(jobs).where(jobs.c.id == job_id, jobs.c.state == RUNNING)
                               .values(cancel_requested=1))
        return RUNNING if res.rowcount == 1 else None

    def reap(self, *, max_attempts: int, requeue_after_s: float) -> list[tuple[str, str, float]]:
        """Deal with jobs whose lease ran out; return ``(job_id, kind, budget_s)`` of those to send again.

        A ``RUNNING`` job past its lease lost its worker (``kill -9``, host down): it is re-queued if it has
        attempts left, else ``FAILED`` with the reason. A ``QUEUED`` job past its re-send time may have lost its
        message (a broker restarted without its data): it is sent again (a duplicate message is harmless,
        ``claim_job`` lets one through). Safe to call from every replica and worker at once.
        """
        now = _now()
        again: list[tuple[str, str, float]] = []
        with self.engine.connect() as conn:
            rows = conn.execute(
                select(jobs.c.id, jobs.c.kind, jobs.c.state, jobs.c.attempts, jobs.c.worker, jobs.c.budget_s,
                       jobs.c.log, jobs.c.cancel_requested)
                .where(jobs.c.state.in_([QUEUED, RUNNING]), jobs.c.lease_until.is_not(None), jobs.c.lease_until < now)
            ).all()
        for r in rows:
            budget = float(r.budget_s or 60.0)
            stale = [jobs.c.id == r.id, jobs.c.state == r.state, jobs.c.attempts == r.attempts,
                     jobs.c.lease_until < now]
            with self.engine.begin() as conn:
                if r.state == QUEUED:
                    res = conn.execute(update(jobs).where(*stale).values(lease_until=now + requeue_after_s))
                    if res.rowcount == 1:
                        again.append((r.id, r.kind, budget))
                    continue
                log_ = json.loads(r.log)[-(MAX_LOG - 1):]
                if r.cancel_requested:
                    msg = f"worker {r.worker} lost while the job was being cancelled"
                    err = json.dumps({"status": CANCELLED, "message": msg})
                    conn.execute(update(jobs).where(*stale).values(
                        state=CANCELLED, stage="cancelled", error=err, finished_at=now, lease_until=None,
                        log=json.dumps([*log_, msg])))
                elif r.attempts >= max_attempts:
                    msg = (f"worker {r.worker} stopped answering (lease expired) on attempt {r.attempts} of "
                           f"{max_attempts}; not retried")
                    err = json.dumps({"status": "WORKER_LOST", "message": msg, "field": None, "http_status": 500})
                    conn.execute(update(jobs).where(*stale).values(
                        state=FAILED, stage="failed", error=err, finished_at=now, lease_until=None,
                        log=json.dumps([*log_, msg])))
                else:
                    msg = (f"worker {r.worker} lost (lease expired); retrying, attempt {r.attempts + 1} of "
                           f"{max_attempts}")
                    res = conn.execute(update(jobs).where(*stale).values(
                        state=QUEUED, stage="queued", worker=None, progress=0.0, lease_until=now + requeue_after_s,
                        log=json.dumps([*log_, msg])))
                    if res.rowcount == 1:
                        again.append((r.id, r.kind, budget))
        return again
