"""Compiled kernels of the Lazy PRM (numba, ``cache=True``): A* over the roadmap's CSR cost matrix, a batch of edges'
points at a level and the marking of their verdicts, a path's edge ids, the k nearest neighbours of a few nodes and
the roadmap's new edges (their keys and array rows), the CSR matrix itself, the cells of a padded-clearance
certification (``unverified_runs``, ``tile_cells``, ``mark_cells``, ``cell_points``).

The functions below are plain Python; ``load`` compiles them (or loads them from numba's cache next to the sources)
and ``compiled()`` then returns them, else ``None``: the callers (``search.astar``, ``EdgeChecking.level_points`` /
``mark_checked``, ``GraphSearch.path_edge_arrays``, ``RoadmapConnection.connect``, ``Graph.add_edges``) fall back to
their numpy and Python versions, which give the same results (tested side by side). numba costs a process ~0.5 s to
import and ~0.4-0.6 s to start its compiler target (it imports ``scipy.linalg``) before the first kernel runs, more
than a one-shot 2-D query takes (``servoplan plan`` on point2d answers in < 0.5 s in all), so it is loaded only where it
pays (``wanted``): in a process that imported numba already (a checker's kernels), when asked (``load()``, e.g. by
a bench or a service at start-up), with ``SERVOPLAN_COMPILED=1`` (``=0`` turns it off), and on a user's own OMPL
space (``LazyPRM(si)``) once the process has spent ``USER_SPACE_LOAD_AFTER_S`` in Lazy PRM solves without them:
there the kernels make a solve ~1.5-2x faster (~1-4 ms less on ``servoplan bench ompl-user``'s maps), so numba's
start-up pays back only after a few hundred solves, and a script that plans a few queries never pays it (the rule
of renting until the rent equals the price, then buying: never more than about twice the better choice made in
hindsight). ``LazyPRMEngine`` loads them on construction when wanted, never in a query.

``astar_run`` settles nodes until the goal is settled, the heap is empty, or ``budget`` nodes were settled (then it
returns ``PAUSED`` and the caller polls its stop condition and calls again: every array of the search lives with
the caller, so a paused search resumes where it stopped). Its heap is a binary heap over three parallel arrays
ordered by (f, g, node), the order of the Python reference ``search.astar_reference`` (a ``heapq`` of tuples), so
both settle the same nodes in the same order and return the same path.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import numpy as np

#: ``astar_run`` outcomes
NOT_FOUND, FOUND, PAUSED = 0, 1, 2


def _less(fa: float, ga: float, na: int, fb: float, gb: float, nb: int) -> bool:  # pragma: no cover - compiled
    if fa != fb:
        return fa < fb
    if ga != gb:
        return ga < gb
    return na < nb


def astar_run(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, Q: np.ndarray, w: np.ndarray, t: int,
              H: np.ndarray, best: np.ndarray, parent: np.ndarray, closed: np.ndarray, hf: np.ndarray,
              hg: np.ndarray, hn: np.ndarray, state: np.ndarray, budget: int) -> int:  # pragma: no cover - compiled
    """Settle nodes of an A* search towards ``t`` (heuristic ``H[v] = |w * (Q[t] - Q[v])|_2``, computed here on the
    first call: ``state[2] == 0``) until ``t`` is settled (``FOUND``), the heap is empty (``NOT_FOUND``) or
    ``budget`` nodes were settled in this call (``PAUSED``). ``state`` = [heap size, nodes settled so far, H
    ready]. The caller seeds the heap with the start (f = H[s] is filled in here) and ``best[s] = 0``."""
    n = H.shape[0]
    dim = Q.shape[1]
    if state[2] == 0:
        for v in range(n):
            acc = 0.0
            for j in range(dim):
                d = (Q[v, j] - Q[t, j]) * w[j]
                acc += d * d
            H[v] = math.sqrt(acc)
        hf[0] = hg[0] + H[hn[0]]
        state[2] = 1
    size = state[0]
    expanded = state[1]
    settled_here = 0
    while size > 0:
        # pop the smallest (f, g, node)
        gu, u = hg[0], hn[0]
        size -= 1
        if size > 0:
            lf, lg, ln = hf[size], hg[size], hn[size]
            i = 0
            while True:
                c = 2 * i + 1
                if c >= size:
                    break
                if c + 1 < size and _less(hf[c + 1], hg[c + 1], hn[c + 1], hf[c], hg[c], hn[c]):
                    c += 1
                if _less(hf[c], hg[c], hn[c], lf, lg, ln):
                    hf[i], hg[i], hn[i] = hf[c], hg[c], hn[c]
                    i = c
                else:
                    break
            hf[i], hg[i], hn[i] = lf, lg, ln
        if closed[u]:
            continue
        if u == t:
            state[0], state[1] = size, expanded
            return FOUND
        closed[u] = True
        expanded += 1
        settled_here += 1
        for j in range(indptr[u], indptr[u + 1]):
            c = indices[j]
            d = gu + data[j]
            if d < best[c] and not closed[c]:
                best[c] = d
                parent[c] = u
                # push (d + H[c], d, c)
                nf = d + H[c]
                i = size
                size += 1
                while i > 0:
                    p = (i - 1) // 2
                    if _less(nf, d, c, hf[p], hg[p], hn[p]):
                        hf[i], hg[i], hn[i] = hf[p], hg[p], hn[p]
                        i = p
                    else:
                        break
                hf[i], hg[i], hn[i] = nf, d, c
        if settled_here >= budget:
            state[0], state[1] = size, expanded
            return PAUSED
    state[0], state[1] = size, expanded
    return NOT_FOUND


def walk_back(parent: np.ndarray, s: int, t: int) -> np.ndarray:  # pragma: no cover - compiled
    """The path s -> t (node ids) from A*'s parent array."""
    m = 1
    v = t
    while v != s:
        v = parent[v]
        m += 1
    out = np.empty(m, dtype=np.int64)
    v = t
    for i in range(m - 1, -1, -1):
        out[i] = v
        if i:
            v = parent[v]
    return out


