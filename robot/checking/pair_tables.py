"""Free-space tables of robot-robot pairs whose distance depends on one or two joints.

Why: two links with one or two joints between them (a UR5's forearm and wrist 2, a Panda's link 5 and hand) often
stay a few millimetres apart over most of their range, closer than any sphere cover's tolerance: their spheres
touch on most configurations and coal settles the pair every time (on the MBM UR5, 35 000 of 41 000 exact pair tests
were its forearm and wrist 2 at a median 14 mm apart). Their relative pose is a function of those joints only (the
joints that carry both bodies move them rigidly), so the pair's free space is a 1-D or 2-D map, computed once per
robot and looked up in the kernel.

The proof. The grid splits each joint's range into ``n`` cells of width ``w`` (a revolute joint whose range spans a
turn is taken modulo 2 pi: its pose is periodic). A cell is marked free when coal's exact distance of the pair at
the cell's centre exceeds ``sum_j lever_j * w_j / 2`` (+ the pair's security margin + ``DIST_EPS``): ``lever`` is the
pair's row of ``SweptCertifier.pair_lever`` (how fast the pair's distance can change with each joint), so the pair
is apart everywhere in the closed cell. Cells are refined from a coarse grid down (a quadtree), only where a cell's
proof fails, and only while a finest cell inside could still be proven (the distance anywhere in the cell is at most
the centre's plus the cell's pad); a cell whose centre is in contact stops refining ``COLLIDING_LEVELS`` levels above
the finest. A cell not marked says nothing: the spheres and coal decide the pair there as before, so verdicts are
unchanged.

The axial stand-in. A pair whose two joints both carry one body B, the first of them a revolute joint turning B
about an axis fixed to the other body A (a UR5's base and upper arm: shoulder pan and lift), needs a 2-D table whose
pan axis is loose (the pan's lever is B's farthest point, 0.64 m on the UR5, so ~80 000 distances). When A is close
to a solid of revolution about that axis (a cylindrical base), A is replaced by the cylinder about the axis that
contains its vertices (convex, so it contains A): the cylinder does not change when the first joint turns B about its
axis, so its distance to B depends on the second joint alone, and a 1-D table over that joint (a few hundred
distances) proves the original pair apart wherever it proves the cylinder apart, for every value of the first joint.

Tables depend on the robot alone; they are kept in memory per process and on disk beside the covers.
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

#: most cells per joint (a power of two)
MAX_CELLS = 512
#: fewest cells per joint
MIN_CELLS = 8
#: the grid aims at cells whose lever times half-width is this (m) per joint, within [MIN_CELLS, MAX_CELLS]
TARGET_PAD = 5e-4
#: the quadtree starts this many levels above the finest (coarser cells' pads exceed the distances that matter)
START_LEVELS = 2
#: cells whose centre is in contact stop refining this many levels above the finest
COLLIDING_LEVELS = 2
#: slack (m) on coal's distance (GJK tolerance, placement rounding)
DIST_EPS = 1e-5
#: a cell's proof covers a half-width this much larger than its own, for the rounding of the lookup's index
WIDTH_SLACK = 1e-6
#: most exact distance calls spent on one table, and on all tables of one robot (``ROBOT_CALLS``): a deterministic
#: budget (~5 s of coal on the UR5's meshes); cells left over stay undecided
MAX_CALLS = 40_000
ROBOT_CALLS = 44_000
#: robot-robot pairs whose (kernel cover's) spheres touch on more than this share of random configurations get a table
TABLE_SHARE = 0.1
#: bump when the construction changes: the disk cache keys on it
TABLE_VERSION = 1
#: an axial stand-in's 1-D table is kept instead of the pair's 2-D one when it proves at least this share of its cells
AXIAL_SHARE = 0.8


@dataclass(frozen=True)
class PairTable:
    """The free cells of one robot-robot pair over its joints ``q`` (configuration indices, 1 or 2).

    Axis k covers ``[lo[k], lo[k] + n[k] * width[k])`` (taken modulo ``n[k] * width[k]`` when ``periodic[k]``); ``free``
    (n[0], n[1]) uint8 is 1 where the pair is proven apart on the whole closed cell (a 1-D table has n[1] = 1)."""

    geoms: tuple[int, int]
    q: tuple[int, ...]
    lo: tuple[float, ...]
    width: tuple[float, ...]
    n: tuple[int, ...]
    periodic: tuple[bool, ...]
    free: np.ndarray
    calls: int
    #: the configuration index the table holds for every value of (an axial stand-in's first joint), else -1
    any_q: int = -1

    def cells(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cell indices (i0, i1) of rows of Q (m, nq), as the kernel computes them."""
        idx = []
        for k in range(2):
            if k >= len(self.q):
                idx.append(np.zeros(Q.shape[0], dtype=np.int64))
                continue
            x = (Q[:, self.q[k]] - self.lo[k]) * (1.0 / self.width[k])
            if self.periodic[k]:
                x = x - self.n[k] * np.floor(x / self.n[k])
            idx.append(np.clip(np.floor(x).astype(np.int64), 0, self.n[k] - 1))
        return idx[0], idx[1]

    def lookup(self, Q: np.ndarray) -> np.ndarray:
        """(m,) bool: rows of Q (m, nq) whose cell is proven free."""
        i0, i1 = self.cells(np.asarray(Q, dtype=float).reshape(-1, Q.shape[-1]))
        return self.free[i0, i1].astype(bool)

    @property
    def free_share(self) -> float:
        """Share of the table's cells proven free."""
        return float(self.free.mean()) if self.free.size else 0.0


