"""VAMP (Kavraki Lab, Apache-2.0) as a peer of ``servoplan bench mbm --peer vamp``, imported lazily.

VAMP is optional: :func:`load_vamp` returns the module or ``None`` with the sentence the bench prints and records
when it skipped VAMP. Nothing else in servoplan imports it.

The converter (:func:`vamp_shapes`) is plain NumPy over the contract's ``Scene``, so it is tested without VAMP:

- frames: a problem is written in the robot's ``base_link``; VAMP's compiled UR5 stands on its URDF's
  ``offset_link`` (0.9144 m above the scene origin, turned 1.57 rad about z, see ``bench/data/mbm/README.md``), so
  every UR5 obstacle is moved by that transform (``BASE_IN_VAMP``); the Panda's frames are the same;
- shapes as VAMP's own MBM loader (``vamp.problem_dict_to_vamp``) passes them: boxes as cuboids (centre, Euler XYZ
  = URDF roll-pitch-yaw, half extents), spheres as spheres, cylinders as capsules (VAMP has no cylinder test),
  except in the ``box`` scenario where VAMP bounds a cylinder by the cuboid of half extents ``(r, r, length/2)``;
  meshes have no VAMP equivalent and are reported as skipped;
- the UR5 ``pedestal`` (MBM's stand, which VAMP's problems leave out) is left out by default
  (``include_pedestal=False``), as VAMP's own benchmark does; the exact re-check of VAMP's paths keeps it.

:func:`run_vamp` plans one problem with VAMP's RRTConnect (its defaults:
``vamp.configure_robot_and_planner_with_kwargs(robot, "rrtc")``, Halton sampler reset per problem), simplifies
the path with VAMP's ``simplify``, and returns its times (VAMP's own nanosecond counters) and the simplified path.
The bench re-checks that path with servoplan's exact mesh checker.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from servoplan.contract.scene import Obstacle, Scene, matrix_from_xyz_rpy, rpy_from_matrix

#: robots VAMP's wheel is built for (module names in ``vamp``) that MBM covers
VAMP_ROBOTS = ("ur5", "panda")
#: ``base_link`` in VAMP's world frame, per robot (the UR5's ``offset_link``: 0.9144 m up, 1.57 rad about z)
BASE_IN_VAMP: dict[str, np.ndarray] = {
    "ur5": matrix_from_xyz_rpy([0.0, 0.0, 0.9144], [0.0, 0.0, 1.57]),
    "panda": np.eye(4),
}
#: the UR5 stand added to every UR5 problem here (VAMP's problems have none)
PEDESTAL = "pedestal"
SKIP_HINT = ("install a VAMP wheel (`pip install vamp-planner`, or a prebuilt wheel) into the same environment "
             "to add its row")


def load_vamp() -> tuple[Any | None, str]:
    """``(vamp, "")`` when ``import vamp`` works, else ``(None, why)``: the sentence the bench prints and records."""
    try:
        vamp = importlib.import_module("vamp")
    except ImportError as exc:  # ModuleNotFoundError, or a wheel built for another machine
        return None, f"VAMP skipped: `import vamp` failed ({exc}); {SKIP_HINT}."
    missing = [r for r in VAMP_ROBOTS if not hasattr(vamp, r)]
    if missing:
        return None, f"VAMP skipped: this vamp has no robot module {', '.join(missing)}; {SKIP_HINT}."
    return vamp, ""


@dataclass(frozen=True)
class VampShape:
    """One obstacle as VAMP takes it, in VAMP's world frame.

    ``kind``: ``sphere`` (``center``, ``radius``), ``cuboid`` (``center``, ``euler_xyz``, ``half_extents``) or
    ``capsule`` (``center``, ``euler_xyz``, ``radius``, ``length``: the segment of that length along the local z
    axis, swept by the radius).
    """

    kind: Literal["sphere", "cuboid", "capsule"]
    name: str
    center: tuple[float, float, float]
    euler_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    half_extents: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    length: float = 0.0

    def matrix(self) -> np.ndarray:
        """The 4x4 pose of the shape in VAMP's world frame."""
        return matrix_from_xyz_rpy(self.center, self.euler_xyz)


@dataclass
class VampScene:
    """A scene converted for VAMP: the shapes, and the obstacles left out with the reason (``name -> why``)."""

    shapes: list[VampShape] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)


def _vec(v: Any) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float).reshape(3)
    return float(a[0]), float(a[1]), float(a[2])


