"""Building the lazy roadmap: connecting new nodes to their k nearest within ``range``, and the query's start and goal
nodes. No collision checks (the roadmap is lazy)."""

from __future__ import annotations

import numpy as np

from servoplan.planners.events import UNCHECKED, VALID
from servoplan.planners.lazy_prm import kernels
from servoplan.planners.lazy_prm.graph import Graph, sq_dists
from servoplan.planners.lazy_prm.options import LazyPRMOptions

#: approximation of the k-d tree's k-NN queries: each neighbour found is within (1 + eps) of the true k-th nearest
#: distance (~98 % of the exact neighbours on a 500-node 6-D roadmap, at a third of the query time); a PRM's
#: connection rule needs near neighbours, not exactly the nearest
KNN_EPS = 0.5
#: batches of more new nodes than this find their neighbours with a k-d tree (fewer: one distance matrix)
KDTREE_MIN = 32
#: ... unless the distances are this few (new nodes x live nodes x dimensions): a 2-D roadmap of a few hundred nodes
#: is connected by computing them all (``kernels.knn_rows``, or one distance matrix) faster than a k-d tree is built,
#: and without importing scipy (~0.1 s)
MATRIX_MAX = 250_000


class RoadmapConnection:
    """``LazyPRM``'s roadmap construction (a mixin: the planner holds the state named below)."""

    options: LazyPRMOptions
    _g: Graph
    _w: np.ndarray
    _range: float
    _lower: np.ndarray
    _upper: np.ndarray

    def connect(self, new: np.ndarray) -> None:
        """Edges from each node in ``new`` to its k nearest live nodes within ``range`` (no checks)."""
        g = self._g
        n = g.n
        k = self.options.max_nearest_neighbors
        if n < 2 or new.size == 0:
            return
        Y = g.Q[:n] * self._w
        dead = ~g.alive[:n]
        r2 = self._range * self._range
        kk = min(k, n - 1)
        if new.size > KDTREE_MIN and new.size * n * g.dim > MATRIX_MAX:
            from scipy.spatial import cKDTree

            live = np.nonzero(~dead)[0]
            kq = min(kk + 1, live.size)
            dist, nn = cKDTree(Y[live]).query(Y[new], k=kq, distance_upper_bound=self._range, eps=KNN_EPS)
            dist, nn = dist.reshape(new.size, kq), nn.reshape(new.size, kq)
            ok = np.isfinite(dist)
            nn = np.where(ok, live[np.minimum(nn, live.size - 1)], -1)
            ok &= nn != new[:, None]
            # keep the k nearest other nodes per row (the row's own node is among the kq found)
            ok &= np.cumsum(ok, axis=1) <= kk
            A, B = np.repeat(new, kq)[ok.ravel()], nn.ravel()[ok.ravel()]
        elif (kern := kernels.compiled()) is not None:  # a few nodes or a small roadmap: every distance, compiled
            g.add_keys(kern.knn_keys(Y, np.ascontiguousarray(new, dtype=np.int64), dead, kk, r2))
            return
        else:  # the same with one distance matrix (the kernels not loaded)
            D = sq_dists(Y[new], Y)
            D[np.arange(new.size), new] = np.inf
            if dead.any():
                D[:, dead] = np.inf
            nn = np.argpartition(D, kk - 1, axis=1)[:, :kk] if kk < n else np.argsort(D, axis=1)[:, :kk]
            ok = np.take_along_axis(D, nn, axis=1) <= r2
            A, B = np.repeat(new, kk)[ok.ravel()], nn.ravel()[ok.ravel()]
        if A.size:
            g.add_edges(A, B)

    def _add_nodes(self, X: np.ndarray, state: int = UNCHECKED) -> np.ndarray:
        X = np.clip(X, self._lower, self._upper)
        idx = self._g.add_nodes(X, state)
        self.connect(idx)
        return idx

    #: nodes added to a built roadmap without their connections (a direct motion's ends), joined by ``query_nodes``
    unjoined: set[int]

    def query_nodes(self, qs: list[np.ndarray]) -> list[int]:
        """Roadmap nodes of the query's (valid) configurations: found, or added together (one ``connect``); found
        ones still ``unjoined`` (added by the direct motion) are connected in the same pass."""
        g = self._g
        ids = [g.find(q) for q in qs]
        for v in ids:
            if v >= 0:
                g.node_state[v] = VALID
        join = sorted({v for v in ids if v in self.unjoined})
        if join:
            self.unjoined.difference_update(join)
            self.connect(np.array(join, dtype=np.int64))
        slot: dict[bytes, int] = {}  # start == goal: one node
        for i, v in enumerate(ids):
            if v < 0:
                slot.setdefault(np.asarray(qs[i]).tobytes(), i)
        if slot:
            added = self._add_nodes(np.array([qs[i] for i in slot.values()]), VALID).tolist()
            node = dict(zip(slot, added, strict=True))
            ids = [v if v >= 0 else node[np.asarray(q).tobytes()] for v, q in zip(ids, qs, strict=True)]
        return ids


__all__ = ["KDTREE_MIN", "KNN_EPS", "MATRIX_MAX", "RoadmapConnection"]