def level_points_run(E: np.ndarray, F: np.ndarray, elen: np.ndarray, ea: np.ndarray, eb: np.ndarray,
                     Q: np.ndarray, voff: np.ndarray, vbuf: np.ndarray, vused: int, step: float, cert: float,
                     estep: np.ndarray, estate: np.ndarray, valid: int,
                     above: float = -1.0):  # pragma: no cover - compiled
    """``EdgeChecking.level_points`` compiled: per edge of ``E`` (walked from its first end where ``F``) its
    N = ceil(elen / cert) fine intervals, spacing h, level stride k (1 at ``cert``), verified-mask offset (created
    at ``vused`` with both ends verified where missing), and the level-k fine indices not verified yet, in the
    edge's walking order. Edges with N <= 1 are marked valid (``estep`` 0) and left out.

    With ``above`` >= 0 only the edges not valid yet whose finest verified step exceeds ``above`` are taken (a
    candidate's edges still to check at a level).

    Returns (vused, keep, N, h, k, off, rep, idx, P); ``vused`` < 0 when ``vbuf`` is too small (nothing changed
    but the tiny edges' flags: grow it to at least -vused entries and call again)."""
    m = E.shape[0]
    dim = Q.shape[1]
    Nall = np.zeros(m, dtype=np.int64)
    keep = np.zeros(m, dtype=np.bool_)
    need = vused
    for i in range(m):
        e = E[i]
        if above >= 0.0 and (estate[e] == valid or estep[e] <= above):
            continue
        N = max(1, int(math.ceil(elen[e] / cert - 1e-9)))
        Nall[i] = N
        if N <= 1:
            estep[e] = 0.0
            estate[e] = valid
        else:
            keep[i] = True
            if voff[e] < 0:
                need += N + 1
    if need > vbuf.shape[0]:
        z = np.zeros(0, dtype=np.int64)
        return -need, keep, z, np.zeros(0), z, z, z, z, np.zeros((0, dim))
    mk = 0
    for i in range(m):
        if keep[i]:
            mk += 1
    Nk = np.empty(mk, dtype=np.int64)
    hk = np.empty(mk)
    kk = np.empty(mk, dtype=np.int64)
    off = np.empty(mk, dtype=np.int64)
    total = 0
    j = 0
    for i in range(m):
        if not keep[i]:
            continue
        e = E[i]
        N = Nall[i]
        h = elen[e] / N
        k = max(1, int(step / h + 1e-9)) if step > cert else 1
        if voff[e] < 0:
            voff[e] = vused
            vbuf[vused] = True
            vbuf[vused + N] = True
            vused += N + 1
        Nk[j], hk[j], kk[j], off[j] = N, h, k, voff[e]
        total += (N - 1) // k
        j += 1
    rep = np.empty(total, dtype=np.int64)
    idx = np.empty(total, dtype=np.int64)
    P = np.empty((total, dim))
    c = 0
    j = 0
    for i in range(m):
        if not keep[i]:
            continue
        e = E[i]
        N, k, o = Nk[j], kk[j], off[j]
        cnt = (N - 1) // k
        a, b = ea[e], eb[e]
        for r in range(cnt):
            x = (r + 1) * k if F[i] else (cnt - r) * k
            if vbuf[o + x]:
                continue
            rep[c] = j
            idx[c] = x
            f = x / N
            for d in range(dim):
                P[c, d] = Q[a, d] + f * (Q[b, d] - Q[a, d])
            c += 1
        j += 1
    return vused, keep, Nk, hk, kk, off, rep[:c], idx[:c], P[:c]


