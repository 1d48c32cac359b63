"""Env option checks through the public constructors (issue 10): arbitrary options give an env or
the project's one error (`worm_env.errors.InputError`) naming the option, never another exception.

The checks themselves live in worm_env/env.py (issue 8); several cases below fail until they land
there (max_dt=0 ZeroDivisionError, negative max_dt, n_knots=1, regress_weight=nan, samples_per_cycle=1,
max_episode_steps=-1)."""

from __future__ import annotations

import math

import gymnasium as gym
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import worm_env  # noqa: F401  (registers WormPipe-v0)
from worm_env.env import WormPipeEnv
from worm_env.errors import InputError

BAD = [
    ("max_dt", 0.0), ("max_dt", -1e-6), ("max_dt", math.nan), ("n_knots", 1), ("n_knots", 0),
    ("regress_weight", math.nan), ("regress_weight", math.inf), ("samples_per_cycle", 1),
    ("max_episode_steps", -1), ("max_episode_steps", 0), ("frequency_hz", 0.0), ("frequency_hz", -5.0),
    ("cycles_per_step", 0), ("control_rate_hz", 0.0), ("freq_bounds", (100.0, 50.0)), ("energy_weight", math.nan),
    ("dtype", "float16"), ("action_mode", "torque"), ("machine", ""),
    # sizes that used to be accepted and exhaust the memory or hang in one step
    ("samples_per_cycle", 1e10), ("max_dt", 1e-300), ("frequency_hz", 1e-300), ("n_knots", 10**6),
    ("freq_bounds", (1e-300, 10.0)),
]


@pytest.mark.parametrize(("option", "value"), BAD)
def test_each_bad_option_is_an_input_error_naming_it(option, value):
    with pytest.raises(InputError, match=option if option != "machine" else "machine|empty"):
        WormPipeEnv(**{option: value})


def test_gym_make_passes_max_episode_steps():
    env = gym.make("WormPipe-v0", max_episode_steps=2)
    env.reset(seed=0)
    done = [env.step(env.action_space.sample())[3] for _ in range(2)]
    assert done == [False, True]


_values = st.one_of(st.none(), st.booleans(), st.integers(-3, 70), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=6), st.tuples(st.floats(-10, 3000), st.floats(-10, 3000)))
_options = st.dictionaries(st.sampled_from(sorted(set(worm_env.env.DEFAULTS) - {"randomise", "render_mode"})),
                           _values, max_size=3)


@given(opts=_options)
def test_arbitrary_options_give_an_env_or_an_input_error(opts):
    try:
        env = WormPipeEnv(**opts)
    except InputError:
        return
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_a_step_that_would_integrate_for_minutes_is_refused():
    with pytest.raises(InputError, match="sub-steps"):
        WormPipeEnv(frequency_hz=1.0, samples_per_cycle=4096, cycles_per_step=1000, max_dt=1e-9)


def _band(machine: str = "round") -> tuple[float, float]:
    from worm_env.config import load_machine
    from worm_env.trusted import trusted_band_hz

    cfg = load_machine(machine)
    return trusted_band_hz(cfg.flat, cfg.bristle_type)


@pytest.mark.parametrize("machine", ["round", "rectangular"])
def test_frequency_action_maps_into_the_trusted_band_by_default(machine):
    lo, hi = _band(machine)
    env = WormPipeEnv(machine=machine, freq_action=True, max_episode_steps=2)
    assert (env.spec_.freq_lo, env.spec_.freq_hi) == (lo, hi)
    env.reset(seed=0)
    for end, expect in ((-1.0, lo), (1.0, hi)):
        info = env.step([0.0] * 16 + [end])[4]
        assert info["frequency_hz"] == pytest.approx(expect, rel=1e-5)


@pytest.mark.parametrize("bounds", [(250.0, 1500.0), (20.0, 400.0), (100.0, 4000.0)])
def test_bounds_outside_the_band_are_refused_with_one_line(bounds):
    with pytest.raises(InputError, match="trusted band") as exc:
        WormPipeEnv(freq_action=True, freq_bounds=bounds)
    msg = str(exc.value)
    assert "\n" not in msg and "allow_untrusted_freq" in msg and "freq_bounds" in msg


