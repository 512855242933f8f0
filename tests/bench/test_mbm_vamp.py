"""The VAMP peer of ``servoplan bench mbm`` without VAMP: the scene converter, the skip path, the listing of
invalid problems and the side-by-side counts (the VAMP run itself only happens where ``vamp`` imports)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from servoplan.bench.mbm import (
    MOTION_STEP,
    VAMP,
    FastScenes,
    default_mbm_dir,
    listed_problems,
    load_problem,
    recheck_path,
    run_planners,
    side_by_side,
    stage_shares,
    summarize,
)
from servoplan.bench.vamp_peer import BASE_IN_VAMP, PEDESTAL, load_vamp, vamp_shapes
from servoplan.contract.errors import InvalidRequest
from servoplan.contract.scene import Scene
from servoplan.robot.checking.exact import CollisionChecker, CollisionOptions
from servoplan.robot.model import load_robot

MBM = default_mbm_dir()
SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def _same_points(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    """The two point sets are equal up to order."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return bool((d.min(axis=1) < tol).all() and (d.min(axis=0) < tol).all())


@pytest.mark.parametrize(("robot", "scenario"), [("ur5", "cage"), ("ur5", "bookshelf_thin"), ("panda", "table_pick"),
                                                 ("panda", "box")])
def test_every_obstacle_is_converted_into_vamps_frame(robot: str, scenario: str) -> None:
    data, _ = load_problem(MBM, robot, scenario, "0001")
    scene = Scene.from_json(data["scene"])
    conv = vamp_shapes(scene, robot, scenario)
    by_name = {s.name: s for s in conv.shapes}
    inv = np.linalg.inv(BASE_IN_VAMP[robot])
    for ob in scene.obstacles:
        if robot == "ur5" and ob.name == PEDESTAL:
            assert ob.name in conv.skipped and ob.name not in by_name
            continue
        s = by_name[ob.name]
        T = inv @ s.matrix()  # the shape's pose back in base_link
        if ob.shape == "box":
            assert s.kind == "cuboid"
            corners = (SIGNS * np.asarray(s.half_extents)) @ T[:3, :3].T + T[:3, 3]
            assert _same_points(corners, ob.vertices())
        elif ob.shape == "cylinder":
            axis_ends = ob.pose.matrix() @ np.array([[0, 0, ob.length / 2, 1], [0, 0, -ob.length / 2, 1]]).T
            if scenario == "box":  # VAMP's loader: the cuboid around the cylinder
                assert s.kind == "cuboid" and s.half_extents == pytest.approx((ob.radius, ob.radius, ob.length / 2))
            else:
                assert s.kind == "capsule" and (s.radius, s.length) == pytest.approx((ob.radius, ob.length))
            ends = T @ np.array([[0, 0, ob.length / 2, 1], [0, 0, -ob.length / 2, 1]]).T
            assert _same_points(ends[:3].T, axis_ends[:3].T)
    assert len(conv.shapes) + len(conv.skipped) == len(scene.obstacles)


def test_the_ur5_frame_is_its_offset_link() -> None:
    """A point in base_link lands 0.9144 m up and turned 1.57 rad about z (VAMP's UR5 world)."""
    scene = Scene.from_json({"obstacles": [{"name": "s", "shape": "sphere", "radius": 0.05,
                                            "pose": {"xyz": [0.5, 0.2, 0.1]}}]})
    (s,) = vamp_shapes(scene, "ur5").shapes
    c, si = math.cos(1.57), math.sin(1.57)
    assert s.kind == "sphere" and s.radius == 0.05
    assert s.center == pytest.approx((0.5 * c - 0.2 * si, 0.5 * si + 0.2 * c, 0.1 + 0.9144))
    (p,) = vamp_shapes(scene, "panda").shapes
    assert p.center == pytest.approx((0.5, 0.2, 0.1))


