"""CollisionChecker: agreement with a brute-force per-pair coal check, broad phase vs all pairs, motions, input."""

from __future__ import annotations

import itertools
import math

import coal
import numpy as np
import pinocchio as pin
import pytest

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking.exact import (
    CollisionChecker,
    CollisionOptions,
    bisection_order,
    boundary_configurations,
    merge_tiling_boxes,
)
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Floor, Obstacle, Pose, Scene, paper_workspace


@pytest.fixture(scope="module")
def hp20d():
    return load_robot("hp20d")


@pytest.fixture(scope="module")
def ur5():
    return load_robot("ur5")


# ---------------------------------------------------------------- brute force reference
def _coal_shape(ob: Obstacle):
    if ob.shape == "box":
        return coal.Box(*ob.size)
    if ob.shape == "sphere":
        return coal.Sphere(ob.radius)
    return coal.Cylinder(ob.radius, ob.length)


class BruteForce:
    """An independent checker: our own list of pairs, one ``coal.collide`` per pair, floor as a half-space."""

    def __init__(self, robot, scene: Scene) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        # the robot's geometry from the URDF, merged capsules included, but with OUR pair list
        self.gm = robot.collision_model
        self.gd = self.gm.createData()
        objs = list(self.gm.geometryObjects)
        self.objs = objs
        link = [self.model.frames[g.parentFrame].name for g in objs]
        disabled = {frozenset(p) for p in robot.disabled_pairs}
        self.self_pairs = [
            (i, j)
            for i, j in itertools.combinations(range(len(objs)), 2)
            if objs[i].parentJoint != objs[j].parentJoint and frozenset((link[i], link[j])) not in disabled
        ]
        self.obstacles = [(_coal_shape(ob), ob.pose.matrix()) for ob in scene.collision_obstacles()]
        self.floor = None if scene.floor is None else coal.Halfspace(np.array([0.0, 0.0, 1.0]), scene.floor.z)
        self.req = coal.CollisionRequest()

    def _tf(self, M):
        if isinstance(M, np.ndarray):
            return coal.Transform3s(M[:3, :3], M[:3, 3])
        return coal.Transform3s(M.rotation, M.translation)

    def collides(self, q: np.ndarray) -> bool:
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateGeometryPlacements(self.model, self.data, self.gm, self.gd)
        tfs = [self._tf(self.gd.oMg[i]) for i in range(len(self.objs))]
        for i, j in self.self_pairs:
            if coal.collide(self.objs[i].geometry, tfs[i], self.objs[j].geometry, tfs[j], self.req,
                            coal.CollisionResult()):
                return True
        for i, g in enumerate(self.objs):
            for shape, T in self.obstacles:
                if coal.collide(g.geometry, tfs[i], shape, self._tf(T), self.req, coal.CollisionResult()):
                    return True
            if self.floor is not None and g.parentJoint != 0 and coal.collide(
                g.geometry, tfs[i], self.floor, coal.Transform3s(), self.req, coal.CollisionResult()
            ):
                return True
        return False


@pytest.mark.parametrize("name", ["hp20d", "ur5", "panda"])
def test_checker_agrees_with_brute_force_pairs(name, hp20d, ur5):
    robot = {"hp20d": hp20d, "ur5": ur5}.get(name) or load_robot(name)
    scene = paper_workspace()
    if name == "panda":  # the Panda's link1 capsule reaches down to its mounting plane: lower the floor
        scene = Scene(obstacles=scene.obstacles, target=scene.target, floor=Floor(z=-0.1))
    checker = CollisionChecker(robot, scene)
    brute = BruteForce(robot, scene)
    Q = robot.random_configurations(np.random.default_rng(11), 2000)
    ours = checker.is_valid_batch(Q)
    ref = np.array([not brute.collides(q) for q in Q])
    assert 0.1 < ref.mean() < 0.95  # both verdicts are well represented
    assert np.array_equal(ours, ref), np.nonzero(ours != ref)[0][:10]
    single = np.array([checker.is_valid(q) for q in Q[:300]])
    assert np.array_equal(single, ref[:300])