def test_opting_out_allows_untrusted_bounds_and_bounds_inside_need_no_opt_out():
    env = WormPipeEnv(freq_action=True, freq_bounds=(250.0, 1500.0), allow_untrusted_freq=True)
    assert (env.spec_.freq_lo, env.spec_.freq_hi) == (250.0, 1500.0)
    lo, hi = _band()
    inside = WormPipeEnv(freq_action=True, freq_bounds=[lo, hi])  # e.g. a run config's resolved band
    assert (inside.spec_.freq_lo, inside.spec_.freq_hi) == (lo, hi)
    import numpy as np

    arr = WormPipeEnv(freq_action=True, freq_bounds=np.array([100.0, 400.0]))  # an array is not "trusted"
    assert (arr.spec_.freq_lo, arr.spec_.freq_hi) == (100.0, 400.0)
    # a fixed frequency uses no bounds: old run configs with (250, 1500) still load
    assert WormPipeEnv(freq_bounds=(250.0, 1500.0)).spec_.frequency_hz == 500.0
    with pytest.raises(InputError, match="allow_untrusted_freq"):
        WormPipeEnv(allow_untrusted_freq="yes")
    with pytest.raises(InputError, match="freq_bounds"):
        WormPipeEnv(freq_bounds="band")


def test_band_limit_cuts_every_harmonic_of_the_waveform_above_the_band():
    """`band_limit=True` (the default) cuts at the trusted band's top, a number at that many Hz;
    `band_limit=False` keeps the knots' harmonics (a 16-knot waveform at 300 Hz holds some above 706 Hz)."""
    import jax.numpy as jnp

    from worm_env import core
    from worm_env.waveforms import out_of_band_fraction

    action = jnp.asarray(np.random.default_rng(0).uniform(-1.0, 1.0, 16))
    for limit, hi in ((None, _band()[1]), (True, _band()[1]), (1200.0, 1200.0)):
        params = core.make_env_params(**({} if limit is None else {"band_limit": limit}), frequency_hz=300.0)
        assert params.spec.band_hi == pytest.approx(hi)
        table, freq = core.action_to_drive(params.spec, action, 0.0, 150.0)
        assert out_of_band_fraction(np.asarray(table), float(freq), hi) < 1e-10
        assert np.ptp(np.asarray(table)) > 10.0  # a drive, not the mean alone
    free = core.make_env_params(frequency_hz=300.0, band_limit=False)
    table, _ = core.action_to_drive(free.spec, action, 0.0, 150.0)
    assert free.spec.band_hi == 0.0 and out_of_band_fraction(np.asarray(table), 300.0, _band()[1]) > 1e-3
    env = WormPipeEnv(band_limit=True, frequency_hz=300.0)
    env.reset(seed=0)
    obs, reward, *_ = env.step(np.asarray(action, np.float32))
    assert env.observation_space.contains(obs) and np.isfinite(reward)


@pytest.mark.parametrize("bad", ["yes", -5.0, 0.0, float("nan"), float("inf"), [700.0]])
def test_a_band_limit_that_is_not_a_frequency_is_one_line(bad):
    with pytest.raises(InputError, match="band_limit must be"):
        WormPipeEnv(band_limit=bad)


def test_band_limit_default_resolves_by_mode_and_opt_out():
    """Not given: the band's top in either mode (a cut in the waveform mode, the command filter's
    corner in the voltage mode); none where `allow_untrusted_freq` opts out of the band (a cut at its
    top would erase the drives above it)."""
    from worm_env.core import resolve_options

    assert resolve_options()["band_limit"] is True
    assert resolve_options(action_mode="voltage")["band_limit"] is True
    assert resolve_options(allow_untrusted_freq=True)["band_limit"] is False
    assert resolve_options(allow_untrusted_freq=True, band_limit=True)["band_limit"] is True
    assert WormPipeEnv(action_mode="voltage").spec_.band_hi == pytest.approx(_band()[1])
    assert WormPipeEnv(action_mode="voltage", band_limit=False).spec_.band_hi == 0.0


