"""Certifying the accepted path at ``certify_step``: exact segment tests (point2d), padded-clearance interval tests
(``robot.checking.swept``) where the checker has them, else every fine point."""

from __future__ import annotations

import numpy as np

from servoplan.planners.events import VALID
from servoplan.planners.lazy_prm.edges import EdgeChecking
from servoplan.planners.lazy_prm.graph import cover
from servoplan.planners.ompl_bridge import StopCondition
from servoplan.robot.checking.protocol import IntervalCertifier


class Certification(EdgeChecking):
    """``LazyPRM``'s final check of an accepted path (a mixin over ``EdgeChecking``)."""

    _swept_tester: IntervalCertifier | None | bool

    def certify_edge(self, e: int, forward: bool, ptc: StopCondition) -> tuple[bool, np.ndarray | None, bool]:
        """Verify edge ``e`` at ``certify_step`` (exactly, when the checker's segment test is exact)."""
        g = self._g
        if g.eexact[e] or (g.estate[e] == VALID and not self._validity.exact):
            return True, None, False
        a, b = int(g.ea[e]), int(g.eb[e])
        res = self._validity.exact_first_collision(g.Q[a], g.Q[b]) if forward else \
            self._validity.exact_first_collision(g.Q[b], g.Q[a])
        if res is not None:
            valid, _, hit = res
            if valid:
                g.eexact[e] = True
                g.estate[e] = VALID
                g.estep[e] = 0.0
                return True, None, False
            return False, None if hit is None else np.asarray(hit, dtype=float), False
        sw = self._swept() if self.options.swept_certify else None
        if sw is not None:
            return self._certify_swept(e, forward, ptc, sw)
        return self.check_edge(e, self.options.certify_step, forward, ptc)

    def _swept(self) -> IntervalCertifier | None:
        """The checker's interval certifier (``NumpyValidity.swept``), looked up once."""
        if self._swept_tester is False:
            self._swept_tester = self._validity.swept()
        return self._swept_tester

    def _certify_swept(self, e: int, forward: bool, ptc: StopCondition,
                       sw: IntervalCertifier) -> tuple[bool, np.ndarray | None, bool]:
        """Verify edge ``e`` at ``certify_step`` with padded-clearance interval tests (``robot.checking.swept``).

        The unverified fine points are cut into cells; one padded test at a cell's middle (every collision pair at
        least as far apart as the cell's motion can bring it closer) clears the whole cell, continuously, when it
        passes. Cells that fail at the coarse level are cut finer for the next level; the
        fine points of cells that fail at every level get the exact test, walking in the path's direction (the
        first colliding one is the seed). Same verdict on the fine grid as ``check_edge`` at ``certify_step``
        would give when the edge is valid there; an edge free on the grid whose padded cells all fail costs at
        most one padded test per cell more.
        """
        g = self._g
        N = self.nfine(e)
        if N <= 1:
            g.estep[e] = 0.0
            g.estate[e] = VALID
            return True, None, False
        mask = g.verified(e, N)
        a, b = g.Q[g.ea[e]], g.Q[g.eb[e]]
        D = b - a
        todo = np.nonzero(~mask[1:N])[0] + 1
        r0 = r1 = todo  # runs [r0, r1] of unverified points
        if todo.size:
            cut = np.nonzero(np.diff(todo) > 1)[0]
            r0 = todo[np.concatenate(([0], cut + 1))]
            r1 = todo[np.concatenate((cut, [todo.size - 1]))]
        for level in range(len(sw.half_widths)):
            if not r0.size:
                break
            if ptc.eval():
                return True, None, True
            m = int(2 * N * sw.max_half_width(level, D))  # fine intervals per cell: half-width m / (2N)
            if m < 2:
                break  # a cell of at most 2 points: the exact test costs no more
            # cells [c0, c1] of m + 1 points tiling each run
            count = (r1 - r0) // (m + 1) + 1
            first = np.cumsum(count) - count
            c0 = np.repeat(r0, count) + (m + 1) * (np.arange(count.sum()) - np.repeat(first, count))
            c1 = np.minimum(c0 + m, np.repeat(r1, count))
            free = sw.free(level, a + ((c0 + c1) / (2 * N))[:, None] * D, D)
            mask |= cover(c0[free], c1[free], N + 1)
            r0, r1 = c0[~free], c1[~free]
        if r0.size:
            idx = np.nonzero(cover(r0, r1, N + 1) & ~mask)[0]
            if not forward:
                idx = idx[::-1]
            walked = self._walk(a, D, N, idx, mask, ptc)
            if walked is not None:
                return walked
        g.estep[e] = min(float(g.estep[e]), float(g.elen[e]) / N)
        g.estate[e] = VALID
        return True, None, False

    def _path_certified(self, path: list[int]) -> bool:
        g = self._g
        if not all(g.alive[v] for v in path):
            return False
        for u, v in zip(path[:-1], path[1:], strict=True):
            e = g.edge_id(u, v)
            if e < 0 or g.estate[e] != VALID:
                return False
            if self._validity.exact and not g.eexact[e] and self.options.final_min_step_check:
                return False
        return True


__all__ = ["Certification"]
