"""``POST /plan``: the contract's problem in, the contract's plan result out (run in the worker pool)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool

from servoplan.contract.errors import ClientGone, InvalidRequest, RemoteError
from servoplan.service.deps import JobsDep, SettingsDep, StoreDep
from servoplan.service.routers.jobs import prepare_payload
from servoplan.service.schemas import PlanBody, PlanResultPublic, error_responses

router = APIRouter(tags=["plan"], responses=error_responses(401))


#: seconds a plan may take beyond ``allowed_planning_time`` (loading, IK, smoothing) before it is stopped
PLAN_SLACK_S = 10.0


#: seconds between two checks that the client of a synchronous call is still connected
DISCONNECT_POLL_S = 0.5


def plan_timed_out(message: str) -> dict[str, Any]:
    """The plan result of a call stopped by the service's time budget."""
    return {"status": "TIMED_OUT", "message": message, "path": [], "stats": {}}


async def run_sync(request: Request, jobs: Any, kind: str, payload: dict[str, Any], budget_s: float,
                   timed_out: Callable[[str], dict[str, Any]] = plan_timed_out) -> dict:
    """Run one task in the pool and wait for it; a worker's error becomes the matching HTTP error.

    If the client disconnects first, the task is cancelled (its worker is freed for the next request).
    """
    task = jobs.submit(kind, payload, budget_s=budget_s)
    future = asyncio.wrap_future(task.future)
    try:
        while True:
            done, _ = await asyncio.wait({future}, timeout=DISCONNECT_POLL_S)
            if done:
                break
            if await request.is_disconnected():
                jobs.cancel_task(task)
                raise ClientGone("the client disconnected; the task was cancelled")
    except asyncio.CancelledError:
        jobs.cancel_task(task)
        raise
    outcome = future.result()
    if outcome["state"] == "DONE":
        return outcome["result"]
    error = outcome["error"] or {"status": "INTERNAL", "message": "no result"}
    if error.get("status") == "TIMED_OUT":
        return timed_out(str(error.get("message") or ""))
    raise RemoteError(error)


@router.post("/plan", response_model=PlanResultPublic, responses=error_responses(404, 413, 422, 501, 503))
async def plan(request: Request, body: PlanBody, store: StoreDep, settings: SettingsDep, jobs: JobsDep) -> Any:
    """Plan a collision-free joint-space path (synchronous; ``scene_id`` may replace ``scene``).

    An ``allowed_planning_time`` over the service's ``max_planning_time`` is refused; when it is omitted, the
    contract's default is capped at that maximum.
    """
    given = "allowed_planning_time" in body.model_fields_set
    if given and body.allowed_planning_time > settings.max_planning_time:
        raise InvalidRequest(f"at most {settings.max_planning_time} s in this service", field="allowed_planning_time")
    if body.scene_id is not None:
        payload, _ = await run_in_threadpool(prepare_payload, body, store, settings)
    else:
        payload, _ = prepare_payload(body, store, settings)
    budget_time = min(body.allowed_planning_time, settings.max_planning_time)
    if not given:
        payload["allowed_planning_time"] = budget_time
    return await run_sync(request, jobs, "plan", payload, budget_time + PLAN_SLACK_S)
