"""CMA-ES reference optimum over the knots."""

import numpy as np
import pytest

from worm_env.config import load_machine
from worm_env.errors import InputError
from worm_env.trusted import trusted_band_hz
from worm_env.waveforms import out_of_band_fraction, shape_table
from worm_pipe.agents.baselines import evaluate_table
from worm_pipe.agents.trajopt import action_of, action_spec, drives, optimise_knots


def test_small_budget_improves_and_stops_by_doubling_rule():
    """At 300 Hz the 2nd harmonic (600 Hz) still lies inside round's 706 Hz band, so the cut search
    (the default) has a shape to find; at 500 Hz only the fundamental is left and the sine is the best."""
    m = load_machine("round")
    res = optimise_knots(m, n_knots=8, freq=300.0, popsize=8, first_budget=64, max_budget=1024, tol=10.0)
    assert len(res.history) == 2 and res.history[1][0] >= 128  # doubling gained < 1000 %: stop
    sine = evaluate_table(m, shape_table("sine", 0.0, 150.0), 300.0)
    assert res.metrics["reward_speed_m_s"] > sine["reward_speed_m_s"]
    assert out_of_band_fraction(res.table(m), 300.0, trusted_band_hz(m)[1]) < 1e-9
    table = res.table(m)
    assert table.shape == (256,) and table.min() >= 0.0 and table.max() <= 150.0
    assert np.all(np.abs(res.knots) <= 1.0)


def test_search_scores_what_the_evaluator_scores_on_a_travelling_machine():
    """On a machine whose speed falls as it travels (tether drag growing with distance) a shorter search
    window ranks drives by their early speed (measured on a tether twin: CMA-ES from the tuned sine,
    7.13 mm/s, returned a drive the evaluator scored at 5.50). The search scores what is evaluated."""
    import jax.numpy as jnp

    from worm_pipe.agents.trajopt import search_score

    m = load_machine("seed").with_values({"terms.tether_drag.force": 0.02, "terms.tether_drag.per_metre": 40.0})
    spec = action_spec(m, 8, None, trusted_band_hz(m))
    X = np.random.default_rng(0).uniform(-1, 1, (6, spec.act_dim))
    searched = search_score(spec, m, m.to_params(jnp.float32), X)
    tables, freqs = drives(spec, m, X)
    evaluated = np.array([evaluate_table(m, t, f)["reward_speed_m_s"] for t, f in zip(tables, freqs, strict=True)])
    assert np.ptp(evaluated) > 1e-3  # the drives differ, so the ranking is a question
    np.testing.assert_allclose(searched, evaluated, rtol=2e-3, atol=2e-5)


def test_frequency_search_stays_in_bounds():
    m = load_machine("round")
    res = optimise_knots(m, n_knots=4, freq=None, freq_bounds=(300.0, 500.0), popsize=6,
                         first_budget=24, max_budget=24)
    assert 300.0 <= res.frequency_hz <= 500.0


@pytest.mark.parametrize("machine", ["round", "rectangular"])
def test_frequency_search_never_leaves_the_trusted_band(machine):
    m = load_machine(machine)
    lo, hi = trusted_band_hz(m.flat, m.bristle_type)
    # started at the top of the frequency coordinate, where the rigid model's fast regime pulls it
    res = optimise_knots(m, n_knots=4, freq=None, popsize=6, first_budget=24, max_budget=24,
                         x0=np.array([1.0, -1.0, 1.0, -1.0, 1.0]), sigma0=0.3)
    assert lo <= res.frequency_hz <= hi * (1 + 1e-9)
    assert res.metrics["frequency_hz"] == res.frequency_hz


