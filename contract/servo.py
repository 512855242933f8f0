"""The servo request (``servoplan servo`` / ``POST /servo``) and its result.

Poses of the free camera and of the reference view are in the **target frame**: the centre of the target box's
top face, z out of the face, x along the box's x. The camera's optical frame has z along the viewing direction,
x right and y down in the image.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from .common import CameraMount, Finite, JointVector, RobotSpec, Seed
from .scene import Pose, Scene, Strict

#: the servo statuses; ``CANCELLED`` when the caller stopped the run
SERVO_STATUSES = ("CONVERGED", "TARGET_LOST", "DIVERGED", "MAX_ITERATIONS", "JOINT_LIMIT", "IN_COLLISION",
                  "INVALID_REQUEST", "CANCELLED")


class CameraPoseSpec(Strict):
    """A camera pose in the target frame."""

    camera_pose: Pose


class DesiredSpec(Strict):
    """The reference view: straight down on the top face's centre from ``height`` m (camera x along the box's
    x), or ``camera_pose`` in the target frame. Exactly one of the two."""

    model_config = {"json_schema_extra": {"oneOf": [
        {"required": ["height"], "properties": {"height": {"type": "number"}},
         "not": {"required": ["camera_pose"], "properties": {"camera_pose": {"type": "object"}}}},
        {"required": ["camera_pose"], "properties": {"camera_pose": {"type": "object"}},
         "not": {"required": ["height"], "properties": {"height": {"type": "number"}}}}]}}

    height: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] | None = Field(
        None, description="camera height above the top face (m)")
    camera_pose: Pose | None = Field(None, description="reference camera pose in the target frame")

    @model_validator(mode="after")
    def _exactly_one(self) -> DesiredSpec:
        if (self.height is None) == (self.camera_pose is None):
            raise ValueError("give exactly one of 'height' or 'camera_pose'")
        return self


class AdaptiveGainSpec(Strict):
    """ViSP's adaptive gain: λ(0) (gain at zero error), λ(∞) (gain at large error), λ'(0) (slope at zero)."""

    adaptive: Annotated[list[Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)]],
                        Field(min_length=3, max_length=3)]


class CameraSpec(Strict):
    """The software camera: pinhole intrinsics (px), control rate, latency and image degradations."""

    width: Annotated[int, Field(ge=16, le=8192)] = Field(640, description="image width (px)")
    height: Annotated[int, Field(ge=16, le=8192)] = Field(480, description="image height (px)")
    fx: Annotated[float, Field(ge=1, le=1e5, allow_inf_nan=False)] = Field(600.0, description="focal length x (px)")
    fy: Annotated[float, Field(ge=1, le=1e5, allow_inf_nan=False)] = Field(600.0, description="focal length y (px)")
    cx: Finite | None = Field(None, description="principal point x (px); default width / 2")
    cy: Finite | None = Field(None, description="principal point y (px); default height / 2")
    rate_hz: Annotated[float, Field(gt=0, le=10000, allow_inf_nan=False)] = Field(
        30.0, description="control rate (Hz): dt = 1 / rate_hz")
    latency_frames: Annotated[int, Field(ge=0, le=100)] = Field(
        1, description="control periods between capture and command")
    noise_sigma: Annotated[float, Field(ge=0, le=50, allow_inf_nan=False)] = Field(
        2.0, description="Gaussian pixel noise (grey levels)")
    blur_sigma: Annotated[float, Field(ge=0, le=5, allow_inf_nan=False)] = Field(0.7, description="blur (px)")
    vignetting: Annotated[float, Field(ge=0, le=0.9, allow_inf_nan=False)] = Field(
        0.25, description="brightness loss at the image corners (fraction)")


class StopSpec(Strict):
    """The stop rule: ``error_px`` (mean corner distance, px; default 0.5) or ``sum_sq_error`` (ViSP's: Σ e² over
    the 8 normalised image coordinates). At most one."""

    error_px: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] | None = None
    sum_sq_error: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _at_most_one(self) -> StopSpec:
        if self.error_px is not None and self.sum_sq_error is not None:
            raise ValueError("give one of 'error_px' or 'sum_sq_error'")
        return self


class ServoSpec(Strict):
    """A visual-servoing run: the arm (or ``"camera"``, a free-flying camera), the scene with its target box, the
    start, the reference view and the controller's settings."""

    model_config = {"json_schema_extra": {"examples": [{
        "robot": "hp20d",
        "scene": {"obstacles": [], "target": {"size": [0.30, 0.20, 0.12],
                                              "pose": {"xyz": [1.1, 0.0, 0.06], "rpy": [0, 0, 0.3]}}},
        "start": [0.1, 0.3, -0.2, 0.0, -1.2, 0.0], "desired": {"height": 0.40}, "features": "truth",
        "max_iterations": 300, "seed": 3}]}}

    robot: RobotSpec = Field(description="hp20d, ur5, panda, {urdf, srdf}, or camera (free-flying)")
    scene: Scene = Field(description="obstacles and the target box (required)")
    start: JointVector | CameraPoseSpec = Field(
        description="joint vector; for robot camera: {camera_pose} in the target frame")
    camera_mount: CameraMount | None = Field(None, description="the camera on the arm (default: the robot's own)")
    desired: DesiredSpec = Field(default_factory=lambda: DesiredSpec(height=0.4), description="the reference view")
    interaction: Literal["current", "desired", "mean"] = Field(
        "mean", description="interaction matrix: at the current, the desired, or their mean")
    gain: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] | AdaptiveGainSpec = Field(
        default_factory=lambda: AdaptiveGainSpec(adaptive=[4.0, 0.4, 30.0]),
        description="constant λ (1/s) or {adaptive: [λ(0), λ(∞), λ'(0)]}")
    camera: CameraSpec = Field(default_factory=CameraSpec)
    features: Literal["sift", "track", "truth"] = Field(
        "sift", description="SIFT matching, SIFT then tracking, or ground-truth corners")
    depth: Literal["homography", "decomposition", "truth"] = Field(
        "homography", description="corner depths: Z*·(Ĝm*)₃, Malis-Vargas decomposition, or ground truth")
    reference: Literal["image", "truth"] = Field(
        "truth", description="desired features projected exactly from the reference view (truth), or measured "
        "in its rendered image (image)")
    stop: StopSpec = Field(default_factory=lambda: StopSpec(error_px=0.5))
    max_iterations: Annotated[int, Field(ge=1, le=1_000_000)] = Field(1500, description="velocity commands at most")
    seed: Seed = Field(0, description="seed of the image noise and feature detection")


class PoseError(Strict):
    """The camera's distance to the reference view."""

    translation_m: Finite | None
    rotation_deg: Finite | None


class ServoResultModel(Strict):
    """The outcome of a servo run."""

    model_config = {"extra": "forbid", "frozen": True}

    status: Literal[SERVO_STATUSES] = Field(description="CONVERGED or why not")  # type: ignore[valid-type]
    message: str = ""
    iterations: int = Field(0, ge=0, description="velocity commands applied before the stop rule held")
    final_error_px: Finite | None = Field(None, description="mean corner distance at the end (px)")
    pose_error: PoseError | None = None
    final: list[Finite] = Field(default_factory=list, description="final joints (arm) or [x, y, z, r, p, y]")
    time_s: Finite | None = Field(None, description="wall-clock time of the run (s)")
    trajectory: dict | None = Field(None, description="summary of the run (counts, final and peak values)")
    field: str | None = Field(None, description="for INVALID_REQUEST: the offending field")
