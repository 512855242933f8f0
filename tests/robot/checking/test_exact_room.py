"""The checker's room measure: distances over the pairs that can change, against a brute-force coal loop."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Obstacle, Pose, Scene, paper_workspace


@pytest.fixture(scope="module")
def hp20d():
    return load_robot("hp20d")


def _floor_box_scene(gap: float = 0.02) -> Scene:
    """The paper's cell with a floor box whose top is ``gap`` under the base (and no half-space floor)."""
    ws = paper_workspace()
    floor_box = Obstacle(name="floor_box", shape="box", size=[4.0, 4.0, 0.1], pose=Pose(xyz=[0.5, 0.0, -gap - 0.05]))
    ball = Obstacle(name="ball", shape="sphere", radius=0.08, pose=Pose(xyz=[0.9, 0.3, 1.1]))
    return Scene(obstacles=[*ws.obstacles, floor_box, ball], target=ws.target)


def _brute_force_distances(checker: CollisionChecker, q: np.ndarray) -> np.ndarray:
    """One ``coal.distance`` per checked pair, from placements computed here (not the checker's data)."""
    model = checker.robot.model
    gm = checker.geometry_model
    data = model.createData()
    gdata = pin.GeometryData(gm)
    pin.updateGeometryPlacements(model, data, gm, gdata, q)
    out = []
    for p in gm.collisionPairs:
        a, b = gm.geometryObjects[p.first], gm.geometryObjects[p.second]
        Ma, Mb = gdata.oMg[p.first], gdata.oMg[p.second]
        res = coal.DistanceResult()
        coal.distance(a.geometry, coal.Transform3s(Ma.rotation, Ma.translation), b.geometry,
                      coal.Transform3s(Mb.rotation, Mb.translation), coal.DistanceRequest(), res)
        out.append(float(res.min_distance))
    return np.array(out)


def test_movable_clearance_matches_a_brute_force_loop(hp20d):
    checker = CollisionChecker(hp20d, _floor_box_scene())
    pairs = checker.checked_pairs
    movable = checker.movable_pairs()
    assert 0 < len(movable) < len(pairs)
    rng = np.random.default_rng(7)
    for q in hp20d.random_configurations(rng, 25):
        brute = _brute_force_distances(checker, q)
        np.testing.assert_allclose(checker.pair_distances(q), brute, atol=1e-5)  # GJK tolerance
        k = min(movable, key=lambda i: brute[i])
        got = checker.movable_clearance(q)
        assert got.distance == pytest.approx(brute[k], abs=1e-5)
        assert (got.first, got.second) == (pairs[k].first, pairs[k].second)
        assert got.first_link in got.describe() and "m" in got.describe()


def test_pairs_left_out_keep_their_distance(hp20d):
    """Every pair left out of the room measure is fixed: its brute-force distance never changes."""
    checker = CollisionChecker(hp20d, _floor_box_scene())
    fixed = sorted(set(range(len(checker.checked_pairs))) - set(checker.movable_pairs()))
    names = {(checker.checked_pairs[i].first_link, checker.checked_pairs[i].second_link) for i in fixed}
    assert ("link_1_s", "obstacle/floor_box") in names  # the turret spins about a vertical axis over the box
    D = np.array([_brute_force_distances(checker, q)[fixed]
                  for q in hp20d.random_configurations(np.random.default_rng(3), 40)])
    assert np.ptp(D, axis=0).max() < 1e-6


def test_a_floor_box_under_the_base_never_counts(hp20d):
    checker = CollisionChecker(hp20d, _floor_box_scene(0.02))
    assert checker.static_collision is None
    q = np.zeros(hp20d.nq)
    assert checker.is_valid(q)
    # the all-pairs clearance sees the fixed base 2 cm above the box; the room measure does not
    assert checker.clearance(q) == pytest.approx(0.02, abs=1e-6)
    room = checker.movable_clearance(q)
    assert room.distance > 0.03 and "floor_box" not in room.second
