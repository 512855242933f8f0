"""The software camera: projection, ground-truth corners, rendering, clipping, seeded noise."""


import cv2
import numpy as np
import pytest

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.scene import Obstacle, Pose, Scene, TargetBox, matrix_from_xyz_rpy, paper_workspace
from servoplan.vision.camera import Intrinsics, RenderOptions, SoftwareCamera


def _view(target: TargetBox, height: float, delta=None) -> np.ndarray:
    T = target.top_face_matrix() @ np.diag([1.0, -1.0, -1.0, 1.0])
    T[:3, 3] = target.top_face_matrix()[:3, 3] + height * target.top_face_matrix()[:3, 2]
    return T if delta is None else T @ delta


def test_intrinsics_validate_and_project():
    intr = Intrinsics(640, 480, 600, 610)
    assert intr.cx == pytest.approx(319.5) and intr.cy == pytest.approx(239.5)
    px = intr.project(np.array([[0.1, -0.05, 1.0]]))
    assert px[0] == pytest.approx([319.5 + 60.0, 239.5 - 30.5])
    assert intr.normalized_from_pixels(px)[0] == pytest.approx([0.1, -0.05])
    with pytest.raises(InvalidRequest) as exc:
        Intrinsics(width=0)
    assert exc.value.field == "camera.width"
    with pytest.raises(InvalidRequest) as exc:
        RenderOptions(noise_sigma=-1.0)
    assert exc.value.field == "camera.noise_sigma"


def test_ground_truth_corners_match_an_independent_projection():
    scene = paper_workspace()
    cam = SoftwareCamera(Intrinsics(), scene)
    T = _view(scene.target, 0.45, matrix_from_xyz_rpy([0.02, -0.01, 0.0], [0.05, -0.04, 0.3]))
    px, Z, visible, _ = cam.ground_truth(T)
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    Tcw = np.linalg.inv(T)
    for corner, p, z in zip(scene.target.top_corners(), px, Z, strict=True):
        X = Tcw[:3, :3] @ corner + Tcw[:3, 3]
        uvw = K @ X
        assert np.linalg.norm(uvw[:2] / uvw[2] - p) < 0.5
        assert z == pytest.approx(X[2])
    assert visible


