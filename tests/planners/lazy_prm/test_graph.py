"""The lazy roadmap's arrays: one-edge and batch additions agree, and the search matrix kept across searches (free
slots filled, rebuilds when full) holds the same live entries as one built from scratch."""

import math

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from servoplan.planners.lazy_prm.graph import Graph, SearchMatrix


def test_one_edge_at_a_time_builds_the_same_roadmap_as_one_batch():
    """The one-edge fast path of ``add_edges`` (shortcuts, pulled nodes) and the batch path agree field by field,
    across an array growth and a key-dict merge."""
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, size=(300, 3))
    pairs = rng.integers(0, 300, size=(1500, 2))
    one, bulk = Graph(3, np.array([1.0, 2.0, 0.5])), Graph(3, np.array([1.0, 2.0, 0.5]))
    one.add_nodes(X)
    bulk.add_nodes(X)
    for a, b in pairs.tolist():
        one.add_edges(np.array([a]), np.array([b]))
    keys = np.minimum(pairs[:, 0], pairs[:, 1]) * (1 << 31) + np.maximum(pairs[:, 0], pairs[:, 1])
    _, first = np.unique(keys, return_index=True)
    for i in np.sort(first).tolist():  # the same edges in the same order, self-loops left out as the fast path does
        if pairs[i, 0] != pairs[i, 1]:
            bulk.add_edges(pairs[i:i + 1, 0].repeat(2), pairs[i:i + 1, 1].repeat(2))
    assert one.ne == bulk.ne == len(one.keys) == len(bulk.keys)
    for name in ("ea", "eb", "estate", "ealive", "estep"):
        assert np.array_equal(getattr(one, name)[: one.ne], getattr(bulk, name)[: bulk.ne]), name
    for name in ("elen", "ecost"):
        assert np.allclose(getattr(one, name)[: one.ne], getattr(bulk, name)[: bulk.ne], rtol=1e-15, atol=0), name
    for a, b in pairs.tolist():
        assert one.edge_id(a, b) == bulk.edge_id(a, b)


@pytest.mark.parametrize("slack", [8, 1])
def test_kept_search_matrix_with_filled_slots_equals_a_rebuild(monkeypatch, slack):
    """The search matrix kept across searches (removals set to inf, new edges written into free slots, a rebuild
    when a row is full or new nodes run out of spare rows) holds the same live entries as one built from scratch,
    and scipy's Dijkstra gives the same distances on both. ``slack`` 1 makes rows fill up, so both paths run."""

    monkeypatch.setattr(SearchMatrix, "ROW_SLACK", slack)

    def rows(M, n):  # the live (column, cost) entries per row (removed edges and free slots cost inf)
        out = []
        for i in range(M.shape[0]):
            lo, hi = M.indptr[i], M.indptr[i + 1]
            out.append(sorted((c, x) for c, x in zip(M.indices[lo:hi].tolist(), M.data[lo:hi].tolist(), strict=True)
                              if x < math.inf))
        assert not any(out[n:])  # the spare rows are empty
        return out[:n]

    rng = np.random.default_rng(5)
    w = np.array([1.0, 0.5, 2.0])
    kept = Graph(3, w)
    kept.add_nodes(rng.uniform(-1, 1, size=(200, 3)))
    kept.add_edges(rng.integers(0, 200, 1200), rng.integers(0, 200, 1200))
    kept.sparse(csr_matrix)
    kept_through, rebuilt = 0, 0
    for step in range(12):
        if step % 3 == 0:  # new nodes with their edges, as a query's endpoints get them
            new = kept.add_nodes(rng.uniform(-1, 1, size=(int(rng.integers(2, 5)), 3)))
            kept.add_edges(np.repeat(new, 6), rng.integers(0, kept.n, 6 * new.size))
        m = int(rng.integers(1, 40))
        kept.add_edges(rng.integers(0, kept.n, m), rng.integers(0, kept.n, m))
        kept.add_edges(rng.integers(0, kept.n, 1), rng.integers(0, kept.n, 1))  # the one-edge path
        live = np.nonzero(kept.ealive[: kept.ne])[0]
        kept.remove_edges(rng.choice(live, 5, replace=False))  # some of them not written in yet
        if step % 4 == 1:
            kept.remove_nodes([int(rng.integers(0, kept.n))])
        before = kept.search_matrix
        M = kept.sparse(csr_matrix)
        kept_through += kept.search_matrix is before
        rebuilt += kept.search_matrix is not before
        fresh = Graph(3, w)
        for name in ("Q", "alive"):
            setattr(fresh, name, getattr(kept, name).copy())
        fresh.n = kept.n
        for name in ("ea", "eb", "ecost", "ealive"):
            setattr(fresh, name, getattr(kept, name).copy())
        fresh.ne = kept.ne
        R = fresh.sparse(csr_matrix)
        assert M.shape[0] >= kept.n
        assert rows(M, kept.n) == rows(R, kept.n)
        d1 = dijkstra(M, directed=True, indices=0)[: kept.n]
        d2 = dijkstra(R, directed=True, indices=0)[: kept.n]
        assert np.array_equal(d1, d2)
    if slack == 8:
        assert kept_through >= 10
    else:
        assert rebuilt >= 6 and kept_through + rebuilt == 12


