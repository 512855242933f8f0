"""Conservative sphere proxies of collision geometry, fitted automatically, and their batched distance bounds.

Every robot collision geometry is covered by a small set of spheres fitted to its mesh:

* a mesh (coal ``BVHModel``) is a triangle soup for coal's narrow phase (a collision is a triangle touching
  the other geometry), so it suffices to cover every *triangle*: the triangles are split recursively (largest
  sphere first, at the median centroid along the widest axis) and each cluster gets the sphere centred on the
  bounding box of its vertices through its farthest vertex. A sphere is convex, so it contains every triangle
  whose three vertices it contains; the union of the spheres contains the whole mesh surface.
* solid primitives (box, sphere, cylinder, capsule) are covered as solids: a box/cylinder/capsule is cut
  along its longest axis into slices, each slice by its circumscribed sphere; a convex polytope by the sphere
  through all its vertices.

Obstacles are kept exact where that is cheap (box, sphere, cylinder, half-space signed distances) and are
replaced by the bounding sphere of their vertices otherwise (meshes, convex polytopes).

Hence for every pair, ``proxy distance = min over sphere pairs of (centre distance - radii)`` is a **lower
bound** on the true distance between the two geometries: proxy distance > 0 certifies the pair free.

Lipschitz bound used for motion certificates (see ``RobotProxies.lever``): for a sphere centre ``p`` carried by
joint ``k`` and any ancestor joint ``j`` (revolute), ``|dp/dq_j| = dist(p, axis_j) <= |p - o_j| <=
sum_{m on the chain j -> k} |t_m| + |c|`` where ``t_m`` are the joint placements' translations and ``c`` the centre
in joint ``k``'s frame (triangle inequality; for ``j = k`` the exact distance to the axis is used); a prismatic
joint moves every point by at most 1 m per metre. Along any joint-space path, a centre therefore moves at most
``sum_j lever[s, j] * |dq_j|``; for a robot-robot pair only the joints that are not common ancestors of both
bodies change the relative position, so only those count.

Shapes: centres (S, 3) in metres, radii (S,), batches of configurations (n, nq), distance tables (n, ...).
"""

from __future__ import annotations

import hashlib
import heapq
import math
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from servoplan.contract.errors import InvalidRequest

#: every proxy radius is inflated by this (m) so that float round-off can never make a proxy too small
RADIUS_PAD = 1e-6


@dataclass(frozen=True)
class ProxyOptions:
    """How proxies are fitted.

    Parameters
    ----------
    max_spheres : int
        Most fine spheres per robot geometry (1..256, default 48).
    target_radius : float
        Stop splitting a geometry once its largest sphere is below this radius (m, > 0, default 0.012).
    self_spheres, self_target_radius : int, float
        The same for the level used between robot bodies (16, 0.025 m): K x K sphere pairs per body pair.
    """

    max_spheres: int = 48
    target_radius: float = 0.012
    self_spheres: int = 16
    self_target_radius: float = 0.025

    def __post_init__(self) -> None:
        if not isinstance(self.max_spheres, int) or not 1 <= self.max_spheres <= 256:
            raise InvalidRequest("must be an integer in [1, 256]", field="proxy.max_spheres")
        if not (isinstance(self.target_radius, int | float) and math.isfinite(self.target_radius)
                and self.target_radius > 0):
            raise InvalidRequest("must be a positive number", field="proxy.target_radius")
        if not isinstance(self.self_spheres, int) or not 1 <= self.self_spheres <= 256:
            raise InvalidRequest("must be an integer in [1, 256]", field="proxy.self_spheres")
        if not (isinstance(self.self_target_radius, int | float) and math.isfinite(self.self_target_radius)
                and self.self_target_radius > 0):
            raise InvalidRequest("must be a positive number", field="proxy.self_target_radius")


# ---------------------------------------------------------------------------------------------------------------
# fitting


