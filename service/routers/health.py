"""``GET /health`` (no API key needed) and ``GET /viewer`` (redirect to the viser page)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import RedirectResponse

from servoplan import __version__
from servoplan.contract.errors import NotFound
from servoplan.robot.model import NAMED_ROBOTS
from servoplan.service.deps import JobsDep, SettingsDep
from servoplan.service.schemas import HealthPublic, error_responses

router = APIRouter(tags=["health"])
viewer_router = APIRouter(tags=["viewer"], responses=error_responses(401))

#: every robot the service plans for
ROBOTS = [*NAMED_ROBOTS, "point2d"]


def viewer_url(request: Request) -> str | None:
    """URL of the running viewer, if any."""
    viewer = getattr(request.app.state, "viewer", None)
    return None if viewer is None else str(viewer.url)


@router.get("/health", response_model=HealthPublic)
async def health(request: Request, settings: SettingsDep, jobs: JobsDep) -> HealthPublic:
    """Liveness, version, robots and worker-pool state."""
    return HealthPublic(version=__version__, robots=ROBOTS, schema_version=request.app.state.schema_version,
                        pool=jobs.status(), viewer=viewer_url(request), auth=settings.api_key is not None)


@viewer_router.get("/viewer", status_code=307, response_class=RedirectResponse,
                   responses={307: {"description": "redirect to the viewer"}, **error_responses(404)})
async def viewer(request: Request) -> RedirectResponse:
    """Redirect to the 3-D viewer (404 when it is not running)."""
    url = viewer_url(request)
    if url is None:
        raise NotFound("Viewer not running", field="viewer")
    return RedirectResponse(url, status_code=307)
