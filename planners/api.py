"""``plan(request)``: one planning query end to end (checker, OMPL set-up, planner, smoothing, result JSON).

Resolution claim: every segment of a returned path has been verified collision-free at the points
q0 + (i/n)(q1 - q0), n = ceil(max|q1 - q0| / r) with r = ``stats.resolution`` (max-norm, rad): 0.002 for the
Lazy PRM (its ``certify_step``), 0.01 (the contract's default, the shared motion validator) for OMPL's planners
and the plain lazy PRM; exact segment tests for point2d. A Lazy PRM run with ``final_min_step_check`` off
(an ablation) is re-checked here at that resolution and reported as ``PLANNING_FAILED`` if it collides: the API
never returns a colliding path.

``RoadmapCache`` keeps, per robot + scene digest (+ bounds), the collision checker and OMPL context, and per
planner name + options the Lazy PRM with its roadmap (multi-query: ``clearQuery`` between queries), plus the
results of answered queries (a repeated query is answered from it). Long-lived callers (service workers,
missions) keep one cache; ``plan(request)`` without one is a cold query.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from servoplan.planners import registry
from servoplan.planners.lazy_prm import LazyPRM, kernels, lane, warm_imports
from servoplan.planners.lazy_prm.certify import continuous_cells
from servoplan.planners.ompl_bridge import DEFAULT_STEP, PlanningContext, make_context, path_array
from servoplan.planners.problem import PlanRequest, PlanResult
from servoplan.planners.smoothing import path_length, simplify
from servoplan.robot.checking.protocol import (
    CertifyingChecker,
    Checker,
    PairNamingChecker,
    SphereTableChecker,
    provides,
)

if TYPE_CHECKING:
    from servoplan.robot.model import RobotModel

log = logging.getLogger(__name__)

_PS = ob.PlannerStatus.PlannerStatusType
#: configurations sampled (once per scene) to map obstacle vertices to joint space for the 6-D vertex seeds
VERTEX_SAMPLES = 1500
#: a sampled configuration is a vertex seed when its tool point lies within this distance (m) of a vertex
VERTEX_RADIUS = 0.20
#: step (rad, max-norm) of the quick pre-check of a smoothing shortcut before its full check at DEFAULT_STEP
COARSE_STEP = 0.16


@dataclass
class _SceneEntry:
    checker: Checker
    ctx: PlanningContext
    vertex_seeds: np.ndarray | None = None


@dataclass
class _PlannerEntry:
    planner: LazyPRM
    results: dict[tuple, tuple[np.ndarray, dict[str, Any]]] = field(default_factory=dict)


class RoadmapCache:
    """Checkers, OMPL contexts and warm Lazy PRM roadmaps kept across queries (LRU, ``max_entries`` each).

    Keys: robot (name + URDF/SRDF paths) + scene digest (+ bounds for point2d) for checkers; that + planner
    name + options for roadmaps. A changed scene gives a new key, so stale validity flags are never reused.

    ``checker_factory(request)`` builds the arm checker of a new scene (default:
    ``servoplan.robot.checking.factory.default_checker``: the staged mesh checker for mesh robots, the plain exact
    checker otherwise; ``SERVOPLAN_CHECKER=spheres`` for the sphere stage, same verdicts); every planner of every
    query on that cache goes through it. ``point2d`` always uses the exact ``PlanarChecker``.
    ``motion_step`` is the max-norm resolution of the OMPL motion validator shared by OMPL's planners (rad).
    """

    def __init__(self, max_entries: int = 8, checker_factory: Callable[..., Checker] | None = None,
                 motion_step: float = DEFAULT_STEP) -> None:
        self.max_entries = int(max_entries)
        self.checker_factory = checker_factory
        self.motion_step = float(motion_step)
        self._scenes: OrderedDict[tuple, _SceneEntry] = OrderedDict()
        self._planners: OrderedDict[tuple, _PlannerEntry] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    @staticmethod
    def scene_key(request: PlanRequest) -> tuple:
        """The checker key of a request."""
        bounds = None if request.bounds is None else tuple(np.asarray(request.bounds).ravel().tolist())
        return (request.robot_key, request.scene.digest(), bounds)

    @staticmethod
    def planner_key(request: PlanRequest, scene_key: tuple | None = None) -> tuple:
        """The roadmap key of a request (``scene_key``: its already computed ``scene_key``, to save the digest)."""
        opts = json.dumps(request.planner_options or {}, sort_keys=True, default=str)
        return (*(RoadmapCache.scene_key(request) if scene_key is None else scene_key), request.planner, opts)

    def scene(self, request: PlanRequest, key: tuple | None = None) -> _SceneEntry:
        """The (possibly cached) checker + context for the request's robot and scene (``key``: its ``scene_key``)."""
        key = self.scene_key(request) if key is None else key
        with self._lock:
            entry = self._scenes.get(key)
            if entry is not None:
                self._scenes.move_to_end(key)
                return entry
        entry = _build_scene(request, self.checker_factory, self.motion_step)
        with self._lock:
            self._scenes[key] = entry
            while len(self._scenes) > self.max_entries:
                self._scenes.popitem(last=False)
        return entry

    def planner(self, request: PlanRequest, key: tuple | None = None) -> _PlannerEntry | None:
        """The cached roadmap planner for this request, or ``None`` (``key``: its ``planner_key``)."""
        key = self.planner_key(request) if key is None else key
        with self._lock:
            entry = self._planners.get(key)
            if entry is None:
                self.misses += 1
                return None
            self.hits += 1
            self._planners.move_to_end(key)
            return entry

    def put_planner(self, request: PlanRequest, entry: _PlannerEntry, key: tuple | None = None) -> None:
        """Keep a roadmap planner for later queries (``key``: its ``planner_key``)."""
        key = self.planner_key(request) if key is None else key
        with self._lock:
            self._planners[key] = entry
            while len(self._planners) > self.max_entries:
                self._planners.popitem(last=False)

    @property
    def roadmaps(self) -> int:
        """How many roadmap planners the cache holds."""
        return len(self._planners)

    def clear(self) -> None:
        """Forget everything."""
        with self._lock:
            self._scenes.clear()
            self._planners.clear()