def _bounding_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (AABB centre) and radius (farthest point) of a sphere containing ``points`` (m, 3)."""
    c = 0.5 * (points.min(axis=0) + points.max(axis=0))
    r = float(np.sqrt(np.max(np.sum((points - c) ** 2, axis=1))))
    return c, r


def fit_triangle_spheres(tris: np.ndarray, max_spheres: int, target_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Spheres whose union contains every triangle of ``tris`` (m, 3, 3) (the triangle soup's surface).

    Greedy top-down split: the cluster with the largest sphere is halved at the median triangle centroid along
    the widest axis of its centroids, until ``max_spheres`` clusters or every radius < ``target_radius``.

    Returns
    -------
    centres (k, 3), radii (k,)
    """
    if tris.ndim != 3 or tris.shape[1:] != (3, 3) or tris.shape[0] == 0:
        raise ValueError("expected a non-empty (m, 3, 3) triangle array")
    tris = subdivide_triangles(tris, target_radius)
    cent = tris.mean(axis=1)

    def sphere(idx: np.ndarray) -> tuple[np.ndarray, float]:
        return _bounding_sphere(tris[idx].reshape(-1, 3))

    all_idx = np.arange(tris.shape[0])
    c0, r0 = sphere(all_idx)
    heap: list[tuple[float, int, np.ndarray, np.ndarray]] = [(-r0, 0, all_idx, c0)]
    counter = 1
    done: list[tuple[np.ndarray, float]] = []
    while heap and len(heap) + len(done) < max_spheres:
        neg_r, _, idx, c = heapq.heappop(heap)
        if -neg_r < target_radius or idx.size < 2:
            done.append((c, -neg_r))
            continue
        pts = cent[idx]
        axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))
        order = np.argsort(pts[:, axis], kind="stable")
        half = idx.size // 2
        parts = (idx[order[:half]], idx[order[half:]])
        for part in parts:
            cp, rp = sphere(part)
            heapq.heappush(heap, (-rp, counter, part, cp))
            counter += 1
    done.extend((c, -nr) for nr, _, _, c in heap)
    centres = np.array([c for c, _ in done], dtype=float)
    radii = np.array([r for _, r in done], dtype=float) * (1 + 1e-9) + RADIUS_PAD
    return centres, radii


def subdivide_triangles(tris: np.ndarray, max_edge: float, max_tris: int = 200_000) -> np.ndarray:
    """Split triangles (m, 3, 3) at the midpoint of their longest edge until every edge is <= ``max_edge`` (m).

    The union of the pieces is the original surface, so covering the pieces covers the mesh; long sliver
    triangles (common in CAD meshes) would otherwise force every cluster sphere to be as large as the sliver.
    Stops early (coarser pieces, still exact) past ``max_tris`` triangles.
    """
    if not math.isfinite(max_edge):
        return tris
    out = [tris]
    while True:
        cur = out[-1]
        e = np.stack([cur[:, 1] - cur[:, 0], cur[:, 2] - cur[:, 1], cur[:, 0] - cur[:, 2]], axis=1)
        lens = np.linalg.norm(e, axis=2)
        longest = np.argmax(lens, axis=1)
        big = lens[np.arange(cur.shape[0]), longest] > max_edge
        if not big.any() or sum(x.shape[0] for x in out) + int(big.sum()) > max_tris:
            break
        keep, split, k = cur[~big], cur[big], longest[big]
        # rotate vertices so the longest edge is v0 -> v1
        idx = (np.arange(3)[None, :] + k[:, None]) % 3
        rot = np.take_along_axis(split, idx[:, :, None], axis=1)
        mid = 0.5 * (rot[:, 0] + rot[:, 1])
        a = np.stack([rot[:, 0], mid, rot[:, 2]], axis=1)
        b = np.stack([mid, rot[:, 1], rot[:, 2]], axis=1)
        out[-1] = keep
        out.append(np.concatenate([a, b]))
    return np.concatenate(out)


