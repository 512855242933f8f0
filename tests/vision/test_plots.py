"""The paper's servo figures: the instants a-f and Figs. 13-15 from a real servo run."""

import json
from pathlib import Path

import numpy as np

from servoplan.vision.plots import INSTANT_FRACTIONS, paper_instants, plot_paper_figures
from servoplan.vision.servo import CONVERGED, run_servo

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_instants_follow_the_error_fractions():
    e = 100.0 * np.exp(-np.arange(200) / 20.0)
    marks = paper_instants(e)
    assert marks[0] == 0 and marks[-1] == 199 and len(marks) == 6
    assert all(b > a for a, b in zip(marks, marks[1:], strict=False))
    for k, f in zip(marks[1:5], INSTANT_FRACTIONS, strict=True):
        assert e[k] <= f * e[0] < e[k - 1]
    short = paper_instants([5.0, 4.0, 0.01])  # fewer iterations than instants: no repeats
    assert short == [0, 2]
    assert paper_instants([]) == []


def test_paper_figures_from_a_servo_run(tmp_path):
    body = json.loads((EXAMPLES / "servo_camera.json").read_text())
    res = run_servo({**body, "features": "truth", "max_iterations": 300})
    assert res.status == CONVERGED
    path = plot_paper_figures(res, tmp_path / "figs.png", title="free camera")
    assert path.stat().st_size > 20_000
    marks = paper_instants(res.log.error_px)
    assert len(marks) == 6 and marks[-1] == len(res.log.error_px) - 1
