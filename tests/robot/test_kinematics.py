"""Tests of robot/kinematics.py: FK, frame Jacobians, DLS IK, view pose, camera twist mapping, `servoplan ik`."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.kinematics import (
    IKOptions,
    camera_twist_to_joint_velocity,
    damped_pinv,
    fk,
    frame_jacobian,
    ik,
    pose_error,
    se3_exp,
    se3_inverse,
    se3_log,
    view_pose,
)
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Pose, TargetBox, matrix_from_xyz_rpy


@pytest.fixture(scope="module")
def hp20d():
    return load_robot("hp20d")


@pytest.fixture(scope="module")
def ur5():
    return load_robot("ur5")


def _residual(robot, q, T, frame=None) -> float:
    """Independent residual: norm of log6(T(q)^-1 T)."""
    return float(np.linalg.norm(se3_log(se3_inverse(fk(robot, q, frame)) @ T)))


# ---------------------------------------------------------------- FK


def test_fk_zero_pose_matches_hand_computation(hp20d):
    T = fk(hp20d, np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [1.050, 0.0, 1.405], atol=1e-12)
    # tool0: z = outward flange normal = world +x, x = link_6 +z = world +z, y = z × x = -world y
    np.testing.assert_allclose(T[:3, :3], [[0, 0, 1], [0, -1, 0], [1, 0, 0]], atol=1e-12)
    C = fk(hp20d, np.zeros(6), "camera_optical")
    np.testing.assert_allclose(C[:3, 3], [1.150, 0.0, 1.405], atol=1e-12)
    # optical frame looking forward: z = +x, x (image right) = -y, y (image down) = -z
    np.testing.assert_allclose(C[:3, :3], [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-12)


def test_fk_single_joint_rotations_by_hand(hp20d):
    # S = +90°: everything turns about world z, the flange goes to +y
    T = fk(hp20d, [math.pi / 2, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(T[:3, 3], [0.0, 1.050, 1.405], atol=1e-12)
    # L = +90° about +y through (0.150, 0, 0.505): the flange offset (0.9, 0, 0.9) maps to (0.9, 0, -0.9)
    T = fk(hp20d, [0, math.pi / 2, 0, 0, 0, 0])
    np.testing.assert_allclose(T[:3, 3], [1.050, 0.0, -0.395], atol=1e-12)
    # B = +90° about -y through the wrist centre (0.945, 0, 1.405) tilts +x up: the flange faces up, 0.105 above it
    T = fk(hp20d, [0, 0, 0, 0, math.pi / 2, 0])
    np.testing.assert_allclose(T[:3, 3], [0.945, 0.0, 1.510], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0, 0, 1], atol=1e-12)


def test_fk_rejects_bad_input(hp20d):
    with pytest.raises(InvalidRequest) as exc:
        fk(hp20d, [0, 0, 0])
    assert exc.value.field == "q"
    with pytest.raises(InvalidRequest) as exc:
        fk(hp20d, [0, 0, float("nan"), 0, 0, 0])
    assert exc.value.field == "q"
    with pytest.raises(InvalidRequest) as exc:
        fk(hp20d, np.zeros(6), "no_such_frame")
    assert exc.value.field == "link"
    with pytest.raises(InvalidRequest) as exc:
        frame_jacobian(hp20d, np.zeros(6), reference="body")
    assert exc.value.field == "reference"


# ---------------------------------------------------------------- Jacobians


def _fd_jacobians(robot, q, frame, eps=1e-6):
    """Central differences of FK: world spatial twist, local twist, frame-origin velocity (world axes)."""
    T = fk(robot, q, frame)
    Jw = np.zeros((6, robot.nq))
    Jl = np.zeros((6, robot.nq))
    Ja = np.zeros((6, robot.nq))
    for i in range(robot.nq):
        e = np.zeros(robot.nq)
        e[i] = eps
        Tp, Tm = fk(robot, q + e, frame), fk(robot, q - e, frame)
        Jw[:, i] = (se3_log(Tp @ se3_inverse(T)) - se3_log(Tm @ se3_inverse(T))) / (2 * eps)
        Jl[:, i] = (se3_log(se3_inverse(T) @ Tp) - se3_log(se3_inverse(T) @ Tm)) / (2 * eps)
        Ja[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * eps)
        Ja[3:, i] = Jw[3:, i]
    return Jw, Jl, Ja


@pytest.mark.parametrize("name,frame", [("hp20d", None), ("hp20d", "camera_optical"), ("ur5", None)])
def test_frame_jacobian_matches_finite_differences(name, frame):
    robot = load_robot(name)
    rng = np.random.default_rng(11)
    for q in robot.random_configurations(rng, 5):
        Jw, Jl, Ja = _fd_jacobians(robot, q, frame)
        np.testing.assert_allclose(frame_jacobian(robot, q, frame, "world"), Jw, atol=1e-6)
        np.testing.assert_allclose(frame_jacobian(robot, q, frame, "local"), Jl, atol=1e-6)
        np.testing.assert_allclose(frame_jacobian(robot, q, frame, "local_world_aligned"), Ja, atol=1e-6)


def test_se3_helpers_round_trip():
    rng = np.random.default_rng(2)
    for _ in range(20):
        xi = rng.normal(size=6) * [1, 1, 1, 0.8, 0.8, 0.8]
        T = se3_exp(xi)
        np.testing.assert_allclose(se3_exp(se3_log(T)), T, atol=1e-10)
        np.testing.assert_allclose(se3_inverse(T) @ T, np.eye(4), atol=1e-12)
    A = matrix_from_xyz_rpy([0, 0, 0], [0, 0, 0])
    B = matrix_from_xyz_rpy([0.3, 0.4, 0.0], [0, 0, math.radians(30)])
    t, r = pose_error(A, B)
    assert t == pytest.approx(0.5) and r == pytest.approx(30.0)


# ---------------------------------------------------------------- IK


def _round_trips(robot, n, seed):
    rng = np.random.default_rng(seed)
    Q = robot.random_configurations(rng, n)
    solved = 0
    for q in Q:
        T = fk(robot, q)
        res = ik(robot, T, q0=robot.random_configurations(rng, 1)[0], rng=rng)
        if res.success:
            resid = _residual(robot, res.q, T)
            assert resid < 1e-4
            assert res.residual == pytest.approx(resid, abs=1e-9)
            assert np.all(res.q >= robot.lower) and np.all(res.q <= robot.upper)
            solved += 1
    return solved / n


def test_ik_round_trip_200_random_poses_hp20d(hp20d):
    assert _round_trips(hp20d, 200, seed=5) >= 0.98


def test_ik_round_trip_random_poses_ur5(ur5):
    assert _round_trips(ur5, 50, seed=6) >= 0.98


def test_ik_camera_frame_and_default_seed(hp20d):
    q = np.array([0.2, 0.3, -0.1, 0.4, -0.9, 0.5])
    T = fk(hp20d, q, "camera_optical")
    res = ik(hp20d, T, frame="camera_optical")
    assert res.success and _residual(hp20d, res.q, T, "camera_optical") < 1e-4


def test_ik_never_returns_a_rejected_configuration(hp20d):
    rng = np.random.default_rng(8)
    rejected_seen: list[np.ndarray] = []

    def shoulder_left_only(q: np.ndarray) -> bool:
        ok = bool(q[0] > 0.0)
        if not ok:
            rejected_seen.append(q.copy())
        return ok

    successes = 0
    for q in hp20d.random_configurations(rng, 20):
        q[0] = abs(q[0]) * 0.5 + 0.05  # a pose reachable with S > 0 ...
        T = fk(hp20d, q)
        res = ik(hp20d, T, q0=-q, rng=rng, is_valid=shoulder_left_only)  # ... seeded on the wrong side
        if res.success:
            successes += 1
            assert res.q[0] > 0.0 and _residual(hp20d, res.q, T) < 1e-4
        assert not any(np.array_equal(res.q, r) for r in rejected_seen)
    assert successes >= 18
    assert rejected_seen, "the predicate never rejected anything: the test would prove nothing"


def test_ik_all_rejected_fails(hp20d):
    calls = []

    def never(q: np.ndarray) -> bool:
        calls.append(q)
        return False

    T = fk(hp20d, [0.1, 0.2, 0.1, 0.0, 0.5, 0.0])
    res = ik(hp20d, T, rng=np.random.default_rng(0), is_valid=never, options=IKOptions(restarts=3))
    assert not res.success and res.rejected >= 1 and calls
    assert not any(np.array_equal(res.q, c) for c in calls)


def test_ik_unreachable_pose_fails_cleanly(hp20d):
    T = matrix_from_xyz_rpy([5.0, 0.0, 1.0], [0, 0, 0])
    res = ik(hp20d, T, rng=np.random.default_rng(0), options=IKOptions(restarts=2))
    assert not res.success and res.residual > 1.0 and res.q.shape == (6,)


def test_ik_options_validation():
    IKOptions()  # every default is within its own range
    for kwargs, fld in [
        ({"tolerance": 0.0}, "tolerance"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"max_iterations": 2.5}, "max_iterations"),
        ({"damping": -1.0}, "damping"),
        ({"restarts": -1}, "restarts"),
        ({"step_limit": float("nan")}, "step_limit"),
        ({"time_limit": 0.0}, "time_limit"),
    ]:
        with pytest.raises(InvalidRequest) as exc:
            IKOptions(**kwargs)
        assert exc.value.field == fld


def test_ik_rejects_bad_target(hp20d):
    with pytest.raises(InvalidRequest) as exc:
        ik(hp20d, np.eye(3))
    assert exc.value.field == "target_T"
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InvalidRequest):
        ik(hp20d, bad)


# ---------------------------------------------------------------- view pose


def test_view_pose_geometry():
    box = TargetBox(size=[0.3, 0.2, 0.12], pose=Pose(xyz=[1.1, -0.2, 0.4], rpy=[0.2, -0.1, 0.7]))
    T = view_pose(box, 0.4)
    top = box.top_face_matrix()
    centre, normal = top[:3, 3], top[:3, 2]
    np.testing.assert_allclose(np.linalg.norm(T[:3, 3] - centre), 0.4, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], centre + 0.4 * normal, atol=1e-12)
    ray = (centre - T[:3, 3]) / 0.4
    np.testing.assert_allclose(T[:3, 2], ray, atol=1e-12)  # optical axis hits the top-face centre
    np.testing.assert_allclose(T[:3, 0], top[:3, 0], atol=1e-12)  # image x along the box's x
    np.testing.assert_allclose(T[:3, 1], -top[:3, 1], atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    # the top-face centre projects to the principal point: camera coordinates (0, 0, height)
    p_cam = se3_inverse(T) @ np.append(centre, 1.0)
    np.testing.assert_allclose(p_cam[:3], [0, 0, 0.4], atol=1e-12)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InvalidRequest) as exc:
            view_pose(box, bad)
        assert exc.value.field == "height"


def test_view_pose_is_reachable_by_ik(hp20d):
    box = TargetBox(size=[0.3, 0.2, 0.12], pose=Pose(xyz=[1.3, 0.0, 0.66], rpy=[0, 0, 0.3]))
    T = view_pose(box, 0.4)
    res = ik(hp20d, T, frame="camera_optical", rng=np.random.default_rng(1))
    assert res.success
    t, r = pose_error(fk(hp20d, res.q, "camera_optical"), T)
    assert t < 1e-5 and r < 1e-3


# ---------------------------------------------------------------- twist -> joint velocity


def test_camera_twist_reproduced_away_from_singularities(hp20d):
    rng = np.random.default_rng(4)
    tested = 0
    for q in hp20d.random_configurations(rng, 40):
        J = frame_jacobian(hp20d, q, "camera_optical", "local")
        if np.linalg.svd(J, compute_uv=False)[-1] < 0.1:
            continue
        v = rng.normal(size=6) * 0.1
        qd = camera_twist_to_joint_velocity(hp20d, q, v)
        np.testing.assert_allclose(J @ qd, v, atol=1e-10)
        # independent check through FK: moving along qd for a short time gives the twist in the camera frame
        eps = 1e-6
        T0, T1 = fk(hp20d, q, "camera_optical"), fk(hp20d, q + eps * qd, "camera_optical")
        np.testing.assert_allclose(se3_log(se3_inverse(T0) @ T1) / eps, v, atol=1e-5)
        tested += 1
    assert tested >= 10


def test_camera_twist_damped_at_a_singularity(hp20d):
    q = np.array([0.0, 0.3, 0.2, 0.0, 0.0, 0.0])  # B = 0: R and T axes aligned (wrist singularity)
    J = frame_jacobian(hp20d, q, "camera_optical", "local")
    assert np.linalg.svd(J, compute_uv=False)[-1] < 1e-9
    v = np.array([0.05, -0.02, 0.03, 0.1, 0.2, -0.1])
    damping = 1e-3
    qd = camera_twist_to_joint_velocity(hp20d, q, v, damping=damping)
    assert np.all(np.isfinite(qd))
    # at most 1 / (2 λ) gain per singular direction
    assert np.linalg.norm(qd) <= np.linalg.norm(v) / (2 * math.sqrt(damping)) + 1e-9
    # an undamped pseudo-inverse would reach the unreachable component with a huge velocity; damped, we don't
    assert np.linalg.norm(qd) < 100


def test_damped_pinv_is_exact_when_well_conditioned():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(6, 6)) + 3 * np.eye(6)
    np.testing.assert_allclose(damped_pinv(J), np.linalg.inv(J), atol=1e-10)


# ---------------------------------------------------------------- CLI


def test_cli_ik_by_name_and_by_file(tmp_path, capsys):
    from servoplan.cli import main

    robot = load_robot("hp20d")
    q = np.array([0.3, 0.2, 0.1, -0.4, -0.8, 0.6])
    T = fk(robot, q)
    from servoplan.robot.scene import rpy_from_matrix

    xyz = [str(v) for v in T[:3, 3]]
    rpy = [str(v) for v in rpy_from_matrix(T)]
    assert main(["ik", "hp20d", "--xyz", *xyz, "--rpy", *rpy, "--seed", "2", "--no-collision"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "SUCCESS" and out["pose_error"]["translation_m"] < 1e-5
    assert _residual(robot, out["q"], T) < 1e-4

    req = {"robot": "hp20d", "xyz": [5.0, 0.0, 1.0], "rpy": [0, 0, 0], "collision": False, "restarts": 1}
    f = tmp_path / "ik.json"
    f.write_text(json.dumps(req))
    assert main(["ik", str(f)]) == 1
    assert json.loads(capsys.readouterr().out)["status"] == "NO_IK_SOLUTION"

    f.write_text(json.dumps({**req, "xyz": [1, 2]}))
    assert main(["ik", str(f)]) == 2
    err = json.loads(capsys.readouterr().out)
    assert err["status"] == "INVALID_REQUEST" and err["field"] == "xyz"
    assert main(["ik", "hp20d", "--xyz", "1", "0", "1", "--link", "nope"]) == 2
    assert json.loads(capsys.readouterr().out)["field"] == "link"


def test_frame_positions_match_fk():
    from servoplan.robot.kinematics import frame_positions

    for name in ("hp20d", "ur5", "panda"):  # aligned and unaligned revolute axes, 6 and 7 joints
        robot = load_robot(name)
        Q = robot.random_configurations(np.random.default_rng(4), 25)
        P = frame_positions(robot, Q)
        assert P.shape == (25, 3)
        for q, p in zip(Q, P, strict=True):
            assert np.allclose(fk(robot, q)[:3, 3], p, atol=1e-9)
        cam = frame_positions(robot, Q[:3], robot.camera_frame) if name == "hp20d" else None
        if cam is not None:
            assert np.allclose(cam[0], fk(robot, Q[0], robot.camera_frame)[:3, 3])
