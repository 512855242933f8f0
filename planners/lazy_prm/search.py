"""The graph search over the live lazy roadmap: scipy's compiled Dijkstra or A* with an admissible joint-space
heuristic (``LazyPRMOptions.search``; ``auto``, the default, picks A* in up to ``ASTAR_MAX_DIM`` dimensions and
Dijkstra above).

Both return a shortest path under the edge costs, the metric length ``|w * (q_b - q_a)|_2`` of each edge
(``heuristic``: Euclidean, or weighted by ``joint_weights``). A*'s heuristic is the same metric from a node to the
goal, ``h(v) = |w * (q_t - q_v)|_2``: by the triangle inequality of a norm it never exceeds the cost of any roadmap
path from v to t (each edge costs the norm of its own displacement), and it is consistent
(``h(u) <= c(u, v) + h(v)``), so A* with a closed set returns an optimal path. Measured against each other on the
compare bench's problems in ``docs/benchmarks/search.md``: both read the roadmap's CSR cost matrix kept across
searches; Dijkstra settles every reachable node in compiled code, A* far fewer (compiled, ``kernels.astar_run``,
when the kernels are loaded, else in a Python loop, ``astar_reference``: the same nodes in the same order). In 2-D and
3-D the Euclidean heuristic is tight and A* settles a handful of nodes, so it is faster there and needs no scipy
(importing ``scipy.sparse.csgraph`` costs ~0.25 s, more than a whole 2-D query); on arm roadmaps Dijkstra is faster.

The lazy loop searches one roadmap many times, each time with what its last candidate found colliding removed.
From the second search on a roadmap (same goal, no edge added), the planner's A* reads a kept heuristic,
``max(cost to t, metric)`` (``GraphSearch.goal_heuristic``): removals only make costs to t grow, so the measured
costs stay consistent lower bounds and the paths stay optimal, while A* settles far fewer nodes. The costs are
measured again after an edge is added, or once the searches since have settled as many nodes as the roadmap has.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from servoplan.planners.lazy_prm import kernels
from servoplan.planners.lazy_prm.graph import Graph
from servoplan.planners.lazy_prm.options import LazyPRMOptions, LazyPRMStats
from servoplan.planners.ompl_bridge import StopCondition

#: the Python A* (``astar_reference``) polls the stop condition once per this many settled nodes
POLL_EVERY = 512
#: the compiled A* returns to poll the stop condition once per this many settled nodes (~1 ms of work)
POLL_EVERY_COMPILED = 1 << 15
#: ``search = "auto"``: A* in spaces of at most this many dimensions, scipy's Dijkstra above unless A* is compiled
ASTAR_MAX_DIM = 3


def resolve_search(search: str, dim: int) -> str:
    """The search ``search`` names in a space of ``dim`` dimensions: ``dijkstra`` or ``astar``. ``auto``: A* up to
    ``ASTAR_MAX_DIM`` dimensions, and above when the compiled kernels are loaded (measured on the compare bench's
    cold HP20D and UR5 problems: 0.89x and 0.93x the time with scipy's Dijkstra); Dijkstra above otherwise (the
    Python A* loses there)."""
    if search == "auto":
        return "astar" if dim <= ASTAR_MAX_DIM or kernels.compiled() is not None else "dijkstra"
    return search


@dataclass
class SearchResult:
    """One search: the path (node ids, s to t) or ``None``, every node's cost from s as far as the search knows it
    (``inf`` where it did not reach), the nodes it settled, and whether the stop condition interrupted it."""

    path: list[int] | None
    dist: np.ndarray
    expanded: int
    interrupted: bool = False


def _walk_back(pred: list[int] | np.ndarray, s: int, t: int) -> list[int]:
    path = [t]
    while path[-1] != s:
        path.append(int(pred[path[-1]]))
    return path[::-1]


def dijkstra(g: Graph, s: int, t: int) -> SearchResult:
    """Shortest path s -> t by scipy's compiled Dijkstra on the roadmap's CSR cost matrix (``Graph.sparse``: kept
    across searches; a removal only sets the edge's two entries to ``inf``). It settles every node reachable from s
    (scipy has no target to stop at), in ~30-60 us on an arm's roadmap."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra as sp_dijkstra

    dist, pred = sp_dijkstra(g.sparse(csr_matrix), directed=True, indices=s, return_predecessors=True)
    dist = dist[: g.n]  # (the matrix has spare rows for new nodes)
    expanded = int(np.count_nonzero(np.isfinite(dist)))
    if s != t and pred[t] < 0:
        return SearchResult(None, dist, expanded)
    return SearchResult(_walk_back(pred, s, t), dist, expanded)


def _search_arrays(entries: int, n: int, source: int) -> tuple[np.ndarray, ...]:
    """The compiled search's arrays: costs (``source`` at 0), parents, closed set, and a heap of ``entries + 1``
    slots (every push follows a relaxation of one matrix entry, or is the source's) holding the source."""
    best = np.full(n, np.inf)
    best[source] = 0.0
    cap = entries + 1
    hf, hg, hn = np.empty(cap), np.empty(cap), np.empty(cap, dtype=np.int64)
    hg[0], hn[0] = 0.0, source
    return best, np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=np.bool_), hf, hg, hn


