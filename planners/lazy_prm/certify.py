"""Certifying the accepted path at ``certify_step``: exact segment tests (point2d); a continuous certificate of each
edge where the checker gives one (``SegmentCertifier``: the sphere stage's padded cells, then coal with padded
margins); padded-clearance interval tests (``robot.checking.swept``) where the checker has them; else every fine
point."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from servoplan.planners.events import VALID
from servoplan.planners.lazy_prm import kernels
from servoplan.planners.lazy_prm.edges import EdgeChecking
from servoplan.planners.lazy_prm.graph import cover
from servoplan.planners.ompl_bridge import StopCondition
from servoplan.robot.checking.protocol import IntervalCertifier

#: a continuous certificate halves a cell that its padded tests leave open down to ``certify_step`` / this: a contact
#: closer than the padding of such a cell (~1e-4 rad of motion) is not proven free, and its edge fails
CONTINUOUS_MIN_SPLIT = 16
#: a continuous certificate starts from cells this many times ``certify_step`` wide (halved where their tests fail)
CONTINUOUS_START = 8
#: points per batch call of the final check (``Certification._certify_points``): a long path's points in a few calls,
#: and an early stop after the call that finds a collision
CERT_CHUNK = 512
#: the first batch call of the final check has this many points, each next one twice as many (up to ``CERT_CHUNK``): a
#: path that fails its final check, often near its start, wastes few checks
CERT_FIRST = 8


def continuous_cells(step: float) -> tuple[float, float, float]:
    """The cell half-widths (rad, max-norm) of a continuous certificate at certification step ``step``: the first
    cells', the smallest's, and the widest that coal tests (``SegmentCertifier.certify_segment``'s arguments)."""
    fine = 0.5 * step
    return fine * CONTINUOUS_START, fine / CONTINUOUS_MIN_SPLIT, fine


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
        failed, stopped = self._certify_sampled([(e, forward)], ptc)
        if stopped:
            return True, None, True
        return (False, failed[0][1], False) if failed else (True, None, False)

    def certify_edges(self, todo: list[tuple[int, bool]],
                      ptc: StopCondition) -> tuple[list[tuple[int, np.ndarray | None]], bool]:
        """Verify the sampled edges ``todo`` ((edge, walked from its first end), a path's edges in order) at
        ``certify_step``; returns (failed edges with their first colliding point walking in the path's direction,
        interrupted). Exact segment tests (point2d) go through ``certify_edge``.

        An edge whose cells a padded interval test would clear for less than its points cost (``swept_worth``:
        cells of at least the certifier's ``min_points``)
        is certified by ``_certify_swept``; the fine points of all the others are checked together, in batch
        calls of ``CERT_FIRST`` points, then twice as many each time up to ``CERT_CHUNK``, in the path's order
        (``_certify_points``). Either way the verdict is
        the one of every point of the ``certify_step`` grid; the batch stops after the call that finds the first
        collision, and every edge found colliding there is reported.
        """
        if self._validity.exact:
            for e, forward in todo:
                ok, hit, stopped = self.certify_edge(e, forward, ptc)
                if stopped:
                    return [], True
                if not ok:
                    return [(e, hit)], False
            return [], False
        return self._certify_sampled(todo, ptc)

    def _certify_sampled(self, todo: list[tuple[int, bool]],
                         ptc: StopCondition) -> tuple[list[tuple[int, np.ndarray | None]], bool]:
        """``certify_edges`` for a sampled checker: padded tests where worth it, the other edges' points batched."""
        g = self._g
        todo = [(e, fw) for e, fw in todo if not g.eexact[e] and g.estate[e] != VALID]
        proof = self.continuous_proof()
        if proof is not None:
            return self._certify_continuous(todo, ptc, proof)
        sw = self._swept() if self.options.swept_certify else None
        points = []
        for e, forward in todo:
            if sw is not None and self.swept_worth(sw, e):
                if ptc.eval():
                    return [], True
                ok, hit, stopped = self._certify_swept(e, forward, ptc, sw)
                if stopped:
                    return [], True
                if not ok:
                    return [(e, hit)], False
            else:
                points.append((e, forward))
        return self._certify_points(points, ptc)

    def continuous_proof(self) -> Callable[[np.ndarray, np.ndarray, float, float, float], float | None] | None:
        """The checker's continuous segment certificate (``certify_segment``) when the final check uses it
        (``swept_certify`` on servoplan's max-norm spaces), else ``None``."""
        if not (self.options.swept_certify and self.step_norm == "max"):
            return None
        return self._validity.continuous()

    def _certify_continuous(self, todo: list[tuple[int, bool]], ptc: StopCondition,
                            proof: Callable[[np.ndarray, np.ndarray, float, float, float], float | None],
                            ) -> tuple[list[tuple[int, np.ndarray | None]], bool]:
        """Certify each edge of ``todo``, in order, continuously (the checker's ``certify_segment``): cells of
        max-norm width ``certify_step``, halved where their padded tests fail, down to ``certify_step`` /
        ``CONTINUOUS_MIN_SPLIT``. The first edge that fails is returned with the configuration where it collides or
        where no proof reached (its seed); a proven edge is valid, every configuration on it free."""
        g = self._g
        half, least, fine = continuous_cells(self.options.certify_step)
        for e, forward in todo:
            if ptc.eval():
                return [], True
            a, b = (int(g.ea[e]), int(g.eb[e])) if forward else (int(g.eb[e]), int(g.ea[e]))
            qa, qb = g.Q[a], g.Q[b]
            t = proof(qa, qb, half, least, fine)
            if t is not None:
                return [(e, qa + t * (qb - qa))], False
            g.estep[e] = min(float(g.estep[e]), float(g.elen[e]) / self.nfine(e))
            g.estate[e] = VALID
        return [], False

    def swept_worth(self, sw: IntervalCertifier, e: int, level: int = 0) -> bool:
        """Whether a padded test at ``level`` on edge ``e`` clears a cell of at least ``sw.min_points`` fine points
        (cheaper than checking them)."""
        g = self._g
        N = self.nfine(e)
        m = int(2 * N * sw.max_half_width(level, g.Q[g.eb[e]] - g.Q[g.ea[e]]))
        return m + 1 >= sw.min_points

    def _certify_points(self, todo: list[tuple[int, bool]],
                        ptc: StopCondition) -> tuple[list[tuple[int, np.ndarray | None]], bool]:
        """Every unverified ``certify_step`` point of the edges ``todo``, in the path's order, in batch calls of
        ``CERT_FIRST`` points doubling up to ``CERT_CHUNK``; an edge whose points all pass is valid (``estep`` its
        fine spacing). Stops after the call that finds a collision; returns (failed edges with their first
        colliding point, interrupted)."""
        if not todo:
            return [], False
        E = np.fromiter((e for e, _ in todo), dtype=np.int64, count=len(todo))
        F = np.fromiter((fw for _, fw in todo), dtype=bool, count=len(todo))
        pts = self.level_points(E, F, self.options.certify_step)
        n = pts.P.shape[0]
        ok = np.ones(n, dtype=bool)
        done, size = 0, CERT_FIRST
        while done < n:
            if done and ptc.eval():
                self.mark_checked(pts, ok, done)
                return [], True
            hi = min(n, done + size)
            size = min(CERT_CHUNK, 2 * size)
            ok[done:hi] = self.points_valid_runs(pts.P[done:hi], pts.rep[done:hi])
            hit = not ok[done:hi].all()
            done = hi
            if hit:
                break
        return self.mark_checked(pts, ok, done), False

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
        cells = _CellsCompiled(k) if (k := kernels.compiled()) is not None else _CELLS_NUMPY
        r0, r1 = cells.unverified_runs(mask, N)  # runs [r0, r1] of unverified points
        for level in range(len(sw.half_widths)):
            if not r0.size:
                break
            if ptc.eval():
                return True, None, True
            m = int(2 * N * sw.max_half_width(level, D))  # fine intervals per cell: half-width m / (2N)
            if m + 1 < sw.min_points:
                break  # the cell's points cost no more than a padded test
            c0, c1 = cells.tile_cells(r0, r1, m)  # cells [c0, c1] of m + 1 points tiling each run
            free = sw.free(level, a + ((c0 + c1) / (2 * N))[:, None] * D, D)
            r0, r1 = cells.mark_cells(mask, c0, c1, free)
        if r0.size:
            idx = cells.cell_points(mask, r0, r1, forward)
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


class _CellsNumpy:
    """The cell steps of ``Certification._certify_swept`` in numpy (the kernels not loaded): the same results as
    ``kernels.unverified_runs``, ``tile_cells``, ``mark_cells`` and ``cell_points``."""

    @staticmethod
    def unverified_runs(mask: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
        todo = np.nonzero(~mask[1:N])[0] + 1
        if not todo.size:
            return todo, todo
        cut = np.nonzero(np.diff(todo) > 1)[0]
        return todo[np.concatenate(([0], cut + 1))], todo[np.concatenate((cut, [todo.size - 1]))]

    @staticmethod
    def tile_cells(r0: np.ndarray, r1: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
        count = (r1 - r0) // (m + 1) + 1
        first = np.cumsum(count) - count
        c0 = np.repeat(r0, count) + (m + 1) * (np.arange(count.sum()) - np.repeat(first, count))
        return c0, np.minimum(c0 + m, np.repeat(r1, count))

    @staticmethod
    def mark_cells(mask: np.ndarray, c0: np.ndarray, c1: np.ndarray,
                   free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mask |= cover(c0[free], c1[free], mask.size)
        return c0[~free], c1[~free]

    @staticmethod
    def cell_points(mask: np.ndarray, r0: np.ndarray, r1: np.ndarray, forward: bool) -> np.ndarray:
        idx = np.nonzero(cover(r0, r1, mask.size) & ~mask)[0]
        return idx if forward else idx[::-1]


_CELLS_NUMPY = _CellsNumpy()


class _CellsCompiled:
    """The cell steps through the compiled kernels (``kernels.compiled()``), with their argument types."""

    def __init__(self, k: Any) -> None:
        self._k = k

    def unverified_runs(self, mask: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
        return self._k.unverified_runs(mask, int(N))

    def tile_cells(self, r0: np.ndarray, r1: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
        return self._k.tile_cells(r0, r1, int(m))

    def mark_cells(self, mask: np.ndarray, c0: np.ndarray, c1: np.ndarray,
                   free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._k.mark_cells(mask, c0, c1, np.ascontiguousarray(free, dtype=np.bool_))

    def cell_points(self, mask: np.ndarray, r0: np.ndarray, r1: np.ndarray, forward: bool) -> np.ndarray:
        return self._k.cell_points(mask, r0, r1, bool(forward))


__all__ = ["CERT_CHUNK", "CERT_FIRST", "CONTINUOUS_MIN_SPLIT", "CONTINUOUS_START", "Certification", "continuous_cells"]
