"""Certified motion checks with padded geometry: one padded collision test clears a whole stretch of a segment.

Why: a path certified point by point at 0.002 rad costs one collision check per 0.002 rad of its max-norm
length (thousands on an arm path). A padded test at one configuration clears a whole interval around it.

The bound (revolute and prismatic joints with one coordinate each). A point of robot geometry k lies within
``lever[k, j]`` of joint j's axis in every configuration (``servoplan.robot.proxy.point_lever`` of the shape's
centre — the lengths of the joint placements between j and k's joint, prismatic travel included, the exact
distance to the axis of k's own joint — plus the shape's extent around its centre). Moving from q to q + d
therefore moves every point of k by at most ``lever[k] @ |d|`` (a rotation by θ moves a point at distance ρ from
the axis by 2 ρ sin(θ/2) <= ρ |θ|; prismatic joints have lever 1; the triangle inequality adds the joints up). So if
geometry k, grown by ``pad_k >= lever[k] @ |d|`` for every d of an interval of the motion, is collision-free at
the interval's middle configuration, k is free along the whole interval (continuously, not just at grid points);
for a self pair both bodies are grown, which covers their relative motion.

Padded models. Level l grows each moving geometry k by ``pad_k = c_l * Lambda_k`` (``Lambda_k`` = the sum of
``lever[k]``); on a segment with direction D an interval of half-width tau (fraction of the segment) then
qualifies when ``tau * lever[k] @ |D| <= c_l * Lambda_k`` for every k, i.e. ``tau <= c_l / spread(D)`` with
``spread(D) = max_k lever[k] @ |D| / Lambda_k`` (<= the max-norm length of D; smaller when the motion is in the
wrist). Grown shapes: sphere and capsule radius + pad, box and cylinder extents + 2 pad (they contain the shape's
Minkowski sum with a ball of radius pad); a mesh is first replaced by enclosing capsules or boxes (whichever has
the smaller volume) of slabs along its principal axis, a long capsule by shorter ones, each piece with its own
lever, then grown the same way. Obstacles, the floor and world-fixed
robot geometry are not grown (they do not move). Same collision pairs as the checker.

Conventions: radians, metres; configurations (nq,), batches (n, nq).
"""

from __future__ import annotations

import functools
import math
import time
from typing import Any

import coal
import numpy as np
import pinocchio as pin

from servoplan.robot.proxy import point_lever

#: interval half-widths c_l (rad of max-norm motion, before the per-segment ``spread`` scaling), coarse to fine
HALF_WIDTHS = (0.02, 0.005)
#: extra pad (m) on every grown shape: floating-point slack of the placement computations
PAD_EPS = 1e-6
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


def _grown(geom: coal.CollisionGeometry, pad: float) -> coal.CollisionGeometry:
    """``geom`` grown so that it contains its Minkowski sum with a ball of radius ``pad``."""
    if isinstance(geom, coal.Sphere):
        return coal.Sphere(geom.radius + pad)
    if isinstance(geom, coal.Capsule):
        return coal.Capsule(geom.radius + pad, 2 * geom.halfLength)
    if isinstance(geom, coal.Cylinder):
        return coal.Cylinder(geom.radius + pad, 2 * (geom.halfLength + pad))
    if isinstance(geom, coal.Box):
        return coal.Box(*[float(2 * (h + pad)) for h in geom.halfSide])
    raise TypeError(f"cannot grow {type(geom).__name__}")


