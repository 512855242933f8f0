"""``servoplan bench ibvs``: ViSP's IBVS tutorial case, optical-axis rolls, full-pipeline random starts, timings.

(a) the free-flying camera of ViSP's ``tutorial-ibvs-4pts`` (true depth, L current, Σe² < 1e-4, dt 0.04 s):
    constant λ = 0.5 and the adaptive gain (4, 0.4, 30) against ViSP's 191 and 91 iterations (baseline = ViSP's
    published counts; ratio reported), plus the same with one frame of latency and noise-free rendered SIFT;
(b) pure rolls about the optical axis 30…180° for L current / desired / mean: convergence and camera retreat;
(c) seeded random starts around the target on the HP20D in the paper's workspace, the full pipeline (rendered
    images, SIFT + LK tracking, kinematic simulation, one frame of latency) in each depth / reference mode:
    depth from the homography formula, from the Malis-Vargas decomposition, and the decomposition with the
    reference measured in its rendered image (the paper's); the same starts with ground-truth corners and
    depth are the baseline;
(d) perception time per frame (render, SIFT, tracking) and the control step (IBVS law + twist -> joints);
(e) the paper's mission (``examples/mission_paper.json``): its servo phase in the form of the paper's
    Figs. 13-15 (feature trajectories in the image, error norm and camera velocity per iteration, instants a-f).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from servoplan.bench.report import write_report

HELP = "IBVS: ViSP tutorial counts, optical-axis rolls, depth modes on random starts, timing, the paper's mission"
EPILOG = """examples:
  servoplan bench ibvs --quick                 a few min: (a), (b), 10 random starts per mode, timings, (e)
  nice -n 10 servoplan bench ibvs --jobs 2     the full run (200 random starts per mode, two processes)
"""

#: the modes of (c): (name, features, depth, reference); the last is the ground-truth baseline
MODES = (
    ("homography", "track", "homography", "truth"),
    ("decomposition", "track", "decomposition", "truth"),
    ("decomposition, reference image", "track", "decomposition", "image"),
    ("ground truth", "truth", "truth", "truth"),
)

#: ViSP's published iteration counts for tutorial-ibvs-4pts (constant gain 0.5) and the adaptive-gain variant
VISP_CONSTANT, VISP_ADAPTIVE = 191, 91


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options beyond ``--quick`` and ``--out``."""
    parser.add_argument("--starts", type=int, default=None, help="random starts in (c) (default 200, quick 10)")
    parser.add_argument("--seed", type=int, default=7, help="seed of the random starts (default 7)")
    parser.add_argument("--jobs", type=int, default=1, help="processes for the random starts (default 1)")
    parser.add_argument("--budget", type=float, default=None,
                        help="wall-clock seconds for the random starts: no new start after it (default none)")
    parser.add_argument("--resume", action="store_true",
                        help="keep the runs already in OUT/ibvs_random.jsonl (same seed and starts) and add the rest")


# ----------------------------------------------------------------------------------------------------------------
# (a) + (b): the free-flying camera
# ----------------------------------------------------------------------------------------------------------------


def _visp_scene() -> Any:
    from servoplan.robot.scene import Pose, Scene, TargetBox

    # the 0.2 m square of the tutorial as the top face of a thin box whose top face is the world's z = 0
    return Scene(target=TargetBox(size=[0.2, 0.2, 0.01], pose=Pose(xyz=[0.0, 0.0, -0.005])))


#: ViSP's object frame in our target frame: same x, y and z flipped (ViSP's camera looks along the object's +z)
_T_TARGET_OBJ = np.diag([1.0, -1.0, -1.0, 1.0])


def _cMo(t: tuple[float, float, float], thetau_deg: tuple[float, float, float]) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.radians(np.asarray(thetau_deg, float)))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def free_camera_run(T_target_start: np.ndarray, T_target_desired: np.ndarray, interaction: str, gain: Any,
                    latency: int = 0, features: str = "truth", depth: str = "truth", stop: tuple[str, float] = (
                        "sum_sq_error", 1e-4), rate_hz: float = 25.0, max_iterations: int = 2000, noise: float = 0.0,
                    scene: Any = None, keep_frames: int = 0) -> Any:
    """One free-flying camera servo run (poses in the target frame); returns the ``ServoResult``."""
    from servoplan.vision.camera import Intrinsics, RenderOptions, SoftwareCamera
    from servoplan.vision.ibvs import IBVS, IBVSOptions
    from servoplan.vision.servo import FreeCamera, Perception, ServoLoop, ServoOptions

    scene = scene or _visp_scene()
    T_wt = scene.target.top_face_matrix()
    cam = SoftwareCamera(Intrinsics(), scene, options=RenderOptions(noise_sigma=noise))
    loop = ServoLoop(FreeCamera(T_wt @ T_target_start), cam, Perception(cam, features, depth),
                     IBVS(IBVSOptions(interaction, gain)), T_wt @ T_target_desired,
                     ServoOptions(rate_hz=rate_hz, latency_frames=latency, stop_kind=stop[0], stop_value=stop[1],
                                  max_iterations=max_iterations, keep_frames=keep_frames),
                     rng=np.random.default_rng(0))
    return loop.run()


