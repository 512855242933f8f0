"""Timed trajectories: time parameterisation of a certified joint path under velocity and acceleration limits.

A path of straight joint-space segments is turned into samples ``t, q, qd, qdd`` at a requested rate:

1. **Geometry.** Every interior corner gets a circular blend (in joint space, L2) that stays within
   ``deviation`` (rad, L2) of the corner and uses at most half of each adjacent segment, as in Kunz & Stilman's
   time-optimal path following (MoveIt's TOTG). A corner is a *stop* instead (the arm comes to rest exactly at
   the waypoint) when ``stop_at_waypoints`` is set, when the path reverses there, or when its blend failed the
   certification below. The path between two stops is parameterised by arc length.
2. **Timing.** Each piece between stops is timed rest-to-rest by TOPP-RA (``toppra``, reachability analysis
   over a grid of path positions, constant path acceleration between grid points) under the per-joint
   velocity and acceleration limits. TOPP-RA is chosen over Ruckig because the motion must follow a given
   geometric path (the certified segments and bounded blends around their corners) and TOPP-RA is
   time-optimal *along a path*; Ruckig plans each joint's jerk-limited profile between states and would leave
   the segments everywhere (its intermediate waypoints are in its commercial version only). The limits are
   enforced at the grid points with a 0.5 % margin; the samples are then checked and, if needed, the time axis
   is stretched (which divides velocities by the factor and accelerations by its square) so that
   ``|qd| <= v_max`` and ``|qdd| <= a_max`` hold at every sample. Each piece's duration is rounded up to a whole
   number of periods (stretching again), so samples fall on ``k / rate_hz`` and every stop is a sample.
3. **Certification.** A blend leaves the certified segments, so the trajectory is checked with the collision
   checker: every sample ``is_valid`` and the straight motion between consecutive samples ``check_motion`` at
   ``certify_step`` (0.01 rad max-norm). A blend near a failing sample is shrunk (deviation / 4, twice), then
   replaced by a stop; with every corner a stop the motion lies on the planner's certified segments
   (the segment-following fallback). ``fallback_reason`` says which blends were dropped and why.

Limits: the robot's velocity limits (URDF) unless ``limits.velocity``; acceleration limits from
``limits.acceleration`` or, as the URDFs carry none, ``v_max / DEFAULT_ACCELERATION_TIME`` per joint (0.4 s to
full speed, the same default as ``robot.sim.SimOptions``).
"""

from __future__ import annotations

import csv
import io
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.contract.errors import InvalidRequest

log = logging.getLogger(__name__)

#: seconds to reach full speed: the default acceleration limit is ``v_max / DEFAULT_ACCELERATION_TIME``
DEFAULT_ACCELERATION_TIME = 0.4
#: max-norm step (rad) of the certification between consecutive samples
CERTIFY_STEP = 0.01
#: largest distance (rad, L2 in joint space) of a blend from its corner
BLEND_DEVIATION = 0.5
#: a failing blend's deviation is divided by this, up to ``BLEND_SHRINKS`` times, before its corner becomes a stop
BLEND_SHRINK = 4.0
BLEND_SHRINKS = 2
#: TOPP-RA works with limits scaled by this (the samples are checked against the full limits)
LIMIT_MARGIN = 0.995
#: turning angles (rad) below this are straight; above ``pi - this`` the path reverses (a stop)
_STRAIGHT = 1e-6


