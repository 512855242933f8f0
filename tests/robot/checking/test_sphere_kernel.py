"""The sphere kernel vectorised across configurations gives the flat NumPy reference's verdicts: ``flags`` equals
``flags_numpy`` and ``classify`` gives, per configuration, the reference's 0/1/2 and set of undecided pairs, on
seeded random and near-contact configurations of the HP20D, the MotionBenchMaker UR5 and Panda, and a user URDF,
in any block composition and scan order."""

from __future__ import annotations

import json

import numpy as np
import pytest

from servoplan.bench.mbm import default_mbm_dir, micro_configurations
from servoplan.bench.spheres import near_contact
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.checking.sphere_kernel import BLOCK, LANES, _nb_obst_bits, obstacle_rows
from servoplan.robot.checking.spheres import (
    BOX,
    CAPSULE,
    CYLINDER,
    HALFSPACE,
    SPHERE,
    ObstacleTable,
    SphereCollisionChecker,
    SphereOptions,
    SphereStage,
    fk_numpy,
    flags_numpy,
    obstacle_hits_numpy,
)
from servoplan.robot.model import example_robot_data_dir, load_robot
from servoplan.robot.scene import Floor, Obstacle, Pose, Scene, paper_workspace

MBM = default_mbm_dir()  # the vendored MotionBenchMaker data (bench/data/mbm)
WRIST_MESH = example_robot_data_dir() / "ur_description" / "meshes" / "ur5" / "collision" / "wrist2.stl"


def _user_robot(tmp_path):
    """A three-joint arm of our own: box, cylinder, sphere and a mesh (the UR5's wrist) as collision geometry, one
    prismatic joint."""
    text = f"""<?xml version="1.0"?>
<robot name="kernel_arm">
  <link name="base"><collision><geometry><box size="0.3 0.3 0.1"/></geometry></collision></link>
  <link name="upper">
    <collision><origin xyz="0 0 0.25"/><geometry><cylinder radius="0.05" length="0.5"/></geometry></collision>
    <collision><origin xyz="0 0 0.5"/><geometry><sphere radius="0.07"/></geometry></collision>
  </link>
  <link name="lower">
    <collision><origin xyz="0 0 0.1" rpy="0.3 0 0"/><geometry><mesh filename="{WRIST_MESH}"/></geometry></collision>
  </link>
  <link name="tip"><collision><origin xyz="0 0 0.05"/><geometry><box size="0.04 0.06 0.1"/></geometry></collision>
  </link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.05"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="upper"/><child link="lower"/><origin xyz="0 0 0.5"/>
    <axis xyz="0 1 0"/><limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="j3" type="prismatic"><parent link="lower"/><child link="tip"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 0 1"/><limit lower="0" upper="0.2" effort="1" velocity="1"/></joint>
</robot>
"""
    path = tmp_path / "kernel_arm.urdf"
    path.write_text(text)
    robot = load_robot({"urdf": str(path)})
    scene = Scene(obstacles=[
        Obstacle(name="block", shape="box", size=[0.2, 0.3, 0.2], pose=Pose(xyz=[0.35, 0.1, 0.6], rpy=[0, 0, 0.4])),
        Obstacle(name="ball", shape="sphere", radius=0.1, pose=Pose(xyz=[-0.3, 0.3, 0.7])),
        Obstacle(name="post", shape="cylinder", radius=0.05, length=0.8,
                 pose=Pose(xyz=[0.0, -0.35, 0.5], rpy=[0.3, 0, 0])),
        Obstacle(name="wrist", shape="mesh", mesh=str(WRIST_MESH), pose=Pose(xyz=[-0.3, -0.25, 0.8]))],
        floor=Floor(z=-0.06))
    return robot, scene, None


def _mbm(robot: str, scenario: str):
    p = MBM / robot / scenario / "0003.json"
    d = json.loads(p.read_text())
    return load_robot(d["robot"], p.parent), Scene.from_json(d["scene"]), d


CASES = ("hp20d", "mbm-ur5", "mbm-panda", "user")
COARSE = SphereOptions(max_spheres=8, tolerance=0.03, max_edge=0.2)
COARSE_REFINED = SphereOptions(max_spheres=16, tolerance=0.02, max_edge=0.2)


