"""The servo loop: request validation, closed-loop convergence (free camera, HP20D), lost target, cancel."""

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.scene import matrix_from_xyz_rpy
from servoplan.vision.camera import Intrinsics, SoftwareCamera
from servoplan.vision.features import TargetDetector
from servoplan.vision.homography import DecompositionDepth
from servoplan.vision.servo import (
    CANCELLED,
    CONVERGED,
    TARGET_LOST,
    ServoOptions,
    ServoRequest,
    build_loop,
    measure_reference,
    run_servo,
)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _camera_body(**over):
    body = json.loads((EXAMPLES / "servo_camera.json").read_text())
    body.update(over)
    return body


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        ({"interaction": "sideways"}, "interaction"),
        ({"camera": {"fx": -5}}, "camera.fx"),
        ({"camera": {"rate_hz": 0}}, "camera.rate_hz"),
        ({"features": "orb"}, "features"),
        ({"gain": {"adaptive": [4.0, 0.4]}}, "gain"),
        ({"stop": {"error_px": float("nan")}}, "stop.error_px"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"colour": "red"}, "colour"),
        ({"start": {"camera_pose": {"xyz": [0, 0]}}}, "start.camera_pose.xyz"),
        ({"start": [0, 0, 0, 0, 0, 0]}, "start"),
        ({"desired": {"height": 0.4, "camera_pose": {"xyz": [0, 0, 1]}}}, "desired"),
        ({"scene": {"obstacles": []}}, "scene.target"),
        ({"scene": {"target": {"size": [0.2, 0.2], "pose": {"xyz": [0, 0, 0]}}}}, "scene.target.size"),
    ],
)
def test_bad_servo_json_names_the_field(patch, field):
    body = _camera_body(**patch)
    with pytest.raises(InvalidRequest) as exc:
        ServoRequest.from_json(body)
    assert exc.value.field is not None and exc.value.field.startswith(field), exc.value


def test_bad_arm_start_names_the_field():
    body = json.loads((EXAMPLES / "servo_hp20d.json").read_text())
    for start, field in (([0.0] * 5, "start"), ([0, 0, 0, 0, 0, 99.0], "start[5]"), ([0, "x", 0, 0, 0, 0], "start[1]")):
        with pytest.raises(InvalidRequest) as exc:
            ServoRequest.from_json({**body, "start": start})
        assert exc.value.field == field
    with pytest.raises(InvalidRequest) as exc:  # the target out of view at the start
        build_loop(ServoRequest.from_json({**body, "start": [0, 0, 0, 0, 0, 0]}))
    assert exc.value.field == "start"
    with pytest.raises(InvalidRequest) as exc:
        ServoOptions(latency_frames=-1)
    assert exc.value.field == "latency_frames"


def test_examples_parse():
    for name in ("servo_camera.json", "servo_hp20d.json", "servo_hp20d_decomposition.json"):
        req = ServoRequest.from_json(json.loads((EXAMPLES / name).read_text()))
        assert req.max_iterations > 0 and req.intrinsics.width == 640


def test_free_camera_truth_converges_and_reports_the_contract():
    res = run_servo(_camera_body(features="truth"))
    out = res.to_json()
    assert out["status"] == CONVERGED
    assert set(out) >= {"status", "iterations", "final_error_px", "pose_error", "final", "time_s"}
    assert out["final_error_px"] < 0.5
    assert out["pose_error"]["translation_m"] < 2e-3 and out["pose_error"]["rotation_deg"] < 0.2
    assert 10 < out["iterations"] < 300 and len(out["final"]) == 6
    assert res.final[2] == pytest.approx(0.40, abs=2e-3)  # 0.40 m above the face, in the target frame
    assert len(res.log.v_cam) == out["iterations"] and len(res.log.error_px) == out["iterations"] + 1
    json.dumps(out)


def test_free_camera_sift_tracking_and_homography_depth():
    res = run_servo(_camera_body(features="track", max_iterations=300))
    assert res.status == CONVERGED
    assert res.summary["sift_frames"] >= 1 and res.summary["tracked_frames"] > res.summary["sift_frames"]
    assert res.summary["depth_error_max_rel"] < 0.03
    assert res.pose_error[0] < 2e-3 and res.pose_error[1] < 0.2