@pytest.mark.parametrize("opts", [{"frequency_hz": 1000.0},
                                  {"frequency_hz": 300.0, "band_limit": 250.0},
                                  {"freq_action": True, "freq_bounds": [800.0, 900.0], "allow_untrusted_freq": True,
                                   "band_limit": True},
                                  {"freq_action": True, "band_limit": 300.0},
                                  {"freq_action": True, "freq_bounds": [100.0, 5000.0], "allow_untrusted_freq": True,
                                   "band_limit": True}])
def test_a_drive_above_the_cut_is_one_line(opts):
    """A frequency above the cut would leave the mean alone, a drive that cannot crawl: refused, for a
    fixed frequency and for a frequency action whose range reaches above the cut (a dead part)."""
    with pytest.raises(InputError, match="above the band_limit cut"):
        WormPipeEnv(**opts)


@pytest.mark.parametrize("machine", ["round", "seed", "rectangular"])
def test_the_band_top_keeps_its_fundamental_in_float32(machine):
    """The frequency action at its top (u = 1, where PPO's clipped actions land) is the band-top sine's
    frequency; in float32 it lands a few 1e-8 above the cut, which once cut the fundamental itself
    (a constant drive) on `round` (found by a new-user pass, session 29)."""
    from worm_env import core

    params = core.make_env_params(machine=machine, freq_action=True)
    assert params.spec.dtype == "float32"
    knots = -np.cos(2 * np.pi * np.arange(16) / 16)
    for u in (1.0, 0.99999):
        table, freq = core.action_to_drive(params.spec, jnp.asarray(np.r_[knots, u], jnp.float32), 0.0, 150.0)
        assert np.ptp(np.asarray(table)) > 100.0 and float(freq) == pytest.approx(params.spec.band_hi, rel=1e-4)


def test_a_drive_above_the_band_runs_where_the_band_is_opted_out():
    env = WormPipeEnv(frequency_hz=1000.0, band_limit=False)
    assert env.spec_.band_hi == 0.0 and env.spec_.frequency_hz == 1000.0


def test_flags_given_as_one_and_zero_are_stored_as_bools():
    """A run config written from the resolved options says `true`, not `1` (found by a new-user pass)."""
    from worm_env.core import resolve_options

    opts = resolve_options(freq_action=1, allow_untrusted_freq=0)
    assert opts["freq_action"] is True and opts["allow_untrusted_freq"] is False


@pytest.mark.parametrize(("opts", "match"), [
    ({"band_limit": 1e5}, "Nyquist frequency 10000 Hz"),  # 20 kHz control: no filter in all but name
    ({"band_limit": 10000.0}, "Nyquist frequency 10000 Hz"),  # at the Nyquist frequency itself
    ({"band_limit": 600.0, "control_rate_hz": 1000.0}, "Nyquist frequency 500 Hz"),
    ({"band_limit": 1e-3}, "below machine round's trusted band"),  # froze the machine (26 min to settle)
    ({"band_limit": 49.0}, "below machine round's trusted band"),
    ({"band_limit": 0.5, "allow_untrusted_freq": True}, "below 1 Hz"),  # the opt-out has a floor too
])
def test_a_voltage_mode_filter_corner_that_cannot_filter_is_one_line(opts, match):
    """The voltage mode's command filter corner (`band_limit` in Hz): below the control rate's Nyquist
    frequency (above it, it bounds nothing the held command carries) and inside the trusted band (or
    at least 1 Hz with `allow_untrusted_freq`); any positive number used to pass."""
    with pytest.raises(InputError, match=match) as exc:
        WormPipeEnv(action_mode="voltage", **opts)
    assert "\n" not in str(exc.value) and "band_limit" in str(exc.value)


