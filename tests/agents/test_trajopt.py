"""CMA-ES reference optimum over the knots."""

import numpy as np

from worm_env.config import load_machine
from worm_env.waveforms import shape_table
from worm_pipe.agents.baselines import evaluate_table
from worm_pipe.agents.trajopt import optimise_knots


def test_small_budget_improves_and_stops_by_doubling_rule():
    m = load_machine("round")
    res = optimise_knots(m, n_knots=8, freq=500.0, popsize=8, first_budget=64, max_budget=1024, tol=10.0)
    assert len(res.history) == 2 and res.history[1][0] >= 128  # doubling gained < 1000 %: stop
    sine = evaluate_table(m, shape_table("sine", 0.0, 150.0), 500.0)
    assert res.metrics["reward_speed_m_s"] > sine["reward_speed_m_s"]
    table = res.table(m)
    assert table.shape == (256,) and table.min() >= 0.0 and table.max() <= 150.0
    assert np.all(np.abs(res.knots) <= 1.0)


def test_frequency_search_stays_in_bounds():
    m = load_machine("round")
    res = optimise_knots(m, n_knots=4, freq=None, freq_bounds=(300.0, 600.0), popsize=6,
                         first_budget=24, max_budget=24)
    assert 300.0 <= res.frequency_hz <= 600.0
