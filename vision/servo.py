"""The eye-in-hand IBVS loop: dynamic look-and-move on the kinematic simulation (or a free-flying camera).

Each control period (dt = 1 / ``camera.rate_hz``): render the camera image at the current pose, measure the
target's corners (SIFT, SIFT + tracking, or ground truth), estimate their depths (homography decomposition or
truth), compute the IBVS twist, and queue it; the twist computed ``latency_frames`` periods earlier is the one
applied (mapped to joint velocities through the camera-frame Jacobian and sent to ``KinematicSim``, or
integrated directly by the exponential map for ``"robot": "camera"``). ``iterations`` counts the velocity
commands applied before the stop rule held (ViSP's count).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Protocol

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from servoplan.errors import InvalidRequest
from servoplan.robot.scene import Pose, Scene, rpy_from_matrix
from servoplan.robot.validation import parse
from servoplan.vision.camera import Frame, Intrinsics, RenderOptions, SoftwareCamera
from servoplan.vision.features import OK, Detection, FeatureOptions, TargetDetector, TargetTracker
from servoplan.vision.homography import corner_depths
from servoplan.vision.ibvs import IBVS, AdaptiveGain, IBVSOptions, se3_exp

log = logging.getLogger(__name__)

#: servo statuses (the contract's names)
CONVERGED, TARGET_LOST, DIVERGED = "CONVERGED", "TARGET_LOST", "DIVERGED"
MAX_ITERATIONS, JOINT_LIMIT, IN_COLLISION = "MAX_ITERATIONS", "JOINT_LIMIT", "IN_COLLISION"
INVALID_REQUEST = "INVALID_REQUEST"
#: beyond the contract: the caller's ``should_stop`` returned True
CANCELLED = "CANCELLED"

#: optical frame looking down the target's -z: x_c = x_t, y_c = -y_t, z_c = -z_t
_R_TARGET_OPTICAL = np.diag([1.0, -1.0, -1.0])

Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _CameraPoseSpec(_Strict):
    camera_pose: Pose


class _DesiredSpec(_Strict):
    height: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] | None = None
    camera_pose: Pose | None = None


class _AdaptiveSpec(_Strict):
    adaptive: Annotated[list[Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)]],
                        Field(min_length=3, max_length=3)]


class _CameraSpec(_Strict):
    width: Annotated[int, Field(ge=16, le=8192)] = 640
    height: Annotated[int, Field(ge=16, le=8192)] = 480
    fx: Annotated[float, Field(ge=1, le=1e5, allow_inf_nan=False)] = 600.0
    fy: Annotated[float, Field(ge=1, le=1e5, allow_inf_nan=False)] = 600.0
    cx: Finite | None = None
    cy: Finite | None = None
    rate_hz: Annotated[float, Field(gt=0, le=10000, allow_inf_nan=False)] = 30.0
    latency_frames: Annotated[int, Field(ge=0, le=100)] = 1
    noise_sigma: Annotated[float, Field(ge=0, le=50, allow_inf_nan=False)] = 2.0
    blur_sigma: Annotated[float, Field(ge=0, le=5, allow_inf_nan=False)] = 0.7
    vignetting: Annotated[float, Field(ge=0, le=0.9, allow_inf_nan=False)] = 0.25


class _StopSpec(_Strict):
    error_px: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] | None = None
    sum_sq_error: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] | None = None


class _ServoBody(_Strict):
    robot: str | dict[str, Any]
    camera_mount: dict[str, Any] | None = None
    scene: dict[str, Any]
    start: Any
    desired: _DesiredSpec = Field(default_factory=lambda: _DesiredSpec(height=0.4))
    interaction: Literal["current", "desired", "mean"] = "mean"
    gain: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] | _AdaptiveSpec = Field(
        default_factory=lambda: _AdaptiveSpec(adaptive=[4.0, 0.4, 30.0]))
    camera: _CameraSpec = Field(default_factory=_CameraSpec)
    features: Literal["sift", "track", "truth"] = "sift"
    depth: Literal["homography", "truth"] = "homography"
    stop: _StopSpec = Field(default_factory=lambda: _StopSpec(error_px=0.5))
    max_iterations: Annotated[int, Field(ge=1, le=1_000_000)] = 1500
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0


@dataclass
class ServoRequest:
    """A validated servo file (see the contract). Poses are 4x4; for the free camera ``robot`` is None.

    ``T_world_target`` the target frame; ``T_target_desired`` the reference view in it; ``start_q`` the arm's
    start (or None); ``T_target_start`` the free camera's start (or None). ``robot`` carries the camera: the
    request's ``camera_mount`` (optical frame on a parent link, body in the collision model) or the robot's
    default (``servoplan.robot.model.camera_robot``).
    """

    robot_spec: str | dict[str, Any]
    robot: Any
    scene: Scene
    start_q: np.ndarray | None
    T_target_start: np.ndarray | None
    T_target_desired: np.ndarray
    ibvs: IBVSOptions
    intrinsics: Intrinsics
    render: RenderOptions
    rate_hz: float
    latency_frames: int
    features: str
    depth: str
    stop_kind: str
    stop_value: float
    max_iterations: int
    seed: int
    body: dict[str, Any] = field(default_factory=dict)

    @property
    def T_world_target(self) -> np.ndarray:
        """World pose of the target frame (top-face centre, z out of the face)."""
        return self.scene.target.top_face_matrix()

    @property
    def T_world_desired(self) -> np.ndarray:
        """World pose of the reference camera view."""
        return self.T_world_target @ self.T_target_desired

    @classmethod
    def from_json(cls, data: Any, base_dir: str | Path | None = None) -> ServoRequest:
        """Validate the contract's servo file; ``InvalidRequest`` names the bad field."""
        if not isinstance(data, dict):
            raise InvalidRequest("expected a JSON object", field="body")
        body = parse(_ServoBody, data)
        scene = Scene.from_json(body.scene, "scene")
        if scene.target is None:
            raise InvalidRequest("a servo scene needs a target box", field="scene.target")
        d = body.desired
        if (d.height is None) == (d.camera_pose is None):
            raise InvalidRequest("give exactly one of 'height' or 'camera_pose'", field="desired")
        if d.height is not None:
            T_des = np.eye(4)
            T_des[:3, :3] = _R_TARGET_OPTICAL
            T_des[2, 3] = d.height
        else:
            T_des = d.camera_pose.matrix()
        robot = None
        start_q = T_start = None
        if body.robot == "camera":
            if body.camera_mount is not None:
                raise InvalidRequest("the free camera is the camera: no mount", field="camera_mount")
            if not isinstance(body.start, dict):
                raise InvalidRequest("the free camera starts at {'camera_pose': {'xyz', 'rpy'}}", field="start")
            T_start = parse(_CameraPoseSpec, body.start, "start").camera_pose.matrix()
        else:
            from servoplan.robot.model import camera_robot

            robot = camera_robot(body.robot, body.camera_mount, base_dir)
            start_q = robot.validate_q(body.start, "start")
        c = body.camera
        intr = Intrinsics(c.width, c.height, c.fx, c.fy, c.cx, c.cy)
        render = RenderOptions(noise_sigma=c.noise_sigma, blur_sigma=c.blur_sigma, vignetting=c.vignetting)
        gain: float | AdaptiveGain
        gain = AdaptiveGain(*body.gain.adaptive) if isinstance(body.gain, _AdaptiveSpec) else float(body.gain)
        if body.stop.error_px is not None and body.stop.sum_sq_error is not None:
            raise InvalidRequest("give one of 'error_px' or 'sum_sq_error'", field="stop")
        if body.stop.sum_sq_error is not None:
            stop_kind, stop_value = "sum_sq_error", body.stop.sum_sq_error
        else:
            stop_kind, stop_value = "error_px", body.stop.error_px if body.stop.error_px is not None else 0.5
        return cls(
            robot_spec=body.robot, robot=robot, scene=scene, start_q=start_q, T_target_start=T_start,
            T_target_desired=T_des, ibvs=IBVSOptions(body.interaction, gain), intrinsics=intr, render=render,
            rate_hz=c.rate_hz, latency_frames=c.latency_frames, features=body.features, depth=body.depth,
            stop_kind=stop_kind, stop_value=float(stop_value), max_iterations=body.max_iterations, seed=body.seed,
            body=dict(data),
        )


