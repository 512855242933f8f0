"""Disabled-pair generation by sampling: reproducible from its seed, adjacency, always/never, the local search."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.model import build_robot, hp20d_paths, load_robot, parse_srdf_disabled_pairs
from servoplan.robot.srdf import (
    HP20D_SAMPLES,
    HP20D_SEED,
    SrdfOptions,
    adjacent_link_pairs,
    generate_disabled_pairs,
    generate_hp20d_srdf,
    hp20d_unfiltered,
)


@pytest.fixture(scope="module")
def committed():
    text, report = generate_hp20d_srdf()
    return text, report


def test_committed_srdf_regenerates_from_its_seed(committed):
    text, report = committed
    _, srdf = hp20d_paths()
    assert f"seed={HP20D_SEED}" in srdf.read_text()
    assert text == srdf.read_text()  # same seed -> byte-identical file
    assert report.options.samples == HP20D_SAMPLES >= 10_000
    assert parse_srdf_disabled_pairs(srdf) == [(a, b) for a, b, _ in report.disabled]


def test_same_seed_same_list_other_seed_runs_too():
    robot = hp20d_unfiltered()
    opts = SrdfOptions(samples=1500, seed=7, search_starts=3, search_iterations=60)
    a = generate_disabled_pairs(robot, opts)
    b = generate_disabled_pairs(robot, opts)
    assert a.disabled == b.disabled
    assert [p.collisions for p in a.pairs] == [p.collisions for p in b.pairs]


def test_adjacent_pairs_skip_links_without_geometry():
    adj = set(adjacent_link_pairs(hp20d_unfiltered()))
    assert ("base_link", "link_1_s") in adj
    assert ("link_6_t", "camera_link") in adj  # joined through tool0, which has no geometry
    assert len(adj) == 7


def test_pairs_that_sometimes_collide_stay_enabled(committed):
    _, report = committed
    disabled = {frozenset((a, b)) for a, b, _ in report.disabled}
    for link in ("link_6_t", "camera_link", "link_5_b", "link_4_r"):
        assert frozenset(("base_link", link)) not in disabled
        assert frozenset(("link_1_s", link)) not in disabled
    for p in report.enabled:
        assert p.collisions > 0 or (p.search_distance is not None and p.search_distance <= 0)
    reasons = {r for _, _, r in report.disabled}
    assert reasons <= {"Adjacent", "Always", "Never"} and "Never" in reasons


def test_never_pairs_never_collide_in_fresh_samples(committed):
    _, report = committed
    never = {frozenset((a, b)) for a, b, r in report.disabled if r == "Never"}
    robot = hp20d_unfiltered()
    gm = robot.collision_model
    objs = list(gm.geometryObjects)
    link = [robot.model.frames[g.parentFrame].name for g in objs]
    idx = [k for k, p in enumerate(gm.collisionPairs) if frozenset((link[p.first], link[p.second])) in never]
    assert idx
    data, gd = robot.model.createData(), gm.createData()
    Q = robot.random_configurations(np.random.default_rng(99), 20_000)
    for q in Q:
        pin.computeCollisions(robot.model, data, gm, gd, q, False)
        assert not any(gd.collisionResults[k].isCollision() for k in idx)


URDF_TEMPLATE = """<robot name="toy">
  <link name="base_link">
    <collision><geometry><box size="0.4 0.4 0.2"/></geometry></collision>
    <collision><origin xyz="1 0 0.5"/><geometry><sphere radius="{r}"/></geometry></collision>
  </link>
  <link name="l1"><collision><origin xyz="0 0 3"/><geometry><sphere radius="0.05"/></geometry></collision></link>
  <link name="l2"><collision><origin xyz="1 0 0.5"/><geometry><sphere radius="{r}"/></geometry></collision>
    <collision><origin xyz="0 0 0.1"/><geometry><box size="0.1 0.1 0.1"/></geometry></collision></link>
  <link name="l3"><collision><origin xyz="0 0 5"/><geometry><sphere radius="0.05"/></geometry></collision></link>
  <joint name="j1" type="revolute"><parent link="base_link"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="1" velocity="1"/></joint>
