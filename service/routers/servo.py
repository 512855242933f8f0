"""``POST /servo``: image-based visual servoing as an asynchronous job (202 + id), and its job views."""

from __future__ import annotations

import importlib.util

from fastapi import Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from servoplan.contract.errors import InvalidRequest, NotAvailable
from servoplan.service.deps import SettingsDep, StoreDep
from servoplan.service.routers.jobs import job_router, prepare_payload, submit_job
from servoplan.service.schemas import JobAccepted, ServoBody, error_responses
from servoplan.service.settings import Settings

router = job_router("/servo", "servo", "servo")


def check_iterations(data: dict, settings: Settings) -> None:
    """``max_iterations`` and ``allowed_planning_time`` within the service's caps."""
    n = data.get("max_iterations")
    if isinstance(n, int) and n > settings.max_servo_iterations:
        raise InvalidRequest(f"at most {settings.max_servo_iterations} in this service", field="max_iterations")
    t = data.get("allowed_planning_time")
    if isinstance(t, int | float) and t > settings.max_planning_time:
        raise InvalidRequest(f"at most {settings.max_planning_time} s in this service", field="allowed_planning_time")


def _validate_servo(data: dict) -> None:
    if importlib.util.find_spec("servoplan.vision.servo") is None:
        raise NotAvailable("visual servoing is not available in this build", field=None)
    from servoplan.vision.servo import ServoRequest

    ServoRequest.from_json(data)


@router.post("", status_code=202, response_model=JobAccepted, responses=error_responses(404, 413, 422, 501, 503),
             summary="Start a visual-servoing job")
async def start_servo(request: Request, body: ServoBody, store: StoreDep, settings: SettingsDep) -> JSONResponse:
    """Queue an IBVS run in the kinematic simulation; poll ``/servo/{id}`` or ``/missions/{id}``."""
    payload, scene_id = await run_in_threadpool(prepare_payload, body, store, settings)
    check_iterations(payload, settings)
    await run_in_threadpool(_validate_servo, payload)
    return submit_job(request, "servo", payload, budget_s=settings.max_job_time, scene_id=scene_id)