# ----------------------------------------------------------------------------------------------------------------
# platforms: what moves the camera
# ----------------------------------------------------------------------------------------------------------------


class FreeCamera:
    """A free-flying camera: the twist (camera frame) is integrated by the exponential map."""

    def __init__(self, T_world_cam: np.ndarray) -> None:
        self._T = np.asarray(T_world_cam, dtype=float).copy()
        self.q: np.ndarray | None = None
        self.qd: np.ndarray | None = None

    def camera_pose(self) -> np.ndarray:
        """World pose of the optical frame (4, 4)."""
        return self._T.copy()

    def apply(self, v: np.ndarray, dt: float) -> str | None:
        """Move with twist ``v`` (6,) for ``dt`` seconds; never fails."""
        self._T = self._T @ se3_exp(v, dt)
        return None


class ArmCamera:
    """The arm's eye-in-hand camera: twist -> joint velocities (damped pseudo-inverse) -> ``KinematicSim``."""

    def __init__(self, robot: Any, q0: np.ndarray, checker: Any = None, sim_options: Any = None) -> None:
        from servoplan.robot.kinematics import fk
        from servoplan.robot.sim import KinematicSim, SimOptions

        self.robot = robot
        self._fk = fk
        self._data = robot.model.createData()
        self.sim = KinematicSim(robot, q0, sim_options or SimOptions(record=False), checker)
        self.qd_cmd = np.zeros(robot.nq)
        self.map_s = 0.0

    @property
    def q(self) -> np.ndarray:
        """Joint configuration (nq,) rad."""
        return self.sim.q

    @property
    def qd(self) -> np.ndarray:
        """Joint velocities (nq,) rad/s."""
        return self.sim.qd

    def camera_pose(self) -> np.ndarray:
        """World pose of the camera optical frame (4, 4)."""
        return self._fk(self.robot, self.sim.q, self.robot.camera_frame, data=self._data)

    def apply(self, v: np.ndarray, dt: float) -> str | None:
        """Send the joint velocities for twist ``v`` for ``dt`` s (sim sub-steps); JOINT_LIMIT, IN_COLLISION or None."""
        from servoplan.robot.kinematics import camera_twist_to_joint_velocity

        t0 = time.perf_counter()
        self.qd_cmd = camera_twist_to_joint_velocity(self.robot, self.sim.q, v)
        self.map_s = time.perf_counter() - t0
        n = max(1, math.ceil(dt / self.sim.dt - 1e-9))
        h = dt / n
        for _ in range(n):
            info = self.sim.step(self.qd_cmd, h)
            if info.joint_limit:
                return JOINT_LIMIT
        if info.in_collision:
            return IN_COLLISION
        return None


