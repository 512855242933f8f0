"""Fan a batch of jobs (benchmark grid cells, missions) out over the distributed queue and gather the results.

``FanOut(queue_url, database_url)`` records each item as a job in the shared store and sends it to the queue the
``servoplan worker`` processes consume (the same path as ``POST /missions``, without an HTTP service), then polls
the store until every job ended and returns the results in submission order. A benchmark grid cell is a job
of kind ``bench_cell`` whose request is ``{"problem": <plan request JSON>, "label": <config name>}``; the worker
runs it with ``planners.bench.common.run_plan`` and answers ``{"status", "run": <Run as a dict>}``
(``cell_run`` turns that back into a ``Run``). ``servoplan bench grid`` uses it.

``LocalCluster`` starts the throw-away pieces for a single-machine run or a test: a Redis and a PostgreSQL
server on loopback ports (``servoplan.service.localservers``) and ``n`` ``servoplan worker`` processes.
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


def cell_request(problem: dict[str, Any], label: str) -> dict[str, Any]:
    """The request of one ``bench_cell`` job."""
    return {"problem": problem, "label": label}


def cell_run(job: dict[str, Any], label: str) -> Any:
    """A finished ``bench_cell`` job as a ``planners.bench.common.Run`` (a failed job: status = its error)."""
    import math

    from servoplan.bench.common import Run

    result = job.get("result") or {}
    run = result.get("run")
    if job["state"] != "DONE" or not run:
        status = (job.get("error") or {}).get("status") or job["state"]
        return Run(planner=label, status=str(status), time_s=math.nan, wall_s=math.nan, collision_checks=0,
                   path_nodes=0, path_length=math.nan)
    fields = {k: run[k] for k in ("planner", "status", "time_s", "wall_s", "collision_checks", "path_nodes",
                                  "path_length", "stages_s", "path", "extra") if k in run}
    fields["path_length"] = math.nan if fields.get("path_length") is None else fields["path_length"]
    return Run(**fields)


class LocalCluster:
    """Redis + PostgreSQL on loopback ports and ``workers`` ``servoplan worker`` processes, for one machine.

    ``with LocalCluster(2) as c: FanOut(c.queue_url, c.database_url)...``; ``resize(n)`` changes the number
    of workers (each waits until its pool is ready). Everything is stopped and deleted on exit.
    """

    def __init__(self, workers: int = 1, *, lease_s: float = 15.0, log_dir: Path | None = None) -> None:
        from servoplan.service.localservers import PostgresServer, RedisServer

        self.root = Path(tempfile.mkdtemp(prefix="servoplan-cluster-"))
        self.log_dir = log_dir or self.root
        self.redis = RedisServer(self.root / "redis")
        self.pg = PostgresServer()
        self.n_workers = workers
        self.lease_s = lease_s
        self.procs: list[subprocess.Popen] = []
        self.database_url = ""

    @property
    def queue_url(self) -> str:
        """The Redis queue's URL."""
        return self.redis.url

    def __enter__(self) -> LocalCluster:
        try:
            self.redis.start()
            self.pg.start()
            self.database_url = self.pg.create_database("servoplan")
            Store(self.database_url).close()  # migrate once, before the workers start
            self.resize(self.n_workers)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.resize(0)
        self.pg.remove()
        self.redis.stop()
        import shutil

        shutil.rmtree(self.root, ignore_errors=True)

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
