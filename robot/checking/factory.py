"""``default_checker``: the one place an arm's collision checker is chosen.

Every checker it returns has the exact checker's interface and verdicts (``CollisionChecker``); they differ in
speed. The default, ``auto``, is the sphere stage in front of coal (``spheres.SphereCollisionChecker``) for every
robot the sphere kernel can model (1-dof revolute and prismatic joints): in batches it measured 2.6-3.9x the exact
checker, and the planners' roadmaps, motions and certifications are batches (``docs/benchmarks.md``, collision
checker). A robot the kernel cannot model gets the staged mesh checker (``mesh.FastCollisionChecker``) when it has
mesh geometry, the plain coal checker (``exact.CollisionChecker``) otherwise. A mesh robot's first cover fit
takes seconds (then it is cached on disk, ``$SERVOPLAN_CACHE_DIR``), and what the stage derives from the robot
alone is kept per process, so another scene of the same robot builds its checker in milliseconds.
``spheres``, ``mesh`` and ``exact`` ask for one kind (``exact`` is the reference; ``spheres`` falls back like
``auto``); ``coal`` is the choice without the sphere stage (``mesh`` for a mesh robot, else ``exact``). Choose per
call (``kind``) or for the process with the environment variable ``SERVOPLAN_CHECKER``.

A process that answers one query (the CLI's ``plan``, ``check`` and ``ik``) takes ``one_query_kind()``: ``coal``
unless ``SERVOPLAN_CHECKER`` says otherwise, because loading the compiled kernel and deriving the robot's part
(~1 s, once per process) costs more than one query saves.
"""

from __future__ import annotations

import os
from pathlib import Path

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions
from servoplan.robot.model import RobotModel
from servoplan.robot.scene import Scene

#: the checker kinds ``default_checker`` builds
CHECKER_KINDS = ("auto", "spheres", "coal", "exact", "mesh")
#: the environment variable that picks the kind for the process
CHECKER_ENV = "SERVOPLAN_CHECKER"


def checker_kind(kind: str | None = None) -> str:
    """``kind``, else ``$SERVOPLAN_CHECKER``, else ``auto``; ``InvalidRequest`` (field ``checker``) when unknown."""
    name = kind if kind is not None else os.environ.get(CHECKER_ENV, "").strip() or "auto"
    if name not in CHECKER_KINDS:
        where = "checker" if kind is not None else CHECKER_ENV
        raise InvalidRequest(f"must be one of {', '.join(CHECKER_KINDS)}, got {name!r}", field=where)
    return name


def one_query_kind() -> str:
    """The kind for a process that answers one query: ``$SERVOPLAN_CHECKER`` if set, else ``coal``."""
    return checker_kind(os.environ.get(CHECKER_ENV, "").strip() or "coal")


def default_checker(robot: RobotModel, scene: Scene, options: CollisionOptions | None = None, *,
                    base_dir: str | Path | None = None, kind: str | None = None) -> CollisionChecker:
    """The collision checker of ``robot`` in ``scene`` (see the module docstring for the kinds).

    Parameters
    ----------
    robot, scene, options, base_dir
        As ``CollisionChecker``.
    kind : str, optional
        ``auto`` (default: the sphere stage where the kernel models the robot), ``spheres``, ``coal``, ``exact``
        or ``mesh``; default ``$SERVOPLAN_CHECKER``.
    """
    name = checker_kind(kind)
    if name in ("auto", "spheres"):
        from servoplan.robot.checking.spheres import Kinematics, SphereCollisionChecker

        try:
            Kinematics.of(robot.model)
        except InvalidRequest:
            name = "mesh" if robot.has_mesh_geometry else "exact"
        else:
            return SphereCollisionChecker(robot, scene, options, base_dir=base_dir)
    if name == "coal":
        name = "mesh" if robot.has_mesh_geometry else "exact"
    if name == "mesh":
        from servoplan.robot.checking.mesh import FastCollisionChecker

        return FastCollisionChecker(robot, scene, options, base_dir=base_dir)
    return CollisionChecker(robot, scene, options, base_dir=base_dir)


__all__ = ["CHECKER_ENV", "CHECKER_KINDS", "checker_kind", "default_checker", "one_query_kind"]
