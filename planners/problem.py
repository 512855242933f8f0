"""The planning problem (``PlanRequest``) and result (``PlanResult``) the planners work on.

``PlanRequest.from_json`` validates the JSON through the contract's ``PlanProblem`` model (every field's type,
range and default: ``servoplan.contract.problem``), then checks what needs the robot: vector lengths against its
joints, the joint limits, frame names, the planner's name and options. Every failure raises ``InvalidRequest``
naming the field (exit code 2, HTTP 422); a joint goal outside the limits is ``GoalStateInvalid``.
A ``camera_mount`` puts the camera body into the collision model (plan around it). ``trajectory: {rate_hz}``
asks for a timed trajectory (``servoplan.planners.trajectory``) under the robot's limits or ``limits``;
``stop_at_waypoints`` makes it rest at every waypoint.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.contract.common import robot_json
from servoplan.contract.errors import GoalStateInvalid, InvalidRequest, ServoplanError
from servoplan.contract.problem import MAX_PLANNING_TIME, PLAN_STATUSES, PlanProblem
from servoplan.contract.problem import GoalPose as GoalPoseSpec
from servoplan.contract.validation import parse
from servoplan.planners import registry
from servoplan.robot.scene import Scene, matrix_from_xyz_rpy
from servoplan.robot.validation import as_vector

#: the contract's status names (MoveIt's error codes)
STATUSES = PLAN_STATUSES
#: the problem's keys
KEYS = tuple(PlanProblem.model_fields)
#: longest accepted planning time (s)
MAX_TIME = MAX_PLANNING_TIME
PLANAR = "point2d"


@dataclass(frozen=True)
class GoalPose:
    """A pose goal: frame ``link`` at the 4x4 world transform ``T`` (from ``xyz`` m and fixed-axis ``rpy`` rad)."""

    link: str | None
    T: np.ndarray


@dataclass
class PlanRequest:
    """A validated planning problem. Build it with ``from_json``; ``robot`` is ``None`` for ``point2d``."""

    robot_spec: Any
    robot: Any
    scene: Scene
    start: np.ndarray
    goal: np.ndarray | None
    goal_pose: GoalPose | None = None
    planner: str = "lazyprm"
    allowed_planning_time: float = 5.0
    seed: int = 0
    bounds: np.ndarray | None = None
    planner_options: dict[str, Any] | None = None
    simplify: bool = True
    base_dir: Path | None = None
    trajectory_rate: float | None = None
    stop_at_waypoints: bool = False
    velocity_limit: np.ndarray | None = None
    acceleration_limit: np.ndarray | None = None

    @property
    def planar(self) -> bool:
        """``True`` for the 2-D point robot."""
        return self.robot is None

    @property
    def robot_key(self) -> str:
        """A stable string naming the robot (cache key)."""
        if self.planar:
            return PLANAR
        return self.robot.key

    @classmethod
    def from_json(cls, data: Any, base_dir: str | Path | None = None) -> PlanRequest:
        """Validate the contract's problem JSON; relative URDF/SRDF paths resolve against ``base_dir``."""
        if not isinstance(data, dict):
            raise InvalidRequest("expected a JSON object", field="body")
        return cls.from_problem(parse(PlanProblem, data), base_dir)

    @classmethod
    def from_problem(cls, problem: PlanProblem, base_dir: str | Path | None = None) -> PlanRequest:
        """The request of an already validated ``PlanProblem`` (checks what needs the robot and the planner)."""
        spec = robot_json(problem.robot)
        base = Path(base_dir) if base_dir is not None else None
        scene = problem.scene
        entry = registry.info(problem.planner)
        opts = problem.planner_options
        if opts is not None and entry.lazy:
            registry.lazy_options(entry.name, opts)  # raises naming planner_options.<field>
        bounds = None
        if spec == PLANAR:
            from servoplan.robot.checking.planar import PlanarChecker

            if scene.obstacles or scene.target is not None:
                raise InvalidRequest("point2d takes polygons only", field="scene.obstacles")
            if problem.goal_pose is not None:
                raise InvalidRequest("point2d has no links; give a goal point", field="goal_pose")
            if problem.camera_mount is not None:
                raise InvalidRequest("point2d has no links to mount a camera on", field="camera_mount")
            checker = PlanarChecker(problem.bounds, scene.polygons)  # validates bounds and polygons
            bounds = checker.bounds
            robot = None
            start = _in_box(as_vector(problem.start, 2, "start"), bounds[:, 0], bounds[:, 1], "start")
            goal = _in_box(as_vector(problem.goal, 2, "goal"), bounds[:, 0], bounds[:, 1], "goal", GoalStateInvalid)
            goal_pose = None
        else:
            from servoplan.robot.model import camera_robot, load_robot

            if problem.bounds is not None:
                raise InvalidRequest("bounds apply to point2d only (arms use their joint limits)", field="bounds")
            if scene.polygons:
                raise InvalidRequest("polygons apply to point2d only", field="scene.polygons")
            if problem.camera_mount is not None:  # plan with the camera body in the collision model
                robot = camera_robot(spec, problem.camera_mount, base_dir=base)
            else:
                robot = load_robot(spec, base_dir=base)
            start = robot.validate_q(problem.start, "start")
            goal = _joint_goal(robot, problem.goal) if problem.goal is not None else None
            goal_pose = _goal_pose(robot, problem.goal_pose) if problem.goal_pose is not None else None
        rate, vlim, alim = _trajectory_limits(problem, robot)
        return cls(robot_spec=spec, robot=robot, scene=scene, start=start, goal=goal, goal_pose=goal_pose,
                   planner=entry.name, allowed_planning_time=float(problem.allowed_planning_time),
                   seed=int(problem.seed), bounds=bounds, planner_options=dict(opts) if opts else None,
                   simplify=problem.simplify, base_dir=base, trajectory_rate=rate,
                   stop_at_waypoints=problem.stop_at_waypoints, velocity_limit=vlim, acceleration_limit=alim)


