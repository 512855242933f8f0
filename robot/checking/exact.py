"""CollisionChecker: joint limits, robot-obstacle and self collision for one robot in one scene (Pinocchio + coal).

The checker owns one geometry model = the robot's collision geometry (SRDF pairs removed, capsules merged)
plus the scene's solids attached to the world, and its own ``pin.Data``/``GeometryData`` reused by every call.
Self pairs come from the robot model; every moving robot geometry is paired with every obstacle and with the
floor (a 2 m slab whose top face is the floor plane, or a coal half-space). Geometry fixed to the world
(``base_link``) is tested against the obstacles once, at construction: it cannot move. Scene boxes that tile a
larger box (walls of cubes) are merged into it. A broad phase (a Pinocchio ``BroadPhaseManager``: naive AABB
pairs for primitive robots, SSaP with meshes, the measured fastest) prunes the narrow-phase pairs;
``CollisionOptions(broad_phase=False)`` runs the plain all-pairs ``computeCollisions`` (the reference).
Batches run through ``computeCollisionsInParallel`` on a manager pool or a loop, whichever measures faster.

Conventions: ``q`` in radians, shape (nq,); batches (n, nq); distances in metres. Interpolated motion checks
visit q0 + (i/n)(q1 - q0), i = 1..n, n = ceil(max|q1 - q0| / step) (max-norm step); q0 is assumed checked.
A checker is not thread-safe (it reuses its data): use one per thread or process.
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import coal
import numpy as np
import pinocchio as pin

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking.counters import CheckCounters
from servoplan.robot.model import RobotModel
from servoplan.robot.scene import Obstacle, Scene

#: name prefix of scene geometry inside the checker's geometry model
OBSTACLE_PREFIX = "obstacle/"
#: name of the floor geometry
FLOOR_NAME = "floor"
#: the floor slab's size when ``floor_shape="box"`` (m): its top face is the floor plane
FLOOR_BOX = (50.0, 50.0, 2.0)


#: broad-phase managers by option name -> Pinocchio class name (coal's plain SaP manager is left out: on MBM scenes
#: it missed 5 of ~4 200 real contacts, up to 7.45 mm deep)
MANAGERS = {
    "naive": "BroadPhaseManager_NaiveCollisionManager",
    "ssap": "BroadPhaseManager_SSaPCollisionManager",
    "dynamic_aabb": "BroadPhaseManager_DynamicAABBTreeCollisionManager",
    "interval_tree": "BroadPhaseManager_IntervalTreeCollisionManager",
    "tree_ssap": "TreeBroadPhaseManager_SSaPCollisionManager",
    "tree_dynamic_aabb": "TreeBroadPhaseManager_DynamicAABBTreeCollisionManager",
}
#: batch back-ends: a thread pool of broad-phase managers, or the single-configuration path in a loop
BATCH_MODES = ("auto", "pool", "tree_pool", "loop")
FLOOR_SHAPES = ("box", "halfspace")
#: in ``batch_mode="auto"``, re-measure the batch back-ends every this many batches
RECALIBRATE = 64
#: what Pinocchio's ``computeCollision`` sets a request's ``distance_upper_bound`` to, over its security margin (m),
#: on every call: the checkers set it up front so that the first call of a pair runs like the later ones
PAIR_DISTANCE_BOUND = 1e-6


@dataclass(frozen=True)
class CollisionOptions:
    """How the checker runs (every choice gives the same verdicts; they differ in speed).

    Parameters
    ----------
    broad_phase : bool
        Prune pairs with a broad phase (default); ``False`` = plain all-pairs ``computeCollisions`` (reference).
    manager : str
        Broad-phase manager: ``auto`` (measured fastest: ``naive`` for primitive robots, ``ssap`` with meshes),
        or one of ``MANAGERS``.
    threads : int
        Threads for ``is_valid_batch`` (1..64, default 2).
    batch_mode : str
        ``loop`` (default: the single-configuration broad phase in a loop, one thread), ``pool`` (Pinocchio's
        ``BroadPhaseManagerPool`` + ``computeCollisionsInParallel`` on ``threads``), ``tree_pool`` (its tree
        variant) or ``auto`` (times the three on the first batch of ≥ 192 configurations, and again every
        ``RECALIBRATE`` batches, and keeps the fastest). The loop is the default because it measured fastest
        here: on 2 shared cores the OpenMP pools cost more CPU per configuration than they save (their threads
        spin while waiting for a core) and their first call costs ~30 ms.
    batch_min : int
        Batches smaller than this are checked one configuration at a time (0..1e6, default 64).
    floor_shape : str
        The floor as a ``box`` (50 m x 50 m x 2 m slab under ``z``; fast against meshes) or a coal ``halfspace``.
    merge_boxes : bool
        Merge scene boxes that tile a larger box exactly (e.g. walls of cubes) into that box (default); the solid
        is the same, the broad phase has fewer objects.
    """

    broad_phase: bool = True
    manager: str = "auto"
    threads: int = 2
    batch_mode: str = "loop"
    batch_min: int = 64
    floor_shape: str = "box"
    merge_boxes: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.broad_phase, bool):
            raise InvalidRequest("must be true or false", field="options.broad_phase")
        if self.manager != "auto" and self.manager not in MANAGERS:
            raise InvalidRequest(f"must be auto or one of {', '.join(MANAGERS)}", field="options.manager")
        if not isinstance(self.threads, int) or not 1 <= self.threads <= 64:
            raise InvalidRequest("must be an integer in [1, 64]", field="options.threads")
        if self.batch_mode not in BATCH_MODES:
            raise InvalidRequest(f"must be one of {', '.join(BATCH_MODES)}", field="options.batch_mode")
        if not isinstance(self.batch_min, int) or not 0 <= self.batch_min <= 1_000_000:
            raise InvalidRequest("must be an integer in [0, 1000000]", field="options.batch_min")
        if not isinstance(self.merge_boxes, bool):
            raise InvalidRequest("must be true or false", field="options.merge_boxes")
        if self.floor_shape not in FLOOR_SHAPES:
            raise InvalidRequest(f"must be one of {', '.join(FLOOR_SHAPES)}", field="options.floor_shape")


@dataclass
class MotionCheck:
    """Result of a discretised motion check from q0 to q1.

    ``first_invalid`` is the first interpolated point (walking from q0) that is in collision or outside the
    limits, ``fraction`` its position in [0, 1] (1.0 if valid), ``last_valid`` the point before it (q1 when
    valid), ``checks`` the configurations evaluated.
    """

    valid: bool
    first_invalid: np.ndarray | None
    fraction: float
    last_valid: np.ndarray
    checks: int


@dataclass(frozen=True)
class CheckedPair:
    """A geometry pair the checker tests, by geometry and link names (for reports and brute-force tests)."""

    first: str
    second: str
    first_link: str
    second_link: str
    kind: str = field(default="self")  # "self" | "obstacle" | "floor"


@dataclass(frozen=True)
class PairDistance:
    """The distance (m) of one checked pair and its names (``CollisionChecker.movable_clearance``)."""

    distance: float
    first: str
    second: str
    first_link: str
    second_link: str
    kind: str

    def describe(self) -> str:
        """``"link_6 vs obstacle/crate_2 at 0.012 m"``."""
        return f"{self.first_link or self.first} vs {self.second_link or self.second} at {self.distance:.3f} m"


def obstacle_geometry(
    ob: Obstacle, field_name: str = "scene.obstacles", base_dir: Path | None = None
) -> coal.CollisionGeometry:
    """The coal geometry of a scene obstacle (box, sphere, cylinder along local z, mesh file).

    A relative mesh path resolves against ``base_dir`` (default: the working directory).
    """
    if ob.shape == "box":
        size = [float(v) for v in (ob.size or [])]
        if len(size) != 3 or min(size) <= 0 or not all(math.isfinite(v) for v in size):
            raise InvalidRequest("box sizes must be 3 positive numbers", field=f"{field_name}.size")
        return coal.Box(*size)
    if ob.shape == "sphere":
        if ob.radius is None or not ob.radius > 0 or not math.isfinite(ob.radius):
            raise InvalidRequest("radius must be positive", field=f"{field_name}.radius")
        return coal.Sphere(float(ob.radius))
    if ob.shape == "cylinder":
        if ob.radius is None or not ob.radius > 0 or not math.isfinite(ob.radius):
            raise InvalidRequest("radius must be positive", field=f"{field_name}.radius")
        if ob.length is None or not ob.length > 0 or not math.isfinite(ob.length):
            raise InvalidRequest("length must be positive", field=f"{field_name}.length")
        return coal.Cylinder(float(ob.radius), float(ob.length))
    if ob.shape == "mesh":
        path = Path(ob.mesh or "")
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        if not path.is_file():
            raise InvalidRequest(f"mesh file not found: {path}", field=f"{field_name}.mesh")
        scale = np.asarray(ob.scale if ob.scale is not None else [1.0, 1.0, 1.0], dtype=float)
        try:
            return coal.MeshLoader().load(str(path), scale)
        except Exception as exc:  # coal raises plain RuntimeErrors/ValueErrors for unreadable files
            raise InvalidRequest(f"cannot load mesh {path}: {exc}", field=f"{field_name}.mesh") from None
    raise InvalidRequest(f"unknown shape '{ob.shape}'", field=f"{field_name}.shape")


def merge_tiling_boxes(
    boxes: list[tuple[str, np.ndarray, np.ndarray]], tol: float = 1e-9
) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Merge boxes whose union is exactly a box: same orientation, same extent on two axes, touching on the third.

    Parameters
    ----------
    boxes : list of (name, T (4, 4) world pose of the centre, size (3,) full edge lengths)
    tol : float
        Length tolerance (m) for "same extent" and "touching".

    Returns
    -------
    list of (name, T, size)
        A merged box is named after its first member plus ``+N`` (N more merged). Sweeps along each axis are
        repeated until nothing merges (a wall of cubes becomes one box); O(n log n) per sweep.
    """
    groups: dict[tuple[int, ...], list[list[Any]]] = {}
    order: list[tuple[int, ...]] = []
    for idx, (name, T, size) in enumerate(boxes):
        T = np.asarray(T, dtype=float)
        R = T[:3, :3]
        key = tuple(int(round(v / 1e-9)) for v in R.ravel())
        c = R.T @ T[:3, 3]  # the centre in the box axes
        half = np.asarray(size, dtype=float) / 2
        if key not in groups:
            groups[key] = []
            order.append(key)
        # [name, lo (3,), hi (3,), members, R, input index]
        groups[key].append([name, list(c - half), list(c + half), 1, R, idx])
    out: list[tuple[str, np.ndarray, np.ndarray]] = []
    for key in order:
        items = groups[key]
        changed = True
        while changed and len(items) > 1:
            changed = False
            for k in range(3):
                a, b = [ax for ax in range(3) if ax != k]
                inv = 1.0 / tol
                keyed = [((round(it[1][a] * inv), round(it[2][a] * inv), round(it[1][b] * inv),
                           round(it[2][b] * inv)), it[1][k], it) for it in items]
                keyed.sort(key=lambda e: (e[0], e[1]))
                merged: list[list[Any]] = []
                last_face = None
                for face, _, it in keyed:
                    if last_face == face and it[1][k] <= merged[-1][2][k] + tol:
                        last = merged[-1]
                        last[2][k] = max(last[2][k], it[2][k])
                        last[3] += it[3]
                        changed = True
                    else:
                        merged.append(it)
                        last_face = face
                items = merged
        for name, lo, hi, members, R, _ in sorted(items, key=lambda it: it[5]):
            lo_a, hi_a = np.asarray(lo), np.asarray(hi)
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = R @ ((lo_a + hi_a) / 2)
            out.append((name if members == 1 else f"{name}+{members - 1}", T, hi_a - lo_a))
    return out