def _axis(model: pin.Model, qi: int, lever: float) -> tuple[float, float, int, bool] | None:
    """(lo, width, cells, periodic) of joint coordinate ``qi``, or ``None`` (an unbounded prismatic joint)."""
    lo, hi = float(model.lowerPositionLimit[qi]), float(model.upperPositionLimit[qi])
    prismatic = False
    for j in range(1, model.njoints):
        if model.joints[j].idx_q == qi:
            prismatic = model.joints[j].shortname().startswith("JointModelP")
    periodic = not prismatic and (not (math.isfinite(lo) and math.isfinite(hi)) or hi - lo >= 2 * math.pi)
    if periodic:
        lo, span = 0.0, 2 * math.pi
    elif math.isfinite(lo) and math.isfinite(hi) and hi > lo:
        span = hi - lo
    else:
        return None
    want = span * max(lever, 1e-9) / (2 * TARGET_PAD)
    n = int(min(MAX_CELLS, max(MIN_CELLS, 2 ** math.ceil(math.log2(max(want, 1.0))))))
    return lo, span / n, n, periodic


def start_cells(axes: list[tuple[float, float, int, bool] | None]) -> int:
    """Cells of the quadtree's first grid (``START_LEVELS`` above the finest) for the axes (``_axis``)."""
    out = 1
    for a in axes:
        if a is not None:
            out *= max(1, a[2] >> START_LEVELS)
    return out


def _key(model: pin.Model, gmodel: pin.GeometryModel, pid: int, lever: np.ndarray, margin: float,
         max_calls: int) -> str:
    """A content hash of everything a table depends on: the pair's two geometries (shape data, placements, joints),
    the joint chain, the levers and the margin."""
    from servoplan.robot.checking.spheres import SphereOptions, _geometry_digest

    p = gmodel.collisionPairs[pid]
    h = hashlib.sha256(f"table-v{TABLE_VERSION}|{MAX_CELLS}|{TARGET_PAD!r}|{START_LEVELS}|{COLLIDING_LEVELS}|"
                       f"{DIST_EPS!r}|{max_calls}|{margin!r}".encode())
    for g in (int(p.first), int(p.second)):
        o = gmodel.geometryObjects[g]
        h.update(_geometry_digest(o.geometry, SphereOptions()).encode())
        h.update(np.asarray(o.placement.homogeneous).tobytes())
        h.update(str(int(o.parentJoint)).encode())
    for j in range(1, model.njoints):
        h.update(np.asarray(model.jointPlacements[j].homogeneous).tobytes())
        h.update(model.joints[j].shortname().encode())
    h.update(np.asarray(model.lowerPositionLimit).tobytes() + np.asarray(model.upperPositionLimit).tobytes())
    h.update(np.asarray(lever, dtype=float).tobytes())
    return h.hexdigest()[:32]


