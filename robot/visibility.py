"""Line of sight from the eye-in-hand camera to the target's top face: occlusion, image margin, self-occlusion.

A view of the target is *usable* when (i) the camera is in front of the textured top face, (ii) all four
top-face corners project inside the image with a margin, and (iii) the straight segments from the camera
centre to the four corners are free: they hit no scene obstacle and, optionally, none of the robot's own
collision bodies at the configuration ``q``. Segment tests against boxes, spheres and cylinders are exact
(slab clipping and quadratics, in numpy); mesh scene obstacles are solid: a segment is blocked when it crosses
one of their triangles (Möller–Trumbore, vectorised) or starts inside the closed mesh (crossing parity); robot
bodies of other shapes (meshes, convex hulls) are tested with coal against a thin capsule laid along the
segment.

Frames: world = the robot's ``base_link``; the camera optical frame has z along the viewing direction, x right,
y down in the image; pixels ``(u, v) = (fx X/Z + cx, fy Y/Z + cy)``.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import coal
import numpy as np
import pinocchio as pin

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.model import RobotModel
from servoplan.robot.scene import Obstacle, Scene, TargetBox

log = logging.getLogger(__name__)

_EPS = 1e-12


class ImageLike(Protocol):
    """Anything with pinhole intrinsics (e.g. ``servoplan.vision.camera.Intrinsics``)."""

    width: int
    height: int
    fx: float
    fy: float


@dataclass(frozen=True)
class ImageSpec:
    """Pinhole intrinsics used by the visibility test.

    Parameters
    ----------
    width, height : int
        Image size in pixels (> 0).
    fx, fy : float
        Focal lengths in pixels (> 0).
    cx, cy : float or None
        Principal point in pixels; ``None`` = the image centre ((width - 1) / 2, (height - 1) / 2), as
        ``servoplan.vision.camera.Intrinsics``.
    """

    width: int = 640
    height: int = 480
    fx: float = 600.0
    fy: float = 600.0
    cx: float | None = None
    cy: float | None = None

    def __post_init__(self) -> None:
        for name in ("width", "height", "fx", "fy"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise InvalidRequest("must be a positive number", field=f"camera.{name}")

    @classmethod
    def of(cls, camera: Any) -> ImageSpec:
        """An ``ImageSpec`` from any object carrying ``width, height, fx, fy`` (and optionally ``cx, cy``)."""
        if isinstance(camera, ImageSpec):
            return camera
        if camera is None:
            return cls()
        return cls(
            width=int(camera.width),
            height=int(camera.height),
            fx=float(camera.fx),
            fy=float(camera.fy),
            cx=getattr(camera, "cx", None),
            cy=getattr(camera, "cy", None),
        )

    @property
    def principal_point(self) -> tuple[float, float]:
        """(cx, cy) in pixels."""
        cx = (self.width - 1) / 2.0 if self.cx is None else float(self.cx)
        cy = (self.height - 1) / 2.0 if self.cy is None else float(self.cy)
        return cx, cy


@dataclass(frozen=True)
class VisibilityOptions:
    """Knobs of the visibility test.

    Parameters
    ----------
    margin_px : float
        Every corner must project at least this far inside the image border, pixels (>= 0; default 20).
    min_depth : float
        Every corner must lie at least this far in front of the camera, metres (> 0; default 0.05).
    max_view_angle_deg : float
        Largest angle between the top face's normal and the direction face -> camera, degrees
        ((0, 90); default 75): grazing views carry no usable texture.
    padding : float
        Obstacles are inflated by this much for the segment tests, metres (>= 0; default 0.0).
    start_offset : float
        Segments start this far from the camera centre along each ray, metres (>= 0; default 0.01), so that
        the camera housing around the lens does not count as an occluder.
    check_robot : bool
        Also test the robot's own collision bodies at ``q`` (default True; needs ``robot`` and ``q``).
    check_centre : bool
        Also cast a fifth segment to the top face's centre (default True): an occluder over the middle of the
        texture starves the homography even when the four corner rays pass.
    """

    margin_px: float = 20.0
    min_depth: float = 0.05
    max_view_angle_deg: float = 75.0
    padding: float = 0.0
    start_offset: float = 0.01
    check_robot: bool = True
    check_centre: bool = True

    def __post_init__(self) -> None:
        checks = {
            "margin_px": self.margin_px >= 0,
            "min_depth": self.min_depth > 0,
            "max_view_angle_deg": 0 < self.max_view_angle_deg < 90,
            "padding": self.padding >= 0,
            "start_offset": self.start_offset >= 0,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not (np.isfinite(value) and ok):
                raise InvalidRequest(f"invalid value {value!r}", field=f"visibility.{name}")


@dataclass
class VisibilityReport:
    """Outcome of :func:`check_view`.

    ``visible`` is True only when every test passed; ``reason`` is ``""`` then, else the first failed test:
    ``"behind_face"``, ``"behind_camera"``, ``"outside_image"``, ``"occluded"`` (scene) or
    ``"self_occluded"`` (robot links). ``pixels`` (4, 2) are the projected corners (NaN behind the camera),
    ``depths`` (4,) their optical-axis depths (m), ``blocked`` (4,) or (5,) which segments are occluded (the
four corners, then the face centre when ``check_centre``),
    ``occluders`` the names of the obstacles / robot bodies that block, ``min_margin_px`` the smallest
    distance of a corner to the image border (negative outside).
    """

    visible: bool
    reason: str
    pixels: np.ndarray
    depths: np.ndarray
    blocked: np.ndarray
    occluders: list[str] = field(default_factory=list)
    min_margin_px: float = float("nan")
    view_angle_deg: float = float("nan")

    def to_json(self) -> dict[str, Any]:
        """A JSON-friendly summary."""
        return {
            "visible": self.visible,
            "reason": self.reason,
            "pixels": np.where(np.isfinite(self.pixels), self.pixels, None).tolist(),
            "blocked": [bool(b) for b in self.blocked],
            "occluders": list(self.occluders),
            "min_margin_px": float(self.min_margin_px),
            "view_angle_deg": float(self.view_angle_deg),
        }


# ---------------------------------------------------------------------------------------------------------
# exact segment tests, vectorised over n segments p0 (n, 3) -> p1 (n, 3), in the primitive's local frame
# ---------------------------------------------------------------------------------------------------------


def _to_local(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return (P - t) @ R


def _slab_interval(p: np.ndarray, d: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameter interval [t0, t1] of p + t d (t in [0, 1]) inside |x_k| <= half_k for the given axes."""
    n = p.shape[0]
    t0 = np.zeros(n)
    t1 = np.ones(n)
    for k in range(p.shape[1]):
        pk, dk, hk = p[:, k], d[:, k], half[k]
        parallel = np.abs(dk) < _EPS
        with np.errstate(divide="ignore", invalid="ignore"):
            a = (-hk - pk) / dk
            b = (hk - pk) / dk
        lo = np.where(parallel, np.where(np.abs(pk) <= hk, -np.inf, np.inf), np.minimum(a, b))
        hi = np.where(parallel, np.where(np.abs(pk) <= hk, np.inf, -np.inf), np.maximum(a, b))
        t0 = np.maximum(t0, lo)
        t1 = np.minimum(t1, hi)
    return t0, t1


