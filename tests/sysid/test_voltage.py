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
        est, s, lam, *_ = voltage.estimate(rec)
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
    est, s, lam, *_ = voltage.estimate(np.round(sine, 6))
    assert lam == 0.0 and np.array_equal(est, np.round(sine, 6))
    rec = sine + np.random.default_rng(2).normal(0.0, 0.045, sine.size)
    assert voltage.estimate(rec, sigma=0.02)[1] == 0.02


def _oracle_record(spec, n=6000, sigma=0.045, seed=3):
    """(true stack voltage, its noisy record) of the independent oracle's amplifier told a synth drive."""
    from worm_env.config import load_machine
    from worm_pipe.sysid.oracle import stack_voltage
    from worm_pipe.sysid.synth import DT, drive

    tau, v = stack_voltage(load_machine("round").flat, drive(spec, n, 0.0, 150.0), DT, 10)
    truth = np.interp(np.arange(n) * DT, tau, v)
    return truth, truth + np.random.default_rng(seed).normal(0.0, sigma, n)


def _rms(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))


def test_a_repeating_record_is_averaged_over_its_repeats():
    """The oracle's slew-limited sawtooth (250 Hz: 400 samples a period, 14 repeats) and trapezoid
    (150 Hz: three periods in 2000 samples): the period is found, and averaging over the repeats brings
    the estimate closer to the true voltage than the record's own estimate, at the corners most
    (measured: sawtooth 5.6 against 14.6 mV RMS, 15 against 98 mV at the corners; trapezoid 9.4
    against 14.4 mV). The sawtooth starts from rest, which its repeats do not share: those samples are
    marked and left out of the average."""
    from worm_pipe.sysid.synth import DRIVES

    for spec, period, ratio in ((DRIVES[4], 400, 0.5), (DRIVES[3], 2000, 0.8)):
        truth, rec = _oracle_record(spec)
        s = voltage.noise_std(rec)
        assert voltage.period_samples(rec, s) == period, spec[0]
        est, plain = voltage.estimate(rec), voltage.smooth(rec, s)[0]
        assert est.period_samples == period
        assert _rms(est.volt, truth) < ratio * _rms(plain, truth), spec[0]
        corners = np.nonzero(np.abs(np.diff(truth, 2)) > 0.3)[0] + 1
        assert np.abs(est.volt - truth)[corners].max() < ratio * np.abs(plain - truth)[corners].max(), spec[0]
    truth, rec = _oracle_record(DRIVES[4])
    _, repeats, transient = voltage.synchronous_average(rec, voltage.noise_std(rec), 400)
    assert transient[0] and not transient[150:].any() and repeats >= 13
    est = voltage.estimate(rec).volt
    assert _rms(est[:60], truth[:60]) < 0.05  # the start is the record's estimate, not the average (44 V off there)


def test_a_record_that_does_not_repeat_is_not_averaged():
    """The chirp has no period: the estimate is the record's own, unchanged by the search."""
    from worm_pipe.sysid.synth import DRIVES

    truth, rec = _oracle_record(DRIVES[2])
    s = voltage.noise_std(rec)
    assert voltage.period_samples(rec, s) is None
    est = voltage.estimate(rec)
    assert est.period_samples is None and np.array_equal(est.volt, voltage.smooth(rec, s)[0])
    assert voltage.folded_period(rec, s) is None and est.folded_period is None


def _oracle_sine_record(freq, n=6000, sigma=0.045, seed=4):
    """(true stack voltage, noisy record) of the oracle's amplifier told a full-swing sine at ``freq``."""
    from worm_env.config import load_machine
    from worm_pipe.sysid.oracle import stack_voltage
    from worm_pipe.sysid.synth import DT

    cmd = 75.0 - 75.0 * np.cos(2.0 * np.pi * freq * np.arange(n) * DT)
    tau, v = stack_voltage(load_machine("round").flat, cmd, DT, 10)
    truth = np.interp(np.arange(n) * DT, tau, v)
    return truth, truth + np.random.default_rng(seed).normal(0.0, sigma, n)


