"""The table's pieces: Pareto front, best row, error lines."""

from __future__ import annotations

import numpy as np
import pandas as pd

from worm_pipe.sweep.results import _error_line, best_row, pareto_front


def test_pareto_front_keeps_only_non_dominated_points():
    power = np.array([1.0, 2.0, 2.0, 3.0, 0.5, 4.0])
    speed = np.array([1.0, 3.0, 2.0, 2.5, 0.2, 3.5])
    front = pareto_front(power, speed)
    assert front.tolist() == [4, 0, 1, 5]  # by increasing power; (2, 2), (3, 2.5) are dominated by (2, 3)
    for i in set(range(6)) - set(front.tolist()):  # brute force: a dominated point has a better one
        assert any(power[j] <= power[i] and speed[j] >= speed[i] and j != i for j in range(6))


def test_best_row_ignores_failed_and_non_finite_trials():
    table = pd.DataFrame({"trial_id": ["a", "b", "c", "d"], "status": ["ok", "error", "ok", "ok"],
                          "speed_m_s": [0.01, 0.05, np.nan, 0.02]})
    assert best_row(table, "speed_m_s", "max")["trial_id"] == "d"
    assert best_row(table, "speed_m_s", "min")["trial_id"] == "a"
    assert best_row(table[table["status"] == "error"], "speed_m_s", "max") is None


def test_error_line_is_the_cause_in_one_line():
    class Wrapped(Exception):
        cause = ValueError("m1: bad\n  value")

    assert _error_line(Wrapped("Traceback ...\nmore")) == "value"
    assert _error_line(RuntimeError("Traceback (most recent call last):\n  ...\nTrialFailed: x = 1")) == \
        "TrialFailed: x = 1"
