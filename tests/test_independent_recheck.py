"""Independent re-check of returned paths: a from-scratch checker (Pinocchio FK + coal, no servoplan code).

The contract: every straight joint-space segment of a returned path is collision-free at 0.01 rad max-norm,
path[0] == start, path[-1] == goal. This checker reads the URDF/SRDF files itself, checks every geometry pair
except pairs rigidly attached to one body and the SRDF's disabled link pairs, plus every robot geometry
against every obstacle and the target box (and the floor, except for geometry fixed to the world), and walks
each segment at q0 + (i/n)(q1 - q0), i = 0..n, n = ceil(max|q1 - q0| / 0.01). Only the planner is servoplan's.
"""

import json
import math
import sysconfig
import xml.etree.ElementTree as ET
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest

ROOT = Path(__file__).resolve().parents[1]
STEP = 0.01


def _erd_share() -> Path:
    for key in ("purelib", "platlib"):
        p = Path(sysconfig.get_paths()[key]) / "cmeel.prefix" / "share"
        if (p / "example-robot-data").is_dir():
            return p
    pytest.skip("example-robot-data not installed")


def _robot_files(name: str) -> tuple[Path, Path, list[str]]:
    if name == "hp20d":
        return ROOT / "robot" / "models" / "hp20d.urdf", ROOT / "robot" / "models" / "hp20d.srdf", []
    share = _erd_share()
    ur = share / "example-robot-data" / "robots" / "ur_description"
    return ur / "urdf" / "ur5_robot.urdf", ur / "srdf" / "ur5.srdf", [str(share)]


def _rot(rpy) -> np.ndarray:
    r, p, y = (float(v) for v in rpy)
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _tf(pose: dict) -> coal.Transform3s:
    return coal.Transform3s(_rot(pose.get("rpy", [0, 0, 0])), np.asarray(pose.get("xyz", [0, 0, 0]), float))


