"""Checking the candidate path: its nodes in one batch, its edges level by level at f_ss(n) (each edge resuming from
the points it already verified), and point2d's exact segment tests of a whole candidate in one vectorised call."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from servoplan.planners.events import UNCHECKED, VALID
from servoplan.planners.lazy_prm import kernels
from servoplan.planners.lazy_prm.graph import Graph
from servoplan.planners.lazy_prm.options import LazyPRMOptions, LazyPRMStats
from servoplan.planners.ompl_bridge import NumpyValidity, StopCondition

#: interpolated points checked per batch call (the 3-D checker parallelises batches of >= 64)
CHUNK = 64
@dataclass
class EdgePoints:
    """The points a batch of edges checks at one level (``EdgeChecking.level_points``): per edge (``E``) its fine
    intervals ``N``, spacing ``h``, level stride ``k`` and mask offset ``off``; per point its edge's position in ``E``
    (``rep``, edges contiguous, each in its walking order), its fine index ``idx`` and the configuration (``P``)."""

    E: np.ndarray
    N: np.ndarray
    h: np.ndarray
    k: np.ndarray
    off: np.ndarray
    rep: np.ndarray
    idx: np.ndarray
    P: np.ndarray


class EdgeChecking:
    """``LazyPRM``'s node and edge checks (a mixin: the planner holds the state named below)."""

    options: LazyPRMOptions
    stats: LazyPRMStats
    _g: Graph
    _validity: NumpyValidity
    last_dist: np.ndarray | None
    _collision_seeds: list[np.ndarray]

    def points_valid(self, P: np.ndarray) -> np.ndarray:
        """Validity (m,) of configurations (m, n) in one batch call."""
        return self._validity.valid_batch(P)

    def points_valid_runs(self, P: np.ndarray, runs: np.ndarray) -> np.ndarray:
        """Validity (m,) of edge points (m, n) in one batch call, ``runs`` (m,) their edges (non-decreasing, each
        edge's points in walking order): exact up to each edge's first invalid point, invalid after it (the rows
        the checker may skip, ``NumpyValidity.valid_runs``; only the points before a collision are kept)."""
        return self._validity.valid_runs(P, runs)

    def nfine(self, e: int) -> int:
        """Intervals of edge ``e`` at the finest level: ceil(L / certify_step) (at least 1)."""
        L = float(self._g.elen[e])
        return max(1, math.ceil(L / self.options.certify_step - 1e-9))

    def level_spacing(self, e: int, step: float) -> tuple[int, float, int] | None:
        """(N fine intervals, fine spacing h, level k: every k-th fine point) of edge ``e`` at ``step``; ``None``, the
        edge marked valid, when it has no interior fine point."""
        g = self._g
        N = self.nfine(e)
        if N <= 1:
            g.estep[e] = 0.0
            g.estate[e] = VALID
            return None
        h = float(g.elen[e]) / N
        return N, h, max(1, int(step / h + 1e-9)) if step > self.options.certify_step else 1

    def _edge_level(self, e: int, step: float, forward: bool) -> tuple[int, float, int, np.ndarray, np.ndarray] | None:
        """Points of edge ``e`` still to verify at ``step``; None (edge marked valid) if it has no interior point.

        Returns (N fine intervals, fine spacing h, level k, verified mask (N+1,) bool, fine indices to check in the
        path's direction).
        """
        spacing = self.level_spacing(e, step)
        if spacing is None:
            return None
        N, h, k = spacing
        mask = self._g.verified(e, N)
        idx = np.arange(k, N, k)
        idx = idx[~mask[idx]]
        if not forward:
            idx = idx[::-1]
        return N, h, k, mask, idx

    def check_edge(self, e: int, step: float, forward: bool,
                    ptc: StopCondition) -> tuple[bool, np.ndarray | None, bool]:
        """Verify edge ``e`` at ``step``, resuming from the points it already verified.

        Returns (valid so far, first colliding point walking in the path's direction or None, interrupted).
        """
        g = self._g
        level = self._edge_level(e, step, forward)
        if level is None:
            return True, None, False
        N, h, k, mask, idx = level
        a, b = g.Q[g.ea[e]], g.Q[g.eb[e]]
        walked = self._walk(a, b - a, N, idx, mask, ptc)
        if walked is not None:
            return walked
        g.estep[e] = min(float(g.estep[e]), k * h)
        if k == 1:
            g.estate[e] = VALID
        return True, None, False

    def _walk(self, a: np.ndarray, D: np.ndarray, N: int, idx: np.ndarray, mask: np.ndarray,
              ptc: StopCondition) -> tuple[bool, np.ndarray | None, bool] | None:
        """Check the fine points ``a + (i / N) D`` for i in ``idx`` in that order, in growing chunks (8 ... 4 x CHUNK:
        an early exit on colliding edges, few calls on long free ones), marking them in ``mask``.

        Returns ``None`` when all are valid, else ``check_edge``'s (valid, first colliding point, interrupted).
        """
        lo, size = 0, 8
        while lo < idx.size:
            if lo and ptc.eval():
                return True, None, True
            chunk = idx[lo: lo + size]
            lo += size
            size = min(4 * CHUNK, 2 * size)
            P = a + (chunk / N)[:, None] * D
            ok = self.points_valid_runs(P, np.zeros(chunk.size, dtype=np.int64))
            if not ok.all():
                bad = int(np.argmin(ok))
                mask[chunk[:bad]] = True
                return False, P[bad].copy(), False
            mask[chunk] = True
        return None

    def level_points(self, E: np.ndarray, F: np.ndarray, step: float, above: float = -1.0) -> EdgePoints:
        """The points edges ``E`` (walked from their first end where ``F``) still have to verify at ``step``, all edges
        at once: each edge's level-k fine indices not yet verified, in its walking order (``_edge_level`` per edge,
        in one compiled pass, ``kernels.level_points_run``, when loaded, else vectorised in numpy). Edges without
        interior fine points are marked valid and left out; with ``above`` >= 0 so are the edges valid already or
        verified at a step <= ``above``."""
        g = self._g
        E = np.ascontiguousarray(E, dtype=np.int64)
        F = np.ascontiguousarray(F, dtype=np.bool_)
        k = kernels.compiled()
        if k is None:
            return self._level_points_numpy(E, F, step, above)
        while True:
            vused, keep, N, h, kk, off, rep, idx, P = k.level_points_run(
                E, F, g.elen, g.ea, g.eb, g.Q, g.voff, g.vbuf, g.vused, float(step), self.options.certify_step,
                g.estep, g.estate, VALID, float(above))
            if vused >= 0:
                break
            g.grow_masks(-vused)
        g.vused = vused
        return EdgePoints(E[keep], N, h, kk, off, rep, idx, P)

    def _level_points_numpy(self, E: np.ndarray, F: np.ndarray, step: float, above: float) -> EdgePoints:
        """``level_points`` in numpy (the kernels not loaded)."""
        g, cert = self._g, self.options.certify_step
        if above >= 0.0:
            todo = (g.estate[E] != VALID) & (g.estep[E] > above)
            E, F = E[todo], F[todo]
        L = g.elen[E]
        N = np.maximum(1, np.ceil(L / cert - 1e-9).astype(np.int64))
        tiny = N <= 1
        if tiny.any():
            g.estep[E[tiny]] = 0.0
            g.estate[E[tiny]] = VALID
            E, F, L, N = E[~tiny], F[~tiny], L[~tiny], N[~tiny]
        h = L / N
        k = np.maximum(1, (step / h + 1e-9).astype(np.int64)) if step > cert else np.ones(E.size, dtype=np.int64)
        off = g.reserve_masks(E, N)
        count = (N - 1) // k  # multiples of k in [k, N - 1]
        rep = np.repeat(np.arange(E.size), count)
        j = np.arange(rep.size) - np.repeat(np.cumsum(count) - count, count)
        idx = np.where(F[rep], j + 1, count[rep] - j) * k[rep]
        keep = ~g.vbuf[off[rep] + idx]
        rep, idx = rep[keep], idx[keep]
        a = g.Q[g.ea[E]]
        P = a[rep] + (idx / N[rep])[:, None] * (g.Q[g.eb[E]] - a)[rep]
        return EdgePoints(E, N, h, k, off, rep, idx, P)

    def mark_checked(self, pts: EdgePoints, ok: np.ndarray, done: int) -> list[tuple[int, np.ndarray]]:
        """Record the verdicts ``ok`` of the first ``done`` points of ``pts``: on each edge the points before its first
        collision are verified; an edge with every point checked and valid records the level's step (valid at
        k = 1); returns (edge, first colliding point) of each edge that collides, in ``pts.E``'s order (compiled,
        ``kernels.mark_checked_run``, when loaded)."""
        g = self._g
        k = kernels.compiled()
        if k is None:
            return self._mark_checked_numpy(pts, ok, done)
        first = k.mark_checked_run(pts.E, pts.k, pts.h, pts.off, pts.rep, pts.idx,
                                   np.ascontiguousarray(ok, np.bool_), int(done), g.vbuf, g.estep, g.estate, VALID)
        bad = np.nonzero(first >= 0)[0]
        if not bad.size:
            return []
        return [(int(pts.E[i]), pts.P[first[i]].copy()) for i in bad.tolist()]

    def _mark_checked_numpy(self, pts: EdgePoints, ok: np.ndarray, done: int) -> list[tuple[int, np.ndarray]]:
        """``mark_checked`` in numpy (the kernels not loaded)."""
        g = self._g
        rep, idx = pts.rep[:done], pts.idx[:done]
        bad = np.nonzero(~ok[:done])[0]
        if not bad.size:  # every point checked so far is valid (the usual case)
            g.vbuf[pts.off[rep] + idx] = True
            full = np.ones(pts.E.size, dtype=bool) if done == pts.rep.size else \
                np.bincount(rep, minlength=pts.E.size) == np.bincount(pts.rep, minlength=pts.E.size)
            failed: list[tuple[int, np.ndarray]] = []
        else:
            rb = rep[bad]  # edges are contiguous in rep: the first bad position of each edge heads its run
            head = np.ones(rb.size, dtype=bool)
            head[1:] = rb[1:] != rb[:-1]
            first = np.full(pts.E.size, done, dtype=np.int64)  # first colliding position per edge (done: none)
            first[rb[head]] = bad[head]
            good = np.arange(done) < first[rep]
            g.vbuf[pts.off[rep[good]] + idx[good]] = True
            hit = first < done
            seen = np.bincount(rep, minlength=pts.E.size) == np.bincount(pts.rep, minlength=pts.E.size)
            full = seen & ~hit
            failed = [(int(pts.E[i]), pts.P[first[i]].copy()) for i in np.nonzero(hit)[0].tolist()]
        E = pts.E[full]
        g.estep[E] = np.minimum(g.estep[E], (pts.k * pts.h)[full])
        g.estate[E[pts.k[full] == 1]] = VALID
        return failed

    def check_edges_batch(self, todo: list[tuple[int, bool]], step: float) -> list[tuple[int, np.ndarray]]:
        """Verify several edges at ``step`` with one batch call; returns (edge, first colliding point) per failed edge.

        Each edge's new points are those of its level k not yet verified (resumed); an edge that passes records the
        step; an edge that fails keeps the points before its first collision (walking in the path's direction).
        """
        if not todo:
            return []
        E = np.fromiter((e for e, _ in todo), dtype=np.int64, count=len(todo))
        F = np.fromiter((fw for _, fw in todo), dtype=bool, count=len(todo))
        return self.check_edge_arrays(E, F, step)

    def check_edge_arrays(self, E: np.ndarray, F: np.ndarray, step: float,
                          above: float = -1.0) -> list[tuple[int, np.ndarray]]:
        """``check_edges_batch`` over arrays (edge ids, walked from their first end); with ``above`` >= 0 only the
        edges not valid yet whose verified step exceeds ``above`` are checked (``kernels.level_points_run``)."""
        pts = self.level_points(E, F, step, above)
        if not pts.P.shape[0]:
            return self.mark_checked(pts, np.ones(0, dtype=bool), 0)
        return self.mark_checked(pts, self.points_valid_runs(pts.P, pts.rep), pts.P.shape[0])

    def _apply_node_verdicts(self, nodes: list[int], valid: np.ndarray, st: LazyPRMStats) -> None:
        """Mark checked nodes valid; remove the invalid ones with their edges."""
        g = self._g
        ok = np.asarray(valid, dtype=bool)
        idx = np.asarray(nodes, dtype=np.int64)
        g.node_state[idx[ok]] = VALID
        bad = idx[~ok].tolist()
        if bad:
            st.removed_edges += g.remove_nodes(bad)
            st.removed_nodes += len(bad)

    def near_unchecked(self, path: list[int], t: int) -> list[int]:
        """Up to ``node_neighbourhood`` unchecked live neighbours of the path's nodes, the most promising first
        (cost from the start in the last search + metric distance to ``t``)."""
        g = self._g
        n = g.n
        on = np.zeros(n, dtype=bool)
        on[path] = True
        cand = g.grow(on) & ~on & (g.node_state[:n] == UNCHECKED) & g.alive[:n]
        V = np.nonzero(cand)[0]
        m = self.options.node_neighbourhood
        if V.size > m:
            f = g.metric(g.Q[V], g.Q[t])
            if self.last_dist is not None and self.last_dist.shape[0] == n:
                f = f + self.last_dist[V]
            V = V[np.argpartition(f, m - 1)[:m]]
        return V.tolist()

    def near_edges(self, path: list[int], pedges: list[tuple[int, bool]], t: int,
                   level: float) -> list[tuple[int, bool]]:
        """Unverified live edges at one hop from the candidate's nodes, to check at ``level`` in the candidate's own
        batch (``edge_neighbourhood``), oriented away from the path, the most promising first (cost from the start
        of the path node in the last search + the edge's cost + metric distance of its far end to ``t``): the next
        candidates usually detour through them, and one batch costs far less than a search-and-check round.

        At most ``edge_neighbourhood`` edges (a count, not a time budget: seeded runs do the same work).
        """
        g = self._g
        if self.last_dist is None or self.last_dist.shape[0] != g.n:
            return []
        ne = g.ne
        on = np.zeros(g.n, dtype=bool)
        on[path] = True
        a, b = g.ea[:ne], g.eb[:ne]
        mask = g.ealive[:ne] & (on[a] | on[b]) & (g.estep[:ne] > level) & (g.estate[:ne] != VALID)
        mask[[e for e, _ in pedges]] = False
        E = np.nonzero(mask)[0]
        if not E.size:
            return []
        fw = on[a[E]]
        near = np.where(fw, a[E], b[E])
        far = np.where(fw, b[E], a[E])
        f = self.last_dist[near] + g.ecost[E] + g.metric(g.Q[far], g.Q[t])
        order = np.argsort(f, kind="stable")[: self.options.edge_neighbourhood]
        return list(zip(E[order].tolist(), fw[order].tolist(), strict=True))

    def _candidate_exact(self, unchecked: list[int], pedges: list[tuple[int, bool]], st: LazyPRMStats,
                         path: list[int]) -> bool:
        """Exact check of a candidate (point2d): its unchecked nodes and unverified edges in one vectorised call.

        With ``exact_neighbourhood`` = h the same call also tests the unverified edges within h hops of the path's
        nodes (oriented away from the path where they touch it): a segment costs ~1 us inside the vectorised call,
        a search-and-check round ~0.3 ms, and the next candidates usually detour through those edges. Invalid
        nodes are removed (with their edges), then every colliding edge still alive; the candidate's own colliding
        edges give seeds (their first colliding point walking along the path). Returns whether the candidate
        itself failed.
        """
        g = self._g
        PE = np.array([e for e, _ in pedges], dtype=np.int64)
        PF = np.array([fw for _, fw in pedges], dtype=bool)
        keep = ~g.eexact[PE]
        E, F = PE[keep], PF[keep]
        n_own = E.size
        if not n_own and not unchecked:
            return False  # verified already (its nodes too: the ends of free segments)
        if self.options.exact_neighbourhood > 0:
            ne = g.ne
            on = np.zeros(g.n, dtype=bool)
            on[path] = True
            a, b = g.ea[:ne], g.eb[:ne]
            for _ in range(self.options.exact_neighbourhood - 1):  # grow the node set by one hop per level
                on = g.grow(on)
            near_mask = g.ealive[:ne] & ~g.eexact[:ne] & (on[a] | on[b])
            near_mask[PE] = False
            near = np.nonzero(near_mask)[0]
            E, F = np.concatenate([E, near]), np.concatenate([F, on[a[near]]])
        src = np.where(F, g.ea[E], g.eb[E])
        dst = np.where(F, g.eb[E], g.ea[E])
        res = self._validity.exact_nodes_and_edges(g.Q[unchecked], g.Q[src], g.Q[dst])
        assert res is not None
        node_ok, edge_ok, hits = res
        failed = not node_ok.all()
        self._apply_node_verdicts(unchecked, node_ok, st)
        live = g.ealive[E]  # not gone with an invalid node
        ok = E[edge_ok & live]
        g.eexact[ok] = True
        g.estate[ok] = VALID
        g.estep[ok] = 0.0
        # a free closed segment has free ends: its nodes need no point test of their own on later candidates
        g.node_state[g.ea[ok]] = VALID
        g.node_state[g.eb[ok]] = VALID
        bad = np.nonzero(~edge_ok & live)[0]
        mine = bad < n_own  # E holds the candidate's own unverified edges first, then the neighbourhood's
        for i in bad[mine].tolist():
            failed = True
            self._drop_edge(int(E[i]), hits[i].copy(), st)
        off = E[bad[~mine]]  # off the candidate: removed, but not seeds (keeps enhancement focused)
        g.remove_edges(off)
        st.removed_edges += int(off.size)
        return failed

    def _segment_ok(self, qa: np.ndarray, qb: np.ndarray) -> bool:
        """A new straight segment qa -> qb (not a roadmap edge): coarse points first, then ``certify_step``/exact."""
        o = self.options
        L = float(np.max(np.abs(qb - qa)))
        N = max(1, math.ceil(L / o.certify_step - 1e-9))
        if N > 1:
            k = max(1, int(o.initial_step / (L / N) + 1e-9))
            coarse = np.arange(k, N, k)
            if coarse.size and not self._validity.valid_batch(qa + (coarse / N)[:, None] * (qb - qa)).all():
                return False
        res = self._validity.exact_first_collision(qa, qb)
        if res is not None:
            return bool(res[0])
        if N <= 1:
            return True
        fine = np.arange(1, N)
        fine = fine[fine % k != 0]
        for lo in range(0, fine.size, CHUNK):
            chunk = fine[lo: lo + CHUNK]
            if not self._validity.valid_batch(qa + (chunk / N)[:, None] * (qb - qa)).all():
                return False
        return True

    def _drop_edge(self, e: int, hit: np.ndarray | None, st: LazyPRMStats) -> None:
        self._g.remove_edge(e)
        st.removed_edges += 1
        if hit is not None:
            self._collision_seeds.append(hit)


__all__ = ["CHUNK", "EdgeChecking", "EdgePoints"]
