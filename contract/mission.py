"""The mission request (``servoplan mission`` / ``POST /missions``): a servo request plus the planner's fields,
and its result (the servo result plus the stages)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field

from .common import Finite, PlannerName
from .scene import Pose, Strict
from .servo import PoseError, ServoSpec

#: statuses a mission can end with: the servo's, the planner's, or CANCELLED
MISSION_STATUSES = ("CONVERGED", "TARGET_LOST", "DIVERGED", "MAX_ITERATIONS", "JOINT_LIMIT", "IN_COLLISION",
                    "STALLED", "PLANNING_FAILED", "TIMED_OUT", "NO_IK_SOLUTION", "START_STATE_IN_COLLISION",
                    "GOAL_IN_COLLISION", "UNREACHABLE", "CANCELLED", "INVALID_REQUEST", "INVALID_ROBOT")

_Deg = Annotated[float, Field(ge=-180.0, le=180.0, allow_inf_nan=False)]


class ViewOptions(Strict):
    """How view poses are proposed around the reference (straight-down) view and which are accepted.

    ``heights``: extra heights above the reference height (m, each in [-0.3, 1.5]); ``tilts_deg``: angles
    between the viewing ray and the face normal (deg, [0, 60]); ``azimuths``: directions per non-zero tilt
    ([1, 24]); ``yaws_deg``: rotations about the optical axis (deg); ``margin_px``: image margin of the
    visibility test (px, [0, 200]); ``max_solutions``: IK solutions collected before ranking ([1, 32]);
    ``max_ik``: candidates for which IK is attempted ([1, 500]); ``view_weight``: weight of the view's distance
    to the reference (m + rad) against the joint-space path cost (rad), [0, 100]; ``joint_margin``: distance
    of view and reference configurations from the joint limits (rad, [0, 1]); ``min_clearance``: their distance
    from contact over the pairs whose distance can change (moving links against obstacles, self pairs not
    disabled; m, [0, 0.5]). Both margins are relaxed stepwise for the reference view when it has no solution
    with them (the result's ``relaxed``). ``min_view_cost``: proposals closer than this to the reference view
    (m + rad, the ``view_cost``; [0, 5], default 0) are not used, so that the servo starts from a genuinely
    different view (the paper's mission: tilted, offset and rolled about the optical axis).
    """

    heights: Annotated[list[Annotated[float, Field(ge=-0.3, le=1.5, allow_inf_nan=False)]],
                       Field(min_length=1, max_length=8)] = Field(default_factory=lambda: [0.1, 0.2, 0.35])
    tilts_deg: Annotated[list[Annotated[float, Field(ge=0.0, le=60.0, allow_inf_nan=False)]],
                         Field(min_length=1, max_length=8)] = Field(default_factory=lambda: [0.0, 15.0, 30.0])
    azimuths: Annotated[int, Field(ge=1, le=24)] = 6
    yaws_deg: Annotated[list[_Deg], Field(min_length=1, max_length=8)] = Field(
        default_factory=lambda: [0.0, 20.0, -20.0])
    margin_px: Annotated[float, Field(ge=0.0, le=200.0, allow_inf_nan=False)] = 30.0
    max_solutions: Annotated[int, Field(ge=1, le=32)] = 4
    max_ik: Annotated[int, Field(ge=1, le=500)] = 24
    view_weight: Annotated[float, Field(ge=0.0, le=100.0, allow_inf_nan=False)] = 1.0
    joint_margin: Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)] = 0.1
    min_clearance: Annotated[float, Field(ge=0.0, le=0.5, allow_inf_nan=False)] = 0.03
    min_view_cost: Annotated[float, Field(ge=0.0, le=5.0, allow_inf_nan=False)] = 0.0


class Disturbance(Strict):
    """Move the target box to ``target_pose`` (world) after ``after_iterations`` servo iterations (a forced loss
    of the field of view, for tests and demonstrations)."""

    after_iterations: Annotated[int, Field(ge=1, le=100_000)]
    target_pose: Pose


class MissionFields(Strict):
    """The fields a mission adds to a servo request."""

    planner: PlannerName = Field("lazyprm", description="planner of the plan and recover stages")
    allowed_planning_time: Annotated[float, Field(gt=0.0, le=600.0, allow_inf_nan=False)] = Field(
        5.0, description="budget of each plan (s)")
    max_recoveries: Annotated[int, Field(ge=0, le=20)] = Field(3, description="replans after a lost target")
    view: ViewOptions = Field(default_factory=ViewOptions)
    initial: Literal["plan", "servo"] = Field("plan", description="plan to a view first, or servo from the start")
    disturbance: Disturbance | None = None


#: the keys of a mission request that are not the servo request's
MISSION_KEYS = tuple(MissionFields.model_fields)


class MissionSpec(ServoSpec, MissionFields):
    """A mission: plan to a view pose, execute, servo to the reference view, recover when the target is lost.

    ``start`` is any collision-free joint vector (the camera need not see the target there).
    """

    model_config = {"json_schema_extra": {"examples": [{
        "robot": "hp20d",
        "scene": {"obstacles": [], "target": {"size": [0.30, 0.20, 0.12],
                                              "pose": {"xyz": [1.1, 0.0, 0.06], "rpy": [0, 0, 0.3]}}},
        "start": [-1.44, 0.42, -0.42, -0.07, -0.89, 0.0], "desired": {"height": 0.40}, "features": "truth",
        "planner": "lazyprm", "allowed_planning_time": 5.0, "max_recoveries": 3, "seed": 3}]}}


class StageResult(Strict):
    """One stage of a mission (stages add their own detail keys, e.g. plan stats, servo iterations)."""

    model_config = {"extra": "allow", "frozen": True}

    name: Literal["plan", "execute", "servo", "recover"]
    status: str
    time_s: Finite


class MissionResultModel(Strict):
    """The outcome of a mission: the servo result's fields, the stages and the number of recoveries."""

    model_config = {"extra": "allow", "frozen": True}

    status: Literal[MISSION_STATUSES] = Field(description="CONVERGED or why not")  # type: ignore[valid-type]
    message: str = ""
    iterations: int = Field(0, ge=0, description="servo velocity commands over all servo stages")
    final_error_px: Finite | None = Field(None, description="mean corner distance at the end (px)")
    pose_error: PoseError | dict[str, Any] | None = None
    final: list[Finite] | None = Field(None, description="final configuration")
    time_s: Finite | None = Field(None, description="wall time of the whole mission (s)")
    stages: list[StageResult] = Field(default_factory=list)
    recoveries: int = Field(0, ge=0, description="replans after losing the target")
    views: list[dict[str, Any]] = Field(default_factory=list, description="the chosen view candidates")
    free_space_s: Finite | None = Field(None, description="wall time of planning + execution (s)")
    trajectory: dict[str, Any] | None = None
    field: str | None = Field(None, description="for INVALID_REQUEST: the offending field")
