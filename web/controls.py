"""The viewer's control panel (viser GUI): folders Planner, Playback and Servo.

A status line and a progress bar on top. Planner: robot, scene and planner choice, time budget and seed,
joint sliders for start and goal, a transform gizmo (``/scene/goal_pose``) for a tool-pose goal, buttons
Plan / Execute / Servo / Mission / Stop. Playback: a time slider over the planned motion, Play (from the start),
play/pause and speed; after a plan the arm plays its timed trajectory (the plan asks for one at
``TRAJECTORY_RATE_HZ``) in real time, or the path's waypoints when there is none (point2d).
Servo: desired height, the live camera image and the feature-error plot. GUI elements live on the server,
so every open tab shows the same state; plan/servo/mission run in one background worker thread (a second
click while busy is refused), so the viewer never blocks.
"""

from __future__ import annotations

import importlib.util
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from servoplan.contract.errors import ServoplanError
from servoplan.robot.scene import Pose, paper_workspace
from servoplan.web.robot_view import wxyz_from_matrix

if TYPE_CHECKING:
    from servoplan.web.viewer import ServoplanViewer

log = logging.getLogger(__name__)

PLANNERS = ("lazyprm", "rrtconnect", "prm", "prmstar", "rrtstar", "bitstar")
#: ``default``: the robot's own cell (``paper_workspace`` for the HP20D, ``arm_cell`` for the UR5 and Panda)
SCENES = ("default", "paper_workspace", "arm_cell", "empty")
#: mission starts in ``arm_cell`` (the camera looks away from the target: the mission must plan to a view)
ARM_CELL_STARTS = {"ur5": [1.5, -1.6, 1.6, -1.6, -1.57, 0.0], "panda": [-1.2, -0.3, 0.0, -2.2, 0.0, 1.9, 0.8]}
#: the Plan button's first goal in ``arm_cell`` (collision-free, on the other side of the target box)
ARM_CELL_GOALS = {"ur5": [-1.5, -1.6, 1.6, -1.6, -1.57, 0.0], "panda": [0.3, -0.3, 0.0, -2.2, 0.0, 1.9, 0.8]}

#: the rate (Hz) of the timed trajectory the viewer's plans ask for (arms)
TRAJECTORY_RATE_HZ = 50.0
#: the playback loop's rate (Hz) for a path without a trajectory
PLAYBACK_RATE_HZ = 30.0
#: playback redraws at most this often (Hz; a trajectory's time still runs in real time between redraws)
MAX_REDRAW_HZ = 30.0

#: the reference view's height above the target's top face (m)
SERVO_HEIGHT = 0.4


def module_available(name: str) -> bool:
    """True if ``name`` (e.g. ``servoplan.vision.servo``) can be imported."""
    try:
        return importlib.util.find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def default_servo_request(viewer: ServoplanViewer, start: np.ndarray, height: float = SERVO_HEIGHT) -> dict[str, Any]:
    """The contract's servo file for the viewer's robot (and its camera mount) and scene, starting at ``start``."""
    return {
        **viewer.request_robot(),
        "scene": viewer.scene.to_json(),
        "start": [float(v) for v in start],
        "desired": {"height": float(height)},
        "interaction": "mean",
        "gain": {"adaptive": [4.0, 0.4, 30.0]},
        "camera": {"width": 640, "height": 480, "fx": 600, "fy": 600, "rate_hz": 30, "noise_sigma": 1.0},
        "features": "sift",
        "max_iterations": 600,
        "seed": 3,
    }


