"""Line of sight to the target's top face: exact segment tests, occlusion, image margin, self-occlusion."""

from __future__ import annotations

import numpy as np
import pytest

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Obstacle, Pose, Scene, TargetBox, matrix_from_xyz_rpy, paper_workspace
from servoplan.robot.visibility import (
    ImageSpec,
    VisibilityOptions,
    check_view,
    image_margin,
    project_points,
    robot_occluders,
    segments_hit_box,
    segments_hit_cylinder,
    segments_hit_sphere,
)


def _down_view(target: TargetBox, height: float) -> np.ndarray:
    """Camera optical frame straight above the top face's centre, z down, x along the box's x."""
    F = target.top_face_matrix()
    T = F.copy()
    T[:3, 3] = F[:3, 3] + F[:3, 2] * height
    T[:3, :3] = F[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    return T


def _sdf_box(P, T, size):
    p = np.abs((P - T[:3, 3]) @ T[:3, :3]) - np.asarray(size) / 2
    return np.linalg.norm(np.maximum(p, 0), axis=-1) + np.minimum(p.max(axis=-1), 0)


def _sdf_cylinder(P, T, r, length):
    p = (P - T[:3, 3]) @ T[:3, :3]
    d = np.stack([np.hypot(p[..., 0], p[..., 1]) - r, np.abs(p[..., 2]) - length / 2], axis=-1)
    return np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(axis=-1), 0)


def _sdf_sphere(P, c, r):
    return np.linalg.norm(P - c, axis=-1) - r


@pytest.mark.parametrize("shape", ["box", "sphere", "cylinder"])
def test_segment_tests_agree_with_dense_sampling(shape):
    rng = np.random.default_rng(11)
    n = 400
    P0 = rng.uniform(-1.0, 1.0, (n, 3))
    P1 = rng.uniform(-1.0, 1.0, (n, 3))
    P1[:20] = P0[:20] + rng.normal(0, 1e-3, (20, 3))  # near-degenerate segments too
    T = matrix_from_xyz_rpy([0.1, -0.05, 0.02], [0.4, -0.3, 0.9])
    t = np.linspace(0, 1, 4001)[None, :, None]
    samples = P0[:, None, :] + t * (P1 - P0)[:, None, :]
    if shape == "box":
        size = [0.6, 0.3, 0.4]
        hit = segments_hit_box(P0, P1, T, size)
        sdf = _sdf_box(samples, T, size).min(axis=1)
    elif shape == "sphere":
        hit = segments_hit_sphere(P0, P1, T[:3, 3], 0.35)
        sdf = _sdf_sphere(samples, T[:3, 3], 0.35).min(axis=1)
    else:
        hit = segments_hit_cylinder(P0, P1, T, 0.2, 0.7)
        sdf = _sdf_cylinder(samples, T, 0.2, 0.7).min(axis=1)
    clear = np.abs(sdf) > 2e-3  # away from tangency, sampling is a reliable oracle
    assert clear.sum() > 300
    np.testing.assert_array_equal(hit[clear], sdf[clear] < 0)
    assert 0.05 < hit.mean() < 0.95  # both outcomes exercised


def test_axis_parallel_and_inside_segments():
    T = np.eye(4)
    # parallel to an axis, inside the slab of that axis
    assert segments_hit_box([[0.0, 0.0, -2.0]], [[0.0, 0.0, 2.0]], T, [1, 1, 1])[0]
    assert not segments_hit_box([[0.6, 0.0, -2.0]], [[0.6, 0.0, 2.0]], T, [1, 1, 1])[0]
    # entirely inside
    assert segments_hit_box([[0.1, 0.1, 0.1]], [[0.2, 0.2, 0.2]], T, [1, 1, 1])[0]
    # along a cylinder's axis, inside / outside the radius, and stopping short of its cap
    assert segments_hit_cylinder([[0.0, 0.0, -2.0]], [[0.0, 0.0, 2.0]], T, 0.1, 1.0)[0]
    assert not segments_hit_cylinder([[0.2, 0.0, -2.0]], [[0.2, 0.0, 2.0]], T, 0.1, 1.0)[0]
    assert not segments_hit_cylinder([[0.0, 0.0, 2.0]], [[0.0, 0.0, 0.6]], T, 0.1, 1.0)[0]
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        segments_hit_box([[0.0, 0.0]], [[1.0, 0.0]], T, [1, 1, 1])


def test_free_straight_down_view_is_visible_and_centred():
    scene = paper_workspace()
    T = _down_view(scene.target, 0.5)
    rep = check_view(T, scene)
    assert rep.visible, rep.reason
    assert rep.reason == ""
    # centred view: the corners are symmetric about the principal point
    np.testing.assert_allclose(rep.pixels.mean(axis=0), [319.5, 239.5], atol=1e-6)
    np.testing.assert_allclose(rep.depths, 0.5, atol=1e-9)
    assert rep.view_angle_deg == pytest.approx(0.0, abs=1e-6)


