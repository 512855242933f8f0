"""``POST /missions`` (plan -> execute -> servo -> recover as an asynchronous job) and the job views."""

from __future__ import annotations

import importlib.util

from fastapi import Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from servoplan.contract.errors import NotAvailable
from servoplan.service.deps import SettingsDep, StoreDep
from servoplan.service.routers.jobs import job_router, prepare_payload, submit_job
from servoplan.service.routers.servo import check_iterations
from servoplan.service.schemas import JobAccepted, MissionBody, error_responses

router = job_router("/missions", "mission", "missions")


def _validate_mission(data: dict) -> None:
    if importlib.util.find_spec("servoplan.mission") is None:
        raise NotAvailable("missions are not available in this build", field=None)
    import servoplan.mission as mission

    validate = getattr(mission, "MissionRequest", None)
    if validate is not None and hasattr(validate, "from_json"):
        validate.from_json(data)


@router.post("", status_code=202, response_model=JobAccepted, responses=error_responses(404, 413, 422, 501, 503),
             summary="Start a mission job")
async def start_mission(request: Request, body: MissionBody, store: StoreDep, settings: SettingsDep) -> JSONResponse:
    """Queue a mission; poll ``GET /missions/{id}``, stream ``/missions/{id}/events``, ``DELETE`` cancels."""
    payload, scene_id = await run_in_threadpool(prepare_payload, body, store, settings)
    check_iterations(payload, settings)
    await run_in_threadpool(_validate_mission, payload)
    return submit_job(request, "mission", payload, budget_s=settings.max_job_time, scene_id=scene_id,
                      prefix="/missions")