@pytest.mark.parametrize(("opts", "corner"), [
    ({"band_limit": 9999.0}, 9999.0), ({"band_limit": 50.0}, 50.0),
    ({"band_limit": 400.0, "control_rate_hz": 1000.0}, 400.0),
    ({"band_limit": 10.0, "allow_untrusted_freq": True}, 10.0),
    ({"band_limit": 1.0, "allow_untrusted_freq": True}, 1.0),
    ({"control_rate_hz": 5000.0}, None), ({"band_limit": False, "control_rate_hz": 1000.0}, 0.0),
    ({"control_rate_hz": 1000.0}, None),  # the default corner (706 Hz) above the 500 Hz Nyquist frequency: kept
])
def test_a_voltage_mode_corner_below_the_nyquist_frequency_and_in_the_band_is_kept(opts, corner):
    env = WormPipeEnv(action_mode="voltage", **opts)
    assert env.spec_.band_hi == pytest.approx(_band()[1] if corner is None else corner)


@pytest.mark.parametrize("opts", [{"band_limit": 1e-3}, {"band_limit": 0.5, "frequency_hz": 1.0, "max_dt": 1e-4},
                                  {"freq_action": True, "band_limit": 20.0},
                                  {"freq_action": True, "freq_bounds": [2.0, 40.0], "allow_untrusted_freq": True,
                                   "band_limit": 1.0}])
def test_a_waveform_cut_below_the_drive_is_already_refused(opts):
    """The waveform mode needs no floor of its own: every drive frequency is at least 1 Hz, and a cut
    below the drive (fixed, or the frequency action's top) is the existing one-line refusal."""
    with pytest.raises(InputError, match="above the band_limit cut"):
        WormPipeEnv(**opts)


NUMPY_OPTIONS = [
    ("frequency_hz", np.float32(300.0), 300.0), ("frequency_hz", np.int64(300), 300),
    ("frequency_hz", np.float64(300.0), 300.0),  # a float subclass: it passed, but was stored as np.float64
    ("n_knots", np.int64(8), 8), ("cycles_per_step", np.int32(2), 2), ("samples_per_cycle", np.uint16(32), 32),
    ("max_episode_steps", np.int64(5), 5), ("regress_weight", np.float32(0.5), 0.5),
    ("energy_weight", np.float16(0.0), 0.0), ("max_dt", np.float64(2.5e-7), 2.5e-7),
    ("freq_action", np.True_, True), ("allow_untrusted_freq", np.False_, False),
    ("band_limit", np.True_, True), ("band_limit", np.False_, False), ("band_limit", np.float32(600.0), 600.0),
    ("band_limit", np.int64(600), 600), ("machine", np.str_("seed"), "seed"),
]


@pytest.mark.parametrize(("option", "value", "stored"), NUMPY_OPTIONS)
def test_numpy_scalars_are_options_stored_as_python_values(option, value, stored):
    """An option computed with NumPy works as the Python value would (it was refused: `np.float32`,
    `np.int64`, `np.bool_` failed `isinstance(v, int | float)` / `v is True`), and is stored as that
    Python value, so the resolved options stay YAML (worm-train's config.yaml); a NumPy bool stays a bool."""
    import yaml

    # gym.make takes max_episode_steps for its own TimeLimit (which wants a Python int): pass it to the env
    kw = {option: value}
    env = WormPipeEnv(**kw) if option == "max_episode_steps" else gym.make("WormPipe-v0", **kw)
    opts = env.unwrapped.options
    assert opts[option] == stored and type(opts[option]) is type(stored)
    assert yaml.safe_load(yaml.safe_dump({k: v for k, v in opts.items() if k != "machine" or isinstance(v, str)}))
    env.reset(seed=0)
    assert np.isfinite(env.step(env.action_space.sample())[1])


def test_numpy_options_of_the_voltage_mode_and_inside_containers_are_plain():
    import yaml

    from worm_env.core import resolve_options

    opts = resolve_options(action_mode=np.str_("voltage"), control_rate_hz=np.int64(5000),
                           position_history=np.int64(2), sensor_noise_m=np.float32(1e-8),
                           band_limit=np.float64(400.0), freq_bounds=(np.float32(100.0), np.int64(400)),
                           randomise={"scale": {"m1": [np.float32(0.8), np.float64(1.2)]}})
    assert opts["control_rate_hz"] == 5000 and type(opts["position_history"]) is int
    assert opts["freq_bounds"] == (100.0, 400) and type(opts["freq_bounds"][0]) is float
    assert type(opts["randomise"]["scale"]["m1"][1]) is float
    yaml.safe_dump(opts)  # every value a plain Python one (np.float64 used to make this raise)
    assert WormPipeEnv(**opts).spec_.band_hi == 400.0


