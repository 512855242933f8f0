"""The paper's mission: plan to a view pose, execute, servo to the reference view, recover when the target is lost.

Section 2 of the paper: the Lazy PRM takes the arm from anywhere to a configuration from which the eye-in-hand
camera has a free line of sight to the whole top face of the target box; IBVS then takes it to the reference
view. When the target leaves the field of view (the servo reports ``TARGET_LOST``: fewer than four corners, a
failed homography, a corner outside the margin) or the servo stalls (``STALLED``: the camera stopped moving far
from the reference; or ``MAX_ITERATIONS``, ``DIVERGED``, ``JOINT_LIMIT``), the mission stops, selects a fresh
view pose from the current configuration, replans with the same roadmap cache and resumes, at most
``max_recoveries`` times.

View and reference configurations need room to servo (``RoomTest``): ``view.joint_margin`` from the joint limits
and ``view.min_clearance`` from contact, measured only over the pairs whose distance can change (moving links
against obstacles and the floor, self pairs the SRDF does not disable; a fixed base over a floor box never
counts). When the reference view has no solution under the requested margins they are relaxed stepwise (full,
half, none) and the result says so (``"relaxed": {"joint_margin", "min_clearance", "requested", "because"}``);
a reference view that even collision checks alone refuse ends the mission early with ``NO_IK_SOLUTION``. Every
refusal names its rule in the message: joint margin (the joint), collision or clearance (the pair and its
distance), line of sight (the occluders), IK residual.

The mission file is the contract's servo file plus the planner's fields::

    {"robot": "hp20d", "scene": {...}, "start": [...], "desired": {"height": 0.4}, ...servo fields...,
     "planner": "lazyprm", "allowed_planning_time": 5.0, "max_recoveries": 3,
     "view": {"heights": [0.15, 0.3, 0.0], "tilts_deg": [0, 15, 30], "azimuths": 6, "yaws_deg": [0, 20, -20],
              "margin_px": 30, "max_solutions": 4},
     "initial": "plan" | "servo",
     "disturbance": {"after_iterations": 40, "target_pose": {"xyz": [...], "rpy": [...]}}}

The planned path is executed as a timed trajectory (``timed_trajectory``: TOPP-RA under the sim's velocity and
acceleration limits, sampled at the sim's rate, blended through the waypoints where the blends pass the
collision checker, else stopping there), followed by the kinematic sim sample by sample with every sample and
every motion between samples checked; the ``execute`` stage reports its duration, blends and stops.

``initial: "servo"`` servoes from the start first (for starts that already see the target, or only half see it);
``disturbance`` moves the target box after that many servo iterations (a forced loss of the field of view, for
tests and demonstrations). Statuses: the servo's (``CONVERGED``, ``TARGET_LOST``, ...), the planner's when no view
pose could be reached (``PLANNING_FAILED``, ``TIMED_OUT``, ``NO_IK_SOLUTION``, ``START_STATE_IN_COLLISION``), or
``CANCELLED`` when ``should_stop`` asked for it.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.contract.common import robot_json
from servoplan.contract.errors import InvalidRequest
from servoplan.contract.mission import MISSION_KEYS, Disturbance, MissionSpec, ViewOptions
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.checking.factory import default_checker
from servoplan.robot.kinematics import IKOptions, fk, ik, pose_error
from servoplan.robot.model import RobotModel, camera_robot
from servoplan.robot.scene import Pose, Scene, TargetBox, paper_workspace
from servoplan.robot.sim import KinematicSim
from servoplan.robot.validation import as_vector, parse
from servoplan.robot.visibility import ImageSpec, VisibilityOptions, VisibilityReport, check_view

log = logging.getLogger(__name__)

#: servo statuses after which the mission recovers (replans to a fresh view pose)
RECOVERABLE = ("TARGET_LOST", "MAX_ITERATIONS", "DIVERGED", "JOINT_LIMIT", "STALLED")

_R_TARGET_OPTICAL = np.diag([1.0, -1.0, -1.0])  # straight-down view: optical x = box x, z = -face normal


# ---------------------------------------------------------------------------------------------------------
# the request
# ---------------------------------------------------------------------------------------------------------

#: the mission's request models live in the contract (``ViewOptions``, ``Disturbance`` re-exported here)
__all__ = ["Disturbance", "MissionRequest", "MissionResult", "ViewOptions", "run_mission"]


def _reference_in_target(desired: Any) -> np.ndarray:
    """target <- camera at the reference view, from the contract's ``desired`` object."""
    if desired is None:
        desired = {"height": 0.4}
    if not isinstance(desired, dict):
        raise InvalidRequest("expected {'height': h} or {'camera_pose': {...}}", field="desired")
    if "camera_pose" in desired:
        return parse(Pose, desired["camera_pose"], "desired.camera_pose").matrix()
    h = desired.get("height")
    if isinstance(h, bool) or not isinstance(h, int | float) or not math.isfinite(h) or h <= 0:
        raise InvalidRequest("must be a positive number of metres", field="desired.height")
    T = np.eye(4)
    T[:3, :3] = _R_TARGET_OPTICAL
    T[2, 3] = float(h)
    return T


def _image_spec(camera: Any) -> ImageSpec:
    cam = camera if isinstance(camera, dict) else {}
    keys = {k: cam[k] for k in ("width", "height", "fx", "fy", "cx", "cy") if k in cam}
    try:
        return ImageSpec(**keys)
    except (TypeError, ValueError):
        raise InvalidRequest("invalid camera intrinsics", field="camera") from None


@dataclass(frozen=True)
class MissionRequest:
    """A validated mission file (see the module docstring).

    Attributes
    ----------
    servo_data : dict
        The servo file's part (every key except ``MISSION_KEYS``), as given; ``start`` and ``scene`` are
        replaced for each servo run.
    robot : RobotModel
    scene : Scene
        Must hold a ``target``.
    start : np.ndarray, shape (nq,)
    reference : np.ndarray, shape (4, 4)
        target frame <- camera optical frame at the reference view.
    camera : ImageSpec
    seed : int
    planner, allowed_planning_time, max_recoveries, view, initial, disturbance
        The mission's own fields.
    base_dir : Path or None
        Folder of the mission file (relative robot paths).
    """

    servo_data: dict[str, Any]
    robot: RobotModel
    scene: Scene
    start: np.ndarray
    reference: np.ndarray
    camera: ImageSpec
    seed: int
    planner: str = "lazyprm"
    allowed_planning_time: float = 5.0
    max_recoveries: int = 3
    view: ViewOptions = field(default_factory=ViewOptions)
    initial: str = "plan"
    disturbance: Disturbance | None = None
    base_dir: Path | None = None

    @classmethod
    def from_json(cls, data: Any, base_dir: str | Path | None = None) -> MissionRequest:
        """Validate a mission file; raises ``InvalidRequest`` naming the field."""
        if not isinstance(data, dict):
            raise InvalidRequest("a mission must be a JSON object", field="body")
        mission = parse(MissionSpec, data)
        servo_data = {k: copy.deepcopy(v) for k, v in data.items() if k not in MISSION_KEYS}
        robot_spec = robot_json(mission.robot)
        if robot_spec in ("camera", "point2d"):
            raise InvalidRequest("a mission needs an arm (hp20d, ur5 or a URDF)", field="robot")
        robot = camera_robot(robot_spec, mission.camera_mount, base_dir)
        scene = mission.scene
        if scene.target is None:
            raise InvalidRequest("a mission needs a target box", field="scene.target")
        if not isinstance(mission.start, list):
            raise InvalidRequest("a mission starts at a joint vector", field="start")
        start = robot.validate_q(mission.start, "start")
        reference = _reference_in_target(mission.desired.model_dump(exclude_none=True))
        camera = _image_spec(mission.camera.model_dump(exclude_none=True))
        seed = mission.seed
        if mission.disturbance is not None:
            moved = TargetBox(size=scene.target.size, pose=mission.disturbance.target_pose)
            Scene.from_json({**scene.to_json(), "target": moved.model_dump(mode="json")})
        # the servo part must be a valid servo file on its own
        from servoplan.vision.servo import ServoRequest

        ServoRequest.from_json(servo_data, base_dir=base_dir)
        return cls(
            servo_data=servo_data,
            robot=robot,
            scene=scene,
            start=start,
            reference=reference,
            camera=camera,
            seed=int(seed),
            planner=mission.planner,
            allowed_planning_time=float(mission.allowed_planning_time),
            max_recoveries=int(mission.max_recoveries),
            view=mission.view,
            initial=mission.initial,
            disturbance=mission.disturbance,
            base_dir=Path(base_dir) if base_dir is not None else None,
        )


