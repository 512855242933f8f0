"""The eye-in-hand camera in the viewer: frustum on the robot with the live image, features and the error plot.

The servo loop reports each control period through ``servoplan.vision.servo.ServoEvents``
(``servo_frame(iteration, error_px, T_world_cam, q, image, corners)``, passed as ``run_servo(request,
events=...)``); ``CameraView`` implements it, plus ``set_desired(desired_px)`` for the reference corners.
Like the planning view it never blocks the caller: ``servo_frame`` stores the newest frame and a drawing
thread pushes it at most ``max_rate_hz`` times a second (the error
history keeps every frame). Nodes: ``/camera/frustum`` (at the camera's optical frame, carrying the image
with the detected corners in green and the reference corners in red) and ``/camera/image`` (the same image
on a larger board beside the cell); the GUI gets the image and a feature-error plot (Fig. 12's upper row).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import viser

from servoplan.contract.errors import InvalidRequest
from servoplan.web.robot_view import wxyz_from_matrix

log = logging.getLogger(__name__)

DETECTED_COLOR = (40, 220, 60)  # RGB
DESIRED_COLOR = (235, 30, 30)


@dataclass(frozen=True)
class CameraViewOptions:
    """The camera drawing.

    Parameters
    ----------
    width, height
        Image size in pixels, each in [16, 8192] (used for the frustum when no image came yet).
    fx, fy
        Focal lengths in pixels, > 0 (the frustum's field of view).
    max_rate_hz
        Most image pushes per second, in (0, 60].
    frustum_scale
        Frustum depth drawn, in metres, in (0, 2].
    board_width
        Width in metres of the ``/camera/image`` board, in (0, 5].
    """

    width: int = 640
    height: int = 480
    fx: float = 600.0
    fy: float = 600.0
    max_rate_hz: float = 8.0
    frustum_scale: float = 0.12
    board_width: float = 0.64

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            if not 16 <= getattr(self, name) <= 8192:
                raise InvalidRequest("must be in [16, 8192] pixels", field=name)
        for name in ("fx", "fy"):
            if not getattr(self, name) > 0:
                raise InvalidRequest("must be > 0 pixels", field=name)
        if not 0 < self.max_rate_hz <= 60:
            raise InvalidRequest("must be in (0, 60]", field="max_rate_hz")
        if not 0 < self.frustum_scale <= 2:
            raise InvalidRequest("must be in (0, 2]", field="frustum_scale")
        if not 0 < self.board_width <= 5:
            raise InvalidRequest("must be in (0, 5]", field="board_width")


def draw_features(
    image_rgb: np.ndarray | None,
    corners_px: np.ndarray | None,
    desired_px: np.ndarray | None,
    size: tuple[int, int] = (640, 480),
) -> np.ndarray:
    """The image (H, W, 3) uint8 with the detected corners (green quad + circles) and the reference corners
    (red quad + crosses) drawn; a grey canvas of ``size`` (width, height) when there is no image."""
    if image_rgb is None:
        img = np.full((size[1], size[0], 3), 60, np.uint8)
    else:
        img = np.ascontiguousarray(np.asarray(image_rgb, dtype=np.uint8)[..., :3]).copy()
    thick = max(1, round(img.shape[1] / 320))
    if desired_px is not None and len(desired_px):
        pts = np.round(np.asarray(desired_px, dtype=float)).astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], True, DESIRED_COLOR, thick, cv2.LINE_AA)
        for p in pts:
            cv2.drawMarker(img, (int(p[0]), int(p[1])), DESIRED_COLOR, cv2.MARKER_CROSS, 8 * thick, thick)
    if corners_px is not None and len(corners_px):
        pts = np.round(np.asarray(corners_px, dtype=float)).astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], True, DETECTED_COLOR, thick, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, (int(p[0]), int(p[1])), 4 * thick, DETECTED_COLOR, thick, cv2.LINE_AA)
    return img


def _board_pose(center: tuple[float, float, float], facing: tuple[float, float, float]) -> tuple[np.ndarray, ...]:
    """Quaternion and position of an upright image board at ``center`` whose front faces ``facing``."""
    z = np.asarray(facing, dtype=float)
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    return wxyz_from_matrix(R), np.asarray(center, dtype=float)


class CameraView:
    """Draws the servo loop's frames (a ``ServoEvents`` implementation).

    Parameters
    ----------
    server
        The viser server to draw into.
    camera_pose
        Maps a joint configuration (nq,) to the camera optical frame's world pose (4, 4); ``None`` when the
        robot has no camera (the frustum is then hidden).
    on_q
        Called (from the drawing thread) with each drawn frame's joint configuration, e.g. to move the robot.
    options
        Drawing options; ``None`` for the defaults.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        camera_pose: Callable[[np.ndarray], np.ndarray] | None,
        on_q: Callable[[np.ndarray], None] | None = None,
        options: CameraViewOptions | None = None,
    ) -> None:
        self._server = server
        self.options = options or CameraViewOptions()
        self._camera_pose = camera_pose
        self._on_q = on_q
        self._cond = threading.Condition()
        self._pending: tuple | None = None
        self._busy = False
        self._closed = False
        self._errors: list[float] = []
        self._desired: np.ndarray | None = None
        self._gui_image: viser.GuiImageHandle | None = None
        self._gui_plot: viser.GuiUplotHandle | None = None
        self.frames_received = 0
        self.frames_drawn = 0
        o = self.options
        self._frustum = server.scene.add_camera_frustum(
            "/camera/frustum", fov=2 * math.atan(o.height / (2 * o.fy)), aspect=o.width / o.height,
            scale=o.frustum_scale, thickness=0.004, color=(20, 20, 20), visible=camera_pose is not None)
        self._board: viser.ImageHandle | None = None
        self._thread = threading.Thread(target=self._run, name="camera-view", daemon=True)
        self._thread.start()

    def set_camera_pose_fn(self, camera_pose: Callable[[np.ndarray], np.ndarray] | None) -> None:
        """Change the configuration -> camera pose map (a new robot)."""
        self._camera_pose = camera_pose
        self._frustum.visible = camera_pose is not None

    def add_gui(self) -> None:
        """Add the image and the feature-error plot to the GUI (call inside the Servo folder)."""
        blank = draw_features(None, None, None, (self.options.width // 2, self.options.height // 2))
        self._gui_image = self._server.gui.add_image(blank, label="camera", format="jpeg")
        self._gui_plot = self._server.gui.add_uplot(
            data=(np.zeros(1), np.zeros(1)),
            series=({"label": "iteration"}, {"label": "error (px)", "stroke": "red", "width": 2}),
            scales={"x": {"time": False, "auto": True}, "y": {"auto": True}},
            title="feature error (px) per iteration", aspect=1.6)

    def show_pose(self, q: np.ndarray) -> None:
        """Put the frustum at the camera pose of configuration ``q`` (when the robot moves without servoing)."""
        if self._camera_pose is None:
            return
        T = self._camera_pose(np.asarray(q, dtype=float))
        self._frustum.wxyz = wxyz_from_matrix(T)
        self._frustum.position = T[:3, 3]

    def reset(self) -> None:
        """Forget the error history (a new servo run)."""
        with self._cond:
            self._errors = []
            self._pending = None

    @property
    def board(self) -> viser.ImageHandle | None:
        """The scene handle of the camera image shown on its board in the 3-D view (``None`` before a frame)."""
        return self._board

    @property
    def frustum(self) -> viser.CameraFrustumHandle:
        """The scene handle of the camera's frustum."""
        return self._frustum

    @property
    def error_plot(self) -> viser.GuiUplotHandle | None:
        """The GUI plot of the feature error per iteration (``None`` before ``add_gui``)."""
        return self._gui_plot

    @property
    def errors(self) -> list[float]:
        """Mean corner error (px, NaN when not measured) of every frame received since ``reset``."""
        with self._cond:
            return list(self._errors)

    # --- ServoEvents (servoplan.vision.servo) ---------------------------------------------------
    def set_desired(self, desired_px: np.ndarray | None) -> None:
        """The reference corners (4, 2) in pixels drawn on every frame (``ServoLoop.desired_px``)."""
        self._desired = None if desired_px is None else np.array(desired_px, dtype=float).reshape(-1, 2)

    def servo_frame(
        self,
        iteration: int,
        error_px: float,
        T_world_cam: np.ndarray,
        q: np.ndarray | None,
        image: np.ndarray | None,
        corners: np.ndarray | None,
    ) -> None:
        """One control period: the mean corner error (px, NaN if not measured), the camera's world pose
        (4, 4), the joints (nq,) or ``None`` (free camera), the image (H, W, 3) BGR or (H, W) grey uint8 or
        ``None``, the detected corners (4, 2) px or ``None``. Returns at once."""
        img = None
        if image is not None and np.asarray(image).size:
            img = np.asarray(image, dtype=np.uint8)
            code = cv2.COLOR_GRAY2RGB if img.ndim == 2 else cv2.COLOR_BGR2RGB
            img = cv2.cvtColor(img if img.ndim == 2 else img[..., :3], code)
        c = None
        if corners is not None and np.asarray(corners).size and np.all(np.isfinite(corners)):
            c = np.array(corners, dtype=float).reshape(-1, 2)
        item = (img, c, self._desired, float(error_px), None if q is None else np.array(q, dtype=float).reshape(-1),
                np.array(T_world_cam, dtype=float), int(iteration))
        with self._cond:
            self.frames_received += 1
            self._errors.append(float(error_px))
            self._pending = item
            self._cond.notify_all()

    def flush(self, timeout: float = 10.0) -> bool:
        """Wait until the newest frame received is drawn; ``False`` on timeout (seconds)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._pending is None and not self._busy, timeout)

    def close(self) -> None:
        """Stop the drawing thread."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(timeout=5.0)

    # --- drawing thread -------------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.options.max_rate_hz
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    self._cond.wait()
                if self._closed:
                    return
                item, self._pending = self._pending, None
                errors = np.asarray(self._errors, dtype=float)
                self._busy = True
            t0 = time.monotonic()
            try:
                self._draw(item, errors)
            except Exception:  # a drawing bug must not stop the servo loop
                log.exception("camera view: drawing failed")
            finally:
                with self._cond:
                    self._busy = False
                    self.frames_drawn += 1
                    self._cond.notify_all()
            time.sleep(max(0.0, period - (time.monotonic() - t0)))

    def _draw(self, item: tuple, errors: np.ndarray) -> None:
        image, corners, desired, _err, q, T, _k = item
        o = self.options
        overlay = draw_features(image, corners, desired, (o.width, o.height))
        h, w = overlay.shape[:2]
        small = cv2.resize(overlay, (w // 2, h // 2), interpolation=cv2.INTER_AREA) if w > 400 else overlay
        if self._on_q is not None and q is not None:
            self._on_q(q)
        with self._server.atomic():
            if T is not None:
                self._frustum.visible = True
                self._frustum.wxyz = wxyz_from_matrix(T)
                self._frustum.position = T[:3, 3]
                self._frustum.image = small
            if self._board is None:
                wxyz, pos = _board_pose((0.35, 1.05, 1.75), (1.0, -1.0, 0.0))
                self._board = self._server.scene.add_image(
                    "/camera/image", small, o.board_width, o.board_width * h / w, format="jpeg",
                    wxyz=wxyz, position=pos, cast_shadow=False, receive_shadow=False)
            else:
                self._board.image = small
        if self._gui_image is not None:
            self._gui_image.image = small
        if self._gui_plot is not None and len(errors):
            self._gui_plot.data = (np.arange(len(errors), dtype=float), errors)