def robot_limits(robot: Any, velocity: Any = None, acceleration: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory's per-joint limits ``(v_max, a_max)``: the robot's velocity limits and
    ``v_max / DEFAULT_ACCELERATION_TIME``, or the given overrides (lengths and signs checked, naming
    ``limits.velocity`` / ``limits.acceleration``). ``robot`` is ``None`` for point2d (both overrides needed)."""
    nq = 2 if robot is None else int(robot.nq)
    if velocity is not None:
        v = _positive_vector(velocity, nq, "limits.velocity")
    elif robot is None:
        raise InvalidRequest("point2d has no velocity limits: give limits.velocity with a trajectory",
                             field="limits.velocity")
    else:
        v = np.asarray(robot.velocity_limit, dtype=float)
        if not np.all(np.isfinite(v) & (v > 0)):
            raise InvalidRequest("the robot has a missing or non-positive velocity limit: give limits.velocity",
                                 field="limits.velocity")
    if acceleration is not None:
        a = _positive_vector(acceleration, nq, "limits.acceleration")
    elif robot is None:
        raise InvalidRequest("point2d has no acceleration limits: give limits.acceleration with a trajectory",
                             field="limits.acceleration")
    else:
        a = v / DEFAULT_ACCELERATION_TIME
    return v, a


def _positive_vector(value: Any, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise InvalidRequest(f"expected {n} values (one per joint), got {np.size(arr)}", field=name)
    bad = np.nonzero(~np.isfinite(arr) | (arr <= 0))[0]
    if bad.size:
        raise InvalidRequest(f"must be a positive number, got {arr[bad[0]]!r}", field=f"{name}[{int(bad[0])}]")
    return arr


def check_rate(rate_hz: Any, name: str = "trajectory.rate_hz") -> float:
    """A sampling rate in (0, 10000] Hz, or ``InvalidRequest`` naming the field."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, int | float) or not math.isfinite(rate_hz) \
            or not 0 < rate_hz <= 10_000:
        raise InvalidRequest(f"must be a rate in (0, 10000] Hz, got {rate_hz!r}", field=name)
    return float(rate_hz)


# ---- geometry ---------------------------------------------------------------------------------------------------

@dataclass
class _Element:
    """A line (``c`` = start point, ``x`` = unit direction) or an arc (centre ``c``, radius ``r``, unit vectors
    ``x`` (centre -> arc start) and ``y`` (tangent at the start)), over path positions ``[s0, s1]``."""

    s0: float
    s1: float
    c: np.ndarray
    x: np.ndarray
    y: np.ndarray | None = None
    r: float = 0.0
    corner: int = -1  # the corner (waypoint index) an arc blends; -1 for lines
    p: np.ndarray | None = None  # that corner's waypoint


class BlendedPath:
    """Straight segments through waypoints with circular blends at the interior corners, by arc length.

    ``blend[k]`` is the largest deviation (rad, L2) allowed at interior waypoint ``k`` (index into the
    waypoints); 0 = the corner is not blended (the caller must stop there unless it is straight).
    Implements toppra's geometric path interface (``__call__(s, order)``, ``dof``, ``path_interval``).
    """

    def __init__(self, waypoints: np.ndarray, blend: dict[int, float], first_index: int = 0) -> None:
        W = np.asarray(waypoints, dtype=float)
        self._dof = W.shape[1]
        self.elements: list[_Element] = []
        d = np.diff(W, axis=0)
        lengths = np.linalg.norm(d, axis=1)
        units = d / lengths[:, None]
        # the blend lengths l_k (from the corner along each adjacent segment)
        ell = np.zeros(W.shape[0])
        for k in range(1, W.shape[0] - 1):
            delta = blend.get(first_index + k, 0.0)
            cosang = float(np.clip(units[k - 1] @ units[k], -1.0, 1.0))
            alpha = math.acos(cosang)
            if delta <= 0 or alpha < _STRAIGHT or alpha > math.pi - 1e-3:
                continue
            half = alpha / 2.0
            ell[k] = min(0.5 * lengths[k - 1], 0.5 * lengths[k], delta * math.sin(half) / (1.0 - math.cos(half)))
        s = 0.0
        start = W[0].copy()
        for k in range(W.shape[0] - 1):
            u = units[k]
            end = W[k + 1] - ell[k + 1] * u
            seg = float(np.linalg.norm(end - start))
            if seg > 0:
                self.elements.append(_Element(s, s + seg, start.copy(), u.copy()))
                s += seg
            if ell[k + 1] > 0:  # the arc at corner k + 1
                v = units[k + 1]
                alpha = math.acos(float(np.clip(u @ v, -1.0, 1.0)))
                half = alpha / 2.0
                r = ell[k + 1] / math.tan(half)
                bis = v - u
                bis /= np.linalg.norm(bis)
                centre = W[k + 1] + bis * (r / math.cos(half))
                x = (end - centre) / r
                self.elements.append(_Element(s, s + r * alpha, centre, x, u.copy(), r, first_index + k + 1,
                                              W[k + 1].copy()))
                s += r * alpha
                start = W[k + 1] + ell[k + 1] * v
            else:
                start = W[k + 1].copy()
        self.length = s
        self._starts = np.array([e.s0 for e in self.elements])
        self.endpoints = (W[0].copy(), W[-1].copy())

    @property
    def dof(self) -> int:
        """Joints."""
        return self._dof

    @property
    def path_interval(self) -> np.ndarray:
        """``[0, length]``."""
        return np.array([0.0, self.length])

    @property
    def waypoints(self) -> None:
        """Not a spline: no waypoints for toppra."""
        return None

    def element_index(self, s: np.ndarray) -> np.ndarray:
        """The element holding each path position."""
        return np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self.elements) - 1)

    def __call__(self, path_positions: Any, order: int = 0) -> np.ndarray:
        """Position (order 0), first (1) or second (2) derivative with respect to arc length."""
        s = np.atleast_1d(np.asarray(path_positions, dtype=float))
        out = np.zeros((s.size, self._dof))
        idx = self.element_index(s)
        for i in np.unique(idx):
            e = self.elements[int(i)]
            m = idx == i
            ds = np.clip(s[m], e.s0, e.s1) - e.s0
            if e.y is None:
                if order == 0:
                    out[m] = e.c + ds[:, None] * e.x
                elif order == 1:
                    out[m] = e.x
            else:
                th = ds / e.r
                c, sn = np.cos(th)[:, None], np.sin(th)[:, None]
                if order == 0:
                    out[m] = e.c + e.r * (c * e.x + sn * e.y)
                elif order == 1:
                    out[m] = -sn * e.x + c * e.y
                else:
                    out[m] = -(c * e.x + sn * e.y) / e.r
        if order == 0 and s.size:  # exact end points
            out[s <= 0.0] = self.endpoints[0]
            out[s >= self.length] = self.endpoints[1]
        return out[0] if np.ndim(path_positions) == 0 else out

    def gridpoints(self, line_step: float = 0.05, arc_points: int = 24) -> np.ndarray:
        """TOPP-RA's grid: every line at ``line_step`` (4 points at least), every arc at ``arc_points`` points,
        and both sides of every line/arc junction (the curvature jumps there)."""
        pts: list[np.ndarray] = []
        for e in self.elements:
            n = arc_points if e.y is not None else max(4, math.ceil((e.s1 - e.s0) / line_step))
            pts.append(np.linspace(e.s0, e.s1, n + 1))
            if e.y is not None:
                eps = min(1e-6, 1e-3 * (e.s1 - e.s0))
                pts.append(np.array([e.s0 + eps, e.s1 - eps]))
        return np.unique(np.clip(np.concatenate(pts), 0.0, self.length))