def _rounded(value: Any, digits: int = 6) -> Any:
    if isinstance(value, float):
        return round(value, digits)
    if isinstance(value, list):
        return [_rounded(v, digits) for v in value]
    if isinstance(value, dict):
        return {k: _rounded(v, digits) for k, v in value.items()}
    return value


def default_mission() -> dict[str, Any]:
    """The default mission on ``paper_workspace()`` (``examples/mission_paper.json``, ``servoplan demo``): SIFT
    features, depth from the homography decomposition, the reference measured in its rendered image, and a view
    pose at least 0.5 (m + rad) from the reference view."""
    return {
        "robot": "hp20d",
        "scene": _rounded(paper_workspace().to_json()),
        "start": [-1.44, 0.42, -0.42, -0.07, -0.89, 0.0],
        "desired": {"height": 0.40},
        "interaction": "mean",
        "gain": {"adaptive": [4.0, 0.4, 30.0]},
        "camera": {"width": 640, "height": 480, "fx": 600, "fy": 600, "rate_hz": 30, "noise_sigma": 2.0},
        "features": "sift",
        "depth": "decomposition",
        "reference": "image",
        "max_iterations": 1500,
        "seed": 3,
        "planner": "lazyprm",
        "allowed_planning_time": 5.0,
        "max_recoveries": 3,
        # the paper's initial view (Figs. 12-15): tilted, offset and rolled about the optical axis, not the
        # reference raised; the servo does the rest
        "view": {"heights": [0.1, 0.2], "tilts_deg": [20.0, 30.0], "azimuths": 6, "yaws_deg": [25.0, -25.0],
                 "min_view_cost": 0.5},
    }


# ---------------------------------------------------------------------------------------------------------
# view-pose selection
# ---------------------------------------------------------------------------------------------------------


@dataclass
class ViewCandidate:
    """A camera pose with a free line of sight and a collision-free IK solution.

    ``T`` (4, 4) world <- camera optical frame; ``q`` (nq,) the configuration; ``path_cost`` the joint-space
    distance from the current configuration (rad, L2); ``view_cost`` the pose distance to the reference view
    (m + rad); ``cost`` = path_cost + view_weight * view_cost; ``extra_height`` (m), ``tilt_deg``,
    ``azimuth_deg``, ``yaw_deg`` describe the proposal; ``visibility`` the report at ``q``.
    """

    T: np.ndarray
    q: np.ndarray
    cost: float
    path_cost: float
    view_cost: float
    extra_height: float
    tilt_deg: float
    azimuth_deg: float
    yaw_deg: float
    visibility: VisibilityReport | None = None

    def to_json(self) -> dict[str, Any]:
        """JSON summary (pose in the world frame, configuration, costs)."""
        return {
            "camera_pose": Pose.from_matrix(self.T).model_dump(mode="json"),
            "q": [float(v) for v in self.q],
            "cost": float(self.cost),
            "path_cost": float(self.path_cost),
            "view_cost": float(self.view_cost),
            "extra_height": float(self.extra_height),
            "tilt_deg": float(self.tilt_deg),
            "azimuth_deg": float(self.azimuth_deg),
            "yaw_deg": float(self.yaw_deg),
        }


def _look_at(centre: np.ndarray, position: np.ndarray, x_hint: np.ndarray, yaw: float) -> np.ndarray:
    z = centre - position
    z /= np.linalg.norm(z)
    x = x_hint - (x_hint @ z) * z
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = math.cos(yaw), math.sin(yaw)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = position
    return T


def propose_view_poses(
    target: TargetBox, reference: np.ndarray | None = None, options: ViewOptions | None = None
) -> list[tuple[np.ndarray, float, float, float, float, float]]:
    """Candidate camera poses around the reference view, ordered by their distance to it.

    Each camera sits on a sphere around the top face's centre (radius = reference height + extra height, polar
    angle = tilt from the face normal, azimuth around it), looks at the centre, and is rotated by ``yaw``
    about its optical axis from the reference's x direction. Poses closer to the reference than
    ``options.min_view_cost`` (m + rad) are left out.

    Returns
    -------
    list of (T_world_cam (4, 4), view_cost, extra_height, tilt_deg, azimuth_deg, yaw_deg)
    """
    opts = options or ViewOptions()
    F = target.top_face_matrix()
    ref = reference if reference is not None else _straight_down(0.4)
    T_ref = F @ ref
    centre = F[:3, 3]
    h_ref = float(max(np.linalg.norm(T_ref[:3, 3] - centre), 0.05))
    x_hint = T_ref[:3, 0]
    out = []
    for extra in opts.heights:
        radius = h_ref + extra
        if radius < 0.1:
            continue
        for tilt in opts.tilts_deg:
            azimuths = [0.0] if tilt == 0 else [360.0 * k / opts.azimuths for k in range(opts.azimuths)]
            for az in azimuths:
                th, ph = math.radians(tilt), math.radians(az)
                local = radius * np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th)])
                position = centre + F[:3, :3] @ local
                for yaw in opts.yaws_deg:
                    T = _look_at(centre, position, x_hint, math.radians(yaw))
                    t_err, r_err = pose_error(T, T_ref)
                    if t_err + math.radians(r_err) < opts.min_view_cost:
                        continue
                    out.append((T, float(t_err + math.radians(r_err)), float(extra), float(tilt), float(az),
                                float(yaw)))
    out.sort(key=lambda c: c[1])
    return out