def _build_scene(request: PlanRequest, checker_factory: Callable[..., Checker] | None = None,
                 motion_step: float = DEFAULT_STEP) -> _SceneEntry:
    warm_imports(2 if request.planar else 6)
    if request.planar:
        from servoplan.robot.checking.planar import PlanarChecker

        checker = PlanarChecker(request.bounds, request.scene.polygons)
    else:
        from servoplan.robot.checking.factory import default_checker

        if checker_factory is not None:
            checker = checker_factory(request)
        else:
            checker = default_checker(request.robot, request.scene, base_dir=request.base_dir)
        if provides(checker, CertifyingChecker):
            checker.swept_certifier()  # part of the checker's set-up (padded models for the Lazy PRM's final check)
    return _SceneEntry(checker=checker, ctx=make_context(checker, motion_step))


def arm_vertex_seeds(robot: RobotModel, checker: Checker, rng: np.random.Generator, samples: int = VERTEX_SAMPLES,
                     radius: float = VERTEX_RADIUS) -> np.ndarray:
    """Joint-space seeds for the obstacle vertices of an arm's scene (IK-free mapping), (k, nq).

    Samples ``samples`` configurations uniformly in the joint limits, computes the tool frame's position for
    each (forward kinematics), and for every obstacle vertex keeps the sampled configuration whose tool point
    is nearest to it, if closer than ``radius`` (m). Those configurations put the tool next to the vertex: the
    enhancement then samples nodes around them (``seed_spread``), i.e. where paths must bend around corners.
    """
    V = np.asarray(checker.obstacle_vertices(), dtype=float).reshape(-1, 3)
    if V.shape[0] == 0:
        return np.zeros((0, robot.nq))
    Q, tree = _tool_samples(robot, rng, samples)
    dist, best = tree.query(V, k=1, distance_upper_bound=radius)  # nearest tip point per vertex
    return Q[np.unique(best[np.isfinite(dist)])]


#: ``_tool_samples``' kept samples, per robot, seed and count (a few robots per process)
_TOOL_SAMPLES: dict[tuple[Any, ...], tuple[np.ndarray, Any]] = {}