def _cache_path(key: str) -> Path | None:
    from servoplan.robot.checking.spheres import _cache_dir

    folder = _cache_dir()
    return None if folder is None else folder / f"table-{key}.npz"


def axial_stand_in(model: pin.Model, gmodel: pin.GeometryModel, pid: int,
                   lever: np.ndarray) -> tuple[pin.GeometryModel, int, int] | None:
    """``(two-geometry model: the cylinder standing in for A, then B; the first joint's q index; the second's)`` for
    a pair with an axial stand-in (see the module's docstring), else ``None``: the pair's lever is nonzero on two
    joints, both ancestors of one body B and neither of the other body A, the first (nearer the root) revolute, and A
    a mesh or convex polytope (its vertices bound the cylinder)."""
    from servoplan.robot.checking.proxy import _joint_axis
    from servoplan.robot.checking.spheres import geometry_points

    qs = [int(i) for i in np.flatnonzero(np.asarray(lever) > 0)]
    if len(qs) != 2:
        return None
    joint_of_q = {int(model.joints[j].idx_q): j for j in range(1, model.njoints) if model.joints[j].nq == 1}
    if any(q not in joint_of_q for q in qs):
        return None
    j1, j2 = sorted((joint_of_q[qs[0]], joint_of_q[qs[1]]))
    p = gmodel.collisionPairs[pid]
    objs = [gmodel.geometryObjects[int(p.first)], gmodel.geometryObjects[int(p.second)]]
    carried = [set(int(x) for x in model.supports[int(o.parentJoint)]) for o in objs]
    which = [k for k in range(2) if {j1, j2} <= carried[k] and not ({j1, j2} & carried[1 - k])]
    if len(which) != 1:
        return None
    A, B = objs[1 - which[0]], objs[which[0]]
    ax = _joint_axis(model.joints[j1])
    V = geometry_points(A.geometry)
    if ax is None or ax[0] != "R" or V is None:
        return None
    # the axis of j1 in A's geometry frame (fixed: the joints above j1 carry both bodies)
    data = model.createData()
    q = np.clip(np.zeros(model.nq), model.lowerPositionLimit, model.upperPositionLimit)
    q = np.where(np.isfinite(q), q, 0.0)
    pin.forwardKinematics(model, data, q)
    Mj = data.oMi[j1]
    Ma = data.oMi[int(A.parentJoint)] * A.placement
    R, t = np.asarray(Ma.rotation), np.asarray(Ma.translation)
    u = R.T @ (np.asarray(Mj.rotation) @ ax[1])
    o = R.T @ (np.asarray(Mj.translation) - t)
    along = (V - o) @ u
    radial = np.linalg.norm((V - o) - np.outer(along, u), axis=1)
    lo, hi = float(along.min()), float(along.max())
    radius = float(radial.max()) * (1 + 1e-9) + 1e-9
    # the cylinder's frame in A's geometry frame: z along u, centred on the axis mid-way along A's extent
    z = u / np.linalg.norm(u)
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    Rc = np.column_stack([x, np.cross(z, x), z])
    Mc = pin.SE3(Rc, o + z * (0.5 * (lo + hi)))
    cyl = coal.Cylinder(radius, max(hi - lo, 1e-9) * (1 + 1e-9))
    out = pin.GeometryModel()
    out.addGeometryObject(pin.GeometryObject(f"{A.name}/axial", int(A.parentJoint), A.placement * Mc, cyl))
    out.addGeometryObject(B.copy())
    out.addCollisionPair(pin.CollisionPair(0, 1))
    return out, int(model.joints[j1].idx_q), int(model.joints[j2].idx_q)