def _straight_down(height: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _R_TARGET_OPTICAL
    T[2, 3] = height
    return T


def revolute_mask(robot: RobotModel) -> np.ndarray:
    """(nq,) bool: which configuration entries belong to revolute joints."""
    mask = np.zeros(robot.nq, dtype=bool)
    for joint in list(robot.model.joints)[1:]:
        short = joint.shortname()
        mask[joint.idx_q] = "Revolute" in short or short.startswith("JointModelR")
    return mask


def closest_equivalent(q: Any, near: Any, lower: np.ndarray, upper: np.ndarray,
                       revolute: np.ndarray | None = None) -> np.ndarray:
    """``q`` with each revolute joint shifted by whole turns (2π k) to the value closest to ``near`` within the
    limits (``revolute``: (nq,) bool mask, default all joints).

    The forward kinematics (hence collisions and the camera pose) are unchanged; joints whose range is narrower
    than a turn are left alone. A wrist with a ±2π range otherwise plans needless 250-degree swings.
    """
    q = np.asarray(q, dtype=float).copy()
    near = np.asarray(near, dtype=float)
    two_pi = 2.0 * math.pi
    for j in range(q.size):
        if revolute is not None and not revolute[j]:
            continue
        k0 = round((near[j] - q[j]) / two_pi)
        best = q[j]
        for k in (k0 - 1, k0, k0 + 1):
            v = q[j] + two_pi * k
            if lower[j] - 1e-12 <= v <= upper[j] + 1e-12 and abs(v - near[j]) < abs(best - near[j]):
                best = v
        q[j] = best
    return q


#: the rules a view or reference configuration can fail, in the order they are tested
ROOM_RULES = ("joint_margin", "collision", "clearance")


@dataclass(frozen=True)
class Rejection:
    """Why a configuration was refused as a view or reference configuration.

    ``rule``: ``joint_margin`` (a joint closer than the margin to a limit), ``collision`` (not
    ``checker.is_valid``) or ``clearance`` (a movable pair closer than ``min_clearance``); ``detail`` names the
    joint or the pair and the value; ``pair`` and ``distance`` (m) are set for collision and clearance.
    """

    rule: str
    detail: str
    pair: tuple[str, str] | None = None
    distance: float | None = None

    def describe(self) -> str:
        """``"clearance: link_6 vs obstacle/crate_2 at 0.012 m < 0.030 m"``."""
        return f"{self.rule.replace('_', ' ')}: {self.detail}"


class RoomTest:
    """``is_valid`` for view and reference configurations: room for the servo, with the reason of each refusal.

    A configuration passes when it is within the joint limits by ``joint_margin`` (rad), collision-free, and at
    least ``min_clearance`` (m) from contact over the pairs whose distance can change
    (``CollisionChecker.movable_clearance``: moving links against obstacles and the floor, self pairs that are
    not disabled). A fixed link near a static obstacle (the base over a floor box) never refuses a pose.
    Every refusal is kept in ``rejections`` as ``(q, Rejection)``.
    """

    def __init__(self, robot: RobotModel, checker: CollisionChecker, joint_margin: float = 0.1,
                 min_clearance: float = 0.03) -> None:
        self.robot = robot
        self.checker = checker
        self.joint_margin = float(joint_margin)
        self.min_clearance = float(min_clearance)
        self._lo = robot.lower + self.joint_margin
        self._hi = robot.upper - self.joint_margin
        self.rejections: list[tuple[np.ndarray, Rejection]] = []

    def explain(self, q: Any) -> Rejection | None:
        """The first rule ``q`` fails (``ROOM_RULES`` order), or ``None`` when it has room."""
        q = np.asarray(q, dtype=float)
        outside = np.maximum(self._lo - q, q - self._hi)
        if np.any(outside > 0):
            j = int(np.argmax(outside))
            names = self.robot.joint_names
            name = names[j] if j < len(names) else f"joint {j}"
            edge = float(min(q[j] - self.robot.lower[j], self.robot.upper[j] - q[j]))
            return Rejection("joint_margin", f"{name} {edge:.3f} rad from its limit < {self.joint_margin:.3f} rad")
        if not self.checker.is_valid(q):
            return self._collision(q)
        if self.min_clearance > 0:
            near = self.checker.movable_clearance(q)
            if near.distance < self.min_clearance:
                return Rejection("clearance", f"{near.describe()} < {self.min_clearance:.3f} m",
                                 (near.first_link, near.second_link), near.distance)
        return None

    def _collision(self, q: np.ndarray) -> Rejection:
        """The collision refusal: the first pair in contact (a world-fixed one first), its distance, how many more."""
        hits = self.checker.colliding_pairs(q)
        if not hits:
            return Rejection("collision", "in collision")
        p = hits[0]
        pairs = self.checker.checked_pairs
        k = next((i for i, c in enumerate(pairs) if (c.first, c.second) == (p.first, p.second)), None)
        d = float(self.checker.pair_distances(q)[k]) if k is not None else None
        detail = f"{p.first_link} vs {p.second_link}" + (f" at {d:.3f} m" if d is not None else "")
        if len(hits) > 1:
            detail += f" (and {len(hits) - 1} more pair{'s' if len(hits) > 2 else ''})"
        return Rejection("collision", detail, (p.first_link, p.second_link), d)

    def __call__(self, q: Any) -> bool:
        reason = self.explain(q)
        if reason is not None:
            self.rejections.append((np.array(q, dtype=float), reason))
        return reason is None

    def rejections_at(self, T: np.ndarray, frame: str | None, tol_m: float = 1e-3,
                      tol_deg: float = 0.1) -> list[Rejection]:
        """The refusals of configurations that put ``frame`` at ``T`` (the IK solutions that were refused)."""
        out = []
        for q, r in self.rejections:
            t_err, r_err = pose_error(fk(self.robot, q, frame), T)
            if t_err < tol_m and r_err < tol_deg:
                out.append(r)
        return out


def roomy(robot: RobotModel, checker: CollisionChecker, options: ViewOptions | None = None) -> RoomTest:
    """``is_valid`` for view and reference configurations with ``options``' ``joint_margin`` and
    ``min_clearance`` (a ``RoomTest``: callable, and it keeps the reason of every refusal)."""
    opts = options or ViewOptions()
    return RoomTest(robot, checker, opts.joint_margin, opts.min_clearance)


def summarize_rejections(rejections: list[Rejection]) -> str:
    """One sentence naming the rule that refused most often (and, for clearance, the pair and the largest
    distance seen, i.e. the closest miss), e.g. ``"clearance: link_5 vs obstacle/crate at 0.021 m < 0.030 m
    (4 solutions refused)"``; ``""`` without rejections."""
    if not rejections:
        return ""
    counts = {rule: sum(1 for r in rejections if r.rule == rule) for rule in ROOM_RULES}
    rule = max(ROOM_RULES, key=lambda k: counts[k])
    of_rule = [r for r in rejections if r.rule == rule]
    best = max(of_rule, key=lambda r: r.distance if r.distance is not None else -math.inf)
    n = len(rejections)
    others = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in counts.items() if v and k != rule)
    return f"{best.describe()} ({n} solution{'s' if n != 1 else ''} refused{'; ' + others if others else ''})"


def relax_levels(options: ViewOptions) -> list[tuple[float, float]]:
    """``(joint_margin, min_clearance)`` from the requested margins down to none: full, half, zero."""
    jm, mc = float(options.joint_margin), float(options.min_clearance)
    levels: list[tuple[float, float]] = []
    for k in (1.0, 0.5, 0.0):
        level = (jm * k, mc * k)
        if level not in levels:
            levels.append(level)
    return levels


@dataclass
class ReferenceReach:
    """Outcome of ``reference_reachable``: IK of the reference view under stepwise relaxed margins.

    ``success``: a configuration ``q`` puts the camera at the reference view with room (``joint_margin``,
    ``min_clearance`` as finally used); ``residual`` its IK residual (m + rad); ``relaxed`` ``None`` when the
    requested margins held, else ``{"joint_margin", "min_clearance", "requested": {...}, "because": reason}``;
    ``reason`` why the last level failed (or, on success, why the requested one did); ``levels`` one entry per
    level tried. ``proof_residual``: the IK residual with collision checks only (no margins), set when even
    that failed: the reference view is unreachable.
    """

    success: bool
    q: np.ndarray
    residual: float
    joint_margin: float
    min_clearance: float
    relaxed: dict[str, Any] | None = None
    reason: str = ""
    levels: list[dict[str, Any]] = field(default_factory=list)
    proof_residual: float | None = None

    def options(self, view: ViewOptions) -> ViewOptions:
        """``view`` with the margins this reach used (the view poses get the same room)."""
        return view.model_copy(update={"joint_margin": self.joint_margin, "min_clearance": self.min_clearance})

    def to_json(self) -> dict[str, Any]:
        """JSON summary (the plan stage's ``reference`` entry)."""
        return {"reachable": bool(self.success), "residual": float(self.residual),
                "joint_margin": self.joint_margin, "min_clearance": self.min_clearance, "relaxed": self.relaxed,
                "reason": self.reason, "levels": list(self.levels), "proof_residual": self.proof_residual}


def _ik_failure_reason(sol: Any, room: RoomTest, T: np.ndarray, frame: str | None) -> str:
    """Why an ``ik`` call under ``room`` failed: the refusing rule, else the IK residual."""
    refused = room.rejections_at(T, frame)
    if refused:
        return summarize_rejections(refused)
    return f"IK residual {sol.residual:.3g}: no configuration reaches the pose"