# ---- timing -----------------------------------------------------------------------------------------------------

@dataclass
class _Timing:
    """A rest-to-rest timing of a piece: grid positions ``s``, speeds ``sd`` and times ``t`` (s) at them."""

    path: BlendedPath
    s: np.ndarray
    sd: np.ndarray
    t: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def stretched(self, k: float) -> _Timing:
        return _Timing(self.path, self.s, self.sd / k, self.t * k)

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, qd, qdd at ``times`` (constant path acceleration between grid points)."""
        s, sd, t = self.s, self.sd, self.t
        ds = np.diff(s)
        sdd = (sd[1:] ** 2 - sd[:-1] ** 2) / (2.0 * ds)
        i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, ds.size - 1)
        tau = np.clip(times - t[i], 0.0, t[i + 1] - t[i])
        v = sd[i] + sdd[i] * tau
        pos = np.minimum(s[i] + sd[i] * tau + 0.5 * sdd[i] * tau**2, s[i + 1])
        v = np.maximum(v, 0.0)
        p1 = self.path(pos, 1)
        q = self.path(pos, 0)
        qd = p1 * v[:, None]
        qdd = p1 * sdd[i][:, None] + self.path(pos, 2) * (v**2)[:, None]
        return q, qd, qdd


def _toppra_timing(path: BlendedPath, vmax: np.ndarray, amax: np.ndarray) -> _Timing:
    """TOPP-RA (time-optimal, rest to rest) of one piece under box velocity and acceleration limits."""
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    v = vmax * LIMIT_MARGIN
    a = amax * LIMIT_MARGIN
    grid = path.gridpoints()
    cons = [constraint.JointVelocityConstraint(np.stack([-v, v], axis=1)),
            constraint.JointAccelerationConstraint(np.stack([-a, a], axis=1))]
    inst = algo.TOPPRA(cons, path, gridpoints=grid, solver_wrapper="seidel")
    sdd, sd, _, _ = inst.compute_parameterization(0.0, 0.0, return_data=True)
    if sd is None or not np.all(np.isfinite(sd)):
        raise RuntimeError("TOPP-RA found no parameterisation")
    sd = np.maximum(np.asarray(sd, dtype=float), 0.0)
    sd[0] = sd[-1] = 0.0
    ds = np.diff(grid)
    dt = 2.0 * ds / np.maximum(sd[:-1] + sd[1:], 1e-12)
    return _Timing(path, grid, sd, np.concatenate([[0.0], np.cumsum(dt)]))


def _sample_piece(timing: _Timing, rate: float, vmax: np.ndarray, amax: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Samples at ``k / rate`` (duration rounded up to whole periods) within the limits at every sample:
    (t, q, qd, qdd), t from 0."""
    T = timing.duration
    k = 1.0
    for _ in range(6):
        n = max(1, math.ceil(T * k * rate - 1e-9))
        k_round = n / (rate * T) if T > 0 else 1.0
        tm = timing.stretched(k_round)
        times = np.arange(n + 1) / rate
        q, qd, qdd = tm.sample(times)
        rv = float(np.max(np.abs(qd) / vmax))
        ra = float(np.max(np.abs(qdd) / amax))
        worst = max(rv, math.sqrt(ra))
        if worst <= 1.0:
            break
        k = k_round * worst * (1.0 + 1e-6)
    qd[0] = qd[-1] = 0.0  # at rest at both ends (sd = 0 there)
    q[0], q[-1] = timing.path.endpoints
    return times, q, qd, qdd


