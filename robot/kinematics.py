"""Kinematics on Pinocchio: forward kinematics, frame Jacobians, DLS inverse kinematics, view poses, twist mapping.

Conventions: poses are 4x4 homogeneous transforms ``T_world_frame`` (world = the robot's ``base_link``); twists
and Jacobian rows are ordered ``[v; ω]`` (linear, then angular) as in Pinocchio. ``reference`` follows Pinocchio's
``ReferenceFrame``: ``"local"`` expresses the twist in the frame itself, ``"world"`` gives the spatial twist in
world coordinates (``v`` is the velocity of the point at the world origin), ``"local_world_aligned"`` gives the
frame origin's velocity in world axes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.model import RobotModel
from servoplan.robot.scene import TargetBox
from servoplan.robot.validation import as_vector

_REFERENCES = {
    "world": pin.ReferenceFrame.WORLD,
    "local": pin.ReferenceFrame.LOCAL,
    "local_world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
}

#: optical frame of a camera looking along -z of the target frame: x_c = x_t, y_c = -y_t, z_c = -z_t
_R_TARGET_OPTICAL = np.diag([1.0, -1.0, -1.0])


# --------------------------------------------------------------------------------------------------------------
# SE(3) helpers
# --------------------------------------------------------------------------------------------------------------


def _as_transform(T: Any, field: str = "T") -> np.ndarray:
    arr = np.asarray(T, dtype=float)
    if arr.shape != (4, 4):
        raise InvalidRequest(f"expected a 4x4 transform, got shape {arr.shape}", field=field)
    if not np.all(np.isfinite(arr)):
        raise InvalidRequest("values must be finite (no NaN or Inf)", field=field)
    R = arr[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise InvalidRequest("rotation part is not a rotation matrix", field=field)
    return arr


def _se3(T: np.ndarray) -> pin.SE3:
    return pin.SE3(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def se3_exp(xi: Any) -> np.ndarray:
    """The exponential map of a twist ``xi = [v; ω]`` (6,) as a 4x4 transform (``pin.exp6``)."""
    v = as_vector(xi, 6, "xi")
    return np.asarray(pin.exp6(pin.Motion(v)).homogeneous)


def se3_log(T: Any) -> np.ndarray:
    """The logarithm of a 4x4 transform as a twist ``[v; ω]`` (6,), ``|ω| <= π`` (``pin.log6``)."""
    return np.asarray(pin.log6(_se3(_as_transform(T))).vector)


def se3_inverse(T: Any) -> np.ndarray:
    """The inverse of a 4x4 rigid transform."""
    T = np.asarray(T, dtype=float)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def pose_error(T_a: Any, T_b: Any) -> tuple[float, float]:
    """Distance between two poses: (translation in m, rotation angle in degrees) of ``T_a^-1 T_b``."""
    A = _as_transform(T_a, "T_a")
    B = _as_transform(T_b, "T_b")
    trans = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    R = A[:3, :3].T @ B[:3, :3]
    cos = float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    return trans, math.degrees(math.acos(cos))


# --------------------------------------------------------------------------------------------------------------
# FK and Jacobians
# --------------------------------------------------------------------------------------------------------------


def _frame(robot: RobotModel, frame: str | None) -> int:
    return robot.frame_id(frame if frame is not None else robot.tool_frame)


def fk(robot: RobotModel, q: Any, frame: str | None = None, data: pin.Data | None = None) -> np.ndarray:
    """World pose of ``frame`` (default: the tool frame) at configuration ``q``.

    Parameters
    ----------
    robot : the arm.
    q : array-like, shape (nq,), rad. Limits are not enforced (FK is defined everywhere).
    frame : frame name, e.g. ``"tool0"`` or ``"camera_optical"``.
    data : optional ``pin.Data`` of ``robot.model`` to reuse (saves ~20 µs per call in loops).

    Returns
    -------
    (4, 4) transform ``T_world_frame``.
    """
    fid = _frame(robot, frame)
    qv = robot.validate_q(q, "q", check_limits=False)
    data = data if data is not None else robot.model.createData()
    pin.forwardKinematics(robot.model, data, qv)
    return np.asarray(pin.updateFramePlacement(robot.model, data, fid).homogeneous)


def frame_positions(robot: RobotModel, Q: np.ndarray, frame: str | None = None) -> np.ndarray:
    """World positions (n, 3) of ``frame`` (default: the tool frame) at the configurations ``Q`` (n, nq), rad.

    For a chain of one-DoF revolute/prismatic joints (every arm here) all rows at once: each joint's
    placement then its motion (Rodrigues' rotation, or a translation) applied to the n rotations stacked as one
    (3n, 3) array, ~1.5 us per configuration here; any other joint: ``fk`` in a tight loop (one ``pin.Data``,
    ~3 us). ``Q`` must be a finite float array of the right width (no per-row validation).
    """
    Q = np.asarray(Q, dtype=float).reshape(-1, robot.nq)
    fid = _frame(robot, frame)
    model = robot.model
    chain = _serial_chain(model, int(model.frames[fid].parentJoint))
    if chain is None:
        data = model.createData()
        out = np.empty((Q.shape[0], 3))
        for i, q in enumerate(Q):
            pin.forwardKinematics(model, data, q)
            out[i] = pin.updateFramePlacement(model, data, fid).translation
        return out
    n = Q.shape[0]
    R = np.broadcast_to(np.eye(3), (n, 3, 3)).reshape(3 * n, 3)  # the n rotations stacked: 2-D products only
    p = np.zeros((n, 3))
    for j, kind, axis in chain:
        M = model.jointPlacements[j]
        p = p + (R @ M.translation).reshape(n, 3)
        R = R @ M.rotation
        x = Q[:, int(model.idx_qs[j])]
        if kind == "P":
            p = p + (R @ axis).reshape(n, 3) * x[:, None]
            continue
        K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
        # Rodrigues: R rot(x) = R + sin(x) R K + (1 - cos(x)) R K^2
        s3 = np.repeat(np.sin(x), 3)[:, None]
        c3 = np.repeat(1.0 - np.cos(x), 3)[:, None]
        R = R + s3 * (R @ K) + c3 * (R @ (K @ K))
    return p + (R @ model.frames[fid].placement.translation).reshape(n, 3)


def _serial_chain(model: pin.Model, joint: int) -> list[tuple[int, str, np.ndarray]] | None:
    """(joint id, 'R' | 'P', unit axis) from the root down to ``joint``, or ``None`` if a joint on the way is not
    one-DoF revolute/prismatic."""
    from servoplan.robot.checking.proxy import _joint_axis

    out = []
    j = joint
    while j > 0:
        ax = _joint_axis(model.joints[j])
        if ax is None:
            return None
        out.append((j, ax[0], ax[1]))
        j = int(model.parents[j])
    return out[::-1]


def frame_jacobian(
    robot: RobotModel,
    q: Any,
    frame: str | None = None,
    reference: str = "world",
    data: pin.Data | None = None,
) -> np.ndarray:
    """The frame Jacobian ``J`` (6, nq) with ``[v; ω] = J q̇``, rows linear then angular (Pinocchio's convention).

    ``reference`` is ``"world"`` (spatial twist in world axes, ``v`` at the world origin), ``"local"`` (twist in
    the frame's own axes) or ``"local_world_aligned"`` (frame-origin velocity and ω in world axes).
    """
    if reference not in _REFERENCES:
        raise InvalidRequest(f"unknown reference '{reference}' (one of {', '.join(_REFERENCES)})", field="reference")
    fid = _frame(robot, frame)
    qv = robot.validate_q(q, "q", check_limits=False)
    data = data if data is not None else robot.model.createData()
    return np.asarray(pin.computeFrameJacobian(robot.model, data, qv, fid, _REFERENCES[reference])).copy()


# --------------------------------------------------------------------------------------------------------------
# Inverse kinematics
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IKOptions:
    """Settings of the damped-least-squares IK.

    Attributes
    ----------
    tolerance : norm of the SE(3) log error ``log6(T(q)^-1 T_target)`` (m and rad mixed) that counts as solved,
        in (0, 1]. Default 1e-5.
    max_iterations : Gauss-Newton/DLS iterations per attempt, in [1, 100000]. Default 100.
    damping : λ² added to ``J Jᵀ`` (DLS), in [0, 1]. Default 1e-6 (near-Newton steps; the step limit keeps
        them bounded near singularities).
    restarts : random restarts after the first attempt, in [0, 10000]. Default 40.
    step_limit : largest joint change per iteration (max-norm, rad), in (0, 10]. Default 0.5.
    stall_iterations : an attempt is abandoned when its error has not dropped by 1 % for this many iterations,
        in [1, 100000]. Default 15.
    time_limit : wall-clock budget of one ``ik`` call in seconds (None: unlimited), > 0. Default None.
    """

    tolerance: float = 1e-5
    max_iterations: int = 100
    damping: float = 1e-6
    restarts: int = 40
    step_limit: float = 0.5
    stall_iterations: int = 15
    time_limit: float | None = None

    def __post_init__(self) -> None:
        def num(name: str, lo: float, hi: float, lo_open: bool = False, integer: bool = False) -> None:
            v = getattr(self, name)
            ok_type = isinstance(v, int) if integer else isinstance(v, (int, float))
            if isinstance(v, bool) or not ok_type or not math.isfinite(v):
                raise InvalidRequest(f"must be a finite {'integer' if integer else 'number'}", field=name)
            if (v <= lo if lo_open else v < lo) or v > hi:
                raise InvalidRequest(f"must be in {'(' if lo_open else '['}{lo}, {hi}], got {v}", field=name)

        num("tolerance", 0.0, 1.0, lo_open=True)
        num("max_iterations", 1, 100_000, integer=True)
        num("damping", 0.0, 1.0)
        num("restarts", 0, 10_000, integer=True)
        num("step_limit", 0.0, 10.0, lo_open=True)
        num("stall_iterations", 1, 100_000, integer=True)
        if self.time_limit is not None:
            num("time_limit", 0.0, 1e6, lo_open=True)


@dataclass(frozen=True)
class IKResult:
    """Outcome of ``ik``.

    Attributes
    ----------
    success : a configuration within the limits reached the tolerance and passed ``is_valid``.
    q : (nq,) the solution, or the best configuration found (smallest residual among accepted ones).
    residual : norm of the SE(3) log error at ``q`` (m and rad).
    iterations : DLS iterations spent over all attempts.
    restarts : attempts started after the first one.
    rejected : converged configurations that ``is_valid`` rejected.
    time_s : wall-clock time of the call.
    """

    success: bool
    q: np.ndarray
    residual: float
    iterations: int
    restarts: int
    rejected: int = 0
    time_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        """JSON form (lists and floats)."""
        return {
            "success": self.success,
            "q": [float(v) for v in self.q],
            "residual": float(self.residual),
            "iterations": int(self.iterations),
            "restarts": int(self.restarts),
            "rejected": int(self.rejected),
            "time_s": float(self.time_s),
        }


def _revolute_mask(robot: RobotModel) -> np.ndarray:
    """Which configuration entries are revolute (may be shifted by 2π to enter their limits)."""
    mask = np.zeros(robot.nq, dtype=bool)
    for j in list(robot.model.joints)[1:]:
        short = j.shortname()
        mask[j.idx_q] = "Revolute" in short or short.startswith("JointModelR")
    return mask


def _into_limits(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, revolute: np.ndarray) -> np.ndarray:
    """Shift revolute entries by multiples of 2π towards the limits, then clamp."""
    q = q.copy()
    two_pi = 2.0 * math.pi
    for i in np.nonzero(revolute & ((q < lower) | (q > upper)))[0]:
        if q[i] > upper[i]:
            shifted = q[i] - two_pi * math.ceil((q[i] - upper[i]) / two_pi)
        else:
            shifted = q[i] + two_pi * math.ceil((lower[i] - q[i]) / two_pi)
        if lower[i] <= shifted <= upper[i]:
            q[i] = shifted
    return np.clip(q, lower, upper)


class _DampedLeastSquares:
    """One IK problem's fixed parts (model data, limits, target) and its descent from a seed (see ``ik``)."""

    def __init__(self, robot: RobotModel, fid: int, target: np.ndarray, opts: IKOptions) -> None:
        self.model = robot.model
        self.data = self.model.createData()
        self.fid = fid
        self.opts = opts
        self.lower, self.upper = robot.lower, robot.upper
        finite = np.isfinite(self.lower) & np.isfinite(self.upper)
        #: where restarts are drawn (unbounded joints over one turn)
        self.lo_s = np.where(finite, self.lower, -math.pi)
        self.hi_s = np.where(finite, self.upper, math.pi)
        self.revolute = _revolute_mask(robot)
        self.oMd = _se3(target)
        self.eye6 = np.eye(6)

    def error(self, q: np.ndarray) -> tuple[pin.SE3, np.ndarray]:
        """The frame's pose error at ``q``: ``iMd = T(q)^-1 T_target`` and ``e = log6(iMd)`` (local frame)."""
        pin.forwardKinematics(self.model, self.data, q)
        oMf = pin.updateFramePlacement(self.model, self.data, self.fid)
        iMd = oMf.actInv(self.oMd)
        return iMd, pin.log6(iMd).vector

    def step(self, q: np.ndarray, iMd: pin.SE3, err: np.ndarray) -> np.ndarray:
        """One damped least-squares step scaled to ``step_limit`` (max-norm), projected into the limits."""
        opts = self.opts
        J = pin.computeFrameJacobian(self.model, self.data, q, self.fid, pin.ReferenceFrame.LOCAL)
        Je = -pin.Jlog6(iMd.inverse()) @ J
        dq = -Je.T @ np.linalg.solve(Je @ Je.T + opts.damping * self.eye6, err)
        peak = float(np.max(np.abs(dq)))
        if peak > opts.step_limit:
            dq *= opts.step_limit / peak
        return _into_limits(q + dq, self.lower, self.upper, self.revolute)

    def descend(self, q: np.ndarray) -> tuple[np.ndarray, float, int]:
        """Iterate from ``q`` until converged (``tolerance``), stalled (``stall_iterations`` without a 1 % gain)
        or ``max_iterations``; returns the last iterate, its error norm and the steps taken."""
        opts = self.opts
        stall_ref = math.inf
        stall_count = 0
        err_norm = math.inf
        steps = 0
        for _ in range(opts.max_iterations):
            iMd, err = self.error(q)
            err_norm = float(np.linalg.norm(err))
            if err_norm < opts.tolerance:
                break
            steps += 1
            if err_norm < 0.99 * stall_ref:
                stall_ref = err_norm
                stall_count = 0
            else:
                stall_count += 1
                if stall_count >= opts.stall_iterations:
                    break
            q = self.step(q, iMd, err)
        return q, err_norm, steps


def ik(
    robot: RobotModel,
    target_T: Any,
    frame: str | None = None,
    q0: Any = None,
    rng: np.random.Generator | None = None,
    is_valid: Callable[[np.ndarray], bool] | None = None,
    options: IKOptions | None = None,
) -> IKResult:
    """Inverse kinematics: a configuration that puts ``frame`` at ``target_T``.

    Damped least squares on the SE(3) log error ``e = log6(T(q)^-1 T_target)`` (local frame), linearised with
    ``J_e = -Jlog6 · J_local``, step ``Δq = -J_eᵀ (J_e J_eᵀ + λ² I)^-1 e`` scaled to ``step_limit`` (max-norm).
    Joint limits are enforced by projection after every step: revolute joints are first shifted by 2π when that
    brings them inside, then everything is clamped. An attempt that stalls or runs out of iterations is restarted
    from a uniform random configuration drawn from ``rng``. A converged configuration is accepted only if
    ``is_valid(q)`` is true (pass a collision checker's ``is_valid`` to reject colliding solutions); otherwise
    the search restarts.

    Parameters
    ----------
    robot : the arm.
    target_T : (4, 4) target pose of ``frame`` in the world (``base_link``).
    frame : frame to place (default: the tool frame).
    q0 : (nq,) seed of the first attempt (default: the joint-range centre clipped to the limits, i.e. zero for
        symmetric limits). Clipped into the limits.
    rng : random generator for the restarts (default: ``np.random.default_rng(0)``, so calls are repeatable).
    is_valid : predicate on a converged configuration; rejected ones are never returned as a success.
    options : ``IKOptions``.

    Returns
    -------
    IKResult. On failure ``success`` is False and ``q`` is the best non-converged configuration that
    ``is_valid`` accepted (without ``is_valid``: the best or last iterate; if none was accepted: the seed).
    """
    t_start = time.perf_counter()
    opts = options if options is not None else IKOptions()
    target = _as_transform(target_T, "target_T")
    solver = _DampedLeastSquares(robot, _frame(robot, frame), target, opts)
    rng = rng if rng is not None else np.random.default_rng(0)
    lower, upper = robot.lower, robot.upper
    q_init = np.clip(np.zeros(robot.nq) if q0 is None else as_vector(q0, robot.nq, "q0"), lower, upper)

    total_iters = 0
    rejected = 0
    best_q: np.ndarray | None = None
    best_err = math.inf
    last_q = q_init
    attempt = 0
    for attempt in range(opts.restarts + 1):  # noqa: B007 - attempt is read after the loop
        if opts.time_limit is not None and attempt > 0 and time.perf_counter() - t_start > opts.time_limit:
            break
        q = q_init.copy() if attempt == 0 else rng.uniform(solver.lo_s, solver.hi_s)
        q, err_norm, steps = solver.descend(q)
        total_iters += steps
        last_q = q
        if err_norm < opts.tolerance:
            if is_valid is not None and not bool(is_valid(q.copy())):
                rejected += 1
                continue
            return IKResult(True, q.copy(), err_norm, total_iters, attempt, rejected, time.perf_counter() - t_start)
        if err_norm < best_err and (is_valid is None or bool(is_valid(q.copy()))):
            best_err, best_q = err_norm, q.copy()
    # never hand back a configuration that is_valid rejected: without an accepted one, return the seed
    q_out = best_q if best_q is not None else (last_q if is_valid is None else q_init)
    if best_q is None:
        best_err = float(np.linalg.norm(solver.error(q_out)[1]))
    return IKResult(False, q_out.copy(), best_err, total_iters, attempt, rejected, time.perf_counter() - t_start)


# --------------------------------------------------------------------------------------------------------------
# Camera helpers
# --------------------------------------------------------------------------------------------------------------


def view_pose(target: TargetBox, height: float) -> np.ndarray:
    """World pose of a camera optical frame looking straight down at the target's top-face centre.

    The optical frame (z forward, x right, y down in the image) sits ``height`` metres above the top-face centre
    along the face normal; optical z = -target z, optical x = target x (the box's x), optical y = -target y.

    Returns
    -------
    (4, 4) ``T_world_camera``.
    """
    if isinstance(height, bool) or not isinstance(height, (int, float)) or not math.isfinite(height) or height <= 0:
        raise InvalidRequest(f"must be a positive number of metres, got {height!r}", field="height")
    T_t = target.top_face_matrix()
    T = np.eye(4)
    T[:3, :3] = T_t[:3, :3] @ _R_TARGET_OPTICAL
    T[:3, 3] = T_t[:3, 3] + float(height) * T_t[:3, 2]
    return T


def damped_pinv(J: np.ndarray, damping: float = 1e-3, singular_threshold: float = 0.05) -> np.ndarray:
    """Pseudo-inverse with variable damping that only acts near singularities.

    With the SVD ``J = U S Vᵀ`` and the smallest singular value ``σ_min``, the damping is
    ``λ² = damping · (1 - (σ_min / ε)²)`` when ``σ_min < ε = singular_threshold`` and 0 otherwise
    (Maciejewski & Klein's variable-damping DLS); the inverse is ``V diag(σ / (σ² + λ²)) Uᵀ``.
    Away from singularities this is the exact Moore–Penrose pseudo-inverse.
    """
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    smin = float(s[-1]) if s.size else 0.0
    lam2 = damping * (1.0 - (smin / singular_threshold) ** 2) if smin < singular_threshold else 0.0
    denom = s**2 + lam2
    inv = np.divide(s, denom, out=np.zeros_like(s), where=denom > 1e-300)
    return (Vt.T * inv) @ U.T


def camera_twist_to_joint_velocity(
    robot: RobotModel,
    q: Any,
    v_cam: Any,
    damping: float = 1e-3,
    frame: str | None = None,
    singular_threshold: float = 0.05,
) -> np.ndarray:
    """Joint velocities (nq,) rad/s that realise a camera twist ``v_cam = [v; ω]`` (6,) expressed in the camera frame.

    Uses the LOCAL frame Jacobian of ``frame`` (default: the robot's camera frame, else its tool frame) and
    ``damped_pinv``: exact ``J⁺ v`` away from singularities (``σ_min >= singular_threshold``), damped with
    ``λ² <= damping`` near them.
    """
    if isinstance(damping, bool) or not isinstance(damping, (int, float)) or not (0 <= damping < math.inf):
        raise InvalidRequest(f"must be a non-negative number, got {damping!r}", field="damping")
    if not (isinstance(singular_threshold, (int, float)) and 0 < singular_threshold < math.inf):
        raise InvalidRequest("must be a positive number", field="singular_threshold")
    v = as_vector(v_cam, 6, "v_cam")
    name = frame if frame is not None else (robot.camera_frame or robot.tool_frame)
    J = frame_jacobian(robot, q, name, reference="local")
    return damped_pinv(J, float(damping), float(singular_threshold)) @ v