@pytest.mark.parametrize("freq", [137.3, 211.7])
def test_a_record_whose_period_is_no_whole_number_of_samples_is_folded(freq):
    """A 137.3 Hz drive at 100 kHz is 728.33 samples a period, and no whole number of samples within
    the record repeats it: it used to be estimated as if it did not repeat at all (13.4 mV RMS off
    on a sine, against 5.6 when folded; measured in session 31). Now its period is found between
    samples and the record is folded at it."""
    truth, rec = _oracle_sine_record(freq)
    s = voltage.noise_std(rec)
    assert voltage.period_samples(rec, s) is None
    period = voltage.folded_period(rec, s)
    assert period == pytest.approx(1e5 / freq, rel=2e-5)  # the last repeat within a tenth of a sample
    est, plain = voltage.estimate(rec), voltage.smooth(rec, s)[0]
    assert est.period_samples is None and est.folded_period == period
    assert _rms(est.volt, truth) < 0.6 * _rms(plain, truth)


def test_a_record_with_a_whole_period_keeps_the_sample_by_sample_average():
    """The fold is the fallback only: where a whole number of samples repeats (the synth drives), the
    estimate is the synchronous average's, to the bit."""
    from worm_pipe.sysid.synth import DRIVES

    truth, rec = _oracle_record(DRIVES[3])  # the trapezoid, 2000 samples (its true period is 666.67)
    est = voltage.estimate(rec)
    assert est.period_samples == 2000 and est.folded_period is None
    s = voltage.noise_std(rec)
    assert voltage.folded_period(rec, s) == pytest.approx(1e5 / 150.0, rel=1e-4)  # found, but not used


def test_a_folded_record_drives_the_true_machine_as_the_independent_integrator_moves():
    """The check that could embarrass the fold: the oracle's machine driven at 137.3 Hz, its noisy
    voltage record estimated, the fit's model at the TRUE parameters driven by that estimate, and its
    positions against the oracle's. Measured in session 31 (this seed): 50 nm RMS unfolded, 6.8 nm
    folded; the true stack voltage leaves 1.3 nm."""
    import dataclasses

    from worm_pipe.sysid.fit import Model, RunData, predictions
    from worm_pipe.sysid.metrics import rmse_offset_free
    from worm_pipe.sysid.oracle import simulate_event_driven
    from worm_pipe.sysid.synth import DT, MAX_DT, nominal_machine

    truth_cfg = nominal_machine()
    n = 6000
    cmd = 75.0 - 75.0 * np.cos(2.0 * np.pi * 137.3 * np.arange(n) * DT)
    ref = simulate_event_driven(truth_cfg.flat, cmd, DT, max_dt=MAX_DT)
    rec = ref.volt + np.random.default_rng(5).normal(0.0, 0.045, n)
    model = Model(truth_cfg, [], DT)
    template = RunData("r", ref.volt, ref.x, np.ones((n, 2)), DT)  # a 137 Hz sine never slews: no corners
    s = voltage.noise_std(rec)

    def travel_error(v):
        rd = dataclasses.replace(template, volt=np.asarray(v, float))
        return rmse_offset_free(ref.x, predictions(model, np.zeros(0), [rd])[0])

    folded, plain = travel_error(voltage.estimate(rec).volt), travel_error(voltage.smooth(rec, s)[0])
    assert folded < 0.5 * plain and folded < 3e-8, (folded, plain)


SLEW = 2.5  # V per 10 us sample: the default amplifier (0.375 A / 1.5 uF)


def _true_substeps(tau, v, n, n_sub=10, fine=10):
    """The mean over each sub-step of the knots (tau, v) read linearly (exact up to 1/fine of a sub-step)."""
    tf = np.linspace(0.0, (n - 1) * 1e-5, (n - 1) * n_sub * fine + 1)
    vf = np.interp(tf, tau, v)
    return (0.5 * (vf[:-1] + vf[1:])).reshape(n - 1, n_sub, fine).mean(axis=2)


def _converter_record(spec, n=6000, noise=0.0, bits=12, seed=0):
    """(true stack voltage, its record on synth's voltage channel: noise as a share of the range, then a
    ``bits`` converter over the range +-5 %, written to 1 uV)."""
    from worm_pipe.sysid.synth import record_voltage

    truth, _ = _oracle_record(spec, n)
    return truth, record_voltage(truth, 0.0, 150.0, np.random.default_rng(seed), noise, bits)


