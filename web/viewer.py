"""The servoplan 3-D viewer: a viser server showing the robot, the scene, the roadmap, paths and the camera.

``start_viewer()`` binds 127.0.0.1 by default and returns a ``ServoplanViewer``. The node tree is fixed:
``/robot`` (the URDF, live joint state), ``/scene/obstacles/<name>``, ``/scene/target``, ``/scene/frames/*``,
``/roadmap`` (edges, vertices, seeds), ``/path`` (candidate, solution), ``/camera/frustum`` and
``/camera/image``. Adding a node under an existing name replaces it; multi-node changes go through
``server.atomic()``. Planner and servo events (``viewer.planning``, ``viewer.camera``) are its only live
inputs besides the GUI (``web/controls.py``); heavy work runs in background threads so the viewer never
blocks a planner.

Example::

    viewer = start_viewer(port=8080)
    result = plan(request, events=viewer.planning)   # roadmap streams into the page
    viewer.set_path(result.path)
    viewer.stop()
"""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
from typing import Any

import numpy as np
import viser

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.model import RobotModel, load_robot
from servoplan.robot.scene import Scene, paper_workspace
from servoplan.web.camera_view import CameraView
from servoplan.web.planning_view import PlanningView, PlanningViewOptions
from servoplan.web.robot_view import RobotView

log = logging.getLogger(__name__)

#: robots the viewer offers (``point2d`` has no URDF: its roadmap is drawn in a plane)
VIEWER_ROBOTS = ("hp20d", "ur5", "point2d")

#: default viewpoint (world, metres): the cell from the front right, as in the paper's Fig. 1
DEFAULT_CAMERA_POSITION = (2.7, -2.1, 2.0)
DEFAULT_LOOK_AT = (0.8, 0.0, 0.8)
PLANAR_CAMERA_POSITION = (5.0, -2.5, 9.0)
PLANAR_LOOK_AT = (5.0, 4.6, 0.0)


def point2d_scene() -> Scene:
    """A small 2-D map (bounds [0, 10]^2) of convex polygons for the ``point2d`` robot."""
    polys = [
        [[2.0, 1.0], [4.0, 1.0], [4.0, 6.0], [2.0, 6.0]],
        [[5.5, 4.0], [8.0, 4.0], [8.0, 9.0], [5.5, 9.0]],
        [[5.0, 0.5], [7.5, 1.5], [6.0, 3.0]],
        [[1.0, 7.5], [4.5, 7.0], [4.0, 9.0], [1.5, 9.2]],
    ]
    return Scene(polygons=polys)


class _FK:
    """Tool/camera poses by Pinocchio FK (``servoplan.robot.kinematics.fk``) with one reused ``Data``."""

    def __init__(self, robot: RobotModel) -> None:
        from servoplan.robot.kinematics import fk

        self._fk = fk
        self.robot = robot
        self._data = robot.model.createData()
        self._lock = threading.Lock()

    def pose(self, q: np.ndarray, frame: str | None = None) -> np.ndarray:
        with self._lock:
            return self._fk(self.robot, q, frame, data=self._data)

    def points(self, Q: np.ndarray) -> np.ndarray:
        Q = np.asarray(Q, dtype=float)
        out = np.empty((len(Q), 3))
        with self._lock:
            for i, q in enumerate(Q):
                out[i] = self._fk(self.robot, q, None, data=self._data)[:3, 3]
        return out