def test_bounds_or_a_fixed_frequency_outside_the_band_are_refused_unless_a_band_is_given():
    m = load_machine("round")
    with pytest.raises(InputError, match="outside the band"):
        optimise_knots(m, n_knots=4, freq=None, freq_bounds=(250.0, 1500.0), first_budget=6, max_budget=6)
    with pytest.raises(InputError, match="3200 Hz is outside"):
        optimise_knots(m, n_knots=4, freq=3200.0, first_budget=6, max_budget=6)
    res = optimise_knots(m, n_knots=4, freq=None, freq_bounds=(1000.0, 1500.0), band=(100.0, 4000.0), popsize=6,
                         first_budget=6, max_budget=6)  # the explicit opt-out
    assert 1000.0 <= res.frequency_hz <= 1500.0


def test_action_of_inverts_the_action_mapping():
    machine = load_machine("round")
    band = trusted_band_hz(machine)
    spec = action_spec(machine, 16, None, band)
    x = np.random.default_rng(0).uniform(-1, 1, 17)
    tables, freqs = drives(spec, machine, x[None])
    np.testing.assert_allclose(action_of(spec, machine, tables[0], freqs[0]), x, atol=1e-9)
    # a drive not made of knots maps to its samples at the knots' phases, the frequency clipped to the band
    sine = shape_table("sine", machine.flat["actuator.v_min"], machine.flat["actuator.v_max"])
    a = action_of(spec, machine, sine, 10 * band[1])
    assert a[-1] == 1.0  # the frequency, clipped to the band's top
    assert a[0] == pytest.approx(-1.0) and a[8] == pytest.approx(1.0)  # the sine's trough and crest


def test_a_band_limited_search_returns_a_drive_with_nothing_above_the_band():
    """With `band_limit` (the default) every candidate is cut to the trusted band's top (the
    fundamental AND its harmonics); the result's table and its score are those of the cut drive, and
    at a frequency where harmonics above the band are possible the uncut search's drive holds some.
    A number cuts at that frequency."""
    m = load_machine("round")
    hi = trusted_band_hz(m)[1]
    common = {"n_knots": 8, "freq": 300.0, "popsize": 8, "first_budget": 64, "max_budget": 64, "seed": 1}
    cut = optimise_knots(m, **common)
    free = optimise_knots(m, band_limit=False, **common)
    assert cut.band_hi == hi and free.band_hi is None
    low = optimise_knots(m, band_limit=450.0, **common)
    assert low.band_hi == 450.0 and out_of_band_fraction(low.table(m), 300.0, 450.0) < 1e-12
    assert np.ptp(low.table(m)) > 10.0  # the fundamental is left: a drive, not its mean
    assert out_of_band_fraction(cut.table(m), 300.0, hi) < 1e-12
    assert out_of_band_fraction(free.table(m), 300.0, hi) > 1e-3
    again = evaluate_table(m, cut.table(m), 300.0)["reward_speed_m_s"]
    assert cut.metrics["reward_speed_m_s"] == pytest.approx(again, rel=1e-12)


@pytest.mark.parametrize("bad", ["yes", "300", [300.0], 0, -5.0, float("nan"), np.float32("nan"), np.array(True)])
def test_a_band_limit_that_is_not_a_frequency_is_refused_as_the_env_refuses_it(bad):
    with pytest.raises(InputError, match="band_limit must be"):
        optimise_knots(load_machine("round"), 8, freq=300.0, popsize=8, first_budget=8, max_budget=8,
                       band_limit=bad)