def mesh_pieces(vertices: np.ndarray, triangles: np.ndarray, piece_length: float = PIECE_LENGTH,
                max_pieces: int = MAX_PIECES) -> list[tuple[coal.CollisionGeometry, pin.SE3]]:
    """Enclosing shapes of a mesh cut into slabs along its principal axis (their union contains the mesh).

    A long link gets several pieces so that the part near its joint is grown by its own small lever, not by the
    far end's. Each slab's shape encloses the vertices in the (closed) slab plus the points where triangle edges
    cross the slab's planes: a triangle's part inside a slab is the convex hull of exactly those points.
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


def _pieces(g: pin.GeometryObject, split: bool = True) -> list[tuple[coal.CollisionGeometry, pin.SE3]]:
    """Primitive pieces (shape, placement in the geometry's frame) whose union contains ``g``'s geometry (one
    enclosing piece when ``split`` is false)."""
    geom = g.geometry
    if isinstance(geom, coal.BVHModelBase):
        if not split:
            return [enclosing_shape(np.asarray(geom.vertices()))]
        T = np.array([[geom.tri_indices(i)[k] for k in range(3)] for i in range(geom.num_tris)], dtype=np.int64)
        return mesh_pieces(np.asarray(geom.vertices()), T)
    if split and isinstance(geom, coal.Capsule) and 2 * geom.halfLength > PIECE_LENGTH:
        k = int(min(MAX_PIECES, math.ceil(2 * geom.halfLength / PIECE_LENGTH)))
        h = geom.halfLength / k  # k capsules of half-length h end to end: exactly the original's union
        return [(coal.Capsule(geom.radius, 2 * h), pin.SE3(np.eye(3), np.array([0.0, 0.0, -geom.halfLength
                                                                               + (2 * j + 1) * h])))
                for j in range(k)]
    return [(geom, pin.SE3.Identity())]


class SweptCertifier:
    """Padded-geometry interval tests for one ``CollisionChecker`` (same robot, scene and pairs).

    Build with ``SweptCertifier.build(model, geometry_model, counters)`` (``None`` when the robot has a joint other
    than 1-dof revolute or prismatic). ``free(level, Q)`` tests configurations with the level's padded model;
    ``max_half_width(level, direction)`` is the largest half-width (fraction of the segment) of an interval that
    one test of that level certifies.

    For the obstacle pairs each moving geometry is replaced by primitive pieces (``_pieces``: long capsules and
    meshes are cut along their axis), each grown by its own lever. A self pair is tested between dedicated
    copies of its two bodies (one enclosing shape each), each grown only for the joints between it and the
    pair's common ancestor (moving a common joint moves both rigidly: their distance does not change), so bodies
    that sit close together (a wrist and its flange) are not grown into each other by the whole arm's lever.
    """

    def __init__(self, model: pin.Model, gmodel: pin.GeometryModel, items: list[tuple[int, Any, pin.SE3, np.ndarray]],
                 pairs: list[tuple[int, int]], counters: Any, half_widths: tuple[float, ...] = HALF_WIDTHS,
                 body_lever: dict[int, np.ndarray] | None = None) -> None:
        #: geometry index (in the checker's model) -> the lever row bounding every piece of it (moving geometry)
        self.body_lever = dict(body_lever or {})
        #: (geometry index, lever row used to grow it) of every body of the padded models, and their pairs
        self.items = [(i, row.copy()) for i, _, _, row in items]
        self.pairs = list(pairs)
        self.half_widths = tuple(float(c) for c in half_widths)
        rows = np.array([row for *_, row in items]) if items else np.zeros((0, model.nq))
        lam = rows.sum(axis=1)
        use = lam > 0
        self._rows, self._lam = rows[use], lam[use]
        self._counters = counters
        # (collision test, and every object it points into: the manager does not keep them alive)
        self._models: list[tuple[Any, ...]] = []
        objs = list(gmodel.geometryObjects)
        for c in self.half_widths:
            gm = pin.GeometryModel()
            for i, shape, local, row in items:
                g = objs[i]
                g2 = pin.GeometryObject(g)
                if row.any():
                    g2.geometry = _grown(shape, c * float(row.sum()) + PAD_EPS)
                    g2.placement = g.placement * local
                gm.addGeometryObject(g2)
            for a, b in pairs:
                gm.addCollisionPair(pin.CollisionPair(a, b))
            gdata = gm.createData()
            data = model.createData()
            manager = pin.BroadPhaseManager_NaiveCollisionManager(model, gm, gdata)
            self._models.append((functools.partial(pin.computeCollisions, model, data, manager), manager, gm, gdata,
                                 data))

    @classmethod
    def build(cls, model: pin.Model, gmodel: pin.GeometryModel, counters: Any,
              half_widths: tuple[float, ...] = HALF_WIDTHS) -> SweptCertifier | None:
        """The certifier for a checker's geometry model, or ``None`` if its joints are not all 1-dof."""
        if model.nq != model.nv or model.nq != model.njoints - 1:
            return None
        for j in range(1, model.njoints):
            short = model.joints[j].shortname()
            if not (short.startswith("JointModelR") or short.startswith("JointModelP")) or "RUB" in short:
                return None
        objs = list(gmodel.geometryObjects)
        zero = np.zeros(model.nq)
        # per geometry: (shape, placement in the geometry frame, full lever row) of each piece, for the obstacle
        # pairs; one enclosing shape per body for the self pairs (they rarely touch: fewer, bigger bodies suffice)
        pieces: dict[int, list[tuple[Any, pin.SE3, np.ndarray]]] = {}
        whole: dict[int, list[tuple[Any, pin.SE3, np.ndarray]]] = {}
        body_lever: dict[int, np.ndarray] = {}

        def lever(g: pin.GeometryObject, shape: Any, local: pin.SE3) -> np.ndarray | None:
            ext = _extent(shape)
            if ext is None:
                return None
            # the shape's centre's bound, plus its extent for every joint that carries it (a point within ext of
            # the centre is at most ext farther from any axis; the centre itself may sit on its joint's axis)
            row = point_lever(model, int(g.parentJoint), (g.placement * local).translation)
            carried = np.zeros(model.nq, dtype=bool)
            carried[[model.joints[j].idx_q for j in _chain(model, int(g.parentJoint))]] = True
            row = row + ext * carried
            return row if np.all(np.isfinite(row)) else None

        for i, g in enumerate(objs):
            if g.parentJoint == 0:
                pieces[i] = whole[i] = [(g.geometry, pin.SE3.Identity(), zero)]
                continue
            for target, split in ((pieces, True), (whole, False)):
                parts = []
                for shape, local in _pieces(g, split):
                    row = lever(g, shape, local)
                    if row is None:
                        return None
                    parts.append((shape, local, row))
                target[i] = parts
            body_lever[i] = np.max([row for *_, row in pieces[i] + whole[i]], axis=0)
        items: list[tuple[int, Any, pin.SE3, np.ndarray]] = []
        slot: dict[tuple[int, int, bool, bytes], int] = {}

        def item(i: int, k: int, split: bool, row: np.ndarray) -> int:
            key = (i, k, split, row.tobytes())
            if key not in slot:
                shape, local, _ = (pieces if split else whole)[i][k]
                slot[key] = len(items)
                items.append((i, shape, local, row))
            return slot[key]

        pairs = []
        for p in gmodel.collisionPairs:
            a, b = int(p.first), int(p.second)
            ga, gb = objs[a], objs[b]
            common: set[int] = set()
            split = not (ga.parentJoint != 0 and gb.parentJoint != 0)
            if not split:  # a self pair: only the joints below the common ancestor
                common = set(_chain(model, int(ga.parentJoint))) & set(_chain(model, int(gb.parentJoint)))
            idx = [model.joints[j].idx_q for j in common]
            src = pieces if split else whole
            for ka, (_, _, ra) in enumerate(src[a]):
                ra = ra.copy()
                ra[idx] = 0.0
                for kb, (_, _, rb) in enumerate(src[b]):
                    rb = rb.copy()
                    rb[idx] = 0.0
                    pairs.append((item(a, ka, split, ra), item(b, kb, split, rb)))
        return cls(model, gmodel, items, pairs, counters, half_widths, body_lever=body_lever)

    @property
    def lever(self) -> np.ndarray:
        """(grown bodies, nq): each grown body's per-joint displacement bound (m/rad; m/m for prismatic joints)."""
        return self._rows.copy()

    def spread(self, direction: np.ndarray) -> float:
        """``max_k lever[k] @ |D| / Lambda_k`` for a segment direction D (rad; at most its max-norm length)."""
        if self._rows.shape[0] == 0:
            return 0.0
        return float(np.max(self._rows @ np.abs(direction) / self._lam))

    def max_half_width(self, level: int, direction: np.ndarray) -> float:
        """Largest half-width (fraction of the segment q0 -> q0 + direction) of an interval that level certifies."""
        s = self.spread(direction)
        return math.inf if s <= 0 else self.half_widths[level] / s

    def free(self, level: int, Q: np.ndarray) -> np.ndarray:
        """(n,) bool: the level's padded model is collision-free at each row of Q (in-limits rows assumed).

        Each test counts as one configuration check in the checker's counters, and its time goes into their
        ``time_s`` like any other check's.
        """
        t0 = time.perf_counter()
        cc = self._models[level][0]
        n = Q.shape[0]
        out = np.fromiter((not cc(q, True) for q in Q), dtype=bool, count=n)
        c = self._counters
        c.configs += n
        c.time_s += time.perf_counter() - t0
        return out