def visp_tutorial_run(gain: Any, latency: int = 0, features: str = "truth", depth: str = "truth") -> Any:
    """ViSP's tutorial-ibvs-4pts start and goal, L current, dt 0.04 s, Σe² < 1e-4 (a ``ServoResult``)."""
    T_start = _T_TARGET_OBJ @ np.linalg.inv(_cMo((0.15, -0.10, 1.0), (10.0, -10.0, 50.0)))
    T_des = _T_TARGET_OBJ @ np.linalg.inv(_cMo((0.0, 0.0, 0.75), (0.0, 0.0, 0.0)))
    return free_camera_run(T_start, T_des, "current", gain, latency=latency, features=features, depth=depth)


def bench_visp(progress: Any = None) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """(a) the tutorial case: constant and adaptive gain, no latency (the reference) and with latency.

    Returns the table rows and the ``ServoResult`` per case (for the plot).
    """
    from servoplan.vision.ibvs import AdaptiveGain

    rows = []
    cases = [
        ("constant 0.5", 0.5, VISP_CONSTANT, 0, "truth", "truth"),
        ("adaptive (4, 0.4, 30)", AdaptiveGain(4.0, 0.4, 30.0), VISP_ADAPTIVE, 0, "truth", "truth"),
        ("constant 0.5, latency 1", 0.5, VISP_CONSTANT, 1, "truth", "truth"),
        ("adaptive, latency 1", AdaptiveGain(4.0, 0.4, 30.0), VISP_ADAPTIVE, 1, "truth", "truth"),
        ("adaptive, latency 1, SIFT + homography depth", AdaptiveGain(4.0, 0.4, 30.0), VISP_ADAPTIVE, 1, "sift",
         "homography"),
    ]
    results = {}
    for name, gain, ref, lat, feat, depth in cases:
        res = visp_tutorial_run(gain, latency=lat, features=feat, depth=depth)
        results[name] = res
        rows.append({
            "case": name, "status": res.status, "iterations": res.iterations, "visp_iterations": ref,
            "ratio": res.iterations / ref, "within_5pct": abs(res.iterations / ref - 1) <= 0.05,
            "final_sum_sq": float(res.log.sum_sq[-1]), "overshoot_px": res.summary["overshoot_px"],
            "pose_error_mm": 1e3 * res.pose_error[0], "pose_error_deg": res.pose_error[1],
        })
        if progress:
            progress()
    return rows, results


def bench_rolls(progress: Any = None, angles: tuple[int, ...] = (30, 60, 90, 120, 150, 180)) -> list[dict[str, Any]]:
    """(b) the camera rolled about its optical axis by each angle from the desired view, per interaction matrix."""
    from servoplan.robot.scene import matrix_from_xyz_rpy

    T_des = _T_TARGET_OBJ @ np.linalg.inv(_cMo((0.0, 0.0, 0.75), (0.0, 0.0, 0.0)))
    rows = []
    for ang in angles:
        T_start = T_des @ matrix_from_xyz_rpy([0, 0, 0], [0, 0, math.radians(ang)])
        for inter in ("current", "desired", "mean"):
            res = free_camera_run(T_start, T_des, inter, 0.5, max_iterations=1500)
            z = np.asarray(res.log.depth_true).mean(axis=1)
            rows.append({
                "roll_deg": ang, "interaction": inter, "status": res.status, "iterations": res.iterations,
                "max_depth_m": float(z.max()), "retreat_m": float(z.max() - 0.75),
                "final_pose_error_mm": 1e3 * res.pose_error[0], "final_pose_error_deg": res.pose_error[1],
            })
            if progress:
                progress()
    return rows


# ----------------------------------------------------------------------------------------------------------------
# (c): the full pipeline on the HP20D
# ----------------------------------------------------------------------------------------------------------------


def sample_starts(n: int, rng: np.random.Generator, height: float = 0.40) -> tuple[Any, Any, np.ndarray, list]:
    """``n`` seeded start configurations around the reference view in the paper's workspace.

    The start camera pose is the reference view displaced by up to ±6 cm sideways, −5…+15 cm along the
    viewing axis (closer / farther), tilted up to ±6° and rolled up to ±45° about the optical axis, kept when
    all four corners are ≥ 20 px inside the image, IK finds it and the arm is collision-free there.
    Returns (robot, scene, q_desired, [(q_start, T_world_cam_start), ...]).
    """
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.kinematics import ik, view_pose
    from servoplan.robot.model import load_robot
    from servoplan.robot.scene import matrix_from_xyz_rpy, paper_workspace
    from servoplan.vision.camera import Intrinsics

    robot = load_robot("hp20d")
    scene = paper_workspace()
    checker = CollisionChecker(robot, scene)
    intr = Intrinsics()
    T_des = view_pose(scene.target, height)
    sol = ik(robot, T_des, robot.camera_frame, rng=np.random.default_rng(0), is_valid=checker.is_valid)
    if not sol.success:
        raise RuntimeError("no IK solution for the reference view")
    q_des = sol.q
    starts = []
    tries = 0
    corners = scene.target.top_corners()
    while len(starts) < n and tries < 50 * n:
        tries += 1
        d = matrix_from_xyz_rpy(
            [rng.uniform(-0.06, 0.06), rng.uniform(-0.06, 0.06), rng.uniform(-0.15, 0.05)],
            [math.radians(rng.uniform(-6, 6)), math.radians(rng.uniform(-6, 6)), math.radians(rng.uniform(-45, 45))])
        T = T_des @ d
        Tc = np.linalg.inv(T)
        P = corners @ Tc[:3, :3].T + Tc[:3, 3]
        if np.any(P[:, 2] <= 0.05) or not np.all(intr.inside(intr.project(P), margin=20)):
            continue
        r = ik(robot, T, robot.camera_frame, q0=q_des, rng=rng, is_valid=checker.is_valid)
        if r.success:
            starts.append((r.q, T))
    return robot, scene, q_des, starts