def reference_reachable(robot: RobotModel, scene: Scene, checker: CollisionChecker, reference: np.ndarray,
                        rng: np.random.Generator, q0: Any = None, options: ViewOptions | None = None,
                        relax: bool = True) -> ReferenceReach:
    """IK of the reference view itself with room to servo; when no solution keeps the requested margins they
    are relaxed stepwise (``relax_levels``: full, half, none) before giving up. The last level (no margins:
    collision checks only) gets more restarts; its failure is the proof that the view is out of reach."""
    assert scene.target is not None
    opts = options or ViewOptions()
    T_ref = scene.target.top_face_matrix() @ reference
    levels = relax_levels(opts) if relax else [(float(opts.joint_margin), float(opts.min_clearance))]
    tried: list[dict[str, Any]] = []
    first_reason = ""
    sol: Any = None
    reason = ""
    for k, (jm, mc) in enumerate(levels):
        room = RoomTest(robot, checker, jm, mc)
        last = k == len(levels) - 1
        sol = ik(robot, T_ref, frame=robot.camera_frame, q0=q0, rng=rng, is_valid=room,
                 options=IKOptions(restarts=60 if last and k > 0 else 20))
        reason = "" if sol.success else _ik_failure_reason(sol, room, T_ref, robot.camera_frame)
        tried.append({"joint_margin": jm, "min_clearance": mc, "success": bool(sol.success),
                      "residual": float(sol.residual), "reason": reason})
        if k == 0:
            first_reason = reason
        if sol.success:
            relaxed = None if k == 0 else {
                "joint_margin": jm, "min_clearance": mc, "because": first_reason,
                "requested": {"joint_margin": levels[0][0], "min_clearance": levels[0][1]}}
            return ReferenceReach(True, sol.q, float(sol.residual), jm, mc, relaxed, first_reason, tried)
    jm, mc = levels[-1]
    proof = float(sol.residual) if (jm, mc) == (0.0, 0.0) else None
    return ReferenceReach(False, sol.q, float(sol.residual), jm, mc, None, reason, tried, proof)


def _near(T: np.ndarray, others: list[np.ndarray], tol_m: float = 0.01, tol_deg: float = 2.0) -> bool:
    for U in others:
        t, r = pose_error(T, U)
        if t < tol_m and r < tol_deg:
            return True
    return False


def _at_pose(robot: RobotModel, q: np.ndarray, T: np.ndarray, tol_m: float = 1e-3, tol_deg: float = 0.1) -> bool:
    t_err, r_err = pose_error(fk(robot, q, robot.camera_frame), T)
    return t_err < tol_m and r_err < tol_deg


@dataclass
class ViewReport:
    """What ``select_view_poses`` refused, rule by rule: ``refused[rule]`` counts the proposals refused by
    ``line_of_sight`` (the scene or the robot's own links block a ray, or the face leaves the image),
    ``ik_residual`` (IK did not reach the pose), ``joint_margin`` / ``collision`` / ``clearance`` (IK reached
    it but every solution lacked room) and ``branch`` (the joint motion to the reference configuration
    collides); ``examples[rule]`` the first detail seen for each rule; ``occluders`` every blocking body."""

    proposals: int = 0
    excluded: int = 0
    found: int = 0
    refused: dict[str, int] = field(default_factory=dict)
    examples: dict[str, str] = field(default_factory=dict)
    occluders: list[str] = field(default_factory=list)

    def refuse(self, rule: str, detail: str, occluders: list[str] | None = None) -> None:
        """Count one refusal by ``rule``."""
        self.refused[rule] = self.refused.get(rule, 0) + 1
        self.examples.setdefault(rule, detail)
        for name in occluders or []:
            if name not in self.occluders:
                self.occluders.append(name)

    def describe(self) -> str:
        """``"line of sight 30 (occluded: plate, crate_1), clearance 4 (link_6 vs ...)"``, most frequent first."""
        parts = []
        for rule, n in sorted(self.refused.items(), key=lambda kv: -kv[1]):
            detail = self.examples.get(rule, "")
            if rule == "line_of_sight" and self.occluders:
                detail = f"{detail}: {', '.join(self.occluders[:4])}"
            parts.append(f"{rule.replace('_', ' ')} {n} ({detail})" if detail else f"{rule.replace('_', ' ')} {n}")
        return ", ".join(parts) if parts else "no proposal left"

    def to_json(self) -> dict[str, Any]:
        """JSON summary (the plan stage's ``views_refused`` entry)."""
        return {"proposals": self.proposals, "excluded": self.excluded, "found": self.found,
                "refused": dict(self.refused), "examples": dict(self.examples), "occluders": list(self.occluders)}


def select_view_poses(
    robot: RobotModel,
    scene: Scene,
    target: TargetBox,
    checker: CollisionChecker,
    rng: np.random.Generator,
    q_current: Any = None,
    reference: np.ndarray | None = None,
    camera: Any = None,
    options: ViewOptions | None = None,
    exclude: list[np.ndarray] | None = None,
    time_limit: float | None = None,
    q_reference: Any = None,
    report: ViewReport | None = None,
    base_dir: str | Path | None = None,
) -> list[ViewCandidate]:
    """Camera poses with a free line of sight to the whole top face, solved by IK, ranked by cost.

    Proposals (``propose_view_poses``) are visited closest-to-the-reference first; each must pass the scene's
    line-of-sight test (``check_view`` with ``options.margin_px``), then IK for the camera frame seeded at
    ``q_reference`` (else ``q_current``) whose ``is_valid`` is ``checker.is_valid`` plus room to servo
    (``roomy``: ``joint_margin`` from the limits, ``min_clearance`` over the movable pairs), then the line-of-sight
    test again with the robot's own links at the solution. With ``q_reference`` (a configuration at the
    reference view), the straight joint motion from the candidate to it must also be collision-free: the
    servo then stays on the reference's IK branch. Up to ``max_solutions`` survivors are ranked by
    ``path_cost + view_weight * view_cost``.

    Parameters
    ----------
    robot, scene, target, checker : the world (``checker`` is a ``CollisionChecker`` of ``robot`` in ``scene``).
    rng : numpy.random.Generator
        For the IK restarts.
    q_current : (nq,), optional
        Where the arm is (default: zeros clipped to the limits); path costs are measured from it.
    reference : (4, 4), optional
        target <- camera at the reference view (default: straight down from 0.4 m).
    camera : ImageSpec or intrinsics-like, optional
    options : ViewOptions, optional
    exclude : list of (4, 4), optional
        Camera poses already tried (skipped within 1 cm / 2 deg).
    time_limit : float, optional
        Wall-clock budget (s); the best candidates found so far are returned when it runs out. Default None:
        bounded by ``max_ik`` attempts only, so that a seeded mission selects the same views on any machine.
    q_reference : (nq,), optional
        A collision-free configuration at the reference view (``reference_reachable``).
    report : ViewReport, optional
        Filled with what refused the proposals (rule by rule), for the failure message.
    base_dir : folder that relative mesh paths of the scene resolve against (line-of-sight tests).

    Returns
    -------
    list of ViewCandidate, best first (empty when none was found).
    """
    opts = options or ViewOptions()
    q0 = np.clip(np.zeros(robot.nq), robot.lower, robot.upper) if q_current is None else as_vector(
        q_current, robot.nq, "q_current")
    vis_opts = VisibilityOptions(margin_px=opts.margin_px)
    scene_t = scene if scene.target is target else scene.model_copy(update={"target": target})
    ik_opts = IKOptions(restarts=6)  # bounded by restarts, not by wall time: reproducible
    seed = q0 if q_reference is None else as_vector(q_reference, robot.nq, "q_reference")
    ok = roomy(robot, checker, opts)
    revolute = revolute_mask(robot)
    rep_out = report if report is not None else ViewReport()
    t0 = time.perf_counter()
    found: list[ViewCandidate] = []
    attempts = 0
    for T, view_cost, extra, tilt, az, yaw in propose_view_poses(target, reference, opts):
        if len(found) >= opts.max_solutions or attempts >= opts.max_ik:
            break
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            break
        rep_out.proposals += 1
        if exclude and _near(T, exclude):
            rep_out.excluded += 1
            continue
        sight = check_view(T, scene_t, camera, options=vis_opts, base_dir=base_dir)
        if not sight.visible:
            rep_out.refuse("line_of_sight", sight.reason, sight.occluders)
            continue
        attempts += 1
        n_rejected = len(ok.rejections)
        sol = ik(robot, T, frame=robot.camera_frame, q0=seed, rng=rng, is_valid=ok, options=ik_opts)
        if not sol.success:
            refused = [r for q, r in ok.rejections[n_rejected:]
                       if _at_pose(robot, q, T)]
            if refused:
                rule = max(ROOM_RULES, key=lambda k: sum(1 for r in refused if r.rule == k))
                rep_out.refuse(rule, summarize_rejections(refused))
            else:
                rep_out.refuse("ik_residual", f"IK residual {sol.residual:.3g}")
            continue
        q_sol = closest_equivalent(sol.q, q0, robot.lower, robot.upper, revolute)
        if q_reference is not None and not checker.check_motion(
                q_sol, closest_equivalent(seed, q_sol, robot.lower, robot.upper, revolute), 0.02):
            # the servo would have to leave this IK branch (or pass an obstacle) to reach the reference
            rep_out.refuse("branch", "the straight joint motion to the reference configuration collides")
            continue
        rep = check_view(fk(robot, q_sol, robot.camera_frame), scene_t, camera, robot=robot, q=q_sol,
                         options=vis_opts, base_dir=base_dir)
        if not rep.visible:
            rep_out.refuse("line_of_sight", rep.reason, rep.occluders)
            continue
        path_cost = float(np.linalg.norm(q_sol - q0))
        found.append(ViewCandidate(T=T, q=q_sol, cost=path_cost + opts.view_weight * view_cost, path_cost=path_cost,
                                   view_cost=view_cost, extra_height=extra, tilt_deg=tilt, azimuth_deg=az,
                                   yaw_deg=yaw, visibility=rep))
    rep_out.found = len(found)
    found.sort(key=lambda c: c.cost)
    log.debug("view poses: %d found after %d IK attempts in %.3f s", len(found), attempts, time.perf_counter() - t0)
    return found


