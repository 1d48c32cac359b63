"""The closed-loop study's measurements: the band-power share and the drive runner."""

import jax.numpy as jnp
import numpy as np
import pytest

from worm_pipe.benchmarks.closed_loop import closed_loop_drive, dominant_hz, high_band_power, spectrum_difference


@pytest.mark.parametrize("freq, share", [(300.0, 0.0), (1200.0, 1.0)])
def test_high_band_power_of_pure_tones(freq, share):
    t = np.arange(1000) / 5000.0
    assert high_band_power(75 + 75 * np.sin(2 * np.pi * freq * t), 5000.0, 524.0) == pytest.approx(share, abs=1e-6)


def test_dominant_frequency_of_a_tone_with_a_harmonic():
    t = np.arange(1000) / 5000.0
    v = np.sin(2 * np.pi * 185.0 * t) + 0.3 * np.sin(2 * np.pi * 370.0 * t)
    assert dominant_hz(v, 5000.0) == pytest.approx(185.0, abs=5000.0 / 1000)


def test_the_spectrum_difference_ignores_phase_and_sees_frequency():
    """A whole number of periods shifted in time: the RMS difference is large, the spectra the same."""
    t = np.arange(1000) / 5000.0
    tone = lambda f, phase=0.0: 75 + 75 * np.sin(2 * np.pi * f * t + phase)  # noqa: E731
    shifted = tone(615.0, 2.0)  # 615 Hz: a whole number of periods in the 0.2 s record
    assert np.sqrt(np.mean((shifted - tone(615.0)) ** 2)) > 50.0
    assert spectrum_difference(shifted, tone(615.0)) < 1e-9
    assert spectrum_difference(tone(300.0), tone(615.0)) == pytest.approx(np.sqrt(2.0), rel=1e-6)


def test_a_constant_command_does_not_crawl():
    """A policy whose output is constant holds the stack still: no advance after settling (on the rigid
    seed machine, whose blocks stop dead; compliant bristles keep relaxing for longer)."""
    from worm_env.core import make_env_params

    env = {"machine": "seed", "action_mode": "voltage", "control_rate_hz": 5000.0, "position_history": 8,
           "sensor_noise_m": 1e-8}
    obs_dim, hidden = make_env_params(**env).spec.obs_dim, 4  # 3 + 2 * 8, and the command filter's 4
    zero = lambda a, b: {"w": jnp.zeros((a, b)), "b": jnp.zeros(b)}  # noqa: E731
    last = {"w": jnp.zeros((hidden, 1)), "b": jnp.array([0.3])}
    policy = {"pi": [zero(obs_dim, hidden), last], "vf": [zero(obs_dim, 1)], "log_std": jnp.zeros(1)}
    out = closed_loop_drive(policy, env, "seed", seed=0, settle_s=0.01, window_s=0.01)
    assert abs(out["speed_m_s"]) < 1e-7 and len(out["volt"]) == 50
    assert np.ptp(out["volt"]) == pytest.approx(0.0, abs=1e-3)  # the stack sits at its held command


@pytest.mark.slow  # about 80 s on 2 cores: a tiny training and nine tiny searches
def test_a_tiny_study_has_every_reference_and_scores_the_nominal_design_on_every_machine():
    """The filter is the policy's on every machine; through it the sine tuned near the band's top is
    slower than the one cut to the band (the filter costs amplitude there: 0.71 at the corner); the
    nominal design is designed once and scored on every machine, and crawls on the stiffest."""
    from worm_pipe.benchmarks.closed_loop import study

    res = study(4096, 64, 0, progress=lambda _m: None)
    assert res["nominal_design"]["reward_speed_m_s"] > 0
    for row in res["machines"]:
        corner = row["command_filter_hz"]
        assert corner == pytest.approx(row["trusted_band_hz"][1])
        if row["sine_tuned_hz"] > 0.8 * corner:
            assert row["sine_filtered_m_s"] < 0.97 * row["sine_tuned_m_s"]
        assert row["nominal_design_hz"] == res["nominal_design"]["frequency_hz"]
        assert {"optimum_filtered_m_s", "optimum_filtered_out_of_band_power", "closed_loop_over_nominal_design",
                "high_band_power", "spectrum_diff_from_first"} <= set(row)
        for name in ("optimum", "optimum_filtered"):  # the better of CMA-ES and the sine it started from
            assert row[f"{name}_from"] in ("cma-es", "sine")
            assert row[f"{name}_m_s"] >= row[f"sine_{'tuned' if name == 'optimum' else 'filtered'}_m_s"]
    assert res["machines"][-1]["nominal_design_m_s"] > 0  # the stiffest machine crawls with the nominal drive
