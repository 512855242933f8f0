"""A pinhole software camera: renders boxes (the textured target, obstacles, table) and triangle-mesh obstacles
with ground truth (corner pixels and a depth image).

Frames: the camera's optical frame has z along the viewing direction, x right, y down in the image.
Poses are ``T_world_cam`` (4x4, world <- camera). The renderer is a small z-buffered polygon rasteriser in
OpenCV/numpy: each front-facing box face, and each triangle of a mesh obstacle (two-sided: a plate is seen from
both sides), is clipped at the near plane (Sutherland-Hodgman in 3-D), projected, filled where its inverse
depth (affine in the pixel coordinates for a plane) beats the z-buffer, shaded Lambert + ambient + Blinn-Phong
specular; the target's top face carries the reference image through a ``warpPerspective``. Then vignetting,
Gaussian blur and sensor noise (seeded through a passed Generator). Spheres and cylinders are drawn as their
bounding boxes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.scene import Obstacle, Scene, TargetBox

#: faces of a unit box: (axis, sign) -> the 4 corner sign patterns, counter-clockwise seen from outside
_FACES = []
for _axis in range(3):
    for _sign in (-1.0, 1.0):
        a, b = [i for i in range(3) if i != _axis]
        quad = []
        for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            c = [0.0, 0.0, 0.0]
            c[_axis], c[a], c[b] = _sign, sa, sb
            quad.append(c)
        _FACES.append((_axis, _sign, np.array(quad)))
del _axis, _sign, a, b, quad, c
_PALETTE = [(0.55, 0.6, 0.65), (0.35, 0.45, 0.6), (0.6, 0.5, 0.4), (0.45, 0.55, 0.45)]
_BOX_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics: image size (px), focal lengths ``fx``, ``fy`` (px), principal point (px, default centre)."""

    width: int = 640
    height: int = 480
    fx: float = 600.0
    fy: float = 600.0
    cx: float | None = None
    cy: float | None = None

    def __post_init__(self) -> None:
        for name, lo, hi in (("width", 16, 8192), ("height", 16, 8192)):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or not lo <= v <= hi:
                raise InvalidRequest(f"must be an integer in [{lo}, {hi}]", field=f"camera.{name}")
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if not np.isfinite(v) or not 1.0 <= v <= 1e5:
                raise InvalidRequest("must be in [1, 1e5] pixels", field=f"camera.{name}")
        if self.cx is None:
            object.__setattr__(self, "cx", (self.width - 1) / 2.0)
        if self.cy is None:
            object.__setattr__(self, "cy", (self.height - 1) / 2.0)
        for name in ("cx", "cy"):
            if not np.isfinite(getattr(self, name)):
                raise InvalidRequest("must be finite", field=f"camera.{name}")

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of camera-frame points (N, 3) (z > 0 assumed)."""
        P = np.asarray(points_cam, dtype=float).reshape(-1, 3)
        return np.stack([self.fx * P[:, 0] / P[:, 2] + self.cx, self.fy * P[:, 1] / P[:, 2] + self.cy], axis=1)

    def normalized_from_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """Normalised image coordinates (x, y) = ((u - cx) / fx, (v - cy) / fy), shape (N, 2)."""
        p = np.asarray(pixels, dtype=float).reshape(-1, 2)
        return np.stack([(p[:, 0] - self.cx) / self.fx, (p[:, 1] - self.cy) / self.fy], axis=1)

    def pixels_from_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of normalised coordinates (N, 2)."""
        p = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.stack([p[:, 0] * self.fx + self.cx, p[:, 1] * self.fy + self.cy], axis=1)

    def inside(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether each pixel (N, 2) lies in the image, ``margin`` px away from the border."""
        p = np.asarray(pixels, dtype=float).reshape(-1, 2)
        return (
            (p[:, 0] >= margin) & (p[:, 0] <= self.width - 1 - margin)
            & (p[:, 1] >= margin) & (p[:, 1] <= self.height - 1 - margin)
        )


@dataclass(frozen=True)
class RenderOptions:
    """How the software camera renders.

    Parameters
    ----------
    ambient : float
        Ambient light share, in [0, 1] (default 0.35).
    light_dir : tuple of 3 floats
        Direction *towards* the light in the world frame (normalised inside; default from above, slanted).
    specular : float
        Blinn-Phong specular strength, in [0, 1] (default 0.15); ``shininess`` its exponent (default 20).
    vignetting : float
        Relative brightness loss at the image corners, in [0, 0.9] (default 0.25).
    blur_sigma : float
        Gaussian blur (optics/defocus), in pixels, in [0, 5] (default 0.7; 0 disables).
    noise_sigma : float
        Gaussian sensor noise, in grey levels (0..255), in [0, 50] (default 2.0).
    near : float
        Near clipping plane, in metres, in [1e-4, 1] (default 0.01).
    color : bool
        Render BGR (default) or a single grey channel (faster).
    """

    ambient: float = 0.35
    light_dir: tuple[float, float, float] = (0.3, -0.2, 1.0)
    specular: float = 0.15
    shininess: float = 20.0
    vignetting: float = 0.25
    blur_sigma: float = 0.7
    noise_sigma: float = 2.0
    near: float = 0.01
    color: bool = True

    def __post_init__(self) -> None:
        ranges = {
            "ambient": (0.0, 1.0), "specular": (0.0, 1.0), "shininess": (1.0, 500.0), "vignetting": (0.0, 0.9),
            "blur_sigma": (0.0, 5.0), "noise_sigma": (0.0, 50.0), "near": (1e-4, 1.0),
        }
        for name, (lo, hi) in ranges.items():
            v = getattr(self, name)
            if not isinstance(v, int | float) or not np.isfinite(v) or not lo <= v <= hi:
                raise InvalidRequest(f"must be in [{lo}, {hi}]", field=f"camera.{name}")
        d = np.asarray(self.light_dir, dtype=float)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-9:
            raise InvalidRequest("must be a non-zero 3-vector", field="camera.light_dir")


@dataclass
class Frame:
    """One rendered image with its ground truth.

    ``image`` (H, W, 3) or (H, W) uint8; ``corners_px`` (4, 2) the target's top-face corners in pixels (order of
    ``TargetBox.top_corners``); ``depths`` (4,) their z in the camera frame (m); ``corners_visible`` whether all
    four are in front of the camera and inside the image; ``T_cam_target`` (4, 4) the target frame in the camera;
    ``depth`` (H, W) float32 the rendered surfaces' z in the camera frame (m; 0 where the ray meets nothing).
    """

    image: np.ndarray
    corners_px: np.ndarray
    depths: np.ndarray
    corners_visible: bool
    T_cam_target: np.ndarray
    T_world_cam: np.ndarray = field(repr=False)
    depth: np.ndarray | None = field(default=None, repr=False)


def _clip_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex 3-D polygon (k, 3) in the camera frame against z >= near."""
    out = []
    k = len(poly)
    for i in range(k):
        a, b = poly[i], poly[(i + 1) % k]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


