"""Tests of robot/sim.py: limits in step/hold, the trapezoidal time parameterisation, executing paths with checks."""

from __future__ import annotations

import math

import coal
import numpy as np
import pinocchio as pin
import pytest

from servoplan.contract.errors import InvalidRequest
from servoplan.robot.model import load_robot
from servoplan.robot.sim import KinematicSim, SimOptions, time_parameterize


@pytest.fixture(scope="module")
def hp20d():
    return load_robot("hp20d")


class SphereChecker:
    """A real, minimal checker: the robot's collision geometry against one sphere, straight from pinocchio + coal.

    Independent of robot/checking/exact.py on purpose (the sim must work with any duck-typed checker).
    """

    def __init__(self, robot, centre, radius):
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.gmodel = robot.collision_model
        self.gdata = pin.GeometryData(self.gmodel)
        self.sphere = coal.Sphere(float(radius))
        self.tf = coal.Transform3s(np.eye(3), np.asarray(centre, dtype=float))
        self.configs = 0

    def is_valid(self, q) -> bool:
        q = np.asarray(q, dtype=float)
        self.configs += 1
        if np.any(q < self.robot.lower - 1e-12) or np.any(q > self.robot.upper + 1e-12):
            return False
        pin.updateGeometryPlacements(self.model, self.data, self.gmodel, self.gdata, q)
        for i, go in enumerate(self.gmodel.geometryObjects):
            M = self.gdata.oMg[i]
            req, res = coal.CollisionRequest(), coal.CollisionResult()
            if coal.collide(go.geometry, coal.Transform3s(M.rotation, M.translation), self.sphere, self.tf, req, res):
                return False
        return True

    def check_motion(self, q0, q1, step=0.01) -> bool:
        q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
        n = max(1, math.ceil(float(np.max(np.abs(q1 - q0))) / step))
        return all(self.is_valid(q0 + (i / n) * (q1 - q0)) for i in range(1, n + 1))


# ---------------------------------------------------------------- options


def test_sim_options_validation(hp20d):
    SimOptions()  # defaults are valid
    for kwargs, fld in [
        ({"dt": 0.0}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"velocity_scale": 1.5}, "velocity_scale"),
        ({"acceleration_time": -1.0}, "acceleration_time"),
        ({"acceleration_limit": (1.0, -2.0)}, "acceleration_limit[1]"),
    ]:
        with pytest.raises(InvalidRequest) as exc:
            SimOptions(**kwargs)
        assert exc.value.field == fld
    with pytest.raises(InvalidRequest) as exc:
        KinematicSim(hp20d, np.zeros(6), SimOptions(acceleration_limit=(1.0, 2.0)))
    assert exc.value.field == "acceleration_limit"
    with pytest.raises(InvalidRequest) as exc:
        KinematicSim(hp20d, np.full(6, 10.0))
    assert exc.value.field.startswith("q0")
    sim = KinematicSim(hp20d, np.zeros(6))
    with pytest.raises(InvalidRequest) as exc:
        sim.step([0.0] * 5)
    assert exc.value.field == "qd_cmd"
    with pytest.raises(InvalidRequest):
        sim.step([float("nan")] * 6)


# ---------------------------------------------------------------- step / hold


def test_step_respects_velocity_and_acceleration_limits(hp20d):
    cmd = np.array([10.0, -10.0, 5.0, 40.0, -40.0, 60.0])  # far above every limit
    q0 = 0.95 * np.where(cmd > 0, hp20d.lower, hp20d.upper)  # room to run without reaching a joint limit
    sim = KinematicSim(hp20d, q0, SimOptions(velocity_scale=0.5))
    vmax, amax, dt = hp20d.velocity_limit * 0.5, sim.amax, sim.dt
    np.testing.assert_allclose(amax, vmax / 0.4)
    prev = sim.qd
    clipped_acc = clipped_vel = 0
    for _ in range(200):
        info = sim.step(cmd)
        assert np.all(np.abs(info.qd) <= vmax * (1 + 1e-9))
        assert np.all(np.abs(info.qd - prev) <= amax * dt * (1 + 1e-9))
        clipped_acc += info.acceleration_clipped
        clipped_vel += info.velocity_clipped
        prev = info.qd
        assert not info.joint_limit
    assert clipped_vel == 200 and clipped_acc > 10  # the limits really acted
    # at cruise the direction of the command is kept (one common scale factor)
    direction = cmd / np.max(np.abs(cmd) / vmax)
    np.testing.assert_allclose(sim.qd, direction, rtol=1e-9)
    # braking: zero command, the velocity decays at no more than amax
    before = sim.qd
    info = sim.step(np.zeros(6))
    assert np.all(np.abs(info.qd - before) <= amax * dt * (1 + 1e-9)) and np.any(info.qd != 0)
    info = sim.hold(1.0)
    np.testing.assert_allclose(info.qd, 0.0, atol=1e-12)
    log = sim.log
    assert log.t.shape[0] == log.q.shape[0] == log.qd.shape[0] == log.qd_cmd.shape[0] == 1 + 201 + 250
    np.testing.assert_allclose(np.diff(log.t), dt)
    np.testing.assert_allclose(log.qd_cmd[1], cmd)
    # integration: q advances by qd * dt
    np.testing.assert_allclose(np.diff(log.q, axis=0), log.qd[1:] * dt, atol=1e-12)


