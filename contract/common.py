"""Field types shared by the contract's models: finite numbers, vectors, seeds, robot specs."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from .scene import Strict

Finite = Annotated[float, Field(allow_inf_nan=False)]
PositiveFinite = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
#: joint vectors: 1 to 64 finite numbers (rad or m per joint; point2d: x, y)
JointVector = Annotated[list[Finite], Field(min_length=1, max_length=64)]
#: seeds of every random draw (numpy ``Generator``, OMPL's RNG)
Seed = Annotated[int, Field(ge=0, le=2**63 - 1)]
#: a robot by name: ``hp20d``, ``ur5``, ``panda`` or ``point2d`` (``camera`` for a free-flying camera in servo)
RobotName = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$", examples=["hp20d"])]
#: a planner by registry name (``lazyprm`` or an OMPL geometric planner's class name in lower case)
PlannerName = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_]+$", examples=["lazyprm"])]


class RobotFiles(Strict):
    """A robot given by files: ``urdf`` (required) and ``srdf`` (optional; generated on first use when absent).

    Relative paths resolve against the request file's folder (the service accepts files only when it is
    configured with ``SERVOPLAN_ALLOW_ROBOT_FILES``).
    """

    urdf: Annotated[str, Field(min_length=1, max_length=4096, description="path of the URDF file")]
    srdf: Annotated[str, Field(min_length=1, max_length=4096, description="path of the SRDF file")] | None = None


RobotSpec = RobotName | RobotFiles


def robot_json(robot: RobotSpec) -> str | dict[str, str]:
    """The robot spec as plain JSON (a name, or ``{"urdf", "srdf"}`` without unset keys)."""
    return robot if isinstance(robot, str) else robot.model_dump(exclude_none=True)


#: the camera body's default size (m) when ``camera_mount.size`` is absent
DEFAULT_CAMERA_SIZE = (0.06, 0.06, 0.08)


class CameraMount(Strict):
    """Where the camera sits on an arm: its optical frame (z forward, x right, y down) relative to ``parent``, and
    its body, a box added to the collision model whose front face is the lens plane (it extends from the optical
    frame backwards along -z)."""

    parent: Annotated[str, Field(min_length=1, max_length=128)] = Field(description="link the camera is fixed to")
    xyz: Vec3 = Field(description="optical frame position in the parent link (m)")
    rpy: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0],
                      description="optical frame fixed-axis roll, pitch, yaw in the parent link (rad); default 0")
    size: Annotated[list[Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)]],
                    Field(min_length=3, max_length=3)] = Field(
        default_factory=lambda: list(DEFAULT_CAMERA_SIZE),
        description="camera body (m along optical x, y, z), added to the collision model")
