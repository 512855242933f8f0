"""The planar checker's compiled segment test (numba): Cyrus-Beck clipping of many segments against every polygon.

``PlanarChecker.segment_entries`` in numpy spends ~25 us of call overhead on its ~15 array operations whatever the
batch, and a 2-D Lazy PRM query tests ~700 segments in ~5 batches: numpy's overhead was ~0.5 ms of a ~2 ms query.
Here a segment costs one pass over the polygons' half-planes (~40 on the paper's map) with no temporaries.

``entries_run`` computes exactly what the numpy version does (same half-planes, same ``tiny`` threshold for a
parallel edge, the same clamping to [0, 1]); only the rounding of the two-term dot products may differ (by an ulp),
far inside the checker's ``eps``. It is compiled by ``load`` (``cache=True``, next to this file), which the Lazy PRM's
``load_kernels`` calls; until then, or without numba, the checker runs its numpy version.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: ``entries_run`` as numba compiled it (``load``), or ``None``; ``_BUILT`` keeps it across ``unload``
_JIT: Any = None
_BUILT: Any = None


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


def compiled() -> Any:
    """The compiled ``entries_run`` once ``load`` ran, else ``None``."""
    return _JIT


def load() -> Any:
    """Compile ``entries_run`` (from numba's cache when warm: a few ms) and run it once; idempotent."""
    global _JIT, _BUILT
    if _BUILT is None:
        import numba

        fn = numba.njit(cache=True, nogil=True)(entries_run)
        z = np.zeros((1, 3))
        fn(z, z, z, np.zeros((1, 2)), np.ones((1, 2)), np.empty(1))
        _BUILT = fn
    _JIT = _BUILT
    return _JIT


def unload() -> None:
    """Back to the numpy version (tests of the fallback)."""
    global _JIT
    _JIT = None


__all__ = ["compiled", "entries_run", "load", "unload"]
