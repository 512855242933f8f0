"""RobotModel loading: HP20D forward kinematics, capsule merging, UR5, bad robot input, camera mounts."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

from servoplan.contract.errors import InvalidRequest, InvalidRobot
from servoplan.robot.model import (
    CAMERA_BODY,
    DEFAULT_CAMERA_MOUNTS,
    CameraMount,
    build_robot,
    camera_robot,
    hp20d_paths,
    load_robot,
    ur5_paths,
)
from servoplan.robot.scene import Scene


def test_hp20d_fk_at_zero_puts_the_flange_where_the_facts_sheet_says():
    robot = load_robot("hp20d")
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, np.zeros(robot.nq))
    tool = data.oMf[robot.frame_id("tool0")]
    np.testing.assert_allclose(tool.translation, [1.050, 0.0, 1.405], atol=1e-9)
    # tool0: z = flange normal (world +x at zero), x = link_6 +z (up)
    np.testing.assert_allclose(tool.rotation[:, 2], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(tool.rotation[:, 0], [0, 0, 1], atol=1e-9)
    cam = data.oMf[robot.frame_id("camera_optical")]
    np.testing.assert_allclose(cam.translation, [1.150, 0.0, 1.405], atol=1e-9)
    np.testing.assert_allclose(cam.rotation[:, 2], tool.rotation[:, 2], atol=1e-9)  # looks along the tool axis
    np.testing.assert_allclose(data.oMf[robot.frame_id("base")].translation, [0, 0, 0.505], atol=1e-12)


def test_hp20d_limits_and_names():
    robot = load_robot("hp20d")
    assert robot.nq == 6
    assert robot.joint_names == ["joint_1_s", "joint_2_l", "joint_3_u", "joint_4_r", "joint_5_b", "joint_6_t"]
    np.testing.assert_allclose(np.degrees(robot.lower), [-180, -110, -85, -200, -140, -360], atol=1e-9)
    np.testing.assert_allclose(np.degrees(robot.upper), [180, 155, 160, 200, 140, 360], atol=1e-9)
    assert np.all(robot.velocity_limit > 0)
    assert robot.tool_frame == "tool0" and robot.camera_frame == "camera_optical"
    assert robot.srdf_path is not None and robot.srdf_path.name == "hp20d.srdf"
    assert ("camera_link", "link_6_t") in robot.disabled_pairs


def _touches(g, M, point, req) -> bool:
    """Does geometry ``g`` (on a body at world pose ``M``) touch a 2 cm probe sphere at ``point``?"""
    P = M * g.placement
    probe = coal.Sphere(0.02)
    return coal.collide(g.geometry, coal.Transform3s(P.rotation, P.translation), probe,
                        coal.Transform3s(np.eye(3), point), req, coal.CollisionResult())


def test_capsules_are_merged_and_equal_cylinder_plus_spheres():
    robot = load_robot("hp20d")
    kinds = {g.name: type(g.geometry).__name__ for g in robot.collision_model.geometryObjects}
    assert kinds["link_2_l_0"] == "Capsule" and kinds["link_4_r_0"] == "Capsule"
    assert robot.collision_model.ngeoms == 8
    # the raw URDF geometry (cylinder + 2 spheres per capsule) gives the same contacts against probe spheres
    urdf, _ = hp20d_paths()
    raw = pin.buildGeomFromUrdf(robot.model, str(urdf), pin.GeometryType.COLLISION, package_dirs=[str(urdf.parent)])
    assert raw.ngeoms == 12
    data = robot.model.createData()
    rng = np.random.default_rng(0)
    req = coal.CollisionRequest()
    for link in ("link_2_l", "link_4_r"):
        caps = [g for g in robot.collision_model.geometryObjects if robot.model.frames[g.parentFrame].name == link]
        parts = [g for g in raw.geometryObjects if robot.model.frames[g.parentFrame].name == link]
        assert len(caps) == 1 and len(parts) == 3
        pin.framesForwardKinematics(robot.model, data, np.zeros(6))
        M = data.oMf[caps[0].parentFrame]
        P0 = M * caps[0].placement
        r, half = caps[0].geometry.radius, caps[0].geometry.halfLength
        ext = np.array([r + 0.05, r + 0.05, half + r + 0.05])
        hits = 0
        for _ in range(400):
            p = P0.act(rng.uniform(-ext, ext))  # probes around the capsule, in its own frame
            a = _touches(caps[0], M, p, req)
            b = any(_touches(g, M, p, req) for g in parts)
            assert a == b, (link, p)
            hits += a
        assert 40 < hits < 360  # the probes really touched the capsule, and missed it


def test_ur5_loads_with_its_srdf():
    robot = load_robot("ur5")
    assert robot.nq == 6 and robot.tool_frame == "tool0"
    assert robot.srdf_path is not None and robot.srdf_path.name == "ur5.srdf"
    assert robot.disabled_pairs
    names = [g.name for g in robot.collision_model.geometryObjects]
    pairs = {(names[p.first], names[p.second]) for p in robot.collision_model.collisionPairs}
    assert ("shoulder_link_0", "upper_arm_link_0") not in pairs  # adjacent: disabled by the SRDF


def test_panda_loads_as_a_seven_joint_arm_with_capsules():
    robot = load_robot("panda")
    assert robot.nq == 7 and robot.tool_frame == "panda_hand_tcp"
    assert robot.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    kinds = [type(g.geometry).__name__ for g in robot.collision_model.geometryObjects]
    assert "Capsule" in kinds and robot.collision_model.ngeoms < 39  # cylinder + 2 spheres merged
    assert robot.disabled_pairs


def test_unknown_robot():
    with pytest.raises(InvalidRobot) as e:
        load_robot("kuka_kr16")
    assert e.value.field == "robot"
    with pytest.raises(InvalidRequest):
        load_robot(42)
    with pytest.raises(InvalidRequest) as e:
        load_robot({"urdf": "a.urdf", "mesh_dir": "x"})
    assert e.value.field == "robot"


def test_malformed_and_missing_urdf(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(InvalidRobot) as e:
        load_robot({"urdf": str(bad)})
    assert e.value.field == "robot.urdf" and "malformed" in e.value.message
    with pytest.raises(InvalidRobot) as e:
        load_robot({"urdf": "nowhere.urdf"}, base_dir=tmp_path)
    assert e.value.field == "robot.urdf"
    fixed_only = tmp_path / "rigid.urdf"
    fixed_only.write_text("<robot name='r'><link name='a'/><link name='b'/>"
                          "<joint name='j' type='fixed'><parent link='a'/><child link='b'/></joint></robot>")
    with pytest.raises(InvalidRobot):
        build_robot("rigid", fixed_only, None, [str(tmp_path)])
    urdf, _ = hp20d_paths()
    with pytest.raises(InvalidRobot) as e:
        load_robot({"urdf": str(urdf), "srdf": str(tmp_path / "missing.srdf")})
    assert e.value.field == "robot.srdf"


def test_validate_q_names_the_field():
    robot = load_robot("hp20d")
    with pytest.raises(InvalidRequest) as e:
        robot.validate_q([0, 0, 0], "start")
    assert e.value.field == "start"
    with pytest.raises(InvalidRequest) as e:
        robot.validate_q([0, 0, 0, 0, 3.0, 0], "goal")
    assert e.value.field == "goal[4]"
    with pytest.raises(InvalidRequest):
        robot.validate_q([0, 0, float("nan"), 0, 0, 0], "goal")


def _frame(robot, q, name):
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, np.asarray(q, dtype=float))
    return data.oMf[robot.frame_id(name)]


def test_ur5_gets_a_camera_on_tool0_by_default():
    robot = camera_robot("ur5")
    assert robot.camera_mount == DEFAULT_CAMERA_MOUNTS["ur5"] and robot.camera_frame == "camera_optical"
    assert camera_robot("ur5") is robot  # cached
    assert load_robot("ur5").camera_frame is None  # the plain model is untouched
    q = np.random.default_rng(3).uniform(robot.lower, robot.upper)
    tool, cam = _frame(robot, q, "tool0"), _frame(robot, q, "camera_optical")
    np.testing.assert_allclose(cam.rotation, tool.rotation, atol=1e-12)  # looks along the tool axis
    np.testing.assert_allclose(cam.translation, tool.translation + 0.08 * tool.rotation[:, 2], atol=1e-12)
    body = _frame(robot, q, CAMERA_BODY)  # the body's centre sits half its depth behind the lens
    np.testing.assert_allclose(body.translation, tool.translation + 0.04 * tool.rotation[:, 2], atol=1e-12)


def test_camera_body_is_collision_geometry_paired_with_the_moving_links_only():
    robot = camera_robot("ur5")
    geoms = list(robot.collision_model.geometryObjects)
    gid = next(i for i, g in enumerate(geoms) if g.name == CAMERA_BODY)
    assert isinstance(geoms[gid].geometry, coal.Box)
    np.testing.assert_allclose(2 * geoms[gid].geometry.halfSide, [0.06, 0.06, 0.08])
    partners = {robot.model.frames[geoms[p.first if p.second == gid else p.second].parentFrame].name
                for p in robot.collision_model.collisionPairs if gid in (p.first, p.second)}
    assert "forearm_link" in partners and "base_link" in partners
    assert "wrist_3_link" not in partners  # the link it is screwed to
    assert ("wrist_3_link", CAMERA_BODY) in robot.disabled_pairs
    # the body is solid: configurations where only it touches the arm are in collision with it, not without it
    from servoplan.robot.checking.exact import CollisionChecker

    empty = Scene.from_json({})
    with_cam, bare = CollisionChecker(robot, empty), CollisionChecker(load_robot("ur5"), empty)
    Q = robot.random_configurations(np.random.default_rng(0), 400)
    only_cam = [q for q in Q if bare.is_valid(q) and not with_cam.is_valid(q)]
    assert only_cam
    assert all(any(CAMERA_BODY in (p.first_link, p.second_link) for p in with_cam.colliding_pairs(q))
               for q in only_cam)


def test_panda_camera_sits_off_the_hand_axis():
    robot = camera_robot("panda")
    assert robot.camera_mount.parent == "panda_hand"
    q = np.clip(np.zeros(robot.nq), robot.lower, robot.upper)
    hand, cam = _frame(robot, q, "panda_hand"), _frame(robot, q, "camera_optical")
    offset = hand.rotation.T @ (cam.translation - hand.translation)
    np.testing.assert_allclose(offset, [0.085, 0.0, 0.08], atol=1e-12)
    # the fingertips (4.5 cm past the finger joints, 5.84 cm down the hand) are outside the 640x480 f=600 view
    for finger in ("panda_leftfinger", "panda_rightfinger"):
        tip = _frame(robot, q, finger).act(np.array([0.0, 0.0, 0.06]))
        p = cam.actInv(tip)
        assert p[2] <= 0 or abs(600 * p[0] / p[2]) > 320 or abs(600 * p[1] / p[2]) > 240


def test_custom_mount_and_its_cache_key():
    mount = {"parent": "wrist_3_link", "xyz": [0.05, 0.0, 0.1], "rpy": [0.0, 0.0, 1.5708], "size": [0.04, 0.05, 0.06]}
    robot = camera_robot("ur5", mount)
    assert robot.camera_mount == CameraMount(**mount)
    assert robot.key != camera_robot("ur5").key != load_robot("ur5").key
    assert camera_robot("ur5", dict(mount)) is robot
    hp = camera_robot("hp20d")
    assert hp is load_robot("hp20d") and hp.camera_frame == "camera_optical"  # its built-in camera
    extra = camera_robot("hp20d", {"parent": "link_6_t", "xyz": [0, 0.1, 0]})
    assert extra.camera_frame == "mounted_camera_optical" and extra.model.existFrame("camera_optical")


@pytest.mark.parametrize(
    ("mount", "field"),
    [
        ({"parent": "elbow", "xyz": [0, 0, 0]}, "camera_mount.parent"),
        ({"parent": "tool0", "xyz": [0, 0]}, "camera_mount.xyz"),
        ({"parent": "tool0", "xyz": [0, 0, 0], "rpy": [0, float("nan"), 0]}, "camera_mount.rpy"),
        ({"parent": "tool0", "xyz": [0, 0, 0], "size": [0.1, 0, 0.1]}, "camera_mount.size"),
        ({"parent": "tool0", "xyz": [0, 0, 0], "lens": "wide"}, "camera_mount.lens"),
        ({"xyz": [0, 0, 0]}, "camera_mount.parent"),
        ("tool0", "camera_mount"),
    ],
)
def test_bad_camera_mount_names_the_field(mount, field):
    with pytest.raises(InvalidRequest) as e:
        camera_robot("ur5", mount)
    assert e.value.field.startswith(field), e.value


def test_urdf_robot_needs_a_camera_mount():
    urdf, srdf, _ = ur5_paths()
    spec = {"urdf": str(urdf), "srdf": str(srdf)}
    with pytest.raises(InvalidRequest) as e:
        camera_robot(spec)
    assert e.value.field == "camera_mount" and "camera_mount" in e.value.message
    robot = camera_robot(spec, {"parent": "tool0", "xyz": [0, 0, 0.08]})
    assert robot.camera_frame == "camera_optical"
    hp_urdf, hp_srdf = hp20d_paths()  # a URDF with its own camera_optical frame needs no mount
    assert camera_robot({"urdf": str(hp_urdf), "srdf": str(hp_srdf)}).camera_frame == "camera_optical"


def _ascii_stl_box(path, size):
    """An ASCII STL of an axis-aligned box centred at the origin (12 triangles)."""
    h = np.asarray(size, dtype=float) / 2
    c = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
             (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    lines = ["solid box"]
    for f in faces:
        lines += ["facet normal 0 0 0", "outer loop", *(f"vertex {v[0]} {v[1]} {v[2]}" for v in c[list(f)]),
                  "endloop", "endfacet"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join([*lines, "endsolid box"]) + "\n")


def test_relative_mesh_paths_resolve_against_the_urdf_folder(tmp_path, monkeypatch):
    root = tmp_path / "my_arm"
    _ascii_stl_box(root / "meshes" / "base.stl", [0.3, 0.3, 0.1])
    _ascii_stl_box(root / "urdf" / "parts" / "arm.stl", [0.1, 0.1, 0.6])
    (root / "urdf" / "arm.urdf").write_text("""<robot name="my_arm">
  <link name="base_link"><collision><geometry><mesh filename="../meshes/base.stl"/></geometry></collision></link>
  <link name="arm"><collision><origin xyz="0 0 0.4"/><geometry><mesh filename="parts/arm.stl"/></geometry>
  </collision></link>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
