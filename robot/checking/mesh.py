"""FastCollisionChecker: the exact mesh checker's verdicts, faster (convex-hull certificate + grouped C++ tests).

Same public API and the same answers as ``CollisionChecker`` (it subclasses it and reuses its geometry model,
pairs, limits and static base test); only *how* a verdict is reached differs.

Exact test: stages of one C++ call each (FK, placements, broad
phase and narrow phase inside Pinocchio), each stopping at its first collision
    * **Hull certificates**: a second geometry model in which every mesh is replaced by the convex hull of its
      vertices (``hull_geometry_model``; primitives kept), every pair with security margin
      ``FastOptions.margin``. A hull contains every triangle of its mesh, so "no hull pair closer than the
      margin" proves every mesh pair apart. ``hull_all`` (every live pair) certifies ~93 % of the UR5's free
      MBM configurations and ~99 % of the Panda's; ``hull_self`` (the self pairs) spares the costly mesh-mesh
      tests.
    * **Exact mesh tests**: ``exact_obs`` = the robot-obstacle pairs on OBB-tree copies of the meshes
      (``obb_mesh``: the same triangles, ~2x cheaper than Pinocchio's OBBRSS trees against primitives, for a
      contact as for a near miss); ``exact_self`` = the self pairs on the original meshes.
    Order: ``exact_obs`` -> (``hull_self`` free => free) -> ``exact_self``; while the moving average of free
    verdicts exceeds ``HULL_FIRST`` (motion walks) ``hull_all`` runs first and usually answers alone. Every
    order covers every live pair, so the verdict is the mesh checker's whatever the order.
    Pairs whose two bodies share a parent joint never change and are decided once at construction. Motion
    checks walk the reference's grid from q0 (``first_collision``) or in bisection order (``check_motion``).

History: Pinocchio's requests warm-start GJK from the pair's previous query by default, which made a verdict
within ~1e-5 m of contact depend on the configurations seen before; ``CollisionChecker`` starts every query from
the default guess (``_history_free``) and these stages' requests get the same policy, so verdicts are history-free.

Proxy path (``is_valid_batch_proxies``; motions with ``FastOptions(skip_steps=True)``)
    1. **Batched proxy broad phase** (``servoplan.robot.checking.proxy``): forward kinematics of a batch in NumPy, each
       robot geometry's covering spheres (coarse, then fine where the coarse ones touch) placed in the world,
       and lower bounds on the distance of every checked pair (spheres vs exact box / cylinder / sphere /
       half-space obstacles, sphere sets vs sphere sets between bodies). Bound > ``margin``: pair certified free.
    2. **Exact narrow phase only where proxies touch**: ``pin.computeCollision`` on the flagged pairs alone,
       cheapest first (primitive < mesh, fewer triangles first), recently colliding pairs before all others.
    3. **Certified step skipping**: at a configuration whose pair bounds ``d_p`` are known (proxies, or exact
       ``computeDistance`` on the pairs whose proxies touch), every point ``q + t (q1 - q0)`` with
       ``|t| * pair_lever[p] @ |q1 - q0| < d_p - margin`` for all pairs is free (``pair_lever``: the per-joint
       Lipschitz bound of ``RobotProxies.lever``, restricted for robot-robot pairs to the joints that are not
       common ancestors of both bodies), and each pair also keeps its own ball. Coarse-to-fine rounds over the
       reference's grid; the exact test runs only on points no ball covers and whose proxies touch.
    On this machine the NumPy pipeline costs more per configuration than the C++ broad phase it would prune
    (see ``docs/benchmarks/mbm.md``), so it is not the default; it is exact and tested all the same.

Grid: ``n = ceil(max|q1 - q0| / step)`` (the reference's), so ``first_collision`` returns the reference's
``first_invalid``; with ``FastOptions(motion_step=s)`` every motion check runs at ``min(step, s)``.
Units: radians, metres; batches (n, nq).
"""

from __future__ import annotations

import contextlib
import functools
import math
import time
from dataclasses import dataclass, field
from typing import Any

import coal
import numpy as np
import pinocchio as pin

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking.exact import (
    MANAGERS,
    CollisionChecker,
    CollisionOptions,
    MotionCheck,
)
from servoplan.robot.checking.proxy import (
    ObstacleProxies,
    ProxyOptions,
    RobotProxies,
    fit_obstacle_proxies,
    fit_robot_proxies,
    point_obstacle_distance,
    point_obstacle_distance_sel,
)
from servoplan.robot.model import RobotModel
from servoplan.robot.scene import Scene


def _bisection(n: int) -> list[int]:
    """Indices 0..n-1 in bisection order: the last point (q1), then midpoints of ever finer halves."""
    order = [n - 1]
    seen = {n - 1}
    step = n
    while step > 1:
        half = step // 2 if step % 2 == 0 else (step + 1) // 2
        for start in range(-1, n - 1, step):
            i = start + half
            if 0 <= i < n and i not in seen:
                seen.add(i)
                order.append(i)
        step = half
    order += [i for i in range(n) if i not in seen]
    return order


#: managers ``FastOptions.manager`` accepts: every one of ``collision.MANAGERS`` except ``sap``, whose coal
#: implementation (coal 3.0.3) misses real contacts (5 of 4200 MBM configurations, up to 7 mm deep)
FAST_MANAGERS = tuple(m for m in MANAGERS if m != "sap")
#: the hull pipeline runs its all-pairs hull certificate first while the moving average of free verdicts is
#: above this (measured break-even on MBM: ~0.8 for both robots); ``HULL_RATE`` = that average's weight per call
HULL_FIRST = 0.8
HULL_RATE = 0.05