def _tool_samples(robot: RobotModel, rng: np.random.Generator, samples: int) -> tuple[np.ndarray, Any]:
    """``samples`` configurations drawn from ``rng`` and a k-d tree of their tool points. They depend on the robot
    and the generator's state alone, not on the scene, so they are kept per robot, generator state and count: a
    new scene pays only its vertices' lookups (~0.1 ms, against ~3 ms to draw and place 1 500 samples)."""
    key = (robot.key, robot.lower.tobytes(), robot.upper.tobytes(), samples, repr(rng.bit_generator.state))
    kept = _TOOL_SAMPLES.get(key)
    if kept is None:
        from scipy.spatial import cKDTree

        from servoplan.robot.kinematics import frame_positions

        Q = robot.random_configurations(rng, samples)
        kept = (Q, cKDTree(frame_positions(robot, Q)))
        if len(_TOOL_SAMPLES) >= 16:
            _TOOL_SAMPLES.clear()
        _TOOL_SAMPLES[key] = kept
    return kept


class _SafeEvents:
    """Forward planner events to a receiver that may implement only some of them."""

    def __init__(self, target: Any) -> None:
        self._t = target

    def _call(self, name: str, *args: Any) -> None:
        fn = getattr(self._t, name, None) if self._t is not None else None
        if fn is not None:
            try:
                fn(*args)
            except Exception:  # a viewer failing must not fail the plan
                log.exception("planner event %s failed", name)

    def roadmap(self, vertices: np.ndarray, edges: np.ndarray, edge_state: np.ndarray) -> None:
        self._call("roadmap", vertices, edges, edge_state)

    def candidate(self, path: np.ndarray, valid: bool) -> None:
        self._call("candidate", path, valid)

    def seeds(self, points: np.ndarray, kind: str) -> None:
        self._call("seeds", points, kind)

    def solution(self, path: np.ndarray) -> None:
        self._call("solution", path)


_OMPL_SEED_LOCK = threading.Lock()


def seed_ompl(seed: int) -> None:
    """Make the next OMPL planner's run repeatable from ``seed``.

    An OMPL planner and its samplers draw from RNGs that OMPL's global seed generator seeds when they are
    created; resetting that generator just before the planner is built fixes every draw of the run. OMPL logs
    that generation "already started" (silenced here): plans built at the same time in one process share the
    generator, so only a plan built alone repeats exactly.
    """
    with _OMPL_SEED_LOCK:
        level = ou.getLogLevel()
        ou.setLogLevel(ou.LogLevel.LOG_NONE)
        try:
            ou.RNG.setSeed(int(seed) % 0xFFFFFFFE + 1)  # OMPL takes a non-zero 32-bit seed
        finally:
            ou.setLogLevel(level)


START_IN_COLLISION = "the start configuration is in collision"
GOAL_IN_COLLISION = "the goal configuration is in collision"


def _ptc(entry: registry.PlannerInfo, budget: float, should_stop: Callable[[], bool] | None) -> Any:
    if not entry.python_ptc:  # multi-threaded OMPL planners deadlock on Python callables
        return ob.timedPlannerTerminationCondition(max(0.0, budget))
    deadline = time.monotonic() + budget
    if should_stop is None:
        return ob.PlannerTerminationCondition(lambda: time.monotonic() >= deadline)
    return ob.PlannerTerminationCondition(lambda: time.monotonic() >= deadline or bool(should_stop()))


def _result(status: str, message: str, planner: str, t0: float, checker: Checker, checks0: int,
            stages: dict[str, float] | None = None, path: np.ndarray | None = None, **extra: Any) -> PlanResult:
    stats: dict[str, Any] = {
        "planner": planner,
        "time_s": time.perf_counter() - t0,
        "collision_checks": _checks(checker) - checks0 if checker is not None else 0,
        "path_nodes": 0 if path is None else int(path.shape[0]),
        "path_length": 0.0 if path is None else path_length(path),
        "stages_s": dict(stages or {}),
        "resolution": DEFAULT_STEP,  # overridden by the planner's certified resolution when finer
    }
    stats.update(extra)
    return PlanResult(status=status, message=message, path=path, stats=stats)


def _checks(checker: Checker) -> int:
    c = checker.counters
    return int(c.configs) + (int(c.motions) if checker.exact_motions else 0)


