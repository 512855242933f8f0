"""Fixtures: a real ``servoplan serve`` (uvicorn) subprocess on a free 127.0.0.1 port with a tmp data dir;
for the scale-out tests real PostgreSQL and Redis servers and ``servoplan worker`` processes. Servers and
workers load the tests' job plugin (``tests/support/jobs.py``: the ``sleep`` kind) through
``SERVOPLAN_JOB_PLUGINS``, which also serves its route ``POST /jobs/sleep``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.support.jobs import PLUGIN as SLEEP_PLUGIN
from tests.support.ports import free_port


class Server:
    """One ``servoplan serve`` process (``--no-viewer`` unless ``viewer``); ``start``/``stop`` (SIGTERM) / ``kill9``."""

    def __init__(self, data_dir: Path, *, workers: int = 2, env: dict[str, str] | None = None,
                 viewer: bool = False) -> None:
        self.data_dir = data_dir
        self.viewer = viewer
        self.workers = workers
        self.env = env or {}
        self.port = free_port()
        self.proc: subprocess.Popen | None = None
        self.log_path = data_dir / f"server-{self.port}.log"

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = 60.0) -> Server:
        env = {k: v for k, v in os.environ.items() if not k.startswith("SERVOPLAN_")}
        env.update({"SERVOPLAN_JOB_PLUGINS": SLEEP_PLUGIN, "SERVOPLAN_LOG_LEVEL": "INFO",
                    **self.env})
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - kept open for the process's lifetime
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "servoplan.cli", "serve", *([] if self.viewer else ["--no-viewer"]),
             "--port", str(self.port), "--data-dir", str(self.data_dir), "--workers", str(self.workers)],
            env=env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}: {self.log_path.read_text()[-3000:]}")
            try:
                r = httpx.get(self.url + "/health", timeout=2)
                if r.status_code == 200 and r.json()["pool"]["ready"] == self.workers:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"server did not come up: {self.log_path.read_text()[-3000:]}")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None

    def kill9(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)
        self.proc = None

    def client(self, **kw) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=kw.pop("timeout", 60), **kw)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


@pytest.fixture(scope="session")
def server(tmp_path_factory):
    """The shared server: 2 workers, test jobs on, no API key, 2 s planning/IK time cap (bounded fuzzing)."""
    srv = Server(tmp_path_factory.mktemp("svc"), workers=2,
                 env={"SERVOPLAN_MAX_PLANNING_TIME": "2", "SERVOPLAN_QUEUE_SIZE": "64",
                      "SERVOPLAN_MAX_BODY_BYTES": str(256 * 1024), "SERVOPLAN_MAX_JOB_TIME": "60"}).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def client(server):
    with server.client() as c:
        yield c


def wait_state(client: httpx.Client, url: str, states: set[str], timeout: float = 30.0) -> dict:
    """Poll a job URL until its state is in ``states``."""
    deadline = time.monotonic() + timeout
    job = {}
    while time.monotonic() < deadline:
        job = client.get(url).json()
        if job.get("state") in states:
            return job
        time.sleep(0.05)
    raise AssertionError(f"job never reached {states}: {job}")


# ------------------------------------------------------------------ scale-out: real Redis and PostgreSQL servers
def require_scaleout_servers() -> None:
    """Skip (locally) or fail (CI=true) when redis-server / PostgreSQL are not installed."""
    from tests.support.localservers import missing_binaries

    missing = missing_binaries()
    if missing:
        reason = "scale-out tests need " + ", ".join(missing) + " (tools/test.sh installs them as root)"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(reason)
        pytest.skip(reason)


@pytest.fixture(scope="session")
def pg_server():
    """One PostgreSQL 15 cluster on a loopback port for the session (stopped and deleted at the end)."""
    require_scaleout_servers()
    from tests.support.localservers import PostgresServer

    pg = PostgresServer()
    try:
        pg.start()
        yield pg
    finally:
        pg.remove()


@pytest.fixture
def pg_url(pg_server, request):
    """A fresh database on ``pg_server`` for one test; its SQLAlchemy URL."""
    import re

    name = "t_" + re.sub(r"[^a-z0-9]+", "_", request.node.name.lower())[:40] + f"_{os.getpid()}_{time.monotonic_ns()}"
    return pg_server.create_database(name[:63])


class Worker:
    """One ``servoplan worker`` process on a queue and a store; ``start``/``stop`` (SIGTERM)/``kill9``."""

    def __init__(self, log_dir: Path, env: dict[str, str], concurrency: int = 1) -> None:
        self.env = env
        self.concurrency = concurrency
        self.proc: subprocess.Popen | None = None
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f"worker-{id(self):x}.log"

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def start(self, timeout: float = 90.0) -> Worker:
        env = {k: v for k, v in os.environ.items() if not k.startswith("SERVOPLAN_")}
        env.update({"SERVOPLAN_JOB_PLUGINS": SLEEP_PLUGIN, "SERVOPLAN_LOG_LEVEL": "INFO", **self.env})
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - kept open for the process's lifetime
        start = self.log_path.stat().st_size
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "servoplan.cli", "worker", "--concurrency", str(self.concurrency)],
            env=env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"worker exited with {self.proc.returncode}: {self.log()[-3000:]}")
            if "consuming" in self.log()[start:]:
                return self
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"worker did not start: {self.log()[-3000:]}")

    def stop(self, timeout: float = 30.0) -> int | None:
        code = None
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                code = self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None
        return code

    def kill9(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)
        self.proc = None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")