def test_hp20d_with_sift_tracking_converges():
    body = json.loads((EXAMPLES / "servo_hp20d.json").read_text())
    res = run_servo({**body, "features": "track", "max_iterations": 400})
    assert res.status == CONVERGED, res.message
    assert res.pose_error[0] < 2e-3 and res.pose_error[1] < 0.2
    assert len(res.final) == 6 and len(res.log.qd) == res.iterations
    assert res.summary["depth_error_max_rel"] < 0.03
    qd = np.asarray(res.log.qd)
    assert np.max(np.abs(qd[-1])) < 0.05 * np.max(np.abs(qd))  # velocities tend to zero


def test_lost_target_is_a_status_not_a_crash():
    # L desired with a 150 deg roll drives the camera forward until corners leave the image (Chaumette 1998)
    body = _camera_body(features="truth", interaction="desired", gain=0.5,
                        start={"camera_pose": {"xyz": [0, 0, 0.45], "rpy": [np.pi, 0, 2.6]}})
    res = run_servo(body)
    assert res.status == TARGET_LOST and "left the image" in res.message
    # SIFT on a target whose texture the detector does not know: lost after a few frames
    loop = build_loop(ServoRequest.from_json(_camera_body(features="sift", max_iterations=20)))
    loop.camera.texture = np.full_like(loop.camera.texture, 128)
    res = loop.run()
    assert res.status == TARGET_LOST and res.iterations == loop.options.lost_frames - 1
    assert res.to_json()["final_error_px"] is None


def test_should_stop_cancels_and_events_are_called():
    calls = []

    class Events:
        def servo_frame(self, iteration, error_px, T_world_cam, q, image, corners):
            calls.append((iteration, error_px, T_world_cam.shape, image is not None))

    res = run_servo(_camera_body(features="truth"), events=Events(), should_stop=lambda: len(calls) >= 5)
    assert res.status == CANCELLED and len(calls) == 5
    assert calls[0][2] == (4, 4) and calls[0][3]


def test_request_is_not_mutated():
    body = _camera_body(features="truth")
    before = copy.deepcopy(body)
    run_servo(body)
    assert body == before


UR5_SCENE = {
    "obstacles": [{"name": "table", "shape": "box", "size": [0.6, 0.8, 0.05], "pose": {"xyz": [0.45, 0.0, -0.025]}}],
    "target": {"size": [0.30, 0.20, 0.12], "pose": {"xyz": [0.45, 0.0, 0.06], "rpy": [0, 0, 0.3]}},
}
#: a camera beside the flange, rolled a quarter turn: not the UR5's default mount
UR5_SIDE_MOUNT = {"parent": "tool0", "xyz": [0.06, 0.0, 0.05], "rpy": [0.0, 0.0, 1.5708], "size": [0.05, 0.04, 0.07]}


def _ur5_start(mount):
    """A collision-free configuration whose camera sees the target 10 cm above, shifted and turned from the
    reference view (IK on the mounted camera frame, seeded)."""
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.kinematics import ik, view_pose
    from servoplan.robot.model import camera_robot
    from servoplan.robot.scene import Scene, matrix_from_xyz_rpy

    robot = camera_robot("ur5", mount)
    scene = Scene.from_json(UR5_SCENE)
    T = view_pose(scene.target, 0.5) @ matrix_from_xyz_rpy([0.03, -0.02, 0.0], [0.04, -0.03, 0.12])
    res = ik(robot, T, robot.camera_frame, rng=np.random.default_rng(0),
             is_valid=CollisionChecker(robot, scene).is_valid)
    assert res.success
    return [float(v) for v in res.q]


def test_ur5_with_a_camera_mount_converges():
    body = {"robot": "ur5", "camera_mount": UR5_SIDE_MOUNT, "scene": UR5_SCENE, "start": _ur5_start(UR5_SIDE_MOUNT),
            "desired": {"height": 0.40}, "features": "track", "max_iterations": 500, "seed": 1}
    req = ServoRequest.from_json(body)
    assert req.robot.camera_mount.parent == "tool0" and req.robot.camera_frame == "camera_optical"
    res = run_servo(req)
    assert res.status == CONVERGED, res.message
    assert res.final_error_px < 1.0
    assert res.pose_error[0] < 5e-3
    # the mounted optical frame, not the flange, reached the reference view
    from servoplan.robot.kinematics import fk

    T = fk(req.robot, np.asarray(res.final), "camera_optical")
    assert np.linalg.norm(T[:3, 3] - req.T_world_desired[:3, 3]) < 5e-3


