"""Residual analysis finds what a synthetic residual depends on; whiteness test works both ways."""

import json

import numpy as np
import pytest
from scipy import signal as sps

from worm_pipe.sysid import residuals


@pytest.fixture
def rng():
    return np.random.default_rng(42)


def test_whiteness_accepts_white_noise(rng):
    res = residuals.ljung_box(rng.standard_normal(5000), lags=20)
    assert res.white and res.p_value > 0.05


def test_whiteness_rejects_coloured_noise(rng):
    e = rng.standard_normal(5000)
    ar1 = sps.lfilter([1.0], [1.0, -0.5], e)
    res = residuals.ljung_box(ar1, lags=20)
    assert not res.white and res.p_value < 1e-6
    assert residuals.autocorrelation(ar1, 3)[1] == pytest.approx(0.5, abs=0.05)


def test_finds_the_signal_the_residual_depends_on(rng):
    n = 6000
    sig = {
        "velocity": rng.standard_normal(n),
        "position": rng.uniform(-3, 3, n),
        "time": np.arange(n) * 1e-3,
    }
    r = 0.8 * np.sin(sig["position"]) + 0.3 * rng.standard_normal(n)
    deps = residuals.rank_dependences(r, sig)
    assert deps[0].signal == "position"
    assert deps[0].r2 > 0.6
    assert all(d.r2 < 0.02 for d in deps[1:])


def test_spectrum_peak_and_full_analysis_serialises(rng, tmp_path):
    fs = 1000.0
    t = np.arange(8000) / fs
    r = np.sin(2 * np.pi * 50 * t) + 0.1 * rng.standard_normal(t.size)
    sig = residuals.standard_signals(t, np.cumsum(rng.standard_normal(t.size)), inputs=np.cos(t))
    assert {"time", "position", "velocity", "recent_velocity", "input", "recent_input", "distance"} <= set(
        sig
    )
    a = residuals.analyse(r, sig, fs=fs)
    assert a.spectrum.peak_freq == pytest.approx(50.0, abs=1.0)
    assert not a.whiteness.white
    json.dumps(a.to_dict())  # plain types only
    assert "depends most on" in a.summary()
    paths = [
        residuals.plot_dependences(r, sig, a, tmp_path / "dep.png"),
        residuals.plot_autocorrelation(a, tmp_path / "acf.png"),
        residuals.plot_spectrum(a, tmp_path / "psd.png"),
        residuals.plot_timeseries(t, {"r": r}, tmp_path / "ts.png", lower={"r2": r}),
    ]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_length_mismatch_raises():
    with pytest.raises(ValueError, match="length"):
        residuals.binned_dependence(np.zeros(100), np.zeros(99))
