"""Lazy PRM with the paper's improvements (variable per-edge step, min-step recheck, vertex seeds) as an OMPL planner.

References: R. Bohlin and L. E. Kavraki, "Path planning using lazy PRM", ICRA 2000, doi:10.1109/ROBOT.2000.844107;
Maldonado-Valencia et al., "Planning and visual-servoing for robotic manipulators in ROS", 2022 (sections 2.2,
3.1: the variable step f_ss(n) stored per edge, the minimum-step recheck, obstacle vertices as seeds).

The algorithm (``LazyPRM.solve``)
    1. Lazy roadmap: ``initial_nodes`` uniform samples plus start and goal, each connected to its
       ``max_nearest_neighbors`` nearest nodes within ``range`` (one pass over all of them; on a warm roadmap a
       new query's start and goal join with their own k nearest); nothing is collision-checked when built.
    2. The shortest path on the roadmap (``heuristic``: Euclidean or weighted joint metric, the metric of the
       edge costs). It is A*'s answer; with scipy it is computed by scipy's compiled Dijkstra on a CSR cost
       matrix kept across searches (a removal sets the edge's entries to ``inf``), else by a Python A*.
    3. Check the candidate path's unchecked **nodes** (all at once); remove every invalid one and go to 2.
    4. Check its **edges** at the step ``f_ss(n) = max(min_step, initial_step · step_decay**n)`` where n counts
       the candidate paths of this query whose edges were checked (one rejected on its nodes in step 3 does not
       refine the step: A/B on the warm HP20D query 0.957x, 420 -> 382 checks), coarse to fine: level f_ss(0),
       then f_ss(1), ..., f_ss(n), each level one batch call over all of the path's edges, stopping after the first
       level at which an edge collides.
       Each edge stores the points already verified and resumes from them (it never re-checks a point); every
       colliding edge found is removed, its first colliding point (walking from the start) becomes a seed, and
       we go to 2.
    5. The path passed at step f_ss(n): shorten it (``shortcut``: greedy vertex reduction; with a sampling
       checker a new segment becomes a roadmap edge accepted at the coarse levels f_ss(0), f_ss(1), and each
       interior node is then pulled towards its neighbours' midpoint when that shortens the path's max-norm
       length by >= ``pull_min_gain`` (default 10 %; ``_pull``, switch ``pull``), because the fine check costs one
       point per ``certify_step`` of it), then check every edge of the path at ``certify_step``
       (``final_min_step_check``).
       An edge that fails is removed (seed) and we go to 2; otherwise the path is the solution.

Exact segment tests (point2d)
    ``PlanarChecker`` tests segments exactly (``first_collision_batch``). With ``final_min_step_check`` on, the
    final check is exact anyway, so the exact test is moved forward: in step 4 every unverified edge of the
    candidate is tested exactly, all in one vectorised call, and when some of its nodes are invalid the edges
    between its valid nodes are tested in the same round. f_ss(n) then sits at its limit 0 (the stored step of
    an exactly tested edge is 0) and the step schedule has no effect in 2-D; it still applies with
    ``final_min_step_check`` off (the ablation that shows a coarse step jumping a thin wall) and to
    ``_check_edge`` calls. The shortcut tests all candidate segments from a node in one vectorised call.
    6. When A* finds no path: **node enhancement**: ``enhance_uniform`` uniform nodes, ``nodes_per_seed``
       Gaussian nodes around each collision seed, ``nodes_per_vertex`` around each obstacle-vertex seed
       (``set_vertex_seeds``), all connected lazily; go to 2.

Resolution and point counts
    An edge of max-norm length L has the fixed finest level N = ceil(L / certify_step) intervals (N - 1 interior
    points; the end nodes are checked as nodes). At step s the edge checks the interior points whose index is
    a multiple of k = max(1, floor(s / (L / N))); a coarse level never adds points the finest level does not
    have, so verifying an edge completely costs exactly N - 1 point checks however many levels it went
    through (no power-of-two overshoot). ``edge_info(u, v)["step"]`` is the finest step already verified.
    During the search edges go down to ``min_step`` (0.04 by default); the accepted path is certified at
    ``certify_step`` (0.002 by default, 5x finer than the contract's 0.01: a 0.01 discretisation can step over
    grazing contacts of a few micrometres on long arm edges, which a 0.002 re-check then finds). The search does
    not go below 0.04 because the certification does the fine work better (padded interval tests clear whole
    stretches, ``swept_certify``) and on the edges that survive: refining candidate edges down to 0.01 was mostly
    spent on edges the shortcut then replaced.

Vertex seeds in 6-D are configurations, not workspace points: the planner only sees configuration space, so the
caller maps obstacle vertices to joint space (``servoplan.planners.api.arm_vertex_seeds``: sampled configurations
whose tool point lies within 0.2 m of a vertex) and passes them with ``set_vertex_seeds``. In 2-D the polygon
vertices are used directly.

Departures from Bohlin-Kavraki (each switchable): the variable step (B-K check at one fixed step), the final
min-step check, vertex seeds, and the shortcut (with node pulling) before certification. Like OMPL's LazyPRM
(and unlike the B-K paper) all invalid nodes of a candidate are removed at once.
"""

from __future__ import annotations

import heapq
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from ompl import base as ob
from ompl import geometric as og

from servoplan.contract.errors import InvalidRequest
from servoplan.planners.events import IN_COLLISION, UNCHECKED, VALID, NullEvents, PlannerEvents
from servoplan.planners.ompl_bridge import array_from_state, numpy_validity, space_bounds, state_from_array

log = logging.getLogger(__name__)

_PS = ob.PlannerStatus.PlannerStatusType

#: ``range = 0`` means this fraction of the space's maximum extent (OMPL's LazyPRM uses 0.2 with k = 5)
RANGE_FACTOR = 0.5
#: interpolated points checked per batch call (the 3-D checker parallelises batches of >= 64)
CHUNK = 64
#: approximation of the k-d tree's k-NN queries: each neighbour found is within (1 + eps) of the true k-th nearest
#: distance (~98 % of the exact neighbours on a 500-node 6-D roadmap, at a third of the query time); a PRM's
#: connection rule needs near neighbours, not exactly the nearest
KNN_EPS = 0.5
#: Gaussian nodes sampled around the island (the start's or goal's component when they differ), per enhancement
ENDPOINT_NODES = 16
#: island nodes expanded and re-joined per enhancement round (a random subset when the island is larger)
ISLAND_NODES = 32
#: collision seeds kept for the next enhancement (the most recent ones)
MAX_COLLISION_SEEDS = 64
HEURISTICS = ("euclidean", "weighted")
#: fractions of the way to its neighbours' midpoint that ``_pull`` tries for an interior path node, in order
PULL_FRACTIONS = (0.75, 0.5, 0.25)


def _kdtree() -> Any:
    """``scipy.spatial.cKDTree`` when scipy is installed (k-NN for large batches), else ``None`` (numpy brute force)."""
    try:
        from scipy.spatial import cKDTree
    except ImportError:  # pragma: no cover - scipy is optional
        return None
    return cKDTree


def _csgraph() -> tuple[Any, Any] | None:
    """``(scipy.sparse.csr_matrix, scipy.sparse.csgraph.dijkstra)`` when scipy is installed, else ``None``."""
    try:
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra
    except ImportError:  # pragma: no cover - scipy is a declared dependency
        return None
    return csr_matrix, dijkstra


def warm_imports() -> None:
    """Import scipy's k-d tree and graph search now (~0.2 s once per process), e.g. at scene set-up, so that the
    first query's time does not include it."""
    _kdtree()
    _csgraph()


def _num(obj: Any, name: str, lo: float, hi: float, integer: bool = False, lo_open: bool = False,
         hi_open: bool = False) -> None:
    v = getattr(obj, name)
    ok = isinstance(v, int) if integer else isinstance(v, int | float)
    if isinstance(v, bool) or not ok or not math.isfinite(v):
        raise InvalidRequest(f"must be a finite {'integer' if integer else 'number'}", field=f"planner_options.{name}")
    if (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi):
        raise InvalidRequest(f"must be in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}, got {v}",
                             field=f"planner_options.{name}")


