"""End-to-end ``plan()`` on the arms: every returned path re-checked at 0.002 rad by the plain checker."""


import numpy as np
import pytest

from servoplan.planners import api
from servoplan.planners.api import RoadmapCache, arm_vertex_seeds, plan
from servoplan.planners.problem import PlanRequest
from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions
from servoplan.robot.model import load_robot
from servoplan.robot.scene import Obstacle, Pose, Scene

REACH = {"hp20d": 1.6, "ur5": 0.8}
PER_SCENE = 10
SCENES = 5  # 5 scenes x 10 queries = 50 problems per robot


def box_scene(robot: str, rng: np.random.Generator) -> Scene:
    R = REACH[robot]
    obs = []
    for i in range(int(rng.integers(3, 5))):
        r, az = rng.uniform(0.45 * R, 0.9 * R), rng.uniform(-np.pi, np.pi)
        size = rng.uniform(0.12, 0.3, size=3) * R
        z = rng.uniform(0.0, 0.9 * R)
        obs.append(Obstacle(name=f"box{i}", shape="box", size=size.tolist(),
                            pose=Pose(xyz=[r * np.cos(az), r * np.sin(az), z], rpy=[0, 0, float(az)])))
    return Scene(obstacles=obs)


def sample_pairs(checker: CollisionChecker, robot, rng: np.random.Generator, n: int) -> list:
    pairs = []
    while len(pairs) < n:
        Q = robot.random_configurations(rng, 2)
        Q = np.clip(Q, robot.lower * 0.8, robot.upper * 0.8)
        if checker.is_valid(Q[0]) and checker.is_valid(Q[1]):
            pairs.append((Q[0], Q[1]))
    return pairs


def plain_path_ok(plain: CollisionChecker, path: np.ndarray, step: float = 0.002) -> bool:
    return plain.is_valid(path[0]) and all(plain.check_motion(path[i], path[i + 1], step)
                                           for i in range(len(path) - 1))


#: seeded queries that must be solved: every HP20D one; two of the UR5's pairs have no path (start and goal in
#: different windings of its +-2 pi joints, separated by the floor: they time out at 10 s too)
MUST_SOLVE = {"hp20d": 50, "ur5": 48}


@pytest.mark.parametrize("robot_name", ["hp20d", "ur5"])
def test_no_returned_path_collides(robot_name):
    robot = load_robot(robot_name)
    rng = np.random.default_rng(11)
    solved, total = 0, 0
    for s in range(SCENES):
        scene = box_scene(robot_name, rng)
        plain = CollisionChecker(robot, scene, CollisionOptions(broad_phase=False))
        cache = RoadmapCache()
        for i, (qs, qg) in enumerate(sample_pairs(plain, robot, rng, PER_SCENE)):
            req = PlanRequest.from_json({"robot": robot_name, "scene": scene.to_json(), "start": qs.tolist(),
                                         "goal": qg.tolist(), "allowed_planning_time": 2.0, "seed": 100 * s + i,
                                         "planner_options": {"initial_nodes": 300}})
            res = plan(req, cache=cache)
            total += 1
            assert res.status in ("SUCCESS", "TIMED_OUT"), (res.status, res.message)
            if res.status == "SUCCESS":
                solved += 1
                P = np.asarray(res.path)
                assert np.allclose(P[0], qs) and np.allclose(P[-1], qg)
                assert plain_path_ok(plain, P), f"scene {s} query {i}: returned path collides"
                assert res.stats["path_nodes"] == len(P) and res.stats["resolution"] == 0.002
    assert total == SCENES * PER_SCENE and solved >= MUST_SOLVE[robot_name], (solved, total)


def _hp(goal, **kw):
    data = {"robot": "hp20d", "scene": {"obstacles": [
        {"name": "crate", "shape": "box", "size": [0.4, 0.4, 0.6], "pose": {"xyz": [1.2, 0.3, 0.3]}}]},
        "start": [0.0, 0.3, 0.0, 0.0, 0.0, 0.0], "goal": goal, "seed": 1, **kw}
    return PlanRequest.from_json(data)


