"""The viewer end to end: real viser server on loopback, real headless Chromium (SwiftShader WebGL)."""

from __future__ import annotations

import io
import socket
import time
import urllib.request
from collections.abc import Iterator

import numpy as np
import pytest
from PIL import Image

from servoplan.planners.events import IN_COLLISION, UNCHECKED, VALID
from servoplan.web.camera_view import draw_features
from servoplan.web.planning_view import PlanningView, PlanningViewOptions, densify
from servoplan.web.viewer import ServoplanViewer, start_viewer

CHROMIUM = "/usr/lib/chromium/chromium"
FLAGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"]
VIEWPORT = {"width": 800, "height": 600}


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --- pure helpers -------------------------------------------------------------------------------


def test_densify_keeps_endpoints_and_counts() -> None:
    path = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 2.0]])
    dense = densify(path, 4)
    assert dense.shape == (9, 2)
    np.testing.assert_allclose(dense[0], path[0])
    np.testing.assert_allclose(dense[4], path[1])
    np.testing.assert_allclose(dense[-1], path[-1])


def test_options_reject_bad_fields() -> None:
    from servoplan.contract.errors import InvalidRequest

    with pytest.raises(InvalidRequest) as exc:
        PlanningViewOptions(max_rate_hz=0)
    assert exc.value.field == "max_rate_hz"
    PlanningViewOptions()  # every default lies in its own range


def test_draw_features_marks_corners() -> None:
    img = np.zeros((120, 160, 3), np.uint8)
    out = draw_features(img, np.array([[20, 20], [140, 20], [140, 100], [20, 100]]),
                        np.array([[40, 40], [120, 40], [120, 80], [40, 80]]))
    assert out.shape == img.shape and img.max() == 0  # input not modified
    assert out[20, 80, 1] > 150 and out[20, 80, 0] < 100  # green detected edge
    assert out[40, 80, 0] > 150 and out[40, 80, 1] < 100  # red desired edge


# --- server life cycle --------------------------------------------------------------------------


def test_start_connect_stop_frees_port() -> None:
    port = _free_port()
    viewer = start_viewer(port=port, gui=False, environment_map=False)
    try:
        assert viewer.port == port and viewer.host == "127.0.0.1"
        assert viewer.url == f"http://127.0.0.1:{port}"
        assert not _port_free(port)
        with urllib.request.urlopen(viewer.url, timeout=10) as resp:
            assert resp.status == 200 and b"<html" in resp.read(2000).lower()
    finally:
        viewer.stop()
    deadline = time.monotonic() + 5
    while not _port_free(port) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _port_free(port)


def _roadmap(rng: np.random.Generator, viewer: ServoplanViewer, n: int, k: int = 5):
    robot = viewer.robot
    assert robot is not None
    V = robot.random_configurations(rng, n)
    idx = rng.integers(0, n, size=(n * k, 2))
    E = idx[idx[:, 0] != idx[:, 1]]
    S = rng.choice([UNCHECKED, VALID, IN_COLLISION], size=len(E), p=[0.8, 0.15, 0.05]).astype(np.int8)
    return V, E, S


def test_a_3000_node_roadmap_streams_and_a_grown_one_is_drawn_again() -> None:
    viewer = start_viewer(port=0, gui=False, environment_map=False)
    try:
        V, E, S = _roadmap(np.random.default_rng(1), viewer, 3000)
        viewer.planning.roadmap(V, E, S)
        assert viewer.planning.flush(timeout=10.0)
        assert viewer.planning.last_draw["vertices"] == 3000
        assert viewer.planning.last_draw["edges"] == len(E)
        # a grown roadmap only costs the new vertices' FK
        V2 = np.vstack([V, viewer.robot.random_configurations(np.random.default_rng(2), 50)])
        viewer.planning.roadmap(V2, E, S)
        assert viewer.planning.flush(timeout=10.0)
        assert viewer.planning.last_draw["vertices"] == 3050
    finally:
        viewer.stop()


