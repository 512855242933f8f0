"""Property tests (hypothesis) of the maths the servo rests on: SE(3) exp/log round trips, the IBVS interaction
matrix against finite differences of the projection, and the homography decomposition on random poses."""

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from servoplan.robot.kinematics import se3_exp as pin_exp
from servoplan.robot.kinematics import se3_inverse, se3_log
from servoplan.robot.scene import matrix_from_xyz_rpy
from servoplan.vision.homography import DecompositionDepth, corner_depths, decompose, physical_solution
from servoplan.vision.ibvs import point_interaction_matrix, se3_exp

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
twists = arrays(np.float64, 6, elements=finite)
SETTINGS = settings(max_examples=150, deadline=None)


def _rotation_angle(T: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1.0, 1.0)))


@SETTINGS
@given(xi=twists, dt=st.floats(0.0, 2.5))
def test_se3_log_inverts_exp_for_rotations_below_pi(xi, dt):
    """log(exp(xi dt)) = xi dt while the rotation angle is below pi (the principal branch), for the loop's own
    exponential and Pinocchio's."""
    assume(np.linalg.norm(xi[3:] * dt) < np.pi - 1e-3)
    T = se3_exp(xi, dt)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(T[:3, :3]), 1.0, atol=1e-12)
    assert np.allclose(se3_log(T), xi * dt, atol=1e-9)
    assert np.allclose(pin_exp(xi * dt), T, atol=1e-12)


@SETTINGS
@given(xyz=arrays(np.float64, 3, elements=st.floats(-2, 2)), rpy=arrays(np.float64, 3, elements=st.floats(-3, 3)))
def test_se3_exp_inverts_log_on_any_pose(xyz, rpy):
    """exp(log(T)) = T for any rigid transform, and the inverse composes to the identity."""
    T = matrix_from_xyz_rpy(xyz, rpy)
    assume(_rotation_angle(T) < np.pi - 1e-6)
    assert np.allclose(pin_exp(se3_log(T)), T, atol=1e-9)
    assert np.allclose(se3_exp(se3_log(T), 1.0), T, atol=1e-9)
    assert np.allclose(se3_inverse(T) @ T, np.eye(4), atol=1e-12)


def _project(T_new_from_old: np.ndarray, X: np.ndarray) -> np.ndarray:
    Xn = X @ T_new_from_old[:3, :3].T + T_new_from_old[:3, 3]
    return (Xn[:, :2] / Xn[:, 2:3]).ravel()


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8), v=twists)
def test_interaction_matrix_is_the_derivative_of_the_projection(seed, n, v):
    """For points in front of the camera, L(x, y, Z) v equals the central difference of the projected points when
    the camera moves by exp(v h) (the points, fixed in the world, seen from the moved camera)."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n), rng.uniform(0.3, 3.0, n)])
    xy = X[:, :2] / X[:, 2:3]
    L = point_interaction_matrix(xy, X[:, 2])
    assert L.shape == (2 * n, 6)
    h = 1e-6
    fd = (_project(np.linalg.inv(se3_exp(v, h)), X) - _project(np.linalg.inv(se3_exp(v, -h)), X)) / (2 * h)
    assert np.allclose(fd, L @ v, atol=1e-5 * (1 + np.abs(L @ v).max()))


def _plane_view(rng: np.random.Generator, T: np.ndarray, k: int = 6):
    """Plane points seen from the desired view (normal n towards the plane, distance d) and the Euclidean homography
    desired -> current for the motion T (current <- desired)."""
    n = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), 1.0])
    n /= np.linalg.norm(n)
    d = rng.uniform(0.3, 1.5)
    m = rng.uniform(-0.3, 0.3, size=(k, 2))
    mh = np.hstack([m, np.ones((k, 1))])
    Z = d / (mh @ n)
    Xc = (Z[:, None] * mh) @ T[:3, :3].T + T[:3, 3]
    G = T[:3, :3] + np.outer(T[:3, 3], n) / d
    return n, d, m, Z, Xc, G


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), xyz=arrays(np.float64, 3, elements=st.floats(-0.2, 0.2)),
       rpy=arrays(np.float64, 3, elements=st.floats(-0.5, 0.5)), scale=st.floats(0.1, 10.0),
       sign=st.sampled_from([1.0, -1.0]))
def test_homography_decomposition_recovers_the_pose_on_random_poses(seed, xyz, rpy, scale, sign):
    """Malis-Vargas on G = R + t n^T / d (any scale and sign): among the solutions the visibility filter keeps, the
    one whose normal is closest to the true one is (R, t / d, n); the per-corner depths Z* (G m*)_3 are exact."""
    rng = np.random.default_rng(seed)
    T = matrix_from_xyz_rpy(xyz, rpy)
    n, d, m, Z, Xc, G = _plane_view(rng, T)
    assume(np.all(Xc[:, 2] > 0.05))  # the points stay in front of the current camera
    assume(np.linalg.norm(T[:3, 3]) / d > 1e-3)  # t -> 0: the decomposition is ambiguous (depths stay exact)
    sols = decompose(sign * scale * G, m)
    assert 1 <= len(sols) <= 4
    best = physical_solution(sols, n)
    assert best is not None
    assert np.allclose(best.R, T[:3, :3], atol=1e-5)
    assert np.allclose(best.t_over_d, T[:3, 3] / d, atol=1e-5)
    assert np.allclose(best.n, n, atol=1e-5)
    assert np.allclose(corner_depths(sign * scale * G, m, Z), Xc[:, 2], rtol=1e-8)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), xyz=arrays(np.float64, 3, elements=st.floats(-0.2, 0.2)),
       rpy=arrays(np.float64, 3, elements=st.floats(-0.5, 0.5)), scale=st.floats(0.1, 10.0),
       sign=st.sampled_from([1.0, -1.0]))
def test_decomposition_depth_is_exact_on_random_poses(seed, xyz, rpy, scale, sign):
    """The servo's decomposition depth (visibility filter, solution picked by the reference normal, plane depth
    d / (n·m) along the current rays) equals the true depth on any pose with the points in front of both views."""
    rng = np.random.default_rng(seed)
    T = matrix_from_xyz_rpy(xyz, rpy)
    n, d, m, Z, Xc, G = _plane_view(rng, T, k=4)
    assume(np.all(Xc[:, 2] > 0.05))
    dd = DecompositionDepth(m, Z, n_prior=n)
    z = dd.depths(sign * scale * G, Xc[:, :2] / Xc[:, 2:3])
    assert z is not None
    assert np.allclose(z, Xc[:, 2], rtol=1e-6)