def test_trivial_arm_query_and_result_json():
    res = plan(_hp([0.01, 0.3, 0.0, 0.0, 0.0, 0.0]))
    assert res.status == "SUCCESS" and len(res.path) == 2
    out = res.to_json()
    assert set(out) == {"status", "message", "path", "stats"}
    assert {"planner", "time_s", "collision_checks", "path_nodes", "path_length", "stages_s"} <= set(out["stats"])
    assert out["stats"]["path_nodes"] == 2 and out["stats"]["path_length"] == pytest.approx(0.01)


def test_statuses_on_arm():
    assert plan(_hp([0.0, 0.3, 0.0, 0.0, 0.0, 0.0], planner="rrtconnect")).status == "SUCCESS"
    # the crate is in the way of this goal configuration? pick a colliding one by search
    robot = load_robot("hp20d")
    req = _hp([0.3, 0.3, 0.0, 0.0, 0.0, 0.0])
    checker = CollisionChecker(robot, req.scene)
    rng = np.random.default_rng(0)
    bad = next(q for q in robot.random_configurations(rng, 500) if not checker.is_valid(q))
    assert plan(_hp(bad.tolist())).status == "GOAL_IN_COLLISION"
    data = {"robot": "hp20d", "scene": {}, "start": bad.tolist(), "goal": [0.0] * 6}
    r = plan(PlanRequest.from_json({**data, "scene": req.scene.to_json()}))
    assert r.status == "START_STATE_IN_COLLISION"


def test_goal_pose_via_ik_and_no_ik_solution():
    robot = load_robot("hp20d")
    from servoplan.robot.kinematics import fk

    T = fk(robot, np.array([0.2, 0.4, 0.1, 0.0, -0.3, 0.0]))
    from servoplan.robot.scene import rpy_from_matrix

    pose = {"xyz": T[:3, 3].tolist(), "rpy": rpy_from_matrix(T).tolist()}
    data = {"robot": "hp20d", "scene": {}, "start": [0.0, 0.3, 0, 0, 0, 0], "goal_pose": pose, "seed": 2,
            "allowed_planning_time": 3.0}
    res = plan(PlanRequest.from_json(data))
    assert res.status == "SUCCESS"
    assert np.allclose(fk(robot, np.asarray(res.path[-1]))[:3, 3], T[:3, 3], atol=1e-3)
    far = {**data, "goal_pose": {"xyz": [5.0, 0.0, 1.0], "rpy": [0, 0, 0]}, "allowed_planning_time": 0.5}
    assert plan(PlanRequest.from_json(far)).status == "NO_IK_SOLUTION"


def test_warm_cache_and_repeated_query():
    cache = RoadmapCache()
    a = plan(_hp([1.2, 0.5, -0.3, 0.2, 0.4, 0.0]), cache=cache)
    b = plan(_hp([-1.0, 0.4, 0.2, 0.0, 0.3, 0.5]), cache=cache)
    c = plan(_hp([-1.0, 0.4, 0.2, 0.0, 0.3, 0.5]), cache=cache)
    assert a.status == b.status == c.status == "SUCCESS"
    assert not a.stats["warm"] and b.stats["warm"] and c.stats.get("repeated")
    np.testing.assert_array_equal(b.path, c.path)
    assert c.stats["collision_checks"] == 0
    # a different scene gets a different roadmap
    other = PlanRequest.from_json({"robot": "hp20d", "scene": {}, "start": [0.0, 0.3, 0, 0, 0, 0],
                                   "goal": [1.2, 0.5, -0.3, 0.2, 0.4, 0.0]})
    assert not plan(other, cache=cache).stats["warm"]


