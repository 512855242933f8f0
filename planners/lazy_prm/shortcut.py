"""Shortening the accepted path before its certification: greedy vertex reduction (``shortcut``; exact and
vectorised for point2d) and pulling interior nodes towards their neighbours' midpoint (``pull``)."""

from __future__ import annotations

import numpy as np

from servoplan.planners.events import VALID
from servoplan.planners.lazy_prm.edges import EdgeChecking
from servoplan.planners.ompl_bridge import StopCondition

#: fractions of the way to its neighbours' midpoint that ``pull`` tries for an interior path node, in order
PULL_FRACTIONS = (0.75, 0.5, 0.25)


class Shortcutting(EdgeChecking):
    """``LazyPRM``'s path shortening (a mixin over ``EdgeChecking``)."""

    _exact_search: bool

    def shortcut(self, path: list[int], ptc: StopCondition) -> list[int]:
        """Greedy vertex reduction: from each kept node, jump to the farthest later node reachable by a verified
        straight segment (added to the roadmap as a valid edge). At most 2 x len(path) segment attempts."""
        g = self._g
        if self._exact_search:
            return self._shortcut_exact(path)
        # sampled checker + final check: a segment is accepted at the coarse levels and certified with the path
        coarse = self.options.final_min_step_check and not self._validity.exact
        out = [path[0]]
        i = 0
        budget = 2 * len(path)
        last = len(path) - 1
        while i < last:
            nxt = i + 1
            for j in range(last, i + 1, -1):
                if budget <= 0 or ptc.eval():
                    break
                u, v = path[i], path[j]
                if min(u, v) * (1 << 31) + max(u, v) in g.keys:
                    continue  # a live edge would be on the A* path already; a removed one collides
                budget -= 1
                if coarse:
                    if self._coarse_edges([(u, v)]):
                        nxt = j
                        break
                    continue
                if self._segment_ok(g.Q[u], g.Q[v]):
                    e = g.add_edges(np.array([u]), np.array([v]), VALID)
                    if e.size:
                        g.estep[e] = 0.0
                        g.eexact[e] = self._validity.exact
                    nxt = j
                    break
            out.append(path[nxt])
            i = nxt
        return out

    def _coarse_edges(self, pairs: list[tuple[int, int]]) -> bool:
        """Add the roadmap edges u-v of ``pairs`` and verify them together at the coarse levels f_ss(0), f_ss(1), one
        batch call per level (resumable; an edge that fails is removed with its first collision point as a seed).
        Whether all of them passed; the fine certification happens with the path's."""
        o, g = self.options, self._g
        todo = []
        for u, v in pairs:
            e = g.add_edges(np.array([u]), np.array([v]))
            if e.size:
                todo.append((int(e[0]), bool(g.ea[e[0]] == u)))
            elif g.edge_id(u, v) < 0:
                return False  # known and removed: it collides (a live one was verified as far as it went)
        for level in o.levels_upto(1):
            failed = self.check_edges_batch(todo, level)
            for ef, hit in failed:
                self._drop_edge(ef, hit, self.stats)
            if failed:
                return False
        return True

    def pull(self, path: list[int], ptc: StopCondition) -> list[int]:
        """Pull each interior node of a shortened path towards the midpoint of its neighbours (sampled checkers).

        The fine certification costs one check per ``certify_step`` of each edge's max-norm length, so a path
        s -> v -> g costs in proportion to |v - s|_inf + |g - v|_inf, often far more than |g - s|_inf. For
        lambda in PULL_FRACTIONS the node x = v + lambda (m - v) (m: midpoint of the neighbours) replaces v when
        it saves at least ``pull_min_gain`` of that length, x is valid and both new edges pass the coarse levels
        f_ss(0), f_ss(1) (they are ordinary roadmap edges, resumed later; the certification that follows checks
        them at ``certify_step`` like any edge, and an edge that fails there is removed as usual).
        """
        g = self._g
        keep = 1.0 - self.options.pull_min_gain
        out = list(path)
        for i in range(1, len(out) - 1):
            u, v, w = out[i - 1], out[i], out[i + 1]
            qu, qv, qw = g.Q[u], g.Q[v], g.Q[w]
            old = float(np.max(np.abs(qv - qu)) + np.max(np.abs(qw - qv)))
            mid = 0.5 * (qu + qw)
            for lam in PULL_FRACTIONS:
                if ptc.eval():
                    return out
                x = qv + lam * (mid - qv)
                new = float(np.max(np.abs(x - qu)) + np.max(np.abs(qw - x)))
                if new > keep * old:
                    continue
                if not self._validity.valid(x):
                    continue
                xi = g.find(x)  # a position tried before: its edges' keys stop a retry of a removed edge
                if xi < 0:
                    xi = int(g.add_nodes(x[None, :], VALID)[0])
                if self._coarse_edges([(u, xi), (xi, w)]):
                    out[i] = xi
                    break
        return out

    def _shortcut_exact(self, path: list[int]) -> list[int]:
        """``shortcut`` with exact segment tests (point2d): every pair of path nodes not joined by a known edge is
        tested in one vectorised call (a segment costs ~1 us there, a call ~0.1 ms), then from each kept node the
        farthest reachable later node is kept."""
        g = self._g
        m = len(path)
        P = np.asarray(path, dtype=np.int64)
        I, J = np.triu_indices(m, 2)
        U, V = P[I], P[J]
        todo = g.keys.get_many(np.minimum(U, V) * (1 << 31) + np.maximum(U, V)) < 0
        reach = np.zeros((m, m), dtype=bool)
        if todo.any():
            free = self._validity.exact_segments_free(g.Q[U[todo]], g.Q[V[todo]])
            assert free is not None
            reach[I[todo], J[todo]] = free
        out = [path[0]]
        i = 0
        while i < m - 1:
            later = np.nonzero(reach[i, i + 2:])[0]
            nxt = i + 2 + int(later[-1]) if later.size else i + 1
            if nxt > i + 1:
                e = g.add_edges(np.array([path[i]]), np.array([path[nxt]]), VALID)
                g.estep[e] = 0.0
                g.eexact[e] = True
            out.append(path[nxt])
            i = nxt
        return out


__all__ = ["PULL_FRACTIONS", "Shortcutting"]