# ----------------------------------------------------------------------------------------------------------------
# perception: corners and depths
# ----------------------------------------------------------------------------------------------------------------


class Perception:
    """Measures the corners (pixels) and depths from a rendered frame."""

    def __init__(self, camera: SoftwareCamera, mode: str, depth: str, options: FeatureOptions | None = None) -> None:
        if mode not in ("sift", "track", "truth"):
            raise InvalidRequest("must be sift, track or truth", field="features")
        if depth not in ("homography", "truth"):
            raise InvalidRequest("must be homography or truth", field="depth")
        self.camera = camera
        self.mode = mode
        self.depth = depth
        self.detector = None
        self.tracker = None
        if mode != "truth":
            opts = options or FeatureOptions(redetect_every=15 if mode == "track" else 0)
            self.detector = TargetDetector(camera.texture.astype(np.uint8), camera.texture_corners, opts)
            if mode == "track":
                self.tracker = TargetTracker(self.detector, opts)
        self._H_ref_des: np.ndarray | None = None
        self._m_star: np.ndarray | None = None
        self._Z_star: np.ndarray | None = None

    def set_reference(self, corners_px: np.ndarray, m_star: np.ndarray, Z_star: np.ndarray) -> None:
        """The desired view: its corner pixels (4, 2), normalised corners (4, 2) and depths (4,)."""
        self._H_ref_des = cv2.getPerspectiveTransform(self.camera.texture_corners.astype(np.float32),
                                                      np.asarray(corners_px, np.float32))
        self._m_star = np.asarray(m_star, float)
        self._Z_star = np.asarray(Z_star, float)

    def measure(self, frame: Frame) -> tuple[Detection, np.ndarray | None]:
        """(detection, depths (4,) or None) for one frame."""
        t0 = time.perf_counter()
        if self.mode == "truth":
            ok = frame.corners_visible
            det = Detection(OK if ok else "LOST", frame.corners_px.copy() if ok else np.full((4, 2), np.nan),
                            mode="truth", message="" if ok else "a corner left the image")
        elif self.tracker is not None:
            det = self.tracker.update(frame.image)
        else:
            det = self.detector.detect(frame.image)
        if not det.ok:
            det.time_s = time.perf_counter() - t0
            return det, None
        if self.depth == "truth":
            Z = frame.depths.copy()
        else:
            H = det.H
            if H is None:
                H = cv2.getPerspectiveTransform(self.camera.texture_corners.astype(np.float32),
                                                det.corners.astype(np.float32))
            K = self.camera.intrinsics.K
            G = np.linalg.inv(K) @ H @ np.linalg.inv(self._H_ref_des) @ K
            Z = corner_depths(G, self._m_star, self._Z_star)
        det.time_s = time.perf_counter() - t0
        return det, Z


