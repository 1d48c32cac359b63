"""Error metrics on known arrays and the noise-floor estimator on synthetic noise."""

import numpy as np
import pytest

from worm_pipe.sysid import metrics


def test_known_values():
    m = np.array([1.0, 2.0, 3.0, 4.0])
    p = np.array([1.0, 2.0, 3.0, 5.0])
    assert metrics.rmse(m, p) == pytest.approx(0.5)
    assert metrics.nrmse(m, p) == pytest.approx(0.5 / np.std(m))
    assert metrics.relative_error_pct(m, p) == pytest.approx(100.0 / np.sqrt(30.0))
    assert metrics.rss(m, p) == pytest.approx(1.0)


def test_perfect_prediction_is_zero_and_mean_prediction_is_one():
    m = np.sin(np.linspace(0, 6, 200))
    assert metrics.nrmse(m, m) == 0.0
    assert metrics.nrmse(m, np.full_like(m, m.mean())) == pytest.approx(1.0)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="shape"):
        metrics.rmse([1, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="constant"):
        metrics.nrmse([2, 2, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="zero"):
        metrics.relative_error_pct([0, 0], [1, 2])


def test_bic_formula_and_penalty():
    n, rss = 1000, 2.5
    assert metrics.bic_gaussian(rss, n, 3) == pytest.approx(n * np.log(rss / n) + 3 * np.log(n))
    # one more parameter must buy more than ln(n)/n relative RSS reduction
    assert metrics.bic_gaussian(rss, n, 4) - metrics.bic_gaussian(rss, n, 3) == pytest.approx(np.log(n))
    with pytest.raises(ValueError):
        metrics.bic_gaussian(float("nan"), n, 3)


@pytest.mark.parametrize("order", [2, 3, 4])
def test_noise_floor_recovers_white_noise_on_smooth_signal(order):
    rng = np.random.default_rng(0)
    t = np.arange(20000) * 1e-3
    sigma = 1e-3
    x = 0.5 * np.sin(2 * np.pi * 0.7 * t) + 0.1 * t**2 + sigma * rng.standard_normal(t.size)
    assert metrics.noise_floor(x, order=order) == pytest.approx(sigma, rel=0.05)


def test_noise_floor_ignores_bang_bang_and_pulses():
    rng = np.random.default_rng(1)
    dt = 1e-3
    acc = np.where((np.arange(25000) // 500) % 2 == 0, 2.0, -2.0)  # bang-bang acceleration
    v = np.cumsum(acc) * dt
    x = np.cumsum(v) * dt
    x[::997] += 1e-3  # sparse outliers
    sigma = 2e-8
    noisy = x + sigma * rng.standard_normal(x.size)
    assert metrics.noise_floor(noisy) == pytest.approx(sigma, rel=0.1)
    # the non-robust estimate is ruined by the outliers: the robust default is what matters
    assert metrics.noise_floor(noisy, robust=False) > 10 * sigma


def test_noise_floor_of_quantised_motion_is_about_step_over_sqrt12():
    step = 5e-8  # the EMPS encoder resolution in metres
    t = np.arange(25000) * 1e-3
    q = np.round(0.01 * np.sin(2 * np.pi * t / 10.0) / step) * step
    assert metrics.noise_floor(q) == pytest.approx(step / np.sqrt(12), rel=0.2)


def test_offset_free_rmse_ignores_each_columns_offset_and_nothing_else():
    x = np.column_stack([np.linspace(0, 1e-4, 100), np.sin(np.arange(100))])
    assert metrics.rmse_offset_free(x, x + np.array([5e-4, -2.0])) < 1e-15
    tilt = np.outer(np.linspace(-1, 1, 100), [1e-8, 0.0])  # a drift is an error, mean zero
    assert metrics.rmse_offset_free(x, x + tilt) == pytest.approx(np.sqrt(np.mean(tilt**2)))
