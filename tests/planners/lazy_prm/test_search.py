"""The graph searches over a lazy roadmap: A* (metric heuristic) and scipy's Dijkstra return paths of equal cost on
random lazy graphs (random nodes, k-nearest edges, random removals as the checks make them), and A*'s heuristic
never exceeds the true remaining cost."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import dijkstra as sp_dijkstra

from servoplan.planners.lazy_prm import kernels
from servoplan.planners.lazy_prm.graph import Graph, sq_dists
from servoplan.planners.lazy_prm.options import LazyPRMOptions, LazyPRMStats
from servoplan.planners.lazy_prm.search import (
    POLL_EVERY,
    GraphSearch,
    astar,
    astar_reference,
    dijkstra,
    goal_distances,
    path_cost,
)

kernels.load()  # ``astar`` compiled (``astar_reference`` is what it falls back to)


def lazy_graph(rng: np.random.Generator, n: int, dim: int, k: int, weights: np.ndarray, drop: float) -> Graph:
    """A roadmap as the planner builds one: n uniform nodes, each joined to its k nearest (weighted metric), then a
    fraction ``drop`` of the edges and a few nodes removed (as colliding)."""
    g = Graph(dim, weights)
    g.add_nodes(rng.uniform(-math.pi, math.pi, size=(n, dim)))
    Y = g.Q[:n] * weights
    D = sq_dists(Y, Y)
    np.fill_diagonal(D, np.inf)
    k = min(k, n - 1)
    nn = np.argsort(D, axis=1)[:, :k]
    g.add_edges(np.repeat(np.arange(n), k), nn.ravel())
    g.remove_edges(np.nonzero(rng.random(g.ne) < drop)[0])
    g.remove_nodes(rng.choice(np.arange(2, n), size=n // 20, replace=False).tolist())
    return g


def edge_path_cost(g: Graph, path: list[int]) -> float:
    """The path's cost as the search sees it: the stored edge costs of live edges."""
    total = 0.0
    for u, v in zip(path[:-1], path[1:], strict=True):
        e = g.edge_id(u, v)
        assert e >= 0, f"{u}-{v} is not a live edge"
        total += float(g.ecost[e])
    return total


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(10, 200), dim=st.sampled_from([2, 6]), k=st.integers(2, 12),
       drop=st.floats(0.0, 0.6), weighted=st.booleans())
def test_astar_and_dijkstra_return_equal_cost_paths(seed, n, dim, k, drop, weighted):
    rng = np.random.default_rng(seed)
    w = np.arange(dim, 0, -1, dtype=float) / dim if weighted else np.ones(dim)
    g = lazy_graph(rng, n, dim, k, w, drop)
    for _ in range(3):
        s, t = (int(x) for x in rng.choice(np.nonzero(g.alive[: g.n])[0], 2, replace=False))
        a, d = astar(g, s, t), dijkstra(g, s, t)
        assert (a.path is None) == (d.path is None)
        if d.path is None:
            assert not np.isfinite(d.dist[t])
            continue
        for p in (a.path, d.path):
            assert p[0] == s and p[-1] == t
        assert edge_path_cost(g, a.path) == pytest.approx(edge_path_cost(g, d.path), rel=1e-12)
        assert edge_path_cost(g, d.path) == pytest.approx(d.dist[t], rel=1e-12)
        assert path_cost(g, a.path) == pytest.approx(edge_path_cost(g, a.path), rel=1e-12)
        assert a.expanded <= d.expanded  # A* stops at t; scipy settles every reachable node


@pytest.mark.parametrize("seed", range(5))
def test_the_heuristic_never_exceeds_the_true_remaining_cost(seed):
    """h(v) = |w (q_t - q_v)|_2 against the exact cost-to-go d(v, t) on the live roadmap (one Dijkstra from t): the
    heuristic is admissible, and consistent along every live edge."""
    rng = np.random.default_rng(seed)
    w = np.array([1.0, 0.8, 0.6, 0.4, 0.3, 0.1])
    g = lazy_graph(rng, 150, 6, 8, w, 0.3)
    t = 1
    from scipy.sparse import csr_matrix

    togo = sp_dijkstra(g.sparse(csr_matrix), directed=True, indices=t)[: g.n]
    h = g.metric(g.Q[: g.n], g.Q[t])
    reach = np.isfinite(togo)
    assert reach.sum() > 50
    assert np.all(h[reach] <= togo[reach] * (1 + 1e-12))
    live = np.nonzero(g.ealive[: g.ne])[0]
    a, b = g.ea[live], g.eb[live]
    assert np.all(h[a] <= g.ecost[live] + h[b] + 1e-12) and np.all(h[b] <= g.ecost[live] + h[a] + 1e-12)


@pytest.mark.parametrize("compiled", [True, False])
def test_astar_honours_the_stop_condition(compiled):
    class Stop:
        calls = 0

        def eval(self) -> bool:
            Stop.calls += 1
            return True

    g = lazy_graph(np.random.default_rng(1), 2000, 2, 10, np.ones(2), 0.0)
    g.remove_nodes([1])  # an unreachable goal: A* would settle the whole component (> POLL_EVERY nodes)
    if compiled:
        res = astar(g, 0, 1, Stop(), poll_every=POLL_EVERY)
    else:
        res = astar_reference(g, 0, 1, Stop())
    assert res.interrupted and res.path is None and Stop.calls == 1 and res.expanded == POLL_EVERY
    full = astar(g, 0, 1) if compiled else astar_reference(g, 0, 1)
    assert full.expanded > POLL_EVERY  # without a stop condition it runs to the end