# ---------------------------------------------------------------------------------------------------------
# the mission
# ---------------------------------------------------------------------------------------------------------


@dataclass
class Stage:
    """One stage of a mission: ``name`` plan | execute | servo | recover, its ``status``, wall time ``time_s``,
    and stage-specific ``info`` (plan stats, execution summary, servo iterations and error)."""

    name: str
    status: str
    time_s: float
    info: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The contract's stage object plus ``info``."""
        return {"name": self.name, "status": self.status, "time_s": float(self.time_s), **self.info}


@dataclass
class MissionResult:
    """Outcome of ``run_mission``; ``to_json()`` is the contract's mission result.

    Attributes
    ----------
    status : CONVERGED | the last servo status | a planner status | CANCELLED | INVALID_REQUEST
    message : human-readable detail
    iterations : servo velocity commands over all servo stages
    final_error_px : mean corner distance at the end (px; NaN when never servoed)
    pose_error : {"translation_m", "rotation_deg"} camera vs the reference view at the end
    final : (nq,) final configuration
    time_s : wall time of the whole mission
    stages : list of Stage
    recoveries : how many times the mission replanned after losing the target
    views : the chosen view candidates (one per plan/recover stage)
    executed : (n, nq) every configuration the arm passed through, in order (execution samples, servo steps)
    executed_t : (n,) their mission times (s; execution and servo stages back to back)
    segments : list of (stage name, start index, end index) into ``executed``
    segment_scenes : the scene in effect during each segment (the target may have moved)
    servo_errors : per servo stage, the mean corner error per iteration (px), when the servo reports it
    free_space_s : wall time of planning + execution (the paper's free-space part)
    relaxed : ``None`` when the requested view margins held; else the margins the reference view needed
        (``{"joint_margin", "min_clearance", "requested": {...}, "because": the refusing rule}``)
    """

    status: str
    message: str = ""
    iterations: int = 0
    final_error_px: float = float("nan")
    pose_error: dict[str, float] = field(default_factory=dict)
    final: np.ndarray | None = None
    time_s: float = 0.0
    stages: list[Stage] = field(default_factory=list)
    recoveries: int = 0
    views: list[ViewCandidate] = field(default_factory=list)
    executed: np.ndarray | None = None
    executed_t: np.ndarray | None = None
    segments: list[tuple[str, int, int]] = field(default_factory=list)
    segment_scenes: list[Scene] = field(default_factory=list)
    servo_errors: list[np.ndarray] = field(default_factory=list)
    free_space_s: float = 0.0
    relaxed: dict[str, Any] | None = None

    @property
    def converged(self) -> bool:
        """The mission ended at the reference view."""
        return self.status == "CONVERGED"

    def stage_time(self, name: str) -> float:
        """Total wall time (s) of the stages called ``name``."""
        return float(sum(s.time_s for s in self.stages if s.name == name))

    def to_json(self) -> dict[str, Any]:
        """The contract's mission result (servo result + ``stages`` + ``recoveries``) and a trajectory summary."""
        fe = self.final_error_px
        execute = [s for s in self.stages if s.name == "execute"]
        return {
            "status": self.status,
            "message": self.message,
            "iterations": int(self.iterations),
            "final_error_px": float(fe) if math.isfinite(fe) else None,
            "pose_error": {k: float(v) for k, v in self.pose_error.items()},
            "final": [float(v) for v in self.final] if self.final is not None else None,
            "time_s": float(self.time_s),
            "stages": [s.to_json() for s in self.stages],
            "recoveries": int(self.recoveries),
            "views": [v.to_json() for v in self.views],
            "free_space_s": float(self.free_space_s),
            "relaxed": _rounded(self.relaxed) if self.relaxed is not None else None,
            "trajectory": {
                "samples": int(self.executed.shape[0]) if self.executed is not None else 0,
                "duration_s": float(self.executed_t[-1]) if self.executed_t is not None and self.executed_t.size
                else 0.0,
                "execute_duration_s": float(sum(s.info.get("duration_s", 0.0) for s in execute)),
            },
        }


class _Trace:
    """Accumulates what the arm executed, stage by stage."""

    def __init__(self, q0: np.ndarray) -> None:
        self.q: list[np.ndarray] = [q0[None, :]]
        self.t: list[np.ndarray] = [np.zeros(1)]
        self.segments: list[tuple[str, int, int]] = []
        self.scenes: list[Scene] = []
        self.n = 1
        self.t_end = 0.0

    def add(self, name: str, q: np.ndarray, t: np.ndarray, scene: Scene) -> None:
        q = np.asarray(q, dtype=float).reshape(-1, self.q[0].shape[1])
        t = np.asarray(t, dtype=float).reshape(-1)
        if q.shape[0] == 0:
            return
        if t.size != q.shape[0]:
            t = np.linspace(0.0, 1.0, q.shape[0])
        t = t - t[0] + self.t_end
        self.segments.append((name, self.n - 1, self.n - 1 + q.shape[0]))
        self.scenes.append(scene)
        # the first sample repeats the last one of the previous stage
        self.q.append(q[1:])
        self.t.append(t[1:])
        self.n += q.shape[0] - 1
        self.t_end = float(t[-1])

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.q), np.concatenate(self.t)