def segments_hit_box(P0: np.ndarray, P1: np.ndarray, T: np.ndarray, size: Any, padding: float = 0.0) -> np.ndarray:
    """Which segments P0[i] -> P1[i] intersect a box (exact slab test).

    Parameters
    ----------
    P0, P1 : array-like, shape (n, 3)
        Segment end points in the world frame (m).
    T : array-like, shape (4, 4)
        World <- box pose (the box centre).
    size : array-like, shape (3,)
        Full edge lengths (m).
    padding : float
        Inflation of every half extent (m).

    Returns
    -------
    np.ndarray of bool, shape (n,)
    """
    P0, P1, T = _check_segments(P0, P1, T)
    p = _to_local(T, P0)
    d = _to_local(T, P1) - p
    half = np.asarray(size, dtype=float) / 2.0 + padding
    t0, t1 = _slab_interval(p, d, half)
    return t0 <= t1


def segments_hit_sphere(P0: np.ndarray, P1: np.ndarray, centre: Any, radius: float, padding: float = 0.0) -> np.ndarray:
    """Which segments intersect a sphere of ``radius`` (m) at ``centre`` (3,) (exact closest-point test)."""
    P0, P1, _ = _check_segments(P0, P1, np.eye(4))
    c = np.asarray(centre, dtype=float).reshape(3)
    d = P1 - P0
    dd = np.einsum("ij,ij->i", d, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dd > _EPS, np.einsum("ij,ij->i", c - P0, d) / dd, 0.0)
    t = np.clip(t, 0.0, 1.0)
    closest = P0 + t[:, None] * d
    r = radius + padding
    return np.einsum("ij,ij->i", closest - c, closest - c) <= r * r