def _boundary_configs(checker: CollisionChecker, rng: np.random.Generator, n: int) -> np.ndarray:
    """Configurations within ~1e-3 rad of a collision boundary, judged by the plain all-pairs checker."""
    ref = CollisionChecker(checker.robot, checker.scene, CollisionOptions(broad_phase=False))
    return boundary_configurations(ref, rng, n, bisections=12)


@pytest.mark.parametrize("name", ["hp20d", "ur5"])
def test_broad_phase_agrees_with_all_pairs(name, hp20d, ur5):
    robot = {"hp20d": hp20d, "ur5": ur5}[name]
    scene = paper_workspace()
    rng = np.random.default_rng(5)
    broad = CollisionChecker(robot, scene)
    plain = CollisionChecker(robot, scene, CollisionOptions(broad_phase=False, threads=1))
    Q = np.vstack([robot.random_configurations(rng, 20_000), _boundary_configs(broad, rng, 1000)])
    ref = plain.is_valid_batch(Q)
    assert np.array_equal(broad.is_valid_batch(Q), ref)  # batched (2-thread pool)
    assert np.array_equal(np.array([broad.is_valid(q) for q in Q[::4]]), ref[::4])  # single
    # every broad-phase manager, batch back-end and the unmerged scene give the same verdicts
    variants = [CollisionOptions(manager=m, batch_mode="loop") for m in ("ssap", "dynamic_aabb", "naive")]
    variants += [CollisionOptions(batch_mode=b) for b in ("pool", "tree_pool", "auto")]
    variants += [CollisionOptions(merge_boxes=False)]
    for opts in variants:
        other = CollisionChecker(robot, scene, opts)
        assert np.array_equal(other.is_valid_batch(Q[:3000]), ref[:3000]), opts
    assert broad.batch_backend in ("loop", "pool", "tree_pool")


def _T(xyz, yaw=0.0):
    return Pose(xyz=list(xyz), rpy=[0.0, 0.0, yaw]).matrix()


def test_merge_tiling_boxes():
    wall = [(f"c{i}{k}", _T((1.0 + 0.2 * i, 0.5, 0.1 + 0.2 * k)), [0.2, 0.2, 0.2]) for i in range(2) for k in range(3)]
    (merged,) = merge_tiling_boxes(wall)
    name, T, size = merged
    assert name == "c00+5"
    np.testing.assert_allclose(size, [0.4, 0.2, 0.6])
    np.testing.assert_allclose(T[:3, 3], [1.1, 0.5, 0.3])
    gap = [("a", _T((0, 0, 0)), [0.2, 0.2, 0.2]), ("b", _T((0.21, 0, 0)), [0.2, 0.2, 0.2])]
    assert len(merge_tiling_boxes(gap)) == 2
    ell = [("a", _T((0, 0, 0)), [0.2] * 3), ("b", _T((0.2, 0, 0)), [0.2] * 3), ("c", _T((0, 0.2, 0)), [0.2] * 3)]
    assert len(merge_tiling_boxes(ell)) == 2
    turned = [("a", _T((0, 0, 0)), [0.2] * 3), ("b", _T((0.2, 0, 0), yaw=0.1), [0.2] * 3)]
    assert len(merge_tiling_boxes(turned)) == 2
    yaw = 0.3
    along = np.array([np.cos(yaw), np.sin(yaw), 0.0]) * 0.2
    rotated = [("a", _T((0, 0, 0), yaw), [0.2] * 3), ("b", _T(along, yaw), [0.2] * 3)]
    (one,) = merge_tiling_boxes(rotated)
    np.testing.assert_allclose(one[2], [0.4, 0.2, 0.2])
    np.testing.assert_allclose(one[1][:3, 3], along / 2, atol=1e-12)


