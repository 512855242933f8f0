"""The compiled kernels against numpy references: the k nearest neighbours of ``knn_rows`` (a stable sort of the
distance matrix), the roadmap's edge batches (``knn_keys``, ``edge_keys``, ``fill_edges``) and the live
edge ids of ``path_edge_ids`` (the edge keys). A* is tested against its
Python reference in ``test_search.py``, the level points and verdict marking against the per-edge walk in
``test_edges.py``."""

from pathlib import Path

import numpy as np
import pytest

from servoplan.planners.lazy_prm import kernels
from servoplan.planners.lazy_prm.graph import Graph, SearchMatrix, sq_dists

K = kernels.load()
knn_rows, path_edge_ids = K.knn_rows, K.path_edge_ids


def _knn_case(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, float]:
    """Random roadmaps, and every fourth one a hard case: integer coordinates (many equal distances), a run of
    dead nodes as long as a block of the kernel's bound, no radius."""
    rng = np.random.default_rng(seed)
    n, dim = int(rng.integers(3, 400)), int(rng.integers(1, 8))
    k = int(rng.integers(1, min(n - 1, 15) + 1))
    Y = rng.uniform(-1, 1, (n, dim))
    dead = rng.random(n) < 0.2
    r2 = float(rng.uniform(0.05, 2.0) ** 2)
    if seed % 4 == 3:
        Y = rng.integers(-2, 3, (n, dim)).astype(float)
        run = max(2, n // k)
        at = int(rng.integers(0, max(1, n - run)))
        dead[at:at + run] = True
        r2 = np.inf
    new = rng.choice(n, size=int(rng.integers(1, n + 1)), replace=False)
    return Y, new, dead, k, r2


@pytest.mark.parametrize("seed", range(16))
def test_knn_rows_picks_the_k_nearest_live_nodes_within_the_radius(seed: int) -> None:
    Y, new, dead, k, r2 = _knn_case(seed)
    got = knn_rows(Y, new.astype(np.int64), dead, k, r2)
    D = sq_dists(Y[new], Y)
    D[np.arange(new.size), new] = np.inf
    D[:, dead] = np.inf
    for i in range(new.size):
        order = np.argsort(D[i], kind="stable")[:k]
        want = [int(j) for j in order if D[i, j] <= r2 and np.isfinite(D[i, j])]
        row = got[i]
        assert row[: len(want)].tolist() == want  # nearest first
        assert (row[len(want):] == -1).all()


def test_knn_rows_never_returns_dead_nodes_when_too_few_live_ones_remain() -> None:
    """40 nodes, all dead but the first 3, no radius: each live node gets the 2 other live ones, then -1 (a block of
    dead nodes leaves the kernel's bound infinite)."""
    Y = np.random.default_rng(0).uniform(-1, 1, (40, 3))
    dead = np.ones(40, dtype=bool)
    dead[:3] = False
    got = knn_rows(Y, np.arange(3, dtype=np.int64), dead, 5, np.inf)
    assert all(sorted(got[i, :2].tolist()) == [j for j in range(3) if j != i] for i in range(3))
    assert (got[:, 2:] == -1).all()


@pytest.mark.parametrize("seed", range(6))
def test_the_compiled_edge_batches_equal_the_numpy_ones(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """``knn_keys`` / ``edge_keys`` / ``fill_edges`` (``connect`` and ``add_edges``) build the roadmap the numpy
    steps build: the same edges, ids, lengths and costs, over batches that repeat edges and meet known ones."""
    rng = np.random.default_rng(seed)
    dim, n = int(rng.integers(1, 8)), int(rng.integers(5, 150))
    w, X = rng.uniform(0.2, 2.0, dim), rng.uniform(-2, 2, (n, dim))
    batches = [(rng.integers(0, n, m), rng.integers(0, n, m)) for m in rng.integers(2, 4 * n, 4)]
    dead = rng.random(n) < 0.2
    new = rng.choice(n, size=int(rng.integers(1, n)), replace=False).astype(np.int64)
    keys = K.knn_keys(X * w, new, dead, min(5, n - 1), 1.5)  # a connection pass's keys, added last in both modes
    nn = knn_rows(X * w, new, dead, min(5, n - 1), 1.5)
    ok = nn.ravel() >= 0
    A, B = np.repeat(new, nn.shape[1])[ok], nn.ravel()[ok]
    assert np.array_equal(keys, np.unique(np.minimum(A, B) * (1 << 31) + np.maximum(A, B)))
    built = {}
    for mode in ("compiled", "numpy"):
        if mode == "numpy":
            monkeypatch.setattr(kernels, "compiled", lambda: None)
        g = Graph(dim, w, step_norm=("max", "l2")[seed % 2])
        g.add_nodes(X)
        for A, B in batches:
            keep = A != B
            g.add_edges(A[keep], B[keep])
        g.add_keys(keys)
        built[mode] = g
    a, b = built["compiled"], built["numpy"]
    assert a.ne == b.ne > 0
    for name in ("ea", "eb", "elen", "ecost", "estate", "ealive", "estep", "eexact"):
        assert np.array_equal(getattr(a, name)[: a.ne], getattr(b, name)[: b.ne]), name
    assert [a.edge_id(int(u), int(v)) for u, v in zip(a.ea[: a.ne], a.eb[: a.ne], strict=True)] == list(range(a.ne))


@pytest.mark.parametrize("seed", range(4))
def test_the_compiled_search_matrix_equals_the_numpy_build(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 300))
    g = Graph(3, np.ones(3))
    g.add_nodes(rng.uniform(0, 1, (n, 3)))
    A, B = rng.integers(0, n, 6 * n), rng.integers(0, n, 6 * n)
    keep = A != B
    g.add_edges(A[keep], B[keep])
    if g.ne:
        g.remove_edges(rng.choice(g.ne, g.ne // 5, replace=False))  # removed before the build: cost inf
    compiled = SearchMatrix(g)
    monkeypatch.setattr(kernels, "compiled", lambda: None)
    reference = SearchMatrix(g)
    for name in ("indptr", "indptr32", "indices", "data", "eid", "fw", "bw", "fill"):
        a, b = getattr(compiled, name), getattr(reference, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert compiled.cap == reference.cap and compiled.ne == reference.ne


def test_path_edge_ids_finds_live_edges_and_flags_removed_ones() -> None:
    rng = np.random.default_rng(2)
    g = Graph(2, np.ones(2))
    g.add_nodes(rng.uniform(0, 1, (40, 2)))
    A = rng.integers(0, 40, 200)
    B = rng.integers(0, 40, 200)
    keep = A != B
    g.add_edges(A[keep], B[keep])
    gone = rng.choice(g.ne, 30, replace=False)
    g.csr()
    g.remove_edges(gone)
    g.add_edges(np.array([0, 1, 2]), np.array([39, 38, 37]))  # after the matrix was built: synced into free slots
    M = g.csr()
    live = np.nonzero(g.ealive[: g.ne])[0]
    for e in live[:: 7].tolist() + list(range(g.ne - 3, g.ne)):
        a, b = int(g.ea[e]), int(g.eb[e])
        assert path_edge_ids(np.array([a, b]), M.indptr, M.indices, M.data, M.eid).tolist() == [e]
        assert path_edge_ids(np.array([b, a]), M.indptr, M.indices, M.data, M.eid).tolist() == [e]
    for e in gone[:10].tolist():
        if g.edge_id(int(g.ea[e]), int(g.eb[e])) < 0:
            path = np.array([g.ea[e], g.eb[e]])
            assert path_edge_ids(path, M.indptr, M.indices, M.data, M.eid).tolist() == [-1]


def test_the_kernels_load_only_where_they_pay(monkeypatch: pytest.MonkeyPatch) -> None:
    """``wanted``: the environment decides when set; else a process with numba (or the kernels) loaded already.
    Importing the planner never imports numba (a one-shot 2-D query would pay ~1 s for it)."""
    import subprocess
    import sys

    monkeypatch.setenv("SERVOPLAN_COMPILED", "0")
    assert not kernels.wanted(user_space=True)
    monkeypatch.setenv("SERVOPLAN_COMPILED", "1")
    monkeypatch.setattr(kernels, "_JIT", None)
    assert kernels.wanted(user_space=False)
    monkeypatch.delenv("SERVOPLAN_COMPILED")
    assert kernels.wanted(user_space=True)  # (numba is imported in this process)
    code = "import sys; import servoplan.planners.lazy_prm, servoplan.planners.api; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120).stdout.split()
    assert out[-1] == "False"


_USER_SCRIPT = """
import sys
from ompl import base as ob, geometric as og
from servoplan.planners.lazy_prm import LazyPRM, kernels
from tests.support.ompl_space import user_space
kernels.USER_SPACE_LOAD_AFTER_S = float(sys.argv[1])
si = user_space(lambda s: abs(s[0]) > 0.05 or abs(s[1]) < 0.2)  # a wall with a gap
seen = []
for i in range(4):
    planner = LazyPRM(si)
    seen.append("numba" in sys.modules and kernels.compiled() is not None)
    ss = og.SimpleSetup(si)
    start, goal = si.allocState(), si.allocState()
    start[0], start[1], goal[0], goal[1] = -0.8, 0.6, 0.8, 0.6
    ss.setStartAndGoalStates(start, goal)
    ss.setPlanner(planner)
    assert ss.solve(ob.timedPlannerTerminationCondition(5.0)) == ob.PlannerStatus.EXACT_SOLUTION
print(" ".join(str(x) for x in seen))
"""


@pytest.mark.parametrize(("after_s", "expected"), [(1e-9, "False True True True"), (1e9, "False False False False")])
def test_a_users_space_loads_the_kernels_once_its_solves_took_long_enough(after_s: float, expected: str) -> None:
    """A fresh script's ``LazyPRM(si)`` on its own space starts without numba, and a later construction loads the
    kernels once the process has spent ``USER_SPACE_LOAD_AFTER_S`` in solves without them."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "SERVOPLAN_COMPILED"}
    root = Path(__file__).resolve().parents[3]  # (the script imports ``tests.support``)
    proc = subprocess.run([sys.executable, "-c", _USER_SCRIPT, repr(after_s)], capture_output=True, text=True,
                          timeout=300, env=env, stdin=subprocess.DEVNULL, cwd=root)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split("\n")[-2] == expected


@pytest.mark.parametrize("seed", range(6))
def test_the_compiled_certification_cells_equal_the_numpy_steps(seed: int) -> None:
    """``unverified_runs``, ``tile_cells``, ``mark_cells`` and ``cell_points`` against ``certify._CellsNumpy`` on
    random masks (runs of verified points, cell sizes from 1 to longer than the edge, both walking directions)."""
    from servoplan.planners.lazy_prm.certify import _CELLS_NUMPY, _CellsCompiled

    cells = _CellsCompiled(kernels.load())
    rng = np.random.default_rng(seed)
    for _ in range(40):
        N = int(rng.integers(1, 400))
        base = rng.random(N + 1) < rng.uniform(0.0, 0.9)
        base[0] = base[N] = True
        runs = [cells.unverified_runs(base, N), _CELLS_NUMPY.unverified_runs(base, N)]
        assert all(np.array_equal(x, y) for x, y in zip(*runs, strict=True))
        r0, r1 = runs[0]
        assert np.all(~base[r0]) and np.all(~base[r1]) and np.all(r0 <= r1)
        m = int(rng.integers(0, N + 2))
        tiles = [cells.tile_cells(r0, r1, m), _CELLS_NUMPY.tile_cells(r0, r1, m)]
        assert all(np.array_equal(x, y) for x, y in zip(*tiles, strict=True))
        c0, c1 = tiles[0]
        free = rng.random(c0.size) < 0.5
        masks = [base.copy(), base.copy()]
        left = [cells.mark_cells(masks[0], c0, c1, free), _CELLS_NUMPY.mark_cells(masks[1], c0, c1, free)]
        assert np.array_equal(masks[0], masks[1])
        assert all(np.array_equal(x, y) for x, y in zip(*left, strict=True))
        for forward in (True, False):
            idx = [cells.cell_points(masks[0], *left[0], forward),
                   _CELLS_NUMPY.cell_points(masks[1], *left[1], forward)]
            assert np.array_equal(idx[0], idx[1])
            assert idx[0].size == sum(int(b - a + 1) for a, b in zip(*left[0], strict=True))  # their points unmarked
