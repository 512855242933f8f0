"""The only place where planners meet a collision checker: OMPL state space, validity checker, motion validator.

Every planner (ours and OMPL's) runs on the ``SpaceInformation`` built here, so they all see the same
validity checker and the same motion validator:

Motion resolution
    ``MaxNormMotionValidator`` checks q0 -> q1 at the points q0 + (i/n)(q1 - q0), i = 1..n,
    n = ceil(max_i |q1_i - q0_i| / step) with ``step`` = 0.01 rad by default (a **max-norm** step: no joint
    moves more than ``step`` between two checked points). q0 is assumed valid (OMPL's convention). For the
    planar point robot the checker's segment test is exact and ``step`` is not needed. OMPL's own
    ``DiscreteMotionValidator`` steps by the L2 distance instead; it is not used here.

Fast path for our Lazy PRM
    ``CheckerValidity`` (the ``ob.StateValidityChecker``) also exposes numpy methods (``valid_batch``,
    ``exact_first_collision``) so the Lazy PRM can check many interpolated points per call without allocating
    OMPL states (``exact_nodes_and_edges``, ``exact_segments_free``: many exact tests in one vectorised pass,
    point2d). A planner finds them with ``numpy_validity(si)``, which falls back to ``si.isValid`` state by state
    for any other ``SpaceInformation``. Planners see checkers only through ``robot.checking.protocol``'s
    protocols, and the Lazy PRM sees only ``NumpyValidity``.

A user's own OMPL space
    On a ``SpaceInformation`` not built here (``LazyPRM(si)`` over a user's ``RealVectorStateSpace`` and Python
    validity function) there is no servoplan checker and no contract step: ``step_norm(si)`` is ``l2`` (edge points
    spaced by the space's distance, as OMPL's ``DiscreteMotionValidator`` spaces them) and ``space_options(si)``
    sizes the Lazy PRM from the space (``LazyPRMOptions.for_space``: its dimension, maximum extent and longest valid
    segment, i.e. ``si.getStateValidityCheckingResolution()`` x the extent).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from ompl import base as ob
from ompl import util as ou

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking.protocol import (
    CertifyingChecker,
    Checker,
    ExactSegmentChecker,
    IntervalCertifier,
    MotionResult,
    RunChecker,
    SegmentCertifier,
    SegmentTableChecker,
    SphereTableChecker,
    provides,
)

if TYPE_CHECKING:
    from servoplan.planners.lazy_prm.options import LazyPRMOptions

#: the contract's default motion resolution (rad for arms, map units for point2d), max-norm
DEFAULT_STEP = 0.01


def state_from_array(space: ob.StateSpace, q: np.ndarray) -> Any:
    """A newly allocated OMPL state of ``space`` holding ``q`` (n,)."""
    s = space.allocState()
    for i, v in enumerate(np.asarray(q, dtype=float).tolist()):
        s[i] = v
    return s


def array_from_state(state: Any, n: int) -> np.ndarray:
    """The values of an OMPL real-vector state as a float array (n,)."""
    return np.fromiter((state[i] for i in range(n)), dtype=float, count=n)


def path_array(path: Any, n: int) -> np.ndarray:
    """The states of an ``og.PathGeometric`` as an (k, n) array."""
    return np.array([array_from_state(s, n) for s in path.getStates()], dtype=float).reshape(-1, n)


class StopCondition(Protocol):
    """What a planner polls to know when to stop (``ob.PlannerTerminationCondition``)."""

    def eval(self) -> bool:
        """``True``: stop now."""
        ...


class NumpyValidity(Protocol):
    """The Lazy PRM's view of a checker: numpy batches, no OMPL states. ``exact``: the checker's motion tests are
    exact; ``exact_segments``: it also tests many segments exactly in one call (the ``exact_*`` methods answer
    ``None`` otherwise)."""

    exact: bool
    exact_segments: bool

    @property
    def dimension(self) -> int:
        """Configuration dimension."""
        ...

    def valid(self, q: np.ndarray) -> bool:
        """Validity of one configuration (n,)."""
        ...

    def valid_batch(self, Q: np.ndarray) -> np.ndarray:
        """Validity (m,) of configurations (m, n)."""
        ...

    def valid_runs(self, Q: np.ndarray, runs: np.ndarray) -> np.ndarray:
        """Validity (m,) of configurations (m, n) grouped in runs (``runs`` (m,): non-decreasing ids, each run one
        segment's points in walking order), exact up to and including each run's first invalid row; behind it a row
        reported valid is valid, and one reported invalid may be untested (the planner keeps only the points before
        a segment's first collision)."""
        ...

    def exact_first_collision(self, q0: np.ndarray, q1: np.ndarray) -> tuple[bool, float, np.ndarray | None] | None:
        """``(valid, fraction, first_invalid)`` of an exact segment test, or ``None`` if the checker samples."""
        ...

    def exact_segments_free(self, Q0: np.ndarray, Q1: np.ndarray) -> np.ndarray | None:
        """(m,) bool of exact segment tests, or ``None``."""
        ...

    def exact_nodes_and_edges(self, P: np.ndarray, Q0: np.ndarray, Q1: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """``(point_valid, segment_valid, first_invalid)`` in one call, or ``None``."""
        ...

    def swept(self) -> IntervalCertifier | None:
        """The checker's interval certifier, or ``None``."""
        ...

    def continuous(self) -> Callable[[np.ndarray, np.ndarray, float, float, float], float | None] | None:
        """The checker's continuous segment certificate (``SegmentCertifier.certify_segment``), or ``None``."""
        ...

    def sphere_table_checker(self) -> SphereTableChecker | None:
        """The checker when it hands its sphere stage's tables to a compiled caller, or ``None``."""
        ...

    def segment_table_checker(self) -> SegmentTableChecker | None:
        """The checker when it hands its exact segment tables to a compiled caller, or ``None``."""
        ...

    def checks(self) -> int:
        """Checks spent so far."""
        ...


class CheckerValidity(ob.StateValidityChecker):
    """``isValid(state)`` over a servoplan ``Checker`` (``CollisionChecker``, ``FastCollisionChecker`` or
    ``PlanarChecker``), plus the numpy access of ``NumpyValidity``."""

    def __init__(self, si: ob.SpaceInformation, checker: Checker) -> None:
        super().__init__(si)
        self._checker = checker
        self._n = int(checker.nq)
        self.exact = bool(checker.exact_motions)
        self.exact_segments = self.exact and provides(checker, ExactSegmentChecker)
        self._swept: IntervalCertifier | None | bool = False  # not looked up yet
        self._continuous: Callable[[np.ndarray, np.ndarray, float, float, float], float | None] | None | bool = False
        self._runs: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = \
            checker.valid_runs if provides(checker, RunChecker) else None  # type: ignore[attr-defined]

    def isValid(self, state: Any) -> bool:  # noqa: N802 (OMPL's name)
        """Validity of one OMPL state (limits and collisions)."""
        return bool(self._checker.is_valid(array_from_state(state, self._n)))

    # ---- numpy fast path (used by our Lazy PRM through ``numpy_validity``)
    @property
    def dimension(self) -> int:
        """Configuration dimension."""
        return self._n

    def valid(self, q: np.ndarray) -> bool:
        """Validity of one configuration (n,)."""
        return bool(self._checker.is_valid(q))

    def valid_batch(self, Q: np.ndarray) -> np.ndarray:
        """Validity (m,) of configurations (m, n)."""
        if Q.shape[0] == 1:
            return np.array([self._checker.is_valid(Q[0])], dtype=bool)
        return np.asarray(self._checker.is_valid_batch(Q), dtype=bool)

    def valid_runs(self, Q: np.ndarray, runs: np.ndarray) -> np.ndarray:
        """``NumpyValidity.valid_runs``: the checker's own (``SphereCollisionChecker.valid_runs``: coal skips the rows
        behind a run's first collision) when it has one, else ``valid_batch`` (every row tested)."""
        if self._runs is not None:
            return np.asarray(self._runs(Q, runs), dtype=bool)
        return self.valid_batch(Q)

    def exact_first_collision(self, q0: np.ndarray, q1: np.ndarray) -> tuple[bool, float, np.ndarray | None] | None:
        """``(valid, fraction, first_invalid)`` of an exact segment test, or ``None`` if the checker samples."""
        if not self.exact:
            return None
        m = self._checker.first_collision(q0, q1)
        return bool(m.valid), float(m.fraction), m.first_invalid

    def exact_segments_free(self, Q0: np.ndarray, Q1: np.ndarray) -> np.ndarray | None:
        """(m,) bool of exact tests of the segments Q0[i] -> Q1[i] (verdicts only), or ``None`` if the checker
        samples (or has no such test)."""
        c = self._checker
        return np.asarray(c.segments_free(Q0, Q1), dtype=bool) if self.exact and provides(c, ExactSegmentChecker) \
            else None

    def exact_nodes_and_edges(self, P: np.ndarray, Q0: np.ndarray, Q1: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """``(point_valid, segment_valid, first_invalid)`` of points P and exact segments Q0 -> Q1 in one call, or
        ``None`` when the checker has no such combined test."""
        c = self._checker
        if not (self.exact and provides(c, ExactSegmentChecker)):
            return None
        return tuple(np.asarray(x) for x in c.check_points_and_segments(P, Q0, Q1))

    def swept(self) -> IntervalCertifier | None:
        """The checker's padded-clearance interval tester (``checking.swept.SweptCertifier``) or ``None`` (looked up
        once: a runtime protocol check costs ~0.1 ms, a tenth of a direct-motion query)."""
        if self._swept is False:
            c = self._checker
            self._swept = c.swept_certifier() if not self.exact and provides(c, CertifyingChecker) else None
        return self._swept

    def segment_table_checker(self) -> SegmentTableChecker | None:
        """The checker, when its motion tests are exact and it hands their tables to a compiled caller
        (``SegmentTableChecker``); else ``None``."""
        c = self._checker
        return c if self.exact_segments and provides(c, SegmentTableChecker) else None  # type: ignore[return-value]

    def continuous(self) -> Callable[[np.ndarray, np.ndarray, float, float, float], float | None] | None:
        """The checker's ``certify_segment`` (``SegmentCertifier``: a straight motion proven free continuously), or
        ``None`` (looked up once)."""
        if self._continuous is False:
            c = self._checker
            ok = not self.exact and provides(c, SegmentCertifier) and bool(c.certifies_segments)  # type: ignore[attr-defined]
            self._continuous = c.certify_segment if ok else None  # type: ignore[attr-defined]
        return self._continuous

    def sphere_table_checker(self) -> SphereTableChecker | None:
        """The checker, when it hands its sphere stage's tables to a compiled caller (``SphereTableChecker``) and has
        them for this scene; else ``None``."""
        c = self._checker
        if provides(c, SphereTableChecker) and c.sphere_tables() is not None:  # type: ignore[attr-defined]
            return c  # type: ignore[return-value]
        return None

    def checks(self) -> int:
        """Configurations the checker has evaluated so far (its counter), plus exact motion tests."""
        c = self._checker.counters
        return int(c.configs) + (int(c.motions) if self.exact else 0)


class MaxNormMotionValidator(ob.MotionValidator):
    """``checkMotion(s1, s2)`` at a max-norm ``step`` (rad) through the checker's ``first_collision``."""

    def __init__(self, si: ob.SpaceInformation, checker: Checker, step: float = DEFAULT_STEP) -> None:
        super().__init__(si)
        self._checker = checker
        self._n = int(checker.nq)
        self.step = float(step)
        self.valid_count = 0
        self.invalid_count = 0

    def checkMotion(self, s1: Any, s2: Any, *last_valid: Any) -> bool:  # noqa: N802 (OMPL's name)
        """Validity of the straight motion s1 -> s2 (s1 assumed valid); fills ``lastValid`` when OMPL passes it."""
        q0 = array_from_state(s1, self._n)
        q1 = array_from_state(s2, self._n)
        m = self._checker.first_collision(q0, q1, self.step)
        if m.valid:
            self.valid_count += 1
        else:
            self.invalid_count += 1
            if last_valid:
                _fill_last_valid(last_valid[0], m, self._n)
        return bool(m.valid)


def _fill_last_valid(pair: Any, m: MotionResult, n: int) -> None:
    """Best effort: OMPL's ``std::pair<State*, double>`` out-argument (time along the motion, state)."""
    try:
        frac = max(0.0, float(m.fraction) - 1e-9)
        if pair.first is not None:
            for i, v in enumerate(np.asarray(m.last_valid, dtype=float).tolist()):
                pair.first[i] = v
        pair.second = frac
    except (AttributeError, TypeError):
        pass


@dataclass
class PlanningContext:
    """One robot-in-scene as OMPL sees it: the space, the ``SpaceInformation`` and the checker behind them."""

    checker: Checker
    space: ob.RealVectorStateSpace
    si: ob.SpaceInformation
    validity: CheckerValidity
    motion: MaxNormMotionValidator
    step: float

    @property
    def nq(self) -> int:
        """Configuration dimension."""
        return int(self.checker.nq)

    def state(self, q: np.ndarray) -> Any:
        """An OMPL state holding ``q``."""
        return state_from_array(self.space, q)

    def array(self, state: Any) -> np.ndarray:
        """The values of an OMPL state."""
        return array_from_state(state, self.nq)

    def checks(self) -> int:
        """Collision checks spent so far on this checker."""
        return self.validity.checks()

    def segment_valid(self, q0: np.ndarray, q1: np.ndarray, step: float | None = None) -> bool:
        """The straight segment q0 -> q1 is valid at ``step`` (default: this context's resolution)."""
        return bool(self.checker.check_motion(q0, q1, self.step if step is None else step))


def make_context(checker: Checker, step: float = DEFAULT_STEP) -> PlanningContext:
    """Build the OMPL real-vector space (the checker's bounds), ``SpaceInformation``, validity and motion checks.

    Parameters
    ----------
    checker : a ``robot.checking.protocol.Checker`` (``CollisionChecker``, ``FastCollisionChecker``, ``PlanarChecker``).
    step : motion-check resolution, max-norm, rad (map units for point2d), > 0.
    """
    if not (isinstance(step, int | float) and math.isfinite(step) and step > 0):
        raise InvalidRequest("must be a positive number", field="step")
    # OMPL logs "Info:" lines to stdout by default, which would corrupt a caller's JSON on stdout
    if ou.getLogLevel().value < ou.LogLevel.LOG_WARN.value:
        ou.setLogLevel(ou.LogLevel.LOG_WARN)
    n = int(checker.nq)
    lower = np.asarray(checker.lower, dtype=float)
    upper = np.asarray(checker.upper, dtype=float)
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(upper[i]))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    validity = CheckerValidity(si, checker)
    motion = MaxNormMotionValidator(si, checker, step)
    si.setStateValidityChecker(validity)
    si.setMotionValidator(motion)
    si.setup()
    return PlanningContext(checker=checker, space=space, si=si, validity=validity, motion=motion, step=float(step))


class PointValidity:
    """Base of a ``NumpyValidity`` that tests configurations only: no exact segment test, no interval certifier
    (the Lazy PRM then samples every segment, and its final check visits every ``certify_step`` point)."""

    exact = False
    exact_segments = False

    def exact_first_collision(self, q0: np.ndarray, q1: np.ndarray) -> None:
        """No exact segment test."""
        return None

    def exact_segments_free(self, Q0: np.ndarray, Q1: np.ndarray) -> None:
        """No exact segment test."""
        return None

    def exact_nodes_and_edges(self, P: np.ndarray, Q0: np.ndarray, Q1: np.ndarray) -> None:
        """No exact segment test."""
        return None

    def swept(self) -> None:
        """No interval certifier."""
        return None

    def continuous(self) -> None:
        """No continuous segment certificate."""
        return None

    def sphere_table_checker(self) -> None:
        """No sphere stage."""
        return None

    def segment_table_checker(self) -> None:
        """No segment tables."""
        return None

    def valid_runs(self, Q: np.ndarray, runs: np.ndarray) -> np.ndarray:
        """``NumpyValidity.valid_runs`` through ``valid_batch`` (every row tested)."""
        return self.valid_batch(Q)  # type: ignore[attr-defined]


class _GenericValidity(PointValidity):
    """numpy view of any ``SpaceInformation``'s ``isValid`` (slow: one OMPL state per configuration)."""

    def __init__(self, si: ob.SpaceInformation) -> None:
        self._si = si
        self._space = si.getStateSpace()
        self._n = int(si.getStateDimension())
        self._state = self._space.allocState()
        self._count = 0

    @property
    def dimension(self) -> int:
        return self._n

    def valid(self, q: np.ndarray) -> bool:
        for i, v in enumerate(q.tolist()):
            self._state[i] = v
        self._count += 1
        return bool(self._si.isValid(self._state))

    def valid_batch(self, Q: np.ndarray) -> np.ndarray:
        state, is_valid, n = self._state, self._si.isValid, self._n
        out = np.empty(Q.shape[0], dtype=bool)
        for j, q in enumerate(Q.tolist()):
            for i in range(n):
                state[i] = q[i]
            out[j] = is_valid(state)
        self._count += Q.shape[0]
        return out

    def valid_runs(self, Q: np.ndarray, runs: np.ndarray) -> np.ndarray:
        """``NumpyValidity.valid_runs``: a row behind an invalid row of its run is not tested (a user's validity
        function is the cost: one call fewer per point the planner would not keep)."""
        state, is_valid, n = self._state, self._si.isValid, self._n
        out = np.zeros(Q.shape[0], dtype=bool)
        failed = None  # the run whose invalid row was met
        tested = 0
        for j, (q, r) in enumerate(zip(Q.tolist(), runs.tolist(), strict=True)):
            if r == failed:
                continue
            for i in range(n):
                state[i] = q[i]
            tested += 1
            out[j] = is_valid(state)
            if not out[j]:
                failed = r
        self._count += tested
        return out

    def checks(self) -> int:
        return self._count


def numpy_validity(si: ob.SpaceInformation) -> NumpyValidity:
    """The numpy validity interface of ``si``: the bridge's ``CheckerValidity`` or a generic ``isValid`` wrapper."""
    svc = si.getStateValidityChecker()
    if isinstance(svc, CheckerValidity):
        return svc
    return _GenericValidity(si)


def step_norm(si: ob.SpaceInformation) -> str:
    """The norm edge check points are spaced by on ``si``: ``max`` (the contract's max-norm joint step) on a space
    built by ``make_context``, ``l2`` (the space's distance, OMPL's motion validator's spacing) on any other."""
    return "max" if isinstance(si.getStateValidityChecker(), CheckerValidity) else "l2"


def longest_valid_segment(si: ob.SpaceInformation) -> float:
    """The spacing of OMPL's ``DiscreteMotionValidator`` on ``si`` (space distance): the space's longest valid
    segment length (``si.getStateValidityCheckingResolution()`` x its maximum extent) over its valid segment count
    factor."""
    space = si.getStateSpace()
    return float(space.getLongestValidSegmentLength()) / max(1, int(space.getValidSegmentCountFactor()))


def space_options(si: ob.SpaceInformation) -> LazyPRMOptions:
    """The Lazy PRM's default options on ``si``: the defaults on a space built by ``make_context`` (an arm or
    point2d), else ``LazyPRMOptions.for_space`` from the space's dimension, extent and longest valid segment."""
    from servoplan.planners.lazy_prm.options import LazyPRMOptions  # (the lazy_prm package imports this module)

    if step_norm(si) == "max":
        return LazyPRMOptions()
    space = si.getStateSpace()
    return LazyPRMOptions.for_space(int(si.getStateDimension()), float(space.getMaximumExtent()),
                                    longest_valid_segment(si))


def space_bounds(si: ob.SpaceInformation) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds (n,) of a real-vector ``SpaceInformation``."""
    space = si.getStateSpace()
    b = space.getBounds()
    n = int(si.getStateDimension())
    return np.array([b.low[i] for i in range(n)], dtype=float), np.array([b.high[i] for i in range(n)], dtype=float)


#: a zero-argument stop rule
StopFn = Callable[[], bool]