def test_ablation_without_final_check_is_certified_by_the_api():
    res = plan(_hp([1.2, 0.5, -0.3, 0.2, 0.4, 0.0], planner_options={"final_min_step_check": False,
                                                                      "initial_step": 0.5}))
    assert res.status == "SUCCESS", res.message  # this seeded path passes the API's re-check at 0.01 rad
    plain = CollisionChecker(load_robot("hp20d"), _hp([0.0] * 6).scene)
    assert plain_path_ok(plain, np.asarray(res.path), 0.01)
    # a thin wall the coarse step jumps (point2d): the API's re-check refuses the path
    thin = [[[5.0, 0.0], [5.004, 0.0], [5.004, 8.0], [5.0, 8.0]]]
    res = plan(PlanRequest.from_json({
        "robot": "point2d", "bounds": [[0, 10], [0, 10]], "scene": {"polygons": thin}, "start": [1, 1],
        "goal": [9, 1], "seed": 4, "planner_options": {"final_min_step_check": False, "initial_step": 0.5,
                                                       "step_decay": 1.0, "min_step": 0.01, "initial_nodes": 60,
                                                       "shortcut": False}}))
    assert res.status == "PLANNING_FAILED" and res.stats["uncertified_collision"] and res.path is None
    assert "final_min_step_check is off" in res.message


def test_the_api_smoothing_keeps_a_continuous_certificate(monkeypatch):
    """Without the Lazy PRM's own shortcut the API smooths its path; on the HP20D's default checker every
    shortcut it accepts is proven free everywhere (``certify_segment``), like the planner's edges, so the result
    still claims ``continuous``; every segment of the answer is free at 1e-4 rad."""
    calls = []
    original = api.simplify

    def spy(P, seg_ok, rng):
        calls.append(seg_ok.__name__)  # the segment test the smoothing accepts shortcuts with
        return original(P, seg_ok, rng)

    monkeypatch.setattr(api, "simplify", spy)
    req = _hp([0.3, 0.9, -0.6, 0.0, -0.3, 0.0], planner_options={"shortcut": False, "pull": False, "direct": False})
    res = plan(req)
    assert res.status == "SUCCESS", res.message
    assert res.stats["continuous"] is True and calls == ["proven"] and res.stats.get("shortcuts", 0) >= 1
    plain = CollisionChecker(load_robot("hp20d"), req.scene)
    assert plain_path_ok(plain, np.asarray(res.path), 1e-4)


def test_arm_vertex_seeds_put_the_tool_near_vertices():
    robot = load_robot("hp20d")
    scene = _hp([0.0] * 6).scene
    checker = CollisionChecker(robot, scene)
    S = arm_vertex_seeds(robot, checker, np.random.default_rng(0))
    assert S.ndim == 2 and S.shape[1] == 6 and 0 < S.shape[0] <= 8
    from servoplan.robot.kinematics import fk

    V = checker.obstacle_vertices()
    for q in S:
        assert np.min(np.linalg.norm(V - fk(robot, q)[:3, 3], axis=1)) <= 0.2 + 1e-9
    # the samples are the robot's, kept across scenes: another scene gets the seeds it would get from fresh samples
    other = CollisionChecker(robot, Scene(obstacles=[
        Obstacle(name="crate", shape="box", size=[0.4, 0.4, 0.4], pose=Pose(xyz=[1.2, 0.4, 0.6]))]))
    kept = arm_vertex_seeds(robot, other, np.random.default_rng(0))
    api._TOOL_SAMPLES.clear()
    fresh = arm_vertex_seeds(robot, other, np.random.default_rng(0))
    assert kept.shape[0] > 0 and np.array_equal(kept, fresh)
    assert not np.array_equal(arm_vertex_seeds(robot, other, np.random.default_rng(1)), fresh)


