"""The padded-clearance certificate: the displacement bounds hold, the margins reach the broad phase, and a padded
pass means a free interval."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions
from servoplan.robot.checking.swept import enclosing_shape
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Obstacle, Pose, Scene, paper_workspace


def _surface_points(geom: coal.CollisionGeometry, rng: np.random.Generator) -> np.ndarray:
    """Points on or inside ``geom`` in its own frame, including its extreme points."""
    if isinstance(geom, coal.BVHModelBase):
        return np.asarray(geom.vertices())
    if isinstance(geom, coal.Box):
        h = geom.halfSide
        return np.array([[sx * h[0], sy * h[1], sz * h[2]] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    if isinstance(geom, coal.Capsule):
        u = rng.normal(size=(32, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        ends = np.array([[0, 0, -geom.halfLength], [0, 0, geom.halfLength]])
        return np.concatenate([ends[0] + geom.radius * u, ends[1] + geom.radius * u])
    if isinstance(geom, coal.Cylinder):  # points on the two rims (the cylinder's extreme points)
        a = rng.uniform(0, 2 * np.pi, size=32)
        rim = np.stack([geom.radius * np.cos(a), geom.radius * np.sin(a), np.zeros(32)], axis=1)
        return np.concatenate([rim + [0, 0, -geom.halfLength], rim + [0, 0, geom.halfLength]])
    if isinstance(geom, coal.Sphere):
        u = rng.normal(size=(32, 3))
        return geom.radius * u / np.linalg.norm(u, axis=1, keepdims=True)
    raise AssertionError(type(geom))


def _world_points(robot, q: np.ndarray) -> dict[int, np.ndarray]:
    """Moving geometry index -> its extreme points in the world at ``q``."""
    model, gm = robot.model, robot.collision_model
    data, gd = model.createData(), gm.createData()
    pin.updateGeometryPlacements(model, data, gm, gd, q)
    out = {}
    for i, g in enumerate(gm.geometryObjects):
        if g.parentJoint == 0:
            continue
        P = _surface_points(g.geometry, np.random.default_rng(i))
        M = gd.oMg[i]
        out[i] = P @ M.rotation.T + M.translation
    return out


@pytest.mark.parametrize("name", ["hp20d", "ur5", "panda"])
def test_displacement_never_exceeds_the_lever_bound(name):
    robot = load_robot(name)
    checker = CollisionChecker(robot, Scene())
    sw = checker.swept_certifier()
    assert sw is not None
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(200):
        q = robot.random_configurations(rng, 1)[0]
        d = rng.uniform(-0.3, 0.3, size=robot.nq) * (rng.random(robot.nq) < 0.7)
        a, b = _world_points(robot, q), _world_points(robot, q + d)
        for i, A in a.items():
            moved = float(np.max(np.linalg.norm(b[i] - A, axis=1)))
            bound = float(sw.body_lever[i] @ np.abs(d))
            assert moved <= bound + 1e-9, (i, moved, bound)
            worst = max(worst, moved / max(bound, 1e-12))
    assert worst > 0.3  # the bound is not vacuous: some motions come close to it


def _scene_near_arm() -> Scene:
    obstacles = [Obstacle(name=f"b{i}", shape="box", size=[0.3, 0.3, 0.3], pose=Pose(xyz=xyz))
                 for i, xyz in enumerate([[0.9, 0.4, 0.9], [0.6, -0.6, 1.3], [1.1, 0.0, 0.3], [-0.5, 0.8, 1.0]])]
    return Scene(obstacles=obstacles)


def _checker_distances(checker: CollisionChecker, q: np.ndarray) -> np.ndarray:
    model, gm = checker.robot.model, checker.geometry_model
    data, gd = model.createData(), gm.createData()
    pin.computeDistances(model, data, gm, gd, q)
    return np.array([r.min_distance for r in gd.distanceResults])


@pytest.mark.parametrize("name", ["hp20d", "panda", "ur5"])
def test_every_pair_distance_changes_by_at_most_its_pair_bound(name):
    """Self pairs leave out their common joints, obstacle pairs carry their body's whole row: both must bound how
    fast the pair's distance changes (the certificate's whole argument)."""
    robot = load_robot(name)
    scene = _scene_near_arm() if name == "hp20d" else Scene(obstacles=[
        o.model_copy(update={"pose": Pose(xyz=[0.5 * v for v in o.pose.xyz])}) for o in _scene_near_arm().obstacles])
    checker = CollisionChecker(robot, scene)
    sw = checker.swept_certifier()
    assert sw.pair_lever.shape == (len(checker.geometry_model.collisionPairs), robot.nq)
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(60):
        q = robot.random_configurations(rng, 1)[0]
        d = rng.uniform(-0.2, 0.2, size=robot.nq) * (rng.random(robot.nq) < 0.7)
        change = np.abs(_checker_distances(checker, q + d) - _checker_distances(checker, q))
        bound = sw.pair_lever @ np.abs(d)
        assert np.all(change <= bound + 1e-6)  # (GJK on meshes: ~1e-7 m of noise; MARGIN_EPS covers it)
        live = bound > 1e-9
        worst = max(worst, float(np.max(change[live] / bound[live])))
    assert worst > 0.3  # the bound is not vacuous


def test_margins_follow_the_segment_direction():
    """A motion of the last joint alone gives the pairs of bodies it does not move only the floating-point slack."""
    from servoplan.robot.checking.swept import MARGIN_EPS

    robot = load_robot("hp20d")
    checker = CollisionChecker(robot, _scene_near_arm())
    sw = checker.swept_certifier()
    D = np.zeros(robot.nq)
    D[-1] = 0.5
    m = sw.margins(0, D)
    moved = sw.pair_lever[:, -1] > 0
    assert moved.any() and (~moved).any()
    assert np.allclose(m[~moved], MARGIN_EPS)
    assert np.all(m[moved] > MARGIN_EPS)
    # the half-width is the level's max-norm half-width: margins scale with the pair's own lever
    h = sw.max_half_width(0, D)
    assert h == pytest.approx(sw.half_widths[0] / 0.5)
    assert np.allclose(m[moved], h * 0.5 * sw.pair_lever[moved, -1] + MARGIN_EPS)


@pytest.mark.parametrize("manager", ["naive", "ssap", "none"])
def test_changed_margins_are_honoured_by_the_broad_phase(manager):
    """The margins change on every call, after the broad phase was built: its verdicts must equal pair-by-pair
    tests with the same margins (a broad phase that culled by the bare shapes would miss near pairs)."""
    robot = load_robot("ur5")
    scene = Scene(obstacles=[o.model_copy(update={"pose": Pose(xyz=[0.5 * v for v in o.pose.xyz])})
                             for o in _scene_near_arm().obstacles])
    opts = CollisionOptions(broad_phase=False) if manager == "none" else CollisionOptions(manager=manager)
    checker = CollisionChecker(robot, scene, opts)
    sw = checker.swept_certifier()
    model, gm = robot.model, checker.geometry_model
    data, gd = model.createData(), gm.createData()
    rng = np.random.default_rng(4)
    outcomes = set()
    for _ in range(120):
        q = robot.random_configurations(rng, 1)[0]
        D = rng.uniform(-1.0, 1.0, size=robot.nq)
        level = int(rng.integers(len(sw.half_widths)))
        got = bool(sw.free(level, q[None, :], D)[0])
        pin.computeDistances(model, data, gm, gd, q)
        dist = np.array([r.min_distance for r in gd.distanceResults])
        m = sw.margins(level, D)
        assert got == bool(np.all(dist >= m - 1e-7)) or np.min(np.abs(dist - m)) < 1e-5
        outcomes.add(got)
    assert outcomes == {True, False}


def test_threads_keep_their_own_margins():
    """Worker threads share a checker: each must test with the margins of its own segment."""
    import threading

    robot = load_robot("hp20d")
    checker = CollisionChecker(robot, paper_workspace())
    sw = checker.swept_certifier()
    rng = np.random.default_rng(6)
    Q = robot.random_configurations(rng, 300)
    Q = Q[checker.is_valid_batch(Q)]
    Ds = [rng.uniform(-2.0, 2.0, size=robot.nq) for _ in range(2)]
    serial = [sw.free(0, Q, D) for D in Ds]
    assert not np.array_equal(serial[0], serial[1])
    got: dict[int, list[np.ndarray]] = {0: [], 1: []}

    def work(i: int) -> None:
        for _ in range(20):
            got[i].append(sw.free(0, Q, Ds[i]))

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(2):
        assert all(np.array_equal(r, serial[i]) for r in got[i])


def test_mesh_pieces_contain_every_surface_point():
    """Points sampled on the triangles (not only the vertices) of each UR5 mesh lie in one of its pieces."""
    from servoplan.robot.checking.swept import mesh_pieces

    robot = load_robot("ur5")
    rng = np.random.default_rng(2)
    counts = []
    for g in robot.collision_model.geometryObjects:
        geom = g.geometry
        if not isinstance(geom, coal.BVHModelBase):
            continue
        V = np.asarray(geom.vertices())
        T = np.array([[geom.tri_indices(i)[k] for k in range(3)] for i in range(geom.num_tris)])
        w = rng.dirichlet(np.ones(3), size=T.shape[0])
        P = np.einsum("tk,tkd->td", w, V[T])  # one random point on each triangle
        inside = np.zeros(P.shape[0], dtype=bool)
        pieces = mesh_pieces(V, T)
        counts.append(len(pieces))
        for shape, M in pieces:
            local = (P - M.translation) @ M.rotation
            if isinstance(shape, coal.Capsule):
                z = np.clip(local[:, 2], -shape.halfLength, shape.halfLength)
                inside |= np.linalg.norm(local - np.stack([0 * z, 0 * z, z], axis=1), axis=1) <= shape.radius + 1e-9
            else:
                inside |= np.all(np.abs(local) <= shape.halfSide + 1e-9, axis=1)
        assert inside.all(), g.name
    assert max(counts) >= 3 and min(counts) == 1  # the long links were cut, the short ones were not


def test_enclosing_shape_contains_every_vertex():
    robot = load_robot("ur5")
    for g in robot.collision_model.geometryObjects:
        if not isinstance(g.geometry, coal.BVHModelBase):
            continue
        V = np.asarray(g.geometry.vertices())
        shape, M = enclosing_shape(V)
        local = (V - M.translation) @ M.rotation  # vertices in the shape's frame
        if isinstance(shape, coal.Capsule):
            z = np.clip(local[:, 2], -shape.halfLength, shape.halfLength)
            dist = np.linalg.norm(local - np.stack([0 * z, 0 * z, z], axis=1), axis=1)
            assert np.all(dist <= shape.radius + 1e-9)
        else:
            assert np.all(np.abs(local) <= shape.halfSide + 1e-9)


@pytest.mark.parametrize("name,scene", [("hp20d", "paper"), ("hp20d", "boxes"), ("ur5", "boxes")])
def test_a_padded_pass_means_the_interval_is_free(name, scene):
    robot = load_robot(name)
    sc = paper_workspace() if scene == "paper" else _scene_near_arm()
    if name == "ur5":
        sc = Scene(obstacles=[o.model_copy(update={"pose": Pose(xyz=[0.5 * v for v in o.pose.xyz])})
                              for o in sc.obstacles])
    checker = CollisionChecker(robot, sc, CollisionOptions(broad_phase=False))
    sw = checker.swept_certifier()
    rng = np.random.default_rng(11)
    passes = fails = 0
    for _ in range(300):
        q0 = robot.random_configurations(rng, 1)[0]
        D = rng.uniform(-0.4, 0.4, size=robot.nq)
        for level in range(len(sw.half_widths)):
            tau = min(0.5, sw.max_half_width(level, D))
            mid = q0 + 0.5 * D
            if not np.all((mid >= robot.lower) & (mid <= robot.upper)):
                continue
            # the interval [0.5 - tau, 0.5 + tau] of q0 -> q0 + D, densely
            ts = np.linspace(0.5 - tau, 0.5 + tau, 41)
            Q = q0 + ts[:, None] * D
            inside = np.all((robot.lower <= Q) & (robot.upper >= Q), axis=1)
            if sw.free(level, mid[None, :], D)[0]:
                passes += 1
                assert all(checker.is_valid(q) for q in Q[inside])
            else:
                fails += 1
    assert passes > 50 and fails > 50  # both outcomes exercised


def test_padded_tests_are_counted_with_their_time():
    checker = CollisionChecker(load_robot("hp20d"), paper_workspace())
    sw = checker.swept_certifier()
    Q = load_robot("hp20d").random_configurations(np.random.default_rng(2), 50)
    c0, t0 = checker.counters.configs, checker.counters.time_s
    sw.free(0, Q, np.full(Q.shape[1], 0.3))
    assert checker.counters.configs == c0 + 50 and checker.counters.time_s > t0
