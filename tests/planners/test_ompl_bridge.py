"""The planners' numpy view of a user's own OMPL space (``ompl_bridge.numpy_validity``)."""

import numpy as np

from servoplan.planners.ompl_bridge import numpy_validity
from tests.support.ompl_space import user_space


def test_valid_runs_on_a_users_space_skips_the_points_behind_each_runs_first_invalid_one():
    """On a ``SpaceInformation`` with a Python validity function (a wall at x in [0.4, 0.6]), ``valid_runs`` answers
    every row up to and including its run's first invalid row as ``valid_batch`` does, calls the function only for
    those rows, and calls no row behind an invalid one valid."""
    calls = []

    def valid(state) -> bool:
        calls.append(1)
        return not 0.4 <= state[0] <= 0.6

    si = user_space(valid)
    view = numpy_validity(si)
    rng = np.random.default_rng(2)
    A, B = rng.uniform(-1, 1, size=(40, 2)), rng.uniform(-1, 1, size=(40, 2))
    t = np.linspace(0.0, 1.0, 10)[1:]
    P = (A[:, None, :] + t[None, :, None] * (B - A)[:, None, :]).reshape(-1, 2)
    runs = np.repeat(np.arange(40), t.size)
    truth = view.valid_batch(P)
    calls.clear()
    ok = view.valid_runs(P, runs)
    tested = 0
    for r in range(40):
        rows = np.flatnonzero(runs == r)
        bad = rows[~truth[rows]]
        upto = rows[rows <= bad[0]] if bad.size else rows
        tested += upto.size
        assert np.array_equal(ok[upto], truth[upto])
    assert not (ok & ~truth).any()
    assert len(calls) == tested < P.shape[0]  # the rows behind a run's first invalid one were not asked
    assert view.checks() == P.shape[0] + tested
