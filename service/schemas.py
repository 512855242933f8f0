"""Request and response models of the HTTP API: this module is the published OpenAPI schema.

The problem, servo and mission bodies are the contract's models (``servoplan.contract``) with one addition:
``scene_id`` (a stored scene) may replace ``scene``.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from servoplan.contract.common import RobotFiles as RobotFiles
from servoplan.contract.mission import MissionSpec
from servoplan.contract.problem import GoalPose as GoalPose
from servoplan.contract.problem import PlanProblem, PlanResultModel
from servoplan.contract.scene import Scene
from servoplan.contract.servo import ServoSpec

Finite = Annotated[float, Field(allow_inf_nan=False)]
#: joint vectors: at most 64 joints
JointVector = Annotated[list[Finite], Field(min_length=1, max_length=64)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
#: scene names: ASCII letters, digits, ``_ . -``; no path separators, no leading dot
SceneName = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}$",
                                 examples=["paper-workspace"])]
RobotName = Annotated[str, Field(min_length=1, max_length=64, examples=["hp20d"])]
Seed = Annotated[int, Field(ge=0, le=2**32 - 1)]
Id = Annotated[str, Field(min_length=1, max_length=64)]

PROBLEM_EXAMPLE: dict[str, Any] = {
    "robot": "hp20d",
    "scene": {
        "obstacles": [
            {"name": "crate", "shape": "box", "size": [0.4, 0.4, 0.6],
             "pose": {"xyz": [1.0, 0.3, 0.3], "rpy": [0, 0, 0]}},
        ],
        "target": {"size": [0.30, 0.20, 0.12], "pose": {"xyz": [1.1, 0.0, 0.06], "rpy": [0, 0, 0.3]}},
    },
    "start": [0, 0, 0, 0, 0, 0],
    "goal": [0.8, 0.4, -0.2, 0.0, 0.6, 0.0],
    "planner": "lazyprm",
    "allowed_planning_time": 5.0,
    "seed": 7,
}


class ErrorDetail(BaseModel):
    """One validation error of a 422 answer."""

    field: str = Field(examples=["start"])
    message: str = Field(examples=["expected 6 values, got 5"])
    type: str = Field(examples=["too_short"])


class ErrorPublic(BaseModel):
    """Every error answer (4xx and 5xx): the status name, a message and, for bad input, the offending field."""

    status: str = Field(examples=["INVALID_REQUEST"], description="the status name (docs/contract.md, Errors)")
    message: str = Field(examples=["expected 6 values, got 5"])
    field: str | None = Field(None, examples=["start"], description="the offending field's path, for bad input")
    request_id: str | None = Field(None, description="the X-Request-ID of the request (in the service log)")
    detail: list[ErrorDetail] | None = Field(None, description="all validation errors (422 only)")


# ---------------------------------------------------------------------------------------------- health
class PoolPublic(BaseModel):
    """Worker pool state."""

    workers: int
    alive: int
    ready: int = Field(description="workers that have imported the planning stack")
    warm: int = Field(0, description="workers that have also loaded the compiled kernels (their warm-up): a task "
                                     "queued before then waits for it, its time budget starting when it starts")
    busy: int
    pending: int
    queue_size: int
    worker_pids: list[int | None]
    submitted: int
    done: int
    failed: int
    cancelled: int
    rejected: int
    killed: int


class HealthPublic(BaseModel):
    """Liveness, version and what the service offers."""

    status: Literal["ok"] = "ok"
    version: str
    robots: list[str]
    schema_version: int
    pool: PoolPublic
    viewer: str | None = Field(None, description="path of the viewer on this service (/viewer/), if running")
    auth: bool = Field(description="whether an API key is required on the other routes")


# ---------------------------------------------------------------------------------------------- robots
class RobotSummary(BaseModel):
    """One robot the service plans for."""

    name: str
    kind: Literal["arm", "planar"]
    nq: int
    tool_frame: str | None = None
    camera_frame: str | None = None
    url: str


class RobotsPublic(BaseModel):
    """The robots list."""

    data: list[RobotSummary]
    count: int


class JointPublic(BaseModel):
    """A joint and its limits (rad, rad/s; ``null`` = unbounded)."""

    name: str
    lower: float | None
    upper: float | None
    velocity_limit: float | None


class RobotPublic(BaseModel):
    """A robot in detail: joints with limits, frames and where to get its URDF."""

    name: str
    kind: Literal["arm", "planar"]
    nq: int
    joints: list[JointPublic]
    frames: list[str]
    links: list[str] = Field(description="bodies that carry collision geometry")
    tool_frame: str | None = None
    camera_frame: str | None = None
    disabled_pairs: int = Field(0, description="collision pairs the SRDF disables")
    urdf_url: str | None = Field(None, description="GET this for the URDF the checker uses")
    bounds: list[list[float]] | None = Field(None, description="planar robots: default workspace bounds")


# ---------------------------------------------------------------------------------------------- scenes
class SceneCreate(BaseModel):
    """A scene to store under a unique name."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"name": "crate-world", "scene": PROBLEM_EXAMPLE["scene"]}]})

    name: SceneName
    scene: Scene


