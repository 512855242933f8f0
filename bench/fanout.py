"""Fan a batch of jobs (benchmark grid cells, missions) out over the distributed queue and gather the results.

``FanOut(queue_url, database_url)`` records each item as a job in the shared store and sends it to the queue the
``servoplan worker`` processes consume (the same path as ``POST /missions``, without an HTTP service), then polls
the store until every job ended and returns the results in submission order. A benchmark grid cell is an
ordinary ``plan`` job (a plan request in, a plan result out); ``plan_job_run`` turns a finished one into a
``bench.common.Run``. ``servoplan bench grid`` and ``servoplan bench queue`` use it.

The queue (Redis) and the store (PostgreSQL) are the deployment's (``compose.yaml`` runs both); ``LocalWorkers``
starts ``n`` ``servoplan worker`` processes on this machine against them, for a bench that measures how
throughput changes with the number of workers.
"""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from servoplan.service.queue import make_broker, send_job
from servoplan.service.settings import Settings
from servoplan.service.store import TERMINAL, Store

log = logging.getLogger("servoplan.bench.fanout")

#: seconds between two polls of the store for finished jobs
POLL_S = 0.2


class FanOut:
    """Submit jobs to the queue and collect their results.

    Parameters
    ----------
    queue_url : ``redis://...`` of the queue the workers consume.
    database_url : the store the workers write to (``postgresql+psycopg://...``).
    queue_name : the queue (and Redis namespace), ``servoplan`` unless the deployment changed it.
    """

    def __init__(self, queue_url: str, database_url: str, queue_name: str = "servoplan") -> None:
        self.settings = Settings(queue_url=queue_url, database_url=database_url, queue_name=queue_name)
        self.store = Store(database_url)
        self.broker = make_broker(self.settings)

    def close(self) -> None:
        """Release the connections."""
        self.broker.close()
        self.store.close()

    def __enter__(self) -> FanOut:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def submit(self, kind: str, request: dict[str, Any], budget_s: float) -> str:
        """Record one job ``QUEUED`` and send it; returns its id."""
        job_id = self.store.create_job(kind=kind, request=request)["id"]
        self.store.enqueue_job(job_id, budget_s=budget_s, requeue_after_s=self.settings.requeue_after_s)
        send_job(self.broker, self.settings, job_id, kind, budget_s)
        return job_id

    def run(self, kind: str, requests: Sequence[dict[str, Any]], budget_s: float, *,
            on_done: Callable[[int, dict[str, Any]], None] | None = None,
            timeout_s: float | None = None) -> list[dict[str, Any]]:
        """Submit every request as a job of ``kind`` and wait for all of them.

        Returns the finished jobs (``JobPublic`` dicts: ``state``, ``result``, ``error``, ...) in the order of
        ``requests``; ``on_done(index, job)`` is called as each one ends. ``TimeoutError`` after ``timeout_s``
        (the unfinished jobs are cancelled).
        """
        ids = [self.submit(kind, r, budget_s) for r in requests]
        index = {job_id: i for i, job_id in enumerate(ids)}
        done: dict[str, dict[str, Any]] = {}
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while len(done) < len(ids):
            if deadline is not None and time.monotonic() > deadline:
                for job_id in ids:
                    if job_id not in done:
                        self.store.request_cancel(job_id)
                raise TimeoutError(f"{len(ids) - len(done)} of {len(ids)} jobs unfinished after {timeout_s} s")
            time.sleep(POLL_S)
            pending = [j for j in ids if j not in done]
            for job_id, row in self.store.jobs_state(pending).items():
                if row["state"] in TERMINAL:
                    done[job_id] = row
                    if on_done is not None:
                        on_done(index[job_id], row)
        return [done[j] for j in ids]


def plan_job_run(job: dict[str, Any], label: str) -> Any:
    """A finished ``plan`` job as a ``bench.common.Run`` (a failed job: status = its error, no figures);
    ``wall_s`` is the job's time in its worker (started to finished)."""
    import math

    from servoplan.bench.common import Run, run_from_result

    result = job.get("result")
    if job["state"] != "DONE" or not result:
        status = (job.get("error") or {}).get("status") or job["state"]
        return Run(planner=label, status=str(status), time_s=math.nan, wall_s=math.nan, collision_checks=0,
                   path_nodes=0, path_length=math.nan)
    start, end = job.get("started_at"), job.get("finished_at")
    wall = float(end) - float(start) if start is not None and end is not None else math.nan
    return run_from_result(result, label, wall)


class LocalWorkers:
    """``servoplan worker`` processes on this machine, consuming ``queue_url`` and writing to ``database_url``.

    ``with LocalWorkers(queue_url, database_url) as w: w.resize(2)``; ``resize(n)`` stops or starts workers
    (each new one waits until it consumes). All are stopped on exit.
    """

    def __init__(self, queue_url: str, database_url: str, workers: int = 0, *, lease_s: float = 15.0,
                 log_dir: Path | None = None) -> None:
        self.queue_url = queue_url
        self.database_url = database_url
        self.n_workers = workers
        self.lease_s = lease_s
        self._tmp = None if log_dir is not None else tempfile.TemporaryDirectory(prefix="servoplan-workers-")
        self.log_dir = log_dir if log_dir is not None else Path(self._tmp.name)
        self.procs: list[subprocess.Popen] = []

    def __enter__(self) -> LocalWorkers:
        try:
            Store(self.database_url).close()  # migrate once, before the workers start
            self.resize(self.n_workers)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.resize(0)
        if self._tmp is not None:
            self._tmp.cleanup()

    def resize(self, n: int, timeout: float = 120.0) -> None:
        """Stop or start workers until ``n`` run (each new one waits until it consumes)."""
        while len(self.procs) > n:
            proc = self.procs.pop()
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        # the command line overrides the SERVOPLAN_* variables this process may have
        cmd = [sys.executable, "-m", "servoplan.cli", "worker", "--queue-url", self.queue_url, "--database-url",
               self.database_url, "--lease", str(self.lease_s)]
        while len(self.procs) < n:
            path = self.log_dir / f"worker-{len(self.procs)}-{time.monotonic_ns()}.log"
            with open(path, "ab") as logf:
                proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
            self.procs.append(proc)
            deadline = time.monotonic() + timeout
            while b"servoplan worker " not in path.read_bytes():
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"worker did not start: {path.read_text(errors='replace')[-2000:]}")
                time.sleep(0.1)
