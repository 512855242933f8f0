"""The contract's planning problem (``PlanRequest``) and result (``PlanResult``), validated field by field.

Problem keys (``shared/spec/interfaces.md``): ``robot`` (``hp20d``, ``ur5``, ``point2d`` or ``{"urdf", "srdf"}``),
``scene``, ``start``, ``goal`` or ``goal_pose`` (``{"link", "xyz", "rpy"}``, solved by IK), ``planner``,
``allowed_planning_time`` (s), ``seed``; for ``point2d`` also ``bounds`` and ``scene.polygons``. Extensions:
``camera_mount`` (a ``servoplan.robot.model.CameraMount``: the camera body joins the collision model),
``planner_options`` (``LazyPRMOptions`` fields for ``lazyprm``/``lazyprm_plain``, OMPL parameter names for OMPL
planners) and ``simplify`` (bool, default true: shortcut the path). Any other key, a wrong length, NaN, or a value
outside the joint limits/bounds raises ``InvalidRequest`` naming the field (exit code 2, HTTP 422).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.errors import GoalStateInvalid, InvalidRequest, ServoplanError
from servoplan.planners import registry
from servoplan.robot.scene import Scene, matrix_from_xyz_rpy
from servoplan.robot.validation import as_vector

#: the contract's status names (MoveIt's error codes)
STATUSES = ("SUCCESS", "PLANNING_FAILED", "TIMED_OUT", "START_STATE_IN_COLLISION", "GOAL_IN_COLLISION",
            "GOAL_STATE_INVALID", "NO_IK_SOLUTION", "INVALID_ROBOT", "INVALID_REQUEST")
KEYS = ("robot", "scene", "start", "goal", "goal_pose", "planner", "allowed_planning_time", "seed", "bounds",
        "planner_options", "simplify", "camera_mount")
#: longest accepted planning time (s)
MAX_TIME = 3600.0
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
    def from_json(cls, data: Any, base_dir: str | Path | None = None) -> PlanRequest:  # noqa: C901
        """Validate the contract's problem JSON; relative URDF/SRDF paths resolve against ``base_dir``."""
        if not isinstance(data, dict):
            raise InvalidRequest("expected a JSON object", field="body")
        for key in data:
            if key not in KEYS:
                raise InvalidRequest(f"unknown key (known: {', '.join(KEYS)})", field=str(key))
        if "robot" not in data:
            raise InvalidRequest("missing (hp20d, ur5, point2d or {urdf, srdf})", field="robot")
        spec = data["robot"]
        base = Path(base_dir) if base_dir is not None else None
        scene = Scene.from_json(data.get("scene") or {}, "scene")
        planner = data.get("planner", "lazyprm")
        entry = registry.info(planner)
        t = data.get("allowed_planning_time", 5.0)
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t) or not 0 < t <= MAX_TIME:
            raise InvalidRequest(f"must be a number of seconds in (0, {MAX_TIME:g}]", field="allowed_planning_time")
        seed = data.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
            raise InvalidRequest("must be a non-negative integer", field="seed")
        simplify = data.get("simplify", True)
        if not isinstance(simplify, bool):
            raise InvalidRequest("must be true or false", field="simplify")
        opts = data.get("planner_options")
        if opts is not None:
            if not isinstance(opts, dict):
                raise InvalidRequest("expected an object", field="planner_options")
            if entry.lazy:
                registry.lazy_options(entry.name, opts)  # raises naming planner_options.<field>
        if "goal" in data and "goal_pose" in data:
            raise InvalidRequest("give either goal or goal_pose, not both", field="goal_pose")
        if "goal" not in data and "goal_pose" not in data:
            raise InvalidRequest("missing (a joint vector; or goal_pose)", field="goal")
        if "start" not in data:
            raise InvalidRequest("missing (a joint vector)", field="start")

        bounds = None
        if spec == PLANAR:
            from servoplan.robot.checking.planar import PlanarChecker

            if scene.obstacles or scene.target is not None:
                raise InvalidRequest("point2d takes polygons only", field="scene.obstacles")
            if "goal_pose" in data:
                raise InvalidRequest("point2d has no links; give a goal point", field="goal_pose")
            if data.get("camera_mount") is not None:
                raise InvalidRequest("point2d has no links to mount a camera on", field="camera_mount")
            checker = PlanarChecker(data.get("bounds"), scene.polygons)  # validates bounds and polygons
            bounds = checker.bounds
            robot = None
            start = _in_box(as_vector(data["start"], 2, "start"), bounds[:, 0], bounds[:, 1], "start")
            goal = _in_box(as_vector(data["goal"], 2, "goal"), bounds[:, 0], bounds[:, 1], "goal", GoalStateInvalid)
            goal_pose = None
        else:
            from servoplan.robot.model import camera_robot, load_robot

            if "bounds" in data:
                raise InvalidRequest("bounds apply to point2d only (arms use their joint limits)", field="bounds")
            if scene.polygons:
                raise InvalidRequest("polygons apply to point2d only", field="scene.polygons")
            if data.get("camera_mount") is not None:  # plan with the camera body in the collision model
                robot = camera_robot(spec, data["camera_mount"], base_dir=base)
            else:
                robot = load_robot(spec, base_dir=base)
            start = robot.validate_q(data["start"], "start")
            goal = _joint_goal(robot, data["goal"]) if "goal" in data else None
            goal_pose = _goal_pose(robot, data["goal_pose"]) if "goal_pose" in data else None
        return cls(robot_spec=spec, robot=robot, scene=scene, start=start, goal=goal, goal_pose=goal_pose,
                   planner=entry.name, allowed_planning_time=float(t), seed=int(seed), bounds=bounds,
                   planner_options=dict(opts) if opts else None, simplify=simplify, base_dir=base)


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


def _goal_pose(robot: Any, data: Any) -> GoalPose:
    if not isinstance(data, dict):
        raise InvalidRequest('expected {"link", "xyz", "rpy"}', field="goal_pose")
    for key in data:
        if key not in ("link", "xyz", "rpy"):
            raise InvalidRequest("unknown key (known: link, xyz, rpy)", field=f"goal_pose.{key}")
    link = data.get("link")
    if link is not None:
        if not isinstance(link, str):
            raise InvalidRequest("must be a frame name", field="goal_pose.link")
        try:
            robot.frame_id(link)
        except ServoplanError as exc:
            raise InvalidRequest(exc.message, field="goal_pose.link") from None
    if "xyz" not in data:
        raise InvalidRequest("missing", field="goal_pose.xyz")
    xyz = as_vector(data["xyz"], 3, "goal_pose.xyz")
    rpy = as_vector(data.get("rpy", [0.0, 0.0, 0.0]), 3, "goal_pose.rpy")
    return GoalPose(link=link, T=matrix_from_xyz_rpy(xyz, rpy))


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

    @property
    def success(self) -> bool:
        """``status == "SUCCESS"``."""
        return self.status == "SUCCESS"

    def to_json(self) -> dict[str, Any]:
        """The result as JSON (``path`` as a list of lists; ``[]`` when there is none)."""
        path = [] if self.path is None else [[float(v) for v in q] for q in np.asarray(self.path, dtype=float)]
        return {"status": self.status, "message": self.message, "path": path, "stats": _jsonable(self.stats)}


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