def test_a_numpy_bool_band_limit_is_the_band_s_top_not_a_1_hz_cut():
    from worm_pipe.agents.trajopt import optimise_knots

    assert WormPipeEnv(band_limit=np.True_).spec_.band_hi == pytest.approx(_band()[1])
    assert WormPipeEnv(band_limit=np.False_, frequency_hz=1000.0).spec_.band_hi == 0.0
    from worm_env.config import load_machine

    for limit, hi in ((np.True_, _band()[1]), (np.float32(450.0), 450.0)):
        res = optimise_knots(load_machine("round"), 8, freq=300.0, popsize=8, first_budget=8, max_budget=8,
                             band_limit=limit)
        assert res.band_hi == pytest.approx(hi)


@pytest.mark.parametrize(("option", "value"), [
    ("frequency_hz", np.array(300.0)), ("frequency_hz", np.array([300.0])), ("frequency_hz", np.float64("nan")),
    ("frequency_hz", "300"), ("n_knots", np.float32(8.5)), ("n_knots", np.array([8])),
    ("band_limit", np.array([600.0])), ("band_limit", np.float32("inf")), ("regress_weight", np.complex128(1.0)),
    ("freq_action", np.array([1, 0])),  # was a bare ValueError (an array's truth value), not the one line
    ("freq_action", np.array([True])), ("freq_action", np.float64(0.5)), ("action_mode", np.array(["voltage"])),
])
def test_numpy_arrays_and_bad_numpy_values_are_still_the_one_line(option, value):
    with pytest.raises(InputError, match=f"^{option} must be") as exc:
        WormPipeEnv(**{option: value})
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("randomise", [
    {"scale": {"m1": [0.9]}}, {"scale": {"m1": 1.1}}, {"scale": {"m1": "ab"}}, {"scale": ["m1"]},
    {"scale": {"m1": [True, 1.1]}}, {"log_uniform": {"terms.bristle_compliance.stiffness": [3e3]}},
])
def test_a_badly_shaped_randomise_range_is_the_one_line(randomise):
    """One bound, a bare number, a string, a list for the mapping: each was a raw ValueError, TypeError
    or AttributeError from unpacking it (worm-train printed a traceback; a new-user pass)."""
    with pytest.raises(InputError, match=r"^randomise\.(scale|log_uniform)") as exc:
        WormPipeEnv(randomise=randomise)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize(("randomise", "match"), [
    ({"scale": {"m1": [1e-4, 1e-4]}}, "m1 = 5e-07 is outside"),  # diverged mid-training, after a checkpoint
    ({"scale": {"m1": [1e-4, 1.0]}}, "m1 = 5e-07 is outside"),  # the low end of a scale
    ({"scale": {"m2+m1": [1.0, 1e4]}}, "m2 = 50 is outside"),  # a shared factor: each of its parts
    ({"log_uniform": {"terms.bristle_compliance.stiffness": [1e-9, 1e5]}}, "stiffness = 1e-09"),  # the low end
])
def test_each_end_of_a_randomise_range_is_a_plausible_value(randomise, match):
    """Only log_uniform's high end was checked (as a whole machine); a scale range never was."""
    with pytest.raises(InputError, match=match) as exc:
        WormPipeEnv(randomise=randomise)
    assert "\n" not in str(exc.value) and "randomise" in str(exc.value)


def test_range_ends_that_cross_another_parameter_are_the_env_s_independent_draws():
    """kinetic <= static is a rule between two parameters the env draws on their own: a range end
    that crosses the other's nominal value is not refused (worm-design randomises calibrated
    intervals so, and their ends may cross where no joint draw does)."""
    WormPipeEnv(randomise={"scale": {"bristles.kinetic_fwd": [0.9, 1.5], "bristles.static_fwd": [0.6, 1.1]}})


def test_the_shipped_randomised_families_pass_the_range_check():
    from worm_env.core import load_env_config

    for name in ("randomised", "closed_loop"):
        assert WormPipeEnv(**load_env_config(name)).options["randomise"]
