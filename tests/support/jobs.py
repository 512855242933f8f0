"""A job plugin for the tests: the ``sleep`` kind, a small real job (steps of a sleep, progress, cancel, fail,
crash). It is not shipped: fixtures load this file into the service's and workers' pools through
``JobManager(plugins=[PLUGIN])`` or ``SERVOPLAN_JOB_PLUGINS=<this file>``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

from servoplan.contract.errors import ServoplanError
from servoplan.service.jobs import JobEvents, WorkerState, register_kind

#: the path to give ``JobManager(plugins=...)`` or ``SERVOPLAN_JOB_PLUGINS``
PLUGIN = str(Path(__file__).resolve())


def job_sleep(payload: dict, events: JobEvents, should_stop: Callable[[], bool], state: WorkerState) -> dict:
    """``steps`` steps of ``seconds/steps``, reporting progress, honouring cancel unless ``ignore_cancel``;
    ``fail`` raises a ``ServoplanError`` naming the field, ``crash`` ends the worker process with exit 3."""
    seconds = float(payload.get("seconds", 1.0))
    steps = max(1, int(payload.get("steps", 10)))
    for i in range(steps):
        if should_stop() and not payload.get("ignore_cancel"):
            events.log(f"stopped at step {i}")
            return {"status": "CANCELLED", "steps_done": i, "pid": os.getpid()}
        events.progress("sleep", 100.0 * i / steps, message=f"step {i}" if payload.get("verbose") else None)
        time.sleep(seconds / steps)
    if payload.get("fail"):
        raise ServoplanError("asked to fail", field="fail")
    if payload.get("crash"):
        os._exit(3)
    events.progress("sleep", 100.0)
    return {"status": "DONE", "steps_done": steps, "pid": os.getpid(), "worker": state.index}


register_kind("sleep", job_sleep)