# ---- the trajectory ---------------------------------------------------------------------------------------------

@dataclass
class TimedTrajectory:
    """A trajectory sampled at ``rate_hz``: ``t`` (n,), ``q``/``qd``/``qdd`` (n, nq).

    ``blended``: the motion leaves the straight segments at one interior waypoint at least (and was certified);
    ``stops``: interior waypoint indices where the arm comes to rest; ``fallback_reason``: why blends were dropped
    (``None`` when none was); ``certified``: every sample and every inter-sample motion passed the checker at
    ``certified_step`` (``None`` without a checker).
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    rate_hz: float
    joint_names: list[str]
    velocity_limit: np.ndarray
    acceleration_limit: np.ndarray
    blended: bool = False
    stops: list[int] = field(default_factory=list)
    fallback_reason: str | None = None
    max_deviation: float = 0.0
    certified: bool | None = None
    certified_step: float | None = None
    time_s: float = 0.0

    @property
    def duration(self) -> float:
        """Seconds from the first to the last sample."""
        return float(self.t[-1])

    def to_json(self) -> dict[str, Any]:
        """The contract's ``TrajectoryResult``."""
        return {
            "rate_hz": self.rate_hz, "duration": self.duration, "joint_names": list(self.joint_names),
            "t": [float(v) for v in self.t], "q": self.q.tolist(), "qd": self.qd.tolist(), "qdd": self.qdd.tolist(),
            "velocity_limit": self.velocity_limit.tolist(), "acceleration_limit": self.acceleration_limit.tolist(),
            "blended": self.blended, "stops": list(self.stops), "fallback_reason": self.fallback_reason,
            "max_deviation": self.max_deviation, "certified": self.certified, "certified_step": self.certified_step,
            "time_s": self.time_s,
        }


def joint_names_for(robot: Any, nq: int) -> list[str]:
    """The robot's joint names (``x``, ``y`` for point2d)."""
    if robot is None:
        return ["x", "y"][:nq]
    return list(robot.joint_names)