@pytest.mark.parametrize("slack", [1, 6])
def test_the_row_reads_of_grow_and_remove_nodes_match_a_pass_over_every_edge(monkeypatch, slack):
    """``grow`` and ``remove_nodes`` on a few nodes read the search matrix's rows (``incident``); on a roadmap with
    removed edges, dead nodes and edges added since the last search (not written into the matrix yet), they give
    what a pass over every edge gives: the same grown masks, the same edges dropped."""
    monkeypatch.setattr(SearchMatrix, "ROW_SLACK", slack)
    rng = np.random.default_rng(11)

    def roadmap() -> Graph:
        g = Graph(3, np.ones(3))
        r = np.random.default_rng(3)
        g.add_nodes(r.uniform(-1, 1, size=(400, 3)))
        g.add_edges(r.integers(0, 400, 3000), r.integers(0, 400, 3000))
        g.sparse(csr_matrix)
        g.remove_edges(r.choice(g.ne, 300, replace=False))
        g.remove_nodes(r.choice(400, 20, replace=False).tolist())
        g.add_edges(r.integers(0, 400, 50), r.integers(0, 400, 50))  # after the last search: not in the matrix
        return g

    rows, scan = roadmap(), roadmap()
    scan.search_matrix = None  # no matrix: both methods pass over every edge
    for _ in range(30):
        on = np.zeros(rows.n, dtype=bool)
        on[rng.choice(rows.n, int(rng.integers(1, 12)), replace=False)] = True
        assert np.array_equal(rows.grow(on), scan.grow(on))
        V = rng.choice(rows.n, int(rng.integers(1, 4)), replace=False).tolist()
        before = rows.ealive[: rows.ne].copy()
        assert rows.remove_nodes(V) == scan.remove_nodes(V)
        assert np.array_equal(rows.ealive[: rows.ne], scan.ealive[: scan.ne])
        assert (before & ~rows.ealive[: rows.ne]).any() or not before[
            np.isin(rows.ea[: rows.ne], V) | np.isin(rows.eb[: rows.ne], V)].any()
        scan.search_matrix = None
    assert rows.search_matrix is not None


@pytest.mark.parametrize("slack", [0, 6])
def test_compiled_components_equal_scipys_on_a_roadmap_with_removals(monkeypatch, slack):
    """``components_of`` with the compiled walk over the search matrix gives scipy's connected components of the live
    roadmap (removed edges, dead nodes, edges added since the last search), and the numpy frontier's."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from servoplan.planners.lazy_prm import kernels

    monkeypatch.setattr(SearchMatrix, "ROW_SLACK", slack)
    kernels.load()
    r = np.random.default_rng(5)
    g = Graph(7, np.ones(7))
    g.add_nodes(r.uniform(-1, 1, size=(600, 7)))
    g.add_edges(r.integers(0, 600, 700), r.integers(0, 600, 700))  # sparse: many components
    g.sparse(csr_matrix)
    g.remove_edges(r.choice(g.ne, 150, replace=False))
    g.remove_nodes(r.choice(600, 30, replace=False).tolist())
    g.add_edges(r.integers(0, 600, 40), r.integers(0, 600, 40))
    live = np.nonzero(g.ealive[: g.ne])[0]
    lab = connected_components(coo_matrix((np.ones(live.size), (g.ea[live], g.eb[live])), shape=(g.n, g.n)),
                               directed=False)[1]
    sizes = []
    for s, t in r.integers(0, 600, size=(40, 2)).tolist():
        ms, mt = g.components_of(s, t)
        assert np.array_equal(ms, lab == lab[s]) and np.array_equal(mt, lab == lab[t])
        sizes.append(int(ms.sum()))
        with monkeypatch.context() as m:
            m.setattr(kernels, "_JIT", None)
            ns, nt = g.components_of(s, t)
        assert np.array_equal(ms, ns) and np.array_equal(mt, nt)
    assert max(sizes) > 20 and min(sizes) < max(sizes)  # components of several sizes
