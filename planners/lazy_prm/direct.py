"""The direct motion: a query whose straight motion from start to goal is free is answered with that one segment,
certified like every returned path, before any roadmap is built or searched (``LazyPRMOptions.direct``)."""

from __future__ import annotations

import numpy as np

from servoplan.planners.events import VALID
from servoplan.planners.lazy_prm.certify import Certification
from servoplan.planners.ompl_bridge import StopCondition

#: the direct motion's coarse levels before its certification, f_ss(0), ..., f_ss(DIRECT_LEVELS - 1): one batch rejects
#: a colliding direct motion cheaply (the certification that follows catches what its points step over)
DIRECT_LEVELS = 1
#: a direct motion checks a coarse level before its continuous certificate only when the level has at least this
#: many points (motions longer than twice f_ss(0)): a single coarse point caught 5 of 16 short colliding motions of the
#: compare bench's starts and costs a batch call on every free one, where most trivial queries are short (free direct
#: motions 14 % faster without it; short colliding ones 4-9 % slower in their direct stage, ~2 % in the query)
COARSE_MIN_POINTS = 2


class DirectMotion(Certification):
    """``LazyPRM``'s direct-motion step (a mixin over ``Certification``: the engine holds the state and provides
    ``query_nodes`` and ``remembered``)."""

    _exact_search: bool
    _solutions: dict[tuple[int, int], list[int]]

    def direct(self, q_s: np.ndarray, q_g: np.ndarray, ptc: StopCondition) -> tuple[list[int] | None, bool]:
        """Try the straight motion q_s -> q_g; returns (path [s, t] or ``None``, interrupted).

        The start and goal join the roadmap as nodes (a cold planner builds nothing else) and the segment as their
        edge. A sampled checker tests its coarse points first (level f_ss(0): a colliding direct motion costs a few
        checks and its first collision point becomes a seed; before a continuous certificate only when the level has
        ``COARSE_MIN_POINTS``), then certifies it exactly as
        ``_shorten_and_certify`` certifies a path (``certify_edge``: ``certify_step``, padded interval tests where
        the checker has them); an exact segment checker (point2d) tests it exactly, once. With
        ``final_min_step_check`` off the edge is verified down to ``min_step``, the resolution the planner's paths
        get then. A direct edge known to collide (removed on an earlier query) is not tried again.
        """
        o, g, st = self.options, self._g, self.stats
        # the nodes only, on a cold planner and on a warm roadmap alike: a free direct motion never needs the roadmap,
        # so new end nodes join it (``query_nodes``, or the cold roadmap's one connection pass) only when the query
        # goes on to the search
        s, t = self._end_nodes(q_s, q_g)
        memo = self.remembered(s, t)  # type: ignore[attr-defined]
        if memo is not None or s == t:
            return memo if memo is not None else [s, s], False
        e = g.edge_id(s, t)
        if e < 0:
            if g.keys.get(min(s, t) * (1 << 31) + max(s, t)) >= 0:
                return None, False  # removed: it collides
            e = int(g.add_edges(np.array([s]), np.array([t]))[0])
        forward = bool(g.ea[e] == s)
        st.extra["direct_tried"] = True
        if not self._validity.exact and g.estate[e] != VALID:
            levels = o.levels_upto(DIRECT_LEVELS - 1) if o.final_min_step_check else o.levels_upto(1 << 20)
            # a new edge that a continuous certificate proves next needs no verified-point marks (a certificate by
            # points reads them and skips what the coarse level verified): its coarse points go to the checker alone
            lean = o.final_min_step_check and g.voff[e] < 0 and self.continuous_proof() is not None
            for level in levels:
                if ptc.eval():
                    return None, True
                if lean:
                    hit = self._coarse_hit(e, forward, level)
                    failed = [] if hit is None else [(e, hit)]
                else:
                    failed = self.check_edges_batch([(e, forward)], level)
                if failed:
                    self._drop_edge(e, failed[0][1], st)
                    return None, False
        if o.final_min_step_check or self._validity.exact:
            ok, hit, stopped = self.certify_edge(e, forward, ptc)
            if stopped:
                return None, True
            if not ok:
                self._drop_edge(e, hit, st)
                return None, False
        elif not self._path_certified([s, t]):
            return None, False
        self._solutions[(s, t)] = [s, t]
        st.direct = True
        return [s, t], False

    def _coarse_hit(self, e: int, forward: bool, step: float) -> np.ndarray | None:
        """The points ``check_edges_batch`` checks on the new edge ``e`` at ``step`` (its level-k fine points, walked
        from its first end where ``forward``), in one batch call without the verified-point marks (the continuous
        certificate that follows marks the edge); the first colliding one, or ``None``. Fewer than
        ``COARSE_MIN_POINTS`` points are left to the certificate. An edge without interior fine points is valid
        (``level_spacing``)."""
        spacing = self.level_spacing(e, step)
        if spacing is None:
            return None
        N, _, k = spacing
        g = self._g
        idx = np.arange(k, N, k)
        if idx.size < COARSE_MIN_POINTS:
            return None
        if not forward:
            idx = idx[::-1]
        a = g.Q[g.ea[e]]
        P = a + (idx / N)[:, None] * (g.Q[g.eb[e]] - a)
        ok = self.points_valid_runs(P, np.zeros(idx.size, dtype=np.int64))
        return None if ok.all() else P[int(np.argmin(ok))].copy()

    def _end_nodes(self, q_s: np.ndarray, q_g: np.ndarray) -> tuple[int, int]:
        """The nodes of the query's (valid) start and goal, those the roadmap lacks added unconnected, together (a
        warm roadmap's ``query_nodes`` joins them later, ``RoadmapConnection.unjoined``); one node when they are
        equal."""
        g = self._g
        same = bool(np.array_equal(q_s, q_g))
        ids = [g.find(q_s), -1]
        ids[1] = ids[0] if same else g.find(q_g)
        missing = [i for i in ((0,) if same else (0, 1)) if ids[i] < 0]
        if missing:
            X = np.array([q_s, q_g], dtype=float)[missing]
            for i, v in zip(missing, g.add_nodes(X, VALID).tolist(), strict=True):
                ids[i] = v
                if g.sampled:
                    self.unjoined.add(v)  # type: ignore[attr-defined]
            if same:
                ids[1] = ids[0]
        g.node_state[ids] = VALID
        return ids[0], ids[1]


__all__ = ["COARSE_MIN_POINTS", "DIRECT_LEVELS", "DirectMotion"]
