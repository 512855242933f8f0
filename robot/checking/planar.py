"""The paper's 2-D point robot among convex polygons, with exact (not sampled) point and segment tests.

``PlanarChecker`` has the same API as the 3-D ``CollisionChecker`` so the planners cannot tell them apart.

Conventions
    A configuration is a point ``q = (x, y)`` in map units; ``bounds = [[xmin, xmax], [ymin, ymax]]`` (closed).
    Polygons are convex with counter-clockwise vertices. **Touching counts as collision**: each polygon is a
    closed set, so a point on an edge or at a vertex collides, and a segment that grazes a vertex or slides
    along an edge collides (conservative). A tolerance ``eps`` (default 1e-9 map units) is added on the
    obstacle's side, so a point within ``eps`` of an obstacle also counts as colliding.
    Motion tests are exact: the segment q0 -> q1 is clipped against every polygon's half-planes
    (Cyrus-Beck), so the ``step`` argument of ``first_collision``/``check_motion`` is accepted for API
    compatibility and ignored; ``first_invalid`` is the exact entry point into the first polygon hit.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking import planar_kernel
from servoplan.robot.checking.counters import CheckCounters

#: default tolerance (map units) added to every obstacle: points closer than this collide
EPS = 1e-9


#: the planar checker counts exactly like the 3-D one
PlanarCounters = CheckCounters


@dataclass
class PlanarMotion:
    """Result of an exact segment test q0 -> q1 (same fields as ``collision.MotionCheck``).

    ``first_invalid`` is the exact first point of the segment inside a polygon (closed) or outside the
    bounds, ``fraction`` its position in [0, 1] (1.0 if valid), ``last_valid`` the segment point ``eps``
    before it (q0 if the entry is at q0; q1 when valid), ``checks`` = 1 (one exact test).
    """

    valid: bool
    first_invalid: np.ndarray | None
    fraction: float
    last_valid: np.ndarray
    checks: int


def validate_bounds(bounds: Any, field: str = "bounds") -> np.ndarray:
    """``[[xmin, xmax], [ymin, ymax]]`` as a (2, 2) float array with finite values and min < max."""
    if bounds is None:
        raise InvalidRequest("point2d needs bounds [[xmin, xmax], [ymin, ymax]]", field=field)
    try:
        b = np.asarray(bounds, dtype=float)
    except (TypeError, ValueError):
        raise InvalidRequest("expected [[xmin, xmax], [ymin, ymax]]", field=field) from None
    if b.shape != (2, 2):
        raise InvalidRequest(f"expected [[xmin, xmax], [ymin, ymax]], got shape {b.shape}", field=field)
    if not np.all(np.isfinite(b)):
        raise InvalidRequest("values must be finite (no NaN or Inf)", field=field)
    for i in range(2):
        if not b[i, 0] < b[i, 1]:
            raise InvalidRequest(f"min must be below max, got {b[i].tolist()}", field=f"{field}[{i}]")
    return b


def validate_polygon(poly: Any, field: str) -> np.ndarray:
    """A convex, counter-clockwise polygon with ≥ 3 vertices as a (m, 2) array, else ``InvalidRequest``.

    Collinear consecutive vertices are allowed; zero area, clockwise order, reflex vertices and
    self-overlapping (winding twice) outlines are rejected.
    """
    try:
        P = np.asarray(poly, dtype=float)
    except (TypeError, ValueError):
        raise InvalidRequest("expected a list of [x, y] vertices", field=field) from None
    if P.ndim != 2 or P.shape[1] != 2:
        raise InvalidRequest(f"expected a list of [x, y] vertices, got shape {P.shape}", field=field)
    if P.shape[0] < 3:
        raise InvalidRequest(f"a polygon needs at least 3 vertices, got {P.shape[0]}", field=field)
    if not np.all(np.isfinite(P)):
        raise InvalidRequest("values must be finite (no NaN or Inf)", field=field)
    E = np.roll(P, -1, axis=0) - P  # edge i: P[i] -> P[i+1]
    lengths = np.hypot(E[:, 0], E[:, 1])
    if np.any(lengths == 0):
        raise InvalidRequest(f"repeated vertex at index {int(np.argmax(lengths == 0))}", field=field)
    area2 = float(np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1]))
    scale = float(np.max(lengths)) ** 2
    if area2 <= 1e-12 * scale:
        msg = "vertices must be counter-clockwise" if area2 < 0 else "polygon has zero area"
        raise InvalidRequest(msg, field=field)
    En = np.roll(E, -1, axis=0)
    cross = E[:, 0] * En[:, 1] - E[:, 1] * En[:, 0]
    if np.any(cross < -1e-12 * scale):
        i = int(np.argmin(cross))
        raise InvalidRequest(f"polygon is not convex (reflex vertex at index {(i + 1) % len(P)})", field=field)
    turning = float(np.sum(np.arctan2(cross, np.sum(E * En, axis=1))))
    if abs(turning - 2 * math.pi) > 1e-6:
        raise InvalidRequest("polygon outline winds more than once (not simple)", field=field)
    return P


class PlanarChecker:
    """Validity checks for a point in a rectangle among closed convex polygons (exact, vectorised).

    Parameters
    ----------
    bounds : array-like (2, 2)
        ``[[xmin, xmax], [ymin, ymax]]`` in map units (closed).
    polygons : sequence of (m_i, 2) vertex lists
        Convex, counter-clockwise, ≥ 3 vertices each; errors name ``scene.polygons[i]``.
    eps : float
        Tolerance (map units) on the obstacles' side: points within ``eps`` of a polygon collide.
    """

    exact_motions = True  # the bridge and the Lazy PRM may certify segments with ``first_collision`` exactly

    def __init__(self, bounds: Any, polygons: Any = (), eps: float = EPS) -> None:
        self.bounds = validate_bounds(bounds)
        if not (isinstance(eps, int | float) and math.isfinite(eps) and eps >= 0):
            raise InvalidRequest("must be a non-negative number", field="eps")
        self.eps = float(eps)
        if polygons is None:
            polygons = []
        if not isinstance(polygons, list | tuple):
            raise InvalidRequest("expected a list of polygons", field="scene.polygons")
        self.polygons = [validate_polygon(p, f"scene.polygons[{i}]") for i, p in enumerate(polygons)]
        # half-planes n·p <= c (+eps) of every polygon, as (K, P) grids: row k holds half-plane k of each of the P
        # polygons (a polygon with fewer than K repeats its last one, which changes no max or min). Reductions over
        # the leading axis are elementwise over contiguous rows, ~10x faster than ``reduceat`` over ragged columns.
        rows = []
        for P in self.polygons:
            E = np.roll(P, -1, axis=0) - P
            N = np.stack([E[:, 1], -E[:, 0]], axis=1)  # outward normal of a CCW edge
            N /= np.hypot(N[:, 0], N[:, 1])[:, None]
            rows.append((N, np.sum(N * P, axis=1)))
        K = max((len(N) for N, _ in rows), default=0)
        pick = [np.minimum(np.arange(K), len(N) - 1) for N, _ in rows]
        self._Nk = np.ascontiguousarray(np.stack([N[i] for (N, _), i in zip(rows, pick, strict=True)], axis=1)
                                        if rows else np.zeros((0, 0, 2)))  # (K, P, 2)
        self._Ck = (np.stack([c[i] for (_, c), i in zip(rows, pick, strict=True)], axis=1)[:, :, None] + self.eps
                    if rows else np.zeros((0, 0, 1)))  # (K, P, 1)
        # the same half-planes as (P, K) rows per polygon, for the compiled segment test
        self._NX = np.ascontiguousarray(self._Nk[:, :, 0].T)
        self._NY = np.ascontiguousarray(self._Nk[:, :, 1].T)
        self._C = np.ascontiguousarray(self._Ck[:, :, 0].T)
        self._lower = self.bounds[:, 0].copy()
        self._upper = self.bounds[:, 1].copy()
        self.counters = PlanarCounters()

    # ------------------------------------------------------------------ API shared with CollisionChecker
    @property
    def nq(self) -> int:
        """Configuration dimension (2)."""
        return 2

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds (2,)."""
        return self._lower.copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds (2,)."""
        return self._upper.copy()

    def reset_counters(self) -> None:
        """Zero the counters."""
        self.counters = PlanarCounters()

    def segment_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``SegmentTableChecker.segment_tables``: the polygons' half-planes as (P, K) rows, and the bounds."""
        return self._NX, self._NY, self._C, self._lower, self._upper

    def count_tested(self, configs: int, motions: int) -> None:
        """``SegmentTableChecker.count_tested``."""
        self.counters.configs += configs
        self.counters.motions += motions

    def obstacle_vertices(self) -> np.ndarray:
        """All polygon vertices (K, 2): the Lazy PRM's vertex seeds (C-space = workspace here)."""
        if not self.polygons:
            return np.zeros((0, 2))
        return np.concatenate(self.polygons)

    def _vector(self, q: Any, field: str) -> np.ndarray:
        try:
            v = np.asarray(q, dtype=float)
        except (TypeError, ValueError):
            raise InvalidRequest("expected [x, y]", field=field) from None
        if v.shape != (2,):
            raise InvalidRequest(f"expected 2 values, got shape {v.shape}", field=field)
        if not np.all(np.isfinite(v)):
            raise InvalidRequest("values must be finite (no NaN or Inf)", field=field)
        return v

    def _inside_any(self, Q: np.ndarray) -> np.ndarray:
        """(n,) bool: the point lies in (or on, or within eps of) some polygon."""
        if not self.polygons or Q.shape[0] == 0:
            return np.zeros(Q.shape[0], dtype=bool)
        S = self._Nk @ Q.T - self._Ck  # (K, P, n) signed distances minus eps
        return (S.max(axis=0) <= 0.0).any(axis=0)  # max over each polygon's half-planes, then any polygon

    def _in_bounds(self, Q: np.ndarray) -> np.ndarray:
        return ((self._lower <= Q) & (self._upper >= Q)).all(axis=1)

    def is_valid(self, q: Any) -> bool:
        """``True`` if ``q`` (2,) is inside the bounds and outside every (closed) polygon."""
        t0 = time.perf_counter()
        v = self._vector(q, "q")[None, :]
        ok = bool(self._in_bounds(v)[0] and not self._inside_any(v)[0])
        self.counters.configs += 1
        self.counters.time_s += time.perf_counter() - t0
        return ok

    def in_collision(self, q: Any) -> bool:
        """``True`` if ``q`` touches or lies inside a polygon (bounds ignored)."""
        v = self._vector(q, "q")[None, :]
        self.counters.configs += 1
        return bool(self._inside_any(v)[0])

    def is_valid_batch(self, Q: Any) -> np.ndarray:
        """Validity (n,) of points ``Q`` (n, 2)."""
        t0 = time.perf_counter()
        try:
            A = np.asarray(Q, dtype=float)
        except (TypeError, ValueError):
            raise InvalidRequest("expected a list of [x, y]", field="Q") from None
        if A.ndim == 1 and A.size == 0:
            A = A.reshape(0, 2)
        if A.ndim != 2 or A.shape[1] != 2:
            raise InvalidRequest(f"expected shape (n, 2), got {A.shape}", field="Q")
        if not np.all(np.isfinite(A)):
            raise InvalidRequest("values must be finite (no NaN or Inf)", field="Q")
        ok = self._in_bounds(A) & ~self._inside_any(A)
        self.counters.configs += A.shape[0]
        self.counters.time_s += time.perf_counter() - t0
        return ok

    def segment_entry(self, q0: np.ndarray, q1: np.ndarray) -> float:
        """Smallest t in [0, 1] with q0 + t (q1 - q0) in a closed polygon (``inf`` if none). Not counted.

        Cyrus-Beck clipping: for each polygon, t_enter = max over entering half-planes, t_exit = min over
        leaving ones; the (closed) segment meets the polygon iff t_enter <= t_exit, which includes a
        single touching point (vertex graze) and sliding along an edge (parallel, on the boundary).
        """
        a = np.asarray(q0, dtype=float)[None, :]
        return float(self.segment_entries(a, np.asarray(q1, dtype=float)[None, :])[0])

    def first_collision(self, q0: Any, q1: Any, step: float = 0.01) -> PlanarMotion:
        """Exact test of the segment q0 -> q1 (``step`` is ignored): the first point inside a polygon.

        q0 itself is not assumed free here: if q0 collides, ``fraction`` is 0. Points outside the bounds are
        invalid too; the bounds box is convex, so the segment stays inside iff both ends do.
        """
        t0 = time.perf_counter()
        a = self._vector(q0, "q0")
        b = self._vector(q1, "q1")
        t_hit = self.segment_entry(a, b)
        if not self._in_bounds(b[None, :])[0] or not self._in_bounds(a[None, :])[0]:
            t_hit = min(t_hit, self._bounds_exit(a, b))
        self.counters.motions += 1
        self.counters.time_s += time.perf_counter() - t0
        if not math.isfinite(t_hit):
            return PlanarMotion(True, None, 1.0, b.copy(), 1)
        d = b - a
        length = float(np.hypot(d[0], d[1]))
        t_before = max(0.0, t_hit - (self.eps / length if length > 0 else 0.0))
        return PlanarMotion(False, a + t_hit * d, float(t_hit), a + t_before * d, 1)

    def segment_entries(self, Q0: np.ndarray, Q1: np.ndarray) -> np.ndarray:
        """``segment_entry`` of many segments at once: (m,) smallest t in [0, 1] inside a polygon, ``inf`` if none.

        ``Q0``, ``Q1`` are (m, 2) float arrays (not validated, not counted). Cyrus-Beck per polygon, compiled
        (``planar_kernel``) once the kernels are loaded, else ``segment_entries_numpy``; ``segment_entry`` is this
        with m = 1, so both give bit-identical answers.
        """
        m = Q0.shape[0]
        if not self.polygons or m == 0:
            return np.full(m, math.inf)
        k = planar_kernel.compiled()
        if k is None:
            return self.segment_entries_numpy(Q0, Q1)
        out = np.empty(m)
        k.entries(self._NX, self._NY, self._C, np.ascontiguousarray(Q0, dtype=float),
                  np.ascontiguousarray(Q1, dtype=float), out)
        return out

    def segment_entries_numpy(self, Q0: np.ndarray, Q1: np.ndarray) -> np.ndarray:
        """``segment_entries`` in numpy, vectorised over segments x half-planes (the fallback and the reference)."""
        m = Q0.shape[0]
        if not self.polygons or m == 0:
            return np.full(m, math.inf)
        D = Q1 - Q0
        Nk = self._Nk
        den = Nk @ D.T  # (K, P, m)
        num = self._Ck - Nk @ Q0.T  # inside the half-plane at t iff num - t*den >= 0
        tiny = 1e-15 * np.maximum(1.0, np.maximum(np.abs(D[:, 0]), np.abs(D[:, 1])))
        ent = den < -tiny  # entering half-planes: t >= num/den
        lea = den > tiny  # leaving: t <= num/den
        t = np.divide(num, den, out=np.zeros_like(den), where=ent | lea)
        t_in = np.where(ent, t, -np.inf)
        # a parallel half-plane excludes the whole segment when q0 is strictly outside it
        t_out = np.where(lea, t, np.where(~ent & (num < 0), -np.inf, np.inf))
        enter = np.maximum(t_in.max(axis=0), 0.0)  # (P, m)
        leave = np.minimum(t_out.min(axis=0), 1.0)
        enter[enter > leave] = np.inf
        return enter.min(axis=0)

    def _pairs(self, Q0: Any, Q1: Any) -> tuple[np.ndarray, np.ndarray]:
        """Two (m, 2) float arrays of segment ends; ``InvalidRequest`` on a shape mismatch."""
        A = np.asarray(Q0, dtype=float).reshape(-1, 2)
        B = np.asarray(Q1, dtype=float).reshape(-1, 2)
        if A.shape != B.shape:
            raise InvalidRequest(f"Q0 and Q1 differ in shape: {A.shape} vs {B.shape}", field="Q1")
        return A, B

    def _entries_in_bounds(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``segment_entries`` of A[i] -> B[i] with the bounds as an obstacle too (a segment leaving them is invalid
        from where it leaves); ``InvalidRequest`` on NaN or Inf. Both ends inside the bounds (the common case,
        which also proves them finite) cost one test."""
        inside = bool((np.minimum(A, B) >= self._lower).all() and (np.maximum(A, B) <= self._upper).all())
        if not inside and not (np.isfinite(A).all() and np.isfinite(B).all()):
            raise InvalidRequest("values must be finite (no NaN or Inf)", field="Q0")
        k = planar_kernel.compiled()
        if k is not None and A.shape[0]:
            t_hit = np.empty(A.shape[0])
            k.entries_in_bounds(self._NX, self._NY, self._C, self._lower, self._upper, np.ascontiguousarray(A),
                                np.ascontiguousarray(B), t_hit)
            return t_hit
        t_hit = self.segment_entries(A, B)
        if not inside:
            for i in np.nonzero(~(self._in_bounds(A) & self._in_bounds(B)))[0].tolist():
                t_hit[i] = min(t_hit[i], self._bounds_exit(A[i], B[i]))
        return t_hit

    @staticmethod
    def _entry_points(A: np.ndarray, B: np.ndarray, t_hit: np.ndarray) -> np.ndarray:
        """(m, 2): A[i] + t_hit[i] (B[i] - A[i]) where the segment collides (finite t), NaN where it is free."""
        hit = np.full(A.shape, np.nan)
        bad = np.nonzero(t_hit != math.inf)[0]
        if bad.size:
            hit[bad] = A[bad] + t_hit[bad][:, None] * (B[bad] - A[bad])
        return hit

    def first_collision_batch(self, Q0: Any, Q1: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact tests of the segments ``Q0[i] -> Q1[i]`` (m, 2) in one vectorised pass (counted as m motions).

        Returns ``(valid (m,) bool, fraction (m,), first_invalid (m, 2))``: the same verdicts and entry points
        as ``first_collision`` row by row (``fraction`` 1.0 and ``first_invalid`` NaN for a valid segment).
        """
        t0 = time.perf_counter()
        A, B = self._pairs(Q0, Q1)
        t_hit = self._entries_in_bounds(A, B)
        c = self.counters
        c.motions += A.shape[0]
        valid = t_hit == math.inf
        frac = np.where(valid, 1.0, t_hit)
        hit = self._entry_points(A, B, t_hit)
        c.time_s += time.perf_counter() - t0
        return valid, frac, hit

    def segments_free(self, Q0: Any, Q1: Any) -> np.ndarray:
        """(m,) bool: the closed segment ``Q0[i] -> Q1[i]`` is free and inside the bounds (``first_collision_batch``'s
        verdicts without the entry points; counted as m motions)."""
        t0 = time.perf_counter()
        A, B = self._pairs(Q0, Q1)
        free = self._entries_in_bounds(A, B) == math.inf
        c = self.counters
        c.motions += A.shape[0]
        c.time_s += time.perf_counter() - t0
        return free

    def check_points_and_segments(self, P: Any, Q0: Any, Q1: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``is_valid_batch(P)`` and ``first_collision_batch(Q0, Q1)`` in one vectorised pass (fewer numpy calls).

        A point is tested as the degenerate segment p -> p, which is inside a closed polygon exactly when the
        point is (same half-plane values as ``is_valid``). Counted as len(P) configurations and len(Q0) motions.
        Returns ``(point_valid (p,), segment_valid (m,), first_invalid (m, 2))``.
        """
        t0 = time.perf_counter()
        Pn = np.asarray(P, dtype=float).reshape(-1, 2)
        A, B = self._pairs(Q0, Q1)
        t_hit = self._entries_in_bounds(np.concatenate([Pn, A]), np.concatenate([Pn, B]))
        p = Pn.shape[0]
        valid = t_hit == math.inf
        hit = self._entry_points(A, B, t_hit[p:])
        c = self.counters
        c.configs += p
        c.motions += A.shape[0]
        c.time_s += time.perf_counter() - t0
        return valid[:p], valid[p:], hit

    def _bounds_exit(self, a: np.ndarray, b: np.ndarray) -> float:
        """First t in [0, 1] where a + t (b - a) is outside the bounds."""
        if not self._in_bounds(a[None, :])[0]:
            return 0.0
        d = b - a
        t_best = 1.0
        for i in range(2):
            if d[i] > 0 and b[i] > self._upper[i]:
                t_best = min(t_best, (self._upper[i] - a[i]) / d[i])
            elif d[i] < 0 and b[i] < self._lower[i]:
                t_best = min(t_best, (self._lower[i] - a[i]) / d[i])
        return float(np.nextafter(t_best, 2.0))

    def check_motion(self, q0: Any, q1: Any, step: float = 0.01) -> bool:
        """``True`` if the whole closed segment q0 -> q1 is free and inside the bounds (exact)."""
        return self.first_collision(q0, q1, step).valid

    def clearance(self, q: Any) -> float:
        """Signed distance (map units) from ``q`` to the nearest polygon: > 0 free, ≤ 0 touching or inside."""
        t0 = time.perf_counter()
        p = self._vector(q, "q")
        best = math.inf
        for P in self.polygons:
            E = np.roll(P, -1, axis=0) - P
            N = np.stack([E[:, 1], -E[:, 0]], axis=1) / np.hypot(E[:, 0], E[:, 1])[:, None]
            sd = np.sum((p - P) * N, axis=1)  # signed distance to each edge's line
            inside_depth = float(np.max(sd))
            if inside_depth <= 0:
                dist = inside_depth  # inside: minus the distance to the nearest edge line
            else:
                L2 = np.sum(E * E, axis=1)
                t = np.clip(np.sum((p - P) * E, axis=1) / L2, 0.0, 1.0)
                dist = float(np.min(np.hypot(*(P + t[:, None] * E - p).T)))
            best = min(best, dist)
        self.counters.distances += 1
        self.counters.time_s += time.perf_counter() - t0
        return float(best)
