"""The Lazy PRM's state and the steps of a query, free of OMPL's ``Planner`` class (``planner.LazyPRM`` wraps it:
nanobind classes take a single base, so the concerns are combined here)."""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable
from enum import Enum
from typing import Any

import numpy as np
from ompl import base as ob

from servoplan.contract.errors import InvalidRequest
from servoplan.planners.events import UNCHECKED, VALID, NullEvents, PlannerEvents
from servoplan.planners.lazy_prm import kernels, lane
from servoplan.planners.lazy_prm.direct import DirectMotion
from servoplan.planners.lazy_prm.enhance import Enhancement
from servoplan.planners.lazy_prm.graph import Graph, SearchMatrix
from servoplan.planners.lazy_prm.options import LazyPRMOptions, LazyPRMStats
from servoplan.planners.lazy_prm.roadmap import RoadmapConnection
from servoplan.planners.lazy_prm.search import GraphSearch, resolve_search
from servoplan.planners.lazy_prm.shortcut import Shortcutting
from servoplan.planners.ompl_bridge import (
    NumpyValidity,
    PointValidity,
    StopCondition,
    numpy_validity,
    space_bounds,
    space_options,
    step_norm,
)
from servoplan.robot.checking.protocol import SegmentTableChecker, SphereTableChecker

log = logging.getLogger(__name__)

#: candidates the compiled lane checks per call before the loop polls its stop condition (~2-5 ms of work)
LANE_BUDGET = 32
#: ``levels_upto`` far enough to hold every distinct level
LEVELS_ALL = 1 << 20
_NO_PATH = np.zeros(0, dtype=np.int64)
#: ``_lane_rounds``' code when the lane refused the arrays (before any round: nothing changed)
LANE_REFUSED = -1
_NO_BEST = np.zeros(0)
_NO_OK = np.zeros(0, dtype=bool)


class _Never:
    """A stop condition that never fires (the lane's heuristic is measured whole)."""

    def eval(self) -> bool:
        return False


_NEVER = _Never()

#: ``range = 0`` means this fraction of the space's maximum extent (OMPL's LazyPRM uses 0.2 with k = 5)
RANGE_FACTOR = 0.5


class _Outcome(Enum):
    """How a check step of the loop ended."""

    PASSED = "passed"
    FAILED = "failed"  # an invalid node or a colliding edge: removed, search again
    STOPPED = "stopped"  # the termination condition fired


class Ending(Enum):
    """How ``search_and_check`` ended."""

    SOLVED = "solved"
    TIMEOUT = "timeout"
    ABORT = "abort"  # ``max_iterations`` spent, or no path and ``enhance`` off


class SampledSegments(PointValidity):
    """A checker's ``NumpyValidity`` with its exact segment tests hidden (``LazyPRMOptions.sampled_segments``): the
    engine then tests every segment at sampled points, like an arm's, on the same checker and the same counters (the
    paper's 2-D setting: point2d's polygons, segments checked at the f_ss(n) schedule, then at ``certify_step``)."""

    def __init__(self, inner: NumpyValidity) -> None:
        self._inner = inner

    @property
    def dimension(self) -> int:
        """Configuration dimension."""
        return self._inner.dimension

    def valid(self, q: np.ndarray) -> bool:
        """Validity of one configuration (n,)."""
        return self._inner.valid(q)

    def valid_batch(self, Q: np.ndarray) -> np.ndarray:
        """Validity (m,) of configurations (m, n)."""
        return self._inner.valid_batch(Q)

    def valid_runs(self, Q: np.ndarray, runs: np.ndarray) -> np.ndarray:
        """``NumpyValidity.valid_runs`` of the checker."""
        return self._inner.valid_runs(Q, runs)

    def checks(self) -> int:
        """The checker's count (configurations; this view runs no motion test)."""
        return self._inner.checks()


