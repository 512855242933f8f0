"""The distributed job runner, service side: jobs go to a Dramatiq queue on Redis, their state lives in the store.

With ``SERVOPLAN_QUEUE_URL`` set, ``create_app`` uses ``QueueJobManager`` instead of the local ``JobManager``.
It keeps the interface the routers use (``submit``/``cancel``/``cancel_task``/``live``/``status``/
``wait_ready``/``shutdown``) and the JSON they answer, so job ids, states, progress and results look the same
whichever backend runs them:

- persisted jobs (``/servo``, ``/missions``, a bench grid's ``plan`` jobs, plugin kinds) are sent as one message
  ``(job_id, kind, budget_s)`` to the queue; any ``servoplan worker`` (``servoplan.service.worker``) on any host
  claims the job in the store, runs it, writes progress, lease renewals and the result there;
- synchronous calls (``/plan``, ``/ik``) still run in this replica's small local pool (no queue round trip on
  a request/response path);
- the store (PostgreSQL) is the source of truth: ``live(job_id)`` returns a view refreshed from it every
  ``POLL_S``; a cancel sets the job's flag in the store (a queued job is cancelled at once, a running one is
  stopped by its worker at the next lease renewal);
- every replica and worker runs ``Store.reap`` every ``reap_interval_s``: a job whose lease ran out (its worker
  was killed) is sent again until ``max_attempts``, then ``FAILED`` with the reason; nothing is left ``RUNNING``.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from servoplan.contract.errors import Busy
from servoplan.service.jobs import KINDS, MAX_LOG_LINES, JobManager, Task, split_plugins
from servoplan.service.settings import Settings
from servoplan.service.store import CANCELLED, QUEUED, TERMINAL, Store

log = logging.getLogger("servoplan.service.queue")

#: the Dramatiq actor every worker declares; a message is ``(job_id, kind, budget_s)``
JOB_ACTOR = "servoplan_job"
#: seconds between two refreshes of the jobs this replica watches (live views, cancel waits)
POLL_S = 0.1


def make_broker(settings: Settings) -> Any:
    """A Dramatiq ``RedisBroker`` for ``settings.queue_url`` (no default middleware: the store does retries).

    The broker's own worker heartbeat timeout is ``2 * lease_s``: a killed worker's unacknowledged message is
    also put back by Dramatiq's maintenance (a duplicate of the store's re-send is harmless).
    """
    from dramatiq.brokers.redis import RedisBroker

    broker = RedisBroker(url=settings.queue_url, namespace=settings.queue_name, middleware=[],
                         heartbeat_timeout=int(2000 * settings.lease_s), maintenance_chance=10_000)
    broker.declare_queue(settings.queue_name)
    return broker


def send_job(broker: Any, settings: Settings, job_id: str, kind: str, budget_s: float) -> None:
    """Put one job's message on the queue."""
    from dramatiq import Message

    broker.enqueue(Message(queue_name=settings.queue_name, actor_name=JOB_ACTOR, args=(job_id, kind, float(budget_s)),
                           kwargs={}, options={}))


def reap_and_resend(store: Store, broker: Any, settings: Settings) -> int:
    """One pass of ``Store.reap`` and the re-sends it asks for; returns how many messages were sent."""
    again = store.reap(max_attempts=settings.max_attempts, requeue_after_s=settings.requeue_after_s)
    for job_id, kind, budget in again:
        log.warning("job %s (%s) sent to the queue again", job_id, kind)
        send_job(broker, settings, job_id, kind, budget)
    return len(again)


@dataclass(eq=False)
class RemoteTask:
    """A job running somewhere on the queue, as the routers see it (the attributes of ``jobs.Task`` they read)."""

    job_id: str
    kind: str
    state: str = QUEUED
    progress: float = 0.0
    stage: str = "queued"
    log: deque = field(default_factory=lambda: deque(maxlen=MAX_LOG_LINES))
    started_at: float | None = None
    cancel_reason: str | None = None
    version: int = 0
    future: concurrent.futures.Future = field(default_factory=concurrent.futures.Future)

    def update(self, row: dict[str, Any]) -> None:
        """Take the stored row's state, progress, stage and log."""
        if (row["state"], row["progress"], row["stage"], len(row["log"])) != (
                self.state, self.progress, self.stage, len(self.log)):
            self.version += 1
        self.state, self.progress, self.stage = row["state"], row["progress"], row["stage"]
        self.log = deque(row["log"], maxlen=MAX_LOG_LINES)
        self.started_at = row["started_at"]