@dataclass
class _Query:
    """One ``plan()`` call's context: what every step reads, and ``done`` to build its result."""

    request: PlanRequest
    entry: registry.PlannerInfo
    scene: _SceneEntry
    skey: tuple
    cache: RoadmapCache | None
    events: _SafeEvents
    rng: np.random.Generator
    t0: float
    checks0: int
    setup_s: float

    @property
    def checker(self) -> Checker:
        return self.scene.checker

    def done(self, status: str, message: str, **kw: Any) -> PlanResult:
        return _result(status, message, self.entry.name, self.t0, self.checker, self.checks0, setup_s=self.setup_s,
                       **kw)


def plan(request: PlanRequest, cache: RoadmapCache | None = None, events: Any = None,
         should_stop: Callable[[], bool] | None = None) -> PlanResult:
    """Solve one planning query.

    Parameters
    ----------
    request : a validated ``PlanRequest``.
    cache : a ``RoadmapCache`` kept by the caller for warm (multi-query) roadmaps; ``None`` = cold.
    events : a ``PlannerEvents`` receiver (the viewer), optional.
    should_stop : polled with the time limit; ``True`` stops the planner (reported as ``TIMED_OUT``,
        message ``cancelled``). OMPL's PRM/PRMstar only honour the time limit.

    Returns
    -------
    PlanResult with the contract's status names; ``time_s`` covers IK, planning and smoothing (the collision
    checker's construction is reported separately as ``setup_s``).
    """
    q = _open_query(request, cache, events)
    goal = _goal_configuration(q)
    if isinstance(goal, PlanResult):
        return goal
    start = np.asarray(request.start, dtype=float)
    pentry, cached = _cached_answer(q, start, goal)
    if cached is not None:
        return _time_parameterize(q, cached)
    refused = _refuse_endpoints(q, start, goal)
    if refused is not None:
        return refused
    planner, pentry = _prepare_planner(q, pentry, events is not None)
    ss, kind, stages, extra = _run_planner(q, planner, start, goal, should_stop)
    if kind != _PS.EXACT_SOLUTION or not ss.haveExactSolutionPath():
        return _failure(q, kind, start, goal, stages, extra, should_stop)
    # (a Lazy PRM keeps its path as an array: the same values as the OMPL path it added, without the conversion)
    P = planner.last_path.copy() if isinstance(planner, LazyPRM) else path_array(ss.getSolutionPath(), q.scene.ctx.nq)
    P[0], P[-1] = start, goal
    resolution, recheck = _claimed_resolution(planner, q.scene.ctx)
    extra["resolution"] = resolution
    continuous = isinstance(planner, LazyPRM) and not recheck and bool(planner.certificate.get("continuous"))
    extra["continuous"] = continuous
    seg_ok = _segment_test(q.checker, resolution, planner.engine.continuous_proof() if continuous else None)
    if recheck:
        bad = _recheck(P, seg_ok, stages)
        if bad is not None:
            return q.done("PLANNING_FAILED", f"the path's segment {bad} collides at {resolution} rad "
                          "(the planner did not certify it: final_min_step_check is off)", stages=stages,
                          uncertified_collision=True, **extra)
    P = _smooth(q, planner, P, seg_ok, stages, extra)
    if pentry is not None:
        pentry.results[(start.tobytes(), goal.tobytes(), request.seed, request.simplify)] = (
            P.copy(), {"stages_s": dict(stages), "resolution": resolution, "continuous": continuous})
    q.events.solution(P.copy())
    return _time_parameterize(q, q.done("SUCCESS", "", path=P, stages=stages, **extra))


def _open_query(request: PlanRequest, cache: RoadmapCache | None, events: Any) -> _Query:
    """The planner's registry entry and the scene's checker (cached, or built now: ``setup_s``); the clock and the
    check counter start after that."""
    t_setup = time.perf_counter()
    entry = registry.info(request.planner)
    skey = RoadmapCache.scene_key(request)  # the scene digest, computed once per query
    sc = (cache or RoadmapCache()).scene(request, key=skey)
    if entry.name.startswith("lazyprm") and kernels.wanted() and provides(sc.checker, SphereTableChecker):
        lane.load()  # (once per process, outside the query's clock)
    setup_s = time.perf_counter() - t_setup
    return _Query(request=request, entry=entry, scene=sc, skey=skey, cache=cache, events=_SafeEvents(events),
                  rng=np.random.default_rng(request.seed), t0=time.perf_counter(), checks0=_checks(sc.checker),
                  setup_s=setup_s)