def test_a_paused_compiled_search_resumes_where_it_stopped():
    """Polling every 7 settled nodes (the stop condition never fires): the same path, costs and settled count as
    one uninterrupted call."""
    class Never:
        calls = 0

        def eval(self) -> bool:
            Never.calls += 1
            return False

    g = lazy_graph(np.random.default_rng(4), 400, 2, 8, np.ones(2), 0.2)
    live = np.nonzero(g.alive[: g.n])[0]
    far = int(live[np.argmax(g.metric(g.Q[live], g.Q[0]))])
    a, b = astar(g, 0, far, Never(), poll_every=7), astar(g, 0, far)
    assert a.path == b.path and a.expanded == b.expanded and np.array_equal(a.dist, b.dist)
    assert Never.calls >= a.expanded // 7 > 3


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 300), dim=st.sampled_from([2, 3, 6]),
       k=st.integers(1, 12), drop=st.floats(0.0, 0.7), weighted=st.booleans())
def test_the_compiled_astar_settles_what_the_python_reference_settles(seed, n, dim, k, drop, weighted):
    """``astar`` (compiled) against ``astar_reference`` (heapq) on random lazy graphs: the same path, the same cost
    of every node reached and the same count of settled nodes (both pop the smallest (f, g, node))."""
    rng = np.random.default_rng(seed)
    w = np.arange(dim, 0, -1, dtype=float) / dim if weighted else np.ones(dim)
    g = lazy_graph(rng, n, dim, k, w, drop)
    alive = np.nonzero(g.alive[: g.n])[0]
    for _ in range(3):
        s, t = (int(x) for x in rng.choice(alive, 2)) if alive.size else (0, 0)
        a, r = astar(g, s, t), astar_reference(g, s, t)
        assert a.path == r.path and a.expanded == r.expanded
        np.testing.assert_array_equal(a.dist, r.dist)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(10, 300), dim=st.sampled_from([2, 6]), k=st.integers(2, 12),
       drop=st.floats(0.0, 0.5), weighted=st.booleans())
def test_a_goal_heuristic_measured_before_removals_keeps_astar_optimal(seed, n, dim, k, drop, weighted):
    """``goal_distances`` is scipy's Dijkstra from t; after more edges and nodes are removed (as the lazy loop
    removes them), A* with ``max(those costs, metric)`` still returns paths of the optimal cost, and settles no more
    nodes in all than with the metric heuristic."""
    from scipy.sparse import csr_matrix

    rng = np.random.default_rng(seed)
    w = np.arange(dim, 0, -1, dtype=float) / dim if weighted else np.ones(dim)
    g = lazy_graph(rng, n, dim, k, w, drop)
    alive = np.nonzero(g.alive[: g.n])[0]
    t = int(rng.choice(alive))
    togo = goal_distances(g, t)
    np.testing.assert_array_equal(np.isfinite(togo), np.isfinite(sp_dijkstra(g.sparse(csr_matrix), indices=t)[: g.n]))
    ref = sp_dijkstra(g.sparse(csr_matrix), indices=t)[: g.n]
    np.testing.assert_allclose(togo[np.isfinite(ref)], ref[np.isfinite(ref)], rtol=1e-12)
    H = np.maximum(togo, g.metric(g.Q[: g.n], g.Q[t]))
    g.remove_edges(np.nonzero(rng.random(g.ne) < 0.2)[0])
    g.remove_nodes([int(v) for v in rng.choice(alive, size=max(1, alive.size // 20)) if v != t])
    settled_kept = settled_metric = 0
    for s in rng.choice(np.nonzero(g.alive[: g.n])[0], 5).tolist():
        a, m, d = astar(g, s, t, H=H), astar(g, s, t), dijkstra(g, s, t)
        assert (a.path is None) == (d.path is None) == (m.path is None)
        r = astar_reference(g, s, t, H=H)
        assert r.path == a.path and r.expanded == a.expanded
        if d.path is not None:
            assert edge_path_cost(g, a.path) == pytest.approx(d.dist[t], rel=1e-12)
        settled_kept += a.expanded
        settled_metric += m.expanded
    assert settled_kept <= settled_metric


class _Searcher(GraphSearch):
    """``GraphSearch`` with the state the planner holds."""

    def __init__(self, g: Graph) -> None:
        self._g = g
        self.options = LazyPRMOptions(search="astar")
        self.stats = LazyPRMStats()
        self.last_dist = None
        self._goal_h = None
        self._goal_seen = None
        self._goal_work = 0


def test_the_kept_heuristic_is_measured_again_after_an_edge_is_added():
    """The first search on a roadmap uses the metric heuristic; the second measures the costs to t and keeps them
    while only removals follow; an added edge (which can shorten costs) makes the next search measure again; so
    does a change of goal."""
    rng = np.random.default_rng(2)
    g = lazy_graph(rng, 400, 6, 8, np.ones(6), 0.1)
    alive = np.nonzero(g.alive[: g.n])[0]
    s, t = int(alive[0]), int(alive[-1])
    sr = _Searcher(g)
    never = type("Never", (), {"eval": lambda self: False})()
    sr.search(s, t, never)
    assert sr._goal_h is None  # one search may be all a query needs
    path, _ = sr.search(s, t, never)
    kept = sr._goal_h
    assert kept is not None and path is not None
    g.remove_edges(np.array([g.edge_id(path[0], path[1])]))
    sr.search(s, t, never)
    assert sr._goal_h is kept  # removals only: the costs stay lower bounds
    # a shortcut from s straight to t: the kept costs would now overestimate at s
    g.add_edges(np.array([s]), np.array([t]))
    assert sr.goal_heuristic(t, never) is None
    H = sr.goal_heuristic(t, never)
    assert H is not None and H[s] == pytest.approx(g.metric(g.Q[s], g.Q[t]))
    path, _ = sr.search(s, t, never)
    assert path == [s, t]
    assert sr.goal_heuristic(s, never) is None  # another goal
