"""Certified motion checks with padded clearances: one collision test clears a whole stretch of a segment.

Why: a path certified point by point at 0.002 rad costs one collision check per 0.002 rad of its max-norm
length (thousands on an arm path). One test at a configuration with a safety distance clears a whole interval
around it.

The bound (revolute and prismatic joints with one coordinate each). A point of robot geometry k lies within
``lever[k, j]`` of joint j's axis in every configuration (``servoplan.robot.checking.proxy.point_lever`` of a piece's
centre — the lengths of the joint placements between j and k's joint, prismatic travel included, the exact
distance to the axis of k's own joint — plus the piece's extent around its centre; a geometry's row is the largest
of its pieces'. Long capsules and meshes are cut into pieces along their axis: the far piece's centre plus its
small extent bounds the geometry tighter than the whole shape's centre plus its large extent). Moving from q to
q + d therefore moves every point of k by at most ``lever[k] @ |d|`` (a rotation by θ moves a point at distance ρ
from the axis by 2 ρ sin(θ/2) <= ρ |θ|; prismatic joints have lever 1; the triangle inequality adds the joints up).
A collision pair's distance changes by at most ``pair_lever[p] @ |d|``: the sum of its two bodies' rows, where for
a robot-robot pair the joints that are common ancestors of both are left out (moving them moves both bodies rigidly).

The test. On a segment q0 -> q0 + D, an interval of half-width h (fraction of the segment) around its middle
configuration is free — continuously, not only at grid points — when every pair p is at least
``h * pair_lever[p] @ |D|`` apart there. That is one ordinary collision test of the checker's own geometry in
which each pair's ``security_margin`` (coal: a pair closer than its margin counts as colliding) is set to that
distance (plus ``MARGIN_EPS``). The margins follow the segment's direction: a pair that the segment's joints
hardly move gets a small one. Level l's intervals have the max-norm half-width ``HALF_WIDTHS[l]`` (rad):
``h = HALF_WIDTHS[l] / max|D|``. Obstacles, the floor and world-fixed robot geometry do not move (their rows are
zero). The margins live in a per-thread copy of the checker's collision data (the checker itself is shared).

Conventions: radians, metres; configurations (nq,), batches (n, nq).
"""

from __future__ import annotations

import functools
import math
import threading
import time
from typing import Any

import coal
import numpy as np
import pinocchio as pin

from servoplan.robot.checking.exact import MANAGERS, CollisionChecker
from servoplan.robot.checking.proxy import point_lever

#: interval half-widths (rad of max-norm motion), coarse to fine
HALF_WIDTHS = (0.04, 0.01)
#: a coal padded test is worth it on a cell of at least this many fine points (``SweptCertifier.min_points``): on
#: the MBM mesh robots it costs ~10 point checks (coal on every pair with its margin, where a point check stops at
#: the first collision and batches its broad phase) and may fail, leaving its points to check anyway; a fixed rule,
#: not a timed one, so that seeded runs do the same work. Level 0 (half-width 0.04 rad) clears 41 points at the
#: Lazy PRM's default certify_step 0.002, 17 at the MBM bench's 0.005 (measured there: padded tests 1.1x slower,
#: geometric mean over a 28-problem sample)
MIN_POINTS = 20
#: extra margin (m) on every pair: floating-point slack of the placement and GJK computations
MARGIN_EPS = 1e-5
#: meshes and capsules longer than this (m) are cut into pieces of about this length, at most ``MAX_PIECES``
PIECE_LENGTH = 0.15
MAX_PIECES = 4


def _chain(model: pin.Model, joint: int) -> list[int]:
    """Joint indices from ``joint`` up to the root (universe, 0, excluded)."""
    out = []
    while joint > 0:
        out.append(joint)
        joint = int(model.parents[joint])
    return out