def parameterize(path: Any, vmax: Any, amax: Any, rate_hz: float, stop_at_waypoints: bool = False,
                 checker: Any = None, joint_names: list[str] | None = None, deviation: float = BLEND_DEVIATION,
                 certify_step: float = CERTIFY_STEP) -> TimedTrajectory:
    """Time-parameterise a joint path (m, nq) under ``vmax``/``amax`` (nq,), sampled at ``rate_hz``.

    The trajectory starts at ``path[0]`` and ends at ``path[-1]`` at rest, passes through the interior waypoints
    without stopping (circular blends of at most ``deviation``) unless ``stop_at_waypoints``, and with a
    ``checker`` (``is_valid_batch``, ``check_motion``) is certified at every sample and between consecutive samples
    at ``certify_step``; a blend that fails is shrunk, then replaced by a stop (see the module docstring).
    """
    import toppra.algorithm  # noqa: F401  (its first import, ~2 s with scipy and matplotlib, is not timed)

    t0 = time.perf_counter()
    P = np.asarray(path, dtype=float)
    if P.ndim != 2 or P.shape[0] < 1 or not np.all(np.isfinite(P)):
        raise InvalidRequest("expected a non-empty list of finite joint vectors", field="path")
    nq = P.shape[1]
    v = np.asarray(vmax, dtype=float).reshape(nq)
    a = np.asarray(amax, dtype=float).reshape(nq)
    rate = check_rate(rate_hz)
    names = joint_names if joint_names is not None else [f"joint_{i + 1}" for i in range(nq)]
    keep = [0] + [i for i in range(1, P.shape[0]) if np.max(np.abs(P[i] - P[i - 1])) > 1e-12]
    W = P[keep]
    blend = {k: (0.0 if stop_at_waypoints else float(deviation)) for k in range(1, W.shape[0] - 1)}
    dropped: list[str] = []
    certified: bool | None = None
    for _round in range(BLEND_SHRINKS + 2):
        traj, pieces = _build(W, blend, v, a, rate)
        if checker is None:
            break
        bad = _uncertified(checker, traj[1], certify_step)
        certified = not bad
        if certified:
            break
        blamed = _blame(bad, traj[1], pieces, blend)
        if not blamed:  # a sample on a straight piece: nothing to shrink (the path itself is not certified)
            break
        for k in blamed:
            if blend[k] > deviation / BLEND_SHRINK ** BLEND_SHRINKS * 1.0001:
                blend[k] /= BLEND_SHRINK
            else:
                blend[k] = 0.0
                dropped.append(f"waypoint {keep[k]}")
    t, q, qd, qdd = traj
    stops = sorted(keep[k] for k, d in blend.items() if d <= 0 or _is_stop(W, k))
    blended_any = any(d > 0 and not _is_stop(W, k) and not _is_straight(W, k) for k, d in blend.items())
    reason = None
    if dropped:
        reason = (f"the blend at {', '.join(dropped)} collided with the scene at {certify_step:g} rad even when "
                  "shrunk: the arm stops there (on the certified segments)")
    devs = [_deviation(W, k, d) for k, d in blend.items() if d > 0 and not _is_stop(W, k)]
    return TimedTrajectory(t=t, q=q, qd=qd, qdd=qdd, rate_hz=rate, joint_names=names, velocity_limit=v,
                           acceleration_limit=a, blended=blended_any, stops=stops, fallback_reason=reason,
                           max_deviation=max(devs, default=0.0), certified=certified,
                           certified_step=certify_step if checker is not None else None,
                           time_s=time.perf_counter() - t0)


def _turn(W: np.ndarray, k: int) -> float:
    u, w = W[k] - W[k - 1], W[k + 1] - W[k]
    c = float(u @ w / (np.linalg.norm(u) * np.linalg.norm(w)))
    return math.acos(float(np.clip(c, -1.0, 1.0)))


def _is_straight(W: np.ndarray, k: int) -> bool:
    return _turn(W, k) < _STRAIGHT


def _is_stop(W: np.ndarray, k: int) -> bool:
    return _turn(W, k) > math.pi - 1e-3


def _deviation(W: np.ndarray, k: int, delta: float) -> float:
    """The blend's actual distance from its corner (rad, L2)."""
    alpha = _turn(W, k)
    if alpha < _STRAIGHT:
        return 0.0
    half = alpha / 2
    l_in, l_out = np.linalg.norm(W[k] - W[k - 1]), np.linalg.norm(W[k + 1] - W[k])
    ell = min(0.5 * l_in, 0.5 * l_out, delta * math.sin(half) / (1 - math.cos(half)))
    return float(ell * (1 - math.cos(half)) / math.sin(half))


@dataclass
class _Piece:
    path: BlendedPath
    t0: float
    t1: float