class MissionEvents:
    """Mission events for the viewer: planner events to the planning view, servo frames to the camera view,
    and each finished stage to the status line; after an ``execute`` stage the motion the simulation executed
    (the timed trajectory's samples, ``executed``) is played back in real time (the simulation runs it
    instantly); the planned waypoints stay drawn."""

    def __init__(self, controls: Controls, pause_at: int | None = None, pause_s: float = 30.0) -> None:
        self.controls = controls
        self.viewer = controls.viewer
        self.stages: list[dict[str, Any]] = []
        self._path: np.ndarray | None = None
        #: the last executed motion (times, samples, rate), from the mission's ``executed`` event
        self._executed: dict[str, Any] | None = None
        self._pause_at = pause_at
        self._pause_s = float(pause_s)
        #: set while the mission is held at ``pause_at`` (for screenshots)
        self.paused = threading.Event()

    def roadmap(self, vertices: np.ndarray, edges: np.ndarray, edge_state: np.ndarray) -> None:
        """Forward to the planning view."""
        self.viewer.planning.roadmap(vertices, edges, edge_state)

    def candidate(self, path: np.ndarray, valid: bool) -> None:
        """Forward to the planning view."""
        self.viewer.planning.candidate(path, valid)

    def seeds(self, points: np.ndarray, kind: str) -> None:
        """Forward to the planning view."""
        self.viewer.planning.seeds(points, kind)

    def solution(self, path: np.ndarray) -> None:
        """Remember the path (played after the execute stage) and draw it."""
        self._path = np.array(path, dtype=float)
        self.viewer.planning.solution(path)

    def executed(self, t: np.ndarray, q: np.ndarray, rate_hz: float) -> None:
        """Remember the motion the simulation executed (played after the execute stage)."""
        self._executed = {"t": np.asarray(t, dtype=float), "q": np.asarray(q, dtype=float), "rate_hz": float(rate_hz)}

    def servo_frame(self, iteration: int, error_px: float, T_world_cam: np.ndarray, q: np.ndarray | None,
                    image: np.ndarray | None, corners: np.ndarray | None) -> None:
        """Forward to the camera view; hold the mission ``pause_s`` seconds at servo iteration ``pause_at``."""
        self.viewer.camera.servo_frame(iteration, error_px, T_world_cam, q, image, corners)
        held = self._pause_at is not None and iteration == self._pause_at
        if iteration % 5 == 0 or held:
            err = "n/a" if not np.isfinite(error_px) else f"{error_px:.1f} px"
            self.controls.set_status(f"mission: {self._done()}; servo iteration {iteration}, error {err}"
                                     f"{' (held for a screenshot)' if held else ''}", animated=True)
        if held:
            self._pause_at = None
            self.viewer.camera.flush(5.0)
            self.paused.set()
            self.controls._stop_job.wait(self._pause_s)
            self.paused.clear()

    def _done(self) -> str:
        return ", ".join(f"{s.get('name')} {s.get('status')}" for s in self.stages) or "planning"

    def stage(self, stage: dict[str, Any]) -> None:
        """A mission stage ended: show it; replay an executed path."""
        self.stages.append(stage)
        name, status = stage.get("name", "?"), stage.get("status", "?")
        self.controls.set_status(f"mission: {self._done()}", min(95.0, 25.0 * len(self.stages)), animated=True)
        if name == "execute" and self._executed is not None and len(self._executed["t"]) >= 2:
            self.controls.load_trajectory(self._executed, self._path)
            self._executed = None
            self.controls.play_blocking(speed=float(self.controls.speed.value))
        if name in ("plan", "recover") and status not in ("SUCCESS", "CONVERGED"):
            self.viewer.planning.flush(2.0)
        if name in ("plan", "recover"):
            self.viewer.camera.reset()


