"""RobotModel: a Pinocchio kinematic model, its collision geometry, limits and named frames.

Robots by name: ``hp20d`` (ours, shipped as package data), ``ur5`` (example-robot-data wheel), or any
URDF (+ SRDF) by path: ``{"urdf": "...", "srdf": "..."}``; relative paths resolve against ``base_dir``
(the problem file's folder), mesh paths against the URDF's folder.
"""

from __future__ import annotations

import contextlib
import os
import sys
import sysconfig
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import coal
import numpy as np
import pinocchio as pin

from servoplan.contract.errors import InvalidRequest, InvalidRobot
from servoplan.robot.validation import as_vector

#: robots that load by name (``point2d`` is planar and handled by ``servoplan.robot.checking.planar``)
NAMED_ROBOTS = ("hp20d", "ur5", "panda")
#: the Panda's finger joints are locked at this opening (m) so that the arm has MoveIt's 7-joint ``panda_arm``
PANDA_FINGERS = 0.0


@dataclass(eq=False)
class RobotModel:
    """A loaded arm. ``model``/``collision_model`` are Pinocchio objects; limits are in radians (rad/s)."""

    name: str
    model: pin.Model
    collision_model: pin.GeometryModel
    urdf_path: Path
    srdf_path: Path | None
    package_dirs: list[str]
    tool_frame: str
    camera_frame: str | None = None
    disabled_pairs: list[tuple[str, str]] = field(default_factory=list)

    @property
    def nq(self) -> int:
        """Number of joints (configuration dimension)."""
        return int(self.model.nq)

    @property
    def has_mesh_geometry(self) -> bool:
        """Whether some collision geometry is a mesh (then ``FastCollisionChecker`` is worth its set-up)."""
        return any(isinstance(g.geometry, coal.BVHModelBase) for g in self.collision_model.geometryObjects)

    @property
    def joint_names(self) -> list[str]:
        """Actuated joint names in configuration order."""
        return [str(n) for n in list(self.model.names)[1:]]

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits (rad), shape (nq,)."""
        return np.asarray(self.model.lowerPositionLimit, dtype=float).copy()

    @property
    def upper(self) -> np.ndarray:
        """Upper joint limits (rad), shape (nq,)."""
        return np.asarray(self.model.upperPositionLimit, dtype=float).copy()

    @property
    def velocity_limit(self) -> np.ndarray:
        """Joint speed limits (rad/s), shape (nq,)."""
        return np.asarray(self.model.velocityLimit, dtype=float).copy()

    @property
    def link_names(self) -> list[str]:
        """Names of the bodies that carry collision geometry."""
        names: list[str] = []
        for g in self.collision_model.geometryObjects:
            link = self.model.frames[g.parentFrame].name
            if link not in names:
                names.append(link)
        return names

    def frame_id(self, frame: str) -> int:
        """Pinocchio id of a frame, or ``InvalidRequest`` naming it."""
        if not self.model.existFrame(frame):
            raise InvalidRequest(f"unknown frame '{frame}' of robot {self.name}", field="link")
        return int(self.model.getFrameId(frame))

    def validate_q(self, q: Any, field: str = "q", check_limits: bool = True) -> np.ndarray:
        """``q`` as a float vector of the right length inside the limits, else ``InvalidRequest``."""
        arr = as_vector(q, self.nq, field)
        if check_limits:
            tol = 1e-9
            bad = np.nonzero((arr < self.lower - tol) | (arr > self.upper + tol))[0]
            if bad.size:
                i = int(bad[0])
                raise InvalidRequest(
                    f"joint {i} ({self.joint_names[i]}) = {arr[i]:.6g} is outside "
                    f"[{self.lower[i]:.6g}, {self.upper[i]:.6g}]",
                    field=f"{field}[{i}]",
                )
        return arr

    def random_configurations(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` configurations uniform within the joint limits, shape (n, nq)."""
        return rng.uniform(self.lower, self.upper, size=(n, self.nq))

    def urdf_text(self) -> str:
        """The URDF this model was built from."""
        return self.urdf_path.read_text()


def _models_dir() -> Path:
    return Path(str(resources.files("servoplan.robot.models")))


def example_robot_data_dir() -> Path:
    """The folder of example-robot-data's model files (the wheel ships no Python module)."""
    candidates = [Path(sysconfig.get_paths()["purelib"]), Path(sysconfig.get_paths()["platlib"])]
    candidates += [Path(p) for p in sys.path if p.endswith("site-packages")]
    for base in candidates:
        share = base / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if share.is_dir():
            return share
    raise InvalidRobot("example-robot-data is not installed (pip install example-robot-data)", field="robot")