def _slices(half: np.ndarray, max_spheres: int, target_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Circumscribed spheres of a box of half extents ``half`` cut into equal slices along its longest axis."""
    axis = int(np.argmax(half))
    k = 1
    while k < max_spheres:
        h = half.copy()
        h[axis] = half[axis] / k
        if np.linalg.norm(h) < target_radius:
            break
        k += 1
    h = half.copy()
    h[axis] = half[axis] / k
    r = float(np.linalg.norm(h))
    offs = (-half[axis] + h[axis] * (2 * np.arange(k) + 1))
    centres = np.zeros((k, 3))
    centres[:, axis] = offs
    return centres, np.full(k, r * (1 + 1e-9) + RADIUS_PAD)


#: ``mesh_triangles`` by content: the triangles are read one by one through the bindings (~7 ms a UR5 mesh), a
#: checker's build reads each mesh several times, and every read of a geometry object's attribute hands out a new
#: Python object (the bindings give no identity to key by). The key is the triangle count and a digest of the vertices
#: and of the mesh's volume integrals (volume, centroid, second moments: sums over every face, computed by coal in one
#: pass, ~0.1 ms), so two meshes that share vertices but differ in any face do not share triangles; three faces are
#: compared on a hit as well (the integrals do not see the order of the faces)
_TRIANGLES: dict[tuple[int, str], tuple[np.ndarray, np.ndarray]] = {}


def _triangle(geom: coal.BVHModelBase, i: int) -> tuple[int, int, int]:
    t = geom.tri_indices(i)
    return int(t[0]), int(t[1]), int(t[2])


def _content_key(geom: coal.BVHModelBase, verts: np.ndarray, m: int) -> tuple[int, str]:
    h = hashlib.sha1(np.ascontiguousarray(verts).tobytes())
    if m:
        h.update(np.array([geom.computeVolume()], dtype=float).tobytes())
        h.update(np.ascontiguousarray(geom.computeCOM(), dtype=float).tobytes())
        h.update(np.ascontiguousarray(geom.computeMomentofInertia(), dtype=float).tobytes())
    return m, h.hexdigest()


def mesh_triangles(geom: coal.BVHModelBase) -> np.ndarray:
    """The triangles (m, 3, 3) of a coal BVH model in its own frame (m); read-only, shared by the callers."""
    verts = np.asarray(geom.vertices(), dtype=float)
    m = int(geom.num_tris)
    key = _content_key(geom, verts, m)
    hit = _TRIANGLES.get(key)
    if hit is not None and all(_triangle(geom, i) == tuple(hit[0][i]) for i in ({0, m // 2, m - 1} if m else ())):
        return hit[1]
    idx = np.empty((m, 3), dtype=np.int64)
    for i in range(m):
        t = geom.tri_indices(i)
        idx[i, 0], idx[i, 1], idx[i, 2] = t[0], t[1], t[2]
    tris = verts[idx]
    tris.setflags(write=False)
    _TRIANGLES[key] = (idx, tris)
    return tris


def fit_geometry_spheres(geom: coal.CollisionGeometry, options: ProxyOptions) -> tuple[np.ndarray, np.ndarray]:
    """Covering spheres of one coal geometry in its own frame: centres (k, 3), radii (k,) (m)."""
    ms, tr = options.max_spheres, options.target_radius
    if isinstance(geom, coal.BVHModelBase):
        tris = mesh_triangles(geom)
        if tris.shape[0] == 0:
            verts = np.asarray(geom.vertices(), dtype=float)
            c, r = _bounding_sphere(verts)
            return c[None, :], np.array([r + RADIUS_PAD])
        return fit_triangle_spheres(tris, ms, tr)
    if isinstance(geom, coal.Sphere):
        return np.zeros((1, 3)), np.array([float(geom.radius) * (1 + 1e-9) + RADIUS_PAD])
    if isinstance(geom, coal.Box):
        return _slices(np.asarray(geom.halfSide, dtype=float), ms, tr)
    if isinstance(geom, coal.Cylinder):
        r, h = float(geom.radius), float(geom.halfLength)
        return _slices(np.array([r, r, h]), ms, tr)
    if isinstance(geom, coal.Capsule):
        r, h = float(geom.radius), float(geom.halfLength)
        # slices of the inner cylinder, each sphere grown by r covers the rounded ends too
        c, rad = _slices(np.array([1e-12, 1e-12, h]), ms, tr)
        return c, rad + r
    if isinstance(geom, coal.ConvexBase):
        try:
            verts = np.asarray(geom.points(), dtype=float).reshape(-1, 3)
        except (TypeError, ValueError, AttributeError, RuntimeError):
            verts = np.zeros((0, 3))
        if verts.shape[0]:
            c, r = _bounding_sphere(verts)
            return c[None, :], np.array([r * (1 + 1e-9) + RADIUS_PAD])
    # anything else: the local AABB's circumscribed sphere
    geom.computeLocalAABB()
    c = np.asarray(geom.aabb_center, dtype=float)
    return c[None, :], np.array([float(geom.aabb_radius) * (1 + 1e-9) + RADIUS_PAD])


def _transform(centres: np.ndarray, M: pin.SE3) -> np.ndarray:
    return centres @ np.asarray(M.rotation).T + np.asarray(M.translation)


# ---------------------------------------------------------------------------------------------------------------
# robot proxies


@dataclass
class RobotProxies:
    """Two-level sphere proxies of every robot collision geometry, in the parent joints' frames.

    Level 1 ("coarse") is one bounding sphere per geometry; level 2 ("fine") is up to ``K`` spheres per
    geometry, stored padded: unused slots have radius ``-inf`` (their distance bound is ``+inf``).

    Attributes
    ----------
    joint : (G,) Pinocchio joint index carrying each geometry (0 = the world)
    coarse_centres : (G, 3), coarse_radii : (G,)
    fine_centres : (G, K, 3), fine_radii : (G, K)   (against obstacles)
    mid_centres : (G, M, 3), mid_radii : (G, M)   (between robot bodies)
    lever : (G, nq) Lipschitz bound: every point of geometry ``g`` (and every fine-sphere centre) moves at most
        ``lever[g] @ |dq|`` metres when the joints move by ``dq`` (rad, m for prismatic joints)
    ancestors : (njoints, nq) bool: configuration index ``v`` belongs to a joint on the chain root -> joint k
    """

    joint: np.ndarray
    coarse_centres: np.ndarray
    coarse_radii: np.ndarray
    fine_centres: np.ndarray
    fine_radii: np.ndarray
    mid_centres: np.ndarray
    mid_radii: np.ndarray
    lever: np.ndarray
    ancestors: np.ndarray

    @property
    def n_geoms(self) -> int:
        """Number of robot geometries G."""
        return int(self.joint.shape[0])

    @property
    def n_fine(self) -> int:
        """Total number of fine spheres."""
        return int(np.isfinite(self.fine_radii).sum())


def _joint_axis(jm: pin.JointModel) -> tuple[str, np.ndarray] | None:
    """('R' | 'P', unit axis) of a one-DoF revolute/prismatic joint model, else ``None``."""
    name = jm.shortname()
    table = {"JointModelRX": ("R", 0), "JointModelRY": ("R", 1), "JointModelRZ": ("R", 2),
             "JointModelPX": ("P", 0), "JointModelPY": ("P", 1), "JointModelPZ": ("P", 2)}
    if name in table:
        kind, i = table[name]
        a = np.zeros(3)
        a[i] = 1.0
        return kind, a
    if name in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        concrete = jm.extract() if hasattr(jm, "extract") else jm
        a = np.asarray(concrete.axis, dtype=float)
        return ("R" if "Revolute" in name else "P"), a / np.linalg.norm(a)
    return None


def point_lever(model: pin.Model, joint: int, point: np.ndarray) -> np.ndarray:
    """Upper bound (nq,) on |d p / d q_v| for a point ``point`` (3,) fixed in joint ``joint``'s frame.

    Revolute ancestor ``j``: the distance from ``p`` to ``j``'s axis, bounded by ``|p - o_j|`` <= the sum of the
    chain's joint-placement translation norms from ``j`` down to ``joint`` plus ``|point|`` (exact distance to
    the axis for ``j = joint``). Prismatic: 1. Other joint types: ``inf`` (no certificate across them).
    """
    return points_lever(model, joint, np.asarray(point, dtype=float).reshape(1, 3))[0]


def points_lever(model: pin.Model, joint: int, points: np.ndarray) -> np.ndarray:
    """``point_lever`` of many points (k, 3) fixed in the same joint's frame: (k, nq)."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    lever = np.zeros((P.shape[0], int(model.nq)))
    dist_bound = np.linalg.norm(P, axis=1)
    j = int(joint)
    while j > 0:
        ax = _joint_axis(model.joints[j])
        iq = int(model.idx_qs[j])
        if ax is None:
            lever[:, iq:iq + int(model.nqs[j])] = math.inf
        elif ax[0] == "P":
            lever[:, iq] = 1.0
        elif j == joint:
            a = ax[1]
            lever[:, iq] = np.linalg.norm(P - (P @ a)[:, None] * a, axis=1)
        else:
            lever[:, iq] = dist_bound
        dist_bound = dist_bound + float(np.linalg.norm(model.jointPlacements[j].translation))
        if ax is not None and ax[0] == "P":
            lo, hi = float(model.lowerPositionLimit[iq]), float(model.upperPositionLimit[iq])
            dist_bound = dist_bound + (max(abs(lo), abs(hi)) if math.isfinite(lo) and math.isfinite(hi) else math.inf)
        j = int(model.parents[j])
    return lever


