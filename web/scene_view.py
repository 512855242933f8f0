"""The world in the viewer: obstacles, table, floor grid, the textured target box and the world/tool/camera frames.

Node names: ``/scene/obstacles/<name>`` (one per obstacle, the table included), ``/scene/target`` (the box,
its top-face texture at ``/scene/target/texture``), ``/scene/floor``, ``/scene/frames/{world,tool,camera}``
and, for ``point2d``, ``/scene/polygons/<i>``. Re-adding a scene replaces every node.
"""

from __future__ import annotations

import logging
from importlib import resources
from pathlib import Path

import numpy as np
import viser

from servoplan.robot.scene import Obstacle, Scene
from servoplan.web.robot_view import wxyz_from_matrix

log = logging.getLogger(__name__)

#: colours (RGB 0-255)
OBSTACLE_COLOR = (150, 152, 160)
TABLE_COLOR = (150, 105, 60)
TARGET_COLOR = (205, 55, 45)  # the box body; its top face carries the texture
TARGET_TOP_COLOR = (230, 60, 40)  # used while no texture image is shipped
POLYGON_COLOR = (120, 122, 135)

#: texture shipped by the vision package (the IBVS reference image)
TEXTURE_RESOURCE = ("servoplan.vision", "assets/target_texture.png")


def load_target_texture(path: str | Path | None = None) -> np.ndarray | None:
    """The target's top-face texture as an RGB uint8 array (H, W, 3), or ``None`` if none is shipped."""
    from PIL import Image

    if path is None:
        try:
            cand = Path(str(resources.files(TEXTURE_RESOURCE[0]) / TEXTURE_RESOURCE[1]))
        except (ModuleNotFoundError, TypeError):
            return None
        if not cand.is_file():
            return None
        path = cand
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    except OSError as exc:
        log.warning("cannot read target texture %s: %s", path, exc)
        return None


def _pose_kwargs(T: np.ndarray) -> dict[str, np.ndarray]:
    return {"wxyz": wxyz_from_matrix(T), "position": np.asarray(T[:3, 3], dtype=float)}


class SceneView:
    """Draws a ``Scene`` under ``/scene``; ``show(scene)`` replaces what was there.

    Parameters
    ----------
    server
        The viser server to draw into.
    texture
        Top-face image of the target (H, W, 3) uint8; ``None`` loads the shipped one if any.
    """

    def __init__(self, server: viser.ViserServer, texture: np.ndarray | None = None) -> None:
        self._server = server
        self._texture = texture if texture is not None else load_target_texture()
        self.scene: Scene | None = None
        self._world = server.scene.add_frame("/scene/frames/world", axes_length=0.3, axes_radius=0.01)
        self._tool = server.scene.add_frame("/scene/frames/tool", axes_length=0.15, axes_radius=0.006)
        self._camera = server.scene.add_frame("/scene/frames/camera", axes_length=0.1, axes_radius=0.005)
        self._nodes: list[viser.SceneNodeHandle] = []

    def show(self, scene: Scene, planar: bool = False) -> None:
        """Replace the drawn world by ``scene`` (3-D obstacles, or the 2-D polygons when ``planar``)."""
        with self._server.atomic():
            for node in self._nodes:
                node.remove()
            self._nodes = []
            sc = self._server.scene
            if planar or scene.polygons:
                for i, poly in enumerate(scene.polygons):
                    self._nodes.append(_add_polygon(sc, f"/scene/polygons/{i}", np.asarray(poly, dtype=float)))
            else:
                self._nodes.append(sc.add_grid("/scene/floor", width=4.0, height=4.0, cell_size=0.25,
                                               position=(0.5, 0.0, scene.floor.z if scene.floor else 0.0)))
                for ob in scene.obstacles:
                    node = _add_obstacle(sc, f"/scene/obstacles/{ob.name}", ob)
                    if node is not None:
                        self._nodes.append(node)
                if scene.target is not None:
                    self._nodes.append(self._add_target(scene))
            self._world.visible = not planar
            self._tool.visible = not planar
            self._camera.visible = not planar
        self.scene = scene

    def _add_target(self, scene: Scene) -> viser.SceneNodeHandle:
        """The box; its texture is a child node (removed with it)."""
        target = scene.target
        assert target is not None
        sc = self._server.scene
        T = target.pose.matrix()
        box = sc.add_box("/scene/target", color=TARGET_COLOR, dimensions=tuple(target.size), **_pose_kwargs(T))
        # the texture sits just above the top face, in the box's own frame (x along the box's x)
        top = (0.0, 0.0, target.size[2] / 2 + 0.002)
        if self._texture is not None:
            sc.add_image("/scene/target/texture", self._texture, target.size[0], target.size[1],
                                position=top, cast_shadow=False, receive_shadow=False)
        else:
            sc.add_box("/scene/target/texture", color=TARGET_TOP_COLOR,
                              dimensions=(target.size[0], target.size[1], 0.004), position=top)
        return box

    def set_frames(self, T_tool: np.ndarray | None, T_camera: np.ndarray | None) -> None:
        """Move the tool and camera frame markers (world <- frame 4x4); ``None`` hides one."""
        for handle, T in ((self._tool, T_tool), (self._camera, T_camera)):
            if T is None:
                handle.visible = False
                continue
            handle.wxyz = wxyz_from_matrix(T)
            handle.position = np.asarray(T[:3, 3], dtype=float)


