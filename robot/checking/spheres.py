"""A compiled sphere stage in front of the exact checker: conservative sphere covers, a batched numba kernel, and
``SphereCollisionChecker`` whose verdicts are the exact (coal) checker's.

The cover (``fit_cover``). Every robot collision geometry gets a set of *fine* spheres in its parent joint's frame
whose union contains the geometry as coal tests it:

* solid primitives (coal treats them as solids):
  - a sphere is its own cover (exact);
  - a capsule of radius r and half-length h: spheres centred on its axis segment at spacing 2 delta, ends included,
    radius sqrt(r^2 + delta^2) (a capsule point projects onto the axis within delta of a centre, at most r off it);
  - a box or a cylinder: the cells of a regular grid over its bounding box that meet the solid, each by its
    circumscribed sphere (every point of the solid lies in a kept cell);
* meshes (coal tests a mesh as its triangles): the triangles, split until no edge is longer than
  ``SphereOptions.max_edge``, are covered greedily by spheres centred *inside* the surface (well-spread centroids
  pushed inwards along their normals, kept where the mesh's winding number says inside), each with the radius of its
  distance to the nearest vertex plus ``tolerance``, so that it sticks out of the surface by about ``tolerance``;
  what they leave (sharp rims, thin parts) is covered by clusters of triangles split top-down (``cover_triangles``).
  Every sphere is then shrunk to the farthest vertex of the triangles assigned to it. A sphere is convex, so it
  contains every triangle whose three vertices it contains: the cover contains every face point, not only the
  vertices, with no further inflation;
* anything else (convex polytopes, height fields): the sphere through its vertices, or its local AABB's.

Every radius is grown by ``RADIUS_PAD`` (float slack of two FK implementations and of coal's narrow phase). The
hierarchy: link -> geometry -> mid -> fine. A geometry's *coarse* sphere contains all its fine spheres, a link's
sphere (one per joint that carries geometry) its geometries' coarse spheres, and each *mid* sphere (``mid_spheres``)
a spatially close group of at most ``MID_SIZE`` fine spheres of one geometry; a test that clears an enclosing sphere
clears everything inside it, so the hierarchical kernel and the flat NumPy reference give the same verdicts. Fitted
geometry covers are kept on disk by content (``geometry_fit``: ``$SERVOPLAN_CACHE_DIR/covers``, default
``~/.cache/servoplan/covers``; ``SERVOPLAN_CACHE_DIR=off`` disables it). The MBM UR5's first checker takes ~28 s
once on the 2-core machine (its default fit ~6 s, its close pairs' tight covers ~18 s, its pair tables ~3 s), then
milliseconds: the fit's steps run compiled (winding numbers with a far field, ``winding_numbers``; each candidate's
held triangles through a vertex grid, ``_sparse_cover``, rather than a (vertices x candidates) matrix of ~0.2 GB).

Inner spheres (``inner_spheres``). Balls *inside* each geometry, at least ``RADIUS_PAD`` deep: the solid primitives'
inscribed balls, and for closed meshes (``watertight``) balls around centres the winding number puts inside, with
the radius of their distance to the surface. An inner ball meeting an obstacle eroded by ``RADIUS_PAD`` proves the
contact without coal (for a mesh only against an obstacle wider than the mesh's enclosing sphere, which cannot lie
wholly inside the surface coal tests; ``SphereStage._inner_tables``), as do two solid links' inner balls meeting.

Obstacles are the checker's own scene solids (after its box merging), kept exact where a point-to-solid distance is
closed-form (box, sphere, cylinder, capsule, half-space; the floor slab is a box) and replaced by an enclosing
oriented box otherwise (meshes: the box of their vertices in their principal frame contains every triangle).
Checked pairs are exactly the exact checker's collision pairs (self pairs not disabled by the SRDF, every moving
geometry against every obstacle and the floor).

Soundness. If no fine sphere of a checked pair's robot geometry meets the other geometry (its fine spheres for a
robot-robot pair), the pair is apart by more than ``RADIUS_PAD``: "free by spheres" implies "free exactly". The
kernel sorts each configuration into apart (0), proven colliding (2) and undecided (1, with the pairs it could not
decide: ``SphereStage.classify``); ``SphereCollisionChecker`` gives the undecided ones the exact checker's own coal
call, so its verdicts are the exact checker's. Motion checks visit the same interpolation points as
``CollisionChecker``'s, in the same orders, through its ``_scan`` hook: the kernel runs through the points in one
call and stops at the first one it does not clear.

Close pairs. Robot-robot pairs whose default spheres (the obstacles left out) touch while coal says they are apart on
more than ``CLOSE_SHARE`` of random configurations (links that stay closer than the cover sticks out, e.g. the UR5's
base and upper arm, 6-16 mm apart) are tested with tight copies of their two geometries (``close_cover``, appended to
the kernel cover: ``SphereStage.refine``): tight (a quarter of the pair's measured clearance, down to
``CLOSE_TOL_MIN``) on the triangles that came near the partner on those configurations, the default fit elsewhere. A
pair still touching on more than 90 % of configurations after that (``SphereCollisionChecker.persistent_pairs``) is
left to coal on every configuration the spheres do not prove colliding.

The floor. Over a floor (the scene's, or a floor box under the base: ``floor_height``), a moving mesh whose default
spheres reach below the floor's plane while the mesh stays above it on more than ``CLOSE_SHARE`` of random
configurations gets a cover tight near the plane (``plane_near``, ``part_tight_cover``): a UR5's upper arm keeps its
shoulder end ~30 mm above a floor at its base, where the default spheres reached ~37 mm below the mesh.

Settling. An undecided configuration goes to coal on its undecided pairs alone (the exact checker's own functors,
requests and placements; the other pairs are proven apart by the spheres), each mesh pair first on the convex hulls of
its meshes (``HULL_MARGIN``: hulls apart prove the meshes apart at a tenth of a near miss's mesh cost), which gives the
whole-configuration verdict: 0 disagreements on 28 000 MBM-style and near-contact configurations of the
HP20D and the MBM UR5 and Panda, once the exact checker's requests no longer depend on the queries before them
(``CollisionChecker._history_free``).

Continuous certification (``SphereCollisionChecker.certify_segment``; ``certify_motion`` is its checked public form).
Moving from q to q + d moves a sphere centre by at most ``lever[s] @ |d|`` (``proxy.point_lever``); a sphere padded
by ``h * lever[s] @ |D|`` therefore contains its geometry over the whole interval of half-width h (fraction of the
segment q0 -> q0 + D) around the test configuration. Robot-robot pairs are padded by their relative motion only (the
joints that carry both bodies move them rigidly: ``SphereStage.interval_flags``). Cells tile the segment; padded
spheres clear most of them in one kernel call per level, free tables (in the same call) the robot-robot pairs whose
cell stays in free table cells, coal with padded margins the pairs left (on hulls first; a robot-robot pair's test
covers several cells, ``_PairSpans``); coarse cells are halved rather than sent to coal (a padded mesh test costs
30-70 us, a padded sphere row ~1 us); a cell nothing clears has its centre tested exactly and is halved down to a
minimum (then the segment is not certified). The Lazy PRM certifies its paths so, at cells of its certification
step (what that costs against checking the step's points: ``docs/benchmarks.md``, its known gaps), and it rejects
the grazes those points step over (a UR5 finger tip clipping a shelf over 0.3 mrad between two 0.002 rad points).
The padded spheres alone are also an ``IntervalCertifier`` (``sphere_certifier()``).

Why numba: it installs as a binary wheel with ``pip install -e .`` (the README's two commands), needs no compiler
toolchain, and compiles the kernel to machine code on first use; ``cache=True`` keeps that code on disk
(``__pycache__`` next to this module), so the compile is paid once per machine, not per process.

The kernel's tables travel packed in one float and one int buffer (``pack_tables``): a numba call unboxes each
argument, and ~40 separate arrays cost more per call than a configuration's work.

Conventions: radians, metres; configurations (nq,), batches (n, nq); a kernel flag 1 = "the spheres touch".
"""

from __future__ import annotations

import bisect
import functools
import hashlib
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import coal
import numpy as np
import pinocchio as pin

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking.exact import (
    FLOOR_NAME,
    PAIR_DISTANCE_BOUND,
    CollisionChecker,
    CollisionOptions,
    bisection_order,
)
from servoplan.robot.checking.mesh import geometry_hull, hull_geometry_model
from servoplan.robot.checking.protocol import SphereTables
from servoplan.robot.checking.proxy import _joint_axis, mesh_triangles, points_lever, subdivide_triangles
from servoplan.robot.checking.sphere_kernel import (
    BLOCK,
    SINGLE,
    _nb_classify,
    interval_rows,
    obstacle_rows,
    pack_tables,
    self_pair_rows,
    table_rows,
)
from servoplan.robot.checking.swept import MARGIN_EPS, _chain
from servoplan.robot.model import RobotModel
from servoplan.robot.scene import Scene

try:  # the kernel's compiler; without it the NumPy reference runs (same verdicts, slower)
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a dependency
    numba = None
    HAVE_NUMBA = False

#: every cover radius is grown by this (m): float slack between Pinocchio's FK and the kernel's, and coal's
RADIUS_PAD = 1e-4
#: relative growth of an enclosing (coarse, link) sphere over what it encloses, so that a coarse test is never
#: less conservative than the fine tests it stands for
ENCLOSE_PAD = 1e-9
#: obstacle kinds in the kernel's tables
BOX, SPHERE, CYLINDER, CAPSULE, HALFSPACE = 0, 1, 2, 3, 4
BACKENDS = ("numba", "numpy")