def vamp_shapes(scene: Scene, robot: str, scenario: str = "", include_pedestal: bool = False) -> VampScene:
    """``scene`` (in ``base_link``) as VAMP shapes in VAMP's world frame for ``robot`` (see the module doc)."""
    if robot not in BASE_IN_VAMP:
        raise ValueError(f"robot must be one of {', '.join(BASE_IN_VAMP)}, not {robot!r}")
    base = BASE_IN_VAMP[robot]
    out = VampScene()
    obstacles: list[Obstacle] = list(scene.collision_obstacles())
    for ob in obstacles:
        if ob.name == PEDESTAL and robot == "ur5" and not include_pedestal:
            out.skipped[ob.name] = "the UR5 stand: not part of VAMP's MBM problems"
            continue
        T = base @ ob.pose.matrix()
        center, euler = _vec(T[:3, 3]), _vec(rpy_from_matrix(T[:3, :3]))
        if ob.shape == "box":
            assert ob.size is not None
            out.shapes.append(VampShape("cuboid", ob.name, center, euler, _vec(np.asarray(ob.size) / 2)))
        elif ob.shape == "sphere":
            assert ob.radius is not None
            out.shapes.append(VampShape("sphere", ob.name, center, radius=float(ob.radius)))
        elif ob.shape == "cylinder":
            assert ob.radius is not None and ob.length is not None
            r, length = float(ob.radius), float(ob.length)
            if scenario == "box":  # VAMP's MBM loader: a cuboid around the cylinder (its top-down grasp)
                out.shapes.append(VampShape("cuboid", ob.name, center, euler, (r, r, length / 2)))
            else:
                out.shapes.append(VampShape("capsule", ob.name, center, euler, radius=r, length=length))
        else:
            out.skipped[ob.name] = f"a {ob.shape}: VAMP takes spheres, cuboids, capsules and point clouds"
    return out


def vamp_environment(vamp: Any, shapes: list[VampShape]) -> Any:
    """A ``vamp.Environment`` holding ``shapes``."""
    env = vamp.Environment()
    for s in shapes:
        if s.kind == "sphere":
            obj = vamp.Sphere(list(s.center), s.radius)
            obj.name = s.name
            env.add_sphere(obj)
        elif s.kind == "cuboid":
            obj = vamp.Cuboid(list(s.center), list(s.euler_xyz), list(s.half_extents))
            obj.name = s.name
            env.add_cuboid(obj)
        else:
            obj = vamp.Cylinder(list(s.center), list(s.euler_xyz), s.radius, s.length)
            obj.name = s.name
            env.add_capsule(obj)
    return env


class VampRunner:
    """VAMP's RRTConnect with its defaults, one robot module, reused over problems (set-up is not timed)."""

    def __init__(self, vamp: Any, robot: str) -> None:
        self.vamp = vamp
        self.robot = robot
        (self.module, self.planner, self.plan_settings,
         self.simplify_settings) = vamp.configure_robot_and_planner_with_kwargs(robot, "rrtc")
        self.sampler = self.module.halton()

    def run(self, scene: Scene, scenario: str, start: Any, goal: Any) -> dict[str, Any]:
        """Plan ``start`` -> ``goal`` in ``scene`` (``base_link`` frame): status, times (s), path, iterations.

        ``status`` is ``SUCCESS``, ``FAILED`` (no path within VAMP's iteration budget), ``INVALID_START`` or
        ``INVALID_GOAL`` (the configuration collides under VAMP's sphere model in this environment).
        """
        conv = vamp_shapes(scene, self.robot, scenario)
        env = vamp_environment(self.vamp, conv.shapes)
        s = [float(v) for v in start]
        g = [float(v) for v in goal]
        row: dict[str, Any] = {"status": "FAILED", "solved": False, "plan_s": math.nan, "simplify_s": math.nan,
                               "time_s": math.nan, "iterations": 0, "path": None,
                               "skipped_obstacles": ";".join(sorted(conv.skipped))}
        if not self.module.validate(s, env):
            row["status"] = "INVALID_START"
            return row
        if not self.module.validate(g, env):
            row["status"] = "INVALID_GOAL"
            return row
        self.sampler.reset()
        res = self.planner(s, g, env, self.plan_settings, self.sampler)
        row["plan_s"] = res.nanoseconds * 1e-9
        row["iterations"] = int(res.iterations)
        if not res.solved:
            row["time_s"] = row["plan_s"]
            return row
        simple = self.module.simplify(res.path, env, self.simplify_settings, self.sampler)
        row["simplify_s"] = simple.nanoseconds * 1e-9
        row["time_s"] = row["plan_s"] + row["simplify_s"]
        path = np.asarray(simple.path.numpy(), dtype=float)
        if path.ndim != 2 or path.shape[0] < 2:  # a single waypoint: the start already is the goal
            path = np.vstack([s, g])
        row.update(status="SUCCESS", solved=True, path=path)
        return row
