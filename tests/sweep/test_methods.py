"""The adapter: its drives equal direct calls of the project's functions; its power is the charge energy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from worm_pipe.sweep import methods


def test_power_of_a_sine_below_the_slew_limit_is_c_vmax2_f(round_cfg):
    # 300 Hz, 0-150 V: peak slope pi f 150 = 1.4e5 V/s < 2.5e5 V/s, so the stack follows the command and
    # the charge energy C * sum V |dV| over a cycle is C * 2 * int_0^Vmax V dV = C Vmax^2 (independent of the env)
    from worm_env.waveforms import shape_table

    table = shape_table("sine", 0.0, 150.0)
    power = methods.drive_power_w(round_cfg, table, 300.0)
    assert power == pytest.approx(1.5e-6 * 150.0**2 * 300.0, rel=2e-3)


def test_slew_limit_lowers_the_power_below_c_vmax2_f(round_cfg):
    from worm_env.waveforms import shape_table

    f = 3000.0  # far above the 530 Hz slew limit of the full swing: the stack swings less than 150 V
    assert methods.drive_power_w(round_cfg, shape_table("sine", 0.0, 150.0), f) < 0.6 * 1.5e-6 * 150.0**2 * f


def test_no_power_for_a_linear_motor():
    assert math.isnan(methods.drive_power_w(methods.load_machine("linear_motor"), np.full(256, 1.0), 100.0))


def test_best_sine_equals_a_direct_best_tuned_call(round_cfg):
    from worm_pipe.agents.baselines import best_tuned

    cfg = methods.with_values(round_cfg, {"m1": 0.006})
    env = methods.check_env_options({"regress_weight": 0.5})
    metrics, table, freq = methods.run_drive(cfg, "best_sine", {"freqs": [300.0, 400.0]}, env, seed=0)
    direct = best_tuned(round_cfg.with_values({"m1": 0.006}), "sine", grid=(300.0, 400.0), regress_weight=0.5)
    for key in ("reward_speed_m_s", "speed_m_s", "frequency_hz", "regress_per_cycle_m"):
        assert metrics[key] == direct[key]
    assert freq == direct["frequency_hz"] and len(table) == 256
    assert metrics["speed_per_watt"] == pytest.approx(metrics["speed_m_s"] / metrics["power_w"])


def test_non_finite_metrics_are_a_trial_error(round_cfg):
    bad = {"reward_speed_m_s": math.nan, "speed_m_s": math.inf, "frequency_hz": 500.0}
    with pytest.raises(methods.TrialError, match="diverged"):
        methods.finish_metrics(round_cfg, bad, np.zeros(256), 500.0)


def test_machine_keys_cover_the_schema(round_cfg):
    keys = methods.machine_keys(round_cfg)
    for name in ("m1", "actuator.gain", "bristles.count", "front.static_bwd", "rear.viscous",
                 "terms.incline.angle_deg", "terms.bristle_compliance.stiffness"):
        assert name in keys
    assert "actuator.force_constant" not in keys  # a linear motor's key, not a piezo's


def test_trials_carry_the_trusted_band_and_stay_in_it(round_cfg):
    from worm_env.trusted import trusted_band_hz

    cfg = methods.with_values(round_cfg, {"bristles.count": 2, "m1": 0.006})  # a lower band than the preset's
    lo, hi = trusted_band_hz(cfg.flat, cfg.bristle_type)
    env = methods.check_env_options({})
    metrics, _, freq = methods.run_drive(cfg, "best_sine", {"freqs": [300.0, 1000.0, 3000.0]}, env, seed=0)
    assert (metrics["trusted_band_lo_hz"], metrics["trusted_band_hi_hz"]) == (lo, hi)
    assert lo <= freq <= hi and metrics["in_trusted_band"] == 1.0
    opt_env = methods.check_env_options({"freq_action": True, "n_knots": 4})
    metrics, _, freq = methods.run_drive(cfg, "trajopt", {"popsize": 6, "first_budget": 12, "max_budget": 12},
                                         opt_env, seed=0)
    assert lo <= freq <= hi * (1 + 1e-9) and metrics["in_trusted_band"] == 1.0
    assert metrics["out_of_band_power"] < 1e-9  # cut as the env cuts: every harmonic inside the band too


def test_a_row_says_how_much_of_its_drive_lies_above_the_band(round_cfg):
    """`out_of_band_power`: none for the sine, some for a sawtooth played as named."""
    env = methods.check_env_options({})
    sine, _, _ = methods.run_drive(round_cfg, "best_sine", {"freqs": [300.0]}, env, seed=0)
    saw, _, _ = methods.run_drive(round_cfg, "best_sine", {"freqs": [300.0], "shape": "sawtooth"}, env, seed=0)
    assert sine["out_of_band_power"] < 1e-12 < 0.01 < saw["out_of_band_power"] < 1.0


def test_a_spec_that_opts_out_gets_its_grid_and_the_flag(round_cfg):
    env = methods.check_env_options({"allow_untrusted_freq": True})
    metrics, _, freq = methods.run_drive(round_cfg, "best_sine", {"freqs": [2000.0, 3000.0]}, env, seed=0)
    assert freq >= 2000.0 / 1.1 and metrics["in_trusted_band"] == 0.0  # the rigid model's fast regime, flagged
    fixed = methods.check_env_options({"frequency_hz": 1000.0, "n_knots": 4})
    with pytest.raises(methods.InputError, match="outside the band"):  # a fixed frequency outside: refused
        methods.run_drive(round_cfg, "trajopt", {"popsize": 6, "first_budget": 6, "max_budget": 6}, fixed, seed=0)