def segments_hit_cylinder(
    P0: np.ndarray, P1: np.ndarray, T: np.ndarray, radius: float, length: float, padding: float = 0.0
) -> np.ndarray:
    """Which segments intersect a finite solid cylinder (axis = local z, centred at ``T``'s origin; exact)."""
    P0, P1, T = _check_segments(P0, P1, T)
    p = _to_local(T, P0)
    d = _to_local(T, P1) - p
    t0, t1 = _slab_interval(p[:, 2:3], d[:, 2:3], np.array([length / 2.0 + padding]))
    r = radius + padding
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2.0 * (p[:, 0] * d[:, 0] + p[:, 1] * d[:, 1])
    c = p[:, 0] ** 2 + p[:, 1] ** 2 - r * r
    disc = b * b - 4.0 * a * c
    axial = a < _EPS
    sq = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        ra = np.where(axial, -np.inf, (-b - sq) / (2.0 * a))
        rb = np.where(axial, np.inf, (-b + sq) / (2.0 * a))
    radial_ok = np.where(axial, c <= 0.0, disc >= 0.0)
    lo = np.maximum(t0, ra)
    hi = np.minimum(t1, rb)
    return radial_ok & (lo <= hi)


def segments_hit_capsule(
    P0: np.ndarray, P1: np.ndarray, T: np.ndarray, radius: float, half_length: float, padding: float = 0.0
) -> np.ndarray:
    """Which segments intersect a capsule (axis = local z, cylinder part of half length ``half_length``)."""
    P0, P1, T = _check_segments(P0, P1, T)
    hit = segments_hit_cylinder(P0, P1, T, radius, 2.0 * half_length, padding)
    for s in (-1.0, 1.0):
        hit |= segments_hit_sphere(P0, P1, T[:3, 3] + s * half_length * T[:3, 2], radius, padding)
    return hit