def test_line_of_sight_rejects_an_occluded_view():
    scene = paper_workspace()
    T = _down_view(scene.target, 0.5)
    corner = scene.target.top_corners()[2]
    # a small cube half-way along the segment camera -> corner 2
    mid = (T[:3, 3] + corner) / 2
    blocker = Obstacle(name="blocker", shape="box", size=[0.04, 0.04, 0.04], pose=Pose(xyz=list(mid)))
    occluded = scene.model_copy(update={"obstacles": [*scene.obstacles, blocker]})
    rep = check_view(T, occluded)
    assert not rep.visible
    assert rep.reason == "occluded"
    assert rep.occluders == ["blocker"]
    assert rep.blocked.tolist() == [False, False, True, False, False]
    # the same cube moved 25 cm sideways no longer blocks anything
    off = blocker.model_copy(update={"pose": Pose(xyz=list(mid + np.array([0.0, 0.0, 0.0]) + T[:3, 0] * 0.25))})
    assert check_view(T, scene.model_copy(update={"obstacles": [*scene.obstacles, off]})).visible


def test_centre_ray_catches_an_occluder_over_the_middle_of_the_face():
    scene = paper_workspace()
    T = _down_view(scene.target, 0.5)
    F = scene.target.top_face_matrix()
    ball = Obstacle(name="ball", shape="sphere", radius=0.03, pose=Pose(xyz=list(F[:3, 3] + F[:3, 2] * 0.25)))
    blocked = scene.model_copy(update={"obstacles": [*scene.obstacles, ball]})
    assert check_view(T, blocked).reason == "occluded"
    assert check_view(T, blocked, options=VisibilityOptions(check_centre=False)).visible


def test_cylinder_and_floor_occlude():
    target = TargetBox(size=[0.3, 0.2, 0.1], pose=Pose(xyz=[1.0, 0.0, 0.05]))
    T = _down_view(target, 0.6)
    post = Obstacle(name="post", shape="cylinder", radius=0.02, length=2.0,
                    pose=Pose(xyz=[1.0, 0.0, 0.6], rpy=[np.pi / 2, 0.0, 0.0]))  # a bar along y over the face
    rep = check_view(T, Scene(obstacles=[post], target=target))
    assert rep.reason == "occluded" and rep.occluders == ["post"]


def test_image_margin_and_view_direction():
    scene = paper_workspace()
    cam = ImageSpec(width=640, height=480, fx=600, fy=600)
    # too close: the 0.30 m face fills more than the image
    assert check_view(_down_view(scene.target, 0.2), scene, cam).reason == "outside_image"
    # a big margin rejects a view that a small one accepts
    T = _down_view(scene.target, 0.5)
    rep = check_view(T, scene, cam, options=VisibilityOptions(margin_px=100))
    assert rep.visible and rep.min_margin_px == pytest.approx(119.5, abs=1e-6)
    assert check_view(T, scene, cam, options=VisibilityOptions(margin_px=130)).reason == "outside_image"
    # looking at the face from below its plane
    below = T.copy()
    below[:3, 3] = scene.target.top_face_matrix()[:3, 3] - np.array([0.0, 0.0, 0.3])
    assert check_view(below, scene, cam).reason == "behind_face"
    # facing away: corners behind the camera
    away = T.copy()
    away[:3, :3] = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    assert check_view(away, scene, cam).reason == "behind_camera"


def test_projection_and_margin_helpers():
    T = np.eye(4)
    px, z = project_points(T, [[0.1, -0.05, 1.0], [0.0, 0.0, -1.0]], ImageSpec(cx=300.0, cy=200.0))
    np.testing.assert_allclose(px[0], [360.0, 170.0])
    assert np.all(np.isnan(px[1])) and z[1] == -1.0
    assert image_margin(px[:1], ImageSpec()) == pytest.approx(170.0)  # v = 170 from the top
    assert image_margin(px, ImageSpec()) == float("-inf")


def test_robot_links_occlude_but_the_camera_housing_does_not():
    robot = load_robot("hp20d")
    q = np.zeros(6)
    # at q = 0 the forearm (link_4_r) lies along x at z ~ 1.4: a camera above it looking at the floor is blocked
    target = TargetBox(size=[0.3, 0.2, 0.1], pose=Pose(xyz=[0.7, 0.0, 0.05]))
    T = _down_view(target, 2.0)
    scene = Scene(target=target)
    assert check_view(T, scene).visible
    rep = check_view(T, scene, robot=robot, q=q)
    assert rep.reason == "self_occluded"
    assert any(name.startswith("link_4_r") for name in rep.occluders)
    assert check_view(T, scene, robot=robot, q=q, options=VisibilityOptions(check_robot=False)).visible
    # the robot's own camera never occludes its own view: cast rays forward from the real optical frame
    import pinocchio as pin

    data = robot.model.createData()
    qv = np.array([0.0, 0.3, -0.4, 0.0, -0.9, 0.0])
    pin.framesForwardKinematics(robot.model, data, qv)
    Tc = np.asarray(data.oMf[robot.frame_id("camera_optical")].homogeneous)
    starts = np.repeat(Tc[:3, 3][None, :] + 0.01 * Tc[:3, 2], 4, axis=0)
    dirs = np.array([[0.2, 0.15, 1.0], [-0.2, 0.15, 1.0], [0.2, -0.15, 1.0], [-0.2, -0.15, 1.0]]) @ Tc[:3, :3].T
    blocked, names = robot_occluders(starts, starts + dirs, robot, qv)
    assert not blocked.any(), names


