"""The scene models (``servoplan.contract.scene``, re-exported here) and the demos' default workspace."""

from __future__ import annotations

from servoplan.contract.scene import (
    IDENTITY,
    Floor,
    Obstacle,
    Polygon,
    Pose,
    Scene,
    TargetBox,
    matrix_from_xyz_rpy,
    rpy_from_matrix,
)

__all__ = ["IDENTITY", "Floor", "Obstacle", "Polygon", "Pose", "Scene", "TargetBox", "matrix_from_xyz_rpy",
           "paper_workspace", "rpy_from_matrix"]


def _cube_wall(prefix: str, origin: tuple[float, float, float], nx: int, nz: int, edge: float) -> list[Obstacle]:
    """A wall of ``nx`` x ``nz`` cubes in the x-z plane, starting at ``origin`` (its lowest -x corner centre)."""
    x0, y0, z0 = origin
    return [
        Obstacle(
            name=f"{prefix}_{i}_{k}",
            shape="box",
            size=[edge, edge, edge],
            pose=Pose(xyz=[x0 + i * edge, y0, z0 + k * edge]),
        )
        for i in range(nx)
        for k in range(nz)
    ]


def paper_workspace() -> Scene:
    """The default scene of every demo: the HP20D's cell as in the paper's Figs. 1, 7 and 12.

    A table in front of the robot carrying the textured target box, and two obstacle stacks built from
    0.2 m cubes between the start side and the table, plus a floor.
    """
    table = Obstacle(name="table", shape="box", size=[0.8, 1.2, 0.05], pose=Pose(xyz=[1.3, 0.0, 0.575]))
    legs = [
        Obstacle(name=f"table_leg_{i}", shape="box", size=[0.05, 0.05, 0.55],
                 pose=Pose(xyz=[1.3 + sx * 0.35, sy * 0.55, 0.275]))
        for i, (sx, sy) in enumerate([(-1, -1), (-1, 1), (1, -1), (1, 1)])
    ]
    stack_a = _cube_wall("stack_a", (0.9, -0.9, 0.1), 2, 4, 0.2)
    stack_b = _cube_wall("stack_b", (0.9, 0.9, 0.1), 2, 3, 0.2)
    target = TargetBox(size=[0.30, 0.20, 0.12], pose=Pose(xyz=[1.3, 0.0, 0.66], rpy=[0.0, 0.0, 0.3]))
    return Scene(obstacles=[table, *legs, *stack_a, *stack_b], target=target, floor=Floor(z=0.0))
