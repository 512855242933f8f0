"""The sphere stage: its cover contains the geometry, it never says "free" where coal says collision, the compiled
kernel agrees with the NumPy reference, and the checker's verdicts are the exact checker's."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

from servoplan.bench.spheres import near_contact as bench_near_contact
from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking import spheres, swept
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.checking.factory import CHECKER_ENV, default_checker
from servoplan.robot.checking.protocol import IntervalCertifier
from servoplan.robot.checking.spheres import (
    RADIUS_PAD,
    SphereCollisionChecker,
    SphereOptions,
    cover_geometry,
    enclosing_ball,
    flags_numpy,
)
from servoplan.robot.checking.swept import SweptCertifier
from servoplan.robot.model import example_robot_data_dir, load_robot
from servoplan.robot.scene import Floor, Obstacle, Pose, Scene, paper_workspace

ROBOTS = ("hp20d", "ur5", "panda")
WRIST_MESH = example_robot_data_dir() / "ur_description" / "meshes" / "ur5" / "collision" / "wrist2.stl"


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    u = rng.normal(size=(n, 3))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def geometry_samples(geom: coal.CollisionGeometry, rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    """Points of ``geom`` in its own frame: surface points (and, for solids, interior points) with the extremes."""
    if isinstance(geom, coal.BVHModelBase):
        V = np.asarray(geom.vertices(), dtype=float)
        T = np.array([[geom.tri_indices(i)[k] for k in range(3)] for i in range(geom.num_tris)])
        w = rng.dirichlet(np.ones(3), size=n)  # points on faces, uniform barycentric
        tri = rng.integers(0, T.shape[0], size=n)
        F = np.einsum("nk,nki->ni", w, V[T[tri]])
        E = rng.uniform(size=(n, 1))  # points on edges
        e = rng.integers(0, 3, size=n)
        A, B = V[T[tri, e]], V[T[tri, (e + 1) % 3]]
        return np.concatenate([V, F, A + E * (B - A)])
    if isinstance(geom, coal.Box):
        h = np.asarray(geom.halfSide)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        face = rng.uniform(-1, 1, size=(n, 3)) * h
        ax = rng.integers(0, 3, size=n)
        face[np.arange(n), ax] = np.sign(rng.uniform(-1, 1, size=n)) * h[ax]
        return np.concatenate([corners, face, rng.uniform(-1, 1, size=(n, 3)) * h])
    if isinstance(geom, coal.Sphere):
        return np.concatenate([geom.radius * _unit(rng, n), geom.radius * rng.uniform(size=(n, 1)) * _unit(rng, n)])
    if isinstance(geom, coal.Capsule):
        z = rng.uniform(-geom.halfLength, geom.halfLength, size=(n, 1)) * np.array([[0, 0, 1.0]])
        return np.concatenate([z + geom.radius * _unit(rng, n), [[0, 0, geom.halfLength + geom.radius],
                                                                  [0, 0, -geom.halfLength - geom.radius]]])
    if isinstance(geom, coal.Cylinder):
        a = rng.uniform(0, 2 * np.pi, size=n)
        z = rng.uniform(-geom.halfLength, geom.halfLength, size=n)
        rad = geom.radius * np.sqrt(rng.uniform(size=n))
        rim = np.stack([geom.radius * np.cos(a), geom.radius * np.sin(a), np.sign(z) * geom.halfLength], axis=1)
        side = np.stack([geom.radius * np.cos(a), geom.radius * np.sin(a), z], axis=1)
        cap = np.stack([rad * np.cos(a), rad * np.sin(a), np.sign(z) * geom.halfLength], axis=1)
        return np.concatenate([rim, side, cap])
    raise AssertionError(type(geom))


def user_urdf(tmp_path) -> dict[str, str]:
    """A two-link URDF of our own: a box, a cylinder, a sphere and a mesh (the UR5's wrist) as collision geometry."""
    text = f"""<?xml version="1.0"?>
<robot name="user_arm">
  <link name="base"><collision><geometry><box size="0.3 0.3 0.1"/></geometry></collision></link>
  <link name="upper">
    <collision><origin xyz="0 0 0.25"/><geometry><cylinder radius="0.05" length="0.5"/></geometry></collision>
    <collision><origin xyz="0 0 0.5"/><geometry><sphere radius="0.07"/></geometry></collision>
  </link>
  <link name="lower">
    <collision><origin xyz="0 0 0.1" rpy="0.3 0 0"/><geometry><mesh filename="{WRIST_MESH}"/></geometry></collision>
    <collision><origin xyz="0 0 0.3"/><geometry><box size="0.04 0.08 0.2"/></geometry></collision>
  </link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.05"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="upper"/><child link="lower"/><origin xyz="0 0 0.5"/>
    <axis xyz="0 1 0"/><limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
</robot>
"""
    path = tmp_path / "user_arm.urdf"
    path.write_text(text)
    return {"urdf": str(path)}


def scene_for(name: str) -> Scene:
    """A scene with every obstacle kind near the robot (box, sphere, cylinder, mesh) and a floor."""
    if name == "hp20d":
        base = paper_workspace()
        extra = [Obstacle(name="ball", shape="sphere", radius=0.15, pose=Pose(xyz=[0.9, -0.6, 1.0])),
                 Obstacle(name="post", shape="cylinder", radius=0.08, length=1.2,
                          pose=Pose(xyz=[-0.7, 0.7, 0.6], rpy=[0.2, 0.1, 0.0])),
                 Obstacle(name="wrist", shape="mesh", mesh=str(WRIST_MESH), scale=[2.0, 2.0, 2.0],
                          pose=Pose(xyz=[0.3, 0.9, 1.2], rpy=[0.4, 0.0, 0.3]))]
        return Scene(obstacles=[*base.obstacles, *extra], target=base.target, floor=base.floor)
    return Scene(obstacles=[
        Obstacle(name="block", shape="box", size=[0.3, 0.25, 0.3], pose=Pose(xyz=[0.45, 0.1, 0.3], rpy=[0, 0, 0.4])),
        Obstacle(name="ball", shape="sphere", radius=0.12, pose=Pose(xyz=[-0.3, 0.35, 0.4])),
        Obstacle(name="post", shape="cylinder", radius=0.06, length=0.6, pose=Pose(xyz=[0.0, -0.45, 0.3],
                                                                                   rpy=[0.3, 0, 0])),
        Obstacle(name="wrist", shape="mesh", mesh=str(WRIST_MESH), pose=Pose(xyz=[-0.35, -0.3, 0.6]))],
        floor=Floor(z=-0.05 if name == "ur5" else -0.2))


def near_contact(checker: CollisionChecker, rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` configurations within ~1e-6 rad of contact (the bench's sampler, in batches of 64)."""
    assert checker.static_collision is None
    return bench_near_contact(checker, rng, n, checker.lower, checker.upper, batch=64)


@pytest.fixture(scope="module", params=ROBOTS)
def robot_case(request):
    robot = load_robot(request.param)
    scene = scene_for(request.param)
    exact = CollisionChecker(robot, scene)
    spheres = SphereCollisionChecker(robot, scene)
    rng = np.random.default_rng(22)
    Q = np.concatenate([robot.random_configurations(rng, 1500), near_contact(exact, rng, 1500)])
    return robot, scene, exact, spheres, Q


# ---------------------------------------------------------------------------------------------------------------
# the cover


@pytest.mark.parametrize("name", [*ROBOTS, "user"])
def test_the_cover_contains_every_link(name, tmp_path):
    robot = load_robot(user_urdf(tmp_path)) if name == "user" else load_robot(name)
    checker = SphereCollisionChecker(robot, Scene())
    cover = checker.stage.cover
    rng = np.random.default_rng(1)
    gm = checker.geometry_model
    for g in range(cover.n_geoms):
        obj = gm.geometryObjects[g]
        P = geometry_samples(obj.geometry, rng)
        P = P @ obj.placement.rotation.T + obj.placement.translation  # into the joint's frame
        C, R = cover.geometry_spheres(g)
        assert C.shape[0] <= checker.spheres.max_spheres
        gap = (np.linalg.norm(P[:, None] - C[None], axis=2) - R[None]).min(axis=1)
        assert gap.max() <= 0.0, f"{name} {cover.names[g]}: a point {gap.max():.2e} m outside every sphere"
        # the hierarchy: the geometry's sphere holds its fine spheres, the link's sphere holds the geometry's
        c, r = cover.geom_centre[g], cover.geom_radius[g]
        assert np.all(np.linalg.norm(C - c, axis=1) + R <= r)
        j = cover.geom_joint[g]
        assert np.linalg.norm(c - cover.link_centre[j]) + r <= cover.link_radius[j]
    _assert_tight_copies_contain(checker, rng)


def _assert_tight_copies_contain(checker: SphereCollisionChecker, rng: np.random.Generator) -> None:
    """Every tight copy the kernel tests close pairs with (``SphereStage.refine``) contains its geometry too."""
    stage, gm = checker.stage, checker.geometry_model
    kc = stage.kcover
    for g in range(stage.cover.n_geoms, kc.n_geoms):
        obj = gm.geometryObjects[stage.kcover_origin(g)]
        P = geometry_samples(obj.geometry, rng)
        P = P @ obj.placement.rotation.T + obj.placement.translation
        C, R = kc.geometry_spheres(g)
        gap = np.full(P.shape[0], np.inf)
        for a in range(0, C.shape[0], 64):
            gap = np.minimum(gap, (np.linalg.norm(P[:, None] - C[None, a:a + 64], axis=2) - R[None, a:a + 64])
                             .min(axis=1))
        assert gap.max() <= 0.0, f"{kc.names[g]}: a point {gap.max():.2e} m outside every sphere"
        assert np.all(np.linalg.norm(C - kc.geom_centre[g], axis=1) + R <= kc.geom_radius[g])


def test_the_mesh_cover_is_tight_and_small():
    """The UR5 wrist mesh: a few dozen spheres, the largest well below the mesh's own bounding sphere, and the cover
    sticks out of the mesh's bounding box by centimetres at most (a loose cover would pass the containment test)."""
    robot = load_robot("ur5")
    geom = next(g.geometry for g in robot.collision_model.geometryObjects if g.name == "wrist_2_link_0")
    C, R = cover_geometry(geom, SphereOptions())
    V = np.asarray(geom.vertices())
    _, r_all = enclosing_ball(V)
    assert 4 <= len(R) <= 48
    assert R.max() < 0.8 * r_all
    lo, hi = V.min(axis=0), V.max(axis=0)
    assert np.all(C - R[:, None] >= lo - 0.03) and np.all(C + R[:, None] <= hi + 0.03)


def test_primitive_covers_are_exact_or_close():
    o = SphereOptions()
    C, R = cover_geometry(coal.Sphere(0.1), o)
    assert C.shape == (1, 3) and R[0] == pytest.approx(0.1)
    C, R = cover_geometry(coal.Capsule(0.05, 0.4), o)  # spheres on the axis, a little larger than the capsule
    assert np.allclose(C[:, :2], 0) and R.max() <= 0.05 + o.tolerance
    C, R = cover_geometry(coal.Box(0.4, 0.2, 0.1), o)
    assert len(R) <= o.max_spheres and R.max() < 0.5 * np.linalg.norm([0.2, 0.1, 0.05]) * 2


def test_bad_options_name_the_field():
    with pytest.raises(InvalidRequest) as e:
        SphereOptions(max_spheres=0)
    assert e.value.field == "spheres.max_spheres"
    with pytest.raises(InvalidRequest) as e:
        SphereOptions(tolerance=float("nan"))
    assert e.value.field == "spheres.tolerance"
    with pytest.raises(InvalidRequest) as e:
        SphereOptions(backend="simd")
    assert e.value.field == "spheres.backend"


# ---------------------------------------------------------------------------------------------------------------
# soundness and agreement


def test_spheres_never_say_free_where_coal_says_collision(robot_case):
    robot, _, exact, spheres, Q = robot_case
    truth = exact.is_valid_batch(Q)
    flags = spheres.stage.flags(Q, None, spheres.stage.all_self_pairs)  # every checked pair, persistent ones too
    false_free = np.flatnonzero((flags == 0) & ~truth)
    assert false_free.size == 0, f"{robot.name}: spheres call {false_free.size} colliding configurations free"
    # the stage is worth having: it clears most free random configurations on its own (the near-contact ones, within
    # 1e-6 rad of contact, are rightly left to coal)
    rand = slice(0, 1500)
    cleared = (flags[rand][truth[rand]] == 0).mean()
    assert cleared > 0.7, f"{robot.name}: spheres clear only {cleared:.0%} of the free random configurations"
    assert (~truth).sum() > 300 and truth.sum() > 300  # both kinds are really in the sample


def test_the_compiled_kernel_matches_the_numpy_reference(robot_case):
    robot, _, _, spheres, Q = robot_case
    stage = spheres.stage
    assert stage.options.backend == "numba"
    assert np.array_equal(stage.flags(Q), flags_numpy(stage, Q))
    every = stage.all_self_pairs
    assert np.array_equal(stage.flags(Q, None, every), flags_numpy(stage, Q, None, every))
    pad = stage.interval_pad(np.full(robot.nq, 0.05), 0.5)  # padded spheres (the continuous test) agree too
    assert pad.min() >= 0 and pad.max() > 0
    assert np.array_equal(stage.flags(Q[:600], pad), flags_numpy(stage, Q[:600], pad))
    order = np.arange(600)[::-1].copy()
    f = flags_numpy(stage, Q[:600][order])
    assert stage.first_flagged(Q[:600], order) == (int(np.argmax(f)) if f.any() else 600)


def test_the_checker_gives_the_exact_verdicts(robot_case):
    robot, _, exact, spheres, Q = robot_case
    spheres.reset_counters()
    assert np.array_equal(spheres.is_valid_batch(Q), exact.is_valid_batch(Q))
    sc = spheres.sphere_counters
    assert sc.sphere_configs == len(Q) and 0 < sc.sphere_free < len(Q)
    assert sc.exact_configs == len(Q) - sc.sphere_free - sc.proven and sc.proven > 0
    assert spheres.counters.configs == len(Q)
    for q in Q[:300]:
        assert spheres.is_valid(q) == exact.is_valid(q)
        assert spheres.in_collision(q) == exact.in_collision(q)
    rng = np.random.default_rng(5)
    for _ in range(60):
        a, b = Q[rng.integers(len(Q))], Q[rng.integers(len(Q))]
        assert spheres.check_motion(a, b, 0.02) == exact.check_motion(a, b, 0.02)
        m1, m2 = spheres.first_collision(a, b, 0.02), exact.first_collision(a, b, 0.02)
        assert (m1.valid, m1.fraction, m1.checks) == (m2.valid, m2.fraction, m2.checks)
        assert np.array_equal(m1.last_valid, m2.last_valid)


def test_the_hull_pretest_clears_mesh_pairs_and_never_hides_a_contact(robot_case):
    """Coal settles the pairs the spheres leave undecided on the convex hulls of their meshes first: on those pairs
    (random and near-contact configurations), hulls apart always means the meshes apart, the hulls clear a good share
    of the free mesh pairs (the reason for the pre-test), and a settle gives the mesh test's verdict."""
    robot, _, exact, spheres, Q = robot_case
    hull = spheres._hull_stage  # what the settles use
    assert hull is not None  # every robot here has mesh links
    hgm, hgd, useful = hull
    model, data, gm, gd = exact._model, exact._model.createData(), exact._gmodel, exact._gdata
    _, out, amb, namb = spheres.stage.classify(Q)
    cleared = free_mesh = 0
    for i in np.flatnonzero(out == 1).tolist():
        pairs = amb[i, :namb[i]]
        pin.updateGeometryPlacements(model, data, gm, gd, Q[i])
        pin.updateGeometryPlacements(model, data, hgm, hgd)
        verdicts = []
        for p in pairs.tolist():
            mesh_hit = pin.computeCollision(gm, gd, p)
            verdicts.append(mesh_hit)
            if useful[p]:
                hull_apart = not pin.computeCollision(hgm, hgd, p)
                assert not (hull_apart and mesh_hit), (robot.name, p, Q[i])
                free_mesh += not mesh_hit
                cleared += hull_apart
        assert spheres._settle(Q[i], pairs) == any(verdicts)
    assert free_mesh > 50 and cleared > 0.3 * free_mesh, (cleared, free_mesh)


def test_bad_input_names_the_field():
    robot = load_robot("hp20d")
    checker = SphereCollisionChecker(robot, Scene())
    with pytest.raises(InvalidRequest) as e:
        checker.is_valid([0.0, 1.0])
    assert e.value.field == "q"
    with pytest.raises(InvalidRequest) as e:
        checker.is_valid_batch(np.full((2, 6), np.nan))
    assert e.value.field.startswith("Q[")
    with pytest.raises(InvalidRequest) as e:
        checker.check_motion(np.zeros(6), np.zeros(6), step=-1.0)
    assert e.value.field == "step"


def test_out_of_limits_and_blocked_base_follow_the_exact_checker():
    robot = load_robot("hp20d")
    scene = Scene(obstacles=[Obstacle(name="crate", shape="box", size=[0.6, 0.6, 0.3],
                                      pose=Pose(xyz=[0.0, 0.0, 0.1]))])  # around the base: nothing is valid
    s, e = SphereCollisionChecker(robot, scene), CollisionChecker(robot, scene)
    assert s.static_collision is not None and not s.is_valid(np.zeros(6))
    assert not s.check_motion(np.zeros(6), np.full(6, 0.1))
    free = SphereCollisionChecker(robot, Scene())
    q_out = robot.upper + 0.1
    assert not free.is_valid(q_out)
    assert free.first_collision(np.zeros(6), q_out, 0.05).valid == e.first_collision(np.zeros(6), q_out, 0.05).valid


# ---------------------------------------------------------------------------------------------------------------
# continuous certification


def _grazing_case() -> tuple[SphereCollisionChecker, np.ndarray, np.ndarray]:
    """An HP20D segment (every joint turning 0.2 rad) and a 0.5 mm ball at a corner or rim of the wrist, touched
    only between two of the 0.01 rad grid points."""
    robot = load_robot("hp20d")
    q0 = np.array([0.0, 0.3, -0.2, 0.0, -0.6, 0.0])
    q1 = q0 + 0.2
    qm = q0 + 0.525 * (q1 - q0)  # halfway between grid points 0.5 and 0.55
    gm = robot.collision_model
    data, gdata = robot.model.createData(), gm.createData()
    pin.updateGeometryPlacements(robot.model, data, gm, gdata, qm)
    rng = np.random.default_rng(3)
    for g, obj in enumerate(gm.geometryObjects):
        if obj.parentJoint != 6:
            continue
        P = geometry_samples(obj.geometry, rng, 200)
        for p in P[:200]:
            world = gdata.oMg[g].act(p)
            scene = Scene(obstacles=[Obstacle(name="grain", shape="sphere", radius=0.0005,
                                              pose=Pose(xyz=[float(v) for v in world]))])
            checker = SphereCollisionChecker(robot, scene)
            if not checker.is_valid(qm) and checker.check_motion(q0, q1, 0.01):
                return checker, q0, q1
    raise AssertionError("no grazing placement found")


def test_continuous_certification_rejects_a_grazing_edge_the_point_checks_miss():
    checker, q0, q1 = _grazing_case()
    exact = CollisionChecker(checker.robot, checker.scene)
    assert exact.check_motion(q0, q1, 0.01)  # points at 0.01 rad see nothing
    assert not checker.certify_motion(q0, q1)
    # the sphere certifier never clears an interval holding the grazing configuration
    cert = checker.sphere_certifier()
    D = q1 - q0
    for level in range(len(cert.half_widths)):
        h = cert.max_half_width(level, D)
        centres = q0 + (0.525 + np.array([-0.9, -0.5, 0.0, 0.5, 0.9]) * h)[:, None] * D
        assert not cert.free(level, centres, D).any()
    # a free segment away from the grain is certified, mostly by padded spheres alone
    checker.reset_counters()
    far0, far1 = -q1, -q0
    assert exact.check_motion(far0, far1, 0.002)
    assert checker.certify_motion(far0, far1)
    assert checker.sphere_counters.certified_intervals > 0


def test_the_segment_certificate_rejects_the_grazing_edge_and_proves_free_ones() -> None:
    """``certify_segment`` (the Lazy PRM's final check): the graze that the 0.01 rad points step over is found, at a
    configuration in contact (or within a cell's padding of it); a free segment is proven, most cells by padded
    spheres alone."""
    checker, q0, q1 = _grazing_case()
    exact = CollisionChecker(checker.robot, checker.scene)
    t = checker.certify_segment(q0, q1, 0.008, 0.001 / 16, 0.001)
    assert t is not None
    q = q0 + t * (q1 - q0)
    assert not exact.is_valid(q) or exact.clearance(q) < 1e-3
    far0, far1 = -q1, -q0
    checker.reset_counters()
    assert checker.certify_segment(far0, far1, 0.008, 0.001 / 16, 0.001) is None
    sc = checker.sphere_counters
    assert sc.certified_intervals > 0 and sc.exact_intervals < sc.certified_intervals


def test_a_goal_20_um_from_a_contact_is_reached_by_a_proven_segment() -> None:
    """A block raised under the HP20D's wrist until the goal is 20 um above it: the arm lowering onto it is proven
    free, both ways, by cells that shrink towards that end (``END_SPLIT``), where cells halved only to the
    certification's 1/16 stop ~0.2 mrad short of it."""
    robot = load_robot("hp20d")
    q1 = np.array([0.0, 0.6, -0.3, 0.0, -0.9, 0.0])
    q0 = q1 + np.array([0.0, -0.25, 0.0, 0.0, 0.0, 0.0])
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q1)
    w = np.asarray(data.oMi[6].translation)

    def scene_at(z: float) -> Scene:
        return Scene(obstacles=[Obstacle(name="block", shape="box", size=[0.4, 0.4, 0.1],
                                         pose=Pose(xyz=[float(w[0]), float(w[1]), z - 0.05]))])

    z = float(w[2]) - 0.3
    for _ in range(8):
        z += CollisionChecker(robot, scene_at(z)).clearance(q1) - 2e-5
    exact = CollisionChecker(robot, scene_at(z))
    assert exact.clearance(q1) == pytest.approx(2e-5, abs=1e-6) and exact.check_motion(q0, q1, 1e-4)
    checker = SphereCollisionChecker(robot, scene_at(z))
    assert checker.certify_segment(q0, q1, 0.008, 0.001 / 16, 0.001) is None
    assert checker.certify_segment(q1, q0, 0.008, 0.001 / 16, 0.001) is None


def test_a_proven_segment_is_free_at_every_point_of_a_dense_scan() -> None:
    """Soundness on meshes: UR5 segments through a cluttered cell (shelves, boxes, the floor), each proven or not by
    ``certify_segment``; every proven one is scanned at 1e-4 rad with the exact checker and never collides, and a
    rejection names a configuration that collides or lies within the padding of a contact."""
    robot = load_robot("ur5")
    rng = np.random.default_rng(11)
    obstacles = [Obstacle(name=f"box{i}", shape="box", size=[float(v) for v in rng.uniform(0.05, 0.3, 3)],
                          pose=Pose(xyz=[float(v) for v in rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 0.8])]))
                 for i in range(8)]
    scene = Scene(obstacles=obstacles, floor=Floor(z=0.0))
    checker = SphereCollisionChecker(robot, scene)
    exact = CollisionChecker(robot, scene)
    proven = rejected = 0
    while proven < 12 or rejected < 4:
        q0 = rng.uniform(robot.lower, robot.upper)
        if not exact.is_valid(q0):
            continue
        q1 = np.clip(q0 + rng.uniform(-0.25, 0.25, robot.nq), robot.lower, robot.upper)
        t = checker.certify_segment(q0, q1, 0.008, 0.001 / 16, 0.001)
        if t is None:
            if proven >= 12:
                continue
            n = int(np.ceil(np.max(np.abs(q1 - q0)) / 1e-4))
            assert exact.is_valid_batch(q0 + (np.arange(n + 1) / n)[:, None] * (q1 - q0)).all()
            proven += 1
        elif rejected < 4:
            assert 0.0 <= t <= 1.0
            q = q0 + t * (q1 - q0)
            assert not exact.is_valid(q) or exact.clearance(q) < 0.01
            rejected += 1


def test_a_robot_pair_millimetres_apart_is_proven_over_several_cells_per_coal_test(monkeypatch) -> None:
    """The MBM UR5's forearm and gripper base, 2-10 mm apart while the wrist turns: ``certify_segment`` tests that
    pair over several cells at once (``SPAN_CELLS``), with fewer coal tests than cell by cell and the same
    verdicts; each segment it proves is free on a dense exact scan, and each segment bent on until the gripper
    just touches the forearm is rejected at a configuration in contact or within the padding of one."""
    from servoplan.bench.mbm import default_mbm_dir, load_problem
    from servoplan.planners.problem import PlanRequest

    data, base = load_problem(default_mbm_dir(), "ur5", "bookshelf_small", "0004")
    robot = PlanRequest.from_json(data, base_dir=base).robot
    checker, exact = SphereCollisionChecker(robot, Scene()), CollisionChecker(robot, Scene())
    gm = exact._gmodel
    names = [g.name for g in gm.geometryObjects]
    pid = next(i for i, p in enumerate(gm.collisionPairs)
               if {names[p.first], names[p.second]} == {"forearm_link_0", "robotiq_85_base_link_0"})
    assert pid < exact._n_self_pairs
    model, data_, gd = exact._model, exact._model.createData(), CollisionChecker._history_free(gm.createData())

    def distance(q: np.ndarray, pair: int = pid) -> float:
        pin.updateGeometryPlacements(model, data_, gm, gd, q)
        pin.computeDistance(gm, gd, pair)
        return float(gd.distanceResults[pair].min_distance)

    rng = np.random.default_rng(0)
    near = []
    while len(near) < 4:
        q = rng.uniform(robot.lower, robot.upper)
        q[3] = rng.uniform(2.3, 2.9) * rng.choice([-1, 1])  # wrist 1 folded: the gripper beside the forearm
        if 0.002 < distance(q) < 0.01 and exact.is_valid(q):
            near.append(q)
    tests = []
    real, default_cells = spheres._collides_padded, spheres.SPAN_CELLS
    monkeypatch.setattr(spheres, "_collides_padded", lambda *a: tests.append(1) or real(*a))

    def certify(q0: np.ndarray, q1: np.ndarray, cells: int) -> tuple[float | None, int]:
        monkeypatch.setattr(spheres, "SPAN_CELLS", cells)
        del tests[:]
        return checker.certify_segment(q0, q1, 0.008, 0.001 / 16, 0.001), len(tests)

    proven = rejected = 0
    counts: list[tuple[int, int]] = []
    for q0 in near:
        turn = q0.copy()
        turn[5] += -0.4 if turn[5] > 0 else 0.4  # the wrist turns the gripper about its own axis, within limits
        t, wide = certify(q0, turn, default_cells)
        t1, single = certify(q0, turn, 1)
        assert t == t1
        counts.append((wide, single))
        if t is None:  # (a scan at 2.5e-4 rad: coal settles every point, ~1 ms each with the gripper's meshes)
            n = int(np.ceil(np.max(np.abs(turn - q0)) / 2.5e-4))
            assert checker.is_valid_batch(q0 + (np.arange(n + 1) / n)[:, None] * (turn - q0)).all()  # (coal's verdicts)
            proven += 1
        for sign in (-1, 1):  # wrist 1 bent on towards the forearm, to ~1 um into the first contact
            bent = q0.copy()
            bent[3] += sign * 0.5
            if np.any(bent < robot.lower) or np.any(bent > robot.upper) or exact.is_valid(bent):
                continue
            free = checker.is_valid_batch(q0 + np.linspace(0, 1, 501)[:, None] * (bent - q0))
            a, b = (np.argmin(free) - 1) / 500, np.argmin(free) / 500
            while b - a > 1e-7:
                m = 0.5 * (a + b)
                a, b = (m, b) if exact.is_valid(q0 + m * (bent - q0)) else (a, m)
            graze = q0 + (b + 2e-6) * (bent - q0)  # too shallow for the inner spheres to prove it
            assert not exact.is_valid(graze)
            # two segments that touch there: one ending in the contact, one passing through it, tangent to the
            # contact pair's distance (the gripper brushes the forearm and leaves it: a span proven on the way in
            # must not reach over the contact)
            touching = [(q0, graze)]
            contact = exact.colliding_pairs(graze)[0]
            cid = next(i for i, p in enumerate(gm.collisionPairs)
                       if (names[p.first], names[p.second]) == (contact.first, contact.second))
            qa = q0 + a * (bent - q0)
            grad = np.zeros(robot.nq)
            for j in range(robot.nq):
                e = np.zeros(robot.nq)
                e[j] = 1e-4
                grad[j] = (distance(qa + e, cid) - distance(qa - e, cid)) / 2e-4
            for _ in range(20):
                u = rng.normal(size=robot.nq)
                u -= (u @ grad) / (grad @ grad) * grad
                u *= 0.15 / np.max(np.abs(u))
                ends = np.array([graze - u, graze + u])
                if np.all((ends >= robot.lower) & (ends <= robot.upper)) and exact.is_valid_batch(ends).all():
                    touching.append((ends[0], ends[1]))
                    break
            for qs, qe in touching:
                t, _ = certify(qs, qe, default_cells)
                assert t is not None
                q = qs + t * (qe - qs)
                assert not exact.is_valid(q) or exact.clearance(q) < 0.01
                rejected += 1
    assert proven >= 2 and rejected >= 6, (proven, rejected)
    wide, single = np.sum(counts, axis=0)
    assert wide < 0.6 * single, counts
    # the span a wide test proves is the motion its pad covers, no more: pad = k x the cell's, span = k cells
    pads: list[float] = []
    monkeypatch.setattr(spheres, "_collides_padded", lambda g, d, p, pad: pads.append(pad) or real(g, d, p, pad))
    spans = spheres._PairSpans()
    t, h, pad = 0.5, 0.01, 1e-4
    assert checker._padded_spans(near[0], [pid], np.array([pad]), t, h, spans)
    k = default_cells
    assert max(pads) == pytest.approx(k * pad)
    assert spans.covers(pid, t - k * h, t + k * h) and spans.cells(pid) == min(spheres.SPAN_MAX, 2 * k)
    assert not spans.covers(pid, t - k * h - 1e-9, t) and not spans.covers(pid, t, t + k * h + 1e-9)



def test_pair_spans_cover_exactly_the_union_of_what_passed():
    """``_PairSpans`` merges the stretches a pair passed: a lookup holds where [lo, hi] lies in their union, and not
    where it reaches a gap, a touching pair of stretches included (stretches and lookups on a 1/64 grid, checked at
    every 1/128 in between)."""
    rng = np.random.default_rng(2)
    for _ in range(200):
        spans, got = spheres._PairSpans(), []
        for _ in range(int(rng.integers(1, 12))):
            a, b = sorted(rng.integers(0, 65, size=2) / 64)
            spans.passed(3, a, b, 1)
            got.append((a, b))
        for _ in range(40):
            lo, hi = sorted(rng.integers(0, 65, size=2) / 64)
            inside = all(any(a <= x <= b for a, b in got) for x in np.arange(lo, hi + 1e-12, 1 / 128))
            assert spans.covers(3, lo, hi) == inside, (got, lo, hi)
            assert not spans.covers(4, lo, hi)


# ---------------------------------------------------------------------------------------------------------------
# inner spheres, classification, the planner's certifier, the default checker


def _surface_samples(geom: coal.CollisionGeometry, rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    """Points on the surface of ``geom`` (``geometry_samples`` without its interior points)."""
    if isinstance(geom, coal.Capsule):  # the side at radius r, and the two hemispherical caps
        a = rng.uniform(0, 2 * np.pi, size=n)
        z = rng.uniform(-geom.halfLength, geom.halfLength, size=n)
        side = np.stack([geom.radius * np.cos(a), geom.radius * np.sin(a), z], axis=1)
        u = _unit(rng, n)
        caps = geom.radius * u + np.sign(u[:, 2:3]) * np.array([[0, 0, geom.halfLength]])
        return np.concatenate([side, caps])
    P = geometry_samples(geom, rng, n)
    if isinstance(geom, coal.Box):
        return P[:8 + n]
    if isinstance(geom, coal.Sphere):
        return P[:n]
    return P


@pytest.mark.parametrize("name", ROBOTS)
def test_inner_spheres_lie_inside_their_geometry(name):
    """Every inner ball is at least RADIUS_PAD away from its geometry's surface, and its centre is inside the solid
    (or the closed mesh): a ball meeting an obstacle then proves the contact."""
    robot = load_robot(name)
    checker = SphereCollisionChecker(robot, Scene())
    cover = checker.stage.cover
    rng = np.random.default_rng(4)
    gm = checker.geometry_model
    with_inner = 0
    for g in range(cover.n_geoms):
        C = cover.inner_centre[cover.inner_start[g]:cover.inner_stop[g]]
        R = cover.inner_radius[cover.inner_start[g]:cover.inner_stop[g]]
        if not len(R):
            continue
        with_inner += 1
        obj = gm.geometryObjects[g]
        P = _surface_samples(obj.geometry, rng) @ obj.placement.rotation.T + obj.placement.translation
        gap = (np.linalg.norm(P[:, None] - C[None], axis=2) - R[None]).min()
        assert gap >= RADIUS_PAD * 0.999, f"{name} {cover.names[g]}: a surface point {gap:.2e} m inside an inner ball"
        # the centre is inside: a tiny ball there collides with the geometry in coal only for solids; for meshes the
        # winding number says inside (the geometry's coarse sphere contains it either way)
        assert np.all(np.linalg.norm(C - cover.geom_centre[g], axis=1) + R <= cover.geom_radius[g])
    assert with_inner >= cover.n_geoms // 2, f"{name}: only {with_inner} of {cover.n_geoms} geometries have inner balls"


def test_classification_is_sound(robot_case):
    """Rows the stage calls apart are free in coal, rows it proves colliding collide in coal; it proves many."""
    robot, _, exact, spheres, Q = robot_case
    truth = exact.is_valid_batch(Q)
    _, out, amb, namb = spheres.stage.classify(Q)
    assert not np.any((out == 2) & truth), f"{robot.name}: inner spheres prove a free configuration colliding"
    assert not np.any((out == 0) & ~truth), f"{robot.name}: spheres clear a colliding configuration"
    assert (out == 2).sum() > 0.3 * (~truth).sum(), f"{robot.name}: inner spheres prove few collisions"
    undecided = np.flatnonzero(out == 1)
    assert np.all(namb[undecided] > 0) and np.all(namb[out != 1] == 0)
    # an undecided row's listed pairs hold every pair in contact there (the rest are apart or proven)
    pairs = exact.checked_pairs
    for i in undecided[:80]:
        touching = {(p.first, p.second) for p in exact.colliding_pairs(Q[i])}
        listed = {(pairs[k].first, pairs[k].second) for k in amb[i, :namb[i]]}
        assert touching <= listed


def test_persistent_pairs_are_measured_without_the_obstacles():
    """A scene whose obstacle touches the spheres of most configurations leaves every self pair to the spheres: the
    persistent-pair probe looks at the pair alone."""
    robot = load_robot("hp20d")
    slab = Obstacle(name="slab", shape="box", size=[4.0, 4.0, 0.2], pose=Pose(xyz=[0.0, 0.0, 1.0]))
    checker = SphereCollisionChecker(robot, Scene(obstacles=[slab]))
    rng = np.random.default_rng(9)
    Q = robot.random_configurations(rng, 400)
    assert checker.stage.flags(Q).mean() > 0.5  # the slab really is in the way
    assert checker.persistent_pairs == []
    alone = SphereCollisionChecker(robot, Scene())
    assert checker.refined_pairs == alone.refined_pairs
    assert np.array_equal(checker.stage.self_pairs, alone.stage.self_pairs)


@pytest.mark.parametrize("name", ["hp20d", "ur5"])
def test_the_sphere_certifier_is_sound_and_pads_robot_pairs_by_their_relative_motion(name):
    """An interval ``sphere_certifier()`` calls free is free at every point of a dense walk across it; robot-robot
    pairs padded by their relative motion (``interval_flags``) fail on no interval the absolute pads clear, and
    on the UR5, whose links pass within millimetres of each other, clear intervals the absolute pads cannot."""
    robot = load_robot(name)
    scene = paper_workspace() if name == "hp20d" else Scene(obstacles=[Obstacle(
        name="table", shape="box", size=[0.8, 1.2, 0.05], pose=Pose(xyz=[0.6, 0.0, -0.1]))])
    checker = SphereCollisionChecker(robot, scene)
    exact = CollisionChecker(robot, scene)
    cert = checker.sphere_certifier()
    assert isinstance(cert, IntervalCertifier) and cert.min_points >= 2
    sw = checker.swept_certifier()
    assert isinstance(sw, SweptCertifier) and sw.min_points == swept.MIN_POINTS  # the exact checker's own
    rng = np.random.default_rng(11)
    free = robot.random_configurations(rng, 400)
    free = free[exact.is_valid_batch(free)][:120]
    D = rng.uniform(-0.3, 0.3, size=robot.nq)
    st = checker.stage
    more = 0
    checker.reset_counters()
    for level in range(len(cert.half_widths)):
        h = cert.max_half_width(level, D)
        ok = cert.free(level, free, D)
        absolute = st.flags(free, st.interval_pad(D, h), st.cert_pairs) == 0
        assert not (absolute & ~ok).any()
        more += int((ok & ~absolute).sum())
        for q in free[ok][:25]:
            walk = q + np.linspace(-h, h, 41)[:, None] * D
            walk = walk[np.all((walk >= robot.lower) & (walk <= robot.upper), axis=1)]
            assert exact.is_valid_batch(walk).all()
    assert checker.sphere_counters.certified_intervals > 0
    assert checker.counters.configs == len(cert.half_widths) * free.shape[0]
    if name == "ur5":
        assert more > 0


def test_a_first_link_turning_above_the_floor_leaves_the_kernel_and_verdicts_stay_exact():
    """The UR5 standing on the floor (z = 0): its shoulder turns about the floor's normal, so its distance to the
    floor is the same in every configuration; the stage proves it apart once and leaves the pair out. A floor
    tilted off the shoulder's axis keeps the pair. Verdicts equal the exact checker's, near the floor included."""
    robot = load_robot("ur5")
    box = Obstacle(name="crate", shape="box", size=[0.3, 0.3, 0.3], pose=Pose(xyz=[0.5, 0.2, 0.15]))
    checker = SphereCollisionChecker(robot, Scene(obstacles=[box], floor=Floor(z=0.0)))
    names = {(checker.stage.cover.names[g], checker.stage.table.names[o]) for g, o in checker.stage.dropped}
    assert ("shoulder_link_0", "floor") in names
    assert not any(o == "crate" for _, o in names)  # a box is not invariant under the shoulder's turn
    exact = CollisionChecker(robot, checker.scene)
    rng = np.random.default_rng(7)
    Q = np.concatenate([robot.random_configurations(rng, 1500), near_contact(exact, rng, 150)])
    assert np.array_equal(checker.is_valid_batch(Q), exact.is_valid_batch(Q))
    assert np.array_equal(checker.stage.flags(Q), flags_numpy(checker.stage, Q))  # the reference skips them too
    tilted = Obstacle(name="slope", shape="box", size=[3.0, 3.0, 0.1],
                      pose=Pose(xyz=[0.0, 0.0, -0.2], rpy=[0.3, 0.0, 0.0]))
    other = SphereCollisionChecker(robot, Scene(obstacles=[tilted]))
    assert not any(other.stage.table.names[o] == "slope" and other.stage.cover.names[g] == "shoulder_link_0"
                   for g, o in other.stage.dropped)


def _lowest(cover_spheres: tuple[np.ndarray, np.ndarray], placements: list[pin.SE3]) -> np.ndarray:
    """The lowest point (z, base frame) of a geometry's spheres (joint frame) at each joint placement."""
    C, R = cover_spheres
    return np.array([float(((C @ M.rotation.T + M.translation)[:, 2] - R).min()) for M in placements])


def test_a_cover_over_a_floor_is_tight_where_a_link_stays_near_it():
    """The UR5 on a floor at its base: the shoulder end of its upper arm stays ~30 mm above the floor on every
    configuration, where the default spheres reach ~37 mm below the mesh, so they met the floor on nearly every
    configuration and left it to coal. Over a floor the upper arm gets a cover tight near the plane: it still contains
    the mesh, its spheres clear the floor on nearly every configuration where the arm is no lower than its shoulder
    end, and the checker's verdicts stay the exact checker's. A floor far below the arm changes no cover."""
    robot = load_robot("ur5")
    over = SphereCollisionChecker(robot, Scene(floor=Floor(z=0.0)))
    plain = SphereCollisionChecker(robot, Scene())
    assert over.stage.plane == 0.0 and plain.stage.plane is None
    g = over.stage.cover.names.index("upper_arm_link_0")
    obj = over.geometry_model.geometryObjects[g]
    rng = np.random.default_rng(3)
    P = geometry_samples(obj.geometry, rng)
    P = P @ obj.placement.rotation.T + obj.placement.translation
    C, R = over.stage.cover.geometry_spheres(g)
    assert (np.linalg.norm(P[:, None] - C[None], axis=2) - R[None]).min(axis=1).max() <= 0.0
    Q = robot.random_configurations(rng, 400)
    data = robot.model.createData()
    joints, mesh_low = [], []
    V = np.asarray(obj.geometry.vertices(), dtype=float)
    for q in Q:
        pin.forwardKinematics(robot.model, data, q)
        M = data.oMi[int(obj.parentJoint)]
        joints.append(pin.SE3(M))
        W = (V @ obj.placement.rotation.T + obj.placement.translation) @ M.rotation.T + M.translation
        mesh_low.append(W[:, 2].min())
    clear = np.array(mesh_low) > 0.025  # the arm no lower than its shoulder end (~30 mm above the floor)
    assert clear.mean() > 0.5
    default_hits = (_lowest(plain.stage.cover.geometry_spheres(g), joints) < 0)[clear].mean()
    tight_hits = (_lowest(over.stage.cover.geometry_spheres(g), joints) < 0)[clear].mean()
    assert default_hits > 0.5 and tight_hits < 0.05, (default_hits, tight_hits)
    exact = CollisionChecker(robot, over.scene)
    X = np.concatenate([Q, robot.random_configurations(rng, 1000), near_contact(exact, rng, 150)])
    assert np.array_equal(over.is_valid_batch(X), exact.is_valid_batch(X))
    low = SphereCollisionChecker(robot, Scene(floor=Floor(z=-0.3)))
    assert np.array_equal(low.stage.cover.radius, plain.stage.cover.radius)


def test_the_floor_plane_is_the_floor_or_a_floor_box_under_the_base():
    """Users build floors as boxes: a box turned about z only, under the base and spanning its axis, is a floor; a
    table beside the robot, a tilted slab or a box above the base is not; the highest floor counts."""
    robot = load_robot("ur5")

    def plane(*obstacles: Obstacle, floor: Floor | None = None) -> float | None:
        return SphereCollisionChecker(robot, Scene(obstacles=list(obstacles), floor=floor)).stage.plane

    slab = Obstacle(name="floor_box", shape="box", size=[3.0, 3.0, 0.1], pose=Pose(xyz=[0.2, 0.1, -0.07],
                                                                                   rpy=[0.0, 0.0, 0.4]))
    assert plane(slab) == pytest.approx(-0.02)
    assert plane(slab, floor=Floor(z=-0.5)) == pytest.approx(-0.02)
    assert plane(Obstacle(name="table", shape="box", size=[0.4, 0.4, 0.1], pose=Pose(xyz=[0.6, 0.0, -0.07]))) is None
    assert plane(Obstacle(name="slope", shape="box", size=[3.0, 3.0, 0.1],
                          pose=Pose(xyz=[0.0, 0.0, -0.07], rpy=[0.2, 0.0, 0.0]))) is None
    assert plane(Obstacle(name="roof", shape="box", size=[3.0, 3.0, 0.1], pose=Pose(xyz=[0.0, 0.0, 1.5]))) is None


def test_the_sphere_checker_from_the_factory_gives_the_exact_verdicts(monkeypatch):
    robot = load_robot("hp20d")
    scene = paper_workspace()
    monkeypatch.delenv(CHECKER_ENV, raising=False)
    assert type(default_checker(robot, scene)) is SphereCollisionChecker  # auto: the sphere stage
    monkeypatch.setenv(CHECKER_ENV, "spheres")
    chk = default_checker(robot, scene)
    assert isinstance(chk, SphereCollisionChecker)
    ref = default_checker(robot, scene, kind="exact")
    assert type(ref) is CollisionChecker
    monkeypatch.setenv(CHECKER_ENV, "exact")
    assert type(default_checker(robot, scene)) is CollisionChecker
    monkeypatch.setenv(CHECKER_ENV, "bogus")
    with pytest.raises(InvalidRequest) as e:
        default_checker(robot, scene)
    assert e.value.field == CHECKER_ENV
    with pytest.raises(InvalidRequest) as e:
        default_checker(robot, scene, kind="fastest")
    assert e.value.field == "checker"
    rng = np.random.default_rng(12)
    Q = np.concatenate([robot.random_configurations(rng, 600), near_contact(ref, rng, 200)])
    assert np.array_equal(chk.is_valid_batch(Q), ref.is_valid_batch(Q))
    for a, b in zip(Q[:40], Q[40:80], strict=True):
        m1, m2 = chk.first_collision(a, b, 0.02), ref.first_collision(a, b, 0.02)
        assert (m1.valid, m1.fraction, m1.checks) == (m2.valid, m2.fraction, m2.checks)


def close_pair_urdf(tmp_path, gap: float = 0.01) -> dict[str, str]:
    """Two UR5 wrist meshes stacked along z, ``gap`` apart, the upper one turning about z: whatever the joint, the
    two links stay ``gap`` apart or more (a turn about z keeps every z), like the UR5's base and upper arm."""
    V = np.asarray(coal.MeshLoader().load(str(WRIST_MESH), np.ones(3)).vertices())
    dz = float(V[:, 2].max() - V[:, 2].min()) + gap
    text = f"""<?xml version="1.0"?>
<robot name="close_pair">
  <link name="base"><collision><geometry><mesh filename="{WRIST_MESH}"/></geometry></collision></link>
  <link name="top"><collision><origin xyz="0 0 {dz!r}"/><geometry><mesh filename="{WRIST_MESH}"/></geometry>
  </collision></link>
  <joint name="turn" type="revolute"><parent link="base"/><child link="top"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
</robot>
"""
    path = tmp_path / "close_pair.urdf"
    path.write_text(text)
    srdf = tmp_path / "close_pair.srdf"  # no pair disabled (a generated SRDF drops pairs that never collide)
    srdf.write_text('<?xml version="1.0"?>\n<robot name="close_pair"></robot>\n')
    return {"urdf": str(path), "srdf": str(srdf)}


def test_a_close_pair_is_settled_by_its_tight_covers(tmp_path):
    """Two links 10 mm apart on every configuration (the UR5 base and upper arm: 6-16 mm): the default covers touch on
    most of them (a fit sticks out by up to ~2.5 x its 6 mm tolerance where its 48 spheres do not suffice), so
    the checker fits tight covers where the links face each other, and then the spheres alone settle the pair; the
    tight covers contain their meshes and the verdicts stay the exact checker's."""
    robot = load_robot(close_pair_urdf(tmp_path))
    checker = SphereCollisionChecker(robot, Scene())
    exact = CollisionChecker(robot, Scene())
    stage = checker.stage
    assert checker.refined_pairs == [("base_0", "top_0")] and checker.persistent_pairs == []
    rng = np.random.default_rng(5)
    Q = robot.random_configurations(rng, 300)
    assert stage.pair_touch(Q, stage.all_self_pairs)[:, 0].mean() > 0.5  # the default covers cannot tell
    _, out, _, _ = stage.classify(Q)
    assert (out == 0).mean() >= 0.9
    assert exact.is_valid_batch(Q).all()  # free everywhere: the gap never closes
    assert np.array_equal(checker.is_valid_batch(Q), exact.is_valid_batch(Q))
    _assert_tight_copies_contain(checker, rng)


def test_fast_winding_numbers_match_the_exact_sum():
    """The compiled winding numbers (far triangle groups as dipoles) stay within 0.01 of the exact sum and put the
    same points inside, on the UR5 wrist mesh and on points around it."""
    from servoplan.robot.checking.proxy import mesh_triangles
    from servoplan.robot.checking.spheres import winding_numbers, winding_numbers_exact

    tris = mesh_triangles(coal.MeshLoader().load(str(WRIST_MESH), np.ones(3)))
    V = tris.reshape(-1, 3)
    rng = np.random.default_rng(3)
    C = rng.uniform(V.min(axis=0) - 0.02, V.max(axis=0) + 0.02, size=(400, 3))
    fast, ref = winding_numbers(C, tris), winding_numbers_exact(C, tris)
    assert np.abs(fast - ref).max() < 0.01
    assert np.array_equal(fast > 0.5, ref > 0.5) and 0 < (ref > 0.5).sum() < C.shape[0]


def test_the_compiled_cover_fit_matches_the_numpy_reference(monkeypatch):
    """The fit's compiled steps choose what their NumPy references choose, on the UR5 wrist mesh subdivided as a
    tight cover subdivides it: the enclosing ball, the farthest-point seeds, the nearest-vertex distances (k-d tree)
    and the greedy set cover (each candidate's held triangles through a vertex grid, against the dense (V, k)
    matrix): the same candidates in the same order, owning the same triangles."""
    from servoplan.robot.checking.proxy import mesh_triangles, subdivide_triangles

    tris = subdivide_triangles(mesh_triangles(coal.MeshLoader().load(str(WRIST_MESH), np.ones(3))), 0.004)
    V, inv = np.unique(np.round(tris.reshape(-1, 3), 12), axis=0, return_inverse=True)
    T = inv.reshape(-1, 3)
    rng = np.random.default_rng(7)
    cent = tris.mean(axis=1)
    C = cent[rng.choice(cent.shape[0], 600, replace=False)] + rng.normal(scale=0.01, size=(600, 3))
    assert V.shape[0] > 5000 and C.shape[0] * V.shape[0] > 1 << 20  # (the k-d tree's branch)
    fast = (spheres.enclosing_ball(V), spheres.farthest_points(cent, 200), spheres._min_dist(C, V))
    rho = fast[2] + rng.uniform(0.001, 0.008, size=C.shape[0])
    owner = np.full(T.shape[0], -1, dtype=np.int64)
    chosen = spheres._sparse_cover(C, rho, V, T, 40, owner)
    monkeypatch.setattr(spheres, "HAVE_NUMBA", False)
    c_ref, r_ref = spheres.enclosing_ball(V)
    assert np.allclose(fast[0][0], c_ref, atol=1e-12) and fast[0][1] == pytest.approx(r_ref, abs=1e-12)
    assert np.array_equal(fast[1], spheres.farthest_points(cent, 200))
    assert np.allclose(fast[2], spheres._min_dist(C, V), atol=1e-12)
    owner_ref = np.full(T.shape[0], -1, dtype=np.int64)
    chosen_ref = spheres._greedy_cover(spheres._inside(C, V, rho), T, 40, owner_ref)
    assert len(chosen_ref) >= 8 and chosen == chosen_ref
    assert np.array_equal(owner, owner_ref) and 0 < (owner >= 0).sum() < T.shape[0]


def test_the_compiled_pair_touch_and_floor_heights_match_the_numpy_reference(monkeypatch):
    """What every process that builds a checker recomputes: which robot-robot pairs' spheres touch on random
    configurations (the UR5's pairs, ranked and tightened from it) and the lowest vertex of each triangle over the
    floor (``plane_near``); compiled, equal to the NumPy reference."""
    from servoplan.robot.checking.proxy import mesh_triangles

    stage = SphereCollisionChecker(load_robot("ur5"), Scene()).stage
    rng = np.random.default_rng(11)
    Q = stage.random_in_limits(rng, 64)
    tris = mesh_triangles(coal.MeshLoader().load(str(WRIST_MESH), np.ones(3)))
    Z = _unit(rng, 40)
    h = rng.uniform(-0.5, 0.5, size=40)
    touch, low = stage.pair_touch(Q, stage.all_self_pairs), spheres._lowest_vertex(tris, Z, h)
    monkeypatch.setattr(spheres, "HAVE_NUMBA", False)
    assert np.array_equal(touch, stage.pair_touch(Q, stage.all_self_pairs))
    assert 0 < touch.mean() < 1 and touch.any(axis=0).sum() > 1
    assert np.allclose(low, spheres._lowest_vertex(tris, Z, h), atol=1e-12) and low.shape == (40, tris.shape[0])


@pytest.mark.parametrize("name", ["hp20d", "ur5"])
def test_interval_pads_bound_every_sphere_they_enclose(name):
    """``interval_flags``' pads (one product with ``_pad_matrix``) give each fine sphere exactly its lever's pad and
    each coarse sphere at least the largest pad of what it encloses (``_pad_buffer``'s exact maxima), set by set."""
    robot = load_robot(name)
    st = SphereCollisionChecker(robot, Scene()).stage
    levers, _, _ = st._relative_groups()
    S = st.kcover.n_spheres
    rng = np.random.default_rng(5)
    for _ in range(20):
        D = rng.uniform(-1.0, 1.0, robot.nq) * (rng.uniform(size=robot.nq) > 0.3)
        exact = np.concatenate([st._pad_buffer(L @ np.abs(D)) for L in [st.sphere_lever()] + list(levers)])
        got = st._unit_pads(D)
        assert got.shape == exact.shape
        width = exact.shape[0] // (len(levers) + 1)
        fine = (np.arange(exact.shape[0]) % width) < S
        assert np.allclose(got[fine], exact[fine], rtol=1e-12, atol=1e-15)
        assert np.all(got >= exact - 1e-15)
        assert got[~fine].max() > 0  # the coarse spheres are padded too


def test_valid_runs_gives_the_exact_verdicts_up_to_each_runs_first_collision(robot_case):
    """``valid_runs`` over edges' points (runs in walking order): the exact verdict of every row up to and including
    its run's first invalid row, no row behind it called valid wrongly, fewer coal settles than ``is_valid_batch``
    (rows behind a collision of their run are skipped), every row counted; out-of-limits rows end their run."""
    robot, _, exact, spheres, Q = robot_case
    rng = np.random.default_rng(31)
    A, B = Q[rng.integers(len(Q), size=60)], Q[rng.integers(len(Q), size=60)]
    t = np.linspace(0.0, 1.0, 12)[1:]
    P = (A[:, None, :] + t[None, :, None] * (B - A)[:, None, :]).reshape(-1, robot.nq)
    runs = np.repeat(np.arange(60), t.size)
    P[5] = robot.upper + 0.1  # outside the limits: invalid, and its run's first invalid row
    truth = exact.is_valid_batch(P)
    spheres.reset_counters()
    ok = spheres.valid_runs(P, runs)
    settled = spheres.sphere_counters.exact_configs
    assert spheres.counters.configs == P.shape[0]
    for r in range(60):
        rows = np.flatnonzero(runs == r)
        bad = rows[~truth[rows]]
        upto = rows[rows <= bad[0]] if bad.size else rows
        assert np.array_equal(ok[upto], truth[upto])
    assert not (ok & ~truth).any()
    assert not ok[5] and (~truth).sum() > 60  # colliding runs, several rows behind their first collision
    spheres.reset_counters()
    spheres.is_valid_batch(P)
    assert settled < spheres.sphere_counters.exact_configs
    with pytest.raises(InvalidRequest) as err:
        spheres.valid_runs(P, runs[:-1])
    assert err.value.field == "runs"