def test_floor_halfspace_and_box_agree(hp20d):
    scene = paper_workspace()
    Q = hp20d.random_configurations(np.random.default_rng(2), 3000)
    a = CollisionChecker(hp20d, scene, CollisionOptions(floor_shape="box")).is_valid_batch(Q)
    b = CollisionChecker(hp20d, scene, CollisionOptions(floor_shape="halfspace")).is_valid_batch(Q)
    assert np.array_equal(a, b)


def test_zero_pose_is_free(hp20d, ur5):
    for scene in (Scene(), paper_workspace()):
        checker = CollisionChecker(hp20d, scene)
        assert checker.is_valid(np.zeros(6))
        assert checker.clearance(np.zeros(6)) > 0
    # the UR5's zero pose stretches the arm along the floor (tool0 at z = -0.005): free only without a floor
    assert CollisionChecker(ur5, Scene()).is_valid(np.zeros(6))
    assert not CollisionChecker(ur5, Scene(floor=Floor(z=0.0))).is_valid(np.zeros(6))
    home = np.array([0.0, -1.57, 1.2, -1.2, -1.57, 0.0])
    assert CollisionChecker(ur5, paper_workspace()).is_valid(home)


def test_floor_checked_for_links_but_not_base(hp20d):
    # base_link's box spans z 0..0.21: a floor at 0.1 cuts it, yet the zero pose stays valid
    high_floor = CollisionChecker(hp20d, Scene(floor=Floor(z=0.1)))
    assert high_floor.is_valid(np.zeros(6))
    # arm tilted forward and down (L = 1.3 rad): the wrist goes below the floor; free without a floor
    q = np.array([0.0, 1.3, 0.0, 0.0, 0.0, 0.0])
    assert not CollisionChecker(hp20d, Scene(floor=Floor(z=0.0))).is_valid(q)
    assert CollisionChecker(hp20d, Scene()).is_valid(q)


def test_obstacle_on_the_base_blocks_everything(hp20d):
    scene = Scene(obstacles=[Obstacle(name="crate", shape="box", size=[0.2, 0.2, 0.2], pose=Pose(xyz=[0, 0.2, 0.1]))])
    checker = CollisionChecker(hp20d, scene)
    assert checker.static_collision is not None
    assert not checker.is_valid(np.zeros(6))
    assert not checker.is_valid_batch(np.zeros((3, 6))).any()
    assert checker.clearance(np.zeros(6)) <= 0


def test_out_of_limits_is_invalid(hp20d):
    checker = CollisionChecker(hp20d, Scene())
    q = np.zeros(6)
    q[2] = hp20d.upper[2] + 1e-3
    assert not checker.is_valid(q)
    assert not checker.is_valid_batch(np.vstack([q, np.zeros(6)]))[0]
    assert checker.is_valid_batch(np.vstack([q, np.zeros(6)]))[1]


# ---------------------------------------------------------------- motions
def _wall_case(hp20d):
    # a small block in the path of the flange when joint S turns from 0 to 0.6 rad
    scene = Scene(obstacles=[Obstacle(name="wall", shape="box", size=[0.1, 0.1, 0.1], pose=Pose(xyz=[1.0, 0.3, 1.4]))])
    return CollisionChecker(hp20d, scene), np.zeros(6), np.array([0.6, 0, 0, 0, 0, 0])


def test_first_collision_returns_the_first_colliding_point(hp20d):
    checker, q0, q1 = _wall_case(hp20d)
    step = 0.01
    n = math.ceil(np.max(np.abs(q1 - q0)) / step)
    points = [q0 + (i / n) * (q1 - q0) for i in range(1, n + 1)]
    first = next(i for i, p in enumerate(points) if not checker.is_valid(p))
    assert 0 < first < n - 1  # the wall really is between the two configurations
    checker.reset_counters()
    res = checker.first_collision(q0, q1, step)
    assert not res.valid
    assert res.checks == first + 1
    np.testing.assert_allclose(res.first_invalid, points[first])
    np.testing.assert_allclose(res.last_valid, points[first - 1])
    assert res.fraction == pytest.approx((first + 1) / n)
    assert not checker.is_valid(res.first_invalid) and checker.is_valid(res.last_valid)
    assert checker.counters.configs == res.checks + 2 and checker.counters.motions == 1
    assert not checker.check_motion(q0, q1, step)
    # the reverse direction finds the wall from the other side
    back = checker.first_collision(q1, q0, step)
    assert not back.valid and back.first_invalid[0] > res.first_invalid[0]