def astar(g: Graph, s: int, t: int, stop: StopCondition | None = None,
          poll_every: int = POLL_EVERY_COMPILED, H: np.ndarray | None = None) -> SearchResult:
    """Shortest path s -> t by A* over the live roadmap, heuristic = metric distance to t (admissible and
    consistent: see the module's docstring); it stops when t is settled. It reads the same kept CSR cost matrix as
    ``dijkstra`` (removed edges and free slots cost ``inf`` and are never relaxed; plain numpy arrays, no scipy)
    in compiled code (``kernels.astar_run``: one call per search on a small roadmap, where the Python loop of
    ``astar_reference`` cost ~0.1 ms a search); ``stop`` is polled every ``poll_every`` settled nodes.
    Same nodes settled in the same order, same path and costs as ``astar_reference``, which runs instead when the
    kernels are not loaded (``kernels.compiled``).

    ``H`` (at least n,), when given, replaces the metric heuristic: it must be consistent on the live roadmap
    (``goal_heuristic``'s is)."""
    k = kernels.compiled()
    if k is None:
        return astar_reference(g, s, t, stop, H)
    M = g.csr()
    n = g.n
    best, parent, closed, hf, hg, hn = _search_arrays(M.data.size, n, s)
    if H is None:
        state = np.array([1, 0, 0], dtype=np.int64)
        H = np.empty(n)
    elif not math.isfinite(H[s]):  # a lower bound of inf: t is out of reach
        return SearchResult(None, best, 0)
    else:
        state = np.array([1, 0, 1], dtype=np.int64)  # heuristic given: astar_run does not compute it
        hf[0] = H[s]
    while True:
        code = k.astar_run(M.indptr, M.indices, M.data, g.Q, g.w, t, H, best, parent, closed, hf, hg, hn, state,
                           int(poll_every))
        if code != kernels.PAUSED:
            break
        if stop is not None and stop.eval():
            return SearchResult(None, best, int(state[1]), interrupted=True)
    if code == kernels.FOUND:
        return SearchResult(k.walk_back(parent, s, t).tolist(), best, int(state[1]))
    return SearchResult(None, best, int(state[1]))


def astar_reference(g: Graph, s: int, t: int, stop: StopCondition | None = None,
                    H: np.ndarray | None = None) -> SearchResult:
    """``astar`` in Python (``heapq`` of (f, g, node) tuples over the CSR matrix as lists): the reference the
    compiled search is tested against. ``stop`` is polled every ``POLL_EVERY`` settled nodes; ``H`` as in
    ``astar``."""
    M = g.csr()
    n = g.n
    indptr, indices, data = M.lists()
    if H is not None and not math.isfinite(H[s]):
        dist = np.full(n, np.inf)
        dist[s] = 0.0
        return SearchResult(None, dist, 0)
    H = (g.metric(g.Q[:n], g.Q[t]) if H is None else H[:n]).tolist()
    best = [math.inf] * n
    parent = [-1] * n
    closed = [False] * n
    best[s] = 0.0
    heap = [(H[s], 0.0, s)]
    pop, push = heapq.heappop, heapq.heappush
    expanded = 0
    while heap:
        _, gu, u = pop(heap)
        if closed[u]:
            continue
        if u == t:
            return SearchResult(_walk_back(parent, s, t), np.array(best), expanded)
        closed[u] = True
        expanded += 1
        if not expanded % POLL_EVERY and stop is not None and stop.eval():
            return SearchResult(None, np.array(best), expanded, interrupted=True)
        for j in range(indptr[u], indptr[u + 1]):
            c = indices[j]
            d = gu + data[j]
            if d < best[c] and not closed[c]:
                best[c] = d
                parent[c] = u
                push(heap, (d + H[c], d, c))
    return SearchResult(None, np.array(best), expanded)


def goal_distances(g: Graph, t: int, stop: StopCondition | None = None,
                   poll_every: int = POLL_EVERY_COMPILED) -> np.ndarray | None:
    """Every node's cost to ``t`` on the live roadmap, (n,) (``inf`` where ``t`` is out of reach): one Dijkstra from
    ``t`` (the cost matrix is symmetric), compiled (``kernels.astar_run`` with a zero heuristic and no target);
    ``None`` when the kernels are not loaded or ``stop`` fired."""
    k = kernels.compiled()
    if k is None:
        return None
    M = g.csr()
    n = g.n
    best, parent, closed, hf, hg, hn = _search_arrays(M.data.size, n, t)
    hf[0] = 0.0
    state = np.array([1, 0, 1], dtype=np.int64)
    H = np.zeros(n)
    while k.astar_run(M.indptr, M.indices, M.data, g.Q, g.w, -1, H, best, parent, closed, hf, hg, hn, state,
                      int(poll_every)) == kernels.PAUSED:
        if stop is not None and stop.eval():
            return None
    return best