def test_arm_robots_get_the_checker_the_factory_picks(monkeypatch):
    """``auto``: the sphere stage for UR5 (meshes) and HP20D (capsules and boxes) alike; ``coal`` (a one-query
    process's default) -> the staged mesh checker for meshes, the plain one otherwise; ``mesh`` -> the staged mesh
    checker, ``exact`` -> the plain checker; a second scene of the same robot reuses what the stage derived from
    the robot (same kernel cover object, same pair ranks)."""
    from servoplan.robot.checking.factory import default_checker, one_query_kind
    from servoplan.robot.checking.mesh import FastCollisionChecker
    from servoplan.robot.checking.spheres import SphereCollisionChecker

    monkeypatch.delenv("SERVOPLAN_CHECKER", raising=False)
    for robot in ("ur5", "hp20d"):
        req = PlanRequest.from_json({"robot": robot, "scene": {"obstacles": []}, "start": [0.0] * 6,
                                     "goal": [0.1] * 6, "seed": 0})
        first = RoadmapCache().scene(req).checker
        assert type(first) is SphereCollisionChecker
        other = PlanRequest.from_json({"robot": robot, "start": [0.0] * 6, "goal": [0.1] * 6, "seed": 0, "scene": {
            "obstacles": [{"name": "box", "shape": "box", "size": [0.2, 0.2, 0.2],
                           "pose": {"xyz": [1.2, 0.0, 0.3], "rpy": [0, 0, 0]}}]}})
        second = RoadmapCache().scene(other).checker
        assert type(second) is SphereCollisionChecker
        assert second.stage.kcover is first.stage.kcover and second.refined_pairs == first.refined_pairs
        assert second.stage.table.n == first.stage.table.n + 1
        assert one_query_kind() == "coal"  # a one-query process (the CLI's plan) skips the kernel's load
        coal_kind = FastCollisionChecker if robot == "ur5" else CollisionChecker
        assert type(default_checker(req.robot, req.scene, kind=one_query_kind())) is coal_kind
        monkeypatch.setenv("SERVOPLAN_CHECKER", "mesh")
        assert one_query_kind() == "mesh"
        assert type(RoadmapCache().scene(req).checker) is FastCollisionChecker
        monkeypatch.setenv("SERVOPLAN_CHECKER", "exact")
        assert type(RoadmapCache().scene(req).checker) is CollisionChecker
        monkeypatch.delenv("SERVOPLAN_CHECKER")


def test_ompl_planners_repeat_their_run_under_the_same_seed():
    """``plan()`` seeds OMPL's planners from the request's seed: the same seed gives the same path, another seed
    (almost surely) another one; a Lazy PRM query in between does not disturb it."""
    from servoplan.bench.common import arm_problem

    prob = arm_problem("hp20d", "cluttered", seed=0, index=0)  # its straight motion collides

    def run(planner: str, seed: int) -> np.ndarray:
        res = plan(PlanRequest.from_json(prob.request(planner, 2.0, seed, simplify=False)))
        assert res.status == "SUCCESS"
        return res.path

    first = run("rrtconnect", 7)
    run("lazyprm", 7)
    again = run("rrtconnect", 7)
    other = run("rrtconnect", 8)
    assert first.shape[0] > 2
    assert np.array_equal(first, again)
    assert first.shape != other.shape or not np.allclose(first, other)


