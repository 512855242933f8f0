"""``servoplan worker``: run queued jobs (servo, missions, bench cells) from the shared Redis queue."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

NAME = "worker"
HELP = "run jobs from the distributed queue (scale-out: N services, M workers, Redis, PostgreSQL)"
EPILOG = """examples:
  servoplan worker --queue-url redis://127.0.0.1:6379/0 --database-url postgresql+psycopg://servoplan@db/servoplan
  SERVOPLAN_QUEUE_URL=redis://redis:6379/0 SERVOPLAN_DATABASE_URL=postgresql://... servoplan worker --concurrency 2
Stops cleanly on SIGTERM/SIGINT: running jobs go back to the queue for another worker. See docs/scale-out.md.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``servoplan worker`` (each overrides the matching ``SERVOPLAN_*`` variable)."""
    parser.add_argument("--queue-url", default=None, help="redis:// URL of the queue (SERVOPLAN_QUEUE_URL)")
    parser.add_argument("--database-url", default=None,
                        help="store URL, e.g. postgresql+psycopg://user@host/db (SERVOPLAN_DATABASE_URL)")
    parser.add_argument("--concurrency", type=int, default=1, help="jobs run at once (worker processes, default 1)")
    parser.add_argument("--lease", type=float, default=None,
                        help="seconds a running job's lease lasts without renewal (SERVOPLAN_LEASE_S, default 15)")


def run(args: argparse.Namespace) -> int:
    """Build the settings, start the worker, wait for SIGTERM/SIGINT, drain and stop."""
    from pydantic import ValidationError

    from servoplan.contract.errors import InvalidRequest
    from servoplan.robot.validation import field_path
    from servoplan.service.logging import configure_logging
    from servoplan.service.settings import Settings
    from servoplan.service.worker import QueueWorker

    if not 1 <= args.concurrency <= 64:
        raise InvalidRequest("between 1 and 64", field="concurrency")
    overrides = {k: v for k, v in {"queue_url": args.queue_url, "database_url": args.database_url,
                                   "lease_s": args.lease}.items() if v is not None}
    try:
        settings = Settings(**overrides)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise InvalidRequest(err["msg"], field=field_path(tuple(err["loc"]))) from None
    if not settings.queue_url:
        raise InvalidRequest("a worker needs the queue: --queue-url or SERVOPLAN_QUEUE_URL", field="queue_url")
    if not settings.database_url:
        sys.stderr.write(f"warning: no --database-url; using the local SQLite file {settings.db_path} "
                         "(only services on this host see the results)\n")
    configure_logging(settings.log_level)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    worker = QueueWorker(settings, concurrency=args.concurrency)
    worker.start()
    sys.stderr.write(f"servoplan worker {worker.name}: queue {settings.queue_name}, store {worker.store.where}\n")
    sys.stderr.flush()
    while not stop.wait(0.5):
        pass
    worker.stop()
    return 0