def arm_run(robot: Any, scene: Any, q0: np.ndarray, features: str, depth: str, seed: int,
            checker: Any = None, keep_frames: int = 0, reference: str = "truth") -> Any:
    """One HP20D servo run (adaptive gain, L mean, 30 Hz, one frame of latency, stop at 0.5 px)."""
    from servoplan.robot.kinematics import view_pose
    from servoplan.vision.camera import Intrinsics, RenderOptions, SoftwareCamera
    from servoplan.vision.ibvs import IBVS, AdaptiveGain, IBVSOptions
    from servoplan.vision.servo import ArmCamera, Perception, ServoLoop, ServoOptions

    cv2.setRNGSeed(int(seed % 2**31))  # RANSAC's draws: the run does not depend on what ran before it
    cam = SoftwareCamera(Intrinsics(), scene, options=RenderOptions(noise_sigma=2.0))
    loop = ServoLoop(ArmCamera(robot, q0, checker), cam, Perception(cam, features, depth),
                     IBVS(IBVSOptions("mean", AdaptiveGain(4.0, 0.4, 30.0))), view_pose(scene.target, 0.40),
                     ServoOptions(rate_hz=30.0, latency_frames=1, stop_kind="error_px", stop_value=0.5,
                                  max_iterations=600, keep_frames=keep_frames),
                     rng=np.random.default_rng(seed), reference=reference)
    return loop.run()


_WORKER: dict[str, Any] = {}


def _worker_init() -> None:
    """A worker's robot, scene and checker (the paper's workspace; the starts are configurations in it)."""
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.model import load_robot
    from servoplan.robot.scene import paper_workspace

    cv2.setNumThreads(1)
    robot = load_robot("hp20d")
    scene = paper_workspace()
    from servoplan.robot.kinematics import view_pose
    from servoplan.vision.camera import Intrinsics, SoftwareCamera

    exact_px = SoftwareCamera(Intrinsics(), scene).ground_truth(view_pose(scene.target, 0.40))[0]
    _WORKER.update(robot=robot, scene=scene, checker=CollisionChecker(robot, scene), exact_px=exact_px)


def _random_row(job: tuple[int, list[float], tuple[str, str, str, str], int]) -> dict[str, Any]:
    """One (start, mode) run of (c), in this process."""
    i, q0, (mode, features, depth, reference), seed = job
    if not _WORKER:
        _worker_init()
    res = arm_run(_WORKER["robot"], _WORKER["scene"], np.asarray(q0), features, depth, seed=seed,
                  checker=_WORKER["checker"], reference=reference)
    truth_err = float(np.mean(np.linalg.norm(res.log.truth_px[-1] - res.desired_px, axis=1)))
    # against the exact reference corners (differs from the above for the reference measured in its image)
    exact_err = float(np.mean(np.linalg.norm(res.log.truth_px[-1] - _WORKER["exact_px"], axis=1)))
    s = res.summary
    return {
        "start": i, "mode": mode, "features": features, "depth": depth, "reference": reference,
        "status": res.status, "iterations": res.iterations,
        "final_error_px": res.final_error_px, "final_truth_error_px": truth_err, "final_exact_error_px": exact_err,
        "pose_error_mm": 1e3 * res.pose_error[0], "pose_error_deg": res.pose_error[1],
        "depth_error_max_pct": 100 * (s["depth_error_max_rel"] or 0.0),
        "depth_error_final_pct": 100 * (s["depth_error_final_rel"] or 0.0),
        "reference_error_px": s["reference_error_px"],
        "overshoot_px": s["overshoot_px"], "lost_frames": s["lost_frames"], "sift_frames": s["sift_frames"],
        "initial_error_px": s["initial_error_px"], "perception_ms": s["perception_ms_mean"],
        "success": bool(res.status == "CONVERGED" and truth_err < 1.0 and res.pose_error[0] <= 2e-3
                        and res.pose_error[1] <= 0.2),
    }


