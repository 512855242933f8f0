"""The scene JSON: obstacles, floor, the textured target box, convex polygons (2-D), with their geometry helpers.

Frames are the robot's ``base_link``, metres and radians, ``rpy`` fixed-axis roll-pitch-yaw (URDF convention),
``size`` full edge lengths, a cylinder's axis its local z (docs/contract.md, "Scene").
"""

from __future__ import annotations

import hashlib
import json
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .validation import parse

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False, le=100.0)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]


class Strict(BaseModel):
    """Base of the contract's models: unknown keys are refused, instances are frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def matrix_from_xyz_rpy(xyz: Any, rpy: Any) -> np.ndarray:
    """4x4 homogeneous transform from a translation and fixed-axis roll-pitch-yaw (R = Rz(y) Ry(p) Rx(r))."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    T = np.eye(4)
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = np.asarray(xyz, dtype=float)
    return T


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """Fixed-axis roll-pitch-yaw of a rotation matrix (inverse of ``matrix_from_xyz_rpy``)."""
    R = np.asarray(R, dtype=float)[:3, :3]
    pitch = np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0]))
    if abs(np.cos(pitch)) < 1e-9:  # gimbal lock: put everything in yaw
        return np.array([0.0, pitch, np.arctan2(-R[0, 1], R[1, 1])])
    return np.array([np.arctan2(R[2, 1], R[2, 2]), pitch, np.arctan2(R[1, 0], R[0, 0])])


class Pose(Strict):
    """A pose in the parent frame: translation ``xyz`` (m) and fixed-axis ``rpy`` (rad)."""

    xyz: Vec3
    rpy: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])

    def matrix(self) -> np.ndarray:
        """The 4x4 transform parent <- this frame."""
        return matrix_from_xyz_rpy(self.xyz, self.rpy)

    @classmethod
    def from_matrix(cls, T: np.ndarray) -> Pose:
        """The pose of a 4x4 transform."""
        T = np.asarray(T, dtype=float)
        return cls(xyz=[float(v) for v in T[:3, 3]], rpy=[float(v) for v in rpy_from_matrix(T)])


IDENTITY = Pose(xyz=[0.0, 0.0, 0.0])


class Obstacle(Strict):
    """A fixed obstacle: ``box`` (size), ``sphere`` (radius), ``cylinder`` (radius, length), ``mesh`` (file)."""

    name: Annotated[str, Field(min_length=1, max_length=128)]
    shape: Literal["box", "sphere", "cylinder", "mesh"]
    size: Annotated[list[Positive], Field(min_length=3, max_length=3)] | None = None
    radius: Positive | None = None
    length: Positive | None = None
    mesh: str | None = None
    scale: Annotated[list[Positive], Field(min_length=3, max_length=3)] | None = None
    pose: Pose = IDENTITY

    @model_validator(mode="after")
    def _check_dimensions(self) -> Obstacle:
        need = {"box": ("size",), "sphere": ("radius",), "cylinder": ("radius", "length"), "mesh": ("mesh",)}
        for key in need[self.shape]:
            if getattr(self, key) is None:
                raise ValueError(f"a {self.shape} needs '{key}'")
        allowed = set(need[self.shape]) | ({"scale"} if self.shape == "mesh" else set())
        for key in ("size", "radius", "length", "mesh", "scale"):
            if key not in allowed and getattr(self, key) is not None:
                raise ValueError(f"'{key}' does not apply to a {self.shape}")
        return self

    def vertices(self) -> np.ndarray:
        """Characteristic points in the world frame: box corners, or a bounding box's corners otherwise."""
        if self.shape == "box":
            half = np.asarray(self.size) / 2
        elif self.shape == "sphere":
            half = np.full(3, self.radius)
        elif self.shape == "cylinder":
            half = np.array([self.radius, self.radius, self.length / 2])
        else:
            return self.pose.matrix()[:3, 3][None, :]
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        T = self.pose.matrix()
        return (signs * half) @ T[:3, :3].T + T[:3, 3]


class TargetBox(Strict):
    """The textured box the camera servoes on; ``pose`` is the box centre, its top face carries the image."""

    size: Annotated[list[Positive], Field(min_length=3, max_length=3)]
    pose: Pose

    def top_face_matrix(self) -> np.ndarray:
        """The target frame: centre of the top face, z out of the face, x along the box's x."""
        T = self.pose.matrix().copy()
        T[:3, 3] = T[:3, 3] + T[:3, 2] * (self.size[2] / 2)
        return T

    def top_corners(self) -> np.ndarray:
        """The 4 top-face corners in the world frame, (4, 3), in the order (-x,-y), (+x,-y), (+x,+y), (-x,+y)."""
        hx, hy = self.size[0] / 2, self.size[1] / 2
        local = np.array([[-hx, -hy, 0, 1], [hx, -hy, 0, 1], [hx, hy, 0, 1], [-hx, hy, 0, 1]], dtype=float)
        return (self.top_face_matrix() @ local.T).T[:, :3]

    def as_obstacle(self) -> Obstacle:
        """The box as a collision obstacle named ``target``."""
        return Obstacle(name="target", shape="box", size=list(self.size), pose=self.pose)


class Floor(Strict):
    """A floor half-space below height ``z`` (the robot's base link is allowed to touch it)."""

    z: Finite = 0.0


Polygon = Annotated[list[Annotated[list[Finite], Field(min_length=2, max_length=2)]], Field(min_length=3)]


class Scene(Strict):
    """Obstacles (3-D) or convex polygons (2-D), an optional target box and floor."""

    obstacles: Annotated[list[Obstacle], Field(max_length=10_000)] = Field(default_factory=list)
    target: TargetBox | None = None
    floor: Floor | None = None
    polygons: Annotated[list[Polygon], Field(max_length=10_000)] = Field(default_factory=list)

    @field_validator("obstacles")
    @classmethod
    def _unique_names(cls, obstacles: list[Obstacle]) -> list[Obstacle]:
        seen: set[str] = set()
        for i, ob in enumerate(obstacles):
            if ob.name in seen:
                raise ValueError(f"obstacle {i}: duplicate name '{ob.name}'")
            seen.add(ob.name)
        return obstacles

    @classmethod
    def from_json(cls, data: Any, prefix: str = "scene") -> Scene:
        """Validate a JSON object; errors name the field, e.g. ``scene.obstacles[2].size``."""
        return parse(cls, data, prefix)

    def to_json(self) -> dict[str, Any]:
        """The contract's JSON form (unset optional keys left out)."""
        return self.model_dump(mode="json", exclude_none=True, exclude_defaults=False)

    def collision_obstacles(self) -> list[Obstacle]:
        """Every solid the robot must avoid: the obstacles and the target box."""
        obs = list(self.obstacles)
        if self.target is not None:
            obs.append(self.target.as_obstacle())
        return obs

    def obstacle_vertices(self) -> np.ndarray:
        """All obstacle vertices (K, 3), or polygon vertices (K, 2) in 2-D: the Lazy PRM's vertex seeds."""
        if self.polygons:
            return np.array([v for poly in self.polygons for v in poly], dtype=float)
        pts = [ob.vertices() for ob in self.collision_obstacles()]
        return np.concatenate(pts) if pts else np.zeros((0, 3))

    def digest(self) -> str:
        """A stable hash of the scene's content (roadmap caches are keyed by it)."""
        text = json.dumps(self.to_json(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