def test_urdf_robot_without_camera_mount_names_the_field():
    from servoplan.robot.model import ur5_paths

    urdf, srdf, _ = ur5_paths()
    body = {"robot": {"urdf": str(urdf), "srdf": str(srdf)}, "scene": UR5_SCENE, "start": [0.0] * 6}
    with pytest.raises(InvalidRequest) as exc:
        ServoRequest.from_json(body)
    assert exc.value.field == "camera_mount"
    with pytest.raises(InvalidRequest) as exc:
        ServoRequest.from_json({**body, "camera_mount": {"parent": "flange", "xyz": [0, 0, 0]}})
    assert exc.value.field == "camera_mount.parent"
    with pytest.raises(InvalidRequest) as exc:
        ServoRequest.from_json({**_camera_body(), "camera_mount": UR5_SIDE_MOUNT})
    assert exc.value.field == "camera_mount"


# ------------------------------------------------------------------------------------ depth and reference modes


@pytest.fixture(scope="module")
def reference_view():
    """The camera example's scene, its SIFT detector and the reference view straight down from 0.4 m."""
    req = ServoRequest.from_json(_camera_body())
    cam = SoftwareCamera(Intrinsics(), req.scene)
    det = TargetDetector(cam.texture.astype(np.uint8), cam.texture_corners)
    return cam, det, req.T_world_desired


def test_reference_measured_from_its_image_is_close_to_the_truth(reference_view):
    cam, det, T_des = reference_view
    truth = measure_reference(cam, T_des, "truth")
    assert truth.error_px == 0.0
    for seed in range(3):
        ref = measure_reference(cam, T_des, "image", det, np.random.default_rng(seed))
        assert ref.source == "image"
        assert np.max(np.linalg.norm(ref.px - truth.px, axis=1)) < 0.5
        np.testing.assert_allclose(ref.Z, truth.Z, rtol=2e-3)
        assert float(ref.n @ truth.n) > np.cos(np.radians(0.5))
    with pytest.raises(InvalidRequest) as exc:  # a view that does not see the target
        measure_reference(cam, T_des @ matrix_from_xyz_rpy([0.0, 0.0, 0.0], [0.0, 1.2, 0.0]), "image", det)
    assert exc.value.field == "desired"


def test_decomposition_depth_matches_truth_on_rendered_views(reference_view):
    """SIFT on real renders at random poses around the reference (noise on): the decomposition depth of each
    corner is within 3 % of the true depth (reference from its image)."""
    cam, det, T_des = reference_view
    rng = np.random.default_rng(11)
    ref = measure_reference(cam, T_des, "image", det, rng)
    K = cam.intrinsics.K
    worst, poses = 0.0, 0
    while poses < 4:
        T = T_des @ matrix_from_xyz_rpy(rng.uniform([-0.08, -0.08, -0.12], [0.08, 0.08, 0.15]),
                                        rng.uniform([-0.25, -0.25, -1.0], [0.25, 0.25, 1.0]))
        frame = cam.render(T, rng)
        if not frame.corners_visible:
            continue
        d = det.detect(frame.image)
        assert d.ok, d.message
        G = np.linalg.inv(K) @ d.H @ np.linalg.inv(ref.H) @ K
        plane = DecompositionDepth(ref.xy, ref.Z, n_prior=ref.n)
        Z = plane.depths(G, cam.intrinsics.normalized_from_pixels(d.corners))
        assert Z is not None and plane.last.observable
        worst = max(worst, float(np.max(np.abs(Z / frame.depths - 1.0))))
        poses += 1
    assert worst < 0.03


def test_decomposition_depth_servo_converges_from_a_seeded_start():
    res = run_servo(_camera_body(features="track", depth="decomposition", reference="image", max_iterations=300))
    assert res.status == CONVERGED, res.message
    s = res.summary
    assert s["depth"] == "decomposition" and s["reference"] == "image"
    assert s["initial_error_px"] > 100
    assert s["depth_error_max_rel"] < 0.03
    assert 0 < s["reference_error_px"] < 0.5
    assert res.pose_error[0] < 3e-3 and res.pose_error[1] < 0.3