def bench_random(n: int, seed: int, progress: Any = None, jobs: int = 1,
                 modes: tuple[tuple[str, str, str, str], ...] = MODES, journal: Path | None = None,
                 budget_s: float | None = None) -> list[dict[str, Any]]:
    """(c) every mode of ``modes`` on the same ``n`` seeded starts (the same image-noise seed per start), in
    ``jobs`` processes; rows sorted by start, then mode.

    ``journal``: a JSON-lines file each finished run is appended to; the runs already in it are kept (a resumed
    bench). ``budget_s``: no new start is begun after this many seconds; only the starts every mode finished
    are returned (a fair comparison on fewer starts).
    """
    _, _, _, starts = sample_starts(n, np.random.default_rng(seed))
    done: dict[tuple[int, str], dict[str, Any]] = {}
    if journal is not None and journal.exists():
        for line in journal.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                if r.get("seed") == seed:
                    done[(int(r["start"]), r["mode"])] = r
    work = [(i, [float(v) for v in q0], m, seed * 1000 + i) for i, (q0, _T) in enumerate(starts) for m in modes
            if (i, m[0]) not in done]
    for _ in range(len(starts) * len(modes) - len(work)):
        if progress:
            progress()
    fh = journal.open("a") if journal is not None else None
    t0 = time.perf_counter()

    def finished(row: dict[str, Any]) -> None:
        row["seed"] = seed
        done[(row["start"], row["mode"])] = row
        if fh is not None:
            fh.write(json.dumps(row, default=float) + "\n")
            fh.flush()
        if progress:
            progress()

    def in_budget() -> bool:
        return budget_s is None or time.perf_counter() - t0 < budget_s

    try:
        if jobs <= 1:
            for job in work:
                if not in_budget():
                    break
                finished(_random_row(job))
        else:
            import multiprocessing as mp
            from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

            with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init) as pool:
                queue = list(work)
                running: set[Any] = set()
                while queue or running:
                    while queue and len(running) < 2 * jobs and in_budget():
                        running.add(pool.submit(_random_row, queue.pop(0)))
                    if not in_budget():
                        queue.clear()
                    if not running:
                        break
                    complete, running = wait(running, return_when=FIRST_COMPLETED)
                    for fut in complete:
                        finished(fut.result())
    finally:
        if fh is not None:
            fh.close()
    names = [m[0] for m in modes]
    full = sorted({i for i, _ in done if all((i, m) in done for m in names)})
    order = {m: k for k, m in enumerate(names)}
    rows = [done[(i, m)] for i in full for m in names]
    rows.sort(key=lambda r: (r["start"], order[r["mode"]]))
    for r in rows:
        r.pop("seed", None)
    return rows


# ----------------------------------------------------------------------------------------------------------------
# (d): timing
# ----------------------------------------------------------------------------------------------------------------


def bench_timing(frames: int = 30, progress: Any = None) -> list[dict[str, Any]]:
    """(d) per-frame cost along a smooth camera motion: render, SIFT, SIFT + tracking, control step."""
    from servoplan.robot.kinematics import camera_twist_to_joint_velocity, ik, view_pose
    from servoplan.robot.model import load_robot
    from servoplan.robot.scene import matrix_from_xyz_rpy, paper_workspace
    from servoplan.vision.camera import Intrinsics, SoftwareCamera
    from servoplan.vision.features import FeatureOptions, TargetDetector, TargetTracker
    from servoplan.vision.ibvs import IBVS, AdaptiveGain, IBVSOptions

    scene = paper_workspace()
    cam = SoftwareCamera(Intrinsics(), scene)
    T0 = view_pose(scene.target, 0.4)
    poses = [T0 @ matrix_from_xyz_rpy([0.03 * math.sin(k / 8), 0.02 * math.cos(k / 9), -0.1 + 0.003 * k],
                                      [0.03 * math.sin(k / 7), 0.02, 0.4 - 0.01 * k]) for k in range(frames)]
    rng = np.random.default_rng(0)
    det = TargetDetector(cam.texture.astype(np.uint8), cam.texture_corners)
    tracker = TargetTracker(det, FeatureOptions(redetect_every=15))
    keys = ("render", "sift", "track", "track_only", "control")
    wall: dict[str, list[float]] = {k: [] for k in keys}
    cpu: dict[str, list[float]] = {k: [] for k in keys}

    def timed(key: str, fn: Any, *a: Any) -> Any:
        w0, c0 = time.perf_counter(), time.thread_time()
        out = fn(*a)
        wall[key].append(time.perf_counter() - w0)
        cpu[key].append(time.thread_time() - c0)
        return out

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # one core: the CPU time of this thread is the whole cost
    try:
        for T in poses:
            f = timed("render", cam.render, T, rng)
            timed("sift", det.detect, f.image)
            d = timed("track", tracker.update, f.image)
            if d.mode == "track":
                wall["track_only"].append(wall["track"][-1])
                cpu["track_only"].append(cpu["track"][-1])
            if progress:
                progress()
        robot = load_robot("hp20d")
        q = ik(robot, T0, robot.camera_frame, rng=np.random.default_rng(0)).q
        ib = IBVS(IBVSOptions("mean", AdaptiveGain(4.0, 0.4, 30.0)))
        px, Z, _, _ = cam.ground_truth(T0)
        ib.set_desired(cam.intrinsics.normalized_from_pixels(px), Z)
        px2, Z2, _, _ = cam.ground_truth(poses[0])
        s = cam.intrinsics.normalized_from_pixels(px2)

        def control() -> None:
            camera_twist_to_joint_velocity(robot, q, ib.compute_control_law(s, Z2))

        for _ in range(200):
            timed("control", control)
    finally:
        cv2.setNumThreads(threads)

    def row(name: str, key: str) -> dict[str, Any]:
        a, c = 1e3 * np.asarray(wall[key]), 1e3 * np.asarray(cpu[key])
        return {"stage": name, "frames": len(a), "mean_ms": float(a.mean()), "median_ms": float(np.median(a)),
                "p95_ms": float(np.percentile(a, 95)), "cpu_mean_ms": float(c.mean()),
                "rate_hz": float(1e3 / a.mean()), "cpu_rate_hz": float(1e3 / max(c.mean(), 1e-9))}

    rows = [row("render 640x480", "render"), row("SIFT + FLANN + RANSAC (every frame)", "sift"),
            row("SIFT + LK tracking (re-detect every 15, ROI)", "track"), row("LK tracking frames only", "track_only"),
            row("control step (IBVS law + twist->joints)", "control")]
    base = rows[1]["mean_ms"]
    for r in rows:
        r["ratio_to_sift"] = r["mean_ms"] / base
    return rows


