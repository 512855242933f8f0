"""FastCollisionChecker gives the plain mesh checker's verdicts on MBM configurations and motions."""

from __future__ import annotations

import json

import numpy as np
import pytest

from servoplan.bench.mbm import default_mbm_dir
from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions
from servoplan.robot.checking.mesh import FastCollisionChecker, FastOptions
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Scene

MBM = default_mbm_dir()  # the vendored MotionBenchMaker data (bench/data/mbm)
SCENARIOS = ("table_pick", "table_under_pick", "box", "bookshelf_small", "bookshelf_tall", "bookshelf_thin", "cage")
PLAIN = CollisionOptions(broad_phase=False)


def mbm_configurations(robot, d: dict, rng: np.random.Generator, n_random: int, n_near: int) -> np.ndarray:
    """Start, goal, uniform samples and samples near the goal and start (clipped to the limits)."""
    s, g = np.asarray(d["start"], float), np.asarray(d["goal"], float)
    near = [g + rng.normal(0, sig, (n_near, robot.nq)) for sig in (0.02, 0.08)]
    near.append(s + rng.normal(0, 0.1, (n_near // 2, robot.nq)))
    Q = np.vstack([s, g, robot.random_configurations(rng, n_random), *near])
    return np.clip(Q, robot.lower, robot.upper)


@pytest.fixture(scope="module")
def scenes():
    """(robot name, robot, scene, problem) for problem 0003 of every scenario of both robots."""
    out = []
    for name in ("ur5", "panda"):
        robot = None
        for sc in SCENARIOS:
            p = MBM / name / sc / "0003.json"
            d = json.loads(p.read_text())
            if robot is None:
                robot = load_robot(d["robot"], p.parent)
            out.append((name, robot, Scene.from_json(d["scene"]), d))
    return out


@pytest.fixture(scope="module")
def checkers(scenes):
    """(plain, fast) checker pairs; one proxy fit per robot shared by its scenes."""
    pairs = []
    proxies = {}
    for name, robot, scene, d in scenes:
        fast = FastCollisionChecker(robot, scene, proxies=proxies.get(name))
        proxies[name] = fast.proxies
        pairs.append((CollisionChecker(robot, scene, PLAIN), fast, robot, d))
    return pairs


def test_zero_disagreements_on_20000_mbm_configurations(checkers) -> None:
    rng = np.random.default_rng(11)
    total = 0
    for plain, fast, robot, d in checkers:
        Q = mbm_configurations(robot, d, rng, n_random=620, n_near=330)
        ref = np.array([plain.is_valid(q) for q in Q])
        batch = fast.is_valid_batch(Q)
        single = np.array([fast.is_valid(q) for q in Q[::5]])
        proxied = fast.is_valid_batch_proxies(Q[1::2])
        assert (batch == ref).all(), np.nonzero(batch != ref)[0]
        assert (single == ref[::5]).all()
        assert (proxied == ref[1::2]).all(), np.nonzero(proxied != ref[1::2])[0]
        assert ref.any() and not ref.all()  # both verdicts occur
        total += Q.shape[0]
    assert total >= 20_000


@pytest.mark.parametrize("skip", [False, True])
def test_motion_checks_agree_with_the_plain_checker(checkers, skip: bool) -> None:
    rng = np.random.default_rng(12)
    for plain, fast0, robot, d in checkers[::2] if not skip else checkers[1::2]:
        fast = FastCollisionChecker(robot, fast0.scene, fast=FastOptions(skip_steps=skip), proxies=fast0.proxies)
        s, g = np.asarray(d["start"], float), np.asarray(d["goal"], float)
        ends = [(s, g), (g, s)]
        ends += [(g, np.clip(g + rng.normal(0, 0.3, robot.nq), robot.lower, robot.upper)) for _ in range(2)]
        ends += [(s, robot.random_configurations(rng, 1)[0])]
        for q0, q1 in ends:
            a = plain.first_collision(q0, q1, 0.01)
            b = fast.first_collision(q0, q1, 0.01)
            assert a.valid == b.valid
            if not a.valid:
                assert np.allclose(a.first_invalid, b.first_invalid) and a.fraction == b.fraction
                assert np.allclose(a.last_valid, b.last_valid)
            assert fast.check_motion(q0, q1, 0.01) == a.valid


def test_dense_motion_step_never_misses_a_dense_collision(checkers) -> None:
    rng = np.random.default_rng(13)
    for k, (plain, fast0, robot, d) in enumerate(checkers[::3]):
        fast = FastCollisionChecker(robot, fast0.scene, fast=FastOptions(motion_step=0.005, skip_steps=k % 2 == 0),
                                    proxies=fast0.proxies)
        assert not fast.exact_motions  # a grid test: planners keep sampling points themselves
        g = np.asarray(d["goal"], float)
        for _ in range(4):
            q1 = np.clip(g + rng.normal(0, 0.25, robot.nq), robot.lower, robot.upper)
            ok = fast.check_motion(g, q1, 0.05)  # the coarse request is refined to 0.005
            if ok:
                assert plain.check_motion(g, q1, 0.005)


def test_step_skipping_saves_checks_in_free_space(checkers) -> None:
    plain, fast0, robot, d = checkers[0]
    fast = FastCollisionChecker(robot, fast0.scene, fast=FastOptions(skip_steps=True), proxies=fast0.proxies)
    q0 = np.asarray(d["start"], float)
    rng = np.random.default_rng(14)
    free = [q for q in robot.random_configurations(rng, 400) if plain.is_valid(q)]
    best = min(free, key=lambda q: np.abs(q - q0).max())
    q1 = q0 + 0.3 * (best - q0)
    a, b = plain.first_collision(q0, q1, 0.005), fast.first_collision(q0, q1, 0.005)
    assert a.valid == b.valid
    if a.valid:
        assert b.checks <= a.checks


def test_bad_input_names_the_field(checkers) -> None:
    _, fast, robot, _ = checkers[0]
    with pytest.raises(InvalidRequest) as e:
        fast.is_valid([0.0] * (robot.nq + 1))
    assert e.value.field == "q"
    with pytest.raises(InvalidRequest) as e:
        fast.first_collision(np.zeros(robot.nq), np.zeros(robot.nq), step=-1)
    assert e.value.field == "step"
    with pytest.raises(InvalidRequest) as e:
        FastOptions(margin=-1.0)
    assert e.value.field == "fast.margin"
    with pytest.raises(InvalidRequest) as e:
        FastOptions(motion_step=0.0)
    assert e.value.field == "fast.motion_step"
    with pytest.raises(InvalidRequest) as e:
        FastOptions(manager="quadtree")
    assert e.value.field == "fast.manager"
    assert fast.fast_manager in ("naive", "ssap", "dynamic_aabb")


@pytest.mark.parametrize("floor_shape", ["box", "halfspace"])
def test_hp20d_paper_workspace_unaligned_joints_and_floor(floor_shape: str) -> None:
    from servoplan.robot.scene import paper_workspace

    robot = load_robot("hp20d")
    scene = paper_workspace()
    plain = CollisionChecker(robot, scene, CollisionOptions(broad_phase=False, floor_shape=floor_shape))
    fast = FastCollisionChecker(robot, scene, CollisionOptions(floor_shape=floor_shape),
                                fast=FastOptions(skip_steps=True))
    rng = np.random.default_rng(21)
    Q = robot.random_configurations(rng, 800)
    ref = np.array([plain.is_valid(q) for q in Q])
    assert ref.any() and not ref.all()
    assert (fast.is_valid_batch(Q) == ref).all()
    assert (fast.is_valid_batch_proxies(Q) == ref).all()
    free = Q[ref]
    for q0, q1 in zip(free[:15], Q[-15:], strict=True):
        a, b = plain.first_collision(q0, q1, 0.01), fast.first_collision(q0, q1, 0.01)
        assert a.valid == b.valid
        if not a.valid:
            assert np.allclose(a.first_invalid, b.first_invalid)


def _mesh_triangle_indices(geom) -> np.ndarray:
    return np.array([[geom.tri_indices(i)[k] for k in range(3)] for i in range(int(geom.num_tris))])


def test_hulls_contain_their_meshes_and_obb_copies_keep_the_triangles(checkers) -> None:
    import coal

    from servoplan.robot.checking.mesh import hull_geometry_model, obb_mesh

    for _, fast, _, _ in (checkers[0], checkers[-1]):  # one UR5 and one Panda scene
        gm = fast.geometry_model
        hm = hull_geometry_model(gm)
        assert len(hm.geometryObjects) == len(gm.geometryObjects)
        assert [(p.first, p.second) for p in hm.collisionPairs] == [(p.first, p.second) for p in gm.collisionPairs]
        meshes = 0
        for g, h in zip(gm.geometryObjects, hm.geometryObjects, strict=True):
            assert h.parentJoint == g.parentJoint and np.allclose(h.placement.homogeneous, g.placement.homogeneous)
            if not isinstance(g.geometry, coal.BVHModelBase):
                assert type(h.geometry) is type(g.geometry)  # primitives are kept
                continue
            meshes += 1
            assert isinstance(h.geometry, coal.ConvexBase)
            V = np.asarray(g.geometry.vertices(), dtype=float)
            ident = coal.Transform3s()
            point = coal.Sphere(1e-9)
            for v in V[:: max(1, len(V) // 150)]:  # every mesh vertex lies in its hull (distance <= 0)
                res = coal.DistanceResult()
                coal.distance(h.geometry, ident, point, coal.Transform3s(np.eye(3), v), coal.DistanceRequest(), res)
                assert res.min_distance <= 1e-7, (g.name, res.min_distance)
            o = obb_mesh(g.geometry)
            assert isinstance(o, coal.BVHModelOBB)
            assert np.array_equal(np.asarray(o.vertices()), V)
            assert np.array_equal(_mesh_triangle_indices(o), _mesh_triangle_indices(g.geometry))
        assert meshes >= 10


def test_hull_certificate_is_sound_and_does_most_of_the_work(checkers) -> None:
    """Hulls apart by more than the margin certify a configuration free: never a colliding one, most free ones."""
    import pinocchio as pin

    from servoplan.robot.checking.mesh import hull_geometry_model

    rng = np.random.default_rng(15)
    for plain, fast, robot, d in checkers[::3]:
        hm = hull_geometry_model(fast.geometry_model)
        hd = hm.createData()
        for req in hd.collisionRequests:
            req.security_margin = fast.fast.margin
        data = robot.model.createData()
        Q = mbm_configurations(robot, d, rng, n_random=100, n_near=100)
        ref = np.array([plain.is_valid(q) for q in Q])
        hull_free = np.array([not pin.computeCollisions(robot.model, data, hm, hd, q, True) for q in Q])
        assert not (hull_free & ~ref).any()  # a hull certificate on a colliding configuration would be a bug
        assert hull_free.sum() >= 0.6 * ref.sum()


def test_every_stage_option_gives_the_plain_verdicts(checkers, monkeypatch) -> None:
    from servoplan.robot.checking import mesh as fast_checker

    rng = np.random.default_rng(16)
    for plain, fast0, robot, d in checkers[1::4]:
        Q = mbm_configurations(robot, d, rng, n_random=150, n_near=100)
        ref = np.array([plain.is_valid(q) for q in Q])
        assert ref.any() and not ref.all()
        for opts in (FastOptions(obb=False), FastOptions(manager="ssap"), FastOptions(manager="dynamic_aabb")):
            fast = FastCollisionChecker(robot, fast0.scene, fast=opts, proxies=fast0.proxies)
            assert fast.fast_manager == ("naive" if opts.manager == "auto" else opts.manager)
            assert (np.array([fast.is_valid(q) for q in Q]) == ref).all(), opts
        for hull_first in (-1.0, 2.0):  # the hull pipeline's two stage orders: hull_all always first / never
            monkeypatch.setattr(fast_checker, "HULL_FIRST", hull_first)
            assert (np.array([fast0.is_valid(q) for q in Q]) == ref).all(), hull_first
        monkeypatch.undo()


def test_pipeline_options_name_the_field() -> None:
    for kwargs, name in (({"obb": "yes"}, "fast.obb"),
                         ({"manager": "sap"}, "fast.manager")):  # coal's SaP misses real contacts
        with pytest.raises(InvalidRequest) as e:
            FastOptions(**kwargs)
        assert e.value.field == name


def test_a_mesh_obstacle_gets_a_hull_and_an_obb_copy_too(checkers) -> None:
    plain0, fast0, robot, d = checkers[-1]  # a Panda scene
    scene = fast0.scene.to_json()
    mesh = MBM / "robots" / "panda" / "meshes" / "collision" / "link2.obj"
    scene["obstacles"].append({"name": "blob", "shape": "mesh", "mesh": str(mesh), "scale": [3, 3, 3],
                               "pose": {"xyz": [0.45, 0.1, 0.35], "rpy": [0.3, 0.2, 0.1]}})
    scene = Scene.from_json(scene)
    plain = CollisionChecker(robot, scene, PLAIN)
    fast = FastCollisionChecker(robot, scene, proxies=fast0.proxies)
    Q = mbm_configurations(robot, d, np.random.default_rng(17), n_random=300, n_near=200)
    ref = np.array([plain.is_valid(q) for q in Q])
    blob = [k for k, p in enumerate(plain.checked_pairs) if p.second == "obstacle/blob"]
    assert blob and ref.any() and not ref.all()
    assert (ref != np.array([plain0.is_valid(q) for q in Q])).sum() >= 10  # the blob decides some verdicts
    assert (np.array([fast.is_valid(q) for q in Q]) == ref).all()