LSB12 = 165.0 / 4096  # V: synth's 12-bit converter over 150 V +-5 %


def test_a_converters_step_is_found_and_a_floating_point_record_has_none():
    """The 12-bit sawtooth ramps over several codes a sample, so its closest levels lie 3 steps apart."""
    from worm_pipe.sysid.synth import DRIVES

    for spec in DRIVES:
        _, rec = _converter_record(spec, n=2000)
        assert voltage.quantum(rec) == pytest.approx(LSB12, abs=2e-6), spec[0]
    _, rec = _oracle_record(DRIVES[0], n=2000)
    assert voltage.quantum(rec) == 0.0 and voltage.quantum(np.round(rec, 6)) == 0.0


@pytest.mark.parametrize("n", [2000, 6000])
def test_a_drive_on_its_own_grid_is_no_converter(n):
    """The clean records of the table drives (trapezoid, sawtooth) lie on grids of their own (0.3 V,
    0.104 V): taken for a converter's, the noise floor was step / sqrt(12) and the estimate rounded the
    trapezoid's corners by 24 mV. Clean, they are used as they are; on a 12-bit card the step is found."""
    from worm_pipe.sysid.synth import DRIVES, record_voltage

    for spec in (DRIVES[3], DRIVES[4]):
        truth, _ = _oracle_record(spec, n=n)
        rec = record_voltage(truth, 0.0, 150.0, np.random.default_rng(0), 0.0, 0)
        gaps = np.diff(np.unique(rec))
        k = gaps / gaps.min()
        assert np.abs(k - np.round(k)).max() < 0.01, spec[0]  # on a grid indeed: the case this test is about
        assert voltage.quantum(rec) == 0.0 and voltage.noise_std(rec) < voltage.CLEAN_V, spec[0]
        est = voltage.estimate(rec)
        assert est.lam == 0.0 and np.array_equal(est.volt, rec), spec[0]
        _, quantised = _converter_record(spec, n=n)
        assert voltage.quantum(quantised) == pytest.approx(LSB12, abs=2e-6), spec[0]


@pytest.mark.parametrize("noise", [0.0, 3e-5, 1.2e-4, 3e-4])
def test_noise_std_on_a_converter_grid_follows_the_error_and_never_falls_below_the_step(noise):
    """The plain median of third differences moves in whole steps on a converter's grid (45 mV of noise
    read 40 or 53 mV) and vanishes on a quantised sawtooth without noise (0.3 uV: the record was then
    used as it is, 11.7 mV off the truth)."""
    from worm_pipe.sysid.synth import DRIVES

    for spec in (DRIVES[4], DRIVES[5]):
        truth, rec = _converter_record(spec, noise=noise)
        s = voltage.noise_std(rec)
        assert s >= voltage.quantum(rec) / np.sqrt(12.0) > 0.99 * LSB12 / np.sqrt(12.0), spec[0]
        assert s == pytest.approx(np.std(rec - truth), rel=0.12), spec[0]


def test_a_flat_stretch_does_not_fake_a_period():
    """The 12-bit trapezoid without noise is exactly constant on most of its samples; over all of them
    666 samples passed for its period (median residual 0), and the record was then not averaged."""
    from worm_pipe.sysid.synth import DRIVES

    truth, rec = _converter_record(DRIVES[3])
    assert voltage.period_samples(rec, voltage.noise_std(rec)) == 2000
    est = voltage.estimate(rec)
    assert est.period_samples == 2000


def test_averaging_takes_off_the_noise_but_not_an_undithered_converters_error():
    q = LSB12
    assert voltage.averaged_noise(q / np.sqrt(12.0), q, 30) == pytest.approx(q / np.sqrt(12.0))
    assert voltage.averaged_noise(0.045, 0.0, 25) == pytest.approx(0.009)
    assert voltage.averaged_noise(0.045, q, 25) == pytest.approx(0.009, rel=1e-3)  # 45 mV dithers a 40 mV step
    # without noise a periodic drive's 12-bit record repeats its error: smoothing the average at the
    # noise the repeats would leave otherwise (sigma / sqrt(repeats)) keeps it
    from worm_pipe.sysid.synth import DRIVES

    truth, rec = _converter_record(DRIVES[5])
    assert _rms(voltage.estimate(rec).volt, truth) < 0.5 * _rms(rec, truth)