def mark_checked_run(E: np.ndarray, k: np.ndarray, h: np.ndarray, off: np.ndarray, rep: np.ndarray,
                     idx: np.ndarray, ok: np.ndarray, done: int, vbuf: np.ndarray, estep: np.ndarray,
                     estate: np.ndarray, valid: int) -> np.ndarray:  # pragma: no cover - compiled
    """``EdgeChecking.mark_checked`` compiled: the verdicts ``ok`` of the first ``done`` points (edges contiguous in
    ``rep``): each edge's points before its first collision are marked verified; an edge whose points were all
    checked and valid records its level's step (valid at k = 1). Returns the position in the point arrays of each
    edge's first colliding point (-1: none), per edge of ``E``."""
    m = E.shape[0]
    first = np.full(m, -1, dtype=np.int64)
    seen = np.zeros(m, dtype=np.int64)
    total = np.zeros(m, dtype=np.int64)
    for c in range(rep.shape[0]):
        total[rep[c]] += 1
    for c in range(done):
        j = rep[c]
        if first[j] >= 0:
            continue
        if ok[c]:
            vbuf[off[j] + idx[c]] = True
            seen[j] += 1
        else:
            first[j] = c
    for j in range(m):
        if first[j] < 0 and seen[j] == total[j]:
            e = E[j]
            s = k[j] * h[j]
            if s < estep[e]:
                estep[e] = s
            if k[j] == 1:
                estate[e] = valid
    return first