@dataclass(frozen=True)
class LazyPRMOptions:
    """Parameters of ``LazyPRM`` (OMPL's names where OMPL has one). Units: rad for arms, map units for point2d.

    Attributes
    ----------
    initial_nodes : uniform nodes of the first roadmap, [2, 1e6]. Default 300.
    max_nearest_neighbors : k, connections tried per node (OMPL's name), [1, 1000]. Default 15.
        (300 / 15 instead of the paper's elbow at ~500 / 10: on ``servoplan bench compare``'s HP20D and UR5 sets
        the cold query takes ~15-19 % / ~18 % less time, the roadmap costing less; docs/benchmarks.md section 4.)
    range : connection radius in the cost metric (OMPL's name); 0 = ``RANGE_FACTOR`` x the space's maximum
        extent, [0, 1e6]. Default 0.
    initial_step : f_ss(0), the first edge-check step (max-norm), (0, 1e3]. Default 0.32.
    step_decay : factor per candidate path in f_ss(n) = max(min_step, initial_step * step_decay**n), (0, 1].
        Default 0.5.
    min_step : the floor of f_ss (max-norm), (0, 1e3]. Default 0.04: every edge on a candidate path is verified
        down to it during the search; the accepted path is then certified at ``certify_step``. (0.32 / 0.04
        instead of 0.16 / 0.01, the steps until 2026-12-20: on ``servoplan bench compare``'s
        sets ~31 % (HP20D) and ~33 % (UR5) fewer collision checks per cold query, docs/benchmarks.md section 4.
        With ``final_min_step_check`` off, ``min_step`` is the only verification: set it to the resolution you
        need.)
    certify_step : the resolution of the final check of the accepted path and of its shortcuts (max-norm),
        (0, min_step]. Default 0.002: five times finer than the contract's 0.01, so a re-check at 0.002 finds
        no grazing contact that a 0.01 discretisation can step over.
    variable_step : use f_ss(n); ``False`` checks every edge at ``min_step`` at once (Bohlin-Kavraki). Default True.
    final_min_step_check : re-check the accepted path at ``certify_step`` before returning it. Default True.
    swept_certify : run that final check with padded-clearance interval tests (``robot.checking.swept``): one
        test, with every pair's safety distance set to what the stretch's motion could take off it, clears a
        whole stretch of an edge continuously; the exact ``certify_step`` points are tested only where some pair
        is closer than that. Same guarantee on the fine grid, far fewer checks. Default True
        (ignored by checkers without a padded tester, e.g. point2d's exact segments).
    exact_neighbourhood : with an exact vectorised segment test (point2d), also test the unverified edges within
        this many hops of a candidate's nodes in the same call as the candidate's own (fewer search-and-check
        rounds; 0 = the candidate only), [0, 10]. Default 2.
    node_neighbourhood : with a sampled checker (arms), also check up to this many unchecked roadmap neighbours of a
        candidate's nodes in the batch that checks the candidate's own unchecked nodes, the most promising first
        (smallest cost from the start + metric distance to the goal): a node check costs ~5-20 us inside the
        batch, a search-and-check round ~0.5-1 ms, and the next candidates usually detour through those nodes.
        The invalid ones are removed with the candidate's. 0 = the paper's rule (the candidate's nodes only),
        [0, 10000]. Default 16.
    collision_seeds : sample enhancement nodes around first-collision points of failed edges. Default True.
    vertex_seeds : sample enhancement nodes around obstacle-vertex seeds (``set_vertex_seeds``). Default True.
    enhance_uniform : uniform nodes per enhancement round, [0, 1e6]. Default 50.
    nodes_per_seed : nodes per collision seed per round, [0, 1000]. Default 4.
    nodes_per_vertex : nodes per vertex seed per round, [0, 1000]. Default 1.
    max_vertex_seeds : vertex seeds used per round (a random subset when there are more), [0, 1e6]. Default 64.
    seed_spread : standard deviation of seed nodes as a fraction of each dimension's range, (0, 1]. Default 0.05.
    heuristic : ``euclidean`` or ``weighted`` (``joint_weights``; default weights n, n-1, ..., 1 over n: proximal
        joints move more of the arm). The edge cost uses the same metric, so A* stays optimal. Default euclidean.
    joint_weights : per-dimension weights for ``weighted`` (positive), or None.
    shortcut : shorten the accepted path (greedy vertex reduction, new segments verified at ``certify_step``)
        before its fine check. Default True.
    pull : after the shortcut, pull each interior node towards its neighbours' midpoint when that shortens the
        path's max-norm length by >= ``pull_min_gain`` (``_pull``; sampled checkers only). Default True.
    pull_min_gain : the fraction of the local max-norm length (u -> v -> w) a pull must save, (0, 1). Default 0.1.
        Pulling is what keeps the paths as short as the smoothed paths of OMPL's planners (compare bench, median
        length: UR5 7.85 rad with 0.1, 9.4 with 0.4, 10.6 without pulling; RRTConnect 7.84), for 3-8 % of the
        UR5's cold time. On the HP20D it costs more (0.1: ~1.1-1.17x the cold time and ~1.17x the warm one
        against 0.4 or no pulling) for paths ~4 % shorter (docs/benchmarks.md section 4).
    max_iterations : candidate paths + enhancements per query before giving up, [1, 1e7]. Default 100000.
    """

    initial_nodes: int = 300
    max_nearest_neighbors: int = 15
    range: float = 0.0
    initial_step: float = 0.32
    step_decay: float = 0.5
    min_step: float = 0.04
    certify_step: float = 0.002
    variable_step: bool = True
    final_min_step_check: bool = True
    swept_certify: bool = True
    exact_neighbourhood: int = 2
    node_neighbourhood: int = 16
    collision_seeds: bool = True
    vertex_seeds: bool = True
    enhance_uniform: int = 50
    nodes_per_seed: int = 4
    nodes_per_vertex: int = 1
    max_vertex_seeds: int = 64
    seed_spread: float = 0.05
    heuristic: str = "euclidean"
    joint_weights: tuple[float, ...] | None = None
    shortcut: bool = True
    pull: bool = True
    pull_min_gain: float = 0.1
    max_iterations: int = 100_000

    def __post_init__(self) -> None:
        _num(self, "initial_nodes", 2, 1_000_000, integer=True)
        _num(self, "max_nearest_neighbors", 1, 1000, integer=True)
        _num(self, "range", 0.0, 1e6)
        _num(self, "initial_step", 0.0, 1e3, lo_open=True)
        _num(self, "step_decay", 0.0, 1.0, lo_open=True)
        _num(self, "min_step", 0.0, 1e3, lo_open=True)
        _num(self, "certify_step", 0.0, 1e3, lo_open=True)
        if self.certify_step > self.min_step:
            raise InvalidRequest("must be <= min_step", field="planner_options.certify_step")
        _num(self, "enhance_uniform", 0, 1_000_000, integer=True)
        _num(self, "nodes_per_seed", 0, 1000, integer=True)
        _num(self, "nodes_per_vertex", 0, 1000, integer=True)
        _num(self, "max_vertex_seeds", 0, 1_000_000, integer=True)
        _num(self, "seed_spread", 0.0, 1.0, lo_open=True)
        _num(self, "max_iterations", 1, 10_000_000, integer=True)
        _num(self, "exact_neighbourhood", 0, 10, integer=True)
        _num(self, "node_neighbourhood", 0, 10_000, integer=True)
        _num(self, "pull_min_gain", 0.0, 1.0, lo_open=True, hi_open=True)
        for name in ("variable_step", "final_min_step_check", "swept_certify", "collision_seeds", "vertex_seeds",
                     "shortcut", "pull"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidRequest("must be true or false", field=f"planner_options.{name}")
        if self.heuristic not in HEURISTICS:
            raise InvalidRequest(f"must be one of {', '.join(HEURISTICS)}", field="planner_options.heuristic")
        if self.initial_step < self.min_step:
            raise InvalidRequest("must be >= min_step", field="planner_options.initial_step")
        if self.enhance_uniform == 0 and self.nodes_per_seed == 0 and self.nodes_per_vertex == 0:
            raise InvalidRequest("enhancement would add no nodes", field="planner_options.enhance_uniform")
        if self.joint_weights is not None:
            w = self.joint_weights
            if not isinstance(w, tuple | list) or not all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) and x > 0 for x in w
            ):
                raise InvalidRequest("must be a list of positive numbers", field="planner_options.joint_weights")
            object.__setattr__(self, "joint_weights", tuple(float(x) for x in w))

    def step_for(self, n: int) -> float:
        """f_ss(n): the edge-check step of the n-th candidate path (``min_step`` when ``variable_step`` is off)."""
        if not self.variable_step:
            return self.min_step
        return max(self.min_step, self.initial_step * self.step_decay ** max(0, n))

    def levels_upto(self, n: int) -> list[float]:
        """The distinct steps f_ss(0) > f_ss(1) > ... > f_ss(n), coarse to fine (``[min_step]`` without
        ``variable_step``). The schedule reaches ``min_step`` after a few iterations, so this is short and does not
        grow with n."""
        if not self.variable_step:
            return [self.min_step]
        out: list[float] = []
        for i in range(max(0, n) + 1):
            s = self.step_for(i)
            if out and s >= out[-1]:
                break  # at min_step (or step_decay = 1): constant from here on
            out.append(s)
        return out

    @classmethod
    def from_json(cls, data: Any, prefix: str = "planner_options") -> LazyPRMOptions:
        """Options from a JSON object; unknown keys and bad values raise ``InvalidRequest`` naming the field."""
        if data is None:
            return cls()
        if not isinstance(data, dict):
            raise InvalidRequest("expected an object", field=prefix)
        names = {f.name for f in fields(cls)}
        for key in data:
            if key not in names:
                raise InvalidRequest(f"unknown option (known: {', '.join(sorted(names))})", field=f"{prefix}.{key}")
        values = dict(data)
        if isinstance(values.get("joint_weights"), list):
            values["joint_weights"] = tuple(values["joint_weights"])
        return cls(**values)