def test_meshes_are_reported_and_the_pedestal_can_be_kept() -> None:
    scene = Scene.from_json({"obstacles": [
        {"name": "part", "shape": "mesh", "mesh": "part.stl"},
        {"name": PEDESTAL, "shape": "box", "size": [0.4, 0.4, 0.9], "pose": {"xyz": [0, 0, -0.46]}}]})
    conv = vamp_shapes(scene, "ur5")
    assert set(conv.skipped) == {"part", PEDESTAL} and not conv.shapes
    assert "mesh" in conv.skipped["part"]
    kept = vamp_shapes(scene, "ur5", include_pedestal=True)
    assert [s.name for s in kept.shapes] == [PEDESTAL] and kept.shapes[0].center[2] == pytest.approx(0.9144 - 0.46)
    with pytest.raises(ValueError, match="robot"):
        vamp_shapes(scene, "hp20d")


def test_a_missing_vamp_is_reported(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "vamp", None)  # import vamp raises ImportError, installed or not
    mod, note = load_vamp()
    assert mod is None
    assert note.startswith("VAMP skipped") and "import vamp" in note


def test_the_bench_says_it_skipped_vamp(tmp_path: Path) -> None:
    """Without ``vamp`` the bench runs our planner, prints why VAMP was skipped and records it."""
    code = ("import sys; sys.modules['vamp'] = None\n"
            "from servoplan.cli import main\n"
            "sys.exit(main(sys.argv[1:]))")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-c", code, "bench", "mbm", "--quick", "--robot", "panda", "--scenario",
                           "bookshelf_small", "--planners", "lazyprm", "--time", "1", "--no-checker", "--peer", "vamp",
                           "--out", str(out)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "VAMP skipped" in proc.stderr
    result = json.loads(proc.stdout)
    assert result["peer"]["ran"] is False and result["peer"]["note"].startswith("VAMP skipped")
    assert "VAMP skipped" in (out / "mbm.md").read_text()
    rows = [json.loads(line) for line in (out / "mbm_runs.jsonl").read_text().splitlines()]
    assert [r["planner"] for r in rows] == ["lazyprm"]
    assert not (out / "mbm_vamp.csv").exists()


def test_invalid_problems_are_listed_and_reported(tmp_path: Path) -> None:
    """A problem the index calls invalid becomes an INVALID_PROBLEM row, counted apart, never dropped."""
    index = json.loads((MBM / "index.json").read_text())
    sc = index["robots"]["panda"]["scenarios"]["bookshelf_small"]
    sc["default"], sc["invalid"] = ["0001"], {"0002": "goal collides"}
    index["robots"] = {"panda": {**index["robots"]["panda"], "scenarios": {"bookshelf_small": sc}}}
    (tmp_path / "index.json").write_text(json.dumps(index))
    shutil.copytree(MBM / "robots" / "panda", tmp_path / "robots" / "panda")
    folder = tmp_path / "panda" / "bookshelf_small"
    folder.mkdir(parents=True)
    for pid in ("0001", "0002"):
        shutil.copy(MBM / "panda" / "bookshelf_small" / f"{pid}.json", folder)
    assert listed_problems(tmp_path, "panda", "bookshelf_small", 100, 1) == [("0001", None), ("0002", "goal collides")]
    assert listed_problems(tmp_path, "panda", "bookshelf_small", 1, 1) == [("0001", None)]
    rows = run_planners(tmp_path, ["panda"], ["bookshelf_small"], 100, 5.0, ["lazyprm"], 1)
    assert [(r["problem"], r["status"]) for r in rows][1] == ("0002", "INVALID_PROBLEM")
    assert rows[1]["invalid_reason"] == "goal collides" and rows[0]["status"] != "INVALID_PROBLEM"
    (summary,) = [r for r in summarize(rows, 5.0) if r["scenario"] == "bookshelf_small"]
    assert (summary["listed"], summary["runs"], summary["invalid"]) == (2, 1, 1)