def enclosing_shape(vertices: np.ndarray) -> tuple[coal.CollisionGeometry, pin.SE3]:
    """A capsule or box containing every vertex (the smaller by volume), with its placement in the vertices' frame.

    The capsule's axis is the vertices' principal direction; its radius the largest distance of a vertex to that
    axis; its ends as close as every vertex allows. The box is the bounding box in the same principal frame.
    """
    V = np.asarray(vertices, dtype=float).reshape(-1, 3)
    c = 0.5 * (V.min(axis=0) + V.max(axis=0))
    X = V - c
    _, _, Vt = np.linalg.svd(X - X.mean(axis=0), full_matrices=False)
    R = Vt.T.copy()
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    P = X @ R  # coordinates in the principal frame (column 0 = the main axis)
    lo, hi = P.min(axis=0), P.max(axis=0)
    box_c = c + R @ (0.5 * (lo + hi))
    ext = hi - lo
    box = (coal.Box(*[float(v) for v in ext]), pin.SE3(R, box_c), float(np.prod(ext)))
    # capsule along the main axis, through the box's centre line
    mid = 0.5 * (lo + hi)
    s = P[:, 0]
    rad = np.hypot(P[:, 1] - mid[1], P[:, 2] - mid[2])
    r = float(rad.max())
    reach = np.sqrt(np.maximum(r * r - rad * rad, 0.0))
    s0, s1 = float(np.min(s + reach)), float(np.max(s - reach))
    if s0 > s1:
        s0 = s1 = 0.5 * (s0 + s1)
        r = float(np.max(np.linalg.norm(P - np.array([s0, mid[1], mid[2]]), axis=1)))
    half = 0.5 * (s1 - s0)
    # coal's capsule axis is its local z: map principal x to z
    Rz = R @ np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]).T
    cap_c = c + R @ np.array([0.5 * (s0 + s1), mid[1], mid[2]])
    cap_vol = math.pi * r * r * (2 * half) + 4.0 / 3.0 * math.pi * r ** 3
    if cap_vol < box[2]:
        return coal.Capsule(r, max(half, 1e-9) * 2), pin.SE3(Rz, cap_c)
    return box[0], box[1]


def _extent(geom: coal.CollisionGeometry) -> float | None:
    """Largest distance of a point of ``geom`` from its own origin; ``None`` for a shape not handled."""
    if isinstance(geom, coal.Sphere):
        return float(geom.radius)
    if isinstance(geom, coal.Capsule):
        return float(geom.halfLength + geom.radius)
    if isinstance(geom, coal.Cylinder):
        return float(math.hypot(geom.radius, geom.halfLength))
    if isinstance(geom, coal.Box):
        return float(np.linalg.norm(geom.halfSide))
    return None


def mesh_pieces(vertices: np.ndarray, triangles: np.ndarray, piece_length: float = PIECE_LENGTH,
                max_pieces: int = MAX_PIECES) -> list[tuple[coal.CollisionGeometry, pin.SE3]]:
    """Enclosing shapes of a mesh cut into slabs along its principal axis (their union contains the mesh).

    A long link gets several pieces, which bound its points' distances to the joint axes tighter than one
    enclosing shape does (``SweptCertifier.build``). Each slab's shape encloses the vertices in the (closed) slab
    plus the points where triangle edges cross the slab's planes: a triangle's part inside a slab is the convex hull
    of exactly those points.
    """
    V = np.asarray(vertices, dtype=float).reshape(-1, 3)
    T = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    _, _, Vt = np.linalg.svd(V - V.mean(axis=0), full_matrices=False)
    s = V @ Vt[0]
    lo, hi = float(s.min()), float(s.max())
    k = int(min(max_pieces, max(1, math.ceil((hi - lo) / piece_length))))
    if k == 1 or T.size == 0:
        return [enclosing_shape(V)]
    cuts = np.linspace(lo, hi, k + 1)
    E = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    sa, sb = s[E[:, 0]], s[E[:, 1]]
    crossings: list[np.ndarray] = []
    for b in cuts[1:-1]:
        x = (sa - b) * (sb - b) < 0
        t = (b - sa[x]) / (sb[x] - sa[x])
        crossings.append(V[E[x, 0]] + t[:, None] * (V[E[x, 1]] - V[E[x, 0]]))
    out = []
    for j in range(k):
        pts = [V[(s >= cuts[j]) & (s <= cuts[j + 1])]]
        if j > 0:
            pts.append(crossings[j - 1])
        if j < k - 1:
            pts.append(crossings[j])
        P = np.concatenate(pts)
        if P.shape[0]:
            out.append(enclosing_shape(P))
    return out


