"""Timed trajectories (planners/trajectory.py): limits at every sample, rest at both ends, stops at waypoints when
asked, certified blends and the fallback to stops, the CSV and JointTrajectory exports, and plan() with
``trajectory`` in the problem."""

from __future__ import annotations

import json

import numpy as np
import pytest

from servoplan.contract.errors import InvalidRequest
from servoplan.planners.api import plan
from servoplan.planners.problem import PlanRequest
from servoplan.planners.trajectory import (
    DEFAULT_ACCELERATION_TIME,
    BlendedPath,
    csv_text,
    from_joint_trajectory,
    joint_trajectory,
    parameterize,
    read_csv,
    robot_limits,
)
from servoplan.robot.checking.planar import PlanarChecker
from servoplan.robot.model import load_robot
from servoplan.robot.sim import time_parameterize

V = np.array([2.0, 1.5, 3.0])
A = V / DEFAULT_ACCELERATION_TIME


def _random_path(rng: np.random.Generator, m: int = 5, nq: int = 3) -> np.ndarray:
    return np.cumsum(rng.uniform(-1.0, 1.0, size=(m, nq)), axis=0)


def _assert_within_limits(tr) -> None:
    assert np.all(np.abs(tr.qd) <= tr.velocity_limit * (1 + 1e-9))
    assert np.all(np.abs(tr.qdd) <= tr.acceleration_limit * 1.01)


@pytest.mark.parametrize("seed", range(4))
def test_limits_hold_at_every_sample_and_ends_are_at_rest(seed):
    rng = np.random.default_rng(seed)
    P = _random_path(rng, m=int(rng.integers(3, 7)))
    tr = parameterize(P, V, A, 100.0)
    _assert_within_limits(tr)
    np.testing.assert_array_equal(tr.q[0], P[0])
    np.testing.assert_array_equal(tr.q[-1], P[-1])
    assert not tr.qd[0].any() and not tr.qd[-1].any()
    np.testing.assert_allclose(np.diff(tr.t), 0.01, atol=1e-12)  # uniform at the rate
    assert tr.blended and tr.stops == [] and tr.fallback_reason is None
    # positions are the integral of the velocities (the samples are one consistent motion)
    np.testing.assert_allclose(np.diff(tr.q, axis=0), 0.5 * (tr.qd[1:] + tr.qd[:-1]) * 0.01, atol=2e-3)
    # the limits act: some joint reaches 90 % of its velocity or acceleration limit
    assert max(np.max(np.abs(tr.qd) / V), np.max(np.abs(tr.qdd) / A)) > 0.9


def test_blends_beat_the_rest_to_rest_trapezoids_and_stop_at_waypoints_matches_them():
    P = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.0], [1.5, 1.5, 0.3], [0.5, 2.0, 1.0], [0.0, 1.0, 1.2]])
    blended = parameterize(P, V, A, 100.0)
    stopped = parameterize(P, V, A, 100.0, stop_at_waypoints=True)
    trapezoids = time_parameterize(P, V, A, 0.01)
    assert blended.duration < 0.85 * trapezoids.duration
    assert stopped.duration == pytest.approx(trapezoids.duration, rel=0.05)
    _assert_within_limits(stopped)
    assert stopped.stops == [1, 2, 3] and not stopped.blended
    for k in (1, 2, 3):  # each waypoint is a sample, at rest
        i = int(np.argmin(np.max(np.abs(stopped.q - P[k]), axis=1)))
        np.testing.assert_allclose(stopped.q[i], P[k], atol=1e-12)
        assert not stopped.qd[i].any()
    # blended: the motion keeps moving near each waypoint, within the deviation (+ one sample step) of it
    for k in (1, 2, 3):
        d = np.linalg.norm(blended.q - P[k], axis=1)
        i = int(np.argmin(d))
        assert d[i] <= blended.max_deviation + 0.05 and np.linalg.norm(blended.qd[i]) > 0.1


def test_blended_path_geometry_is_continuous_and_unit_speed():
    P = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 3.0]])
    path = BlendedPath(P, {1: 0.3, 2: 0.3})
    s = np.linspace(0, path.length, 2001)
    q, d1 = path(s, 0), path(s, 1)
    np.testing.assert_allclose(np.linalg.norm(d1, axis=1), 1.0, atol=1e-9)
    assert np.max(np.linalg.norm(np.diff(q, axis=0), axis=1)) <= (s[1] - s[0]) * (1 + 1e-9)
    np.testing.assert_array_equal(q[0], P[0])
    np.testing.assert_array_equal(q[-1], P[-1])
    # finite differences of the first derivative match the second (on the arcs too)
    h = 1e-6
    mid = s[1:-1]
    np.testing.assert_allclose((path(mid + h, 1) - path(mid - h, 1)) / (2 * h), path(mid, 2), atol=2e-3)