@dataclass(frozen=True)
class _View:
    """One render's camera: world <- camera and its inverse, with the camera-frame rotation and translation."""

    T_world_cam: np.ndarray
    T_cam_world: np.ndarray

    @property
    def Rcw(self) -> np.ndarray:  # noqa: N802 - the usual name of a rotation matrix
        return self.T_cam_world[:3, :3]

    @property
    def tcw(self) -> np.ndarray:
        return self.T_cam_world[:3, 3]

    @property
    def position(self) -> np.ndarray:
        return self.T_world_cam[:3, 3]


class SoftwareCamera:
    """Renders a ``Scene`` (boxes, mesh triangles; spheres/cylinders as their bounding boxes) through ``Intrinsics``.

    Parameters
    ----------
    intrinsics : Intrinsics
        The pinhole model.
    scene : Scene
        Obstacles, the textured target box (its top face shows ``texture``), an optional floor.
    texture : ndarray, optional
        The reference image on the target's top face (default: the shipped one).
    options : RenderOptions, optional
        Lighting and sensor model.
    base_dir : str or Path, optional
        Folder that relative mesh paths resolve against (default: the working directory).
    """

    def __init__(self, intrinsics: Intrinsics, scene: Scene, texture: np.ndarray | None = None,
                 options: RenderOptions | None = None, base_dir: str | Path | None = None) -> None:
        self.intrinsics = intrinsics
        self.scene = scene
        self.options = options or RenderOptions()
        if texture is None:
            from servoplan.vision.texture import load_texture

            texture = load_texture()
        tex = np.asarray(texture)
        if not self.options.color and tex.ndim == 3:
            tex = cv2.cvtColor(tex, cv2.COLOR_BGR2GRAY)
        if self.options.color and tex.ndim == 2:
            tex = cv2.cvtColor(tex, cv2.COLOR_GRAY2BGR)
        self.texture = tex.astype(np.float32)
        th, tw = tex.shape[:2]
        #: texture pixel corners in the order of TargetBox.top_corners: (-x,-y), (+x,-y), (+x,+y), (-x,+y);
        #: image row 0 is the face's +y edge so the texture reads upright from a camera above with x right
        self.texture_corners = np.array([[0, th - 1], [tw - 1, th - 1], [tw - 1, 0], [0, 0]], dtype=float)
        self._light = np.asarray(self.options.light_dir, float) / np.linalg.norm(self.options.light_dir)
        self._boxes = self._collect_boxes(scene)
        self._meshes = self._collect_meshes(scene, base_dir)
        w, h = intrinsics.width, intrinsics.height
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        r2 = ((uu - intrinsics.cx) / (w / 2)) ** 2 + ((vv - intrinsics.cy) / (h / 2)) ** 2
        self._vignette = (1.0 - self.options.vignetting * np.clip(r2 / 2.0, 0, 1)).astype(np.float32)
        self._u = np.arange(w, dtype=np.float32)
        self._v = np.arange(h, dtype=np.float32)[:, None]

    @staticmethod
    def _albedo(i: int, ob: Obstacle) -> tuple[float, float, float]:
        if ob.name.startswith("table"):
            return (0.35, 0.5, 0.65)
        return _PALETTE[i % len(_PALETTE)]

    @staticmethod
    def _collect_boxes(scene: Scene) -> list[tuple[np.ndarray, np.ndarray, tuple[float, float, float], bool]]:
        """(T_world_box, half sizes, BGR albedo, is_target) for every box-drawn solid (meshes are not boxes)."""
        boxes = []
        for i, ob in enumerate(scene.obstacles):
            if ob.shape != "mesh":
                boxes.append((ob.pose.matrix(), SoftwareCamera._half(ob), SoftwareCamera._albedo(i, ob), False))
        if scene.target is not None:
            t: TargetBox = scene.target
            boxes.append((t.pose.matrix(), np.asarray(t.size, float) / 2, (0.45, 0.6, 0.75), True))
        if scene.floor is not None:
            T = np.eye(4)
            T[2, 3] = scene.floor.z - 0.005
            boxes.append((T, np.array([10.0, 10.0, 0.005]), (0.5, 0.5, 0.5), False))
        return boxes

    @staticmethod
    def _collect_meshes(scene: Scene, base_dir: str | Path | None) -> list[tuple[np.ndarray, np.ndarray,
                                                                                 tuple[float, float, float]]]:
        """(triangle corners in the world (m, 3, 3), unit normals (m, 3), BGR albedo) of every mesh obstacle."""
        from servoplan.robot.visibility import mesh_triangles

        meshes = []
        for i, ob in enumerate(scene.obstacles):
            if ob.shape != "mesh":
                continue
            V, F = mesh_triangles(ob, base_dir)
            T = ob.pose.matrix()
            W = V @ T[:3, :3].T + T[:3, 3]
            tri = W[F]  # (m, 3, 3)
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            norm = np.linalg.norm(n, axis=1)
            keep = norm > 1e-15  # degenerate triangles cover no pixel
            meshes.append((tri[keep], n[keep] / norm[keep, None], SoftwareCamera._albedo(i, ob)))
        return meshes

    @staticmethod
    def _half(ob: Obstacle) -> np.ndarray:
        if ob.shape == "box":
            return np.asarray(ob.size, float) / 2
        if ob.shape == "sphere":
            return np.full(3, float(ob.radius))
        if ob.shape == "cylinder":
            return np.array([ob.radius, ob.radius, ob.length / 2], float)
        return np.full(3, 0.05)

    def ground_truth(self, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray]:
        """(corners_px (4, 2), depths (4,), all visible, T_cam_target) without rendering."""
        if self.scene.target is None:
            raise InvalidRequest("the scene has no target box", field="scene.target")
        T_cam_world = np.linalg.inv(np.asarray(T_world_cam, float))
        P = self.scene.target.top_corners() @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
        depths = P[:, 2].copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            px = self.intrinsics.project(P)
        visible = bool(np.all(depths > self.options.near) and np.all(self.intrinsics.inside(px)))
        return px, depths, visible, T_cam_world @ self.scene.target.top_face_matrix()

    def render(self, T_world_cam: np.ndarray, rng: np.random.Generator | None = None) -> Frame:
        """Render the scene seen from ``T_world_cam`` (4x4, world <- optical frame).

        ``rng`` draws the sensor noise; ``None`` renders noise-free. Steps: the background, the boxes face by
        face, the mesh triangles, the sensor model (vignetting, blur, noise), the ground truth.
        """
        T_world_cam = np.asarray(T_world_cam, dtype=float)
        if T_world_cam.shape != (4, 4) or not np.all(np.isfinite(T_world_cam)):
            raise ValueError(f"T_world_cam must be a finite (4, 4) matrix, got shape {T_world_cam.shape}")
        view = _View(T_world_cam, np.linalg.inv(T_world_cam))
        img = self._background()
        zbuf = np.zeros(img.shape[:2], np.float32)  # inverse depth; 0 = infinitely far
        self._draw_boxes(img, zbuf, view)
        self._draw_meshes(img, zbuf, view)
        out = self._sensor(img, rng)
        px, depths, visible, T_cam_target = self.ground_truth(T_world_cam)
        with np.errstate(divide="ignore"):
            depth = np.where(zbuf > 0, 1.0 / np.maximum(zbuf, 1e-30), 0.0).astype(np.float32)
        return Frame(out, px, depths, visible, T_cam_target, T_world_cam, depth)

    def _background(self) -> np.ndarray:
        """A dim wall grey with a vertical gradient, (H, W, channels) float32."""
        h, w = self.intrinsics.height, self.intrinsics.width
        img = np.empty((h, w, 3 if self.options.color else 1), np.float32)
        img[:] = np.linspace(95, 70, h, dtype=np.float32)[:, None, None]
        return img

    def _draw_boxes(self, img: np.ndarray, zbuf: np.ndarray, view: _View) -> None:
        """Every front face of every box (the target's top face textured)."""
        planes = self._frustum_planes()
        for T_box, half, albedo, is_target in self._boxes:
            R, c = T_box[:3, :3], T_box[:3, 3]
            box_c = (_BOX_CORNERS * half) @ (view.Rcw @ R).T + (view.Rcw @ c + view.tcw)
            if np.any(np.all(box_c @ planes[:, :3].T + planes[:, 3] < 0, axis=0)):
                continue  # the whole box is outside one frustum plane
            for axis, sign, quad in _FACES:
                n_w = R[:, axis] * sign
                centre_w = c + n_w * half[axis]
                if float(n_w @ (view.position - centre_w)) <= 1e-9:
                    continue  # back face
                corners_w = (quad * half) @ R.T + c
                self._fill(img, zbuf, view, corners_w, n_w, albedo, textured=is_target and axis == 2 and sign > 0)

    def _draw_meshes(self, img: np.ndarray, zbuf: np.ndarray, view: _View) -> None:
        """Every triangle of every mesh obstacle, two-sided (the normal turned towards the camera)."""
        planes = self._frustum_planes()
        for tri, normals, albedo in self._meshes:
            P = tri @ view.Rcw.T + view.tcw  # (m, 3, 3) in the camera frame
            outside = np.any(np.all(P @ planes[:, :3].T + planes[:, 3] < 0, axis=1), axis=1)
            facing = np.einsum("mk,mk->m", normals, view.position - tri[:, 0])
            for k in np.nonzero(~outside & (np.abs(facing) > 1e-12))[0]:
                n_w = normals[k] if facing[k] > 0 else -normals[k]
                self._fill(img, zbuf, view, tri[k], n_w, albedo, textured=False)

    def _fill(self, img: np.ndarray, zbuf: np.ndarray, view: _View, corners_w: np.ndarray, n_w: np.ndarray,
              albedo: tuple[float, float, float], textured: bool) -> None:
        """Rasterise one planar convex polygon (k, 3) with outward normal ``n_w`` (facing the camera)."""
        opt, intr = self.options, self.intrinsics
        fx, fy, cx, cy = intr.fx, intr.fy, intr.cx, intr.cy
        h, w = zbuf.shape
        P = corners_w @ view.Rcw.T + view.tcw
        if np.all(P[:, 2] < opt.near):
            return
        poly = _clip_near(P, opt.near)
        if len(poly) < 3:
            return
        px = np.stack([fx * poly[:, 0] / poly[:, 2] + cx, fy * poly[:, 1] / poly[:, 2] + cy], axis=1)
        x0, y0 = np.floor(px.min(axis=0)).astype(int)
        x1, y1 = np.ceil(px.max(axis=0)).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w - 1), min(y1, h - 1)
        if x1 < x0 or y1 < y0:
            return
        rw, rh = x1 - x0 + 1, y1 - y0 + 1
        mask = np.zeros((rh, rw), np.uint8)
        pts = np.round((px - [x0, y0]) * 16).astype(np.int32)
        cv2.fillPoly(mask, [pts], 255, cv2.LINE_8, shift=4)
        # plane in the camera frame: n_c . X = d_c; inverse depth 1/Z = (n . K^-1 [u v 1]) / d_c
        n_c = view.Rcw @ n_w
        d_c = float(n_c @ P[0])
        if abs(d_c) < 1e-12:
            return
        a_u = n_c[0] / fx / d_c
        a_v = n_c[1] / fy / d_c
        a_0 = (n_c[2] - n_c[0] * cx / fx - n_c[1] * cy / fy) / d_c
        inv_z = a_u * self._u[x0:x1 + 1] + (a_v * self._v[y0:y1 + 1] + a_0)
        zb = zbuf[y0:y1 + 1, x0:x1 + 1]
        sel = cv2.bitwise_and(mask, cv2.compare(inv_z, zb, cv2.CMP_GT)) // 255
        if not cv2.countNonZero(sel):
            return
        selb = sel.view(bool)  # 0/255 -> False/True without a copy
        np.copyto(zb, inv_z, where=selb)
        to_cam = view.position - corners_w.mean(axis=0)
        v_dir = to_cam / np.linalg.norm(to_cam)
        lam = max(0.0, float(n_w @ self._light))
        half_vec = (self._light + v_dir) / np.linalg.norm(self._light + v_dir)
        spec = opt.specular * max(0.0, float(n_w @ half_vec)) ** opt.shininess
        shade = opt.ambient + (1.0 - opt.ambient) * lam
        nch = img.shape[2]
        region = img[y0:y1 + 1, x0:x1 + 1]
        if textured:
            H = self.face_homography(view.T_cam_world)
            Ht = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], float) @ H
            warped = cv2.warpPerspective(self.texture, Ht, (rw, rh), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_REPLICATE)
            shaded = cv2.addWeighted(warped, shade, warped, 0.0, 255.0 * spec)
        else:
            colour = np.array(albedo if nch == 3 else [np.mean(albedo)], np.float32) * 255.0
            shaded = np.empty((rh, rw, nch), np.float32)
            shaded[:] = colour * shade + 255.0 * spec
        if shaded.ndim == 2:
            shaded = shaded[:, :, None]
        np.copyto(region, shaded, where=selb[:, :, None])

    def _sensor(self, img: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """Vignetting, blur and seeded noise, then 8 bits (grey images lose their channel axis)."""
        opt = self.options
        img *= self._vignette[:, :, None]
        if opt.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), opt.blur_sigma)
            if img.ndim == 2:
                img = img[:, :, None]
        if rng is not None and opt.noise_sigma > 0:
            h, w = img.shape[:2]
            noise = rng.standard_normal((h, w), dtype=np.float32) * np.float32(opt.noise_sigma)
            img += noise[:, :, None]
        np.clip(img, 0, 255, out=img)
        out = img.astype(np.uint8)
        return out[:, :, 0] if img.shape[2] == 1 else out

    def _frustum_planes(self) -> np.ndarray:
        """Frustum planes (5, 4) in the camera frame, ``a x + b y + c z + d >= 0`` inside."""
        i = self.intrinsics
        xl, xr = -i.cx / i.fx, (i.width - 1 - i.cx) / i.fx
        yt, yb = -i.cy / i.fy, (i.height - 1 - i.cy) / i.fy
        return np.array([[1, 0, -xl, 0], [-1, 0, xr, 0], [0, 1, -yt, 0], [0, -1, yb, 0],
                         [0, 0, 1, -self.options.near]], float)

    def face_homography(self, T_cam_world: np.ndarray) -> np.ndarray:
        """Homography (3, 3) mapping reference-image pixels to image pixels for the camera ``T_cam_world``."""
        t = self.scene.target
        T_cam_face = T_cam_world @ t.top_face_matrix()
        hx, hy = t.size[0] / 2, t.size[1] / 2
        # face-plane point (X, Y) from texture pixel (a, b): X = -hx + a * 2hx/(tw-1), Y = hy - b * 2hy/(th-1)
        th, tw = self.texture.shape[:2]
        A = np.array([[2 * hx / (tw - 1), 0, -hx], [0, -2 * hy / (th - 1), hy], [0, 0, 1]])
        M = np.column_stack([T_cam_face[:3, 0], T_cam_face[:3, 1], T_cam_face[:3, 3]])
        return self.intrinsics.K @ M @ A