@functools.lru_cache(maxsize=64)
def _limits_function(lower: tuple[float, ...], upper: tuple[float, ...]) -> Any:
    """A function ``f(q_0, ..., q_{n-1}) -> bool`` testing lower <= q <= upper, unrolled for speed.

    A Python loop over the joints costs ~1 µs per call, the unrolled chained comparisons a third of it; the
    source is built only from float literals (``repr`` round-trips exactly), never from user text.
    """
    names = [f"q{i}" for i in range(len(lower))]
    terms = [f"{lo!r} <= {n} <= {hi!r}" for n, lo, hi in zip(names, lower, upper, strict=True)]
    src = f"lambda {', '.join(names)}: {' and '.join(terms) or 'True'}"
    return eval(src, {"inf": math.inf, "nan": math.nan, "__builtins__": {}})  # noqa: S307


@functools.lru_cache(maxsize=1024)
def _bisection_order(n: int) -> tuple[int, ...]:
    order = [n - 1]
    seen = {n - 1}
    queue = [(0, n)]  # open intervals of point numbers (point 0 = q0, already checked)
    while queue:
        nxt = []
        for a, b in queue:
            if b - a < 2:
                continue
            m = (a + b) // 2
            if m - 1 not in seen:
                seen.add(m - 1)
                order.append(m - 1)
            nxt += [(a, m), (m, b)]
        queue = nxt
    order += [i for i in range(n) if i not in seen]
    return tuple(order)