def fit_robot_proxies(model: pin.Model, geometry_model: pin.GeometryModel, n_robot_geoms: int,
                      options: ProxyOptions | None = None) -> RobotProxies:
    """Fit both proxy levels to the first ``n_robot_geoms`` geometries of ``geometry_model`` (the robot's).

    Parameters
    ----------
    model : pin.Model
        The kinematic model (for the Lipschitz bound).
    geometry_model : pin.GeometryModel
        The checker's geometry model; robot geometries first.
    n_robot_geoms : int
        How many leading geometries belong to the robot.
    options : ProxyOptions, optional
        Fine level: spheres per geometry and target radius.
    """
    opts = options if options is not None else ProxyOptions()
    nq = int(model.nq)
    nj = int(model.njoints)
    ancestors = np.zeros((nj, nq), dtype=bool)
    for k in range(1, nj):
        j = k
        while j > 0:
            iq, nqj = int(model.idx_qs[j]), int(model.nqs[j])
            ancestors[k, iq:iq + nqj] = True
            j = int(model.parents[j])
    fine: list[tuple[np.ndarray, np.ndarray]] = []
    mid: list[tuple[np.ndarray, np.ndarray]] = []
    mid_opts = ProxyOptions(max_spheres=opts.self_spheres, target_radius=opts.self_target_radius)
    coarse_c = np.zeros((n_robot_geoms, 3))
    coarse_r = np.zeros(n_robot_geoms)
    joint = np.zeros(n_robot_geoms, dtype=np.intp)
    lever = np.zeros((n_robot_geoms, nq))
    for gi in range(n_robot_geoms):
        g = geometry_model.geometryObjects[gi]
        joint[gi] = int(g.parentJoint)
        # Pinocchio loads meshes already scaled (meshScale is applied to the coal vertices)
        c, r = fit_geometry_spheres(g.geometry, opts)
        c = _transform(c, g.placement)
        fine.append((c, r))
        cm, rm = fit_geometry_spheres(g.geometry, mid_opts)
        mid.append((_transform(cm, g.placement), rm))
        if isinstance(g.geometry, coal.BVHModelBase) and int(g.geometry.num_tris) > 0:
            c1, r1 = fit_triangle_spheres(mesh_triangles(g.geometry), 1, math.inf)
        else:
            c1, r1 = fit_geometry_spheres(g.geometry, ProxyOptions(max_spheres=1))
        c1 = _transform(c1, g.placement)
        # the coarse sphere must contain every fine sphere (so a coarse "apart" implies fine "apart")
        rad = max(float(r1[0]), float(np.max(np.linalg.norm(c - c1[0], axis=1) + r)))
        coarse_c[gi], coarse_r[gi] = c1[0], rad
        for s in range(r.shape[0]):
            ls = point_lever(model, joint[gi], c[s])
            moving = ls > 0
            lever[gi] = np.maximum(lever[gi], ls + r[s] * moving)
    fc, fr = _pad(fine, n_robot_geoms)
    mc, mr = _pad(mid, n_robot_geoms)
    return RobotProxies(joint, coarse_c, coarse_r, fc, fr, mc, mr, lever, ancestors)