@dataclass(frozen=True)
class FastOptions:
    """Options of the fast checker (none of them changes a verdict).

    Parameters
    ----------
    margin : float
        A proxy pair is "apart" only if its distance bound exceeds this (m, >= 0, default 1e-4): slack for
        round-off between our NumPy kinematics and Pinocchio's.
    skip_steps : bool
        Motion checks through the proxy pipeline with certified step skipping (clearance balls, see the module
        docstring). Default ``False``: measured slower than the C++ walk on MBM on this machine (NumPy overhead
        per batch exceeds what the balls save near the shelves); the verdicts are identical either way.
    manager : str
        Pinocchio broad-phase manager of the exact test's stages: ``auto`` (``naive``, measured fastest for these
        stages on MBM) or one name of ``FAST_MANAGERS``.
    batch : int
        Largest batch pushed through the proxy pipeline at once (1..65536, default 32; larger batches
        spill the fine-level temporaries out of the CPU caches).
    proxy : ProxyOptions
        Sphere fitting (spheres per geometry, target radius).
    motion_step : float or None
        If set (rad, > 0), every motion check (``first_collision``, ``check_motion``) runs on the grid of
        ``min(step, motion_step)`` whatever step the caller asks for (e.g. the API's 0.01 rad smoothing checks
        become 0.005 rad checks). ``None`` (default) keeps the reference's grid for the requested step, hence
        identical ``first_invalid``.
    obb : bool
        Run the hull pipeline's robot-obstacle exact stage on OBB-tree copies of the meshes (``obb_mesh``: same
        triangles; default ``True``, measured faster); ``False`` = the OBBRSS trees of the geometry model.
    """

    margin: float = 1e-4
    skip_steps: bool = False
    manager: str = "auto"
    batch: int = 32
    proxy: ProxyOptions = field(default_factory=ProxyOptions)
    motion_step: float | None = None
    obb: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.margin, int | float) and math.isfinite(self.margin) and self.margin >= 0):
            raise InvalidRequest("must be a non-negative number", field="fast.margin")
        if not isinstance(self.skip_steps, bool):
            raise InvalidRequest("must be true or false", field="fast.skip_steps")
        if self.manager != "auto" and self.manager not in FAST_MANAGERS:
            raise InvalidRequest(f"must be auto or one of {', '.join(FAST_MANAGERS)}", field="fast.manager")
        if not isinstance(self.batch, int) or not 1 <= self.batch <= 65536:
            raise InvalidRequest("must be an integer in [1, 65536]", field="fast.batch")
        if not isinstance(self.proxy, ProxyOptions):
            raise InvalidRequest("must be a ProxyOptions", field="fast.proxy")
        if self.motion_step is not None and not (isinstance(self.motion_step, int | float)
                                                 and math.isfinite(self.motion_step) and self.motion_step > 0):
            raise InvalidRequest("must be a positive number or null", field="fast.motion_step")
        if not isinstance(self.obb, bool):
            raise InvalidRequest("must be true or false", field="fast.obb")


@dataclass
class FastCounters:
    """Where the fast checker spent its effort."""

    proxy_configs: int = 0  # configurations whose proxies were evaluated
    exact_configs: int = 0  # configurations that needed the exact narrow phase
    exact_pairs: int = 0  # exact pair tests run
    exact_distances: int = 0  # exact pair distances computed for motion certificates
    certified: int = 0  # motion-check points certified by a clearance ball (never evaluated)

    def to_json(self) -> dict[str, int]:
        """The counters as a JSON object."""
        return {"proxy_configs": self.proxy_configs, "exact_configs": self.exact_configs,
                "exact_pairs": self.exact_pairs,
                "exact_distances": self.exact_distances, "certified": self.certified}


@dataclass
class _Kinematics:
    """NumPy forward kinematics of a serial/tree chain of one-DoF revolute/prismatic joints."""

    parents: list[int]
    iq: list[int]
    kind: list[str]  # "R" | "P" | "" (unsupported: fall back to Pinocchio)
    axis: list[np.ndarray]
    rot0: list[np.ndarray]
    trans0: list[np.ndarray]
    supported: bool


def _kinematics(model: pin.Model) -> _Kinematics:
    from servoplan.robot.checking.proxy import _joint_axis

    parents, iqs, kinds, axes, rots, transs = [0], [0], [""], [np.zeros(3)], [np.eye(3)], [np.zeros(3)]
    ok = True
    for j in range(1, int(model.njoints)):
        ax = _joint_axis(model.joints[j])
        parents.append(int(model.parents[j]))
        iqs.append(int(model.idx_qs[j]))
        if ax is None:
            ok = False
            kinds.append("")
            axes.append(np.zeros(3))
        else:
            kinds.append(ax[0])
            axes.append(ax[1])
        M = model.jointPlacements[j]
        rots.append(np.asarray(M.rotation, dtype=float).copy())
        transs.append(np.asarray(M.translation, dtype=float).copy())
    return _Kinematics(parents, iqs, kinds, axes, rots, transs, ok)


