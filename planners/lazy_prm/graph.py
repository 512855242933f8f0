"""The lazy roadmap as numpy arrays: nodes, undirected edges, their validity flags and verified points, the edge-key
index, and the CSR cost matrix kept across searches (``SearchMatrix``: plain numpy arrays, wrapped as a scipy matrix
only when scipy's Dijkstra asks for it). Nothing here checks collisions."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from servoplan.planners.events import IN_COLLISION, UNCHECKED
from servoplan.planners.lazy_prm import kernels


def sq_dists(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """(len(X), len(Y)) squared Euclidean distances, dimension by dimension: no BLAS call (its threads thrash on a
    loaded machine)."""
    D = np.zeros((X.shape[0], Y.shape[0]))
    for j in range(X.shape[1]):
        diff = np.subtract.outer(X[:, j], Y[:, j])
        diff *= diff
        D += diff
    return D


def run_heads(a: np.ndarray) -> np.ndarray:
    """(n,) bool: True where a sorted, non-empty ``a`` starts a run of equal values."""
    head = np.empty(a.size, dtype=bool)
    head[0] = True
    np.not_equal(a[1:], a[:-1], out=head[1:])
    return head


def cover(c0: np.ndarray, c1: np.ndarray, size: int) -> np.ndarray:
    """(size,) bool: the union of the index ranges [c0[i], c1[i]]."""
    d = np.bincount(c0, minlength=size + 1) - np.bincount(c1 + 1, minlength=size + 1)
    return np.cumsum(d[:size]) > 0


class EdgeKeys:
    """Edge key (min * 2**31 + max) -> edge id: a sorted array for the bulk of the roadmap plus a dict for the
    edges added since (a dict of the whole roadmap costs ~0.6 ms to build for 3 000 edges; this ~0.05 ms)."""

    MERGE = 512
    #: batches of at most this many keys go to the dict (a query node's k edges: no re-sort of the whole array)
    SMALL = 64

    def __init__(self) -> None:
        self._keys = np.zeros(0, dtype=np.int64)
        self._ids = np.zeros(0, dtype=np.int64)
        self._recent: dict[int, int] = {}

    def __len__(self) -> int:
        return self._keys.size + len(self._recent)

    def get(self, key: int, default: int = -1) -> int:
        e = self._recent.get(key)
        if e is not None:
            return e
        i = int(np.searchsorted(self._keys, key))
        return int(self._ids[i]) if i < self._keys.size and self._keys[i] == key else default

    def __contains__(self, key: int) -> bool:
        return self.get(key) >= 0

    def get_many(self, keys: np.ndarray) -> np.ndarray:
        """Edge ids (m,) of ``keys`` (-1 where unknown)."""
        out = np.full(keys.size, -1, dtype=np.int64)
        if self._keys.size:
            i = np.minimum(np.searchsorted(self._keys, keys), self._keys.size - 1)
            hit = self._keys[i] == keys
            out[hit] = self._ids[i[hit]]
        if self._recent:
            for j in np.nonzero(out < 0)[0].tolist():
                out[j] = self._recent.get(int(keys[j]), -1)
        return out

    def fresh(self, keys: np.ndarray) -> np.ndarray:
        """(m,) bool: which of the sorted unique ``keys`` are not known yet."""
        i = np.minimum(np.searchsorted(self._keys, keys), max(self._keys.size - 1, 0))
        new = self._keys[i] != keys if self._keys.size else np.ones(keys.size, dtype=bool)
        if self._recent:
            recent = self._recent
            if keys.size <= 4 * len(recent):
                new &= np.fromiter((k not in recent for k in keys.tolist()), dtype=bool, count=keys.size)
            else:  # a large batch against a few recent keys: look those up in the sorted batch instead
                rk = np.fromiter(recent, dtype=np.int64, count=len(recent))
                j = np.minimum(np.searchsorted(keys, rk), keys.size - 1)
                new[j[keys[j] == rk]] = False
        return new

    def add_one(self, key: int, e: int) -> None:
        """Add one new key."""
        if len(self._recent) < self.MERGE:
            self._recent[key] = e
        else:
            self.add(np.array([key], dtype=np.int64), np.array([e], dtype=np.int64))

    def add(self, keys: np.ndarray, ids: np.ndarray) -> None:
        """Add new keys (sorted and unique: ``add_edges`` passes them so)."""
        if keys.size <= self.SMALL and len(self._recent) + keys.size <= self.MERGE:
            self._recent.update(zip(keys.tolist(), ids.tolist(), strict=True))
            return
        if not self._keys.size and not self._recent:  # the first batch (a cold roadmap): already in order
            self._keys, self._ids = keys.copy(), ids.copy()
            return
        allk = np.concatenate([self._keys, keys, np.fromiter(self._recent.keys(), dtype=np.int64)])
        alli = np.concatenate([self._ids, ids, np.fromiter(self._recent.values(), dtype=np.int64)])
        order = np.argsort(allk, kind="stable")
        self._keys, self._ids = allk[order], alli[order]
        self._recent = {}


#: how an edge's length ``elen`` (which sets its check points) is measured: ``max`` (max-norm, the contract's joint
#: step) or ``l2`` (the Euclidean distance of OMPL's real-vector spaces, what its ``DiscreteMotionValidator`` steps by)
STEP_NORMS = ("max", "l2")


#: ``grow`` and ``remove_nodes`` read the rows of fewer than n / ROWS_FOR_SCAN nodes, else pass over every edge
ROWS_FOR_SCAN = 8


class Graph:
    """The roadmap as numpy arrays (nodes, edges, validity flags) plus the CSR cost matrix both searches read
    (``csr``: kept across searches, updated on additions and removals).

    ``step_norm`` (``STEP_NORMS``) is the norm of ``elen``, the length an edge's check points are spaced along
    (``ceil(elen / step)`` intervals). ``sampled`` says whether the uniform roadmap was built (a cold planner can
    hold just a query's start and goal, joined by the direct edge).
    """

    def __init__(self, dim: int, weights: np.ndarray, step_norm: str = "max") -> None:
        if step_norm not in STEP_NORMS:
            raise ValueError(f"step_norm must be one of {STEP_NORMS}")
        self.dim = dim
        self.w = weights
        self.step_norm = step_norm
        self.sampled = False
        self.Q = np.zeros((256, dim))
        self.node_state = np.zeros(256, dtype=np.int8)
        self.alive = np.zeros(256, dtype=bool)
        self.n = 0
        self.ea = np.zeros(1024, dtype=np.int64)
        self.eb = np.zeros(1024, dtype=np.int64)
        self.elen = np.zeros(1024)  # max-norm length
        self.ecost = np.zeros(1024)  # metric length
        self.estate = np.zeros(1024, dtype=np.int8)
        self.ealive = np.zeros(1024, dtype=bool)
        self.estep = np.full(1024, np.inf)  # finest verified step
        self.eexact = np.zeros(1024, dtype=bool)
        # verified-point masks: edge e's N + 1 fine points are vbuf[voff[e]: voff[e] + N + 1] (voff -1: none yet), one
        # flat buffer so that a batch of edges is read and marked in a few numpy calls
        self.voff = np.full(1024, -1, dtype=np.int64)
        self.vbuf = np.zeros(1 << 14, dtype=bool)
        self.vused = 0
        self.ne = 0
        self.keys = EdgeKeys()  # min * 2**31 + max -> edge id (removed edges keep their key)
        # the search matrix (new edges go into free slots on the next search, removals cost inf at once)
        self.search_matrix: SearchMatrix | None = None

    # -------------------------------------------------------------- nodes
    def add_nodes(self, X: np.ndarray, state: int = UNCHECKED) -> np.ndarray:
        m = X.shape[0]
        while self.n + m > self.Q.shape[0]:
            cap = 2 * self.Q.shape[0]
            self.Q = np.resize(self.Q, (cap, self.dim))
            self.node_state = np.resize(self.node_state, cap)
            self.alive = np.resize(self.alive, cap)
        idx = np.arange(self.n, self.n + m)
        self.Q[idx] = X
        self.node_state[idx] = state
        self.alive[idx] = True
        self.n += m
        return idx

    def find(self, q: np.ndarray) -> int:
        if self.n == 0:
            return -1
        hit = np.nonzero(self.alive[: self.n] & np.all(self.Q[: self.n] == q, axis=1))[0]
        return int(hit[0]) if hit.size else -1

    def remove_node(self, v: int) -> int:
        return self.remove_nodes([v])

    def remove_nodes(self, V: list[int]) -> int:
        """Mark nodes ``V`` as colliding and drop their live edges; returns the number of edges dropped."""
        if not V:
            return 0
        self.alive[V] = False
        self.node_state[V] = IN_COLLISION
        if self.search_matrix is not None and len(V) * ROWS_FOR_SCAN < self.n:
            hit = np.unique(self.incident(np.asarray(V, dtype=np.int64))[0])
        else:
            dead = np.zeros(self.n, dtype=bool)
            dead[V] = True
            a, b = self.ea[: self.ne], self.eb[: self.ne]
            hit = np.nonzero(self.ealive[: self.ne] & (dead[a] | dead[b]))[0]
        self.ealive[hit] = False
        self._sp_remove(hit)
        return int(hit.size)

    def grow(self, on: np.ndarray) -> np.ndarray:
        """Node mask ``on`` (n,) plus every node joined to it by a live edge."""
        V = np.flatnonzero(on)
        out = on.copy()
        if self.search_matrix is not None and V.size * ROWS_FOR_SCAN < self.n:
            out[self.incident(V)[1]] = True
            return out
        ne = self.ne
        a, b = self.ea[:ne], self.eb[:ne]
        inc = self.ealive[:ne] & (on[a] | on[b])
        out[a[inc]] = True
        out[b[inc]] = True
        return out

    def incident(self, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(edge ids, far ends) of the live edges at nodes ``V``, read from their rows of the search matrix (synced
        first): the cost is the nodes' degree, where a pass over every edge costs the roadmap's size (a ``cage``
        problem's lazy loop asks this of a few path nodes thousands of times, on ~20 000 edges)."""
        M = self.csr()
        starts, counts = M.indptr[V], M.fill[V]
        total = int(counts.sum())
        if total == 0:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty
        first = np.cumsum(counts) - counts  # where each node's run starts in the flat list
        pos = np.repeat(starts - first, counts) + np.arange(total)
        pos = pos[np.isfinite(M.data[pos])]  # removed edges cost inf
        return M.eid[pos], M.indices[pos].astype(np.int64)

    def components_of(self, s: int, t: int) -> tuple[np.ndarray, np.ndarray]:
        """(n,) bool masks of the live components of nodes ``s`` and ``t`` (live edges): a compiled walk over the
        search matrix (``kernels.reach_run``, ~20 us on an arm's roadmap) when the kernels are loaded, else by
        frontier expansion in numpy (one pass over the edges per hop: small roadmaps, where importing scipy's
        ``connected_components`` would cost more than the whole search)."""
        k = kernels.compiled()
        if k is not None:
            sm = self.csr()
            stack = np.empty(sm.cap, dtype=np.int64)
            masks = []
            for v in (s, t):
                if masks and masks[0][v]:  # t in s's component: the same one
                    return masks[0], masks[0]
                on = np.zeros(sm.cap, dtype=np.bool_)
                k.reach_run(sm.indptr, sm.indices, sm.data, int(v), on, stack)
                masks.append(on[: self.n])
            return masks[0], masks[1]
        ne = self.ne
        live = np.nonzero(self.ealive[:ne])[0]
        a, b = self.ea[live], self.eb[live]
        out = []
        for v in (s, t):
            on = np.zeros(self.n, dtype=bool)
            on[v] = True
            while True:
                touch = on[a] != on[b]  # edges leaving the set
                if not touch.any():
                    break
                on[a[touch]] = True
                on[b[touch]] = True
            out.append(on)
        return out[0], out[1]

    # -------------------------------------------------------------- edges
    def metric(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        d = (X - Y) * self.w
        return np.sqrt(np.sum(d * d, axis=-1))

    def add_edges(self, A: np.ndarray, B: np.ndarray, state: int = UNCHECKED) -> np.ndarray:
        """Add undirected edges (skipping existing ones); returns the new edge ids."""
        A = np.asarray(A, dtype=np.int64)
        B = np.asarray(B, dtype=np.int64)
        if A.size == 1:
            return self._add_edge(int(A.reshape(-1)[0]), int(B.reshape(-1)[0]), state)
        if (kern := kernels.compiled()) is not None:
            # (contiguous: the compiled signature's layout, not a new specialisation compiled mid-query)
            keys = kern.edge_keys(np.ascontiguousarray(A.reshape(-1)), np.ascontiguousarray(B.reshape(-1)))
        else:
            keys = np.sort(np.minimum(A, B) * (1 << 31) + np.maximum(A, B))
            if keys.size > 1:  # without duplicates (np.unique hashes: ~8x slower than this on int64 keys)
                keys = keys[run_heads(keys)]
        return self.add_keys(keys, state)

    def add_keys(self, keys: np.ndarray, state: int = UNCHECKED) -> np.ndarray:
        """Add the edges of ``keys`` (min * 2**31 + max; sorted, without repeats) that the roadmap lacks; returns
        their ids (in key order)."""
        if len(self.keys):
            keys = keys[self.keys.fresh(keys)]
        m = keys.size
        if m == 0:
            return np.zeros(0, dtype=np.int64)
        self._reserve_edges(m)
        idx = np.arange(self.ne, self.ne + m)
        if (kern := kernels.compiled()) is not None:
            kern.fill_edges(keys, self.Q, self.w, self.step_norm == "max", self.ne, state, self.ea, self.eb,
                            self.elen, self.ecost, self.estate, self.ealive, self.estep, self.eexact)
        else:
            lo, hi = keys >> 31, keys & ((1 << 31) - 1)
            self.ea[idx], self.eb[idx] = lo, hi
            D = self.Q[hi] - self.Q[lo]
            self.elen[idx] = np.max(np.abs(D), axis=1) if self.step_norm == "max" else np.sqrt(np.sum(D * D, axis=1))
            self.ecost[idx] = np.sqrt(np.sum((D * self.w) ** 2, axis=1))
            self.estate[idx] = state
            self.ealive[idx] = True
            self.estep[idx] = np.inf
            self.eexact[idx] = False
        self.ne += m
        self.keys.add(keys, idx)
        return idx

    def _reserve_edges(self, m: int) -> None:
        """Grow the edge arrays (doubling) until ``m`` more edges fit."""
        while self.ne + m > self.ea.shape[0]:
            cap = 2 * self.ea.shape[0]
            for name in ("ea", "eb", "elen", "ecost", "estate", "ealive", "eexact"):
                setattr(self, name, np.resize(getattr(self, name), cap))
            old = self.estep
            self.estep = np.full(cap, np.inf)
            self.estep[: old.shape[0]] = old
            oldv = self.voff
            self.voff = np.full(cap, -1, dtype=np.int64)
            self.voff[: oldv.shape[0]] = oldv

    def _add_edge(self, u: int, v: int, state: int) -> np.ndarray:
        """``add_edges`` for one edge, with scalars (a shortcut or a pulled node adds edges one at a time)."""
        lo, hi = min(u, v), max(u, v)
        key = lo * (1 << 31) + hi
        if lo == hi or key in self.keys:
            return np.zeros(0, dtype=np.int64)
        self._reserve_edges(1)
        e = self.ne
        d = self.Q[hi] - self.Q[lo]
        self.ea[e], self.eb[e] = lo, hi
        self.elen[e] = self.length(d)
        dw = d * self.w
        self.ecost[e] = math.sqrt(float(dw @ dw))
        self.estate[e] = state
        self.ealive[e] = True
        self.estep[e] = np.inf
        self.eexact[e] = False
        self.ne = e + 1
        self.keys.add_one(key, e)
        return np.array([e], dtype=np.int64)

    def length(self, d: np.ndarray) -> float:
        """The ``step_norm`` length of a displacement (n,)."""
        return float(np.max(np.abs(d))) if self.step_norm == "max" else math.sqrt(float(d @ d))

    def edge_id(self, u: int, v: int) -> int:
        """Id of the live edge u-v, or -1."""
        e = self.keys.get(min(u, v) * (1 << 31) + max(u, v), -1)
        return e if e >= 0 and self.ealive[e] else -1

    def reserve_masks(self, E: np.ndarray, N: np.ndarray) -> np.ndarray:
        """Offsets in ``vbuf`` of the verified-point masks of edges ``E`` (N + 1 fine points each, ends verified),
        created where missing. Growing the buffer replaces it: take views (``verified``) only after the last
        reservation of a step."""
        off = self.voff[E]
        if off.min(initial=0) >= 0:
            return off
        new = np.nonzero(off < 0)[0]
        if new.size:
            size = np.asarray(N, dtype=np.int64)[new] + 1
            start = self.vused + np.concatenate(([0], np.cumsum(size)[:-1]))
            need = self.vused + int(size.sum())
            self.grow_masks(need)
            self.vbuf[start] = True
            self.vbuf[start + size - 1] = True
            self.voff[E[new]] = start
            off[new] = start
            self.vused = need
        return off

    def grow_masks(self, need: int) -> None:
        """Grow ``vbuf`` (doubling, the used part copied) to at least ``need`` entries."""
        cap = self.vbuf.shape[0]
        while cap < need:
            cap *= 2
        if cap > self.vbuf.shape[0]:
            buf = np.zeros(cap, dtype=bool)
            buf[: self.vused] = self.vbuf[: self.vused]
            self.vbuf = buf

    def verified(self, e: int, N: int) -> np.ndarray:
        """Edge ``e``'s verified-point mask over its N + 1 fine points (ends included), created on first use: a view
        into ``vbuf`` (writes mark points verified)."""
        o = int(self.reserve_masks(np.array([e]), np.array([N]))[0])
        return self.vbuf[o: o + N + 1]

    def verified_count(self, e: int, N: int) -> int:
        """Interior points of edge ``e`` verified so far (0 before its first check)."""
        o = int(self.voff[e])
        return 0 if o < 0 else int(self.vbuf[o + 1: o + N].sum())

    def remove_edge(self, e: int) -> None:
        self.remove_edges(np.array([e], dtype=np.int64))

    def remove_edges(self, E: np.ndarray) -> None:
        """Mark edges ``E`` (ids) as colliding and drop them from the search structures."""
        if not E.size:
            return
        self.ealive[E] = False
        self.estate[E] = IN_COLLISION
        self._sp_remove(E)

    def csr(self) -> SearchMatrix:
        """The live roadmap's CSR cost matrix, (capacity, capacity) (both directions; removed edges and free slots
        cost ``inf``; rows past ``n`` are empty), synced with the edges added since. Kept across searches: see
        ``SearchMatrix``."""
        sm = self.search_matrix
        if sm is None or not sm.sync(self):
            sm = self.search_matrix = SearchMatrix(self)
        return sm

    def sparse(self, csr_matrix: Any) -> Any:
        """``csr()`` as a scipy ``csr_matrix`` (the class passed in, so that scipy is imported only by the callers
        that need it) sharing the kept arrays."""
        return self.csr().scipy(csr_matrix)

    def _sp_remove(self, E: np.ndarray) -> None:
        if self.search_matrix is not None and E.size:
            self.search_matrix.remove(E)


class SearchMatrix:
    """The roadmap's CSR cost matrix for the searches (scipy's Dijkstra, A*), kept across searches and queries.

    Each row has room for ``ROW_SLACK`` more entries than it had when the matrix was built, and there are
    ``SPARE_ROWS`` empty rows for new nodes. A new edge is written into a free slot of each of its two rows; a
    removed edge's two entries are set to ``inf``. Only a full row or too many new nodes rebuild the matrix (a
    rebuild places every entry by a counting sort over the rows, compiled where the kernels are loaded
    (``kernels.matrix_run``: ~0.1 ms on a ``cage`` roadmap of ~20 000 edges, where numpy's stable argsort took
    ~1 ms), against a few us to fill slots). Rows are not
    sorted by column (neither search needs it). A free slot points at node 0 with cost ``inf``: it is never
    relaxed.
    """

    #: free entries per row, and spare rows for new nodes, at a build
    ROW_SLACK = 6
    SPARE_ROWS = 16

    def __init__(self, g: Graph) -> None:
        n, ne = g.n, g.ne
        slack = self.ROW_SLACK
        self.cap = cap = n + self.SPARE_ROWS
        self.ne = ne
        self.M: Any = None  # the scipy view of (data, indices, indptr32), made on first use
        self._lists: tuple[list[int], list[int], list[float]] | None = None  # ``lists()``, kept until edges are added
        k = kernels.compiled()
        if k is not None:  # (a counting sort: ~20x the numpy build's stable argsort on a cage roadmap)
            self.indptr, self.indices, self.data, self.eid, self.fw, self.bw, self.fill = k.matrix_run(
                g.ea, g.eb, g.ealive, g.ecost, ne, n, cap, slack)
            self.indptr32 = self.indptr.astype(np.int32)
            return
        src = np.concatenate([g.ea[:ne], g.eb[:ne]])
        dst = np.concatenate([g.eb[:ne], g.ea[:ne]])
        order = np.argsort(src, kind="stable")
        row = src[order]
        deg = np.bincount(src, minlength=cap)
        room = deg + slack
        room[n:] = slack + (2 * ne) // max(n, 1)  # a new node gets about the average degree
        indptr = np.zeros(cap + 1, dtype=np.int64)
        np.cumsum(room, out=indptr[1:])
        pos = np.arange(2 * ne) + slack * row  # row u starts `slack` entries later per row before it
        indices = np.zeros(int(indptr[-1]), dtype=np.int32)  # free slots: column 0 at cost inf (never relaxed)
        data = np.full(int(indptr[-1]), np.inf)
        e2 = np.concatenate([np.arange(ne), np.arange(ne)])[order]
        indices[pos] = dst[order]
        data[pos] = np.where(g.ealive[e2], g.ecost[e2], np.inf)
        self.eid = np.full(int(indptr[-1]), -1, dtype=np.int64)  # the edge of each entry (-1: a free slot)
        self.eid[pos] = e2
        slot = np.empty(2 * ne, dtype=np.int64)
        slot[order] = pos
        self.fw, self.bw = slot[:ne], slot[ne:]  # each edge's a->b and b->a entries
        self.fill = deg  # used entries per row
        self.indptr = indptr
        self.indptr32 = indptr.astype(np.int32)
        self.indices, self.data = indices, data

    def scipy(self, csr_matrix: Any) -> Any:
        """The arrays as a scipy CSR matrix (made once; it shares them, so later slot writes show through)."""
        if self.M is None:
            cap = self.cap
            self.M = csr_matrix((self.data, self.indices, self.indptr32), shape=(cap, cap), copy=False)
            if not (np.shares_memory(self.M.data, self.data) and np.shares_memory(self.M.indices, self.indices)):
                raise RuntimeError("scipy copied the search matrix's arrays")  # (would go stale on the next sync)
        return self.M

    def lists(self) -> tuple[list[int], list[int], list[float]]:
        """(indptr, indices, data) as Python lists for A*'s loop, kept across searches: a removal patches them, an
        addition makes them again on the next call."""
        if self._lists is None:
            self._lists = (self.indptr.tolist(), self.indices.tolist(), self.data.tolist())
        return self._lists

    def sync(self, g: Graph) -> bool:
        """Write the edges added since into free slots; ``False`` when they do not fit (rebuild)."""
        if g.n > self.cap:
            return False
        ne0, ne = self.ne, g.ne
        if ne == ne0:
            return True
        m = ne - ne0
        rows = np.concatenate([g.ea[ne0:ne], g.eb[ne0:ne]])
        cols = np.concatenate([g.eb[ne0:ne], g.ea[ne0:ne]])
        order = np.argsort(rows, kind="stable")
        r = rows[order]
        first = np.maximum.accumulate(np.where(run_heads(r), np.arange(r.size), 0))  # each run's first index
        pos = self.indptr[r] + self.fill[r] + (np.arange(r.size) - first)  # after the row's used entries
        if (pos >= self.indptr[r + 1]).any():
            return False
        self._lists = None
        np.add.at(self.fill, rows, 1)
        cost = np.where(g.ealive[ne0:ne], g.ecost[ne0:ne], np.inf)
        self.indices[pos] = cols[order]
        self.eid[pos] = np.concatenate([np.arange(ne0, ne), np.arange(ne0, ne)])[order]
        self.data[pos] = np.concatenate([cost, cost])[order]
        at = np.empty(2 * m, dtype=np.int64)
        at[order] = pos
        self.fw = np.concatenate([self.fw, at[:m]])
        self.bw = np.concatenate([self.bw, at[m:]])
        self.ne = ne
        return True

    def forget_lists(self) -> None:
        """Drop ``lists()`` (after compiled code wrote ``data`` directly)."""
        self._lists = None

    def remove(self, E: np.ndarray) -> None:
        """Removed edges cost ``inf`` (the ones not written yet come in with their state)."""
        ids = E[self.ne > E]
        self.data[self.fw[ids]] = np.inf
        self.data[self.bw[ids]] = np.inf
        if self._lists is not None:
            data = self._lists[2]
            for j in np.concatenate([self.fw[ids], self.bw[ids]]).tolist():
                data[j] = math.inf


__all__ = ["STEP_NORMS", "EdgeKeys", "Graph", "SearchMatrix", "cover", "run_heads", "sq_dists"]