def test_step_stops_at_joint_limit_and_reports_it(hp20d):
    upper = hp20d.upper
    q0 = np.zeros(6)
    q0[2] = upper[2] - 0.05
    sim = KinematicSim(hp20d, q0)
    cmd = np.zeros(6)
    cmd[2] = 1.0
    hits = []
    for _ in range(100):
        info = sim.step(cmd)
        assert info.q[2] <= upper[2]
        if info.joint_limit:
            hits.append(info)
    assert hits, "never reached the limit"
    first = hits[0]
    assert first.limited_joints == (2,) and first.q[2] == upper[2] and first.qd[2] == 0.0
    assert all(h.q[2] == upper[2] for h in hits)
    # moving away from the limit is allowed and unflagged
    info = sim.step(-cmd)
    assert not info.joint_limit and info.q[2] < upper[2]


def test_step_reports_collisions_with_a_checker(hp20d):
    checker = SphereChecker(hp20d, centre=[1.05, 0.0, 1.405], radius=0.05)  # around the flange at zero
    q0 = np.array([-0.4, 0, 0, 0, 0, 0])
    sim = KinematicSim(hp20d, q0, checker=checker)
    flags = [sim.step([1.0, 0, 0, 0, 0, 0]).in_collision for _ in range(200)]
    assert flags[0] is False and any(flags) and flags[-1] is False


# ---------------------------------------------------------------- time parameterisation


def _numeric_checks(traj, P, vmax, amax):
    dt = traj.dt
    np.testing.assert_allclose(np.diff(traj.t), dt, atol=1e-12)
    vel = np.diff(traj.q, axis=0) / dt  # mean velocity over each sample interval
    assert np.all(np.abs(vel) <= vmax * (1 + 1e-9))
    acc = np.diff(vel, axis=0) / dt
    assert np.all(np.abs(acc) <= amax * (1 + 1e-6))
    assert np.all(np.abs(traj.qd) <= vmax * (1 + 1e-9))
    # exact waypoints, zero velocity there
    np.testing.assert_array_equal(traj.q[traj.waypoint_index], P)
    np.testing.assert_allclose(traj.qd[traj.waypoint_index], 0.0, atol=1e-12)
    np.testing.assert_allclose(traj.waypoint_times, traj.t[traj.waypoint_index])
    # every sample lies on the straight segment of its waypoints (no corner cutting)
    for k in range(1, len(P)):
        a, b = traj.waypoint_index[k - 1], traj.waypoint_index[k]
        seg = P[k] - P[k - 1]
        if not np.any(seg):
            continue
        s = (traj.q[a : b + 1] - P[k - 1]) @ seg / (seg @ seg)
        np.testing.assert_allclose(traj.q[a : b + 1], P[k - 1] + s[:, None] * seg, atol=1e-12)
        assert np.all(np.diff(s) >= -1e-12) and s.min() >= -1e-12 and s.max() <= 1 + 1e-12


def test_time_parameterize_respects_limits_and_hits_waypoints(hp20d):
    rng = np.random.default_rng(3)
    vmax = hp20d.velocity_limit * 0.3
    amax = vmax * 2.0
    P = hp20d.random_configurations(rng, 6)
    P = np.vstack([P[:3], P[2:3], P[3:]])  # a repeated waypoint (zero-length segment)
    traj = time_parameterize(P, vmax, amax, dt=0.004)
    _numeric_checks(traj, P, vmax, amax)
    assert traj.waypoint_times[3] == traj.waypoint_times[2]


