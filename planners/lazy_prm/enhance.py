"""Node enhancement, when the search finds no path: uniform nodes, Gaussian nodes around collision seeds and
obstacle-vertex seeds, and the start's or goal's island expanded and re-joined."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from servoplan.planners.events import PlannerEvents
from servoplan.planners.lazy_prm import kernels
from servoplan.planners.lazy_prm.graph import Graph, sq_dists
from servoplan.planners.lazy_prm.options import LazyPRMOptions, LazyPRMStats

#: Gaussian nodes sampled around the island (the start's or goal's component when they differ), per enhancement
ENDPOINT_NODES = 16
#: island nodes expanded and re-joined per enhancement round (a random subset when the island is larger)
ISLAND_NODES = 32
#: collision seeds kept for the next enhancement (the most recent ones)
MAX_COLLISION_SEEDS = 64


class Enhancement:
    """``LazyPRM``'s node enhancement (a mixin: the planner holds the state named below)."""

    options: LazyPRMOptions
    stats: LazyPRMStats
    _g: Graph
    _rng: np.random.Generator
    _dim: int
    _w: np.ndarray
    _range: float
    _lower: np.ndarray
    _upper: np.ndarray
    _events: PlannerEvents
    _vertex_seeds: np.ndarray | Callable[[], np.ndarray] | None
    _collision_seeds: list[np.ndarray]
    seed_history: list[tuple[str, np.ndarray]]
    connect: Callable[[np.ndarray], None]  # ``RoadmapConnection.connect``

    def _vertex_seed_array(self) -> np.ndarray:
        vs = self._vertex_seeds
        if callable(vs):
            vs = np.asarray(vs(), dtype=float).reshape(-1, self._dim)
            self._vertex_seeds = vs
        if vs is None:
            return np.zeros((0, self._dim))
        return np.asarray(vs, dtype=float).reshape(-1, self._dim)

    def _reconnect(self, V: np.ndarray) -> None:
        """Edges from each node in ``V`` to its k nearest live nodes within ``range`` that it has never been joined
        to (looked for among its 4k nearest; all rows in one distance matrix)."""
        g, k = self._g, self.options.max_nearest_neighbors
        V = np.asarray(V, dtype=np.int64)
        n = g.n
        if V.size == 0 or n < 2:
            return
        Y = g.Q[:n] * self._w
        D = sq_dists(Y[V], Y)
        D[:, ~g.alive[:n]] = np.inf
        D[np.arange(V.size), V] = np.inf
        m = min(4 * k, n - 1)
        near = np.argpartition(D, m - 1, axis=1)[:, :m]
        dn = np.take_along_axis(D, near, axis=1)
        order = np.argsort(dn, axis=1)
        near, dn = np.take_along_axis(near, order, axis=1), np.take_along_axis(dn, order, axis=1)
        rows = np.repeat(V, near.shape[1])
        keys = np.minimum(rows, near.ravel()) * (1 << 31) + np.maximum(rows, near.ravel())
        fresh = (g.keys.get_many(keys) < 0).reshape(near.shape) & (dn <= self._range * self._range)
        fresh &= np.cumsum(fresh, axis=1) <= k
        if fresh.any():
            g.add_edges(rows[fresh.ravel()], near[fresh])

    def island(self, s: int, t: int) -> np.ndarray:
        """The nodes of the smaller of the start's and the goal's components of the live roadmap (none if joined):
        ``Graph.components_of`` (compiled, or in numpy up to 3 dimensions: no scipy import), else scipy's
        ``connected_components`` (arms without the compiled kernels)."""
        g = self._g
        if self._dim <= 3 or kernels.compiled() is not None:
            ms, mt = g.components_of(s, t)
            if ms[t]:
                return np.zeros(0, dtype=np.int64)
            return np.nonzero(ms if ms.sum() <= mt.sum() else mt)[0]
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        live = np.nonzero(g.ealive[: g.ne])[0]
        adj = coo_matrix((np.ones(live.size), (g.ea[live], g.eb[live])), shape=(g.n, g.n))
        lab = connected_components(adj, directed=False)[1]
        if lab[s] == lab[t]:
            return np.zeros(0, dtype=np.int64)
        ms, mt = lab == lab[s], lab == lab[t]
        return np.nonzero(ms if ms.sum() <= mt.sum() else mt)[0]

    def enhance(self, endpoints: tuple[int, ...] = ()) -> None:
        """Node enhancement: uniform nodes + Gaussian nodes around collision seeds and obstacle-vertex seeds.

        With ``endpoints = (s, t)`` (the search found no path: their components differ) the smaller of the two
        components (the *island*, e.g. a goal inside a cage or a grasp pose whose every edge collided) is expanded
        too: Gaussian nodes around up to ``ISLAND_NODES`` of its nodes, and up to ``ISLAND_NODES`` of them joined
        to their nearest nodes they have never been joined to. Otherwise new nodes only join their own k nearest
        and the roadmap grows everywhere but across the island's border.

        Bookkeeping in ``stats.extra``: ``enhancement_nodes`` (nodes added per kind: endpoint, uniform, collision,
        vertex) and ``enhancement_seeds`` (seed centres used per kind: collision, vertex), summed over the query.
        """
        o, rng = self.options, self._rng
        sigma = o.seed_spread * (self._upper - self._lower)
        batches: list[tuple[str, np.ndarray]] = []
        n_history = len(self.seed_history)
        island = self.island(*endpoints) if len(endpoints) == 2 else np.zeros(0, dtype=np.int64)
        if island.size > ISLAND_NODES:
            island = rng.choice(island, ISLAND_NODES, replace=False)
        if island.size:
            X = np.repeat(self._g.Q[island], max(1, ENDPOINT_NODES // island.size), axis=0)
            batches.append(("endpoint", X + rng.normal(0.0, 1.0, X.shape) * sigma))
        if o.enhance_uniform:
            batches.append(("uniform", rng.uniform(self._lower, self._upper, size=(o.enhance_uniform, self._dim))))
        if o.collision_seeds and o.nodes_per_seed and self._collision_seeds:
            S = np.array(self._collision_seeds[-MAX_COLLISION_SEEDS:])
            self.seed_history.append(("collision", S.copy()))
            X = np.repeat(S, o.nodes_per_seed, axis=0)
            batches.append(("collision", X + rng.normal(0.0, 1.0, X.shape) * sigma))
            self._collision_seeds = []
        if o.vertex_seeds and o.nodes_per_vertex and o.max_vertex_seeds:
            V = self._vertex_seed_array()
            if V.shape[0] > o.max_vertex_seeds:
                V = V[rng.choice(V.shape[0], o.max_vertex_seeds, replace=False)]
            if V.shape[0]:
                self.seed_history.append(("vertex", V.copy()))
                X = np.repeat(V, o.nodes_per_vertex, axis=0)
                batches.append(("vertex", X + rng.normal(0.0, 1.0, X.shape) * sigma))
        added = self.stats.extra.setdefault("enhancement_nodes", {})
        for kind, X in batches:
            X = np.clip(X, self._lower, self._upper)
            self._g.add_nodes(X)
            self._events.seeds(X.copy(), kind)
            added[kind] = added.get(kind, 0) + int(X.shape[0])
        seeds = self.stats.extra.setdefault("enhancement_seeds", {})
        for kind, S in self.seed_history[n_history:]:
            seeds[kind] = seeds.get(kind, 0) + int(S.shape[0])
        if batches:
            total = sum(X.shape[0] for _, X in batches)
            self.connect(np.arange(self._g.n - total, self._g.n))
        self._reconnect(island)
        self.stats.enhancements += 1


__all__ = ["ENDPOINT_NODES", "ISLAND_NODES", "MAX_COLLISION_SEEDS", "Enhancement"]