def test_free_motion_counts_every_point(hp20d):
    checker, q0, _ = _wall_case(hp20d)
    q1 = np.array([-0.3, 0.1, 0, 0, 0.05, 0])
    res = checker.first_collision(q0, q1, 0.01)
    assert res.valid and res.first_invalid is None and res.fraction == 1.0
    assert res.checks == 30
    np.testing.assert_allclose(res.last_valid, q1)
    assert checker.check_motion(q0, q1, 0.01)
    same = checker.first_collision(q0, q0, 0.01)
    assert same.valid and same.checks == 1


def test_check_motion_agrees_with_first_collision_and_spends_fewer_checks(hp20d):
    checker = CollisionChecker(hp20d, paper_workspace())
    rng = np.random.default_rng(9)
    A = hp20d.random_configurations(rng, 400)
    A = A[checker.is_valid_batch(A)][:120]
    B = np.clip(A + rng.uniform(-0.6, 0.6, A.shape), hp20d.lower, hp20d.upper)
    walk = bisect = 0
    verdicts = []
    for a, b in zip(A, B, strict=True):
        res = checker.first_collision(a, b, 0.01)
        checker.reset_counters()
        ok = checker.check_motion(a, b, 0.01)
        assert ok == res.valid
        verdicts.append(ok)
        if not ok:
            walk += res.checks
            bisect += checker.counters.configs
    assert 0 < sum(verdicts) < len(verdicts)
    assert bisect < walk
    for n in (1, 2, 7, 64, 100, 5000):
        assert sorted(bisection_order(n)) == list(range(n))


def test_motion_leaving_the_limits_stops_at_the_limit(hp20d):
    checker = CollisionChecker(hp20d, Scene())
    q0 = np.zeros(6)
    q1 = np.zeros(6)
    q1[4] = hp20d.upper[4] + 0.05
    q0[4] = hp20d.upper[4] - 0.05
    res = checker.first_collision(q0, q1, 0.01)
    assert not res.valid
    assert res.first_invalid[4] > hp20d.upper[4] >= res.last_valid[4]
    assert not checker.check_motion(q0, q1, 0.01)


# ---------------------------------------------------------------- clearance, batches, counters
def test_clearance_sign_matches_validity(hp20d):
    scene = paper_workspace()
    checker = CollisionChecker(hp20d, scene)
    Q = hp20d.random_configurations(np.random.default_rng(3), 300)
    valid = checker.is_valid_batch(Q)
    d = np.array([checker.clearance(q) for q in Q])
    assert np.all(d[valid] > 0)
    assert np.all(d[~valid] <= 0)
    wall, q0, q1 = _wall_case(hp20d)
    res = wall.first_collision(q0, q1, 0.01)
    assert 0 < wall.clearance(res.last_valid) < 0.05
    assert wall.clearance(res.first_invalid) <= 0


def test_batch_matches_single_and_counts(hp20d):
    checker = CollisionChecker(hp20d, paper_workspace())
    Q = hp20d.random_configurations(np.random.default_rng(4), 500)
    checker.reset_counters()
    batch = checker.is_valid_batch(Q)
    assert checker.counters.configs == 500
    single = np.array([checker.is_valid(q) for q in Q])
    assert np.array_equal(batch, single)
    assert checker.counters.configs == 1000 and checker.counters.time_s > 0
    assert checker.is_valid_batch(np.zeros((0, 6))).shape == (0,)
    checker.reset_counters()
    assert checker.counters.configs == 0 and checker.counters.motions == 0