class LazyPRMEngine(RoadmapConnection, GraphSearch, DirectMotion, Shortcutting, Enhancement):
    """The roadmap, the seeds, the remembered solutions and every step of a query (see the package docstring).

    Parameters
    ----------
    si : the space (bounds, validity through ``ompl_bridge.numpy_validity``).
    options : LazyPRMOptions.
    rng : the only source of randomness.
    """

    def __init__(self, si: ob.SpaceInformation, options: LazyPRMOptions | None,
                 rng: np.random.Generator | None) -> None:
        self._step_norm = step_norm(si)  # max-norm steps on servoplan's spaces, the space's distance on a user's
        if kernels.wanted(user_space=self.user_space):
            kernels.load()  # once per process, at construction: no query pays numba's start-up
        self.options = options if options is not None else space_options(si)
        self._rng = rng if rng is not None else np.random.default_rng()
        self._events: PlannerEvents = NullEvents()
        self._vertex_seeds: np.ndarray | Callable[[], np.ndarray] | None = None
        self._validity: NumpyValidity = numpy_validity(si)
        if self.options.sampled_segments and self._validity.exact:
            self._validity = SampledSegments(self._validity)
        if kernels.compiled() is not None and self._validity.sphere_table_checker() is not None:
            lane.load()  # (a sphere checker's process has numba loaded already)
        elif kernels.compiled() is not None and self._validity.segment_table_checker() is not None:
            lane.load_exact()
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
        self._g = Graph(self._dim, w, self._step_norm)
        self.unjoined: set[int] = set()
        self._collision_seeds: list[np.ndarray] = []
        self._solutions: dict[tuple[int, int], list[int]] = {}
        self.last_dist: np.ndarray | None = None  # cost from the start of every node in the last search
        self._goal_h = None  # the search's kept heuristic (``GraphSearch.goal_heuristic``)
        self._goal_seen = None
        self._goal_work = 0
        self._swept_tester = False  # the checker's padded-clearance tester, looked up on first use
        self._own: set[int] = set()  # the edges of the candidate being checked
        #: exact segment tests replace the sampled ones during the search (see ``EdgeChecking._candidate_exact``)
        self._exact_search = bool(self._validity.exact_segments and o.final_min_step_check)
        self.stats = LazyPRMStats()
        #: per enhancement round: (kind, seed centres), kind collision | vertex: the points nodes were sampled around
        self.seed_history: list[tuple[str, np.ndarray]] = []

    def set_rng(self, rng: np.random.Generator) -> None:
        """Replace the random generator."""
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

    @property
    def step_norm(self) -> str:
        """The norm of the edge steps: ``max`` (servoplan's spaces) or ``l2`` (a user's OMPL space)."""
        return self._step_norm

    @property
    def user_space(self) -> bool:
        """A user's own OMPL space (its distance, its validity function), not one servoplan built."""
        return self._step_norm == "l2"

    @property
    def dimension(self) -> int:
        """Configuration dimension."""
        return self._dim

    @property
    def validity(self) -> NumpyValidity:
        """The checker as the engine sees it."""
        return self._validity

    @property
    def events(self) -> PlannerEvents:
        """The subscribed receiver (``NullEvents`` when nobody listens)."""
        return self._events

    def reset(self) -> None:
        """Forget everything: roadmap, seeds, cached solutions."""
        self._g = Graph(self._dim, self._w, self._step_norm)
        self.unjoined = set()
        self._collision_seeds = []
        self._solutions = {}
        self.seed_history = []

    @property
    def roadmap(self) -> Graph:
        """The lazy roadmap."""
        return self._g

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
        return {"exists": True, "id": e, "state": int(g.estate[e]), "step": float(g.estep[e]),
                "points_checked": g.verified_count(e, self.nfine(e)),
                "points_total": self.nfine(e) - 1, "length": float(g.elen[e])}

    def checks(self) -> int:
        """Checks the checker has spent so far."""
        return int(self._validity.checks())

    def emit_roadmap(self) -> None:
        """Send the live roadmap to the subscribed receiver (nothing when nobody listens)."""
        self._emit_roadmap()

    def _emit_roadmap(self) -> None:
        if isinstance(self._events, NullEvents):
            return
        V, _, E, es = self.roadmap_arrays()
        self._events.roadmap(V, E, es)

    def remembered(self, s: int, t: int) -> list[int] | None:
        """The path this planner returned for the query s -> t before, if every edge of it is still certified."""
        memo = self._solutions.get((s, t))
        return memo if memo is not None and self._path_certified(memo) else None

    def query_roadmap(self, q_s: np.ndarray, q_g: np.ndarray) -> tuple[int, int]:
        """The start's and goal's roadmap nodes; a cold planner first builds its roadmap with them in it (one
        connection pass; they may be there already, from the direct motion)."""
        o, g, st = self.options, self._g, self.stats
        tr = time.perf_counter()
        st.reused_roadmap = st.reused_roadmap or g.sampled
        if not g.sampled:
            ends = [q for q in ([q_s] if np.array_equal(q_s, q_g) else [q_s, q_g]) if g.find(q) < 0]
            X = self._rng.uniform(self._lower, self._upper, size=(o.initial_nodes, self._dim))
            g.add_nodes(X)
            if ends:
                g.add_nodes(np.array(ends), VALID)
            g.sampled = True
            self.connect(np.arange(g.n))
        s, t = self.query_nodes([q_s, q_g])
        st.roadmap_s += time.perf_counter() - tr
        self._emit_roadmap()
        return s, t

    def search_and_check(self, s: int, t: int, ptc: StopCondition) -> tuple[Ending, list[int] | None]:
        """Steps 2-6 of the algorithm: search, check the candidate, shorten and certify it; enhance when the search
        finds nothing. ``n`` counts the candidates whose edges were checked (the iteration of f_ss(n)). Returns how
        the loop ended and, when solved, the path (node ids); a solved query records the searched path's node count
        before shortcut and pull in ``stats.extra["raw_path_nodes"]``.

        On a sphere-stage checker the searches and checks run in the compiled lane (``lane``) as long as the
        spheres decide them; a candidate they leave to coal is checked here."""
        o, g, st = self.options, self._g, self.stats
        n = 0
        iterations = 0
        lane_rounds = self._lane()
        while True:
            if ptc.eval():
                return Ending.TIMEOUT, None
            checked = False
            if lane_rounds is not None:
                tc = time.perf_counter()
                code, path, rounds, refined = lane_rounds(s, t, n, o.max_iterations - iterations)
                st.collision_s += time.perf_counter() - tc
                if code == LANE_REFUSED:  # arrays of types the lane was not compiled for: the Python steps then
                    log.warning("LazyPRM: the compiled lane does not take this roadmap's arrays")
                    lane_rounds = None
                    continue
                iterations += rounds
                n += refined
                if code == lane.BUDGET:
                    if iterations >= o.max_iterations:
                        log.info("LazyPRM: gave up after %d iterations", o.max_iterations)
                        return Ending.ABORT, None
                    continue
                checked = code == lane.PASSED
            else:
                iterations += 1
                if iterations > o.max_iterations:
                    log.info("LazyPRM: gave up after %d iterations", o.max_iterations)
                    return Ending.ABORT, None
                ts = time.perf_counter()
                path, stopped = self.search(s, t, ptc)
                st.search_s += time.perf_counter() - ts
                if stopped:
                    return Ending.TIMEOUT, None
                if path is not None:
                    st.candidates += 1
            if path is None:
                if not o.enhance:
                    log.info("LazyPRM: no path on the roadmap and enhancement is off")
                    return Ending.ABORT, None
                te = time.perf_counter()
                self.enhance((s, t))
                st.enhancement_s += time.perf_counter() - te
                self._emit_roadmap()
                continue
            outcome = _Outcome.PASSED
            if not checked:
                tc = time.perf_counter()
                if self._exact_search:
                    outcome = self._check_candidate_exact(path)
                    n += 1
                else:
                    outcome, refined = self._check_candidate_sampled(path, t, n, ptc)
                    n += refined
                st.collision_s += time.perf_counter() - tc
            raw_nodes = len(path)  # the searched path, before shortcut and pull (the paper's count)
            if outcome is _Outcome.PASSED:
                tc = time.perf_counter()
                path, outcome = self._shorten_and_certify(path, ptc)
                st.collision_s += time.perf_counter() - tc
            if outcome is _Outcome.STOPPED:
                return Ending.TIMEOUT, None
            if outcome is _Outcome.FAILED:
                self._events.candidate(g.Q[path].copy(), False)
                continue
            self._solutions[(s, t)] = list(path)
            st.extra["raw_path_nodes"] = raw_nodes
            return Ending.SOLVED, path

    def _lane(self) -> Callable[[int, int, int, int], tuple[int, list[int] | None, int, int]] | None:
        """The compiled lane's rounds for this checker (``_lane_rounds`` on a sphere stage's tables, or
        ``_exact_lane_rounds`` on exact segment tables), or ``None`` where no lane stands in for the Python steps:
        ``compiled_lane`` off, the lane not compiled, A* not the search, or a receiver listening (it hears every
        rejected candidate)."""
        if not self.options.compiled_lane or not isinstance(self._events, NullEvents):
            return None
        if resolve_search(self.options.search, self._dim) != "astar":
            return None
        if self._exact_search:
            exact = self._validity.segment_table_checker()
            if exact is None or lane.compiled_exact() is None:
                return None
            return functools.partial(self._exact_lane_rounds, exact)
        sphere = self._validity.sphere_table_checker()
        if sphere is None or lane.compiled() is None:
            return None
        return functools.partial(self._lane_rounds, sphere)

    def _lane_rounds(self, checker: SphereTableChecker, s: int, t: int, n: int,
                     iterations_left: int) -> tuple[int, list[int] | None, int, int]:
        """Compiled lane rounds (``lane.lane_run``) from the roadmap's current state, the configurations the spheres
        leave undecided settled by the checker between its calls, until it returns ``PASSED`` (the path, to shorten
        and certify), ``NO_PATH`` or ``BUDGET``. Returns (code, path or ``None``, searches spent, candidates whose
        edges it checked)."""
        o, g = self.options, self._g
        tb = checker.sphere_tables()
        assert tb is not None  # (``_lane`` saw them)
        sm, H, h_kept = self._lane_start(t)
        goal_work = self._goal_work
        levels = np.asarray(o.levels_upto(LEVELS_ALL), dtype=float)
        resume, path, best, level, ok = 0, _NO_PATH, _NO_BEST, 0, _NO_OK
        counts = np.zeros(lane.N_COUNTS, dtype=np.int64)
        seeds: list[np.ndarray] = []
        while True:
            res = lane.run(
                sm.indptr, sm.indices, sm.data, sm.eid, sm.fw, sm.bw, sm.ne,
                g.Q, g.w, g.node_state, g.alive, g.n,
                g.ea, g.eb, g.elen, g.ecost, g.estate, g.ealive, g.estep, g.voff, g.vbuf, g.vused,
                s, t, H, h_kept, goal_work,
                levels, n + int(counts[lane.REFINED]), o.certify_step, o.node_neighbourhood, o.edge_neighbourhood,
                iterations_left - int(counts[lane.ROUNDS]), LANE_BUDGET,
                lane.ORDER, tb.lower, tb.upper, tb.F, tb.I, tb.pad, tb.pairs, tb.always, tb.TM, tb.TB, tb.n_pairs,
                resume, path, best, level, ok)
            if res is None:  # (the first call: the types do not change between calls)
                code = LANE_REFUSED
                break
            code, path, best, counts_k, H, h_kept, goal_work, vused, seeds_k, level, rows, runs, out, amb, namb = res
            g.vused = int(vused)
            counts += counts_k
            if seeds_k.shape[0]:
                seeds.extend(seeds_k)
            if code not in (lane.NODES, lane.SETTLE):
                break
            if rows.shape[0]:
                ok = checker.settle_classified(rows, runs, out, amb, namb)
                resume = 1 if code == lane.NODES else 2
            else:  # the verified-point masks need room: grow the buffer, then the level from its start
                g.grow_masks(2 * g.vbuf.shape[0])
                resume = 3
        k = counts.tolist()
        checker.count_classified(k[lane.CONFIGS], k[lane.FREE], k[lane.PROVEN])
        return self._after_lane(sm, code, path, k, seeds, best, H, h_kept, goal_work, t)

    def _exact_lane_rounds(self, checker: SegmentTableChecker, s: int, t: int, n: int,
                           iterations_left: int) -> tuple[int, list[int] | None, int, int]:
        """Compiled exact rounds (``lane.exact_lane_run``: ``_check_candidate_exact``'s tests in compiled code) from
        the roadmap's current state until a candidate passes, the search finds no path or ``LANE_BUDGET`` rounds
        ran; returns what ``_lane_rounds`` returns."""
        o, g = self.options, self._g
        sm, H, h_kept = self._lane_start(t)
        NX, NY, C, lo, hi = checker.segment_tables()
        res = lane.run_exact(sm.indptr, sm.indices, sm.data, sm.eid, sm.fw, sm.bw, sm.ne,
                             g.Q, g.w, g.node_state, g.alive, g.n,
                             g.ea, g.eb, g.ealive, g.estate, g.estep, g.eexact, g.ne,
                             s, t, H, h_kept, self._goal_work,
                             o.exact_neighbourhood, iterations_left, LANE_BUDGET,
                             NX, NY, C, lo, hi)
        if res is None:
            return LANE_REFUSED, None, 0, 0
        code, path, best, counts, H, h_kept, goal_work, seeds, configs, motions = res
        checker.count_tested(int(configs), int(motions))
        return self._after_lane(sm, code, path, counts.tolist(), list(seeds), best, H, h_kept, goal_work, t)

    def _lane_start(self, t: int) -> tuple[SearchMatrix, np.ndarray, int]:
        """What a lane call starts from: the search matrix, the A* heuristic towards ``t`` (the kept one, or the
        metric) and whether it was kept."""
        g = self._g
        sm = g.csr()
        H = self.goal_heuristic(t, _NEVER)
        h_kept = int(H is not None)
        H = np.array(H[: g.n]) if H is not None else g.metric(g.Q[: g.n], g.Q[t])
        return sm, H, h_kept

    def _after_lane(self, sm: SearchMatrix, code: int, path: np.ndarray, k: list[int], seeds: list[np.ndarray],
                    best: np.ndarray, H: np.ndarray, h_kept: int, goal_work: int,
                    t: int) -> tuple[int, list[int] | None, int, int]:
        """A lane's counts into the stats, its seeds kept, its last search's costs and its goal heuristic kept as
        ``GraphSearch`` keeps them; returns what the lane rounds return."""
        sm.forget_lists()
        g, st = self._g, self.stats
        st.candidates += k[lane.CANDIDATES]
        st.removed_nodes += k[lane.REMOVED_NODES]
        st.removed_edges += k[lane.REMOVED_EDGES]
        extra = st.extra
        extra["searches"] = extra.get("searches", 0) + k[lane.SEARCHES]
        extra["expanded_nodes"] = extra.get("expanded_nodes", 0) + k[lane.EXPANDED]
        extra["lane_rounds"] = extra.get("lane_rounds", 0) + k[lane.ROUNDS]
        if k[lane.DEFERRED]:
            extra["lane_deferred"] = extra.get("lane_deferred", 0) + k[lane.DEFERRED]
        self._collision_seeds.extend(seeds)
        if k[lane.SEARCHES]:
            self.last_dist = best
        key = (t, g.ne, g.n)
        if h_kept:
            self._goal_h, self._goal_seen, self._goal_work = (g, key, H), (g, key), int(goal_work)
        else:
            self._goal_work = g.n  # measure the costs to t again on the next search
            if k[lane.SEARCHES]:
                self._goal_seen = (g, key)
        return int(code), (path.tolist() if code == lane.PASSED else None), k[lane.ROUNDS], k[lane.REFINED]

    def _check_candidate_exact(self, path: list[int]) -> _Outcome:
        """Exact segment tests (point2d) with the final check on: the unchecked nodes and every unverified edge of
        the path in one vectorised call (f_ss(n) at its limit 0); every invalid node and colliding edge is
        removed."""
        g = self._g
        unchecked = [v for v in path if g.node_state[v] == UNCHECKED]
        failed = self._candidate_exact(unchecked, self.path_edges(path), self.stats, path)
        return _Outcome.FAILED if failed else _Outcome.PASSED

    def _check_candidate_sampled(self, path: list[int], t: int, n: int,
                                 ptc: StopCondition) -> tuple[_Outcome, int]:
        """Sampled checks of a candidate: its unchecked nodes first (all at once, with up to ``node_neighbourhood``
        unchecked neighbours), then its edges at f_ss(n), coarse to fine: the levels f_ss(0) > ... > f_ss(n), all
        of the path's edges per level in one batch, stopping after the first level where some edge collides (the
        finer points of the other edges are not spent on a path already known to fail); every colliding edge is
        removed (its first colliding point becomes a seed). Returns the outcome and 1 when edges were checked (a
        candidate rejected on its nodes does not refine the step), else 0."""
        o, g, st = self.options, self._g, self.stats
        P = np.asarray(path, dtype=np.int64)
        unchecked = P[g.node_state[P] == UNCHECKED].tolist()
        PE, PF = self.path_edge_arrays(P)
        if unchecked:
            near = self.near_unchecked(path, t) if o.node_neighbourhood else []
            ok = self.points_valid(g.Q[unchecked + near])
            self._apply_node_verdicts(unchecked + near, ok, st)
            if not ok[: len(unchecked)].all():
                return _Outcome.FAILED, 0
        if ptc.eval():
            return _Outcome.STOPPED, 0
        failed = False
        for i, level in enumerate(o.levels_upto(n)):
            # the candidate's edges not valid yet whose verified step is coarser than this level (one compiled pass)
            if i == 0 and o.edge_neighbourhood:
                pedges = list(zip(PE.tolist(), PF.tolist(), strict=True))
                self._own = set(PE.tolist())
                cur = [(e, fw) for e, fw in pedges if g.estate[e] != VALID and g.estep[e] > level]
                extra = self.near_edges(path, pedges, t, level) if cur else []
                hits = self.check_edges_batch(cur + extra, level)
            else:
                self._own = set()
                hits = self.check_edge_arrays(PE, PF, level, above=level)
            off: list[int] = []
            for e, hit in hits:
                if not self._own or e in self._own:
                    self._drop_edge(e, hit, st)
                    failed = True
                else:
                    off.append(e)
            if off:  # off the candidate: removed, not seeds (keeps enhancement focused)
                g.remove_edges(np.array(off, dtype=np.int64))
                st.removed_edges += len(off)
            if failed:
                break
        return (_Outcome.FAILED if failed else _Outcome.PASSED), 1

    def _shorten_and_certify(self, path: list[int], ptc: StopCondition) -> tuple[list[int], _Outcome]:
        """Step 5: shorten the accepted candidate (shortcut, then pull for sampled checkers), then check every edge
        of the result at ``certify_step``; an edge that fails is removed (seed). An exact search's candidate and
        its shortcuts are exactly verified already."""
        o = self.options
        if o.shortcut and len(path) > 2:
            path = self.shortcut(path, ptc)
            if o.pull and len(path) > 2 and not self._validity.exact:
                path = self.pull(path, ptc)
        if o.final_min_step_check and not self._exact_search:
            if ptc.eval():
                return path, _Outcome.STOPPED
            failed, stopped = self.certify_edges(self.path_edges(path), ptc)
            if stopped:
                return path, _Outcome.STOPPED
            for e, hit in failed:
                self._drop_edge(e, hit, self.stats)
            if failed:
                return path, _Outcome.FAILED
        return path, _Outcome.PASSED


__all__ = ["RANGE_FACTOR", "Ending", "LazyPRMEngine", "SampledSegments"]
