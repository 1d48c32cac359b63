"""The stack-voltage estimate: noise level, corners kept, smooth stretches denoised, clean records kept."""

from __future__ import annotations

import numpy as np
import pytest

from worm_pipe.sysid import voltage


def _drive(n=6000, dt=1e-5):
    t = np.arange(n) * dt
    sine = 75.0 - 75.0 * np.cos(2 * np.pi * 300.0 * t)
    # a slew-limited trapezoid: ramps of 2.5e5 V/s with sharp corners
    tri = np.clip(np.abs(((t * 200.0) % 1.0) - 0.5) * 4.0 - 0.5, 0.0, 1.0) * 150.0
    return sine, tri


@pytest.mark.parametrize("sigma", [0.01, 0.045])
def test_noise_std_is_recovered_under_a_moving_drive(sigma):
    rng = np.random.default_rng(0)
    for v in _drive():
        est = voltage.noise_std(v + rng.normal(0.0, sigma, v.size))
        assert est == pytest.approx(sigma, rel=0.1)


def test_estimate_beats_the_record_and_keeps_corners():
    rng = np.random.default_rng(1)
    sine, tri = _drive()
    for v in (sine, tri):
        rec = v + rng.normal(0.0, 0.045, v.size)
        est, s, lam = voltage.estimate(rec)
        err = np.sqrt(np.mean((est - v) ** 2))
        assert err < 0.5 * 0.045, err  # at least 2x less error than the record
        assert s == pytest.approx(0.045, rel=0.1) and lam > 0
    corners = np.nonzero(np.abs(np.diff(tri, 2)) > 0.3)[0] + 1
    assert corners.size > 10
    rec = tri + rng.normal(0.0, 0.045, tri.size)
    est = voltage.estimate(rec)[0]
    # a 5 kHz low-pass alone rounds the corners by ~1 V; the estimate keeps them within ~0.2 V
    assert np.abs(est[corners] - tri[corners]).max() < 0.3


def test_clean_record_is_used_as_is_and_declared_noise_wins():
    sine, _ = _drive()
    est, s, lam = voltage.estimate(np.round(sine, 6))
    assert lam == 0.0 and np.array_equal(est, np.round(sine, 6))
    rec = sine + np.random.default_rng(2).normal(0.0, 0.045, sine.size)
    assert voltage.estimate(rec, sigma=0.02)[1] == 0.02