# ----------------------------------------------------------------------------------------------------------------
# (e): the paper's mission
# ----------------------------------------------------------------------------------------------------------------


def bench_mission(progress: Any = None) -> tuple[dict[str, Any], Any, list[dict[str, Any]]]:
    """(e) ``examples/mission_paper.json`` (``default_mission``): plan, execute, servo. The servo phase is then run
    again from the mission's view configuration with the same request (same seed: the same run, checked by its
    iteration count) to keep its log for the figures.

    Returns (summary row, the servo phase's ``ServoResult``, per-iteration rows of that run).
    """
    from servoplan.mission import MissionRequest, default_mission, run_mission
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.vision.plots import paper_instants
    from servoplan.vision.servo import ServoRequest, build_loop

    data = default_mission()
    t0 = time.perf_counter()
    mission = run_mission(data)
    t_mission = time.perf_counter() - t0
    if progress:
        progress()
    req = MissionRequest.from_json(data)
    servo_stages = [s for s in mission.stages if s.name == "servo"]
    seg = next((sg for sg in mission.segments if sg[0] == "servo"), None)
    if seg is None or mission.executed is None:
        raise RuntimeError(f"the paper's mission has no servo phase: {mission.status} {mission.message}")
    q_view = mission.executed[seg[1]]
    sdata = {**req.servo_data, "start": [float(v) for v in q_view], "scene": req.scene.to_json()}
    res = build_loop(ServoRequest.from_json(sdata), checker=CollisionChecker(req.robot, req.scene)).run()
    if progress:
        progress()
    s = res.summary
    view = mission.views[0]
    marks = paper_instants(res.log.error_px)
    row = {
        "mission_status": mission.status, "recoveries": mission.recoveries, "mission_time_s": t_mission,
        "view_tilt_deg": view.tilt_deg, "view_yaw_deg": view.yaw_deg, "view_azimuth_deg": view.azimuth_deg,
        "view_extra_height_m": view.extra_height, "view_cost": view.view_cost,
        "servo_status": res.status, "servo_iterations": res.iterations,
        "mission_servo_iterations": int(servo_stages[0].info.get("iterations", -1)) if servo_stages else -1,
        "initial_error_px": s["initial_error_px"], "final_error_px": res.final_error_px,
        "overshoot_px": s["overshoot_px"], "pose_error_mm": 1e3 * res.pose_error[0],
        "pose_error_deg": res.pose_error[1], "depth": s["depth"], "reference": s["reference"],
        "reference_error_px": s["reference_error_px"], "depth_error_max_pct": 100 * (s["depth_error_max_rel"] or 0),
        "instants": " ".join(f"{chr(97 + k)}={it}" for k, it in enumerate(marks)),
    }
    lg = res.log
    per_it = []
    for k in range(len(lg.error_px)):
        instant = next((chr(97 + j) for j, it in enumerate(marks) if it == k), "")
        r: dict[str, Any] = {"iteration": k, "instant": instant, "error_px": lg.error_px[k]}
        for i in range(4):
            r[f"u{i + 1}"], r[f"v{i + 1}"] = (float(x) for x in lg.corners_px[k][i])
        for i in range(4):
            r[f"Z{i + 1}_est"], r[f"Z{i + 1}_true"] = float(lg.depth_est[k][i]), float(lg.depth_true[k][i])
        vv = lg.v_cam[k] if k < len(lg.v_cam) else np.zeros(6)
        for j, name in enumerate(("vx", "vy", "vz", "wx", "wy", "wz")):
            r[name] = float(vv[j])
        per_it.append(r)
    return row, res, per_it