def _goal_configuration(q: _Query) -> np.ndarray | PlanResult:
    """The goal as a joint vector: given, or solved by IK from ``goal_pose`` (collision-free)."""
    request = q.request
    goal = request.goal
    if goal is None:
        from servoplan.robot.kinematics import IKOptions, ik

        gp = request.goal_pose
        assert gp is not None
        res = ik(request.robot, gp.T, frame=gp.link, q0=request.start, rng=q.rng, is_valid=q.checker.is_valid,
                 options=IKOptions(time_limit=max(0.05, 0.5 * request.allowed_planning_time)))
        if not res.success:
            return q.done("NO_IK_SOLUTION",
                          f"no collision-free IK solution for goal_pose (residual {res.residual:.3g})")
        goal = np.asarray(res.q, dtype=float)
    return goal


def _cached_answer(q: _Query, start: np.ndarray, goal: np.ndarray) -> tuple[_PlannerEntry | None, PlanResult | None]:
    """The cached roadmap planner of a Lazy PRM query, and the answer when this very query was answered on it
    before (its endpoints were valid then): returned as ``repeated``, without planning."""
    request, cache = q.request, q.cache
    if not (q.entry.lazy and cache is not None):
        return None, None
    pentry = cache.planner(request, key=RoadmapCache.planner_key(request, q.skey))
    if pentry is None:
        return None, None
    hit = pentry.results.get((start.tobytes(), goal.tobytes(), request.seed, request.simplify))
    if hit is None:
        return pentry, None
    P, extra0 = hit
    q.events.solution(P.copy())
    return pentry, q.done("SUCCESS", "", path=P.copy(), stages=extra0["stages_s"], repeated=True,
                          resolution=extra0["resolution"], continuous=extra0["continuous"])


def _refuse_endpoints(q: _Query, start: np.ndarray, goal: np.ndarray) -> PlanResult | None:
    """Start and goal outside the limits (limits first: GOAL_STATE_INVALID is "outside limits"), or, for OMPL's
    planners, in collision (the Lazy PRM checks its start and goal itself, before it builds anything: its statuses
    are mapped in ``_failure``)."""
    checker = q.checker
    lo, hi = np.asarray(checker.lower), np.asarray(checker.upper)
    if (start < lo).any() or (start > hi).any():
        return q.done("INVALID_REQUEST", "start is outside the joint limits")
    if (goal < lo).any() or (goal > hi).any():
        return q.done("GOAL_STATE_INVALID", "goal is outside the joint limits")
    if not q.entry.lazy and not checker.is_valid(start):
        return q.done("START_STATE_IN_COLLISION", START_IN_COLLISION + _colliding(checker, start))
    if not q.entry.lazy and not checker.is_valid(goal):
        return q.done("GOAL_IN_COLLISION", GOAL_IN_COLLISION + _colliding(checker, goal))
    return None


def _prepare_planner(q: _Query, pentry: _PlannerEntry | None, listening: bool) -> tuple[ob.Planner,
                                                                                        _PlannerEntry | None]:
    """The planner for this query: the cached Lazy PRM (or a new one, cached), seeded and given this query's vertex
    seeds and events; or a new OMPL planner after seeding OMPL's generator."""
    request, cache, name = q.request, q.cache, q.entry.name
    if not q.entry.lazy:
        seed_ompl(request.seed)
        return registry.make_planner(name, q.scene.ctx.si, request.planner_options), pentry
    if pentry is None:
        pentry = _PlannerEntry(planner=registry.make_planner(name, q.scene.ctx.si, request.planner_options, rng=q.rng))
        if cache is not None:
            cache.put_planner(request, pentry, key=RoadmapCache.planner_key(request, q.skey))
    planner = pentry.planner
    planner.set_rng(q.rng)
    planner.set_events(q.events if listening else None)  # no receiver: no roadmap copies
    if request.planar:
        planner.set_vertex_seeds(q.checker.obstacle_vertices())
    else:
        planner.set_vertex_seeds(_lazy_vertex_seeds(q.scene, request, q.checker))
    planner.clearQuery()
    return planner, pentry


