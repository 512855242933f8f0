"""``servoplan bench 6d``: the paper's HP20D query, and the narrow-passage families (window, slot) where node
enhancement runs, with its ablation (off / uniform / collision / vertex / both), end to end in ``--quick`` mode;
and the families' problem builder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from servoplan.bench import common as C
from servoplan.bench import paper6d
from servoplan.robot.checking.exact import CollisionChecker
from servoplan.robot.kinematics import fk
from servoplan.robot.model import load_robot
from tests.support.benchio import assert_plot, read_csv, run_bench


def test_bench_6d_quick_paper_query_and_narrow_families(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary = run_bench(capsys, "6d", "--quick", "--out", str(tmp_path), "--no-baseline")
    rows = read_csv(tmp_path / "paper6d.csv")
    assert len(rows) == 2 * 2  # n x runs
    assert sum(r["status"] == "SUCCESS" for r in rows) >= 3
    for r in rows:
        if r["status"] == "SUCCESS":
            assert int(r["raw_path_nodes"]) >= int(r["path_nodes"]) >= 2
    for fig in ("fig9", "fig10", "fig11", "narrow"):
        assert_plot(tmp_path / f"paper6d_{fig}.png")
    assert summary["lazyprm"]["per_nodes"]["500"]["success_rate"] > 0
    # the paper's query really needs planning: the straight motion collides
    prob = C.paper6d_problem(0)
    checker = CollisionChecker(load_robot("hp20d"), prob.scene)
    assert not checker.check_motion(np.array(prob.start), np.array(prob.goal), 0.01)

    narrow = read_csv(tmp_path / "paper6d_narrow.csv")
    assert len(narrow) == len(C.NARROW_FAMILIES) * 1 * 1 * len(paper6d.VARIANTS) * 2  # fam x problem x n x var x run
    by = {(r["family"], r["variant"], r["run"]): r for r in narrow}
    for r in narrow:
        if r["status"] == "SUCCESS":
            assert r["path_valid"] == "True"  # re-checked with the exact checker at 0.01 rad
            assert int(r["raw_path_nodes"]) >= int(r["path_nodes"])
        fired = int(r["enhancements"]) > 0
        off = by[(r["family"], "off", r["run"])]
        if r["variant"] == "off":
            assert not fired and int(r["nodes_added"]) == 0
        else:
            # the same seed builds the same first roadmap: enhancement runs exactly where "off" failed
            assert fired == (off["status"] != "SUCCESS"), r
            assert int(r["nodes_added"]) == sum(int(r[f"nodes_{k}"]) for k in paper6d.NODE_KINDS)
            if fired:
                assert r["status"] == "SUCCESS"
                assert (int(r["nodes_collision"]) > 0) == (r["variant"] in ("collision", "both"))
                assert (int(r["nodes_vertex"]) > 0) == (r["variant"] in ("vertex", "both"))
    # the window's first roadmap (100 nodes) leaves the query unsolved: enhancement is what solves it
    window = summary["narrow"]["window"]
    assert window["first_roadmap_unsolved"]["100"] == 1.0
    assert window["variants"]["off"]["success_rate"] == 0.0
    assert window["variants"]["both"]["success_rate"] == 1.0 and window["variants"]["both"]["enhancement_rate"] == 1.0
    assert window["variants"]["both"]["mean_nodes_by_kind"]["vertex"] > 0
    md = (tmp_path / "paper6d.md").read_text()
    assert "**Narrow passages**" in md and "| window | both |" in md


@pytest.mark.parametrize("family", C.NARROW_FAMILIES)
def test_narrow_problems_are_seeded_valid_and_the_goal_is_in_the_passage(family: str) -> None:
    robot = load_robot("hp20d")
    a, b = C.narrow_passage_problem(family, 3), C.narrow_passage_problem(family, 3)
    assert a == b  # the same seed, the same problem
    assert C.narrow_passage_problem(family, 4) != a
    for seed in range(5):
        p = C.narrow_passage_problem(family, seed)
        assert p.robot == "hp20d" and p.family == family and all(o.shape == "box" for o in p.scene.obstacles)
        checker = CollisionChecker(robot, p.scene)
        start, goal = np.array(p.start), np.array(p.goal)
        assert checker.is_valid(start) and checker.is_valid(goal)
        assert not checker.check_motion(start, goal, 0.01)  # the straight motion collides
        # the obstacles' front face (x) is between the elbow and the wrist at the goal: the forearm is in the passage
        front = min(float(v[:, 0].min()) for v in (o.vertices() for o in p.scene.obstacles))
        assert fk(robot, goal, frame="link_3_u")[0, 3] < front < fk(robot, goal, frame="link_5_b")[0, 3]
        # ... and at the start it is not: the start is in front of them
        assert fk(robot, start, frame="link_5_b")[0, 3] < front


def test_narrow_family_names_are_checked() -> None:
    from servoplan.contract.errors import InvalidRequest

    with pytest.raises(InvalidRequest) as err:
        C.narrow_passage_problem("tunnel", 0)
    assert err.value.field == "family"