</robot>
"""


def _toy(tmp_path: Path, r: float):
    urdf = tmp_path / f"toy_{r}.urdf"
    urdf.write_text(URDF_TEMPLATE.format(r=r))
    return build_robot("toy", urdf, None, [str(tmp_path)])


def test_toy_robot_always_never_adjacent(tmp_path):
    # l2's box sits on the joint axis inside the base box: always in collision; l3 is far from everything
    report = generate_disabled_pairs(_toy(tmp_path, 0.05), SrdfOptions(samples=500, seed=1))
    reasons = {frozenset((p.link1, p.link2)): p.reason for p in report.pairs}
    assert reasons[frozenset(("base_link", "l1"))] == "Adjacent"
    assert reasons[frozenset(("l1", "l2"))] == "Adjacent"
    assert reasons[frozenset(("base_link", "l2"))] == "Always"
    assert reasons[frozenset(("base_link", "l3"))] == "Never"


def test_local_search_catches_a_rare_contact(tmp_path):
    # tiny spheres meet only when j1 + j2 ~ 0 (~0.5 % of samples); drop the always-colliding box
    robot = _toy(tmp_path, 0.01)
    names = [g.name for g in robot.collision_model.geometryObjects]
    box = names.index("l2_1")
    keep = [p for p in robot.collision_model.collisionPairs if box not in (p.first, p.second)]
    robot.collision_model.removeAllCollisionPairs()
    for p in keep:
        robot.collision_model.addCollisionPair(p)
    robot.collision_model.removeGeometryObject("l2_1")
    for seed in range(20):  # a seed whose 100 samples miss the contact
        no_search = generate_disabled_pairs(robot, SrdfOptions(samples=100, seed=seed, search_starts=0))
        stat = next(p for p in no_search.pairs if {p.link1, p.link2} == {"base_link", "l2"})
        if stat.collisions == 0:
            break
    assert stat.collisions == 0 and stat.reason == "Never"  # sampling alone would disable it
    searched = generate_disabled_pairs(robot, SrdfOptions(samples=100, seed=seed))
    stat = next(p for p in searched.pairs if {p.link1, p.link2} == {"base_link", "l2"})
    assert stat.collisions == 0 and stat.reason is None and stat.search_distance <= 0


def test_bad_options():
    with pytest.raises(InvalidRequest) as e:
        SrdfOptions(samples=10)
    assert e.value.field == "samples"
    with pytest.raises(InvalidRequest) as e:
        SrdfOptions(seed=-1)
    assert e.value.field == "seed"
    with pytest.raises(InvalidRequest):
        SrdfOptions(always_fraction=0.2)


def test_loaded_hp20d_honours_the_srdf():
    robot = load_robot("hp20d")
    objs = list(robot.collision_model.geometryObjects)
    link = [robot.model.frames[g.parentFrame].name for g in objs]
    active = {frozenset((link[p.first], link[p.second])) for p in robot.collision_model.collisionPairs}
    for a, b in robot.disabled_pairs:
        assert frozenset((a, b)) not in active
    assert frozenset(("base_link", "camera_link")) in active


def _pair_model(robot, a: str, b: str):
    """A geometry model holding only the geometry pairs between links ``a`` and ``b``."""
    gm = pin.GeometryModel()
    objs = list(robot.collision_model.geometryObjects)
    for g in objs:
        gm.addGeometryObject(g)
    link = [robot.model.frames[g.parentFrame].name for g in objs]
    for i in range(len(objs)):
        for j in range(i + 1, len(objs)):
            if {link[i], link[j]} == {a, b}:
                gm.addCollisionPair(pin.CollisionPair(i, j))
    assert len(gm.collisionPairs) > 0
    return gm


@pytest.mark.parametrize(
    ("a", "b", "joints"),
    [
        ("link_2_l", "link_4_r", (2, 3)),  # 7 mm apart at the U limit
        ("link_4_r", "link_6_t", (4, 5)),  # 7 mm at the B limits
        ("camera_link", "link_5_b", (4, 5)),  # 10 mm
        ("link_2_l", "link_5_b", (2, 3, 4)),  # 9 mm
    ],
)
def test_closest_never_pairs_stay_apart_on_a_dense_grid(committed, a, b, joints):
    """The 'never' pairs nearest to contact depend on a few joints only: sweep those joints on a dense grid."""
    _, report = committed
    assert (min(a, b), max(a, b), "Never") in report.disabled
    robot = hp20d_unfiltered()
    gm = _pair_model(robot, a, b)
    gd, data = gm.createData(), robot.model.createData()
    per_axis = {2: 150, 3: 36}[len(joints)]
    axes = [np.linspace(robot.lower[j], robot.upper[j], per_axis) for j in joints]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(joints))
    q = np.zeros(robot.nq)
    for row in grid:
        q[list(joints)] = row
        assert not pin.computeCollisions(robot.model, data, gm, gd, q, True), (a, b, q)


# ------------------------------------------------------------------ user URDFs without an SRDF


def test_urdf_without_srdf_gets_a_generated_one_once(plain_panda_urdf, tmp_path, monkeypatch, caplog):
    import logging
    import os
    import shutil
    import subprocess
    import sys

    from servoplan.robot.model import generated_srdf_path, urdf_digest

    # a cache folder and a URDF path of this test's own (other tests may have generated the session's already)
    monkeypatch.setenv("SERVOPLAN_CACHE_DIR", str(tmp_path / "cache"))
    plain_panda_urdf = Path(shutil.copy(plain_panda_urdf, tmp_path / plain_panda_urdf.name))
    caplog.set_level(logging.WARNING, logger="servoplan.robot.model")
    robot = load_robot({"urdf": str(plain_panda_urdf)})
    again = load_robot({"urdf": plain_panda_urdf.name}, base_dir=plain_panda_urdf.parent)
    warnings = [r for r in caplog.records if "has no SRDF" in r.getMessage()]
    assert len(warnings) == 1 and str(robot.srdf_path) in warnings[0].getMessage()
    assert again is robot and robot.srdf_generated and robot.nq == 7
    # cached by the URDF's digest, in the cache folder the tests point SERVOPLAN_CACHE_DIR at
    assert robot.srdf_path == generated_srdf_path(plain_panda_urdf)
    assert urdf_digest(plain_panda_urdf)[:24] in robot.srdf_path.name
    assert Path(os.environ["SERVOPLAN_CACHE_DIR"]) in robot.srdf_path.parents
    disabled = {frozenset(p) for p in parse_srdf_disabled_pairs(robot.srdf_path)}
    adjacent = {frozenset(p) for p in adjacent_link_pairs(build_robot("p", plain_panda_urdf, None, []))}
    assert adjacent and adjacent <= disabled  # every parent/child pair is disabled
    assert frozenset(("panda_link0", "panda_link1")) in disabled
    # a pair that does collide (the hand against the base) stays checked: the checker has it
    geoms = robot.collision_model.geometryObjects
    checked = {frozenset((robot.model.frames[geoms[p.first].parentFrame].name,
                          robot.model.frames[geoms[p.second].parentFrame].name))
               for p in robot.collision_model.collisionPairs}
    assert frozenset(("panda_link0", "panda_hand")) in checked and not checked & disabled
    # the same generated pairs as the Panda's hand-made SRDF marks as never colliding, at least
    named = {frozenset(p) for p in load_robot("panda").disabled_pairs}
    assert disabled <= named | adjacent
    # another process finds the cached file: no second generation, no second warning
    code = ("import logging, sys; logging.basicConfig(stream=sys.stderr); "
            "from servoplan.robot.model import load_robot; "
            f"r = load_robot({{'urdf': {str(plain_panda_urdf)!r}}}); print(r.srdf_path)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.strip() == str(robot.srdf_path) and "has no SRDF" not in out.stderr


def test_srdf_command_samples_a_urdf_file(plain_panda_urdf, tmp_path, capsys):
    from servoplan.cli import main

    out = tmp_path / "panda_plain.srdf"
    rc = main(["srdf", str(plain_panda_urdf), "--samples", "400", "--seed", "2", "-o", str(out)])
    assert rc == 0
    err = capsys.readouterr().err
    assert "link pairs disabled" in err and "400 samples" in err
    pairs = {frozenset(p) for p in parse_srdf_disabled_pairs(out)}
    assert frozenset(("panda_link6", "panda_link7")) in pairs
    assert "seed 2 and 400 samples" in out.read_text()
    rc = main(["srdf", str(tmp_path / "missing.urdf")])
    assert rc == 2 and "robot" in capsys.readouterr().out
