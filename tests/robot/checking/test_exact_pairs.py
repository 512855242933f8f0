"""``CollisionChecker.colliding_pairs``: every pair in contact, by name, against a brute-force coal check."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Scene

SCENE = Scene.from_json({"obstacles": [
    {"name": "ball", "shape": "sphere", "radius": 0.25, "pose": {"xyz": [0.9, 0.0, 1.2]}},
    {"name": "wall", "shape": "box", "size": [0.1, 2.0, 2.0], "pose": {"xyz": [-0.9, 0.0, 1.0]}},
]})


def _brute_force(checker: CollisionChecker, q: np.ndarray) -> set[tuple[str, str]]:
    """Geometry pairs in contact at ``q``, each tested on its own with coal."""
    gm = checker.geometry_model
    model = checker.robot.model
    data, gd = model.createData(), gm.createData()
    pin.updateGeometryPlacements(model, data, gm, gd, q)
    objs = list(gm.geometryObjects)
    hits = set()
    for p in gm.collisionPairs:
        a, b = objs[p.first], objs[p.second]
        res = coal.CollisionResult()
        ta = coal.Transform3s(gd.oMg[p.first].rotation, gd.oMg[p.first].translation)
        tb = coal.Transform3s(gd.oMg[p.second].rotation, gd.oMg[p.second].translation)
        if coal.collide(a.geometry, ta, b.geometry, tb, coal.CollisionRequest(), res):
            hits.add((a.name, b.name))
    return hits


def test_colliding_pairs_are_all_the_pairs_in_contact():
    robot = load_robot("hp20d")
    checker = CollisionChecker(robot, SCENE)
    Q = robot.random_configurations(np.random.default_rng(5), 300)
    several = 0
    for q in Q:
        pairs = checker.colliding_pairs(q)
        assert {(p.first, p.second) for p in pairs} == _brute_force(checker, q)
        assert (not pairs) == (not checker.in_collision(q))
        several += len(pairs) > 1
        for p in pairs:
            assert p.kind in ("self", "obstacle", "floor") and p.first_link in robot.link_names
    assert several > 0  # some samples touch more than one pair: all of them are reported


def test_a_fixed_base_inside_an_obstacle_is_named_first():
    robot = load_robot("hp20d")
    scene = Scene.from_json({"obstacles": [{"name": "block", "shape": "box", "size": [0.4, 0.4, 0.4],
                                            "pose": {"xyz": [0.0, 0.0, 0.2]}}]})
    checker = CollisionChecker(robot, scene)
    assert checker.static_collision is not None
    pairs = checker.colliding_pairs(np.zeros(robot.nq))
    assert pairs[0].kind == "static" and pairs[0].second == "obstacle/block"