def test_the_recheck_catches_a_colliding_path_and_passes_a_free_one() -> None:
    """The dense re-check VAMP's paths get: the straight start-goal motion in the Panda cage collides (a grid
    point at 0.005 rad is invalid), a path along a short free motion does not."""
    data, base = load_problem(MBM, "panda", "cage", "0001")
    robot = load_robot(data["robot"], base)
    plain = CollisionChecker(robot, Scene.from_json(data["scene"]), CollisionOptions(broad_phase=False))
    s, g = np.asarray(data["start"], float), np.asarray(data["goal"], float)
    n = math.ceil(np.abs(g - s).max() / MOTION_STEP)
    grid = s + np.linspace(0, 1, n + 1)[:, None] * (g - s)
    assert not all(plain.is_valid(q) for q in grid)  # the independent verdict: some grid point collides
    ok, checks = recheck_path(plain, np.vstack([s, g]))
    assert not ok and 1 <= checks <= n + 1
    free = np.vstack([s, s + 0.01, s + 0.02])
    assert all(plain.is_valid(q) for q in free)
    ok, checks = recheck_path(plain, free)
    assert ok and checks >= 2


def _row(robot: str, scenario: str, planner: str, status: str, t: float, recheck: bool | None, **kw: float) -> dict:
    return {"robot": robot, "scenario": scenario, "problem": "0001", "planner": planner, "status": status,
            "solved": status == "SUCCESS", "time_s": t, "recheck_ok": recheck, **kw}


def test_side_by_side_counts_solved_invalid_and_colliding() -> None:
    rows = [_row("ur5", "cage", "lazyprm", "SUCCESS", 0.2, True), _row("ur5", "cage", "lazyprm", "TIMED_OUT", 10, None),
            _row("ur5", "cage", VAMP, "SUCCESS", 0.001, False, plan_s=0.0008, simplify_s=0.0002),
            _row("ur5", "cage", VAMP, "INVALID_GOAL", math.nan, None),
            _row("ur5", "box", "lazyprm", "INVALID_PROBLEM", math.nan, None),
            _row("ur5", "box", VAMP, "INVALID_PROBLEM", math.nan, None),
            _row("panda", "box", "lazyprm", "SUCCESS", 0.1, True),
            _row("panda", "box", VAMP, "SUCCESS", 0.002, True, plan_s=0.001, simplify_s=0.001)]
    side = {(r["robot"], r["scenario"]): r for r in side_by_side(rows)}
    cage = side[("ur5", "cage")]
    assert (cage["ours_solved"], cage["ours_runs"], cage["ours_colliding"]) == (1, 2, 0)
    assert (cage["vamp_solved"], cage["vamp_runs"], cage["vamp_invalid"], cage["vamp_colliding"]) == (1, 2, 1, 1)
    assert cage["vamp_median_plan_s"] == pytest.approx(0.0008) and cage["ratio"] == pytest.approx(200)
    assert side[("ur5", "box")]["invalid"] == 1 and side[("ur5", "box")]["ours_runs"] == 0
    overall = side[("all", "all")]
    assert (overall["ours_solved"], overall["ours_runs"], overall["vamp_colliding"]) == (2, 3, 1)
    assert overall["ours_median_s"] == pytest.approx(0.15)


def test_stage_shares_split_the_planning_time() -> None:
    rows = [_row("ur5", "cage", "lazyprm", "SUCCESS", 1.0, True, cpu_s=0.4, stage_collision_s=0.6, stage_search_s=0.3),
            _row("ur5", "cage", "lazyprm", "TIMED_OUT", 3.0, None, cpu_s=2.0, stage_collision_s=1.0,
                 stage_search_s=2.0),
            _row("ur5", "cage", VAMP, "SUCCESS", 0.001, False)]
    (cage, total) = stage_shares(rows)
    assert (cage["scenario"], total["scenario"], cage["runs"]) == ("cage", "all", 2)
    assert cage["collision_share"] == pytest.approx(0.4) and cage["search_share"] == pytest.approx(0.575)
    assert cage["other_share"] == pytest.approx(0.025)
    assert cage["median_cpu_s"] == pytest.approx(0.4) and cage["median_wall_s"] == pytest.approx(1.0)


def test_the_checker_choice_is_checked() -> None:
    assert FastScenes().cache().checker_factory is None  # by default the plan API's default checker
    mesh = FastScenes(kind="mesh").cache()
    assert mesh.checker_factory is not None
    with pytest.raises(InvalidRequest) as err:
        FastScenes(kind="coal")
    assert err.value.field == "checker"