class Controls:
    """The GUI of a ``ServoplanViewer`` (built by it when ``gui=True``); the status line and progress bar sit
    above the folders; ``collapse_planner`` starts with the Planner folder closed (the demo: room for the
    camera image and the error plot)."""

    def __init__(self, viewer: ServoplanViewer, collapse_planner: bool = False) -> None:
        self.viewer = viewer
        self._collapse_planner = collapse_planner
        self.gui = viewer.server.gui
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="viewer-job")
        self._job: Future | None = None
        self._stop_job = threading.Event()
        self._closed = threading.Event()
        self._start_sliders: list[viser.GuiInputHandle] = []
        self._goal_sliders: list[viser.GuiInputHandle] = []
        self._joint_folders: list[viser.GuiFolderHandle] = []
        self._gizmo: viser.TransformControlsHandle | None = None
        self.last_result: dict[str, Any] | None = None
        self.mission_events: MissionEvents | None = None
        self.trajectory: dict[str, Any] | None = None  # the loaded timed trajectory (the plan result's)
        self._play_rate = PLAYBACK_RATE_HZ
        self._build()
        self._player = threading.Thread(target=self._play_loop, name="viewer-playback", daemon=True)
        self._player.start()

    # --- layout ----------------------------------------------------------------------------------

    @property
    def stop_requested(self) -> bool:
        """Whether the Stop button (or a closing viewer) asked the running job to stop."""
        return self._stop_job.is_set()
    def _build(self) -> None:
        gui = self.gui
        gui.configure_theme(control_width="medium")
        self.status = gui.add_markdown("ready")
        self.progress = gui.add_progress_bar(0.0)
        self._planner_folder = gui.add_folder("Planner", expand_by_default=not self._collapse_planner)
        with self._planner_folder:
            from servoplan.web.viewer import VIEWER_ROBOTS

            names: tuple[str, ...] = VIEWER_ROBOTS
            if self.viewer.robot_name not in names:  # a URDF robot: listed under its name
                names = (self.viewer.robot_name, *names)
            self.robot = gui.add_dropdown("Robot", names, initial_value=self.viewer.robot_name)
            self.scene = gui.add_dropdown("Scene", SCENES, initial_value="default")
            self.planner = gui.add_dropdown("Planner", PLANNERS, initial_value="lazyprm")
            self.time_budget = gui.add_number("Time (s)", 5.0, min=0.1, max=120.0, step=0.1)
            self.seed = gui.add_number("Seed", 7, min=0, max=2**31 - 1, step=1)
            self.pose_goal = gui.add_checkbox("Pose goal (gizmo)", False)
            self.show_unchecked = gui.add_checkbox("Unchecked edges", True, hint="show the roadmap's unchecked edges")
            self._joint_anchor = gui.add_markdown("**Start / goal**")
            self.plan_button = gui.add_button("Plan", icon=viser.Icon.ROUTE)
            self.execute_button = gui.add_button("Execute", icon=viser.Icon.PLAYER_PLAY)
            self.servo_button = gui.add_button("Servo", icon=viser.Icon.CAMERA)
            self.mission_button = gui.add_button("Mission", icon=viser.Icon.ROCKET)
            self.stop_button = gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP, color="red")
        with gui.add_folder("Playback"):
            self.time_slider = gui.add_slider("Time (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0)
            self.play_button = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY,
                                              hint="replay the planned motion from its start")
            self.playing = gui.add_checkbox("Playing", False)
            self.speed = gui.add_slider("Speed", min=0.1, max=4.0, step=0.1, initial_value=1.0)
        with gui.add_folder("Servo"):
            self.height = gui.add_number("Desired height (m)", SERVO_HEIGHT, min=0.15, max=1.5, step=0.05)
            self.viewer.camera.add_gui()
        self._build_joint_sliders()

        self.robot.on_update(lambda _e: self.submit("robot", self._change_robot))
        self.scene.on_update(lambda _e: self._change_scene())
        self.pose_goal.on_update(lambda _e: self._toggle_gizmo())
        self.show_unchecked.on_update(
            lambda _e: self.viewer.planning.set_layer_visible("unchecked", self.show_unchecked.value))
        self.plan_button.on_click(lambda _e: self.submit("plan", self.run_plan))
        self.execute_button.on_click(lambda _e: self.execute())
        self.play_button.on_click(lambda _e: self.execute())
        self.servo_button.on_click(lambda _e: self.submit("servo", self.run_servo))
        self.mission_button.on_click(lambda _e: self.submit("mission", self.run_mission))
        self.stop_button.on_click(lambda _e: self.request_stop())
        self.time_slider.on_update(lambda _e: self.viewer.show_time(self.time_slider.value))
        self.servo_button.disabled = not module_available("servoplan.vision.servo")

    def _build_joint_sliders(self) -> None:
        for f in self._joint_folders:
            f.remove()
        self._joint_folders, self._start_sliders, self._goal_sliders = [], [], []
        v = self.viewer
        if v.robot is not None:
            lo, hi, names = v.robot.lower, v.robot.upper, v.robot.joint_names
            start = np.clip(np.zeros(v.robot.nq), lo, hi)
            goal = np.clip(np.array([0.8, 0.4, -0.2, 0.0, 0.6, 0.0][: v.robot.nq] + [0.0] * (v.robot.nq - 6)), lo, hi)
            if v.robot_name in ARM_CELL_STARTS:  # the small arms start in arm_cell, where zero touches the target
                start, goal = np.asarray(ARM_CELL_STARTS[v.robot_name]), np.asarray(ARM_CELL_GOALS[v.robot_name])
        else:
            lo, hi, names = np.zeros(2), np.full(2, 10.0), ["x", "y"]
            start, goal = np.array([0.5, 0.5]), np.array([9.5, 9.5])
        with self._planner_folder:
            for label, init, store in (("Start", start, self._start_sliders), ("Goal", goal, self._goal_sliders)):
                order = self._joint_anchor.order + (0.01 if label == "Start" else 0.02)
                folder = self.gui.add_folder(label, expand_by_default=False, order=order)
                self._joint_folders.append(folder)
                with folder:
                    for i, name in enumerate(names):
                        s = self.gui.add_slider(name, min=float(lo[i]), max=float(hi[i]), step=0.01,
                                                initial_value=float(init[i]))
                        s.on_update(lambda _e, which=label: self._preview(which))
                        store.append(s)

    # --- state -----------------------------------------------------------------------------------
    @property
    def start(self) -> np.ndarray:
        """The start configuration of the sliders."""
        return np.array([s.value for s in self._start_sliders], dtype=float)

    @property
    def goal(self) -> np.ndarray:
        """The goal configuration of the sliders."""
        return np.array([s.value for s in self._goal_sliders], dtype=float)

    def set_start(self, q: np.ndarray) -> None:
        """Move the start sliders to ``q``."""
        for s, v in zip(self._start_sliders, q, strict=False):
            s.value = float(np.clip(v, s.min, s.max))

    def set_goal(self, q: np.ndarray) -> None:
        """Move the goal sliders to ``q``."""
        for s, v in zip(self._goal_sliders, q, strict=False):
            s.value = float(np.clip(v, s.min, s.max))

    def request_stop(self) -> None:
        """Ask the running job to stop (the planner and the servo poll it); same as the Stop button."""
        self._stop_job.set()

    def busy(self) -> bool:
        """True while a plan/servo/mission job runs."""
        return self._job is not None and not self._job.done()

    def set_status(self, text: str, progress: float | None = None, animated: bool = False) -> None:
        """Show a status line (markdown) and optionally the progress (0-100)."""
        self.status.content = text
        if progress is not None:
            self.progress.value = float(np.clip(progress, 0.0, 100.0))
        self.progress.animated = animated

    def path_loaded(self, duration: float) -> None:
        """A path of ``duration`` seconds was loaded: rescale the time slider."""
        self.time_slider.max = max(duration, 0.01)
        self.time_slider.value = 0.0

    def _preview(self, which: str) -> None:
        q = self.start if which == "Start" else self.goal
        if self.viewer.planar:
            self.viewer._show_planar_point(q)
        else:
            self.viewer.set_q(q)
            if which == "Goal" and self._gizmo is not None and not self.pose_goal.value:
                self._place_gizmo(q)

    def _place_gizmo(self, q: np.ndarray) -> None:
        if self._gizmo is None:
            return
        T = self.viewer.tool_pose(q)
        self._gizmo.wxyz = wxyz_from_matrix(T)
        self._gizmo.position = T[:3, 3]

    def _toggle_gizmo(self) -> None:
        if self.pose_goal.value and not self.viewer.planar:
            self._gizmo = self.viewer.server.scene.add_transform_controls("/scene/goal_pose", scale=0.25)
            self._place_gizmo(self.goal)
        elif self._gizmo is not None:
            self._gizmo.remove()
            self._gizmo = None

    def _change_scene(self) -> None:
        if self.viewer.planar:
            return
        from servoplan.robot.scene import Scene
        from servoplan.web.viewer import arm_cell, default_scene

        scenes = {"default": lambda: default_scene(self.viewer.robot), "paper_workspace": paper_workspace,
                  "arm_cell": arm_cell, "empty": Scene}
        self.viewer.set_scene(scenes[self.scene.value]())

    def _change_robot(self) -> None:
        if self.robot.value == self.viewer.robot_name:  # already shown (e.g. the URDF robot given at start)
            return
        self.set_status(f"loading {self.robot.value} ...", animated=True)
        self.viewer.set_robot(self.robot.value)
        self.scene.value = "default"
        self._build_joint_sliders()
        self.servo_button.disabled = self.viewer.planar or not module_available("servoplan.vision.servo")
        self.set_status(f"robot {self.robot.value}", 0.0)

    # --- jobs ------------------------------------------------------------------------------------
    def submit(self, name: str, fn: Callable[[], Any]) -> Future | None:
        """Run ``fn`` in the worker thread unless a job is running (then ``None``)."""
        if self.busy():
            self.set_status(f"busy: `{name}` refused (press Stop first)")
            return None
        self._stop_job.clear()

        def job() -> Any:
            try:
                return fn()
            except ServoplanError as exc:
                self.set_status(f"**{name} failed**: {exc}", 0.0)
                log.info("viewer %s failed: %s", name, exc)
            except Exception as exc:  # the worker must survive anything a job raises
                log.exception("viewer %s crashed", name)
                self.set_status(f"**{name} crashed**: {type(exc).__name__}: {exc}", 0.0)
            return None

        self._job = self._pool.submit(job)
        return self._job

    def plan_request(self) -> dict[str, Any]:
        """The contract's problem file for the current GUI state."""
        v = self.viewer
        data: dict[str, Any] = {
            **v.request_robot(),  # a mounted camera's body is planned around
            "scene": v.scene.to_json(),
            "start": [float(x) for x in self.start],
            "planner": self.planner.value,
            "allowed_planning_time": float(self.time_budget.value),
            "seed": int(self.seed.value),
        }
        if v.planar:
            data["bounds"] = [[0.0, 10.0], [0.0, 10.0]]
        else:
            data["trajectory"] = {"rate_hz": TRAJECTORY_RATE_HZ}
        if self.pose_goal.value and self._gizmo is not None and v.robot is not None:
            T = np.eye(4)
            T[:3, :3] = viser.transforms.SO3(np.asarray(self._gizmo.wxyz)).as_matrix()
            T[:3, 3] = self._gizmo.position
            pose = Pose.from_matrix(T)
            data["goal_pose"] = {"link": v.robot.tool_frame, "xyz": pose.xyz, "rpy": pose.rpy}
        else:
            data["goal"] = [float(x) for x in self.goal]
        return data

    def run_plan(self, data: dict[str, Any] | None = None) -> dict[str, Any]:
        """Plan (in the calling thread) with the roadmap streaming into the view; returns the result JSON."""
        from servoplan.planners.api import plan
        from servoplan.planners.problem import PlanRequest

        data = data if data is not None else self.plan_request()
        self.set_status(f"planning with `{data['planner']}` ...", 10.0, animated=True)
        self.viewer.planning.clear()
        request = PlanRequest.from_json(data)
        t0 = time.perf_counter()
        result = plan(request, events=self.viewer.planning, should_stop=self._stop_job.is_set)
        out = result.to_json()
        self.last_result = out
        stats = out.get("stats", {})
        if out["status"] == "SUCCESS" and out.get("path"):
            if out.get("trajectory"):
                duration = self.load_trajectory(out["trajectory"], out["path"])
            else:
                self.trajectory = None
                self._play_rate = PLAYBACK_RATE_HZ
                duration = self.viewer.set_path(out["path"])
            kind = "trajectory" if self.trajectory is not None else "path"
            self.set_status(
                f"**{out['status']}** in {time.perf_counter() - t0:.2f} s, {stats.get('path_nodes', '?')} nodes, "
                f"{stats.get('collision_checks', '?')} checks; {kind} {duration:.1f} s", 100.0)
            self.execute()  # the arm plays the planned motion
        else:
            self.set_status(f"**{out['status']}** {out.get('message', '')}", 0.0)
        return out

    def load_trajectory(self, trajectory: dict[str, Any], path: Any = None) -> float:
        """Load a plan result's timed trajectory for playback (its samples at their times; the time slider and
        Play follow it in real time); ``path`` (the waypoints) is drawn. Returns its duration (s)."""
        t = np.asarray(trajectory["t"], dtype=float)
        Q = np.atleast_2d(np.asarray(trajectory["q"], dtype=float))
        if t.ndim != 1 or t.size == 0 or Q.shape[0] != t.size:
            raise ServoplanError("a trajectory needs as many samples q as times t", field="trajectory")
        v = self.viewer
        v.path, v.times = Q, t
        if path is not None:
            v.planning.solution(np.asarray(path, dtype=float))
        self.trajectory = trajectory
        self._play_rate = float(min(max(float(trajectory.get("rate_hz", PLAYBACK_RATE_HZ)), 1.0), MAX_REDRAW_HZ))
        self.path_loaded(float(t[-1]))
        return float(t[-1])

    def execute(self) -> None:
        """Play the loaded motion (timed trajectory or path) from its start."""
        if self.viewer.path is None:
            self.set_status("nothing to execute: plan first")
            return
        self.time_slider.value = 0.0
        self.playing.value = True

    def play_blocking(self, speed: float = 1.0, rate_hz: float = 30.0) -> None:
        """Play the loaded path to its end in the calling thread (used by the mission)."""
        if self.viewer.times is None:
            return
        end = float(self.viewer.times[-1])
        t, last = 0.0, time.monotonic()
        while t < end and not self._stop_job.is_set() and not self._closed.is_set():
            time.sleep(1.0 / rate_hz)
            now = time.monotonic()
            t = min(end, t + (now - last) * speed)
            last = now
            self.time_slider.value = round(t, 2)
            self.set_status(f"executing: {t:.1f} / {end:.1f} s", 100.0 * t / max(end, 1e-9))
        self.viewer.show_time(end)

    def _play_loop(self) -> None:
        last = time.monotonic()
        while not self._closed.wait(1.0 / self._play_rate):
            now = time.monotonic()
            if self.playing.value and self.viewer.times is not None:
                t = self.time_slider.value + (now - last) * self.speed.value
                end = float(self.viewer.times[-1])
                if t >= end:
                    t = end
                    self.playing.value = False
                self.time_slider.value = round(t, 2)
            last = now

    def run_servo(self, start: np.ndarray | None = None,
                  overrides: dict[str, Any] | None = None) -> dict[str, Any] | None:
        """IBVS from ``start`` (default: the shown configuration), frames streaming into the Servo folder;
        ``overrides`` replace keys of ``default_servo_request`` (e.g. ``features``, ``max_iterations``)."""
        if not module_available("servoplan.vision.servo"):
            self.set_status("servo is not available yet (servoplan.vision.servo missing)")
            return None
        from servoplan.vision.servo import ServoRequest, build_loop

        v = self.viewer
        q0 = v.q if start is None else np.asarray(start, dtype=float)
        if q0 is None:
            self.set_status("servo needs an arm with a camera")
            return None
        self.set_status("servoing ...", 0.0, animated=True)
        v.camera.reset()
        request = ServoRequest.from_json({**default_servo_request(v, q0, float(self.height.value)),
                                          **(overrides or {})})
        loop = build_loop(request)
        v.camera.set_desired(loop.desired_px)
        result = loop.run(events=v.camera, should_stop=self._stop_job.is_set)
        out = result.to_json()
        v.camera.flush(5.0)
        if out.get("final"):
            v.set_q(out["final"])
        fe = out.get("final_error_px")
        self.set_status(f"servo **{out['status']}**: {out.get('iterations', '?')} iterations, final error "
                        f"{'n/a' if fe is None else f'{fe:.2f} px'}", 100.0)
        self.last_result = out
        return out

    def mission_request(self) -> dict[str, Any]:
        """The default mission (``servoplan.mission.default_mission``) with the GUI's planner and budget, for
        the shown robot and scene: the HP20D in its default cell and the UR5 or Panda in ``arm_cell`` start
        from the mission's own start, any other robot or scene from the start sliders."""
        from servoplan.mission import default_mission

        data = default_mission()
        v = self.viewer
        data["planner"] = self.planner.value
        data["allowed_planning_time"] = float(self.time_budget.value)
        data["seed"] = int(self.seed.value)
        data["desired"] = {"height": float(self.height.value)}
        default_cell = self.scene.value == "default"
        if v.robot_name == "hp20d" and (default_cell or self.scene.value == "paper_workspace"):
            return data
        data.update(v.request_robot())
        data["scene"] = v.scene.to_json()
        if v.robot_name in ARM_CELL_STARTS and (default_cell or self.scene.value == "arm_cell"):
            data["start"] = list(ARM_CELL_STARTS[v.robot_name])
            # the UR5's wrist_2_link / ee_link pair is 2 cm apart at every configuration: below the default
            # 3 cm room for the servo
            data["view"] = {"min_clearance": 0.01}
        else:
            data["start"] = [float(x) for x in self.start]
        return data

    def run_mission(self, data: dict[str, Any] | None = None, pause_at: int | None = None,
                    pause_s: float = 30.0) -> dict[str, Any] | None:
        """The whole mission (plan -> execute -> servo -> recover) with everything streaming into the viewer;
        ``pause_at`` holds it ``pause_s`` seconds at that servo iteration (a reproducible mid-mission view)."""
        v = self.viewer
        if v.planar:
            return self.run_plan()
        if not module_available("servoplan.mission"):
            self.set_status("mission is not available yet (servoplan.mission missing)")
            return None
        from servoplan.mission import run_mission

        data = data if data is not None else self.mission_request()
        self.set_start(np.asarray(data["start"], dtype=float))
        v.set_q(np.asarray(data["start"], dtype=float))
        v.planning.clear()
        v.camera.reset()
        if v.scene.target is not None:
            self._set_desired_for(data)
        self.set_status("mission: planning to a view of the target ...", 5.0, animated=True)
        events = MissionEvents(self, pause_at=pause_at, pause_s=pause_s)
        self.mission_events = events
        result = run_mission(data, events=events, should_stop=self._stop_job.is_set)
        out = result.to_json()
        v.camera.flush(5.0)
        if out.get("final"):
            v.set_q(out["final"])
        fe = out.get("final_error_px")
        self.set_status(f"mission **{out['status']}**: {len(out.get('stages', []))} stages, "
                        f"{out.get('recoveries', 0)} recoveries, {out.get('iterations', 0)} servo iterations, "
                        f"final error {'n/a' if fe is None else f'{fe:.2f} px'}", 100.0)
        self.last_result = out
        return out

    def _set_desired_for(self, data: dict[str, Any]) -> None:
        """Reference corners of the mission's desired view (ground truth there), for the camera overlay."""
        if not module_available("servoplan.vision.servo"):
            return
        from servoplan.vision.camera import SoftwareCamera
        from servoplan.vision.servo import ServoRequest

        try:
            fields = {k: data[k] for k in ("robot", "camera_mount", "scene", "start", "desired", "camera") if k in data}
            req = ServoRequest.from_json(fields)
            px, _z, _visible, _T = SoftwareCamera(req.intrinsics, req.scene).ground_truth(req.T_world_desired)
            self.viewer.camera.set_desired(px)
        except ServoplanError as exc:  # the reference is only drawn; the mission reports real errors
            log.info("no reference corners for the overlay: %s", exc)

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the running job (``False`` on timeout)."""
        job = self._job
        if job is None:
            return True
        try:
            job.result(timeout=timeout)
        except TimeoutError:
            return False
        return True

    def close(self) -> None:
        """Stop the running job (cooperatively) and the playback thread."""
        self._stop_job.set()
        self._closed.set()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._player.join(timeout=2.0)