def path_cost(g: Graph, path: list[int]) -> float:
    """Sum of the edge costs along ``path`` (node ids joined by roadmap edges)."""
    P = np.asarray(path, dtype=np.int64)
    return float(np.sum(g.metric(g.Q[P[:-1]], g.Q[P[1:]]))) if P.size > 1 else 0.0


class GraphSearch:
    """``LazyPRM``'s search step (a mixin: the planner holds the state named below)."""

    options: LazyPRMOptions
    stats: LazyPRMStats
    _g: Graph
    last_dist: np.ndarray | None
    _goal_h: tuple[Graph, tuple[int, int, int], np.ndarray] | None
    _goal_seen: tuple[Graph, tuple[int, int, int]] | None
    _goal_work: int

    def search(self, s: int, t: int, ptc: StopCondition) -> tuple[list[int] | None, bool]:
        """Shortest path s -> t on the live roadmap with the configured search; (path, interrupted). Keeps every
        node's cost from s for ``near_unchecked`` and counts the settled nodes in ``stats.extra``."""
        g = self._g
        if resolve_search(self.options.search, g.dim) == "astar":
            res = astar(g, s, t, ptc, H=self.goal_heuristic(t, ptc))
            self._goal_work += res.expanded
        else:
            res = dijkstra(g, s, t)
        self.last_dist = res.dist
        extra = self.stats.extra
        extra["searches"] = extra.get("searches", 0) + 1
        extra["expanded_nodes"] = extra.get("expanded_nodes", 0) + res.expanded
        return res.path, res.interrupted


    def goal_heuristic(self, t: int, ptc: StopCondition) -> np.ndarray | None:
        """A* heuristic towards ``t`` kept across the searches of a lazy loop, or ``None`` (the metric one).

        The lazy loop searches the same roadmap again and again, each time with the edges and nodes its last
        candidate found colliding removed: a ``cage`` problem runs thousands of searches on ~4 000 nodes, each
        settling most of them under the metric heuristic. So from the second search on a roadmap (same goal, no
        edge added since), the heuristic is ``max(cost to t, metric)``, the cost to t taken by one Dijkstra from t
        (``goal_distances``). A removal only makes costs to t grow, so that cost stays a lower bound, consistent
        along every live edge (an edge of the roadmap it was measured on), and A* stays optimal while it walks
        nearly straight down the path. An added edge can shorten costs: the next search measures them again."""
        g = self._g
        key = (t, g.ne, g.n)
        cached = self._goal_h
        if cached is not None and cached[0] is g and cached[1] == key and self._goal_work < g.n:
            return cached[2]
        seen = self._goal_seen
        if seen is None or seen[0] is not g or seen[1] != key:  # the first search on it: may be all it needs
            self._goal_seen = (g, key)
            return None
        togo = goal_distances(g, t, ptc)
        if togo is None:
            return None
        H = np.maximum(togo, g.metric(g.Q[: g.n], g.Q[t]))
        self._goal_h = (g, key, H)
        self._goal_work = 0
        return H

    def path_edges(self, path: list[int]) -> list[tuple[int, bool]]:
        """(edge id, walked from its first end) of each step of a path over live roadmap edges."""
        E, F = self.path_edge_arrays(path)
        return list(zip(E.tolist(), F.tolist(), strict=True))

    def path_edge_arrays(self, path: list[int] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``path_edges`` as arrays (edge ids, walked from their first end): the live edges found in the search
        matrix's rows (compiled, ``kernels.path_edge_ids``, when loaded), else by their keys (a removed edge keeps its
        key)."""
        g = self._g
        P = np.ascontiguousarray(path, dtype=np.int64)
        U, V = P[:-1], P[1:]
        k = kernels.compiled()
        E = None
        if k is not None:
            M = g.csr()
            E = k.path_edge_ids(P, M.indptr, M.indices, M.data, M.eid)
        if E is None or (E.size and E.min() < 0):
            E = g.keys.get_many(np.minimum(U, V) * (1 << 31) + np.maximum(U, V))
        if E.size and E.min() < 0:  # an id of -1 would index the last edge: never verify a path through it
            raise RuntimeError(f"path step {int(np.argmin(E))} is not a roadmap edge (search structures out of date)")
        return E, g.ea[E] == U


__all__ = ["ASTAR_MAX_DIM", "POLL_EVERY", "POLL_EVERY_COMPILED", "GraphSearch", "SearchResult", "astar",
           "astar_reference", "dijkstra", "goal_distances", "path_cost", "resolve_search"]
