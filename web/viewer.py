"""The servoplan 3-D viewer: a viser server showing the robot, the scene, the roadmap, paths and the camera.

``start_viewer()`` binds 127.0.0.1 by default and returns a ``ServoplanViewer``. The node tree is fixed:
``/robot`` (the URDF, live joint state), ``/scene/obstacles/<name>``, ``/scene/target``, ``/scene/frames/*``,
``/roadmap`` (edges, vertices, seeds), ``/path`` (candidate, solution), ``/camera/frustum`` and
``/camera/image``; a mounted camera's body is ``/robot/camera_body``. Any arm works: ``hp20d``, ``ur5``,
``panda`` or a URDF (``{"urdf": ...}``), with its camera (``camera_mount``, or the robot's default). Adding
a node under an existing name replaces it; multi-node changes go through ``server.atomic()``. Planner and
servo events (``viewer.planning``, ``viewer.camera``) are its only live inputs besides the GUI
(``web/controls.py``); heavy work runs in background threads so the viewer never blocks a planner.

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
from servoplan.robot.model import RobotModel, camera_robot, load_robot
from servoplan.robot.scene import Scene, paper_workspace
from servoplan.web.camera_view import CameraView
from servoplan.web.planning_view import PlanningView, PlanningViewOptions
from servoplan.web.robot_view import ROBOT_NODE, RobotView, wxyz_from_matrix

log = logging.getLogger(__name__)

#: robots the viewer offers (``point2d`` has no URDF: its roadmap is drawn in a plane)
VIEWER_ROBOTS = ("hp20d", "ur5", "panda", "point2d")

#: default viewpoint (world, metres): the cell from the front right, as in the paper's Fig. 1
DEFAULT_CAMERA_POSITION = (2.7, -2.1, 2.0)
DEFAULT_LOOK_AT = (0.8, 0.0, 0.8)
#: the viewpoint for arms of about a metre's reach (UR5, Panda) in ``arm_cell()``
ARM_CAMERA_POSITION = (1.05, -0.85, 0.8)
ARM_LOOK_AT = (0.3, 0.0, 0.25)
PLANAR_CAMERA_POSITION = (5.0, -2.5, 9.0)
PLANAR_LOOK_AT = (5.0, 4.6, 0.0)
#: colour of a mounted camera's body
CAMERA_BODY_COLOUR = (40, 40, 46)
#: ``reach`` (m) beyond which an arm gets the HP20D's cell and viewpoint (HP20D 2.5, UR5 1.3, Panda 1.4)
LARGE_ARM_REACH = 1.8


def arm_cell() -> Scene:
    """A table cell sized for a UR5 or a Panda: the target box on a table in front of the arm, a post beside it."""
    return Scene.from_json({
        "obstacles": [
            {"name": "table", "shape": "box", "size": [0.4, 0.6, 0.05], "pose": {"xyz": [0.5, 0.0, -0.025]}},
            {"name": "post", "shape": "box", "size": [0.05, 0.05, 0.5], "pose": {"xyz": [0.3, 0.35, 0.25]}},
        ],
        "target": {"size": [0.30, 0.20, 0.12], "pose": {"xyz": [0.5, 0.0, 0.06], "rpy": [0.0, 0.0, 0.3]}},
    })


def reach(robot: RobotModel) -> float:
    """Distance (m) from the base to the tool frame with the arm stretched along its zero configuration (an
    upper bound of the workspace radius: the sum of the joint offsets)."""
    model = robot.model
    return float(sum(np.linalg.norm(model.jointPlacements[j].translation) for j in range(1, model.njoints))
                 + np.linalg.norm(model.frames[robot.frame_id(robot.tool_frame)].placement.translation))


def default_scene(robot: RobotModel | None) -> Scene:
    """The scene a robot is shown in first: ``point2d_scene``, ``paper_workspace`` for the HP20D and arms of its
    size, ``arm_cell`` for smaller arms."""
    if robot is None:
        return point2d_scene()
    return paper_workspace() if reach(robot) > LARGE_ARM_REACH else arm_cell()


def viewer_robot(robot: Any, camera_mount: Any = None) -> RobotModel:
    """The robot with its camera (``camera_robot``); a URDF robot without a camera is shown without one
    (planning works, servo and mission then ask for ``camera_mount``)."""
    try:
        return camera_robot(robot, camera_mount)
    except InvalidRequest as exc:
        if camera_mount is None and exc.field == "camera_mount":
            return load_robot(robot)
        raise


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
        ``"hp20d"``, ``"ur5"``, ``"panda"``, ``"point2d"`` or ``{"urdf": ..., "srdf": ...}``.
    scene
        The world; ``None`` for the robot's ``default_scene``.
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
        camera_mount: Any = None,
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
        #: the robot as requests name it (a name or ``{"urdf": ...}``)
        self.robot_spec: Any = ""
        self.robot_view: RobotView | None = None
        self._camera_body: viser.SceneNodeHandle | None = None
        self._fk: _FK | None = None
        self._planar_point: viser.SceneNodeHandle | None = None
        self.path: np.ndarray | None = None
        self.times: np.ndarray | None = None
        self.set_robot(robot, scene, camera_mount=camera_mount)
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

    @property
    def camera_mount(self) -> dict[str, Any] | None:
        """The shown robot's mounted camera as a request's ``camera_mount`` (``None``: its own or none)."""
        if self.robot is None or self.robot.camera_mount is None:
            return None
        return self.robot.camera_mount.model_dump(mode="json")

    def request_robot(self) -> dict[str, Any]:
        """``{"robot": ..., "camera_mount": ...}`` of the shown robot for plan, servo and mission requests."""
        out: dict[str, Any] = {"robot": self.robot_spec}
        if self.camera_mount is not None:
            out["camera_mount"] = self.camera_mount
        return out

    def set_robot(self, robot: Any, scene: Scene | None = None, camera_mount: Any = None) -> None:
        """Show another robot (and scene; ``None``: the robot's ``default_scene``) with its camera
        (``camera_mount`` or the robot's default); the roadmap and paths are cleared."""
        with self._lock:
            model = None if robot == "point2d" else viewer_robot(robot, camera_mount)
            if self._camera_body is not None:
                self._camera_body.remove()
                self._camera_body = None
            if self.robot_view is not None:
                self.robot_view.remove()
                self.robot_view = None
            if self._planar_point is not None:
                self._planar_point.remove()
                self._planar_point = None
            self.robot = model
            self.robot_name = robot if isinstance(robot, str) else (model.name if model else "point2d")
            self.robot_spec = robot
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
                if model.camera_mount is not None:  # not in the URDF: drawn from the model's body frame
                    self._camera_body = self.server.scene.add_box(
                        ROBOT_NODE + "/camera_body", color=CAMERA_BODY_COLOUR,
                        dimensions=tuple(float(v) for v in model.camera_mount.size))
                self.set_scene(scene or default_scene(model))
                large = reach(model) > LARGE_ARM_REACH
                self.camera_position = DEFAULT_CAMERA_POSITION if large else ARM_CAMERA_POSITION
                self.look_at = DEFAULT_LOOK_AT if large else ARM_LOOK_AT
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
            if self._camera_body is not None and self.robot.camera_frame is not None:
                body = int(self.robot.model.frames[self.robot.frame_id(self.robot.camera_frame)].parentFrame)
                T = self._fk.pose(qv, str(self.robot.model.frames[body].name))
                self._camera_body.position = tuple(float(v) for v in T[:3, 3])
                self._camera_body.wxyz = tuple(float(v) for v in wxyz_from_matrix(T))
            cam = self.robot.camera_frame
            self.scene_view.set_frames(self._fk.pose(qv), self._fk.pose(qv, cam) if cam else None)
            self.camera.show_pose(qv)

    @property
    def q(self) -> np.ndarray | None:
        """The configuration shown, or ``None`` for ``point2d``."""
        return None if self.robot_view is None else self.robot_view.q.copy()

    def frame_pose(self, q: Any, frame: str) -> np.ndarray:
        """World pose (4, 4) of ``frame`` at ``q`` (the viewer's own kinematics, the one the scene is drawn with)."""
        if self._fk is None:
            raise InvalidRequest("the point2d robot has no frames", field="robot")
        return self._fk.pose(np.asarray(q, dtype=float), frame)

    @property
    def camera_body(self) -> Any:
        """The scene handle of the mounted camera's body, or ``None`` without a camera."""
        return self._camera_body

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
    camera_mount: Any = None,
) -> ServoplanViewer:
    """Start the viewer's web server and draw the default cell.

    Parameters
    ----------
    host
        Address to bind; loopback by default (use ``0.0.0.0`` only on a trusted network).
    port
        TCP port; ``0`` picks a free one. If the port is taken viser tries the next ones (read ``.port``).
    robot, scene, gui, environment_map, collapse_planner, camera_mount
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
                               collapse_planner=collapse_planner, camera_mount=camera_mount)
    except BaseException:
        server.stop()
        raise