def test_the_estimate_has_no_edge_error():
    """A zero-phase low-pass's edges: 44-50 mV RMS over the first and last 100 samples of the 500 Hz
    sine's 12-bit record (4.5 mV between); the noisy chirp's last 100 samples 98 mV."""
    from worm_pipe.sysid.synth import DRIVES

    for spec, kw, limit in ((DRIVES[1], {}, 0.012), (DRIVES[2], {"noise": 3e-4, "bits": 0}, 0.035)):
        truth, rec = _converter_record(spec, n=2000, **kw)
        err = voltage.estimate(rec).volt - truth
        for end in (err[:100], err[-100:]):
            assert np.sqrt(np.mean(end**2)) < limit, spec[0]


def test_a_slew_corner_between_samples_is_put_back_exactly():
    """A ramp at the slew limit meeting a slower line inside a sample interval: the two neighbouring
    slopes locate the kink, and the sub-step means are those of the true piecewise-linear voltage."""
    n, t0 = 40, 20.37  # the kink at 37 % of interval 20
    s = np.arange(n, dtype=float)
    v = np.where(s < t0, 100.0 - SLEW * (s - t0), 100.0 + 0.4 * (s - t0))  # falling at the limit, then rising
    j, tau, vk = voltage.corners(v, SLEW)
    assert list(j) == [20] and tau[0] == pytest.approx(0.37, abs=1e-9) and vk[0] == pytest.approx(100.0)
    tf = np.linspace(0.0, n - 1, (n - 1) * 1000 + 1)
    truth = np.where(tf < t0, 100.0 - SLEW * (tf - t0), 100.0 + 0.4 * (tf - t0))
    true_sub = (0.5 * (truth[:-1] + truth[1:])).reshape(n - 1, 10, 100).mean(axis=2)
    np.testing.assert_allclose(voltage.substeps(v, 10, SLEW), true_sub, atol=1e-9)
    assert np.abs(voltage.substeps(v, 10) - true_sub).max() > 0.3  # linear interpolation cuts it


def test_oracle_slew_corners_are_recovered_and_command_corners_left_alone():
    """The stack voltage of the independent oracle (its exact slew limiter), sampled at 100 kHz: on the
    chirp and the sawtooth the reconstruction is within 0.2 V of the true sub-step voltage where linear
    interpolation misses by 0.5-0.9 V (the chirp's 0.16 V: the command's side of a corner bends within
    a sample); the sawtooth's corners, between straight lines, come back exact (measured 0.4 mV; 0.2 V
    while the oracle's limiter was discrete on a 1 us grid); drives that never reach the limit (sines,
    trapezoid: their corners are the command's, at samples) get no knot."""
    from worm_env.config import load_machine
    from worm_pipe.sysid.oracle import stack_voltage
    from worm_pipe.sysid.synth import DRIVES, DT, drive

    flat = load_machine("round").flat
    n = 6000
    for spec in DRIVES:
        tau, v = stack_voltage(flat, drive(spec, n, 0.0, 150.0), DT, 10)
        samples = np.interp(np.arange(n) * DT, tau, v)
        true_sub = _true_substeps(tau, v, n)
        lin = np.abs(voltage.substeps(samples, 10) - true_sub).max()
        rec = np.abs(voltage.substeps(samples, 10, SLEW) - true_sub).max()
        if spec[1] in ("chirp", "sawtooth"):
            assert lin > 0.5 and rec < (0.2 if spec[1] == "chirp" else 0.01), (spec[0], lin, rec)
        else:
            assert voltage.corners(samples, SLEW)[0].size == 0, spec[0]
            assert rec == lin


def _lagged(u, bandwidth_hz, dt=1e-5):
    """A first-order lag written out sample by sample (not voltage.lag, the law under test)."""
    if not bandwidth_hz:
        return np.asarray(u, float)
    a, y, out = np.exp(-2.0 * np.pi * bandwidth_hz * dt), float(u[0]), []
    for c in u:
        y = a * y + (1.0 - a) * c
        out.append(y)
    return np.array(out)


