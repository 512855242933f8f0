"""``default_checker``: the one place an arm's collision checker is chosen.

Every checker it returns has the exact checker's interface and verdicts (``CollisionChecker``); they differ in
speed. The default, ``auto``, is the fastest measured one per robot kind (``docs/benchmarks.md``, collision checker):
the staged mesh checker (``mesh.FastCollisionChecker``) for a robot with mesh geometry, the plain coal checker
(``exact.CollisionChecker``) otherwise. ``spheres`` is the sphere stage in front of coal
(``spheres.SphereCollisionChecker``): opt-in, because it is not yet faster than the default on every robot: in batches
it measured 1.5-2x the exact checker on the HP20D and the MBM UR5 box scene, less where most configurations stay
undecided (``docs/benchmarks/spheres.md``); a mesh robot's first cover fit takes seconds to a minute (then cached on
disk). ``exact`` is the reference. Choose per call
(``kind``) or for the process with the environment variable ``SERVOPLAN_CHECKER`` (``auto``, ``spheres``, ``exact``
or ``mesh``). A robot the sphere kernel cannot model (a joint that is not a 1-dof revolute or prismatic one) gets the
exact checker when ``spheres`` is asked.
"""

from __future__ import annotations

import os
from pathlib import Path

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions
from servoplan.robot.model import RobotModel
from servoplan.robot.scene import Scene

#: the checker kinds ``default_checker`` builds
CHECKER_KINDS = ("auto", "spheres", "exact", "mesh")
#: the environment variable that picks the kind for the process
CHECKER_ENV = "SERVOPLAN_CHECKER"


def checker_kind(kind: str | None = None) -> str:
    """``kind``, else ``$SERVOPLAN_CHECKER``, else ``auto``; ``InvalidRequest`` (field ``checker``) when unknown."""
    name = kind if kind is not None else os.environ.get(CHECKER_ENV, "").strip() or "auto"
    if name not in CHECKER_KINDS:
        where = "checker" if kind is not None else CHECKER_ENV
        raise InvalidRequest(f"must be one of {', '.join(CHECKER_KINDS)}, got {name!r}", field=where)
    return name


def default_checker(robot: RobotModel, scene: Scene, options: CollisionOptions | None = None, *,
                    base_dir: str | Path | None = None, kind: str | None = None) -> CollisionChecker:
    """The collision checker of ``robot`` in ``scene`` (see the module docstring for the kinds).

    Parameters
    ----------
    robot, scene, options, base_dir
        As ``CollisionChecker``.
    kind : str, optional
        ``auto`` (default), ``spheres``, ``exact`` or ``mesh``; default ``$SERVOPLAN_CHECKER``.
    """
    name = checker_kind(kind)
    if name == "auto":
        name = "mesh" if robot.has_mesh_geometry else "exact"
    if name == "exact":
        return CollisionChecker(robot, scene, options, base_dir=base_dir)
    if name == "mesh":
        from servoplan.robot.checking.mesh import FastCollisionChecker

        return FastCollisionChecker(robot, scene, options, base_dir=base_dir)
    from servoplan.robot.checking.spheres import Kinematics, SphereCollisionChecker

    try:
        Kinematics.of(robot.model)
    except InvalidRequest:
        return CollisionChecker(robot, scene, options, base_dir=base_dir)
    return SphereCollisionChecker(robot, scene, options, base_dir=base_dir)


__all__ = ["CHECKER_ENV", "CHECKER_KINDS", "checker_kind", "default_checker"]
