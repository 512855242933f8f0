"""Throw-away Redis and PostgreSQL servers on loopback ports, for the scale-out tests (and the bench tests).

They run Debian's ``redis-server`` and PostgreSQL 15 binaries from a temporary folder (data, sockets, logs)
and stop when asked (``stop``, or ``kill9`` to simulate a crash); ``start`` again reuses the same data.
PostgreSQL refuses to run as root: under euid 0 ``initdb``/``postgres`` run as the unprivileged ``postgres``
user (Debian's package creates it), the data folder chowned to it.
"""

from __future__ import annotations

import contextlib
import os
import pwd
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

from tests.support.ports import free_port

REDIS_BIN = "/usr/bin/redis-server"
PG_BIN_DIRS = ["/usr/lib/postgresql/15/bin", "/usr/lib/postgresql/16/bin", "/usr/lib/postgresql/17/bin"]


def pg_bin_dir() -> Path | None:
    """The folder with ``initdb`` and ``postgres``, or ``None``."""
    for d in PG_BIN_DIRS:
        if Path(d, "initdb").exists() and Path(d, "postgres").exists():
            return Path(d)
    found = shutil.which("initdb")
    return Path(found).parent if found else None


def missing_binaries() -> list[str]:
    """What is missing to run ``RedisServer`` and ``PostgresServer`` here (empty: both can run)."""
    out = []
    if not Path(REDIS_BIN).exists() and shutil.which("redis-server") is None:
        out.append("redis-server (apt-get install redis-server)")
    if pg_bin_dir() is None:
        out.append("postgresql initdb/postgres (apt-get install postgresql)")
    if os.geteuid() == 0:
        try:
            pwd.getpwnam("postgres")
        except KeyError:
            out.append("the 'postgres' user (PostgreSQL cannot run as root)")
    return out


def _wait_port(port: int, proc: subprocess.Popen, timeout: float, what: str, log: Path) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{what} exited with {proc.returncode}: {log.read_text(errors='replace')[-2000:]}")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return
        time.sleep(0.05)
    raise RuntimeError(f"{what} did not listen on {port} within {timeout} s: {log.read_text(errors='replace')[-2000:]}")


class _Server:
    proc: subprocess.Popen | None = None

    def stop(self, timeout: float = 15.0) -> None:
        """Stop gracefully (SIGTERM/SIGINT), SIGKILL if it does not exit in ``timeout`` s."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(self._stop_signal)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None

    def kill9(self) -> None:
        """``kill -9`` (a crash); ``start`` recovers from the data folder."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self.proc = None

    _stop_signal = signal.SIGTERM


class RedisServer(_Server):
    """``redis-server`` on ``127.0.0.1:port`` with an append-only file in ``dir`` (survives restarts)."""

    def __init__(self, dir: Path, port: int | None = None) -> None:
        self.dir = Path(dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.port = port or free_port()
        self.log = self.dir / "redis.log"

    @property
    def url(self) -> str:
        """``redis://127.0.0.1:<port>/0``."""
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self, timeout: float = 20.0) -> RedisServer:
        """Start (or restart on the same data); returns ``self`` once the port answers."""
        binary = REDIS_BIN if Path(REDIS_BIN).exists() else (shutil.which("redis-server") or REDIS_BIN)
        with open(self.log, "ab") as logf:
            self.proc = subprocess.Popen(
                [binary, "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "yes",
                 "--appendfsync", "everysec", "--dir", str(self.dir), "--daemonize", "no", "--protected-mode", "yes"],
                stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True,
            )
        _wait_port(self.port, self.proc, timeout, "redis-server", self.log)
        return self


class PostgresServer(_Server):
    """A PostgreSQL cluster in a fresh temporary folder, on ``127.0.0.1:port``, trust auth for ``servoplan``.

    ``url(db)`` is the SQLAlchemy URL of database ``db`` (``create_database`` makes one).
    """

    _stop_signal = signal.SIGINT  # "fast" shutdown

    def __init__(self, port: int | None = None, base: Path | None = None) -> None:
        bindir = pg_bin_dir()
        if bindir is None:
            raise RuntimeError("PostgreSQL binaries not found (apt-get install postgresql)")
        self.bindir = bindir
        self.port = port or free_port()
        # not under pytest's 0700 tmp folders: the postgres user must reach it
        self.root = Path(tempfile.mkdtemp(prefix="servoplan-pg-", dir=str(base) if base else None))
        self.data = self.root / "data"
        self.sockets = self.root / "sock"
        self.log = self.root / "postgres.log"
        self.sockets.mkdir()
        self._as: dict[str, Any] = {}
        if os.geteuid() == 0:
            pw = pwd.getpwnam("postgres")
            self._as = {"user": pw.pw_uid, "group": pw.pw_gid, "extra_groups": []}
            os.chmod(self.root, 0o755)
            for p in (self.root, self.sockets):
                os.chown(p, pw.pw_uid, pw.pw_gid)
        self._initialised = False

    def url(self, db: str = "servoplan") -> str:
        """``postgresql+psycopg://servoplan@127.0.0.1:<port>/<db>``."""
        return f"postgresql+psycopg://servoplan@127.0.0.1:{self.port}/{db}"

    def _run(self, args: list[str]) -> None:
        subprocess.run(args, check=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                       cwd=str(self.root), **self._as)

    def start(self, timeout: float = 60.0) -> PostgresServer:
        """``initdb`` on first start, then ``postgres``; returns ``self`` once the port answers."""
        if not self._initialised:
            self._run([str(self.bindir / "initdb"), "-D", str(self.data), "-U", "servoplan", "-A", "trust",
                       "-E", "UTF8", "--no-sync", "--no-instructions"])
            self._initialised = True
        logf = open(self.log, "ab")  # noqa: SIM115 - handed to the child
        if self._as:
            os.chown(self.log, self._as["user"], self._as["group"])
        try:
            self.proc = subprocess.Popen(
                [str(self.bindir / "postgres"), "-D", str(self.data), "-p", str(self.port), "-k", str(self.sockets),
                 "-c", "listen_addresses=127.0.0.1", "-c", "fsync=off", "-c", "synchronous_commit=off",
                 "-c", "full_page_writes=off", "-c", "max_connections=200", "-c", "shared_buffers=32MB"],
                stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=str(self.root),
                start_new_session=True, **self._as,
            )
        finally:
            logf.close()
        _wait_port(self.port, self.proc, timeout, "postgres", self.log)
        self._wait_accepting(timeout)
        return self

    def _wait_accepting(self, timeout: float) -> None:
        import psycopg

        deadline = time.monotonic() + timeout
        while True:
            try:
                psycopg.connect(host="127.0.0.1", port=self.port, user="servoplan", dbname="postgres",
                                connect_timeout=2).close()
                return
            except psycopg.OperationalError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    def create_database(self, name: str) -> str:
        """Create database ``name`` (if missing); return its URL."""
        import psycopg

        with psycopg.connect(host="127.0.0.1", port=self.port, user="servoplan", dbname="postgres",
                             autocommit=True) as conn:
            exists = conn.execute("SELECT 1 FROM pg_database WHERE datname = %s", (name,)).fetchone()
            if not exists:
                conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def remove(self) -> None:
        """Stop and delete the cluster's folder."""
        self.stop()
        shutil.rmtree(self.root, ignore_errors=True)