def bisection_order(n: int) -> tuple[int, ...] | range:
    """Indices 0..n-1 of the interpolation points in coarse-to-fine order: the last point, then midpoints.

    Each index appears exactly once. Cached for n ≤ 4096; longer segments fall back to a plain walk.
    """
    return _bisection_order(n) if n <= 4096 else range(n)


def _se3(T: np.ndarray) -> pin.SE3:
    return pin.SE3(np.asarray(T[:3, :3], dtype=float), np.asarray(T[:3, 3], dtype=float))


class CollisionChecker:
    """Validity of configurations and motions of ``robot`` in ``scene``.

    Parameters
    ----------
    robot : RobotModel
        The arm (its ``collision_model`` already honours the SRDF's disabled pairs).
    scene : Scene
        Obstacles, target box and optional floor (world = the robot's ``base_link``).
    options : CollisionOptions, optional
        Broad phase on/off, threads for batches.
    base_dir : Path, optional
        Folder that relative mesh paths of the scene resolve against (e.g. the problem file's folder).

    Implements ``protocol.Checker`` and ``protocol.CertifyingChecker``.
    """

    #: motions are sampled at a max-norm step (``protocol.Checker.exact_motions``)
    exact_motions = False

    def __init__(self, robot: RobotModel, scene: Scene, options: CollisionOptions | None = None, *,
                 base_dir: str | Path | None = None) -> None:
        self.robot = robot
        self._base_dir = Path(base_dir) if base_dir is not None else None
        self.scene = scene
        self.options = options if options is not None else CollisionOptions()
        self.counters = CheckCounters()
        self._model = robot.model
        self._data = self._model.createData()
        self._lower = robot.lower
        self._upper = robot.upper
        self._nq = robot.nq
        self._shape = (self._nq,)
        self._lower_list = [float(v) for v in self._lower]
        self._upper_list = [float(v) for v in self._upper]
        self._limits_ok = _limits_function(tuple(self._lower_list), tuple(self._upper_list))
        self._finite_limits = bool(np.isfinite(self._lower).all() and np.isfinite(self._upper).all())
        self._build_geometry()
        #: whether a geometry of the robot or the scene is a mesh (a BVH)
        self._has_mesh = any(isinstance(g.geometry, coal.BVHModelBase) for g in self._gmodel.geometryObjects)
        self._gdata = self._history_free(self._gmodel.createData())
        self._manager = None
        self.manager_name = "none"
        if self.options.broad_phase:
            name = self.options.manager
            if name == "auto":
                name = "ssap" if self._has_mesh else "naive"
            self.manager_name = name
            self._manager = getattr(pin, MANAGERS[name])(self._model, self._gmodel, self._gdata)
            # q -> in collision?  (FK, geometry placements, broad + narrow phase in one C++ call)
            self._cc = functools.partial(pin.computeCollisions, self._model, self._data, self._manager)
        else:
            self._cc = functools.partial(pin.computeCollisions, self._model, self._data, self._gmodel, self._gdata)
        self._blocked = self._static_collision is not None
        self._pools: dict[str, Any] = {}
        self._backend: str | None = None  # auto mode: the measured fastest batch back-end
        self._batches = 0
        self._dist_data: pin.Data | None = None
        self._dist_gdata: pin.GeometryData | None = None
        self._swept: Any = False  # not built yet (None: not available for this robot)

    # ------------------------------------------------------------------ construction
    @staticmethod
    def _history_free(gdata: pin.GeometryData) -> pin.GeometryData:
        """``gdata`` whose verdicts do not depend on the queries before.

        * GJK starts from its default guess, not the previous query's: Pinocchio's requests come with
          ``enable_cached_gjk_guess = True``, which coal honours whatever ``gjk_initial_guess`` says, and the guess
          Pinocchio stores after each call (``updateGuess``) moved verdicts within ~1e-6 m of contact (3 of 4 000
          near-contact HP20D configurations flipped with the order of the queries before them);
        * every request's ``distance_upper_bound`` is set up front to what Pinocchio's ``computeCollision`` writes
          into it on each call (``security_margin + PAIR_DISTANCE_BOUND``): a fresh request (unbounded) let GJK run
          on and gave other verdicts within ~1e-6 m of contact on the first call of each pair than on later ones.
        """
        with warnings.catch_warnings():  # coal marks ``enable_cached_gjk_guess`` deprecated, yet still honours it
            warnings.simplefilter("ignore", DeprecationWarning)
            for req in gdata.collisionRequests:
                req.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
                req.enable_cached_gjk_guess = False
                req.distance_upper_bound = req.security_margin + PAIR_DISTANCE_BOUND
        return gdata

    def _build_geometry(self) -> None:
        robot_gm = self.robot.collision_model
        gm = pin.GeometryModel()
        robot_objs = list(robot_gm.geometryObjects)
        for g in robot_objs:
            gm.addGeometryObject(g)
        n_robot = len(robot_objs)
        frames = self._model.frames
        link_of = {g.name: str(frames[g.parentFrame].name) for g in robot_objs}
        pairs: list[CheckedPair] = []
        for p in robot_gm.collisionPairs:
            a, b = robot_objs[p.first], robot_objs[p.second]
            gm.addCollisionPair(pin.CollisionPair(p.first, p.second))
            pairs.append(CheckedPair(a.name, b.name, link_of[a.name], link_of[b.name], "self"))
        moving = [i for i, g in enumerate(robot_objs) if g.parentJoint != 0]
        fixed = [i for i, g in enumerate(robot_objs) if g.parentJoint == 0]
        obstacles = self.scene.collision_obstacles()
        solids: list[tuple[str, coal.CollisionGeometry, pin.SE3]] = []
        boxes: list[tuple[str, np.ndarray, np.ndarray]] = []
        for k, ob in enumerate(obstacles):
            fname = f"scene.obstacles[{k}]" if k < len(self.scene.obstacles) else "scene.target"
            geom = obstacle_geometry(ob, fname, self._base_dir)  # validates every obstacle, merged or not
            if ob.shape == "box" and self.options.merge_boxes:
                boxes.append((ob.name, ob.pose.matrix(), np.asarray(ob.size, dtype=float)))
            else:
                solids.append((ob.name, geom, _se3(ob.pose.matrix())))
        for name, T, size in merge_tiling_boxes(boxes):
            solids.append((name, coal.Box(*[float(v) for v in size]), _se3(T)))
        static_geoms: list[tuple[str, coal.CollisionGeometry, pin.SE3]] = []
        for ob_name, geom, placement in solids:
            name = OBSTACLE_PREFIX + ob_name
            gid = gm.addGeometryObject(pin.GeometryObject(name, 0, 0, placement, geom))
            static_geoms.append((name, geom, placement))
            for i in moving:
                gm.addCollisionPair(pin.CollisionPair(i, gid))
                pairs.append(CheckedPair(robot_objs[i].name, name, link_of[robot_objs[i].name], name, "obstacle"))
        if self.scene.floor is not None:
            z = float(self.scene.floor.z)
            if self.options.floor_shape == "halfspace":
                floor_geom, floor_pose = coal.Halfspace(np.array([0.0, 0.0, 1.0]), z), pin.SE3.Identity()
            else:
                floor_geom = coal.Box(FLOOR_BOX[0], FLOOR_BOX[1], FLOOR_BOX[2])
                floor_pose = pin.SE3(np.eye(3), np.array([0.0, 0.0, z - FLOOR_BOX[2] / 2]))
            gid = gm.addGeometryObject(pin.GeometryObject(FLOOR_NAME, 0, 0, floor_pose, floor_geom))
            for i in moving:
                gm.addCollisionPair(pin.CollisionPair(i, gid))
                pairs.append(CheckedPair(robot_objs[i].name, FLOOR_NAME, link_of[robot_objs[i].name], FLOOR_NAME,
                                         "floor"))
        self._gmodel = gm
        self._n_robot_geoms = n_robot
        #: the robot-robot pairs are the collision pairs numbered below this (the obstacles' follow)
        self._n_self_pairs = len(robot_gm.collisionPairs)
        self._pairs = pairs
        # geometry fixed to the world cannot move: test it against the obstacles once
        self._static_collision: str | None = None
        self._static_distance = math.inf
        req = coal.CollisionRequest()
        dreq = coal.DistanceRequest()
        for i in fixed:
            g = robot_objs[i]
            M = g.placement  # placements are relative to the parent joint, here 0 = the world
            tf_a = coal.Transform3s(M.rotation, M.translation)
            for name, geom, placement in static_geoms:
                tf_b = coal.Transform3s(placement.rotation, placement.translation)
                res = coal.CollisionResult()
                if coal.collide(g.geometry, tf_a, geom, tf_b, req, res) and self._static_collision is None:
                    self._static_collision = f"{g.name} vs {name}"
                dres = coal.DistanceResult()
                coal.distance(g.geometry, tf_a, geom, tf_b, dreq, dres)
                self._static_distance = min(self._static_distance, float(dres.min_distance))

    # ------------------------------------------------------------------ properties
    @property
    def nq(self) -> int:
        """Configuration dimension."""
        return self._nq

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits (rad), shape (nq,)."""
        return self._lower.copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper joint limits (rad), shape (nq,)."""
        return self._upper.copy()

    @property
    def geometry_model(self) -> pin.GeometryModel:
        """The checker's geometry model (robot + scene); read-only."""
        return self._gmodel

    @property
    def checked_pairs(self) -> list[CheckedPair]:
        """Every geometry pair tested per configuration (static base-vs-obstacle pairs excluded)."""
        return list(self._pairs)

    @property
    def static_collision(self) -> str | None:
        """The world-fixed robot geometry that overlaps an obstacle (then nothing is valid), else ``None``."""
        return self._static_collision

    def reset_counters(self) -> None:
        """Zero the counters (in place: references to ``counters`` stay live)."""
        c = self.counters
        c.configs = c.motions = c.distances = 0
        c.time_s = 0.0

    def obstacle_vertices(self) -> np.ndarray:
        """Characteristic world points of the obstacles, (K, 3): box corners, bounding-box corners otherwise."""
        return self.scene.obstacle_vertices()

    # ------------------------------------------------------------------ input checks
    def _vector(self, q: Any, field_name: str) -> np.ndarray:
        if type(q) is not np.ndarray or q.dtype != np.float64:
            try:
                q = np.asarray(q, dtype=float)
            except (TypeError, ValueError):
                raise InvalidRequest("expected a list of numbers", field=field_name) from None
        if q.shape != (self._nq,):
            raise InvalidRequest(f"expected {self._nq} values, got shape {q.shape}", field=field_name)
        return q

    def _in_limits(self, q: np.ndarray, field_name: str) -> bool:
        lo, hi = self._lower_list, self._upper_list
        for i, v in enumerate(q.tolist()):
            if not lo[i] <= v <= hi[i]:
                if not math.isfinite(v):
                    raise InvalidRequest("values must be finite (no NaN or Inf)", field=f"{field_name}[{i}]")
                return False
        return True

    def _rows_in_limits(self, Q: np.ndarray) -> np.ndarray:
        """(n,) bool: rows of ``Q`` inside the joint limits."""
        return ((self._lower <= Q) & (self._upper >= Q)).all(axis=1)

    # ------------------------------------------------------------------ core
    def _collides(self, q: np.ndarray) -> bool:
        """Collision test of one in-limits configuration (no counting)."""
        return self._cc(q, True)

    def collides_pairs(self, q: np.ndarray, pairs: Any) -> bool:
        """Whether any of the collision pairs ``pairs`` (ids into ``geometry_model.collisionPairs``) is in contact at
        ``q`` (nq,) float64, pure geometry, not counted: the exact checker's own narrow phase on those pairs alone.

        The placements of every geometry, then Pinocchio's ``computeCollision`` of each listed pair in turn (stop at
        the first contact), on the checker's own geometry data: the same functors, requests and placements as the
        whole-configuration call ``_cc``, whose broad phase only prunes pairs whose bounding boxes are apart. So on a
        configuration whose other pairs are known apart, the verdict is the whole configuration's, at the cost of
        the listed pairs (a sphere stage's undecided pairs) instead of every pair the broad phase passes."""
        pin.updateGeometryPlacements(self._model, self._data, self._gmodel, self._gdata, q)
        cc, gm, gd = pin.computeCollision, self._gmodel, self._gdata
        return any(cc(gm, gd, int(p)) for p in (pairs.tolist() if isinstance(pairs, np.ndarray) else pairs))

    def is_valid(self, q: Any) -> bool:
        """``True`` if ``q`` (nq,) is inside the joint limits and collision-free."""
        t0 = time.perf_counter()
        if type(q) is not np.ndarray or q.dtype != np.float64 or q.shape != self._shape:
            q = self._vector(q, "q")
        ok = self._limits_ok(*q.tolist())
        if not ok:
            ok = self._in_limits(q, "q")  # False, or InvalidRequest on NaN/Inf
        if ok:
            ok = not (self._blocked or self._cc(q, True))
        c = self.counters
        c.configs += 1
        c.time_s += time.perf_counter() - t0
        return ok

    def in_collision(self, q: Any) -> bool:
        """``True`` if ``q`` is in collision, whatever the limits (for ``servoplan check``); counted."""
        t0 = time.perf_counter()
        q = self._vector(q, "q")
        if not np.all(np.isfinite(q)):
            raise InvalidRequest("values must be finite (no NaN or Inf)", field="q")
        hit = self._static_collision is not None or bool(self._collides(q))
        self.counters.configs += 1
        self.counters.time_s += time.perf_counter() - t0
        return hit

    def _batch_matrix(self, Q: Any, field_name: str, finite: bool = True) -> np.ndarray:
        """``Q`` as an (n, nq) float array; ``InvalidRequest`` naming ``field_name`` when it is not one (or, with
        ``finite``, when it holds NaN or Inf: see ``_batch_in_limits`` for the cheaper combined test)."""
        if type(Q) is not np.ndarray or Q.dtype != np.float64:
            try:
                Q = np.asarray(Q, dtype=float)
            except (TypeError, ValueError):
                raise InvalidRequest("expected a list of joint vectors", field=field_name) from None
        if Q.ndim == 1 and Q.size == 0:
            Q = Q.reshape(0, self._nq)
        if Q.ndim != 2 or Q.shape[1] != self._nq:
            raise InvalidRequest(f"expected shape (n, {self._nq}), got {Q.shape}", field=field_name)
        if finite and not np.isfinite(Q).all():
            self._raise_not_finite(Q, field_name)
        return Q

    @staticmethod
    def _raise_not_finite(Q: np.ndarray, field_name: str) -> None:
        bad = np.argwhere(~np.isfinite(Q))[0]
        raise InvalidRequest("values must be finite (no NaN or Inf)", field=f"{field_name}[{bad[0]}][{bad[1]}]")

    def _batch_in_limits(self, Q: Any, field_name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(Q, in_limits (n,) bool)`` of a batch, ``InvalidRequest`` on a bad shape, NaN or Inf.

        With finite limits a row inside them is finite (NaN compares false), so the finiteness test runs only
        when some row is outside: on a planner's batches (all inside) this saves a pass over ``Q``.
        """
        Q = self._batch_matrix(Q, field_name, finite=False)
        ok = self._rows_in_limits(Q)
        if not (self._finite_limits and ok.all()) and not np.isfinite(Q).all():
            self._raise_not_finite(Q, field_name)
        return Q, ok

    @property
    def batch_backend(self) -> str:
        """The batch back-end in use: ``loop``, ``pool`` or ``tree_pool`` (``auto`` decides on first use)."""
        return self._backend if self._backend is not None else self.options.batch_mode

    def _pool_for(self, backend: str) -> Any:
        pool = self._pools.get(backend)
        if pool is None:
            n = self.options.threads
            if not self.options.broad_phase:
                pool = pin.GeometryPool(self._model, self._gmodel, n)
            elif backend == "tree_pool":
                pool = pin.TreeBroadPhaseManagerPool_DynamicAABBTreeCollisionManager(self._model, self._gmodel, n)
            else:
                pool = pin.BroadPhaseManagerPool_DynamicAABBTreeCollisionManager(self._model, self._gmodel, n)
            for gdata in pool.getGeometryDatas():
                self._history_free(gdata)
            self._pools[backend] = pool
        return pool

    def _run_backend(self, backend: str, Q: np.ndarray) -> np.ndarray:
        n = Q.shape[0]
        if backend == "loop":
            cc = self._cc
            return np.fromiter((cc(q, True) for q in Q), dtype=bool, count=n)
        pool = self._pool_for(backend)
        res = pin.computeCollisionsInParallel(self.options.threads, pool, np.asfortranarray(Q.T), True, False)
        return np.asarray(res, dtype=bool).reshape(n)

    def _calibrate(self, Q: np.ndarray) -> tuple[str, np.ndarray]:
        """Time each back-end on its own slice of ``Q``, keep the fastest; returns it and the slices' verdicts."""
        m = min(len(Q) // 3, 128)
        candidates = ("loop", "tree_pool", "pool") if self.options.broad_phase else ("loop", "pool")
        best, best_t = "loop", math.inf
        parts: list[np.ndarray] = []
        for backend in candidates:  # build the pools and start their threads outside the timing
            self._run_backend(backend, Q[:2])
        for k, backend in enumerate(candidates):
            t0 = time.perf_counter()
            parts.append(self._run_backend(backend, Q[k * m:(k + 1) * m]))
            dt = time.perf_counter() - t0
            if dt < best_t:
                best, best_t = backend, dt
        return best, np.concatenate(parts)

    def _collides_batch(self, Q: np.ndarray) -> np.ndarray:
        """Collision flags (n,) of in-limits rows (no counting)."""
        n = Q.shape[0]
        if n == 0:
            return np.zeros(0, dtype=bool)
        mode = self.options.batch_mode
        if n < self.options.batch_min or (mode == "auto" and self.options.threads == 1):
            return self._run_backend("loop", Q)
        if mode != "auto":
            return self._run_backend(mode, Q)
        # auto: measure the back-ends on the first big batch (and again every RECALIBRATE batches)
        if self._backend is None or (self._batches % RECALIBRATE == 0 and n >= 3 * 64):
            if n >= 3 * 64:
                self._batches += 1
                self._backend, head = self._calibrate(Q)
                if len(head) == n:
                    return head
                return np.concatenate([head, self._run_backend(self._backend, Q[len(head):])])
            return self._run_backend("loop", Q)
        self._batches += 1
        return self._run_backend(self._backend, Q)

    def is_valid_batch(self, Q: Any) -> np.ndarray:
        """Validity of many configurations: ``Q`` (n, nq) -> bool array (n,), ``True`` = in limits and free."""
        t0 = time.perf_counter()
        Q, ok = self._batch_in_limits(Q, "Q")
        n = Q.shape[0]
        if self._static_collision is not None:
            ok[:] = False
        elif ok.all():  # (a planner's batches)
            ok = ~self._batch_collisions(np.ascontiguousarray(Q))
        elif ok.any():
            idx = np.nonzero(ok)[0]
            ok[idx] = ~self._batch_collisions(np.ascontiguousarray(Q[idx]))
        c = self.counters
        c.configs += n
        c.time_s += time.perf_counter() - t0
        return ok

    def _batch_collisions(self, Q: np.ndarray) -> np.ndarray:
        """Collision verdicts (n,) of in-limit rows: the stage a subclass may put in front of the exact test."""
        return self._collides_batch(Q)

    def _interpolate(self, q0: np.ndarray, q1: np.ndarray, step: Any) -> tuple[np.ndarray, np.ndarray]:
        """The interpolation points (n, nq) of q0 -> q1 and their parameters t_i = i/n, i = 1..n."""
        if not (isinstance(step, int | float) and math.isfinite(step) and step > 0):
            raise InvalidRequest("must be a positive number", field="step")
        d = q1 - q0
        dmax = float(np.max(np.abs(d)))
        if not math.isfinite(dmax):
            field_name = "q0" if not np.all(np.isfinite(q0)) else "q1"
            raise InvalidRequest("values must be finite (no NaN or Inf)", field=field_name)
        # ceil(dmax / step), minus 1e-12 so that an exact multiple does not gain a point from rounding
        n = max(1, math.ceil(dmax / step - 1e-12)) if dmax > 0 else 1
        ts = np.arange(1, n + 1, dtype=float) / n
        Q = q0 + ts[:, None] * d
        Q[-1] = q1
        return Q, ts

    def first_collision(self, q0: Any, q1: Any, step: float = 0.01) -> MotionCheck:
        """Walk the straight joint-space segment q0 -> q1 at max-norm ``step`` (rad); stop at the first invalid point.

        Returns
        -------
        MotionCheck
            ``first_invalid``/``fraction`` of the first colliding (or out-of-limits) interpolated point, the
            point before it as ``last_valid``, and ``checks`` = configurations evaluated (q0 not included).
        """
        t0 = time.perf_counter()
        q0 = self._vector(q0, "q0")
        q1 = self._vector(q1, "q1")
        Q, ts = self._interpolate(q0, q1, step)
        n = len(ts)
        # the segment stays inside the limit box iff both ends do; otherwise flag the points outside
        inside = None
        if not (self._limits_ok(*q1.tolist()) and self._limits_ok(*q0.tolist())):
            inside = self._rows_in_limits(Q)
        # points up to the first one outside the limits get the collision test; that one is invalid anyway
        stop = n
        if inside is not None and not inside.all():
            stop = int(np.argmin(inside))
        if self._blocked:
            stop = 0
        hit, checks = self._scan(Q, False, stop)
        if hit < 0 and stop < n:
            hit, checks = stop, stop + 1
        return self._motion_result(q0, q1, Q, ts, hit, checks, t0)

    def _scan(self, Q: np.ndarray, bisect: bool, stop: int) -> tuple[int, int]:
        """The collision scan of a motion's interpolation points Q (n, nq), all inside the limits: the first ``stop``
        points of the walk from q0 (``bisect=False``) or of ``bisection_order(n)``; stops at the first colliding one.

        Returns (its row or -1, points visited). The hook a staged checker overrides (``spheres``): the motion
        checks' prologue (inputs, limits, counting) stays here."""
        cc = self._cc
        order = bisection_order(Q.shape[0]) if bisect else range(Q.shape[0])
        for k in range(stop):
            i = order[k]
            if cc(Q[i], True):
                return i, k + 1
        return -1, stop

    def _motion_result(self, q0: np.ndarray, q1: np.ndarray, Q: np.ndarray, ts: np.ndarray, hit: int, checks: int,
                       t0: float) -> MotionCheck:
        """Count a motion check that began at ``t0`` (perf_counter, s) and build its result.

        ``Q`` (n, nq) and ``ts`` (n,) are the interpolation points and parameters, ``hit`` the index of the first
        invalid point (-1 if none), ``checks`` the configurations evaluated.
        """
        c = self.counters
        c.configs += checks
        c.motions += 1
        c.time_s += time.perf_counter() - t0
        if hit < 0:
            return MotionCheck(True, None, 1.0, q1.copy(), checks)
        last = q0.copy() if hit == 0 else Q[hit - 1].copy()
        return MotionCheck(False, Q[hit].copy(), float(ts[hit]), last, checks)

    def check_motion(self, q0: Any, q1: Any, step: float = 0.01) -> bool:
        """``True`` if every interpolated point of q0 -> q1 (max-norm ``step``, rad) is valid.

        Same points and verdict as ``first_collision``, visited in bisection order (q1, the midpoint, the
        quarter points, ...), which finds a collision after fewer checks than walking from q0; a valid segment
        costs all n checks either way.
        """
        t0 = time.perf_counter()
        q0 = self._vector(q0, "q0")
        q1 = self._vector(q1, "q1")
        Q, ts = self._interpolate(q0, q1, step)
        n = len(ts)
        ok = not self._blocked
        checks = 0
        if ok and not (self._limits_ok(*q1.tolist()) and self._limits_ok(*q0.tolist())):
            ok = bool(self._rows_in_limits(Q).all())
        if ok:
            hit, checks = self._scan(Q, True, n)
            ok = hit < 0
        else:
            checks = 1
        c = self.counters
        c.configs += checks
        c.motions += 1
        c.time_s += time.perf_counter() - t0
        return ok

    def swept_certifier(self) -> Any:
        """The padded-clearance interval tester of this checker (``checking.swept.SweptCertifier``: the same
        geometry, pairs and broad phase), built on first use; ``None`` when the robot has a joint it does not handle
        or the base collides."""
        if self._swept is False:
            from servoplan.robot.checking.swept import SweptCertifier

            manager = MANAGERS.get(self.manager_name) if self.options.broad_phase else None
            self._swept = None if self._blocked else SweptCertifier.build(self._model, self._gmodel, self.counters,
                                                                          manager=manager)
            if self._swept is not None:
                self._swept.prepare()  # this thread's collision data, in the set-up rather than the first query
        return self._swept

    def colliding_pairs(self, q: Any) -> list[CheckedPair]:
        """Every checked pair in contact at ``q`` (all of them, not the first), by geometry and link names; a
        world-fixed robot geometry overlapping an obstacle comes first (kind ``"static"``). Joint limits are
        ignored (pure geometry); ``[]`` when ``q`` is collision-free."""
        q = self._vector(q, "q")
        if not np.all(np.isfinite(q)):
            raise InvalidRequest("values must be finite (no NaN or Inf)", field="q")
        out: list[CheckedPair] = []
        if self._static_collision is not None:
            a, b = self._static_collision.split(" vs ", 1)
            link = next((p.first_link for p in self._pairs if p.first == a), a)
            out.append(CheckedPair(a, b, link, b, "static"))
        data = self._model.createData()
        gd = self._history_free(self._gmodel.createData())
        pin.computeCollisions(self._model, data, self._gmodel, gd, q, False)
        out.extend(self._pairs[k] for k, r in enumerate(gd.collisionResults) if r.isCollision())
        return out

    def _distance_input(self, q: Any) -> tuple[np.ndarray, pin.GeometryData]:
        """``q`` checked (finite, the right length) and the distance queries' own geometry data."""
        q = self._vector(q, "q")
        if not np.all(np.isfinite(q)):
            raise InvalidRequest("values must be finite (no NaN or Inf)", field="q")
        if self._dist_gdata is None:
            self._dist_data = self._model.createData()
            self._dist_gdata = self._history_free(self._gmodel.createData())
        return q, self._dist_gdata

    def clearance(self, q: Any) -> float:
        """Minimum signed distance (m) between the checked pairs at ``q``; ≤ 0 when in collision.

        Joint limits are ignored here (pure geometry).
        """
        t0 = time.perf_counter()
        q, gd = self._distance_input(q)
        dmin = self._static_distance
        if len(self._gmodel.collisionPairs):
            pin.computeDistances(self._model, self._dist_data, self._gmodel, gd, q)
            dmin = min(dmin, min(float(r.min_distance) for r in gd.distanceResults))
        if dmin > 0 and (self._static_collision is not None or self._collides(q)):
            dmin = 0.0
        self.counters.distances += 1
        self.counters.time_s += time.perf_counter() - t0
        return float(dmin)

    # ------------------------------------------------------------------ room: distances of the pairs that can change
    def movable_pairs(self, samples: int = 12, tol: float = 1e-5) -> list[int]:
        """Indices (into ``checked_pairs``) of the pairs whose distance can change with the configuration.

        Every checked pair has a moving robot geometry (world-fixed geometry is tested once, at construction),
        but some still keep their distance whatever the arm does: a self pair of two bodies on the same joint,
        or the first link spinning about a vertical axis over a floor box. A pair counts as movable when its
        two geometries hang from different joints and its distance differs by more than ``tol`` (m) over
        ``samples`` configurations (the joint-range centre and a fixed seeded draw within the limits).
        Computed once per checker.
        """
        cached = self.__dict__.get("_movable_pairs")
        if cached is not None:
            return list(cached)
        gm = self._gmodel
        n_pairs = len(gm.collisionPairs)
        objs = gm.geometryObjects
        joints_differ = np.array([objs[p.first].parentJoint != objs[p.second].parentJoint
                                  for p in gm.collisionPairs], dtype=bool)
        lo = np.where(np.isfinite(self._lower), self._lower, -math.pi)
        hi = np.where(np.isfinite(self._upper), self._upper, math.pi)
        rng = np.random.default_rng(20260611)  # a fixed draw: the same pairs on every run
        Q = np.vstack([(lo + hi) / 2, rng.uniform(lo, hi, size=(max(samples, 2) - 1, self._nq))])
        D = np.vstack([self.pair_distances(q) for q in Q]) if n_pairs else np.zeros((len(Q), 0))
        varies = (D.max(axis=0) - D.min(axis=0)) > tol if n_pairs else np.zeros(0, dtype=bool)
        movable = [i for i in range(n_pairs) if joints_differ[i] and varies[i]]
        self.__dict__["_movable_pairs"] = tuple(movable)
        return list(movable)

    def pair_distances(self, q: Any) -> np.ndarray:
        """(n_pairs,) signed distance (m) of every checked pair at ``q`` (order of ``checked_pairs``); counted.

        Joint limits are ignored (pure geometry). A penetrating pair reports coal's signed (negative) distance
        where coal computes one, else 0.
        """
        t0 = time.perf_counter()
        q, gd = self._distance_input(q)
        out = np.zeros(len(self._gmodel.collisionPairs))
        if out.size:
            pin.computeDistances(self._model, self._dist_data, self._gmodel, gd, q)
            out[:] = [float(r.min_distance) for r in gd.distanceResults]
        self.counters.distances += 1
        self.counters.time_s += time.perf_counter() - t0
        return out

    def movable_clearance(self, q: Any) -> PairDistance:
        """The smallest distance over the pairs whose distance can change (``movable_pairs``), and that pair.

        This is the "room" of a configuration: a fixed link's distance to a static obstacle (the base 2 cm above
        a floor box) never counts. ``distance`` is ``inf`` (and the names empty) when no pair can change.
        A pair in contact reports a distance ≤ 0.
        """
        movable = self.movable_pairs()
        if not movable:
            return PairDistance(math.inf, "", "", "", "", "")
        d = self.pair_distances(q)[movable]
        k = int(np.argmin(d))
        p = self._pairs[movable[k]]
        return PairDistance(float(d[k]), p.first, p.second, p.first_link, p.second_link, p.kind)


def boundary_configurations(checker: CollisionChecker, rng: np.random.Generator, n: int,
                            bisections: int = 14) -> np.ndarray:
    """``n`` configurations near a collision boundary, for tests and benches: for random pairs of configurations
    with different verdicts, both ends after ``bisections`` halvings (the last gap is range / 2^bisections)."""
    out: list[np.ndarray] = []
    while len(out) < n:
        a, b = checker.robot.random_configurations(rng, 2)
        va, vb = checker.is_valid(a), checker.is_valid(b)
        if va == vb:
            continue
        for _ in range(bisections):
            m = 0.5 * (a + b)
            if checker.is_valid(m) == va:
                a = m
            else:
                b = m
        out.extend([a, b])
    return np.array(out[:n])
