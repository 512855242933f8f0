"""Homography decomposition and per-corner depth, including the near-goal case t -> 0."""

import numpy as np
import pytest

from servoplan.robot.scene import matrix_from_xyz_rpy
from servoplan.vision.homography import (
    DecompositionDepth,
    corner_depths,
    decompose,
    euclidean_homography,
    physical_solution,
    plane_pose,
    rotation_angle,
)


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


def _current(Xc):
    return Xc[:, :2] / Xc[:, 2:3]


def test_decomposition_depth_exact_with_the_known_normal():
    rng = np.random.default_rng(4)
    for _ in range(20):
        T = matrix_from_xyz_rpy(rng.uniform(-0.15, 0.15, 3), rng.uniform(-0.4, 0.4, 3))
        n, d, m, Z, Xc, G = _scene(rng, T)
        dd = DecompositionDepth(m, Z, n_prior=n)
        z = dd.depths(-2.0 * G, _current(Xc))  # any scale and sign
        assert z is not None
        np.testing.assert_allclose(z, Xc[:, 2], rtol=1e-9)
        est = dd.last
        assert est.valid <= 2 < est.candidates == 4  # the visibility filter drops two of the four
        np.testing.assert_allclose(est.solution.R, T[:3, :3], atol=1e-9)
        np.testing.assert_allclose(est.n_cur, T[:3, :3] @ n, atol=1e-9)


def test_decomposition_depth_keeps_the_solution_of_the_first_frame_along_a_motion():
    """Without a prior the first frame keeps the smallest rotation; later frames keep the normal consistent (the
    normal is fixed in the reference frame), so a wrong twin never takes over along a smooth approach."""
    rng = np.random.default_rng(6)
    n, d, m, Z, _, _ = _scene(rng, np.eye(4))
    dd = DecompositionDepth(m, Z)
    X = Z[:, None] * np.hstack([m, np.ones((len(m), 1))])
    T_end = matrix_from_xyz_rpy([0.12, -0.05, 0.08], [0.05, -0.1, 0.4])
    kept = []
    for s in np.linspace(1.0, 0.0, 41):  # from the start to the reference view
        T = matrix_from_xyz_rpy(s * np.array([0.12, -0.05, 0.08]), s * np.array([0.05, -0.1, 0.4]))
        Xc = X @ T[:3, :3].T + T[:3, 3]
        G = T[:3, :3] + np.outer(T[:3, 3], n) / d
        z = dd.depths(G, _current(Xc))
        assert z is not None
        np.testing.assert_allclose(z, Xc[:, 2], rtol=1e-6)
        kept.append(dd.normal)
    assert rotation_angle(T_end[:3, :3]) > 0.3
    np.testing.assert_allclose(kept[-1], n, atol=1e-9)  # the estimate is the true normal at the end (t = 0)


def test_decomposition_depth_none_when_a_ray_misses_the_plane():
    rng = np.random.default_rng(7)
    n, d, m, Z, Xc, G = _scene(rng, matrix_from_xyz_rpy([0.05, 0.0, 0.02], [0.0, 0.1, 0.0]))
    dd = DecompositionDepth(m, Z, n_prior=n)
    est = dd.estimate(G)
    nxy = est.n_cur[:2]
    k = 2.0 * abs(est.n_cur[2]) / float(nxy @ nxy)
    away = np.tile(-k * nxy, (len(m), 1))  # rays parallel to the plane's far side: n·m < 0
    assert dd.depths(G, away) is None
    assert dd.depths(G, _current(Xc)) is not None
    with pytest.raises(ValueError, match="Z_star"):
        DecompositionDepth(m, -Z)


def test_plane_pose_from_a_pattern_homography():
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    A = np.array([[0.3 / 511, 0, -0.15], [0, -0.2 / 341, 0.1], [0, 0, 1]])  # pattern pixels -> metres on the face
    for xyz, rpy in (([0.02, -0.01, 0.45], [3.1, 0.1, 0.5]), ([-0.1, 0.05, 0.6], [2.7, -0.2, -1.0])):
        T = matrix_from_xyz_rpy(xyz, rpy)  # camera <- face
        H = K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]) @ A
        for scale in (1.0, -3.0):
            R, t = plane_pose(scale * H, K, A)
            np.testing.assert_allclose(R, T[:3, :3], atol=1e-9)
            np.testing.assert_allclose(t, T[:3, 3], atol=1e-9)
    with pytest.raises(ValueError, match="degenerate"):
        plane_pose(np.zeros((3, 3)), K, A)
