"""The planning problem (``servoplan plan`` / ``POST /plan``) and its result.

The model holds every field's type, range and default; the planners then check what needs the robot (lengths
against its joints, joint limits, frame names, the planner's name and options) and raise ``InvalidRequest``
naming the field.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from .common import CameraMount, Finite, JointVector, PlannerName, PositiveFinite, RobotSpec, Seed, Vec3
from .errors import InvalidRequest
from .scene import Scene, Strict

#: longest accepted planning time (s)
MAX_PLANNING_TIME = 3600.0

#: the plan statuses (MoveIt's error-code names)
PLAN_STATUSES = ("SUCCESS", "PLANNING_FAILED", "TIMED_OUT", "START_STATE_IN_COLLISION", "GOAL_IN_COLLISION",
                 "GOAL_STATE_INVALID", "NO_IK_SOLUTION", "INVALID_ROBOT", "INVALID_REQUEST")


class GoalPose(Strict):
    """A pose goal of a frame, solved by IK: ``link`` (default: the robot's tool frame) at ``xyz`` (m) and
    fixed-axis ``rpy`` (rad), in the world (= ``base_link``)."""

    link: Annotated[str, Field(min_length=1, max_length=128)] | None = Field(
        None, description="frame name; default: the robot's tool frame")
    xyz: Vec3 = Field(description="position (m)")
    rpy: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0], description="fixed-axis roll, pitch, yaw (rad)")


class TrajectorySpec(Strict):
    """Ask for a timed trajectory in the result, sampled at ``rate_hz`` (Hz)."""

    rate_hz: Annotated[float, Field(gt=0, le=10_000, allow_inf_nan=False)] = Field(
        description="sampling rate of the trajectory (Hz)")


class Limits(Strict):
    """Overrides of the robot's limits for the trajectory (default: the URDF's velocity limits and, as URDFs carry
    no acceleration limits, velocity limit / 0.4 s per joint)."""

    velocity: Annotated[list[PositiveFinite], Field(min_length=1, max_length=64)] | None = Field(
        None, description="per joint (rad/s, m/s for prismatic joints); point2d needs it")
    acceleration: Annotated[list[PositiveFinite], Field(min_length=1, max_length=64)] | None = Field(
        None, description="per joint (rad/s^2, m/s^2 for prismatic joints); point2d needs it")


Bound = Annotated[list[Finite], Field(min_length=2, max_length=2)]


class PlanProblem(Strict):
    """A planning problem: the robot, the scene, a start and a goal (joint vector or pose), the planner."""

    model_config = {"json_schema_extra": {"examples": [{
        "robot": "hp20d",
        "scene": {"obstacles": [{"name": "crate", "shape": "box", "size": [0.4, 0.4, 0.6],
                                 "pose": {"xyz": [1.0, 0.3, 0.3], "rpy": [0, 0, 0]}}],
                  "target": {"size": [0.30, 0.20, 0.12], "pose": {"xyz": [1.1, 0.0, 0.06], "rpy": [0, 0, 0.3]}}},
        "start": [0, 0, 0, 0, 0, 0], "goal": [0.8, 0.4, -0.2, 0.0, 0.6, 0.0],
        "planner": "lazyprm", "allowed_planning_time": 5.0, "seed": 7}],
        # exactly one goal (the model's ``_one_goal``), in the schema too
        "oneOf": [{"required": ["goal"], "properties": {"goal": {"type": "array"}},
                   "not": {"required": ["goal_pose"], "properties": {"goal_pose": {"type": "object"}}}},
                  {"required": ["goal_pose"], "properties": {"goal_pose": {"type": "object"}},
                   "not": {"required": ["goal"], "properties": {"goal": {"type": "array"}}}}]}}

    robot: RobotSpec = Field(description="hp20d, ur5, panda, point2d, or {urdf, srdf}")
    scene: Scene = Field(default_factory=Scene, description="obstacles and target (arms) or polygons (point2d)")
    start: JointVector = Field(description="start configuration (rad/m per joint; point2d: x, y)")
    goal: JointVector | None = Field(None, description="goal configuration (give goal or goal_pose)")
    goal_pose: GoalPose | None = Field(None, description="goal pose of a frame, solved by IK")
    bounds: Annotated[list[Bound], Field(min_length=2, max_length=2)] | None = Field(
        None, description="point2d (required there): [[xmin, xmax], [ymin, ymax]]")
    camera_mount: CameraMount | None = Field(
        None, description="a camera on the arm: its body joins the collision model (the planner avoids it)")
    planner: PlannerName = Field("lazyprm", description="lazyprm, lazyprm_plain or an OMPL planner in lower case")
    allowed_planning_time: Annotated[float, Field(gt=0, le=MAX_PLANNING_TIME, allow_inf_nan=False)] = Field(
        5.0, description="planning budget (s)")
    seed: Seed = Field(0, description="seed of every random draw of the run")
    planner_options: dict[str, Any] | None = Field(
        None, description="lazyprm: LazyPRMOptions fields; OMPL planners: their parameter names (e.g. range)")
    simplify: bool = Field(True, description="shortcut the path before returning it")
    trajectory: Literal[False] | TrajectorySpec | None = Field(
        None, description="{rate_hz} asks for a timed trajectory; absent or false = off")
    stop_at_waypoints: bool = Field(False, description="the trajectory comes to rest at every waypoint")
    limits: Limits | None = Field(None, description="overrides of the robot's limits for the trajectory")

    @model_validator(mode="after")
    def _one_goal(self) -> PlanProblem:
        # raised as the contract's error (not a ValueError) so that it names the field
        if self.goal is not None and self.goal_pose is not None:
            raise InvalidRequest("give either goal or goal_pose, not both", field="goal_pose")
        if self.goal is None and self.goal_pose is None:
            raise InvalidRequest("missing (a joint vector; or goal_pose)", field="goal")
        return self


class StagesTimes(Strict):
    """Seconds spent per stage of the planner (keys depend on the planner)."""

    model_config = {"extra": "allow", "frozen": True}


class PlanStats(Strict):
    """Counters and timings of one plan (planners may add keys)."""

    model_config = {"extra": "allow", "frozen": True}

    planner: str | None = Field(None, description="the planner's registry name")
    time_s: Finite | None = Field(None, description="planning time incl. roadmap and smoothing (s)")
    collision_checks: int | None = Field(None, ge=0, description="configurations tested by the checker")
    path_nodes: int | None = Field(None, ge=0, description="waypoints in path")
    raw_path_nodes: int | None = Field(None, ge=0, description="Lazy PRM: nodes of the path its graph search "
                                       "returned, before shortcut, pull and smoothing (the paper's path size)")
    path_length: Finite | None = Field(None, description="L2 length of the path in joint space")
    resolution: Finite | None = Field(None, description="max-norm step at which every segment was verified")
    continuous: bool | None = Field(None, description="every segment proven free everywhere, not only at the "
                                    "points of resolution (the Lazy PRM on an arm's default checker)")
    stages_s: dict[str, Any] | None = Field(None, description="seconds per stage")


class TrajectoryResult(Strict):
    """A timed trajectory: times (s) and joint positions, velocities, accelerations per sample, at rest at both
    ends, within ``velocity_limit`` and ``acceleration_limit`` at every sample."""

    rate_hz: PositiveFinite = Field(description="sampling rate (Hz): t[k] = k / rate_hz")
    duration: Finite = Field(description="t[-1] (s)")
    joint_names: list[str] = Field(description="the joints, in the order of every vector")
    t: list[Finite] = Field(description="sample times (s) from 0")
    q: list[list[Finite]] = Field(description="positions per sample (rad, m)")
    qd: list[list[Finite]] = Field(description="velocities per sample (rad/s, m/s)")
    qdd: list[list[Finite]] = Field(description="accelerations per sample (rad/s^2, m/s^2)")
    velocity_limit: list[Finite] = Field(description="the velocity limits used, per joint")
    acceleration_limit: list[Finite] = Field(description="the acceleration limits used, per joint")
    blended: bool = Field(description="the motion leaves the path's straight segments (blends) at a waypoint at "
                                      "least, and was certified there")
    stops: list[int] = Field(description="interior waypoints (indices into path) where the arm comes to rest")
    fallback_reason: str | None = Field(None, description="why blends were dropped (the arm stops there), or null")
    max_deviation: Finite = Field(0.0, description="largest distance of a blend from its waypoint (rad, L2)")
    certified: bool | None = Field(None, description="every sample and every motion between consecutive samples "
                                                     "was collision-free at certified_step")
    certified_step: Finite | None = Field(None, description="max-norm step (rad) of that check")
    time_s: Finite = Field(0.0, description="seconds spent on the time parameterisation and its certification")


class PlanResultModel(Strict):
    """The outcome of a plan: ``status`` (MoveIt's names), ``message``, ``path`` (first = start, last = goal)."""

    model_config = {"extra": "forbid", "frozen": True}

    status: Literal[PLAN_STATUSES] = Field(description="SUCCESS or why not")  # type: ignore[valid-type]
    message: str = Field("", description="human-readable detail (empty on success)")
    path: list[list[Finite]] = Field(default_factory=list, description="waypoints; [] when there is none")
    stats: PlanStats = Field(default_factory=PlanStats)
    trajectory: TrajectoryResult | None = Field(None, description="present when the problem asked for it")
    field: str | None = Field(None, description="for INVALID_REQUEST-like statuses: the offending field")
