"""What a collision checker can do, as ``typing.Protocol``s: the one interface planners see.

Four checkers implement it today:

- ``exact.CollisionChecker``: Pinocchio + coal, exact at each configuration; motions sampled at a max-norm step;
  padded-clearance interval certification (``swept.SweptCertifier``).
- ``mesh.FastCollisionChecker``: the same verdicts on mesh robots through staged bounds (sphere proxies, OBBs,
  hulls) before the exact test; same abilities as ``CollisionChecker``.
- ``planar.PlanarChecker``: the point robot among polygons; exact (continuous) segment tests, vectorised.
- ``spheres.SphereCollisionChecker`` (opt-in through ``factory.default_checker``, kind ``spheres``): the exact checker's
  verdicts through a compiled sphere stage in front of coal; its ``swept_certifier()`` tests padded spheres before
  the exact padded-clearance test.

Abilities
    ``Checker`` (every checker): dimension and bounds, validity of one configuration and of a batch, the first
    collision along a straight motion (with the checks it spent), a motion verdict, obstacle vertices (vertex
    seeds), clearance, and ``counters`` (what it has spent). ``exact_motions`` says whether ``first_collision`` and
    ``check_motion`` are exact continuous tests (``True``: the step is ignored) or sample at the step.

    Optional abilities are separate protocols, tested with ``isinstance`` (all are ``runtime_checkable``):

    - ``ExactSegmentChecker``: many exact segment tests in one vectorised call (``segments_free``,
      ``first_collision_batch``, and points with segments together in ``check_points_and_segments``). Only
      meaningful with ``exact_motions`` true; the Lazy PRM then tests whole candidates exactly.
    - ``CertifyingChecker``: ``swept_certifier()`` returns an ``IntervalCertifier`` (or ``None`` when the robot
      has a joint it cannot bound): one padded test clears a whole stretch of a motion continuously.
    - ``SegmentCertifier``: ``certify_segment(q0, q1, half_width, min_half_width)`` proves a whole straight motion
      free continuously, or returns where it collides or where no proof reached (``spheres.SphereCollisionChecker``:
      padded spheres, then coal with padded margins); the Lazy PRM then certifies its paths with it.
    - ``PairNamingChecker``: ``colliding_pairs(q)`` names the geometry pairs in contact (the collision statuses'
      messages quote them).
    - ``RunChecker``: ``valid_runs(Q, runs)`` checks segments' points run by run and may skip the exact tests
      behind a run's first collision (``spheres.SphereCollisionChecker``: coal settles none of them).
    - ``SphereTableChecker``: ``sphere_tables()`` hands the compiled sphere stage's tables to the Lazy PRM's
      compiled lane (``planners.lazy_prm.lane``), which then decides in compiled code every configuration the
      spheres decide alone, and leaves the rest to the checker (``spheres.SphereCollisionChecker``).
    - ``SegmentTableChecker``: ``segment_tables()`` hands an exact segment checker's half-planes and bounds to the
      Lazy PRM's compiled exact lane, which then tests whole candidates in compiled code (``planar.PlanarChecker``).

Adding a checker (e.g. a vectorised sphere checker for many configurations at once)
    Implement ``Checker``: ``is_valid_batch`` is what the Lazy PRM calls most (candidate nodes, edge points, in
    batches of up to a few hundred rows), so a vectorised checker pays off there; ``first_collision`` and
    ``check_motion`` serve OMPL's planners through the shared motion validator (``planners.ompl_bridge``). Keep a
    ``CheckCounters`` and count every configuration you evaluate in ``configs`` (and every exact motion test in
    ``motions``): planners and benchmarks report those counts. Set ``exact_motions = False`` unless your motion
    test is continuous. If your checker can bound how much a motion can take off every pair's clearance, also
    provide ``swept_certifier()`` (``CertifyingChecker``) and the Lazy PRM certifies paths with it. Add your class to
    the conformance test in ``tests/robot/checking/test_protocol.py``; nothing in ``planners/`` changes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from servoplan.robot.checking.counters import CheckCounters


@runtime_checkable
class MotionResult(Protocol):
    """The first collision along q0 -> q1: ``valid``; ``first_invalid`` the first point (walking from q0) in
    collision or outside the limits (``None`` when valid); ``fraction`` its position in [0, 1] (1.0 when valid);
    ``last_valid`` the point before it (q1 when valid); ``checks`` the configurations (or exact tests) spent."""

    valid: bool
    first_invalid: np.ndarray | None
    fraction: float
    last_valid: np.ndarray
    checks: int


@runtime_checkable
class Checker(Protocol):
    """Every checker's abilities (see the module docstring)."""

    #: ``first_collision`` / ``check_motion`` are exact continuous tests (the step is ignored)
    exact_motions: bool
    #: what the checker has spent
    counters: CheckCounters

    @property
    def nq(self) -> int:
        """Configuration dimension."""
        ...

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds (nq,)."""
        ...

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds (nq,)."""
        ...

    def is_valid(self, q: Any) -> bool:
        """Within the bounds and collision-free."""
        ...

    def is_valid_batch(self, Q: Any) -> np.ndarray:
        """``is_valid`` of each row of Q (m, nq): (m,) bool."""
        ...

    def first_collision(self, q0: Any, q1: Any, step: float = 0.01) -> MotionResult:
        """The first invalid point of the straight motion q0 -> q1 at max-norm ``step`` (exact when
        ``exact_motions``)."""
        ...

    def check_motion(self, q0: Any, q1: Any, step: float = 0.01) -> bool:
        """Whether the motion q0 -> q1 is valid at max-norm ``step`` (same points as ``first_collision``)."""
        ...

    def obstacle_vertices(self) -> np.ndarray:
        """The obstacles' vertices in the workspace (k, 2 or 3): vertex seeds."""
        ...

    def clearance(self, q: Any) -> float:
        """Minimum signed distance to collision at ``q`` (<= 0 in collision)."""
        ...

    def reset_counters(self) -> None:
        """Zero ``counters``."""
        ...


