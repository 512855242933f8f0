"""The robot in the viewer: its URDF drawn by viser's ``ViserUrdf`` under ``/robot``, with live joint state.

Geometry comes from the same URDF the collision checker loads (``RobotModel.urdf_path``); link poses are
kept by the yourdfpy model, so frames such as ``tool0`` and ``camera_optical`` can be read back without
touching Pinocchio (only ``servoplan.robot`` imports it).
"""

from __future__ import annotations

import logging
import threading
from functools import partial
from pathlib import Path

import numpy as np
import viser
import yourdfpy
from viser.extras import ViserUrdf

from servoplan.robot.model import RobotModel

log = logging.getLogger(__name__)

#: scene-tree root of the robot's geometry
ROBOT_NODE = "/robot"


def wxyz_from_matrix(T: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the rotation part of a 3x3 or 4x4 matrix."""
    R = np.asarray(T, dtype=float)[:3, :3]
    return np.asarray(viser.transforms.SO3.from_matrix(R).wxyz, dtype=float)


def _package_handler(package_dirs: list[str], base: Path, fname: str) -> str:
    """Resolve ``package://`` and relative mesh paths against the robot's package dirs."""
    if fname.startswith("package://"):
        rel = fname[len("package://"):]
        for d in package_dirs:
            cand = Path(d) / rel
            if cand.is_file():
                return str(cand)
    return yourdfpy.filename_handler_magic(fname, dir=str(base))


class RobotView:
    """The robot's visual geometry under ``/robot``, driven by ``set_q``.

    Parameters
    ----------
    server
        The viser server to draw into.
    robot
        The loaded robot (its URDF is parsed again by yourdfpy for the visual meshes).
    root
        Scene-tree name of the robot node.
    """

    def __init__(self, server: viser.ViserServer, robot: RobotModel, root: str = ROBOT_NODE) -> None:
        self._server = server
        self.robot = robot
        self._lock = threading.Lock()
        handler = partial(_package_handler, list(robot.package_dirs), robot.urdf_path.parent)
        self.urdf = yourdfpy.URDF.load(
            str(robot.urdf_path), build_scene_graph=True, load_meshes=True, filename_handler=handler
        )
        self._root = server.scene.add_frame(root, show_axes=False)
        self._viser_urdf = ViserUrdf(server, self.urdf, root_node_name=root)
        self._names = list(self.urdf.actuated_joint_names)
        # the URDF's actuated joints by the model's joint order; joints the model locked (e.g. the Panda's
        # fingers) keep their zero position
        index = {n: i for i, n in enumerate(self._names)}
        missing = [n for n in robot.joint_names if n not in index]
        if missing:
            raise ValueError(f"joints {missing} of {robot.name} are not actuated joints of {robot.urdf_path}")
        self._cfg_index = np.array([index[n] for n in robot.joint_names], dtype=int)
        self.q = np.zeros(robot.nq)
        self.set_q(np.clip(np.zeros(robot.nq), robot.lower, robot.upper))

    @property
    def nq(self) -> int:
        """Number of joints."""
        return self.robot.nq

    def set_q(self, q: np.ndarray) -> None:
        """Show the joint configuration ``q`` (nq,), radians."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (self.robot.nq,):
            raise ValueError(f"q must have shape ({self.robot.nq},), got {q.shape}")
        with self._lock:
            self.q = q.copy()
            self._viser_urdf.update_cfg(self._cfg(q))

    def _cfg(self, q: np.ndarray) -> np.ndarray:
        """The URDF's actuated-joint vector (yourdfpy's order) of a model configuration."""
        cfg = np.zeros(len(self._names))
        cfg[self._cfg_index] = q
        return cfg

    def frame_matrix(self, frame: str, q: np.ndarray | None = None) -> np.ndarray:
        """World (base_link) <- ``frame`` 4x4 at ``q`` (default: the shown configuration)."""
        with self._lock:
            if q is not None:
                self.urdf.update_cfg(self._cfg(np.asarray(q, dtype=float)))
            T = np.asarray(self.urdf.get_transform(frame, self.urdf.base_link), dtype=float)
            if q is not None:
                self.urdf.update_cfg(self._cfg(self.q))
        return T

    def remove(self) -> None:
        """Take the robot out of the scene."""
        self._viser_urdf.remove()
        self._root.remove()