def _pieces(g: pin.GeometryObject) -> list[tuple[coal.CollisionGeometry, pin.SE3]]:
    """Primitive pieces (shape, placement in the geometry's frame) whose union contains ``g``'s geometry: a mesh's
    slabs (``mesh_pieces``), a long capsule's shorter capsules, any other shape itself."""
    geom = g.geometry
    if isinstance(geom, coal.BVHModelBase):
        T = np.array([[geom.tri_indices(i)[k] for k in range(3)] for i in range(geom.num_tris)], dtype=np.int64)
        return mesh_pieces(np.asarray(geom.vertices()), T)
    if isinstance(geom, coal.Capsule) and 2 * geom.halfLength > PIECE_LENGTH:
        k = int(min(MAX_PIECES, math.ceil(2 * geom.halfLength / PIECE_LENGTH)))
        h = geom.halfLength / k  # k capsules of half-length h end to end: exactly the original's union
        return [(coal.Capsule(geom.radius, 2 * h), pin.SE3(np.eye(3), np.array([0.0, 0.0, -geom.halfLength
                                                                               + (2 * j + 1) * h])))
                for j in range(k)]
    return [(geom, pin.SE3.Identity())]


class SweptCertifier:
    """Padded-clearance interval tests for one ``CollisionChecker`` (same robot, scene, pairs and broad phase).

    Build with ``SweptCertifier.build(model, geometry_model, counters)`` (``None`` when the robot has a joint other
    than 1-dof revolute or prismatic). ``free(level, Q, direction)`` tests configurations of a segment with that
    direction at the level's margins; ``max_half_width(level, direction)`` is the half-width (fraction of the
    segment) of the interval around each of them that a pass certifies.
    """

    def __init__(self, model: pin.Model, gmodel: pin.GeometryModel, body_lever: dict[int, np.ndarray],
                 pair_lever: np.ndarray, counters: Any, half_widths: tuple[float, ...] = HALF_WIDTHS,
                 manager: str | None = MANAGERS["naive"]) -> None:
        #: geometry index -> the lever row bounding every point of that moving geometry (m/rad; m/m prismatic)
        self.body_lever = dict(body_lever)
        #: (pairs, nq): how fast each collision pair's distance can change with each joint
        self.pair_lever = np.asarray(pair_lever, dtype=float).reshape(-1, model.nq)
        self.half_widths = tuple(float(c) for c in half_widths)
        self.min_points = MIN_POINTS
        self._model, self._gmodel, self._manager = model, gmodel, manager
        self._counters = counters
        self._local = threading.local()

    @classmethod
    def build(cls, model: pin.Model, gmodel: pin.GeometryModel, counters: Any,
              half_widths: tuple[float, ...] = HALF_WIDTHS,
              manager: str | None = MANAGERS["naive"]) -> SweptCertifier | None:
        """The certifier for a checker's geometry model, or ``None`` if its joints are not all 1-dof.

        ``manager``: the Pinocchio broad-phase class the checker uses (``None``: every pair tested directly).
        """
        if model.nq != model.nv or model.nq != model.njoints - 1:
            return None
        for j in range(1, model.njoints):
            short = model.joints[j].shortname()
            if not (short.startswith("JointModelR") or short.startswith("JointModelP")) or "RUB" in short:
                return None
        objs = list(gmodel.geometryObjects)
        nq = model.nq
        body_lever: dict[int, np.ndarray] = {}
        for i, g in enumerate(objs):
            if g.parentJoint == 0:
                continue
            carried = np.zeros(nq, dtype=bool)
            carried[[model.joints[j].idx_q for j in _chain(model, int(g.parentJoint))]] = True
            rows = []
            for shape, local in _pieces(g):
                ext = _extent(shape)
                if ext is None:
                    return None
                # the piece's centre's bound, plus its extent for every joint that carries it (a point within ext
                # of the centre is at most ext farther from any axis; the centre itself may sit on its joint's axis)
                rows.append(point_lever(model, int(g.parentJoint), (g.placement * local).translation) + ext * carried)
            row = np.max(rows, axis=0)
            if not np.all(np.isfinite(row)):
                return None
            body_lever[i] = row
        zero = np.zeros(nq)
        pair_rows = []
        for p in gmodel.collisionPairs:
            a, b = int(p.first), int(p.second)
            ra, rb = body_lever.get(a, zero).copy(), body_lever.get(b, zero).copy()
            if objs[a].parentJoint != 0 and objs[b].parentJoint != 0:  # a self pair: not its common joints
                common = set(_chain(model, int(objs[a].parentJoint))) & set(_chain(model, int(objs[b].parentJoint)))
                idx = [model.joints[j].idx_q for j in common]
                ra[idx] = 0.0
                rb[idx] = 0.0
            pair_rows.append(ra + rb)
        return cls(model, gmodel, body_lever, np.array(pair_rows), counters, half_widths, manager)

    def prepare(self) -> None:
        """Make the calling thread's collision data now (~1 ms on a mesh robot) instead of on its first test."""
        self._slot()

    def _slot(self) -> tuple[Any, list[Any]]:
        """This thread's (collision test, pair requests): its own data, so its margins are its own."""
        slot = getattr(self._local, "slot", None)
        if slot is None:
            model, gm = self._model, self._gmodel
            data = model.createData()
            gdata = CollisionChecker._history_free(gm.createData())  # the checker's own GJK policy
            if self._manager is None:
                cc = functools.partial(pin.computeCollisions, model, data, gm, gdata)
                keep: tuple[Any, ...] = (data, gdata)
            else:
                mgr = getattr(pin, self._manager)(model, gm, gdata)
                cc = functools.partial(pin.computeCollisions, model, data, mgr)
                keep = (data, gdata, mgr)
            slot = self._local.slot = (cc, list(gdata.collisionRequests), keep)
        return slot[0], slot[1]

    def max_half_width(self, level: int, direction: np.ndarray) -> float:
        """Half-width (fraction of the segment q0 -> q0 + direction) of the interval a pass at ``level`` certifies."""
        n = float(np.max(np.abs(direction))) if direction.size else 0.0
        return math.inf if n <= 0 else self.half_widths[level] / n

    def margins(self, level: int, direction: np.ndarray) -> np.ndarray:
        """(pairs,) the safety distances of ``level`` on a segment with ``direction`` (m)."""
        h = self.max_half_width(level, direction)
        if math.isinf(h):
            return np.full(self.pair_lever.shape[0], MARGIN_EPS)
        return h * (self.pair_lever @ np.abs(direction)) + MARGIN_EPS

    def free(self, level: int, Q: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """(n,) bool: each row of Q (in-limits rows assumed) is clear of collision by the level's margins for a
        segment with ``direction``, i.e. the interval of ``max_half_width(level, direction)`` around it is free.

        Each test counts as one configuration check in the checker's counters, and its time goes into their
        ``time_s`` like any other check's.
        """
        t0 = time.perf_counter()
        cc, requests = self._slot()
        for req, m in zip(requests, self.margins(level, direction).tolist(), strict=True):
            req.security_margin = m
        n = Q.shape[0]
        out = np.fromiter((not cc(q, True) for q in Q), dtype=bool, count=n)
        c = self._counters
        c.configs += n
        c.time_s += time.perf_counter() - t0
        return out
