"""SIFT + RANSAC corners and the tracking mode on rendered images."""

import numpy as np
import pytest

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.scene import matrix_from_xyz_rpy, paper_workspace
from servoplan.vision.camera import Intrinsics, SoftwareCamera
from servoplan.vision.features import DEGENERATE, LOST, OK, FeatureOptions, TargetDetector, TargetTracker


@pytest.fixture(scope="module")
def setup():
    scene = paper_workspace()
    cam = SoftwareCamera(Intrinsics(), scene)
    det = TargetDetector(cam.texture.astype(np.uint8), cam.texture_corners)
    T = scene.target.top_face_matrix() @ np.diag([1.0, -1.0, -1.0, 1.0])
    T[:3, 3] = scene.target.top_face_matrix()[:3, 3] + 0.45 * scene.target.top_face_matrix()[:3, 2]
    return cam, det, T


def test_sift_corners_within_half_a_pixel(setup):
    cam, det, T = setup
    frame = cam.render(T @ matrix_from_xyz_rpy([0.02, -0.01, 0.0], [0.06, 0.04, 0.5]), np.random.default_rng(0))
    d = det.detect(frame.image)
    assert d.status == OK and d.mode == "sift"
    assert len(d.ref_points) >= 50
    assert np.mean(np.linalg.norm(d.corners - frame.corners_px, axis=1)) < 0.5
    assert np.max(np.linalg.norm(d.corners - frame.corners_px, axis=1)) < 1.0


def test_lost_and_degenerate_are_statuses(setup):
    cam, det, T = setup
    blank = np.full((480, 640, 3), 90, np.uint8)
    d = det.detect(blank)
    assert d.status == LOST and not d.ok and np.all(np.isnan(d.corners))
    status, corners, msg = det.homography_check(np.zeros((3, 3)))
    assert status == DEGENERATE and msg
    flip = np.diag([1.0, 1.0, -1.0])  # maps the corners behind the camera
    assert det.homography_check(flip)[0] == DEGENERATE
    # looking away from the target: lost, not a crash
    away = T @ matrix_from_xyz_rpy([0, 0, 0], [1.2, 0, 0])
    assert det.detect(cam.render(away, np.random.default_rng(1)).image).status == LOST


def test_tracker_follows_and_redetects(setup):
    cam, det, T = setup
    tr = TargetTracker(det, FeatureOptions(redetect_every=4))
    modes, errs = [], []
    for k in range(7):
        f = cam.render(T @ matrix_from_xyz_rpy([0.002 * k, 0, 0.004 * k], [0, 0, 0.01 * k]), np.random.default_rng(k))
        d = tr.update(f.image)
        assert d.ok
        modes.append(d.mode)
        errs.append(np.mean(np.linalg.norm(d.corners - f.corners_px, axis=1)))
    assert modes[0] == "sift" and modes[1] == "track" and "sift" in modes[2:]
    assert max(errs) < 1.0
    # the target vanishes: the tracker falls back to SIFT and reports LOST
    assert tr.update(np.full((480, 640, 3), 90, np.uint8)).status == LOST


def test_options_validate():
    with pytest.raises(InvalidRequest) as exc:
        FeatureOptions(ratio=2.0)
    assert exc.value.field == "features.ratio"
    with pytest.raises(InvalidRequest):
        FeatureOptions(min_inliers=2)