def test_properties_and_obstacle_vertices(hp20d):
    scene = paper_workspace()
    checker = CollisionChecker(hp20d, scene)
    assert checker.nq == 6
    np.testing.assert_allclose(checker.lower, hp20d.lower)
    np.testing.assert_allclose(checker.upper, hp20d.upper)
    V = checker.obstacle_vertices()
    assert V.shape == (8 * len(scene.collision_obstacles()), 3)
    kinds = {p.kind for p in checker.checked_pairs}
    assert kinds == {"self", "obstacle", "floor"}
    assert not any(p.first_link == "base_link" and p.kind == "floor" for p in checker.checked_pairs)


CUBE_OBJ = "\n".join(
    [f"v {x} {y} {z}" for z in (-0.1, 0.1) for x, y in ((-0.1, -0.1), (0.1, -0.1), (0.1, 0.1), (-0.1, 0.1))]
    + [f"f {a} {b} {c}" for a, b, c in ((1, 3, 2), (1, 4, 3), (5, 6, 7), (5, 7, 8), (1, 2, 6), (1, 6, 5),
                                        (2, 3, 7), (2, 7, 6), (3, 4, 8), (3, 8, 7), (4, 1, 5), (4, 5, 8))]
) + "\n"


def test_mesh_obstacle_matches_the_same_box(hp20d, tmp_path):
    (tmp_path / "cube.obj").write_text(CUBE_OBJ)
    pose = Pose(xyz=[0.9, 0.2, 1.2], rpy=[0.1, 0.2, 0.3])
    mesh = Scene(obstacles=[Obstacle(name="m", shape="mesh", mesh="cube.obj", scale=[2, 2, 2], pose=pose)])
    box = Scene(obstacles=[Obstacle(name="b", shape="box", size=[0.4, 0.4, 0.4], pose=pose)])
    Q = hp20d.random_configurations(np.random.default_rng(6), 1500)
    a = CollisionChecker(hp20d, mesh, base_dir=tmp_path).is_valid_batch(Q)
    b = CollisionChecker(hp20d, box).is_valid_batch(Q)
    free = CollisionChecker(hp20d, Scene()).is_valid_batch(Q)
    assert np.array_equal(a, b) and (free & ~b).sum() > 20  # many configurations hit the obstacle itself
    with pytest.raises(InvalidRequest) as e:
        CollisionChecker(hp20d, mesh)  # relative to the working directory: not there
    assert e.value.field == "scene.obstacles[0].mesh"
    (tmp_path / "junk.obj").write_text("not a mesh at all")
    junk = Scene(obstacles=[Obstacle(name="j", shape="mesh", mesh=str(tmp_path / "junk.obj"))])
    with pytest.raises(InvalidRequest) as e:
        CollisionChecker(hp20d, junk)
    assert e.value.field == "scene.obstacles[0].mesh"


# ---------------------------------------------------------------- bad input
def test_bad_vectors_name_the_field(hp20d):
    checker = CollisionChecker(hp20d, Scene())
    with pytest.raises(InvalidRequest) as e:
        checker.is_valid([0.0] * 5)
    assert e.value.field == "q"
    with pytest.raises(InvalidRequest) as e:
        checker.is_valid([0.0, float("nan"), 0, 0, 0, 0])
    assert e.value.field == "q[1]"
    with pytest.raises(InvalidRequest) as e:
        checker.is_valid(["a"] * 6)
    assert e.value.field == "q"
    with pytest.raises(InvalidRequest) as e:
        checker.first_collision(np.zeros(6), [0, 0, float("inf"), 0, 0, 0])
    assert e.value.field == "q1"
    with pytest.raises(InvalidRequest) as e:
        checker.first_collision(np.zeros(6), np.zeros(6), step=0.0)
    assert e.value.field == "step"
    with pytest.raises(InvalidRequest) as e:
        checker.is_valid_batch(np.zeros((4, 5)))
    assert e.value.field == "Q"
    bad = np.zeros((3, 6))
    bad[2, 4] = np.nan
    with pytest.raises(InvalidRequest) as e:
        checker.is_valid_batch(bad)
    assert e.value.field == "Q[2][4]"
    bad[2, 4] = 0.0
    bad[1, 0] = -np.inf  # the finiteness test runs only when some row is outside the limits: as this one is
    with pytest.raises(InvalidRequest) as e:
        checker.is_valid_batch(bad)
    assert e.value.field == "Q[1][0]"
    assert checker.is_valid_batch(bad[[0, 2]].tolist()).tolist() == [True, True]  # lists are accepted
    with pytest.raises(InvalidRequest) as e:
        checker.clearance([np.nan] * 6)
    assert e.value.field == "q"