def test_rendered_face_lies_on_the_ground_truth_corners():
    """A white top face on a black world: the bright region is the projected quad (area, centroid, corners)."""
    target = TargetBox(size=[0.3, 0.2, 0.1], pose=Pose(xyz=[0.0, 0.0, 0.05], rpy=[0, 0, 0.2]))
    opts = RenderOptions(ambient=1.0, specular=0.0, vignetting=0.0, blur_sigma=0.0, noise_sigma=0.0)
    cam = SoftwareCamera(Intrinsics(), Scene(target=target), texture=np.full((40, 60, 3), 255, np.uint8),
                         options=opts)
    T = _view(target, 0.5, matrix_from_xyz_rpy([0.01, 0.02, 0.0], [0.08, -0.05, 0.4]))
    frame = cam.render(T)
    img = frame.image[:, :, 0].astype(float)
    img[img < 200] = 0  # drop the side faces and background, keep the lit top face
    mask = (img > 0).astype(np.uint8)
    ref = np.zeros_like(mask)
    cv2.fillPoly(ref, [np.round(frame.corners_px * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
    inter, union = np.logical_and(mask, ref).sum(), np.logical_or(mask, ref).sum()
    assert inter / union > 0.99
    m = cv2.moments(mask, binaryImage=True)
    centroid = np.array([m["m10"], m["m01"]]) / m["m00"]
    c = frame.corners_px
    x, y = c[:, 0], c[:, 1]
    a = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    cx = np.sum((x + np.roll(x, -1)) * (x * np.roll(y, -1) - np.roll(x, -1) * y)) / (6 * a)
    cy = np.sum((y + np.roll(y, -1)) * (x * np.roll(y, -1) - np.roll(x, -1) * y)) / (6 * a)
    assert np.linalg.norm(centroid - [cx, cy]) < 0.5
    # each ground-truth corner has the bright region right next to it (within half a pixel + raster)
    pts = np.argwhere(mask > 0)[:, ::-1]
    for p in c:
        assert np.min(np.linalg.norm(pts - p, axis=1)) < 1.0


def test_texture_is_drawn_on_the_top_face_in_the_right_orientation():
    """The reference image's corners land on the matching ground-truth corners (SIFT-free pixel check)."""
    tex = np.zeros((40, 60, 3), np.uint8)
    tex[:20, :30] = 255  # texture top-left quadrant white -> near texture corner (0, 0) = TargetBox corner 4 (-x,+y)
    target = TargetBox(size=[0.3, 0.2, 0.1], pose=Pose(xyz=[0.0, 0.0, 0.05]))
    opts = RenderOptions(ambient=1.0, specular=0.0, vignetting=0.0, blur_sigma=0.0, noise_sigma=0.0)
    cam = SoftwareCamera(Intrinsics(), Scene(target=target), texture=tex, options=opts)
    frame = cam.render(_view(target, 0.5))
    c = frame.corners_px
    inner = c + 0.15 * (c.mean(axis=0) - c)
    vals = [frame.image[int(round(p[1])), int(round(p[0])), 0] for p in inner]
    assert vals[3] > 200 and max(vals[:3]) < 50


def test_near_plane_clipping():
    scene = paper_workspace()
    cam = SoftwareCamera(Intrinsics(), scene)
    # the camera just above the table, looking along it: most of the table is behind or beside the camera
    T_table = scene.obstacles[0].pose.matrix()
    T = np.eye(4)
    T[:3, :3] = matrix_from_xyz_rpy([0, 0, 0], [-np.pi / 2 - 0.3, 0, -np.pi / 2])[:3, :3]
    T[:3, 3] = T_table[:3, 3] + [-0.35, 0.1, 0.04]
    frame = cam.render(T, np.random.default_rng(0))
    assert frame.image.shape == (480, 640, 3) and frame.image.dtype == np.uint8
    assert frame.image.std() > 5  # something besides the background was drawn
    # inside a box: every face is clipped or culled; still no failure
    T2 = scene.obstacles[0].pose.matrix()
    inside = cam.render(T2)
    assert inside.image.shape == (480, 640, 3) and inside.depth.shape == (480, 640)
    assert np.all(inside.depth[inside.depth > 0] >= cam.options.near - 1e-6)  # nothing nearer than the near plane


def test_noise_is_seeded():
    scene = Scene(target=TargetBox(size=[0.3, 0.2, 0.1], pose=Pose(xyz=[0, 0, 0.05])),
                  obstacles=[Obstacle(name="b", shape="box", size=[0.1, 0.1, 0.1], pose=Pose(xyz=[0.3, 0, 0.05]))])
    cam = SoftwareCamera(Intrinsics(), scene)
    T = _view(scene.target, 0.5)
    a = cam.render(T, np.random.default_rng(3)).image
    b = cam.render(T, np.random.default_rng(3)).image
    c = cam.render(T, np.random.default_rng(4)).image
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.array_equal(cam.render(T).image, cam.render(T).image)


def _write_hexagon(path, radius: float) -> str:
    """An open hexagonal plate in z = 0 as an OBJ file (6 triangles around the centre)."""
    import math

    ring = [(radius * math.cos(k * math.pi / 3), radius * math.sin(k * math.pi / 3)) for k in range(6)]
    lines = ["v 0 0 0"] + [f"v {x} {y} 0" for x, y in ring]
    lines += [f"f 1 {k + 2} {(k + 1) % 6 + 2}" for k in range(6)]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_a_mesh_plate_is_drawn_as_its_triangles_in_the_image_and_the_depth(tmp_path):
    """A hexagonal plate hanging over the target covers exactly its projected hexagon, at its depth."""
    target = TargetBox(size=[0.3, 0.2, 0.1], pose=Pose(xyz=[0.0, 0.0, 0.05]))
    height, lift, radius = 0.5, 0.2, 0.03
    plate = Obstacle(name="plate", shape="mesh", mesh=_write_hexagon(tmp_path / "hex.obj", 1.0),
                     scale=[radius, radius, 1.0], pose=Pose(xyz=[0.05, 0.02, 0.1 + lift]))
    opts = RenderOptions(ambient=1.0, specular=0.0, vignetting=0.0, blur_sigma=0.0, noise_sigma=0.0)
    white = np.full((40, 60, 3), 255, np.uint8)
    bare = SoftwareCamera(Intrinsics(), Scene(target=target), texture=white, options=opts)
    cam = SoftwareCamera(Intrinsics(), Scene(obstacles=[plate], target=target), texture=white, options=opts)
    T = _view(target, height)
    frame, before = cam.render(T), bare.render(T)
    # the hexagon's projection, computed here with the intrinsics
    angles = np.arange(6) * np.pi / 3
    ring = np.column_stack([0.05 + radius * np.cos(angles), 0.02 + radius * np.sin(angles),
                            np.full(6, 0.1 + lift)])
    P = (ring - T[:3, 3]) @ T[:3, :3]
    px = Intrinsics().project(P)
    ref = np.zeros(frame.image.shape[:2], np.uint8)
    cv2.fillPoly(ref, [np.round(px * 16).astype(np.int32)], 1, cv2.LINE_8, shift=4)
    changed = np.any(frame.image != before.image, axis=2)
    inter, union = np.logical_and(changed, ref).sum(), np.logical_or(changed, ref).sum()
    assert ref.sum() > 2000 and inter / union > 0.98
    # the plate is flat and level: its depth is height - lift over the whole hexagon
    inside = cv2.erode(ref, np.ones((3, 3), np.uint8)).astype(bool)
    np.testing.assert_allclose(frame.depth[inside], height - lift, atol=1e-4)
    np.testing.assert_allclose(before.depth[inside], height, atol=1e-4)  # the top face behind it
    assert frame.depth[0, 0] == 0.0  # nothing there
    # shaded like the other shapes: one lit grey, not the white face
    assert 0 < frame.image[inside].mean() < 250