</robot>
""")
    elsewhere = tmp_path / "work"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # neither mesh path is valid from here
    robot = load_robot({"urdf": "../my_arm/urdf/arm.urdf"})
    assert robot.has_mesh_geometry and robot.link_names == ["base_link", "arm"]
    extents = {}
    for g in robot.collision_model.geometryObjects:
        assert isinstance(g.geometry, coal.BVHModelBase) and g.geometry.num_vertices == 8
        g.geometry.computeLocalAABB()
        box = g.geometry.aabb_local
        extents[robot.model.frames[g.parentFrame].name] = np.asarray(box.max_) - np.asarray(box.min_)
    np.testing.assert_allclose(extents["base_link"], [0.3, 0.3, 0.1], atol=1e-9)
    np.testing.assert_allclose(extents["arm"], [0.1, 0.1, 0.6], atol=1e-9)
    # the generated SRDF knows the only pair is adjacent
    assert robot.srdf_generated and [set(p) for p in robot.disabled_pairs] == [{"base_link", "arm"}]
    (root / "urdf" / "parts" / "arm.stl").unlink()
    (root / "urdf" / "arm.urdf").write_text((root / "urdf" / "arm.urdf").read_text().replace("j1", "joint_1"))
    with pytest.raises(InvalidRobot) as e:
        load_robot({"urdf": "../my_arm/urdf/arm.urdf"})
    assert e.value.field == "robot.urdf" and "arm.stl" in e.value.message