def _run_planner(q: _Query, planner: ob.Planner, start: np.ndarray, goal: np.ndarray,
                 should_stop: Callable[[], bool] | None) -> tuple[og.SimpleSetup, Any, dict[str, float],
                                                                   dict[str, Any]]:
    """Solve with the time left; returns the set-up, OMPL's status kind, the stage times and the planner's counts."""
    ctx = q.scene.ctx
    ss = og.SimpleSetup(ctx.si)
    ss.setPlanner(planner)
    ss.setStartAndGoalStates(ctx.state(start), ctx.state(goal))
    budget = q.request.allowed_planning_time - (time.perf_counter() - q.t0)
    ts = time.perf_counter()
    status = ss.solve(_ptc(q.entry, budget, should_stop))
    solve_s = time.perf_counter() - ts
    stages: dict[str, float] = {}
    extra: dict[str, Any] = {}
    if isinstance(planner, LazyPRM):
        stages = planner.stats.stages()
        extra = {"candidates": planner.stats.candidates, "enhancements": planner.stats.enhancements,
                 "roadmap_nodes": planner.stats.nodes, "roadmap_edges": planner.stats.edges,
                 "warm": planner.stats.reused_roadmap, "direct": planner.stats.direct,
                 **{k: planner.stats.extra[k] for k in ("raw_path_nodes", "enhancement_nodes", "enhancement_seeds")
                    if k in planner.stats.extra}}
        planner.set_events(None)
    else:
        stages = {"solve": solve_s}
    return ss, status.getStatus(), stages, extra


def _failure(q: _Query, kind: Any, start: np.ndarray, goal: np.ndarray, stages: dict[str, float],
             extra: dict[str, Any], should_stop: Callable[[], bool] | None) -> PlanResult:
    """The contract's status for a solve that found no exact solution."""
    request = q.request
    cancelled = should_stop is not None and bool(should_stop())
    if kind in (_PS.TIMEOUT, _PS.APPROXIMATE_SOLUTION) or cancelled:
        msg = "cancelled" if cancelled else f"no solution within {request.allowed_planning_time:g} s"
        return q.done("TIMED_OUT", msg, stages=stages, **extra)
    if kind == _PS.INVALID_START:
        return q.done("START_STATE_IN_COLLISION", START_IN_COLLISION + _colliding(q.checker, start), stages=stages,
                      **extra)
    if kind == _PS.INVALID_GOAL:
        return q.done("GOAL_IN_COLLISION", GOAL_IN_COLLISION + _colliding(q.checker, goal), stages=stages, **extra)
    return q.done("PLANNING_FAILED", f"planner status {kind.name}", stages=stages, **extra)


def _colliding(checker: Checker, q: np.ndarray, limit: int = 4) -> str:
    """``": link_a vs link_b, ..."``: the link pairs in contact at ``q`` (up to ``limit``, then a count), or ``""``
    when the checker cannot name pairs (point2d) or finds none."""
    if not provides(checker, PairNamingChecker):
        return ""
    names = list(dict.fromkeys(f"{p.first_link} vs {p.second_link}" for p in checker.colliding_pairs(q)))
    if not names:
        return ""
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ": " + ", ".join(names[:limit]) + more


def _claimed_resolution(planner: ob.Planner, ctx: PlanningContext) -> tuple[float, bool]:
    """The resolution every segment is verified at, and whether ``plan()`` must re-check the path at it: the
    planner's own claim, else the motion validator's (the contract's 0.01 unless the cache was built with a finer
    ``motion_step``)."""
    resolution = ctx.step
    recheck = False
    if isinstance(planner, LazyPRM):
        o = planner.options
        if o.final_min_step_check:
            resolution = o.certify_step
        elif not o.variable_step:
            resolution = o.min_step  # every edge was verified at the fixed step
        else:
            recheck = True  # ablation: verified only at f_ss(n)
        if resolution > ctx.step:
            resolution, recheck = ctx.step, True
    return resolution, recheck


