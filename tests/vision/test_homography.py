"""Homography decomposition and per-corner depth, including the near-goal case t -> 0."""

import numpy as np
import pytest

from servoplan.robot.scene import matrix_from_xyz_rpy
from servoplan.vision.homography import corner_depths, decompose, euclidean_homography, physical_solution


def _scene(rng, T):
    """Plane points seen from the desired view and the Euclidean homography desired -> current."""
    n = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 1.0])
    n /= np.linalg.norm(n)
    d = rng.uniform(0.3, 1.0)
    m = rng.uniform(-0.3, 0.3, size=(6, 2))
    mh = np.hstack([m, np.ones((6, 1))])
    Z = d / (mh @ n)
    X = Z[:, None] * mh
    R, t = T[:3, :3], T[:3, 3]
    Xc = X @ R.T + t
    G = R + np.outer(t, n) / d
    return n, d, m, Z, Xc, G


def test_decomposition_recovers_R_t_n():
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = matrix_from_xyz_rpy(rng.uniform(-0.15, 0.15, 3), rng.uniform(-0.4, 0.4, 3))
        n, d, m, Z, Xc, G = _scene(rng, T)
        sols = decompose(3.7 * G, m)  # any scale
        assert 1 <= len(sols) <= 4
        best = physical_solution(sols, n)  # the reference view's plane normal is known
        assert np.allclose(best.R, T[:3, :3], atol=1e-6)
        assert np.allclose(best.t_over_d, T[:3, 3] / d, atol=1e-6)
        assert np.allclose(best.n, n, atol=1e-6)


def test_visibility_filter_keeps_two_and_a_frontal_normal_picks_one():
    rng = np.random.default_rng(5)
    T = matrix_from_xyz_rpy([0.2, 0.0, 0.05], [0.0, 0.3, 0.0])
    n, d, m, Z, Xc, G = _scene(rng, T)
    assert len(decompose(G)) == 4
    sols = decompose(G, m)
    assert len(sols) == 2
    assert any(np.allclose(s.R, T[:3, :3], atol=1e-6) for s in sols)


def test_corner_depths_exact_for_any_motion_and_sign():
    rng = np.random.default_rng(1)
    for _ in range(20):
        T = matrix_from_xyz_rpy(rng.uniform(-0.2, 0.2, 3), rng.uniform(-0.5, 0.5, 3))
        n, d, m, Z, Xc, G = _scene(rng, T)
        for scale in (1.0, -2.5, 1e-3):
            assert np.allclose(corner_depths(scale * G, m, Z), Xc[:, 2], rtol=1e-9)


def test_near_goal_depth_stays_right():
    rng = np.random.default_rng(2)
    n, d, m, Z, Xc, G = _scene(rng, np.eye(4))
    assert np.allclose(corner_depths(G, m, Z), Z)  # at the goal
    T = matrix_from_xyz_rpy([1e-7, -1e-7, 2e-7], [1e-6, 0.0, 3e-4])  # t -> 0, a tiny roll
    n, d, m, Z, Xc, G = _scene(rng, T)
    assert np.allclose(corner_depths(G, m, Z), Xc[:, 2], rtol=1e-9)


def test_euclidean_homography_from_pixels():
    rng = np.random.default_rng(3)
    K = np.array([[600.0, 0, 320], [0, 590.0, 240], [0, 0, 1]])
    T = matrix_from_xyz_rpy([0.05, -0.02, 0.1], [0.1, 0.05, 0.3])
    n, d, m, Z, Xc, G = _scene(rng, T)
    H_px = 5.0 * K @ G @ np.linalg.inv(K)
    Gn = euclidean_homography(H_px, K)
    s = np.linalg.svd(Gn, compute_uv=False)
    assert s[1] == pytest.approx(1.0)
    assert np.allclose(np.abs(Gn), np.abs(G / np.linalg.svd(G, compute_uv=False)[1]), atol=1e-9)
    with pytest.raises(ValueError, match="shape"):
        euclidean_homography(np.eye(2), K)
