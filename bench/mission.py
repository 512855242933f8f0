"""``servoplan bench mission``: seeded random missions on scenes built the way users build them, every one counted.

Each mission draws one scene and one start from its own seed and is never redrawn:

- a floor box under the robot whose top lies 1-5 cm under the lowest point of its base (the scene has no other
  floor);
- a table of random height, at any direction within ±70° of the robot's x axis and at a distance up to near the
  robot's reach, carrying the textured target box at any yaw, tilted by up to ±15° about x and y in half the
  scenes (resting on its lowest corner);
- crate stacks (1-4 crates high) beside and behind the table, on the floor box;
- in some scenes a ball hanging near the target, and in a third of them a triangle-mesh plate (a hexagonal
  prism, written as ``meshes/hexplate.obj`` under the output folder) hanging beside the straight-down view;
- a random collision-free start configuration; every ``--disturb-every``-th mission moves the target across
  its table after a few servo iterations (a forced loss of the field of view).

Outcomes: ``CONVERGED`` (at the reference view, < 1 px), ``UNREACHABLE`` only when the reference view has no
IK solution even without margins (the proof, the IK residual with collision checks only, is in the row),
every other end a failure reported by stage (``start``, ``reference``, ``views``, ``plan``, ``execute``,
``servo``, ``request``). Recorded per mission: the scene's features, status, stage failed, reason, proof
residual, relaxed margins, stage times, recoveries and an independent re-check of everything the arm
executed (every sample and every straight segment between samples at 0.01 rad) against the scene in effect.
Outputs under ``--out``: ``mission_<robot>.csv``, ``mission_<robot>.png``, ``mission_<robot>.json`` and
``mission.md`` (one table per robot whose JSON is in the folder).

Baselines, in the same process: the same first planning query (start -> chosen view configuration) solved by
OMPL's RRTConnect through the same checker, and the paper's reported 15 s for a 6-DOF Lazy PRM query.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import logging
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from servoplan.bench import report
from servoplan.contract.errors import InvalidRequest
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.model import base_bottom_height, camera_robot
from servoplan.robot.scene import Obstacle, Pose, Scene, TargetBox, matrix_from_xyz_rpy

log = logging.getLogger(__name__)

HELP = "random plan -> execute -> servo missions on user-style scenes: every drawn mission counted, by stage"
EPILOG = """examples:
  servoplan bench mission --quick                 5 HP20D missions (a smoke test)
  servoplan bench mission                         100 HP20D missions with SIFT + tracking features
  servoplan bench mission --robot ur5 --missions 50
  servoplan bench mission --missions 200 --features truth   control only (ground-truth corners)
"""

#: the paper's 6-DOF Lazy PRM planning time (section 4: "in a 6 DOF environment it does so in 15 s")
PAPER_6D_PLAN_S = 15.0

#: per robot: target distance from the base axis (m), table top height (m), reference view height (m), the
#: scale of furniture sizes, the least distance of the table's near edge from the base axis (m), the scale of
#: the target box (its face must fit the image from the reference height) and the mission's ``view`` options
#: (the small arms look from closer: the default extra heights are out of their reach)
PROFILES: dict[str, dict[str, Any]] = {
    "hp20d": {"radius": (0.95, 1.5), "table_top": (0.35, 0.85), "height": (0.35, 0.5), "scale": 1.0,
              "table_clear": 0.6, "target_scale": 1.0, "view": None},
    "ur5": {"radius": (0.4, 0.68), "table_top": (0.02, 0.2), "height": (0.25, 0.35), "scale": 0.55,
            "table_clear": 0.3, "target_scale": 0.7, "view": {"heights": [0.05, 0.1, 0.2]}},
    "panda": {"radius": (0.4, 0.68), "table_top": (0.02, 0.2), "height": (0.25, 0.35), "scale": 0.55,
              "table_clear": 0.3, "target_scale": 0.7, "view": {"heights": [0.05, 0.1, 0.2]}},
}
MESH_FILE = "meshes/hexplate.obj"
#: the success rate each robot's missions are held to (%): issue 21's targets
TARGET_RATE = {"hp20d": 95.0, "ur5": 90.0, "panda": 90.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Bench options (``--quick`` and ``--out`` are added by ``servoplan bench``)."""
    parser.add_argument("--robot", choices=sorted(PROFILES), default="hp20d", help="the arm (default hp20d)")
    parser.add_argument("--missions", type=int, default=None, help="number of missions (default 100; --quick: 5)")
    parser.add_argument("--seed", type=int, default=2022, help="base seed (mission i uses seed + i)")
    parser.add_argument("--features", choices=["sift", "track", "truth"], default="track",
                        help="servo features (default track = SIFT + tracking)")
    parser.add_argument("--disturb-every", type=int, default=4,
                        help="move the target mid-servo in every N-th mission (0: never; default 4)")
    parser.add_argument("--mesh-every", type=int, default=3,
                        help="a mesh plate near the view in every N-th mission (0: never; default 3)")
    parser.add_argument("--max-iterations", type=int, default=600, help="servo iterations per servo stage")
    parser.add_argument("--max-minutes", type=float, default=None,
                        help="start no new mission after this many minutes (the summary says how many ran)")


# ---------------------------------------------------------------------------------------------------------
# the scene generator
# ---------------------------------------------------------------------------------------------------------


