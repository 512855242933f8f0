"""``LazyPRM``: the OMPL ``Planner`` class. It reads the query from OMPL (start, goal), runs the engine's steps
(``engine.LazyPRMEngine``: roadmap, search, checks, certification, shortcut, enhancement) and hands the path back
to OMPL; the roadmap stays with the planner across queries (``clearQuery``)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from ompl import base as ob
from ompl import geometric as og

from servoplan.planners.events import VALID, PlannerEvents
from servoplan.planners.lazy_prm import kernels
from servoplan.planners.lazy_prm.engine import RANGE_FACTOR, Ending, LazyPRMEngine
from servoplan.planners.lazy_prm.graph import Graph
from servoplan.planners.lazy_prm.options import LazyPRMOptions, LazyPRMStats
from servoplan.planners.ompl_bridge import StopCondition, array_from_state, state_from_array

log = logging.getLogger(__name__)

_PS = ob.PlannerStatus.PlannerStatusType
_ENDINGS = {Ending.TIMEOUT: (_PS.TIMEOUT, "TIMEOUT"), Ending.ABORT: (_PS.ABORT, "ABORT")}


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
        self._si = si
        self._engine = LazyPRMEngine(si, options, rng)
        self._pd_states: list[Any] = []
        self.last_path: np.ndarray | None = None
        self.last_status = "UNKNOWN"

    # ------------------------------------------------------------------ configuration
    @property
    def options(self) -> LazyPRMOptions:
        """The options this planner was built with."""
        return self._engine.options

    @property
    def stats(self) -> LazyPRMStats:
        """What the last ``solve`` spent."""
        return self._engine.stats

    @property
    def seed_history(self) -> list[tuple[str, np.ndarray]]:
        """Per enhancement round: (kind, seed centres), kind collision | vertex: the points nodes were sampled
        around."""
        return self._engine.seed_history

    @property
    def roadmap(self) -> Graph:
        """The lazy roadmap (``graph.Graph``: nodes, edges, their states and verified points), for inspection."""
        return self._engine.roadmap

    @property
    def engine(self) -> LazyPRMEngine:
        """The algorithm's steps and state (``engine.LazyPRMEngine``)."""
        return self._engine

    def set_rng(self, rng: np.random.Generator) -> None:
        """Replace the random generator (e.g. one seeded per query)."""
        self._engine.set_rng(rng)

    def set_events(self, events: PlannerEvents | None) -> None:
        """Subscribe a ``PlannerEvents`` receiver (``None``: nobody)."""
        self._engine.set_events(events)

    def set_vertex_seeds(self, seeds: np.ndarray | Callable[[], np.ndarray] | None) -> None:
        """Obstacle-vertex seeds in configuration space (k, n), or a callable computing them on first use."""
        self._engine.set_vertex_seeds(seeds)

    @property
    def range(self) -> float:
        """The connection radius in use (cost metric)."""
        return self._engine.range

    @property
    def certificate(self) -> dict[str, Any]:
        """What every path this planner returns was proved at (the direct motion included).

        ``exact``: the checker's segment test is exact (point2d): the segments are free, continuously.
        Otherwise ``resolution`` (``certify_step``; with ``final_min_step_check`` off, ``min_step`` when
        ``variable_step`` is off, else ``None``: only the search's step f_ss(n), an ablation) in the norm ``norm``:
        ``max`` (max-norm joint step, servoplan's spaces) or ``l2`` (the space's distance, a user's OMPL space:
        ``certify_step`` defaults to its longest valid segment, so the points checked are exactly those of OMPL's
        ``DiscreteMotionValidator``: ``si.checkMotion`` passes on every segment). ``swept``: on an arm with a padded
        tester the stretches between those points are cleared by padded-clearance interval tests (continuous).
        ``continuous``: every segment is proven free everywhere (the checker's ``certify_segment``: the default
        checker of arms); ``resolution`` is then the width of the certificate's cells before they are halved.
        """
        o, v = self.options, self._engine.validity
        if o.final_min_step_check:
            res: float | None = o.certify_step
        else:
            res = None if o.variable_step else o.min_step
        continuous = bool(o.final_min_step_check and self._engine.continuous_proof() is not None)
        return {"exact": bool(v.exact), "resolution": None if v.exact else res, "norm": self._engine.step_norm,
                "swept": bool(o.swept_certify and not v.exact and (continuous or v.swept() is not None)),
                "continuous": continuous}

    # ------------------------------------------------------------------ OMPL life cycle
    def setup(self) -> None:
        """OMPL set-up (nothing to precompute)."""
        super().setup()

    def clear(self) -> None:
        """Forget everything: roadmap, seeds, cached solutions."""
        super().clear()
        self._engine.reset()
        self._pd_states = []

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
        return self._engine.roadmap_size

    def roadmap_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Live roadmap: vertices (V, n), node states (V,), edges (E, 2) into vertices, edge states (E,)."""
        return self._engine.roadmap_arrays()

    def edge_info(self, u: int, v: int) -> dict[str, Any]:
        """State of the edge between internal nodes u and v: state, finest verified step, points checked."""
        return self._engine.edge_info(u, v)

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

    # ------------------------------------------------------------------ solve
    def _status(self, kind: Any, name: str) -> ob.PlannerStatus:
        self.last_status = name
        return ob.PlannerStatus(kind)

    def solve(self, ptc: ob.PlannerTerminationCondition) -> ob.PlannerStatus:
        """Plan from the problem's start to its goal state until ``ptc`` says stop (polled in every loop)."""
        eng = self._engine
        t_start = time.perf_counter()
        eng.stats = st = LazyPRMStats()
        checks0 = eng.checks()
        self.last_path = None
        try:
            return self._solve(ptc, st)
        finally:
            st.collision_checks = eng.checks() - checks0
            st.nodes, st.edges = eng.roadmap_size
            st.extra["time_s"] = time.perf_counter() - t_start
            if eng.user_space:
                kernels.note_user_solve(st.extra["time_s"])

    def _solve(self, ptc: StopCondition, st: LazyPRMStats) -> ob.PlannerStatus:
        """The steps of one query: its end configurations, their roadmap nodes, a remembered answer, then the
        search-and-check loop."""
        eng = self._engine
        ends = self._query_configurations(ptc, st)
        if isinstance(ends, ob.PlannerStatus):
            return ends
        st.reused_roadmap = eng.roadmap.n > 0  # nodes (and verified edges) kept from earlier queries
        if eng.options.direct:
            td = time.perf_counter()
            path, stopped = eng.direct(*ends, ptc)
            st.direct_s += time.perf_counter() - td
            if path is not None:
                eng.emit_roadmap()  # listeners see what was checked: the two nodes and the direct edge
            if stopped:
                return self._status(*_ENDINGS[Ending.TIMEOUT])
            if path is not None:
                return self._succeed(path)
        s, t = eng.query_roadmap(*ends)
        memo = eng.remembered(s, t)
        if memo is not None:
            return self._succeed(memo)
        if s == t:
            return self._succeed([s, s])
        ending, path = eng.search_and_check(s, t, ptc)
        if ending is Ending.SOLVED and path is not None:
            return self._succeed(path)
        return self._status(*_ENDINGS[ending])

    def _query_configurations(self, ptc: StopCondition,
                              st: LazyPRMStats) -> tuple[np.ndarray, np.ndarray] | ob.PlannerStatus:
        """The query's start and goal configurations, or the status that refuses them (no valid start, no goal,
        an invalid goal)."""
        pis = self.getPlannerInputStates()
        pis.restart()
        # the first valid start (OMPL checks it with the space's validity checker); not read with
        # ProblemDefinition.getStartState: in these bindings it returns an owning object, and dropping it frees the
        # problem's start state (a crash at the next solve)
        s_state = pis.nextStart()
        if s_state is None:
            log.warning("%s: no valid start state", self.getName())
            return self._status(_PS.INVALID_START, "INVALID_START")
        q_s = array_from_state(s_state, self._engine.dimension)
        # a GoalState's state is read directly and checked here once (nextGoal would check it through the Python
        # validity callback first, ~40 us); other goals are sampled through PlannerInputStates
        goal = self.getProblemDefinition().getGoal()
        g_state = goal.getState() if isinstance(goal, ob.GoalState) else pis.nextGoal(ptc)
        if g_state is None:
            log.warning("%s: no goal state (a GoalState or a sampleable goal region is needed)", self.getName())
            return self._status(_PS.INVALID_GOAL, "INVALID_GOAL")
        q_g = array_from_state(g_state, self._engine.dimension)
        tc = time.perf_counter()
        g_ok = bool(self._engine.validity.valid(q_g))
        st.collision_s += time.perf_counter() - tc
        if not g_ok:
            log.info("%s: goal state is invalid", self.getName())
            return self._status(_PS.INVALID_GOAL, "INVALID_GOAL")
        return q_s, q_g

    def _succeed(self, path: list[int]) -> ob.PlannerStatus:
        """Hand the path (node ids) to OMPL's problem definition and keep it as ``last_path``."""
        g = self._engine.roadmap
        P = g.Q[path].copy()
        if len(path) == 2 and path[0] == path[1]:
            P = P[:1].repeat(2, axis=0)
        self.last_path = P
        self._engine.events.candidate(P.copy(), True)
        geo = og.PathGeometric(self._si)
        tmp = self._si.allocState()
        for q in P.tolist():
            for i, v in enumerate(q):
                tmp[i] = v
            geo.append(tmp)  # PathGeometric stores a copy
        self.getProblemDefinition().addSolutionPath(geo)
        return self._status(_PS.EXACT_SOLUTION, "EXACT_SOLUTION")


__all__ = ["RANGE_FACTOR", "LazyPRM"]