@pytest.fixture(scope="module", params=CASES)
def case(request, tmp_path_factory):
    """(name, sphere stage, configurations): 600 seeded random (MBM-style for the MBM robots) and 200 near-contact
    ones."""
    name = request.param
    if name == "hp20d":
        robot, scene, data = load_robot("hp20d"), paper_workspace(), None
    elif name == "mbm-ur5":
        robot, scene, data = _mbm("ur5", "cage")
    elif name == "mbm-panda":
        robot, scene, data = _mbm("panda", "bookshelf_small")
    else:
        robot, scene, data = _user_robot(tmp_path_factory.mktemp("urdf"))
    exact = CollisionChecker(robot, scene)
    if name == "mbm-ur5":
        # the kernel takes any cover: a coarse one (the default's mesh fit takes a minute from cold), refined for the
        # pairs that stay close as the checker does (appended geometries)
        stage = SphereStage(exact._model, exact.geometry_model, exact._n_robot_geoms, COARSE)
        stage.refine(stage.persistent_pairs(np.random.default_rng(0)), COARSE_REFINED)
        assert stage.kcover.n_geoms > stage.cover.n_geoms
    else:
        stage = SphereCollisionChecker(robot, scene).stage
    rng = np.random.default_rng(2201)
    Q = micro_configurations(robot, data, rng, 600) if data else robot.random_configurations(rng, 600)
    Qn = near_contact(exact, rng, 200, robot.lower, robot.upper, batch=64)
    return name, stage, np.concatenate([Q, Qn])


def classify_reference(stage, Q: np.ndarray) -> tuple[np.ndarray, list[set[int]]]:
    """The flat NumPy definition of ``classify``: per configuration 2 when some pair's fine spheres touch and its
    inner spheres prove the contact, else 1 (with the set of touching pairs, ``always`` included) when some pair
    touches or some pair is always left to coal, else 0; a robot-robot pair in a free cell of its table touches
    nothing."""
    cov, tb = stage.kcover, stage.table
    R, t = fk_numpy(stage.kin, Q)
    sj = cov.sphere_joint()
    W = np.einsum("nsij,sj->nsi", R[:, sj], cov.centre) + t[:, sj]
    ij = np.repeat(cov.geom_joint, cov.inner_stop - cov.inner_start)
    Wi = np.einsum("nsij,sj->nsi", R[:, ij], cov.inner_centre) + t[:, ij] if ij.size else np.zeros((len(Q), 0, 3))
    inner_table = ObstacleTable(tb.kind, tb.rot, tb.pos, stage._iparam, tb.gid, tb.exact, tb.names)
    n = Q.shape[0]
    touching: list[tuple[int, np.ndarray, np.ndarray]] = []  # (pair id, touching (n,), proven (n,))
    for g, o in stage.obstacle_pairs.tolist():
        if not stage.pairmask[g, o]:
            continue  # proven apart in every configuration (``drop_obstacle_pairs``)
        a, b = cov.start[g], cov.stop[g]
        hit = obstacle_hits_numpy(tb, o, W[:, a:b], np.broadcast_to(cov.radius[a:b], W[:, a:b, 0].shape)).any(1)
        proven = np.zeros(n, dtype=bool)
        if stage.ielig[g, o]:
            a, b = cov.inner_start[g], cov.inner_stop[g]
            proven = obstacle_hits_numpy(inner_table, o, Wi[:, a:b],
                                         np.broadcast_to(cov.inner_radius[a:b], Wi[:, a:b, 0].shape)).any(1)
        touching.append((int(stage.opair[g, o]), hit, hit & proven))
    for a, b, pid, solid in stage._kpairs[:, :4].tolist():
        a0, a1, b0, b1 = cov.start[a], cov.stop[a], cov.start[b], cov.stop[b]
        D = W[:, a0:a1, None] - W[:, None, b0:b1]
        rr = (cov.radius[a0:a1, None] + cov.radius[None, b0:b1]) ** 2
        hit = (np.einsum("nabi,nabi->nab", D, D) <= rr).any((1, 2))
        table = stage.table_of(a, b)
        if table is not None:  # the pair's free cells: skipped
            hit &= ~table.lookup(Q)
        proven = np.zeros(n, dtype=bool)
        if solid:
            a0, a1, b0, b1 = cov.inner_start[a], cov.inner_stop[a], cov.inner_start[b], cov.inner_stop[b]
            D = Wi[:, a0:a1, None] - Wi[:, None, b0:b1]
            rr = (cov.inner_radius[a0:a1, None] + cov.inner_radius[None, b0:b1]) ** 2
            proven = (np.einsum("nabi,nabi->nab", D, D) <= rr).any((1, 2))
        touching.append((int(pid), hit, hit & proven))
    out = np.zeros(n, dtype=np.uint8)
    sets: list[set[int]] = []
    always = set(stage.always.tolist())
    for i in range(n):
        if any(pr[i] for _, _, pr in touching):
            out[i], s = 2, set()
        else:
            s = {pid for pid, hit, _ in touching if hit[i]} | always
            out[i] = 1 if s else 0
        sets.append(s)
    return out, sets


