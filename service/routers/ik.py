"""``POST /ik``: inverse kinematics (collision-free when a scene is given), run in the worker pool."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool

from servoplan.contract.errors import InvalidRequest
from servoplan.service.deps import JobsDep, SettingsDep, StoreDep
from servoplan.service.routers.jobs import prepare_payload
from servoplan.service.routers.plan import run_sync
from servoplan.service.schemas import IKBody, IKResultPublic, error_responses

router = APIRouter(tags=["ik"], responses=error_responses(401))


@router.post("/ik", response_model=IKResultPublic, responses=error_responses(404, 413, 422, 501, 503))
async def solve_ik(request: Request, body: IKBody, store: StoreDep, settings: SettingsDep, jobs: JobsDep) -> Any:
    """Joint configuration placing ``target.link`` (default: the tool frame) at ``target``'s pose."""
    if body.time_limit > settings.max_planning_time:
        raise InvalidRequest(f"at most {settings.max_planning_time} s in this service", field="time_limit")
    payload, _ = await run_in_threadpool(prepare_payload, body, store, settings)
    payload.setdefault("seed", body.seed)
    payload.setdefault("restarts", body.restarts)
    payload.setdefault("tolerance", body.tolerance)
    payload.setdefault("time_limit", body.time_limit)
    return await run_sync(request, jobs, "ik", payload, body.time_limit + 10.0, timed_out=_ik_timed_out)


def _ik_timed_out(message: str) -> dict[str, Any]:
    return {"status": "TIMED_OUT", "success": False, "q": [], "residual": None, "iterations": 0, "restarts": 0,
            "rejected": 0, "time_s": 0.0, "message": message}