def mesh_hull(geom: coal.BVHModelBase) -> coal.CollisionGeometry | None:
    """The convex hull of a coal mesh's vertices, in the mesh's frame (``None`` if degenerate: flat or < 4 points).

    The hull contains every triangle, so a hull apart from a body certifies the mesh apart from it. It is cached
    on the mesh object (coal's ``convex`` member: ``buildConvexHull``), so checkers of one robot share it.
    """
    hull = getattr(geom, "convex", None)
    if hull is None:
        V = np.asarray(geom.vertices(), dtype=float)
        if V.shape[0] < 4 or np.linalg.matrix_rank(V - V.mean(axis=0), tol=1e-9) < 3:
            return None
        try:
            geom.buildConvexHull(False, "Qt")
        except Exception:  # qhull refuses degenerate input with plain RuntimeErrors
            return None
        hull = geom.convex
        if hull is None:
            return None
    hull.computeLocalAABB()
    return hull


def obb_mesh(geom: coal.BVHModelBase) -> coal.BVHModelOBB:
    """The same triangles as ``geom`` in a new coal ``BVHModelOBB``.

    Same vertices, same triangles, hence the same leaf tests and verdicts as the mesh; only the bounding-volume
    tree differs. Against primitives it measured ~2x faster than the OBBRSS trees Pinocchio loads (both for a
    contact and for a near miss), so the hull pipeline runs its robot-obstacle exact stages on it.
    """
    verts = np.asarray(geom.vertices(), dtype=float)
    n = int(geom.num_tris)
    tris = np.empty((n, 3), dtype=np.int64)
    for i in range(n):
        t = geom.tri_indices(i)
        tris[i, 0], tris[i, 1], tris[i, 2] = t[0], t[1], t[2]
    out = coal.BVHModelOBB()
    out.beginModel(n, verts.shape[0])
    out.addVertices(verts)
    out.addTriangles(tris)
    out.endModel()
    out.computeLocalAABB()
    return out


def obb_geometry_model(gm: pin.GeometryModel, cache: dict[str, Any] | None = None,
                       n_cached: int = 0) -> pin.GeometryModel:
    """A copy of ``gm`` whose meshes are ``obb_mesh`` copies (same triangles, indices and pairs).

    ``cache`` (geometry name -> OBB mesh) is filled and reused for the first ``n_cached`` geometries (the
    robot's, which every checker of that robot shares; scene meshes are always rebuilt).
    """
    out = pin.GeometryModel()
    for gi, g in enumerate(gm.geometryObjects):
        obj = g.copy()
        geo = g.geometry
        if isinstance(geo, coal.BVHModelBase) and not isinstance(geo, coal.BVHModelOBB):
            key = f"{g.name}|{int(geo.num_tris)}|{int(geo.num_vertices)}"
            use = cache is not None and gi < n_cached
            mesh = cache.get(key) if use else None
            if mesh is None:
                mesh = obb_mesh(geo)
                if use:
                    cache[key] = mesh
            obj.geometry = mesh
        out.addGeometryObject(obj)
    for p in gm.collisionPairs:
        out.addCollisionPair(pin.CollisionPair(int(p.first), int(p.second)))
    return out


def geometry_hull(geom: coal.CollisionGeometry) -> coal.CollisionGeometry | None:
    """The convex hull standing in for ``geom`` in a hull model: ``mesh_hull`` of a mesh, ``None`` for anything else
    (a primitive is its own proxy)."""
    return mesh_hull(geom) if isinstance(geom, coal.BVHModelBase) else None


def hull_geometry_model(gm: pin.GeometryModel, hulls: list[Any] | None = None) -> pin.GeometryModel:
    """A copy of ``gm`` whose meshes are replaced by their convex hulls (``hulls``, one per geometry, ``None`` to
    keep it; default ``geometry_hull`` of each); same indices and pairs, sharing the other geometries.

    Primitives (and meshes without a hull) keep their geometry, so every hull-model pair is a conservative proxy
    of the same pair of ``gm``: apart here => apart there.
    """
    if hulls is None:
        hulls = [geometry_hull(g.geometry) for g in gm.geometryObjects]
    out = pin.GeometryModel(gm)  # the same objects and pairs (a copy; the geometries shared)
    for i, h in enumerate(hulls):
        if h is not None:
            out.geometryObjects[i].geometry = h
    return out