def _build(W: np.ndarray, blend: dict[int, float], v: np.ndarray, a: np.ndarray, rate: float,
           stop_all: bool = False) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], list[_Piece]]:
    """Pieces between stops (every interior waypoint with ``stop_all``), each timed by TOPP-RA and sampled;
    concatenated (one sample at each stop)."""
    nq = W.shape[1]
    if W.shape[0] == 1:
        z = np.zeros((1, nq))
        return (np.zeros(1), W.copy(), z, z.copy()), []
    cuts = [0] + [k for k in range(1, W.shape[0] - 1)
                  if stop_all or (blend.get(k, 0.0) <= 0 and not _is_straight(W, k)) or _is_stop(W, k)] + \
        [W.shape[0] - 1]
    ts, qs, qds, qdds = [np.zeros(1)], [W[:1].copy()], [np.zeros((1, nq))], [np.zeros((1, nq))]
    pieces: list[_Piece] = []
    t_off = 0.0
    for i0, i1 in zip(cuts[:-1], cuts[1:], strict=True):
        path = BlendedPath(W[i0:i1 + 1], blend, first_index=i0)
        try:
            t, q, qd, qdd = _sample_piece(_toppra_timing(path, v, a), rate, v, a)
        except (RuntimeError, ValueError) as exc:  # TOPP-RA found no parameterisation (degenerate geometry)
            if i1 - i0 > 1:  # stop at this piece's corners instead
                log.warning("TOPP-RA failed on waypoints %d..%d (%s): stopping at each of them", i0, i1, exc)
                (t, q, qd, qdd), _ = _build(W[i0:i1 + 1], {}, v, a, rate, stop_all=True)
            else:
                t, q, qd, qdd = _trapezoid(W[i0], W[i1], v, a, rate)
        if len(ts) == 1:
            qdds[0] = qdd[:1]
        ts.append(t_off + t[1:])
        qs.append(q[1:])
        qds.append(qd[1:])
        qdds.append(qdd[1:])
        pieces.append(_Piece(path, t_off, t_off + float(t[-1])))
        t_off += float(t[-1])
    n = sum(x.size for x in ts)
    t_all = np.arange(n) / rate  # the exact grid (the pieces' durations are whole periods)
    return (t_all, np.concatenate(qs), np.concatenate(qds), np.concatenate(qdds)), pieces