class IndependentChecker:
    """Pairwise coal collision of a URDF robot (SRDF pairs removed) against a contract scene."""

    def __init__(self, urdf: Path, srdf: Path, package_dirs: list[str], scene: dict) -> None:
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        self.geom = pin.buildGeomFromUrdf(self.model, str(urdf), pin.GeometryType.COLLISION,
                                          package_dirs=package_dirs)
        self.gdata = pin.GeometryData(self.geom)
        disabled = {frozenset((e.get("link1"), e.get("link2")))
                    for e in ET.parse(str(srdf)).getroot().iter("disable_collisions")}
        objs = list(self.geom.geometryObjects)
        links = [self.model.frames[g.parentFrame].name for g in objs]
        self.objs = objs
        self.lower, self.upper = self.model.lowerPositionLimit.copy(), self.model.upperPositionLimit.copy()
        self.self_pairs = [(i, j) for i in range(len(objs)) for j in range(i + 1, len(objs))
                           if objs[i].parentJoint != objs[j].parentJoint
                           and frozenset((links[i], links[j])) not in disabled]
        self.obstacles = []
        for ob in scene.get("obstacles", []):
            shape = {"box": lambda o: coal.Box(*o["size"]), "sphere": lambda o: coal.Sphere(o["radius"]),
                     "cylinder": lambda o: coal.Cylinder(o["radius"], o["length"])}[ob["shape"]](ob)
            self.obstacles.append((shape, _tf(ob.get("pose", {}))))
        if scene.get("target"):
            t = scene["target"]
            self.obstacles.append((coal.Box(*t["size"]), _tf(t["pose"])))
        self.floor = None
        if scene.get("floor") is not None:
            self.floor = (coal.Halfspace(np.array([0.0, 0.0, 1.0]), float(scene["floor"].get("z", 0.0))),
                          coal.Transform3s())
        self.moving = [i for i, g in enumerate(objs) if g.parentJoint != 0]
        self.req = coal.CollisionRequest()

    def _hit(self, g1, t1, g2, t2) -> bool:
        return coal.collide(g1, t1, g2, t2, self.req, coal.CollisionResult()) > 0

    def in_collision(self, q) -> bool:
        pin.forwardKinematics(self.model, self.data, np.asarray(q, float))
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.gdata)
        T = [coal.Transform3s(M.rotation, M.translation) for M in self.gdata.oMg]
        g = [o.geometry for o in self.objs]
        if any(self._hit(g[i], T[i], g[j], T[j]) for i, j in self.self_pairs):
            return True
        if any(self._hit(g[i], T[i], s, t) for i in range(len(g)) for s, t in self.obstacles):
            return True
        return self.floor is not None and any(self._hit(g[i], T[i], *self.floor) for i in self.moving)

    def first_bad_point(self, a, b) -> float | None:
        """Position in [0, 1] of the first colliding interpolated point of segment a-b, or None."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(1, math.ceil(float(np.max(np.abs(b - a))) / STEP))
        for i in range(n + 1):
            if self.in_collision(a + (i / n) * (b - a)):
                return i / n
        return None


def _random_scene(rng: np.random.Generator, scale: float) -> dict:
    obs = []
    for k in range(int(rng.integers(3, 7))):
        shape = str(rng.choice(["box", "sphere", "cylinder"]))
        r, th = rng.uniform(0.55, 1.2) * scale, rng.uniform(0, 2 * np.pi)
        ob = {"name": f"o{k}", "shape": shape,
              "pose": {"xyz": [float(r * np.cos(th)), float(r * np.sin(th)), float(rng.uniform(0.1, 1.4) * scale)],
                       "rpy": [float(v) for v in rng.uniform(-np.pi, np.pi, 3)]}}
        if shape == "box":
            ob["size"] = [float(v) for v in rng.uniform(0.05, 0.4, 3) * scale]
        elif shape == "sphere":
            ob["radius"] = float(rng.uniform(0.05, 0.2) * scale)
        else:
            ob["radius"], ob["length"] = float(rng.uniform(0.02, 0.1) * scale), float(rng.uniform(0.2, 0.8) * scale)
        obs.append(ob)
    return {"obstacles": obs}


def _sample_free(c: IndependentChecker, rng: np.random.Generator) -> np.ndarray | None:
    lo, hi = np.maximum(c.lower, -3.1), np.minimum(c.upper, 3.1)
    for _ in range(400):
        q = rng.uniform(lo, hi)
        if not c.in_collision(q):
            return q
    return None


@pytest.mark.parametrize("robot", ["hp20d", "ur5"])
def test_returned_paths_pass_an_independent_checker(robot):
    from ompl import util as ou

    from servoplan.planners.api import plan_json

    ou.setLogLevel(ou.LOG_WARN)
    urdf, srdf, pkgs = _robot_files(robot)
    rng = np.random.default_rng(2026)
    planners = ["lazyprm", "rrtconnect", "prm", "lazyprm", "rrtconnect"]
    paper = json.loads((ROOT / "examples" / "hp20d_problem.json").read_text())["scene"]
    solved = segments = 0
    for k in range(10):
        # hp20d: the paper's workspace (table, cube stacks, target, floor) half the time, random clutter otherwise
        scene = paper if (robot == "hp20d" and k % 2 == 0) else _random_scene(rng, 1.0 if robot == "hp20d" else 0.5)
        c = IndependentChecker(urdf, srdf, pkgs, scene)
        for _ in range(20):  # prefer problems whose straight line collides: the path must go around something
            a, b = _sample_free(c, rng), _sample_free(c, rng)
            if a is None or b is None or c.first_bad_point(a, b) is not None:
                break
        if a is None or b is None:
            continue
        res = plan_json({"robot": robot, "scene": scene, "start": a.tolist(), "goal": b.tolist(),
                         "planner": planners[k % len(planners)], "allowed_planning_time": 1.5, "seed": k})
        # the independent checker says start and goal are free: any other verdict than a path or a timeout is a
        # disagreement between the two checkers
        assert res["status"] in ("SUCCESS", "TIMED_OUT"), (k, res["status"], res["message"])
        if res["status"] != "SUCCESS":
            continue
        solved += 1
        P = np.asarray(res["path"], dtype=float)
        assert P[0].tolist() == a.tolist() and P[-1].tolist() == b.tolist()
        assert np.all(c.lower - 1e-9 <= P) and np.all(c.upper + 1e-9 >= P)
        for i in range(P.shape[0] - 1):
            segments += 1
            bad = c.first_bad_point(P[i], P[i + 1])
            assert bad is None, f"{robot} problem {k} ({res['stats']['planner']}): segment {i} collides at {bad:.3f}"
    print(f"{robot}: {solved}/10 solved, {segments} segments re-checked")
    assert solved >= 6, f"only {solved}/10 problems solved: the re-check proved little"
    assert segments >= solved + 5  # most paths bend around an obstacle


def test_the_independent_checker_can_fail():
    """Sanity: the from-scratch checker sees the contract example's ball hit the forearm, and a box on a path."""
    urdf, srdf, pkgs = _robot_files("hp20d")
    ball = {"obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.1, "pose": {"xyz": [0.6, 0.0, 1.6]}}]}
    assert IndependentChecker(urdf, srdf, pkgs, ball).in_collision(np.zeros(6))
    assert not IndependentChecker(urdf, srdf, pkgs, {}).in_collision(np.zeros(6))
    wall = {"obstacles": [{"name": "w", "shape": "box", "size": [0.1, 0.1, 0.1], "pose": {"xyz": [0.0, 1.0, 1.4]}}]}
    c = IndependentChecker(urdf, srdf, pkgs, wall)
    a, b = np.zeros(6), np.array([math.pi, 0, 0, 0, 0, 0])  # the tool sweeps a half circle of radius ~1.05 m
    assert not c.in_collision(a) and not c.in_collision(b)
    bad = c.first_bad_point(a, b)
    assert bad is not None and 0.3 < bad < 0.7