class FastCollisionChecker(CollisionChecker):
    """``CollisionChecker`` with a sphere-proxy broad phase, cheapest-pair-first exact tests and step skipping.

    Parameters
    ----------
    robot, scene, options
        As for ``CollisionChecker`` (``options`` only affects ``clearance`` and the inherited helpers).
    fast : FastOptions, optional
        Proxy margin, step skipping, batch size, sphere fitting.
    proxies : RobotProxies, optional
        Pre-fitted robot proxies (``fit_robot_proxies``) to share between checkers of the same robot (fitting
        costs ~0.1-1 s on large meshes); fitted here when omitted.
    """

    def __init__(self, robot: RobotModel, scene: Scene, options: CollisionOptions | None = None,
                 fast: FastOptions | None = None, proxies: RobotProxies | None = None, *,
                 base_dir: Any = None) -> None:
        super().__init__(robot, scene, options, base_dir=base_dir)
        self.fast = fast if fast is not None else FastOptions()
        self.fast_counters = FastCounters()
        gm = self._gmodel
        nr = self._n_robot_geoms
        if proxies is not None and proxies.n_geoms != nr:
            raise InvalidRequest("proxies were fitted to another robot", field="proxies")
        self._proxies = proxies  # fitted on first use when not given (the default exact path never needs them)
        self._lever_cache: np.ndarray | None = None
        self._kin = _kinematics(self._model)
        self._xdata = self._model.createData()
        self._xgdata = gm.createData()
        pairs = list(gm.collisionPairs)
        n_pairs = len(pairs)
        world = sorted({int(i) for p in pairs for i in (p.first, p.second) if int(i) >= nr})
        self._obs: ObstacleProxies = fit_obstacle_proxies(gm, world)
        obs_pos = {g: k for k, g in enumerate(world)}
        G, O = nr, len(world)
        objs = list(gm.geometryObjects)
        # pairs whose two bodies share a parent joint never change: decide them once, here
        self._rigid_collision: str | None = None
        live = np.ones(n_pairs, dtype=bool)
        if n_pairs:
            pin.forwardKinematics(self._model, self._xdata, pin.neutral(self._model))
            pin.updateGeometryPlacements(self._model, self._xdata, gm, self._xgdata)
        obs_rows: list[tuple[int, int, int]] = []  # (pair id, robot geometry, obstacle position)
        self_rows: list[tuple[int, int, int]] = []  # (pair id, geometry a, geometry b)
        for pid, p in enumerate(pairs):
            a, b = int(p.first), int(p.second)
            if objs[a].parentJoint == objs[b].parentJoint:
                live[pid] = False
                if pin.computeCollision(gm, self._xgdata, pid) and self._rigid_collision is None:
                    self._rigid_collision = f"{objs[a].name} vs {objs[b].name}"
                continue
            if a < nr and b < nr:
                self_rows.append((pid, a, b))
            elif a < nr or b < nr:
                g, w = (a, b) if a < nr else (b, a)
                obs_rows.append((pid, g, obs_pos[w]))
            else:
                live[pid] = False
        self._live = live
        self._obs_ids = np.array([r[0] for r in obs_rows], dtype=np.intp)
        self._obs_g = np.array([r[1] for r in obs_rows], dtype=np.intp)
        self._obs_o = np.array([r[2] for r in obs_rows], dtype=np.intp)
        self._self_ids = np.array([r[0] for r in self_rows], dtype=np.intp)
        self._self_a = np.array([r[1] for r in self_rows], dtype=np.intp)
        self._self_b = np.array([r[2] for r in self_rows], dtype=np.intp)
        # coarse obstacle table (G, O) -> row index in obs_rows (or -1)
        self._obs_table = np.full((G, O), -1, dtype=np.intp)
        self._obs_table[self._obs_g, self._obs_o] = np.arange(len(obs_rows))
        self._obs_geoms = np.unique(self._obs_g)
        # exact-test cost estimate per pair: primitives ~1, meshes grow with log2(triangles)
        gcost = np.ones(len(objs))
        for gi, g in enumerate(objs):
            if isinstance(g.geometry, coal.BVHModelBase):
                gcost[gi] = 2.0 + math.log2(max(2, int(g.geometry.num_tris)))
        self._pair_cost = np.array([gcost[int(p.first)] + gcost[int(p.second)] for p in pairs]) if pairs \
            else np.zeros(0)
        self._pair_hits = np.zeros(n_pairs)
        self._n_pairs = n_pairs
        self._blocked = self._static_collision is not None or self._rigid_collision is not None
        self.fast_manager = self._pick_manager()

    @property
    def proxies(self) -> RobotProxies:
        """The robot's sphere proxies (fitted on first use; pass them to other checkers of the same robot)."""
        if self._proxies is None:
            self._proxies = fit_robot_proxies(self._model, self._gmodel, self._n_robot_geoms, self.fast.proxy)
        return self._proxies

    @property
    def _pair_lever(self) -> np.ndarray:
        """Per-pair Lipschitz bound (P, nq): an obstacle pair moves with its geometry; a robot-robot pair only
        through the joints that are not common ancestors of both bodies."""
        if self._lever_cache is None:
            px = self.proxies
            anc = px.ancestors
            lev = np.zeros((self._n_pairs, self._nq))
            if self._obs_ids.size:
                lev[self._obs_ids] = px.lever[self._obs_g]
            if self._self_ids.size:
                ja, jb = px.joint[self._self_a], px.joint[self._self_b]
                only_a, only_b = anc[ja] & ~anc[jb], anc[jb] & ~anc[ja]
                lev[self._self_ids] = px.lever[self._self_a] * only_a + px.lever[self._self_b] * only_b
            self._lever_cache = lev
        return self._lever_cache

    def _stage(self, gm: pin.GeometryModel, pairs: np.ndarray, manager: str, margin: float) -> Any:
        """``q -> bool``: any of the pair ids ``pairs`` of ``gm`` in collision (a broad-phase manager over them).

        ``margin`` > 0 (m) is the security margin of every pair (a pair "collides" when closer than it).
        Returns ``(callable, keep-alive tuple)``.
        """
        data = self._model.createData()
        gdata = gm.createData()
        if margin:
            for req in gdata.collisionRequests:
                req.security_margin = margin
        self._history_free(gdata)  # the reference's GJK policy; after the margin: the distance bound is set from it
        keep = np.zeros(len(gm.collisionPairs), dtype=bool)
        keep[pairs] = True
        for pid in np.nonzero(~keep)[0].tolist():
            gdata.deactivateCollisionPair(pid)
        mgr = getattr(pin, MANAGERS[manager])(self._model, gm, gdata)
        return functools.partial(pin.computeCollisions, self._model, data, mgr), (data, gdata, mgr)

    def _hull_test(self, manager: str) -> tuple[Any, tuple[Any, ...]]:
        """The exact test ``cc(q, stop) -> bool`` (the verdicts of one broad-phase manager over every pair of the
        checker's geometry model) and its keep-alive parts.

        Stages (each one Pinocchio call, stopping at its first collision):
        ``hull_all`` every live pair on the hull model with security margin ``FastOptions.margin`` (no pair
        within it => every mesh pair apart: free); ``exact_obs`` the robot-obstacle pairs on the OBB meshes;
        ``hull_self`` the self pairs on the hull model (apart => every self pair apart); ``exact_self`` the self
        pairs on the original meshes. Order: ``exact_obs`` -> ``hull_self`` -> ``exact_self``, preceded by
        ``hull_all`` while the recent verdicts are mostly free (moving average of the free fraction above
        ``HULL_FIRST``: motion walks), where the certificate usually answers alone. Every order covers every
        live pair, so the verdict is the same.
        """
        margin = max(self.fast.margin, 1e-9)
        live = np.nonzero(self._live)[0]
        obs, slf = self._obs_ids, self._self_ids
        hull_gm = self._hull_model
        parts: list[Any] = []

        def stage(gm: pin.GeometryModel, ids: np.ndarray, m: float) -> Any:
            if ids.size == 0:
                return None
            fn, keep = self._stage(gm, ids, manager, m)
            parts.append(keep)
            return fn

        hull_all = stage(hull_gm, live, margin)
        exact_obs = stage(self._obb_model if self.fast.obb else self._gmodel, obs, 0.0)
        self_gm, self_hull = self._self_models  # robot geometries only: cheaper broad phase
        hull_self = stage(self_hull, np.arange(slf.size), margin)
        exact_self = stage(self_gm, np.arange(slf.size), 0.0)
        if hull_all is None:  # nothing to test
            return (lambda q, stop=True: False), ()
        free_rate = [0.5]  # moving average of the free verdicts (only picks the order)
        keep_rate, gain = 1.0 - HULL_RATE, HULL_RATE

        def cc(q: np.ndarray, stop: bool = True) -> bool:
            rate = free_rate[0]
            if rate > HULL_FIRST and not hull_all(q, True):
                hit = False
            elif exact_obs is not None and exact_obs(q, True):
                hit = True
            elif exact_self is None or not hull_self(q, True):
                hit = False
            else:
                hit = bool(exact_self(q, True))
            free_rate[0] = keep_rate * rate + (0.0 if hit else gain)
            return hit

        return cc, tuple(parts)

    @functools.cached_property
    def _obb_model(self) -> pin.GeometryModel:
        """The checker's geometry model with OBB trees on the meshes (same triangles, indices and pairs).

        The trees are memoised on the ``RobotModel`` (``load_robot`` caches robots), so the checkers of one robot
        share them (a 40k-triangle mesh takes ~0.1 s).
        """
        cache: dict[str, Any] = {}
        with contextlib.suppress(AttributeError):  # a robot object without an instance dict: no sharing
            cache = self.robot.__dict__.setdefault("_fast_obb_meshes", cache)
        return obb_geometry_model(self._gmodel, cache, self._n_robot_geoms)

    @functools.cached_property
    def _self_models(self) -> tuple[pin.GeometryModel, pin.GeometryModel]:
        """The robot's geometries alone with the live self pairs (in ``_self_ids`` order): meshes, and hulls."""
        gm = pin.GeometryModel()
        for g in list(self._gmodel.geometryObjects)[: self._n_robot_geoms]:
            gm.addGeometryObject(g.copy())
        for a, b in zip(self._self_a.tolist(), self._self_b.tolist(), strict=True):
            gm.addCollisionPair(pin.CollisionPair(a, b))
        return gm, hull_geometry_model(gm)

    @functools.cached_property
    def _hull_model(self) -> pin.GeometryModel:
        """The checker's geometry model with every mesh replaced by its convex hull (same indices and pairs)."""
        return hull_geometry_model(self._gmodel)

    def _pick_manager(self) -> str:
        """Install the exact test ``self._cc`` with the configured broad-phase manager (``auto``: ``naive``)."""
        name = "naive" if self.fast.manager == "auto" else self.fast.manager
        cc, keep = self._hull_test(name)
        self._cc_parts = (cc, keep)  # keep data/gdata/managers alive with the callable
        self._cc = cc
        return name

    #: not an exact (continuous) segment test: the planners' bridge must keep sampling points itself
    exact_motions = False

    def reset_counters(self) -> None:
        """Zero the counters (both the common ones and ``fast_counters``)."""
        super().reset_counters()
        self.fast_counters = FastCounters()

    # ------------------------------------------------------------------ kinematics + proxies
    def _fk(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (n, njoints, 3, 3) and translations (n, njoints, 3) of every joint frame."""
        n = Q.shape[0]
        k = self._kin
        nj = len(k.parents)
        R = np.empty((n, nj, 3, 3))
        t = np.empty((n, nj, 3))
        R[:, 0] = np.eye(3)
        t[:, 0] = 0.0
        if not k.supported:
            for i in range(n):
                pin.forwardKinematics(self._model, self._xdata, Q[i])
                for j in range(1, nj):
                    M = self._xdata.oMi[j]
                    R[i, j] = M.rotation
                    t[i, j] = M.translation
            return R, t
        for j in range(1, nj):
            p = k.parents[j]
            Rp, tp = R[:, p], t[:, p]
            Rb = Rp @ k.rot0[j]
            tb = tp + Rp @ k.trans0[j]
            qj = Q[:, k.iq[j]]
            a = k.axis[j]
            if k.kind[j] == "R":
                c, s = np.cos(qj), np.sin(qj)
                K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
                Rq = np.eye(3) + s[:, None, None] * K + (1.0 - c)[:, None, None] * (K @ K)
                R[:, j] = Rb @ Rq
                t[:, j] = tb
            else:
                R[:, j] = Rb
                t[:, j] = tb + Rb @ a * qj[:, None]
        return R, t

    def _pair_bounds(self, Q: np.ndarray) -> np.ndarray:
        """Lower bounds (n, P) on every live pair's distance (m), in collision-pair order (``inf`` if not live).

        Coarse spheres for every pair; the fine spheres only where the coarse bound is within the margin.
        """
        px = self.proxies
        n = Q.shape[0]
        margin = self.fast.margin
        R, t = self._fk(Q)
        out = np.full((n, self._n_pairs), np.inf)
        jg = px.joint
        Cc = np.matmul(R[:, jg], px.coarse_centres[None, :, :, None])[..., 0] + t[:, jg]  # (n, G, 3)
        if self._obs_ids.size:
            Dc = point_obstacle_distance(Cc, self._obs) - px.coarse_radii[:, None]  # (n, G, O)
            vals = Dc[:, self._obs_g, self._obs_o]  # (n, Po)
            ii, kk = np.nonzero(vals <= margin)
            if ii.size:
                g, o = self._obs_g[kk], self._obs_o[kk]
                Rg, tg = R[ii, jg[g]], t[ii, jg[g]]  # (T, 3, 3), (T, 3)
                F = np.matmul(px.fine_centres[g], Rg.transpose(0, 2, 1)) + tg[:, None, :]  # (T, K, 3)
                d = point_obstacle_distance_sel(F, self._obs, o) - px.fine_radii[g]
                vals[ii, kk] = d.min(axis=1)
            out[:, self._obs_ids] = vals
        if self._self_ids.size:
            a, b = self._self_a, self._self_b
            diff = Cc[:, a] - Cc[:, b]
            vals = np.sqrt(np.einsum("npi,npi->np", diff, diff)) - (px.coarse_radii[a] + px.coarse_radii[b])
            ii, kk = np.nonzero(vals <= margin)
            if ii.size:
                ga, gb = a[kk], b[kk]
                Fa = np.matmul(px.mid_centres[ga], R[ii, jg[ga]].transpose(0, 2, 1)) + t[ii, jg[ga]][:, None, :]
                Fb = np.matmul(px.mid_centres[gb], R[ii, jg[gb]].transpose(0, 2, 1)) + t[ii, jg[gb]][:, None, :]
                sq = (np.einsum("tki,tki->tk", Fa, Fa)[:, :, None] + np.einsum("tki,tki->tk", Fb, Fb)[:, None, :]
                      - 2.0 * np.matmul(Fa, Fb.transpose(0, 2, 1)))
                dist = np.sqrt(np.maximum(sq, 0.0))
                dist = dist - px.mid_radii[ga][:, :, None] - px.mid_radii[gb][:, None, :]
                vals[ii, kk] = dist.reshape(ii.size, -1).min(axis=1)
            out[:, self._self_ids] = vals
        return out

    def _exact(self, q: np.ndarray, flagged: np.ndarray) -> bool:
        """Exact narrow phase on the pair ids ``flagged`` (cheapest and recently colliding first)."""
        model, data, gm, gd = self._model, self._xdata, self._gmodel, self._xgdata
        pin.forwardKinematics(model, data, q)
        pin.updateGeometryPlacements(model, data, gm, gd)
        fc = self.fast_counters
        fc.exact_configs += 1
        if flagged.size > 1:
            key = self._pair_cost[flagged] - 1000.0 * np.minimum(self._pair_hits[flagged], 50.0)
            flagged = flagged[np.argsort(key, kind="stable")]
        for pid in flagged.tolist():
            fc.exact_pairs += 1
            if pin.computeCollision(gm, gd, pid):
                self._pair_hits[pid] += 1.0
                return True
        return False

    def _collides_many(self, Q: np.ndarray) -> np.ndarray:
        """Collision flags (n,) of in-limits configurations (no counting except ``fast_counters``)."""
        n = Q.shape[0]
        out = np.zeros(n, dtype=bool)
        if n == 0:
            return out
        margin = self.fast.margin
        b = self.fast.batch
        for s in range(0, n, b):
            sub = Q[s:s + b]
            flag = self._pair_bounds(sub) <= margin
            self.fast_counters.proxy_configs += sub.shape[0]
            rows = np.nonzero(flag.any(axis=1))[0]
            for i in rows.tolist():
                out[s + i] = self._exact(sub[i], np.nonzero(flag[i])[0])
        return out

    def _collides(self, q: np.ndarray) -> bool:
        """Collision test of one in-limits configuration (no counting)."""
        return bool(self._cc(q, True))

    # is_valid: the inherited one (unrolled limits test, then ``self._blocked`` and ``self._cc``)

    def in_collision(self, q: Any) -> bool:
        """``True`` if ``q`` is in collision, whatever the limits; counted."""
        t0 = time.perf_counter()
        q = self._vector(q, "q")
        if not np.all(np.isfinite(q)):
            raise InvalidRequest("values must be finite (no NaN or Inf)", field="q")
        hit = self._blocked or bool(self._cc(q, True))
        self.counters.configs += 1
        self.counters.time_s += time.perf_counter() - t0
        return hit

    def is_valid_batch_proxies(self, Q: Any) -> np.ndarray:
        """``is_valid_batch`` through the NumPy proxy pipeline (batched spheres, exact pairs where they touch)."""
        Q, ok = self._batch_in_limits(Q, "Q")
        if self._blocked:
            ok[:] = False
        elif ok.any():
            idx = np.nonzero(ok)[0]
            ok[idx] = ~self._collides_many(np.ascontiguousarray(Q[idx]))
        self.counters.configs += Q.shape[0]
        return ok

    def proxy_clearance(self, q: Any) -> float:
        """Lower bound (m) on the clearance at ``q`` from the proxies alone (rigid pairs excluded)."""
        q = self._vector(q, "q")
        pb = self._pair_bounds(q[None, :])
        return float(pb.min()) if pb.size else math.inf

    # ------------------------------------------------------------------ public API
    def is_valid_batch(self, Q: Any) -> np.ndarray:
        """Validity of many configurations: ``Q`` (n, nq) -> bool array (n,), ``True`` = in limits and free."""
        t0 = time.perf_counter()
        Q, ok = self._batch_in_limits(Q, "Q")
        n = Q.shape[0]
        if self._blocked:
            ok[:] = False
        elif ok.any():
            idx = np.nonzero(ok)[0]
            sub = Q if idx.size == n else Q[idx]
            cc = self._cc
            ok[idx] = [not cc(q, True) for q in sub]
        c = self.counters
        c.configs += n
        c.time_s += time.perf_counter() - t0
        return ok

    def _certificate(self, pb: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Certified radius (n,) in segment-fraction units around each row of pair bounds ``pb`` (n, P).

        ``w`` = |q1 - q0| (nq,): moving by ``t`` along the segment moves pair ``p``'s bodies closer by at most
        ``t * pair_lever[p] @ w``; the radius is ``min_p (pb[p] - margin) / (pair_lever[p] @ w)`` (0 if any
        pair is within the margin).
        """
        v = self._pair_lever @ w  # (P,)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = (pb - self.fast.margin) / v[None, :]
        r = np.where(np.isinf(pb), np.inf, r)
        r = np.where(np.isnan(r), 0.0, r)
        rho = r.min(axis=1) if r.shape[1] else np.full(pb.shape[0], np.inf)
        return np.maximum(rho, 0.0)

    def _exact_bounds(self, pb_row: np.ndarray, flagged: np.ndarray) -> np.ndarray:
        """Pair bounds of a configuration just found free by ``_exact`` with exact distances on ``flagged``."""
        row = pb_row.copy()
        gm, gd = self._gmodel, self._xgdata
        for pid in flagged.tolist():
            row[pid] = float(pin.computeDistance(gm, gd, pid).min_distance)
        self.fast_counters.exact_distances += flagged.size
        return row

    def _cover(self, state: np.ndarray, ts: np.ndarray, ti: float, rho: float) -> None:
        """Mark grid points within ``rho`` (segment fraction) of ``ti`` as certified (unknown/pending -> free)."""
        if rho <= 0:
            return
        rho *= 1 - 1e-9
        lo = int(np.searchsorted(ts, ti - rho, side="right"))
        hi = int(np.searchsorted(ts, ti + rho, side="left"))
        seg = state[lo:hi]
        seg[seg == 0] = 1

    def _motion(self, q0: np.ndarray, q1: np.ndarray, Q: np.ndarray, ts: np.ndarray,
                inside: np.ndarray | None, order: str) -> tuple[int, int]:
        """Index of the first invalid interpolation point (-1 if none; for ``order="any"`` any invalid one)
        and the number of configurations whose proxies were evaluated.

        Coarse-to-fine rounds: a few points of every run of undecided grid points are evaluated in one proxy
        batch; a point whose proxies are apart is free and certifies a ball around it; a point whose proxies
        touch gets the exact test on the touching pairs (minus pairs certified by their own earlier ball) and,
        if free, exact distances on them for its ball and theirs. Once a colliding point is known only the
        points before it still matter, so the result is the first invalid grid point.
        """
        n = Q.shape[0]
        margin = self.fast.margin
        fc = self.fast_counters
        # state: 0 undecided, 1 free (certified, proxies apart, or exact-free), 3 invalid
        state = np.zeros(n, dtype=np.int8)
        hit = n
        if inside is not None and not inside.all():
            bad = np.nonzero(~inside)[0]
            if order == "any":
                return int(bad[0]), 0
            hit = int(bad[0])
            state[hit:] = 3
        evaluated = 0
        skip = self.fast.skip_steps
        w = np.abs(q1 - q0)
        pair_balls: dict[int, list[tuple[float, float]]] = {}
        pb0 = np.zeros((0, self._n_pairs))
        if skip:
            pb0 = self._pair_bounds(q0[None, :])
            fc.proxy_configs += 1
            self._cover(state, ts, 0.0, float(self._certificate(pb0, w)[0]))
        first_round = True
        while True:
            unknown = np.nonzero(state[:hit] == 0)[0]
            if unknown.size == 0:
                break
            if not skip:
                sample = unknown
            else:
                # runs of consecutive undecided points; a few samples per run, coarse first
                breaks = np.nonzero(np.diff(unknown) > 1)[0]
                starts = np.concatenate([[0], breaks + 1])
                lengths = np.concatenate([breaks + 1, [unknown.size]]) - starts
                m = np.minimum(lengths, 8 if first_round else 3)
                picks = [unknown[a + ((np.arange(k) + 0.5) * L / k).astype(np.intp)]
                         for a, L, k in zip(starts.tolist(), lengths.tolist(), m.tolist(), strict=True)]
                sample = np.unique(np.concatenate(picks))
            first_round = False
            for s0 in range(0, sample.size, self.fast.batch):
                idx = sample[s0:s0 + self.fast.batch]
                idx = idx[idx < hit]
                if idx.size == 0:
                    break
                pb = self._pair_bounds(Q[idx])
                evaluated += idx.size
                fc.proxy_configs += idx.size
                free = (pb > margin).all(axis=1)
                state[idx[free]] = 1
                if skip and free.any():
                    rho = self._certificate(pb[free], w)
                    for ti, ri in zip(ts[idx[free]].tolist(), rho.tolist(), strict=True):
                        self._cover(state, ts, ti, ri)
                for k in np.nonzero(~free)[0].tolist():
                    i = int(idx[k])
                    if i >= hit or state[i] != 0:
                        continue  # beyond a known collision, or certified by a ball meanwhile
                    ti = float(ts[i])
                    flagged = np.nonzero(pb[k] <= margin)[0]
                    if skip and pair_balls:
                        flagged = np.array([p for p in flagged.tolist() if not any(
                            abs(ti - tc) < rc for tc, rc in pair_balls.get(p, ()))], dtype=np.intp)
                    if flagged.size and self._exact(Q[i], flagged):
                        if order == "any":
                            return i, evaluated
                        hit = i
                        state[i:] = np.where(state[i:] == 0, 3, state[i:])
                        continue
                    state[i] = 1
                    if skip and flagged.size:
                        row = self._exact_bounds(pb[k], flagged)
                        self._cover(state, ts, ti, float(self._certificate(row[None, :], w)[0]))
                        # each pair's own ball (its lever only counts the joints that move it)
                        v = self._pair_lever[flagged] @ w
                        for p, dp, vp in zip(flagged.tolist(), row[flagged].tolist(), v.tolist(), strict=True):
                            if dp > margin:
                                rp = (dp - margin) / vp * (1 - 1e-9) if vp > 0 else math.inf
                                pair_balls.setdefault(p, []).append((ti, rp))
        fc.certified += max(0, min(hit, n) - evaluated)
        return (hit if hit < n else -1), evaluated

    def _walk(self, Q: np.ndarray, inside: np.ndarray | None, order: str) -> tuple[int, int]:
        """The exact test on every grid point: from q0 (``index``) or in bisection order (``any``)."""
        n = Q.shape[0]
        stop = n
        if inside is not None and not inside.all():
            stop = int(np.argmin(inside))
            if order == "any":
                return stop, 0
        cc = self._cc
        if order == "any":
            for k, i in enumerate(_bisection(n)):
                if cc(Q[i], True):
                    return i, k + 1
            return -1, n
        for i in range(stop):
            if cc(Q[i], True):
                return i, i + 1
        return (stop if stop < n else -1), stop

    def first_collision(self, q0: Any, q1: Any, step: float = 0.01) -> MotionCheck:
        """Walk q0 -> q1 on the reference's grid (max-norm ``step``, rad); the first invalid point, certified skips.

        Returns
        -------
        MotionCheck
            Identical ``valid``/``first_invalid``/``fraction``/``last_valid`` to ``CollisionChecker``;
            ``checks`` = configurations whose proxies were evaluated.
        """
        return self._motion_check(q0, q1, step, "index")

    def check_motion(self, q0: Any, q1: Any, step: float = 0.01) -> bool:
        """``True`` if every interpolated point of q0 -> q1 (max-norm ``step``, rad) is valid."""
        return self._motion_check(q0, q1, step, "any").valid

    def _motion_check(self, q0: Any, q1: Any, step: float, order: str) -> MotionCheck:
        t0 = time.perf_counter()
        q0 = self._vector(q0, "q0")
        q1 = self._vector(q1, "q1")
        if not (isinstance(step, int | float) and math.isfinite(step) and step > 0):
            raise InvalidRequest("must be a positive number", field="step")
        if self.fast.motion_step is not None:
            step = min(float(step), self.fast.motion_step)
        Q, ts = self._interpolate(q0, q1, step)
        inside = None
        if not (self._in_limits(q1, "q1") and self._in_limits(q0, "q0")):
            inside = self._rows_in_limits(Q)
        if self._blocked:
            hit, checks = 0, 1
        elif self.fast.skip_steps:
            hit, checks = self._motion(q0, q1, Q, ts, inside, order)
        else:
            hit, checks = self._walk(Q, inside, order)
        return self._motion_result(q0, q1, Q, ts, hit, checks, t0)