def test_time_parameterize_is_time_optimal_per_segment():
    # one joint, trapezoid: T = D/v + v/a ; triangle: T = 2 sqrt(D/a)
    dt = 0.001
    traj = time_parameterize([[0.0, 0.0], [2.0, 0.5]], vmax=[1.0, 1.0], amax=[2.0, 2.0], dt=dt)
    assert traj.duration == pytest.approx(2.0 / 1.0 + 1.0 / 2.0, abs=dt)
    assert np.max(np.abs(traj.qd[:, 0])) == pytest.approx(1.0, abs=1e-9)  # cruises at vmax
    traj = time_parameterize([[0.0], [0.1]], vmax=1.0, amax=2.0, dt=dt)
    assert traj.duration == pytest.approx(2 * math.sqrt(0.1 / 2.0), abs=dt)
    _numeric_checks(traj, np.array([[0.0], [0.1]]), np.array([1.0]), np.array([2.0]))
    # the slow joint sets the pace; the other is synchronised (arrives at the same time)
    traj = time_parameterize([[0.0, 0.0], [1.0, 3.0]], vmax=[1.0, 0.5], amax=[10.0, 10.0], dt=dt)
    assert traj.duration == pytest.approx(3.0 / 0.5 + 0.5 / 10.0, abs=dt)


def test_time_parameterize_rejects_bad_input():
    with pytest.raises(InvalidRequest) as exc:
        time_parameterize([[0.0, 0.0], [1.0, float("nan")]], 1.0, 1.0)
    assert exc.value.field == "path"
    with pytest.raises(InvalidRequest) as exc:
        time_parameterize([[0.0, 0.0], [1.0, 1.0]], [1.0, 0.0], 1.0)
    assert exc.value.field == "vmax"
    with pytest.raises(InvalidRequest) as exc:
        time_parameterize([[0.0, 0.0]], 1.0, [1.0, 2.0, 3.0])
    assert exc.value.field == "amax"


# ---------------------------------------------------------------- execute


def _paths():
    a = np.array([-0.6, 0.0, 0.0, 0.0, 0.0, 0.0])
    b = np.array([0.6, 0.0, 0.0, 0.0, 0.0, 0.0])
    lift = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])  # U up: the forearm rises above the sphere
    return a, b, [a, b], [a, a + lift, b + lift, b]


def test_execute_reports_a_collision_on_the_straight_path_and_none_on_the_detour(hp20d):
    sphere = SphereChecker(hp20d, centre=[1.05, 0.0, 1.405], radius=0.08)  # where the flange is at S = 0
    a, b, straight, detour = _paths()
    assert sphere.is_valid(a) and sphere.is_valid(b) and not sphere.is_valid(np.zeros(6))
    assert all(sphere.check_motion(p, q) for p, q in zip(detour[:-1], detour[1:], strict=True))

    sim = KinematicSim(hp20d, a, SimOptions(velocity_scale=0.5))
    ex = sim.execute(straight, checker=sphere)
    assert ex.checked and ex.collision_free is False and ex.completed
    assert ex.colliding_indices.size > 0
    # the collision happens around S = 0, i.e. mid-way through the (symmetric) motion
    mid = ex.trajectory.duration / 2
    assert ex.colliding_times.min() < mid < ex.colliding_times.max()
    np.testing.assert_allclose(np.abs(ex.q[ex.colliding_indices, 0]).min(), 0.0, atol=0.05)
    np.testing.assert_allclose(sim.q, b, atol=1e-12)
    # what was executed respects the limits and matches the reference
    assert np.all(np.abs(ex.qd) <= sim.vmax * (1 + 1e-9))
    np.testing.assert_allclose(ex.q[-1], b, atol=1e-12)
    log = sim.log
    np.testing.assert_allclose(log.q, ex.trajectory.q, atol=1e-9)
    acc = np.diff(log.qd, axis=0) / sim.dt
    assert np.all(np.abs(acc) <= sim.amax * (1 + 1e-6))

    sim2 = KinematicSim(hp20d, a, SimOptions(velocity_scale=0.5), checker=sphere)
    ex2 = sim2.execute(detour)  # the sim's own checker
    assert ex2.collision_free is True and ex2.colliding_indices.size == 0 and ex2.completed
    np.testing.assert_allclose(sim2.q, b, atol=1e-12)
    for k in ex2.trajectory.waypoint_index:  # every waypoint was recorded (no chord cuts a corner)
        assert np.any(np.all(np.isclose(ex2.q, ex2.trajectory.q[k], atol=1e-12), axis=1))
    assert ex2.summary()["collision_free"] is True