@runtime_checkable
class ExactSegmentChecker(Checker, Protocol):
    """Vectorised exact segment tests (point2d): many segments, or points and segments, in one call."""

    def segments_free(self, Q0: Any, Q1: Any) -> np.ndarray:
        """(m,) bool: the closed segment Q0[i] -> Q1[i] is free and inside the bounds."""
        ...

    def first_collision_batch(self, Q0: Any, Q1: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(valid (m,), fraction (m,), first_invalid (m, nq)) of each segment Q0[i] -> Q1[i]."""
        ...

    def check_points_and_segments(self, P: Any, Q0: Any, Q1: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(point_valid (p,), segment_valid (m,), first_invalid (m, nq)) in one vectorised pass."""
        ...


@runtime_checkable
class RunChecker(Checker, Protocol):
    """Validity of segments' points grouped in runs, exact up to each run's first invalid point (the Lazy PRM keeps
    only the points before a segment's first collision, so a checker may skip the exact tests behind it)."""

    def valid_runs(self, Q: Any, runs: Any) -> np.ndarray:
        """(n,) bool of rows Q (n, nq) grouped by ``runs`` (n,) (non-decreasing ids, each run one segment's points in
        walking order): exact up to and including each run's first invalid row; behind it a row reported valid is
        valid, one reported invalid may be untested. Every row counts in ``counters.configs``."""
        ...


@dataclass(frozen=True)
class SphereTables:
    """A sphere stage's packed tables as its compiled kernel (``sphere_kernel._nb_classify``) reads them, with the
    joint limits: what a compiled caller needs to classify configurations as the checker's stage does (apart,
    undecided, proven colliding; outside the limits counts as colliding)."""

    F: np.ndarray
    I: np.ndarray  # noqa: E741 (the kernel's name)
    pad: np.ndarray
    pairs: np.ndarray
    always: np.ndarray
    TM: np.ndarray
    TB: np.ndarray
    n_pairs: int
    lower: np.ndarray
    upper: np.ndarray


@runtime_checkable
class SphereTableChecker(Checker, Protocol):
    """A checker whose verdicts start with a compiled sphere stage that a compiled planner loop may run itself."""

    def sphere_tables(self) -> SphereTables | None:
        """The stage's tables, or ``None`` when a configuration's verdict needs more than the spheres can give on
        every configuration (a pair the spheres never test, an obstacle the base sits in, the numpy back-end)."""
        ...

    def settle_classified(self, Q: np.ndarray, runs: np.ndarray, out: np.ndarray, amb: np.ndarray,
                          namb: np.ndarray) -> np.ndarray:
        """``RunChecker.valid_runs``' verdicts (m,) of rows Q (m, nq) a caller classified with ``sphere_tables``
        (``out`` 0 apart / 1 undecided / 2 colliding, ``amb[i, :namb[i]]`` row i's undecided pairs): the exact test
        settles the undecided rows, skipping those behind a collision of their run; counted like ``valid_runs``."""
        ...

    def count_classified(self, configs: int, free: int, proven: int) -> None:
        """Count ``configs`` configurations a caller classified with ``sphere_tables`` (``free`` apart, ``proven``
        colliding) as if the checker had checked them."""
        ...


@runtime_checkable
class SegmentTableChecker(ExactSegmentChecker, Protocol):
    """An exact segment checker of a point among convex polygons whose tables a compiled planner loop may test with
    itself (``planners.lazy_prm.lane.exact_lane_run``)."""

    def segment_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(NX, NY, C, lower, upper)``: polygon p's half-planes ``NX[p, k] x + NY[p, k] y <= C[p, k]`` (the
        tolerance included; (P, K) each, a polygon with fewer than K repeating its last one) and the bounds (2,)."""
        ...

    def count_tested(self, configs: int, motions: int) -> None:
        """Count points and segments a caller tested with ``segment_tables`` as if the checker had."""
        ...


@runtime_checkable
class IntervalCertifier(Protocol):
    """Padded-clearance interval tests (``swept.SweptCertifier``): at ``level``, a configuration q passes when every
    checked pair is at least as far apart as the motion ``q ± half_widths[level] · direction`` can bring it closer,
    which certifies that whole stretch of the motion continuously."""

    half_widths: Sequence[float]
    #: the fewest fine points a cell must hold for a padded test on it to be worth it (it costs about that many
    #: point checks); the planner checks smaller cells point by point
    min_points: int

    def max_half_width(self, level: int, direction: np.ndarray) -> float:
        """The largest half-width (a fraction of ``direction``) level ``level`` certifies along ``direction``."""
        ...

    def free(self, level: int, Q: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """(m,) bool: the stretches centred on the rows of Q along ``direction`` are certified free."""
        ...


@runtime_checkable
class CertifyingChecker(Checker, Protocol):
    """A checker with padded-clearance interval certification."""

    def swept_certifier(self) -> IntervalCertifier | None:
        """The checker's interval certifier (built on first use), or ``None`` when not available for this robot."""
        ...