def test_a_long_lived_roadmap_fills_and_rebuilds_its_search_structures_without_a_colliding_path(monkeypatch):
    """16 queries on one cached roadmap (a service's roadmap lives that long), with slots and merge thresholds small
    enough that the kept search matrix is both filled in and rebuilt, and the edge-key index re-sorted many times
    (the direct motion off: every query searches)."""
    from servoplan.planners.lazy_prm.graph import EdgeKeys, Graph, SearchMatrix

    monkeypatch.setattr(SearchMatrix, "ROW_SLACK", 3)
    monkeypatch.setattr(EdgeKeys, "MERGE", 16)
    monkeypatch.setattr(EdgeKeys, "SMALL", 4)
    merges, rebuilds = [0], [0]
    build = Graph.csr

    def counted(self):
        before = self.search_matrix
        grew = before is not None and self.ne > before.ne  # new edges since the matrix was last synced
        out = build(self)
        if grew:
            merges[0] += self.search_matrix is before
            rebuilds[0] += self.search_matrix is not before
        return out

    monkeypatch.setattr(Graph, "csr", counted)
    robot = load_robot("hp20d")
    rng = np.random.default_rng(5)
    scene = box_scene("hp20d", rng)
    plain = CollisionChecker(robot, scene, CollisionOptions(broad_phase=False))
    cache = RoadmapCache()
    ends = [q for pair in sample_pairs(plain, robot, rng, 4) for q in pair]
    solved = 0
    for i in range(16):
        a, b = rng.choice(len(ends), 2, replace=False)
        req = PlanRequest.from_json({"robot": "hp20d", "scene": scene.to_json(), "start": ends[a].tolist(),
                                     "goal": ends[b].tolist(), "allowed_planning_time": 2.0, "seed": i,
                                     "planner_options": {"direct": False}})
        res = plan(req, cache=cache)
        assert res.status in ("SUCCESS", "TIMED_OUT"), (res.status, res.message)
        if res.status == "SUCCESS":
            solved += 1
            assert plain_path_ok(plain, np.asarray(res.path)), f"query {i}: returned path collides"
    assert cache.roadmaps == 1 and solved >= 14  # one roadmap answered them all
    assert rebuilds[0] >= 2 and merges[0] >= 5, (rebuilds, merges)  # both paths ran


def test_a_lazy_prm_result_path_is_the_ompl_solution_path(monkeypatch):
    """``plan()`` returns a Lazy PRM's own path array instead of converting OMPL's solution back: the two are the
    same values (point2d and HP20D, warm queries included)."""
    from ompl import geometric as og

    from servoplan.bench import common as C
    from servoplan.planners import api
    from servoplan.planners.ompl_bridge import path_array

    solved = []
    base = og.SimpleSetup

    class Recording(base):
        def solve(self, *args):
            status = base.solve(self, *args)
            solved.append(self)
            return status

    monkeypatch.setattr(api.og, "SimpleSetup", Recording)
    arm = C.arm_problem_set("hp20d", 1, seed=0, families=("cluttered",))[0]
    cache = RoadmapCache()
    requests = [C.paper2d_problem().request("lazyprm", 5.0, seed=r) for r in range(3)]
    requests += [arm.request("lazyprm", 5.0, 0, goal=arm.alt_goal), arm.request("lazyprm", 5.0, 0)]
    for data in requests:
        solved.clear()
        req = PlanRequest.from_json(data)
        res = plan(req, cache=None if req.planar else cache)
        assert res.status == "SUCCESS", res.message
        P = path_array(solved[0].getSolutionPath(), res.path.shape[1])
        P[0], P[-1] = req.start, req.goal
        assert np.array_equal(P, res.path)


def test_a_point2d_plan_from_the_cli_imports_no_scipy():
    """Structural, not a timing: ``servoplan plan examples/point2d_problem.json`` answers without importing scipy
    (A*, one distance matrix and numpy components in 2-D; scipy's import costs ~0.35 s of a 0.5 s budget)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    problem = Path(__file__).resolve().parents[2] / "examples" / "point2d_problem.json"
    code = ("import io, json, sys, contextlib\n"
            "from servoplan.cli import main\n"
            "out = io.StringIO()\n"
            "with contextlib.redirect_stdout(out):\n"
            f"    rc = main(['plan', {str(problem)!r}])\n"
            "res = json.loads(out.getvalue())\n"
            "print(json.dumps({'rc': rc, 'status': res['status'], 'resolution': res['stats']['resolution'],\n"
            "                  'scipy': sorted(m for m in sys.modules if m.split('.')[0] == 'scipy')}))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    line = next(x for x in proc.stdout.splitlines() if x.startswith("{"))
    got = json.loads(line)
    assert got["rc"] == 0 and got["status"] == "SUCCESS"
    assert got["scipy"] == [], got["scipy"]