def write_hexplate(path: Path) -> Path:
    """A closed hexagonal prism of unit circumradius and unit height centred at the origin (axis z), as an
    OBJ file (12 vertices, 20 outward-facing triangles); scale it with the obstacle's ``scale``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    ring = [(math.cos(k * math.pi / 3), math.sin(k * math.pi / 3)) for k in range(6)]
    lines = [f"v {x:.6f} {y:.6f} {z:.1f}" for z in (-0.5, 0.5) for x, y in ring]
    for k in range(6):  # sides (1-based indices: bottom 1..6, top 7..12), counter-clockwise seen from outside
        a, b = k + 1, (k + 1) % 6 + 1
        lines += [f"f {a} {b} {b + 6}", f"f {a} {b + 6} {a + 6}"]
    for k in range(1, 5):
        lines += [f"f 7 {k + 7} {k + 8}", f"f 1 {k + 2} {k + 1}"]  # top fan (up), bottom fan (down)
    text = "\n".join(lines) + "\n"
    if not path.is_file() or path.read_text() != text:
        path.write_text(text)
    return path


def _box(name: str, size: Any, xyz: Any, rpy: Any = (0.0, 0.0, 0.0)) -> Obstacle:
    return Obstacle(name=name, shape="box", size=[float(v) for v in size],
                    pose=Pose(xyz=[float(v) for v in xyz], rpy=[float(v) for v in rpy]))


def _resting_z(size: Any, rpy: Any, top: float) -> float:
    """Centre height of a box with ``rpy`` whose lowest corner touches the plane z = ``top``."""
    R = matrix_from_xyz_rpy([0, 0, 0], rpy)[:3, :3]
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * np.asarray(size) / 2
    return float(top - (corners @ R.T)[:, 2].min())


def _on_table(table: dict[str, Any], u: float, v: float) -> np.ndarray:
    """World xy of the table point (u along the table's x, i.e. away from the robot; v across)."""
    c, s = math.cos(table["yaw"]), math.sin(table["yaw"])
    return np.asarray(table["xy"]) + np.array([c * u - s * v, s * u + c * v])


def _target_at(rng: np.random.Generator, size: list[float], xy: np.ndarray, top: float, tilt: bool) -> TargetBox:
    """The target box at ``xy`` on a surface at height ``top``: any yaw, tilted by up to ±15° when ``tilt``."""
    roll, pitch = (float(rng.uniform(-1.0, 1.0)) * math.radians(15.0) for _ in range(2)) if tilt else (0.0, 0.0)
    rpy = [roll, pitch, float(rng.uniform(-math.pi, math.pi))]
    z = _resting_z(size, rpy, top)
    return TargetBox(size=size, pose=Pose(xyz=[float(xy[0]), float(xy[1]), z], rpy=rpy))


def _moved_target(rng: np.random.Generator, target: TargetBox, table: dict[str, Any]) -> TargetBox:
    """The target moved to another place on its table, within the reach the table was drawn for."""
    hx, hy = table["half"]
    margin = 0.5 * math.hypot(target.size[0], target.size[1])
    u = float(rng.uniform(-1.0, 1.0)) * max(hx - margin, 0.0)
    v = float(rng.uniform(-1.0, 1.0)) * max(hy - margin, 0.0)
    xy = _on_table(table, u, v)
    if float(np.hypot(*xy)) > table["reach"]:
        xy = _on_table(table, -abs(u), v)  # the near half of the table
    return _target_at(rng, list(target.size), xy, table["top"], abs(target.pose.rpy[0]) > 0)


@functools.lru_cache(maxsize=8)
def reach_curve(robot: str, z_lo: float, z_hi: float, n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """``(z (n,), r_max (n,))``: the largest distance from the base axis at which ``robot``'s camera can look
    straight down from height z at every yaw about its optical axis (0, ±90°, 180°: an off-axis camera mount
    reaches less at some), by IK without obstacles, bisection to ~1 cm; deterministic."""
    from servoplan.robot.kinematics import IKOptions, ik

    model = camera_robot(robot)
    zs = np.linspace(z_lo, z_hi, n)

    def reachable(r: float, z: float) -> bool:
        for yaw in (0.0, 0.5 * math.pi, -0.5 * math.pi, math.pi):
            T = np.eye(4)
            c, s = math.cos(yaw), math.sin(yaw)
            T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
            T[:3, 3] = [r, 0.0, z]
            if not ik(model, T, frame=model.camera_frame, rng=np.random.default_rng(0),
                      options=IKOptions(restarts=15)).success:
                return False
        return True

    out = []
    for z in zs:
        lo, hi = 0.1, 2.5
        for _ in range(8):
            m = (lo + hi) / 2
            if reachable(m, float(z)):
                lo = m
            else:
                hi = m
        out.append(lo)
    return zs, np.asarray(out)


@functools.lru_cache(maxsize=8)
def base_bottom(robot: str) -> float:
    """Height (m) of the lowest point of the robot's base and first link: where a user puts the floor."""
    return base_bottom_height(camera_robot(robot))


def random_scene(rng: np.random.Generator, robot: str = "hp20d", mesh: bool = False,
                 mesh_path: str | None = None, height: float = 0.4) -> tuple[Scene, dict[str, Any], dict[str, Any]]:
    """One user-style scene for ``robot`` drawn from ``rng`` (see the module docstring); ``height`` is the
    reference view's height above the target (the target is drawn within the reach that view needs).

    Returns ``(scene, features, table)``: ``features`` describes the draw for the CSV (floor box gap, table top,
    target distance, yaw and tilt, crate stacks, ball, mesh); ``table`` is what ``_moved_target`` needs to
    move the target later.
    """
    prof = PROFILES[robot]
    k = float(prof["scale"])
    obstacles: list[Obstacle] = []
    gap = float(rng.uniform(0.01, 0.05))
    floor_top = base_bottom(robot) - gap
    obstacles.append(_box("floor_box", [6.0 * k, 6.0 * k, 0.1], [0.0, 0.0, floor_top - 0.05]))
    top = float(rng.uniform(*prof["table_top"]))
    ts = float(prof["target_scale"])
    size = [float(rng.uniform(0.22, 0.34)) * ts, float(rng.uniform(0.15, 0.24)) * ts,
            float(rng.uniform(0.08, 0.15)) * ts]
    tilted = bool(rng.random() < 0.5)
    # the target's distance: up to near the reach of the straight-down view from its height
    t_lo, t_hi = prof["table_top"]
    h_lo, h_hi = prof["height"]
    zs, rs = reach_curve(robot, round(t_lo + 0.05, 3), round(t_hi + 0.2 + h_hi, 3))
    r_max = float(np.interp(top + size[2] + height, zs, rs))
    # a tilted face tilts the view with it: its camera may sit up to height * sin(15°) further out
    slack = 0.06 + (height * math.sin(math.radians(15.0)) + 0.1 if tilted else 0.0)
    r_up = min(float(prof["radius"][1]), r_max - slack)
    r_lo = min(float(prof["radius"][0]), r_up - 0.1)
    radius = float(rng.uniform(r_lo, r_up))
    azimuth = float(rng.uniform(-1.0, 1.0)) * math.radians(70.0)
    target_xy = radius * np.array([math.cos(azimuth), math.sin(azimuth)])
    # the table under it, facing the robot, the target somewhere on its top
    hx, hy = float(rng.uniform(0.3, 0.5)) * k, float(rng.uniform(0.4, 0.6)) * k
    margin = 0.5 * math.hypot(size[0], size[1])
    u = float(rng.uniform(-1.0, 1.0)) * max(hx - margin, 0.0)
    v = float(rng.uniform(-1.0, 1.0)) * max(hy - margin, 0.0)
    # the table's near edge stays clear of the robot's base and shoulder
    u = max(min(u, radius - hx - float(prof["table_clear"])), -max(hx - margin, 0.0))
    c, s = math.cos(azimuth), math.sin(azimuth)
    xy = target_xy - np.array([c * u - s * v, s * u + c * v])
    table = {"xy": xy, "yaw": azimuth, "half": (hx, hy), "top": top, "reach": r_up}
    thick = 0.05 * k
    obstacles.append(_box("table", [2 * hx, 2 * hy, thick], [xy[0], xy[1], top - thick / 2], [0, 0, azimuth]))
    leg_h = top - thick - floor_top
    if leg_h > 0.01:
        for i, (sx, sy) in enumerate([(-1, -1), (-1, 1), (1, -1), (1, 1)]):
            lxy = _on_table(table, sx * (hx - 0.05 * k), sy * (hy - 0.05 * k))
            obstacles.append(_box(f"table_leg_{i}", [0.05 * k, 0.05 * k, leg_h],
                                  [lxy[0], lxy[1], floor_top + leg_h / 2], [0, 0, azimuth]))
    target = _target_at(rng, size, target_xy, top, tilted)
    # crate stacks beside (left, right of the table) and behind it, on the floor box
    slots = ["left", "right", "behind"]
    n_stacks = int(rng.integers(1, 4))
    chosen = [slots[i] for i in sorted(rng.choice(3, size=n_stacks, replace=False))]
    c, s = math.cos(azimuth), math.sin(azimuth)
    crates = 0
    for slot in chosen:
        edge = float(rng.uniform(0.3, 0.42)) * k
        along = float(rng.uniform(-0.5, 0.5)) * hx
        if slot == "behind":
            u, v = hx + edge / 2 + 0.05 * k, float(rng.uniform(-0.5, 0.5)) * hy
        else:
            u, v = along, (1.0 if slot == "left" else -1.0) * (hy + edge / 2 + 0.05 * k)
        cx, cy = xy[0] + c * u - s * v, xy[1] + s * u + c * v
        height = int(rng.integers(1, 5))
        yaw = azimuth + float(rng.uniform(-0.2, 0.2))
        for j in range(height):
            obstacles.append(_box(f"crate_{slot}_{j}", [edge, edge, edge], [cx, cy, floor_top + edge / 2 + j * edge],
                                  [0, 0, yaw]))
            crates += 1
    face = target.top_face_matrix()
    centre = face[:3, 3]
    ball = bool(rng.random() < 0.4)
    if ball:  # hanging over the far side of the target, where the arm does not reach in
        ang = azimuth + float(rng.uniform(-0.5, 0.5)) * math.pi
        rb = float(rng.uniform(0.25, 0.4))
        # at about the camera's height on the big arm; below it on the small ones (their hands hang lower)
        lift_b = float(rng.uniform(0.3, 0.5)) if k >= 1.0 else float(rng.uniform(0.4, 0.8)) * height
        xyz = centre + np.array([rb * math.cos(ang), rb * math.sin(ang), lift_b])
        obstacles.append(Obstacle(name="ball", shape="sphere", radius=float(rng.uniform(0.04, 0.08)),
                                  pose=Pose(xyz=[float(v) for v in xyz])))
    mesh_info: dict[str, Any] = {}
    if mesh:
        if mesh_path is None:
            raise ValueError("a mesh scene needs mesh_path")
        plate_r = float(rng.uniform(0.08, 0.14))
        half_diag = 0.5 * math.hypot(size[0], size[1])
        # on the far side of the target (the arm reaches in from the near side)
        ang = azimuth + float(rng.uniform(-0.5, 0.5)) * math.pi
        off = half_diag + plate_r + float(rng.uniform(0.03, 0.15))
        lift = float(rng.uniform(0.15, 0.3)) * k
        xyz = centre + np.array([off * math.cos(ang), off * math.sin(ang), lift])
        tilt_p = [float(rng.uniform(-0.4, 0.4)), float(rng.uniform(-0.4, 0.4)), float(rng.uniform(-math.pi, math.pi))]
        obstacles.append(Obstacle(name="mesh_plate", shape="mesh", mesh=mesh_path, scale=[plate_r, plate_r, 0.02],
                                  pose=Pose(xyz=[float(v) for v in xyz], rpy=tilt_p)))
        mesh_info = {"mesh_offset_m": round(off, 3), "mesh_lift_m": round(lift, 3)}
    features = {
        "floor_box_gap_m": round(gap, 4),
        "table_top_m": round(top, 3),
        "target_radius_m": round(float(np.hypot(*target.pose.xyz[:2])), 3),
        "near_reach": int(radius > r_max - 0.25),
        "target_yaw_deg": round(math.degrees(target.pose.rpy[2]), 1),
        "target_tilt_deg": round(math.degrees(max(abs(target.pose.rpy[0]), abs(target.pose.rpy[1]))), 1),
        "crate_stacks": "+".join(chosen),
        "crates": crates,
        "ball": int(ball),
        "mesh": int(mesh),
        **mesh_info,
    }
    return Scene(obstacles=obstacles, target=target), features, table


def random_start(rng: np.random.Generator, robot: Any, checker: CollisionChecker, tries: int = 1000) -> np.ndarray:
    """A collision-free configuration drawn in the middle 70 % of each joint range (the last draw if none)."""
    lo, hi = robot.lower, robot.upper
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    q = mid
    for _ in range(tries):
        q = rng.uniform(mid - 0.7 * half, mid + 0.7 * half)
        if checker.is_valid(q):
            break
    return q


def random_mission(index: int, seed: int, features: str, disturb: bool, max_iterations: int, robot: str = "hp20d",
                   mesh: bool = False, mesh_path: str | None = None) -> dict[str, Any]:
    """The JSON of random mission ``index`` (deterministic in ``seed + index``; drawn once, never redrawn).

    The mission's scene features are under ``"_features"`` (pop them before running the mission).
    """
    rng = np.random.default_rng(seed + index)
    model = camera_robot(robot)
    prof = PROFILES[robot]
    height = float(rng.uniform(*prof["height"]))
    scene, feats, table = random_scene(rng, robot, mesh, mesh_path, height)
    checker = CollisionChecker(model, scene)
    q = random_start(rng, model, checker)
    data: dict[str, Any] = {
        "robot": robot,
        "scene": scene.to_json(),
        "start": [float(v) for v in q],
        "desired": {"height": height},
        "interaction": "mean",
        "gain": {"adaptive": [4.0, 0.4, 30.0]},
        "camera": {"width": 640, "height": 480, "fx": 600, "fy": 600, "rate_hz": 30, "noise_sigma": 2.0},
        "features": features,
        "max_iterations": max_iterations,
        "seed": int(seed + index),
        "planner": "lazyprm",
        "allowed_planning_time": 5.0,
        "max_recoveries": 3,
    }
    if prof["view"] is not None:
        data["view"] = dict(prof["view"])
    if disturb:
        assert scene.target is not None
        moved = _moved_target(rng, scene.target, table)
        data["disturbance"] = {"after_iterations": int(rng.integers(8, 20)),
                               "target_pose": moved.pose.model_dump(mode="json")}
    data["_features"] = {"reference_height_m": round(height, 3), **feats}
    return data


# ---------------------------------------------------------------------------------------------------------
# running and classifying
# ---------------------------------------------------------------------------------------------------------


def recheck_executed(result: Any, robot: Any, step: float = 0.01) -> tuple[bool, int]:
    """Re-check every executed sample and straight segment against the scene in effect: (collision-free, checks)."""
    checkers: dict[str, CollisionChecker] = {}
    ok = True
    checks = 0
    if result.executed is None:
        return True, 0
    for (_, i0, i1), scene in zip(result.segments, result.segment_scenes, strict=True):
        chk = checkers.setdefault(scene.digest(), CollisionChecker(robot, scene))
        Q = result.executed[i0:i1]
        valid = chk.is_valid_batch(Q)
        checks += Q.shape[0]
        ok &= bool(np.all(valid))
        for a, b in zip(Q[:-1], Q[1:], strict=True):
            mc = chk.first_collision(a, b, step)
            checks += mc.checks
            ok &= mc.valid
    return ok, checks


def _baseline_plan(data: dict[str, Any], result: Any) -> float | None:
    """Planning time (s, the planner's ``stats.time_s``) of OMPL RRTConnect on the mission's first query
    (start -> the first chosen view configuration), or None when it fails."""
    if not result.views:
        return None
    from servoplan.planners.api import plan
    from servoplan.planners.problem import PlanRequest

    req = PlanRequest.from_json({"robot": data["robot"], "scene": data["scene"], "start": data["start"],
                                 "goal": [float(v) for v in result.views[0].q], "planner": "rrtconnect",
                                 "allowed_planning_time": 5.0, "seed": data["seed"]})
    res = plan(req)
    return float(res.stats.get("time_s", float("nan"))) if res.status == "SUCCESS" else None


def classify(result: Any) -> tuple[str, str, float | None]:
    """``(outcome, stage failed, proof residual)`` of a mission result.

    ``CONVERGED`` (at the reference view, < 1 px); ``UNREACHABLE`` when a plan stage found the reference view
    without an IK solution even without margins (the proof residual is that IK's); otherwise ``FAILED`` with
    the stage: ``start``, ``reference``, ``views`` (no view pose), ``plan``, ``execute``, ``servo``, ``cancelled``.
    """
    if result.status == "CONVERGED" and math.isfinite(result.final_error_px) and result.final_error_px < 1.0:
        return "CONVERGED", "", None
    if result.status == "START_STATE_IN_COLLISION":
        return "FAILED", "start", None
    if result.status == "CANCELLED":
        return "FAILED", "cancelled", None
    last = result.stages[-1] if result.stages else None
    if last is not None and last.name in ("plan", "recover") and last.status != "SUCCESS":
        ref = last.info.get("reference") or {}
        if not ref.get("reachable", True):
            proof = ref.get("proof_residual")
            return ("UNREACHABLE", "reference", float(proof)) if proof is not None else ("FAILED", "reference", None)
        if not last.info.get("view_candidates"):
            return "FAILED", "views", None
        return "FAILED", "plan", None
    if last is not None and last.name == "execute":
        return "FAILED", "execute", None
    return "FAILED", "servo", None


FIELDS = ["mission", "seed", "robot", "disturbed", "outcome", "stage_failed", "status", "reason", "proof_residual",
          "relaxed", "converged", "final_error_px", "recoveries", "needed_recovery", "first_servo_status",
          "iterations", "plan_s", "execute_s", "servo_s", "recover_s", "free_space_s", "time_s",
          "executed_motion_s", "path_nodes", "view_extra_height", "view_tilt_deg", "collision_free",
          "recheck_checks", "lazyprm_plan_s", "rrtconnect_plan_s", "obstacles", "reference_height_m",
          "floor_box_gap_m", "table_top_m", "target_radius_m", "near_reach", "target_yaw_deg", "target_tilt_deg",
          "crate_stacks", "crates", "ball", "mesh", "mesh_offset_m", "mesh_lift_m"]


def _row(i: int, data: dict[str, Any], features: dict[str, Any], result: Any, robot: Any) -> dict[str, Any]:
    from servoplan.mission import MissionResult

    assert isinstance(result, MissionResult)
    free, checks = recheck_executed(result, robot)
    servos = [s for s in result.stages if s.name == "servo"]
    plans = [s for s in result.stages if s.name == "plan"]
    outcome, stage, proof = classify(result)
    body = result.to_json()
    return {
        "mission": i,
        "seed": data["seed"],
        "robot": data["robot"],
        "disturbed": int("disturbance" in data),
        "outcome": outcome,
        "stage_failed": stage,
        "status": result.status,
        "reason": result.message,
        "proof_residual": round(proof, 6) if proof is not None else "",
        "relaxed": json.dumps(body["relaxed"], sort_keys=True) if body["relaxed"] else "",
        "converged": int(outcome == "CONVERGED"),
        "final_error_px": round(result.final_error_px, 4) if math.isfinite(result.final_error_px) else "",
        "recoveries": result.recoveries,
        "needed_recovery": int(result.recoveries > 0),
        "first_servo_status": servos[0].status if servos else "",
        "iterations": result.iterations,
        "plan_s": round(result.stage_time("plan"), 4),
        "execute_s": round(result.stage_time("execute"), 4),
        "servo_s": round(result.stage_time("servo"), 4),
        "recover_s": round(result.stage_time("recover"), 4),
        "free_space_s": round(result.free_space_s, 4),
        "time_s": round(result.time_s, 4),
        "executed_motion_s": round(body["trajectory"]["execute_duration_s"], 3),
        "path_nodes": plans[0].info.get("path_nodes", "") if plans else "",
        "view_extra_height": result.views[0].extra_height if result.views else "",
        "view_tilt_deg": result.views[0].tilt_deg if result.views else "",
        "collision_free": int(free),
        "recheck_checks": checks,
        "lazyprm_plan_s": round(plans[0].info["plan_s"], 4) if plans and "plan_s" in plans[0].info else "",
        "rrtconnect_plan_s": "",
        "obstacles": len(data["scene"]["obstacles"]),
        **{k: features.get(k, "") for k in FIELDS if k in features},
    }


def _failed_row(i: int, data: dict[str, Any], features: dict[str, Any], exc: InvalidRequest) -> dict[str, Any]:
    """The row of a mission whose request was refused (e.g. a robot without a camera)."""
    row = {k: "" for k in FIELDS}
    row.update({"mission": i, "seed": data["seed"], "robot": data["robot"], "disturbed": int("disturbance" in data),
                "outcome": "FAILED", "stage_failed": "request", "status": "INVALID_REQUEST",
                "reason": f"{exc.field}: {exc.message}", "converged": 0, "recoveries": 0, "needed_recovery": 0,
                "collision_free": 1, "recheck_checks": 0, "obstacles": len(data["scene"]["obstacles"]),
                "plan_s": 0.0, "execute_s": 0.0, "servo_s": 0.0, "recover_s": 0.0})
    row.update({k: features.get(k, "") for k in FIELDS if k in features})
    return row


# ---------------------------------------------------------------------------------------------------------
# summary, plot, table
# ---------------------------------------------------------------------------------------------------------


def _median(values: list[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def _num(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return 0.0


STAGES = ("start", "request", "reference", "views", "plan", "execute", "servo", "cancelled")


def _rate(rows: list[dict[str, Any]], key: str, value: Any) -> dict[str, Any]:
    sub = [r for r in rows if str(r[key]) == str(value)]
    return {"missions": len(sub), "converged": sum(int(r["converged"]) for r in sub)}


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate figures of the bench (also the JSON summary on stdout)."""
    n = len(rows)
    conv = sum(int(r["converged"]) for r in rows)
    unreachable = [r for r in rows if r["outcome"] == "UNREACHABLE"]
    failed = [r for r in rows if r["outcome"] == "FAILED"]
    needed = [r for r in rows if int(r["needed_recovery"])]
    plan_s = [_num(r["plan_s"]) for r in rows if _num(r["plan_s"]) > 0]
    free = [_num(r["plan_s"]) + _num(r["execute_s"]) for r in rows if _num(r["plan_s"]) > 0]
    pairs = [(r["lazyprm_plan_s"], r["rrtconnect_plan_s"]) for r in rows
             if r["rrtconnect_plan_s"] != "" and r["lazyprm_plan_s"] != ""]
    rrt = [float(b) for _, b in pairs]
    ours_for_rrt = [float(a) for a, _ in pairs]
    lazy = [float(r["lazyprm_plan_s"]) for r in rows if r["lazyprm_plan_s"] != ""]
    return {
        "bench": "mission",
        "robot": rows[0]["robot"] if rows else "",
        "missions": n,
        "converged": conv,
        "success_rate": conv / n if n else float("nan"),
        "unreachable": len(unreachable),
        "unreachable_rate": len(unreachable) / n if n else float("nan"),
        "unreachable_proofs": [r["proof_residual"] for r in unreachable],
        "failed": len(failed),
        "failed_by_stage": {st: sum(1 for r in failed if r["stage_failed"] == st) for st in STAGES
                            if any(r["stage_failed"] == st for r in failed)},
        "relaxed": sum(1 for r in rows if r["relaxed"]),
        "success_without_recovery": sum(1 for r in rows if int(r["converged"]) and not int(r["needed_recovery"])) / n
        if n else float("nan"),
        "needed_recovery": len(needed),
        "recovered": sum(int(r["converged"]) for r in needed),
        "disturbed": sum(int(r["disturbed"]) for r in rows),
        "with_mesh": _rate(rows, "mesh", 1),
        "tilted": {"missions": sum(1 for r in rows if _num(r["target_tilt_deg"]) > 0),
                   "converged": sum(int(r["converged"]) for r in rows if _num(r["target_tilt_deg"]) > 0)},
        "near_reach": _rate(rows, "near_reach", 1),
        "collision_free": sum(int(r["collision_free"]) for r in rows),
        "median_plan_s": _median(plan_s),
        "median_free_space_s": _median(free),
        "median_execute_s": _median([_num(r["execute_s"]) for r in rows if _num(r["execute_s"]) > 0]),
        "median_servo_s": _median([_num(r["servo_s"]) for r in rows if _num(r["servo_s"]) > 0]),
        "median_recover_s": _median([_num(r["recover_s"]) for r in rows if _num(r["recover_s"]) > 0]),
        "paper_plan_s": PAPER_6D_PLAN_S,
        "free_space_vs_paper_ratio": _median(free) / PAPER_6D_PLAN_S if free else float("nan"),
        "median_rrtconnect_first_query_s": _median(rrt),
        "median_lazyprm_first_query_s": _median(ours_for_rrt),
        "lazyprm_vs_rrtconnect_ratio": _median(ours_for_rrt) / _median(rrt) if rrt else float("nan"),
        "median_lazyprm_plan_s": _median(lazy),
        "statuses": {s: sum(1 for r in rows if r["status"] == s) for s in sorted({r["status"] for r in rows})},
    }


def _plot(rows: list[dict[str, Any]], path: Path, robot: str) -> Path:
    """One PNG: outcomes (converged / unreachable / failed by stage), success by scene feature, stage times."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    ax = axes[0]
    labels = ["converged", "unreachable"] + [f"failed:\n{st}" for st in STAGES]
    counts = [sum(int(r["converged"]) for r in rows), sum(1 for r in rows if r["outcome"] == "UNREACHABLE")]
    counts += [sum(1 for r in rows if r["outcome"] == "FAILED" and r["stage_failed"] == st) for st in STAGES]
    keep = [i for i, c in enumerate(counts) if c or i < 2]
    colours = ["tab:green", "tab:gray"] + ["tab:red"] * len(STAGES)
    bars = ax.bar([labels[i] for i in keep], [counts[i] for i in keep], color=[colours[i] for i in keep])
    ax.bar_label(bars)
    ax.set_ylabel("missions")
    ax.set_title(f"{robot}: {len(rows)} drawn missions, every one counted")
    ax = axes[1]
    groups = [("all", rows), ("mesh plate", [r for r in rows if str(r["mesh"]) == "1"]),
              ("ball", [r for r in rows if str(r["ball"]) == "1"]),
              ("tilted target", [r for r in rows if _num(r["target_tilt_deg"]) > 0]),
              ("near reach", [r for r in rows if str(r["near_reach"]) == "1"]),
              ("target moved", [r for r in rows if str(r["disturbed"]) == "1"]),
              ("relaxed margins", [r for r in rows if r["relaxed"]])]
    names = [f"{g} (n={len(sub)})" for g, sub in groups]
    rates = [100.0 * sum(int(r["converged"]) for r in sub) / len(sub) if sub else 0.0 for _, sub in groups]
    bars = ax.barh(names[::-1], rates[::-1], color="tab:blue")
    ax.bar_label(bars, fmt="%.0f %%", padding=2)
    goal = TARGET_RATE.get(robot, 90.0)
    ax.axvline(goal, color="k", ls="--", lw=0.8, label=f"target {goal:.0f} %")
    ax.set_xlim(0, 115)
    ax.set_xlabel("converged (%)")
    ax.legend(loc="lower left")
    ax.set_title("success by scene feature")
    ax = axes[2]
    keys = ["plan_s", "execute_s", "servo_s", "recover_s"]
    data = [[_num(r[k]) for r in rows if _num(r[k]) > 0] or [1e-3] for k in keys]
    ax.boxplot(data, tick_labels=["plan", "execute", "servo", "recover"])
    ax.set_yscale("log")
    ax.set_ylabel("wall time per mission (s)")
    ax.axhline(PAPER_6D_PLAN_S, color="r", ls="--", lw=0.8, label="paper: 15 s per 6-DOF plan")
    ax.legend()
    ax.set_title("stage times")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _table(s: dict[str, Any]) -> str:
    """The markdown table of one robot's summary."""
    n = s["missions"]

    def pct(k: int, of: int) -> str:
        return f"{k} / {of} ({100.0 * k / of:.1f} %)" if of else "0 / 0"

    stages = ", ".join(f"{k}: {v}" for k, v in s["failed_by_stage"].items()) or "none"
    proofs = ", ".join(f"{float(p):.3g}" for p in s["unreachable_proofs"]) or "none"
    a = s["args"]
    command = (f"servoplan bench mission --robot {s['robot']} --missions {n} --seed {a['seed']} "
               f"--features {a['features']}")
    run = s.get("run", {})
    lines = [
        f"### {s['robot']}",
        "",
        f"Machine: {run.get('machine', report.machine())}; command: `{run.get('command', command)}`; "
        f"date: {run.get('date', 'unknown')}; commit: `{run.get('commit', 'unknown')}`. "
        f"{s['wall_s'] / 60:.1f} min wall; the target moved mid-servo in one mission in {a['disturb_every']}, "
        f"a mesh plate near the view in one in {a['mesh_every']}.",
        "",
        "| figure | value |",
        "|---|---|",
        f"| drawn (none redrawn) | {n} |",
        f"| converged at the reference view (< 1 px) | {pct(s['converged'], n)} |",
        f"| unreachable (no IK even without margins) | {pct(s['unreachable'], n)}; proof residuals: {proofs} |",
        f"| failed, by stage | {s['failed']} ({stages}) |",
        f"| with a mesh plate near the view: converged | "
        f"{pct(s['with_mesh']['converged'], s['with_mesh']['missions'])} |",
        f"| tilted targets: converged | {pct(s['tilted']['converged'], s['tilted']['missions'])} |",
        f"| near the reach limit: converged | {pct(s['near_reach']['converged'], s['near_reach']['missions'])} |",
        f"| reference margins relaxed | {s['relaxed']} |",
        f"| needed recovery / recovered | {s['needed_recovery']} / {s['recovered']} |",
        f"| executed trajectories re-checked collision-free | {s['collision_free']} / {n} |",
        f"| median plan stage (reference IK + view selection + Lazy PRM) | {s['median_plan_s']:.3f} s |",
        f"| median Lazy PRM planning time, first query | {s['median_lazyprm_plan_s']:.3f} s |",
        f"| median plan + execute (free-space part) | {s['median_free_space_s']:.3f} s "
        f"= {100 * s['free_space_vs_paper_ratio']:.2f} % of the paper's 15 s |",
        f"| baseline: OMPL RRTConnect on the same first queries (median) | "
        f"{s['median_rrtconnect_first_query_s']:.3f} s vs Lazy PRM {s['median_lazyprm_first_query_s']:.3f} s |",
        f"| median servo stage (wall) | {s['median_servo_s']:.2f} s |",
        f"| final statuses | {', '.join(f'{k}: {v}' for k, v in s['statuses'].items())} |",
        "",
        f"Plot: `mission_{s['robot']}.png`; rows: `mission_{s['robot']}.csv`.",
        "",
    ]
    return "\n".join(lines)


def write_markdown(out: Path) -> Path:
    """``mission.md``: one table per robot whose ``mission_<robot>.json`` summary is in ``out``."""
    parts = ["## Mission: plan -> execute -> servo -> recover, on user-style scenes", "",
             "Every drawn mission is counted (no target is redrawn). Scenes: a floor box 1-5 cm under the lowest "
             "point of the base, "
             "a table of random height at any direction up to near the reach, the target at any yaw and tilted up "
             "to ±15° in half of them, crate stacks beside and behind the table, a ball in some, a triangle-mesh "
             "plate near the view in a third.", ""]
    for robot in PROFILES:
        path = out / f"mission_{robot}.json"
        if path.is_file():
            parts.append(_table(json.loads(path.read_text())))
    md = out / "mission.md"
    md.write_text("\n".join(parts))
    summaries = [json.loads((out / f"mission_{r}.json").read_text()) for r in PROFILES
                 if (out / f"mission_{r}.json").is_file()]
    if summaries:
        report.replace_block(report.document_for(out), "mission", summary_table(summaries)
                             + f"\n\nFull report: [`{out.name}/mission.md`]({out.name}/mission.md).")
    return md


def summary_table(summaries: list[dict[str, Any]]) -> str:
    """The document's table: one column per robot, each run's machine, command, date and commit above it."""
    def pct(k: int, of: int) -> str:
        return f"{k} / {of} ({100.0 * k / of:.0f} %)" if of else "0 / 0"

    runs = []
    for s in summaries:
        run = s.get("run", {})
        runs.append(f"- {s['robot']}: machine {run.get('machine', 'unknown')}; command: `{run.get('command', '')}`; "
                    f"date: {run.get('date', 'unknown')}; commit: `{run.get('commit', 'unknown')}`.")
    rows = [
        ("drawn (none redrawn)", lambda s: str(s["missions"])),
        ("converged at the reference view (< 1 px)", lambda s: pct(s["converged"], s["missions"])),
        ("unreachable, with proof (IK residual without margins)",
         lambda s: f"{s['unreachable']}" + (f" ({', '.join(f'{float(p):.3g}' for p in s['unreachable_proofs'])})"
                                            if s["unreachable_proofs"] else "")),
        ("failed, by stage", lambda s: f"{s['failed']}" + (
            f" ({', '.join(f'{k}: {v}' for k, v in s['failed_by_stage'].items())})" if s["failed_by_stage"] else "")),
        ("mesh plate near the view: converged", lambda s: pct(s["with_mesh"]["converged"], s["with_mesh"]["missions"])),
        ("tilted targets: converged", lambda s: pct(s["tilted"]["converged"], s["tilted"]["missions"])),
        ("reference margins relaxed", lambda s: str(s["relaxed"])),
        ("needed recovery / recovered", lambda s: f"{s['needed_recovery']} / {s['recovered']}"),
        ("Lazy PRM / RRTConnect, first query (median s)",
         lambda s: f"{s['median_lazyprm_first_query_s']:.3g} / {s['median_rrtconnect_first_query_s']:.3g}"),
    ]
    lines = ["| | " + " | ".join(s["robot"] for s in summaries) + " |",
             "|---|" + "---|" * len(summaries)]
    lines += [f"| {label} | " + " | ".join(fn(s) for s in summaries) + " |" for label, fn in rows]
    return "\n".join(runs) + "\n\n" + "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Run the missions; write ``mission_<robot>.csv|png|json`` and ``mission.md`` under ``args.out``; print
    the JSON summary."""
    import ompl.util as ou
    from rich.console import Console
    from rich.progress import Progress

    from servoplan.mission import run_mission

    ou.setLogLevel(ou.LogLevel.LOG_WARN)  # OMPL's info lines go to stdout, which carries the JSON summary

    n = args.missions if args.missions is not None else (5 if args.quick else 100)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    robot_name = args.robot
    mesh_path = str(write_hexplate(out / MESH_FILE).resolve())
    robot = camera_robot(robot_name)
    rows: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    fh = open(out / f"mission_{robot_name}.csv", "w", newline="")  # noqa: SIM115 - rows flushed as they finish
    writer = csv.DictWriter(fh, fieldnames=FIELDS)
    writer.writeheader()
    with fh, Progress(console=Console(file=sys.stderr), transient=False) as progress:
        task = progress.add_task("missions", total=n)
        for i in range(n):
            if args.max_minutes is not None and time.perf_counter() - t_start > 60.0 * args.max_minutes:
                log.warning("time budget of %.1f min used up after %d missions", args.max_minutes, i)
                break
            disturb = args.disturb_every > 0 and i % args.disturb_every == args.disturb_every - 1
            mesh = args.mesh_every > 0 and i % args.mesh_every == 0
            data = random_mission(i, args.seed, args.features, disturb, args.max_iterations, robot_name, mesh,
                                  mesh_path)
            features = data.pop("_features")
            try:
                result = run_mission(data)
            except InvalidRequest as exc:
                row = _failed_row(i, data, features, exc)
            else:
                row = _row(i, data, features, result, robot)
                rrt = _baseline_plan(data, result)
                row["rrtconnect_plan_s"] = round(rrt, 4) if rrt is not None else ""
            rows.append(row)
            writer.writerow(row)
            fh.flush()
            log.info("mission %d: %s %s %s", i, row["outcome"], row["stage_failed"], row["reason"])
            progress.update(task, advance=1, description=f"missions ({sum(int(r['converged']) for r in rows)} ok)")
    summary = summarize(rows)
    summary["requested"] = n
    summary["wall_s"] = time.perf_counter() - t_start
    summary["args"] = {"seed": args.seed, "features": args.features, "disturb_every": args.disturb_every,
                       "mesh_every": args.mesh_every, "max_iterations": args.max_iterations, "quick": args.quick}
    summary["run"] = {"machine": report.machine(), "command": report.command_line(),
                      "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": report.git_commit()}
    summary["plot"] = _plot(rows, out / f"mission_{robot_name}.png", robot_name).name
    summary["csv"] = f"mission_{robot_name}.csv"
    (out / f"mission_{robot_name}.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    summary["markdown"] = str(write_markdown(out))
    sys.stdout.write(json.dumps(summary, default=str) + "\n")
    return 0
