"""The mission: request schema, view-pose selection, plan -> execute -> servo, forced FOV loss and recovery."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from servoplan.bench.mission import recheck_executed
from servoplan.contract.errors import InvalidRequest
from servoplan.mission import (
    MissionRequest,
    RoomTest,
    ViewOptions,
    default_mission,
    propose_view_poses,
    reference_reachable,
    run_mission,
    select_view_poses,
)
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.kinematics import fk, pose_error
from servoplan.robot.scene import Obstacle, Pose
from servoplan.robot.visibility import VisibilityOptions, check_view, project_points

ROOT = Path(__file__).resolve().parents[1]


def _fast(data: dict) -> dict:
    """The same mission with ground-truth corners (control + planning only; no image processing)."""
    d = copy.deepcopy(data)
    d["features"] = "truth"
    d["max_iterations"] = 600
    return d


def _assert_executed_collision_free(result, robot) -> None:
    free, checks = recheck_executed(result, robot)
    assert free
    assert checks > result.executed.shape[0]  # samples and segments were both checked
    for stage in result.stages:
        if stage.name == "execute":
            assert stage.status == "SUCCESS" and stage.info["collision_free"] is True


# ------------------------------------------------------------------------------------------- the request


def test_example_file_is_the_default_mission():
    data = json.loads((ROOT / "examples" / "mission_paper.json").read_text())
    assert data == default_mission()
    req = MissionRequest.from_json(data)
    assert req.planner == "lazyprm" and req.max_recoveries == 3 and req.initial == "plan"
    np.testing.assert_allclose(req.reference[:3, 3], [0.0, 0.0, 0.4])


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        ({"max_recoveries": -1}, "max_recoveries"),
        ({"allowed_planning_time": 0}, "allowed_planning_time"),
        ({"view": {"margin_px": -5}}, "view.margin_px"),
        ({"view": {"tilts": [0]}}, "view.tilts"),
        ({"initial": "teleport"}, "initial"),
        ({"disturbance": {"after_iterations": 0, "target_pose": {"xyz": [1, 0, 0.7]}}}, "disturbance.after_iterations"),
        ({"robot": "camera"}, "robot"),
        ({"start": [0, 0, 0]}, "start"),
        ({"start": [0, 0, 0, 0, 0, float("nan")]}, "start"),
        ({"planer": "rrt"}, "planer"),
        ({"gain": -1}, "gain"),
        ({"desired": {"height": -0.2}}, "desired.height"),
    ],
)
def test_bad_mission_fields_are_named(patch, field):
    data = {**default_mission(), **patch}
    with pytest.raises(InvalidRequest) as exc:
        MissionRequest.from_json(data)
    assert exc.value.field is not None and exc.value.field.startswith(field), exc.value


def test_a_mission_needs_a_target():
    data = default_mission()
    data["scene"] = {k: v for k, v in data["scene"].items() if k != "target"}
    with pytest.raises(InvalidRequest) as exc:
        MissionRequest.from_json(data)
    assert exc.value.field == "scene.target"


# ------------------------------------------------------------------------------------------- view poses


def test_proposals_look_at_the_face_centre_around_the_reference():
    req = MissionRequest.from_json(default_mission())
    target = req.scene.target
    props = propose_view_poses(target, req.reference, ViewOptions(heights=[0.1], tilts_deg=[0, 20], azimuths=4,
                                                                  yaws_deg=[0, 20]))
    assert len(props) == (1 + 4) * 2
    costs = [p[1] for p in props]
    assert costs == sorted(costs)
    centre = target.top_face_matrix()[:3, 3]
    for T, _, extra, tilt, _, _ in props:
        px, z = project_points(T, centre[None, :])
        np.testing.assert_allclose(px[0], [319.5, 239.5], atol=1e-6)  # the face centre is on the optical axis
        assert z[0] == pytest.approx(0.4 + extra)
        normal = target.top_face_matrix()[:3, 2]
        angle = np.degrees(np.arccos((T[:3, 3] - centre) @ normal / np.linalg.norm(T[:3, 3] - centre)))
        assert angle == pytest.approx(tilt, abs=1e-6)


def test_selected_views_are_reachable_collision_free_and_see_the_whole_face():
    req = MissionRequest.from_json(default_mission())
    checker = CollisionChecker(req.robot, req.scene)
    views = select_view_poses(req.robot, req.scene, req.scene.target, checker, np.random.default_rng(0),
                              q_current=req.start, reference=req.reference, camera=req.camera)
    assert 1 <= len(views) <= ViewOptions().max_solutions
    assert [v.cost for v in views] == sorted(v.cost for v in views)
    for v in views:
        assert checker.is_valid(v.q)
        T = fk(req.robot, v.q, req.robot.camera_frame)
        t_err, r_err = pose_error(T, v.T)
        assert t_err < 1e-4 and r_err < 0.01
        rep = check_view(T, req.scene, req.camera, robot=req.robot, q=v.q, options=VisibilityOptions(margin_px=30))
        assert rep.visible, rep.reason
        assert v.path_cost == pytest.approx(np.linalg.norm(v.q - req.start))


def test_an_occluder_over_the_target_pushes_the_view_off_axis():
    data = default_mission()
    req = MissionRequest.from_json(data)
    F = req.scene.target.top_face_matrix()
    # a plate 0.3 m above the face blocks every straight-down view, but not views tilted by 30 degrees
    plate = Obstacle(name="plate", shape="box", size=[0.16, 0.16, 0.01],
                     pose=Pose(xyz=[float(v) for v in F[:3, 3] + 0.3 * F[:3, 2]]))
    scene = req.scene.model_copy(update={"obstacles": [*req.scene.obstacles, plate]})
    checker = CollisionChecker(req.robot, scene)
    opts = ViewOptions(tilts_deg=[0.0, 30.0, 45.0])
    down = [p for p in propose_view_poses(scene.target, req.reference, opts) if p[3] == 0.0]
    assert down and not any(check_view(p[0], scene, req.camera).visible for p in down)
    views = select_view_poses(req.robot, scene, scene.target, checker, np.random.default_rng(1),
                              q_current=req.start, reference=req.reference, camera=req.camera, options=opts)
    assert views
    for v in views:
        assert v.tilt_deg > 0
        assert check_view(v.T, scene, req.camera).visible


# ------------------------------------------------------------------------------------------- missions


class _Recorder:
    """Mission events as a viewer gets them: every executed motion (times, samples, rate) and every stage."""

    def __init__(self) -> None:
        self.motions: list[tuple[np.ndarray, np.ndarray, float]] = []
        self.stages: list[str] = []

    def executed(self, t: np.ndarray, q: np.ndarray, rate_hz: float) -> None:
        self.motions.append((np.array(t), np.array(q), rate_hz))

    def stage(self, stage: dict) -> None:
        self.stages.append(stage["name"])


def test_default_mission_plans_executes_and_converges():
    data = _fast(default_mission())
    events = _Recorder()
    result = run_mission(data, events)
    assert result.status == "CONVERGED", result.to_json()
    assert result.final_error_px < 1.0
    assert [s.name for s in result.stages] == ["plan", "execute", "servo"]
    assert result.recoveries == 0
    body = result.to_json()
    json.dumps(body, allow_nan=False)  # strict JSON
    assert body["stages"][0]["status"] == "SUCCESS" and body["pose_error"]["translation_m"] < 0.01
    req = MissionRequest.from_json(data)
    # the straight joint path from the start to the chosen view collides: the planner had to go around
    checker = CollisionChecker(req.robot, req.scene)
    assert not checker.check_motion(req.start, result.views[0].q)
    _assert_executed_collision_free(result, req.robot)
    # the mission starts where asked and ends where it says
    np.testing.assert_allclose(result.executed[0], req.start)
    np.testing.assert_allclose(result.executed[-1], result.final, atol=1e-9)
    # the execution followed the timed trajectory: one sample per sim period, its duration, followed exactly
    exe = result.stages[1].info
    assert exe["rate_hz"] == pytest.approx(250.0) and exe["tracking_error"] < 1e-9
    assert exe["duration_s"] == pytest.approx(exe["trajectory_s"], abs=1e-9) and exe["samples"] == \
        round(exe["trajectory_s"] * 250) + 1
    _, first, last = result.segments[[s[0] for s in result.segments].index("execute")]
    np.testing.assert_allclose(np.diff(result.executed_t[first:last]), 1 / 250, atol=1e-9)
    # a viewer is told the executed motion itself (before the execute stage), not the planned waypoints
    assert events.stages == ["plan", "execute", "servo"] and len(events.motions) == 1
    t, q, rate = events.motions[0]
    assert rate == pytest.approx(250.0) and q.shape == (exe["samples"], 6) and t.shape == (exe["samples"],)
    np.testing.assert_allclose(q, result.executed[first:last], atol=1e-12)


def test_the_paper_mission_servoes_from_a_genuinely_different_view():
    """The paper's mission (depth from the decomposition, reference measured in its image): the view pose is
    tilted, offset and rolled about the optical axis, so the servo phase starts far from the reference and still
    converges."""
    data = _fast(default_mission())
    assert data["depth"] == "decomposition" and data["reference"] == "image"
    result = run_mission(data)
    assert result.status == "CONVERGED", result.to_json()
    view = result.views[0]
    assert view.view_cost >= 0.5 and view.tilt_deg >= 20 and abs(view.yaw_deg) >= 25
    errors = result.servo_errors[0]
    assert errors[0] > 50.0 and errors[-1] < 0.5  # px: a real servo, to convergence
    servo = [s for s in result.stages if s.name == "servo"][0]
    assert servo.info["iterations"] > 30
    req = MissionRequest.from_json(data)
    T_ref = req.scene.target.top_face_matrix() @ req.reference
    t_err, r_err = pose_error(fk(req.robot, result.final, req.robot.camera_frame), T_ref)
    assert t_err < 5e-3 and r_err < 0.5


def test_min_view_cost_leaves_out_the_views_near_the_reference():
    req = MissionRequest.from_json(default_mission())
    near = propose_view_poses(req.scene.target, req.reference, ViewOptions())
    far = propose_view_poses(req.scene.target, req.reference, ViewOptions(min_view_cost=0.5))
    assert near[0][1] == pytest.approx(0.1)  # the reference raised 0.1 m
    assert far and min(c[1] for c in far) >= 0.5
    assert len(far) == sum(1 for c in near if c[1] >= 0.5)


def test_target_moved_mid_servo_triggers_replanning_and_still_succeeds():
    data = _fast(default_mission())
    z = data["scene"]["target"]["pose"]["xyz"][2]
    data["disturbance"] = {"after_iterations": 10, "target_pose": {"xyz": [1.3, 0.4, z], "rpy": [0, 0, -0.4]}}
    result = run_mission(data)
    assert result.status == "CONVERGED", result.to_json()
    assert result.final_error_px < 1.0
    names = [(s.name, s.status) for s in result.stages]
    assert names == [("plan", "SUCCESS"), ("execute", "SUCCESS"), ("servo", "TARGET_LOST"),
                     ("recover", "SUCCESS"), ("execute", "SUCCESS"), ("servo", "CONVERGED")]
    assert result.recoveries == 1
    assert result.stages[2].info["target_moved_at_iteration"] == 10
    # the final view is the reference view of the *moved* box
    final_scene = result.segment_scenes[-1]
    assert final_scene.target.pose.xyz[1] == pytest.approx(0.4)
    req = MissionRequest.from_json(data)
    T_ref = final_scene.target.top_face_matrix() @ req.reference
    t_err, r_err = pose_error(fk(req.robot, result.final, req.robot.camera_frame), T_ref)
    assert t_err < 0.01 and r_err < 1.0
    _assert_executed_collision_free(result, req.robot)


def _half_seeing_start(req: MissionRequest) -> np.ndarray:
    """A collision-free configuration whose camera sees some but not all of the top-face corners."""
    checker = CollisionChecker(req.robot, req.scene)
    views = select_view_poses(req.robot, req.scene, req.scene.target, checker, np.random.default_rng(2),
                              q_current=req.start, reference=req.reference, camera=req.camera)
    q = views[0].q.copy()
    corners = req.scene.target.top_corners()
    for delta in np.linspace(0.02, 0.4, 39):
        qq = q.copy()
        qq[0] += delta
        px, z = project_points(fk(req.robot, qq, req.robot.camera_frame), corners, req.camera)
        inside = np.sum((px[:, 0] >= 0) & (px[:, 0] < 640) & (px[:, 1] >= 0) & (px[:, 1] < 480) & (z > 0))
        if 1 <= inside <= 3 and checker.is_valid(qq):
            return qq
    raise AssertionError("no half-seeing configuration found")


def test_a_start_that_only_half_sees_the_target_recovers():
    data = _fast(default_mission())
    req = MissionRequest.from_json(data)
    data["start"] = [float(v) for v in _half_seeing_start(req)]
    data["initial"] = "servo"
    result = run_mission(data)
    assert result.status == "CONVERGED", result.to_json()
    assert [s.name for s in result.stages] == ["servo", "recover", "execute", "servo"]
    assert result.stages[0].status == "TARGET_LOST"
    assert result.recoveries == 1 and result.final_error_px < 1.0
    _assert_executed_collision_free(result, req.robot)


def test_recoveries_are_bounded_with_a_clear_final_status():
    data = _fast(default_mission())
    z = data["scene"]["target"]["pose"]["xyz"][2]
    data["disturbance"] = {"after_iterations": 5, "target_pose": {"xyz": [1.3, -0.4, z], "rpy": [0, 0, 0]}}
    data["max_recoveries"] = 0
    result = run_mission(data)
    assert result.status == "TARGET_LOST"
    assert result.recoveries == 0
    assert "gave up after 0 recoveries" in result.message
    assert [s.name for s in result.stages] == ["plan", "execute", "servo"]


def test_cancellation_between_stages():
    calls = []

    def stop() -> bool:
        calls.append(1)
        return True

    result = run_mission(_fast(default_mission()), should_stop=stop)
    assert result.status == "CANCELLED" and calls
    assert result.stages == []


def test_real_features_on_the_default_mission():
    """The whole pipeline with SIFT + tracking on rendered images (the paper's homography-based features)."""
    data = default_mission()
    data["features"] = "track"
    data["max_iterations"] = 400
    result = run_mission(data)
    assert result.status == "CONVERGED", result.to_json()
    assert result.final_error_px < 1.0
    assert result.servo_errors and result.servo_errors[-1][-1] < 1.0


def test_view_configurations_take_the_nearest_turn_of_each_wrist():
    from servoplan.mission import closest_equivalent, revolute_mask

    req = MissionRequest.from_json(default_mission())
    robot = req.robot
    q = np.array([0.1, 0.4, 0.5, 0.2, -1.5, -4.41])
    near = np.zeros(6)
    q2 = closest_equivalent(q, near, robot.lower, robot.upper, revolute_mask(robot))
    assert q2[5] == pytest.approx(-4.41 + 2 * np.pi) and np.all(q2[:5] == q[:5])
    np.testing.assert_allclose(fk(robot, q2, robot.camera_frame), fk(robot, q, robot.camera_frame), atol=1e-9)
    # a shift that would leave the limits is not taken
    q3 = closest_equivalent([0, 0, 0, 0, 0, 6.0], [0, 0, 0, 0, 0, 13.0], robot.lower, robot.upper)
    assert q3[5] == 6.0
    checker = CollisionChecker(robot, req.scene)
    views = select_view_poses(robot, req.scene, req.scene.target, checker, np.random.default_rng(0),
                              q_current=req.start, reference=req.reference, camera=req.camera)
    for v in views:
        assert np.all(np.abs(v.q - req.start)[robot.upper - robot.lower > 2 * np.pi] <= np.pi + 1e-9)


# ------------------------------------------------------------------------- room, reasons, relaxed margins


def _with_obstacles(data: dict, *obstacles: dict) -> dict:
    d = copy.deepcopy(data)
    d["scene"]["obstacles"] = [*d["scene"]["obstacles"], *obstacles]
    return d


def _reference_pose(data: dict) -> np.ndarray:
    req = MissionRequest.from_json(data)
    return req.scene.target.top_face_matrix() @ req.reference


def test_a_floor_box_under_the_base_does_not_block_a_mission():
    """The floor box's top is 2 cm under the base: the all-pairs clearance is 2 cm for every configuration,
    yet the mission needs no relaxed margins and converges."""
    data = _with_obstacles(_fast(default_mission()), {"name": "floor_box", "shape": "box", "size": [4.0, 4.0, 0.1],
                                                      "pose": {"xyz": [0.5, 0.0, -0.07]}})
    data["scene"].pop("floor")
    result = run_mission(data)
    assert result.status == "CONVERGED" and result.final_error_px < 1.0, result.message
    assert result.to_json()["relaxed"] is None
    req = MissionRequest.from_json(data)
    checker = CollisionChecker(req.robot, req.scene)
    assert checker.clearance(result.final) < req.view.min_clearance  # what the old all-pairs rule measured
    assert checker.movable_clearance(result.final).distance >= req.view.min_clearance
    _assert_executed_collision_free(result, req.robot)


def test_a_rejected_reference_view_names_the_clearance_pair_and_distance():
    data = default_mission()
    T = _reference_pose(data)
    probe = {"name": "probe", "shape": "sphere", "radius": 0.02,
             "pose": {"xyz": [float(v) for v in T[:3, 3] + 0.07 * T[:3, 0]]}}
    req = MissionRequest.from_json(_with_obstacles(data, probe))
    checker = CollisionChecker(req.robot, req.scene)
    reach = reference_reachable(req.robot, req.scene, checker, req.reference, np.random.default_rng(0), req.start,
                                req.view, relax=False)
    assert not reach.success
    assert reach.reason.startswith("clearance: camera_link vs obstacle/probe at 0.0")
    assert "m < 0.030 m" in reach.reason


def test_relaxed_margins_appear_in_the_result_when_they_were_needed():
    data = _fast(default_mission())
    T = _reference_pose(data)
    probe = {"name": "probe", "shape": "sphere", "radius": 0.02,
             "pose": {"xyz": [float(v) for v in T[:3, 3] + 0.07 * T[:3, 0]]}}
    result = run_mission(_with_obstacles(data, probe))
    assert result.status == "CONVERGED", result.message
    relaxed = result.to_json()["relaxed"]
    assert relaxed is not None
    assert relaxed["min_clearance"] < relaxed["requested"]["min_clearance"] == 0.03
    assert relaxed["because"].startswith("clearance: camera_link vs obstacle/probe")
    plan = result.stages[0]
    assert plan.info["relaxed"] == relaxed
    assert [lv["success"] for lv in plan.info["reference"]["levels"]][-1] is True
    # the default mission keeps its margins and says so
    assert run_mission(_fast(default_mission())).to_json()["relaxed"] is None


def test_a_reference_view_inside_an_obstacle_is_unreachable_with_its_proof():
    data = _fast(default_mission())
    T = _reference_pose(data)
    blocker = {"name": "blocker", "shape": "box", "size": [0.14, 0.14, 0.14],
               "pose": {"xyz": [float(v) for v in T[:3, 3]]}}
    result = run_mission(_with_obstacles(data, blocker))
    assert result.status == "NO_IK_SOLUTION"
    assert "even without margins" in result.message
    assert "collision:" in result.message and "vs obstacle/blocker at -" in result.message
    ref = result.stages[0].info["reference"]
    assert ref["reachable"] is False and ref["proof_residual"] is not None
    assert [(lv["joint_margin"], lv["min_clearance"]) for lv in ref["levels"]] == [(0.1, 0.03), (0.05, 0.015),
                                                                                    (0.0, 0.0)]


def test_a_reference_view_out_of_reach_names_the_ik_residual():
    data = _fast(default_mission())
    data["desired"] = {"height": 3.0}
    result = run_mission(data)
    assert result.status == "NO_IK_SOLUTION"
    assert "IK residual" in result.message and "even without margins" in result.message
    assert result.stages[0].info["reference"]["proof_residual"] > 0.1


def test_the_room_test_names_the_joint_margin():
    req = MissionRequest.from_json(default_mission())
    room = RoomTest(req.robot, CollisionChecker(req.robot, req.scene), joint_margin=0.1, min_clearance=0.0)
    q = req.start.copy()
    q[4] = req.robot.upper[4] - 0.04
    reason = room.explain(q)
    assert reason is not None and reason.rule == "joint_margin"
    assert req.robot.joint_names[4] in reason.detail and "0.040 rad" in reason.detail
    assert not room(q) and room.rejections[-1][1] == reason
    assert room.explain(req.start) is None


def test_no_view_pose_names_what_refused_them():
    """A wall of boxes over the whole table leaves no line of sight: the message says so, rule by rule."""
    data = _fast(default_mission())
    T = _reference_pose(data)
    lid = {"name": "lid", "shape": "box", "size": [0.9, 0.9, 0.02],
           "pose": {"xyz": [float(T[0, 3]), float(T[1, 3]), float(T[2, 3]) - 0.2]}}
    result = run_mission(_with_obstacles(data, lid))
    assert result.status == "NO_IK_SOLUTION"
    assert result.message.startswith("no view pose with a free line of sight and room to servo: line of sight")
    assert "lid" in result.message
    refused = result.stages[0].info["views_refused"]["refused"]
    assert refused["line_of_sight"] >= 1
