"""The distributed job runner, worker side: ``servoplan worker`` consumes the Dramatiq queue and runs the jobs.

One ``QueueWorker`` per host process: a Dramatiq ``Worker`` with ``concurrency`` threads takes messages
``(job_id, kind, budget_s)`` from Redis; each thread claims its job in the store (``Store.claim_job``: exactly
one worker wins), runs it in the same local process pool the single-process service uses (``JobManager`` with
``reserve_sync=False``: progress protocol, cancel, time budget, a stuck task's process killed), and every
``lease_s / 5`` seconds writes progress + log and renews its lease in the store (which also tells it about a
cancel). The result is written only while the lease is still held. The message is acknowledged when the job
ended, so a killed worker's message comes back (Dramatiq's own redelivery) and, independently, its expired
lease makes ``Store.reap`` re-queue the job (bounded by ``max_attempts``, then ``FAILED``).

``stop()`` (SIGTERM) drains: running jobs are stopped, handed back ``QUEUED`` (the attempt not counted) and
sent again for another worker; then the pool and the connections are closed.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from typing import Any

from servoplan.contract.errors import Busy
from servoplan.service.jobs import MAX_LOG_LINES, JobManager, split_plugins
from servoplan.service.queue import JOB_ACTOR, make_broker, reap_and_resend, send_job
from servoplan.service.settings import Settings
from servoplan.service.store import Store

log = logging.getLogger("servoplan.service.worker")


def _joined(prior: list[str], lines: Any) -> list[str]:
    """Earlier attempts' log lines, then this attempt's, the newest ``MAX_LOG_LINES`` kept."""
    return [*prior, *lines][-MAX_LOG_LINES:]


class QueueWorker:
    """Runs queued jobs (see the module docstring).

    Parameters
    ----------
    settings : ``queue_url`` and ``database_url`` must be set; ``lease_s``, ``max_attempts``,
        ``requeue_after_s``, ``reap_interval_s``, ``cancel_grace_s`` apply.
    concurrency : jobs run at once (worker processes of the pool, Dramatiq threads).
    """

    def __init__(self, settings: Settings, concurrency: int = 1) -> None:
        import dramatiq

        if not settings.queue_url:
            raise ValueError("a queue worker needs settings.queue_url")
        self.settings = settings
        self.concurrency = concurrency
        self.name = f"{socket.gethostname()}:{os.getpid()}"
        self.store = Store(settings.store_target)
        self.pool = JobManager(workers=concurrency, queue_size=concurrency, store=None,
                               cancel_grace_s=settings.cancel_grace_s, reserve_sync=False,
                               plugins=split_plugins(settings.job_plugins))
        self.broker = make_broker(settings)
        dramatiq.Actor(self._run, broker=self.broker, actor_name=JOB_ACTOR, queue_name=settings.queue_name,
                       priority=0, options={})
        self._worker: Any = None
        self._draining = threading.Event()
        self._stopped = threading.Event()
        self._reaper: threading.Thread | None = None
        self.counters = {"claimed": 0, "done": 0, "failed": 0, "cancelled": 0, "dropped": 0, "released": 0,
                         "lost": 0}

    @property
    def beat_s(self) -> float:
        """Seconds between two lease renewals (and progress writes) of a running job."""
        return max(0.2, self.settings.lease_s / 5.0)

    # ----------------------------------------------------------- lifecycle
    def start(self, ready_timeout: float = 120.0) -> None:
        """Start the pool (waits until its processes imported the planning stack and ran their warm-ups: the
        compiled kernels), then consume the queue."""
        import dramatiq

        self.pool.start()
        if not self.pool.wait_ready(ready_timeout):
            log.warning("worker pool not ready after %.0f s; consuming anyway", ready_timeout)
        self._worker = dramatiq.Worker(self.broker, worker_threads=self.concurrency, worker_timeout=250)
        self._worker.queue_prefetch = self.concurrency  # no message waits behind a busy thread
        self._worker.start()
        self._reaper = threading.Thread(target=self._reap_loop, name="servoplan-reaper", daemon=True)
        self._reaper.start()
        log.info("queue worker %s consuming %s (concurrency %d, store %s)", self.name, self.settings.queue_name,
                 self.concurrency, self.store.where)

    def stop(self, timeout: float = 20.0) -> None:
        """Drain (running jobs go back to the queue), stop consuming, close the pool and the connections."""
        self._draining.set()
        if self._worker is not None:
            self._worker.stop(timeout=int(1000 * timeout))
        self._stopped.set()
        if self._reaper is not None:
            self._reaper.join(2.0)
        self.pool.shutdown()
        self.broker.close()
        self.store.close()
        log.info("queue worker %s stopped: %s", self.name, self.counters)

    def _reap_loop(self) -> None:
        while not self._stopped.wait(self.settings.reap_interval_s):
            try:
                reap_and_resend(self.store, self.broker, self.settings)
            except Exception as exc:
                log.warning("reaper: %s: %s", type(exc).__name__, exc)

    # ----------------------------------------------------------- one job
    def _run(self, job_id: str, kind: str, budget_s: float) -> None:
        """The actor: claim ``job_id``, run it in the pool, keep its lease, write its end (see the module doc)."""
        if self._draining.is_set():  # a message taken while stopping: give it back to the queue
            send_job(self.broker, self.settings, job_id, kind, budget_s)
            return
        try:
            meta = self.store.claim_job(job_id, self.name, self.settings.lease_s)
        except Exception as exc:  # the store is unreachable (restarting): put the message back, try again later
            log.warning("job %s: could not claim it (%s: %s); message sent again", job_id, type(exc).__name__, exc)
            time.sleep(1.0)
            send_job(self.broker, self.settings, job_id, kind, budget_s)
            return
        if meta is None:
            self.counters["dropped"] += 1
            log.info("job %s is not queued any more (finished, cancelled or running elsewhere): message dropped",
                     job_id)
            return
        attempt = int(meta["attempts"])
        self.counters["claimed"] += 1
        log.info("job %s (%s) claimed, attempt %d", job_id, kind, attempt)
        try:
            payload = self.store.job_request(job_id)
            prior = self.store.get_job(job_id)["log"]  # earlier attempts' lines (why it is retried) stay first
            task = self.pool.submit(kind, payload, job_id=job_id, budget_s=budget_s)
        except Busy:
            self._release(job_id, kind, budget_s, attempt, "worker pool busy; handed back to the queue")
            return
        except Exception as exc:
            log.exception("job %s could not start", job_id)
            self.store.finish_job(job_id, self.name, attempt, state="FAILED", stage="failed", finished_at=time.time(),
                                  error={"status": "INTERNAL", "message": f"{type(exc).__name__}: {exc}"[:500],
                                         "field": None, "http_status": 500})
            return
        lost = released = False
        last_beat = time.monotonic()
        while True:
            try:
                outcome = task.future.result(timeout=0.1)
                break
            except TimeoutError:
                pass
            if self._draining.is_set() and not (released or lost):
                released = True
                self.pool.cancel(job_id, "REQUEUE")
            if time.monotonic() - last_beat < self.beat_s or lost:
                continue
            last_beat = time.monotonic()
            try:
                held, cancel = self.store.heartbeat_job(job_id, self.name, attempt, self.settings.lease_s,
                                                        progress=task.progress, stage=task.stage,
                                                        log=_joined(prior, task.log))
            except Exception as exc:  # database unreachable: keep running; the lease may run out meanwhile
                log.warning("job %s: lease renewal failed: %s", job_id, exc)
                continue
            if not held:
                lost = True
                self.counters["lost"] += 1
                log.warning("job %s: lease lost (re-queued or finished elsewhere); stopping it here", job_id)
                self.pool.cancel(job_id, "LOST")
            elif cancel and task.cancel_reason is None:
                self.pool.cancel(job_id, "CANCELLED")
        if lost:
            return
        if released:
            self._release(job_id, kind, budget_s, attempt, f"worker {self.name} stopped; handed back to the queue")
            return
        state = outcome["state"]
        if state == "ABORTED":  # the pool stopped under us (shutdown): hand the job back
            self._release(job_id, kind, budget_s, attempt, f"worker {self.name} stopped; handed back to the queue")
            return
        key = {"DONE": "done", "FAILED": "failed"}.get(state, "cancelled")
        self.counters[key] += 1
        ok = self.store.finish_job(job_id, self.name, attempt, state=state, stage=state.lower(),
                                   progress=100.0 if state == "DONE" else task.progress,
                                   log=_joined(prior, task.log),
                                   result=outcome["result"], error=outcome["error"], finished_at=time.time())
        log.info("job %s %s%s", job_id, state, "" if ok else " (lease lost before the end: result not written)")

    def _release(self, job_id: str, kind: str, budget_s: float, attempt: int, reason: str) -> None:
        if self.store.release_job(job_id, self.name, attempt, self.settings.requeue_after_s, reason):
            self.counters["released"] += 1
            send_job(self.broker, self.settings, job_id, kind, budget_s)
            log.info("job %s handed back to the queue", job_id)