# ----------------------------------------------------------------------------------------------------------------
# the loop
# ----------------------------------------------------------------------------------------------------------------


class ServoEvents(Protocol):
    """Optional progress callback of ``ServoLoop.run`` (the viewer or a job's progress)."""

    def servo_frame(self, iteration: int, error_px: float, T_world_cam: np.ndarray, q: np.ndarray | None,
                    image: np.ndarray | None, corners: np.ndarray | None) -> None:
        """One control period done (arrays are copies)."""


@dataclass(frozen=True)
class ServoOptions:
    """Loop settings.

    Parameters
    ----------
    rate_hz : float
        Camera / control rate in (0, 10000] Hz (default 30); dt = 1 / rate.
    latency_frames : int
        Periods between capture and the command it produces taking effect, in [0, 100] (default 1).
    stop_kind : str
        ``error_px`` (mean corner distance, pixels) or ``sum_sq_error`` (Σe² over normalised coordinates).
    stop_value : float
        The threshold, > 0 (default 0.5 px).
    max_iterations : int
        Most velocity commands, in [1, 1e6] (default 1500).
    lost_frames : int
        Consecutive frames without a usable detection before TARGET_LOST, in [1, 1000] (default 3).
    diverge_factor : float
        DIVERGED when the mean corner error exceeds this multiple of the initial one (and 100 px), in [1, 1e3]
        (default 4).
    keep_frames : int
        How many evenly spread frames to keep for plots (0 = none), in [0, 256] (default 0).
    retreat_factor : float
        DIVERGED when the mean corner depth exceeds this multiple of the desired one (the camera retreating,
        e.g. the current-L 180° roll), in [1, 1e6] (default 10).
    """

    rate_hz: float = 30.0
    latency_frames: int = 1
    stop_kind: str = "error_px"
    stop_value: float = 0.5
    max_iterations: int = 1500
    lost_frames: int = 3
    diverge_factor: float = 4.0
    keep_frames: int = 0
    retreat_factor: float = 10.0

    def __post_init__(self) -> None:
        checks = {"rate_hz": (1e-6, 1e4), "latency_frames": (0, 100), "stop_value": (1e-12, 1e3),
                  "max_iterations": (1, 1_000_000), "lost_frames": (1, 1000), "diverge_factor": (1.0, 1e3),
                  "keep_frames": (0, 256), "retreat_factor": (1.0, 1e6)}
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or not lo <= v <= hi:
                raise InvalidRequest(f"must be in [{lo}, {hi}]", field=name)
        if self.stop_kind not in ("error_px", "sum_sq_error"):
            raise InvalidRequest("must be error_px or sum_sq_error", field="stop")


