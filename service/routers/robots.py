"""``GET /robots``, ``GET /robots/{name}`` (joints, limits, frames) and ``GET /robots/{name}/urdf``."""

from __future__ import annotations

import math
from typing import Annotated

from fastapi import APIRouter, Path
from fastapi.responses import Response

from servoplan.contract.errors import NotFound
from servoplan.robot.model import NAMED_ROBOTS, load_robot
from servoplan.service.schemas import JointPublic, RobotPublic, RobotsPublic, RobotSummary, error_responses

router = APIRouter(prefix="/robots", tags=["robots"], responses=error_responses(401))

NameParam = Annotated[str, Path(max_length=64, description="robot name", examples=["hp20d"])]
#: the planar point robot's default workspace (problems may give their own ``bounds``)
POINT2D_BOUNDS = [[0.0, 10.0], [0.0, 10.0]]


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _robot_or_404(name: str):
    if name not in NAMED_ROBOTS:
        raise NotFound("Robot not found", field="name")
    return load_robot(name)


@router.get("", response_model=RobotsPublic)
def list_robots() -> RobotsPublic:
    """The robots the service plans for."""
    data = []
    for name in NAMED_ROBOTS:
        robot = load_robot(name)
        data.append(RobotSummary(name=name, kind="arm", nq=robot.nq, tool_frame=robot.tool_frame,
                                 camera_frame=robot.camera_frame, url=f"/robots/{name}"))
    data.append(RobotSummary(name="point2d", kind="planar", nq=2, url="/robots/point2d"))
    return RobotsPublic(data=data, count=len(data))


@router.get("/{name}", response_model=RobotPublic, responses=error_responses(404))
def get_robot(name: NameParam) -> RobotPublic:
    """A robot's joints (limits in rad, rad/s), frames, collision links and URDF link."""
    if name == "point2d":
        joints = [JointPublic(name=n, lower=lo, upper=hi, velocity_limit=None)
                  for n, (lo, hi) in zip(("x", "y"), POINT2D_BOUNDS, strict=True)]
        return RobotPublic(name="point2d", kind="planar", nq=2, joints=joints, frames=[], links=[],
                           bounds=POINT2D_BOUNDS)
    robot = _robot_or_404(name)
    joints = [
        JointPublic(name=j, lower=_finite(lo), upper=_finite(hi), velocity_limit=_finite(v))
        for j, lo, hi, v in zip(robot.joint_names, robot.lower, robot.upper, robot.velocity_limit, strict=True)
    ]
    return RobotPublic(
        name=name, kind="arm", nq=robot.nq, joints=joints, frames=[str(f.name) for f in robot.model.frames],
        links=robot.link_names, tool_frame=robot.tool_frame, camera_frame=robot.camera_frame,
        disabled_pairs=len(robot.disabled_pairs), urdf_url=f"/robots/{name}/urdf",
    )


@router.get("/{name}/urdf", response_class=Response,
            responses={200: {"content": {"application/xml": {}}, "description": "the URDF"}, **error_responses(404)})
def get_robot_urdf(name: NameParam) -> Response:
    """The URDF (with its collision primitives) that the checker uses."""
    robot = _robot_or_404(name)
    return Response(robot.urdf_text(), media_type="application/xml")