def _corner_problem(square: list[list[float]]) -> tuple[np.ndarray, PlanarChecker]:
    """A right-angle corner at (5, 1) and a square between it and its 0.3 rad blend (blends of 0.3, 0.075 and
    0.019 rad pass their middles at 0.21, 0.053 and 0.013 from the corner along the diagonal)."""
    P = np.array([[1.0, 1.0], [5.0, 1.0], [5.0, 5.0]])
    return P, PlanarChecker([[0.0, 10.0], [0.0, 10.0]], [square])


def test_a_blend_that_would_clip_an_obstacle_is_shrunk_then_certified():
    # a square inside the corner at (5, 1): the segments are free, the 0.3 rad blend cuts through it
    P, checker = _corner_problem([[4.75, 1.05], [4.95, 1.05], [4.95, 1.25], [4.75, 1.25]])
    assert checker.check_motion(P[0], P[1]) and checker.check_motion(P[1], P[2])
    assert not parameterize(P, [1.0, 1.0], [2.5, 2.5], 50.0, checker=None).certified  # None: not checked
    loose = parameterize(P, [1.0, 1.0], [2.5, 2.5], 50.0, deviation=0.3)
    assert not all(checker.check_motion(a, b) for a, b in zip(loose.q[:-1], loose.q[1:], strict=True))
    tr = parameterize(P, [1.0, 1.0], [2.5, 2.5], 50.0, checker=checker, deviation=0.3)
    assert tr.certified is True and tr.blended and tr.stops == [] and tr.fallback_reason is None
    assert tr.max_deviation < 0.1
    assert all(checker.is_valid_batch(tr.q)) and all(
        checker.check_motion(a, b) for a, b in zip(tr.q[:-1], tr.q[1:], strict=True))


def test_a_blend_that_collides_even_when_shrunk_falls_back_to_a_stop():
    P, checker = _corner_problem([[4.7, 1.01], [4.99, 1.01], [4.99, 1.3], [4.7, 1.3]])
    assert checker.check_motion(P[0], P[1]) and checker.check_motion(P[1], P[2])
    tr = parameterize(P, [1.0, 1.0], [2.5, 2.5], 50.0, checker=checker, deviation=0.3)
    assert tr.certified is True and not tr.blended and tr.stops == [1]
    assert "waypoint 1" in tr.fallback_reason
    i = int(np.argmin(np.max(np.abs(tr.q - P[1]), axis=1)))
    np.testing.assert_allclose(tr.q[i], P[1], atol=1e-12)
    assert not tr.qd[i].any()
    _assert_within_limits(tr)


def test_csv_and_joint_trajectory_round_trip(tmp_path):
    tr = parameterize(_random_path(np.random.default_rng(5)), V, A, 250.0, joint_names=["a", "b", "c"])
    path = tmp_path / "traj.csv"
    path.write_text(csv_text(tr))
    header = path.read_text().splitlines()[0].split(",")
    assert header == ["t", "q_a", "q_b", "q_c", "qd_a", "qd_b", "qd_c", "qdd_a", "qdd_b", "qdd_c"]
    back = read_csv(path)
    assert back["joint_names"] == ["a", "b", "c"]
    for key in ("t", "q", "qd", "qdd"):
        np.testing.assert_array_equal(back[key], getattr(tr, key))  # repr() of floats is exact
    msg = json.loads(json.dumps(joint_trajectory(tr)))
    assert msg["joint_names"] == ["a", "b", "c"] and len(msg["points"]) == tr.t.size
    p = msg["points"][7]
    assert set(p) >= {"positions", "velocities", "accelerations", "time_from_start"}
    assert set(p["time_from_start"]) == {"sec", "nanosec"} and 0 <= p["time_from_start"]["nanosec"] < 10**9
    jt = from_joint_trajectory(msg)
    np.testing.assert_allclose(jt["t"], tr.t, atol=1e-9)  # nanosecond stamps
    for key in ("q", "qd", "qdd"):
        np.testing.assert_array_equal(jt[key], getattr(tr, key))


def test_robot_limits_default_and_overrides_name_the_field():
    robot = load_robot("hp20d")
    v, a = robot_limits(robot)
    np.testing.assert_allclose(v, robot.velocity_limit)
    np.testing.assert_allclose(a, robot.velocity_limit / DEFAULT_ACCELERATION_TIME)
    _, a2 = robot_limits(robot, acceleration=[2.0] * 6)
    assert a2.tolist() == [2.0] * 6
    with pytest.raises(InvalidRequest) as e:
        robot_limits(robot, acceleration=[2.0] * 5)
    assert e.value.field == "limits.acceleration"
    with pytest.raises(InvalidRequest) as e:
        robot_limits(None)
    assert e.value.field == "limits.velocity"