# ----------------------------------------------------------------------------------------------------------------
# output
# ----------------------------------------------------------------------------------------------------------------


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _plots(out: Path, visp: dict[str, Any], rolls: list[dict[str, Any]], rand: list[dict[str, Any]],
           timing: list[dict[str, Any]]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for name, res in visp.items():
        ax.semilogy(np.asarray(res.log.sum_sq), label=f"{name}: {res.iterations}")
    ax.axhline(1e-4, color="k", lw=0.6, ls="--")
    ax.set_xlabel("iteration")
    ax.set_ylabel("Σ e² (normalised)")
    ax.set_title(f"(a) ViSP tutorial case (ViSP: {VISP_CONSTANT} / {VISP_ADAPTIVE})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    paths.append(out / "ibvs_visp.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for inter, mk in (("current", "o-"), ("desired", "s-"), ("mean", "^-")):
        rs = [r for r in rolls if r["interaction"] == inter]
        ax.plot([r["roll_deg"] for r in rs], [r["retreat_m"] for r in rs], mk, label=inter)
        for r in rs:
            if r["status"] != "CONVERGED":
                ax.plot(r["roll_deg"], r["retreat_m"], "rx", ms=12, mew=2)
    ax.set_xlabel("roll about the optical axis (deg)")
    ax.set_ylabel("camera retreat (m)")
    ax.set_yscale("symlog", linthresh=0.01)
    ax.set_title("(b) optical-axis rolls (red x: not converged)")
    ax.legend()
    fig.tight_layout()
    paths.append(out / "ibvs_rolls.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    if rand:
        modes = list(dict.fromkeys(r["mode"] for r in rand))
        fig, axes = plt.subplots(1, 4, figsize=(15, 3.8))
        for key, ax, label in (("iterations", axes[0], "iterations (30 Hz)"),
                               ("pose_error_mm", axes[1], "final camera position error (mm)"),
                               ("depth_error_max_pct", axes[2], "max depth error over the run (%)"),
                               ("overshoot_px", axes[3], "overshoot (px)")):
            data = [[r[key] for r in rand if r["mode"] == m] for m in modes]
            ax.boxplot(data, showfliers=True)
            ax.set_xticks(range(1, len(modes) + 1), [m.replace(", ", ",\n") for m in modes], fontsize=7)
            ax.set_title(label, fontsize=9)
        n_starts = len({r["start"] for r in rand})
        fig.suptitle(f"(c) depth and reference modes on the HP20D, {n_starts} random starts")
        fig.tight_layout()
        paths.append(out / "ibvs_random.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.barh([r["stage"] for r in timing], [r["mean_ms"] for r in timing])
    ax.axvline(1e3 / 30, color="r", ls="--", lw=0.8, label="33 ms (30 Hz)")
    ax.set_xlabel("ms per frame (mean)")
    ax.set_title("(d) perception and control cost")
    ax.legend()
    fig.tight_layout()
    paths.append(out / "ibvs_perception.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def summary_table(visp: list[dict[str, Any]], modes: dict[str, dict[str, Any]]) -> str:
    """The document's table: ViSP's tutorial counts, then the random HP20D starts per depth / reference mode."""
    lines = ["| case | iterations (ViSP's) | status |", "|---|---:|---|"]
    lines += [f"| ViSP 4 points, {r['case']} | {r['iterations']} ({r['visp_iterations']}) | {r['status']} |"
              for r in visp]
    names = list(modes)
    if names:
        lines += ["", "| HP20D random starts | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
        for key, label in (("runs", "runs"), ("converged_rate", "converged"), ("success_rate", "success"),
                           ("iterations_median", "median iterations"),
                           ("final_error_px_median", "median final error (px)"),
                           ("overshoot_px_median", "median overshoot (px)"),
                           ("depth_error_max_pct", "worst depth error (%)"),
                           ("pose_error_mm_max", "worst pose error (mm)")):
            lines.append(f"| {label} | " + " | ".join(_fmt(modes[m].get(key)) for m in names) + " |")
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def _md_table(rows: list[dict[str, Any]], cols: list[str], fmt: dict[str, str] | None = None) -> str:
    fmt = fmt or {}
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c)
            cells.append(format(v, fmt[c]) if c in fmt and isinstance(v, int | float) and v is not None else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _summary_random(rand: list[dict[str, Any]], mode: str) -> dict[str, Any]:
    rs = [r for r in rand if r["mode"] == mode]
    if not rs:
        return {}
    conv = [r for r in rs if r["status"] == "CONVERGED"]
    return {
        "runs": len(rs),
        "success_rate": sum(r["success"] for r in rs) / len(rs),
        "converged_rate": len(conv) / len(rs),
        "iterations_median": float(np.median([r["iterations"] for r in conv])) if conv else None,
        "iterations_p95": float(np.percentile([r["iterations"] for r in conv], 95)) if conv else None,
        "final_error_px_median": float(np.median([r["final_error_px"] for r in conv])) if conv else None,
        "pose_error_mm_max": float(max(r["pose_error_mm"] for r in conv)) if conv else None,
        "pose_error_deg_max": float(max(r["pose_error_deg"] for r in conv)) if conv else None,
        "final_truth_error_px_max": float(max(r["final_truth_error_px"] for r in conv)) if conv else None,
        "final_exact_error_px_max": float(max(r["final_exact_error_px"] for r in conv)) if conv else None,
        "reference_error_px_max": float(max(r["reference_error_px"] for r in rs)),
        "depth_error_max_pct": float(max(r["depth_error_max_pct"] for r in rs)),
        "depth_error_max_pct_median": float(np.median([r["depth_error_max_pct"] for r in rs])),
        "overshoot_px_max": float(max(r["overshoot_px"] for r in rs)),
        "overshoot_px_median": float(np.median([r["overshoot_px"] for r in rs])),
        "visibility_losses": int(sum(r["status"] == "TARGET_LOST" for r in rs)),
        "lost_frames_total": int(sum(r["lost_frames"] for r in rs)),
        "statuses": {s: sum(r["status"] == s for r in rs) for s in sorted({r["status"] for r in rs})},
    }


def run(args: argparse.Namespace) -> int:
    """Run (a)-(e), write CSV + PNG + ``ibvs.md`` under ``args.out``, print a JSON summary."""
    from rich.progress import Progress

    from servoplan.vision.plots import plot_paper_figures

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n = args.starts if args.starts is not None else (10 if args.quick else 200)
    rolls_angles = (30, 90, 179, 180) if args.quick else (30, 60, 90, 120, 150, 170, 179, 180)
    frames = 20 if args.quick else 60
    t_all = time.perf_counter()
    with Progress(transient=True, console=None) as progress:
        progress.console.file = sys.stderr
        task = progress.add_task("ibvs", total=5 + 3 * len(rolls_angles) + len(MODES) * n + frames + 2)

        def tick() -> None:
            progress.advance(task)

        visp, visp_results = bench_visp(tick)
        rolls = bench_rolls(tick, rolls_angles)
        t_rand = time.perf_counter()
        journal = out / "ibvs_random.jsonl"
        if not args.resume and journal.exists():
            journal.unlink()
        rand = bench_random(n, args.seed, tick, jobs=max(1, int(args.jobs)), journal=journal,
                            budget_s=args.budget) if n > 0 else []
        t_rand = time.perf_counter() - t_rand
        timing = bench_timing(frames, tick)
        mission_row, mission_res, mission_its = bench_mission(tick)
    _write_csv(out / "ibvs_visp.csv", visp)
    _write_csv(out / "ibvs_rolls.csv", rolls)
    _write_csv(out / "ibvs_random.csv", rand)
    _write_csv(out / "ibvs_perception.csv", timing)
    _write_csv(out / "ibvs_mission.csv", [mission_row])
    _write_csv(out / "ibvs_mission_servo.csv", mission_its)
    pngs = _plots(out, visp_results, rolls, rand, timing)
    pngs.append(plot_paper_figures(
        mission_res, out / "ibvs_mission_figs13_15.png",
        title=f"The paper's mission, servo phase: {mission_row['servo_iterations']} iterations, depth "
              f"{mission_row['depth']}, reference {mission_row['reference']}, initial error "
              f"{mission_row['initial_error_px']:.0f} px"))
    summaries = {m[0]: _summary_random(rand, m[0]) for m in MODES}
    base = summaries[MODES[0][0]]
    for sm in summaries.values():  # iterations against the homography mode, same starts, same run
        if sm.get("iterations_median") and base.get("iterations_median"):
            sm["iterations_ratio_to_homography"] = sm["iterations_median"] / base["iterations_median"]
    tmap = {r["stage"]: r for r in timing}
    summary = {
        "bench": "ibvs",
        "quick": bool(args.quick),
        "visp": {r["case"]: {"iterations": r["iterations"], "visp": r["visp_iterations"], "ratio": r["ratio"]}
                 for r in visp},
        "rolls": {f"{r['roll_deg']}/{r['interaction']}": r["status"] for r in rolls},
        "random_modes": summaries,
        "random_s": t_rand,
        "mission": mission_row,
        "timing_ms": {k: v["mean_ms"] for k, v in tmap.items()},
        "timing_cpu_ms": {k: v["cpu_mean_ms"] for k, v in tmap.items()},
        "time_s": time.perf_counter() - t_all,
        "files": [str(p) for p in pngs],
    }
    names = [m[0] for m in MODES]
    md = [
        "# IBVS benchmark (`servoplan bench ibvs" + (" --quick" if args.quick else "") + "`)",
        "",
        "## (a) ViSP tutorial-ibvs-4pts, free-flying camera (true depth, L current, dt 0.04 s, Σe² < 1e-4)",
        "",
        "Baseline: ViSP's published counts. Iterations = velocity commands applied before the stop rule held.",
        "",
        _md_table(visp, ["case", "status", "iterations", "visp_iterations", "ratio", "overshoot_px"],
                  {"ratio": ".3f", "overshoot_px": ".2f"}),
        "",
        "## (b) pure rolls about the optical axis (true features and depth, λ = 0.5)",
        "",
        _md_table(rolls, ["roll_deg", "interaction", "status", "iterations", "retreat_m"], {"retreat_m": ".3f"}),
        "",
        "L current retreats (Chaumette's conundrum: at 180° the command is a pure backward translation, stopped",
        "here at 10x the desired depth); L desired moves forward until the corners leave the image; L mean turns",
        "about the optical axis and converges up to 179°. At exactly 180° L mean is singular for a square (its",
        "v_z and ω_z columns vanish, the command is zero up to round-off), and the round-off grows into a",
        "divergence: the 180° row is the one configuration no choice of L handles.",
        "",
        f"## (c) depth and reference modes: HP20D, paper workspace, {len({r['start'] for r in rand})} of {n} "
        f"seeded random starts (seed {args.seed})",
        "",
        "Every mode runs on the same starts with the same image-noise seed per start. Features: rendered 640x480",
        "images with noise σ = 2, SIFT + LK tracking (SIFT re-detection every 15 frames or on degradation); L mean,",
        "adaptive gain (4, 0.4, 30), 30 Hz, one frame of latency, kinematic HP20D with velocity/acceleration limits.",
        "Depth: `homography` Z = Z*·(Ĝm*)₃; `decomposition` the Malis-Vargas solutions, visibility filter, the one",
        "consistent with the running normal estimate, depth of each corner from the plane (n, d) scaled by Z*.",
        "Reference: `truth` (projected exactly) or `image` (measured in the rendered reference image by the same",
        "detector, Z* from the top face's pose). Baseline: ground-truth corners and depth. Converged = the measured",
        "mean corner error < 0.5 px; success = converged with the true corner error < 1 px and the camera within",
        "2 mm / 0.2° of the reference view. Overshoot: the largest excursion of a corner coordinate past its desired",
        "value (true corners, px). `final_exact_error_px_max`: the true corners against the exactly projected",
        "reference (the cost of measuring the reference in an image).",
        "",
        "| metric | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for key in ("runs", "converged_rate", "success_rate", "iterations_median", "iterations_p95",
                "iterations_ratio_to_homography", "final_error_px_median", "overshoot_px_median", "overshoot_px_max",
                "depth_error_max_pct_median", "depth_error_max_pct", "pose_error_mm_max", "pose_error_deg_max",
                "final_truth_error_px_max", "final_exact_error_px_max", "reference_error_px_max",
                "visibility_losses", "lost_frames_total", "statuses"):
        md.append(f"| {key} | " + " | ".join(_fmt(summaries[m].get(key)) for m in names) + " |")
    md += [
        "",
        (f"Wall time of (c): {t_rand:.0f} s in {max(1, int(args.jobs))} process(es)." if not args.resume else
         "(c) resumed from `ibvs_random.jsonl` (runs from earlier invocations with the same seed, kept)."),
        "",
        "## (d) cost per frame (this machine, shared cores)",
        "",
        "One OpenCV thread. Wall-clock times on a machine shared with other jobs; `cpu_mean_ms` is the CPU time",
        "of the measuring thread (what one idle core would take).",
        "",
        _md_table(timing, ["stage", "frames", "mean_ms", "median_ms", "p95_ms", "cpu_mean_ms", "rate_hz",
                           "cpu_rate_hz", "ratio_to_sift"],
                  {"mean_ms": ".2f", "median_ms": ".2f", "p95_ms": ".2f", "cpu_mean_ms": ".2f", "rate_hz": ".1f",
                   "cpu_rate_hz": ".1f", "ratio_to_sift": ".3f"}),
        "",
        "## (e) the paper's mission (`servoplan mission examples/mission_paper.json`), Figs. 13-15",
        "",
        "Plan (Lazy PRM) to a view pose at least 0.5 (m + rad) from the reference view (tilted, offset, rolled),",
        "execute, then servo with SIFT features, depth from the decomposition and the reference measured in its",
        "image. The servo phase is rerun from the mission's view configuration with the same request to keep its",
        "log (`servo_iterations` = `mission_servo_iterations`: the same run). Instants: a the start, b-e the first",
        "iterations where the error falls below 1/2, 1/5, 1/20 and 1/100 of its initial value, f the end",
        "(`ibvs_mission_servo.csv` has every iteration, `ibvs_mission_figs13_15.png` the figures).",
        "",
        _md_table([mission_row], ["mission_status", "view_tilt_deg", "view_yaw_deg", "view_cost", "servo_status",
                                  "servo_iterations", "mission_servo_iterations", "initial_error_px",
                                  "final_error_px", "overshoot_px", "pose_error_mm", "pose_error_deg",
                                  "depth_error_max_pct", "reference_error_px", "instants"],
                  {"view_cost": ".2f", "initial_error_px": ".1f", "final_error_px": ".2f", "overshoot_px": ".2f",
                   "pose_error_mm": ".2f", "pose_error_deg": ".3f", "depth_error_max_pct": ".2f",
                   "reference_error_px": ".3f"}),
        "",
        "Figures: " + ", ".join(f"`{p.name}`" for p in pngs),
        "",
    ]
    write_report(out, "ibvs", "\n".join(md), summary=summary_table(visp, summaries))
    from servoplan.cli import emit_json

    emit_json(json.loads(json.dumps(summary, default=float)))
    return 0
