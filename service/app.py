"""The FastAPI application factory: routers, error handlers, body limit, request ids, and the lifespan
that owns the store, the worker pool and (optionally) the viewer."""

from __future__ import annotations

import importlib
import importlib.util
import logging
import re
import time
import uuid
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from servoplan import __version__
from servoplan.contract.errors import HTTP_NAMES, Busy, ServoplanError
from servoplan.contract.validation import best_error, field_path
from servoplan.service.deps import require_api_key
from servoplan.service.jobs import JobManager, split_plugins
from servoplan.service.logging import request_id_var
from servoplan.service.settings import Settings
from servoplan.service.store import Store

log = logging.getLogger("servoplan.service")
access_log = logging.getLogger("servoplan.service.access")

_REQUEST_ID = re.compile(r"^[A-Za-z0-9._\-]{1,64}$")


def _request_loc(err: Any) -> tuple[Any, ...]:
    """A validation error's location without its part of the request (``body``, ``query``, ...)."""
    loc = tuple(err.get("loc", ()))
    return loc[1:] if loc and loc[0] in ("body", "query", "path", "header", "cookie") else loc


def error_body(status: str, message: str, field: str | None = None, **extra: Any) -> dict[str, Any]:
    """The JSON of every error answer (``ErrorPublic``)."""
    return {"status": status, "message": message, "field": field, "request_id": request_id_var.get(), **extra}