def _servo_arrays(res: Any, q_start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q (n, nq), t (n,), errors (m,)) of a servo result, from whatever log it carries."""
    q = t = err = None
    logd = getattr(res, "log", None)
    for src in (logd, res):
        if src is None:
            continue
        for name in ("q", "joint_positions", "qs"):
            val = src.get(name) if isinstance(src, dict) else getattr(src, name, None)
            if val is not None and np.asarray(val).ndim == 2:
                q = np.asarray(val, dtype=float)
                break
        for name in ("t", "times"):
            val = src.get(name) if isinstance(src, dict) else getattr(src, name, None)
            if val is not None and np.asarray(val).ndim == 1:
                t = np.asarray(val, dtype=float)
                break
        for name in ("error_px", "errors_px", "errors"):
            val = src.get(name) if isinstance(src, dict) else getattr(src, name, None)
            if val is not None and np.asarray(val).ndim == 1:
                err = np.asarray(val, dtype=float)
                break
    final = np.asarray(res.final, dtype=float)
    if q is None or q.shape[0] == 0:
        q = np.vstack([q_start, final])
        t = None
    if not np.allclose(q[0], q_start, atol=1e-9):
        q = np.vstack([q_start, q])
        t = None if t is None or t.size != q.shape[0] - 1 else np.concatenate([[t[0]], t])
    if not np.allclose(q[-1], final, atol=1e-9):
        q = np.vstack([q, final])
        t = None
    if t is None or t.size != q.shape[0]:
        dt = float(getattr(res, "dt", 0.0) or 0.0) or 1.0 / 30.0
        t = np.arange(q.shape[0]) * dt
    return q, t, (err if err is not None else np.zeros(0))


class _TargetMover:
    """Servo events that move the target box after ``after_iterations`` frames (the forced FOV loss).

    The servo API has no hook to change the scene mid-run, so this swaps the loop's renderer for one of the
    moved scene and gives the arm's simulation a checker that knows the box's new place; every other event is
    forwarded to ``inner``.
    """

    def __init__(self, inner: Any, disturbance: Disturbance, robot: RobotModel) -> None:
        self.inner = inner
        self.disturbance = disturbance
        self.robot = robot
        self.loop: Any = None
        self.applied_at: int | None = None
        self.scene: Scene | None = None
        self.checker: CollisionChecker | None = None

    def __getattr__(self, name: str) -> Any:
        if self.inner is None:
            raise AttributeError(name)
        return getattr(self.inner, name)

    def servo_frame(self, iteration: int, error_px: float, T_world_cam: np.ndarray, q: np.ndarray | None,
                    image: np.ndarray | None, corners: np.ndarray | None) -> None:
        hook = getattr(self.inner, "servo_frame", None)
        if callable(hook):
            hook(iteration, error_px, T_world_cam, q, image, corners)
        if self.applied_at is None and self.loop is not None and iteration + 1 >= self.disturbance.after_iterations:
            from servoplan.vision.camera import SoftwareCamera

            old = self.loop.camera
            assert old.scene.target is not None
            moved = TargetBox(size=old.scene.target.size, pose=self.disturbance.target_pose)
            self.scene = old.scene.model_copy(update={"target": moved})
            self.checker = default_checker(self.robot, self.scene)
            self.loop.camera = SoftwareCamera(old.intrinsics, self.scene, texture=old.texture, options=old.options)
            sim = getattr(self.loop.platform, "sim", None)
            if sim is not None:
                sim.checker = self.checker
            self.applied_at = iteration + 1
            log.info("disturbance: target moved to %s after %d servo frames", moved.pose.xyz, iteration + 1)


class _StallWatch:
    """The servo's ``should_stop``: the caller's cancellation, plus a stall supervisor.

    The servo stops by itself on convergence, loss, divergence and its iteration cap, but not when the arm
    is stuck (a singularity or a joint-limit corner): the camera stays put while the error stays large. Every
    ``window`` frames this compares the camera pose with the one ``window`` frames earlier; when it moved less
    than ``min_motion_m`` and ``min_rotation_deg`` while the corners are still ``min_error_px`` away from the
    reference (the simulation's ground truth), the run is stopped and reported ``STALLED``.
    """

    def __init__(self, loop: Any, inner: Callable[[], bool] | None, window: int = 60, min_motion_m: float = 0.002,
                 min_rotation_deg: float = 0.3, min_error_px: float = 3.0) -> None:
        self.loop = loop
        self.inner = inner
        self.window = window
        self.min_motion_m = min_motion_m
        self.min_rotation_deg = min_rotation_deg
        self.min_error_px = min_error_px
        self.frames = 0
        self.anchor: np.ndarray | None = None
        self.stalled = False
        self.message = ""

    def __call__(self) -> bool:
        if self.inner is not None and self.inner():
            return True
        self.frames += 1
        if self.frames % self.window != 1:
            return False
        T = self.loop.platform.camera_pose()
        anchor, self.anchor = self.anchor, T
        if anchor is None:
            return False
        t_err, r_err = pose_error(T, anchor)
        if t_err >= self.min_motion_m or r_err >= self.min_rotation_deg:
            return False
        px, _, visible, _ = self.loop.camera.ground_truth(T)
        err = float(np.mean(np.linalg.norm(np.asarray(px) - self.loop.desired_px, axis=1)))
        if visible and err < self.min_error_px:
            return False
        self.stalled = True
        self.message = (f"stalled: the camera moved {1e3 * t_err:.2f} mm / {r_err:.2f} deg in {self.window} frames "
                        f"with the corners {err:.1f} px from the reference")
        return True


@dataclass
class _NoServo:
    """Stands in for a ``ServoResult`` when the servo could not start (the target not fully in view)."""

    status: str
    message: str
    final: list[float]
    iterations: int = 0
    final_error_px: float = float("nan")
    log: Any = None


def _servo(request: Any, checker: CollisionChecker, q: np.ndarray, events: Any,
           should_stop: Callable[[], bool] | None, mover: _TargetMover | None = None) -> Any:
    """Run IBVS from ``q`` with the mission's checker; a start without all four corners in view is a
    ``TARGET_LOST`` outcome (``build_loop`` refuses such a start with ``InvalidRequest`` on ``start``)."""
    from servoplan.vision.servo import build_loop

    try:
        loop = build_loop(request, checker=checker)
    except InvalidRequest as exc:
        if exc.field != "start":
            raise
        return _NoServo("TARGET_LOST", f"servo cannot start: {exc.message}", [float(v) for v in q])
    if mover is not None:
        mover.loop = loop
    watch = _StallWatch(loop, should_stop)
    res = loop.run(events=events, should_stop=watch)
    if watch.stalled and res.status == "CANCELLED":
        res.status = "STALLED"
        res.message = watch.message
    return res


def _stopped(should_stop: Callable[[], bool] | None) -> bool:
    return bool(should_stop is not None and should_stop())


def _emit(events: Any, name: str, *args: Any) -> None:
    """Call the optional hook ``events.<name>(*args)`` (a viewer's, say) if the events object has it."""
    hook = getattr(events, name, None)
    if callable(hook):
        try:
            hook(*args)
        except Exception:  # noqa: BLE001 - a viewer's failure must not end the mission
            log.exception("mission %s event handler failed", name)


def _notify(events: Any, stage: Stage) -> None:
    _emit(events, "stage", stage.to_json())


@dataclass
class _Views:
    """Outcome of one view selection: (status, message, path, view, info) of ``_plan_to_view``."""

    status: str
    message: str
    path: np.ndarray | None = None
    view: ViewCandidate | None = None
    info: dict[str, Any] = field(default_factory=dict)


def _reference_step(req: MissionRequest, scene: Scene, checker: CollisionChecker, q: np.ndarray,
                    rng: np.random.Generator) -> tuple[ReferenceReach, _Views | None]:
    """IK of the reference view (margins relaxed when needed); a ``_Views`` failure when it is out of reach."""
    reach = reference_reachable(req.robot, scene, checker, req.reference, rng, q, req.view)
    if reach.success:
        return reach, None
    message = (f"the reference view is out of reach even without margins ({reach.reason})"
               if reach.proof_residual is not None else f"the reference view is out of reach ({reach.reason})")
    return reach, _Views("NO_IK_SOLUTION", message, info={"reference": reach.to_json()})


def _candidates_step(req: MissionRequest, scene: Scene, checker: CollisionChecker, q: np.ndarray,
                     rng: np.random.Generator, used: list[np.ndarray],
                     reach: ReferenceReach) -> tuple[list[ViewCandidate], ViewReport]:
    """View poses around the reference, with the room the reference got."""
    assert scene.target is not None
    report = ViewReport()
    views = select_view_poses(req.robot, scene, scene.target, checker, rng, q_current=q, reference=req.reference,
                              camera=req.camera, options=reach.options(req.view), exclude=used,
                              q_reference=reach.q, report=report, base_dir=req.base_dir)
    return views, report


def _plan_step(req: MissionRequest, scene: Scene, checker: CollisionChecker, q: np.ndarray,
               rng: np.random.Generator, cache: Any, views: list[ViewCandidate], events: Any,
               should_stop: Callable[[], bool] | None, sim: KinematicSim | None, info: dict[str, Any]) -> _Views:
    """Plan to the candidates in order; the first path whose sampled trajectory is collision-free wins."""
    from servoplan.planners.api import plan
    from servoplan.planners.problem import PlanRequest

    last_status, last_message = "PLANNING_FAILED", ""
    plan_s = 0.0
    rejected = 0
    for k, view in enumerate(views):
        if _stopped(should_stop):
            return _Views("CANCELLED", "cancelled", info=info)
        preq = PlanRequest.from_json(
            {
                "robot": req.servo_data.get("robot", "hp20d"),
                "scene": scene.to_json(),
                "start": [float(v) for v in q],
                "goal": [float(v) for v in view.q],
                "planner": req.planner,
                "allowed_planning_time": req.allowed_planning_time,
                "seed": int(rng.integers(0, 2**31 - 1)),
                **_camera_mount_field(req.robot),
            },
            base_dir=req.base_dir,
        )
        res = plan(preq, cache=cache, events=events, should_stop=should_stop)
        plan_s += float(res.stats.get("time_s", 0.0)) if isinstance(res.stats, dict) else 0.0
        if res.status == "SUCCESS":
            path = np.asarray(res.path, dtype=float)
            if sim is not None and not dry_run_ok(sim, checker, path):
                # the planner certified its own interpolation points; the trajectory's samples fall elsewhere on
                # the same segments and one of them grazes an obstacle: never execute that, try the next view
                rejected += 1
                last_status, last_message = "PLANNING_FAILED", "every planned path grazed an obstacle when sampled"
                log.info("plan to view candidate %d: the time-parameterised path collides; next candidate", k)
                continue
            info.update({"candidate": k, "plan_s": plan_s, "path_nodes": len(res.path), "rejected_paths": rejected,
                         "path_length": res.stats.get("path_length") if isinstance(res.stats, dict) else None})
            return _Views("SUCCESS", "", path, view, info)
        last_status, last_message = res.status, res.message
        log.info("plan to view candidate %d failed: %s %s", k, res.status, res.message)
    info["plan_s"] = plan_s
    return _Views(last_status, last_message or "no view pose could be reached", info=info)


def _plan_to_view(
    req: MissionRequest,
    scene: Scene,
    checker: CollisionChecker,
    q: np.ndarray,
    rng: np.random.Generator,
    cache: Any,
    used: list[np.ndarray],
    events: Any,
    should_stop: Callable[[], bool] | None,
    sim: KinematicSim | None = None,
) -> tuple[str, str, np.ndarray | None, ViewCandidate | None, dict[str, Any]]:
    """Select view poses from ``q`` and plan to the first reachable one: (status, message, path, view, info).

    Three steps: the reference view's IK (``_reference_step``: margins relaxed stepwise when needed), view
    candidates with the same room (``_candidates_step``), planning to them in order (``_plan_step``). A failure
    names the rule that refused (joint margin, collision, clearance with the pair and distance, line of
    sight, IK residual); ``info["reference"]`` says what the reference got, ``info["relaxed"]`` the relaxed
    margins when the requested ones had no solution.
    """
    assert scene.target is not None
    t0 = time.perf_counter()
    reach, failed = _reference_step(req, scene, checker, q, rng)
    if failed is not None:
        failed.info["select_s"] = time.perf_counter() - t0
        return failed.status, failed.message, None, None, failed.info
    views, report = _candidates_step(req, scene, checker, q, rng, used, reach)
    info: dict[str, Any] = {"view_candidates": len(views), "select_s": time.perf_counter() - t0,
                            "reference": reach.to_json(), "views_refused": report.to_json()}
    if reach.relaxed is not None:
        info["relaxed"] = reach.relaxed
    if not views:
        return "NO_IK_SOLUTION", f"no view pose with a free line of sight and room to servo: {report.describe()}", \
            None, None, info
    out = _plan_step(req, scene, checker, q, rng, cache, views, events, should_stop, sim, info)
    return out.status, out.message, out.path, out.view, out.info


def _camera_mount_field(robot: RobotModel) -> dict[str, Any]:
    """``{"camera_mount": ...}`` for a plan request when the mission's camera is mounted (its body is planned
    around), else nothing."""
    return {} if robot.camera_mount is None else {"camera_mount": robot.camera_mount.model_dump(mode="json")}


def timed_trajectory(sim: KinematicSim, checker: CollisionChecker, path: np.ndarray) -> Any:
    """The timed trajectory the mission executes along ``path``: TOPP-RA under the sim's velocity and
    acceleration limits at the sim's rate, through the waypoints without stopping where the blends pass the
    checker (``servoplan.planners.trajectory.parameterize``; a blend that collides becomes a stop)."""
    from servoplan.planners.trajectory import parameterize

    return parameterize(path, sim.vmax, sim.amax, 1.0 / sim.dt, checker=checker,
                        joint_names=list(sim.robot.joint_names))


def dry_run_ok(sim: KinematicSim, checker: CollisionChecker, path: np.ndarray, motion_step: float = 0.01) -> bool:
    """Would the execution of ``path`` pass its collision checks? The same samples (``timed_trajectory``, every
    sim step) and the same tests (each sample valid, each straight step between consecutive samples at
    ``motion_step``), without moving the arm."""
    Q = timed_trajectory(sim, checker, path).q
    if not np.all(checker.is_valid_batch(Q)):
        return False
    return all(checker.check_motion(a, b, motion_step) for a, b in zip(Q[:-1], Q[1:], strict=True))


def absolute_mesh_paths(scene: Scene, base_dir: str | Path | None) -> Scene:
    """``scene`` with every relative mesh path resolved against ``base_dir`` (the mission file's folder), so that
    the planner, the servo's camera and the checkers all load the same file."""
    if base_dir is None or not any(ob.shape == "mesh" and ob.mesh and not Path(ob.mesh).is_absolute()
                                   for ob in scene.obstacles):
        return scene
    obstacles = [ob.model_copy(update={"mesh": str((Path(base_dir) / ob.mesh).resolve())})
                 if ob.shape == "mesh" and ob.mesh and not Path(ob.mesh).is_absolute() else ob
                 for ob in scene.obstacles]
    return scene.model_copy(update={"obstacles": obstacles})


class _MissionRun:
    """The state of one mission between its steps (``run_mission`` reads them top to bottom)."""

    def __init__(self, req: MissionRequest, events: Any, should_stop: Callable[[], bool] | None) -> None:
        self.t0 = time.perf_counter()
        self.req = req
        self.events = events
        self.should_stop = should_stop
        self.rng = np.random.default_rng(req.seed)
        self.scene = absolute_mesh_paths(req.scene, req.base_dir)
        self.checker = default_checker(req.robot, self.scene, base_dir=req.base_dir)
        self.sim = KinematicSim(req.robot, req.start, checker=self.checker)
        self.cache: Any = None  # the planner's RoadmapCache, created at the first plan and kept across recoveries
        self.trace = _Trace(req.start)
        self.result = MissionResult(status="PLANNING_FAILED")
        self.q = req.start.copy()
        self.used: list[np.ndarray] = []
        self.disturbance = req.disturbance

    def add(self, stage: Stage) -> None:
        self.result.stages.append(stage)
        _notify(self.events, stage)

    def end(self, status: str, message: str) -> bool:
        """Set the final status; returns False (the mission stops)."""
        self.result.status, self.result.message = status, message
        return False

    def start_is_free(self) -> bool:
        if self.checker.is_valid(self.q):
            return True
        return self.end("START_STATE_IN_COLLISION", "the start configuration is in collision")

    def plan_to_view(self) -> bool:
        """Plan (or recover) to a fresh view pose and execute the path; False when the mission ends here."""
        name = "recover" if self.result.recoveries else "plan"
        if self.cache is None:
            from servoplan.planners.api import RoadmapCache

            self.cache = RoadmapCache()
        ts = time.perf_counter()
        status, message, path, view, info = _plan_to_view(self.req, self.scene, self.checker, self.q, self.rng,
                                                           self.cache, self.used, self.events, self.should_stop,
                                                           self.sim)
        self.add(Stage(name, status, time.perf_counter() - ts, info))
        if info.get("relaxed") is not None:
            self.result.relaxed = info["relaxed"]
        if status != "SUCCESS" or path is None or view is None:
            return self.end(status, message)
        self.used.append(view.T)
        self.result.views.append(view)
        return self.execute(path)

    def execute(self, path: np.ndarray) -> bool:
        """Run the planned path in the simulation along its timed trajectory (``timed_trajectory``: blended
        through the waypoints, at the sim's rate), every sample checked, stopping at a collision."""
        ts = time.perf_counter()
        self.sim.reset(self.q, clear_log=False)
        traj = timed_trajectory(self.sim, self.checker, np.vstack([self.q[None, :], np.asarray(path)[1:]]))
        exe = self.sim.follow(traj.t, traj.q, stop_on_collision=True)
        _emit(self.events, "executed", exe.t, exe.q, traj.rate_hz)
        ok = bool(exe.collision_free) and exe.completed
        info = {**exe.summary(), "trajectory_s": traj.duration, "blended": traj.blended, "stops": traj.stops,
                "rate_hz": traj.rate_hz, "fallback_reason": traj.fallback_reason}
        self.add(Stage("execute", "SUCCESS" if ok else "IN_COLLISION", time.perf_counter() - ts, info))
        self.trace.add("execute", exe.q, exe.t, self.scene)
        self.q = self.sim.q
        return ok or self.end("IN_COLLISION", "the executed trajectory collided")

    def servo(self) -> Any:
        """IBVS from where the arm is; a pending disturbance moves the target during this run."""
        from servoplan.vision.servo import ServoRequest

        req = self.req
        sdata = {**req.servo_data, "start": [float(v) for v in self.q], "scene": self.scene.to_json()}
        mover = _TargetMover(self.events, self.disturbance, req.robot) if self.disturbance is not None else None
        ts = time.perf_counter()
        sres = _servo(ServoRequest.from_json(sdata, base_dir=req.base_dir), self.checker, self.q,
                      mover if mover is not None else self.events, self.should_stop, mover)
        q_servo, t_servo, err = _servo_arrays(sres, self.q)
        self.result.iterations += int(sres.iterations)
        fe = float(sres.final_error_px) if sres.final_error_px is not None else float("nan")
        if math.isfinite(fe):
            self.result.final_error_px = fe
        if err.size:
            self.result.servo_errors.append(err)
        info: dict[str, Any] = {"iterations": int(sres.iterations),
                                "final_error_px": fe if math.isfinite(fe) else None, "message": sres.message}
        if mover is not None and mover.applied_at is not None:
            k = min(mover.applied_at, q_servo.shape[0] - 1)
            info["target_moved_at_iteration"] = mover.applied_at
            self.trace.add("servo", q_servo[: k + 1], t_servo[: k + 1], self.scene)
            assert mover.scene is not None and mover.checker is not None
            self.scene, self.checker = mover.scene, mover.checker
            self.sim = KinematicSim(req.robot, q_servo[-1], checker=self.checker)
            self.disturbance = None
            self.trace.add("servo", q_servo[k:], t_servo[k:], self.scene)
        else:
            self.trace.add("servo", q_servo, t_servo, self.scene)
        self.add(Stage("servo", sres.status, time.perf_counter() - ts, info))
        self.q = np.asarray(sres.final, dtype=float)
        return sres

    def recover_after(self, sres: Any) -> bool:
        """After a servo run: converged (stop), recover (replan: True) or give up (stop)."""
        result = self.result
        if sres.status == "CONVERGED":
            return self.end("CONVERGED", "")
        if sres.status in RECOVERABLE and result.recoveries < self.req.max_recoveries and self.checker.is_valid(self.q):
            result.recoveries += 1
            return True
        return self.end(sres.status, f"gave up after {result.recoveries} recoveries" if sres.status in RECOVERABLE
                        else getattr(sres, "message", "") or "")

    def finish(self) -> MissionResult:
        return _finish(self.result, self.req, self.scene, self.q, self.trace, self.t0)


def _finish(result: MissionResult, req: MissionRequest, scene: Scene, q: np.ndarray, trace: _Trace,
            t0: float) -> MissionResult:
    result.final = np.asarray(q, dtype=float)
    assert scene.target is not None
    T_ref = scene.target.top_face_matrix() @ req.reference
    t_err, r_err = pose_error(fk(req.robot, q, req.robot.camera_frame), T_ref)
    result.pose_error = {"translation_m": float(t_err), "rotation_deg": float(r_err)}
    result.executed, result.executed_t = trace.arrays()
    result.segments = list(trace.segments)
    result.segment_scenes = list(trace.scenes)
    result.time_s = time.perf_counter() - t0
    result.free_space_s = result.stage_time("plan") + result.stage_time("recover") + result.stage_time("execute")
    return result


def run_mission(
    data_or_request: Any,
    events: Any = None,
    should_stop: Callable[[], bool] | None = None,
    base_dir: str | Path | None = None,
) -> MissionResult:
    """Plan -> execute -> servo, with recovery; see the module docstring.

    Parameters
    ----------
    data_or_request : dict or MissionRequest
        The mission file's JSON (validated with ``MissionRequest.from_json``) or a validated request.
    events : optional
        Passed to the planner (``PlannerEvents``) and to the servo; if it has a ``stage(dict)`` method, that is
        called after every stage.
    should_stop : callable, optional
        Polled between stages and passed to the planner and the servo; when true the mission ends ``CANCELLED``.
    base_dir : folder for relative robot paths when ``data_or_request`` is a dict.

    Returns
    -------
    MissionResult
    """
    req = data_or_request if isinstance(data_or_request, MissionRequest) else MissionRequest.from_json(
        data_or_request, base_dir=base_dir)
    run = _MissionRun(req, events, should_stop)
    if not run.start_is_free():
        return run.finish()
    step = req.initial
    while True:
        if _stopped(should_stop):
            run.end("CANCELLED", "cancelled")
            break
        if step == "plan" and not run.plan_to_view():
            break
        if not run.recover_after(run.servo()):
            break
        step = "plan"
    return run.finish()