@functools.lru_cache(maxsize=64)
def _load_mesh(path: str, mtime_ns: int, scale: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    mesh = coal.MeshLoader().load(path, np.asarray(scale, dtype=float))
    V = np.asarray(mesh.vertices(), dtype=float).reshape(-1, 3).copy()
    F = np.array([[t[0], t[1], t[2]] for t in (mesh.tri_indices(i) for i in range(mesh.num_tris))],
                 dtype=np.int64).reshape(-1, 3)
    V.setflags(write=False)
    F.setflags(write=False)
    return V, F


def mesh_triangles(obstacle: Obstacle, base_dir: str | Path | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The triangles of a mesh obstacle: ``(V (n, 3) vertices in the obstacle frame, scaled; F (m, 3) indices)``.

    Loaded with coal's mesh loader (the file the checker loads), cached by path, modification time and scale;
    a relative path resolves against ``base_dir`` (default: the working directory). ``InvalidRequest`` naming
    ``mesh`` when the file is missing or unreadable.
    """
    if obstacle.shape != "mesh" or obstacle.mesh is None:
        raise ValueError(f"obstacle {obstacle.name} is not a mesh")
    path = Path(obstacle.mesh)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    if not path.is_file():
        raise InvalidRequest(f"mesh file not found: {path}", field="mesh")
    scale = tuple(float(v) for v in (obstacle.scale if obstacle.scale is not None else [1.0, 1.0, 1.0]))
    try:
        return _load_mesh(str(path.resolve()), path.stat().st_mtime_ns, scale)  # type: ignore[arg-type]
    except InvalidRequest:
        raise
    except Exception as exc:  # coal raises plain RuntimeErrors for unreadable files
        raise InvalidRequest(f"cannot load mesh {path}: {exc}", field="mesh") from None


def segments_cross_triangles(P0: np.ndarray, P1: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(n, m) bool: segment i crosses triangle j (Möller–Trumbore, both faces; a touch at an edge counts).

    ``P0``, ``P1`` (n, 3) segment ends; ``V`` (k, 3) vertices and ``F`` (m, 3) triangle indices, same frame.
    """
    P0 = np.asarray(P0, dtype=float).reshape(-1, 3)
    d = np.asarray(P1, dtype=float).reshape(-1, 3) - P0
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = B - A, C - A  # (m, 3)
    pvec = np.cross(d[:, None, :], e2[None, :, :])  # (n, m, 3)
    det = np.einsum("mk,nmk->nm", e1, pvec)
    ok = np.abs(det) > _EPS
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tvec = P0[:, None, :] - A[None, :, :]
    u = np.einsum("nmk,nmk->nm", tvec, pvec) * inv
    qvec = np.cross(tvec, e1[None, :, :])
    v = np.einsum("nk,nmk->nm", d, qvec) * inv
    t = np.einsum("mk,nmk->nm", e2, qvec) * inv
    tol = 1e-12
    return ok & (u >= -tol) & (v >= -tol) & (u + v <= 1.0 + tol) & (t >= 0.0) & (t <= 1.0)


def points_inside_mesh(P: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(n,) bool: the point lies inside the closed mesh (odd crossings along a fixed skew ray; an open mesh
    such as a single plate has no inside and gives False almost everywhere)."""
    P = np.asarray(P, dtype=float).reshape(-1, 3)
    if F.shape[0] == 0:
        return np.zeros(P.shape[0], dtype=bool)
    span = float(np.ptp(V, axis=0).max() + np.abs(V).max()) * 4.0 + 1.0
    direction = np.array([0.5773, 0.5774, 0.5773]) + np.array([1e-3, -2e-3, 3e-3])
    far = P + span * direction / np.linalg.norm(direction)
    return (segments_cross_triangles(P, far, V, F).sum(axis=1) % 2) == 1


def segments_hit_mesh(P0: np.ndarray, P1: np.ndarray, T: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Which segments hit a solid mesh posed at ``T`` (4, 4): crossing a triangle, or starting inside."""
    P0, P1, T = _check_segments(P0, P1, T)
    p0, p1 = _to_local(T, P0), _to_local(T, P1)
    if F.shape[0] == 0:
        return np.zeros(P0.shape[0], dtype=bool)
    lo, hi = V.min(axis=0), V.max(axis=0)
    t0, t1 = _slab_interval(p0 - (lo + hi) / 2, p1 - p0, (hi - lo) / 2 + 1e-9)
    near = t0 <= t1  # the segment meets the mesh's bounding box
    hit = np.zeros(P0.shape[0], dtype=bool)
    if near.any():
        idx = np.nonzero(near)[0]
        cross = segments_cross_triangles(p0[idx], p1[idx], V, F).any(axis=1)
        hit[idx] = cross | points_inside_mesh(p0[idx], V, F)
    return hit


def segments_hit_obstacle(P0: np.ndarray, P1: np.ndarray, obstacle: Obstacle, padding: float = 0.0,
                          base_dir: str | Path | None = None) -> np.ndarray:
    """Which segments intersect a scene obstacle (box, sphere, cylinder: exact, inflated by ``padding``; a mesh:
    its triangles, solid, not inflated; ``base_dir`` resolves a relative mesh path)."""
    T = obstacle.pose.matrix()
    if obstacle.shape == "box":
        return segments_hit_box(P0, P1, T, obstacle.size, padding)
    if obstacle.shape == "sphere":
        return segments_hit_sphere(P0, P1, T[:3, 3], float(obstacle.radius), padding)
    if obstacle.shape == "cylinder":
        return segments_hit_cylinder(P0, P1, T, float(obstacle.radius), float(obstacle.length), padding)
    V, F = mesh_triangles(obstacle, base_dir)
    return segments_hit_mesh(P0, P1, T, V, F)


def _check_segments(P0: Any, P1: Any, T: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    P0 = np.asarray(P0, dtype=float)
    P1 = np.asarray(P1, dtype=float)
    T = np.asarray(T, dtype=float)
    if P0.ndim == 1:
        P0 = P0[None, :]
    if P1.ndim == 1:
        P1 = P1[None, :]
    if P0.shape != P1.shape or P0.shape[-1] != 3:
        raise ValueError(f"segment end points must both have shape (n, 3), got {P0.shape} and {P1.shape}")
    if T.shape != (4, 4):
        raise ValueError(f"pose must have shape (4, 4), got {T.shape}")
    return P0, P1, T


# ---------------------------------------------------------------------------------------------------------
# scene and robot occlusion
# ---------------------------------------------------------------------------------------------------------


def scene_occluders(
    P0: np.ndarray, P1: np.ndarray, scene: Scene, padding: float = 0.0, include_target: bool = False,
    base_dir: str | Path | None = None,
) -> tuple[np.ndarray, list[str]]:
    """Segments blocked by the scene's obstacles.

    Returns ``(blocked (n,) bool, names)`` with the names of every obstacle that blocks at least one segment.
    The floor (a half-space) blocks a segment that reaches below it. The target box is left out unless
    ``include_target`` (segments to its own corners end on its surface). Mesh obstacles block with their
    triangles (``base_dir`` resolves relative mesh paths).
    """
    P0 = np.asarray(P0, dtype=float).reshape(-1, 3)
    P1 = np.asarray(P1, dtype=float).reshape(-1, 3)
    blocked = np.zeros(P0.shape[0], dtype=bool)
    names: list[str] = []
    obstacles = scene.collision_obstacles() if include_target else list(scene.obstacles)
    for ob in obstacles:
        hit = segments_hit_obstacle(P0, P1, ob, padding, base_dir)
        if hit.any():
            blocked |= hit
            names.append(ob.name)
    if scene.floor is not None:
        hit = np.minimum(P0[:, 2], P1[:, 2]) < scene.floor.z - padding
        if hit.any():
            blocked |= hit
            names.append("floor")
    return blocked, names


def _capsule_transform(p0: np.ndarray, p1: np.ndarray) -> tuple[coal.Transform3s, float]:
    d = p1 - p0
    length = float(np.linalg.norm(d))
    z = d / max(length, _EPS)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    return coal.Transform3s(R, (p0 + p1) / 2.0), length


def robot_occluders(
    P0: np.ndarray, P1: np.ndarray, robot: RobotModel, q: Any, padding: float = 0.0
) -> tuple[np.ndarray, list[str]]:
    """Segments blocked by the robot's own collision bodies at configuration ``q`` (nq,).

    Boxes, spheres, cylinders and capsules are tested exactly; any other coal shape with ``coal.collide``
    against a 1 mm capsule along the segment. Returns ``(blocked (n,) bool, names of the blocking bodies)``.
    """
    P0 = np.asarray(P0, dtype=float).reshape(-1, 3)
    P1 = np.asarray(P1, dtype=float).reshape(-1, 3)
    q = robot.validate_q(q, "q", check_limits=False)
    data = robot.model.createData()
    gmodel = robot.collision_model
    gdata = pin.GeometryData(gmodel)
    pin.framesForwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, gmodel, gdata)
    blocked = np.zeros(P0.shape[0], dtype=bool)
    names: list[str] = []
    request = coal.CollisionRequest()
    for i, go in enumerate(gmodel.geometryObjects):
        T = np.asarray(gdata.oMg[i].homogeneous)
        g = go.geometry
        if isinstance(g, coal.Box):
            hit = segments_hit_box(P0, P1, T, 2.0 * np.asarray(g.halfSide), padding)
        elif isinstance(g, coal.Sphere):
            hit = segments_hit_sphere(P0, P1, T[:3, 3], float(g.radius), padding)
        elif isinstance(g, coal.Cylinder):
            hit = segments_hit_cylinder(P0, P1, T, float(g.radius), 2.0 * float(g.halfLength), padding)
        elif isinstance(g, coal.Capsule):
            hit = segments_hit_capsule(P0, P1, T, float(g.radius), float(g.halfLength), padding)
        else:
            hit = np.zeros(P0.shape[0], dtype=bool)
            Tg = coal.Transform3s(T[:3, :3].copy(), T[:3, 3].copy())
            for k in range(P0.shape[0]):
                Tc, length = _capsule_transform(P0[k], P1[k])
                if length < _EPS:
                    continue
                result = coal.CollisionResult()
                hit[k] = coal.collide(g, Tg, coal.Capsule(1e-3 + padding, length), Tc, request, result) > 0
        if hit.any():
            blocked |= hit
            names.append(str(go.name))
    return blocked, names


# ---------------------------------------------------------------------------------------------------------
# the view test
# ---------------------------------------------------------------------------------------------------------


def project_points(T_world_cam: Any, points: Any, camera: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of world points into the camera.

    Parameters
    ----------
    T_world_cam : array-like, shape (4, 4)
        World <- camera optical frame.
    points : array-like, shape (n, 3)
        World points (m).
    camera : ImageSpec or intrinsics-like, optional
        Intrinsics (default ``ImageSpec()``).

    Returns
    -------
    pixels : np.ndarray, shape (n, 2)
        (u, v) in pixels; NaN for points at or behind the optical centre.
    depths : np.ndarray, shape (n,)
        Depth along the optical axis (m).
    """
    spec = ImageSpec.of(camera)
    T = np.asarray(T_world_cam, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"T_world_cam must have shape (4, 4), got {T.shape}")
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    Pc = (P - T[:3, 3]) @ T[:3, :3]
    Z = Pc[:, 2]
    cx, cy = spec.principal_point
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(Z > _EPS, spec.fx * Pc[:, 0] / Z + cx, np.nan)
        v = np.where(Z > _EPS, spec.fy * Pc[:, 1] / Z + cy, np.nan)
    return np.column_stack([u, v]), Z


def image_margin(pixels: np.ndarray, camera: Any = None) -> float:
    """Smallest distance (px) of any point to the image border; negative when outside, -inf when NaN."""
    spec = ImageSpec.of(camera)
    px = np.asarray(pixels, dtype=float).reshape(-1, 2)
    if px.size == 0 or not np.all(np.isfinite(px)):
        return float("-inf")
    m = np.minimum.reduce([px[:, 0], spec.width - px[:, 0], px[:, 1], spec.height - px[:, 1]])
    return float(np.min(m))


def view_angle_deg(T_world_cam: Any, target: TargetBox) -> float:
    """Angle (deg) between the top face's outward normal and the direction from its centre to the camera."""
    T = np.asarray(T_world_cam, dtype=float)
    F = target.top_face_matrix()
    d = T[:3, 3] - F[:3, 3]
    n = float(np.linalg.norm(d))
    if n < _EPS:
        return 180.0
    return float(np.degrees(np.arccos(np.clip(F[:3, 2] @ d / n, -1.0, 1.0))))


def check_view(
    T_world_cam: Any,
    scene: Scene,
    camera: Any = None,
    robot: RobotModel | None = None,
    q: Any = None,
    options: VisibilityOptions | None = None,
    base_dir: str | Path | None = None,
) -> VisibilityReport:
    """Is the whole top face of ``scene.target`` usable from this camera pose?

    Parameters
    ----------
    T_world_cam : array-like, shape (4, 4)
        World <- camera optical frame.
    scene : Scene
        Must have a ``target``.
    camera : ImageSpec or intrinsics-like, optional
        Image size and focal lengths (default 640x480, f = 600 px).
    robot, q : RobotModel and (nq,), optional
        When both are given (and ``options.check_robot``), the robot's own bodies at ``q`` may occlude.
    options : VisibilityOptions, optional
    base_dir : folder that relative mesh paths resolve against (default: the working directory).

    Returns
    -------
    VisibilityReport
    """
    opts = options or VisibilityOptions()
    if scene.target is None:
        raise InvalidRequest("the scene has no target box", field="scene.target")
    T = np.asarray(T_world_cam, dtype=float)
    corners = scene.target.top_corners()
    pixels, depths = project_points(T, corners, camera)
    blocked = np.zeros(4, dtype=bool)
    angle = view_angle_deg(T, scene.target)
    margin = image_margin(pixels, camera)

    def report(reason: str, occluders: list[str] | None = None) -> VisibilityReport:
        return VisibilityReport(not reason, reason, pixels, depths, blocked, occluders or [], margin, angle)

    if angle > opts.max_view_angle_deg:
        return report("behind_face")
    if np.any(depths < opts.min_depth):
        return report("behind_camera")
    if margin < opts.margin_px:
        return report("outside_image")
    centre = T[:3, 3]
    aims = np.vstack([corners, scene.target.top_face_matrix()[:3, 3]]) if opts.check_centre else corners
    blocked = np.zeros(aims.shape[0], dtype=bool)
    rays = aims - centre
    lengths = np.linalg.norm(rays, axis=1)
    starts = centre + rays * (np.minimum(opts.start_offset, 0.5 * lengths) / lengths)[:, None]
    ends = aims - rays * (1e-6 / lengths)[:, None]
    hit, names = scene_occluders(starts, ends, scene, opts.padding, base_dir=base_dir)
    blocked |= hit
    if hit.any():
        return report("occluded", names)
    if opts.check_robot and robot is not None and q is not None:
        hit, names = robot_occluders(starts, ends, robot, q, opts.padding)
        blocked |= hit
        if hit.any():
            return report("self_occluded", names)
    return report("")
