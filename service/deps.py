"""Dependencies of the routers: typed ``Annotated`` aliases over small providers, auth, the 404 lookups."""

from __future__ import annotations

import hmac
from typing import Annotated, Any

from fastapi import Depends, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from servoplan.contract.errors import Unauthorized
from servoplan.service.jobs import JobManager
from servoplan.service.settings import Settings
from servoplan.service.store import Store


# the providers below do no I/O: ``async def`` keeps them on the event loop (a sync dependency would cost a
# thread-pool hop per request)
async def get_settings(request: Request) -> Settings:
    """The app's settings."""
    return request.app.state.settings


async def get_store(request: Request) -> Store:
    """The app's store (opened in the lifespan)."""
    return request.app.state.store


async def get_jobs(request: Request) -> JobManager:
    """The app's job runner (started in the lifespan): the local ``JobManager`` or, with a queue URL, a
    ``servoplan.service.queue.QueueJobManager`` with the same interface."""
    return request.app.state.jobs


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
JobsDep = Annotated[JobManager, Depends(get_jobs)]

bearer_scheme = HTTPBearer(auto_error=False, description="the service's API key (SERVOPLAN_API_KEY), if it has one")


async def require_api_key(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
) -> None:
    """With an API key configured: ``Authorization: Bearer <key>`` must match (constant-time compare)."""
    if settings.api_key is None:
        return
    expected = settings.api_key.get_secret_value().encode()
    given = credentials.credentials.encode() if credentials is not None else b""
    if not hmac.compare_digest(given, expected):
        raise Unauthorized("missing or invalid API key (send 'Authorization: Bearer <key>')", field="Authorization")


def get_scene_or_404(scene_id: Annotated[str, Path(max_length=64)], store: StoreDep) -> dict[str, Any]:
    """The stored scene ``scene_id``, or 404 ``Scene not found``."""
    return store.get_scene(scene_id)


SceneDep = Annotated[dict[str, Any], Depends(get_scene_or_404)]