@dataclass
class ServoLog:
    """Per-iteration records (row k = the frame captured before command k); ViSP's JSON-tutorial fields."""

    t: list[float] = field(default_factory=list)
    corners_px: list[np.ndarray] = field(default_factory=list)  # measured (4, 2), NaN when lost
    truth_px: list[np.ndarray] = field(default_factory=list)  # ground truth (4, 2)
    error_px: list[float] = field(default_factory=list)  # mean corner distance to s* (measured)
    sum_sq: list[float] = field(default_factory=list)
    depth_est: list[np.ndarray] = field(default_factory=list)
    depth_true: list[np.ndarray] = field(default_factory=list)
    v_cam: list[np.ndarray] = field(default_factory=list)  # the twist applied in this period
    qd: list[np.ndarray] = field(default_factory=list)  # joint velocity command (empty for the free camera)
    q: list[np.ndarray] = field(default_factory=list)
    T_world_cam: list[np.ndarray] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    perception_s: list[float] = field(default_factory=list)
    control_s: list[float] = field(default_factory=list)
    render_s: list[float] = field(default_factory=list)
    condition: list[float] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """Every field as a numpy array."""
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


@dataclass
class KeptFrame:
    """A frame kept for the Fig. 12 strip: the image and the detection's inliers and corners."""

    iteration: int
    image: np.ndarray
    corners: np.ndarray
    ref_points: np.ndarray
    image_points: np.ndarray
    scale: float = 0.5


@dataclass
class ServoResult:
    """Outcome of a servo run (``to_json`` is the contract's result)."""

    status: str
    message: str
    iterations: int
    final_error_px: float
    pose_error: tuple[float, float]
    final: list[float]
    time_s: float
    desired_px: np.ndarray
    log: ServoLog
    frames: list[KeptFrame] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)
    reference_image: np.ndarray | None = None

    def to_json(self) -> dict[str, Any]:
        """``{"status", "iterations", "final_error_px", "pose_error", "final", "time_s", "message", "trajectory"}``."""
        fe = self.final_error_px
        return {
            "status": self.status,
            "message": self.message,
            "iterations": int(self.iterations),
            "final_error_px": _num(fe),
            "pose_error": {"translation_m": _num(self.pose_error[0]), "rotation_deg": _num(self.pose_error[1])},
            "final": [float(v) for v in self.final],
            "time_s": float(self.time_s),
            "trajectory": self.summary,
        }


