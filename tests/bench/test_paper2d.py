"""``servoplan bench 2d``: the paper's 2-D grid in paper mode (sampled segments at f_ss(n), the final check at the
minimum step), its fixed-step ablation, our exact mode and the plain baseline, end to end in ``--quick`` mode."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from servoplan.bench import paper2d
from servoplan.cli import main
from tests.support.benchio import assert_plot, read_csv, run_bench


def test_bench_2d_quick_runs_paper_mode_beside_exact_and_plain(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    summary = run_bench(capsys, "2d", "--quick", "--out", str(tmp_path))
    rows = read_csv(tmp_path / "paper2d.csv")
    assert len(rows) == 4 * 2 * 2 * 1  # configs x k x n x runs
    assert {r["config"] for r in rows} == set(paper2d.CONFIGS)
    assert {r["planner"] for r in rows} == {"lazyprm", "lazyprm_plain"}
    assert all(r["status"] == "SUCCESS" for r in rows)
    assert all(int(r["collision_checks"]) > 0 and int(r["path_nodes"]) >= 2 for r in rows)
    for r in rows:
        raw, returned = int(r["raw_path_nodes"]), int(r["path_nodes"])
        if r["config"] in ("paper", "paper_fixed", "plain"):
            assert raw == returned  # no shortcut: the searched path is returned
        else:
            assert raw >= returned
    # our shortcut shortens the exact mode's paths somewhere on the grid
    assert any(int(r["raw_path_nodes"]) > int(r["path_nodes"]) for r in rows if r["config"] == "exact")
    for fig in ("fig4", "fig5", "fig6", "map"):
        assert_plot(tmp_path / f"paper2d_{fig}.png")
    md = (tmp_path / "paper2d.md").read_text()
    assert "| k | initial nodes |" in md and "50 (23 nodes)" in md and "Variable step against fixed" in md
    assert summary["bench"] == "2d" and set(summary["configs"]) == set(paper2d.CONFIGS)
    for c in paper2d.CONFIGS:
        assert summary["configs"][c]["success_rate"] == 1.0
    assert summary["configs"]["paper"]["fastest_run"]["time_ms"] > 0
    # same planner, same seeds: the variable step checks fewer points than f_ss fixed at the minimum step (counts,
    # not times: deterministic)
    assert 0 < summary["ratio_checks_variable_over_fixed"] < 1
    assert summary["ratio_time_variable_over_fixed"] > 0
    assert summary["ratio_time_exact_over_plain"] > 0


def test_bench_2d_configs_are_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "2d", "--quick", "--configs", "paper,nope", "--out", str(tmp_path)]) == 2
    answer = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert answer["status"] == "INVALID_REQUEST" and answer["field"] == "configs" and "nope" in answer["message"]
    assert not (tmp_path / "paper2d.csv").exists()