def _trapezoid(q0: np.ndarray, q1: np.ndarray, v: np.ndarray, a: np.ndarray, rate: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The synchronised rest-to-rest trapezoid on one straight segment (time-optimal there), sampled at ``rate``
    with its duration rounded up to whole periods: (t, q, qd, qdd)."""
    d = q1 - q0
    mag = np.abs(d)
    moving = mag > 0
    V = float(np.min(v[moving] / mag[moving])) if moving.any() else 1.0
    A = float(np.min(a[moving] / mag[moving])) if moving.any() else 1.0
    if V * V / A >= 1.0:  # triangle
        V = math.sqrt(A)
    T0 = 1.0 / V + V / A
    n = max(1, math.ceil(T0 * rate - 1e-9))
    k = n / (rate * T0)  # stretch to whole periods: speed / k, acceleration / k^2
    t = np.arange(n + 1) / rate
    tau = np.minimum(t / k, T0)
    ta = V / A
    s = np.where(tau < ta, 0.5 * A * tau**2,
                 np.where(tau <= T0 - ta, 0.5 * A * ta**2 + V * (tau - ta), 1.0 - 0.5 * A * (T0 - tau) ** 2))
    sd = np.where(tau < ta, A * tau, np.where(tau <= T0 - ta, V, A * (T0 - tau))) / k
    sdd = np.where(tau < ta, A, np.where(tau <= T0 - ta, 0.0, -A)) / k**2
    s[-1], sd[-1] = 1.0, 0.0
    return t, q0 + s[:, None] * d, sd[:, None] * d, sdd[:, None] * d


def _uncertified(checker: Any, Q: np.ndarray, step: float) -> list[int]:
    """Sample indices ``i`` where sample ``i`` is invalid or the motion ``i-1 -> i`` is not collision-free."""
    valid = np.asarray(checker.is_valid_batch(Q), dtype=bool)
    bad = [int(i) for i in np.nonzero(~valid)[0]]
    bad_set = set(bad)
    for i in range(1, Q.shape[0]):
        if i in bad_set or (i - 1) in bad_set:
            continue
        if not bool(checker.check_motion(Q[i - 1], Q[i], step)):
            bad.append(i)
    return sorted(set(bad))


def _blame(bad: list[int], Q: np.ndarray, pieces: list[_Piece], blend: dict[int, float]) -> list[int]:
    """The blended corner nearest (in joint space) to each failing sample."""
    corners = {e.corner: e.p for piece in pieces for e in piece.path.elements
               if e.y is not None and e.p is not None and blend.get(e.corner, 0.0) > 0}
    if not corners:
        return []
    keys = list(corners)
    C = np.asarray([corners[k] for k in keys])
    return sorted({keys[int(np.argmin(np.linalg.norm(C - Q[i], axis=1)))] for i in bad})


# ---- exports ----------------------------------------------------------------------------------------------------

def csv_text(traj: TimedTrajectory) -> str:
    """CSV: header ``t, q_<joint>..., qd_<joint>..., qdd_<joint>...``, one row per sample (17 significant digits)."""
    names = traj.joint_names
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t", *[f"q_{n}" for n in names], *[f"qd_{n}" for n in names], *[f"qdd_{n}" for n in names]])
    for i in range(traj.t.size):
        w.writerow([repr(float(traj.t[i])), *(repr(float(x)) for x in traj.q[i]),
                    *(repr(float(x)) for x in traj.qd[i]), *(repr(float(x)) for x in traj.qdd[i])])
    return buf.getvalue()


def write_csv(traj: TimedTrajectory | dict[str, Any], path: str | Path) -> None:
    """Write ``csv_text`` to ``path`` (a trajectory or its JSON)."""
    Path(path).write_text(csv_text(_as_trajectory(traj)))


def read_csv(path: str | Path) -> dict[str, Any]:
    """Read a trajectory CSV back: ``{"joint_names", "t", "q", "qd", "qdd"}`` (arrays)."""
    rows = list(csv.reader(io.StringIO(Path(path).read_text())))
    header, data = rows[0], np.asarray(rows[1:], dtype=float)
    n = (len(header) - 1) // 3
    names = [h[2:] for h in header[1:1 + n]]
    return {"joint_names": names, "t": data[:, 0], "q": data[:, 1:1 + n], "qd": data[:, 1 + n:1 + 2 * n],
            "qdd": data[:, 1 + 2 * n:1 + 3 * n]}


def joint_trajectory(traj: TimedTrajectory | dict[str, Any]) -> dict[str, Any]:
    """A ROS ``trajectory_msgs/JointTrajectory``-shaped dict: ``joint_names`` and ``points`` with ``positions``,
    ``velocities``, ``accelerations`` and ``time_from_start: {sec, nanosec}``."""
    tr = _as_trajectory(traj)
    points = []
    for i in range(tr.t.size):
        ns = round(float(tr.t[i]) * 1e9)
        points.append({"positions": tr.q[i].tolist(), "velocities": tr.qd[i].tolist(),
                       "accelerations": tr.qdd[i].tolist(), "effort": [],
                       "time_from_start": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}})
    return {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""}, "joint_names": list(tr.joint_names),
            "points": points}


def from_joint_trajectory(msg: dict[str, Any]) -> dict[str, Any]:
    """Read a ``joint_trajectory`` dict back: ``{"joint_names", "t", "q", "qd", "qdd"}`` (arrays)."""
    pts = msg["points"]
    t = np.array([p["time_from_start"]["sec"] + p["time_from_start"]["nanosec"] * 1e-9 for p in pts])
    return {"joint_names": list(msg["joint_names"]), "t": t,
            "q": np.array([p["positions"] for p in pts], dtype=float),
            "qd": np.array([p["velocities"] for p in pts], dtype=float),
            "qdd": np.array([p["accelerations"] for p in pts], dtype=float)}


def _as_trajectory(traj: TimedTrajectory | dict[str, Any]) -> TimedTrajectory:
    if isinstance(traj, TimedTrajectory):
        return traj
    nq = len(traj["joint_names"])
    return TimedTrajectory(t=np.asarray(traj["t"], dtype=float), q=np.asarray(traj["q"], dtype=float).reshape(-1, nq),
                           qd=np.asarray(traj["qd"], dtype=float).reshape(-1, nq),
                           qdd=np.asarray(traj["qdd"], dtype=float).reshape(-1, nq), rate_hz=float(traj["rate_hz"]),
                           joint_names=list(traj["joint_names"]),
                           velocity_limit=np.asarray(traj.get("velocity_limit", [np.nan] * nq), dtype=float),
                           acceleration_limit=np.asarray(traj.get("acceleration_limit", [np.nan] * nq), dtype=float))


__all__ = ["BLEND_DEVIATION", "CERTIFY_STEP", "DEFAULT_ACCELERATION_TIME", "BlendedPath", "TimedTrajectory",
           "check_rate", "csv_text", "from_joint_trajectory", "joint_names_for", "joint_trajectory", "parameterize",
           "read_csv", "robot_limits", "write_csv"]