def build_axial_table(model: pin.Model, gmodel: pin.GeometryModel, pid: int, lever: np.ndarray,
                      base_q: np.ndarray, max_calls: int = MAX_CALLS) -> PairTable | None:
    """The 1-D free table of pair ``pid`` over its second joint, proven on its axial stand-in (``axial_stand_in``):
    it holds for every value of the first joint (``any_q``). ``None`` without a stand-in."""
    stand = axial_stand_in(model, gmodel, pid, lever)
    if stand is None:
        return None
    gm2, q1, q2 = stand
    lever2 = np.array(lever, dtype=float)
    lever2[q1] = 0.0
    margin = float(gmodel.createData().collisionRequests[pid].security_margin)
    p = gmodel.collisionPairs[pid]
    tb = _table(model, gm2, 0, lever2, base_q, max_calls, margin)
    if tb is None:
        return None
    return PairTable((int(p.first), int(p.second)), tb.q, tb.lo, tb.width, tb.n, tb.periodic, tb.free, tb.calls,
                     any_q=q1)


def build_pair_table(model: pin.Model, gmodel: pin.GeometryModel, pid: int, lever: np.ndarray,
                     base_q: np.ndarray, max_calls: int = MAX_CALLS) -> PairTable | None:
    """The free table of collision pair ``pid`` (two robot geometries) whose lever row ``lever`` (nq,) is nonzero on
    one or two joints; ``None`` for another pair. ``base_q``: any in-limits configuration (the other joints do not
    move the pair). At most ``max_calls`` exact distances (coarse levels first): cells left over stay undecided;
    ``None`` when the budget does not cover the first grid (such a table would prove nearly nothing)."""
    margin = float(gmodel.createData().collisionRequests[pid].security_margin)
    return _table(model, gmodel, pid, lever, base_q, max_calls, margin)


def _table(model: pin.Model, gmodel: pin.GeometryModel, pid: int, lever: np.ndarray, base_q: np.ndarray,
           max_calls: int, margin: float) -> PairTable | None:
    """``build_pair_table`` on pair ``pid`` of ``gmodel`` with the security margin ``margin``: from the disk cache,
    else built (``_quadtree``) and stored."""
    joints = [int(i) for i in np.flatnonzero(np.asarray(lever) > 0)]
    axes = [_axis(model, qi, float(lever[qi])) for qi in joints]
    if not 1 <= len(joints) <= 2 or any(a is None for a in axes) or start_cells(axes) > max_calls:
        return None  # (a first grid over budget: the table would prove nearly nothing)
    p = gmodel.collisionPairs[pid]
    gdata = gmodel.createData()
    gdata.collisionRequests[pid].security_margin = margin
    key = _key(model, gmodel, pid, lever, margin, max_calls)
    path = _cache_path(key)
    lo = tuple(a[0] for a in axes)  # type: ignore[index]
    width = tuple(a[1] for a in axes)  # type: ignore[index]
    n = tuple(a[2] for a in axes)  # type: ignore[index]
    periodic = tuple(a[3] for a in axes)  # type: ignore[index]
    geoms = (int(p.first), int(p.second))
    if path is not None and path.is_file():
        try:
            with np.load(path) as z:
                free, calls = z["free"].astype(np.uint8), int(z["calls"])
            if free.shape == (n[0], n[1] if len(n) > 1 else 1):
                return PairTable(geoms, tuple(joints), lo, width, n, periodic, free, calls)
        except (OSError, ValueError, KeyError):
            pass
    free, calls = _quadtree(model, gmodel, gdata, pid, joints, lever, base_q, lo, width, n, margin, max_calls)
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
            np.savez_compressed(tmp, free=free, calls=np.int64(calls))
            os.replace(tmp, path)
        except OSError:
            pass
    return PairTable(geoms, tuple(joints), lo, width, n, periodic, free, calls)