def test_a_search_through_a_long_hold_never_returns_a_drive_the_hold_cannot_play():
    """A command held for 1 ms carries nothing at or above 500 Hz: a fixed frequency there is one line
    (it was searched, every candidate scored as a constant), bounds wholly above it too, and a free
    frequency search ends below it (its top at the band's 706 Hz used to be searched)."""
    from worm_env.command_filter import CommandFilter

    m = load_machine("round")
    filt = CommandFilter(trusted_band_hz(m)[1], 1e-3)
    common = dict(popsize=8, first_budget=8, max_budget=8, band_limit=False, command_filter=filt)
    with pytest.raises(InputError, match="optimise_knots: freq: 600 Hz is at or above .* 500 Hz"):
        optimise_knots(m, 8, freq=600.0, **common)
    with pytest.raises(InputError, match="optimise_knots: freq_bounds: the band"):
        optimise_knots(m, 8, freq=None, freq_bounds=(520.0, 700.0), **common)
    x0 = np.r_[-np.cos(2 * np.pi * np.arange(8) / 8), 1.0]  # a sine at the top of the bounds
    res = optimise_knots(m, 8, freq=None, freq_bounds=(300.0, 700.0), x0=x0, sigma0=0.01, **common)
    assert 300.0 <= res.frequency_hz < 500.0
    assert np.ptp(res.table(m)) > 10.0  # scored as the drive it is, not its mean


def test_a_band_limit_of_none_is_the_default_cut():
    m = load_machine("round")
    res = optimise_knots(m, 8, freq=300.0, popsize=8, first_budget=8, max_budget=8, band_limit=None)
    assert res.band_hi == trusted_band_hz(m)[1]


@pytest.mark.parametrize("rate", [20000.0, 5000.0])
def test_a_search_through_the_command_filter_predicts_what_the_voltage_mode_does(rate):
    """`command_filter` scores each drive as the voltage mode's hold and filter pass it once settled
    (each harmonic times their gains). The voltage env, fed the optimum's command sample by sample at
    the control rate through its causal filter (a separate implementation: a state space integrated
    step by step), must crawl at the speed the search predicted, at 20 kHz and at the closed-loop
    study's 5 kHz (without the hold's gain the prediction was 4 % high there)."""
    import jax
    import jax.numpy as jnp

    from worm_env import core
    from worm_env.command_filter import periodic_response
    from worm_env.precision import float64
    from worm_env.waveforms import band_limited
    from worm_pipe.agents.trajopt import knots_drive

    m = load_machine("round")
    freq = 500.0
    n = int(0.1 * rate)  # the evaluator's 50 ms settling, then its 50 ms window
    params = core.make_env_params(machine=m, action_mode="voltage", control_rate_hz=rate, max_episode_steps=n)
    filt = core.command_filter_of(params.spec)
    assert filt.corner_hz == trusted_band_hz(m)[1] and filt.hold_s == 1.0 / rate
    res = optimise_knots(m, 8, freq=freq, band_limit=False, command_filter=filt, popsize=8, first_budget=32,
                         max_budget=32, seed=0)
    assert res.command_filter == filt
    command = knots_drive(m, res.knots, freq)
    with float64():
        passed = np.asarray(periodic_response(jnp.asarray(command), freq, filt, 0.0, 150.0))
    np.testing.assert_allclose(res.table(m), passed, atol=1e-9)
    assert out_of_band_fraction(command, freq, filt.corner_hz) > 1e-3  # the command itself is not band-limited

    # the policy's best rendition of the command: its harmonics below the hold's Nyquist, sampled
    with float64():
        playable = np.asarray(band_limited(jnp.asarray(command), freq, 0.5 * rate * (1 - 1e-9), -1e9, 1e9))
    phase = (np.arange(n) * freq / rate) % 1.0
    volts = np.clip(np.interp(phase, np.arange(257) / 256, np.append(playable, playable[0])), 0.0, 150.0)
    _, state = core.reset(params, jax.random.PRNGKey(0))

    def body(s, a):
        _, s, _, _, info = core.step(params, s, a[None], jax.random.PRNGKey(0))
        return s, info["advance_m"] - info["regress_m"]

    _, net = jax.lax.scan(body, state, jnp.asarray(volts / 75.0 - 1.0, jnp.float32))
    measured = float(np.sum(np.asarray(net, float)[n // 2:])) / 0.05
    assert measured == pytest.approx(res.metrics["reward_speed_m_s"], rel=0.003)  # unfiltered at 20 kHz: 9.5 % off
