"""Sphere proxies: they cover the meshes, their distance bounds are exact for primitives, the lever bound holds."""

from __future__ import annotations

import json

import coal
import numpy as np
import pinocchio as pin
import pytest

from servoplan.bench.mbm import default_mbm_dir
from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.checking.proxy import (
    ProxyOptions,
    fit_geometry_spheres,
    fit_obstacle_proxies,
    fit_robot_proxies,
    mesh_triangles,
    point_obstacle_distance,
    subdivide_triangles,
)
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Scene

MBM = default_mbm_dir()  # the vendored MotionBenchMaker data (bench/data/mbm)


def _problem(robot: str, scenario: str = "bookshelf_small", idx: str = "0001") -> tuple:
    p = MBM / robot / scenario / f"{idx}.json"
    d = json.loads(p.read_text())
    return load_robot(d["robot"], p.parent), Scene.from_json(d["scene"]), d


@pytest.fixture(scope="module")
def ur5():
    return _problem("ur5")


@pytest.fixture(scope="module")
def panda():
    return _problem("panda")


def _surface_samples(tris: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    idx = rng.integers(0, tris.shape[0], n)
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    T = tris[idx]
    return T[:, 0] + u[:, None] * (T[:, 1] - T[:, 0]) + v[:, None] * (T[:, 2] - T[:, 0])


def test_subdivision_keeps_the_surface() -> None:
    rng = np.random.default_rng(0)
    tris = rng.normal(size=(20, 3, 3))
    sub = subdivide_triangles(tris, 0.1)
    area = lambda T: 0.5 * np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1).sum()  # noqa: E731
    assert sub.shape[0] > tris.shape[0]
    assert area(sub) == pytest.approx(area(tris), rel=1e-9)
    e = np.linalg.norm(np.stack([sub[:, 1] - sub[:, 0], sub[:, 2] - sub[:, 1], sub[:, 0] - sub[:, 2]], 1), axis=2)
    assert e.max() <= 0.1 + 1e-12


@pytest.mark.parametrize("which", ["ur5", "panda"])
def test_spheres_cover_every_mesh_point(which: str, request: pytest.FixtureRequest) -> None:
    robot, _, _ = request.getfixturevalue(which)
    rng = np.random.default_rng(1)
    opts = ProxyOptions()
    for g in robot.collision_model.geometryObjects:
        if not isinstance(g.geometry, coal.BVHModelBase):
            continue
        tris = mesh_triangles(g.geometry)
        pts = np.vstack([tris.reshape(-1, 3), _surface_samples(tris, rng, 3000)])
        for o in (opts, ProxyOptions(max_spheres=opts.self_spheres, target_radius=opts.self_target_radius),
                  ProxyOptions(max_spheres=1)):
            c, r = fit_geometry_spheres(g.geometry, o)
            assert c.shape[0] <= o.max_spheres
            inside = (np.linalg.norm(pts[:, None, :] - c[None], axis=2) <= r[None]).any(axis=1)
            assert inside.all(), g.name


def test_primitive_spheres_cover_the_solid() -> None:
    rng = np.random.default_rng(2)
    box = coal.Box(0.6, 0.1, 0.2)
    c, r = fit_geometry_spheres(box, ProxyOptions(max_spheres=8, target_radius=0.05))
    pts = rng.uniform(-1, 1, (5000, 3)) * np.array([0.3, 0.05, 0.1])
    assert (np.linalg.norm(pts[:, None] - c[None], axis=2) <= r[None]).any(axis=1).all()
    cyl = coal.Cylinder(0.05, 0.4)
    c, r = fit_geometry_spheres(cyl, ProxyOptions(max_spheres=8, target_radius=0.05))
    pts = rng.uniform(-1, 1, (5000, 3)) * np.array([0.05, 0.05, 0.2])
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= 0.05]
    assert (np.linalg.norm(pts[:, None] - c[None], axis=2) <= r[None]).any(axis=1).all()


