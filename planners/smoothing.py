"""Path shortening that never returns a colliding path: vertex reduction (OMPL-like) and random shortcuts.

Every new straight segment is verified with the caller's ``segment_valid(qa, qb)`` (the bridge's check at the
certification step, 0.01 rad max-norm by default) before it replaces anything; a segment that fails is simply
not used, so the output is at least as valid as the input.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

SegmentCheck = Callable[[np.ndarray, np.ndarray], bool]


@dataclass
class SmoothingStats:
    """Attempts and accepted shortcuts of one ``simplify`` call."""

    attempts: int = 0
    accepted: int = 0


def path_length(path: np.ndarray) -> float:
    """Sum of the L2 lengths of the segments of ``path`` (k, n)."""
    P = np.asarray(path, dtype=float)
    if P.shape[0] < 2:
        return 0.0
    return float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))


def reduce_vertices(path: np.ndarray, segment_valid: SegmentCheck, max_steps: int | None = None,
                    stats: SmoothingStats | None = None) -> np.ndarray:
    """Greedy vertex removal: from each kept vertex, connect to the farthest later vertex whose straight segment
    is valid (at most ``max_steps`` segment checks; default 2 x vertices). Returns a new (k', n) array."""
    P = np.asarray(path, dtype=float)
    if P.shape[0] <= 2:
        return P.copy()
    budget = 2 * P.shape[0] if max_steps is None else max_steps
    out = [P[0]]
    i, last = 0, P.shape[0] - 1
    while i < last:
        nxt = i + 1
        for j in range(last, i + 1, -1):
            if budget <= 0:
                break
            budget -= 1
            if stats is not None:
                stats.attempts += 1
            if segment_valid(P[i], P[j]):
                nxt = j
                if stats is not None:
                    stats.accepted += 1
                break
        out.append(P[nxt])
        i = nxt
    return np.array(out)


def random_shortcuts(path: np.ndarray, segment_valid: SegmentCheck, rng: np.random.Generator,
                     attempts: int = 20, stats: SmoothingStats | None = None) -> np.ndarray:
    """Random shortcuts between points on two different segments (OMPL's ``shortcutPath`` idea).

    Picks two random positions along the path (by arc length); if the straight segment between them is valid,
    the path between them is replaced by it (only when that makes the path shorter).
    """
    P = np.asarray(path, dtype=float).copy()
    for _ in range(attempts):
        if P.shape[0] < 3:
            break
        seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        total = cum[-1]
        if total <= 0:
            break
        a, b = np.sort(rng.uniform(0.0, total, size=2))
        ia = int(np.searchsorted(cum, a, side="right") - 1)
        ib = int(np.searchsorted(cum, b, side="right") - 1)
        ia, ib = min(ia, P.shape[0] - 2), min(ib, P.shape[0] - 2)
        if ib <= ia:
            continue
        qa = P[ia] + (a - cum[ia]) / max(seg[ia], 1e-300) * (P[ia + 1] - P[ia])
        qb = P[ib] + (b - cum[ib]) / max(seg[ib], 1e-300) * (P[ib + 1] - P[ib])
        old = (cum[ib + 1] - cum[ia]) - (a - cum[ia]) - (cum[ib + 1] - b)
        if np.linalg.norm(qb - qa) >= old - 1e-12:
            continue
        if stats is not None:
            stats.attempts += 1
        if segment_valid(qa, qb):
            if stats is not None:
                stats.accepted += 1
            P = np.vstack([P[: ia + 1], qa[None], qb[None], P[ib + 1:]])
            P = _drop_duplicates(P)
    return P


def _drop_duplicates(P: np.ndarray) -> np.ndarray:
    keep = np.ones(P.shape[0], dtype=bool)
    keep[1:] = np.any(np.diff(P, axis=0) != 0, axis=1)
    keep[-1] = True
    return P[keep]


def simplify(path: np.ndarray, segment_valid: SegmentCheck, rng: np.random.Generator,
             shortcut_attempts: int | None = None, reduce_first: bool = True) -> tuple[np.ndarray, SmoothingStats]:
    """Vertex reduction, then random shortcuts, then vertex reduction again; endpoints are kept exactly.

    ``shortcut_attempts`` defaults to 2 x the vertex count (kept small: each attempt costs a segment check);
    ``reduce_first=False`` skips the first reduction (for paths a planner has already reduced).
    """
    stats = SmoothingStats()
    P = reduce_vertices(path, segment_valid, stats=stats) if reduce_first else np.asarray(path, dtype=float)
    if P.shape[0] > 2:
        n = 2 * P.shape[0] if shortcut_attempts is None else shortcut_attempts
        P = random_shortcuts(P, segment_valid, rng, attempts=n, stats=stats)
        P = reduce_vertices(P, segment_valid, stats=stats)
    return P, stats