@dataclass
class LazyPRMStats:
    """What one ``solve`` spent: seconds per stage, counts."""

    roadmap_s: float = 0.0
    search_s: float = 0.0
    collision_s: float = 0.0
    enhancement_s: float = 0.0
    collision_checks: int = 0
    candidates: int = 0
    enhancements: int = 0
    removed_nodes: int = 0
    removed_edges: int = 0
    nodes: int = 0
    edges: int = 0
    reused_roadmap: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    def stages(self) -> dict[str, float]:
        """Seconds per stage in the contract's ``stages_s`` form."""
        return {"roadmap": self.roadmap_s, "search": self.search_s, "collision": self.collision_s,
                "enhancement": self.enhancement_s}


def _sq_dists(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """(len(X), len(Y)) squared Euclidean distances, dimension by dimension: no BLAS call (its threads thrash on a
    loaded machine)."""
    D = np.zeros((X.shape[0], Y.shape[0]))
    for j in range(X.shape[1]):
        diff = np.subtract.outer(X[:, j], Y[:, j])
        diff *= diff
        D += diff
    return D


def _run_heads(a: np.ndarray) -> np.ndarray:
    """(n,) bool: True where a sorted, non-empty ``a`` starts a run of equal values."""
    head = np.empty(a.size, dtype=bool)
    head[0] = True
    np.not_equal(a[1:], a[:-1], out=head[1:])
    return head


def _cover(c0: np.ndarray, c1: np.ndarray, size: int) -> np.ndarray:
    """(size,) bool: the union of the index ranges [c0[i], c1[i]]."""
    d = np.bincount(c0, minlength=size + 1) - np.bincount(c1 + 1, minlength=size + 1)
    return np.cumsum(d[:size]) > 0


class _EdgeKeys:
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
            new &= np.fromiter((k not in recent for k in keys.tolist()), dtype=bool, count=keys.size)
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


class _Graph:
    """The roadmap as numpy arrays (nodes, edges, validity flags) plus a CSR adjacency rebuilt on demand."""

    def __init__(self, dim: int, weights: np.ndarray) -> None:
        self.dim = dim
        self.w = weights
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
        self.emask: dict[int, np.ndarray] = {}
        self.ne = 0
        self.keys = _EdgeKeys()  # min * 2**31 + max -> edge id (removed edges keep their key)
        self._csr: tuple[list[int], list[int], list[int]] | None = None
        self._ealive_list: list[bool] | None = None
        self._ecost_list: list[float] | None = None
        self._adj: list[list[tuple[int, float]]] | None = None
        # the search matrix (new edges go into free slots on the next search, removals cost inf at once)
        self._sp: _SearchMatrix | None = None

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
        self._derived_stale(edges=False)
        return idx

    def _derived_stale(self, edges: bool) -> None:
        """Drop the structures derived from the nodes and edges (rebuilt on demand; the search matrix is merged
        instead, see ``sparse``)."""
        self._csr = None
        self._ealive_list = None  # rebuilt with the CSR lists (a kept one would miss the new edges)
        self._adj = None
        if edges:
            self._ecost_list = None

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
        dead = np.zeros(self.n, dtype=bool)
        dead[V] = True
        a, b = self.ea[: self.ne], self.eb[: self.ne]
        hit = np.nonzero(self.ealive[: self.ne] & (dead[a] | dead[b]))[0]
        self.ealive[hit] = False
        if self._ealive_list is not None:
            for e in hit.tolist():
                self._ealive_list[e] = False
        self._sp_remove(hit)
        if self._adj is not None:
            adj = self._adj
            for v in V:
                adj[v] = []
            for u in set(self.ea[hit].tolist() + self.eb[hit].tolist()) - set(V):
                adj[u] = [x for x in adj[u] if not dead[x[0]]]
        return int(hit.size)

    def grow(self, on: np.ndarray) -> np.ndarray:
        """Node mask ``on`` (n,) plus every node joined to it by a live edge."""
        ne = self.ne
        a, b = self.ea[:ne], self.eb[:ne]
        inc = self.ealive[:ne] & (on[a] | on[b])
        out = on.copy()
        out[a[inc]] = True
        out[b[inc]] = True
        return out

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
        keys = np.sort(np.minimum(A, B) * (1 << 31) + np.maximum(A, B))
        if keys.size > 1:  # without duplicates (np.unique hashes: ~8x slower than this on int64 keys)
            keys = keys[_run_heads(keys)]
        lo, hi = keys >> 31, keys & ((1 << 31) - 1)
        if len(self.keys):
            fresh = self.keys.fresh(keys)
            lo, hi, keys = lo[fresh], hi[fresh], keys[fresh]
        m = lo.size
        if m == 0:
            return np.zeros(0, dtype=np.int64)
        self._reserve_edges(m)
        idx = np.arange(self.ne, self.ne + m)
        self.ea[idx], self.eb[idx] = lo, hi
        D = self.Q[hi] - self.Q[lo]
        self.elen[idx] = np.max(np.abs(D), axis=1)
        self.ecost[idx] = np.sqrt(np.sum((D * self.w) ** 2, axis=1))
        self.estate[idx] = state
        self.ealive[idx] = True
        self.estep[idx] = np.inf
        self.eexact[idx] = False
        self.ne += m
        self.keys.add(keys, idx)
        self._derived_stale(edges=True)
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
        self.elen[e] = float(np.max(np.abs(d)))
        dw = d * self.w
        self.ecost[e] = math.sqrt(float(dw @ dw))
        self.estate[e] = state
        self.ealive[e] = True
        self.estep[e] = np.inf
        self.eexact[e] = False
        self.ne = e + 1
        self.keys.add_one(key, e)
        self._derived_stale(edges=True)
        return np.array([e], dtype=np.int64)

    def edge_id(self, u: int, v: int) -> int:
        """Id of the live edge u-v, or -1."""
        e = self.keys.get(min(u, v) * (1 << 31) + max(u, v), -1)
        return e if e >= 0 and self.ealive[e] else -1

    def verified(self, e: int, N: int) -> np.ndarray:
        """Edge ``e``'s verified-point mask over its N + 1 fine points (ends included), created on first use."""
        mask = self.emask.get(e)
        if mask is None:
            mask = np.zeros(N + 1, dtype=bool)
            mask[0] = mask[N] = True
            self.emask[e] = mask
        return mask

    def remove_edge(self, e: int) -> None:
        self.remove_edges(np.array([e], dtype=np.int64))

    def remove_edges(self, E: np.ndarray) -> None:
        """Mark edges ``E`` (ids) as colliding and drop them from the search structures."""
        if not E.size:
            return
        self.ealive[E] = False
        self.estate[E] = IN_COLLISION
        if self._ealive_list is not None:
            for e in E.tolist():
                self._ealive_list[e] = False
        self._sp_remove(E)
        if self._adj is not None:
            for a, b in zip(self.ea[E].tolist(), self.eb[E].tolist(), strict=True):
                self._adj[a] = [x for x in self._adj[a] if x[0] != b]
                self._adj[b] = [x for x in self._adj[b] if x[0] != a]

    def sparse(self, csr_matrix: Any) -> Any:
        """The live roadmap as a scipy CSR matrix of edge costs, (capacity, capacity) (both directions; removed
        edges and free slots cost ``inf``; rows past ``n`` are empty). Kept across searches: see ``_SearchMatrix``."""
        sm = self._sp
        if sm is None or not sm.sync(self):
            sm = self._sp = _SearchMatrix(self, csr_matrix)
        return sm.M

    def _sp_remove(self, E: np.ndarray) -> None:
        if self._sp is not None and E.size:
            self._sp.remove(E)

    def adjacency(self) -> list[list[tuple[int, float]]]:
        """Per node, the (neighbour, cost) pairs of its live edges (kept up to date on removals)."""
        if self._adj is None:
            indptr, nb, eid = self.csr()
            alive = self._ealive_list
            assert alive is not None
            cost = self.ecost_list()
            self._adj = [[(nb[i], cost[eid[i]]) for i in range(indptr[u], indptr[u + 1]) if alive[eid[i]]]
                         for u in range(self.n)]
        return self._adj

    def csr(self) -> tuple[list[int], list[int], list[int]]:
        """(indptr, neighbour, edge id) lists over all edges (dead ones are skipped through ``ealive``)."""
        if self._csr is None:
            ne = self.ne
            src = np.concatenate([self.ea[:ne], self.eb[:ne]])
            dst = np.concatenate([self.eb[:ne], self.ea[:ne]])
            eid = np.concatenate([np.arange(ne), np.arange(ne)])
            order = np.argsort(src, kind="stable")
            counts = np.bincount(src, minlength=self.n)
            indptr = np.concatenate([[0], np.cumsum(counts)])
            self._csr = (indptr.tolist(), dst[order].tolist(), eid[order].tolist())
            self._ealive_list = self.ealive[:ne].tolist()
        return self._csr

    def ecost_list(self) -> list[float]:
        """Edge costs as a Python list (for the search loop), cached until edges are added."""
        if self._ecost_list is None:
            self._ecost_list = self.ecost[: self.ne].tolist()
        return self._ecost_list

    def neighbours(self, u: int) -> list[tuple[int, int]]:
        indptr, nb, eid = self.csr()
        alive = self._ealive_list
        assert alive is not None
        return [(nb[i], eid[i]) for i in range(indptr[u], indptr[u + 1]) if alive[eid[i]]]


class _SearchMatrix:
    """The roadmap's CSR cost matrix for scipy's Dijkstra, kept across searches and queries.

    Each row has room for ``ROW_SLACK`` more entries than it had when the matrix was built, and there are
    ``SPARE_ROWS`` empty rows for new nodes. A new edge is written into a free slot of each of its two rows; a
    removed edge's two entries are set to ``inf``. Only a full row or too many new nodes rebuild the matrix (a
    rebuild sorts every entry: ~0.1-0.3 ms on an arm's roadmap, against a few us to fill slots). Rows are not
    sorted by column (Dijkstra does not need it). A free slot points at node 0 with cost ``inf``: it is never
    relaxed.
    """

    #: free entries per row, and spare rows for new nodes, at a build
    ROW_SLACK = 6
    SPARE_ROWS = 16

    def __init__(self, g: _Graph, csr_matrix: Any) -> None:
        n, ne = g.n, g.ne
        slack = self.ROW_SLACK
        self.cap = cap = n + self.SPARE_ROWS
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
        slot = np.empty(2 * ne, dtype=np.int64)
        slot[order] = pos
        self.fw, self.bw = slot[:ne], slot[ne:]  # each edge's a->b and b->a entries
        self.fill = deg  # used entries per row
        self.indptr = indptr
        self.ne = ne
        self.M = csr_matrix((data, indices, indptr.astype(np.int32)), shape=(cap, cap))

    def sync(self, g: _Graph) -> bool:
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
        first = np.maximum.accumulate(np.where(_run_heads(r), np.arange(r.size), 0))  # each run's first index
        pos = self.indptr[r] + self.fill[r] + (np.arange(r.size) - first)  # after the row's used entries
        if (pos >= self.indptr[r + 1]).any():
            return False
        np.add.at(self.fill, rows, 1)
        cost = np.where(g.ealive[ne0:ne], g.ecost[ne0:ne], np.inf)
        self.M.indices[pos] = cols[order]
        self.M.data[pos] = np.concatenate([cost, cost])[order]
        at = np.empty(2 * m, dtype=np.int64)
        at[order] = pos
        self.fw = np.concatenate([self.fw, at[:m]])
        self.bw = np.concatenate([self.bw, at[m:]])
        self.ne = ne
        return True

    def remove(self, E: np.ndarray) -> None:
        """Removed edges cost ``inf`` (the ones not written yet come in with their state)."""
        ids = E[self.ne > E]
        self.M.data[self.fw[ids]] = np.inf
        self.M.data[self.bw[ids]] = np.inf


class LazyPRM(ob.Planner):
    """Lazy PRM (Bohlin-Kavraki) with the paper's variable step, min-step recheck and vertex seeds.

    Parameters
    ----------
    si : ob.SpaceInformation
        A real-vector space; collision checks go through ``si`` (``isValid``) or, when ``si`` was built by
        ``servoplan.planners.ompl_bridge``, through its numpy fast path (same checker).
    options : LazyPRMOptions, optional
    rng : numpy.random.Generator, optional
        The only source of randomness (default: a fresh unseeded generator). ``set_rng`` replaces it.
    name : str
        The planner's OMPL name.
    """

    def __init__(self, si: ob.SpaceInformation, options: LazyPRMOptions | None = None,
                 rng: np.random.Generator | None = None, name: str = "LazyPRM") -> None:
        super().__init__(si, name)
        self.options = options if options is not None else LazyPRMOptions()
        self._si = si
        self._rng = rng if rng is not None else np.random.default_rng()
        self._events: PlannerEvents = NullEvents()
        self._vertex_seeds: np.ndarray | Callable[[], np.ndarray] | None = None
        self._validity = numpy_validity(si)
        self._dim = int(si.getStateDimension())
        self._lower, self._upper = space_bounds(si)
        o = self.options
        if o.heuristic == "weighted":
            if o.joint_weights is not None:
                if len(o.joint_weights) != self._dim:
                    raise InvalidRequest(f"expected {self._dim} weights", field="planner_options.joint_weights")
                w = np.asarray(o.joint_weights, dtype=float)
            else:
                w = np.arange(self._dim, 0, -1, dtype=float) / self._dim
        else:
            w = np.ones(self._dim)
        self._w = w
        extent = float(np.sqrt(np.sum(((self._upper - self._lower) * w) ** 2)))
        self._range = o.range if o.range > 0 else RANGE_FACTOR * extent
        self._g = _Graph(self._dim, w)
        self._collision_seeds: list[np.ndarray] = []
        self._solutions: dict[tuple[int, int], list[int]] = {}
        self._pd_states: list[Any] = []
        self._h_cache: tuple[int, int, int, list[float]] | None = None
        self._searches = 0
        self._last_dist: np.ndarray | None = None  # cost from the start of every node in the last search
        self._swept_tester: Any = False  # the checker's padded-clearance tester, looked up on first use
        #: exact segment tests replace the sampled ones during the search (see ``_candidate_exact``)
        self._exact_search = bool(self._validity.exact and o.final_min_step_check
                                  and getattr(self._validity, "exact_segments_free", None) is not None)
        self.stats = LazyPRMStats()
        #: per enhancement round: (kind, seed centres), kind collision | vertex: the points nodes were sampled around
        self.seed_history: list[tuple[str, np.ndarray]] = []
        self.last_path: np.ndarray | None = None
        self.last_status = "UNKNOWN"

    # ------------------------------------------------------------------ configuration
    def set_rng(self, rng: np.random.Generator) -> None:
        """Replace the random generator (e.g. one seeded per query)."""
        self._rng = rng

    def set_events(self, events: PlannerEvents | None) -> None:
        """Subscribe a ``PlannerEvents`` receiver (``None``: nobody)."""
        self._events = events if events is not None else NullEvents()

    def set_vertex_seeds(self, seeds: np.ndarray | Callable[[], np.ndarray] | None) -> None:
        """Obstacle-vertex seeds in configuration space (k, n), or a callable computing them on first use."""
        self._vertex_seeds = seeds

    @property
    def range(self) -> float:
        """The connection radius in use (cost metric)."""
        return self._range

    # ------------------------------------------------------------------ OMPL life cycle
    def setup(self) -> None:
        """OMPL set-up (nothing to precompute)."""
        super().setup()

    def clear(self) -> None:
        """Forget everything: roadmap, seeds, cached solutions."""
        super().clear()
        self._g = _Graph(self._dim, self._w)
        self._h_cache = None
        self._collision_seeds = []
        self._solutions = {}
        self._pd_states = []
        self.seed_history = []

    def clearQuery(self) -> None:  # noqa: N802 (OMPL's name)
        """Drop the current start and goal but keep the roadmap (and its validity flags) for the next query.

        OMPL's base ``Planner::clearQuery`` calls ``clear()``, so it is not called here: only the planner's input
        states are reset. Start and goal nodes stay in the roadmap as ordinary (checked) nodes.
        """
        pis = self.getPlannerInputStates()
        pis.clear()
        pdef = self.getProblemDefinition()
        if pdef is not None:
            pis.use(pdef)

    @property
    def roadmap_size(self) -> tuple[int, int]:
        """(live nodes, live edges)."""
        g = self._g
        return int(np.count_nonzero(g.alive[: g.n])), int(np.count_nonzero(g.ealive[: g.ne]))

    def roadmap_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Live roadmap: vertices (V, n), node states (V,), edges (E, 2) into vertices, edge states (E,)."""
        g = self._g
        keep = np.nonzero(g.alive[: g.n])[0]
        remap = np.full(g.n, -1, dtype=np.int64)
        remap[keep] = np.arange(keep.size)
        ev = np.nonzero(g.ealive[: g.ne])[0]
        edges = np.stack([remap[g.ea[ev]], remap[g.eb[ev]]], axis=1) if ev.size else np.zeros((0, 2), np.int64)
        return g.Q[keep].copy(), g.node_state[keep].copy(), edges, g.estate[ev].copy()

    def edge_info(self, u: int, v: int) -> dict[str, Any]:
        """State of the edge between internal nodes u and v: state, finest verified step, points checked."""
        e = self._g.edge_id(u, v)
        if e < 0:
            return {"exists": False}
        g = self._g
        mask = g.emask.get(e)
        return {"exists": True, "id": e, "state": int(g.estate[e]), "step": float(g.estep[e]),
                "points_checked": int(mask.sum() - 2) if mask is not None else 0,
                "points_total": self._nfine(e) - 1, "length": float(g.elen[e])}

    def getPlannerData(self, data: ob.PlannerData) -> None:  # noqa: N802 (OMPL's name)
        """Add the live roadmap: vertex tag 1 = checked valid, 0 = unchecked; edges between live vertices.

        OMPL's ``PlannerData`` has no edge tags; edge validity flags are in ``roadmap_arrays()``.
        """
        V, states, E, _ = self.roadmap_arrays()
        self._pd_states = [state_from_array(self._si.getStateSpace(), q) for q in V]
        idx = []
        for s, st in zip(self._pd_states, states.tolist(), strict=True):
            idx.append(data.addVertex(ob.PlannerDataVertex(s, 1 if st == VALID else 0)))
        for a, b in E.tolist():
            try:
                data.addEdge(idx[a], idx[b])
            except TypeError:  # binding variant taking vertices
                data.addEdge(data.getVertex(idx[a]), data.getVertex(idx[b]))

    # ------------------------------------------------------------------ helpers
    def _checks(self) -> int:
        return int(self._validity.checks())

    def _emit_roadmap(self) -> None:
        if isinstance(self._events, NullEvents):
            return
        V, _, E, es = self.roadmap_arrays()
        self._events.roadmap(V, E, es)

    def _connect(self, new: np.ndarray) -> None:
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
        As, Bs = [], []
        tree = _kdtree() if new.size > 32 else None
        if tree is not None:
            live = np.nonzero(~dead)[0]
            kq = min(kk + 1, live.size)
            dist, nn = tree(Y[live]).query(Y[new], k=kq, distance_upper_bound=self._range, eps=KNN_EPS)
            dist, nn = dist.reshape(new.size, kq), nn.reshape(new.size, kq)
            ok = np.isfinite(dist)
            nn = np.where(ok, live[np.minimum(nn, live.size - 1)], -1)
            ok &= nn != new[:, None]
            # keep the k nearest other nodes per row (the row's own node is among the kq found)
            ok &= np.cumsum(ok, axis=1) <= kk
            As.append(np.repeat(new, kq)[ok.ravel()])
            Bs.append(nn.ravel()[ok.ravel()])
        for lo in range(0, new.size if tree is None else 0, 256):
            rows = new[lo: lo + 256]
            D = _sq_dists(Y[rows], Y)
            D[np.arange(rows.size), rows] = np.inf
            if dead.any():
                D[:, dead] = np.inf
            nn = np.argpartition(D, kk - 1, axis=1)[:, :kk] if kk < n else np.argsort(D, axis=1)[:, :kk]
            dn = np.take_along_axis(D, nn, axis=1)
            ok = dn <= r2
            As.append(np.repeat(rows, kk)[ok.ravel()])
            Bs.append(nn.ravel()[ok.ravel()])
        A, B = np.concatenate(As), np.concatenate(Bs)
        if A.size:
            g.add_edges(A, B)

    def _add_nodes(self, X: np.ndarray, state: int = UNCHECKED) -> np.ndarray:
        X = np.clip(X, self._lower, self._upper)
        idx = self._g.add_nodes(X, state)
        self._connect(idx)
        return idx

    def _query_nodes(self, qs: list[np.ndarray]) -> list[int]:
        """Roadmap nodes of the query's (valid) configurations: found, or added together (one ``_connect``)."""
        g = self._g
        ids = [g.find(q) for q in qs]
        for v in ids:
            if v >= 0:
                g.node_state[v] = VALID
        slot: dict[bytes, int] = {}  # start == goal: one node
        for i, v in enumerate(ids):
            if v < 0:
                slot.setdefault(np.asarray(qs[i]).tobytes(), i)
        if slot:
            added = self._add_nodes(np.array([qs[i] for i in slot.values()]), VALID).tolist()
            node = dict(zip(slot, added, strict=True))
            ids = [v if v >= 0 else node[np.asarray(q).tobytes()] for v, q in zip(ids, qs, strict=True)]
        return ids

    def _nfine(self, e: int) -> int:
        """Intervals of edge ``e`` at the finest level: ceil(L / certify_step) (at least 1)."""
        L = float(self._g.elen[e])
        return max(1, math.ceil(L / self.options.certify_step - 1e-9))

    def _edge_level(self, e: int, step: float, forward: bool) -> tuple[int, float, int, np.ndarray, np.ndarray] | None:
        """Points of edge ``e`` still to verify at ``step``; None (edge marked valid) if it has no interior point.

        Returns (N fine intervals, fine spacing h, level k, verified mask (N+1,) bool, fine indices to check in the
        path's direction).
        """
        g = self._g
        N = self._nfine(e)
        if N <= 1:
            g.estep[e] = 0.0
            g.estate[e] = VALID
            return None
        h = float(g.elen[e]) / N
        k = max(1, int(step / h + 1e-9)) if step > self.options.certify_step else 1
        mask = g.verified(e, N)
        idx = np.arange(k, N, k)
        idx = idx[~mask[idx]]
        if not forward:
            idx = idx[::-1]
        return N, h, k, mask, idx

    def _check_edge(self, e: int, step: float, forward: bool, ptc: Any) -> tuple[bool, np.ndarray | None, bool]:
        """Verify edge ``e`` at ``step``, resuming from the points it already verified.

        Returns (valid so far, first colliding point walking in the path's direction or None, interrupted).
        """
        g = self._g
        level = self._edge_level(e, step, forward)
        if level is None:
            return True, None, False
        N, h, k, mask, idx = level
        a, b = g.Q[g.ea[e]], g.Q[g.eb[e]]
        walked = self._walk(a, b - a, N, idx, mask, ptc)
        if walked is not None:
            return walked
        g.estep[e] = min(float(g.estep[e]), k * h)
        if k == 1:
            g.estate[e] = VALID
        return True, None, False

    def _walk(self, a: np.ndarray, D: np.ndarray, N: int, idx: np.ndarray, mask: np.ndarray,
              ptc: Any) -> tuple[bool, np.ndarray | None, bool] | None:
        """Check the fine points ``a + (i / N) D`` for i in ``idx`` in that order, in growing chunks (8 ... 4 x CHUNK:
        an early exit on colliding edges, few calls on long free ones), marking them in ``mask``.

        Returns ``None`` when all are valid, else ``_check_edge``'s (valid, first colliding point, interrupted).
        """
        lo, size = 0, 8
        while lo < idx.size:
            if lo and ptc.eval():
                return True, None, True
            chunk = idx[lo: lo + size]
            lo += size
            size = min(4 * CHUNK, 2 * size)
            P = a + (chunk / N)[:, None] * D
            ok = self._validity.valid_batch(P)
            if not ok.all():
                bad = int(np.argmin(ok))
                mask[chunk[:bad]] = True
                return False, P[bad].copy(), False
            mask[chunk] = True
        return None

    def _check_edges_batch(self, todo: list[tuple[int, bool]], step: float) -> list[tuple[int, np.ndarray]]:
        """Verify several edges at ``step`` with one batch call; returns (edge, first colliding point) per failed edge.

        Each edge's new points are those of its level k not yet verified (resumed); an edge that passes records the
        step; an edge that fails keeps the points before its first collision (walking in the path's direction).
        """
        g = self._g
        parts, meta = [], []
        for e, forward in todo:
            level = self._edge_level(e, step, forward)
            if level is None:
                continue
            N, h, k, mask, idx = level
            a, b = g.Q[g.ea[e]], g.Q[g.eb[e]]
            parts.append(a + (idx / N)[:, None] * (b - a))
            meta.append((e, idx, mask, k * h, k == 1))
        if not parts:
            return []
        ok = self._validity.valid_batch(np.concatenate(parts))
        failed, lo = [], 0
        for (e, idx, mask, verified, full), P in zip(meta, parts, strict=True):
            flags = ok[lo: lo + idx.size]
            lo += idx.size
            if flags.all():
                mask[idx] = True
                g.estep[e] = min(float(g.estep[e]), verified)
                if full:
                    g.estate[e] = VALID
            else:
                bad = int(np.argmin(flags))
                mask[idx[:bad]] = True
                failed.append((e, P[bad].copy()))
        return failed

    def _apply_node_verdicts(self, nodes: list[int], valid: np.ndarray, st: LazyPRMStats) -> None:
        """Mark checked nodes valid; remove the invalid ones with their edges."""
        g = self._g
        ok = np.asarray(valid, dtype=bool)
        idx = np.asarray(nodes, dtype=np.int64)
        g.node_state[idx[ok]] = VALID
        bad = idx[~ok].tolist()
        if bad:
            st.removed_edges += g.remove_nodes(bad)
            st.removed_nodes += len(bad)

    def _near_unchecked(self, path: list[int], t: int) -> list[int]:
        """Up to ``node_neighbourhood`` unchecked live neighbours of the path's nodes, the most promising first
        (cost from the start in the last search + metric distance to ``t``)."""
        g = self._g
        n = g.n
        on = np.zeros(n, dtype=bool)
        on[path] = True
        cand = g.grow(on) & ~on & (g.node_state[:n] == UNCHECKED) & g.alive[:n]
        V = np.nonzero(cand)[0]
        m = self.options.node_neighbourhood
        if V.size > m:
            f = g.metric(g.Q[V], g.Q[t])
            if self._last_dist is not None and self._last_dist.shape[0] == n:
                f = f + self._last_dist[V]
            V = V[np.argpartition(f, m - 1)[:m]]
        return V.tolist()

    def _candidate_exact(self, unchecked: list[int], pedges: list[tuple[int, bool]], st: LazyPRMStats,
                         path: list[int]) -> bool:
        """Exact check of a candidate (point2d): its unchecked nodes and unverified edges in one vectorised call.

        With ``exact_neighbourhood`` = h the same call also tests the unverified edges within h hops of the path's
        nodes (oriented away from the path where they touch it): a segment costs ~1 us inside the vectorised call,
        a search-and-check round ~0.3 ms, and the next candidates usually detour through those edges. Invalid
        nodes are removed (with their edges), then every colliding edge still alive; the candidate's own colliding
        edges give seeds (their first colliding point walking along the path). Returns whether the candidate
        itself failed.
        """
        g = self._g
        PE = np.array([e for e, _ in pedges], dtype=np.int64)
        PF = np.array([fw for _, fw in pedges], dtype=bool)
        keep = ~g.eexact[PE]
        E, F = PE[keep], PF[keep]
        n_own = E.size
        if not n_own and not unchecked:
            return False  # verified already (its nodes too: the ends of free segments)
        if self.options.exact_neighbourhood > 0:
            ne = g.ne
            on = np.zeros(g.n, dtype=bool)
            on[path] = True
            a, b = g.ea[:ne], g.eb[:ne]
            for _ in range(self.options.exact_neighbourhood - 1):  # grow the node set by one hop per level
                on = g.grow(on)
            near_mask = g.ealive[:ne] & ~g.eexact[:ne] & (on[a] | on[b])
            near_mask[PE] = False
            near = np.nonzero(near_mask)[0]
            E, F = np.concatenate([E, near]), np.concatenate([F, on[a[near]]])
        src = np.where(F, g.ea[E], g.eb[E])
        dst = np.where(F, g.eb[E], g.ea[E])
        res = self._validity.exact_nodes_and_edges(g.Q[unchecked], g.Q[src], g.Q[dst])
        assert res is not None
        node_ok, edge_ok, hits = res
        failed = not node_ok.all()
        self._apply_node_verdicts(unchecked, node_ok, st)
        live = g.ealive[E]  # not gone with an invalid node
        ok = E[edge_ok & live]
        g.eexact[ok] = True
        g.estate[ok] = VALID
        g.estep[ok] = 0.0
        # a free closed segment has free ends: its nodes need no point test of their own on later candidates
        g.node_state[g.ea[ok]] = VALID
        g.node_state[g.eb[ok]] = VALID
        bad = np.nonzero(~edge_ok & live)[0]
        mine = bad < n_own  # E holds the candidate's own unverified edges first, then the neighbourhood's
        for i in bad[mine].tolist():
            failed = True
            self._drop_edge(int(E[i]), hits[i].copy(), st)
        off = E[bad[~mine]]  # off the candidate: removed, but not seeds (keeps enhancement focused)
        g.remove_edges(off)
        st.removed_edges += int(off.size)
        return failed

    def _certify_edge(self, e: int, forward: bool, ptc: Any) -> tuple[bool, np.ndarray | None, bool]:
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
        return self._check_edge(e, self.options.certify_step, forward, ptc)

    def _swept(self) -> Any:
        if self._swept_tester is False:
            fn = getattr(self._validity, "swept", None)
            self._swept_tester = fn() if fn is not None else None
        return self._swept_tester

    def _certify_swept(self, e: int, forward: bool, ptc: Any, sw: Any) -> tuple[bool, np.ndarray | None, bool]:
        """Verify edge ``e`` at ``certify_step`` with padded-clearance interval tests (``robot.checking.swept``).

        The unverified fine points are cut into cells; one padded test at a cell's middle (every collision pair at
        least as far apart as the cell's motion can bring it closer) clears the whole cell, continuously, when it
        passes. Cells that fail at the coarse level are cut finer for the next level; the
        fine points of cells that fail at every level get the exact test, walking in the path's direction (the
        first colliding one is the seed). Same verdict on the fine grid as ``_check_edge`` at ``certify_step``
        would give when the edge is valid there; an edge free on the grid whose padded cells all fail costs at
        most one padded test per cell more.
        """
        g = self._g
        N = self._nfine(e)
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
            mask |= _cover(c0[free], c1[free], N + 1)
            r0, r1 = c0[~free], c1[~free]
        if r0.size:
            idx = np.nonzero(_cover(r0, r1, N + 1) & ~mask)[0]
            if not forward:
                idx = idx[::-1]
            walked = self._walk(a, D, N, idx, mask, ptc)
            if walked is not None:
                return walked
        g.estep[e] = min(float(g.estep[e]), float(g.elen[e]) / N)
        g.estate[e] = VALID
        return True, None, False

    def _segment_ok(self, qa: np.ndarray, qb: np.ndarray) -> bool:
        """A new straight segment qa -> qb (not a roadmap edge): coarse points first, then ``certify_step``/exact."""
        o = self.options
        L = float(np.max(np.abs(qb - qa)))
        N = max(1, math.ceil(L / o.certify_step - 1e-9))
        if N > 1:
            k = max(1, int(o.initial_step / (L / N) + 1e-9))
            coarse = np.arange(k, N, k)
            if coarse.size and not self._validity.valid_batch(qa + (coarse / N)[:, None] * (qb - qa)).all():
                return False
        res = self._validity.exact_first_collision(qa, qb)
        if res is not None:
            return bool(res[0])
        if N <= 1:
            return True
        fine = np.arange(1, N)
        fine = fine[fine % k != 0]
        for lo in range(0, fine.size, CHUNK):
            chunk = fine[lo: lo + CHUNK]
            if not self._validity.valid_batch(qa + (chunk / N)[:, None] * (qb - qa)).all():
                return False
        return True

    def _search(self, s: int, t: int, ptc: Any) -> tuple[list[int] | None, bool]:
        """Shortest path s -> t on the live roadmap; (path, interrupted).

        With scipy: its compiled Dijkstra on the roadmap's CSR cost matrix (kept across searches; a removal only
        sets the edge's two entries to ``inf``): the same shortest path A* returns (A*'s heuristic only orders
        the expansion), in ~30-60 us instead of ~0.1-1 ms of Python per search. Without scipy: ``_astar``.
        """
        lib = _csgraph()
        if lib is None:
            return self._astar(s, t, ptc)
        csr_matrix, dijkstra = lib
        g = self._g
        dist, pred = dijkstra(g.sparse(csr_matrix), directed=True, indices=s, return_predecessors=True)
        self._last_dist = dist[: g.n]  # (the matrix has spare rows for new nodes)
        if s != t and pred[t] < 0:
            return None, False
        path = [t]
        while path[-1] != s:
            path.append(int(pred[path[-1]]))
        return path[::-1], False

    def _astar(self, s: int, t: int, ptc: Any) -> tuple[list[int] | None, bool]:
        """Shortest path s -> t on the live roadmap (A*, heuristic = metric distance to t); (path, interrupted).

        Per-node lists of live (neighbour, cost) pairs, list-based labels; see below for the heuristic.
        """
        g = self._g
        adj = g.adjacency()
        # the first search of a query uses the metric alone (often it is the only one); later ones the exact
        # cost-to-go of the roadmap (``_heuristic``), recomputed when the roadmap has grown
        hc = self._h_cache
        if not self._searches:
            H = g.metric(g.Q[: g.n], g.Q[t]).tolist()
        elif hc is not None and hc[0] == t and hc[1] == g.n and hc[2] == g.ne:
            H = hc[3]
        else:
            H = self._heuristic(t)
            self._h_cache = (t, g.n, g.ne, H)
        self._searches += 1
        inf = math.inf
        best = [inf] * g.n
        parent = [-1] * g.n
        closed = bytearray(g.n)
        best[s] = 0.0
        heap = [(H[s], 0.0, s)]
        pop, push = heapq.heappop, heapq.heappush
        pops = 0
        while heap:
            _, gu, u = pop(heap)
            if closed[u]:
                continue
            if u == t:
                path = [t]
                while path[-1] != s:
                    path.append(parent[path[-1]])
                return path[::-1], False
            closed[u] = 1
            pops += 1
            if not pops & 511 and ptc.eval():
                return None, True
            for v, c in adj[u]:
                nv = gu + c
                if nv < best[v] and not closed[v]:
                    hv = H[v]
                    if hv == inf:
                        continue  # cannot reach t
                    best[v] = nv
                    parent[v] = u
                    push(heap, (nv + hv, nv, v))
        return None, False

    def _heuristic(self, t: int) -> list[float]:
        """A* heuristic towards ``t``: max(metric distance, exact cost-to-go on the live roadmap as it is now).

        The cost-to-go (one Dijkstra from ``t``) stays admissible and consistent while edges and nodes are only
        removed (distances can only grow); it is recomputed whenever the roadmap gains nodes or edges. With it
        A* expands little more than the nodes of the path it returns, which matters because a query runs
        many searches (one per candidate path). ``inf`` marks nodes that cannot reach ``t``.
        """
        g = self._g
        adj = g.adjacency()
        inf = math.inf
        dist = [inf] * g.n
        dist[t] = 0.0
        heap = [(0.0, t)]
        pop, push = heapq.heappop, heapq.heappush
        while heap:
            du, u = pop(heap)
            if du > dist[u]:
                continue
            for v, c in adj[u]:
                nv = du + c
                if nv < dist[v]:
                    dist[v] = nv
                    push(heap, (nv, v))
        D = np.asarray(dist)
        return np.where(np.isfinite(D), np.maximum(D, g.metric(g.Q[: g.n], g.Q[t])), inf).tolist()

    def _path_edges(self, path: list[int]) -> list[tuple[int, bool]]:
        """(edge id, walked from its first end) of each step of a path over live roadmap edges."""
        g = self._g
        P = np.asarray(path, dtype=np.int64)
        U, V = P[:-1], P[1:]
        E = g.keys.get_many(np.minimum(U, V) * (1 << 31) + np.maximum(U, V))
        if E.size and E.min() < 0:  # an id of -1 would index the last edge: never verify a path through it
            raise RuntimeError(f"path step {int(np.argmin(E))} is not a roadmap edge (search structures out of date)")
        return list(zip(E.tolist(), (g.ea[E] == U).tolist(), strict=True))

    def _shortcut(self, path: list[int], ptc: Any) -> list[int]:
        """Greedy vertex reduction: from each kept node, jump to the farthest later node reachable by a verified
        straight segment (added to the roadmap as a valid edge). At most 2 x len(path) segment attempts."""
        g = self._g
        if self._exact_search:
            return self._shortcut_exact(path)
        # sampled checker + final check: a segment is accepted at the coarse levels and certified with the path
        coarse = self.options.final_min_step_check and not self._validity.exact
        out = [path[0]]
        i = 0
        budget = 2 * len(path)
        last = len(path) - 1
        while i < last:
            nxt = i + 1
            for j in range(last, i + 1, -1):
                if budget <= 0 or ptc.eval():
                    break
                u, v = path[i], path[j]
                if min(u, v) * (1 << 31) + max(u, v) in g.keys:
                    continue  # a live edge would be on the A* path already; a removed one collides
                budget -= 1
                if coarse:
                    if self._coarse_edges([(u, v)]):
                        nxt = j
                        break
                    continue
                if self._segment_ok(g.Q[u], g.Q[v]):
                    e = g.add_edges(np.array([u]), np.array([v]), VALID)
                    if e.size:
                        g.estep[e] = 0.0
                        g.eexact[e] = self._validity.exact
                    nxt = j
                    break
            out.append(path[nxt])
            i = nxt
        return out

    def _coarse_edges(self, pairs: list[tuple[int, int]]) -> bool:
        """Add the roadmap edges u-v of ``pairs`` and verify them together at the coarse levels f_ss(0), f_ss(1), one
        batch call per level (resumable; an edge that fails is removed with its first collision point as a seed).
        Whether all of them passed; the fine certification happens with the path's."""
        o, g = self.options, self._g
        todo = []
        for u, v in pairs:
            e = g.add_edges(np.array([u]), np.array([v]))
            if e.size:
                todo.append((int(e[0]), bool(g.ea[e[0]] == u)))
            elif g.edge_id(u, v) < 0:
                return False  # known and removed: it collides (a live one was verified as far as it went)
        for level in o.levels_upto(1):
            failed = self._check_edges_batch(todo, level)
            for ef, hit in failed:
                self._drop_edge(ef, hit, self.stats)
            if failed:
                return False
        return True

    def _pull(self, path: list[int], ptc: Any) -> list[int]:
        """Pull each interior node of a shortened path towards the midpoint of its neighbours (sampled checkers).

        The fine certification costs one check per ``certify_step`` of each edge's max-norm length, so a path
        s -> v -> g costs in proportion to |v - s|_inf + |g - v|_inf, often far more than |g - s|_inf. For
        lambda in PULL_FRACTIONS the node x = v + lambda (m - v) (m: midpoint of the neighbours) replaces v when
        it saves at least ``pull_min_gain`` of that length, x is valid and both new edges pass the coarse levels
        f_ss(0), f_ss(1) (they are ordinary roadmap edges, resumed later; the certification that follows checks
        them at ``certify_step`` like any edge, and an edge that fails there is removed as usual).
        """
        g = self._g
        keep = 1.0 - self.options.pull_min_gain
        out = list(path)
        for i in range(1, len(out) - 1):
            u, v, w = out[i - 1], out[i], out[i + 1]
            qu, qv, qw = g.Q[u], g.Q[v], g.Q[w]
            old = float(np.max(np.abs(qv - qu)) + np.max(np.abs(qw - qv)))
            mid = 0.5 * (qu + qw)
            for lam in PULL_FRACTIONS:
                if ptc.eval():
                    return out
                x = qv + lam * (mid - qv)
                new = float(np.max(np.abs(x - qu)) + np.max(np.abs(qw - x)))
                if new > keep * old:
                    continue
                if not self._validity.valid(x):
                    continue
                xi = g.find(x)  # a position tried before: its edges' keys stop a retry of a removed edge
                if xi < 0:
                    xi = int(g.add_nodes(x[None, :], VALID)[0])
                if self._coarse_edges([(u, xi), (xi, w)]):
                    out[i] = xi
                    break
        return out

    def _shortcut_exact(self, path: list[int]) -> list[int]:
        """``_shortcut`` with exact segment tests (point2d): every pair of path nodes not joined by a known edge is
        tested in one vectorised call (a segment costs ~1 us there, a call ~0.1 ms), then from each kept node the
        farthest reachable later node is kept."""
        g = self._g
        m = len(path)
        P = np.asarray(path, dtype=np.int64)
        I, J = np.triu_indices(m, 2)
        U, V = P[I], P[J]
        todo = g.keys.get_many(np.minimum(U, V) * (1 << 31) + np.maximum(U, V)) < 0
        reach = np.zeros((m, m), dtype=bool)
        if todo.any():
            free = self._validity.exact_segments_free(g.Q[U[todo]], g.Q[V[todo]])
            assert free is not None
            reach[I[todo], J[todo]] = free
        out = [path[0]]
        i = 0
        while i < m - 1:
            later = np.nonzero(reach[i, i + 2:])[0]
            nxt = i + 2 + int(later[-1]) if later.size else i + 1
            if nxt > i + 1:
                e = g.add_edges(np.array([path[i]]), np.array([path[nxt]]), VALID)
                g.estep[e] = 0.0
                g.eexact[e] = True
            out.append(path[nxt])
            i = nxt
        return out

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
        D = _sq_dists(Y[V], Y)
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

    def _island(self, s: int, t: int) -> np.ndarray:
        """The nodes of the smaller of the start's and the goal's components of the live roadmap (none if joined)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        g = self._g
        live = np.nonzero(g.ealive[: g.ne])[0]
        adj = coo_matrix((np.ones(live.size), (g.ea[live], g.eb[live])), shape=(g.n, g.n))
        lab = connected_components(adj, directed=False)[1]
        if lab[s] == lab[t]:
            return np.zeros(0, dtype=np.int64)
        ms, mt = lab == lab[s], lab == lab[t]
        return np.nonzero(ms if ms.sum() <= mt.sum() else mt)[0]

    def _enhance(self, endpoints: tuple[int, ...] = ()) -> None:
        """Node enhancement: uniform nodes + Gaussian nodes around collision seeds and obstacle-vertex seeds.

        With ``endpoints = (s, t)`` (the search found no path: their components differ) the smaller of the two
        components (the *island*, e.g. a goal inside a cage or a grasp pose whose every edge collided) is expanded
        too: Gaussian nodes around up to ``ISLAND_NODES`` of its nodes, and up to ``ISLAND_NODES`` of them joined
        to their nearest nodes they have never been joined to. Otherwise new nodes only join their own k nearest
        and the roadmap grows everywhere but across the island's border.
        """
        o, rng = self.options, self._rng
        sigma = o.seed_spread * (self._upper - self._lower)
        batches: list[tuple[str, np.ndarray]] = []
        island = self._island(*endpoints) if len(endpoints) == 2 else np.zeros(0, dtype=np.int64)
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
        for kind, X in batches:
            X = np.clip(X, self._lower, self._upper)
            self._g.add_nodes(X)
            self._events.seeds(X.copy(), kind)
        if batches:
            total = sum(X.shape[0] for _, X in batches)
            self._connect(np.arange(self._g.n - total, self._g.n))
        self._reconnect(island)
        self.stats.enhancements += 1

    def _status(self, kind: Any, name: str) -> ob.PlannerStatus:
        self.last_status = name
        return ob.PlannerStatus(kind)

    # ------------------------------------------------------------------ solve
    def solve(self, ptc: ob.PlannerTerminationCondition) -> ob.PlannerStatus:  # noqa: C901
        """Plan from the problem's start to its goal state until ``ptc`` says stop (polled in every loop)."""
        t_start = time.perf_counter()
        self.stats = st = LazyPRMStats()
        checks0 = self._checks()
        self.last_path = None
        try:
            self._searches = 0
            self._h_cache = None
            return self._solve(ptc, st)
        finally:
            st.collision_checks = self._checks() - checks0
            st.nodes, st.edges = self.roadmap_size
            st.extra["time_s"] = time.perf_counter() - t_start

    def _solve(self, ptc: Any, st: LazyPRMStats) -> ob.PlannerStatus:  # noqa: C901
        o = self.options
        g = self._g
        pis = self.getPlannerInputStates()
        pis.restart()
        s_state = pis.nextStart()  # the first valid start (OMPL checks it with the space's validity checker)
        if s_state is None:
            log.warning("%s: no valid start state", self.getName())
            return self._status(_PS.INVALID_START, "INVALID_START")
        q_s = array_from_state(s_state, self._dim)
        # a GoalState's state is read directly and checked here once (nextGoal would check it through the Python
        # validity callback first, ~40 us); other goals are sampled through PlannerInputStates
        goal = self.getProblemDefinition().getGoal()
        g_state = goal.getState() if isinstance(goal, ob.GoalState) else pis.nextGoal(ptc)
        if g_state is None:
            log.warning("%s: no goal state (a GoalState or a sampleable goal region is needed)", self.getName())
            return self._status(_PS.INVALID_GOAL, "INVALID_GOAL")
        q_g = array_from_state(g_state, self._dim)
        tc = time.perf_counter()
        g_ok = bool(self._validity.valid(q_g))
        st.collision_s += time.perf_counter() - tc
        if not g_ok:
            log.info("%s: goal state is invalid", self.getName())
            return self._status(_PS.INVALID_GOAL, "INVALID_GOAL")

        tr = time.perf_counter()
        st.reused_roadmap = g.n > 0
        if g.n == 0:  # the roadmap is built with the query's start and goal in it (one connection pass)
            X = self._rng.uniform(self._lower, self._upper, size=(o.initial_nodes, self._dim))
            g.add_nodes(X)
            g.add_nodes(np.array([q_s] if np.array_equal(q_s, q_g) else [q_s, q_g]), VALID)
            self._connect(np.arange(g.n))
        s, t = self._query_nodes([q_s, q_g])
        st.roadmap_s += time.perf_counter() - tr
        self._emit_roadmap()

        memo = self._solutions.get((s, t))
        if memo is not None and self._path_certified(memo):
            return self._succeed(memo, st)
        if s == t:
            return self._succeed([s, s], st)

        n = 0  # candidate paths examined: the iteration of f_ss(n)
        iterations = 0
        while True:
            if ptc.eval():
                return self._status(_PS.TIMEOUT, "TIMEOUT")
            iterations += 1
            if iterations > o.max_iterations:
                log.info("%s: gave up after %d iterations", self.getName(), o.max_iterations)
                return self._status(_PS.ABORT, "ABORT")
            ts = time.perf_counter()
            path, stopped = self._search(s, t, ptc)
            st.search_s += time.perf_counter() - ts
            if stopped:
                return self._status(_PS.TIMEOUT, "TIMEOUT")
            if path is None:
                te = time.perf_counter()
                self._enhance((s, t))
                st.enhancement_s += time.perf_counter() - te
                self._emit_roadmap()
                continue
            st.candidates += 1
            # --- nodes first (all at once)
            tc = time.perf_counter()
            unchecked = [v for v in path if g.node_state[v] == UNCHECKED]
            pedges = self._path_edges(path)
            if self._exact_search:
                # exact segment tests (point2d) with the final check on: the unchecked nodes and every unverified
                # edge of the path in one vectorised call (f_ss(n) at its limit 0); every invalid node and every
                # colliding edge is removed
                failed = self._candidate_exact(unchecked, pedges, st, path)
                st.collision_s += time.perf_counter() - tc
                n += 1
                if failed:
                    self._events.candidate(g.Q[path].copy(), False)
                    continue
            else:
                if unchecked:
                    near = self._near_unchecked(path, t) if o.node_neighbourhood else []
                    ok = self._validity.valid_batch(g.Q[unchecked + near])
                    self._apply_node_verdicts(unchecked + near, ok, st)
                    if not ok[: len(unchecked)].all():
                        st.collision_s += time.perf_counter() - tc
                        self._events.candidate(g.Q[path].copy(), False)
                        continue  # no edge was checked: the step is not refined (n counts edge-check rounds)
                # --- edges at f_ss(n), coarse to fine: the levels f_ss(0) > f_ss(1) > ... > f_ss(n), all of the
                # path's edges per level in one batch, stopping after the first level where some edge collides (the
                # finer points of the other edges are then not spent on a path already known to fail); every edge
                # that collides is removed (its first colliding point becomes a seed)
                step = o.step_for(n)
                if ptc.eval():
                    st.collision_s += time.perf_counter() - tc
                    return self._status(_PS.TIMEOUT, "TIMEOUT")
                failed = False
                levels = o.levels_upto(n)
                todo = [(e, fw) for e, fw in pedges if g.estate[e] != VALID and g.estep[e] > step]
                for level in levels:
                    cur = [(e, fw) for e, fw in todo if g.estep[e] > level]
                    for e, hit in self._check_edges_batch(cur, level):
                        self._drop_edge(e, hit, st)
                        failed = True
                    if failed:
                        break
                st.collision_s += time.perf_counter() - tc
                n += 1
                if failed:
                    self._events.candidate(g.Q[path].copy(), False)
                    continue
            # --- feasible at f_ss(n): shorten, then certify at the minimum step
            tc = time.perf_counter()
            if o.shortcut and len(path) > 2:
                path = self._shortcut(path, ptc)
                if o.pull and len(path) > 2 and not self._validity.exact:
                    path = self._pull(path, ptc)
            # (an exact search's accepted candidate and its shortcuts are exactly verified already)
            if o.final_min_step_check and not self._exact_search:
                for e, forward in self._path_edges(path):
                    if ptc.eval():
                        st.collision_s += time.perf_counter() - tc
                        return self._status(_PS.TIMEOUT, "TIMEOUT")
                    ok, hit, stopped = self._certify_edge(e, forward, ptc)
                    if stopped:
                        st.collision_s += time.perf_counter() - tc
                        return self._status(_PS.TIMEOUT, "TIMEOUT")
                    if not ok:
                        self._drop_edge(e, hit, st)
                        failed = True
                        break
            st.collision_s += time.perf_counter() - tc
            if failed:
                self._events.candidate(g.Q[path].copy(), False)
                continue
            self._solutions[(s, t)] = list(path)
            return self._succeed(path, st)

    def _drop_edge(self, e: int, hit: np.ndarray | None, st: LazyPRMStats) -> None:
        self._g.remove_edge(e)
        st.removed_edges += 1
        if hit is not None:
            self._collision_seeds.append(hit)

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

    def _succeed(self, path: list[int], st: LazyPRMStats) -> ob.PlannerStatus:
        g = self._g
        P = g.Q[path].copy()
        if len(path) == 2 and path[0] == path[1]:
            P = P[:1].repeat(2, axis=0)
        self.last_path = P
        self._events.candidate(P.copy(), True)
        geo = og.PathGeometric(self._si)
        tmp = self._si.allocState()
        for q in P.tolist():
            for i, v in enumerate(q):
                tmp[i] = v
            geo.append(tmp)  # PathGeometric stores a copy

        self.getProblemDefinition().addSolutionPath(geo)
        return self._status(_PS.EXACT_SOLUTION, "EXACT_SOLUTION")
