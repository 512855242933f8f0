"""The IBVS task: interaction matrix, control law, adaptive gain, ViSP's tutorial counts."""

import numpy as np
import pytest

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.kinematics import se3_exp as pin_se3_exp
from servoplan.vision.ibvs import IBVS, AdaptiveGain, IBVSOptions, point_interaction_matrix, se3_exp


def _project(T_cam_new_from_old: np.ndarray, X: np.ndarray) -> np.ndarray:
    Xn = X @ T_cam_new_from_old[:3, :3].T + T_cam_new_from_old[:3, 3]
    return (Xn[:, :2] / Xn[:, 2:3]).ravel()


def test_interaction_matrix_matches_finite_differences():
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-0.3, 0.3, 5), rng.uniform(-0.3, 0.3, 5), rng.uniform(0.4, 1.5, 5)])
    xy = X[:, :2] / X[:, 2:3]
    L = point_interaction_matrix(xy, X[:, 2])
    assert L.shape == (10, 6)
    h = 1e-6
    for _ in range(5):
        v = rng.normal(size=6)
        # the camera moves by exp(v h); points seen from the new camera: inv(exp) X
        sp = _project(np.linalg.inv(se3_exp(v, h)), X)
        sm = _project(np.linalg.inv(se3_exp(v, -h)), X)
        assert np.allclose((sp - sm) / (2 * h), L @ v, atol=1e-6)


def test_se3_exp_matches_pinocchio():
    rng = np.random.default_rng(1)
    for _ in range(5):
        v = rng.normal(size=6)
        assert np.allclose(se3_exp(v, 0.3), pin_se3_exp(0.3 * v), atol=1e-12)
    assert np.allclose(se3_exp(np.zeros(6), 1.0), np.eye(4))


def test_task_contract():
    """catchVisualServoing's facts: v is a 6-vector, dimension 2N, e = s - s*, read-back copies."""
    rng = np.random.default_rng(2)
    s_star = rng.uniform(-0.2, 0.2, (4, 2))
    Z_star = np.full(4, 0.5)
    for mode in ("current", "desired", "mean"):
        task = IBVS(IBVSOptions(mode, 0.7))
        task.set_desired(s_star, Z_star)
        s = s_star + rng.normal(scale=0.01, size=(4, 2))
        Z = np.full(4, 0.6)
        v = task.compute_control_law(s, Z)
        assert v.shape == (6,) and task.dimension == 8
        assert np.allclose(task.error, (s - s_star).ravel())
        L = {"current": point_interaction_matrix(s, Z), "desired": point_interaction_matrix(s_star, Z_star),
             "mean": 0.5 * (point_interaction_matrix(s, Z) + point_interaction_matrix(s_star, Z_star))}[mode]
        assert np.allclose(task.interaction_matrix, L)
        assert np.allclose(v, -0.7 * np.linalg.pinv(L) @ task.error)
        assert task.singular_values.shape == (6,)
        e = task.error
        e[:] = 0
        assert np.any(task.error != 0)  # read-only copy
    with pytest.raises(RuntimeError):
        IBVS().compute_control_law(s_star, Z_star)
    task = IBVS()
    task.set_desired(s_star, Z_star)
    with pytest.raises(ValueError, match="shape"):
        task.compute_control_law(s_star[:3], Z_star[:3])


def test_adaptive_gain_like_visp():
    g = AdaptiveGain(4.0, 0.4, 30.0)
    assert g(0.0) == pytest.approx(4.0)
    assert g(1e6) == pytest.approx(0.4)
    assert (g(1e-7) - g(0.0)) / 1e-7 == pytest.approx(-30.0, rel=1e-4)
    with pytest.raises(InvalidRequest) as exc:
        AdaptiveGain(0.4, 4.0, 30.0)
    assert exc.value.field == "gain.adaptive"
    with pytest.raises(InvalidRequest) as exc:
        IBVSOptions("nope")
    assert exc.value.field == "interaction"
    with pytest.raises(InvalidRequest):
        IBVSOptions(gain=-1.0)


def test_visp_tutorial_iteration_counts():
    """ViSP's tutorial-ibvs-4pts: 191 iterations with λ = 0.5, 91 with the adaptive gain (4, 0.4, 30)."""
    from servoplan.bench.ibvs import visp_tutorial_run

    const = visp_tutorial_run(0.5)
    adaptive = visp_tutorial_run(AdaptiveGain(4.0, 0.4, 30.0))
    assert (const.status, const.iterations) == ("CONVERGED", 191)
    assert (adaptive.status, adaptive.iterations) == ("CONVERGED", 91)
    assert const.log.sum_sq[-1] < 1e-4 <= const.log.sum_sq[-2]