def test_negative_shape_size_is_rejected():
    data = {"obstacles": [{"name": "b", "shape": "box", "size": [0.2, -0.1, 0.3], "pose": {"xyz": [1, 0, 0]}}]}
    with pytest.raises(InvalidRequest) as e:
        Scene.from_json(data)
    assert e.value.field.startswith("scene.obstacles[0].size")
    data = {"obstacles": [{"name": "s", "shape": "sphere", "radius": -1, "pose": {"xyz": [1, 0, 0]}}]}
    with pytest.raises(InvalidRequest) as e:
        Scene.from_json(data)
    assert e.value.field == "scene.obstacles[0].radius"


def test_bad_options_name_the_field():
    with pytest.raises(InvalidRequest) as e:
        CollisionOptions(threads=0)
    assert e.value.field == "options.threads"
    with pytest.raises(InvalidRequest) as e:
        CollisionOptions(manager="octree")
    assert e.value.field == "options.manager"
    with pytest.raises(InvalidRequest) as e:
        CollisionOptions(floor_shape="plane")
    assert e.value.field == "options.floor_shape"
    CollisionOptions()  # the defaults are valid


# ---------------------------------------------------------------- history-free verdicts and the per-pair hook
@pytest.mark.parametrize("name", ["hp20d", "ur5"])
def test_verdicts_do_not_depend_on_the_queries_before_and_pairs_alone_agree(name, hp20d, ur5):
    """Near-contact configurations get the same verdict whatever was checked before (forwards, backwards, or as the
    first query of a fresh checker), and ``collides_pairs`` over every pair, or over the pairs in contact alone, gives
    the whole-configuration verdict. (Pinocchio's requests reuse the last GJK guess unless told not to: 3 of 4 000
    such HP20D configurations flipped with the order before the fix.)"""
    robot = hp20d if name == "hp20d" else ur5
    scene = paper_workspace() if name == "hp20d" else Scene(obstacles=[
        Obstacle(name="block", shape="box", size=[0.3, 0.25, 0.3], pose=Pose(xyz=[0.45, 0.1, 0.3]))],
        floor=Floor(z=-0.05))
    ref = CollisionChecker(robot, scene)
    rng = np.random.default_rng(31)
    Q = np.concatenate([robot.random_configurations(rng, 150), boundary_configurations(ref, rng, 250, 24)])
    forwards = np.array([ref._cc(q, True) for q in Q])
    backwards = CollisionChecker(robot, scene)
    assert np.array_equal(np.array([backwards._cc(q, True) for q in Q[::-1]])[::-1], forwards)
    fresh = [CollisionChecker(robot, scene) for _ in range(6)]
    assert [c.in_collision(q) for c, q in zip(fresh, Q[-6:], strict=True)] == forwards[-6:].tolist()
    per_pair = CollisionChecker(robot, scene)
    every = np.arange(len(per_pair.geometry_model.collisionPairs))
    assert np.array_equal(np.array([per_pair.collides_pairs(q, every) for q in Q]), forwards)
    hits = np.flatnonzero(forwards)[:40]
    for i in hits:  # the pairs in contact alone decide; the others alone say free
        touching = [k for k, p in enumerate(ref.checked_pairs) if p in ref.colliding_pairs(Q[i])]
        assert per_pair.collides_pairs(Q[i], touching)
        assert not per_pair.collides_pairs(Q[i], np.setdiff1d(every, touching))
    assert forwards.any() and not forwards.all()