class ServoplanViewer:
    """The viewer around one ``viser.ViserServer``.

    Parameters
    ----------
    server
        A running viser server (``start_viewer`` makes one bound to loopback).
    robot
        ``"hp20d"``, ``"ur5"``, ``"point2d"`` or ``{"urdf": ..., "srdf": ...}``.
    scene
        The world; ``None`` for ``paper_workspace()`` (or ``point2d_scene()`` for ``point2d``).
    gui
        Build the control panel (``web/controls.py``).
    environment_map
        Use viser's HDRI lighting (nicer, but the first frame takes ~5 s longer in software WebGL).
    planning_options
        Roadmap drawing options (decimation, rate, thickness).
    collapse_planner
        Start with the GUI's Planner folder closed.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        robot: Any = "hp20d",
        scene: Scene | None = None,
        gui: bool = True,
        environment_map: bool = True,
        planning_options: PlanningViewOptions | None = None,
        collapse_planner: bool = False,
    ) -> None:
        self.server = server
        self._lock = threading.RLock()
        self._stopped = False
        if environment_map:
            server.scene.configure_environment_map("warehouse", environment_intensity=0.9)
        else:
            server.scene.configure_environment_map(hdri=None)
            # without the HDRI, faces the default lights miss render black: light the cell from the viewer's side
            server.scene.add_light_hemisphere("/lights/sky", intensity=1.0)
            server.scene.add_light_directional("/lights/key", intensity=1.6, position=(3.0, -2.0, 4.0))
        server.scene.set_up_direction("+z")
        self.camera_position = DEFAULT_CAMERA_POSITION
        self.look_at = DEFAULT_LOOK_AT
        server.on_client_connect(self._on_connect)
        from servoplan.web.scene_view import SceneView

        self.scene_view = SceneView(server)
        self.planning = PlanningView(server, None, planning_options)
        self.camera = CameraView(server, None, on_q=self._on_servo_q)
        self.robot: RobotModel | None = None
        self.robot_name = ""
        self.robot_view: RobotView | None = None
        self._fk: _FK | None = None
        self._planar_point: viser.SceneNodeHandle | None = None
        self.path: np.ndarray | None = None
        self.times: np.ndarray | None = None
        self.set_robot(robot, scene)
        self.controls = None
        if gui:
            from servoplan.web.controls import Controls

            self.controls = Controls(self, collapse_planner=collapse_planner)

    # --- addresses -------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """The TCP port the page is served on."""
        return int(self.server.get_port())

    @property
    def host(self) -> str:
        """The address the server is bound to."""
        return str(self.server.get_host())

    @property
    def url(self) -> str:
        """The page's address (``0.0.0.0`` is shown as ``127.0.0.1``)."""
        host = self.host
        host = "127.0.0.1" if host in ("0.0.0.0", "", "localhost") else host
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}"

    # --- world -----------------------------------------------------------------------------------
    @property
    def planar(self) -> bool:
        """True for the ``point2d`` robot (no URDF; the map is 2-D)."""
        return self.robot is None

    def set_robot(self, robot: Any, scene: Scene | None = None) -> None:
        """Show another robot (and scene); the roadmap and paths are cleared."""
        with self._lock:
            model = None if robot == "point2d" else load_robot(robot)
            if self.robot_view is not None:
                self.robot_view.remove()
                self.robot_view = None
            if self._planar_point is not None:
                self._planar_point.remove()
                self._planar_point = None
            self.robot = model
            self.robot_name = robot if isinstance(robot, str) else (model.name if model else "point2d")
            self.planning.clear()
            self.path, self.times = None, None
            if model is None:
                self._fk = None
                self.planning.set_points_fn(None)
                self.camera.set_camera_pose_fn(None)
                self.set_scene(scene or point2d_scene())
                self.camera_position, self.look_at = PLANAR_CAMERA_POSITION, PLANAR_LOOK_AT
            else:
                self._fk = _FK(model)
                self.robot_view = RobotView(self.server, model)
                self.planning.set_points_fn(self._fk.points)
                cam = model.camera_frame
                self.camera.set_camera_pose_fn((lambda q, f=cam: self._fk.pose(q, f)) if cam else None)
                self.set_scene(scene or paper_workspace())
                self.camera_position, self.look_at = DEFAULT_CAMERA_POSITION, DEFAULT_LOOK_AT
                self.set_q(np.clip(np.zeros(model.nq), model.lower, model.upper))
            for client in self.server.get_clients().values():
                self._on_connect(client)

    def set_scene(self, scene: Scene) -> None:
        """Replace the drawn world by ``scene``."""
        self.scene = scene
        self.scene_view.show(scene, planar=self.planar)

    def set_q(self, q: Any) -> None:
        """Show the robot at joint configuration ``q`` (nq,) rad; the frames and the frustum follow."""
        if self.robot is None or self.robot_view is None or self._fk is None:
            return
        qv = self.robot.validate_q(q, "q", check_limits=False)
        with self.server.atomic():
            self.robot_view.set_q(qv)
            cam = self.robot.camera_frame
            self.scene_view.set_frames(self._fk.pose(qv), self._fk.pose(qv, cam) if cam else None)
            self.camera.show_pose(qv)

    @property
    def q(self) -> np.ndarray | None:
        """The configuration shown, or ``None`` for ``point2d``."""
        return None if self.robot_view is None else self.robot_view.q.copy()

    def tool_pose(self, q: Any) -> np.ndarray:
        """World pose (4, 4) of the tool frame at ``q``."""
        if self._fk is None:
            raise InvalidRequest("the point2d robot has no tool frame", field="robot")
        return self._fk.pose(np.asarray(q, dtype=float))

    def _on_servo_q(self, q: np.ndarray) -> None:
        if self.robot is not None and len(q) == self.robot.nq:
            self.set_q(q)

    # --- paths -----------------------------------------------------------------------------------
    def set_path(self, path: Any, speed: float = 0.5) -> float:
        """Load a joint-space path (k, nq) for playback; returns its duration in seconds.

        Each segment takes the time of its slowest joint at ``speed`` x the joint's velocity limit
        (0.05 s at least); the path is also drawn as ``/path/solution``.
        """
        P = np.atleast_2d(np.asarray(path, dtype=float))
        if len(P) == 0:
            raise InvalidRequest("empty path", field="path")
        if self.robot is not None:
            vmax = np.maximum(self.robot.velocity_limit * speed, 1e-3)
            dt = [max(0.05, float(np.max(np.abs(b - a) / vmax))) for a, b in zip(P[:-1], P[1:], strict=True)]
        else:
            dt = [max(0.05, float(np.linalg.norm(b - a)) / 2.0) for a, b in zip(P[:-1], P[1:], strict=True)]
        self.path, self.times = P, np.concatenate([[0.0], np.cumsum(dt)])
        self.planning.solution(P)
        if self.controls is not None:
            self.controls.path_loaded(float(self.times[-1]))
        return float(self.times[-1])

    def configuration_at(self, t: float) -> np.ndarray | None:
        """The loaded path's configuration at time ``t`` (s), linear between waypoints."""
        if self.path is None or self.times is None:
            return None
        t = float(np.clip(t, 0.0, self.times[-1]))
        i = int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.path) - 1))
        if i >= len(self.path) - 1:
            return self.path[-1].copy()
        s = (t - self.times[i]) / max(self.times[i + 1] - self.times[i], 1e-12)
        return self.path[i] + s * (self.path[i + 1] - self.path[i])

    def show_time(self, t: float) -> None:
        """Show the robot where the loaded path is at time ``t`` (s)."""
        q = self.configuration_at(t)
        if q is not None:
            if self.planar:
                self._show_planar_point(q)
            else:
                self.set_q(q)

    def _show_planar_point(self, p: np.ndarray) -> None:
        if self._planar_point is None:
            self._planar_point = self.server.scene.add_icosphere("/robot/point", radius=0.18, color=(31, 77, 184))
        self._planar_point.position = (float(p[0]), float(p[1]), 0.2)

    # --- clients / life cycle --------------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        client.camera.position = self.camera_position
        client.camera.look_at = self.look_at
        client.camera.up_direction = (0.0, 0.0, 1.0)

    def stop(self) -> None:
        """Stop the drawing threads, the GUI workers and the server; the port is released."""
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
        if self.controls is not None:
            self.controls.close()
        self.planning.close()
        self.camera.close()
        with contextlib.redirect_stdout(sys.stderr):  # viser prints a status line: keep stdout for JSON
            self.server.stop()

    def __enter__(self) -> ServoplanViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_viewer(
    host: str = "127.0.0.1",
    port: int = 8080,
    robot: Any = "hp20d",
    scene: Scene | None = None,
    *,
    gui: bool = True,
    environment_map: bool = True,
    label: str = "servoplan",
    collapse_planner: bool = False,
) -> ServoplanViewer:
    """Start the viewer's web server and draw the default cell.

    Parameters
    ----------
    host
        Address to bind; loopback by default (use ``0.0.0.0`` only on a trusted network).
    port
        TCP port; ``0`` picks a free one. If the port is taken viser tries the next ones (read ``.port``).
    robot, scene, gui, environment_map, collapse_planner
        See ``ServoplanViewer``.
    label
        Title shown in the page.

    Returns
    -------
    ServoplanViewer
        Running; ``.url`` is the page, ``.stop()`` releases the port.
    """
    if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port <= 65535:
        raise InvalidRequest(f"must be an integer in [0, 65535], got {port!r}", field="port")
    with contextlib.redirect_stdout(sys.stderr):  # viser prints its address banner: keep stdout for JSON
        server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    try:
        return ServoplanViewer(server, robot=robot, scene=scene, gui=gui, environment_map=environment_map,
                               collapse_planner=collapse_planner)
    except BaseException:
        server.stop()
        raise
