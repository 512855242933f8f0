"""The compiled lane of the lazy loop: search, node checks and edge levels of many candidates in one numba call, the
sphere stage's kernel deciding every check, Python called back only where the spheres leave a check to coal.

Why: on MotionBenchMaker a query runs ~80 search-and-check rounds, and each round cost ~150 us of Python glue around
~25 us of compiled work (A*, the sphere kernel). Here a round is one pass of compiled code, and the loop returns to
Python only when

- the search finds no path (enhancement is Python's),
- a candidate passes every level (shortcut and certification are Python's),
- a node or an edge's first flagged point is undecided by the spheres (``NODES`` / ``SETTLE``: coal settles the
  undecided configurations between calls, and the lane resumes the candidate where it stopped), unless the spheres
  prove an edge of the path itself colliding in the same level: the candidate fails then without coal, and the
  edges they left undecided stay unchecked from there for a later candidate (``DEFERRED``; on the MBM Panda's
  problems this skipped about a quarter of the lane's coal calls and cut the mean query time by 15-35 %; no
  measurable change on the UR5's), or
- ``budget`` candidates were checked (the caller polls its stop condition).

Each round does what ``LazyPRMEngine._check_candidate_sampled`` does, on the same arrays and with the same
verdicts (but for the batches above, which the Python steps settle in full): the unchecked path nodes with up to
``node_neighbourhood`` unchecked neighbours, then the levels f_ss(0) > ... > f_ss(n), the first with up to
``edge_neighbourhood`` neighbouring edges; an invalid node is removed with its edges, a colliding path edge is
removed and its first colliding point kept as a seed, a colliding neighbour edge is removed without one. The search
is the engine's A* with its kept goal heuristic (``GraphSearch``). A configuration decided here is decided by spheres
alone: free when every pair's outer spheres are apart (which proves the meshes apart), colliding when inner spheres
meet (which proves contact).

``exact_lane_run`` is the same loop for an exact segment checker (point2d's polygons, ``SegmentTableChecker``): each
round searches, then tests the candidate's unchecked nodes, its unverified edges and the unverified edges near it in
one batch of compiled Cyrus-Beck tests (``_check_candidate_exact``'s tests, with its verdicts, removals and seeds),
and returns only when a candidate passes, the search finds no path, or ``budget`` rounds ran. Both lanes search with
``_search``. On the paper's 2-D map the search-and-check rounds went from ~1 ms of Python to ~0.3 ms.

``lane_run`` is compiled by ``load`` (numba, cached next to this file), after ``kernels.load``: it calls the
compiled A*, level and mark kernels and the sphere stage's ``_nb_classify``. numba's cache does not see changes in
other files, so ``load`` drops this file's cache when either of those sources changed (``drop_stale_cache``);
``load_exact`` compiles ``exact_lane_run`` the same way, after the planar checker's segment kernel.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from servoplan.planners.events import IN_COLLISION, UNCHECKED, VALID
from servoplan.planners.lazy_prm import kernels

#: ``lane_run`` outcomes
PASSED, NO_PATH, NODES, SETTLE, BUDGET = 0, 1, 2, 3, 4
#: what ``lane_run`` counts, by position in its ``counts``: the rounds (searches started), the candidates that reached
#: their edge checks (f_ss's n grows by them), the candidates, searches, nodes A* settled, nodes and edges removed,
#: the configurations the spheres classified (all, apart, proven colliding), and the undecided ones left unsettled
#: because the candidate failed on a proven collision
(ROUNDS, REFINED, CANDIDATES, SEARCHES, EXPANDED, REMOVED_NODES, REMOVED_EDGES, CONFIGS, FREE, PROVEN,
 DEFERRED) = range(11)
N_COUNTS = 11

_astar: Any = None
_walk_back: Any = None
_edge_ids: Any = None
_level_points: Any = None
_mark_checked: Any = None
_classify: Any = None
_BLOCK: Any = None
#: the sphere kernel's row order for every call of the lane (read-only: its compiled signature's); rows go in
#: chunks of this many
ORDER = np.arange(2048, dtype=np.int64)
ORDER.setflags(write=False)


def _metric(Q: np.ndarray, w: np.ndarray, u: int, v: int) -> float:  # pragma: no cover - compiled
    acc = 0.0
    for j in range(Q.shape[1]):
        d = (Q[u, j] - Q[v, j]) * w[j]
        acc += d * d
    return math.sqrt(acc)


def _remove_edge(e: int, ealive: np.ndarray, estate: np.ndarray, data: np.ndarray, fw: np.ndarray, bw: np.ndarray,
                 sm_ne: int) -> None:  # pragma: no cover - compiled
    ealive[e] = False
    estate[e] = IN_COLLISION
    if e < sm_ne:
        data[fw[e]] = np.inf
        data[bw[e]] = np.inf


def _remove_node(v: int, alive: np.ndarray, node_state: np.ndarray, ealive: np.ndarray, indptr: np.ndarray,
                 data: np.ndarray, eid: np.ndarray, fw: np.ndarray, bw: np.ndarray) -> int:  # pragma: no cover
    """``Graph.remove_nodes`` of one node: its live edges leave the search matrix (their state is kept)."""
    alive[v] = False
    node_state[v] = IN_COLLISION
    dropped = 0
    for j in range(indptr[v], indptr[v + 1]):
        if data[j] < np.inf:
            e = eid[j]
            ealive[e] = False
            data[fw[e]] = np.inf
            data[bw[e]] = np.inf
            dropped += 1
    return dropped


def _classify_rows(P: np.ndarray, order: np.ndarray, lo: np.ndarray, hi: np.ndarray, F: np.ndarray, I: np.ndarray,
                   pad: np.ndarray, kpairs: np.ndarray, always: np.ndarray, TM: np.ndarray, TB: np.ndarray,
                   n_pairs: int):  # pragma: no cover - compiled
    """(out, amb, namb) of the rows of P as ``SphereStage.classify`` gives them (out: 0 apart, 1 undecided, 2
    colliding by the spheres), a row outside the joint limits colliding (2). ``order`` is ``ORDER`` (read-only, as
    the kernel's compiled signature takes it: the kernel is not compiled again for this caller); rows go in chunks
    of its length."""
    m = P.shape[0]
    out = np.zeros(m, dtype=np.uint8)
    amb = np.empty((m, max(n_pairs, 1)), dtype=np.int64)
    namb = np.zeros(m, dtype=np.int64)
    K = order.shape[0]
    for a in range(0, m, K):
        b = min(m, a + K)
        if a == 0 and b == m:
            _classify(P, order[: b - a], 0, False, F, I, pad, kpairs, always, 1, out, amb, namb, _BLOCK, TM, TB)
        else:
            o = np.zeros(b - a, dtype=np.uint8)
            am = np.empty((b - a, max(n_pairs, 1)), dtype=np.int64)
            na = np.zeros(b - a, dtype=np.int64)
            _classify(np.ascontiguousarray(P[a:b]), order[: b - a], 0, False, F, I, pad, kpairs, always, 1, o, am,
                      na, _BLOCK, TM, TB)
            out[a:b] = o
            amb[a:b] = am
            namb[a:b] = na
    for i in range(m):
        for d in range(P.shape[1]):
            if not (lo[d] <= P[i, d] <= hi[d]):
                out[i] = 2
                namb[i] = 0
                break
    return out, amb, namb


def _count_decided(counts: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """Count the rows of ``out`` in ``counts``: all of them, those the spheres cleared (0), those they proved
    colliding (2) and the undecided ones (1) left unsettled."""
    free, proven = 0, 0
    for i in range(out.shape[0]):
        if out[i] == 0:
            free += 1
        elif out[i] == 2:
            proven += 1
    counts[CONFIGS] += out.shape[0]
    counts[FREE] += free
    counts[PROVEN] += proven
    counts[DEFERRED] += out.shape[0] - free - proven


def _release(path: np.ndarray, on: np.ndarray, pe: np.ndarray, emark: np.ndarray) -> None:  # pragma: no cover
    """Clear the candidate's marks (its nodes in ``on``, its edges ``pe`` in ``emark``)."""
    for v in path:
        on[v] = False
    for e in pe:
        emark[e] = False


def _node_batch(path, node_state, alive, indptr, indices, data, Q, w, t, best, node_nb, on,
                mark):  # pragma: no cover - compiled
    """The candidate's unchecked nodes, then up to ``node_nb`` unchecked live neighbours (the most promising first:
    cost from s in the last search + metric distance to t), as ``EdgeChecking.near_unchecked``; (nodes, count of
    the path's own)."""
    nun = 0
    for v in path:
        if node_state[v] == UNCHECKED:
            nun += 1
    nodes = np.empty(nun, dtype=np.int64)
    c = 0
    for v in path:
        if node_state[v] == UNCHECKED:
            nodes[c] = v
            c += 1
    if nun == 0 or node_nb == 0:
        return nodes, nun
    cnt = 0
    for u in path:
        for j in range(indptr[u], indptr[u + 1]):
            c2 = indices[j]
            if data[j] < np.inf and not on[c2] and not mark[c2] and node_state[c2] == UNCHECKED and alive[c2]:
                mark[c2] = True
                cnt += 1
    near = np.empty(cnt, dtype=np.int64)
    f = np.empty(cnt)
    c = 0
    for u in path:
        for j in range(indptr[u], indptr[u + 1]):
            c2 = indices[j]
            if mark[c2]:
                mark[c2] = False
                near[c] = c2
                f[c] = _metric(Q, w, c2, t) + best[c2]
                c += 1
    if cnt > node_nb:
        near = near[np.argsort(f, kind="mergesort")[:node_nb]]
    return np.concatenate((nodes, near)), nun


def _level_edges(li, level, path, pe, pf, edge_nb, indptr, data, eid, ea, eb, ecost, estate, estep, Q, w, t, best,
                 on, emark, xmark):  # pragma: no cover - compiled
    """The edges a level checks: (edges, walked from their first end, how many of the first are the path's, above)
    as ``LazyPRMEngine._check_candidate_sampled`` takes them (level 0: the path's edges not verified at it, and up
    to ``edge_nb`` neighbouring edges when there is one; later levels: the path's edges, filtered by the level
    points kernel through ``above``). ``emark`` holds the path's edges; ``xmark`` (all clear on entry and on return)
    collects the neighbouring ones."""
    m = pe.shape[0]
    if not (li == 0 and edge_nb > 0):
        return pe, pf, m, level
    ncur = 0
    for i in range(m):
        if estate[pe[i]] != VALID and estep[pe[i]] > level:
            ncur += 1
    E = np.empty(ncur, dtype=np.int64)
    Fw = np.empty(ncur, dtype=np.bool_)
    c = 0
    for i in range(m):
        if estate[pe[i]] != VALID and estep[pe[i]] > level:
            E[c], Fw[c] = pe[i], pf[i]
            c += 1
    if ncur == 0:
        return E, Fw, 0, -1.0
    cnt = 0
    for u in path:
        for j in range(indptr[u], indptr[u + 1]):
            e = eid[j]
            if data[j] < np.inf and not emark[e] and not xmark[e] and estep[e] > level and estate[e] != VALID:
                xmark[e] = True
                cnt += 1
    xe = np.empty(cnt, dtype=np.int64)
    c = 0
    for u in path:
        for j in range(indptr[u], indptr[u + 1]):
            e = eid[j]
            if xmark[e]:
                xmark[e] = False
                xe[c] = e
                c += 1
    xe = np.sort(xe)  # ties by edge id, as the engine's stable sort over edge ids
    xf = np.empty(cnt, dtype=np.bool_)
    xs = np.empty(cnt)
    for i in range(cnt):
        e = xe[i]
        fwd = on[ea[e]]
        near_v = ea[e] if fwd else eb[e]
        far_v = eb[e] if fwd else ea[e]
        xf[i] = fwd
        xs[i] = best[near_v] + ecost[e] + _metric(Q, w, far_v, t)
    order = np.argsort(xs, kind="mergesort")[:edge_nb]
    return np.concatenate((E, xe[order])), np.concatenate((Fw, xf[order])), ncur, -1.0


def _search(indptr, indices, data, Q, w, n, s, t, H, h_kept, goal_work, counts):  # pragma: no cover - compiled
    """One search s -> t: the engine's A* with its kept goal heuristic ``H`` (see ``lane_run``); returns (found,
    parent, best, h_kept, goal_work) and counts the search and the nodes it settled in ``counts``."""
    if h_kept == 0 and counts[SEARCHES] > 0:
        togo = np.full(n, np.inf)
        togo[t] = 0.0
        ent = data.shape[0] + 1
        hf, hg, hn = np.empty(ent), np.empty(ent), np.empty(ent, dtype=np.int64)
        hf[0], hg[0], hn[0] = 0.0, 0.0, t
        st = np.array([1, 0, 1], dtype=np.int64)
        _astar(indptr, indices, data, Q, w, -1, np.zeros(n), togo, np.full(n, -1, dtype=np.int64),
               np.zeros(n, dtype=np.bool_), hf, hg, hn, st, 1 << 40)
        for v in range(n):
            H[v] = max(togo[v], H[v])
        h_kept = 1
        goal_work = 0
    best = np.full(n, np.inf)
    best[s] = 0.0
    parent = np.full(n, -1, dtype=np.int64)
    ent = data.shape[0] + 1
    hf, hg, hn = np.empty(ent), np.empty(ent), np.empty(ent, dtype=np.int64)
    hf[0], hg[0], hn[0] = H[s], 0.0, s
    st = np.array([1, 0, 1], dtype=np.int64)
    code = 0
    if H[s] < np.inf:
        code = _astar(indptr, indices, data, Q, w, t, H, best, parent, np.zeros(n, dtype=np.bool_), hf, hg, hn, st,
                      1 << 40)
    counts[SEARCHES] += 1
    counts[EXPANDED] += st[1]
    goal_work += st[1]
    if h_kept == 1 and goal_work >= n:
        h_kept = 0  # measure the costs to t again before the next search
        for v in range(n):
            H[v] = _metric(Q, w, v, t)
    return code == kernels.FOUND, parent, best, h_kept, goal_work


def lane_run(indptr, indices, data, eid, fw, bw, sm_ne,  # the search matrix
             Q, w, node_state, alive, n,  # nodes
             ea, eb, elen, ecost, estate, ealive, estep, voff, vbuf, vused,  # edges
             s, t, H, h_kept, goal_work,  # the search
             levels, n_ref, certify_step, node_nb, edge_nb, iterations_left, budget,  # the schedule
             order, lo, hi, F, I, pad, kpairs, always, TM, TB, n_pairs,  # the sphere stage
             resume, path, best, resume_level, resume_ok):  # pragma: no cover - compiled
    """Rounds of search-and-check (see the module docstring) until one needs Python or ``budget`` rounds ran.

    ``H`` (n,) is the A* heuristic towards ``t``: the kept one (``h_kept``) or the metric; after the first search
    with the metric one the lane measures the costs to t (one Dijkstra) and keeps ``max(cost to t, metric)``, and
    measures them again once its searches settled as many nodes as the roadmap has (``goal_work``), as
    ``GraphSearch.goal_heuristic`` does.

    ``resume`` continues the candidate ``path`` (searched with costs ``best``) where the last call stopped for
    coal: 1 (``NODES``) with ``resume_ok`` the verdicts of the nodes it returned, 2 (``SETTLE``) with ``resume_ok``
    the verdicts of level ``resume_level``'s points (exact up to each edge's first collision), 3 at level
    ``resume_level`` from its start (``SETTLE`` without rows: the verified-point masks needed a larger buffer).

    Returns (code, path, best, counts, H, h_kept, goal_work, vused, seeds, level, rows, runs, out, amb, namb):
    ``counts`` (``N_COUNTS``,) what this call counted (``ROUNDS`` ... ``PROVEN``), ``seeds`` the first colliding
    points of removed path edges; with ``NODES`` and ``SETTLE``, ``rows`` (grouped in ``runs``) are the
    configurations to settle (``out``, ``amb``, ``namb`` their classification:
    ``SphereCollisionChecker.settle_classified``) and ``level`` the level stopped at."""
    dim = Q.shape[1]
    counts = np.zeros(N_COUNTS, dtype=np.int64)
    seeds = np.empty((16, dim))
    ns = 0
    nlev = levels.shape[0]
    on = np.zeros(n, dtype=np.bool_)
    mark = np.zeros(n, dtype=np.bool_)
    emark = np.zeros(ea.shape[0], dtype=np.bool_)
    xmark = np.zeros(ea.shape[0], dtype=np.bool_)
    no_rows = np.empty((0, dim))
    no_runs = np.empty(0, dtype=np.int64)
    no_out = np.empty(0, dtype=np.uint8)
    no_amb = np.empty((0, 1), dtype=np.int64)
    phase = resume  # 0: search next; 1: nodes verdicts given; 2: level verdicts given
    while True:
        if phase == 0:
            if counts[ROUNDS] >= min(budget, iterations_left):
                return (BUDGET, path, best, counts, H, h_kept, goal_work, vused, seeds[:ns], -1,
                        no_rows, no_runs, no_out, no_amb, no_runs)
            counts[ROUNDS] += 1
            # ---- search (the engine's A*, kept heuristic)
            found, parent, best, h_kept, goal_work = _search(indptr, indices, data, Q, w, n, s, t, H, h_kept,
                                                             goal_work, counts)
            if not found:
                return (NO_PATH, path, best, counts, H, h_kept, goal_work, vused, seeds[:ns], -1,
                        no_rows, no_runs, no_out, no_amb, no_runs)
            path = _walk_back(parent, s, t)
            counts[CANDIDATES] += 1
        for v in path:
            on[v] = True
        start_level = 0
        if phase >= 2:
            start_level = resume_level
        else:
            # ---- the path's unchecked nodes, with unchecked neighbours
            allv, nun = _node_batch(path, node_state, alive, indptr, indices, data, Q, w, t, best, node_nb, on, mark)
            if allv.shape[0]:
                if phase == 1:
                    ok = resume_ok
                else:
                    P = np.empty((allv.shape[0], dim))
                    for i in range(allv.shape[0]):
                        P[i] = Q[allv[i]]
                    out, amb, namb = _classify_rows(P, order, lo, hi, F, I, pad, kpairs, always, TM, TB, n_pairs)
                    undecided = False
                    for i in range(out.shape[0]):
                        if out[i] == 1:
                            undecided = True
                            break
                    if undecided:  # (the neighbours' too, though a path node be proven colliding: the rounds they save
                        # cost more than their settles)
                        _release(path, on, no_runs, emark)
                        return (NODES, path, best, counts, H, h_kept, goal_work, vused, seeds[:ns], -1, P,
                                np.arange(P.shape[0]), out, amb, namb)
                    ok = out == 0
                    _count_decided(counts, out)
                bad_path = False
                for i in range(allv.shape[0]):
                    v = allv[i]
                    if ok[i]:
                        node_state[v] = VALID
                    else:
                        counts[REMOVED_EDGES] += _remove_node(v, alive, node_state, ealive, indptr, data, eid, fw,
                                                              bw)
                        counts[REMOVED_NODES] += 1
                        if i < nun:
                            bad_path = True
                if bad_path:
                    _release(path, on, no_runs, emark)
                    phase = 0
                    continue
        # ---- the edges, level by level
        pe = _edge_ids(path, indptr, indices, data, eid)
        m = pe.shape[0]
        pf = np.empty(m, dtype=np.bool_)
        for i in range(m):
            pf[i] = ea[pe[i]] == path[i]
            emark[pe[i]] = True
        nl = min(n_ref + counts[REFINED] + 1, nlev)
        failed = False
        for li in range(start_level, nl):
            level = levels[li]
            E, Fw, n_own, above = _level_edges(li, level, path, pe, pf, edge_nb, indptr, data, eid, ea, eb, ecost,
                                               estate, estep, Q, w, t, best, on, emark, xmark)
            res = _level_points(E, Fw, elen, ea, eb, Q, voff, vbuf, vused, level, certify_step, estep, estate, VALID,
                                above)
            if res[0] < 0:  # the masks need a larger buffer: Python grows them, then the lane resumes this level
                _release(path, on, pe, emark)
                return (SETTLE, path, best, counts, H, h_kept, goal_work, vused, seeds[:ns], li,
                        no_rows, no_runs, no_out, no_amb, no_runs)
            vused, keep, Nk, hk, kk, off, rep, idx, P = res
            Ek = E[keep]
            ownk = np.zeros(Ek.shape[0], dtype=np.bool_)
            c = 0
            for i in range(E.shape[0]):
                if keep[i]:
                    ownk[c] = i < n_own
                    c += 1
            partial = False  # some edges' first flagged points left undecided (a path edge proven colliding)
            if phase == 2 and li == start_level:
                ok = resume_ok
            else:
                out, amb, namb = _classify_rows(P, order, lo, hi, F, I, pad, kpairs, always, TM, TB, n_pairs)
                # each edge's first flagged point decides it; an undecided one goes to coal (Python), unless a path
                # edge's is proven colliding: the candidate fails without coal, and the edges whose first flagged
                # point is undecided keep their free points before it verified and stay in the roadmap
                seen = np.zeros(Ek.shape[0], dtype=np.bool_)
                undecided, own_proven = False, False
                for c in range(rep.shape[0]):
                    j = rep[c]
                    if seen[j] or out[c] == 0:
                        continue
                    seen[j] = True
                    if out[c] == 1:
                        undecided = True
                    elif ownk[j]:
                        own_proven = True
                if undecided and not own_proven:
                    _release(path, on, pe, emark)
                    return (SETTLE, path, best, counts, H, h_kept, goal_work, vused, seeds[:ns], li,
                            P, rep, out, amb, namb)
                partial = undecided
                ok = out == 0
                _count_decided(counts, out)
            first = _mark_checked(Ek, kk, hk, off, rep, idx, ok, rep.shape[0], vbuf, estep, estate, VALID)
            for j in range(Ek.shape[0]):
                if first[j] < 0 or (partial and out[first[j]] == 1):
                    continue
                _remove_edge(Ek[j], ealive, estate, data, fw, bw, sm_ne)
                counts[REMOVED_EDGES] += 1
                if ownk[j]:
                    failed = True
                    if ns == seeds.shape[0]:
                        grown = np.empty((2 * ns, dim))
                        grown[:ns] = seeds
                        seeds = grown
                    seeds[ns] = P[first[j]]
                    ns += 1
            if failed:
                break
        _release(path, on, pe, emark)
        counts[REFINED] += 1
        phase = 0
        if not failed:
            return (PASSED, path, best, counts, H, h_kept, goal_work, vused, seeds[:ns], -1,
                    no_rows, no_runs, no_out, no_amb, no_runs)


def exact_lane_run(indptr, indices, data, eid, fw, bw, sm_ne,  # the search matrix
                   Q, w, node_state, alive, n,  # nodes
                   ea, eb, ealive, estate, estep, eexact, ne,  # edges
                   s, t, H, h_kept, goal_work,  # the search
                   hops, iterations_left, budget,  # the schedule
                   NX, NY, C, lo, hi):  # the planar checker's half-planes and bounds
    """Rounds of search and exact check (a point robot among polygons: ``PlanarChecker``) until a candidate passes,
    the search finds no path, or ``budget`` rounds ran: ``EdgeChecking._candidate_exact`` in compiled form, with the
    same verdicts, removals and seeds in the same order.

    A round searches (``_search``), then tests in one batch the path's unchecked nodes (as point segments), its
    edges not verified exactly (walked along the path) and, with ``hops`` > 0, the unverified live edges touching
    the nodes within ``hops - 1`` hops of the path (walked away from it). Invalid nodes go with their edges; a free
    edge is verified (``eexact``, its ends valid); a colliding path edge is removed and its first colliding point
    kept as a seed, a colliding neighbour edge removed without one.

    Returns (code, path, best, counts, H, h_kept, goal_work, seeds, configs, motions): ``PASSED``, ``NO_PATH`` or
    ``BUDGET``; ``configs`` and ``motions`` the points and segments it tested (the checker's counters)."""
    counts = np.zeros(N_COUNTS, dtype=np.int64)
    seeds = np.empty((16, 2))
    ns = 0
    configs = 0
    motions = 0
    path = np.empty(0, dtype=np.int64)
    best = np.empty(0)
    own = np.zeros(ne, dtype=np.bool_)
    while True:
        if counts[ROUNDS] >= min(budget, iterations_left):
            return BUDGET, path, best, counts, H, h_kept, goal_work, seeds[:ns], configs, motions
        counts[ROUNDS] += 1
        found, parent, best, h_kept, goal_work = _search(indptr, indices, data, Q, w, n, s, t, H, h_kept, goal_work,
                                                         counts)
        if not found:
            return NO_PATH, path, best, counts, H, h_kept, goal_work, seeds[:ns], configs, motions
        path = _walk_back(parent, s, t)
        counts[CANDIDATES] += 1
        counts[REFINED] += 1
        # ---- what this candidate tests
        nun = 0
        for v in path:
            if node_state[v] == UNCHECKED:
                nun += 1
        pe = _edge_ids(path, indptr, indices, data, eid)
        n_own = 0
        for e in pe:
            own[e] = True
            if not eexact[e]:
                n_own += 1
        if nun == 0 and n_own == 0:
            for e in pe:
                own[e] = False
            return PASSED, path, best, counts, H, h_kept, goal_work, seeds[:ns], configs, motions
        n_near = 0
        on = np.zeros(n, dtype=np.bool_)
        near = np.zeros(ne, dtype=np.bool_)  # the unverified live edges touching the grown node set
        if hops > 0:
            for v in path:
                on[v] = True
            for _ in range(hops - 1):  # one hop per level along live edges, as ``Graph.grow``
                grown = on.copy()
                for e in range(ne):
                    if ealive[e] and (on[ea[e]] or on[eb[e]]):
                        grown[ea[e]] = True
                        grown[eb[e]] = True
                on = grown
            for e in range(ne):
                if ealive[e] and not eexact[e] and not own[e] and (on[ea[e]] or on[eb[e]]):
                    near[e] = True
                    n_near += 1
        m = n_own + n_near
        E = np.empty(m, dtype=np.int64)
        A = np.empty((nun + m, 2))
        B = np.empty((nun + m, 2))
        c = 0
        for v in path:
            if node_state[v] == UNCHECKED:
                A[c, 0], A[c, 1] = Q[v, 0], Q[v, 1]
                B[c, 0], B[c, 1] = Q[v, 0], Q[v, 1]
                c += 1
        k = 0
        for i in range(pe.shape[0]):
            e = pe[i]
            if not eexact[e]:
                a, b = (ea[e], eb[e]) if ea[e] == path[i] else (eb[e], ea[e])
                E[k] = e
                A[c, 0], A[c, 1], B[c, 0], B[c, 1] = Q[a, 0], Q[a, 1], Q[b, 0], Q[b, 1]
                k += 1
                c += 1
        if n_near:
            for e in range(ne):
                if near[e]:
                    a, b = (ea[e], eb[e]) if on[ea[e]] else (eb[e], ea[e])
                    E[k] = e
                    A[c, 0], A[c, 1], B[c, 0], B[c, 1] = Q[a, 0], Q[a, 1], Q[b, 0], Q[b, 1]
                    k += 1
                    c += 1
        for e in pe:
            own[e] = False
        T = np.empty(nun + m)
        _entries_in_bounds(NX, NY, C, lo, hi, A, B, T)
        configs += nun
        motions += m
        # ---- the verdicts: nodes first (an invalid one takes its edges), then the edges still alive
        failed = False
        c = 0
        for v in path:
            if node_state[v] == UNCHECKED:
                if T[c] == np.inf:
                    node_state[v] = VALID
                else:
                    counts[REMOVED_EDGES] += _remove_node(v, alive, node_state, ealive, indptr, data, eid, fw, bw)
                    counts[REMOVED_NODES] += 1
                    failed = True
                c += 1
        for i in range(m):
            e = E[i]
            if ealive[e] and T[nun + i] == np.inf:
                eexact[e] = True
                estate[e] = VALID
                estep[e] = 0.0
                node_state[ea[e]] = VALID
                node_state[eb[e]] = VALID
        for i in range(n_own):
            e = E[i]
            if ealive[e] and T[nun + i] != np.inf:
                failed = True
                _remove_edge(e, ealive, estate, data, fw, bw, sm_ne)
                counts[REMOVED_EDGES] += 1
                if ns == seeds.shape[0]:
                    grown_seeds = np.empty((2 * ns, 2))
                    grown_seeds[:ns] = seeds
                    seeds = grown_seeds
                r = nun + i
                tt = T[r]
                seeds[ns, 0] = A[r, 0] + tt * (B[r, 0] - A[r, 0])
                seeds[ns, 1] = A[r, 1] + tt * (B[r, 1] - A[r, 1])
                ns += 1
        for i in range(n_own, m):
            e = E[i]
            if ealive[e] and T[nun + i] != np.inf:
                _remove_edge(e, ealive, estate, data, fw, bw, sm_ne)
                counts[REMOVED_EDGES] += 1
        if not failed:
            return PASSED, path, best, counts, H, h_kept, goal_work, seeds[:ns], configs, motions


_LANE: SimpleNamespace | None = None
_EXACT: SimpleNamespace | None = None
#: the planar checker's compiled bounds-aware segment test (``planar_kernel.entries_in_bounds_run``)
_entries_in_bounds: Any = None


def _closed_call(fn: Any, args: tuple[Any, ...]) -> tuple[Any, ...] | None:
    """``fn(*args)`` of a compiled function closed to new compiles; ``None`` when it has no version for the
    arguments' types (rather than seconds of compiling inside a query)."""
    try:
        return fn(*args)
    except TypeError as e:
        if "No matching definition" in str(e):
            return None
        raise


def run(*args: Any) -> tuple[Any, ...] | None:
    """``lane_run`` compiled (``load`` first); ``None`` for arguments of other types."""
    assert _LANE is not None
    return _closed_call(_LANE.lane_run, args)


def run_exact(*args: Any) -> tuple[Any, ...] | None:
    """``exact_lane_run`` compiled (``load_exact`` first); ``None`` for arguments of other types."""
    assert _EXACT is not None
    return _closed_call(_EXACT.exact_lane_run, args)


def _sources() -> list[Path]:
    """The files the lanes' compiled code comes from: this one and the kernels they call."""
    from servoplan.robot.checking import planar_kernel, sphere_kernel

    here = Path(__file__).resolve().parent
    return [here / "kernels.py", here / "lane.py", Path(sphere_kernel.__file__).resolve(),
            Path(planar_kernel.__file__).resolve()]


def drop_stale_cache(cache: Path, sources: list[Path]) -> bool:
    """Remove numba's cached lane (``lane.*.nbi``/``.nbc`` in ``cache``) unless the stamp there says it was compiled
    from ``sources`` as they are now (numba checks only the stamp of the file that defines a function, not of the
    files whose functions it calls); returns whether it removed it."""
    digest = hashlib.sha256(b"".join(f.read_bytes() for f in sources)).hexdigest()
    stamp = cache / "lane.sources"
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for f in cache.glob("lane.*.nb[ic]"):
            f.unlink()
        stamp.write_text(digest)
    except OSError:  # a read-only install: numba does not cache there either
        pass
    return True


def compiled() -> SimpleNamespace | None:
    """The compiled lane once ``load`` ran, else ``None``."""
    return _LANE


def compiled_exact() -> SimpleNamespace | None:
    """The compiled exact lane once ``load_exact`` ran, else ``None``."""
    return _EXACT


def _compile_helpers(numba: Any, names: tuple[str, ...]) -> None:
    """The kernels' compiled functions the lanes call, then this module's ``names`` compiled (numba resolves a
    compiled function's globals when it compiles it)."""
    global _astar, _walk_back, _edge_ids, _level_points, _mark_checked
    k = kernels.load()
    _astar, _walk_back, _edge_ids = k.astar_run, k.walk_back, k.path_edge_ids
    _level_points, _mark_checked = k.level_points_run, k.mark_checked_run
    drop_stale_cache(Path(__file__).resolve().parent / "__pycache__", _sources())
    g = globals()
    for name in names:
        g[name] = numba.njit(cache=True, nogil=True)(getattr(g[name], "py_func", g[name]))


def load_exact() -> SimpleNamespace:
    """Compile ``exact_lane_run`` (from numba's cache when warm) after the planner's kernels and the planar checker's
    segment test, run it once, and close it to further compiles (as ``load``); idempotent."""
    global _EXACT, _entries_in_bounds
    if _EXACT is not None:
        return _EXACT
    import numba

    from servoplan.robot.checking import planar_kernel

    _entries_in_bounds = planar_kernel.load().entries_in_bounds
    _compile_helpers(numba, ("_metric", "_remove_edge", "_remove_node", "_search"))
    run = numba.njit(cache=True, nogil=True)(getattr(exact_lane_run, "py_func", exact_lane_run))
    _warm_exact(run)
    run.disable_compile()
    _EXACT = SimpleNamespace(exact_lane_run=run)
    return _EXACT


def load() -> SimpleNamespace:
    """Compile ``lane_run`` (from numba's cache when it is warm: ~0.1 s; ~10-30 s cold, once per install) after the
    planner's kernels, run it once on an empty roadmap, and close it to further compiles (a call with other argument
    types raises ``TypeError`` rather than compiling for seconds inside a query); idempotent."""
    global _LANE, _classify, _BLOCK
    if _LANE is not None:
        return _LANE
    import numba

    from servoplan.robot.checking import sphere_kernel

    _classify, _BLOCK = sphere_kernel._nb_classify, sphere_kernel.BLOCK
    _compile_helpers(numba, ("_metric", "_remove_edge", "_remove_node", "_classify_rows", "_count_decided",
                             "_release", "_node_batch", "_level_edges", "_search"))
    run = numba.njit(cache=True, nogil=True)(getattr(lane_run, "py_func", lane_run))
    _warm(run)
    run.disable_compile()
    _LANE = SimpleNamespace(lane_run=run)
    return _LANE


def _warm(run: Any) -> None:
    """One call on an empty roadmap with no rounds to run, with the argument types of ``LazyPRMEngine``'s calls
    (numba compiles, or loads, on a first call)."""
    i64, f64, i8 = np.int64, np.float64, np.int8
    ints, floats, flags = np.zeros(1, dtype=i64), np.zeros(1), np.zeros(1, dtype=np.bool_)
    run(ints, np.zeros(1, dtype=np.int32), floats, ints, ints, ints, 0,
        np.zeros((1, 2)), np.ones(2), np.zeros(1, dtype=i8), flags, 0,
        ints, ints, floats, floats, np.zeros(1, dtype=i8), flags, floats, ints, flags, 0,
        0, 0, floats, 0, 0,
        np.ones(1, dtype=f64), 0, 0.1, 0, 0, 1, 0,
        ORDER, floats, floats, floats, ints, floats, np.zeros((1, 1), dtype=i64), ints, np.zeros((1, 1)),
        np.zeros(1, dtype=np.uint8), 0,
        0, np.zeros(0, dtype=i64), np.zeros(0), 0, np.zeros(0, dtype=np.bool_))


def _warm_exact(run: Any) -> None:
    """One call on an empty roadmap with no rounds to run, with the argument types of ``LazyPRMEngine``'s calls."""
    i64, i8 = np.int64, np.int8
    ints, floats, flags = np.zeros(1, dtype=i64), np.zeros(1), np.zeros(1, dtype=np.bool_)
    tab = np.zeros((1, 3))
    run(ints, np.zeros(1, dtype=np.int32), floats, ints, ints, ints, 0,
        np.zeros((1, 2)), np.ones(2), np.zeros(1, dtype=i8), flags, 0,
        ints, ints, flags, np.zeros(1, dtype=i8), floats, flags, 0,
        0, 0, floats, 0, 0,
        0, 0, 1,
        tab, tab, tab, floats, floats)


__all__ = ["BUDGET", "NODES", "NO_PATH", "ORDER", "PASSED", "SETTLE", "compiled", "compiled_exact",
           "drop_stale_cache", "exact_lane_run", "lane_run", "load", "load_exact", "run", "run_exact"]