def path_edge_ids(path: np.ndarray, indptr: np.ndarray, indices: np.ndarray, data: np.ndarray,
                  eid: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """The live edge (finite cost in the CSR matrix) of each step of ``path``, -1 where there is none."""
    m = path.shape[0] - 1
    out = np.full(max(m, 0), -1, dtype=np.int64)
    for i in range(m):
        u, v = path[i], path[i + 1]
        for j in range(indptr[u], indptr[u + 1]):
            if indices[j] == v and data[j] < np.inf:
                out[i] = eid[j]
                break
    return out


def reach_run(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, v: int, on: np.ndarray,
              stack: np.ndarray) -> int:  # pragma: no cover - compiled
    """Mark in ``on`` every node reachable from ``v`` over the finite-cost entries of the CSR matrix (the live
    roadmap: removed edges and free slots cost ``inf``); ``stack`` has room for every node. Returns how many."""
    on[v] = True
    stack[0] = v
    top = 1
    count = 1
    while top > 0:
        top -= 1
        u = stack[top]
        for p in range(indptr[u], indptr[u + 1]):
            if data[p] == math.inf:
                continue
            w = indices[p]
            if not on[w]:
                on[w] = True
                stack[top] = w
                top += 1
                count += 1
    return count


def matrix_run(ea: np.ndarray, eb: np.ndarray, ealive: np.ndarray, ecost: np.ndarray, ne: int, n: int, cap: int,
               slack: int):  # pragma: no cover - compiled
    """``SearchMatrix``'s arrays for edges ``[0, ne)`` over ``n`` nodes in ``cap`` rows, compiled: each row has room
    for its degree plus ``slack`` entries (rows past ``n`` for ``slack`` + the average degree), an edge's a->b entry
    before its b->a one within a row, both in edge order (the numpy build's stable sort, by counting). Returns
    (indptr, indices, data, eid, fw, bw, fill)."""
    deg = np.zeros(cap, dtype=np.int64)
    for e in range(ne):
        deg[ea[e]] += 1
        deg[eb[e]] += 1
    indptr = np.zeros(cap + 1, dtype=np.int64)
    spare = slack + (2 * ne) // max(n, 1)
    for r in range(cap):
        indptr[r + 1] = indptr[r] + deg[r] + (slack if r < n else spare)
    size = indptr[cap]
    indices = np.zeros(size, dtype=np.int32)
    data = np.full(size, np.inf)
    eid = np.full(size, -1, dtype=np.int64)
    fw = np.empty(ne, dtype=np.int64)
    bw = np.empty(ne, dtype=np.int64)
    cursor = indptr[:cap].copy()
    for half in range(2):
        for e in range(ne):
            r = ea[e] if half == 0 else eb[e]
            p = cursor[r]
            cursor[r] += 1
            indices[p] = eb[e] if half == 0 else ea[e]
            data[p] = ecost[e] if ealive[e] else np.inf
            eid[p] = e
            if half == 0:
                fw[e] = p
            else:
                bw[e] = p
    return indptr, indices, data, eid, fw, bw, deg


def unverified_runs(mask: np.ndarray, N: int):  # pragma: no cover - compiled
    """(r0, r1): the maximal runs [r0[i], r1[i]] of interior fine indices 1 .. N - 1 that ``mask`` does not mark."""
    count = 0
    prev = True
    for i in range(1, N):
        if not mask[i] and prev:
            count += 1
        prev = mask[i]
    r0 = np.empty(count, dtype=np.int64)
    r1 = np.empty(count, dtype=np.int64)
    c = -1
    prev = True
    for i in range(1, N):
        if not mask[i]:
            if prev:
                c += 1
                r0[c] = i
            r1[c] = i
        prev = mask[i]
    return r0, r1


def tile_cells(r0: np.ndarray, r1: np.ndarray, m: int):  # pragma: no cover - compiled
    """(c0, c1): cells of ``m + 1`` fine indices tiling each run [r0[i], r1[i]] from its start, the last one cut at
    the run's end."""
    count = 0
    for i in range(r0.shape[0]):
        count += (r1[i] - r0[i]) // (m + 1) + 1
    c0 = np.empty(count, dtype=np.int64)
    c1 = np.empty(count, dtype=np.int64)
    c = 0
    for i in range(r0.shape[0]):
        a = r0[i]
        while a <= r1[i]:
            c0[c] = a
            c1[c] = min(a + m, r1[i])
            c += 1
            a += m + 1
    return c0, c1


def mark_cells(mask: np.ndarray, c0: np.ndarray, c1: np.ndarray, free: np.ndarray):  # pragma: no cover - compiled
    """Mark the fine indices of the ``free`` cells [c0, c1] in ``mask``; returns the other cells (r0, r1)."""
    nf = 0
    for i in range(c0.shape[0]):
        if free[i]:
            for j in range(c0[i], c1[i] + 1):
                mask[j] = True
        else:
            nf += 1
    r0 = np.empty(nf, dtype=np.int64)
    r1 = np.empty(nf, dtype=np.int64)
    c = 0
    for i in range(c0.shape[0]):
        if not free[i]:
            r0[c], r1[c] = c0[i], c1[i]
            c += 1
    return r0, r1


def cell_points(mask: np.ndarray, r0: np.ndarray, r1: np.ndarray, forward: bool):  # pragma: no cover - compiled
    """The fine indices of the cells [r0, r1] (disjoint, ascending) that ``mask`` does not mark, ascending, or
    descending when not ``forward``."""
    count = 0
    for i in range(r0.shape[0]):
        for j in range(r0[i], r1[i] + 1):
            if not mask[j]:
                count += 1
    idx = np.empty(count, dtype=np.int64)
    c = 0
    for i in range(r0.shape[0]):
        for j in range(r0[i], r1[i] + 1):
            if not mask[j]:
                idx[c] = j
                c += 1
    if not forward:
        idx = idx[::-1].copy()
    return idx


def knn_rows(Y: np.ndarray, new: np.ndarray, dead: np.ndarray, k: int, r2: float) -> np.ndarray:  # pragma: no cover
    """Per node of ``new``: its ``k`` nearest other live nodes of ``Y`` (squared Euclidean distance summed
    dimension by dimension, as ``graph.sq_dists``), nearest first, ties by index; -1 where fewer than k lie within
    ``r2``.

    Per row: the distances to every node first (a branch-free loop over the columns of ``Y.T``), then a bound on
    the k-th smallest, the largest of the minima of k blocks of the row (k distinct nodes lie at most that far), so
    that only the few nodes within it (~2-3 k on a roadmap) are sorted. Keeping a sorted top k while scanning the
    row (the previous kernel) mispredicts a branch at every insertion: about 2x slower on fresh roadmaps.
    """
    m, n, dim = new.shape[0], Y.shape[0], Y.shape[1]
    out = np.full((m, k), -1, dtype=np.int64)
    YT = np.ascontiguousarray(Y.T)
    D = np.empty(n)
    cand = np.empty(n, dtype=np.int64)
    size = n // k
    for i in range(m):
        u = new[i]
        D[:] = 0.0
        for c in range(dim):
            yc = YT[c, u]
            col = YT[c]
            for j in range(n):
                x = yc - col[j]
                D[j] += x * x
        D[u] = np.inf
        for j in range(n):
            if dead[j]:
                D[j] = np.inf
        tau = np.inf
        if size >= 2:
            tau = -1.0
            for b in range(k):
                lo = b * size
                hi = n if b == k - 1 else lo + size
                mn = np.inf
                for j in range(lo, hi):
                    mn = min(mn, D[j])
                tau = max(tau, mn)
        tau = min(tau, r2)
        c = 0
        for j in range(n):
            cand[c] = j
            c += (D[j] <= tau) & (D[j] < np.inf)
        for a in range(1, c):  # insertion sort by distance; stable, so ties stay in index order
            v = cand[a]
            dv = D[v]
            b = a
            while b > 0 and D[cand[b - 1]] > dv:
                cand[b] = cand[b - 1]
                b -= 1
            cand[b] = v
        for p in range(min(k, c)):
            out[i, p] = cand[p]
    return out


#: an edge's key: min(u, v) * KEY_BASE + max(u, v) (``graph.EdgeKeys``)
KEY_BASE = 1 << 31


def _sorted_unique(keys: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``keys`` sorted, without repeats (a new array)."""
    keys = np.sort(keys)
    out = np.empty(keys.shape[0], dtype=np.int64)
    q = 0
    for i in range(keys.shape[0]):
        if i == 0 or keys[i] != keys[i - 1]:
            out[q] = keys[i]
            q += 1
    return out[:q]


def edge_keys(A: np.ndarray, B: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """The keys of the edges A[i]-B[i], sorted, without repeats (``Graph.add_edges``)."""
    keys = np.empty(A.shape[0], dtype=np.int64)
    for i in range(A.shape[0]):
        keys[i] = min(A[i], B[i]) * KEY_BASE + max(A[i], B[i])
    return _sorted_unique(keys)


def knn_keys(Y: np.ndarray, new: np.ndarray, dead: np.ndarray, k: int, r2: float) -> np.ndarray:  # pragma: no cover
    """The keys of the edges from each node of ``new`` to its ``knn_rows`` neighbours, sorted, without repeats
    (``RoadmapConnection.connect``)."""
    nn = knn_rows(Y, new, dead, k, r2)
    A, B = np.empty(nn.size, dtype=np.int64), np.empty(nn.size, dtype=np.int64)
    c = 0
    for i in range(new.shape[0]):
        for p in range(k):
            if nn[i, p] >= 0:
                A[c], B[c] = new[i], nn[i, p]
                c += 1
    return edge_keys(A[:c], B[:c])


def fill_edges(keys: np.ndarray, Q: np.ndarray, w: np.ndarray, max_norm: bool, ne: int, state: int,
               ea: np.ndarray, eb: np.ndarray, elen: np.ndarray, ecost: np.ndarray, estate: np.ndarray,
               ealive: np.ndarray, estep: np.ndarray, eexact: np.ndarray) -> None:  # pragma: no cover - compiled
    """Write the edges of ``keys`` into the edge arrays from slot ``ne`` on (``Graph.add_keys``: the same values as
    its numpy version, the lengths summed dimension by dimension)."""
    dim = Q.shape[1]
    for i in range(keys.shape[0]):
        lo, hi = keys[i] // KEY_BASE, keys[i] % KEY_BASE
        e = ne + i
        ea[e], eb[e] = lo, hi
        top, l2, cost = 0.0, 0.0, 0.0
        for j in range(dim):
            d = Q[hi, j] - Q[lo, j]
            top = max(top, abs(d))
            l2 += d * d
            dw = d * w[j]
            cost += dw * dw
        elen[e] = top if max_norm else math.sqrt(l2)
        ecost[e] = math.sqrt(cost)
        estate[e] = state
        ealive[e] = True
        estep[e] = np.inf
        eexact[e] = False


#: the kernels as numba compiled them (``load``), or ``None``
_JIT: SimpleNamespace | None = None
_BUILT: SimpleNamespace | None = None
#: inside ``switched_off``: no planner loads or uses the kernels
_OFF = False
#: a user's own space loads the kernels at the first planner construction after the process spent this long (s) in
#: Lazy PRM solves on such spaces without them (about numba's start-up: see the module's docstring)
USER_SPACE_LOAD_AFTER_S = 1.0
#: the solve time counted towards it (``note_user_solve``)
_user_solve_s = 0.0
#: the kernels ``load`` compiles, in dependency order (``_less`` is inlined into ``astar_run``)
KERNELS = ("_less", "astar_run", "walk_back", "path_edge_ids", "knn_rows", "_sorted_unique", "edge_keys", "knn_keys",
           "fill_edges", "level_points_run", "mark_checked_run",
           "reach_run", "matrix_run", "unverified_runs", "tile_cells", "mark_cells", "cell_points")


def compiled() -> SimpleNamespace | None:
    """The compiled kernels (attributes named as the functions here) once ``load`` ran, else ``None``."""
    return _JIT


def wanted(user_space: bool = False) -> bool:
    """Whether a new planner should load the kernels (see the module's docstring): ``SERVOPLAN_COMPILED`` = 1 / 0
    decides when set; otherwise yes when they are loaded already or numba is imported, and on a ``user_space`` once
    its solves without them reached ``USER_SPACE_LOAD_AFTER_S``."""
    if _OFF:
        return False
    env = os.environ.get("SERVOPLAN_COMPILED", "").strip()
    if env in ("0", "1"):
        return env == "1"
    return _JIT is not None or "numba" in sys.modules or (user_space and _user_solve_s >= USER_SPACE_LOAD_AFTER_S)


def note_user_solve(seconds: float) -> None:
    """Count ``seconds`` of a Lazy PRM solve on a user's space run without the kernels (towards ``wanted``)."""
    global _user_solve_s
    if _JIT is None:
        _user_solve_s += seconds


@contextlib.contextmanager
def switched_off() -> Iterator[None]:
    """A block in which the planners run as in a process without numba: ``compiled()`` answers ``None`` and a new
    planner does not load the kernels, so the numpy and Python fallbacks run (the benches' "numpy" rows)."""
    global _JIT, _OFF
    saved, off = _JIT, _OFF
    _JIT, _OFF = None, True
    try:
        yield
    finally:
        _JIT, _OFF = saved, off


def load() -> SimpleNamespace:
    """Compile every kernel (from numba's cache when it is warm: a few ms each after numba's one-time start-up;
    a few s on a cold cache) and run each once on a tiny input; returns ``compiled()``. Idempotent."""
    global _JIT, _BUILT
    if _JIT is not None:
        return _JIT
    if _BUILT is not None:  # compiled before (and switched off since, e.g. by a test of the fallbacks)
        _JIT = _BUILT
        return _JIT
    import numba

    g = globals()
    jit: dict[str, Any] = {}
    for name in KERNELS:
        fn = getattr(g[name], "py_func", g[name])
        opts: dict[str, Any] = {"cache": True, "nogil": True}
        if name == "_less":
            opts["inline"] = "always"
        jit[name] = numba.njit(**opts)(fn)
        g[name] = jit[name]  # what the kernels compiled after it call
    ns = SimpleNamespace(**jit)
    _warm(ns)
    _JIT = _BUILT = ns
    return ns


def _warm(k: SimpleNamespace) -> None:
    """One call of each kernel on a tiny input (numba compiles or loads a kernel on its first call)."""
    i64, f64 = np.int64, np.float64
    Q = np.zeros((2, 2))
    w = np.ones(2)
    indptr = np.array([0, 1, 2], dtype=i64)
    indices = np.array([1, 0], dtype=np.int32)
    data = np.ones(2)
    eid = np.zeros(2, dtype=i64)
    n = 2
    H, best = np.empty(n), np.array([0.0, np.inf])
    parent, closed = np.full(n, -1, dtype=i64), np.zeros(n, dtype=np.bool_)
    hf, hg, hn = np.empty(3), np.zeros(3), np.zeros(3, dtype=i64)
    k.astar_run(indptr, indices, data, Q, w, 1, H, best, parent, closed, hf, hg, hn, np.array([1, 0, 0], dtype=i64),
                1 << 15)
    k.walk_back(np.array([-1, 0], dtype=i64), 0, 1)
    k.path_edge_ids(np.array([0, 1], dtype=i64), indptr, indices, data, eid)
    k.knn_rows(Q, np.array([0], dtype=i64), np.zeros(n, dtype=np.bool_), 1, 1.0)
    keys = k.knn_keys(Q, np.array([0], dtype=i64), np.zeros(n, dtype=np.bool_), 1, 1.0)
    keys = k.edge_keys(np.array([0, 1], dtype=i64), np.array([1, 0], dtype=i64))
    k.fill_edges(keys, Q, w, True, 0, 0, np.zeros(1, dtype=i64), np.zeros(1, dtype=i64), np.zeros(1), np.zeros(1),
                 np.zeros(1, dtype=np.int8), np.zeros(1, dtype=np.bool_), np.zeros(1), np.zeros(1, dtype=np.bool_))
    k.reach_run(indptr, indices, data, 0, np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=i64))
    k.matrix_run(np.zeros(1, dtype=i64), np.ones(1, dtype=i64), np.ones(1, dtype=np.bool_), np.ones(1), 1, 2, 18, 6)
    E, F = np.zeros(1, dtype=i64), np.ones(1, dtype=np.bool_)
    ea, eb, elen = np.zeros(1, dtype=i64), np.ones(1, dtype=i64), np.ones(1, dtype=f64)
    voff, vbuf = np.full(1, -1, dtype=i64), np.zeros(64, dtype=np.bool_)
    estep, estate = np.full(1, np.inf), np.zeros(1, dtype=np.int8)
    _, keep, N, h, kk, off, rep, idx, _P = k.level_points_run(E, F, elen, ea, eb, Q, voff, vbuf, 0, 0.5, 0.25, estep,
                                                              estate, 1, -1.0)
    k.mark_checked_run(E[keep], kk, h, off, rep, idx, np.ones(rep.size, dtype=np.bool_), rep.size, vbuf, estep,
                       estate, 1)
    mask = np.zeros(6, dtype=np.bool_)
    r0, r1 = k.unverified_runs(mask, 5)
    c0, c1 = k.tile_cells(r0, r1, 1)
    r0, r1 = k.mark_cells(mask, c0, c1, np.zeros(c0.size, dtype=np.bool_))
    k.cell_points(mask, r0, r1, False)

__all__ = ["FOUND", "KERNELS", "KEY_BASE", "NOT_FOUND", "PAUSED", "astar_run", "cell_points", "compiled", "edge_keys",
           "fill_edges", "knn_keys", "knn_rows",
           "level_points_run", "load", "mark_cells", "mark_checked_run", "matrix_run", "note_user_solve",
           "path_edge_ids", "reach_run", "switched_off", "tile_cells", "unverified_runs", "walk_back", "wanted"]
