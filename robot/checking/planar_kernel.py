"""The planar checker's compiled segment test (numba): Cyrus-Beck clipping of many segments against every polygon.

``PlanarChecker.segment_entries`` in numpy spends ~25 us of call overhead on its ~15 array operations whatever the
batch, and a 2-D Lazy PRM query tests ~700 segments in ~5 batches: numpy's overhead was ~0.5 ms of a ~2 ms query.
Here a segment costs one pass over the polygons' half-planes (~40 on the paper's map) with no temporaries.

``entries_run`` computes exactly what the numpy version does (same half-planes, same ``tiny`` threshold for a
parallel edge, the same clamping to [0, 1]); only the rounding of the two-term dot products may differ (by an ulp),
far inside the checker's ``eps``. ``entries_in_bounds_run`` adds the bounds as an obstacle
(``PlanarChecker._entries_in_bounds``); the Lazy PRM's compiled exact lane calls it too. Both are compiled by
``load`` (``cache=True``, next to this file), which the lane's ``load_exact`` calls (``load_kernels`` does); until
then, or without numba, the checker runs its numpy version.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np

#: the kernels as numba compiled them (``load``), or ``None``; ``_BUILT`` keeps them across ``unload``
_JIT: SimpleNamespace | None = None
_BUILT: SimpleNamespace | None = None


def entries_run(NX: np.ndarray, NY: np.ndarray, C: np.ndarray, A: np.ndarray, B: np.ndarray,
                out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``out[i]``: the smallest t in [0, 1] with A[i] + t (B[i] - A[i]) in a closed polygon, ``inf`` if none.

    ``NX``, ``NY``, ``C`` are (P, K): polygon p's half-planes ``NX x + NY y <= C`` (eps included), a polygon with fewer
    than K repeating its last one.
    """
    P, K = NX.shape
    for i in range(A.shape[0]):
        ax, ay = A[i, 0], A[i, 1]
        dx, dy = B[i, 0] - ax, B[i, 1] - ay
        tiny = 1e-15 * max(1.0, max(abs(dx), abs(dy)))
        best = math.inf
        for p in range(P):
            enter, leave = 0.0, 1.0
            for k in range(K):
                nx, ny = NX[p, k], NY[p, k]
                den = nx * dx + ny * dy
                num = C[p, k] - (nx * ax + ny * ay)
                if den < -tiny:  # entering: t >= num / den
                    t = num / den
                    if t > enter:
                        enter = t
                elif den > tiny:  # leaving: t <= num / den
                    t = num / den
                    if t < leave:
                        leave = t
                elif num < 0.0:  # parallel, with A strictly outside: the whole segment misses this polygon
                    leave = -math.inf
                if enter > leave:
                    break
            if enter <= leave and enter < best:
                best = enter
        out[i] = best


def bounds_exit(ax: float, ay: float, bx: float, by: float, lo: np.ndarray,
                hi: np.ndarray) -> float:  # pragma: no cover - compiled
    """``PlanarChecker._bounds_exit``: the first t in [0, 1] where a + t (b - a) is outside the bounds box."""
    if not (lo[0] <= ax <= hi[0] and lo[1] <= ay <= hi[1]):
        return 0.0
    t_best = 1.0
    a, b = (ax, ay), (bx, by)
    for i in range(2):
        d = b[i] - a[i]
        if d > 0 and b[i] > hi[i]:
            t_best = min(t_best, (hi[i] - a[i]) / d)
        elif d < 0 and b[i] < lo[i]:
            t_best = min(t_best, (lo[i] - a[i]) / d)
    return np.nextafter(t_best, 2.0)


def entries_in_bounds_run(NX: np.ndarray, NY: np.ndarray, C: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                          A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``entries_run`` with the bounds as an obstacle too: a segment leaving them is invalid from where it leaves
    (``PlanarChecker._entries_in_bounds``; the inputs are finite)."""
    entries_run(NX, NY, C, A, B, out)
    for i in range(A.shape[0]):
        ax, ay, bx, by = A[i, 0], A[i, 1], B[i, 0], B[i, 1]
        if not (lo[0] <= ax <= hi[0] and lo[1] <= ay <= hi[1] and lo[0] <= bx <= hi[0] and lo[1] <= by <= hi[1]):
            out[i] = min(out[i], bounds_exit(ax, ay, bx, by, lo, hi))


def compiled() -> SimpleNamespace | None:
    """The compiled kernels (``entries``, ``entries_in_bounds``) once ``load`` ran, else ``None``."""
    return _JIT


def load() -> SimpleNamespace:
    """Compile the kernels (from numba's cache when warm: a few ms) and run each once; idempotent."""
    global _JIT, _BUILT, entries_run, bounds_exit
    if _BUILT is None:
        import numba

        opts: dict[str, Any] = {"cache": True, "nogil": True}
        entries_run = numba.njit(**opts)(getattr(entries_run, "py_func", entries_run))
        bounds_exit = numba.njit(**opts)(getattr(bounds_exit, "py_func", bounds_exit))
        in_bounds = numba.njit(**opts)(getattr(entries_in_bounds_run, "py_func", entries_in_bounds_run))
        z, one = np.zeros((1, 3)), np.ones(2)
        entries_run(z, z, z, np.zeros((1, 2)), np.ones((1, 2)), np.empty(1))
        in_bounds(z, z, z, 0 * one, one, np.zeros((1, 2)), 2 * np.ones((1, 2)), np.empty(1))
        _BUILT = SimpleNamespace(entries=entries_run, entries_in_bounds=in_bounds)
    _JIT = _BUILT
    return _JIT


def unload() -> None:
    """Back to the numpy version (tests of the fallback)."""
    global _JIT
    _JIT = None


__all__ = ["bounds_exit", "compiled", "entries_in_bounds_run", "entries_run", "load", "unload"]
