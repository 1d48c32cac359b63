"""Baselines and the common evaluator."""

import numpy as np
import pytest

from worm_env.config import load_machine
from worm_env.simulate import simulate_waveform
from worm_env.trusted import trusted_band_hz
from worm_env.waveforms import shape_table
from worm_pipe.agents.baselines import all_baselines, best_tuned, evaluate_table, evaluate_tables


@pytest.fixture(scope="module")
def machine():
    return load_machine("round")


def test_sine_speed_matches_simulate_waveform(machine):
    sine = shape_table("sine", 0.0, 150.0)
    ours = evaluate_table(machine, sine, 100.0)
    ref = simulate_waveform(machine, sine, 100.0, 8).metrics
    assert ours["speed_m_s"] == pytest.approx(ref["speed_m_s"], rel=0.02)  # slow drive: settled at once
    assert ours["reward_speed_m_s"] == pytest.approx(
        (ours["advance_per_cycle_m"] - ours["regress_per_cycle_m"]) * 100.0)


def test_regress_weight_enters_reward(machine):
    sine = shape_table("sine", 0.0, 150.0)
    r1, r3 = (evaluate_table(machine, sine, 1000.0, regress_weight=w) for w in (1.0, 3.0))
    assert r3["reward_speed_m_s"] < r1["reward_speed_m_s"]
    assert r3["speed_m_s"] == r1["speed_m_s"]


def test_the_score_is_over_whole_periods(machine):
    """A crawl advances in bursts within a period: a 50 ms window of a 287 Hz sine (14.35 periods) and
    one 0.6 period longer read 0.16 % apart while measuring the partial period; over the 14 whole
    periods both hold they agree (a new-user pass found the bias twice worm-design's interval)."""
    sine = shape_table("sine", 0.0, 150.0)
    a = evaluate_table(machine, sine, 287.0)["reward_speed_m_s"]
    b = evaluate_table(machine, sine, 287.0, window_s=0.05 + 0.6 / 287.0)["reward_speed_m_s"]
    assert b == pytest.approx(a, rel=1e-4)


def test_batch_equals_single(machine):
    tabs = np.stack([shape_table(s, 0.0, 150.0) for s in ("sine", "sawtooth")])
    batch = evaluate_tables(machine, tabs, [700.0, 900.0])
    assert batch[1]["speed_m_s"] == pytest.approx(evaluate_table(machine, tabs[1], 900.0)["speed_m_s"])


def test_best_tuned_beats_its_grid(machine):
    best = best_tuned(machine, "sine", grid=(500.0, 1000.0, 2000.0), band=(100.0, 4000.0))
    for f in (500.0, 1000.0, 2000.0):
        sine = shape_table("sine", 0.0, 150.0)
        assert best["reward_speed_m_s"] >= evaluate_table(machine, sine, f)["reward_speed_m_s"] - 1e-12


def test_all_baselines_keys(machine):
    res = all_baselines(machine, 500.0)
    assert set(res) == {"sine_same_freq", "sine_best_tuned", "sawtooth_same_freq", "trapezoid_same_freq"}
    for r in res.values():
        assert {"reward_speed_m_s", "speed_m_s", "regress_per_cycle_m", "frequency_hz"} <= set(r)


@pytest.mark.parametrize("name", ["round", "rectangular", "seed"])
def test_best_tuned_stays_in_the_trusted_band(name):
    m = load_machine(name)
    lo, hi = trusted_band_hz(m)
    best = best_tuned(m, "sine")  # the default grid runs to 4 kHz
    assert lo <= best["frequency_hz"] <= hi and best["band_hz"] == [lo, hi]


@pytest.mark.parametrize("name", ["seed", "seed_rectangular"])
def test_the_rigid_models_fast_regime_lies_above_the_band(name):
    """Only on request (an explicit band) does the search reach the rigid model's fast sines."""
    m = load_machine(name)
    lo, hi = trusted_band_hz(m)
    best = best_tuned(m, "sine")
    free = best_tuned(m, "sine", band=(100.0, 4000.0))
    assert free["frequency_hz"] > hi and free["reward_speed_m_s"] > best["reward_speed_m_s"]


def test_best_tuned_band_is_checked(machine):
    from worm_env.errors import InputError

    with pytest.raises(InputError, match="band"):
        best_tuned(machine, "sine", band=(500.0, 100.0))


def test_best_tuned_through_the_filter_is_the_sine_at_the_filter_s_gain(machine):
    """Through the voltage mode's hold and command filter a sine stays a sine, its swing times |gain|:
    the tuned sine's score is that smaller sine's, below the unfiltered one, and the result says
    which filter it went through."""
    from worm_env.command_filter import CommandFilter

    filt, f = CommandFilter(trusted_band_hz(machine)[1], 2e-4), 600.0
    filtered = best_tuned(machine, "sine", grid=(f,), band=(f, f), command_filter=filt)
    small = 75.0 + abs(complex(filt.gain(f))) * (shape_table("sine", 0.0, 150.0) - 75.0)
    expected = evaluate_table(machine, small, f)["reward_speed_m_s"]
    assert filtered["frequency_hz"] == f and filtered["command_filter"] == {"corner_hz": filt.corner_hz, "hold_s": 2e-4}
    assert filtered["reward_speed_m_s"] == pytest.approx(expected, rel=2e-3)
    assert filtered["reward_speed_m_s"] < 0.95 * best_tuned(machine, "sine", grid=(f,), band=(f, f))["reward_speed_m_s"]


def test_best_tuned_through_a_long_hold_searches_only_what_the_hold_can_play(machine):
    """A command held for 1 ms plays nothing at or above 500 Hz; such a drive was scored as its mean
    (0 mm/s), so where every playable sine goes backward (regress weighted 1000x) best_tuned returned
    632 Hz at -6e-27 m/s. Now the search ends just below 500 Hz, and a band above it is one line."""
    from worm_env.command_filter import CommandFilter
    from worm_env.errors import InputError

    filt = CommandFilter(trusted_band_hz(machine)[1], 1e-3)
    res = best_tuned(machine, "sine", command_filter=filt, regress_weight=1e3)
    assert res["frequency_hz"] < 500.0 and 499.99 < res["band_hz"][1] < 500.0
    assert res["reward_speed_m_s"] < -1e-6  # the best playable sine goes backward, and says so
    top = best_tuned(machine, "sine", grid=(600.0,), band=(400.0, 706.0), command_filter=filt)
    assert 499.99 < top["frequency_hz"] < 500.0  # a grid point above moves to the playable top
    with pytest.raises(InputError, match="hold Nyquist frequency 500 Hz"):
        best_tuned(machine, "sine", band=(520.0, 706.0), command_filter=filt)


@pytest.mark.parametrize("bad", [706.0, True, "706"])
def test_a_command_filter_that_is_not_one_is_refused(machine, bad):
    from worm_env.errors import InputError

    with pytest.raises(InputError, match="command_filter must be a CommandFilter"):
        best_tuned(machine, "sine", grid=(600.0,), command_filter=bad)
