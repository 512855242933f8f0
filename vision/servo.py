"""The eye-in-hand IBVS loop: dynamic look-and-move on the kinematic simulation (or a free-flying camera).

Each control period (dt = 1 / ``camera.rate_hz``): render the camera image at the current pose, measure the
target's corners (SIFT, SIFT + tracking, or ground truth), estimate their depths (``homography``: Z*·(Ĝm*)₃;
``decomposition``: the Malis-Vargas plane, kept consistent from frame to frame; or ``truth``), compute the IBVS
twist, and queue it; the twist computed ``latency_frames`` periods earlier is the one
applied (mapped to joint velocities through the camera-frame Jacobian and sent to ``KinematicSim``, or
integrated directly by the exponential map for ``"robot": "camera"``). ``iterations`` counts the velocity
commands applied before the stop rule held (ViSP's count).

The desired features (``reference``): ``truth`` projects the reference view's corners exactly; ``image`` renders
the reference view once (sensor noise included), finds the target in it with the same SIFT + RANSAC detector,
and takes the corners from that homography and their depths Z* (and the plane normal) from the pose of the
target's top face, of known size, in the reference camera (``homography.plane_pose``).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

from servoplan.contract.common import robot_json
from servoplan.contract.errors import InvalidRequest
from servoplan.contract.servo import AdaptiveGainSpec, CameraPoseSpec, ServoSpec
from servoplan.contract.validation import parse
from servoplan.robot.scene import Scene, rpy_from_matrix
from servoplan.vision.camera import Frame, Intrinsics, RenderOptions, SoftwareCamera
from servoplan.vision.features import OK, Detection, FeatureOptions, TargetDetector, TargetTracker
from servoplan.vision.homography import DecompositionDepth, corner_depths, plane_pose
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
    reference: str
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
        return cls.from_spec(parse(ServoSpec, data), base_dir, body_json=dict(data))

    @classmethod
    def from_spec(cls, body: ServoSpec, base_dir: str | Path | None = None,
                  body_json: dict[str, Any] | None = None) -> ServoRequest:
        """The request of an already validated ``ServoSpec`` (loads the robot, checks the start)."""
        scene = body.scene
        if scene.target is None:
            raise InvalidRequest("a servo scene needs a target box", field="scene.target")
        d = body.desired
        if d.height is not None:
            T_des = np.eye(4)
            T_des[:3, :3] = _R_TARGET_OPTICAL
            T_des[2, 3] = d.height
        else:
            T_des = d.camera_pose.matrix()
        robot_spec = robot_json(body.robot)
        robot = None
        start_q = T_start = None
        if robot_spec == "camera":
            if body.camera_mount is not None:
                raise InvalidRequest("the free camera is the camera: no mount", field="camera_mount")
            if not isinstance(body.start, CameraPoseSpec):
                raise InvalidRequest("the free camera starts at {'camera_pose': {'xyz', 'rpy'}}", field="start")
            T_start = body.start.camera_pose.matrix()
        else:
            from servoplan.robot.model import camera_robot

            if isinstance(body.start, CameraPoseSpec):
                raise InvalidRequest("an arm starts at a joint vector", field="start")
            robot = camera_robot(robot_spec, body.camera_mount, base_dir)
            start_q = robot.validate_q(body.start, "start")
        c = body.camera
        intr = Intrinsics(c.width, c.height, c.fx, c.fy, c.cx, c.cy)
        render = RenderOptions(noise_sigma=c.noise_sigma, blur_sigma=c.blur_sigma, vignetting=c.vignetting)
        gain: float | AdaptiveGain
        gain = AdaptiveGain(*body.gain.adaptive) if isinstance(body.gain, AdaptiveGainSpec) else float(body.gain)
        if body.stop.sum_sq_error is not None:
            stop_kind, stop_value = "sum_sq_error", body.stop.sum_sq_error
        else:
            stop_kind, stop_value = "error_px", body.stop.error_px if body.stop.error_px is not None else 0.5
        return cls(
            robot_spec=robot_spec, robot=robot, scene=scene, start_q=start_q, T_target_start=T_start,
            T_target_desired=T_des, ibvs=IBVSOptions(body.interaction, gain), intrinsics=intr, render=render,
            rate_hz=c.rate_hz, latency_frames=c.latency_frames, features=body.features, depth=body.depth,
            reference=body.reference,
            stop_kind=stop_kind, stop_value=float(stop_value), max_iterations=body.max_iterations, seed=body.seed,
            body=dict(body_json) if body_json is not None else body.model_dump(mode="json", exclude_none=True),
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


#: depth estimators and reference sources (the contract's names)
DEPTHS = ("homography", "decomposition", "truth")
REFERENCES = ("truth", "image")


@dataclass
class Reference:
    """The desired features: corner pixels ``px`` (4, 2), normalised ``xy`` (4, 2), depths ``Z`` (4,) m, the
    reference view's plane normal ``n`` (3,) (camera towards the plane) and the homography ``H`` texture ->
    reference image; ``source`` ``truth`` or ``image``; ``truth_px`` the exact corners (for the report)."""

    px: np.ndarray
    xy: np.ndarray
    Z: np.ndarray
    n: np.ndarray
    H: np.ndarray
    source: str
    truth_px: np.ndarray

    @property
    def error_px(self) -> float:
        """Mean distance (px) of the reference corners from the exact ones (0 for ``truth``)."""
        return float(np.mean(np.linalg.norm(self.px - self.truth_px, axis=1)))


def texture_to_face(camera: SoftwareCamera) -> np.ndarray:
    """(3, 3) texture pixels -> metric coordinates (X, Y, 1) on the target's top face (its frame), the mapping the
    camera prints the texture with (row 0 on the face's +y edge)."""
    t = camera.scene.target
    hx, hy = t.size[0] / 2, t.size[1] / 2
    th, tw = camera.texture.shape[:2]
    return np.array([[2 * hx / (tw - 1), 0, -hx], [0, -2 * hy / (th - 1), hy], [0, 0, 1]])


def measure_reference(camera: SoftwareCamera, T_world_desired: np.ndarray, source: str = "truth",
                      detector: TargetDetector | None = None, rng: np.random.Generator | None = None) -> Reference:
    """The desired features at the reference view ``T_world_desired`` (4, 4).

    ``truth``: the exact projection of the corners and their depths. ``image``: render the reference view (noise
    from ``rng``), detect the target with ``detector`` (SIFT + RANSAC homography H against the texture; one is
    built when None), corners = H(texture corners), and the depths from the top face's pose in the camera
    (``plane_pose`` of H with the intrinsics and the target's known size). ``InvalidRequest`` (field
    ``desired``) when the target is not seen there.
    """
    if source not in REFERENCES:
        raise InvalidRequest(f"must be one of {', '.join(REFERENCES)}", field="reference")
    px_true, Z_true, visible, T_ct = camera.ground_truth(T_world_desired)
    if not visible:
        raise InvalidRequest("the target's corners are not all in the image from the desired view", field="desired")
    tex = camera.texture_corners.astype(np.float32)
    intr = camera.intrinsics
    if source == "truth":
        H = cv2.getPerspectiveTransform(tex, np.asarray(px_true, np.float32))
        return Reference(px_true.copy(), intr.normalized_from_pixels(px_true), Z_true.copy(), -T_ct[:3, 2].copy(),
                         H, source, px_true.copy())
    if detector is None:
        detector = TargetDetector(camera.texture.astype(np.uint8), camera.texture_corners)
    frame = camera.render(T_world_desired, rng)
    det = detector.detect(frame.image)
    if not det.ok:
        raise InvalidRequest(f"the target is not found in the reference image: {det.message or det.status}",
                             field="desired")
    R, t = plane_pose(det.H, intr.K, texture_to_face(camera))
    tgt = camera.scene.target
    hx, hy = tgt.size[0] / 2, tgt.size[1] / 2
    corners_face = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
    Z = (corners_face @ R.T + t)[:, 2]
    if not np.all(Z > 0):
        raise InvalidRequest("the reference image gives the target behind the camera", field="desired")
    px = det.corners.copy()
    return Reference(px, intr.normalized_from_pixels(px), Z, -R[:, 2].copy(), det.H.copy(), source, px_true.copy())


class Perception:
    """Measures the corners (pixels) and depths from a rendered frame."""

    def __init__(self, camera: SoftwareCamera, mode: str, depth: str, options: FeatureOptions | None = None) -> None:
        if mode not in ("sift", "track", "truth"):
            raise InvalidRequest("must be sift, track or truth", field="features")
        if depth not in DEPTHS:
            raise InvalidRequest(f"must be one of {', '.join(DEPTHS)}", field="depth")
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
        self.plane: DecompositionDepth | None = None

    def set_reference(self, corners_px: np.ndarray, m_star: np.ndarray, Z_star: np.ndarray,
                      H: np.ndarray | None = None, n_star: np.ndarray | None = None) -> None:
        """The desired view: its corner pixels (4, 2), normalised corners (4, 2), depths (4,), optionally the
        texture -> reference homography ``H`` (default: through the corners) and the plane normal ``n_star``
        (3,) that picks the decomposition's first solution."""
        self._H_ref_des = (np.asarray(H, float) if H is not None else
                           cv2.getPerspectiveTransform(self.camera.texture_corners.astype(np.float32),
                                                       np.asarray(corners_px, np.float32)))
        self._m_star = np.asarray(m_star, float)
        self._Z_star = np.asarray(Z_star, float)
        if self.depth == "decomposition":
            self.plane = DecompositionDepth(self._m_star, self._Z_star, n_star)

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
            if self.plane is not None:
                Z = self.plane.depths(G, self.camera.intrinsics.normalized_from_pixels(det.corners))
                if Z is None:
                    det.message = "no physically valid homography decomposition"
            else:
                Z = corner_depths(G, self._m_star, self._Z_star)
        det.time_s = time.perf_counter() - t0
        return det, Z


# ----------------------------------------------------------------------------------------------------------------
# the loop
# ----------------------------------------------------------------------------------------------------------------


@runtime_checkable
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


@dataclass
class _Run:
    """The state of one ``ServoLoop.run``: how it ends, what it logged, the twists waiting for the latency."""

    pending: deque[np.ndarray]
    status: str = MAX_ITERATIONS
    message: str = ""
    log: ServoLog = field(default_factory=lambda: ServoLog())
    kept: list[KeptFrame] = field(default_factory=list)
    stride: int = 1
    lost: int = 0
    e0: float | None = None
    last_err: float = math.nan
    iterations: int = 0

    def end(self, status: str, message: str) -> None:
        self.status, self.message = status, message

    def end_on(self, stop: tuple[str, str] | None) -> bool:
        if stop is None:
            return False
        self.end(*stop)
        return True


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
    reference : str
        ``truth`` (default): desired features projected exactly from ``T_world_desired``; ``image``: measured in
        the rendered reference image (``measure_reference``).
    """

    def __init__(self, platform: Any, camera: SoftwareCamera, perception: Perception, ibvs: IBVS,
                 T_world_desired: np.ndarray, options: ServoOptions | None = None,
                 rng: np.random.Generator | None = None, reference: str = "truth") -> None:
        self.platform = platform
        self.camera = camera
        self.perception = perception
        self.ibvs = ibvs
        self.T_world_desired = np.asarray(T_world_desired, float)
        self.options = options or ServoOptions()
        self.rng = rng
        ref = measure_reference(camera, self.T_world_desired, reference, perception.detector, rng)
        self.reference = ref
        self.desired_px = ref.px
        self.desired_xy = ref.xy
        self.desired_Z = ref.Z
        ibvs.set_desired(ref.xy, ref.Z)
        perception.set_reference(ref.px, ref.xy, ref.Z, ref.H, ref.n)

    def run(self, events: Any = None, should_stop: Callable[[], bool] | None = None) -> ServoResult:
        """Servo until the stop rule, a failure or ``max_iterations``; never raises on a lost target.

        Each period: observe (render, or the ground truth when no image is needed), stop on a geometric failure,
        measure the features, record, then either count a lost frame or decide (converged, diverged, or the next
        twist), and actuate the twist computed ``latency_frames`` periods earlier."""
        opt = self.options
        dt = 1.0 / opt.rate_hz
        t_start = time.perf_counter()
        run = _Run(pending=deque(np.zeros(6) for _ in range(opt.latency_frames)),
                   message=f"no convergence within {opt.max_iterations} commands")
        need_image = self.perception.mode != "truth" or opt.keep_frames > 0 or events is not None
        on_frame = events.servo_frame if isinstance(events, ServoEvents) else None
        for k in range(opt.max_iterations + 1):
            if should_stop is not None and should_stop():
                run.end(CANCELLED, "stopped by the caller")
                break
            T = self.platform.camera_pose()
            frame, t_render = self._observe(T, need_image)
            if run.end_on(self._geometric_failure(frame)):
                break
            det, Z = self.perception.measure(frame)
            s, err, sumsq = self._features(run, det, Z)
            self._record(run.log, k * dt, frame, det, Z, err, sumsq, t_render)
            self._keep(run, k, frame, det)
            if on_frame is not None:
                on_frame(k, err, T.copy(), None if self.platform.q is None else self.platform.q,
                         frame.image if frame.image.size else None, det.corners.copy())
            v, t_control = np.zeros(6), 0.0
            if run.lost:
                if run.lost >= opt.lost_frames:
                    run.end(TARGET_LOST, f"no usable detection for {run.lost} frames: {det.message or det.status}")
                    break
            else:
                assert s is not None and Z is not None
                decided = self._decide(run, s, Z, err, sumsq)
                if decided is None:
                    break
                v, t_control = decided
            if k == opt.max_iterations:
                break
            if self._actuate(run, v, dt, t_control):
                break
        return self._result(run, t_start)

    def _observe(self, T: np.ndarray, need_image: bool) -> tuple[Frame, float]:
        """The frame at camera pose ``T``: rendered, or the ground-truth corners alone; and the seconds it took."""
        t0 = time.perf_counter()
        if need_image:
            frame = self.camera.render(T, self.rng)
        else:
            px, Z, vis, Tct = self.camera.ground_truth(T)
            frame = Frame(np.zeros((0, 0), np.uint8), px, Z, vis, Tct, T)
        return frame, time.perf_counter() - t0

    def _geometric_failure(self, frame: Frame) -> tuple[str, str] | None:
        """DIVERGED when the camera passed the target plane or retreated beyond ``retreat_factor`` x the desired
        depth (true depths)."""
        if np.any(frame.depths <= self.camera.options.near):
            return DIVERGED, "the camera passed the target plane"
        if float(np.mean(frame.depths)) > self.options.retreat_factor * float(np.mean(self.desired_Z)):
            return DIVERGED, f"the camera retreated beyond {self.options.retreat_factor:g}x the desired depth"
        return None

    def _features(self, run: _Run, det: Detection, Z: np.ndarray | None) -> tuple[np.ndarray | None, float, float]:
        """Normalised features, mean corner error (px) and squared feature error of a usable detection (a lost
        frame is counted otherwise: ``None, nan, nan``)."""
        if not (det.ok and Z is not None and np.all(Z > 0)):
            run.lost += 1
            return None, math.nan, math.nan
        run.lost = 0
        s = self.camera.intrinsics.normalized_from_pixels(det.corners)
        err = float(np.mean(np.linalg.norm(det.corners - self.desired_px, axis=1)))
        e = (s - self.desired_xy).ravel()
        run.last_err = err
        run.e0 = err if run.e0 is None else run.e0
        return s, err, float(e @ e)

    def _keep(self, run: _Run, k: int, frame: Frame, det: Detection) -> None:
        """Keep a half-size copy of every ``stride``-th rendered frame, at most ``keep_frames`` (the stride doubles
        when they are full)."""
        opt = self.options
        if opt.keep_frames and k % run.stride == 0 and frame.image.size:
            run.kept.append(KeptFrame(k, cv2.resize(frame.image, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA),
                                      det.corners.copy(), det.ref_points.copy(), det.image_points.copy()))
            if len(run.kept) > opt.keep_frames:
                run.kept = run.kept[::2]
                run.stride *= 2

    def _decide(self, run: _Run, s: np.ndarray, Z: np.ndarray, err: float,
                sumsq: float) -> tuple[np.ndarray, float] | None:
        """The stop rule (CONVERGED), divergence of the error (DIVERGED), else the IBVS twist and its computation
        time; ``None`` when the loop ends here."""
        opt = self.options
        value = err if opt.stop_kind == "error_px" else sumsq
        if value < opt.stop_value:
            run.end(CONVERGED, "")
            return None
        assert run.e0 is not None
        if err > max(opt.diverge_factor * run.e0, 100.0):
            run.end(DIVERGED, f"mean corner error grew to {err:.0f} px")
            return None
        t1 = time.perf_counter()
        v = self.ibvs.compute_control_law(s, Z)
        t_control = time.perf_counter() - t1
        if not np.all(np.isfinite(v)):
            run.end(DIVERGED, "non-finite velocity")
            return None
        sv = self.ibvs.singular_values
        run.log.condition.append(float(sv[0] / max(sv[-1], 1e-300)))
        return v, t_control

    def _actuate(self, run: _Run, v: np.ndarray, dt: float, t_control: float) -> bool:
        """Queue ``v``, apply the twist computed ``latency_frames`` periods earlier for ``dt``; whether the platform
        stopped the loop (joint limit, collision)."""
        logd = run.log
        run.pending.append(v)
        v_apply = run.pending.popleft()
        outcome = self.platform.apply(v_apply, dt)
        logd.control_s.append(t_control + getattr(self.platform, "map_s", 0.0))
        logd.v_cam.append(v_apply.copy())
        qd = getattr(self.platform, "qd_cmd", None)
        if qd is not None:
            logd.qd.append(np.asarray(qd, float).copy())
        run.iterations += 1
        if outcome is None:
            return False
        run.end(outcome, "a joint reached its limit" if outcome == JOINT_LIMIT else "the arm collided")
        return True

    def _result(self, run: _Run, t_start: float) -> ServoResult:
        """The result: status, final pose error, final configuration (or the free camera's pose in the target
        frame: xyz + rpy), log, kept frames and summary."""
        T_final = self.platform.camera_pose()
        pe = pose_distance(T_final, self.T_world_desired)
        if self.platform.q is not None:
            final = list(self.platform.q)
        else:
            T_rel = np.linalg.inv(self.camera.scene.target.top_face_matrix()) @ T_final
            final = [*T_rel[:3, 3], *rpy_from_matrix(T_rel)]
        res = ServoResult(run.status, run.message, run.iterations, run.last_err, pe, [float(x) for x in final],
                          time.perf_counter() - t_start, self.desired_px, run.log, run.kept)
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
            "reference": self.reference.source,
            "reference_error_px": self.reference.error_px,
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
    """The loop for a request: camera, perception, controller and platform, seeded from ``request.seed`` (the
    image noise, and OpenCV's own generator that RANSAC draws from: a seeded run is reproducible in any
    process, whatever ran before it)."""
    cv2.setRNGSeed(int(request.seed % 2**31))
    scene = request.scene
    camera = SoftwareCamera(request.intrinsics, scene, options=request.render)
    T_wt = request.T_world_target
    if request.robot is None:
        platform: Any = FreeCamera(T_wt @ request.T_target_start)
    else:
        if checker is None:
            from servoplan.robot.checking.factory import default_checker

            checker = default_checker(request.robot, scene)
        platform = ArmCamera(request.robot, request.start_q, checker)
    px, _, visible, _ = camera.ground_truth(platform.camera_pose())
    if not visible:
        raise InvalidRequest("the camera does not see all four target corners at the start", field="start")
    perception = Perception(camera, request.features, request.depth)
    options = ServoOptions(rate_hz=request.rate_hz, latency_frames=request.latency_frames,
                           stop_kind=request.stop_kind, stop_value=request.stop_value,
                           max_iterations=request.max_iterations, keep_frames=keep_frames)
    rng = np.random.default_rng(request.seed)
    return ServoLoop(platform, camera, perception, IBVS(request.ibvs), request.T_world_desired, options, rng,
                     reference=request.reference)


def run_servo(request: ServoRequest | dict[str, Any], events: Any = None,
              should_stop: Callable[[], bool] | None = None, keep_frames: int = 0) -> ServoResult:
    """Run IBVS for a request (or its JSON). Bad input raises ``InvalidRequest`` naming the field; every outcome
    of a valid request (including a lost target) is a ``ServoResult``."""
    req = request if isinstance(request, ServoRequest) else ServoRequest.from_json(request)
    loop = build_loop(req, keep_frames=keep_frames)
    return loop.run(events=events, should_stop=should_stop)