def _amplified_chirp(n=3000, gain=1.015, offset=0.3, bandwidth=2.0e4, sigma=0.045, seed=0):
    """An amplifier (a lag written out here, then the oracle's limiter) told a chirp that slews."""
    from worm_env.config import load_machine
    from worm_pipe.sysid.oracle import stack_voltage
    from worm_pipe.sysid.synth import DRIVES, DT, drive

    flat = load_machine("round").flat
    told = drive(DRIVES[2], n, 0.0, 150.0)  # the chirp to 900 Hz: 424 kV/s asked, 250 kV/s allowed
    tau, v = stack_voltage(flat, _lagged(told, bandwidth), DT, 10)
    truth = np.interp(np.arange(n) * DT, tau, v)
    record = truth + np.random.default_rng(seed).normal(0.0, sigma, n)
    return flat, (told - offset) / gain, truth, record


def test_the_command_rebuilds_the_stack_voltage_and_calibrates_the_amplifier():
    """Gain, offset and bandwidth of an amplifier are recovered from a noisy record of its output, and
    the voltage rebuilt from the command is >10x closer to the truth than the record's own estimate (measured
    15.6x: 1.3 mV against 21 mV RMS)."""
    flat, cmd, truth, record = _amplified_chirp()
    cf = voltage.from_command(cmd, record, flat, 1e-5, 10)
    assert cf.adequate and cf.gain == pytest.approx(1.015, abs=1e-3) and cf.offset_v == pytest.approx(0.3, abs=0.02)
    assert cf.bandwidth_hz == pytest.approx(2.0e4, rel=0.05)
    assert cf.residual_v == pytest.approx(0.045, rel=0.1)
    err = np.sqrt(np.mean((cf.volt - truth) ** 2))
    est = np.sqrt(np.mean((voltage.estimate(record)[0] - truth) ** 2))
    assert err < 0.1 * 0.045 and err < est / 10, (err, est)
    assert cf.sub.shape == (cmd.size - 1, 10)
    assert np.abs(cf.sub.mean(axis=1) - 0.5 * (cf.volt[:-1] + cf.volt[1:])).max() < 0.6  # one voltage, two grids


def test_no_bandwidth_is_claimed_for_a_flat_amplifier():
    flat, cmd, truth, record = _amplified_chirp(bandwidth=None)
    cf = voltage.from_command(cmd, record, flat, 1e-5, 10)
    assert cf.adequate and cf.bandwidth_hz is None


@pytest.mark.parametrize("wrong", ["shifted 3 samples", "another drive"])
def test_a_command_this_amplifier_did_not_follow_is_not_adequate(wrong):
    flat, cmd, truth, record = _amplified_chirp()
    bad = np.roll(cmd, 3) if wrong == "shifted 3 samples" else 75.0 + 70.0 * np.sin(np.arange(cmd.size) * 0.02)
    assert not voltage.from_command(bad, record, flat, 1e-5, 10).adequate


def test_the_amplifiers_sub_step_means_are_those_of_the_exact_limit():
    """A step from 0 to 100 V at 30 V a sample: the ramp meets the command at 3.33 samples, inside the
    first half of sample 3; that half-step's mean is the ramp's and the flat's, weighted by time."""
    from worm_env.config import load_machine

    flat = {**load_machine("round").flat, "actuator.capacitance": 1e-6, "actuator.max_current": 3.0}  # 3e6 V/s
    at, sub = voltage.amplifier(np.array([0.0, 100.0, 100.0, 100.0, 100.0, 100.0]), flat, 1e-5, 2)
    ramp_end = (0.5 * (90.0 + 100.0) * (1 / 3) + 100.0 * (0.5 - 1 / 3)) / 0.5
    np.testing.assert_allclose(sub[:3].ravel(), [7.5, 22.5, 37.5, 52.5, 67.5, 82.5])
    np.testing.assert_allclose(sub[3], [ramp_end, 100.0])
    np.testing.assert_allclose(at, [0.0, 30.0, 60.0, 90.0, 100.0, 100.0])