class QueueJobManager:
    """``JobManager``'s interface over the distributed queue (see the module docstring).

    Parameters
    ----------
    settings : the service settings (``queue_url``, ``queue_size``, ``lease_s``, ``max_attempts``, ...).
    store : the shared store (PostgreSQL in a multi-host deployment).
    """

    def __init__(self, settings: Settings, store: Store) -> None:
        self.settings = settings
        self.store = store
        self.queue_size = settings.queue_size
        self.local = JobManager(workers=settings.workers, queue_size=settings.queue_size, store=None,
                                cancel_grace_s=settings.cancel_grace_s, retry_after_s=settings.retry_after_s,
                                plugins=split_plugins(settings.job_plugins))
        self.broker = make_broker(settings)
        self._lock = threading.Lock()
        self._watched: dict[str, RemoteTask] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._queued = 0
        self.counters = {"submitted": 0, "done": 0, "failed": 0, "cancelled": 0, "rejected": 0, "resent": 0}

    # ----------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Start the local pool (synchronous calls) and the thread that watches jobs and reaps lost ones."""
        self.local.start()
        self._thread = threading.Thread(target=self._poll_loop, name="servoplan-queue", daemon=True)
        self._thread.start()

    def shutdown(self, timeout: float = 3.0) -> None:
        """Stop watching and the local pool. Queued and running jobs stay with the queue and its workers."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.local.shutdown(timeout)
        with contextlib.suppress(Exception):
            self.broker.close()

    def wait_ready(self, timeout: float = 60.0) -> bool:
        """Block until the local pool imported the planning stack."""
        return self.local.wait_ready(timeout)

    # ----------------------------------------------------------- submit / cancel / live
    def submit(self, kind: str, payload: dict, *, job_id: str | None = None, budget_s: float = 60.0,
               affinity: str | None = None) -> Task | RemoteTask:
        """A synchronous call (``job_id is None``) to the local pool; a persisted job (already recorded
        ``QUEUED`` in the store) to the queue. ``Busy`` when ``queue_size`` jobs already wait in the queue."""
        if job_id is None:
            return self.local.submit(kind, payload, budget_s=budget_s, affinity=affinity)
        if kind not in KINDS:
            raise ValueError(f"unknown job kind {kind}")
        if self._stop.is_set():
            raise Busy("the service is stopping")
        waiting = self.store.count_jobs(QUEUED)  # includes this job's row
        if waiting > self.queue_size:
            self.counters["rejected"] += 1
            raise Busy(f"the job queue is full ({waiting - 1} waiting); retry in {self.settings.retry_after_s} s")
        self.store.enqueue_job(job_id, budget_s=budget_s, requeue_after_s=self.settings.requeue_after_s)
        task = RemoteTask(job_id=job_id, kind=kind)
        with self._lock:
            self._watched[job_id] = task
        try:
            send_job(self.broker, self.settings, job_id, kind, budget_s)
        except Exception as exc:  # Redis down: refuse the job (the router deletes its row), answer 503
            with self._lock:
                self._watched.pop(job_id, None)
            log.error("could not queue job %s: %s", job_id, exc)
            raise Busy(f"the job queue is unreachable ({type(exc).__name__}); retry later") from None
        self.counters["submitted"] += 1
        return task

    def cancel(self, job_id: str, reason: str = "CANCELLED") -> bool:
        """Flag a queued or running job for cancellation; ``False`` if it had already finished."""
        task = self.live(job_id)
        outcome = self.store.request_cancel(job_id)
        if outcome is None:
            return False
        if task is not None:
            task.cancel_reason = reason
            task.version += 1
        return True

    def cancel_task(self, task: Task | RemoteTask, reason: str = "CANCELLED") -> None:
        """Stop a task: a synchronous one in the local pool, a queued job through ``cancel``."""
        if isinstance(task, RemoteTask):
            self.cancel(task.job_id, reason)
        else:
            self.local.cancel_task(task, reason)

    def live(self, job_id: str) -> RemoteTask | Task | None:
        """The watched view of an active job (refreshed from the store every ``POLL_S``), or ``None``."""
        with self._lock:
            task = self._watched.get(job_id)
        if task is not None:
            return task
        local = self.local.live(job_id)
        if local is not None:
            return local
        rows = self.store.jobs_state([job_id])
        row = rows.get(job_id)
        if row is None or row["state"] in TERMINAL:
            return None
        task = RemoteTask(job_id=job_id, kind=row["kind"])
        task.update(row)
        with self._lock:
            return self._watched.setdefault(job_id, task)

    def status(self) -> dict[str, Any]:
        """Pool state for ``/health``: the local pool's processes, the queue's waiting jobs and the counters."""
        local = self.local.status()
        return {**local, "pending": local["pending"] + self._queued, "queue_size": self.queue_size,
                "submitted": local["submitted"] + self.counters["submitted"],
                "done": local["done"] + self.counters["done"], "failed": local["failed"] + self.counters["failed"],
                "cancelled": local["cancelled"] + self.counters["cancelled"],
                "rejected": local["rejected"] + self.counters["rejected"]}

    # ----------------------------------------------------------- internals
    def _poll_loop(self) -> None:
        next_reap = 0.0
        while not self._stop.wait(POLL_S):
            try:
                self._refresh()
                now = time.monotonic()
                if now >= next_reap:
                    next_reap = now + self.settings.reap_interval_s
                    self.counters["resent"] += reap_and_resend(self.store, self.broker, self.settings)
                    self._queued = self.store.count_jobs(QUEUED)
            except Exception as exc:  # the database or Redis restarting: keep going, report once per pass
                log.warning("queue watcher: %s: %s", type(exc).__name__, exc)
                self._stop.wait(1.0)

    def _refresh(self) -> None:
        with self._lock:
            ids = list(self._watched)
        if not ids:
            return
        rows = self.store.jobs_state(ids)
        for job_id in ids:
            with self._lock:
                task = self._watched.get(job_id)
            if task is None:
                continue
            row = rows.get(job_id)
            if row is None:  # the row was deleted (refused job)
                with self._lock:
                    self._watched.pop(job_id, None)
                if not task.future.done():
                    task.future.set_result({"state": "ABORTED", "result": None, "error": None})
                continue
            task.update(row)
            if row["state"] in TERMINAL:
                with self._lock:
                    self._watched.pop(job_id, None)
                key = {"DONE": "done", "FAILED": "failed", CANCELLED: "cancelled"}.get(row["state"])
                if key:
                    self.counters[key] += 1
                if not task.future.done():
                    task.future.set_result({"state": row["state"], "result": row["result"], "error": row["error"]})