@dataclass(frozen=True)
class SphereOptions:
    """How covers are fitted and which kernel runs.

    Parameters
    ----------
    max_spheres : int
        Most fine spheres per robot geometry (1..256, default 48).
    tolerance : float
        How far a cover may stick out of its geometry (m, default 0.006): for a capsule the excess radius, for a box
        or cylinder the grid cell's half-diagonal (refinement stops below it), for a mesh the starting padding of the
        inner spheres (grown 1.6x while the budget does not suffice).
    max_edge : float
        Mesh triangles are split until no edge is longer than this before clustering (m, default 0.02).
    backend : str
        ``numba`` (compiled kernel, default) or ``numpy`` (the reference: same verdicts, vectorised NumPy).
    """

    max_spheres: int = 48
    tolerance: float = 0.006
    max_edge: float = 0.02
    backend: str = "numba"

    def __post_init__(self) -> None:
        if not isinstance(self.max_spheres, int) or not 1 <= self.max_spheres <= 256:
            raise InvalidRequest("must be an integer in [1, 256]", field="spheres.max_spheres")
        for name in ("tolerance", "max_edge"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidRequest("must be a positive number", field=f"spheres.{name}")
        if self.backend not in BACKENDS:
            raise InvalidRequest(f"must be one of {', '.join(BACKENDS)}", field="spheres.backend")
        if self.backend == "numba" and not HAVE_NUMBA:
            raise InvalidRequest("numba is not installed (pip install numba)", field="spheres.backend")


# ---------------------------------------------------------------------------------------------------------------
# covers of single geometries (each in the geometry's own frame)


def enclosing_ball(points: np.ndarray, iterations: int = 64) -> tuple[np.ndarray, float]:
    """A near-minimal sphere containing ``points`` (m, 3): Badoiu-Clarkson steps towards the farthest point from
    the AABB centre, keeping the best centre; the radius is then the exact largest distance (containment exact)."""
    P = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
    if HAVE_NUMBA:  # (a cover fit takes thousands of these: the NumPy loop below cost ~2 ms each)
        out = np.empty(4)
        _nb_enclosing_ball(P, int(iterations), out)
        return out[:3].copy(), math.sqrt(out[3])
    c = 0.5 * (P.min(axis=0) + P.max(axis=0))
    d2 = np.einsum("ij,ij->i", P - c, P - c)
    best_c, best_r2 = c, float(d2.max())
    for i in range(1, iterations + 1):
        c = c + (P[int(np.argmax(d2))] - c) / (i + 1)
        d2 = np.einsum("ij,ij->i", P - c, P - c)
        r2 = float(d2.max())
        if r2 < best_r2:
            best_c, best_r2 = c, r2
    return best_c, math.sqrt(best_r2)


def _aabb_ball(points: np.ndarray) -> float:
    c = 0.5 * (points.min(axis=0) + points.max(axis=0))
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", points - c, points - c))))


def cover_triangles(tris: np.ndarray, max_spheres: int, stop_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Spheres (centres (k, 3), radii (k,)) whose union contains every triangle of ``tris`` (m, 3, 3).

    Greedy top-down: the cluster with the largest sphere is split at the median triangle centroid along whichever of
    its three principal axes gives the smallest children (sum of squared radii: a ring-shaped slab of a tube is cut
    across the tube, not into half rings), until ``max_spheres`` clusters or every radius < ``stop_radius``.
    """
    tris = np.asarray(tris, dtype=float)
    if tris.ndim != 3 or tris.shape[1:] != (3, 3) or tris.shape[0] == 0:
        raise ValueError("expected a non-empty (m, 3, 3) triangle array")
    cent = tris.mean(axis=1)
    clusters: list[tuple[np.ndarray, float]] = []  # (triangle ids, radius estimate)
    final: list[np.ndarray] = []

    def radius(idx: np.ndarray) -> float:
        return enclosing_ball(tris[idx].reshape(-1, 3), iterations=8)[1]

    clusters.append((np.arange(tris.shape[0]), radius(np.arange(tris.shape[0]))))
    while clusters and len(clusters) + len(final) < max_spheres:
        k = max(range(len(clusters)), key=lambda i: clusters[i][1])
        idx, r = clusters.pop(k)
        if r < stop_radius or idx.size < 2:
            final.append(idx)
            continue
        pts = cent[idx]
        X = pts - pts.mean(axis=0)
        try:
            _, _, Vt = np.linalg.svd(X, full_matrices=False)
        except np.linalg.LinAlgError:
            Vt = np.eye(3)
        best: tuple[float, np.ndarray, np.ndarray, float, float] | None = None
        for axis in Vt:
            order = np.argsort(X @ axis, kind="stable")
            half = idx.size // 2
            a, b = idx[order[:half]], idx[order[half:]]
            ra, rb = radius(a), radius(b)
            score = ra * ra + rb * rb  # a split that does not shrink now may still pay off one level down
            if best is None or score < best[0]:
                best = (score, a, b, ra, rb)
        assert best is not None
        clusters += [(best[1], best[3]), (best[2], best[4])]
    final += [idx for idx, _ in clusters]
    centres, radii = [], []
    for idx in final:
        c, r = enclosing_ball(tris[idx].reshape(-1, 3))
        centres.append(c)
        radii.append(r)
    return np.array(centres, dtype=float), np.array(radii, dtype=float)


def farthest_points(P: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` well-spread rows of P (m, 3): farthest-point sampling from the row nearest the centroid."""
    P = np.ascontiguousarray(P, dtype=float)
    m = P.shape[0]
    if k >= m:
        return np.arange(m)
    first = int(np.argmin(np.einsum("ij,ij->i", P - P.mean(axis=0), P - P.mean(axis=0))))
    if HAVE_NUMBA:
        out = np.empty(k, dtype=np.int64)
        _nb_farthest(P, first, out)
        return out
    picks = [first]
    d2 = np.einsum("ij,ij->i", P - P[first], P - P[first])
    for _ in range(k - 1):
        i = int(np.argmax(d2))
        picks.append(i)
        d2 = np.minimum(d2, np.einsum("ij,ij->i", P - P[i], P - P[i]))
    return np.array(picks, dtype=np.int64)


def _fit_jit(fn: Any) -> Any:
    """The cover fit's compiled helpers (numba, cached on disk like the kernel); plain Python without numba."""
    return numba.njit(cache=True, nogil=True)(fn) if HAVE_NUMBA else fn


@_fit_jit
def _nb_enclosing_ball(P, iterations, out):  # pragma: no cover - compiled
    """``enclosing_ball`` compiled: ``out`` = (centre, squared radius)."""
    m = P.shape[0]
    c = np.empty(3)
    for d in range(3):
        lo, hi = P[0, d], P[0, d]
        for v in range(1, m):
            lo, hi = min(lo, P[v, d]), max(hi, P[v, d])
        c[d] = 0.5 * (lo + hi)
    best = c.copy()
    best_r2 = np.inf
    far = 0
    for i in range(iterations + 1):
        if i > 0:
            for d in range(3):
                c[d] += (P[far, d] - c[d]) / (i + 1)
        r2, far = -1.0, 0
        for v in range(m):
            dx, dy, dz = P[v, 0] - c[0], P[v, 1] - c[1], P[v, 2] - c[2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 > r2:
                r2, far = d2, v
        if r2 < best_r2:
            best_r2 = r2
            best[:] = c
    out[:3] = best
    out[3] = best_r2


@_fit_jit
def _nb_farthest(P, first, out):  # pragma: no cover - compiled
    """``farthest_points`` compiled: ``out`` (k,) the picks, from row ``first``."""
    m = P.shape[0]
    d2 = np.empty(m)
    for v in range(m):
        dx, dy, dz = P[v, 0] - P[first, 0], P[v, 1] - P[first, 1], P[v, 2] - P[first, 2]
        d2[v] = dx * dx + dy * dy + dz * dz
    out[0] = first
    for j in range(1, out.shape[0]):
        i = 0
        for v in range(1, m):
            if d2[v] > d2[i]:
                i = v
        out[j] = i
        for v in range(m):
            dx, dy, dz = P[v, 0] - P[i, 0], P[v, 1] - P[i, 1], P[v, 2] - P[i, 2]
            d2[v] = min(d2[v], dx * dx + dy * dy + dz * dz)


@_fit_jit
def _nb_min_dist(C, V, out):  # pragma: no cover - compiled
    for k in range(C.shape[0]):
        best = np.inf
        for v in range(V.shape[0]):
            dx, dy, dz = C[k, 0] - V[v, 0], C[k, 1] - V[v, 1], C[k, 2] - V[v, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best:
                best = d2
        out[k] = math.sqrt(best)


def _inside(C: np.ndarray, V: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """(m, k) bool: row v of V lies in the ball (C[k], rho[k]) (the NumPy reference of ``_sparse_cover``'s test)."""
    out = np.empty((V.shape[0], C.shape[0]), dtype=bool)
    for a in range(0, V.shape[0], 256):
        d2 = np.einsum("vkj,vkj->vk", C[None] - V[a:a + 256, None], C[None] - V[a:a + 256, None])
        out[a:a + 256] = d2 <= rho[None] ** 2
    return out


def _min_dist(C: np.ndarray, V: np.ndarray, chunk: int = 256) -> np.ndarray:
    """(k,) distance from each row of C to the nearest row of V."""
    out = np.empty(C.shape[0])
    if HAVE_NUMBA:
        C = np.ascontiguousarray(C, dtype=float)
        V = np.ascontiguousarray(V, dtype=float)
        if C.shape[0] * V.shape[0] > 1 << 20:  # the nearest vertex by a k-d tree, its distance as the loop has it
            from scipy.spatial import cKDTree

            _, near = cKDTree(V).query(C)
            _nb_dist_to(C, V, np.asarray(near, dtype=np.int64), out)
        else:
            _nb_min_dist(C, V, out)
        return out
    for a in range(0, C.shape[0], chunk):
        D = np.einsum("kij,kij->ki", C[a:a + chunk, None] - V[None], C[a:a + chunk, None] - V[None])
        out[a:a + chunk] = np.sqrt(D.min(axis=1))
    return out


@_fit_jit
def _nb_dist_to(C, V, near, out):  # pragma: no cover - compiled
    for k in range(C.shape[0]):
        v = near[k]
        dx, dy, dz = C[k, 0] - V[v, 0], C[k, 1] - V[v, 1], C[k, 2] - V[v, 2]
        out[k] = math.sqrt(dx * dx + dy * dy + dz * dz)


@_fit_jit
def _nb_winding(C, T, gstart, gstop, gcent, grad, garea, gpos, far, out):  # pragma: no cover - compiled
    """Winding numbers at points C (k, 3) of triangles T (m, 3, 3) sorted into spatial groups (rows
    ``gstart[g]:gstop[g]``, enclosing sphere ``gcent[g]``, ``grad[g]``): a group farther than ``far`` times its
    radius counts as its area vector ``garea[g]`` (half the sum of the triangles' cross products) at its
    area-weighted centroid ``gpos[g]`` (the dipole term of its solid angle), the others triangle by triangle
    (Van Oosterom-Strackee)."""
    for k in range(C.shape[0]):
        x, y, z = C[k, 0], C[k, 1], C[k, 2]
        total = 0.0
        for g in range(gstart.shape[0]):
            dx, dy, dz = gcent[g, 0] - x, gcent[g, 1] - y, gcent[g, 2] - z
            d2 = dx * dx + dy * dy + dz * dz
            if d2 > (far * grad[g]) ** 2:
                px, py, pz = gpos[g, 0] - x, gpos[g, 1] - y, gpos[g, 2] - z
                r2 = px * px + py * py + pz * pz
                total += 0.25 * (garea[g, 0] * px + garea[g, 1] * py + garea[g, 2] * pz) / (r2 * math.sqrt(r2))
                continue
            for m in range(gstart[g], gstop[g]):
                ax, ay, az = T[m, 0, 0] - x, T[m, 0, 1] - y, T[m, 0, 2] - z
                bx, by, bz = T[m, 1, 0] - x, T[m, 1, 1] - y, T[m, 1, 2] - z
                cx, cy, cz = T[m, 2, 0] - x, T[m, 2, 1] - y, T[m, 2, 2] - z
                la = math.sqrt(ax * ax + ay * ay + az * az)
                lb = math.sqrt(bx * bx + by * by + bz * bz)
                lc = math.sqrt(cx * cx + cy * cy + cz * cz)
                num = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
                den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (bx * cx + by * cy + bz * cz) * la
                       + (cx * ax + cy * ay + cz * az) * lb)
                total += math.atan2(num, den)
        out[k] = total / (2 * math.pi)


#: triangles per group of the winding-number far field, and the distance (in group radii) beyond which a group counts
#: as its dipole (relative error ~ (1 / WINDING_FAR)^2 of that group's solid angle)
WINDING_GROUP = 48
WINDING_FAR = 6.0


def winding_numbers(C: np.ndarray, tris: np.ndarray, chunk: int = 64) -> np.ndarray:
    """(k,) generalized winding number of the triangle soup ``tris`` (m, 3, 3) at points C (k, 3): ~1 inside a closed
    outward-oriented mesh, ~0 outside (Van Oosterom-Strackee solid angles).

    Compiled (numba), the triangles grouped spatially and far groups taken by their dipole term (``WINDING_FAR``):
    close to the exact sum (the tests compare them) at a fraction of its cost on meshes of 10^4-10^5 triangles. The
    cover fit uses it only to keep candidate centres inside the surface (tightness, not containment: every sphere's
    radius is set from the vertices it must contain). Without numba: the exact sum in NumPy."""
    C = np.ascontiguousarray(C, dtype=float).reshape(-1, 3)
    tris = np.ascontiguousarray(tris, dtype=float)
    if HAVE_NUMBA:
        cent = tris.mean(axis=1)
        groups = _split(cent, np.arange(tris.shape[0]), WINDING_GROUP)
        order = np.concatenate(groups)
        T = np.ascontiguousarray(tris[order])
        sizes = np.array([g.size for g in groups], dtype=np.int64)
        gstop = np.cumsum(sizes)
        gstart = gstop - sizes
        cross = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])  # twice the area vectors
        area = 0.5 * np.linalg.norm(cross, axis=1)
        Tc = T.mean(axis=1)
        gcent = np.empty((len(groups), 3))
        grad = np.empty(len(groups))
        garea = np.add.reduceat(cross, gstart, axis=0)
        warea = np.add.reduceat(area, gstart)
        gpos = np.add.reduceat(Tc * area[:, None], gstart, axis=0)
        for g in range(len(groups)):
            P = T[gstart[g]:gstop[g]].reshape(-1, 3)
            gcent[g] = 0.5 * (P.min(axis=0) + P.max(axis=0))
            grad[g] = float(np.sqrt(np.max(np.einsum("ij,ij->i", P - gcent[g], P - gcent[g]))))
        gpos = np.where(warea[:, None] > 0, gpos / np.maximum(warea, 1e-300)[:, None], gcent)
        out = np.empty(C.shape[0])
        _nb_winding(C, T, gstart, gstop, gcent, grad, garea, gpos, WINDING_FAR, out)
        return out
    return winding_numbers_exact(C, tris, chunk)


def winding_numbers_exact(C: np.ndarray, tris: np.ndarray, chunk: int = 64) -> np.ndarray:
    """``winding_numbers`` as the exact sum over every triangle, in NumPy (the reference)."""
    out = np.empty(C.shape[0])
    for a in range(0, C.shape[0], chunk):
        X = tris[None, :, :, :] - C[a:a + chunk, None, None, :]  # (k, m, 3, 3)
        L = np.linalg.norm(X, axis=3)
        A, B, D = X[:, :, 0], X[:, :, 1], X[:, :, 2]
        la, lb, ld = L[:, :, 0], L[:, :, 1], L[:, :, 2]
        num = np.einsum("kmi,kmi->km", A, np.cross(B, D))
        den = (la * lb * ld + np.einsum("kmi,kmi->km", A, B) * ld + np.einsum("kmi,kmi->km", B, D) * la
               + np.einsum("kmi,kmi->km", D, A) * lb)
        out[a:a + chunk] = np.arctan2(num, den).sum(axis=1) / (2 * math.pi)
    return out


@_fit_jit
def _nb_ball_triangles(C, rho, V, T, lo, h, dims, cstart, citems, vtstart, vtitems):  # pragma: no cover - compiled
    """For each ball (C[c], rho[c]) the triangles of T whose three vertices (rows of V) it holds, by the same test as
    ``_inside``: (start (k + 1,), items) in CSR. The vertices are found through a grid of cell ``h`` from ``lo``
    (``dims`` cells per axis; cell q holds ``citems[cstart[q]:cstart[q + 1]]``), the triangles through each held
    vertex's (``vtstart``, ``vtitems``), each counted once (from its first vertex)."""
    k, nv = C.shape[0], V.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    stamp = np.full(nv, -1, dtype=np.int64)
    held = np.empty(max(nv, 1), dtype=np.int64)
    start = np.zeros(k + 1, dtype=np.int64)
    items = np.empty(4096, dtype=np.int64)
    n_items = 0
    for c in range(k):
        r2 = rho[c] * rho[c]
        r = rho[c] * (1.0 + 1e-9) + 1e-12  # the cells' range, a hair wider than the ball (float rounding)
        x, y, z = C[c, 0], C[c, 1], C[c, 2]
        i0, i1 = max(0, int(math.floor((x - r - lo[0]) / h))), min(nx - 1, int(math.floor((x + r - lo[0]) / h)))
        j0, j1 = max(0, int(math.floor((y - r - lo[1]) / h))), min(ny - 1, int(math.floor((y + r - lo[1]) / h)))
        l0, l1 = max(0, int(math.floor((z - r - lo[2]) / h))), min(nz - 1, int(math.floor((z + r - lo[2]) / h)))
        nh = 0
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for q in range((i * ny + j) * nz + l0, (i * ny + j) * nz + l1 + 1):
                    for a in range(cstart[q], cstart[q + 1]):
                        v = citems[a]
                        dx, dy, dz = x - V[v, 0], y - V[v, 1], z - V[v, 2]
                        if dx * dx + dy * dy + dz * dz <= r2:
                            stamp[v] = c
                            held[nh] = v
                            nh += 1
        for a in range(nh):
            v = held[a]
            for b in range(vtstart[v], vtstart[v + 1]):
                t = vtitems[b]
                if T[t, 0] == v and stamp[T[t, 1]] == c and stamp[T[t, 2]] == c:
                    if n_items == items.shape[0]:
                        grown = np.empty(2 * n_items, dtype=np.int64)
                        grown[:n_items] = items
                        items = grown
                    items[n_items] = t
                    n_items += 1
        start[c + 1] = n_items
    return start, items[:n_items]


@_fit_jit
def _nb_greedy_sparse(cstart, citems, tstart, titems, budget, owner, chosen):  # pragma: no cover - compiled
    """``_greedy_cover`` on the held triangles of each candidate (``cstart``, ``citems``) and the candidates holding
    each triangle (``tstart``, ``titems``): the same gains, choices and owners, in time linear in their count."""
    k = cstart.shape[0] - 1
    gain = cstart[1:] - cstart[:-1]
    n = 0
    while n < budget:
        best = 0
        for c in range(1, k):
            if gain[c] > gain[best]:
                best = c
        if gain[best] <= 0:
            break
        for a in range(cstart[best], cstart[best + 1]):
            t = citems[a]
            if owner[t] < 0:
                owner[t] = n
                for b in range(tstart[t], tstart[t + 1]):
                    gain[titems[b]] -= 1
        chosen[n] = best
        n += 1
    return n


@_fit_jit
def _nb_csr(rows, n_rows):  # pragma: no cover - compiled
    """``_csr`` compiled (a counting sort)."""
    start = np.zeros(n_rows + 1, dtype=np.int64)
    for r in rows:
        start[r + 1] += 1
    for r in range(n_rows):
        start[r + 1] += start[r]
    fill = start[:-1].copy()
    order = np.empty(rows.shape[0], dtype=np.int64)
    for i in range(rows.shape[0]):
        order[fill[rows[i]]] = i
        fill[rows[i]] += 1
    return start, order


def _csr(rows: np.ndarray, n_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """(start (n_rows + 1,), order): the positions of ``rows`` (int, in [0, n_rows)) grouped by row, in their order
    within each row."""
    return _nb_csr(np.ascontiguousarray(rows, dtype=np.int64), int(n_rows))


#: cells per axis of the vertex grid of ``_sparse_cover`` (at most; the mesh's longest side is cut into this many)
COVER_GRID = 48


def _sparse_cover(C: np.ndarray, rho: np.ndarray, V: np.ndarray, T: np.ndarray, budget: int,
                  owner: np.ndarray) -> list[int]:
    """``_greedy_cover(_inside(C, V, rho), T, budget, owner)`` without the (V, k) matrix: each candidate's held
    triangles found through a vertex grid (compiled). A mesh cover has ~10^5 vertices and ~2000 candidates, each
    holding a few thousand: the dense matrix cost ~0.2 GB and ~1 s a fit."""
    C = np.ascontiguousarray(C, dtype=float)
    V = np.ascontiguousarray(V, dtype=float)
    T = np.ascontiguousarray(T, dtype=np.int64)
    lo = V.min(axis=0)
    h = max(float((V.max(axis=0) - lo).max()) / COVER_GRID, 1e-9)
    ijk = np.minimum(((V - lo) / h).astype(np.int64), COVER_GRID)
    dims = ijk.max(axis=0) + 1
    cstart, citems = _csr((ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2], int(np.prod(dims)))
    vtstart, vt = _csr(T.ravel(), V.shape[0])
    start, items = _nb_ball_triangles(C, np.ascontiguousarray(rho, dtype=float), V, T, lo, h, dims, cstart, citems,
                                      vtstart, vt // 3)
    tstart, torder = _csr(items, T.shape[0])
    holders = np.repeat(np.arange(C.shape[0], dtype=np.int64), np.diff(start))[torder]
    chosen = np.zeros(max(budget, 1), dtype=np.int64)
    n = _nb_greedy_sparse(start, items, tstart, holders, int(budget), owner, chosen)
    return [int(v) for v in chosen[:n]]


def _greedy_cover(held: np.ndarray, T: np.ndarray, budget: int, owner: np.ndarray) -> list[int]:
    """Greedy set cover (the NumPy reference of ``_sparse_cover``): repeatedly the candidate (column of ``held``
    (V, k): which candidates' balls hold each vertex) holding the most not yet covered triangles (rows of ``T`` (m,
    3), vertex ids: covered when all three are held), the first of equals, until ``budget`` candidates or none
    gains; ``owner`` (m,) gets each covered triangle's position in the returned list."""
    cov = held[T[:, 0]] & held[T[:, 1]] & held[T[:, 2]]  # (triangles, candidates)
    gain = cov.sum(axis=0).astype(np.int64)
    covered = np.zeros(T.shape[0], dtype=bool)
    out: list[int] = []
    while len(out) < budget:
        k = int(np.argmax(gain))
        if gain[k] <= 0:
            break
        new = cov[:, k] & ~covered
        owner[new] = len(out)
        covered |= new
        out.append(k)
        gain -= cov[new].sum(axis=0)
    return out


def cover_mesh(tris: np.ndarray, max_spheres: int, tolerance: float, seeds: int = 160, attempts: int = 6,
               orig: np.ndarray | None = None, surface: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Spheres containing every triangle of ``tris`` (m, 3, 3), centred inside the surface where it is thick.

    ``orig``: the whole mesh's triangles when ``tris`` is a subdivision of it or of a part of it (the inside test);
    ``surface`` (k, 3): points spread over the whole mesh (its subdivided vertices) when ``tris`` covers a part of it
    only. A candidate's radius is bounded by its distance to those too: covering part of a mesh (``close_cover``), a
    centre deep inside a tube whose nearest vertices of that part are far away would otherwise get a sphere that
    pokes out through the rest of the surface (a 0.14 m sphere in the UR5's 0.05 m forearm, touching the gripper
    70 mm away).

    Candidates: well-spread triangle centroids pushed inwards along their normals (oriented by the mesh's signed
    volume) by depths from ``tolerance`` up to the mesh's size; each gets the radius (its distance to the nearest
    vertex) + ``tolerance``, so it sticks out of the surface by about ``tolerance`` only. A greedy set cover keeps the
    candidate that contains the most not yet covered triangles (all three vertices inside) until every triangle is
    covered or the budget is spent; then each kept sphere shrinks to the farthest vertex of the triangles assigned
    to it. What the candidates leave uncovered (thin features, sharp rims) goes to ``cover_triangles``. When the
    budget does not suffice, ``tolerance`` grows by 1.6x and the fit is repeated (``attempts`` times, then the
    triangle clusters alone). Containment is by construction: every triangle's vertices lie in its sphere.
    """
    tris = np.asarray(tris, dtype=float)
    m = tris.shape[0]
    V, inv = np.unique(np.round(tris.reshape(-1, 3), 12), axis=0, return_inverse=True)
    T = inv.reshape(m, 3)
    V = tris.reshape(-1, 3)[np.unique(inv, return_index=True)[1]]  # exact coordinates of each unique vertex
    cent = tris.mean(axis=1)
    nrm = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    area = np.linalg.norm(nrm, axis=1)
    ok = area > 1e-14
    nrm[ok] /= area[ok, None]
    whole = tris if orig is None else np.asarray(orig, dtype=float)  # a part's own signed volume means nothing
    sign = 1.0 if np.einsum("ij,ij->i", whole[:, 0], np.cross(whole[:, 1], whole[:, 2])).sum() >= 0 else -1.0
    nrm = sign * nrm  # outward normals
    size = _aabb_ball(V)
    picks = farthest_points(cent[ok] if ok.any() else cent, seeds)
    seed_c = (cent[ok] if ok.any() else cent)[picks]
    seed_n = (nrm[ok] if ok.any() else nrm)[picks]
    tol = tolerance
    coarse_tris = tris if orig is None else orig
    Vr = V if surface is None else np.concatenate([V, surface])
    wind: np.ndarray | None = None
    for _ in range(attempts):
        if wind is not None and tol != tolerance:
            wind = None
        depths = tol * 2.0 ** np.arange(0, 12)
        depths = depths[depths <= size]
        if depths.size == 0:
            depths = np.array([tol])
        C = (seed_c[:, None, :] - seed_n[:, None, :] * depths[None, :, None]).reshape(-1, 3)
        if wind is None:  # keep the candidates inside the surface (a centre outside would stick out by its radius)
            wind = winding_numbers(C, coarse_tris) * sign
        C = C[wind > 0.5] if (wind > 0.5).any() else C
        rho = _min_dist(C, Vr) + tol
        budget = max(1, max_spheres - 2)  # keep a little for the leftovers
        owner = np.full(m, -1, dtype=np.int64)
        if HAVE_NUMBA:
            chosen = _sparse_cover(C, rho, V, T, budget, owner)
        else:
            chosen = _greedy_cover(_inside(C, V, rho), T, budget, owner)
        covered = owner >= 0
        left = np.flatnonzero(~covered)
        room = max_spheres - len(chosen)
        if left.size and room <= 0:
            tol *= 1.6
            continue
        # each kept sphere shrinks to the farthest vertex of the triangles it owns
        centres = list(C[chosen]) if chosen else []
        r2 = np.zeros(len(chosen))
        if chosen:
            own = np.flatnonzero(covered)
            D = V[T[own]] - C[np.asarray(chosen)[owner[own]]][:, None, :]  # (covered, 3 vertices, 3)
            np.maximum.at(r2, owner[own], np.einsum("tvj,tvj->tv", D, D).max(axis=1))
        radii = [float(r) for r in np.sqrt(r2)]
        if left.size:
            lc, lr = cover_triangles(tris[left], room, tol)
            if lr.max() > 4 * tol and room < max_spheres:  # the leftovers would need big spheres: coarser try
                tol *= 1.6
                continue
            centres += list(lc)
            radii += list(lr)
        return np.array(centres, dtype=float).reshape(-1, 3), np.array(radii, dtype=float)
    return cover_triangles(tris, max_spheres, tolerance)


def _grid_cover(half: np.ndarray, max_spheres: int, tolerance: float,
                keep: Any) -> tuple[np.ndarray, np.ndarray]:
    """Circumscribed spheres of the cells of a grid over the box [-half, half] that ``keep(centres, cell_radius)``
    says may meet the solid; the finest grid (cubic-ish cells) with at most ``max_spheres`` kept cells, stopping once
    the cell half-diagonal is below ``tolerance``."""
    half = np.maximum(np.asarray(half, dtype=float), 1e-12)
    best = None
    lo_s, hi_s = 1e-4, float(2 * half.max())  # cell edge range
    for _ in range(40):  # bisect on the cell edge: the smallest one whose kept cells fit the budget
        s = hi_s if best is None and lo_s >= hi_s else math.sqrt(lo_s * hi_s)
        n = np.maximum(1, np.ceil(2 * half / s - 1e-9)).astype(int)
        cell = 2 * half / n
        r = 0.5 * float(np.linalg.norm(cell))
        axes = [-half[i] + cell[i] * (np.arange(n[i]) + 0.5) for i in range(3)]
        if int(np.prod(n)) > 50_000:
            lo_s = s
            continue
        C = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        C = C[keep(C, r)]
        if C.shape[0] <= max_spheres:
            best = (C, r)
            hi_s = s
            if r <= tolerance:
                break
        else:
            lo_s = s
        if hi_s / lo_s < 1.02:
            break
    if best is None:  # one cell: the circumscribed sphere of the whole box
        return np.zeros((1, 3)), np.array([float(np.linalg.norm(half))])
    C, r = best
    return C, np.full(C.shape[0], r)


def cover_box(half: np.ndarray, max_spheres: int, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Covering spheres of a solid box of half extents ``half`` (every grid cell is inside it)."""
    return _grid_cover(half, max_spheres, tolerance, lambda C, r: np.ones(C.shape[0], dtype=bool))


def cover_cylinder(radius: float, half_length: float, max_spheres: int,
                   tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Covering spheres of a solid cylinder along local z: grid cells whose centre is within a cell radius of it."""
    def keep(C: np.ndarray, r: float) -> np.ndarray:
        d = np.hypot(np.maximum(np.hypot(C[:, 0], C[:, 1]) - radius, 0.0),
                     np.maximum(np.abs(C[:, 2]) - half_length, 0.0))
        return d <= r
    return _grid_cover(np.array([radius, radius, half_length]), max_spheres, tolerance, keep)


def cover_capsule(radius: float, half_length: float, max_spheres: int,
                  tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """Spheres on the axis segment at spacing 2 delta (both ends included), radius sqrt(r^2 + delta^2)."""
    if half_length <= 0:
        return np.zeros((1, 3)), np.array([radius])
    k = 1  # k intervals, k + 1 spheres
    while k + 1 < max_spheres:
        delta = half_length / k
        if math.sqrt(radius * radius + delta * delta) - radius <= tolerance:
            break
        k += 1
    delta = half_length / k
    C = np.zeros((k + 1, 3))
    C[:, 2] = np.linspace(-half_length, half_length, k + 1)
    return C, np.full(k + 1, math.sqrt(radius * radius + delta * delta))


def geometry_points(geom: coal.CollisionGeometry) -> np.ndarray | None:
    """Vertices of a mesh or convex polytope (m, 3) in its own frame, else ``None``."""
    for attr in ("vertices", "points"):
        fn = getattr(geom, attr, None)
        if fn is None:
            continue
        try:
            V = np.asarray(fn(), dtype=float).reshape(-1, 3)
        except (TypeError, ValueError, RuntimeError):
            continue
        if V.shape[0]:
            return V
    return None


def cover_geometry(geom: coal.CollisionGeometry, options: SphereOptions) -> tuple[np.ndarray, np.ndarray]:
    """Fine covering spheres of one coal geometry in its own frame: centres (k, 3), radii (k,) (m, before padding)."""
    ms, tol = options.max_spheres, options.tolerance
    if isinstance(geom, coal.Sphere):
        return np.zeros((1, 3)), np.array([float(geom.radius)])
    if isinstance(geom, coal.Capsule):
        return cover_capsule(float(geom.radius), float(geom.halfLength), ms, tol)
    if isinstance(geom, coal.Box):
        return cover_box(np.asarray(geom.halfSide, dtype=float), ms, tol)
    if isinstance(geom, coal.Cylinder):
        return cover_cylinder(float(geom.radius), float(geom.halfLength), ms, tol)
    if isinstance(geom, coal.BVHModelBase) and int(geom.num_tris) > 0:
        orig = mesh_triangles(geom)
        return cover_mesh(subdivide_triangles(orig, options.max_edge), ms, tol, orig=orig)
    V = geometry_points(geom)
    if V is not None:
        c, r = enclosing_ball(V)
        return c[None, :], np.array([r])
    geom.computeLocalAABB()
    return np.asarray(geom.aabb_center, dtype=float)[None, :], np.array([float(geom.aabb_radius)])


def enclosing_sphere_of_spheres(C: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, float]:
    """A sphere containing every sphere (C (k, 3), R (k,)): centred at the near-minimal ball of the centres."""
    c, _ = enclosing_ball(C)
    r = float(np.max(np.linalg.norm(C - c, axis=1) + R))
    return c, r * (1 + ENCLOSE_PAD) + 1e-12


# ---------------------------------------------------------------------------------------------------------------
# inner spheres: balls inside a geometry, so that a ball meeting an obstacle proves the collision without coal

#: robot geometry kinds coal tests as solids (a point inside one is in contact with whatever contains it)
SOLID_KINDS = (coal.Sphere, coal.Capsule, coal.Box, coal.Cylinder)
#: most inner spheres per geometry
MAX_INNER = 8


def _axis_centres(half: float, m: float, cap: int) -> np.ndarray:
    """Centres on [-(half - m), half - m] so that balls of radius m spaced at most m apart fill the axis (<= cap)."""
    span = max(half - m, 0.0)
    k = 1 if span <= 1e-12 else min(cap, math.ceil(2 * span / m) + 1)
    return np.linspace(-span, span, k) if k > 1 else np.zeros(1)


def watertight(tris: np.ndarray) -> bool:
    """Whether the triangle soup ``tris`` (m, 3, 3) is closed: every edge (vertices merged at 1e-9 m) is shared by
    exactly two triangles. Only a closed surface separates its inside from its outside."""
    V, inv = np.unique(np.round(tris.reshape(-1, 3), 9), axis=0, return_inverse=True)
    T = inv.reshape(-1, 3)
    E = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    E = E[E[:, 0] != E[:, 1]]
    _, counts = np.unique(E, axis=0, return_counts=True)
    return bool(counts.size) and bool(np.all(counts == 2))


def inner_spheres(geom: coal.CollisionGeometry, k: int = MAX_INNER) -> tuple[np.ndarray, np.ndarray] | None:
    """Balls inside ``geom`` (its own frame; centres (m, 3), radii (m,)), each shrunk by ``RADIUS_PAD`` so that it
    lies at least that deep inside: solid primitives exactly, closed meshes by centres their winding number puts
    inside with the radius of their distance to the surface (coal's). ``None`` when no such ball is known (open
    meshes, other geometry)."""
    pad = RADIUS_PAD
    if isinstance(geom, coal.Sphere):
        C, R = np.zeros((1, 3)), np.array([float(geom.radius)])
    elif isinstance(geom, coal.Capsule):
        r, h = float(geom.radius), float(geom.halfLength)
        z = _axis_centres(h + r, r, k)
        C, R = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1), np.full(z.size, r)
    elif isinstance(geom, coal.Cylinder):
        r, h = float(geom.radius), float(geom.halfLength)
        m = min(r, h)
        z = _axis_centres(h, m, k)
        C, R = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1), np.full(z.size, m)
    elif isinstance(geom, coal.Box):
        half = np.asarray(geom.halfSide, dtype=float)
        m = float(half.min())
        axes = [_axis_centres(float(h), m, 4) for h in half]
        C = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        R = np.full(C.shape[0], m)
    elif isinstance(geom, coal.BVHModelBase) and int(geom.num_tris) > 0:
        return _inner_mesh(geom, k)
    else:
        return None
    keep = 2 * pad < R
    if not keep.any():
        return None
    return C[keep], R[keep] - pad


def _inner_mesh(geom: coal.BVHModelBase, k: int) -> tuple[np.ndarray, np.ndarray] | None:
    tris = mesh_triangles(geom)
    if not watertight(tris):
        return None
    cent = tris.mean(axis=1)
    nrm = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    area = np.linalg.norm(nrm, axis=1)
    ok = area > 1e-14
    if not ok.any():
        return None
    cent, nrm = cent[ok], nrm[ok] / area[ok, None]
    sign = 1.0 if np.einsum("ij,ij->i", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])).sum() >= 0 else -1.0
    size = _aabb_ball(tris.reshape(-1, 3))
    picks = farthest_points(cent, 48)
    depths = size * np.array([0.03, 0.08, 0.15, 0.25, 0.4, 0.6])
    C = (cent[picks, None, :] - sign * nrm[picks, None, :] * depths[None, :, None]).reshape(-1, 3)
    C = C[winding_numbers(C, tris) * sign > 0.5]
    if C.shape[0] == 0:
        return None
    dot = coal.Sphere(1e-12)
    req = coal.DistanceRequest()
    eye = coal.Transform3s()
    R = np.empty(C.shape[0])
    for i, c in enumerate(C):
        res = coal.DistanceResult()
        coal.distance(geom, eye, dot, coal.Transform3s(np.eye(3), c), req, res)
        R[i] = float(res.min_distance)
    R -= RADIUS_PAD
    out: list[int] = []
    for i in np.argsort(-R):  # greedy: the largest balls whose centres no chosen ball holds
        if R[i] <= 2 * RADIUS_PAD or len(out) >= k:
            break
        if all(np.linalg.norm(C[i] - C[j]) > 0.5 * R[j] for j in out):
            out.append(int(i))
    if not out:
        return None
    return C[out], R[out]


# ---------------------------------------------------------------------------------------------------------------
# the robot's cover and the scene's obstacle table


@dataclass
class SphereCover:
    """The sphere cover of every robot geometry of a checker's geometry model, in the parent joints' frames.

    Attributes
    ----------
    geom_joint : (G,) Pinocchio joint carrying each robot geometry (0 = the world)
    geom_centre, geom_radius : (G, 3), (G,) coarse sphere of each geometry (contains its fine spheres)
    start, stop : (G,) the geometry's fine spheres are rows ``start[g]:stop[g]`` of
    centre, radius : (S, 3), (S,) fine spheres (radii padded by ``RADIUS_PAD``)
    link_centre, link_radius : (njoints, 3), (njoints,) one sphere per joint carrying geometry (radius -1: none),
        containing that joint's coarse spheres
    names : (G,) geometry names
    inner_start, inner_stop : (G,) the geometry's inner spheres are rows ``inner_start[g]:inner_stop[g]`` of
    inner_centre, inner_radius : (N, 3), (N,) balls inside the geometry (``inner_spheres``), in the joint's frame
    solid : (G,) whether coal tests the geometry as a solid (a primitive) rather than as a surface (a mesh)
    """

    geom_joint: np.ndarray
    geom_centre: np.ndarray
    geom_radius: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    link_centre: np.ndarray
    link_radius: np.ndarray
    names: list[str]
    inner_start: np.ndarray
    inner_stop: np.ndarray
    inner_centre: np.ndarray
    inner_radius: np.ndarray
    solid: np.ndarray

    @property
    def n_geoms(self) -> int:
        """Number of robot geometries G."""
        return int(self.geom_joint.shape[0])

    @property
    def n_spheres(self) -> int:
        """Total number of fine spheres S."""
        return int(self.radius.shape[0])

    def sphere_joint(self) -> np.ndarray:
        """(S,) the joint carrying each fine sphere."""
        return np.repeat(self.geom_joint, self.stop - self.start)

    def geometry_spheres(self, g: int) -> tuple[np.ndarray, np.ndarray]:
        """Fine spheres of geometry ``g`` in its joint's frame: centres (k, 3), radii (k,)."""
        return self.centre[self.start[g]:self.stop[g]], self.radius[self.start[g]:self.stop[g]]


#: covers already fitted, by (robot key, fitting options): fitting a mesh robot takes seconds, its scene does not matter
_COVERS: dict[tuple[Any, ...], SphereCover] = {}


def fit_cover(model: pin.Model, gmodel: pin.GeometryModel, n_robot: int,
              options: SphereOptions | None = None, key: Any = None, plane: float | None = None) -> SphereCover:
    """Fit the cover of the first ``n_robot`` geometries of ``gmodel`` (the robot's) for the kinematic ``model``;
    with a floor ``plane`` (its height in the base frame), tight where the links stay near it (``plane_near``).

    With a ``key`` (e.g. the robot's files), the cover is kept and reused for the same key, plane and fitting options.
    """
    options = options or SphereOptions()
    ck = None if key is None else (key, n_robot, options.max_spheres, options.tolerance, options.max_edge, plane)
    if ck is not None and ck in _COVERS:
        return _COVERS[ck]
    cover = _fit_cover(model, gmodel, n_robot, options, plane)
    if ck is not None:
        _COVERS[ck] = cover
    return cover


#: bump when a cover's construction changes: the disk cache keys on it
COVER_VERSION = 5


def _cache_dir() -> Path | None:
    """Where fitted geometry covers are kept across processes: ``$SERVOPLAN_CACHE_DIR/covers`` or
    ``~/.cache/servoplan/covers``; ``None`` when ``SERVOPLAN_CACHE_DIR`` is ``off``."""
    root = os.environ.get("SERVOPLAN_CACHE_DIR")
    if root == "off":
        return None
    return (Path(root) if root else Path.home() / ".cache" / "servoplan") / "covers"


def _geometry_digest(geom: coal.CollisionGeometry, options: SphereOptions) -> str:
    """A content hash of a geometry (its kind and dimensions, or a mesh's triangles) and the fitting options."""
    h = hashlib.sha256(f"v{COVER_VERSION}|{type(geom).__name__}|{options.max_spheres}|{options.tolerance!r}|"
                       f"{options.max_edge!r}|{RADIUS_PAD!r}|{MAX_INNER}".encode())
    if isinstance(geom, coal.Sphere):
        h.update(np.array([geom.radius]).tobytes())
    elif isinstance(geom, coal.Capsule | coal.Cylinder):
        h.update(np.array([geom.radius, geom.halfLength]).tobytes())
    elif isinstance(geom, coal.Box):
        h.update(np.asarray(geom.halfSide, dtype=float).tobytes())
    elif isinstance(geom, coal.BVHModelBase) and int(geom.num_tris) > 0:
        h.update(np.ascontiguousarray(mesh_triangles(geom)).tobytes())
    else:
        V = geometry_points(geom)
        h.update(b"none" if V is None else np.ascontiguousarray(V).tobytes())
    return h.hexdigest()[:32]


_GEOM_FITS: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}


def geometry_fit(geom: coal.CollisionGeometry, options: SphereOptions) -> tuple[np.ndarray, ...]:
    """``(C, R, Ci, Ri)``: the fine cover (``cover_geometry``) and the inner spheres (``inner_spheres``, empty when
    none) of one geometry in its own frame, radii before padding; kept in memory and on disk by content."""
    key = _geometry_digest(geom, options)
    hit = _GEOM_FITS.get(key)
    if hit is not None:
        return hit
    folder = _cache_dir()
    path = None if folder is None else folder / f"{key}.npz"
    if path is not None and path.is_file():
        try:
            with np.load(path) as z:
                hit = (z["C"], z["R"], z["Ci"], z["Ri"])
        except (OSError, ValueError, KeyError):
            hit = None
    if hit is None:
        C, R = cover_geometry(geom, options)
        inner = inner_spheres(geom)
        Ci, Ri = inner if inner is not None else (np.zeros((0, 3)), np.zeros(0))
        hit = (C, R, Ci, Ri)
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
                np.savez(tmp, C=C, R=R, Ci=Ci, Ri=Ri)
                os.replace(tmp, path)
            except OSError:
                pass
    _GEOM_FITS[key] = hit
    return hit


def fit_geometry_cover(geom: coal.CollisionGeometry, options: SphereOptions,
                       placement: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
    """The fine cover of one geometry in its joint's frame (``placement``: the geometry in the joint), radii
    padded by ``RADIUS_PAD``."""
    C, R = geometry_fit(geom, options)[:2]
    return _to_joint(C, R, placement)


def _to_joint(C: np.ndarray, R: np.ndarray, placement: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
    """Spheres of a geometry (its own frame, radii before padding) in its joint's frame, radii padded."""
    Cj = C @ np.asarray(placement.rotation).T + np.asarray(placement.translation)
    return Cj, R * (1 + ENCLOSE_PAD) + RADIUS_PAD


#: the floor's plane: a moving mesh whose default spheres reach below it while the mesh stays above it on more than
#: ``CLOSE_SHARE`` of ``PLANE_CONFIGS`` random configurations gets a cover tight (``part_tight_cover``) on the
#: triangles near the plane on more than ``PLANE_SHARE`` of those (e.g. the UR5's shoulder end of its upper arm,
#: always ~30 mm above a floor at its base, where the default spheres stick out ~37 mm: without it the spheres
#: left nearly every UR5 configuration over a floor to coal)
PLANE_CONFIGS = 256
PLANE_SHARE = 0.03


def random_in_limits(model: pin.Model, rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, nq) uniform configurations within ``model``'s joint limits (+-pi where a limit is infinite)."""
    lo, hi = np.asarray(model.lowerPositionLimit), np.asarray(model.upperPositionLimit)
    lo, hi = np.where(np.isfinite(lo), lo, -math.pi), np.where(np.isfinite(hi), hi, math.pi)
    return rng.uniform(lo, hi, size=(n, int(model.nq)))


@_fit_jit
def _nb_pair_touch(W, rad, start, stop, pairs, out):  # pragma: no cover - compiled
    """``SphereStage.pair_touch`` compiled: ``out[k, p]`` = some sphere of pair p's first geometry meets one of its
    second's on configuration k (sphere centres ``W`` (n, S, 3))."""
    for p in range(pairs.shape[0]):
        ga, gb = pairs[p, 0], pairs[p, 1]
        for k in range(W.shape[0]):
            hit = False
            for i in range(start[ga], stop[ga]):
                for j in range(start[gb], stop[gb]):
                    dx, dy, dz = W[k, i, 0] - W[k, j, 0], W[k, i, 1] - W[k, j, 1], W[k, i, 2] - W[k, j, 2]
                    r = rad[i] + rad[j]
                    if dx * dx + dy * dy + dz * dz <= r * r:
                        hit = True
                        break
                if hit:
                    break
            out[k, p] = hit


@_fit_jit
def _nb_lowest_vertex(T, Z, h, out):  # pragma: no cover - compiled
    for k in range(Z.shape[0]):
        zx, zy, zz = Z[k, 0], Z[k, 1], Z[k, 2]
        for m in range(T.shape[0]):
            low = np.inf
            for v in range(3):
                low = min(low, T[m, v, 0] * zx + T[m, v, 1] * zy + T[m, v, 2] * zz)
            out[k, m] = low + h[k]


def _lowest_vertex(T: np.ndarray, Z: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(n, m): on each of n frames (world z axis ``Z[k]`` in the mesh's frame, height offset ``h[k]``) the height of
    the lowest vertex of each triangle of ``T`` (m, 3, 3) (compiled: an einsum over (n, m, 3) cost ~0.15 s a mesh,
    on every process that builds the checker)."""
    T = np.ascontiguousarray(T, dtype=float)
    Z = np.ascontiguousarray(Z, dtype=float)
    h = np.ascontiguousarray(h, dtype=float)
    if HAVE_NUMBA:
        out = np.empty((Z.shape[0], T.shape[0]))
        _nb_lowest_vertex(T, Z, h, out)
        return out
    return np.einsum("mvk,nk->nmv", T, Z).min(axis=2) + h[:, None]


def plane_near(tris: np.ndarray, Cj: np.ndarray, Rp: np.ndarray, placement: pin.SE3, Rj: np.ndarray,
               tj: np.ndarray, tolerance: float, plane: float = 0.0) -> tuple[np.ndarray, float] | None:
    """The triangles (m,) of a mesh (``tris``, its own frame) to cover tightly near the floor plane z = ``plane``, and
    the tolerance (a quarter of its ``CLOSE_QUANTILE`` clearance there, within [``CLOSE_TOL_MIN``, ``tolerance`` / 2]),
    or ``None``: from its joint's frames ``Rj`` (n, 3, 3), ``tj`` (n, 3) on random configurations and its default
    spheres ``Cj``, ``Rp`` (joint frame, padded). On a configuration where the spheres reach below the plane while the
    mesh stays above it by ``2 RADIUS_PAD``, a triangle is near when it is lower than the spheres' overshoot there
    (lowest mesh point - lowest sphere point) + ``CLOSE_MARGIN``."""
    M = np.asarray(placement.rotation), np.asarray(placement.translation)
    T = tris @ M[0].T + M[1]  # joint frame
    # world heights: row 2 of each configuration's rotation
    h = tj[:, 2, None] - plane
    tz = _lowest_vertex(T, Rj[:, 2, :], h[:, 0])  # (n, m) lowest vertex per triangle
    if np.ptp(tz, axis=0).max() < 1e-9:
        return None  # its heights are the same on every configuration: a floor pair is proven apart once, or kept
    sz = (Cj @ Rj[:, 2, :].T).T + h - Rp[None, :]  # (n, k) lowest point per sphere
    clear, reach = tz.min(axis=1), sz.min(axis=1)
    touch = (reach < 0.0) & (clear > 2 * RADIUS_PAD)
    if touch.mean() <= CLOSE_SHARE:
        return None
    band = (clear - reach)[touch] + CLOSE_MARGIN
    near = (tz[touch] <= band[:, None]).mean(axis=0) > PLANE_SHARE
    if not near.any() or near.all():
        return None
    tol = float(np.clip(np.quantile(clear[touch], CLOSE_QUANTILE) / 4, CLOSE_TOL_MIN, tolerance / 2))
    return near, tol


def _fit_cover(model: pin.Model, gmodel: pin.GeometryModel, n_robot: int, options: SphereOptions,
               plane: float | None = None) -> SphereCover:
    objs = list(gmodel.geometryObjects)[:n_robot]
    centres, radii, starts, stops, gj, gc, gr, names = [], [], [], [], [], [], [], []
    ic, ir, istart, istop, solid = [], [], [], [], []
    s = si = 0
    frames: tuple[np.ndarray, np.ndarray] | None = None
    for g in objs:
        Cj, Rp = fit_geometry_cover(g.geometry, options, g.placement)
        j = int(g.parentJoint)
        if plane is not None and j > 0 and isinstance(g.geometry, coal.BVHModelBase) and int(g.geometry.num_tris) > 0:
            if frames is None:  # every joint's frame on seeded random configurations
                frames = fk_numpy(Kinematics.of(model), random_in_limits(model, np.random.default_rng(0),
                                                                         PLANE_CONFIGS))
            tris = mesh_triangles(g.geometry)
            low = plane_near(tris, Cj, Rp, g.placement, frames[0][:, j], frames[1][:, j], options.tolerance, plane)
            if low is not None:
                Cj, Rp = _to_joint(*part_tight_cover(g.geometry, low[0], low[1], options, bound_near=True),
                                   g.placement)
        c, r = enclosing_sphere_of_spheres(Cj, Rp)
        centres.append(Cj)
        radii.append(Rp)
        starts.append(s)
        s += Cj.shape[0]
        stops.append(s)
        gj.append(int(g.parentJoint))
        gc.append(c)
        gr.append(r)
        names.append(str(g.name))
        Ci, Ri = geometry_fit(g.geometry, options)[2:]
        M = g.placement
        ic.append(Ci @ np.asarray(M.rotation).T + np.asarray(M.translation))
        ir.append(Ri)
        istart.append(si)
        si += Ci.shape[0]
        istop.append(si)
        solid.append(isinstance(g.geometry, SOLID_KINDS))
    nj = int(model.njoints)
    link_c = np.zeros((nj, 3))
    link_r = -np.ones(nj)
    gj_a, gc_a, gr_a = np.array(gj, dtype=np.int64), np.array(gc).reshape(-1, 3), np.array(gr, dtype=float)
    for j in set(gj):
        sel = gj_a == j
        link_c[j], link_r[j] = enclosing_sphere_of_spheres(gc_a[sel], gr_a[sel])
    return SphereCover(gj_a, gc_a, gr_a, np.array(starts, dtype=np.int64), np.array(stops, dtype=np.int64),
                       np.concatenate(centres) if centres else np.zeros((0, 3)),
                       np.concatenate(radii) if radii else np.zeros(0), link_c, link_r, names,
                       np.array(istart, dtype=np.int64), np.array(istop, dtype=np.int64),
                       np.concatenate(ic).reshape(-1, 3) if ic else np.zeros((0, 3)),
                       np.concatenate(ir) if ir else np.zeros(0), np.array(solid, dtype=bool))


def obb_of_points(V: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An oriented box containing the points V (m, 3): (R (3, 3) axes as columns, centre (3,), half extents (3,))."""
    V = np.asarray(V, dtype=float).reshape(-1, 3)
    X = V - V.mean(axis=0)
    _, _, Vt = np.linalg.svd(X, full_matrices=False)
    R = Vt.T.copy()
    if np.linalg.det(R) < 0:
        R[:, 2] = -R[:, 2]
    P = V @ R
    lo, hi = P.min(axis=0), P.max(axis=0)
    return R, R @ (0.5 * (lo + hi)), 0.5 * (hi - lo)


@dataclass
class ObstacleTable:
    """The scene solids of a checker's geometry model as the kernel tests them (world frame).

    ``kind`` (O,) one of BOX, SPHERE, CYLINDER, CAPSULE, HALFSPACE; ``rot`` (O, 3, 3) and ``pos`` (O, 3) the solid's
    pose; ``param`` (O, 4): box half extents, sphere radius, cylinder/capsule (radius, half-length), half-space
    (world normal, offset: the solid is n . x <= offset); ``gid`` (O,) geometry index in the model; ``exact`` (O,)
    whether the solid is the geometry itself (``False``: an enclosing box of it); ``names``.
    """

    kind: np.ndarray
    rot: np.ndarray
    pos: np.ndarray
    param: np.ndarray
    gid: np.ndarray
    exact: np.ndarray
    names: list[str]

    @property
    def n(self) -> int:
        """Number of obstacles O."""
        return int(self.kind.shape[0])


def obstacle_table(gmodel: pin.GeometryModel, n_robot: int) -> ObstacleTable:
    """The kernel's table of every geometry of ``gmodel`` after the first ``n_robot`` (the scene's, world-fixed)."""
    kinds, rots, poss, params, gids, exact, names = [], [], [], [], [], [], []
    objs = list(gmodel.geometryObjects)
    for gid in range(n_robot, len(objs)):
        g = objs[gid]
        geom, M = g.geometry, g.placement
        R, t = np.asarray(M.rotation, dtype=float), np.asarray(M.translation, dtype=float)
        p = np.zeros(4)
        ex = True
        if isinstance(geom, coal.Box):
            kind = BOX
            p[:3] = np.asarray(geom.halfSide, dtype=float)
        elif isinstance(geom, coal.Sphere):
            kind, p[0] = SPHERE, float(geom.radius)
        elif isinstance(geom, coal.Cylinder):
            kind, p[0], p[1] = CYLINDER, float(geom.radius), float(geom.halfLength)
        elif isinstance(geom, coal.Capsule):
            kind, p[0], p[1] = CAPSULE, float(geom.radius), float(geom.halfLength)
        elif isinstance(geom, coal.Halfspace):
            kind = HALFSPACE
            n = R @ np.asarray(geom.n, dtype=float)
            p[:3], p[3] = n, float(geom.d) + float(n @ t)
            R, t = np.eye(3), np.zeros(3)
        else:  # meshes, polytopes, anything else: an enclosing oriented box
            kind, ex = BOX, False
            V = geometry_points(geom)
            if V is None:
                geom.computeLocalAABB()
                lo, hi = np.asarray(geom.aabb_local.min_), np.asarray(geom.aabb_local.max_)
                V = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
            Rb, cb, hb = obb_of_points(V)
            t = t + R @ cb
            R = R @ Rb
            p[:3] = hb + 1e-9
        kinds.append(kind)
        rots.append(R)
        poss.append(t)
        params.append(p)
        gids.append(gid)
        exact.append(ex)
        names.append(str(g.name))
    return ObstacleTable(np.array(kinds, dtype=np.int64), np.array(rots, dtype=float).reshape(-1, 3, 3),
                         np.array(poss, dtype=float).reshape(-1, 3), np.array(params, dtype=float).reshape(-1, 4),
                         np.array(gids, dtype=np.int64), np.array(exact, dtype=bool), names)


@dataclass
class Kinematics:
    """Forward kinematics of 1-dof revolute/prismatic joints as flat tables (index 0 = the universe).

    ``parent`` (J,), ``prismatic`` (J,) 0/1, ``axis`` (J, 3) unit joint axis, ``rot`` (J, 3, 3) and ``pos`` (J, 3)
    the joint placements in the parent joint's frame, ``iq`` (J,) configuration index.
    """

    parent: np.ndarray
    prismatic: np.ndarray
    axis: np.ndarray
    rot: np.ndarray
    pos: np.ndarray
    iq: np.ndarray

    @classmethod
    def of(cls, model: pin.Model) -> Kinematics:
        """The tables of ``model``; ``InvalidRequest`` naming the robot when a joint is not 1-dof R/P."""
        nj = int(model.njoints)
        parent, pris, axis = np.zeros(nj, np.int64), np.zeros(nj, np.int64), np.zeros((nj, 3))
        rot, pos, iq = np.tile(np.eye(3), (nj, 1, 1)), np.zeros((nj, 3)), np.zeros(nj, np.int64)
        for j in range(1, nj):
            ax = _joint_axis(model.joints[j])
            if ax is None or int(model.nqs[j]) != 1:
                raise InvalidRequest(f"joint {model.names[j]} is not a 1-dof revolute or prismatic joint",
                                     field="robot")
            parent[j] = int(model.parents[j])
            pris[j] = 1 if ax[0] == "P" else 0
            axis[j] = ax[1]
            M = model.jointPlacements[j]
            rot[j], pos[j] = np.asarray(M.rotation), np.asarray(M.translation)
            iq[j] = int(model.idx_qs[j])
        return cls(parent, pris, axis, rot, pos, iq)


# ---------------------------------------------------------------------------------------------------------------
# NumPy reference: flat (every fine sphere of every checked pair), vectorised over configurations


def fk_numpy(kin: Kinematics, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (n, J, 3, 3) and origins (n, J, 3) of every joint for configurations Q (n, nq)."""
    n, nj = Q.shape[0], kin.parent.shape[0]
    R = np.zeros((n, nj, 3, 3))
    t = np.zeros((n, nj, 3))
    R[:, 0] = np.eye(3)
    for j in range(1, nj):
        p = kin.parent[j]
        q = Q[:, kin.iq[j]]
        Rp, tp = R[:, p], t[:, p]
        A = Rp @ kin.rot[j]
        base = tp + Rp @ kin.pos[j]
        a = kin.axis[j]
        if kin.prismatic[j]:
            R[:, j] = A
            t[:, j] = base + np.einsum("nij,j->ni", A, a) * q[:, None]
        else:
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            c, s = np.cos(q)[:, None, None], np.sin(q)[:, None, None]
            Rq = np.eye(3)[None] * c + s * K[None] + (1 - c) * np.outer(a, a)[None]
            R[:, j] = A @ Rq
            t[:, j] = base
    return R, t


def obstacle_hits_numpy(table: ObstacleTable, o: int, C: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(…,) bool: spheres (centres C (…, 3), radii r (…,)) that meet obstacle ``o``."""
    kind, p = int(table.kind[o]), table.param[o]
    if kind == HALFSPACE:
        return C @ p[:3] - p[3] <= r
    L = (C - table.pos[o]) @ table.rot[o]  # local coordinates: R^T (c - t)
    if kind == BOX:
        d = np.maximum(np.abs(L) - p[:3], 0.0)
        return np.einsum("...i,...i->...", d, d) <= r * r
    if kind == SPHERE:
        return np.einsum("...i,...i->...", L, L) <= (r + p[0]) ** 2
    if kind == CYLINDER:
        a = np.maximum(np.hypot(L[..., 0], L[..., 1]) - p[0], 0.0)
        b = np.maximum(np.abs(L[..., 2]) - p[1], 0.0)
        return a * a + b * b <= r * r
    z = np.clip(L[..., 2], -p[1], p[1])
    return L[..., 0] ** 2 + L[..., 1] ** 2 + (L[..., 2] - z) ** 2 <= (r + p[0]) ** 2


def flags_numpy(stage: SphereStage, Q: np.ndarray, pad: np.ndarray | None = None,
                self_pairs: np.ndarray | None = None, obstacles: bool = True) -> np.ndarray:
    """(n,) uint8 flags of the flat definition: some fine sphere (radius + ``pad`` (S,) if given) of a checked
    pair meets the pair's other geometry (obstacle solid, or fine sphere of the other robot geometry), except a
    robot-robot pair on a configuration in its free table's proven cells (without ``pad``).

    ``self_pairs`` (P, 2) replaces the stage's robot-robot pairs (geometry indices of its kernel cover, whose first
    geometries are the robot's); ``obstacles=False`` leaves the obstacle pairs out."""
    cov, table = stage.kcover, stage.table
    Q = np.asarray(Q, dtype=float).reshape(-1, stage.nq)
    R, t = fk_numpy(stage.kin, Q)
    sj = cov.sphere_joint()
    W = np.einsum("nsij,sj->nsi", R[:, sj], cov.centre) + t[:, sj]  # (n, S, 3)
    rad = cov.radius if pad is None else cov.radius + np.asarray(pad, dtype=float)
    out = np.zeros(Q.shape[0], dtype=bool)
    for g, o in stage.obstacle_pairs if obstacles else ():
        if not stage.pairmask[g, o]:
            continue  # proven apart in every configuration (``drop_obstacle_pairs``)
        a, b = cov.start[g], cov.stop[g]
        out |= obstacle_hits_numpy(table, int(o), W[:, a:b], np.broadcast_to(rad[a:b], W[:, a:b, 0].shape)).any(axis=1)
    for ga, gb in stage.self_pairs if self_pairs is None else self_pairs:
        a0, a1, b0, b1 = cov.start[ga], cov.stop[ga], cov.start[gb], cov.stop[gb]
        D = W[:, a0:a1, None, :] - W[:, None, b0:b1, :]
        d2 = np.einsum("nabi,nabi->nab", D, D)
        touch = (d2 <= (rad[a0:a1, None] + rad[None, b0:b1]) ** 2).any(axis=(1, 2))
        tb = stage.table_of(int(ga), int(gb)) if pad is None else None  # a free cell proves points only
        out |= touch & ~tb.lookup(Q) if tb is not None else touch
    return out.astype(np.uint8)


# ---------------------------------------------------------------------------------------------------------------
# the compiled kernel: ``sphere_kernel`` (blocks of configurations, SIMD across them)

#: most fine spheres under one mid-level sphere (the hierarchy: link -> geometry -> mid -> fine)
MID_SIZE = 6
#: random configurations on which the stage measures how often each robot-robot pair's spheres touch (their order)
RANK_SAMPLES = 256
#: an obstacle pair whose distance no configuration changes is left out of the kernel when it is at least this far
#: (m) beyond its margin: rounding moves its distance by far less
INVARIANT_CLEARANCE = 1e-6
#: a motion scan's first kernel chunk (points), doubled up to ``SCAN_CHUNK``: a motion that collides near its start
#: classifies few points past its first collision
SCAN_FIRST = 8
SCAN_CHUNK = 128

_NO_AMB = np.zeros((0, 1), dtype=np.int64)
_NO_PAIRS = np.zeros((0, 2), dtype=np.int64)


def _width(m: int) -> tuple[int, ...]:
    """The kernel's block width for ``m`` configurations: one lane for a single configuration, else ``BLOCK``."""
    return SINGLE if m == 1 else BLOCK
_NO_NAMB = np.zeros(0, dtype=np.int64)


# ---------------------------------------------------------------------------------------------------------------
# the stage: cover + obstacles + pairs, and its kernel entry points


def _readonly(order: Any) -> np.ndarray:
    """``order`` as a read-only int64 array: the kernel's one compiled signature takes read-only orders."""
    a = np.ascontiguousarray(order, dtype=np.int64)
    if a.flags.writeable:
        a = a.view()
        a.setflags(write=False)
    return a


@functools.lru_cache(maxsize=512)
def _order_array(n: int, bisect: bool) -> np.ndarray:
    a = np.asarray(bisection_order(n) if bisect else range(n), dtype=np.int64)
    a.setflags(write=False)
    return a


_ORDER_ONE = _order_array(1, False)


def _split(C: np.ndarray, idx: np.ndarray, size: int) -> list[np.ndarray]:
    """Groups of at most ``size`` of the rows ``idx`` of C, split at the median along the widest axis."""
    if idx.size <= size:
        return [idx]
    P = C[idx]
    ax = int(np.argmax(P.max(axis=0) - P.min(axis=0)))
    order = idx[np.argsort(P[:, ax], kind="stable")]
    half = order.size // 2
    return _split(C, order[:half], size) + _split(C, order[half:], size)


def mid_spheres(cover: SphereCover, size: int = MID_SIZE) -> tuple[np.ndarray, ...]:
    """The mid level of the hierarchy: each geometry's fine spheres grouped (at most ``size``, spatially close) under
    an enclosing sphere. Returns ``(perm (S,), centres (M, 3), radii (M,), gmstart (G,), gmstop (G,), mfstart (M,),
    mfstop (M,))``: the fine spheres reordered by ``perm`` (within each geometry) so that mid m holds rows
    ``mfstart[m]:mfstop[m]``, and geometry g holds mids ``gmstart[g]:gmstop[g]``."""
    perm: list[np.ndarray] = []
    mc, mr, gms, gme, mfs, mfe = [], [], [], [], [], []
    pos = 0
    for g in range(cover.n_geoms):
        a, b = int(cover.start[g]), int(cover.stop[g])
        gms.append(len(mr))
        for grp in _split(cover.centre, np.arange(a, b), size) if b > a else []:
            c, r = enclosing_sphere_of_spheres(cover.centre[grp], cover.radius[grp])
            mc.append(c)
            mr.append(r)
            mfs.append(pos)
            pos += grp.size
            mfe.append(pos)
            perm.append(grp)
        gme.append(len(mr))
    return (np.concatenate(perm) if perm else np.zeros(0, dtype=np.int64), np.array(mc).reshape(-1, 3),
            np.array(mr, dtype=float), np.array(gms, dtype=np.int64), np.array(gme, dtype=np.int64),
            np.array(mfs, dtype=np.int64), np.array(mfe, dtype=np.int64))


def _cover_levels(cover: SphereCover, n_joints: int) -> tuple[np.ndarray, ...]:
    """``mid_spheres(cover)`` and, per joint, a sphere holding every geometry's coarse sphere on it (radius -1:
    none): the kernel's upper levels, computed once per cover object (they depend on the robot only)."""
    cached = cover.__dict__.get("_levels")
    if cached is not None and cached[-1].shape[0] == n_joints:
        return cached
    scent, srad = np.zeros((n_joints, 3)), np.full(n_joints, -1.0)
    for j in np.unique(cover.geom_joint).tolist():
        on = np.flatnonzero(cover.geom_joint == j)
        scent[j], srad[j] = enclosing_sphere_of_spheres(cover.geom_centre[on], cover.geom_radius[on])
    levels = (*mid_spheres(cover), scent, srad)
    cover.__dict__["_levels"] = levels
    return levels


@_fit_jit
def _nb_near(P, rad, C, R, margin, out):  # pragma: no cover - compiled
    """out[i] = some ball (C[j], R[j] + margin) meets the ball (P[i], rad[i])."""
    for i in range(P.shape[0]):
        hit = False
        for j in range(C.shape[0]):
            dx, dy, dz = P[i, 0] - C[j, 0], P[i, 1] - C[j, 1], P[i, 2] - C[j, 2]
            rr = rad[i] + R[j] + margin
            if dx * dx + dy * dy + dz * dz <= rr * rr:
                hit = True
                break
        out[i] = hit


def near_mask(tris: np.ndarray, C: np.ndarray, R: np.ndarray, margin: float) -> np.ndarray:
    """(m,) bool: triangles of ``tris`` (m, 3, 3) whose enclosing ball (centroid, farthest vertex) comes within
    ``margin`` of some ball (C (k, 3), R (k,))."""
    cent = tris.mean(axis=1)
    rad = np.sqrt(np.max(np.einsum("mki,mki->mk", tris - cent[:, None], tris - cent[:, None]), axis=1))
    out = np.zeros(tris.shape[0], dtype=bool)
    if C.shape[0] == 0:
        return out
    if HAVE_NUMBA:
        _nb_near(np.ascontiguousarray(cent), rad, np.ascontiguousarray(C, dtype=float),
                 np.ascontiguousarray(R, dtype=float), float(margin), out)
        return out
    for a in range(0, cent.shape[0], 512):
        d = np.linalg.norm(cent[a:a + 512, None] - C[None], axis=2) - R[None] - rad[a:a + 512, None]
        out[a:a + 512] = (d <= margin).any(axis=1)
    return out


#: robot-robot pairs whose spheres touch while coal says they are apart on more than this share of random
#: configurations get tight covers (``SphereCollisionChecker``: ``close_cover``, ``SphereStage.refine``)
CLOSE_SHARE = 0.03
#: a tight cover's tolerance: a quarter of the pair's ``CLOSE_QUANTILE`` clearance on those configurations, within
#: [``CLOSE_TOL_MIN``, the cover's own tolerance / 2]
CLOSE_QUANTILE = 0.25
CLOSE_TOL_MIN = 5e-4
#: most spheres of the tight part of a geometry's cover (its far part keeps the default budget)
CLOSE_SPHERES = 160
#: a triangle belongs to the tight part when it comes within this (m) of a partner's spheres on a sampled configuration
CLOSE_MARGIN = 0.01


def close_cover(geom: coal.CollisionGeometry, near_balls: tuple[np.ndarray, np.ndarray], tolerance: float,
                options: SphereOptions) -> tuple[np.ndarray, np.ndarray]:
    """A cover of ``geom`` (its own frame; centres (k, 3), radii (k,), before padding) that is tight where the
    geometry comes near its partners: the triangles (the solid, for a primitive) within ``CLOSE_MARGIN`` of the balls
    ``near_balls`` (the partners' spheres over sampled configurations, in this geometry's frame) are covered at
    ``tolerance`` with up to ``CLOSE_SPHERES`` spheres (split to edges of at most 4 x ``tolerance``), the rest with
    the default fit (``options``). Both parts contain their triangles (``cover_mesh``), so the union contains the
    geometry. Kept on disk by content like ``geometry_fit``."""
    if not (isinstance(geom, coal.BVHModelBase) and int(geom.num_tris) > 0):
        fine = SphereOptions(max_spheres=min(256, max(options.max_spheres, CLOSE_SPHERES)), tolerance=tolerance,
                             max_edge=options.max_edge, backend=options.backend)
        return cover_geometry(geom, fine)
    orig = mesh_triangles(geom)
    return part_tight_cover(geom, near_mask(orig, near_balls[0], near_balls[1], CLOSE_MARGIN), tolerance, options)


def part_tight_cover(geom: coal.BVHModelBase, near: np.ndarray, tolerance: float, options: SphereOptions,
                     bound_near: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A cover of the mesh ``geom`` (its own frame; centres (k, 3), radii (k,), before padding) at ``tolerance`` with up
    to ``CLOSE_SPHERES`` spheres on its triangles where ``near`` (m,) and the default fit (``options``) on the others;
    both parts contain their triangles (``cover_mesh``), so the union contains the mesh. Kept on disk by content.

    The far part's spheres are bounded by the whole surface (a sphere deep inside it would poke out through the near
    part's faces); the near part's too with ``bound_near``, else they may stick out of the far part a little, which
    a tight budget facing one partner needs (a pair of links). A floor is met on every side of a link that turns
    over it: the near part of a floor cover is bounded (the UR5's shoulder end poked 25 mm through its far faces)."""
    orig = mesh_triangles(geom)
    tag = "plane" if bound_near else "close"
    h = hashlib.sha256(f"{tag}|{_geometry_digest(geom, options)}|{tolerance!r}|{CLOSE_SPHERES}".encode())
    h.update(np.packbits(near).tobytes())
    key = f"{tag}-" + h.hexdigest()[:32]
    hit = _GEOM_FITS.get(key)
    if hit is not None:
        return hit[0], hit[1]
    folder = _cache_dir()
    path = None if folder is None else folder / f"{key}.npz"
    if path is not None and path.is_file():
        try:
            with np.load(path) as z:
                hit = (z["C"], z["R"], np.zeros((0, 3)), np.zeros(0))
        except (OSError, ValueError, KeyError):
            hit = None
    if hit is None:
        parts_c, parts_r = [], []
        edge = min(options.max_edge, max(4 * tolerance, 1e-3))
        tight, loose = subdivide_triangles(orig[near], edge), subdivide_triangles(orig[~near], options.max_edge)
        # the whole surface, subdivided: a long triangle of the other part has no vertex of its own along its length
        surface = np.unique(np.concatenate([tight.reshape(-1, 3), loose.reshape(-1, 3)]), axis=0)
        if near.any():
            C, R = cover_mesh(tight, CLOSE_SPHERES, tolerance, seeds=2 * CLOSE_SPHERES, orig=orig,
                              surface=surface if bound_near else None)
            parts_c.append(C)
            parts_r.append(R)
        if (~near).any():
            C, R = cover_mesh(loose, options.max_spheres, options.tolerance, orig=orig, surface=surface)
            parts_c.append(C)
            parts_r.append(R)
        hit = (np.concatenate(parts_c).reshape(-1, 3), np.concatenate(parts_r), np.zeros((0, 3)), np.zeros(0))
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
                np.savez(tmp, C=hit[0], R=hit[1])
                os.replace(tmp, path)
            except OSError:
                pass
    _GEOM_FITS[key] = hit
    return hit[0], hit[1]


@dataclass(frozen=True)
class RobotPart:
    """What a sphere stage derives from its robot alone (``SphereStage.robot_part``), kept per process in
    ``_ROBOT_PARTS``: a checker of the same robot in another scene adopts it instead of refitting tight pair covers
    and ranking pairs again (seconds on a mesh robot). Pair arrays index ``all_self_pairs`` rows or the kernel
    cover's geometries, never the scene-dependent collision-pair ids."""

    close: np.ndarray
    still: np.ndarray
    kcover: SphereCover
    origin: np.ndarray
    self_pairs: np.ndarray
    cert_pairs: np.ndarray
    rank: np.ndarray | None
    lever: np.ndarray
    tables: tuple[Any, ...] = ()
    packed_tables: tuple[np.ndarray, np.ndarray] | None = None
    #: what the stages of this part derive from it alone later (the interval tests' pad groups and pad matrix)
    memo: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)


#: ``RobotPart`` by (cover key, sphere options, robot geometries, robot-robot pairs)
_ROBOT_PARTS: dict[tuple[Any, ...], RobotPart] = {}


def floor_height(gmodel: pin.GeometryModel, n_robot: int) -> float | None:
    """The height of the floor plane the robot stands on, among the scene's geometries of ``gmodel``: the floor
    (``exact.FLOOR_NAME``: a slab's top face or a half-space's offset) or a floor box (a box turned about z only whose
    top face lies under the base, no higher than the lowest point of the robot's fixed geometry, and spans the
    base's axis), the highest of them; ``None`` when there is none."""
    objs = list(gmodel.geometryObjects)
    fixed = [_lowest_point(o) for o in objs[:n_robot] if int(o.parentJoint) == 0]
    base = min([z for z in fixed if z is not None], default=0.0)
    tops = []
    for obj in objs[n_robot:]:
        geom, M = obj.geometry, obj.placement
        R, t = np.asarray(M.rotation), np.asarray(M.translation)
        if isinstance(geom, coal.Halfspace) and obj.name == FLOOR_NAME and np.allclose(R, np.eye(3)) \
                and np.allclose(np.asarray(geom.n), [0.0, 0.0, 1.0]):
            tops.append(float(geom.d + t[2]))
        elif isinstance(geom, coal.Box) and abs(abs(R[2, 2]) - 1.0) < 1e-9:
            h = np.asarray(geom.halfSide)
            top = float(t[2] + h[2])
            axis = R.T @ (np.array([0.0, 0.0, top]) - t)  # the base's axis at the top face, in the box's frame
            if obj.name == FLOOR_NAME or (top <= base + 1e-6 and abs(axis[0]) <= h[0] and abs(axis[1]) <= h[1]):
                tops.append(top)
    return max(tops) if tops else None


def _lowest_point(obj: pin.GeometryObject) -> float | None:
    """The lowest z of a robot geometry fixed to the world (its vertices: a mesh or convex polytope), else ``None``."""
    V = geometry_points(obj.geometry)
    if V is None:
        return None
    M = obj.placement
    return float((V @ np.asarray(M.rotation).T + np.asarray(M.translation))[:, 2].min())


class SphereStage:
    """The sphere test of one checker's geometry model: cover, obstacle table, the checked pairs, the kernel.

    Parameters
    ----------
    model : pin.Model
    gmodel : pin.GeometryModel
        The checker's geometry model: the robot's ``n_robot`` geometries first, then the scene's.
    n_robot : int
    options : SphereOptions, optional
    cover_key : hashable, optional
        Reuse the cover fitted for the same key (``fit_cover``).
    """

    def __init__(self, model: pin.Model, gmodel: pin.GeometryModel, n_robot: int,
                 options: SphereOptions | None = None, cover_key: Any = None) -> None:
        self.options = options or SphereOptions()
        self.model = model
        self.nq = int(model.nq)
        self.kin = Kinematics.of(model)
        #: the floor's height when the scene has one (the cover is tight near it: ``plane_near``), else ``None``
        self.plane = floor_height(gmodel, n_robot)
        self.cover = fit_cover(model, gmodel, n_robot, self.options, key=cover_key, plane=self.plane)
        #: the kernel's cover: ``cover`` plus finer copies of the geometries of persistent pairs (``_refine``)
        self.kcover = self.cover
        self.table = obstacle_table(gmodel, n_robot)
        G, O = self.cover.n_geoms, self.table.n
        gid_to_obs = {int(gid): k for k, gid in enumerate(self.table.gid)}
        obstacle_pairs, self_pairs = [], []
        self.opair = np.full((G, max(O, 1)), -1, dtype=np.int64)
        for pid, p in enumerate(gmodel.collisionPairs):
            a, b = int(p.first), int(p.second)
            if a < n_robot and b < n_robot:
                self_pairs.append((a, b, pid))
            elif a < n_robot or b < n_robot:
                g, o = (a, b) if a < n_robot else (b, a)
                obstacle_pairs.append((g, gid_to_obs[o]))
                self.opair[g, gid_to_obs[o]] = pid
        self.n_pairs = len(gmodel.collisionPairs)
        sp = np.array(self_pairs, dtype=np.int64).reshape(-1, 3)
        #: (P, 2) robot-robot pairs (geometry indices) the kernel tests, (P', 2) robot geometry - obstacle row pairs
        self.self_pairs = sp[:, :2].copy()
        #: every robot-robot pair (``self_pairs`` may test finer copies of some, or leave some to coal)
        self.all_self_pairs = self.self_pairs.copy()
        self.self_pair_ids = sp[:, 2].copy()
        #: collision-pair id of each robot-robot pair (robot geometry a, robot geometry b)
        self.pair_id = {(int(a), int(b)): int(p) for (a, b), p in zip(self.all_self_pairs.tolist(),
                                                                       self.self_pair_ids.tolist(), strict=True)}
        self.obstacle_pairs = np.array(obstacle_pairs, dtype=np.int64).reshape(-1, 2)
        self.pairmask = np.zeros((G, max(O, 1)), dtype=np.uint8)
        for g, o in obstacle_pairs:
            self.pairmask[g, o] = 1
        self._link_tables()
        self._iparam, self.ielig = self._inner_tables()
        #: (geometry, obstacle row) pairs left out of the kernel: their distance is the same in every
        #: configuration and the exact test found them apart (``drop_obstacle_pairs``)
        self.dropped: list[tuple[int, int]] = []
        #: pair ids (into the geometry model's collision pairs) left to coal on every configuration
        self.always = np.zeros(0, dtype=np.int64)
        self._lever: np.ndarray | None = None
        self._gmodel_objs = list(gmodel.geometryObjects)
        self._origin = np.arange(G, dtype=np.int64)
        #: the robot-robot pairs continuous certification tests (every pair, finer copies where refined)
        self.cert_pairs = self.self_pairs.copy()
        #: free tables of robot-robot pairs (``pair_tables.PairTable``), keyed by (geometry a, geometry b)
        self.tables: list[Any] = []
        self._table_of: dict[tuple[int, int], int] = {}
        self._TM, self._TB = table_rows([])
        self._pack()

    # ------------------------------------------------------------------ what depends on the robot alone
    def robot_part(self, refined: np.ndarray, persistent: np.ndarray) -> RobotPart:
        """What this stage derived from its robot alone (the refined pairs' kernel cover, the persistent pairs, the
        pair ranks, the sphere levers), for ``adopt`` by a stage of the same robot in another scene. ``refined``
        and ``persistent``: rows of ``all_self_pairs``."""
        if not self._ranked:
            self._rank_pairs()
        part = RobotPart(close=refined, still=persistent, kcover=self.kcover, origin=self._origin,
                         self_pairs=self.self_pairs, cert_pairs=self.cert_pairs,
                         rank=None if self._rank is None else self._rank[self.self_pair_ids],
                         lever=self.sphere_lever(), tables=tuple(self.tables), packed_tables=(self._TM, self._TB))
        self._memo = part.memo
        return part

    def adopt(self, part: RobotPart) -> None:
        """Take ``part`` (``robot_part`` of a stage of the same robot, cover and robot-robot pairs) instead of
        deriving it again: the kernel cover, pairs, ranks and levers; the scene's tables stay this stage's."""
        self.kcover, self._origin = part.kcover, part.origin
        self.self_pairs, self.cert_pairs = part.self_pairs, part.cert_pairs
        self.always = self.self_pair_ids[part.still].astype(np.int64)
        self._use_tables(list(part.tables), part.packed_tables)
        self._pack()
        if part.rank is not None:
            self._rank = np.zeros(self.n_pairs, dtype=np.int64)
            self._rank[self.self_pair_ids] = part.rank
            self._refresh_kernel_pairs()
        self._ranked = True
        self._lever = part.lever
        self._memo = part.memo

    def set_tables(self, tables: list[Any]) -> None:
        """Use ``tables`` (``pair_tables.PairTable`` of robot-robot pairs, by robot geometry indices): the kernel
        skips a pair on the configurations in its free cells, and on the intervals whose box of cells is free (its
        interval tests: ``interval_rows``), and leaves out a pair whose every cell is free."""
        self._use_tables(tables)
        # a pair whose table is free everywhere never collides within the joint limits: it leaves the kernel
        never = {tuple(int(g) for g in t.geoms) for t in self.tables if t.free.all()}
        if never:
            def live(pairs: np.ndarray) -> np.ndarray:
                return pairs[[(self.kcover_origin(a), self.kcover_origin(b)) not in never
                              for a, b in pairs.tolist()]].reshape(-1, 2)

            self.self_pairs, self.cert_pairs = live(self.self_pairs), live(self.cert_pairs)
        self._refresh_kernel_pairs()
        self._groups, self._units, self._layout = None, None, None

    def _use_tables(self, tables: list[Any], packed: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Take ``tables`` and their kernel rows (``packed``: ``table_rows`` of them, shared by the stages of one
        robot, or made here)."""
        self.tables = list(tables)
        self._table_of = {tuple(int(g) for g in t.geoms): k for k, t in enumerate(self.tables)}
        self._TM, self._TB = table_rows(self.tables) if packed is None else packed

    def _table_index(self, ga: int, gb: int) -> int:
        """Index in ``tables`` of the free table of the pair of kernel-cover geometries ``ga``, ``gb``, or -1."""
        return self._table_of.get((self.kcover_origin(ga), self.kcover_origin(gb)), -1)

    def table_of(self, ga: int, gb: int) -> Any:
        """The free table of the robot-robot pair of kernel-cover geometries ``ga``, ``gb`` (or ``None``)."""
        k = self._table_index(ga, gb)
        return self.tables[k] if k >= 0 else None

    # ------------------------------------------------------------------ tables
    def _link_tables(self) -> None:
        """Per joint carrying geometry with obstacle pairs, the kernel's list of those geometries (``pairmask``)."""
        G = self.cover.n_geoms
        links = sorted({int(self.cover.geom_joint[g]) for g in range(G) if self.pairmask[g].any()})
        geoms, gstart, gstop = [], [], []
        for j in links:
            gstart.append(len(geoms))
            geoms += [g for g in range(G) if self.cover.geom_joint[g] == j and self.pairmask[g].any()]
            gstop.append(len(geoms))
        self._link_ids = np.array(links, dtype=np.int64)
        self._link_gstart = np.array(gstart, dtype=np.int64)
        self._link_gstop = np.array(gstop, dtype=np.int64)
        self._link_geoms = np.array(geoms, dtype=np.int64)

    def invariant_obstacle_pairs(self) -> list[tuple[int, int]]:
        """(geometry, obstacle row) pairs whose distance no configuration changes: a geometry fixed to the world
        against any obstacle, and one carried by a single revolute joint on the world against a half-space whose
        normal is that joint's axis, or a box it turns above (``_above_a_face``): an arm's first link turning above
        a floor keeps every point's height. Their spheres would stay undecided on every configuration where they
        touch."""
        kin, tb, c = self.kin, self.table, self.cover
        out = []
        for g, o in self.obstacle_pairs.tolist():
            j = int(c.geom_joint[g])
            if j == 0:
                out.append((g, o))
                continue
            if int(kin.parent[j]) != 0 or kin.prismatic[j]:
                continue
            axis, origin = kin.rot[j] @ kin.axis[j], kin.pos[j]  # the joint's axis line, in the world
            kind = int(tb.kind[o])
            if kind == HALFSPACE:
                if np.linalg.norm(np.cross(axis, tb.param[o, :3])) < 1e-9:
                    out.append((g, o))
            elif kind == BOX:
                P, r = self._geometry_bound(g)
                if self._above_a_face(axis, origin, P @ kin.rot[j].T + origin, r, o):
                    out.append((g, o))
        return out

    def _geometry_bound(self, g: int) -> tuple[np.ndarray, np.ndarray]:
        """Points (k, 3) in geometry ``g``'s joint frame and radii (k,) whose balls hold the geometry: a mesh's
        vertices (radius 0: its triangles lie in their hull), else its fine spheres."""
        obj = self._gmodel_objs[g]
        V = geometry_points(obj.geometry)
        if V is not None and isinstance(obj.geometry, coal.BVHModelBase):
            M = obj.placement
            return V @ np.asarray(M.rotation).T + np.asarray(M.translation), np.zeros(V.shape[0])
        return self.cover.geometry_spheres(g)

    def _above_a_face(self, axis: np.ndarray, origin: np.ndarray, centres: np.ndarray, radii: np.ndarray,
                      o: int) -> bool:
        """Whether box ``o`` has a face normal to ``axis`` (a revolute joint's line through ``origin``) such that the
        balls (``centres`` (k, 3) in the world, ``radii``), turned about that line, always stay outside the box over
        that face: then the nearest box points lie on the face and the distance to the box is the height above the
        face, which the turn does not change."""
        tb = self.table
        R, half = tb.rot[o], tb.param[o, :3]
        a = R.T @ axis
        k = int(np.argmax(np.abs(a)))
        if abs(abs(a[k]) - 1.0) > 1e-9:
            return False
        ob = R.T @ (origin - tb.pos[o])
        cb = (centres - tb.pos[o]) @ R  # rows: R.T @ (c - pos)
        others = [i for i in range(3) if i != k]
        reach = float(np.max(np.hypot(cb[:, others[0]] - ob[others[0]], cb[:, others[1]] - ob[others[1]]) + radii))
        if any(abs(ob[i]) + reach > half[i] for i in others):
            return False
        return bool(np.all(cb[:, k] - radii > half[k]) or np.all(cb[:, k] + radii < -half[k]))

    def drop_obstacle_pairs(self, pairs: list[tuple[int, int]]) -> None:
        """Leave the (geometry, obstacle row) ``pairs`` out of the kernel (the caller proved them apart in every
        configuration), then repack."""
        if not pairs:
            return
        for g, o in pairs:
            self.pairmask[g, o] = 0
            self.ielig[g, o] = 0
        self.dropped += [(int(g), int(o)) for g, o in pairs]
        self._link_tables()
        self._pack()

    def _inner_tables(self) -> tuple[np.ndarray, np.ndarray]:
        """The obstacles eroded by ``RADIUS_PAD`` and which (geometry, obstacle) pairs inner spheres may prove.

        A robot solid's inner ball meeting an eroded obstacle shares a point with it at least ``RADIUS_PAD`` deep in
        both: coal reports the contact. A closed mesh is tested by coal as its surface, so its inner ball proves a
        contact only when the obstacle cannot lie wholly inside the mesh: when the eroded obstacle is wider than the
        mesh's enclosing sphere (then a segment inside the obstacle joins the ball to the outside and crosses a
        triangle at least ``RADIUS_PAD`` inside the obstacle)."""
        tb, cov = self.table, self.cover
        O = tb.n
        ip = tb.param.copy()
        width = np.zeros(O)
        ok = tb.exact.copy()
        for o in range(O):
            k, p = int(tb.kind[o]), tb.param[o]
            if k == BOX:
                ip[o, :3] = p[:3] - RADIUS_PAD
                ok[o] &= bool(np.all(ip[o, :3] > 0))
                width[o] = 2 * float(np.linalg.norm(np.maximum(ip[o, :3], 0)))
            elif k == SPHERE:
                ip[o, 0] = p[0] - RADIUS_PAD
                ok[o] &= ip[o, 0] > 0
                width[o] = 2 * ip[o, 0]
            elif k == CYLINDER:
                ip[o, :2] = p[:2] - RADIUS_PAD
                ok[o] &= bool(np.all(ip[o, :2] > 0))
                width[o] = 2 * math.hypot(max(ip[o, 0], 0), max(ip[o, 1], 0))
            elif k == CAPSULE:
                ip[o, 0] = p[0] - RADIUS_PAD
                ok[o] &= ip[o, 0] > 0
                width[o] = 2 * (ip[o, 0] + p[1])
            else:  # half-space
                ip[o, 3] = p[3] - RADIUS_PAD
                width[o] = math.inf
        elig = np.zeros((cov.n_geoms, max(O, 1)), dtype=np.int64)
        for g in range(cov.n_geoms):
            if cov.inner_stop[g] <= cov.inner_start[g]:
                continue
            for o in range(O):
                if self.pairmask[g, o] and ok[o] and (cov.solid[g] or width[o] > 2 * cov.geom_radius[g]):
                    elig[g, o] = 1
        return ip, elig

    def _pack(self) -> None:
        """Pack the kernel's tables (``pack_tables``); after any change to the kernel cover or the pairs."""
        self._memo: dict[str, Any] | None = None  # the robot part's memo, once the stage is its part's (``adopt``)
        k, c, tb = self.kin, self.kcover, self.table
        O = max(tb.n, 1)
        G = c.n_geoms
        pairmask = np.zeros((G, O), dtype=np.int64)
        pairmask[:self.pairmask.shape[0]] = self.pairmask
        ielig = np.zeros((G, O), dtype=np.int64)
        ielig[:self.ielig.shape[0]] = self.ielig
        opair = np.full((G, O), -1, dtype=np.int64)
        opair[:self.opair.shape[0]] = self.opair
        nj = int(k.parent.shape[0])
        perm, mc, mr, gms, gme, mfs, mfe, scent, srad = _cover_levels(c, nj)
        self._perm = perm
        self._mid_start = np.asarray(mfs, dtype=np.int64)  # every mid holds >= 1 fine sphere, in order
        filled = c.stop > c.start
        self._tiled = bool(filled.any()) and int(c.start[filled][0]) == 0 and \
            bool(np.all(c.start[filled][1:] == c.stop[filled][:-1])) and int(c.stop[filled][-1]) == c.n_spheres
        floats = {"axis": k.axis, "jrot": k.rot, "jpos": k.pos, "gcent": c.geom_centre, "grad": c.geom_radius,
                  "fcent": c.centre[perm], "frad": c.radius[perm], "lcent": c.link_centre, "lrad": c.link_radius,
                  "obst": obstacle_rows(tb.rot, tb.pos, tb.param),
                  "obst_inner": obstacle_rows(tb.rot, tb.pos, self._iparam),
                  "icent": c.inner_centre, "irad": c.inner_radius, "mcent": mc, "mrad": mr, "scent": scent,
                  "srad": srad}
        ints = {"parent": k.parent, "prismatic": k.prismatic, "iq": k.iq,
                "link_ids": self._link_ids, "link_gstart": self._link_gstart,
                "link_gstop": self._link_gstop, "link_geoms": self._link_geoms, "pairmask": pairmask,
                "kind": tb.kind, "istart": c.inner_start, "istop": c.inner_stop, "ielig": ielig, "opair": opair,
                "gmstart": gms, "gmstop": gme, "mfstart": mfs, "mfstop": mfe}
        self._F, self._I = pack_tables((nj, G, c.n_spheres, tb.n), floats, ints)
        self._groups: tuple[list[np.ndarray], np.ndarray, list[np.ndarray]] | None = None
        self._units: tuple[bytes, np.ndarray] | None = None
        self._layout: np.ndarray | None = None
        self._zero_pad = np.zeros(0)
        self._rank = None
        self._knone = self._kernel_pairs(_NO_PAIRS)
        self._refresh_kernel_pairs()
        self._ranked = False
        self._lever = None

    def _rank_pairs(self) -> None:
        """On the first kernel call after ``_pack``: order the robot-robot pairs by how often their spheres touch on
        ``RANK_SAMPLES`` seeded random configurations, most often first (a flags lane stops at its first touching
        pair; verdicts do not depend on the order)."""
        self._ranked = True
        if not self._kall.shape[0]:
            return
        lo, hi = np.asarray(self.model.lowerPositionLimit), np.asarray(self.model.upperPositionLimit)
        lo, hi = np.where(np.isfinite(lo), lo, -math.pi), np.where(np.isfinite(hi), hi, math.pi)
        Q = np.random.default_rng(0).uniform(lo, hi, size=(RANK_SAMPLES, self.nq))
        amb = np.empty((RANK_SAMPLES, max(self.n_pairs, 1)), dtype=np.int64)
        namb = np.zeros(RANK_SAMPLES, dtype=np.int64)
        _nb_classify(Q, _order_array(RANK_SAMPLES, False), 0, False, self._F, self._I, self._zero_pad, self._kall,
                     self.always, 1, np.zeros(RANK_SAMPLES, dtype=np.uint8), amb, namb, BLOCK, self._TM, self._TB)
        hits = amb[np.arange(amb.shape[1])[None, :] < namb[:, None]]
        self._rank = np.bincount(hits[hits >= 0], minlength=self.n_pairs)
        self._refresh_kernel_pairs()
        self._groups = None
        self._units = None
        self._layout = None

    def _kernel_pairs(self, pairs: np.ndarray) -> np.ndarray:
        """The kernel's rows for robot-robot pairs (P, 2) of kernel-cover geometries (``self_pair_rows``: geometry
        a, geometry b, pair id, both solid with inner spheres, their joints, grouped by joint pair)."""
        c = self.kcover
        P = pairs.shape[0]
        ids, solid = np.full(P, -1, dtype=np.int64), np.zeros(P, dtype=np.int64)
        base = self.cover.n_geoms
        for r, (a, b) in enumerate(pairs.tolist()):
            ids[r] = self.pair_id.get((self.kcover_origin(a), self.kcover_origin(b)), -1)
            solid[r] = int(a < base and b < base and c.solid[a] and c.solid[b]
                           and c.inner_stop[a] > c.inner_start[a] and c.inner_stop[b] > c.inner_start[b])
        rank = None if self._rank is None else self._rank[np.maximum(ids, 0)]
        table = np.array([self._table_index(a, b) for a, b in pairs.tolist()], dtype=np.int64)
        return self_pair_rows(pairs.astype(np.int64).reshape(-1, 2), ids, solid, c.geom_joint, rank, table)

    def _refresh_kernel_pairs(self) -> None:
        """The kernel rows of the stage's pair sets (checked, every, certified), after the pairs, ranks or tables
        change."""
        self._kpairs = self._kernel_pairs(self.self_pairs)
        self._kall = self._kernel_pairs(self.all_self_pairs)
        self._kcert = self._kernel_pairs(self.cert_pairs)

    def kcover_origin(self, g: int) -> int:
        """The robot geometry a kernel-cover geometry stands for (itself, or the one it is a finer copy of)."""
        return int(self._origin[g]) if g >= self.cover.n_geoms else int(g)

    def refine(self, pairs: np.ndarray, options: SphereOptions | None = None,
               covers: dict[int, tuple[np.ndarray, np.ndarray]] | None = None) -> None:
        """Test the robot-robot pairs ``pairs`` (indices into ``all_self_pairs``) with finer covers of their
        geometries, appended to the kernel cover as extra geometries: ``covers[g]`` (centres, padded radii, in g's
        joint frame) where given, else g's cover fitted with ``options``. A geometry only some of whose pairs are
        refined keeps its default cover in the others."""
        if pairs.size == 0:
            return
        base = self.cover
        need = sorted({int(g) for p in pairs for g in self.all_self_pairs[p]})
        covers = covers or {}
        fine = {g: covers[g] if g in covers else fit_geometry_cover(self._geometry(g), options or self.options,
                                                                     self._placement(g)) for g in need}
        C, R = [base.centre], [base.radius]
        start, stop = list(base.start), list(base.stop)
        gj, gc, gr = list(base.geom_joint), list(base.geom_centre), list(base.geom_radius)
        s = base.n_spheres
        new_id: dict[int, int] = {}
        origin = []
        for g in need:
            Cj, Rp = fine[g]
            c, r = enclosing_sphere_of_spheres(Cj, Rp)
            new_id[g] = len(start)
            origin.append(g)
            C.append(Cj)
            R.append(Rp)
            start.append(s)
            s += Cj.shape[0]
            stop.append(s)
            gj.append(int(base.geom_joint[g]))
            gc.append(c)
            gr.append(r)
        n_new = len(need)
        self.kcover = SphereCover(
            np.array(gj, dtype=np.int64), np.array(gc).reshape(-1, 3), np.array(gr), np.array(start, dtype=np.int64),
            np.array(stop, dtype=np.int64), np.concatenate(C), np.concatenate(R), base.link_centre, base.link_radius,
            [*base.names, *[f"{base.names[g]}#fine" for g in need]],
            np.concatenate([base.inner_start, np.zeros(n_new, dtype=np.int64)]),
            np.concatenate([base.inner_stop, np.zeros(n_new, dtype=np.int64)]), base.inner_centre,
            base.inner_radius, np.concatenate([base.solid, np.zeros(n_new, dtype=bool)]))
        self._origin = np.concatenate([np.arange(base.n_geoms), np.array(origin, dtype=np.int64)])
        sp = self.all_self_pairs.copy()
        for p in pairs:
            a, b = (int(v) for v in sp[p])
            sp[p] = new_id.get(a, a), new_id.get(b, b)
        self.self_pairs = sp
        self.cert_pairs = sp.copy()
        self._pack()

    def _geometry(self, g: int) -> coal.CollisionGeometry:
        return self._gmodel_objs[g].geometry

    def _placement(self, g: int) -> pin.SE3:
        return self._gmodel_objs[g].placement

    # ------------------------------------------------------------------ kernel entry points
    def _pad_buffer(self, pad: np.ndarray | None) -> np.ndarray:
        """Fine, geometry and link paddings in one buffer: the coarse spheres grow by the largest pad of what they
        enclose."""
        if pad is None:
            return self._zero_pad
        c = self.kcover
        fpad = np.asarray(pad, dtype=float)
        if fpad.shape != (c.n_spheres,):
            raise ValueError(f"pad: expected {c.n_spheres} values (the kernel cover's spheres), got {fpad.shape}")
        gpad = np.zeros(c.n_geoms)
        filled = c.stop > c.start
        if self._tiled:  # the geometries' sphere ranges tile [0, S) in order (every cover built here does)
            gpad[filled] = np.maximum.reduceat(fpad, c.start[filled])
        else:
            gpad[filled] = [fpad[a:b].max() for a, b in zip(c.start[filled], c.stop[filled], strict=True)]
        lpad = np.zeros(self.kin.parent.shape[0])
        np.maximum.at(lpad, c.geom_joint, gpad)
        fpad = fpad[self._perm]
        mpad = np.maximum.reduceat(fpad, self._mid_start) if self._mid_start.size else np.zeros(0)
        return np.concatenate([fpad, gpad * (1 + ENCLOSE_PAD), lpad * (1 + ENCLOSE_PAD), mpad * (1 + ENCLOSE_PAD)])

    def _pairs_arg(self, self_pairs: np.ndarray | None) -> np.ndarray:
        if self_pairs is None:
            return self._kpairs
        if self_pairs is self.all_self_pairs:
            return self._kall
        if self_pairs is self.cert_pairs:
            return self._kcert
        if self_pairs is _NO_PAIRS:
            return self._knone
        return self._kernel_pairs(np.asarray(self_pairs, dtype=np.int64).reshape(-1, 2))

    def flags(self, Q: np.ndarray, pad: np.ndarray | None = None, self_pairs: np.ndarray | None = None) -> np.ndarray:
        """(n,) uint8: 1 where the spheres (radii + ``pad`` (S,)) of some checked pair touch, for rows of Q (n, nq).

        ``self_pairs`` (P, 2) replaces the stage's robot-robot pairs for this call (e.g. ``all_self_pairs``).
        """
        Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, self.nq)
        if self.options.backend == "numpy":
            return flags_numpy(self, Q, pad, self_pairs)
        if not self._ranked:
            self._rank_pairs()
        out = np.zeros(Q.shape[0], dtype=np.uint8)
        _nb_classify(Q, _order_array(Q.shape[0], False), 0, False, self._F, self._I, self._pad_buffer(pad),
                     self._pairs_arg(self_pairs), self.always, 0, out, _NO_AMB, _NO_NAMB, _width(Q.shape[0]), self._TM,
                     self._TB)
        return out

    def first_flagged(self, Q: np.ndarray, order: np.ndarray, start: int = 0,
                      pad: np.ndarray | None = None) -> int:
        """Position k >= ``start`` in ``order`` of the first row of Q whose spheres touch (``len(order)``: none)."""
        if self.options.backend == "numpy":
            f = flags_numpy(self, Q[order[start:]], pad)
            hit = np.flatnonzero(f)
            return start + int(hit[0]) if hit.size else len(order)
        if not self._ranked:
            self._rank_pairs()
        out = np.zeros(Q.shape[0], dtype=np.uint8)
        order = _readonly(order)
        return int(_nb_classify(np.ascontiguousarray(Q, dtype=float), order, start, True, self._F, self._I,
                                self._pad_buffer(pad), self._kpairs, self.always, 0, out, _NO_AMB, _NO_NAMB,
                                _width(order.shape[0] - start), self._TM, self._TB))

    def classify(self, Q: np.ndarray, order: np.ndarray | None = None, start: int = 0,
                 first: bool = False) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """Sort rows of Q into apart (0), undecided (1) and proven colliding (2) by outer and inner spheres.

        Returns ``(position, out (n,) by row, amb (m, pairs), namb (m,))``: for the row at position k of ``order``
        (default all rows), ``amb[k - start, :namb[k - start]]`` are the pair ids (into the geometry model's
        collision pairs) coal must settle; ``position`` as in ``first_flagged`` for the first row not apart when
        ``first``. The NumPy back-end proves nothing (0 or 1, every pair undecided on a 1)."""
        Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, self.nq)
        order = _order_array(Q.shape[0], False) if order is None else _readonly(order)
        m = order.shape[0] - start
        out = np.zeros(Q.shape[0], dtype=np.uint8)
        if self.options.backend == "numpy":
            rows = order[start:]
            f = flags_numpy(self, Q[rows])
            if self.always.size:
                f[:] = 1
            out[rows] = f
            amb = np.tile(np.arange(self.n_pairs, dtype=np.int64), (max(m, 0), 1))
            namb = np.where(f == 1, self.n_pairs, 0).astype(np.int64)
            hit = np.flatnonzero(f)
            pos = start + int(hit[0]) if (first and hit.size) else order.shape[0]
            return pos, out, amb, namb
        if not self._ranked:
            self._rank_pairs()
        amb = np.empty((max(m, 0), max(self.n_pairs, 1)), dtype=np.int64)
        namb = np.zeros(max(m, 0), dtype=np.int64)
        pos = _nb_classify(Q, order, start, first, self._F, self._I, self._zero_pad, self._kpairs, self.always, 1,
                           out, amb, namb, _width(m), self._TM, self._TB)
        return int(pos), out, amb, namb

    def classify_one(self, q: np.ndarray) -> tuple[int, np.ndarray]:
        """``classify`` of one configuration (nq,) float64 (compiled back-end): (0/1/2, the undecided pair ids)."""
        if self.options.backend == "numpy":
            _, out, amb, namb = self.classify(q)
            return int(out[0]), amb[0, :namb[0]]
        if not self._ranked:
            self._rank_pairs()
        buf = self._one
        if buf is None or buf[1].shape[1] != max(self.n_pairs, 1):
            buf = self._one = (np.zeros(1, dtype=np.uint8), np.empty((1, max(self.n_pairs, 1)), dtype=np.int64),
                               np.zeros(1, dtype=np.int64))
        out, amb, namb = buf
        _nb_classify(q.reshape(1, self.nq), _ORDER_ONE, 0, False, self._F, self._I, self._zero_pad,
                     self._kpairs, self.always, 1, out, amb, namb, SINGLE, self._TM, self._TB)
        return int(out[0]), amb[0, :namb[0]]

    _one: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def pair_share(self, Q: np.ndarray) -> np.ndarray:
        """(len(all_self_pairs),) share of the rows of Q on which each robot-robot pair's own spheres touch (the
        obstacles left out)."""
        return np.array([flags_numpy(self, Q, None, self.all_self_pairs[p:p + 1], obstacles=False).mean()
                         for p in range(self.all_self_pairs.shape[0])])

    def persistent_pairs(self, rng: np.random.Generator, n: int = 256, share: float = 0.9,
                         self_pairs: np.ndarray | None = None) -> np.ndarray:
        """Indices (into ``all_self_pairs``) of robot-robot pairs whose spheres (``self_pairs``' covers: the kernel's
        by default) touch on more than ``share`` of ``n`` random configurations, the obstacles left out: links that
        stay within the cover's tolerance of each other (e.g. a UR5's base and upper arm, 6-16 mm apart)."""
        touch = self.pair_touch(self.random_in_limits(rng, n), self_pairs)
        return np.flatnonzero(touch.mean(axis=0) > share).astype(np.int64)

    def random_in_limits(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, nq) uniform configurations within the joint limits (+-pi where a limit is infinite)."""
        return random_in_limits(self.model, rng, n)

    def pair_touch(self, Q: np.ndarray, self_pairs: np.ndarray | None = None) -> np.ndarray:
        """(n, P) bool: on row i of Q, the spheres (the kernel cover's) of robot-robot pair p (of ``self_pairs``,
        default the kernel's) touch, the obstacles left out."""
        pairs = self.self_pairs if self_pairs is None else self_pairs
        cov = self.kcover
        Q = np.asarray(Q, dtype=float).reshape(-1, self.nq)
        n = Q.shape[0]
        R, t = fk_numpy(self.kin, Q)
        W = np.einsum("nsij,sj->nsi", R[:, cov.sphere_joint()], cov.centre) + t[:, cov.sphere_joint()]
        out = np.zeros((n, pairs.shape[0]), dtype=bool)
        if HAVE_NUMBA:  # (every process that builds a checker ranks its pairs: ~2 s of NumPy on the MBM UR5)
            ints = [np.ascontiguousarray(a, dtype=np.int64) for a in (cov.start, cov.stop, pairs)]
            _nb_pair_touch(np.ascontiguousarray(W), np.ascontiguousarray(cov.radius, dtype=float), ints[0], ints[1],
                           ints[2].reshape(-1, 2), out)
            return out
        for p, (ga, gb) in enumerate(pairs.tolist()):
            a0, a1, b0, b1 = cov.start[ga], cov.stop[ga], cov.start[gb], cov.stop[gb]
            touch = out[:, p]
            for i in range(a0, a1):  # one fine sphere of a at a time: bounded memory on large covers
                d2 = np.einsum("nbi,nbi->nb", W[:, i:i + 1] - W[:, b0:b1], W[:, i:i + 1] - W[:, b0:b1])
                touch |= (d2 <= (cov.radius[i] + cov.radius[b0:b1]) ** 2).any(axis=1)
        return out

    # ------------------------------------------------------------------ continuous certification
    def sphere_lever(self) -> np.ndarray:
        """(S, nq): a fine sphere's centre (of the kernel cover) moves at most ``lever[s] @ |dq|`` (m) when the joints
        move by dq."""
        if self._lever is None:
            sj = self.kcover.sphere_joint()
            lever = np.zeros((sj.shape[0], self.nq))
            for j in np.unique(sj).tolist():
                on = sj == j
                lever[on] = points_lever(self.model, int(j), self.kcover.centre[on])
            self._lever = lever
        return self._lever

    def interval_pad(self, direction: np.ndarray, half_width: float) -> np.ndarray:
        """(S,) the padding that makes each fine sphere of the kernel cover contain its geometry over ``half_width``
        (fraction of the segment ``q -> q + direction``) on either side of the test configuration."""
        return half_width * (self.sphere_lever() @ np.abs(direction)) * (1 + 1e-9)

    def _pad_groups(self) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, int]:
        """``_relative_groups``' part that depends on the robot alone: per group the levers and the pairs, each cert
        pair's set (0: the obstacles'), and the width of one set of paddings."""
        model, c = self.model, self.kcover
        joint_cols = {j: {q for a in _chain(model, j) for q in range(int(model.idx_qs[a]),
                                                                     int(model.idx_qs[a] + model.nqs[a]))}
                      for j in np.unique(c.geom_joint).tolist()}
        by: dict[tuple[int, ...], list[int]] = {}
        for r, (a, b) in enumerate(self.cert_pairs.tolist()):
            common = joint_cols[int(c.geom_joint[a])] & joint_cols[int(c.geom_joint[b])]
            by.setdefault(tuple(sorted(common)), []).append(r)
        lever = self.sphere_lever()
        width = self._pad_buffer(np.zeros(c.n_spheres)).shape[0]
        levers, sets = [], []
        set_of = np.zeros(self.cert_pairs.shape[0], dtype=np.int64)
        for k, (common, rows) in enumerate(by.items()):
            moving = np.ones(self.nq)
            moving[list(common)] = 0.0
            levers.append(lever * moving)
            sets.append(self.cert_pairs[rows])
            set_of[rows] = k + 1
        return levers, sets, set_of, width

    def _relative_groups(self) -> tuple[list[np.ndarray], np.ndarray, list[np.ndarray]]:
        """The certified robot-robot pairs (``cert_pairs``) grouped by the joints that move both of their bodies (the
        common ancestors of the two geometries' joints; a kernel group, one joint pair, always falls in one): (per
        group the sphere levers (S, nq) with those joints' columns zeroed, the kernel rows of every cert pair with
        each row's padding offset set to its group's set (set 0: the obstacles'), per group its pairs)."""
        if self._groups is None:
            levers, sets, set_of, width = self._from_part("groups", self._pad_groups)
            kp = self._kcert.copy()  # (``_kernel_pairs(cert_pairs)``, kept current with the pairs, ranks and tables)
            lookup = {(int(a), int(b)): int(k) for (a, b), k in zip(self.cert_pairs.tolist(), set_of.tolist(),
                                                                   strict=True)}
            kp[:, 8] = [lookup[(int(a), int(b))] * width for a, b in kp[:, :2].tolist()]
            self._groups = (levers, kp, sets)
        return self._groups

    def interval_flags(self, Q: np.ndarray, direction: np.ndarray, half_width: float) -> np.ndarray:
        """(n,) uint8: 0 where the interval of ``half_width`` (fraction of the segment ``q -> q + direction``) on
        either side of row q of Q is proven free by padded spheres, 1 where it is not.

        Obstacle pairs: every fine sphere grown by the most its centre moves (``interval_pad``). Robot-robot pairs:
        grown by the most it moves relative to the other body: the joints that carry both bodies are left out of
        the pad (they move the pair rigidly and change no distance between them; ``swept`` does the same for coal's
        margins). One kernel call: each group of robot-robot pairs reads its own set of paddings, and a pair whose
        free table proves it apart over the interval (``interval_tables``' rule) is not tested (the NumPy reference
        tests it)."""
        Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, self.nq)
        if self.options.backend == "numpy":
            return self._interval_flags_numpy(Q, np.asarray(direction, dtype=float), half_width)
        kp, buf, rows = self._interval_args(direction, half_width)
        out = np.zeros(Q.shape[0], dtype=np.uint8)
        _nb_classify(Q, _order_array(Q.shape[0], False), 0, False, self._F, self._I, buf, kp, self.always, 0, out,
                     _NO_AMB, _NO_NAMB, _width(Q.shape[0]), rows, self._TB)
        return out

    def _interval_args(self, direction: Any, half_width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The compiled interval calls' (robot-robot pair rows with their padding sets, paddings, table rows) for
        intervals of ``half_width`` along ``direction``."""
        if not self._ranked:
            self._rank_pairs()
        _, kp, _ = self._relative_groups()
        direction = np.asarray(direction, dtype=float)
        buf = self._unit_pads(direction) * (half_width * (1 + 1e-9))
        return kp, buf, self._interval_rows(direction, half_width)

    def _interval_rows(self, direction: np.ndarray, half_width: float) -> np.ndarray:
        """The kernel's table rows for intervals of ``half_width`` along ``direction`` (``interval_rows``): the
        kernel reads a robot-robot pair's free table on the box of each interval, as ``interval_tables`` does."""
        return interval_rows(self._TM, len(self.tables), half_width * direction)

    def interval_tables(self, Q: np.ndarray, direction: np.ndarray, half_width: float) -> dict[int, np.ndarray]:
        """Robot-robot pairs that their free tables (``pair_tables``) prove apart over the intervals of
        ``interval_classify``: collision-pair id -> (n,) bool, True where every table cell of the box spanned by the
        interval around row q of Q (in the table's joints) is free. Each cell is proven on its closed box, and the
        straight motion stays inside the box of its two ends, so it stays in free cells; an interval narrower than a
        cell on every axis spans one or two cells per axis, so the box is the cells of its two ends and their two
        mixed corners. The compiled kernel's interval calls read the tables the same way (``interval_rows``); this is
        the NumPy reference's."""
        out: dict[int, np.ndarray] = {}
        if not self.tables:
            return out
        Q = np.asarray(Q, dtype=float).reshape(-1, self.nq)
        step = half_width * np.asarray(direction, dtype=float)
        lo, hi = Q - step, Q + step
        for t in self.tables:
            pid = self.pair_id.get((int(t.geoms[0]), int(t.geoms[1])))
            if pid is None or any(2 * abs(float(step[q])) >= w for q, w in zip(t.q, t.width, strict=True)):
                continue
            a0, a1 = t.cells(lo)
            b0, b1 = t.cells(hi)
            out[pid] = (t.free[a0, a1] & t.free[b0, b1] & t.free[a0, b1] & t.free[b0, a1]).astype(bool)
        return out

    def interval_classify(self, Q: np.ndarray, direction: np.ndarray,
                          half_width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``interval_flags`` with the pairs left open: ``(out (n,), amb (n, pairs), namb (n,))``, ``out`` 0 where the
        interval around row q is proven free by padded spheres, 2 where inner spheres prove q itself colliding, 1
        where the padded spheres of the pairs ``amb[i, :namb[i]]`` (collision-pair ids) touch: those pairs decide
        the interval (the others are apart over all of it, or proven apart by their free tables, as in
        ``interval_flags``). The NumPy back-end leaves every pair open on a 1."""
        Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, self.nq)
        n = Q.shape[0]
        if self.options.backend == "numpy":
            out = self._interval_flags_numpy(Q, np.asarray(direction, dtype=float), half_width)
            amb = np.tile(np.arange(self.n_pairs, dtype=np.int64), (n, 1))
            return out, amb, np.where(out == 1, self.n_pairs, 0).astype(np.int64)
        kp, buf, rows = self._interval_args(direction, half_width)
        out = np.zeros(n, dtype=np.uint8)
        amb = np.empty((n, max(self.n_pairs, 1)), dtype=np.int64)
        namb = np.zeros(n, dtype=np.int64)
        _nb_classify(Q, _order_array(n, False), 0, False, self._F, self._I, buf, kp, self.always, 1, out, amb, namb,
                     _width(n), rows, self._TB)
        return out, amb, namb

    def _interval_flags_numpy(self, Q: np.ndarray, direction: np.ndarray, half_width: float) -> np.ndarray:
        """``interval_flags`` on the NumPy reference (obstacles, then each group of robot-robot pairs)."""
        levers, _, sets = self._relative_groups()
        absd, scale = np.abs(direction), half_width * (1 + 1e-9)
        out = flags_numpy(self, Q, scale * (self.sphere_lever() @ absd), _NO_PAIRS).astype(bool)
        for rel, pairs in zip(levers, sets, strict=True):
            out |= flags_numpy(self, Q, scale * (rel @ absd), pairs, obstacles=False).astype(bool)
        return out.astype(np.uint8)

    def _unit_pads(self, direction: np.ndarray) -> np.ndarray:
        """The kernel buffer of ``interval_flags``' paddings for half-width 1 along ``direction``: the obstacles' set
        and each robot-robot group's, back to back (each set laid out as ``_pad_buffer`` lays it out). Pads scale
        with the half-width, so one edge's levels share them: the last direction's are kept.

        One matrix-vector product (``_pad_matrix``): a fine sphere's pad is ``lever[s] @ |d|``; a coarse sphere's
        row is the joint-wise maximum of the rows of what it encloses, so its pad bounds each of theirs (sound, at
        most a little larger than their maximum). ~10-30 us a direction where a ``_pad_buffer`` per set (exact maxima)
        took 0.1-0.2 ms."""
        key = direction.tobytes()
        kept = self._units
        if kept is None or kept[0] != key:
            buf = self._pad_matrix() @ np.abs(direction)
            kept = self._units = (key, buf)  # one store: safe when threads share the stage
        return kept[1]

    def _pad_matrix(self) -> np.ndarray:
        """(rows, nq): ``_unit_pads``' buffer as a linear map of |d|, made once per packing (with
        ``_relative_groups``): per set (the obstacles', then each group's levers) the fine rows in the kernel's
        order, then per geometry, link and mid-level sphere the joint-wise maximum of the fine rows it encloses,
        grown by ``ENCLOSE_PAD`` like ``_pad_buffer``'s."""
        if self._layout is None:
            self._layout = self._from_part("layout", self._build_pad_matrix)
        return self._layout

    def _build_pad_matrix(self) -> np.ndarray:
        rel, _, _ = self._relative_groups()
        c = self.kcover
        nj = int(self.kin.parent.shape[0])
        grow = 1 + ENCLOSE_PAD
        blocks = []
        filled = c.stop > c.start
        for L in [self.sphere_lever()] + list(rel):
            G = np.zeros((c.n_geoms, self.nq))
            if self._tiled:  # the geometries' sphere ranges tile the fine rows in order (``_pad_buffer``)
                G[filled] = np.maximum.reduceat(L, c.start[filled], axis=0)
            else:
                for g in np.flatnonzero(filled).tolist():
                    G[g] = L[c.start[g]:c.stop[g]].max(axis=0)
            J = np.zeros((nj, self.nq))
            np.maximum.at(J, np.asarray(c.geom_joint), G)
            F = L[self._perm]
            Mid = np.maximum.reduceat(F, self._mid_start, axis=0) if self._mid_start.size else np.zeros((0, self.nq))
            blocks.append(np.concatenate([F, G * grow, J * grow, Mid * grow]))
        return np.ascontiguousarray(np.concatenate(blocks))

    def _from_part(self, key: str, build: Callable[[], Any]) -> Any:
        """``build()``, kept in the robot part's memo under ``key`` once this stage is its part's (``adopt``,
        ``robot_part``): what depends on the robot alone is built once per robot."""
        memo = self._memo
        if memo is None:
            return build()
        if key not in memo:
            memo[key] = build()
        return memo[key]

    def prepare_intervals(self) -> None:
        """Build the interval tests' pad groups and pad matrix now (a checker's set-up) rather than in the first
        query that certifies a segment (~0.5 ms on the HP20D, ~3 ms on the MBM UR5 for a new stage; a stage of a
        known robot takes them from its part)."""
        if self.options.backend == "numpy":
            return
        if not self._ranked:
            self._rank_pairs()
        self._relative_groups()
        self._pad_matrix()

    # ------------------------------------------------------------------ reports
    def summary(self) -> dict[str, Any]:
        """Sphere counts and radii per geometry, obstacle kinds, pair counts (for reports)."""
        c = self.cover
        per = {name: int(c.stop[g] - c.start[g]) for g, name in enumerate(c.names)}
        kinds = ["box", "sphere", "cylinder", "capsule", "halfspace"]
        return {"spheres": c.n_spheres, "per_geometry": per, "max_radius": float(c.radius.max(initial=0.0)),
                "obstacles": self.table.n, "obstacle_kinds": {kinds[k]: int((self.table.kind == k).sum())
                                                              for k in range(5) if (self.table.kind == k).any()},
                "obstacle_boxes_for_meshes": int((~self.table.exact).sum()),
                "self_pairs": int(self.self_pairs.shape[0]), "obstacle_pairs": int(self.obstacle_pairs.shape[0])}


# ---------------------------------------------------------------------------------------------------------------
# the checker


@dataclass
class SphereCounters:
    """What the sphere stage decided: configurations it tested, those it cleared alone, those it proved colliding
    alone (inner spheres), those settled exactly (and how many pairs the spheres left undecided there), and the
    certified intervals."""

    sphere_configs: int = 0
    sphere_free: int = 0
    proven: int = 0
    exact_configs: int = 0
    exact_pairs: int = 0
    certified_intervals: int = 0
    exact_intervals: int = 0

    def to_json(self) -> dict[str, int]:
        """The counters as a JSON object."""
        return dict(self.__dict__)


#: rows per kernel call in batches (bounds the undecided-pairs buffer)
CHUNK = 2048
#: the convex hulls of a robot's geometries (``None``: not a mesh, or a flat one), by (cover key, robot geometries)
_ROBOT_HULLS: dict[tuple[Any, ...], list[Any]] = {}
_HULLS_LOCK = threading.Lock()


#: margin (m) of the convex-hull pre-test of a mesh pair the spheres left undecided (``_settle``): hulls farther
#: apart than the pair's own security margin plus this are apart for coal's mesh test too (GJK's tolerance is ~1e-6)
HULL_MARGIN = 1e-4


class SphereCollisionChecker(CollisionChecker):
    """``CollisionChecker`` with the compiled sphere stage in front: same robot, scene, pairs and verdicts.

    A configuration whose spheres touch nothing is free (the cover contains the geometry); one whose inner spheres
    meet an obstacle (or, for two solid links, each other) collides; the rest get the exact coal test. Robot-robot
    pairs whose spheres touch on most configurations (links that stay closer than the cover's tolerance) are tested
    with finer covers of their two geometries (``REFINED``); those still touching (``persistent_pairs``) send every
    configuration the spheres do not prove colliding to coal.

    Parameters
    ----------
    robot, scene, options, base_dir
        As ``CollisionChecker``.
    spheres : SphereOptions, optional
        Cover fitting and kernel back-end.
    """

    def __init__(self, robot: RobotModel, scene: Scene, options: CollisionOptions | None = None, *,
                 base_dir: str | Path | None = None, spheres: SphereOptions | None = None) -> None:
        super().__init__(robot, scene, options, base_dir=base_dir)
        self.spheres = spheres or SphereOptions()
        key = (robot.name, str(robot.urdf_path), str(robot.srdf_path), tuple(robot.package_dirs))
        stage = SphereStage(self._model, self._gmodel, self._n_robot_geoms, self.spheres, cover_key=key)
        self.stage = stage
        self._robot_key = key
        self.sphere_counters = SphereCounters()
        stage.drop_obstacle_pairs(self._apart_everywhere(stage.invariant_obstacle_pairs()))
        part_key = (key, self.spheres, self._n_robot_geoms, stage.all_self_pairs.tobytes(), stage.plane)
        part = _ROBOT_PARTS.get(part_key)
        if part is not None:
            stage.adopt(part)
        else:
            close, covers = self._close_pairs(np.random.default_rng(0))
            if close.size:
                stage.refine(close, covers=covers)
            still = stage.persistent_pairs(np.random.default_rng(0))
            if still.size:
                keep = np.setdiff1d(np.arange(stage.self_pairs.shape[0]), still)
                stage.always = stage.self_pair_ids[still].astype(np.int64)
                stage.self_pairs = stage.self_pairs[keep]
                stage._pack()
            stage.set_tables(self._pair_tables(np.random.default_rng(0)))
            part = _ROBOT_PARTS[part_key] = stage.robot_part(close, still)
        close, still = part.close, part.still
        #: robot-robot pairs tested in coal on every configuration the spheres do not prove colliding, by names
        self.persistent_pairs = [(stage.cover.names[int(a)], stage.cover.names[int(b)])
                                 for a, b in stage.all_self_pairs[still]]
        #: robot-robot pairs tested with tight covers of their geometries, by names
        self.refined_pairs = [(stage.cover.names[int(a)], stage.cover.names[int(b)])
                              for a, b in stage.all_self_pairs[close]]
        # the kernel's two specialisations (blocks, one configuration) load here, in the set-up, or compile (once per
        # machine, ~30 s) here rather than inside a first query's time budget
        q = np.clip(np.zeros(self.nq), self.lower, self.upper)
        stage.flags(np.tile(q, (2, 1)))
        stage.classify_one(q)
        self._hull_stage = self._hulls()
        stage.prepare_intervals()

    def _pair_tables(self, rng: np.random.Generator, n: int = 256) -> list[Any]:
        """Free tables (``pair_tables``) of the robot-robot pairs whose distance depends on one or two joints, most
        touching (kernel spheres, ``n`` random configurations) first, within ``ROBOT_CALLS`` exact distances in all.

        * A two-joint pair whose spheres touch on some configurations: its axial stand-in's 1-D table when that
          proves ``AXIAL_SHARE`` of its cells (a few hundred distances); else a 2-D table when its spheres touch on
          more than ``TABLE_SHARE`` of the configurations and the budget holds the first grid; of the two, the one
          that proves more.
        * A one-joint pair: its 1-D table (a pair free over its whole turn leaves the kernel).
        * A table that proves no cell is dropped."""
        from servoplan.robot.checking import pair_tables as pt

        st = self.stage
        sw = self.swept_certifier()
        if sw is None or not st.self_pairs.shape[0]:
            return []
        # the kernel rows whose pair depends on one or two joints: the only ones a table can be built for
        rows, pairs, pids, joints = [], [], [], []
        for r, (a, b) in enumerate(st.self_pairs.tolist()):
            pair = (st.kcover_origin(a), st.kcover_origin(b))
            pid = st.pair_id.get(pair)
            nj = 0 if pid is None else int((sw.pair_lever[pid] > 0).sum())
            if 1 <= nj <= 2:
                rows.append(r)
                pairs.append(pair)
                pids.append(pid)
                joints.append(nj)
        if not rows:
            return []
        share = st.pair_touch(st.random_in_limits(rng, n), st.self_pairs[rows]).mean(axis=0)
        q0 = np.clip(np.zeros(self.nq), self.lower, self.upper)
        tables, seen, budget = [], set(), pt.ROBOT_CALLS
        for k in np.argsort(-share, kind="stable").tolist():
            if budget <= 0:
                break
            pair, pid = pairs[k], pids[k]
            two = joints[k] == 2
            if pair in seen or (two and share[k] <= 0.0):
                continue
            seen.add(pair)
            axial = None
            if two:  # the axial stand-in's 1-D table first: a few hundred distances where a 2-D one takes 10^4
                axial = pt.build_axial_table(self._model, self._gmodel, pid, sw.pair_lever[pid], q0,
                                             max_calls=min(pt.MAX_CALLS, budget))
                if axial is not None:
                    budget -= axial.calls
            tb = None
            if (axial is None or axial.free_share < pt.AXIAL_SHARE) and not (two and share[k] <= pt.TABLE_SHARE):
                tb = pt.build_pair_table(self._model, self._gmodel, pid, sw.pair_lever[pid], q0,
                                         max_calls=min(pt.MAX_CALLS, budget))
                if tb is not None:
                    budget -= tb.calls
            if axial is not None and (tb is None or axial.free_share >= tb.free_share):
                tb = axial
            if tb is not None and tb.free_share > 0.0:
                tables.append(tb)
        return tables

    def _apart_everywhere(self, pairs: list[tuple[int, int]]) -> list[tuple[int, int]]:
        """The ``pairs`` (geometry, obstacle row) of ``invariant_obstacle_pairs`` that the exact test finds apart, by
        more than ``INVARIANT_CLEARANCE`` beyond their margin, in one configuration: then in every one."""
        if not pairs:
            return []
        st, gm = self.stage, self._gmodel
        q = np.clip(np.zeros(self.nq), self.lower, self.upper)
        data, gd = self._model.createData(), self._history_free(gm.createData())
        pin.updateGeometryPlacements(self._model, data, gm, gd, q)
        out = []
        for g, o in pairs:
            pid = int(st.opair[g, o])
            req = gd.collisionRequests[pid]
            pin.computeDistance(gm, gd, pid)
            if float(gd.distanceResults[pid].min_distance) > float(req.security_margin) + INVARIANT_CLEARANCE \
                    and not pin.computeCollision(gm, gd, pid):
                out.append((g, o))
        return out

    def _close_pairs(self, rng: np.random.Generator, n: int = 256,
                     rows: int = 32) -> tuple[np.ndarray, dict[int, tuple[np.ndarray, np.ndarray]]]:
        """The robot-robot pairs that need tight covers, and those covers (geometry -> centres, padded radii in its
        joint frame).

        On ``n`` random configurations, a pair whose default spheres touch while coal says it is apart (its distance,
        measured on up to ``rows`` of the touching configurations) on more than ``CLOSE_SHARE`` of them is one: links
        that stay closer than the cover's tolerance (the UR5's base and upper arm, its forearm and wrist). Each of its
        geometries gets ``close_cover``: tight (a quarter of the pair's ``CLOSE_QUANTILE`` clearance) on the parts
        that came near the partner's spheres on those configurations, the default fit elsewhere."""
        st = self.stage
        Q = st.random_in_limits(rng, n)
        touch = st.pair_touch(Q, st.all_self_pairs)
        share = touch.mean(axis=0)
        model, gm = self._model, self._gmodel
        data, gd = model.createData(), gm.createData()
        chosen: list[int] = []
        tol_of: dict[int, float] = {}
        seen: dict[int, list[tuple[int, np.ndarray]]] = {}
        for p in np.flatnonzero(share > CLOSE_SHARE).tolist():
            idx = np.flatnonzero(touch[:, p])
            sub = idx[::max(1, idx.size // rows)][:rows]
            pid = int(st.self_pair_ids[p])
            d = np.empty(sub.size)
            for k, i in enumerate(sub.tolist()):
                pin.updateGeometryPlacements(model, data, gm, gd, Q[i])
                pin.computeDistance(gm, gd, pid)
                d[k] = float(gd.distanceResults[pid].min_distance)
            apart = d > 2 * RADIUS_PAD
            if share[p] * apart.mean() <= CLOSE_SHARE:
                continue
            tol = float(np.clip(np.quantile(d[apart], CLOSE_QUANTILE) / 4, CLOSE_TOL_MIN, self.spheres.tolerance / 2))
            chosen.append(p)
            a, b = (int(v) for v in st.all_self_pairs[p])
            for g, h in ((a, b), (b, a)):
                tol_of[g] = min(tol_of.get(g, math.inf), tol)
                seen.setdefault(g, []).append((h, Q[sub[apart]]))
        covers: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        objs = list(gm.geometryObjects)
        for g, partners in seen.items():
            og = objs[g]
            Cs, Rs = [], []
            for h, Qh in partners:
                Ch, Rh = st.cover.geometry_spheres(h)  # joint frame of h, padded
                jh = int(st.cover.geom_joint[h])
                for q in Qh:
                    pin.forwardKinematics(model, data, q)
                    Mh = data.oMi[jh]
                    Mg = data.oMi[int(og.parentJoint)] * og.placement
                    Wc = Ch @ np.asarray(Mh.rotation).T + np.asarray(Mh.translation)
                    Cs.append((Wc - np.asarray(Mg.translation)) @ np.asarray(Mg.rotation))
                    Rs.append(Rh)
            C, R = close_cover(og.geometry, (np.concatenate(Cs), np.concatenate(Rs)), tol_of[g], self.spheres)
            covers[g] = _to_joint(C, R, og.placement)
        return np.array(chosen, dtype=np.int64), covers

    def sphere_tables(self) -> SphereTables | None:
        """``SphereTableChecker.sphere_tables``: the stage's kernel tables (pairs ranked) and the joint limits;
        ``None`` on the numpy back-end, with pairs the spheres never test (``always``), or when the base sits in an
        obstacle (every configuration collides)."""
        st = self.stage
        if st.options.backend == "numpy" or st.always.size or self._static_collision is not None or self._blocked:
            return None
        if not st._ranked:
            st._rank_pairs()
        return SphereTables(F=st._F, I=st._I, pad=st._zero_pad, pairs=st._kpairs, always=st.always, TM=st._TM,
                            TB=st._TB, n_pairs=int(st.n_pairs), lower=self._lower, upper=self._upper)

    def count_classified(self, configs: int, free: int, proven: int) -> None:
        """``SphereTableChecker.count_classified``: counted as ``valid_runs`` counts its rows."""
        self.counters.configs += configs
        sc = self.sphere_counters
        sc.sphere_configs += configs
        sc.sphere_free += free
        sc.proven += proven

    def reset_counters(self) -> None:
        """Zero the counters (the checker's and the sphere stage's, in place)."""
        super().reset_counters()
        sc = self.sphere_counters
        for name in sc.__dict__:
            setattr(sc, name, 0)

    # ------------------------------------------------------------------ the stage, then coal on undecided pairs
    def _settle(self, q: np.ndarray, pairs: np.ndarray) -> bool:
        """The exact test of ``q``, the sphere stage having left ``pairs`` (collision-pair ids) undecided and proven
        every other pair apart by more than ``RADIUS_PAD``: coal on those pairs alone, each mesh pair first on the
        convex hulls of its meshes (``_hulls``), then, if the hulls are not apart by ``HULL_MARGIN``, on the meshes
        with the exact checker's own functors, requests and placements (``collides_pairs``'s), so the verdict is its
        whole-configuration one.

        Why the hulls: the pairs left to coal are near ones, and a mesh test of a near miss walks deep into both
        trees (~40 us on the MBM UR5's meshes on average, up to ~7 ms for its 40 000-triangle gripper base against
        a box), where a hull test costs ~4 us and clears two thirds of the free pairs. A hull contains its mesh,
        so hulls apart prove the meshes apart."""
        sc = self.sphere_counters
        sc.exact_configs += 1
        sc.exact_pairs += int(pairs.shape[0])
        hull = self._hull_stage
        if hull is None:
            return self.collides_pairs(q, pairs)
        model, data, gm, gd = self._model, self._data, self._gmodel, self._gdata
        pin.updateGeometryPlacements(model, data, gm, gd, q)
        cc = pin.computeCollision
        hgm, hgd, useful = hull
        placed = False
        for p in pairs.tolist():
            if useful[p]:
                if not placed:
                    pin.updateGeometryPlacements(model, data, hgm, hgd)  # the joint frames of ``q``, already placed
                    placed = True
                if not cc(hgm, hgd, p):
                    continue
            if cc(gm, gd, p):
                return True
        return False

    #: ``_settle``'s hull pre-test (``_hulls``), made at the end of the set-up; until then plain coal
    _hull_stage: tuple[pin.GeometryModel, pin.GeometryData, list[bool]] | None = None

    def _hulls(self) -> tuple[pin.GeometryModel, pin.GeometryData, list[bool]] | None:
        """(the geometry model with every mesh replaced by its convex hull, its data with every pair's security
        margin raised by ``HULL_MARGIN``, per collision pair whether a hull stands in for one of its bodies), or
        ``None`` when no pair has a mesh (~1-2 ms: a copy of the geometry model sharing its geometries, and its
        data); the robot's hulls are made once per robot."""
        gm = self._gmodel
        nr = self._n_robot_geoms
        key = (self._robot_key, nr)
        objs = gm.geometryObjects
        with _HULLS_LOCK:  # qhull writes a hull into its mesh object, which checkers may share: one at a time
            robot_hulls = _ROBOT_HULLS.get(key)
            if robot_hulls is None:  # (~0.2 ms a mesh even with coal's hull kept on it)
                robot_hulls = _ROBOT_HULLS[key] = [geometry_hull(objs[i].geometry) for i in range(nr)]
            hulls = robot_hulls + [geometry_hull(objs[i].geometry) for i in range(nr, len(objs))]
        useful = [hulls[int(p.first)] is not None or hulls[int(p.second)] is not None for p in gm.collisionPairs]
        if not any(useful):
            return None
        hgm = hull_geometry_model(gm, hulls)
        hgd = self._history_free(hgm.createData())
        own = self._gdata.collisionRequests
        for k, req in enumerate(hgd.collisionRequests):
            req.security_margin = float(own[k].security_margin) + HULL_MARGIN
            req.distance_upper_bound = req.security_margin + PAIR_DISTANCE_BOUND
        return hgm, hgd, useful

    def _staged(self, q: np.ndarray) -> bool:
        """Collision of one in-limits configuration: spheres, then coal on the undecided pairs (no ``counters``)."""
        sc = self.sphere_counters
        sc.sphere_configs += 1
        f, pairs = self.stage.classify_one(q)
        if f == 0:
            sc.sphere_free += 1
            return False
        if f == 2:
            sc.proven += 1
            return True
        return self._settle(q, pairs)

    def _collides(self, q: np.ndarray) -> bool:
        return self._staged(q)

    def is_valid(self, q: Any) -> bool:
        """``True`` if ``q`` (nq,) is inside the joint limits and collision-free."""
        t0 = time.perf_counter()
        if type(q) is not np.ndarray or q.dtype != np.float64 or q.shape != self._shape:
            q = self._vector(q, "q")
        ok = self._limits_ok(*q.tolist())
        if not ok:
            ok = self._in_limits(q, "q")
        if ok:
            ok = not (self._blocked or self._staged(q))
        c = self.counters
        c.configs += 1
        c.time_s += time.perf_counter() - t0
        return ok

    def valid_runs(self, Q: Any, runs: Any) -> np.ndarray:
        """Validity (n,) of configurations grouped in runs (``runs`` (n,): non-decreasing run ids, each run one
        segment's points in walking order): ``is_valid_batch``'s verdicts up to and including each run's first
        invalid row; behind it a row reported valid is valid, and one reported invalid may be untested (a planner
        keeps only the points before a segment's first collision).

        The kernel classifies every row (a chunk per call); coal settles the undecided rows in order and skips
        those behind a proven or settled collision of their run (~12 % of the undecided rows of the Lazy PRM's edge
        checks on MBM). Counts every row in ``counters.configs``, like ``is_valid_batch``."""
        t0 = time.perf_counter()
        Q, inside = self._batch_in_limits(Q, "Q")
        n = Q.shape[0]
        runs = np.asarray(runs, dtype=np.int64)
        if runs.shape != (n,):
            raise InvalidRequest(f"expected {n} run ids, got shape {runs.shape}", field="runs")
        if self._static_collision is not None or self._blocked:
            ok = np.zeros(n, dtype=bool)
        elif inside.all():  # (a planner's batches: points of segments between valid configurations)
            ok = self._runs_staged(np.ascontiguousarray(Q), runs)
        else:  # a row outside the limits is invalid (its run's later rows are still tested: rare)
            ok = inside.copy()
            idx = np.flatnonzero(inside)
            if idx.size:
                ok[idx] = self._runs_staged(np.ascontiguousarray(Q[idx]), runs[idx])
        c = self.counters
        c.configs += n
        c.time_s += time.perf_counter() - t0
        return ok

    def _runs_staged(self, Q: np.ndarray, runs: np.ndarray) -> np.ndarray:
        """``valid_runs``' verdicts of in-limits rows: kernel chunks, each settled by ``_settle_runs``."""
        n = Q.shape[0]
        ok = np.ones(n, dtype=bool)
        hit_runs: set[int] = set()  # runs with a collision so far
        for a in range(0, n, CHUNK):
            sub = Q[a:a + CHUNK]
            _, o, amb, namb = self.stage.classify(sub)
            ok[a:a + o.shape[0]] = self._settle_runs(sub, runs[a:a + o.shape[0]], o, amb, namb, hit_runs)
        return ok

    def _settle_runs(self, Q: np.ndarray, runs: np.ndarray, out: np.ndarray, amb: np.ndarray, namb: np.ndarray,
                     hit_runs: set[int]) -> np.ndarray:
        """Verdicts (m,) of rows the kernel classified (``out``, ``amb``, ``namb`` as ``SphereStage.classify`` gives
        them): in order, each row the spheres did not clear either ends its run (proven colliding) or goes to coal
        unless a collision of its run (``hit_runs``, updated) precedes it; counted in the sphere counters."""
        sc = self.sphere_counters
        m = out.shape[0]
        sc.sphere_configs += m
        flagged = np.flatnonzero(out)
        sc.sphere_free += m - flagged.size
        ok = np.ones(m, dtype=bool)
        if not flagged.size:  # (all free: the usual chunk)
            return ok
        ok[flagged] = False
        for k, run, f in zip(flagged.tolist(), runs[flagged].tolist(), out[flagged].tolist(), strict=True):
            if f == 2:
                sc.proven += 1
                hit_runs.add(run)
            elif run not in hit_runs:
                if self._settle(Q[k], amb[k, :namb[k]]):
                    hit_runs.add(run)
                else:
                    ok[k] = True
        return ok

    def settle_classified(self, Q: np.ndarray, runs: np.ndarray, out: np.ndarray, amb: np.ndarray,
                          namb: np.ndarray) -> np.ndarray:
        """``SphereTableChecker.settle_classified``: ``valid_runs``' verdicts of rows a caller classified with
        ``sphere_tables`` (every row counted)."""
        t0 = time.perf_counter()
        ok = self._settle_runs(Q, runs, out, amb, namb, set())
        c = self.counters
        c.configs += out.shape[0]
        c.time_s += time.perf_counter() - t0
        return ok

    def collides_batch_staged(self, Q: np.ndarray) -> np.ndarray:
        """Collision flags (n,) of in-limits rows: kernel calls over the batch, coal on the undecided pairs of the
        undecided rows (no ``counters``)."""
        n = Q.shape[0]
        sc = self.sphere_counters
        sc.sphere_configs += n
        if n <= CHUNK:  # (most calls: a few edges' points)
            return self._settle_chunk(Q, *self.stage.classify(Q)[1:])
        hit = np.empty(n, dtype=bool)
        for a in range(0, n, CHUNK):
            sub = np.ascontiguousarray(Q[a:a + CHUNK])
            hit[a:a + sub.shape[0]] = self._settle_chunk(sub, *self.stage.classify(sub)[1:])
        return hit

    def _settle_chunk(self, Q: np.ndarray, out: np.ndarray, amb: np.ndarray, namb: np.ndarray) -> np.ndarray:
        """Collision flags of a classified chunk: proven rows collide, free rows do not, coal settles the rest."""
        sc = self.sphere_counters
        if not out.any():  # (all free: more often than not)
            sc.sphere_free += out.shape[0]
            return np.zeros(out.shape[0], dtype=bool)
        hit = out == 2
        sc.proven += int(np.count_nonzero(hit))
        undecided = np.flatnonzero(out == 1)
        sc.sphere_free += out.shape[0] - int(np.count_nonzero(out))
        for i in undecided.tolist():
            hit[i] = self._settle(Q[i], amb[i, :namb[i]])
        return hit

    def _batch_collisions(self, Q: np.ndarray) -> np.ndarray:
        """``is_valid_batch``'s stage: the spheres first, coal for what they leave undecided."""
        return self.collides_batch_staged(Q)

    def _scan(self, Q: np.ndarray, bisect: bool, stop: int) -> tuple[int, int]:
        """``CollisionChecker``'s motion scan with the stage in front: the kernel classifies the points (in the exact
        checker's order) in growing chunks (``SCAN_FIRST`` doubling up to ``SCAN_CHUNK``), then coal settles the
        undecided ones of a chunk in that order, up to the first collision. Returns (row of the first colliding
        point or -1, points visited: up to and including it).

        Chunks, not one kernel call per undecided point: where some pair stays undecided on most points (a link
        resting a few mm above a floor) a call per point cost more than the points' coal tests."""
        order = _order_array(Q.shape[0], bisect)
        sc = self.sphere_counters
        k, size = 0, SCAN_FIRST
        while k < stop:
            hi = min(stop, k + size)
            size = min(SCAN_CHUNK, 2 * size)
            rows = order[k:hi]
            _, out, amb, namb = self.stage.classify(Q, rows)
            f = out[rows]
            for p in np.flatnonzero(f).tolist():
                row = int(rows[p])
                if f[p] == 2 or self._settle(Q[row], amb[p, :namb[p]]):
                    sc.sphere_configs += p + 1
                    sc.sphere_free += int(p - np.count_nonzero(f[:p]))
                    sc.proven += int(f[p] == 2)
                    return row, k + p + 1
            sc.sphere_configs += hi - k
            sc.sphere_free += int(np.count_nonzero(f == 0))
            k = hi
        return -1, stop

    def certify_motion(self, q0: Any, q1: Any, half_width: float = 0.005, min_half_width: float = 2.5e-4) -> bool:
        """Continuous check of q0 -> q1: ``True`` only if the whole segment (every configuration on it, not only grid
        points) is proven free; ``False`` if a configuration on it collides, an end is outside the joint limits, or
        no proof is found (``certify_segment`` from cells of max-norm half-width ``half_width`` rad down to
        ``min_half_width``: e.g. a grazing contact)."""
        q0 = self._vector(q0, "q0")
        q1 = self._vector(q1, "q1")
        for name, v in (("half_width", half_width), ("min_half_width", min_half_width)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise InvalidRequest("must be a positive number", field=name)
        self.counters.motions += 1
        for name, q in (("q0", q0), ("q1", q1)):
            if not (self._limits_ok(*q.tolist()) or self._in_limits(q, name)):
                return False
        return self.certify_segment(q0, q1, float(half_width), float(min_half_width)) is None

    def certify_segment(self, q0: np.ndarray, q1: np.ndarray, half_width: float, min_half_width: float,
                        exact_half_width: float | None = None) -> float | None:
        """Continuous certificate of the in-limits segment q0 -> q1 for a planner: ``None`` when every configuration
        on it is proven free, else the fraction t in [0, 1] of a configuration q0 + t (q1 - q0) that collides or
        that no proof reached (the first one found, walking from q0).

        The segment is tiled by cells of max-norm half-width ``half_width`` (rad), each tested at its centre: padded
        spheres clear a cell in one kernel call for all of them (``SphereStage.interval_classify``), free tables (in
        the same call) the robot-robot pairs whose cell stays in free table cells. A cell left open wider than
        ``exact_half_width`` (default ``half_width``) is halved; a narrower one goes to coal on the
        pairs still open, each with a security margin grown by the most the cell's motion can bring that pair
        closer (``swept.SweptCertifier.pair_lever``; a padded mesh test walks deep into both trees, ~30-70 us, where
        a padded sphere row costs ~1 us, hence the halving first), and if coal does not clear it, its centre is
        tested exactly (a collision ends the certificate) and it is halved, down to ``min_half_width``, below which
        it is reported unproven (a contact closer than its padding, or a graze); a cell holding an end of the segment
        goes down to ``min_half_width`` / ``END_SPLIT``. Counted as one configuration per cell tested."""
        t0 = time.perf_counter()
        D = q1 - q0
        dmax = float(np.max(np.abs(D))) if D.size else 0.0
        c, sc = self.counters, self.sphere_counters
        if self._static_collision is not None or self._blocked:
            c.configs += 1
            c.time_s += time.perf_counter() - t0
            return 0.0
        if dmax == 0.0:
            hit = self._staged(q0)
            c.configs += 1
            c.time_s += time.perf_counter() - t0
            return 0.0 if hit else None
        m = max(1, math.ceil(dmax / (2 * half_width) - 1e-12))
        h = 0.5 / m
        ts = (np.arange(m) + 0.5) / m
        lever = self._pair_lever()
        absd = np.abs(D)
        wide = (half_width if exact_half_width is None else exact_half_width) * (1 + 1e-9)
        end_cells = min_half_width / END_SPLIT
        result: float | None = None
        spans = _PairSpans()
        while ts.size and result is None:
            M = q0 + ts[:, None] * D
            c.configs += ts.size
            sc.sphere_configs += ts.size
            if h * dmax > wide:  # a coarse cell: padded spheres only (no pair lists), halved where they touch
                open_cells = ts[self.stage.interval_flags(M, D, h) != 0]
                sc.sphere_free += ts.size - open_cells.size
                sc.certified_intervals += ts.size - open_cells.size
                halve = open_cells.tolist()
            else:
                result, halve = self._fine_cells(M, ts, D, h, dmax, min_half_width, lever, absd, end_cells,
                                                 spans)
            if result is None and halve:
                h *= 0.5
                mid = np.asarray(halve)
                ts = np.sort(np.concatenate([mid - h, mid + h]))
            else:
                ts = ts[:0]
        c.time_s += time.perf_counter() - t0
        return result

    def _fine_cells(self, M: np.ndarray, ts: np.ndarray, D: np.ndarray, h: float, dmax: float,
                    min_half_width: float, lever: np.ndarray, absd: np.ndarray,
                    end_half_width: float, spans: _PairSpans) -> tuple[float | None, list[float]]:
        """One fine level of ``certify_segment``: the cells centred at M (rows; fractions ``ts``) of half-width h.
        Returns (the fraction of a failure, or ``None``; the cells to halve). A cell holding an end of the segment
        is halved down to ``end_half_width`` rather than ``min_half_width``: an end is a valid configuration, often
        a goal set close to a contact, and a contact the motion leaves is proven by ever smaller cells at the end
        and wider ones behind them.

        ``spans``: the stretches of the segment where a pair is already proven apart (``_PairSpans``). A pair's
        padded test is made for several cells around at once (its pad that many times larger): the pairs that reach
        coal along a segment are mostly links of the robot that stay millimetres apart (an MBM UR5's forearm and
        gripper, 2-15 mm, against pads of ~0.4 mm), so one test clears the cells that follow."""
        c, sc = self.counters, self.sphere_counters
        out, amb, namb = self.stage.interval_classify(M, D, h)
        cleared = int(np.count_nonzero(out == 0))
        sc.sphere_free += cleared
        sc.certified_intervals += cleared
        if cleared == out.shape[0]:
            return None, []
        # (the compiled kernel reads the free tables on the intervals itself; the NumPy reference leaves them here)
        tabled = self.stage.interval_tables(M, D, h) if self.stage.options.backend == "numpy" else {}
        halve: list[float] = []
        for k in np.flatnonzero(out).tolist():
            if out[k] == 2:
                sc.proven += 1
                return float(ts[k]), []
            lo, hi = float(ts[k]) - h, float(ts[k]) + h  # (the pairs a free table or a span proves on the cell drop)
            pairs = [p for p in amb[k, :namb[k]].tolist()
                     if not (p in tabled and tabled[p][k]) and not spans.covers(p, lo, hi)]
            if not pairs:
                sc.certified_intervals += 1
                continue
            sc.exact_intervals += 1
            if self._padded_spans(M[k], pairs, h * (lever[pairs] @ absd), float(ts[k]), h, spans):
                sc.certified_intervals += 1
                continue
            pairs = np.asarray(pairs, dtype=np.int64)
            c.configs += 1
            end = ts[k] - h <= 1e-12 or ts[k] + h >= 1.0 - 1e-12
            if self._settle(M[k], pairs) or h * dmax <= (end_half_width if end else min_half_width):
                return float(ts[k]), []
            halve.append(float(ts[k]))
        return None, halve

    @property
    def certifies_segments(self) -> bool:
        """``SegmentCertifier.certifies_segments``: the exact checker has a padded-clearance tester for this robot
        (its pair levers bound the padded margins)."""
        return self.swept_certifier() is not None

    def _pair_lever(self) -> np.ndarray:
        """(collision pairs, nq): ``swept.SweptCertifier.pair_lever`` of the exact checker (made once)."""
        lever = self.__dict__.get("_pair_lever_rows")
        if lever is None:
            sw = self.swept_certifier()
            if sw is None:
                raise InvalidRequest("continuous certification needs 1-dof revolute or prismatic joints",
                                     field="robot")
            lever = self.__dict__["_pair_lever_rows"] = np.asarray(sw.pair_lever, dtype=float)
        return lever

    def _padded_spans(self, q: np.ndarray, pairs: list[int], pads: np.ndarray, t: float, h: float,
                      spans: _PairSpans) -> bool:
        """Whether coal finds each of ``pairs`` (collision-pair ids) at ``q`` farther apart than its own security
        margin plus its pad in ``pads`` (m) plus ``swept.MARGIN_EPS`` (GJK's tolerance): then the pair stays apart
        wherever the motion moves it by less than its pad, on the cell of half-width ``h`` centred at fraction ``t``
        of the segment. A robot-robot pair is first tried over ``spans.cells(p)`` times the cell (its pad that many
        times larger, at most ``SPAN_PAD``): if it passes, it is proven apart on that span, kept in ``spans``; if
        not, it is tested on the cell alone, as an obstacle pair is. A mesh pair is tried on its convex hulls first
        (``_settle``'s pre-test, its margin grown by the same pad): hulls that far apart prove the meshes that far
        apart.

        It runs on ``_settle``'s (history-free) data, each request's margin grown for its one test and put back
        after it: a second set of data would cost a copy of every pair's request per scene (~1 ms on an MBM UR5)."""
        model, data, gm, gd = self._model, self._data, self._gmodel, self._gdata
        pin.updateGeometryPlacements(model, data, gm, gd, q)
        hull = self._hull_stage
        placed = False
        for p, pad in zip(pairs, pads.tolist(), strict=True):
            use_hull = hull is not None and hull[2][p]
            if use_hull and not placed:
                pin.updateGeometryPlacements(model, data, hull[0], hull[1])  # the joint frames of ``q``, placed
                placed = True
            cells = 1
            if p < self._n_self_pairs:  # (an obstacle pair that reaches coal is mostly a near one: a grasp, a shelf)
                cells = min(spans.cells(p), max(1, int(SPAN_PAD / pad)) if pad > 0 else SPAN_MAX)
            if cells > 1:
                if (use_hull and not _collides_padded(hull[0], hull[1], p, pad * cells)) or \
                        not _collides_padded(gm, gd, p, pad * cells):
                    spans.passed(p, t - cells * h, t + cells * h, cells)
                    continue
                spans.failed(p)
            if use_hull and not _collides_padded(hull[0], hull[1], p, pad):
                continue
            if _collides_padded(gm, gd, p, pad):
                return False
        return True

    def sphere_certifier(self) -> SphereIntervalCertifier:
        """Padded-sphere interval certification (``SphereIntervalCertifier``), an ``IntervalCertifier``.

        Not the planner's: its cells fall back to points where they fail, so it certifies the grid, not the segment.
        The Lazy PRM certifies with ``certify_segment``, continuous to the end."""
        cached = self.__dict__.get("_sphere_certifier")
        if cached is None:
            cached = self.__dict__["_sphere_certifier"] = SphereIntervalCertifier(self)
        return cached


def _collides_padded(gm: pin.GeometryModel, gd: pin.GeometryData, p: int, pad: float) -> bool:
    """coal's collision test of pair ``p`` with its security margin grown by ``pad`` + ``MARGIN_EPS`` (and the
    distance bound ``computeCollision`` keeps at margin + ``PAIR_DISTANCE_BOUND``), the request put back after."""
    req = gd.collisionRequests[p]
    margin, bound = req.security_margin, req.distance_upper_bound
    req.security_margin = margin + pad + MARGIN_EPS
    req.distance_upper_bound = req.security_margin + PAIR_DISTANCE_BOUND
    try:
        return bool(pin.computeCollision(gm, gd, p))
    finally:
        req.security_margin, req.distance_upper_bound = margin, bound


class _PairSpans:
    """``certify_segment``'s memory along one segment: per robot-robot pair, the stretches [lo, hi] (fractions of the
    segment) where a padded test proved it apart, and how many cells its next test covers (``cells``:
    ``SPAN_CELLS`` at first, doubled after each wide test that passes, up to ``SPAN_MAX``; one, for the rest of the
    segment, after a wide test that fails).

    A pair's stretches are kept disjoint and sorted (overlapping ones merged: their union is proven), so a lookup is
    one bisection; a segment's fine cells ask ~20 stretches each on the MBM UR5."""

    def __init__(self) -> None:
        self._lo: dict[int, list[float]] = {}
        self._hi: dict[int, list[float]] = {}
        self._cells: dict[int, int] = {}

    def covers(self, p: int, lo: float, hi: float) -> bool:
        """Whether pair ``p`` is proven apart on all of [lo, hi]."""
        starts = self._lo.get(p)
        if not starts:
            return False
        i = bisect.bisect_right(starts, lo) - 1  # the only stretch that can hold lo: the last starting at or before
        return i >= 0 and hi <= self._hi[p][i]

    def cells(self, p: int) -> int:
        """How many cells pair ``p``'s next test covers."""
        return self._cells.get(p, SPAN_CELLS)

    def passed(self, p: int, lo: float, hi: float, cells: int) -> None:
        """Pair ``p`` proven apart on [lo, hi] by a test over ``cells`` cells."""
        starts, ends = self._lo.setdefault(p, []), self._hi.setdefault(p, [])
        i = bisect.bisect_left(starts, lo)
        if i > 0 and ends[i - 1] >= lo:  # it overlaps the stretch before
            i -= 1
            lo = starts[i]
        j = i
        while j < len(starts) and starts[j] <= hi:  # ... and those after that it reaches
            hi = max(hi, ends[j])
            j += 1
        starts[i:j], ends[i:j] = [lo], [hi]
        if cells > 1:
            self._cells[p] = min(SPAN_MAX, 2 * cells)

    def failed(self, p: int) -> None:
        """A wide test of pair ``p`` did not clear it: it is near, tested cell by cell from now on."""
        self._cells[p] = 1


#: ``certify_segment`` tests a robot-robot pair over this many cells at first, up to ``SPAN_MAX`` later
#: (``_PairSpans``; on MBM segments replayed in one process, 0.84-0.92x the UR5's certification time of one test a
#: cell, the Panda's 0.98x: its robot pairs that reach coal are ~1 mm apart)
SPAN_CELLS = 8
SPAN_MAX = 16
#: ... and with a pad of at most this (m): coal's test costs more the wider its margin (~30 us at 1 mm on the MBM
#: UR5's forearm and gripper, ~300-800 us at 20 mm)
SPAN_PAD = 3e-3

#: ``certify_segment`` halves a cell that holds an end of its segment down to its ``min_half_width`` / this (a goal
#: ~20 um from a contact needs cells ~256x finer than the certification's; coal's tolerance, ``swept.MARGIN_EPS``
#: = 10 um, is the floor of what any cell proves)
END_SPLIT = 1024
#: the sphere certifier's interval half-widths (rad of max-norm motion), coarse to fine: a padded-sphere test costs
#: about one kernel row, so a cell that fails is halved rather than checked point by point
SPHERE_HALF_WIDTHS = (0.04, 0.02, 0.01, 0.005, 0.0025)
#: a padded-sphere test is worth it on a cell of at least this many fine points (``SphereIntervalCertifier``)
SPHERE_MIN_POINTS = 3


class SphereIntervalCertifier:
    """Interval certification by padded spheres alone (``protocol.IntervalCertifier``; ``sphere_certifier()``).

    ``free(level, Q, direction)``: around each row q of Q, the interval of half-width ``h = max_half_width(level,
    direction)`` (fraction of ``direction``) is certified free when every fine sphere, grown by the most it can
    move over the interval, clears every checked pair (``SphereStage.interval_flags``: absolute motion against
    obstacles, motion relative to the other body for robot-robot pairs, finer covers where refined). A row the
    spheres do not clear stays uncertified: the caller halves it or checks its points. Each row counts as one
    configuration check."""

    def __init__(self, checker: SphereCollisionChecker) -> None:
        self._checker = checker
        self.half_widths = SPHERE_HALF_WIDTHS
        self.min_points = SPHERE_MIN_POINTS

    def max_half_width(self, level: int, direction: np.ndarray) -> float:
        """Half-width (fraction of the segment q0 -> q0 + direction) of the interval a pass at ``level`` certifies."""
        n = float(np.max(np.abs(direction))) if direction.size else 0.0
        return math.inf if n <= 0 else self.half_widths[level] / n

    def free(self, level: int, Q: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """(n,) bool: the intervals around the rows of Q (in-limits rows) along ``direction`` are free."""
        t0 = time.perf_counter()
        Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, self._checker.nq)
        D = np.asarray(direction, dtype=float)
        h = self.max_half_width(level, D)
        stage = self._checker.stage
        ok = (stage.flags(Q, None, stage.cert_pairs) if math.isinf(h) else stage.interval_flags(Q, D, h)) == 0
        sc = self._checker.sphere_counters
        sc.sphere_configs += Q.shape[0]
        sc.certified_intervals += int(ok.sum())
        c = self._checker.counters
        c.configs += Q.shape[0]
        c.time_s += time.perf_counter() - t0
        return ok


def warm(robots: tuple[str, ...] = ("hp20d",)) -> None:
    """Load (or compile, once per machine) the kernel's specialisations and derive the named embedded robots'
    covers and parts in this process, so that a first query does not wait for them: a service worker calls it after
    it starts, an image build to fill its caches."""
    from servoplan.robot.model import load_robot

    for name in robots:
        robot = load_robot(name)
        checker = SphereCollisionChecker(robot, Scene())
        q = np.clip(np.zeros(robot.nq), robot.lower, robot.upper)
        checker.is_valid(q)
        checker.is_valid_batch(np.tile(q, (9, 1)))
        checker.stage.interval_flags(np.tile(q, (9, 1)), np.ones(robot.nq), 0.01)


def sphere_checker(robot: RobotModel, scene: Scene, options: CollisionOptions | None = None, *,
                   base_dir: str | Path | None = None, spheres: SphereOptions | None = None) -> SphereCollisionChecker:
    """A ``SphereCollisionChecker`` (the exact checker's interface and verdicts, sphere stage in front); what
    ``factory.default_checker`` builds for ``kind="spheres"``."""
    return SphereCollisionChecker(robot, scene, options, base_dir=base_dir, spheres=spheres)


__all__ = ["SPHERE_HALF_WIDTHS", "SPHERE_MIN_POINTS", "SphereCollisionChecker", "SphereCounters",
           "SphereCover", "SphereIntervalCertifier", "SphereOptions",
           "SphereStage",
           "cover_geometry", "fit_cover", "flags_numpy", "obstacle_table", "sphere_checker", "warm"]
