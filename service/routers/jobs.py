"""The job resource shared by ``/servo``, ``/missions`` and ``/jobs``: submit, list, get, cancel, stream.

One code path for every kind: ``job_router(prefix, kind)`` builds the GET/DELETE/events routes;
``submit_job`` records a job and queues it; ``prepare_payload`` resolves ``scene_id`` and applies limits.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, StreamingResponse
from pydantic import BaseModel

from servoplan.contract.errors import Busy, Conflict, InvalidRequest, NotFound, RemoteError
from servoplan.service.deps import JobsDep, SettingsDep, StoreDep
from servoplan.service.jobs import JobManager
from servoplan.service.schemas import JobAccepted, JobPublic, JobsPublic, JobState, error_responses
from servoplan.service.settings import Settings
from servoplan.service.store import TERMINAL, Store

__all__ = ["RemoteError", "job_router", "job_view", "prepare_payload", "submit_job"]

JobId = Annotated[str, Path(max_length=64, description="job id")]
#: seconds between two server-sent-event polls of a job's state; heartbeat comment period
SSE_POLL_S = 0.2
SSE_HEARTBEAT_S = 15.0


def prepare_payload(body: BaseModel, store: Store, settings: Settings) -> tuple[dict[str, Any], str | None]:
    """The JSON a worker gets: ``scene_id`` replaced by the stored scene, robot files refused unless allowed."""
    from servoplan.service.routers.scenes import check_scene_limits

    data = body.model_dump(mode="json", exclude_unset=True, exclude_none=True)
    robot = getattr(body, "robot", None)
    if isinstance(robot, BaseModel):
        if not settings.allow_robot_files:
            raise InvalidRequest("robots by file are disabled in the service; use a robot name", field="robot")
        data["robot"] = robot.model_dump(exclude_none=True)
    elif robot is not None:
        data["robot"] = robot
    scene_id = data.pop("scene_id", None)
    if scene_id is not None:
        if data.get("scene") is not None:
            raise InvalidRequest("give either 'scene' or 'scene_id', not both", field="scene_id")
        data["scene"] = store.get_scene(scene_id)["scene"]
    scene = getattr(body, "scene", None)
    if scene is not None:
        check_scene_limits(scene, settings)
    elif scene_id is not None:
        obstacles = data["scene"].get("obstacles", [])
        if len(obstacles) > settings.max_obstacles:
            raise InvalidRequest(f"at most {settings.max_obstacles} obstacles", field="scene.obstacles")
    return data, scene_id


def job_view(store: Store, jobs: JobManager, job_id: str, kind: str | None = None) -> dict[str, Any]:
    """A job as ``JobPublic``: the stored row, with the live state of an active job laid over it."""
    rec = store.get_job(job_id)
    if kind is not None and rec["kind"] != kind:
        raise NotFound("Job not found", field="job_id")
    live = jobs.live(job_id)
    if live is not None and rec["state"] not in TERMINAL:
        rec.update(state=live.state, progress=live.progress, stage=live.stage, log=list(live.log),
                   started_at=live.started_at or rec["started_at"])
        if live.cancel_reason:
            rec["stage"] = "cancelling" if live.cancel_reason == "CANCELLED" else "timing out"
    return rec


def submit_job(request: Request, kind: str, payload: dict[str, Any], *, budget_s: float,
               scene_id: str | None = None, prefix: str | None = None) -> JSONResponse:
    """Record a job, queue it and answer ``202`` with its URLs (503 + Retry-After when the queue is full)."""
    store: Store = request.app.state.store
    jobs: JobManager = request.app.state.jobs
    rec = store.create_job(kind=kind, request=payload, scene_id=scene_id)
    try:
        jobs.submit(kind, payload, job_id=rec["id"], budget_s=budget_s)
    except Busy:
        store.delete_job(rec["id"])
        raise
    base = prefix or f"/{kind}"
    body = JobAccepted(id=rec["id"], kind=kind, state="QUEUED", url=f"{base}/{rec['id']}",
                       events_url=f"{base}/{rec['id']}/events")
    return JSONResponse(body.model_dump(), status_code=202, headers={"Location": body.url})


def _sse(event: str, data: dict[str, Any]) -> str:
    return f"event: {event}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


def job_router(prefix: str, kind: str | None, tag: str) -> APIRouter:
    """GET list, GET one, DELETE (cancel) and GET events for jobs of ``kind`` (all kinds if ``None``)."""
    router = APIRouter(prefix=prefix, tags=[tag], responses=error_responses(401))
    what = f"{kind} jobs" if kind else "jobs of every kind"

    @router.get("", response_model=JobsPublic, responses=error_responses(422), summary=f"List {what}")
    def list_jobs(
        store: StoreDep,
        state: Annotated[JobState | None, Query()] = None,
        offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
        limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    ) -> Any:
        """A page of jobs, newest first (optionally only those in ``state``)."""
        data, count = store.list_jobs(kind=kind, state=state, offset=offset, limit=limit)
        return {"data": data, "count": count}

    @router.get("/{job_id}", response_model=JobPublic, responses=error_responses(404, 422),
                summary="Job state, progress, stage, log and result")
    def get_job(job_id: JobId, store: StoreDep, jobs: JobsDep) -> Any:
        """State, progress (%), stage, partial log and, once finished, the result."""
        return job_view(store, jobs, job_id, kind)

    @router.delete("/{job_id}", response_model=JobPublic, responses=error_responses(404, 409, 422),
                   summary="Cancel a job")
    async def cancel_job(job_id: JobId, store: StoreDep, jobs: JobsDep, settings: SettingsDep) -> Any:
        """Cancel a queued or running job; answers once it stopped (409 if it had already finished)."""
        rec = await run_in_threadpool(job_view, store, jobs, job_id, kind)
        if rec["state"] in TERMINAL:
            raise Conflict(f"job already finished ({rec['state']})", field="job_id")
        task = jobs.live(job_id)
        if task is not None and jobs.cancel(job_id):
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(task.future)),
                                       timeout=settings.cancel_grace_s + 3.0)
        return await run_in_threadpool(job_view, store, jobs, job_id, kind)

    @router.get("/{job_id}/events", response_class=StreamingResponse, responses={
        200: {"content": {"text/event-stream": {}}, "description": "server-sent events: `progress` ... `end`"},
        **error_responses(404, 422)}, summary="Stream a job's progress (server-sent events)")
    async def job_events(job_id: JobId, store: StoreDep, jobs: JobsDep) -> StreamingResponse:
        """``event: progress`` whenever state/progress/stage/log change, then ``event: end`` with the final job."""
        first = await run_in_threadpool(job_view, store, jobs, job_id, kind)

        async def stream() -> AsyncIterator[str]:
            rec, last, idle = first, None, 0.0
            while True:
                key = (rec["state"], rec["progress"], rec["stage"], len(rec["log"]), rec["log"][-1:])
                if rec["state"] in TERMINAL:
                    yield _sse("end", rec)
                    return
                if key != last:
                    last, idle = key, 0.0
                    yield _sse("progress", {k: rec[k] for k in ("id", "kind", "state", "progress", "stage", "log")})
                elif idle >= SSE_HEARTBEAT_S:
                    idle = 0.0
                    yield ": keep-alive\n\n"
                await asyncio.sleep(SSE_POLL_S)
                idle += SSE_POLL_S
                live = jobs.live(job_id)
                if live is not None:
                    rec = {**rec, "state": live.state, "progress": live.progress, "stage": live.stage,
                           "log": list(live.log)}
                else:
                    rec = await run_in_threadpool(store.get_job, job_id)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    return router


router = job_router("/jobs", None, "jobs")
