"""The voltage mode's command filter against scipy's, and what it does to the env's fast drives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import signal

from worm_env import command_filter, core, precision

CORNER = 524.0


def _causal(u, dt_step: float, n_sub: int, x0=None):
    """The stack's command at every sub-step's midpoint for the held commands `u` (no clip)."""
    x = command_filter.rest_state(0.0) if x0 is None else x0
    out = []
    for ui in u:
        y, x = command_filter.filter_step(CORNER, dt_step, n_sub, x, float(ui), -1e9, 1e9)
        out.append(np.asarray(y))
    return np.concatenate(out)


def test_the_filter_step_is_scipy_s_butterworth_under_a_held_command():
    """Exact discretisation: scipy's lsim with a zero-order hold on butter(4) gives the same output."""
    dt, n_sub = 2e-4, 8
    u = np.random.default_rng(0).uniform(0.0, 150.0, 120)
    with precision.float64():
        y = _causal(u, dt, n_sub)
    b, a = signal.butter(command_filter.ORDER, 2 * np.pi * CORNER, analog=True)
    h = dt / n_sub / 2  # a grid through every sub-step's midpoint
    t = np.arange(len(u) * n_sub * 2 + 1) * h
    _, ref, _ = signal.lsim((b, a), u[np.minimum((t / dt + 1e-9).astype(int), len(u) - 1)], t, interp=False)
    np.testing.assert_allclose(y, ref[1::2][: y.size], atol=1e-8)


def test_gain_is_scipy_s_and_minus_3_db_at_the_corner():
    b, a = signal.butter(command_filter.ORDER, 2 * np.pi * CORNER, analog=True)
    f = np.array([50.0, 262.0, 524.0, 1048.0, 1572.0, 5000.0])
    _, ref = signal.freqs(b, a, 2 * np.pi * f)
    with precision.float64():
        np.testing.assert_allclose(np.asarray(command_filter.gain(f, CORNER)), ref, rtol=1e-9)
        assert abs(complex(command_filter.gain(CORNER, CORNER))) == pytest.approx(2 ** -0.5)


def test_a_held_voltage_is_passed_unchanged_from_rest():
    with precision.float64():
        y = _causal(np.full(5, 75.0), 1e-4, 4, x0=command_filter.rest_state(75.0))
    np.testing.assert_allclose(y, 75.0, atol=1e-9)