def hp20d_paths() -> tuple[Path, Path]:
    """URDF and SRDF of the HP20D shipped as package data."""
    d = _models_dir()
    return d / "hp20d.urdf", d / "hp20d.srdf"


def ur5_paths() -> tuple[Path, Path, Path]:
    """URDF, SRDF and package dir of example-robot-data's UR5."""
    share = example_robot_data_dir()
    root = share / "ur_description"
    return root / "urdf" / "ur5_robot.urdf", root / "srdf" / "ur5.srdf", share.parent.parent


def panda_paths() -> tuple[Path, Path, Path]:
    """URDF (the all-primitive ``panda_collision.urdf``), SRDF and package dir of example-robot-data's Panda."""
    share = example_robot_data_dir()
    root = share / "panda_description"
    return root / "urdf" / "panda_collision.urdf", root / "srdf" / "panda.srdf", share.parent.parent


@contextlib.contextmanager
def _quiet_stderr():
    """urdfdom prints parse warnings straight to fd 2; keep them off the user's terminal."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    saved = os.dup(fd)
    with open(os.devnull, "w") as devnull:
        os.dup2(devnull.fileno(), fd)
        try:
            yield
        finally:
            os.dup2(saved, fd)
            os.close(saved)


def parse_srdf_disabled_pairs(srdf: Path) -> list[tuple[str, str]]:
    """``disable_collisions`` pairs of an SRDF file, as (link1, link2)."""
    try:
        root = ET.parse(srdf).getroot()
    except (ET.ParseError, OSError) as exc:
        raise InvalidRobot(f"cannot read SRDF {srdf}: {exc}", field="robot.srdf") from None
    return [(e.get("link1", ""), e.get("link2", "")) for e in root.iter("disable_collisions")]


def _guess_tool_frame(model: pin.Model) -> str:
    for name in ("tool0", "ee_link", "panda_hand_tcp", "panda_hand", "panda_link8", "flange"):
        if model.existFrame(name):
            return name
    return str(model.frames[len(model.frames) - 1].name)


def build_robot(
    name: str,
    urdf: Path,
    srdf: Path | None,
    package_dirs: list[str],
    camera_frame: str | None = None,
    lock_joints: dict[str, float] | None = None,
) -> RobotModel:
    """Load a URDF's kinematics and collision geometry, then drop the SRDF's disabled pairs.

    ``lock_joints`` (joint name -> position) removes those joints from the configuration (e.g. grippers).
    """
    if not urdf.is_file():
        raise InvalidRobot(f"URDF not found: {urdf}", field="robot.urdf")
    if srdf is not None and not srdf.is_file():
        raise InvalidRobot(f"SRDF not found: {srdf}", field="robot.srdf")
    try:
        ET.parse(urdf)
    except ET.ParseError as exc:
        raise InvalidRobot(f"malformed URDF {urdf}: {exc}", field="robot.urdf") from None
    try:
        with _quiet_stderr():
            model = pin.buildModelFromUrdf(str(urdf))
            geom = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.COLLISION, package_dirs=package_dirs)
    except (RuntimeError, ValueError) as exc:
        raise InvalidRobot(f"cannot load URDF {urdf}: {exc}", field="robot.urdf") from None
    if lock_joints:
        q_ref = pin.neutral(model)
        ids = []
        for jname, value in lock_joints.items():
            if not model.existJointName(jname):
                raise InvalidRobot(f"cannot lock unknown joint '{jname}'", field="robot.urdf")
            jid = model.getJointId(jname)
            q_ref[model.joints[jid].idx_q] = value
            ids.append(jid)
        model, geom = pin.buildReducedModel(model, geom, ids, q_ref)
    if model.nq == 0:
        raise InvalidRobot(f"URDF {urdf} has no movable joint", field="robot.urdf")
    if any(j.nq != 1 for j in list(model.joints)[1:]):
        raise InvalidRobot("only revolute/prismatic joints are supported", field="robot.urdf")
    geom = merge_capsules(geom)
    geom.addAllCollisionPairs()
    disabled: list[tuple[str, str]] = []
    if srdf is not None:
        disabled = parse_srdf_disabled_pairs(srdf)
        with _quiet_stderr():
            pin.removeCollisionPairs(model, geom, str(srdf))
    # pairs inside one body can never change: drop them regardless of the SRDF
    _remove_same_link_pairs(model, geom)
    return RobotModel(
        name=name,
        model=model,
        collision_model=geom,
        urdf_path=urdf,
        srdf_path=srdf,
        package_dirs=package_dirs,
        tool_frame=_guess_tool_frame(model),
        camera_frame=camera_frame if camera_frame and model.existFrame(camera_frame) else None,
        disabled_pairs=disabled,
    )


def merge_capsules(geom: pin.GeometryModel, tol: float = 1e-6) -> pin.GeometryModel:
    """Replace every cylinder + two end spheres of the same radius on one body by one ``coal.Capsule``.

    URDF has no capsule tag, so capsules are written as a cylinder (length L, radius r) plus spheres of
    radius r at its two end centres; their union is exactly a capsule, which coal checks faster. Returns a
    new GeometryModel without collision pairs (geometry order otherwise kept).
    """
    objs = list(geom.geometryObjects)
    drop: set[int] = set()
    replace: dict[int, pin.GeometryObject] = {}
    for i, g in enumerate(objs):
        if not isinstance(g.geometry, coal.Cylinder):
            continue
        r, half = float(g.geometry.radius), float(g.geometry.halfLength)
        axis = g.placement.rotation[:, 2]
        ends = [g.placement.translation + sgn * half * axis for sgn in (1.0, -1.0)]
        found: list[int] = []
        for end in ends:
            for j, s in enumerate(objs):
                if (
                    j not in drop
                    and j not in found
                    and isinstance(s.geometry, coal.Sphere)
                    and s.parentJoint == g.parentJoint
                    and s.parentFrame == g.parentFrame
                    and abs(float(s.geometry.radius) - r) < tol
                    and np.linalg.norm(s.placement.translation - end) < tol
                ):
                    found.append(j)
                    break
        if len(found) == 2:
            drop.update(found)
            replace[i] = pin.GeometryObject(
                g.name, g.parentJoint, g.parentFrame, g.placement, coal.Capsule(r, 2.0 * half)
            )
    if not replace:
        return geom
    out = pin.GeometryModel()
    for i, g in enumerate(objs):
        if i in drop:
            continue
        out.addGeometryObject(replace.get(i, g))
    return out


def _remove_same_link_pairs(model: pin.Model, geom: pin.GeometryModel) -> None:
    objs = geom.geometryObjects
    keep = [
        p
        for p in geom.collisionPairs
        if objs[p.first].parentJoint != objs[p.second].parentJoint
    ]
    if len(keep) != len(geom.collisionPairs):
        geom.removeAllCollisionPairs()
        for p in keep:
            geom.addCollisionPair(p)


@lru_cache(maxsize=16)
def _load_cached(key: tuple[str, str, str | None]) -> RobotModel:
    kind, urdf, srdf = key
    if kind == "hp20d":
        u, s = hp20d_paths()
        return build_robot("hp20d", u, s if s.is_file() else None, [str(u.parent)], camera_frame="camera_optical")
    if kind == "ur5":
        u, s, pkg = ur5_paths()
        return build_robot("ur5", u, s, [str(pkg)])
    if kind == "panda":
        u, s, pkg = panda_paths()
        fingers = {"panda_finger_joint1": PANDA_FINGERS, "panda_finger_joint2": PANDA_FINGERS}
        return build_robot("panda", u, s, [str(pkg)], lock_joints=fingers)
    u = Path(urdf)
    return build_robot(u.stem, u, Path(srdf) if srdf else None, [str(u.parent)])


def load_robot(spec: Any, base_dir: str | Path | None = None) -> RobotModel:
    """A robot by name (``"hp20d"``, ``"ur5"``) or by files (``{"urdf": ..., "srdf": ...}``).

    Loaded models are cached by their file paths; treat the returned model as read-only.
    """
    if isinstance(spec, str):
        if spec in NAMED_ROBOTS:
            return _load_cached((spec, "", None))
        raise InvalidRobot(f"unknown robot '{spec}' (known: {', '.join(NAMED_ROBOTS)}, point2d)", field="robot")
    if isinstance(spec, dict):
        extra = set(spec) - {"urdf", "srdf"}
        if extra:
            raise InvalidRequest(f"unknown key '{sorted(extra)[0]}'", field="robot")
        if not isinstance(spec.get("urdf"), str) or not spec["urdf"]:
            raise InvalidRequest("needs a 'urdf' path", field="robot.urdf")
        base = Path(base_dir) if base_dir is not None else Path.cwd()
        urdf = (base / spec["urdf"]).resolve()
        srdf_val = spec.get("srdf")
        if srdf_val is not None and not isinstance(srdf_val, str):
            raise InvalidRequest("must be a path", field="robot.srdf")
        srdf = str((base / srdf_val).resolve()) if srdf_val else None
        return _load_cached(("path", str(urdf), srdf))
    raise InvalidRequest("expected a robot name or {'urdf': ..., 'srdf': ...}", field="robot")