def test_decimation_keeps_checked_edges() -> None:
    viewer = start_viewer(port=0, gui=False, environment_map=False)
    try:
        pv = PlanningView(viewer.server, None, PlanningViewOptions(max_segments=100))
        S = np.array([UNCHECKED] * 500 + [VALID] * 30 + [IN_COLLISION] * 10, dtype=np.int8)
        keep = pv.edges_to_draw(S)
        assert len(keep) == 100
        assert set(np.nonzero(S != UNCHECKED)[0]) <= set(keep.tolist())
        pv.close()
    finally:
        viewer.stop()


# --- real browser -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    sync_api = pytest.importorskip("playwright.sync_api")
    import os

    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} missing (apt-get install chromium; tools/test.sh installs it as root)")
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        yield b
        b.close()


def canvas_rgb(page) -> np.ndarray:
    """Pixels of the three.js canvas only (every HTML overlay hidden for the screenshot)."""
    page.evaluate("""() => { const s = document.createElement('style'); s.id = 'hide-html';
      s.textContent = 'body * {visibility:hidden !important} canvas {visibility:visible !important}';
      document.head.appendChild(s); }""")
    try:
        png = page.locator("canvas[data-engine]").first.screenshot()
    finally:
        page.evaluate("() => document.getElementById('hide-html').remove()")
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def project(viewer: ServoplanViewer, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Pixel (u, v) of world points seen by the viewer's default camera (75 deg vertical fov)."""
    eye = np.asarray(viewer.camera_position, float)
    fwd = np.asarray(viewer.look_at, float) - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    w, h = size
    f = (h / 2) / np.tan(np.deg2rad(75.0) / 2)
    d = np.atleast_2d(points) - eye
    z = d @ fwd
    return np.column_stack([w / 2 + f * (d @ right) / z, h / 2 - f * (d @ up) / z])


def _window(img: np.ndarray, uv: np.ndarray, r: int) -> np.ndarray:
    u, v = (int(round(x)) for x in uv)
    return img[max(v - r, 0): v + r, max(u - r, 0): u + r]


def _blue(img: np.ndarray) -> np.ndarray:  # HP20D blue (31, 77, 184) under any lighting
    return (img[..., 2] - img[..., 0] > 60) & (img[..., 2] > 90)


def _red(img: np.ndarray) -> np.ndarray:  # the target box's body
    return (img[..., 0] - img[..., 1] > 70) & (img[..., 0] - img[..., 2] > 70)


def _poll(page, cond, timeout: float = 45.0) -> np.ndarray:
    deadline = time.monotonic() + timeout
    img = canvas_rgb(page)
    while not cond(img) and time.monotonic() < deadline:
        time.sleep(0.3)
        img = canvas_rgb(page)
    return img


def test_page_shows_robot_and_target(browser) -> None:
    viewer = start_viewer(port=0, environment_map=False)
    page = browser.new_context(viewport=VIEWPORT).new_page()
    try:
        robot = viewer.robot
        assert robot is not None
        viewer.set_q(np.zeros(6))
        page.goto(viewer.url)
        page.wait_for_selector("canvas[data-engine]", timeout=30_000)
        img = _poll(page, lambda im: _blue(im).sum() > 800 and _red(im).sum() > 100)
        size = (img.shape[1], img.shape[0])
        assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50, "blank canvas"

        def forearm(q: np.ndarray) -> np.ndarray:  # centre of link_4_r's cylinder, world
            return (viewer.frame_pose(q, "link_4_r") @ np.array([0.415, 0.0, 0.0, 1.0]))[:3]

        q_a, q_b = np.zeros(6), np.array([-1.2, 0.0, 0.0, 0.0, 0.0, 0.0])
        box = np.asarray(viewer.scene.target.pose.xyz)
        uv_a, uv_b, uv_box = project(viewer, np.vstack([forearm(q_a), forearm(q_b), box]), size)
        # robot: HP20D blue where its forearm must be; target: red around the box centre
        assert np.linalg.norm(uv_a - uv_b) > 80  # the two forearm places are apart on screen
        assert _blue(_window(img, uv_a, 30)).sum() > 300, f"no robot blue near {uv_a}"
        assert _red(_window(img, uv_box, 40)).sum() > 30, f"no target red near {uv_box}"
        assert _blue(img[-60:, :120]).sum() == 0  # not everywhere: the floor's far corner is not blue
        # live joint state: turning joint 1 moves the forearm's blue from its old place to the new one
        before_a, before_b = _blue(_window(img, uv_a, 30)).sum(), _blue(_window(img, uv_b, 30)).sum()
        viewer.set_q(q_b)
        img2 = _poll(page, lambda im: _blue(_window(im, uv_a, 30)).sum() < 0.3 * before_a, timeout=20)
        assert _blue(_window(img2, uv_a, 30)).sum() < 0.3 * before_a
        assert _blue(_window(img2, uv_b, 30)).sum() > before_b + 200
    finally:
        page.context.close()
        viewer.stop()


def _amber(img: np.ndarray) -> np.ndarray:
    """Unchecked roadmap edges: EDGE_COLORS[UNCHECKED] (245, 170, 20) renders as about (228, 212, 118)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > 200) & (g > 180) & (b < 160) & (r - b > 70)


def _green(img: np.ndarray) -> np.ndarray:
    """Valid roadmap edges (EDGE_COLORS[VALID], green)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (g - r > 40) & (g - b > 30)


def test_roadmap_events_appear_in_page(browser) -> None:
    viewer = start_viewer(port=0, environment_map=False, gui=False)
    page = browser.new_context(viewport=VIEWPORT).new_page()
    try:
        page.goto(viewer.url)
        page.wait_for_selector("canvas[data-engine]", timeout=30_000)
        img0 = _poll(page, lambda im: _blue(im).sum() > 800)
        assert _amber(img0).sum() < 50
        V, E, S = _roadmap(np.random.default_rng(3), viewer, 1500)  # 7 500 edges, decimated to 3 000
        S[:] = UNCHECKED
        viewer.planning.roadmap(V, E, S)
        assert viewer.planning.flush(5.0)
        img = _poll(page, lambda im: _amber(im).sum() > 1500, timeout=30)
        assert _amber(img).sum() > 1500
        # decimated to max_segments for the browser; generous bound (software WebGL on a shared machine)
        assert viewer.planning.last_draw["segments"] == viewer.planning.options.max_segments
        viewer.planning.clear()
        assert viewer.planning.flush(5.0)
        img = _poll(page, lambda im: _amber(im).sum() < 50, timeout=20)
        assert _amber(img).sum() < 50
    finally:
        page.context.close()
        viewer.stop()


def test_plan_button_streams_roadmap(browser) -> None:
    viewer = start_viewer(port=0, environment_map=False)
    page = browser.new_context(viewport=VIEWPORT).new_page()
    try:
        page.goto(viewer.url)
        page.wait_for_selector("canvas[data-engine]", timeout=30_000)
        other = page.context.new_page()  # a second tab: the GUI state lives on the server, both see it
        other.goto(viewer.url)
        _poll(page, lambda im: _blue(im).sum() > 800)
        # a goal the straight motion does not reach (the default one is answered directly, without a roadmap)
        viewer.controls.set_goal(np.array([0.8, 0.9, -0.6, 0.0, 0.6, 0.0]))
        page.get_by_role("button", name="Plan").click()
        deadline = time.monotonic() + 30
        while viewer.controls.last_result is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert viewer.controls.wait(30)
        result = viewer.controls.last_result
        assert result is not None and result["status"] == "SUCCESS", result
        assert not result["stats"]["direct"]
        assert viewer.planning.flush(5.0) and viewer.planning.draw_count >= 1
        # the arm plays the timed trajectory in real time: its samples at their times, to the goal
        traj = result["trajectory"]
        c = viewer.controls
        assert traj["certified"] is True and c.trajectory is traj
        assert viewer.path is not None and len(viewer.path) == len(traj["q"]) and viewer.times[-1] == traj["duration"]
        assert c.time_slider.max == pytest.approx(traj["duration"])
        deadline = time.monotonic() + traj["duration"] + 20
        while c.playing.value and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not c.playing.value and c.time_slider.value == pytest.approx(traj["duration"], abs=0.01)
        np.testing.assert_allclose(viewer.q, result["path"][-1], atol=1e-6)

        def roadmap_px(im: np.ndarray) -> int:
            return int((_amber(im) | _green(im)).sum())

        img = _poll(page, lambda im: roadmap_px(im) > 300, timeout=20)
        assert roadmap_px(img) > 300
        assert len(viewer.server.get_clients()) == 2
        other.get_by_text("SUCCESS", exact=False).first.wait_for(timeout=15_000)  # the status line, other tab
        # Play replays it from the start (slowed down: the arm is seen on its way, on the trajectory's samples)
        c.speed.value = 0.1
        page.get_by_role("button", name="Play", exact=True).click()
        deadline = time.monotonic() + 10
        while not (c.playing.value and 0 < c.time_slider.value < traj["duration"]) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert c.playing.value
        q_now = viewer.q
        Q = np.asarray(traj["q"])
        assert np.min(np.max(np.abs(Q - q_now), axis=1)) < 0.05  # on the trajectory
        assert np.max(np.abs(q_now - Q[-1])) > 1e-3  # not at the goal yet
        c.playing.value = False
        mid = viewer.configuration_at(traj["t"][len(traj["t"]) // 2])
        np.testing.assert_allclose(mid, traj["q"][len(traj["t"]) // 2], atol=1e-9)
    finally:
        page.context.close()
        viewer.stop()


# --- camera view --------------------------------------------------------------------------------


def test_camera_view_draws_servo_frames() -> None:
    viewer = start_viewer(port=0, environment_map=False)
    try:
        cam = viewer.camera
        desired = np.array([[200.0, 150.0], [440.0, 150.0], [440.0, 330.0], [200.0, 330.0]])
        cam.set_desired(desired)
        T = viewer.frame_pose(np.zeros(6), "camera_optical")
        img = np.zeros((480, 640, 3), np.uint8)
        img[..., 0] = 255  # BGR blue
        for k in range(5):
            cam.servo_frame(k, 10.0 - k, T, np.zeros(6), img, desired + 5 * (5 - k))
        assert cam.flush(5.0)
        assert cam.frames_received == 5 and cam.errors == [10.0, 9.0, 8.0, 7.0, 6.0]
        shown = cam.board.image
        assert shown.shape == (240, 320, 3)
        assert shown[5, 5, 2] > 200 and shown[5, 5, 0] < 50  # BGR blue shown as RGB blue
        np.testing.assert_allclose(cam.frustum.position, T[:3, 3], atol=1e-6)
        np.testing.assert_allclose(cam.error_plot.data[1], [10.0, 9.0, 8.0, 7.0, 6.0])
    finally:
        viewer.stop()


def test_servo_runs_in_viewer() -> None:
    from servoplan.robot.checking.exact import CollisionChecker
    from servoplan.robot.kinematics import ik, view_pose

    viewer = start_viewer(port=0, environment_map=False)
    try:
        robot = viewer.robot
        checker = CollisionChecker(robot, viewer.scene)
        res = ik(robot, view_pose(viewer.scene.target, 0.5), frame=robot.camera_frame,
                 rng=np.random.default_rng(0), is_valid=checker.is_valid)
        assert res.success
        out = viewer.controls.run_servo(res.q, {"features": "truth", "max_iterations": 6})
        assert out is not None and out["status"] == "MAX_ITERATIONS" and out["iterations"] == 6, out  # 6 of ~170
        assert viewer.camera.frames_received >= 6
        assert viewer.camera.flush(5.0) and viewer.camera.frames_drawn >= 1
        errs = viewer.camera.errors
        assert errs[-1] < errs[0]  # the servo reduces the feature error
        np.testing.assert_allclose(viewer.q, out["final"], atol=1e-9)
    finally:
        viewer.stop()


def test_controls_build_contract_requests() -> None:
    viewer = start_viewer(port=0, environment_map=False)
    try:
        c = viewer.controls
        c.set_start(np.array([0.1, 0.2, 0.0, 0.0, 0.0, 0.0]))
        data = c.plan_request()
        assert data["robot"] == "hp20d" and data["planner"] == "lazyprm"
        assert data["start"] == pytest.approx([0.1, 0.2, 0.0, 0.0, 0.0, 0.0])
        assert "goal" in data and "goal_pose" not in data
        assert data["scene"]["target"]["size"] == [0.3, 0.2, 0.12]
        c.pose_goal.value = True  # the gizmo appears at the goal's tool pose
        data = c.plan_request()
        T = viewer.tool_pose(c.goal)
        assert data["goal_pose"]["link"] == "tool0" and "goal" not in data
        np.testing.assert_allclose(data["goal_pose"]["xyz"], T[:3, 3], atol=1e-4)
        from servoplan.robot.scene import matrix_from_xyz_rpy

        R = matrix_from_xyz_rpy(data["goal_pose"]["xyz"], data["goal_pose"]["rpy"])[:3, :3]
        np.testing.assert_allclose(R, T[:3, :3], atol=1e-4)
        c.pose_goal.value = False
        # playback: a loaded path is interpolated in time and drives the robot
        path = np.array([[0.0] * 6, [0.5, 0.0, 0.0, 0.0, 0.0, 0.0], [0.5, 0.3, 0.0, 0.0, 0.0, 0.0]])
        duration = viewer.set_path(path)
        assert duration > 0 and c.time_slider.max == pytest.approx(duration)
        c.time_slider.value = viewer.times[1]
        np.testing.assert_allclose(viewer.q, path[1], atol=1e-6)
    finally:
        viewer.stop()


def test_a_mission_plays_back_the_executed_motion() -> None:
    """After the execute stage the viewer replays what the simulation executed (its timed samples), with the
    planned waypoints drawn, and the arm ends where the execution ended."""
    from servoplan.web.controls import MissionEvents

    viewer = start_viewer(port=0, environment_map=False)
    try:
        events = MissionEvents(viewer.controls)
        waypoints = np.array([[0.0] * 6, [0.4, 0.2, 0.0, 0.0, 0.0, 0.0]])
        events.solution(waypoints)
        t = np.linspace(0.0, 0.2, 51)
        s = (3 * (t / 0.2) ** 2 - 2 * (t / 0.2) ** 3)[:, None]  # a smooth, non-linear timing of the segment
        q = waypoints[0] + s * (waypoints[1] - waypoints[0])
        events.executed(t, q, 250.0)
        viewer.controls.speed.value = 4.0
        events.stage({"name": "execute", "status": "SUCCESS"})
        np.testing.assert_allclose(viewer.times, t)
        np.testing.assert_allclose(viewer.path, q)  # the samples, not the two waypoints
        np.testing.assert_allclose(viewer.configuration_at(0.1), q[25], atol=1e-12)
        np.testing.assert_allclose(viewer.q, q[-1], atol=1e-9)
    finally:
        viewer.stop()


def test_roadmap_layers_by_state_and_toggle() -> None:
    viewer = start_viewer(port=0, environment_map=False)
    try:
        V, E, S = _roadmap(np.random.default_rng(5), viewer, 100)
        viewer.planning.roadmap(V, E, S)
        viewer.planning.seeds(V[:3], "collision")
        viewer.planning.candidate(V[:3], False)
        assert viewer.planning.flush(5.0)
        h = viewer.planning.handles
        assert {"edges_unchecked", "edges_valid", "edges_collision", "vertices", "seeds_collision",
                "candidate"} <= set(h)
        assert len(h["edges_valid"].points) == int((S == VALID).sum())
        viewer.controls.show_unchecked.value = False
        assert not h["edges_unchecked"].visible and h["edges_valid"].visible
        viewer.planning.roadmap(V, E, S)  # a redraw keeps the layer hidden
        assert viewer.planning.flush(5.0)
        assert not viewer.planning.handles["edges_unchecked"].visible
    finally:
        viewer.stop()


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a - b).sum(axis=-1) > 60


def test_page_shows_a_ur5_with_its_camera(browser) -> None:
    viewer = start_viewer(port=0, robot="ur5", environment_map=False)
    page = browser.new_context(viewport=VIEWPORT).new_page()
    page.set_default_timeout(120_000)  # the UR5's visual meshes are heavy for software WebGL on a loaded machine
    try:
        robot = viewer.robot
        assert robot is not None and robot.name == "ur5" and robot.camera_mount is not None
        assert viewer.scene.target is not None and viewer.camera_position != (2.7, -2.1, 2.0)  # its own cell
        q_a = np.array([0.0, -1.2, 1.0, -1.4, -1.57, 0.0])
        q_b = np.array([-1.3, -1.2, 1.0, -1.4, -1.57, 0.0])
        viewer.set_q(q_a)
        body = viewer.frame_pose(q_a, "camera_body")  # the camera body follows the mounted frame
        np.testing.assert_allclose(viewer.camera_body.position, body[:3, 3], atol=1e-6)
        page.goto(viewer.url)
        page.wait_for_selector("canvas[data-engine]", timeout=60_000)
        img_a = _poll(page, lambda im: _red(im).sum() > 100, timeout=90)
        size = (img_a.shape[1], img_a.shape[0])
        assert len(np.unique(img_a.reshape(-1, 3), axis=0)) > 50, "blank canvas"

        def forearm(q: np.ndarray) -> np.ndarray:  # the middle of the forearm: between elbow and wrist 1
            return 0.5 * (viewer.frame_pose(q, "forearm_link")[:3, 3] + viewer.frame_pose(q, "wrist_1_link")[:3, 3])

        uv_a, uv_b, uv_box = project(viewer, np.vstack([forearm(q_a), forearm(q_b),
                                                        viewer.scene.target.pose.xyz]), size)
        assert np.linalg.norm(uv_a - uv_b) > 80
        assert _red(_window(img_a, uv_box, 40)).sum() > 30, f"no target red near {uv_box}"
        # live joint state: turning joint 1 changes the picture where the forearm was and where it goes
        viewer.set_q(q_b)
        img_b = _poll(page, lambda im: _changed(_window(im, uv_a, 25), _window(img_a, uv_a, 25)).sum() > 300,
                      timeout=60)
        assert _changed(_window(img_b, uv_a, 25), _window(img_a, uv_a, 25)).sum() > 300, f"nothing moved at {uv_a}"
        assert _changed(_window(img_b, uv_b, 25), _window(img_a, uv_b, 25)).sum() > 300, f"nothing came to {uv_b}"
        assert _changed(img_b[-60:, :120], img_a[-60:, :120]).sum() == 0  # the floor's far corner stays put
        # the controls build requests for this robot and its camera
        data = viewer.controls.plan_request()
        assert data["robot"] == "ur5" and data["camera_mount"]["parent"] == "tool0"
        mission = viewer.controls.mission_request()
        assert mission["robot"] == "ur5" and len(mission["start"]) == 6
    finally:
        page.context.close()
        viewer.stop()


def test_panda_and_urdf_robots_in_the_viewer(plain_panda_urdf) -> None:
    viewer = start_viewer(port=0, robot="panda", environment_map=False)
    try:
        assert viewer.robot.nq == 7 and viewer.robot_view is not None
        q = np.clip(np.full(7, 0.3), viewer.robot.lower, viewer.robot.upper)
        viewer.set_q(q)  # 7 joints drive the 9-joint URDF (fingers locked)
        hand = viewer.robot_view.frame_matrix("panda_hand")
        np.testing.assert_allclose(hand, viewer.frame_pose(q, "panda_hand"), atol=1e-6)
        viewer.set_robot({"urdf": str(plain_panda_urdf)})  # a URDF robot: no camera unless one is mounted
        assert viewer.robot.camera_frame is None and viewer.camera_body is None
        assert viewer.controls.plan_request()["robot"] == {"urdf": str(plain_panda_urdf)}
        mount = {"parent": "panda_hand", "xyz": [0.085, 0, 0.08]}
        viewer.set_robot({"urdf": str(plain_panda_urdf)}, camera_mount=mount)
        assert viewer.robot.camera_frame == "camera_optical" and viewer.camera_body is not None
        assert viewer.controls.plan_request()["camera_mount"]["parent"] == "panda_hand"
    finally:
        viewer.stop()