def _quadtree(model: pin.Model, gmodel: pin.GeometryModel, gdata: pin.GeometryData, pid: int, joints: list[int],
              lever: np.ndarray, base_q: np.ndarray, lo: tuple[float, ...], width: tuple[float, ...],
              n: tuple[int, ...], margin: float, max_calls: int) -> tuple[np.ndarray, int]:
    """The free cells (n0, n1) uint8 and the cells measured: cells refined coarse to fine where unproven.

    A cell is measured first on the convex hulls of the pair's meshes (~15 us against ~400 us for the meshes on the
    UR5; a hull contains its mesh, so hulls apart by more than the pad prove the meshes apart), then on the meshes
    where the hulls do not prove it: the table, and what each cell costs the budget, are those of the meshes."""
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.checking.mesh import geometry_hull

    gdata = CollisionChecker._history_free(gdata)
    pair = gmodel.collisionPairs[pid]
    ends = (int(pair.first), int(pair.second))
    hulls = [geometry_hull(gmodel.geometryObjects[g].geometry) for g in ends]
    stand = [h if h is not None else gmodel.geometryObjects[g].geometry for h, g in zip(hulls, ends, strict=True)]
    use_hulls = any(h is not None for h in hulls)
    hreq = coal.DistanceRequest()
    data = model.createData()
    d = len(joints)
    nn = (n[0], n[1] if d > 1 else 1)
    lev = [float(lever[q]) for q in joints] + [0.0] * (2 - d)
    wid = list(width) + [0.0] * (2 - d)
    # level 0: cells of 2^START_LEVELS finest cells a side (fewer along a short axis); each level halves the cells
    # of every axis that still has room
    shift = [min(START_LEVELS, int(round(math.log2(nn[k])))) for k in range(2)]
    depth = max(shift)
    free = np.zeros(nn, dtype=np.uint8)
    q = np.array(base_q, dtype=float)
    # cells of the current level as (i0, i1, s0, s1): finest-index origin and size in finest cells
    size0 = [1 << shift[0], 1 << shift[1]]
    todo = [(i0, i1) for i0 in range(0, nn[0], size0[0]) for i1 in range(0, nn[1], size0[1])]
    size = size0
    calls = 0
    pad_finest = sum(lev[k] * 0.5 * wid[k] * (1 + WIDTH_SLACK) for k in range(2))
    for level in range(depth + 1):
        nxt: list[tuple[int, int]] = []
        finest = size[0] == 1 and size[1] == 1
        for i0, i1 in todo:
            if calls >= max_calls:
                break
            half = [0.5 * size[k] * wid[k] * (1 + WIDTH_SLACK) for k in range(2)]
            for k in range(d):
                q[joints[k]] = lo[k] + ((i0, i1)[k] + 0.5 * size[k]) * width[k]
            pin.updateGeometryPlacements(model, data, gmodel, gdata, q)
            calls += 1
            pad = lev[0] * half[0] + lev[1] * half[1]
            if use_hulls:
                Ma, Mb = gdata.oMg[ends[0]], gdata.oMg[ends[1]]
                hres = coal.DistanceResult()
                coal.distance(stand[0], coal.Transform3s(Ma.rotation, Ma.translation), stand[1],
                              coal.Transform3s(Mb.rotation, Mb.translation), hreq, hres)
                if float(hres.min_distance) > pad + margin + DIST_EPS:
                    free[i0:i0 + size[0], i1:i1 + size[1]] = 1
                    continue
            pin.computeDistance(gmodel, gdata, pid)
            dist = float(gdata.distanceResults[pid].min_distance)
            if dist > pad + margin + DIST_EPS:
                free[i0:i0 + size[0], i1:i1 + size[1]] = 1
                continue
            # no finest cell inside can be proven when the distance nowhere in this cell reaches the finest proof's
            if finest or dist + pad <= pad_finest + margin + DIST_EPS \
                    or (dist <= margin and level >= depth - COLLIDING_LEVELS):
                continue
            s0, s1 = max(1, size[0] // 2), max(1, size[1] // 2)
            for a in range(i0, i0 + size[0], s0):
                for b in range(i1, i1 + size[1], s1):
                    nxt.append((a, b))
        todo = nxt
        size = [max(1, size[0] // 2), max(1, size[1] // 2)]
        if not todo:
            break
    return free, calls