class SceneUpdate(BaseModel):
    """New name and/or content (omitted fields stay)."""

    model_config = ConfigDict(extra="forbid")

    name: SceneName | None = None
    scene: Scene | None = None


class ScenePublic(BaseModel):
    """A stored scene."""

    id: str
    name: str
    scene: Scene
    digest: str = Field(description="content hash (roadmap caches are keyed by it)")
    created_at: float = Field(description="UNIX time (s)")
    updated_at: float


class ScenesPublic(BaseModel):
    """A page of scenes."""

    data: list[ScenePublic]
    count: int = Field(description="total number of stored scenes")


# ---------------------------------------------------------------------------------------------- plan
class PlanBody(PlanProblem):
    """The contract's problem (``servoplan schema problem``); ``scene_id`` (a stored scene) may replace ``scene``."""

    model_config = ConfigDict(json_schema_extra={"examples": [PROBLEM_EXAMPLE]})

    scene: Scene | None = Field(None, description="obstacles and target (arms) or polygons (point2d)")
    scene_id: Id | None = Field(None, description="a stored scene's id, instead of scene")


#: the plan result (``servoplan schema result``)
PlanResultPublic = PlanResultModel


# ---------------------------------------------------------------------------------------------- ik
class IKTarget(BaseModel):
    """A pose of ``link`` in the world (``base_link``)."""

    model_config = ConfigDict(extra="forbid")

    link: Annotated[str, Field(min_length=1, max_length=128)] | None = Field(None, description="default: tool frame")
    xyz: Vec3
    rpy: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])


class IKBody(BaseModel):
    """Inverse kinematics; with a scene (or ``scene_id``) only collision-free solutions count."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"robot": "hp20d", "target": {"xyz": [1.0, 0.0, 1.2], "rpy": [0, 1.5708, 0]}, "seed": 0}]})

    robot: RobotName = "hp20d"
    target: IKTarget
    q0: JointVector | None = None
    scene: Scene | None = None
    scene_id: Id | None = None
    seed: Seed = 0
    restarts: Annotated[int, Field(ge=0, le=200)] = 40
    tolerance: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 1e-5
    time_limit: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = Field(
        1.0, description="wall-clock budget (s); at most the service's max_planning_time")


class IKResultPublic(BaseModel):
    """IK outcome: ``SUCCESS`` or ``NO_IK_SOLUTION`` (then ``q`` is the best configuration found), or
    ``TIMED_OUT`` when the service stopped the call (``q`` empty)."""

    status: Literal["SUCCESS", "NO_IK_SOLUTION", "TIMED_OUT"]
    message: str = ""
    success: bool
    q: list[float | None]
    residual: float | None
    iterations: int
    restarts: int
    rejected: int = 0
    time_s: float


# ---------------------------------------------------------------------------------------------- jobs
class ServoBody(ServoSpec):
    """The contract's servo request (``servoplan schema servo``); ``scene_id`` may replace ``scene``."""

    scene: Scene | None = Field(None, description="obstacles and the target box (or give scene_id)")
    scene_id: Id | None = Field(None, description="a stored scene's id, instead of scene")


class MissionBody(MissionSpec):
    """The contract's mission request (``servoplan schema mission``); ``scene_id`` may replace ``scene``."""

    scene: Scene | None = Field(None, description="obstacles and the target box (or give scene_id)")
    scene_id: Id | None = Field(None, description="a stored scene's id, instead of scene")


JobState = Literal["QUEUED", "RUNNING", "DONE", "FAILED", "CANCELLED", "ABORTED"]


class JobError(BaseModel):
    """Why a job did not produce a result."""

    model_config = ConfigDict(extra="allow")

    status: str
    message: str | None = None
    field: str | None = None


class JobAccepted(BaseModel):
    """A job was queued (HTTP 202): poll ``url`` or stream ``events_url``."""

    id: str
    kind: str
    state: JobState
    url: str
    events_url: str


class JobPublic(BaseModel):
    """A job's state, progress (%), stage, partial log and, once finished, its result."""

    id: str
    kind: str
    state: JobState
    progress: float = Field(description="percent done, 0-100")
    stage: str
    log: list[str]
    result: dict[str, Any] | None = None
    error: JobError | None = None
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    scene_id: str | None = None


class JobsPublic(BaseModel):
    """A page of jobs (newest first)."""

    data: list[JobPublic]
    count: int


#: what each error status means on the routes (the body is always ``ErrorPublic``)
ERROR_TEXT = {400: "the body is not parsable JSON", 401: "API key missing or wrong", 404: "unknown id",
              409: "conflict", 413: "body over the limit", 422: "bad input (the field is named)",
              501: "not available in this build", 503: "worker queue full (see Retry-After)"}


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries (``ErrorPublic``) for the given HTTP codes."""
    return {code: {"model": ErrorPublic, "description": ERROR_TEXT.get(code, "error")} for code in codes}