def _num(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def pose_distance(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation m, rotation deg) between two poses."""
    R = T_a[:3, :3].T @ T_b[:3, :3]
    ang = math.degrees(math.acos(float(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), ang


def overshoot_px(truth_px: np.ndarray, desired_px: np.ndarray, min_initial: float = 5.0) -> float:
    """Largest excursion (px) of a corner coordinate past its desired value, against its initial error's sign.

    Only coordinates whose initial error exceeds ``min_initial`` px count (the others only show noise).
    """
    tp = np.asarray(truth_px, float)
    if tp.ndim != 3 or len(tp) < 2:
        return 0.0
    e = (tp - desired_px[None]).reshape(len(tp), -1)
    e0 = e[0]
    keep = np.abs(e0) > min_initial
    if not keep.any():
        return 0.0
    past = -np.sign(e0[keep])[None, :] * e[:, keep]
    past = past[np.isfinite(past)]
    return float(max(0.0, past.max())) if past.size else 0.0


class ServoLoop:
    """Dynamic look-and-move: camera -> perception -> IBVS -> platform, one period at a time.

    Parameters
    ----------
    platform : FreeCamera or ArmCamera
        What carries the camera (``camera_pose()``, ``apply(v, dt)``, ``q``).
    camera : SoftwareCamera
        The renderer (its scene holds the target).
    perception : Perception
        Corner and depth measurement.
    ibvs : IBVS
        The control law (desired features are set by the loop from ``T_world_desired``).
    T_world_desired : ndarray, shape (4, 4)
        The reference view.
    options : ServoOptions, optional
    rng : numpy.random.Generator, optional
        Sensor-noise source (None: noise-free images).
    """

    def __init__(self, platform: Any, camera: SoftwareCamera, perception: Perception, ibvs: IBVS,
                 T_world_desired: np.ndarray, options: ServoOptions | None = None,
                 rng: np.random.Generator | None = None) -> None:
        self.platform = platform
        self.camera = camera
        self.perception = perception
        self.ibvs = ibvs
        self.T_world_desired = np.asarray(T_world_desired, float)
        self.options = options or ServoOptions()
        self.rng = rng
        px, Z, visible, _ = camera.ground_truth(self.T_world_desired)
        if not visible:
            raise InvalidRequest("the target's corners are not all in the image from the desired view", field="desired")
        self.desired_px = px
        self.desired_xy = camera.intrinsics.normalized_from_pixels(px)
        self.desired_Z = Z
        ibvs.set_desired(self.desired_xy, Z)
        perception.set_reference(px, self.desired_xy, Z)

    def run(self, events: Any = None, should_stop: Callable[[], bool] | None = None) -> ServoResult:
        """Servo until the stop rule, a failure or ``max_iterations``; never raises on a lost target."""
        opt = self.options
        dt = 1.0 / opt.rate_hz
        t_start = time.perf_counter()
        logd = ServoLog()
        pending: deque[np.ndarray] = deque(np.zeros(6) for _ in range(opt.latency_frames))
        need_image = self.perception.mode != "truth" or opt.keep_frames > 0 or events is not None
        kept: list[KeptFrame] = []
        stride = 1
        lost = 0
        e0: float | None = None
        status, message = MAX_ITERATIONS, f"no convergence within {opt.max_iterations} commands"
        iterations = 0
        on_frame = getattr(events, "servo_frame", None)
        last_err = math.nan
        for k in range(opt.max_iterations + 1):
            if should_stop is not None and should_stop():
                status, message = CANCELLED, "stopped by the caller"
                break
            T = self.platform.camera_pose()
            t0 = time.perf_counter()
            if need_image:
                frame = self.camera.render(T, self.rng)
            else:
                px, Z, vis, Tct = self.camera.ground_truth(T)
                frame = Frame(np.zeros((0, 0), np.uint8), px, Z, vis, Tct, T)
            t_render = time.perf_counter() - t0
            if np.any(frame.depths <= self.camera.options.near):
                status, message = DIVERGED, "the camera passed the target plane"
                break
            if float(np.mean(frame.depths)) > opt.retreat_factor * float(np.mean(self.desired_Z)):
                status, message = DIVERGED, f"the camera retreated beyond {opt.retreat_factor:g}x the desired depth"
                break
            det, Z = self.perception.measure(frame)
            t_control = 0.0
            v = np.zeros(6)
            err = math.nan
            sumsq = math.nan
            if det.ok and Z is not None and np.all(Z > 0):
                lost = 0
                s = self.camera.intrinsics.normalized_from_pixels(det.corners)
                err = float(np.mean(np.linalg.norm(det.corners - self.desired_px, axis=1)))
                e = (s - self.desired_xy).ravel()
                sumsq = float(e @ e)
                last_err = err
                e0 = err if e0 is None else e0
            else:
                lost += 1
            self._record(logd, k * dt, frame, det, Z, err, sumsq, t_render)
            if opt.keep_frames and k % stride == 0 and frame.image.size:
                kept.append(KeptFrame(k, cv2.resize(frame.image, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA),
                                      det.corners.copy(), det.ref_points.copy(), det.image_points.copy()))
                if len(kept) > opt.keep_frames:
                    kept = kept[::2]
                    stride *= 2
            if on_frame is not None:
                on_frame(k, err, T.copy(), None if self.platform.q is None else self.platform.q,
                         frame.image if frame.image.size else None, det.corners.copy())
            if lost:
                if lost >= opt.lost_frames:
                    status, message = TARGET_LOST, f"no usable detection for {lost} frames: {det.message or det.status}"
                    break
            else:
                value = err if opt.stop_kind == "error_px" else sumsq
                if value < opt.stop_value:
                    status, message = CONVERGED, ""
                    break
                if err > max(opt.diverge_factor * e0, 100.0):
                    status, message = DIVERGED, f"mean corner error grew to {err:.0f} px"
                    break
                t1 = time.perf_counter()
                v = self.ibvs.compute_control_law(s, Z)
                t_control = time.perf_counter() - t1
                if not np.all(np.isfinite(v)):
                    status, message = DIVERGED, "non-finite velocity"
                    break
                logd.condition.append(float(self.ibvs.singular_values[0] / max(self.ibvs.singular_values[-1], 1e-300)))
            if k == opt.max_iterations:
                break
            pending.append(v)
            v_apply = pending.popleft()
            outcome = self.platform.apply(v_apply, dt)
            logd.control_s.append(t_control + getattr(self.platform, "map_s", 0.0))
            logd.v_cam.append(v_apply.copy())
            qd = getattr(self.platform, "qd_cmd", None)
            if qd is not None:
                logd.qd.append(np.asarray(qd, float).copy())
            iterations += 1
            if outcome is not None:
                status = outcome
                message = "a joint reached its limit" if outcome == JOINT_LIMIT else "the arm collided"
                break
        T_final = self.platform.camera_pose()
        pe = pose_distance(T_final, self.T_world_desired)
        if self.platform.q is not None:
            final = list(self.platform.q)
        else:  # the free camera's pose in the target frame: xyz + rpy
            T_rel = np.linalg.inv(self.camera.scene.target.top_face_matrix()) @ T_final
            final = [*T_rel[:3, 3], *rpy_from_matrix(T_rel)]
        res = ServoResult(status, message, iterations, last_err, pe, [float(x) for x in final],
                          time.perf_counter() - t_start, self.desired_px, logd, kept)
        res.summary = self._summary(res)
        if self.perception.detector is not None:
            res.reference_image = self.camera.texture.astype(np.uint8)
        return res

    def _record(self, logd: ServoLog, t: float, frame: Frame, det: Detection, Z: np.ndarray | None, err: float,
                sumsq: float, t_render: float) -> None:
        logd.t.append(t)
        logd.corners_px.append(det.corners.copy())
        logd.truth_px.append(frame.corners_px.copy())
        logd.error_px.append(err)
        logd.sum_sq.append(sumsq)
        logd.depth_est.append(np.full(4, np.nan) if Z is None else np.asarray(Z, float).copy())
        logd.depth_true.append(frame.depths.copy())
        logd.T_world_cam.append(frame.T_world_cam.copy())
        logd.mode.append(det.mode if det.ok else det.status)
        logd.perception_s.append(det.time_s)
        logd.render_s.append(t_render)
        if self.platform.q is not None:
            logd.q.append(np.asarray(self.platform.q, float))

    def _summary(self, res: ServoResult) -> dict[str, Any]:
        lg = res.log
        de, dtr = np.asarray(lg.depth_est), np.asarray(lg.depth_true)
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = np.abs(de - dtr) / dtr
        rel_ok = rel[np.all(np.isfinite(rel), axis=1)] if rel.size else rel
        poses = np.asarray(lg.T_world_cam)
        path_len = float(np.sum(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1))) if len(poses) > 1 else 0.0
        depth_cam = np.asarray([T[:3, 3] for T in lg.T_world_cam])
        retreat = 0.0
        if len(depth_cam):
            # camera retreat: the largest increase of the distance to the target centre over its start
            tgt = self.camera.scene.target.top_face_matrix()[:3, 3]
            dist = np.linalg.norm(depth_cam - tgt, axis=1)
            retreat = float(max(0.0, dist.max() - max(dist[0], np.linalg.norm(self.T_world_desired[:3, 3] - tgt))))
        modes = lg.mode
        out = {
            "frames": len(lg.t),
            "duration_s": float(len(res.log.v_cam) / self.options.rate_hz),
            "rate_hz": self.options.rate_hz,
            "latency_frames": self.options.latency_frames,
            "features": self.perception.mode,
            "depth": self.perception.depth,
            "interaction": self.ibvs.options.interaction,
            "initial_error_px": float(lg.error_px[0]) if lg.error_px and math.isfinite(lg.error_px[0]) else None,
            "overshoot_px": overshoot_px(np.asarray(lg.truth_px), res.desired_px),
            "camera_path_m": path_len,
            "camera_retreat_m": retreat,
            "lost_frames": int(sum(1 for m in modes if m not in ("sift", "track", "truth"))),
            "sift_frames": int(sum(1 for m in modes if m == "sift")),
            "tracked_frames": int(sum(1 for m in modes if m == "track")),
            "depth_error_max_rel": float(rel_ok.max()) if rel_ok.size else None,
            "depth_error_final_rel": float(rel_ok[-1].max()) if rel_ok.size else None,
            "perception_ms_mean": float(1e3 * np.mean(lg.perception_s)) if lg.perception_s else None,
            "render_ms_mean": float(1e3 * np.mean(lg.render_s)) if lg.render_s else None,
            "control_ms_mean": float(1e3 * np.mean(lg.control_s)) if lg.control_s else None,
            "max_camera_speed": float(np.max(np.linalg.norm(np.asarray(lg.v_cam)[:, :3], axis=1))) if lg.v_cam else 0.0,
        }
        if lg.qd:
            out["max_joint_speed"] = float(np.max(np.abs(np.asarray(lg.qd))))
        return out


def build_loop(request: ServoRequest, keep_frames: int = 0, checker: Any = None) -> ServoLoop:
    """The loop for a request: camera, perception, controller and platform, seeded from ``request.seed``."""
    scene = request.scene
    camera = SoftwareCamera(request.intrinsics, scene, options=request.render)
    T_wt = request.T_world_target
    if request.robot is None:
        platform: Any = FreeCamera(T_wt @ request.T_target_start)
    else:
        if checker is None:
            from servoplan.robot.checking.exact import CollisionChecker

            checker = CollisionChecker(request.robot, scene)
        platform = ArmCamera(request.robot, request.start_q, checker)
    px, _, visible, _ = camera.ground_truth(platform.camera_pose())
    if not visible:
        raise InvalidRequest("the camera does not see all four target corners at the start", field="start")
    perception = Perception(camera, request.features, request.depth)
    options = ServoOptions(rate_hz=request.rate_hz, latency_frames=request.latency_frames,
                           stop_kind=request.stop_kind, stop_value=request.stop_value,
                           max_iterations=request.max_iterations, keep_frames=keep_frames)
    rng = np.random.default_rng(request.seed)
    return ServoLoop(platform, camera, perception, IBVS(request.ibvs), request.T_world_desired, options, rng)


def run_servo(request: ServoRequest | dict[str, Any], events: Any = None,
              should_stop: Callable[[], bool] | None = None, keep_frames: int = 0) -> ServoResult:
    """Run IBVS for a request (or its JSON). Bad input raises ``InvalidRequest`` naming the field; every outcome
    of a valid request (including a lost target) is a ``ServoResult``."""
    req = request if isinstance(request, ServoRequest) else ServoRequest.from_json(request)
    loop = build_loop(req, keep_frames=keep_frames)
    return loop.run(events=events, should_stop=should_stop)