def _add_obstacle(sc: viser.SceneApi, name: str, ob: Obstacle) -> viser.SceneNodeHandle | None:
    T = ob.pose.matrix()
    color = TABLE_COLOR if ob.name.startswith("table") else OBSTACLE_COLOR
    if ob.shape == "box":
        return sc.add_box(name, color=color, dimensions=tuple(ob.size or (0.1, 0.1, 0.1)), **_pose_kwargs(T))
    if ob.shape == "sphere":
        return sc.add_icosphere(name, radius=float(ob.radius or 0.1), color=color, **_pose_kwargs(T))
    if ob.shape == "cylinder":
        return sc.add_cylinder(name, radius=float(ob.radius or 0.1), height=float(ob.length or 0.1), color=color,
                               **_pose_kwargs(T))
    try:
        import trimesh

        mesh = trimesh.load(str(ob.mesh), force="mesh")
        if ob.scale is not None:
            mesh.apply_scale(np.asarray(ob.scale, dtype=float))
        return sc.add_mesh_simple(name, np.asarray(mesh.vertices), np.asarray(mesh.faces), color=color,
                                  **_pose_kwargs(T))
    except (ValueError, OSError, ImportError) as exc:
        log.warning("obstacle %s: cannot load mesh %s (%s); drawing a marker", ob.name, ob.mesh, exc)
        return sc.add_icosphere(name, radius=0.05, color=(255, 0, 255), **_pose_kwargs(T))


def _add_polygon(sc: viser.SceneApi, name: str, poly: np.ndarray, height: float = 0.3) -> viser.SceneNodeHandle:
    """A convex polygon (k, 2) in the z=0 plane, extruded to a prism of ``height``."""
    k = len(poly)
    bottom = np.column_stack([poly, np.zeros(k)])
    top = np.column_stack([poly, np.full(k, height)])
    vertices = np.vstack([bottom, top]).astype(np.float32)
    faces = []
    for i in range(1, k - 1):  # fan triangulation (convex)
        faces.append([0, i + 1, i])
        faces.append([k, k + i, k + i + 1])
    for i in range(k):
        j = (i + 1) % k
        faces.append([i, j, k + j])
        faces.append([i, k + j, k + i])
    return sc.add_mesh_simple(name, vertices, np.asarray(faces, dtype=np.uint32), color=POLYGON_COLOR,
                              side="double")