def test_the_periodic_response_is_the_causal_filter_once_settled():
    """A 400 Hz square wave filtered cycle after cycle ends where `periodic_response` says."""
    n, f = 256, 400.0
    table = np.where(np.arange(n) < n // 2, 150.0, 0.0)
    with precision.float64():
        y = _causal(np.tile(table, 30), 1.0 / (f * n), 1)[-n:]
        per = np.asarray(command_filter.periodic_response(jnp.asarray(table), f,
                                                          command_filter.CommandFilter(CORNER), -1e9, 1e9))
    assert np.max(np.abs(y - per)) < 0.01  # volts, of a 150 V swing
    assert per.max() > 150.0  # the square's fundamental overshoots the rails, which the env's clip removes


def _square_record(band_limit, f_hz: float, rate: float = 20000.0, n: int = 2000):
    """Stack voltage and advance per step of a full-swing square command at `f_hz` from rest on `seed`."""
    params = core.make_env_params(machine="seed", action_mode="voltage", control_rate_hz=rate,
                                  band_limit=band_limit, max_episode_steps=n)
    _, state = core.reset(params, jax.random.PRNGKey(0))
    acts = jnp.asarray(np.sign(np.sin(2 * np.pi * f_hz * np.arange(n) / rate + 1e-3)), jnp.float32)

    def body(s, a):
        _, s, _, _, info = core.step(params, s, a[None], jax.random.PRNGKey(0))
        return s, (s.sim.volt, info["advance_m"])

    _, (volt, adv) = jax.lax.scan(body, state, acts)
    half = n // 2
    return np.asarray(volt)[half:], float(np.sum(np.asarray(adv)[half:])) / (half / rate)


def test_the_filter_takes_the_fast_vibration_away_and_keeps_the_band():
    """Unfiltered, a 2 kHz square command crawls faster than any drive in the band (the rigid model's
    artefact); through the default filter its stack voltage barely moves and nor does the machine,
    while a 400 Hz square keeps its full swing and most of its speed."""
    v_raw, s_raw = _square_record(False, 2000.0)
    v_cut, s_cut = _square_record(None, 2000.0)
    assert np.ptp(v_raw) > 50.0 and s_raw > 0.015
    assert np.ptp(v_cut) < 2.0 and abs(s_cut) < 0.001
    v_slow, s_slow = _square_record(None, 400.0)
    _, s_slow_raw = _square_record(False, 400.0)
    assert np.ptp(v_slow) == pytest.approx(150.0, abs=0.01) and s_slow > 0.8 * s_slow_raw


def test_the_hold_s_gain_is_a_held_sine_s_fundamental():
    """A sine sampled every T and held: its fundamental is sinc(f T) of the sine's, delayed by T / 2."""
    f, hold, n = 625.0, 2e-4, 80000  # 8 holds a period; 10 periods, 1000 midpoints a hold
    t = (np.arange(n) + 0.5) / (n * f) * 10
    held = np.sin(2 * np.pi * f * np.floor(t / hold) * hold)
    c = 2 * np.mean(held * np.exp(-2j * np.pi * f * t))  # the held signal's fundamental (complex, sin -> -1j)
    with precision.float64():
        g = complex(command_filter.CommandFilter(1e9, hold).gain(f))  # a corner far above: the hold alone
    assert c == pytest.approx(-1j * g, abs=1e-5)  # the hold alone takes 2.5e-2 off


@pytest.mark.parametrize("corner, hold", [(0.0, 0.0), (-5.0, 0.0), (float("nan"), 0.0), (True, 0.0), ("700", 0.0),
                                          (700.0, -1e-4), (700.0, float("inf"))])
def test_a_command_filter_needs_a_positive_corner_and_a_hold_of_zero_or_more(corner, hold):
    from worm_env.errors import InputError

    with pytest.raises(InputError, match="command filter"):
        command_filter.CommandFilter(corner, hold)


def test_the_filtered_observation_carries_the_filter_s_state():
    """The filter's state is the controller's own memory: it is observed (4 more entries, 0 at the
    mid-range rest), so two histories that reach the same stack voltage but differ in the filter are
    told apart; without the filter the observation is as before."""
    plain = core.make_env_params(machine="seed", action_mode="voltage", band_limit=False)
    filt = core.make_env_params(machine="seed", action_mode="voltage")
    assert filt.spec.obs_dim == plain.spec.obs_dim + command_filter.ORDER
    obs0, state = core.reset(filt, jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(obs0[-command_filter.ORDER:]), [0.0, 0.0, 0.0, -1.0], atol=1e-6)
    obs1, state, *_ = core.step(filt, state, jnp.ones(1), jax.random.PRNGKey(0))
    assert not np.allclose(np.asarray(obs1[-command_filter.ORDER:]), np.asarray(obs0[-command_filter.ORDER:]))
    assert obs1.shape == (filt.spec.obs_dim,)


def test_a_drive_at_or_above_the_hold_s_nyquist_frequency_is_refused():
    """A command held for 1 ms carries no drive at or above 500 Hz: `periodic_response` used to score
    such a drive as its mean (a constant); now it is one line. Below it a drive is a drive."""
    from worm_env.errors import InputError

    filt = command_filter.CommandFilter(CORNER, 1e-3)
    assert filt.nyquist_hz == 500.0 and command_filter.CommandFilter(CORNER).nyquist_hz == float("inf")
    table = np.where(np.arange(256) < 128, 150.0, 0.0)
    for f in (500.0, 600.0, np.array([100.0, 632.0])):
        with pytest.raises(InputError, match="hold Nyquist frequency 500 Hz") as exc:
            command_filter.periodic_response(table, f, filt, 0.0, 150.0)
        assert "\n" not in str(exc.value)
    with precision.float64():
        below = np.asarray(command_filter.periodic_response(table, 499.0, filt, 0.0, 150.0))
        traced = jax.jit(lambda f: command_filter.periodic_response(jnp.asarray(table), f, filt, 0.0, 150.0))
        np.testing.assert_allclose(np.asarray(traced(499.0)), below, atol=1e-9)  # under a trace: not checked
    assert np.ptp(below) > 10.0


def test_a_frequency_search_keeps_below_the_hold_s_nyquist_frequency():
    """`playable_band`: the band's top moved just below the hold's Nyquist frequency; a band wholly at
    or above it is one line; without a hold the band is kept."""
    from worm_env.errors import InputError

    filt = command_filter.CommandFilter(CORNER, 1e-3)
    lo, hi = filt.playable_band(50.0, 706.0, "best_tuned")
    assert lo == 50.0 and 499.99 < hi < 500.0
    assert filt.playable_band(50.0, 400.0, "x") == (50.0, 400.0)
    assert command_filter.CommandFilter(CORNER).playable_band(50.0, 706.0, "x") == (50.0, 706.0)
    with pytest.raises(InputError, match="best_tuned: the band .* hold Nyquist frequency 500 Hz"):
        filt.playable_band(500.0, 706.0, "best_tuned")