def _trajectory_limits(problem: PlanProblem, robot: Any) -> tuple[float | None, np.ndarray | None,
                                                                   np.ndarray | None]:
    """The trajectory's rate and limits (``None`` when no trajectory is asked for); the overrides' lengths are
    checked against the robot's joints, naming ``limits.velocity`` / ``limits.acceleration``."""
    from servoplan.planners.trajectory import robot_limits

    lim = problem.limits
    vel = lim.velocity if lim is not None else None
    acc = lim.acceleration if lim is not None else None
    if not problem.trajectory:
        if robot is not None:  # still refuse malformed overrides
            robot_limits(robot, vel, acc)
        return None, None, None
    v, a = robot_limits(robot, vel, acc)
    return float(problem.trajectory.rate_hz), v, a


def _in_box(q: np.ndarray, lo: np.ndarray, hi: np.ndarray, name: str,
            error: type[InvalidRequest] = InvalidRequest) -> np.ndarray:
    bad = np.nonzero((q < lo) | (q > hi))[0]
    if bad.size:
        i = int(bad[0])
        raise error(f"{q[i]:.6g} is outside the bounds [{lo[i]:.6g}, {hi[i]:.6g}]", field=f"{name}[{i}]")
    return q


def _joint_goal(robot: Any, value: Any) -> np.ndarray:
    """A joint goal: malformed -> ``InvalidRequest``; outside the limits -> ``GoalStateInvalid`` (naming the field)."""
    q = robot.validate_q(value, "goal", check_limits=False)
    try:
        return robot.validate_q(q, "goal")
    except InvalidRequest as exc:
        raise GoalStateInvalid(exc.message, field=exc.field) from None


def _goal_pose(robot: Any, spec: GoalPoseSpec) -> GoalPose:
    if spec.link is not None:
        try:
            robot.frame_id(spec.link)
        except ServoplanError as exc:
            raise InvalidRequest(exc.message, field="goal_pose.link") from None
    return GoalPose(link=spec.link, T=matrix_from_xyz_rpy(spec.xyz, spec.rpy))


@dataclass
class PlanResult:
    """The contract's plan result: ``status`` (one of ``STATUSES``), ``message``, ``path`` (k, n), ``stats``.

    ``stats`` holds ``planner``, ``time_s`` (planning incl. roadmap construction and smoothing, excluding
    request parsing), ``collision_checks``, ``path_nodes``, ``path_length`` (L2 in joint space), ``stages_s``
    (``roadmap``, ``search``, ``collision``, ``enhancement``, ``smoothing``), and ``resolution`` (the max-norm
    step at which every returned segment was verified).
    """

    status: str
    message: str = ""
    path: np.ndarray | None = None
    stats: dict[str, Any] = field(default_factory=dict)
    trajectory: Any = None  # a ``servoplan.planners.trajectory.TimedTrajectory`` when the problem asked for one

    @property
    def success(self) -> bool:
        """``status == "SUCCESS"``."""
        return self.status == "SUCCESS"

    def to_json(self) -> dict[str, Any]:
        """The result as JSON (``path`` as a list of lists; ``[]`` when there is none)."""
        path = [] if self.path is None else [[float(v) for v in q] for q in np.asarray(self.path, dtype=float)]
        out = {"status": self.status, "message": self.message, "path": path, "stats": _jsonable(self.stats)}
        if self.trajectory is not None:
            out["trajectory"] = self.trajectory.to_json()
        return out


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj
