"""The 3-D viewer behind the service's door: ``/viewer/`` passes the viser page and its websocket through, with
the same API key as every other route.

viser itself listens on loopback only (``start_viewer``); its client opens its websocket at the page's own URL
(``ws://host:port/viewer``, the trailing slash dropped), which this router also serves. A browser cannot send an
``Authorization`` header with a page load or a websocket, so besides ``Authorization: Bearer <key>`` the viewer
takes ``?key=<key>`` once: the answer sets an HTTP-only, same-site cookie (a token derived from the key, not the
key) and redirects to the same page without the key in its address. Without a valid key the page and its files
are refused with 401 and the websocket is closed before it opens (HTTP 403 on the handshake), so nothing can
be started through the viewer's buttons.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import logging
import threading
from typing import Annotated, Any
from urllib.parse import urlencode

import httpx
from fastapi import APIRouter, Depends, Path, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.websockets import WebSocketDisconnect

from servoplan.contract.errors import NotFound, Unauthorized
from servoplan.service.schemas import error_responses
from servoplan.service.settings import Settings

log = logging.getLogger("servoplan.service.viewer")

router = APIRouter(tags=["viewer"])
#: the cookie that carries the viewer token once a browser gave the key
COOKIE = "servoplan_viewer"
#: websocket close code for a refused viewer connection (policy violation)
WS_POLICY = 1008
_LOOPBACK = "127.0.0.1"


def viewer_token(settings: Settings) -> str | None:
    """The cookie value that stands for the API key (an HMAC of it; ``None`` without a key)."""
    if settings.api_key is None:
        return None
    key = settings.api_key.get_secret_value().encode()
    return hmac.new(key, b"servoplan viewer", hashlib.sha256).hexdigest()


def key_allowed(settings: Settings, headers: Any, cookies: dict[str, str], query_key: str | None = None) -> bool:
    """Whether a viewer request carries the key: the bearer header, the cookie, or ``?key=`` (constant-time)."""
    if settings.api_key is None:
        return True
    expected = settings.api_key.get_secret_value().encode()
    auth = headers.get("authorization", "")
    bearer = auth[7:].strip().encode() if auth[:7].lower() == "bearer " else b""
    token = viewer_token(settings) or ""
    ok = hmac.compare_digest(bearer, expected)
    ok |= hmac.compare_digest(cookies.get(COOKIE, "").encode(), token.encode())
    ok |= query_key is not None and hmac.compare_digest(query_key.encode(), expected)
    return ok


async def require_viewer_key(request: Request) -> None:
    """The viewer's door: 401 unless the request carries the key (header, cookie or ``?key=``)."""
    settings: Settings = request.app.state.settings
    if not key_allowed(settings, request.headers, request.cookies, request.query_params.get("key")):
        raise Unauthorized("missing or invalid API key (open /viewer/?key=<key>, or send 'Authorization: Bearer "
                           "<key>')", field="Authorization")


ViewerAuth = [Depends(require_viewer_key)]


def _viewer_or_404(request: Request | WebSocket) -> Any:
    viewer = getattr(request.app.state, "viewer", None)
    if viewer is None:
        raise NotFound("Viewer not running", field="viewer")
    return viewer


def _with_cookie(request: Request, path: str) -> RedirectResponse | None:
    """After ``?key=``: the same address without the key, and the cookie set."""
    if "key" not in request.query_params:
        return None
    rest = [(k, v) for k, v in request.query_params.multi_items() if k != "key"]
    target = path + (f"?{urlencode(rest)}" if rest else "")
    resp = RedirectResponse(target, status_code=303)
    token = viewer_token(request.app.state.settings)
    if token is not None:
        resp.set_cookie(COOKIE, token, httponly=True, samesite="strict", path="/viewer",
                        secure=request.url.scheme == "https")
    return resp


@router.get("/viewer", status_code=307, response_class=RedirectResponse, dependencies=ViewerAuth,
            responses={307: {"description": "redirect to the viewer page, /viewer/"}, **error_responses(401, 404)})
async def viewer(request: Request) -> RedirectResponse:
    """Redirect to the 3-D viewer's page (404 when it is not running)."""
    _viewer_or_404(request)
    query = f"?{request.url.query}" if request.url.query else ""
    return RedirectResponse(f"/viewer/{query}", status_code=307)


@router.get("/viewer/{path:path}", dependencies=ViewerAuth, response_class=Response, responses={
    200: {"content": {"text/html": {}, "application/octet-stream": {}}, "description": "the viewer's page or file"},
    303: {"description": "the key was accepted: the cookie is set, the address given again without it"},
    **error_responses(401, 404)})
async def viewer_file(request: Request, path: Annotated[str, Path(max_length=512)]) -> Response:
    """The viser page (``/viewer/``) and its files, passed through from the loopback viser server."""
    viewer = _viewer_or_404(request)
    redirect = _with_cookie(request, f"/viewer/{path}")
    if redirect is not None:
        return redirect
    url = f"http://{_LOOPBACK}:{viewer.port}/{path}"
    async with httpx.AsyncClient(timeout=30.0) as client:
        try:
            upstream = await client.get(url, headers={"Accept-Encoding": "identity"})
        except httpx.HTTPError as exc:
            log.warning("viewer unreachable: %s", exc)
            raise NotFound("Viewer not reachable", field="viewer") from None
    if upstream.status_code == 404:
        raise NotFound("No such viewer file", field="path")
    headers = {"Cache-Control": "no-store"}
    return Response(upstream.content, status_code=upstream.status_code, headers=headers,
                    media_type=upstream.headers.get("content-type", "application/octet-stream"))


async def _pump_to_viewer(ws: WebSocket, upstream: Any) -> None:
    while True:
        message = await ws.receive()
        if message["type"] == "websocket.disconnect":
            return
        if message.get("bytes") is not None:
            await upstream.send(message["bytes"])
        elif message.get("text") is not None:
            await upstream.send(message["text"])


async def _pump_to_client(ws: WebSocket, upstream: Any) -> None:
    async for message in upstream:
        if isinstance(message, bytes):
            await ws.send_bytes(message)
        else:
            await ws.send_text(message)


@router.websocket("/viewer")
@router.websocket("/viewer/")
async def viewer_socket(ws: WebSocket) -> None:
    """The viser client's websocket, passed through to the loopback viser server (closed at once without key)."""
    settings: Settings = ws.app.state.settings
    viewer = getattr(ws.app.state, "viewer", None)
    if not key_allowed(settings, ws.headers, ws.cookies, ws.query_params.get("key")) or viewer is None:
        await ws.close(code=WS_POLICY)
        return
    from websockets.asyncio.client import connect
    from websockets.exceptions import InvalidHandshake

    protocols = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    accepted = False
    try:
        async with connect(f"ws://{_LOOPBACK}:{viewer.port}/", subprotocols=protocols or None,  # type: ignore[arg-type]
                           max_size=None, open_timeout=10) as upstream:
            await ws.accept(subprotocol=upstream.subprotocol)
            accepted = True
            tasks = [asyncio.create_task(_pump_to_viewer(ws, upstream)),
                     asyncio.create_task(_pump_to_client(ws, upstream))]
            done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for task in pending:
                task.cancel()
            for task in [*done, *pending]:
                with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, Exception):
                    await task
    except (OSError, TimeoutError, InvalidHandshake) as exc:
        log.warning("viewer websocket unreachable: %s", exc)
    with contextlib.suppress(Exception):
        await ws.close(code=1000 if accepted else 1011)


def viewer_host(settings: Settings) -> str:
    """Where viser listens: loopback, unless ``viewer_host`` names another address and there is no API key
    (with a key, the viewer is reachable only through ``/viewer/``)."""
    host = settings.viewer_host or _LOOPBACK
    if settings.api_key is not None and host not in (_LOOPBACK, "localhost", "::1"):
        log.warning("SERVOPLAN_API_KEY is set: the viewer listens on %s only (not %s); open it at /viewer/",
                    _LOOPBACK, host)
        host = _LOOPBACK
    return host


def apply_limits(viewer: Any, settings: Settings) -> None:
    """Work started from the viewer's buttons obeys the routes' limits: the planning time is capped at
    ``max_planning_time`` and a job running longer than ``max_job_time`` is stopped (like a job of the pool)."""
    controls = getattr(viewer, "controls", None)
    if controls is None:
        return
    budget = controls.time_budget
    cap = float(settings.max_planning_time)
    budget.max = cap
    if budget.value > cap:
        budget.value = cap

    def clamp(_event: Any) -> None:
        if budget.value > cap:
            budget.value = cap

    budget.on_update(clamp)
    submit = controls.submit

    def submit_with_deadline(name: str, fn: Any) -> Any:
        if budget.value > cap:  # a value set between two callbacks
            budget.value = cap
        future = submit(name, fn)
        if future is not None:
            timer = threading.Timer(settings.max_job_time, controls.request_stop)
            timer.daemon = True
            timer.start()
            future.add_done_callback(lambda _f: timer.cancel())
        return future

    controls.submit = submit_with_deadline
