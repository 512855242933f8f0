"""``GET /health`` (no API key needed)."""

from __future__ import annotations

from fastapi import APIRouter, Request

from servoplan import __version__
from servoplan.robot.model import NAMED_ROBOTS
from servoplan.service.deps import JobsDep, SettingsDep
from servoplan.service.schemas import HealthPublic

router = APIRouter(tags=["health"])

#: every robot the service plans for
ROBOTS = [*NAMED_ROBOTS, "point2d"]


def viewer_url(request: Request) -> str | None:
    """Where the running viewer is served (``/viewer/`` on this service), if it runs."""
    viewer = getattr(request.app.state, "viewer", None)
    return None if viewer is None else "/viewer/"


@router.get("/health", response_model=HealthPublic)
async def health(request: Request, settings: SettingsDep, jobs: JobsDep) -> HealthPublic:
    """Liveness, version, robots and worker-pool state."""
    return HealthPublic(version=__version__, robots=ROBOTS, schema_version=request.app.state.schema_version,
                        pool=jobs.status(), viewer=viewer_url(request), auth=settings.api_key is not None)