def test_flags_equal_the_numpy_reference(case):
    name, stage, Q = case
    ref = flags_numpy(stage, Q)
    assert 0.05 < ref.mean() < 1.0 or name == "mbm-ur5", f"{name}: the sample is degenerate ({ref.mean():.2f})"
    assert np.array_equal(stage.flags(Q), ref)
    every = stage.all_self_pairs
    assert np.array_equal(stage.flags(Q, None, every), flags_numpy(stage, Q, None, every))
    pad = stage.interval_pad(np.full(stage.nq, 0.05), 0.5)
    assert np.array_equal(stage.flags(Q[:300], pad), flags_numpy(stage, Q[:300], pad))
    # a configuration's verdict does not depend on the block it shares: shifted and odd-sized calls agree
    for cut in (1, LANES - 1, LANES + 3):
        assert np.array_equal(np.concatenate([stage.flags(Q[:cut]), stage.flags(Q[cut:])]), ref)


def test_interval_flags_equal_the_numpy_reference(case):
    """Continuous certification in one kernel call (each robot-robot group reading its own relative paddings)
    gives the NumPy reference's verdicts (obstacles padded absolutely, each group by its relative motion); relative
    paddings never fail an interval the absolute ones clear."""
    name, stage, Q = case
    rng = np.random.default_rng(5)
    for h in (0.5, 0.05):
        D = rng.uniform(-0.2, 0.2, size=stage.nq)
        got = stage.interval_flags(Q[:300], D, h)
        assert np.array_equal(got, stage._interval_flags_numpy(Q[:300], D, h)), name
        absolute = stage.flags(Q[:300], stage.interval_pad(D, h), stage.cert_pairs)
        assert not (absolute < got).any()


def test_classify_equals_the_numpy_reference(case):
    name, stage, Q = case
    ref, sets = classify_reference(stage, Q)
    _, out, amb, namb = stage.classify(Q)
    assert np.array_equal(out, ref), f"{name}: {int((out != ref).sum())} verdicts differ"
    for i in range(Q.shape[0]):
        assert set(amb[i, :namb[i]].tolist()) == sets[i], f"{name}: row {i} lists other undecided pairs"
        assert namb[i] == len(sets[i])  # no pair listed twice
    for i in range(0, Q.shape[0], 37):
        f, pairs = stage.classify_one(Q[i])
        assert f == ref[i] and set(pairs.tolist()) == sets[i]
    if name != "user":
        assert (ref == 2).any() and (ref == 1).any()


def test_first_flagged_follows_the_order(case):
    """Motion scans: the first position (in the given order, from ``start``) whose row is not apart, with that row's
    verdict and pairs, whatever block the position falls in."""
    name, stage, Q = case
    ref, sets = classify_reference(stage, Q)
    rng = np.random.default_rng(7)
    for _ in range(12):
        order = rng.permutation(Q.shape[0])[:int(rng.integers(1, 60))]
        start = int(rng.integers(0, order.size))
        hits = np.flatnonzero(ref[order[start:]] != 0)
        want = start + int(hits[0]) if hits.size else order.size
        assert stage.first_flagged(Q, order, start) == want
        pos, out, amb, namb = stage.classify(Q, order, start, first=True)
        assert pos == want
        if pos < order.size:
            row = order[pos]
            assert out[row] == ref[row] and set(amb[pos - start, :namb[pos - start]].tolist()) == sets[row]


@pytest.mark.parametrize("kind", [BOX, SPHERE, CYLINDER, CAPSULE, HALFSPACE])
def test_every_obstacle_kind_matches_the_reference_test(kind):
    """The lane test of each obstacle kind (capsules and half-spaces included, which scenes rarely hold) against
    ``obstacle_hits_numpy``, on spheres placed by rotated frames near the surface."""
    rng = np.random.default_rng(kind)
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    rot = np.eye(3) + np.sin(0.7) * K + (1 - np.cos(0.7)) * K @ K
    param = np.array([0.2, 0.1, 0.15, 0.0])
    if kind == HALFSPACE:
        param = np.array([*a, 0.05])
        rot = np.eye(3)
    table = ObstacleTable(np.array([kind]), rot[None], np.array([[0.1, -0.2, 0.3]]), param[None], np.array([0]),
                          np.array([True]), ["o"])
    row = obstacle_rows(table.rot, table.pos, table.param)[0]
    hits = total = 0
    for _ in range(40):
        C = table.pos + rng.normal(scale=0.25, size=(LANES, 3))
        r = float(rng.uniform(0.01, 0.1))
        ref = obstacle_hits_numpy(table, 0, C, np.full(LANES, r))
        # lane frames: a random rotation per lane, the local centre mapped back to C
        Rl = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(LANES)])
        c = rng.normal(size=3)
        Tl = C - np.einsum("lij,j->li", Rl, c)
        Rj = np.ascontiguousarray(Rl.reshape(LANES, 9).T)
        Tj = np.ascontiguousarray(Tl.T)
        bits = _nb_obst_bits(BLOCK, kind, row, Rj, Tj, c[0], c[1], c[2], r, (1 << LANES) - 1)
        got = np.array([(bits >> la) & 1 for la in range(LANES)], dtype=bool)
        assert np.array_equal(got, ref)
        hits += int(ref.sum())
        total += LANES
    assert 0 < hits < total  # both outcomes were tested