def _pad(sets: list[tuple[np.ndarray, np.ndarray]], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Stack per-geometry sphere sets into (n, K, 3) centres and (n, K) radii, padding radii with -inf."""
    K = max((x[1].shape[0] for x in sets), default=1)
    cs = np.zeros((n, K, 3))
    rs = np.full((n, K), -np.inf)
    for gi, (c, r) in enumerate(sets):
        cs[gi, :r.shape[0]] = c
        rs[gi, :r.shape[0]] = r
    return cs, rs


# ---------------------------------------------------------------------------------------------------------------
# obstacles


@dataclass
class ObstacleProxies:
    """World-fixed geometries as exact primitives where cheap, bounding spheres otherwise.

    Every obstacle ``o`` has a kind (0 box, 1 cylinder, 2 sphere, 3 half-space), a placement (rotation (3, 3),
    translation (3,)) and a parameter vector: box half extents; cylinder (radius, half length, 0); sphere
    (radius, 0, 0); half-space (normal xyz) with offset in ``offset`` (points x with n.x <= offset are inside).
    """

    index: np.ndarray  # (O,) geometry index in the checker's geometry model
    kind: np.ndarray  # (O,)
    rot: np.ndarray  # (O, 3, 3)
    trans: np.ndarray  # (O, 3)
    params: np.ndarray  # (O, 3)
    offset: np.ndarray  # (O,)

    @property
    def n(self) -> int:
        """Number of obstacles O."""
        return int(self.index.shape[0])


def fit_obstacle_proxies(geometry_model: pin.GeometryModel, indices: list[int]) -> ObstacleProxies:
    """Proxies of the world-fixed geometries ``indices`` of ``geometry_model``."""
    kind, rot, trans, params, offset = [], [], [], [], []
    for gi in indices:
        g = geometry_model.geometryObjects[gi]
        geo = g.geometry
        R = np.asarray(g.placement.rotation, dtype=float)
        t = np.asarray(g.placement.translation, dtype=float)
        if isinstance(geo, coal.Box):
            kind.append(0)
            params.append(np.asarray(geo.halfSide, dtype=float))
            offset.append(0.0)
        elif isinstance(geo, coal.Cylinder):
            kind.append(1)
            params.append(np.array([float(geo.radius), float(geo.halfLength), 0.0]))
            offset.append(0.0)
        elif isinstance(geo, coal.Sphere):
            kind.append(2)
            params.append(np.array([float(geo.radius), 0.0, 0.0]))
            offset.append(0.0)
        elif isinstance(geo, coal.Halfspace):
            kind.append(3)
            n = np.asarray(geo.n, dtype=float)
            # world normal and offset: n_w = R n, d_w = d + n_w . t
            nw = R @ n
            params.append(nw)
            offset.append(float(geo.d) + float(nw @ t))
            R, t = np.eye(3), np.zeros(3)
        else:
            c, r = fit_geometry_spheres(geo, ProxyOptions(max_spheres=1))
            kind.append(2)
            params.append(np.array([float(r[0]), 0.0, 0.0]))
            offset.append(0.0)
            t = R @ c[0] + t
            R = np.eye(3)
        rot.append(R)
        trans.append(t)
    n = len(indices)
    return ObstacleProxies(
        np.asarray(indices, dtype=np.intp),
        np.asarray(kind, dtype=np.intp),
        np.asarray(rot, dtype=float).reshape(n, 3, 3),
        np.asarray(trans, dtype=float).reshape(n, 3),
        np.asarray(params, dtype=float).reshape(n, 3),
        np.asarray(offset, dtype=float).reshape(n),
    )


def point_obstacle_distance(P: np.ndarray, obs: ObstacleProxies) -> np.ndarray:
    """Signed distance (m) from points ``P`` (..., 3) to every obstacle solid: (..., O) (negative inside).

    Exact for boxes, cylinders, spheres and half-spaces; for proxy spheres of other shapes it is the distance to
    that bounding sphere (a lower bound on the distance to the shape).
    """
    # local coordinates (..., O, 3) with one GEMM: x_local = R^T (x - t) = x R - t R (row vectors)
    lead = P.shape[:-1]
    O = obs.n
    Rcat = obs.rot.transpose(1, 0, 2).reshape(3, 3 * O)  # [R_0 | R_1 | ...]
    off = np.einsum("oj,oji->oi", obs.trans, obs.rot).reshape(-1)
    L = (P.reshape(-1, 3) @ Rcat - off).reshape(*lead, O, 3)
    out = np.empty(L.shape[:-1])
    k = obs.kind
    box = k == 0
    if box.any():
        q = np.abs(L[..., box, :]) - obs.params[box]
        outside = np.sqrt(np.sum(np.maximum(q, 0.0) ** 2, axis=-1))
        out[..., box] = outside + np.minimum(np.max(q, axis=-1), 0.0)
    cyl = k == 1
    if cyl.any():
        Lc = L[..., cyl, :]
        dr = np.sqrt(Lc[..., 0] ** 2 + Lc[..., 1] ** 2) - obs.params[cyl, 0]
        dz = np.abs(Lc[..., 2]) - obs.params[cyl, 1]
        outside = np.sqrt(np.maximum(dr, 0.0) ** 2 + np.maximum(dz, 0.0) ** 2)
        out[..., cyl] = outside + np.minimum(np.maximum(dr, dz), 0.0)
    sph = k == 2
    if sph.any():
        out[..., sph] = np.sqrt(np.sum(L[..., sph, :] ** 2, axis=-1)) - obs.params[sph, 0]
    hs = k == 3
    if hs.any():
        out[..., hs] = np.einsum("...i,oi->...o", P, obs.params[hs]) - obs.offset[hs]
    return out


def point_obstacle_distance_sel(P: np.ndarray, obs: ObstacleProxies, o: np.ndarray) -> np.ndarray:
    """Signed distance (m) from points ``P`` (T, K, 3) to one obstacle per row, ``o`` (T,): result (T, K)."""
    L = np.matmul(P - obs.trans[o][:, None, :], obs.rot[o])
    out = np.empty(L.shape[:-1])
    k = obs.kind[o]
    prm = obs.params[o]
    box = k == 0
    if box.any():
        q = np.abs(L[box]) - prm[box][:, None, :]
        outside = np.sqrt(np.sum(np.maximum(q, 0.0) ** 2, axis=-1))
        out[box] = outside + np.minimum(np.max(q, axis=-1), 0.0)
    cyl = k == 1
    if cyl.any():
        Lc = L[cyl]
        dr = np.sqrt(Lc[..., 0] ** 2 + Lc[..., 1] ** 2) - prm[cyl][:, None, 0]
        dz = np.abs(Lc[..., 2]) - prm[cyl][:, None, 1]
        outside = np.sqrt(np.maximum(dr, 0.0) ** 2 + np.maximum(dz, 0.0) ** 2)
        out[cyl] = outside + np.minimum(np.maximum(dr, dz), 0.0)
    sph = k == 2
    if sph.any():
        out[sph] = np.sqrt(np.sum(L[sph] ** 2, axis=-1)) - prm[sph][:, None, 0]
    hs = k == 3
    if hs.any():
        out[hs] = np.einsum("tki,ti->tk", P[hs], prm[hs]) - obs.offset[o][hs][:, None]
    return out