HP20D = {"robot": "hp20d", "scene": {"obstacles": [{"name": "crate", "shape": "box", "size": [0.4, 0.4, 0.6],
                                                    "pose": {"xyz": [1.0, 0.3, 0.3], "rpy": [0, 0, 0]}}]},
         "start": [0, 0, 0, 0, 0, 0], "goal": [0.8, 0.4, -0.2, 0.0, 0.6, 0.0], "allowed_planning_time": 5.0,
         "seed": 7}


def test_plan_returns_a_certified_trajectory_when_asked():
    res = plan(PlanRequest.from_json({**HP20D, "trajectory": {"rate_hz": 100}}))
    assert res.success and res.trajectory is not None
    out = res.to_json()["trajectory"]
    assert out["joint_names"] == load_robot("hp20d").joint_names and out["rate_hz"] == 100
    assert len(out["t"]) == len(out["q"]) == len(out["qd"]) == len(out["qdd"])
    assert out["q"][0] == pytest.approx(HP20D["start"]) and out["q"][-1] == pytest.approx(HP20D["goal"])
    assert out["certified"] is True and out["duration"] == pytest.approx(out["t"][-1])
    assert "trajectory" in res.stats["stages_s"]
    from servoplan.contract.problem import PlanResultModel

    PlanResultModel.model_validate(res.to_json())  # the contract's result model accepts it
    assert "trajectory" not in plan(PlanRequest.from_json({**HP20D, "trajectory": False})).to_json()


def test_limits_override_slows_the_trajectory():
    fast = plan(PlanRequest.from_json({**HP20D, "trajectory": {"rate_hz": 50}})).trajectory
    slow = plan(PlanRequest.from_json({**HP20D, "trajectory": {"rate_hz": 50},
                                       "limits": {"acceleration": [1.0] * 6, "velocity": [0.5] * 6}})).trajectory
    assert slow.duration > 1.5 * fast.duration
    assert np.all(np.abs(slow.qdd) <= 1.01) and np.all(np.abs(slow.qd) <= 0.5 + 1e-9)


@pytest.mark.parametrize("patch, field", [
    ({"trajectory": {"rate_hz": 0}}, "trajectory.rate_hz"),
    ({"trajectory": {"rate_hz": "fast"}}, "trajectory.rate_hz"),
    ({"trajectory": {"rate_hz": 100}, "limits": {"acceleration": [1.0] * 5}}, "limits.acceleration"),
    ({"trajectory": {"rate_hz": 100}, "limits": {"acceleration": [1.0, 1, 1, 1, 1, -1]}}, "limits.acceleration[5]"),
    ({"trajectory": {"rate_hz": 100}, "limits": {"velocity": [1.0] * 7}}, "limits.velocity"),
])
def test_bad_trajectory_fields_are_refused_naming_them(patch, field):
    with pytest.raises(InvalidRequest) as e:
        PlanRequest.from_json({**HP20D, **patch})
    assert e.value.field == field


def test_point2d_needs_limits_for_a_trajectory():
    data = {"robot": "point2d", "bounds": [[0, 10], [0, 10]], "scene": {"polygons": [
        [[4.0, 0.0], [6.0, 0.0], [6.0, 6.0], [4.0, 6.0]]]}, "start": [1.0, 1.0], "goal": [9.0, 1.0], "seed": 1,
        "trajectory": {"rate_hz": 20}}
    with pytest.raises(InvalidRequest) as e:
        PlanRequest.from_json(data)
    assert e.value.field == "limits.velocity"
    res = plan(PlanRequest.from_json({**data, "limits": {"velocity": [1.0, 1.0], "acceleration": [2.0, 2.0]}}))
    tr = res.trajectory
    assert res.success and tr.joint_names == ["x", "y"] and tr.certified
    _assert_within_limits(tr)


def test_the_trapezoid_fallback_of_a_straight_segment_respects_the_limits():
    from servoplan.planners.trajectory import _trapezoid

    q0, q1 = np.array([0.0, 0.0, 0.0]), np.array([1.0, -2.0, 0.5])
    t, q, qd, qdd = _trapezoid(q0, q1, V, A, 100.0)
    np.testing.assert_array_equal(q[0], q0)
    np.testing.assert_allclose(q[-1], q1, atol=1e-12)
    assert not qd[0].any() and not qd[-1].any()
    assert np.all(np.abs(qd) <= V * (1 + 1e-9)) and np.all(np.abs(qdd) <= A * (1 + 1e-9))
    ref = time_parameterize(np.array([q0, q1]), V, A, 0.01)
    assert t[-1] == pytest.approx(ref.duration, abs=0.011)
    np.testing.assert_allclose(np.diff(q, axis=0), 0.5 * (qd[1:] + qd[:-1]) * 0.01, atol=1e-4)  # kinks: 1e-5
