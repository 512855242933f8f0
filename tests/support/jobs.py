"""A job plugin for the tests: the ``sleep`` kind, a small real job (steps of a sleep, progress, cancel, fail,
crash), and its route ``POST /jobs/sleep``. It is not shipped: fixtures load this file into the service and its
workers through ``JobManager(plugins=[PLUGIN])``, ``Settings(job_plugins=PLUGIN)`` or
``SERVOPLAN_JOB_PLUGINS=<this file>``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from servoplan.contract.errors import ServoplanError
from servoplan.service.jobs import JobEvents, WorkerState, register_kind, register_warmup
from servoplan.service.routers.jobs import submit_job
from servoplan.service.schemas import JobAccepted, error_responses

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

#: with this set (seconds), every worker's warm-up sleeps that long first: a worker as slow to warm up as one that
#: compiles numba's kernels on a fresh machine
WARMUP_ENV = "SERVOPLAN_TEST_WARMUP_S"


def slow_warmup() -> None:
    """Sleep ``$SERVOPLAN_TEST_WARMUP_S`` seconds (none when unset)."""
    time.sleep(float(os.environ.get(WARMUP_ENV, "0") or 0))


register_warmup(slow_warmup)


class SleepBody(BaseModel):
    """The sleep job's parameters."""

    model_config = ConfigDict(extra="forbid")

    seconds: Annotated[float, Field(ge=0, le=60, allow_inf_nan=False)] = 1.0
    steps: Annotated[int, Field(ge=1, le=1000)] = 10
    ignore_cancel: bool = False
    fail: bool = False
    verbose: bool = False


#: the plugin's route, served by ``create_app`` behind the API key
ROUTER = APIRouter(prefix="/jobs", tags=["jobs"], responses=error_responses(401))


@ROUTER.post("/sleep", status_code=202, response_model=JobAccepted, responses=error_responses(422, 503))
def submit_sleep(request: Request, body: SleepBody) -> JSONResponse:
    """Queue a small real job that sleeps in steps (the tests' job plugin)."""
    return submit_job(request, "sleep", body.model_dump(), budget_s=body.seconds + 30.0, prefix="/jobs")
