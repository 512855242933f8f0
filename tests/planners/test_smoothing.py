"""Smoothing never returns a colliding path and never lengthens one."""

import numpy as np

from servoplan.planners.smoothing import path_length, random_shortcuts, reduce_vertices, simplify
from servoplan.robot.checking.planar import PlanarChecker

WALL = [[[4, 0], [6, 0], [6, 6], [4, 6]]]


def test_reduce_vertices_and_shortcuts_stay_valid_and_shorter():
    c = PlanarChecker([[0, 10], [0, 10]], WALL)
    zigzag = np.array([[1, 1], [2, 5], [3, 7], [4, 7.5], [5, 8], [6, 7.5], [7, 7], [8, 5], [9, 1]], dtype=float)
    assert all(c.check_motion(zigzag[i], zigzag[i + 1]) for i in range(len(zigzag) - 1))
    for seed in range(20):
        P, stats = simplify(zigzag, c.check_motion, np.random.default_rng(seed))
        assert np.allclose(P[0], zigzag[0]) and np.allclose(P[-1], zigzag[-1])
        assert all(c.check_motion(P[i], P[i + 1]) for i in range(len(P) - 1))
        assert path_length(P) <= path_length(zigzag) + 1e-12 and len(P) < len(zigzag)
        assert stats.accepted > 0
    R = reduce_vertices(zigzag, c.check_motion)
    assert len(R) < len(zigzag) and all(c.check_motion(R[i], R[i + 1]) for i in range(len(R) - 1))


def test_a_check_that_always_fails_changes_nothing():
    path = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0], [3.0, 1.0]])
    P, stats = simplify(path, lambda a, b: False, np.random.default_rng(0))
    np.testing.assert_array_equal(P, path)
    assert stats.accepted == 0 and stats.attempts > 0
    np.testing.assert_array_equal(random_shortcuts(path[:2], lambda a, b: True, np.random.default_rng(0)), path[:2])