@runtime_checkable
class SegmentCertifier(Checker, Protocol):
    """A checker that certifies a whole straight motion continuously (``spheres.SphereCollisionChecker``)."""

    #: whether ``certify_segment`` works for this robot (it bounds how fast each pair's distance can change, which
    #: needs 1-dof revolute or prismatic joints)
    certifies_segments: bool

    def certify_segment(self, q0: np.ndarray, q1: np.ndarray, half_width: float, min_half_width: float,
                        exact_half_width: float | None = None) -> float | None:
        """``None`` when every configuration of the in-limits segment q0 -> q1 is proven free, else the fraction
        t of a configuration q0 + t (q1 - q0) found colliding or left unproven at cells of ``min_half_width``
        (rad, max-norm); the proof starts from cells of ``half_width`` and runs exact tests on cells of at most
        ``exact_half_width`` (default ``half_width``)."""
        ...


@runtime_checkable
class NamedPair(Protocol):
    """A geometry pair by its links' names."""

    first_link: str
    second_link: str


@runtime_checkable
class PairNamingChecker(Checker, Protocol):
    """A checker that names the pairs in contact at a configuration."""

    def colliding_pairs(self, q: Any) -> Sequence[NamedPair]:
        """Every checked pair in contact at ``q`` (a fixed base inside an obstacle first)."""
        ...


#: (class, protocol) -> whether instances of the class provide it (``provides``)
_PROVIDES: dict[tuple[type, type], bool] = {}


def provides(obj: Any, protocol: type) -> bool:
    """``isinstance(obj, protocol)`` for the runtime-checkable protocols here, answered once per class of ``obj``.

    Why: a runtime protocol check walks the protocol's members on every call (~30 us, three of them per candidate
    path on point2d, a tenth of a free direct motion on the HP20D); a checker's abilities are its class's methods,
    so the first answer for a class holds for its instances."""
    key = (type(obj), protocol)
    known = _PROVIDES.get(key)
    if known is None:
        known = _PROVIDES[key] = isinstance(obj, protocol)
    return known


__all__ = ["Checker", "CertifyingChecker", "ExactSegmentChecker", "IntervalCertifier", "MotionResult", "NamedPair",
           "PairNamingChecker", "RunChecker", "SegmentCertifier", "SphereTableChecker", "SphereTables", "provides"]