def test_point_distances_match_coal(ur5) -> None:
    robot, scene, _ = ur5
    checker = CollisionChecker(robot, scene)
    gm = checker.geometry_model
    world = [i for i, g in enumerate(gm.geometryObjects) if g.parentJoint == 0 and g.name.startswith("obstacle/")]
    obs = fit_obstacle_proxies(gm, world)
    assert set(obs.kind.tolist()) >= {0, 1}  # boxes and cylinders in bookshelf_small
    rng = np.random.default_rng(3)
    P = rng.uniform([-0.5, -1.0, -0.6], [1.5, 1.0, 1.0], (300, 3))
    D = point_obstacle_distance(P, obs)
    tiny = coal.Sphere(1e-9)
    req = coal.DistanceRequest()
    for k, gi in enumerate(world):
        g = gm.geometryObjects[gi]
        tf_o = coal.Transform3s(g.placement.rotation, g.placement.translation)
        for i in range(0, 300, 7):
            res = coal.DistanceResult()
            d = coal.distance(tiny, coal.Transform3s(np.eye(3), P[i]), g.geometry, tf_o, req, res)
            if d > 1e-6:  # outside: our signed distance is the Euclidean distance
                assert D[i, k] == pytest.approx(d, abs=1e-6)
            else:
                assert D[i, k] <= 1e-6


@pytest.mark.parametrize("which", ["ur5", "panda"])
def test_lever_bounds_every_sphere_motion(which: str, request: pytest.FixtureRequest) -> None:
    robot, scene, _ = request.getfixturevalue(which)
    checker = CollisionChecker(robot, scene)
    nr = len(robot.collision_model.geometryObjects)
    px = fit_robot_proxies(robot.model, checker.geometry_model, nr)
    data = robot.model.createData()
    rng = np.random.default_rng(4)

    def centres(q: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(robot.model, data, q)
        out = []
        for g in range(nr):
            M = data.oMi[int(px.joint[g])]
            ok = np.isfinite(px.fine_radii[g])
            out.append(px.fine_centres[g][ok] @ np.asarray(M.rotation).T + np.asarray(M.translation))
        return out

    for _ in range(60):
        q0 = robot.random_configurations(rng, 1)[0]
        dq = rng.normal(0, 0.3, robot.nq)
        a, b = centres(q0), centres(q0 + dq)
        for g in range(nr):
            moved = np.linalg.norm(b[g] - a[g], axis=1).max()
            assert moved <= px.lever[g] @ np.abs(dq) + 1e-12


def test_options_are_validated() -> None:
    with pytest.raises(InvalidRequest) as e:
        ProxyOptions(max_spheres=0)
    assert e.value.field == "proxy.max_spheres"
    with pytest.raises(InvalidRequest) as e:
        ProxyOptions(target_radius=-1.0)
    assert e.value.field == "proxy.target_radius"


def _tetra(faces: list[list[int]]) -> coal.BVHModelOBBRSS:
    m = coal.BVHModelOBBRSS()
    m.beginModel(len(faces), 4)
    m.addVertices(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]))
    m.addTriangles(np.array(faces))
    m.endModel()
    return m


def test_mesh_triangles_are_read_once_per_mesh_and_never_mixed_up():
    """A mesh read again (through a new model object with the same content) gives the kept read-only triangles; a mesh
    with the same vertices and other faces gets its own."""
    from servoplan.robot.checking.proxy import mesh_triangles

    faces = [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]
    a = mesh_triangles(_tetra(faces))
    assert mesh_triangles(_tetra(faces)) is a and not a.flags.writeable
    other = mesh_triangles(_tetra([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]))
    assert other is not a and np.array_equal(other[0], a[3]) and np.array_equal(other[3], a[0])
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    assert np.array_equal(a, V[np.array(faces)])


def _mesh(V: np.ndarray, faces: list[list[int]]) -> coal.BVHModelOBBRSS:
    m = coal.BVHModelOBBRSS()
    m.beginModel(len(faces), V.shape[0])
    m.addVertices(V)
    m.addTriangles(np.array(faces))
    m.endModel()
    return m


def test_mesh_triangles_tell_apart_meshes_that_differ_only_between_the_compared_faces():
    """Same vertices, same face count, the same first, middle and last faces: a mesh whose other face differs is read
    on its own (its triangles are its own faces, not the first mesh's)."""
    from servoplan.robot.checking.proxy import mesh_triangles

    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0], [1, 1, 1.0], [2, 0, 1.0]])
    a_faces = [[0, 1, 2], [1, 2, 4], [0, 2, 3], [0, 1, 3], [3, 4, 5]]
    b_faces = [[0, 1, 2], [1, 4, 5], [0, 2, 3], [0, 1, 3], [3, 4, 5]]
    a = mesh_triangles(_mesh(V, a_faces))
    b = mesh_triangles(_mesh(V, b_faces))
    assert np.array_equal(a, V[np.array(a_faces)])
    assert np.array_equal(b, V[np.array(b_faces)])
    assert mesh_triangles(_mesh(V, a_faces)) is a