def _segment_test(checker: Checker, resolution: float,
                  proof: Callable[..., float | None] | None = None) -> Callable[[np.ndarray, np.ndarray], bool]:
    """A segment test at ``resolution``: coarse points first (cheap rejection of most failing shortcuts), then every
    point at the resolution; with ``proof`` (the Lazy PRM's continuous certificate, ``continuous_proof``) that
    certificate on cells of the resolution, as the Lazy PRM certifies its edges, so that a smoothed path keeps it."""
    if proof is not None:
        cells = continuous_cells(resolution)

        def proven(a: np.ndarray, b: np.ndarray) -> bool:
            return proof(a, b, *cells) is None

        return proven

    def seg_ok(a: np.ndarray, b: np.ndarray) -> bool:
        n = int(np.ceil(np.max(np.abs(b - a)) / COARSE_STEP))
        if n > 1 and not checker.exact_motions:
            ts = np.arange(1, n) / n
            if not np.all(checker.is_valid_batch(a + ts[:, None] * (b - a))):
                return False
        return bool(checker.check_motion(a, b, resolution))

    return seg_ok


def _recheck(P: np.ndarray, seg_ok: Callable[[np.ndarray, np.ndarray], bool], stages: dict[str, float]) -> int | None:
    """Certify a Lazy PRM path the planner did not verify at the claimed resolution (ablations): the first colliding
    segment, or ``None``."""
    tc = time.perf_counter()
    bad = next((i for i in range(P.shape[0] - 1) if not seg_ok(P[i], P[i + 1])), None)
    stages["certify"] = time.perf_counter() - tc
    return bad


def _smooth(q: _Query, planner: ob.Planner, P: np.ndarray, seg_ok: Callable[[np.ndarray, np.ndarray], bool],
            stages: dict[str, float], extra: dict[str, Any]) -> np.ndarray:
    """Smoothing, every new segment verified at the claimed resolution. A Lazy PRM with ``shortcut`` has already
    reduced its path greedily with certified segments: retrying the same pairs here would only repeat failed
    checks, so its path is returned as is."""
    reduced = isinstance(planner, LazyPRM) and planner.options.shortcut
    if q.request.simplify and P.shape[0] > 2 and not reduced:
        tsm = time.perf_counter()
        P, sm = simplify(P, seg_ok, q.rng)
        stages["smoothing"] = time.perf_counter() - tsm
        extra["shortcuts"] = sm.accepted
    return P


def _time_parameterize(q: _Query, result: PlanResult) -> PlanResult:
    """The timed trajectory of a successful plan when the problem asked for one (``trajectory: {rate_hz}``):
    TOPP-RA under the request's limits, certified with the query's checker (``servoplan.planners.trajectory``);
    its time is the ``trajectory`` stage and part of ``time_s``."""
    request = q.request
    if request.trajectory_rate is None or not result.success or result.path is None:
        return result
    from servoplan.planners.trajectory import joint_names_for, parameterize

    P = np.asarray(result.path, dtype=float)
    traj = parameterize(P, request.velocity_limit, request.acceleration_limit, request.trajectory_rate,
                        stop_at_waypoints=request.stop_at_waypoints, checker=q.checker,
                        joint_names=joint_names_for(request.robot, P.shape[1]))
    result.trajectory = traj
    result.stats.setdefault("stages_s", {})["trajectory"] = traj.time_s
    result.stats["time_s"] = float(result.stats.get("time_s", 0.0)) + traj.time_s
    return result


def _lazy_vertex_seeds(sc: _SceneEntry, request: PlanRequest, checker: Checker) -> Callable[[], np.ndarray]:
    """A callable computing (once per scene entry) the arm's joint-space vertex seeds on first use."""

    def compute() -> np.ndarray:
        if sc.vertex_seeds is None:
            sc.vertex_seeds = arm_vertex_seeds(request.robot, checker, np.random.default_rng(0))
        return sc.vertex_seeds

    return compute


def plan_json(data: Any, base_dir: Any = None, cache: RoadmapCache | None = None) -> dict[str, Any]:
    """Parse, plan and return the result JSON (convenience for scripts)."""
    return plan(PlanRequest.from_json(data, base_dir=base_dir), cache=cache).to_json()


__all__ = ["RoadmapCache", "arm_vertex_seeds", "plan", "plan_json"]
