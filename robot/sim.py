"""Kinematic simulation of an arm: joint-velocity commands integrated at a fixed rate under velocity,
acceleration and joint limits, time parameterisation of joint paths, and execution with collision reports.

Time parameterisation (``time_parameterize``): every straight joint-space segment between two waypoints gets its
own time-optimal rest-to-rest trapezoidal (or triangular) velocity profile, synchronised across joints (all joints
share one normalised profile ``s(t)``, so the motion stays exactly on the straight segment), and the arm stops at
every waypoint. Stopping costs some time against a blended (TOPP-style) profile, but the executed motion then lies
exactly on the segments the planner certified collision-free; no corner is ever cut. Segment durations are rounded
up to whole sim periods, which only slows a profile down (velocity scales by ≤ 1, acceleration by ≤ 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.model import RobotModel
from servoplan.robot.validation import as_vector

#: relative slack on the limit checks so that float round-off of an exactly feasible command is not flagged
_SLACK = 1e-9


class MotionChecker(Protocol):
    """What the sim needs of a collision checker (``robot.collision.CollisionChecker`` provides it)."""

    def is_valid(self, q: np.ndarray) -> bool:  # pragma: no cover - protocol
        """True if ``q`` is within limits and collision-free."""
        ...

    def check_motion(self, q0: np.ndarray, q1: np.ndarray, step: float = 0.01) -> bool:  # pragma: no cover
        """True if the straight segment q0 -> q1 is collision-free at ``step`` (max-norm, rad)."""
        ...


def _positive(value: Any, name: str, hi: float = 1e6) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvalidRequest(f"must be a finite number, got {value!r}", field=name)
    if not 0 < value <= hi:
        raise InvalidRequest(f"must be in (0, {hi:g}], got {value}", field=name)


@dataclass(frozen=True)
class SimOptions:
    """Settings of ``KinematicSim``.

    Attributes
    ----------
    dt : integration period in seconds, in (0, 1]. Default 0.004 (250 Hz).
    velocity_scale : fraction of ``robot.velocity_limit`` allowed, in (0, 1]. Default 1.0.
    acceleration_limit : per-joint acceleration limits (rad/s²), each in (0, 1e6]; None: ``velocity limit /
        acceleration_time`` per joint (after ``velocity_scale``). Default None.
    acceleration_time : seconds to reach full speed when ``acceleration_limit`` is None, in (0, 100].
        Default 0.4 s (HP20D: 8.6 rad/s² for S, 27 rad/s² for T).
    record : keep a log of every step (t, q, qd, commanded qd). Default True.
    """

    dt: float = 0.004
    velocity_scale: float = 1.0
    acceleration_limit: tuple[float, ...] | None = None
    acceleration_time: float = 0.4
    record: bool = True

    def __post_init__(self) -> None:
        _positive(self.dt, "dt", 1.0)
        _positive(self.velocity_scale, "velocity_scale", 1.0)
        _positive(self.acceleration_time, "acceleration_time", 100.0)
        if self.acceleration_limit is not None:
            vals = as_vector(self.acceleration_limit, None, "acceleration_limit")
            for i, v in enumerate(vals):
                _positive(float(v), f"acceleration_limit[{i}]")
            object.__setattr__(self, "acceleration_limit", tuple(float(v) for v in vals))
        if not isinstance(self.record, bool):
            raise InvalidRequest("must be true or false", field="record")


@dataclass(frozen=True)
class StepInfo:
    """What one ``step`` did.

    Attributes
    ----------
    t : sim time after the step (s).
    q, qd : state after the step, (nq,) rad and rad/s.
    joint_limit : a joint was stopped at its position limit in this step (the servo loop's ``JOINT_LIMIT``).
    limited_joints : indices of those joints.
    velocity_clipped : the command exceeded the velocity limit and was scaled down (direction kept).
    acceleration_clipped : the change of velocity exceeded ``amax · dt`` and was scaled down (direction kept).
    in_collision : the checker's verdict on ``q`` (None without a checker).
    """

    t: float
    q: np.ndarray
    qd: np.ndarray
    joint_limit: bool
    limited_joints: tuple[int, ...]
    velocity_clipped: bool
    acceleration_clipped: bool
    in_collision: bool | None = None


@dataclass(frozen=True)
class SimLog:
    """The recorded steps: ``t`` (n,), ``q`` (n, nq), ``qd`` (n, nq), ``qd_cmd`` (n, nq); row 0 is the state
    at construction or the last ``reset`` (its ``qd_cmd`` is zero)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qd_cmd: np.ndarray


@dataclass(frozen=True)
class Trajectory:
    """A time-parameterised joint path sampled on a grid.

    Attributes
    ----------
    t : (n,) sample times (s), ``t[0] = 0``, uniform spacing ``dt`` (every waypoint falls on a sample).
    q : (n, nq) positions (rad); ``q[waypoint_index[k]]`` equals waypoint ``k`` exactly.
    qd : (n, nq) velocities (rad/s), zero at every waypoint.
    waypoint_times : (m,) arrival time of each waypoint.
    waypoint_index : (m,) sample index of each waypoint.
    dt : sample spacing (s).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    waypoint_times: np.ndarray
    waypoint_index: np.ndarray
    dt: float

    @property
    def duration(self) -> float:
        """Total time (s)."""
        return float(self.t[-1])


@dataclass(frozen=True)
class Execution:
    """Result of ``KinematicSim.execute``.

    Attributes
    ----------
    t, q, qd : what was actually executed, sampled (n,), (n, nq), (n, nq); includes every waypoint arrival.
    trajectory : the reference ``Trajectory``.
    checked : a checker was given.
    collision_free : every sample valid and every straight joint segment between consecutive samples passed
        ``check_motion`` (None when unchecked).
    colliding_indices : sample indices ``i`` where sample ``i`` is invalid or the segment ``i-1 -> i`` is not.
    colliding_times : the sim times of those samples (s).
    joint_limit : a joint limit stopped the motion somewhere.
    completed : the sim reached the last waypoint (False when ``stop_on_collision`` cut it short).
    tracking_error : largest deviation (rad, max-norm) of the executed samples from a followed trajectory's
        (``follow``; 0 for ``execute``).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    trajectory: Trajectory
    checked: bool
    collision_free: bool | None
    colliding_indices: np.ndarray
    colliding_times: np.ndarray
    joint_limit: bool
    completed: bool
    tracking_error: float = 0.0

    @property
    def duration(self) -> float:
        """Executed time span (s)."""
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    @property
    def first_collision_time(self) -> float | None:
        """Sim time of the first colliding sample, or None."""
        return float(self.colliding_times[0]) if self.colliding_times.size else None

    def summary(self) -> dict[str, Any]:
        """A JSON-friendly summary (no arrays)."""
        return {
            "duration_s": self.duration,
            "samples": int(self.t.size),
            "collision_free": self.collision_free,
            "colliding_samples": int(self.colliding_indices.size),
            "first_collision_t": self.first_collision_time,
            "joint_limit": self.joint_limit,
            "completed": self.completed,
            "tracking_error": self.tracking_error,
        }


def _limits_vector(value: Any, nq: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(nq, float(arr))
    arr = as_vector(arr, nq, name)
    if np.any(arr <= 0):
        raise InvalidRequest("limits must be positive", field=name)
    return arr


def _as_path(path: Any, nq: int | None = None, field: str = "path") -> np.ndarray:
    try:
        arr = np.asarray(path, dtype=float)
    except (TypeError, ValueError):
        raise InvalidRequest("expected a list of joint vectors", field=field) from None
    if arr.ndim != 2 or arr.shape[0] < 1:
        raise InvalidRequest(f"expected a non-empty list of joint vectors, got shape {arr.shape}", field=field)
    if nq is not None and arr.shape[1] != nq:
        raise InvalidRequest(f"expected joint vectors of length {nq}, got {arr.shape[1]}", field=field)
    if not np.all(np.isfinite(arr)):
        raise InvalidRequest("values must be finite (no NaN or Inf)", field=field)
    return arr


def _segment_profile(delta: np.ndarray, vmax: np.ndarray, amax: np.ndarray) -> tuple[float, float, float]:
    """Rest-to-rest profile of the normalised coordinate s in [0, 1]: (duration, peak ṡ, s̈)."""
    mag = np.abs(delta)
    moving = mag > 0
    if not np.any(moving):
        return 0.0, 0.0, 0.0
    V = float(np.min(vmax[moving] / mag[moving]))
    A = float(np.min(amax[moving] / mag[moving]))
    if V * V / A < 1.0:  # trapezoid: accelerate to V, cruise, decelerate
        return 1.0 / V + V / A, V, A
    return 2.0 * math.sqrt(1.0 / A), math.sqrt(A), A  # triangle: peak speed sqrt(A) at s = 1/2


def _s_of_t(t: np.ndarray, T: float, V: float, A: float) -> tuple[np.ndarray, np.ndarray]:
    """Normalised position and speed of a trapezoid (duration T, peak V, acceleration A), time-stretched to T."""
    T0 = 1.0 / V + V / A if V * V / A < 1.0 else 2.0 * math.sqrt(1.0 / A)
    k = T0 / T  # <= 1: stretching slows the profile down
    tau = np.clip(t * k, 0.0, T0)
    ta = V / A
    s = np.where(
        tau < ta,
        0.5 * A * tau**2,
        np.where(tau <= T0 - ta, 0.5 * A * ta**2 + V * (tau - ta), 1.0 - 0.5 * A * (T0 - tau) ** 2),
    )
    sd = np.where(tau < ta, A * tau, np.where(tau <= T0 - ta, V, A * (T0 - tau))) * k
    return np.clip(s, 0.0, 1.0), sd


def time_parameterize(path: Any, vmax: Any, amax: Any, dt: float = 0.004) -> Trajectory:
    """Time-parameterise a joint path: per-segment synchronised trapezoidal profiles, stopping at every waypoint.

    Parameters
    ----------
    path : (m, nq) waypoints (rad); consecutive duplicates are allowed (zero-length segments take no time).
    vmax : per-joint (nq,) or scalar velocity limit (rad/s), > 0.
    amax : per-joint (nq,) or scalar acceleration limit (rad/s²), > 0.
    dt : sample spacing (s); segment durations are rounded up to whole multiples of it.

    Returns
    -------
    Trajectory whose velocities satisfy ``|qd_i| <= vmax_i`` and accelerations ``|qdd_i| <= amax_i`` everywhere,
    with ``qd = 0`` at every waypoint and the waypoints on the sample grid.
    """
    P = _as_path(path)
    nq = P.shape[1]
    v = _limits_vector(vmax, nq, "vmax")
    a = _limits_vector(amax, nq, "amax")
    _positive(dt, "dt", 1.0)
    ts: list[np.ndarray] = [np.zeros(1)]
    qs: list[np.ndarray] = [P[:1].copy()]
    qds: list[np.ndarray] = [np.zeros((1, nq))]
    wp_index = [0]
    n_total = 1
    for k in range(1, P.shape[0]):
        delta = P[k] - P[k - 1]
        T_min, V, A = _segment_profile(delta, v, a)
        if T_min == 0.0:
            wp_index.append(n_total - 1)
            continue
        steps = max(1, math.ceil(T_min / dt - 1e-9))
        T = steps * dt
        local = np.arange(1, steps + 1) * dt
        s, sd = _s_of_t(local, T, V, A)
        s[-1], sd[-1] = 1.0, 0.0
        t0 = (n_total - 1) * dt
        ts.append(t0 + local)
        qs.append(P[k - 1] + s[:, None] * delta)
        qds.append(sd[:, None] * delta)
        n_total += steps
        wp_index.append(n_total - 1)
    t = np.arange(n_total) * dt
    q = np.concatenate(qs)
    q[np.asarray(wp_index)] = P  # exact waypoints (no round-off)
    idx = np.asarray(wp_index, dtype=int)
    return Trajectory(t=t, q=q, qd=np.concatenate(qds), waypoint_times=t[idx], waypoint_index=idx, dt=float(dt))


class KinematicSim:
    """A kinematic arm: joint velocities in, positions out, at a fixed rate.

    Each ``step`` scales the commanded velocity into the velocity limits, limits the change of velocity to
    ``amax · dt`` (both by a common factor, so the direction of the command is kept), integrates
    ``q += qd · dt`` and stops any joint that would leave its position range at the limit (its velocity set to
    zero, ``joint_limit`` flagged); that stop is instantaneous, the one place where the acceleration limit is not
    honoured (a kinematic model of a hard stop). With a checker, each new ``q`` is also checked for collision
    (reported, not prevented).

    Parameters
    ----------
    robot : the arm (limits and velocity limits are read from it).
    q0 : (nq,) initial configuration within the limits.
    options : ``SimOptions``.
    checker : optional object with ``is_valid(q)`` and ``check_motion(q0, q1, step)``.
    """

    def __init__(
        self,
        robot: RobotModel,
        q0: Any,
        options: SimOptions | None = None,
        checker: MotionChecker | None = None,
    ) -> None:
        self.robot = robot
        self.options = options if options is not None else SimOptions()
        self.checker = checker
        nq = robot.nq
        self.lower = robot.lower
        self.upper = robot.upper
        self.vmax = robot.velocity_limit * self.options.velocity_scale
        if np.any(~np.isfinite(self.vmax) | (self.vmax <= 0)):
            raise InvalidRequest("robot has a non-positive or missing velocity limit", field="robot")
        if self.options.acceleration_limit is not None:
            if len(self.options.acceleration_limit) != nq:
                raise InvalidRequest(
                    f"expected {nq} values, got {len(self.options.acceleration_limit)}", field="acceleration_limit"
                )
            self.amax = np.asarray(self.options.acceleration_limit, dtype=float)
        else:
            self.amax = self.vmax / self.options.acceleration_time
        self._t_log: list[float] = []
        self._q_log: list[np.ndarray] = []
        self._qd_log: list[np.ndarray] = []
        self._cmd_log: list[np.ndarray] = []
        self.reset(q0)

    # ---- state -----------------------------------------------------------------------------------------------

    @property
    def dt(self) -> float:
        """Integration period (s)."""
        return self.options.dt

    @property
    def q(self) -> np.ndarray:
        """Current configuration (nq,) rad (a copy)."""
        return self._q.copy()

    @property
    def qd(self) -> np.ndarray:
        """Current joint velocity (nq,) rad/s (a copy)."""
        return self._qd.copy()

    @property
    def t(self) -> float:
        """Sim time (s)."""
        return self._t

    def reset(self, q0: Any, clear_log: bool = True) -> None:
        """Place the arm at rest at ``q0`` (within limits); time restarts at 0 when the log is cleared."""
        self._q = self.robot.validate_q(q0, "q0")
        self._qd = np.zeros(self.robot.nq)
        if clear_log:
            self._t = 0.0
            self._t_log, self._q_log, self._qd_log, self._cmd_log = [], [], [], []
        self._record(np.zeros(self.robot.nq))

    def _record(self, cmd: np.ndarray) -> None:
        if self.options.record:
            self._t_log.append(self._t)
            self._q_log.append(self._q.copy())
            self._qd_log.append(self._qd.copy())
            self._cmd_log.append(cmd.copy())

    @property
    def log(self) -> SimLog:
        """Every recorded step since the last reset (arrays; see ``SimLog``)."""
        nq = self.robot.nq
        if not self._t_log:
            empty = np.zeros((0, nq))
            return SimLog(np.zeros(0), empty, empty.copy(), empty.copy())
        return SimLog(
            np.asarray(self._t_log), np.asarray(self._q_log), np.asarray(self._qd_log), np.asarray(self._cmd_log)
        )

    # ---- stepping --------------------------------------------------------------------------------------------

    def step(self, qd_cmd: Any, dt: float | None = None) -> StepInfo:
        """Apply a joint-velocity command (nq,) rad/s for ``dt`` seconds (default ``options.dt``)."""
        cmd = as_vector(qd_cmd, self.robot.nq, "qd_cmd")
        h = self.options.dt if dt is None else dt
        _positive(h, "dt", 10.0)
        return self._advance(cmd, float(h), check=True)

    def _advance(self, cmd: np.ndarray, h: float, check: bool) -> StepInfo:
        # velocity limit: one common factor keeps the direction of the command
        ratio = float(np.max(np.abs(cmd) / self.vmax))
        vel_clipped = ratio > 1.0 + _SLACK
        target = cmd / ratio if vel_clipped else cmd
        # acceleration limit, again with a common factor
        dv = target - self._qd
        aratio = float(np.max(np.abs(dv) / (self.amax * h)))
        acc_clipped = aratio > 1.0 + _SLACK
        qd_new = self._qd + (dv / aratio if acc_clipped else dv)
        q_new = self._q + qd_new * h
        # joint limits: stop at the limit
        over = (q_new > self.upper) | (q_new < self.lower)
        limited: tuple[int, ...] = ()
        if np.any(over):
            limited = tuple(int(i) for i in np.nonzero(over)[0])
            q_new = np.clip(q_new, self.lower, self.upper)
            qd_new = np.where(over, 0.0, qd_new)
        self._q, self._qd = q_new, qd_new
        self._t += h
        self._record(cmd)
        in_collision = None
        if check and self.checker is not None:
            in_collision = not bool(self.checker.is_valid(self._q.copy()))
        return StepInfo(
            t=self._t,
            q=self._q.copy(),
            qd=self._qd.copy(),
            joint_limit=bool(limited),
            limited_joints=limited,
            velocity_clipped=vel_clipped,
            acceleration_clipped=acc_clipped,
            in_collision=in_collision,
        )

    def hold(self, duration: float) -> StepInfo:
        """Command zero velocity for ``duration`` seconds (the arm brakes within its acceleration limits)."""
        if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not 0 < duration < math.inf:
            raise InvalidRequest(f"must be a positive number of seconds, got {duration!r}", field="duration")
        n = max(1, math.ceil(duration / self.options.dt - 1e-9))
        zero = np.zeros(self.robot.nq)
        info = self.step(zero)
        for _ in range(n - 1):
            info = self.step(zero)
        return info

    # ---- paths -----------------------------------------------------------------------------------------------

    def time_parameterize(self, path: Any) -> Trajectory:
        """``time_parameterize`` with this sim's velocity and acceleration limits and period."""
        return time_parameterize(_as_path(path, self.robot.nq), self.vmax, self.amax, self.options.dt)

    def execute(
        self,
        path: Any,
        checker: MotionChecker | None = None,
        sample_dt: float | None = None,
        motion_step: float = 0.01,
        stop_on_collision: bool = False,
    ) -> Execution:
        """Run a joint path through the sim and check what was executed.

        The path is time-parameterised with the sim's limits (``time_parameterize``), then tracked step by step
        with the velocity command ``(q_ref(t + dt) - q) / dt``; the reference satisfies the limits, so the sim
        follows it exactly. Samples are recorded every ``sample_dt`` seconds (rounded to whole steps; default
        every step) and at every waypoint arrival. With a checker (``checker`` or the sim's own), every sample is
        checked with ``is_valid`` and every straight joint segment between consecutive samples with
        ``check_motion(.., motion_step)``.

        Parameters
        ----------
        path : (m, nq) waypoints within the limits; ``path[0]`` must equal the current configuration (within
            1e-6 rad). A moving arm is first braked to rest (``hold``) and must still be at ``path[0]`` then.
        checker : collision checker for this execution (default: the sim's).
        sample_dt : recording/check period (s), >= dt.
        motion_step : max-norm step (rad) of the segment checks. Default 0.01.
        stop_on_collision : halt at the first colliding sample (the arm then brakes with ``hold``).
        """
        P = _as_path(path, self.robot.nq)
        if float(np.max(np.abs(P[0] - self._q))) > 1e-6:
            raise InvalidRequest("the path must start at the sim's current configuration", field="path[0]")
        for k, qk in enumerate(P):
            self.robot.validate_q(qk, f"path[{k}]")
        _positive(motion_step, "motion_step", 10.0)
        every = 1
        if sample_dt is not None:
            _positive(sample_dt, "sample_dt", 1e6)
            every = max(1, round(sample_dt / self.options.dt))
        chk = checker if checker is not None else self.checker
        if self._qd.any():
            self.hold(float(np.max(np.abs(self._qd) / self.amax)) + self.options.dt)
            if float(np.max(np.abs(P[0] - self._q))) > 1e-6:
                raise InvalidRequest("the arm was moving and stopped away from path[0]", field="path[0]")
        traj = self.time_parameterize(np.vstack([self._q[None, :], P[1:]]) if P.shape[0] > 1 else P)
        arrivals = set(int(i) for i in traj.waypoint_index)
        h = traj.dt
        t_rec = [self._t]
        q_rec = [self._q.copy()]
        qd_rec = [self._qd.copy()]
        bad: list[int] = []
        if chk is not None and not bool(chk.is_valid(self._q.copy())):
            bad.append(0)
        joint_limit = False
        completed = True
        for i in range(1, traj.t.size):
            cmd = (traj.q[i] - self._q) / h
            info = self._advance(cmd, h, check=False)  # checks run on the recorded samples below
            joint_limit |= info.joint_limit
            if i % every == 0 or i in arrivals or i == traj.t.size - 1:
                if chk is not None:
                    ok = bool(chk.is_valid(info.q)) and bool(chk.check_motion(q_rec[-1], info.q, motion_step))
                    if not ok:
                        bad.append(len(t_rec))
                t_rec.append(info.t)
                q_rec.append(info.q)
                qd_rec.append(info.qd)
                if bad and stop_on_collision:
                    completed = i == traj.t.size - 1
                    break
        if not completed:
            self.hold(float(np.max(np.abs(self._qd) / self.amax)) + h)
        t_arr = np.asarray(t_rec)
        idx = np.asarray(bad, dtype=int)
        return Execution(
            t=t_arr,
            q=np.asarray(q_rec),
            qd=np.asarray(qd_rec),
            trajectory=traj,
            checked=chk is not None,
            collision_free=None if chk is None else not bad,
            colliding_indices=idx,
            colliding_times=t_arr[idx] if idx.size else np.zeros(0),
            joint_limit=joint_limit,
            completed=completed,
        )


    def follow(
        self,
        t: Any,
        q: Any,
        checker: MotionChecker | None = None,
        motion_step: float = 0.01,
        stop_on_collision: bool = False,
    ) -> Execution:
        """Follow a timed trajectory (samples ``q`` (n, nq) at uniform times ``t`` (n,) from 0) at its rate.

        Each sample period ``h = t[1] - t[0]`` is one sim step commanded with ``(q[i] - q) / h``, so the sim
        runs at the trajectory's rate (not ``options.dt``); a trajectory within the sim's velocity and
        acceleration limits is followed exactly (``Execution.tracking_error`` is the largest deviation, rad).
        With a checker (``checker`` or the sim's own) every sample is checked with ``is_valid`` and the straight
        motion from the previous sample with ``check_motion(.., motion_step)``.

        Parameters
        ----------
        t : (n,) sample times (s), ``t[0] = 0``, uniformly spaced.
        q : (n, nq) positions; ``q[0]`` must equal the current configuration (within 1e-6 rad), the arm at rest.
        checker, motion_step, stop_on_collision : as in ``execute``.
        """
        T = np.asarray(t, dtype=float).reshape(-1)
        Q = _as_path(q, self.robot.nq, "q")
        if T.size != Q.shape[0] or T.size < 1 or not np.all(np.isfinite(T)):
            raise InvalidRequest(f"expected {Q.shape[0]} finite times, got {T.size}", field="t")
        if abs(T[0]) > 1e-12:
            raise InvalidRequest("the trajectory must start at t = 0", field="t[0]")
        h = float(T[1] - T[0]) if T.size > 1 else self.options.dt
        if T.size > 1 and (h <= 0 or not np.allclose(np.diff(T), h, rtol=0, atol=1e-9)):
            raise InvalidRequest("the sample times must be uniformly spaced and increasing", field="t")
        if float(np.max(np.abs(Q[0] - self._q))) > 1e-6:
            raise InvalidRequest("the trajectory must start at the sim's current configuration", field="q[0]")
        if self._qd.any():
            raise InvalidRequest("the arm must be at rest to follow a trajectory", field="q[0]")
        _positive(motion_step, "motion_step", 10.0)
        chk = checker if checker is not None else self.checker
        t_rec, q_rec, qd_rec = [self._t], [self._q.copy()], [self._qd.copy()]
        bad: list[int] = []
        if chk is not None and not bool(chk.is_valid(self._q.copy())):
            bad.append(0)
        joint_limit, completed, err = False, True, 0.0
        for i in range(1, T.size):
            info = self._advance((Q[i] - self._q) / h, h, check=False)
            joint_limit |= info.joint_limit
            err = max(err, float(np.max(np.abs(info.q - Q[i]))))
            if chk is not None and not (bool(chk.is_valid(info.q)) and bool(chk.check_motion(q_rec[-1], info.q,
                                                                                                motion_step))):
                bad.append(len(t_rec))
            t_rec.append(info.t)
            q_rec.append(info.q)
            qd_rec.append(info.qd)
            if bad and stop_on_collision:
                completed = i == T.size - 1
                break
        if completed:
            # the trajectory ends at rest: the step's velocity is the mean over the last period, the reference's
            # velocity at its last sample is zero
            self._qd = np.zeros(self.robot.nq)
        else:
            self.hold(float(np.max(np.abs(self._qd) / self.amax)) + h)
        t_arr = np.asarray(t_rec)
        idx = np.asarray(bad, dtype=int)
        ends = np.array([0, T.size - 1])
        ref = Trajectory(t=T.copy(), q=Q.copy(), qd=np.gradient(Q, h, axis=0) if T.size > 1 else np.zeros_like(Q),
                         waypoint_times=T[ends], waypoint_index=ends, dt=h)
        return Execution(t=t_arr, q=np.asarray(q_rec), qd=np.asarray(qd_rec), trajectory=ref,
                         checked=chk is not None, collision_free=None if chk is None else not bad,
                         colliding_indices=idx, colliding_times=t_arr[idx] if idx.size else np.zeros(0),
                         joint_limit=joint_limit, completed=completed, tracking_error=err)


__all__ = [
    "Execution",
    "KinematicSim",
    "MotionChecker",
    "SimLog",
    "SimOptions",
    "StepInfo",
    "Trajectory",
    "time_parameterize",
]
