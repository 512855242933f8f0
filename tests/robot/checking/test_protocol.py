"""Every checker satisfies the protocols of ``robot.checking.protocol`` it claims, and only those; the planners'
numpy view of a checker answers from the declared abilities."""

import numpy as np
import pytest

from servoplan.planners.ompl_bridge import make_context
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.checking.factory import default_checker
from servoplan.robot.checking.mesh import FastCollisionChecker
from servoplan.robot.checking.planar import PlanarChecker
from servoplan.robot.checking.protocol import (
    CertifyingChecker,
    Checker,
    ExactSegmentChecker,
    IntervalCertifier,
    MotionResult,
    PairNamingChecker,
    RunChecker,
    SegmentCertifier,
    SegmentTableChecker,
    provides,
)
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Obstacle, Pose, Scene


@pytest.fixture(scope="module")
def checkers():
    ur5 = load_robot("ur5")
    scene = Scene(obstacles=[Obstacle(name="box", shape="box", size=[0.2, 0.2, 0.2],
                                      pose=Pose(xyz=[0.45, 0.0, 0.3]))])
    return {
        "exact": CollisionChecker(ur5, scene),
        "mesh": FastCollisionChecker(ur5, scene),
        "spheres": default_checker(ur5, scene, kind="spheres"),
        "planar": PlanarChecker([[0, 10], [0, 10]], [[[4, 4], [6, 4], [6, 6], [4, 6]]]),
    }


EXPECTED = {  # checker -> (exact segments, certification)
    "exact": (False, True),
    "mesh": (False, True),
    "planar": (True, False),
    "spheres": (False, True),
}
#: the checkers that check segments' points run by run (``RunChecker``)
RUNS = {"spheres"}
#: the checkers that hand their exact segment tables to the Lazy PRM's exact lane (``SegmentTableChecker``)
TABLES = {"planar"}
#: the checkers that prove whole segments free (``SegmentCertifier``)
SEGMENTS = {"spheres"}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_each_checker_satisfies_its_protocols(checkers, name):
    c = checkers[name]
    segments, certifying = EXPECTED[name]
    assert isinstance(c, Checker)
    assert isinstance(c, ExactSegmentChecker) is segments
    assert isinstance(c, CertifyingChecker) is certifying
    assert c.exact_motions is segments  # exact segment tests come with exact motion tests
    q0, q1 = np.asarray(c.lower, float) * 0.1, np.asarray(c.upper, float) * 0.1
    assert c.is_valid_batch(np.stack([q0, q1])).shape == (2,)
    m = c.first_collision(q0, q1, 0.05)
    assert isinstance(m, MotionResult) and m.checks >= 1
    assert m.valid == c.check_motion(q0, q1, 0.05)
    for proto, expected in ((ExactSegmentChecker, segments), (CertifyingChecker, certifying),
                            (PairNamingChecker, isinstance(c, PairNamingChecker)), (RunChecker, name in RUNS),
                            (SegmentTableChecker, name in TABLES), (SegmentCertifier, name in SEGMENTS)):
        assert provides(c, proto) is expected and provides(c, proto) is expected  # answered, then kept per class
    if certifying:
        cert = c.swept_certifier()
        assert isinstance(cert, IntervalCertifier) and len(cert.half_widths) > 0


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_the_planners_numpy_view_follows_the_declared_abilities(checkers, name):
    c = checkers[name]
    segments, certifying = EXPECTED[name]
    v = make_context(c).validity
    assert v.exact is segments and v.exact_segments is segments
    Q0 = np.stack([np.asarray(c.lower, float) * 0.1] * 3)
    Q1 = np.stack([np.asarray(c.upper, float) * 0.1] * 3)
    assert (v.exact_segments_free(Q0, Q1) is not None) is segments
    assert (v.exact_nodes_and_edges(Q0, Q0, Q1) is not None) is segments
    assert (v.exact_first_collision(Q0[0], Q1[0]) is not None) is segments
    assert (v.swept() is not None) is certifying
    assert (v.continuous() is not None) is (name in SEGMENTS)
    before = v.checks()
    v.valid_batch(Q0)
    assert v.checks() == before + 3  # every configuration checked is counted