class RequestContextMiddleware:
    """Request ids (``X-Request-ID`` in and out), the body size limit (413) and one access-log line per request."""

    def __init__(self, app: ASGIApp, max_body_bytes: int) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        incoming = headers.get(b"x-request-id", b"").decode("latin-1")
        rid = incoming if _REQUEST_ID.match(incoming) else uuid.uuid4().hex[:16]
        token = request_id_var.set(rid)
        t0 = time.perf_counter()
        status = {"code": 500}

        async def send_wrapped(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                message.setdefault("headers", [])
                message["headers"] = [*message["headers"], (b"x-request-id", rid.encode())]
            await send(message)

        try:
            if scope["method"] in ("POST", "PUT", "PATCH"):
                too_big = False
                length = headers.get(b"content-length")
                if length is not None and (not length.isdigit() or int(length) > self.max_body_bytes):
                    too_big = True
                chunks: list[bytes] = []
                size = 0
                more = True
                while more and not too_big:
                    message = await receive()
                    if message["type"] == "http.disconnect":
                        return
                    body = message.get("body", b"")
                    size += len(body)
                    if size > self.max_body_bytes:
                        too_big = True
                        break
                    chunks.append(body)
                    more = message.get("more_body", False)
                if too_big:
                    resp = JSONResponse(
                        error_body("PAYLOAD_TOO_LARGE", f"request body over {self.max_body_bytes} bytes", "body"),
                        status_code=413, headers={"Connection": "close"},
                    )
                    await resp(scope, receive, send_wrapped)
                    return
                data = b"".join(chunks)
                replayed = False

                async def receive_replay() -> Message:
                    nonlocal replayed
                    if not replayed:
                        replayed = True
                        return {"type": "http.request", "body": data, "more_body": False}
                    return await receive()

                await self.app(scope, receive_replay, send_wrapped)
            else:
                await self.app(scope, receive, send_wrapped)
        finally:
            access_log.info(
                "%s %s %s", scope["method"], scope["path"], status["code"],
                extra={"method": scope["method"], "path": scope["path"], "status": status["code"],
                       "duration_ms": round(1000 * (time.perf_counter() - t0), 3)},
            )
            request_id_var.reset(token)


def _start_viewer(settings: Settings) -> Any:
    """``servoplan.web.viewer.start_viewer`` on loopback (with an API key always; see ``routers.viewer``), with
    the routes' limits applied to its buttons; ``None`` when the viewer cannot start."""
    if importlib.util.find_spec("servoplan.web.viewer") is None:
        log.info("no viewer module (servoplan.web.viewer); serving without a viewer")
        return None
    from servoplan.service.routers.viewer import apply_limits, viewer_host

    viewer = importlib.import_module("servoplan.web.viewer")
    try:
        started = viewer.start_viewer(viewer_host(settings), settings.viewer_port)
    except Exception:
        log.exception("the viewer did not start; serving without it")
        return None
    apply_limits(started, settings)
    log.info("viewer on %s:%d, served at /viewer/%s", started.host, started.port,
             " (behind the API key)" if settings.api_key is not None else "")
    return started


def _install_handlers(app: FastAPI) -> None:
    @app.exception_handler(ServoplanError)
    async def _servoplan_error(request: Request, exc: ServoplanError) -> JSONResponse:
        headers = {}
        if exc.http_status == 401:
            headers["WWW-Authenticate"] = "Bearer"
        if isinstance(exc, Busy):
            headers["Retry-After"] = str(request.app.state.settings.retry_after_s)
        return JSONResponse(error_body(exc.status, exc.message, exc.field), status_code=exc.http_status,
                            headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = exc.errors()
        detail = []
        for err in errors:
            loc = tuple(err.get("loc", ()))
            if loc and loc[0] in ("body", "query", "path", "header", "cookie"):
                loc = loc[1:]
            loc = tuple(p for p in loc if not (isinstance(p, str) and p.startswith("function-")))
            if err.get("type") == "json_invalid":
                loc = ()
            detail.append({"field": field_path(loc), "message": str(err.get("msg", "")), "type": str(err.get("type"))})
        first = detail[0] if detail else {"field": "body", "message": "invalid request"}
        if detail and errors[0].get("type") != "json_invalid":  # a union: name the member field that got furthest
            stripped = [{**e, "loc": _request_loc(e)} for e in errors]
            err, loc = best_error(stripped)
            first = {"field": field_path(loc), "message": str(err.get("msg", ""))}
        return JSONResponse(error_body("INVALID_REQUEST", first["message"], first["field"], detail=detail),
                            status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        name = HTTP_NAMES.get(exc.status_code, "ERROR")
        message = exc.detail if isinstance(exc.detail, str) else name.replace("_", " ").lower()
        field = "body" if exc.status_code == 400 else None
        return JSONResponse(error_body(name, message, field), status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    @app.exception_handler(Exception)
    async def _internal_error(request: Request, exc: Exception) -> JSONResponse:
        log.error("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
        return JSONResponse(error_body("INTERNAL", "internal error (see the service log for this request id)"),
                            status_code=500)


_ERROR_REF = {"$ref": "#/components/schemas/ErrorPublic"}


def _error_response(code: int) -> dict[str, Any]:
    from servoplan.service.schemas import ERROR_TEXT

    return {"description": ERROR_TEXT.get(code, "error"), "content": {"application/json": {"schema": _ERROR_REF}}}


def honest_openapi(app: FastAPI) -> dict[str, Any]:
    """The OpenAPI document with the error answers the routes really give.

    Every error body is ``ErrorPublic`` (FastAPI's default ``HTTPValidationError`` is never sent: the 422
    handler answers ``ErrorPublic``); a route with a JSON body also answers 400 (unparsable JSON), 413 (over
    the limit) and 422; a route with parameters answers 422; every route but ``/health`` answers 401 when the
    service has an API key.
    """
    if app.openapi_schema is not None:
        return app.openapi_schema
    from fastapi.openapi.utils import get_openapi

    schema = get_openapi(title=app.title, version=app.version, summary=app.summary, description=app.description,
                         routes=app.routes)
    for path, item in schema.get("paths", {}).items():
        for op in item.values():
            if not isinstance(op, dict) or "responses" not in op:
                continue
            responses = op["responses"]
            codes = [401] if path != "/health" else []
            if "requestBody" in op:
                codes += [400, 413, 422]
            if op.get("parameters"):
                codes.append(422)
            for code in codes:
                responses.setdefault(str(code), _error_response(code))
            for code, resp in responses.items():  # FastAPI's own 422 model -> the body the handler really sends
                content = resp.get("content", {}).get("application/json", {})
                if content.get("schema", {}).get("$ref", "").endswith("/HTTPValidationError"):
                    responses[code] = _error_response(int(code))
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for name in ("HTTPValidationError", "ValidationError"):
        components.pop(name, None)
    app.openapi_schema = schema
    return schema


def create_app(settings: Settings | None = None) -> FastAPI:
    """The servoplan HTTP application for ``settings`` (``Settings()`` from the environment if omitted).

    The lifespan opens the store (SQLite in ``data_dir`` or ``settings.database_url``), starts the job runner
    (the local worker pool, marking jobs left running by a dead process ``ABORTED``; or, with
    ``settings.queue_url``, the distributed queue of ``servoplan.service.queue``) and, when ``settings.viewer``
    is set, the viewer; all three are stopped on shutdown.
    """
    settings = settings if settings is not None else Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = Store(settings.store_target)
        jobs: Any
        if settings.queue_url:
            from servoplan.service.queue import QueueJobManager

            # jobs belong to the shared queue: a restarting replica must not abort what other workers run
            # (lost jobs are found by their expired lease instead, see Store.reap); only jobs an embedded
            # service left without a lease are aborted
            aborted = store.recover(unleased_before=time.time() - 60.0)
            if aborted:
                log.warning("%d job(s) left by an embedded service (no queue lease) marked ABORTED", aborted)
            jobs = QueueJobManager(settings, store)
        else:
            aborted = store.recover()
            if aborted:
                log.warning("%d job(s) left running by the previous process marked ABORTED", aborted)
            jobs = JobManager(workers=settings.workers, queue_size=settings.queue_size, store=store,
                              cancel_grace_s=settings.cancel_grace_s, retry_after_s=settings.retry_after_s,
                              plugins=split_plugins(settings.job_plugins))
        jobs.start()
        app.state.store = store
        app.state.schema_version = store.version()
        app.state.jobs = jobs
        app.state.viewer = _start_viewer(settings) if settings.viewer else None
        log.info("service ready", extra={"store": store.where, "workers": settings.workers,
                                         "queue": "local pool" if not settings.queue_url else settings.queue_name})
        try:
            yield
        finally:
            viewer = app.state.viewer
            if viewer is not None:
                try:
                    viewer.stop()
                except Exception:
                    log.exception("viewer stop failed")
            jobs.shutdown()
            store.close()

    app = FastAPI(
        title="servoplan",
        version=__version__,
        summary="Lazy PRM planning and eye-in-hand IBVS for industrial arms, over HTTP.",
        description=(
            "Plan collision-free joint-space paths (`POST /plan`, synchronous), solve IK (`POST /ik`), and run "
            "visual servoing and whole missions as asynchronous jobs (`POST /servo`, `POST /missions`: 202 + id; "
            "`GET /missions/{id}` for state, progress, stage, log and result; `DELETE` cancels; "
            "`GET /missions/{id}/events` streams progress as server-sent events). Scenes can be stored once "
            "(`/scenes`) and planned against by `scene_id`.\n\nErrors are JSON `{status, message, field}`: 422 "
            "names the bad field, 404 unknown ids, 409 conflicts, 413 bodies over the limit, 503 (+ Retry-After) "
            "when the worker queue is full. With `SERVOPLAN_API_KEY` set, every route but `/health` needs "
            "`Authorization: Bearer <key>` (the viewer at `/viewer/` also takes `?key=<key>` once, then a cookie)."
        ),
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.viewer = None
    app.openapi = lambda: honest_openapi(app)  # type: ignore[method-assign]
    _install_handlers(app)
    app.add_middleware(RequestContextMiddleware, max_body_bytes=settings.max_body_bytes)

    from servoplan.service.routers import health, ik, jobs, missions, plan, robots, scenes, servo, viewer

    auth = [Depends(require_api_key)]
    app.include_router(health.router)
    app.include_router(viewer.router)  # its own door: the same key, also as a cookie (browsers, websocket)
    app.include_router(robots.router, dependencies=auth)
    app.include_router(scenes.router, dependencies=auth)
    app.include_router(plan.router, dependencies=auth)
    app.include_router(ik.router, dependencies=auth)
    app.include_router(servo.router, dependencies=auth)
    app.include_router(missions.router, dependencies=auth)
    app.include_router(jobs.router, dependencies=auth)
    from fastapi import APIRouter

    from servoplan.service.jobs import load_plugins

    for module in load_plugins(split_plugins(settings.job_plugins)):
        plugin_router = getattr(module, "ROUTER", None)  # a plugin's routes are optional: see load_plugins
        if isinstance(plugin_router, APIRouter):
            app.include_router(plugin_router, dependencies=auth)
    return app