def test_execute_checks_segments_between_sparse_samples(hp20d):
    """With samples 0.5 s apart, the chords between samples must still catch the obstacle."""
    sphere = SphereChecker(hp20d, centre=[1.05, 0.0, 1.405], radius=0.08)
    a, b, straight, _ = _paths()
    sim = KinematicSim(hp20d, a)
    ex = sim.execute(straight, checker=sphere, sample_dt=0.5)
    assert ex.collision_free is False
    assert ex.t.size < 10
    assert all(sphere.is_valid(q) for q in ex.q), "a sample collides: the chords were not what caught it"
    ex_stop = KinematicSim(hp20d, a).execute(straight, checker=sphere, stop_on_collision=True)
    assert ex_stop.collision_free is False and not ex_stop.completed


def test_execute_without_checker_and_bad_start(hp20d):
    a, b, straight, _ = _paths()
    sim = KinematicSim(hp20d, a)
    ex = sim.execute(straight)
    assert ex.checked is False and ex.collision_free is None and ex.joint_limit is False
    np.testing.assert_allclose(sim.q, b, atol=1e-12)
    with pytest.raises(InvalidRequest) as exc:
        sim.execute(straight)  # the sim is at b now
    assert exc.value.field == "path[0]"
    with pytest.raises(InvalidRequest) as exc:
        sim.execute([b, np.full(6, 9.0)])
    assert exc.value.field.startswith("path[1]")


def test_execute_with_the_project_collision_checker(hp20d):
    """The same experiment through robot/checking/exact.py's CollisionChecker (robot + scene, self-collision too)."""
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.scene import Obstacle, Pose, Scene

    ball = Obstacle(name="ball", shape="sphere", radius=0.08, pose=Pose(xyz=[1.05, 0.0, 1.405]))
    checker = CollisionChecker(hp20d, Scene(obstacles=[ball]))
    a, b, straight, detour = _paths()
    ex = KinematicSim(hp20d, a).execute(straight, checker=checker)
    assert ex.collision_free is False and ex.colliding_indices.size > 0
    ex = KinematicSim(hp20d, a).execute(detour, checker=checker)
    assert ex.collision_free is True


def test_follow_runs_a_timed_trajectory_at_its_rate_and_checks_every_sample(hp20d):
    sphere = SphereChecker(hp20d, centre=[1.05, 0.0, 1.405], radius=0.08)
    a, b, straight, detour = _paths()
    sim = KinematicSim(hp20d, a, SimOptions(velocity_scale=0.5), checker=sphere)
    ref = time_parameterize(detour, sim.vmax, sim.amax, 0.01)  # 100 Hz, not the sim's 250 Hz
    ex = sim.follow(ref.t, ref.q)
    assert ex.collision_free is True and ex.completed and ex.tracking_error < 1e-9
    np.testing.assert_allclose(ex.t, ref.t, atol=1e-9)  # one sim step per sample, at the trajectory's rate
    np.testing.assert_allclose(sim.log.q, ref.q, atol=1e-9)
    np.testing.assert_allclose(sim.q, b, atol=1e-12)
    assert ex.summary()["tracking_error"] < 1e-9

    sim2 = KinematicSim(hp20d, a, SimOptions(velocity_scale=0.5))
    ref2 = time_parameterize(straight, sim2.vmax, sim2.amax, 0.01)
    ex2 = sim2.follow(ref2.t, ref2.q, checker=sphere, stop_on_collision=True)
    assert ex2.collision_free is False and not ex2.completed and ex2.colliding_indices.size == 1
    assert not sim2.qd.any()  # braked to rest after the stop
    with pytest.raises(InvalidRequest) as e:
        KinematicSim(hp20d, b).follow(ref.t, ref.q)
    assert e.value.field == "q[0]"
    with pytest.raises(InvalidRequest) as e:
        sim.follow(ref.t[::-1] * 0 + np.arange(ref.t.size) ** 2 * 1e-3, ref.q[::-1])
    assert e.value.field == "t"