def test_options_reject_bad_values():
    with pytest.raises(InvalidRequest) as exc:
        VisibilityOptions(margin_px=-1)
    assert exc.value.field == "visibility.margin_px"
    with pytest.raises(InvalidRequest) as exc:
        VisibilityOptions(max_view_angle_deg=120)
    assert exc.value.field == "visibility.max_view_angle_deg"
    with pytest.raises(InvalidRequest):
        ImageSpec(fx=0)
    with pytest.raises(InvalidRequest) as exc:
        check_view(np.eye(4), Scene())
    assert exc.value.field == "scene.target"


# ------------------------------------------------------------------------------------------- mesh obstacles


def _write_cube_obj(path, half=(0.3, 0.15, 0.2)) -> str:
    """A closed box as 8 vertices and 12 triangles."""
    hx, hy, hz = half
    V = [(sx * hx, sy * hy, sz * hz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = [f"v {x} {y} {z}" for x, y, z in V]
    for a, b, c, d in quads:
        lines += [f"f {a + 1} {b + 1} {c + 1}", f"f {a + 1} {c + 1} {d + 1}"]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def _write_plate_obj(path, radius=1.0) -> str:
    """An open hexagonal plate in z = 0 (6 triangles around the centre)."""
    import math

    ring = [(radius * math.cos(k * math.pi / 3), radius * math.sin(k * math.pi / 3)) for k in range(6)]
    lines = ["v 0 0 0"] + [f"v {x} {y} 0" for x, y in ring]
    lines += [f"f 1 {k + 2} {(k + 1) % 6 + 2}" for k in range(6)]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_a_closed_mesh_blocks_like_the_solid_it_bounds(tmp_path):
    """A box given as a triangle mesh blocks exactly the segments the exact box test says, inside ones too."""
    from servoplan.robot.visibility import mesh_triangles, segments_hit_mesh

    mesh = Obstacle(name="cube", shape="mesh", mesh=_write_cube_obj(tmp_path / "cube.obj"),
                    pose=Pose(xyz=[0.1, -0.05, 0.02], rpy=[0.4, -0.3, 0.9]))
    V, F = mesh_triangles(mesh)
    assert V.shape == (8, 3) and F.shape == (12, 3)
    rng = np.random.default_rng(5)
    P0 = rng.uniform(-1.0, 1.0, (600, 3))
    P1 = rng.uniform(-1.0, 1.0, (600, 3))
    T = mesh.pose.matrix()
    P0[:40] = T[:3, 3] + rng.uniform(-0.1, 0.1, (40, 3))  # short segments inside the cube
    P1[:40] = P0[:40] + rng.normal(0.0, 0.02, (40, 3))
    exact = segments_hit_box(P0, P1, T, [0.6, 0.3, 0.4])
    got = segments_hit_mesh(P0, P1, T, V, F)
    np.testing.assert_array_equal(got, exact)
    assert 0.1 < got.mean() < 0.9
    inside = _sdf_box(P0, T, [0.6, 0.3, 0.4]) < -1e-3
    inside &= _sdf_box(P1, T, [0.6, 0.3, 0.4]) < -1e-3  # both ends inside: no triangle is crossed
    assert inside.sum() > 20 and got[inside].all()


def test_a_mesh_plate_blocks_the_line_of_sight(tmp_path):
    scene = paper_workspace()
    T = _down_view(scene.target, 0.5)
    centre = scene.target.top_face_matrix()[:3, 3]
    plate_file = _write_plate_obj(tmp_path / "plate.obj")
    plate = Obstacle(name="plate", shape="mesh", mesh=plate_file, scale=[0.08, 0.08, 1.0],
                     pose=Pose(xyz=[float(centre[0]), float(centre[1]), float(centre[2]) + 0.25]))
    blocked = scene.model_copy(update={"obstacles": [*scene.obstacles, plate]})
    rep = check_view(T, blocked)
    assert not rep.visible and rep.reason == "occluded" and rep.occluders == ["plate"]
    assert rep.blocked[4]  # the centre ray crosses the plate
    # moved aside it blocks nothing; a relative path resolves against base_dir
    beside = Pose(xyz=[float(centre[0]) + 0.6, float(centre[1]), float(centre[2]) + 0.25])
    aside = plate.model_copy(update={"mesh": "plate.obj", "pose": beside})
    free = scene.model_copy(update={"obstacles": [*scene.obstacles, aside]})
    assert check_view(T, free, base_dir=tmp_path).visible
    with pytest.raises(InvalidRequest) as exc:
        check_view(T, free)  # the working directory has no plate.obj
    assert exc.value.field == "mesh"
