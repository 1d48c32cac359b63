"""The voltage at the stack, estimated from the recorded channel.

A measured run's ``voltage`` is the stack voltage as an acquisition card records it: the true
voltage plus the channel's noise and quantisation. Driving the stiff stack model with that record
turns the noise into spurious force (0.05 V RMS is ~0.27 N against ~0.01 N of forward friction) and
the friction asymmetry rectifies it into crawling, so the fit needs an estimate of the true voltage.

The true voltage is continuous and piecewise smooth with kinks (the amplifier's slew limit makes
straight ramps, a sawtooth has corners). Near corners: l1 trend filtering (Kim, Koh, Boyd, Gorinevsky 2009),
``min 0.5 |y - v|^2 + lam |D2 v|_1`` with D2 the second difference, has exactly that as its natural
output: piecewise linear with sparse kinks, so it keeps the corners a linear low-pass rounds off,
and it has no phase lag. ``lam`` is chosen per run by Stein's unbiased risk estimate (SURE, with the
trend filter's degrees of freedom = number of kinks + 2) over a grid tied to the noise level. The
noise level is the declared ``sensor.voltage_noise_std_v`` or, when absent, estimated from the
record's third differences (robust MAD; a smooth drive sampled at 100 kHz contributes nothing at
that order). Solved by ADMM on a banded system (factorised once per run). Away from corners a
zero-phase low-pass (see :func:`estimate`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import splu

CLEAN_V = 1e-3  # V: below this the record is used as it is (a 12-bit card over 150 V has 10 mV LSB noise)
LAM_FACTORS = (0.5, 1.0, 2.0, 4.0)  # x sigma * sqrt(n-ish scale): the SURE grid
ADMM_ITERS = 250
LOWPASS_HZ = 5000.0  # the smooth stretches: passes every drive harmonic that moves the machine
CORNER_V = 0.3  # V per sample^2: a corner of the trend filter's output (slew-limit onset, sawtooth tip)
CORNER_WIDTH = 40  # samples around a corner where the trend filter is used (the low-pass's reach)
EDGE_PAD = 200  # samples: a periodic average continued at both ends before it is smoothed (5x that reach)


def noise_std(v: np.ndarray) -> float:
    """Robust std of the channel's error in ``v``: white noise from third differences (var of d3 =
    20 sigma^2), and never below a converter's quantisation error, step / sqrt(12) (:func:`quantum`).

    On a converter's grid the third differences are whole steps, so their plain median moves in jumps
    of a step (a 12-bit card over 165 V with 45 mV of noise read 40 or 53 mV): the median is taken as
    that of grouped data, interpolated within its step. Without noise the quantisation error of a
    smooth drive is no white noise and its third differences mostly vanish (a sawtooth read 0.3 uV,
    and the record was then used as it is, 11.7 mV off): hence the floor.
    """
    v = np.asarray(v, float)
    d3 = np.diff(v, 3)
    if d3.size < 10:
        return 0.0
    q = quantum(v)
    if q > 0.0:
        dev = np.abs(d3 - q * np.round(np.median(d3) / q))
        mad = _grouped_median(dev, q)
    else:
        mad = float(np.median(np.abs(d3 - np.median(d3))))
    return max(1.4826 * mad / np.sqrt(20.0), q / np.sqrt(12.0))


QUANTUM_TOL = 0.05  # of a step: how far a gap between levels may be from a whole number of steps (a record
# written to 1 uV rounds a 12-bit card's 40 mV step by 2.5e-5 of it; gaps of a record in floating point are
# off by up to half a step, so thousands of them never all pass)
MIN_LEVELS = 16  # a record with fewer levels is not taken for a converter's grid
MAX_SKIP = 8  # codes a record's closest levels may lie apart
MIN_ROUNDING = 0.2  # of the samples that move a step or more: the least share whose second difference a
# converter's rounding makes nonzero (a converter: 0.45-0.97; a drive on its own grid: 0.01; quantum)


def quantum(v: np.ndarray) -> float:
    """The converter's step when every level of the record lies on one uniform grid (an ADC's codes,
    however scaled and written); 0 when they do not (a record in floating point).

    The step is the largest ``smallest gap / m`` (m up to ``MAX_SKIP``) of which every gap between the
    record's distinct values is a whole number, to ``QUANTUM_TOL`` of it: a fast ramp may skip codes
    (the 12-bit sawtooth's smallest gap is three steps).

    A grid is a converter's only where the record shows its rounding (:func:`rounds`): a drive whose
    samples lie on a grid of their own (a table drive sampled at its knots: the standard trapezoid's
    clean record is on 0.3 V, the sawtooth's on 0.104 V) is not quantised, and taking its grid for a
    converter's set the noise floor to step / sqrt(12) = 87 mV on a clean trapezoid, whose estimate
    then rounded the corners by 24 mV: the true machine left 21.7x the position noise on it, 1.2x
    driven by the record as it is (a 6 x 6000 clean no-effect twin, seed 0).
    """
    v = np.asarray(v, float)
    levels = np.unique(v)
    if levels.size < MIN_LEVELS:
        return 0.0
    gaps = np.diff(levels)
    for m in range(1, MAX_SKIP + 1):
        step = float(gaps.min()) / m
        k = gaps / step
        if np.abs(k - np.round(k)).max() <= QUANTUM_TOL:
            return step if rounds(v, step) else 0.0
    return 0.0


def rounds(v: np.ndarray, step: float) -> bool:
    """Whether a record on a grid of ``step`` shows a converter's rounding.

    A converter reading a line whose slope is no whole number of steps a sample moves by one step more
    or less from sample to sample, so where the record moves a step or more a sample its second
    difference is often nonzero; a line on its own grid keeps it zero but at its corners. Measured on
    the six standard drives, 2000 and 6000 samples: 10-, 12- (with and without noise) and 16-bit
    converters 0.45-0.97 of the moving samples, the clean trapezoid and sawtooth (and their 16-bit
    records, whose levels are the drive's) 0.01; ``MIN_ROUNDING`` is between. What it cannot tell: a
    noise-free converter reading ramps whose slope is a whole number of steps a sample.
    """
    d1 = np.diff(v)
    moving = np.abs(d1[1:]) >= (1.0 - QUANTUM_TOL) * step
    if not moving.any():
        return True  # no ramp to tell by: a grid is taken for a converter's (the floor is the safe side)
    return bool(np.mean(np.abs(np.diff(d1)[moving]) > 0.5 * step) >= MIN_ROUNDING)


def _grouped_median(x: np.ndarray, q: float) -> float:
    """Median of values ``x`` >= 0 that lie on the grid k q, each read as spread over its step
    ([(k - 1/2) q, (k + 1/2) q], [0, q/2] for k = 0), interpolated within the step that holds it."""
    k = np.round(x / q).astype(np.int64)
    counts = np.bincount(k)
    cum = np.cumsum(counts)
    half = 0.5 * x.size
    b = int(np.searchsorted(cum, half))
    lo, width = (0.0, 0.5 * q) if b == 0 else ((b - 0.5) * q, q)
    below = cum[b - 1] if b > 0 else 0
    return lo + (half - below) / counts[b] * width


def _d2(n: int):
    return sparse.diags([np.ones(n - 2), -2.0 * np.ones(n - 2), np.ones(n - 2)], [0, 1, 2], shape=(n - 2, n)).tocsc()


def trend_filter(y: np.ndarray, lam: float, rho: float | None = None, iters: int = ADMM_ITERS) -> np.ndarray:
    """l1 trend filtering of ``y`` by ADMM (x-step: a banded solve; z-step: soft threshold)."""
    y = np.asarray(y, float)
    n = y.size
    d = _d2(n)
    rho = lam if rho is None else rho
    lu = splu((sparse.identity(n, format="csc") + rho * (d.T @ d)).tocsc())
    z = d @ y
    u = np.zeros(n - 2)
    x = y
    for _ in range(iters):
        x = lu.solve(y + rho * (d.T @ (z - u)))
        dx = d @ x
        w = dx + u
        z = np.sign(w) * np.maximum(np.abs(w) - lam / rho, 0.0)
        u = w - z
    # the kinks found (z's support) define a piecewise-linear fit; x is its ADMM approximation
    return x, int(np.count_nonzero(z))


class Estimate(NamedTuple):
    """The stack voltage estimated from a record, and how."""

    volt: np.ndarray  # (n,) the estimate at the samples
    noise_v: float  # the channel noise std used (declared or estimated), V
    lam: float  # the trend filter's lam (0: the record used as it is)
    period_samples: int | None  # the record repeats every this many samples (averaged over them); None: not
    folded_period: float | None = None  # no whole number of samples repeats: the period (samples) folded at


def estimate(v: np.ndarray, sigma: float | None = None, dt: float = 1e-5) -> Estimate:
    """The stack voltage from its record; the record itself when it is clean.

    A record that repeats (a periodic drive: :func:`period_samples`) is first averaged over its
    repeats, sample by sample (synchronous averaging: the noise falls by the square root of the
    repeats and no corner is rounded, since each sample is averaged only with the samples at the same
    phase); a stretch the repeats do not explain (a start from rest) keeps the estimate of the record
    alone; where no whole number of samples repeats, the record is folded at its period between
    samples (:func:`folded_period`, :func:`folded_average`). Then :func:`smooth`, at the noise left,
    over the average continued periodically by ``EDGE_PAD`` samples at both ends (a zero-phase
    filter's edges left 44-50 mV in the first and last 100 samples of the 500 Hz sine's 12-bit
    record, 4.5 mV between).
    """
    v = np.asarray(v, float)
    s = noise_std(v) if sigma is None else float(sigma)
    if s < CLEAN_V or v.size < 40:
        return Estimate(v.copy(), s, 0.0, None)
    p = period_samples(v, s)
    folded = None if p is None else synchronous_average(v, s, p)
    pf = None
    if folded is None and p is None:  # no whole number of samples repeats: a period between samples?
        pf = folded_period(v, s)
        folded = None if pf is None else folded_average(v, s, pf)
    if folded is None:
        est, lam = smooth(v, s, dt)
        return Estimate(est, s, lam, None)
    avg, repeats, transient = folded
    if pf is None:
        ext = avg[np.arange(-EDGE_PAD, v.size + EDGE_PAD) % p]  # the average is periodic: no edges to smooth over
    else:  # the fold read at the phases of the samples beyond both ends
        ext = _fold_at(v, pf, ~transient, np.arange(-EDGE_PAD, v.size + EDGE_PAD))[0]
    est, lam = smooth(ext, averaged_noise(s, quantum(v), repeats), dt)
    est = est[EDGE_PAD:-EDGE_PAD]
    if transient.any():
        from scipy.ndimage import uniform_filter1d

        w = uniform_filter1d(transient.astype(float), CORNER_WIDTH)
        est = w * smooth(v, s, dt)[0] + (1.0 - w) * est
    return Estimate(est, s, lam, p, pf)


def averaged_noise(sigma: float, q: float, repeats: float) -> float:
    """The error std left in an average over ``repeats`` of a record with error std ``sigma`` on a
    converter of step ``q`` (0: none).

    White noise falls by sqrt(repeats); the quantisation error falls with it only where the noise
    dithers the converter. Its share that follows the signal, and so repeats with it, is the noise's
    characteristic function at the converter's first harmonic, exp(-2 pi^2 sigma_w^2 / q^2)
    (Widrow and Kollar, Quantization Noise, 2008, ch. 4-5): 0.7 % at sigma_w = q/2, all of it
    without noise (a 12-bit record of a periodic drive repeats its quantisation error exactly).
    """
    quant = q * q / 12.0
    white = max(sigma * sigma - quant, 0.0)
    follows = float(np.exp(-2.0 * np.pi**2 * white / (q * q))) if q > 0.0 else 0.0
    return float(np.sqrt(white / repeats + quant * (follows + (1.0 - follows) / repeats)))


PERIOD_TOL = 1.5  # a period explains the record when the robust residual scale is <= this x the noise left
# (measured over the six standard drives x six channels x 2000 and 6000 samples x 3 seeds: the true
# period 0.94-1.15, every other 5.7 or more; 1.15 is a sawtooth of 2000 samples, whose start from rest
# enters the average of 5 repeats)
MIN_REPEATS = 3  # repeats a period must show within the record
MIN_PERIOD = 20  # samples: shorter periods are not searched (a 5 kHz drive at 100 kHz)
MOVING_X = 4.0  # x sigma: a sample whose neighbours differ by more moves (2.8x the noise of that difference)
TRANSIENT_X = 2.0  # a stretch whose local residual RMS exceeds this x the noise is not periodic


def _fold(v: np.ndarray, p: int, use: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(mean at each of the p phases, count of samples averaged there), over ``use`` (default all)."""
    idx = np.arange(v.size) % p
    w = np.ones(v.size) if use is None else use.astype(float)
    count = np.bincount(idx, w, p)
    return np.bincount(idx, w * v, p) / np.maximum(count, 1.0), count


def period_samples(v: np.ndarray, sigma: float) -> int | None:
    """The smallest whole number of samples after which ``v`` repeats to within its noise; None if none.

    A candidate period p passes when the record minus its average over repeats of p samples has a
    robust scale (1.4826 x the median absolute residual, blind to a short start-up stretch) no larger
    than ``PERIOD_TOL`` x the noise such an average leaves, sigma sqrt(1 - p/n). Periods from
    ``MIN_PERIOD`` to n / ``MIN_REPEATS`` samples are tried in order; a drive whose period is not
    a whole number of samples passes at the first whole number of its periods that is (a 150 Hz
    trapezoid at 100 kHz: 2000 samples, three periods).

    The scale is taken over the samples where the record moves (its neighbours differ by more than
    ``MOVING_X`` sigma): a flat stretch fits every period. Over all samples, a 12-bit record of the
    trapezoid without noise, flat at its two levels on most samples and exactly constant there, took
    666 samples for its period (the median residual was 0) and was then not averaged at all.
    """
    v = np.asarray(v, float)
    n = v.size
    idx = np.arange(n)
    moving = _moving(v, sigma)
    if moving.sum() < MIN_PERIOD * MIN_REPEATS:
        return None
    for p in range(MIN_PERIOD, n // MIN_REPEATS + 1):
        mean, _ = _fold(v, p)
        scale = 1.4826 * float(np.median(np.abs(v - mean[idx % p])[moving]))
        if scale <= PERIOD_TOL * sigma * np.sqrt(1.0 - p / n):
            return p
    return None


def synchronous_average(v: np.ndarray, sigma: float, p: int) -> tuple[np.ndarray, float, np.ndarray] | None:
    """(the average over repeats of p samples, at every sample; the fewest repeats averaged; transient mask).

    Samples whose neighbourhood (``CORNER_WIDTH``) the median over repeats does not explain (local
    residual RMS above ``TRANSIENT_X`` x sigma, a start from rest) are marked, widened by
    ``CORNER_WIDTH`` and left out of the average. None when fewer than ``MIN_REPEATS`` - 1 repeats remain at some phase.
    """
    from scipy.ndimage import maximum_filter1d, uniform_filter1d

    idx = np.arange(v.size) % p
    reps = v.size // p
    median = np.median(v[: reps * p].reshape(reps, p), axis=0)  # blind to a stretch in one repeat
    local = np.sqrt(np.maximum(uniform_filter1d((v - median[idx]) ** 2, CORNER_WIDTH), 0.0))
    transient = maximum_filter1d((local > TRANSIENT_X * sigma).astype(np.uint8), 2 * CORNER_WIDTH + 1) > 0
    mean, count = _fold(v, p, ~transient)
    if count.min() < MIN_REPEATS - 1:
        return None
    return mean[idx], float(count.min()), transient


FOLD_SUBMULTIPLES = 4  # the periodogram's peak may be this harmonic of the fundamental at most
FOLD_MAX_HARMONICS = 16  # harmonics summed to refine a fundamental
FOLD_WIDTH = 0.5  # samples: the fold fits the samples within this phase distance of a sample's (x the period)


def _moving(v: np.ndarray, sigma: float) -> np.ndarray:
    """Samples whose neighbours differ by more than ``MOVING_X`` sigma: where a fold is judged."""
    moving = np.zeros(v.size, bool)
    moving[1:-1] = np.abs(v[2:] - v[:-2]) > MOVING_X * sigma
    return moving


def _fold_at(v: np.ndarray, period: float, use: np.ndarray, at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(value, count): a straight line fitted to the samples of ``v`` (where ``use``) whose phase lies
    within ``FOLD_WIDTH`` samples of the phase of each index in ``at``, read at that phase, at a
    period of ``period`` samples (a real number); count: the samples in the window.

    The phase-folded analogue of :func:`_fold`: with no whole number of samples to a period, the
    repeats sample the waveform at phases between each other's, so each sample is averaged with the
    samples of every repeat within half a sample of its phase (about one a repeat). A line, not their
    mean: their phases scatter over the window, and on a 150 V sine a mean is off by about the noise.
    """
    n = v.size
    phase = (np.arange(n) / period) % 1.0
    order = np.argsort(phase[use], kind="stable")
    ph, vv = phase[use][order], v[use][order]
    x = np.concatenate([ph - 1.0, ph, ph + 1.0])  # the fold is circular
    y = np.tile(vv, 3)

    def cum(a):
        return np.concatenate([[0.0], np.cumsum(a)])

    sx, sxx, sy, sxy = cum(x), cum(x * x), cum(y), cum(x * y)
    q = (np.asarray(at, float) / period) % 1.0
    h = FOLD_WIDTH / period
    lo, hi = np.searchsorted(x, q - h, "left"), np.searchsorted(x, q + h, "right")
    count = hi - lo
    c = np.maximum(count, 1)
    mx, my = (sx[hi] - sx[lo]) / c, (sy[hi] - sy[lo]) / c
    var = (sxx[hi] - sxx[lo]) / c - mx * mx
    cov = (sxy[hi] - sxy[lo]) / c - mx * my
    line = (count >= 3) & (var > (0.05 * h) ** 2)  # phases spread enough to fit a slope
    slope = np.where(line, cov / np.where(line, var, 1.0), 0.0)
    return my + slope * (q - mx), count


def _fold_scale(v: np.ndarray, period: float, moving: np.ndarray) -> float:
    """Robust scale of the record minus its fold at ``period``, over the moving samples."""
    idx = np.arange(v.size)
    return 1.4826 * float(np.median(np.abs(v - _fold_at(v, period, np.ones(v.size, bool), idx)[0])[moving]))


def _periodogram_peak(x: np.ndarray) -> float:
    """The strongest frequency of the windowed, mean-free ``x`` in cycles per sample (8x zero padding,
    parabolic interpolation of the log magnitude)."""
    mag = np.abs(np.fft.rfft(x, 8 * x.size))
    k = int(np.argmax(mag[1:-1])) + 1
    a, b, c = np.log(mag[k - 1 : k + 2] + 1e-300)
    den = a - 2.0 * b + c
    return (k + (0.5 * (a - c) / den if den < 0.0 else 0.0)) / (8 * x.size)


def _harmonic_frequency(x: np.ndarray, f: float, width: float) -> float:
    """The fundamental near ``f`` (cycles per sample, within +-``width``) that maximises the power of
    the windowed ``x`` at its harmonics below the Nyquist frequency: the least-squares estimate of a
    periodic signal's frequency in white noise (harmonic summation), far finer than a bin."""
    from scipy.optimize import minimize_scalar

    t = np.arange(x.size)
    harmonics = max(1, min(FOLD_MAX_HARMONICS, int(0.5 / (f + width))))

    def minus_power(g):
        z1 = np.exp(-2j * np.pi * g * t)
        z, power = x.astype(complex), 0.0
        for _ in range(harmonics):  # x e^{-2 pi i k g t}, k = 1, 2, ...: one phasor product a harmonic
            z = z * z1
            power += abs(z.sum()) ** 2
        return -power

    res = minimize_scalar(minus_power, bounds=(f - width, f + width), method="bounded",
                          options={"xatol": 1e-6 * width})
    return float(res.x)


def folded_period(v: np.ndarray, sigma: float) -> float | None:
    """The period, in samples and not a whole number of them, after which ``v`` repeats to within its
    noise; None if none. For records :func:`period_samples` finds no whole period in (a 137.3 Hz drive
    at 100 kHz: 728.33 samples, and no small multiple of it whole within the tolerance).

    The fundamental is the periodogram's strongest frequency or a sub-multiple of it (the peak may be a
    harmonic, up to ``FOLD_SUBMULTIPLES``), refined by harmonic summation (:func:`_harmonic_frequency`),
    and accepted by the rule of :func:`period_samples`: the fold's robust residual scale over the
    moving samples at most ``PERIOD_TOL`` x the noise a fold leaves. The smallest sub-multiple that
    passes is the period."""
    v = np.asarray(v, float)
    n = v.size
    moving = _moving(v, sigma)
    if moving.sum() < MIN_PERIOD * MIN_REPEATS:
        return None
    x = (v - v.mean()) * np.hanning(n)
    peak = _periodogram_peak(x)
    for m in range(1, FOLD_SUBMULTIPLES + 1):
        f = _harmonic_frequency(x, peak / m, 0.5 / (m * n))  # half a bin of the record, at the sub-multiple
        if not MIN_PERIOD <= 1.0 / f <= n / MIN_REPEATS:
            continue
        if _fold_scale(v, 1.0 / f, moving) <= PERIOD_TOL * sigma * np.sqrt(1.0 - 1.0 / (f * n)):
            return 1.0 / f
    return None


def folded_average(v: np.ndarray, sigma: float, period: float) -> tuple[np.ndarray, float, np.ndarray] | None:
    """:func:`synchronous_average` at a period of ``period`` samples (a real number): (the fold at every
    sample, the fewest samples averaged, transient mask). A stretch the fold does not explain (a start
    from rest; local residual RMS above ``TRANSIENT_X`` sigma) is marked and left out, as there."""
    from scipy.ndimage import maximum_filter1d, uniform_filter1d

    idx = np.arange(v.size)
    first, _ = _fold_at(v, period, np.ones(v.size, bool), idx)
    local = np.sqrt(np.maximum(uniform_filter1d((v - first) ** 2, CORNER_WIDTH), 0.0))
    transient = maximum_filter1d((local > TRANSIENT_X * sigma).astype(np.uint8), 2 * CORNER_WIDTH + 1) > 0
    mean, count = _fold_at(v, period, ~transient, idx)
    if count.min() < MIN_REPEATS - 1:
        return None
    return mean, float(count.min()), transient


def smooth(v: np.ndarray, s: float, dt: float = 1e-5) -> tuple[np.ndarray, float]:
    """(the record denoised at noise std ``s``, lam chosen); corner-aware.

    The trend filter's output is used within ``CORNER_WIDTH`` samples of its corners (second
    difference above ``CORNER_V``), a zero-phase low-pass (``LOWPASS_HZ``, 4th-order Butterworth,
    forward and backward) elsewhere, blended smoothly. On smooth stretches the low-pass leaves an
    error that is itself smooth (a sine at 500 Hz passes unchanged), whereas the trend filter's many
    small kinks there are broadband; at corners the trend filter keeps the corner the low-pass would
    round off. The record's two ends count as corners: a zero-phase filter's edge (padded by odd
    extension) left 98 mV RMS over the last 100 samples of the noisy 2000-sample chirp, the trend filter
    20. Measured on the lab twin (docs/sysid.md, "The voltage at the stack is estimated").
    """
    from scipy.ndimage import maximum_filter1d, uniform_filter1d
    from scipy.signal import butter, sosfiltfilt

    if s < CLEAN_V:
        return v.copy(), 0.0
    best = None
    for f in LAM_FACTORS:
        lam = f * s * 10.0
        x, kinks = trend_filter(v, lam)
        sure = float(np.sum((v - x) ** 2)) - v.size * s * s + 2.0 * s * s * (kinks + 2)
        if best is None or sure < best[0]:
            best = (sure, x, lam)
    _, tf, lam = best
    nyq = 0.5 / dt
    lp = sosfiltfilt(butter(4, min(LOWPASS_HZ, 0.8 * nyq), fs=1.0 / dt, output="sos"), v)
    corner = np.concatenate([[0.0], np.abs(np.diff(tf, 2)), [0.0]]) > CORNER_V
    corner[[0, -1]] = True  # the record's two ends: the filter's edges (the trend filter has none)
    near = maximum_filter1d(corner.astype(float), 2 * CORNER_WIDTH + 1)
    w = uniform_filter1d(near, CORNER_WIDTH)
    return w * tf + (1.0 - w) * lp, lam


STRAIGHT = 0.25  # a corner's neighbouring segments bend by less than this share of its slope change
SLEW_TOL = 0.03  # a ramp within 3 % of the amplifier's slew limit is the limiter at work


def corners(v: np.ndarray, slew: float, corner_v: float = CORNER_V) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slew-limit corners that fall BETWEEN samples: (interval j, fraction tau in (0, 1), voltage there).

    ``slew``: the amplifier's limit in volts per sample (max_current / capacitance x dt). The stack
    voltage ramps at that limit, then meets the command and follows it: a kink inside one sample
    interval, which linear interpolation of the samples cuts off (up to 0.9 V on this project's
    chirp and sawtooth at 100 kHz). The kink is where the two neighbouring straight segments meet:
    with slope a on interval j-1, b on j+1 and the mean slope m on interval j, a tau + b (1 - tau) = m.
    Accepted only when one neighbour ramps at the slew limit (within ``SLEW_TOL``; its slope is then
    taken as exactly +-slew), the slope changes by more than ``corner_v`` per sample, m lies strictly
    between a and b, and the segments beyond are straight (bends below ``STRAIGHT`` of the corner's):
    a corner of the command itself lies at a sample (the amplifier interpolates its samples) and
    shows the same pattern of slopes, so without the limit's signature it is left alone, and so is
    smooth curvature. Nothing is limited: the knot only puts back the corner the samples imply.
    """
    v = np.asarray(v, float)
    m = np.diff(v)  # slope per sample of each interval
    j = np.arange(2, m.size - 2)
    a, mid, b = m[j - 1], m[j], m[j + 1]
    slew_a = np.abs(np.abs(a) - slew) < SLEW_TOL * slew
    slew_b = np.abs(np.abs(b) - slew) < SLEW_TOL * slew
    a = np.where(slew_a, np.sign(a) * slew, a)
    b = np.where(slew_b, np.sign(b) * slew, b)
    jump = np.abs(b - a)
    bend_out = np.abs(m[j - 1] - m[j - 2]) + np.abs(m[j + 2] - m[j + 1])
    ok = (slew_a ^ slew_b) & (jump > corner_v) & ((mid - a) * (mid - b) < 0.0) & (bend_out < STRAIGHT * jump)
    j, a, mid, b = j[ok], a[ok], mid[ok], b[ok]
    tau = np.clip((mid - b) / (a - b), 1e-6, 1.0 - 1e-6)
    return j, tau, v[j] + a * tau


def substeps(v: np.ndarray, n_sub: int, slew: float = np.inf, corner_v: float = CORNER_V) -> np.ndarray:
    """The voltage over each of ``n_sub`` equal sub-steps of every sample interval, (n - 1, n_sub).

    The mean of the reconstructed piecewise-linear voltage over each sub-step: the samples joined
    linearly, plus a knot inside each interval where :func:`corners` finds a slew-limit corner
    (``slew`` in volts per sample; inf: none). The sub-step mean (not the value at its midpoint) gives
    the stack the exact voltage impulse of each sub-step; with no corner it equals the linear
    interpolation at the midpoints, the model's default input.
    """
    v = np.asarray(v, float)
    n = v.size - 1
    tau = np.full(n, 0.5)
    knot = 0.5 * (v[:-1] + v[1:])
    if np.isfinite(slew) and n > 5:
        j, t, vk = corners(v, slew, corner_v)
        tau[j], knot[j] = t, vk
    edges = np.linspace(0.0, 1.0, n_sub + 1)
    v0, v1 = v[:-1, None], v[1:, None]
    tau, knot = tau[:, None], knot[:, None]

    def antiderivative(s):  # integral from 0 to s of the two-segment line through (0, v0), (tau, knot), (1, v1)
        left = np.minimum(s, tau)
        right = np.maximum(s - tau, 0.0)
        f = v0 * left + (knot - v0) * left**2 / (2.0 * tau)
        return f + knot * right + (v1 - knot) * right**2 / (2.0 * (1.0 - tau))

    big = antiderivative(np.broadcast_to(edges, (n, n_sub + 1)))
    return np.diff(big, axis=1) * n_sub


# ---- the command path: when the run records what the amplifier was told
COMMAND_COLUMN = "command"  # optional column of a measured run: the commanded stack voltage, V (docs/formats.md)
ADEQUATE = 1.25  # the amplifier model explains the record when its residual RMS is <= this x the channel noise
BANDWIDTHS_HZ = np.geomspace(300.0, 3.0e5, 16)  # the amplifier-bandwidth grid (plus none), refined around the best


@dataclass(frozen=True)
class CommandFit:
    """The stack voltage rebuilt from the recorded command through the fitted amplifier."""

    volt: np.ndarray  # (n,) stack voltage at the samples
    sub: np.ndarray  # (n - 1, n_sub) stack voltage over every sub-step (the model's input)
    gain: float
    offset_v: float
    bandwidth_hz: float | None  # first-order amplifier bandwidth; None: none found (flat)
    residual_v: float  # RMS of record - rebuilt voltage
    noise_v: float  # the channel noise it is compared with (declared or estimated)
    adequate: bool

    def summary(self) -> dict:
        bw = None if self.bandwidth_hz is None else float(self.bandwidth_hz)
        return {"gain": float(self.gain), "offset_v": float(self.offset_v), "bandwidth_hz": bw,
                "residual_rms_v": float(self.residual_v), "noise_std_v": float(self.noise_v),
                "adequate": bool(self.adequate)}


def lag(u: np.ndarray, bandwidth_hz: float | None, dt: float) -> np.ndarray:
    """A first-order low-pass at ``bandwidth_hz`` per sample (starting settled at ``u[0]``); None: ``u``."""
    from scipy.signal import lfilter

    if not bandwidth_hz:
        return np.asarray(u, float)
    a = float(np.exp(-2.0 * np.pi * bandwidth_hz * dt))
    return lfilter([1.0 - a], [1.0, -a], u, zi=[a * float(u[0])])[0]


def amplifier(u: np.ndarray, flat, dt: float, n_sub: int) -> tuple[np.ndarray, np.ndarray]:
    """(stack voltage at the samples, its mean over every sub-step) of an amplifier told ``u`` (V at the stack).

    The range clip and the continuous slew limit of the machine (``actuator.v_min/v_max``, the slew
    ``max_current / capacitance``): the law of :func:`worm_pipe.sysid.oracle.stack_voltage` (one
    implementation, exact), whose knots include every sub-step edge, so the sub-step means are exact
    too. Here it is applied to a COMMAND, which has no limit in it, never to a recorded stack voltage.
    """
    from worm_pipe.sysid.oracle import stack_voltage

    tau, v = stack_voltage(flat, u, dt, n_sub)
    n = len(u) - 1
    area = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(tau))])
    edges = np.arange(n * n_sub + 1) * (dt / n_sub)
    sub = np.diff(np.interp(edges, tau, area)).reshape(n, n_sub) / (dt / n_sub)
    return np.interp(np.arange(n + 1) * dt, tau, v), sub


def _fit_at(cmd, record, flat, dt, n_sub, bw):
    """Gain and offset by least squares on the samples the limiter leaves alone; (rss, fit tuple)."""
    x = lag(cmd, bw, dt)
    use = np.ones(x.size, bool)
    for _ in range(4):
        g, o = np.linalg.lstsq(np.stack([x[use], np.ones(use.sum())], 1), record[use], rcond=None)[0]
        at, sub = amplifier(g * x + o, flat, dt, n_sub)
        free = np.abs(at - (g * x + o)) < CLEAN_V  # (a sample is the mean of its neighbouring sub-steps:
        # curvature alone moves it by ~1e-4 V, the limiter by volts)
        if free.sum() < 10 or np.array_equal(free, use):
            break
        use = free
    return float(np.sum((record - at) ** 2)), (at, sub, float(g), float(o), bw)


def from_command(cmd: np.ndarray, record: np.ndarray, flat, dt: float, n_sub: int,
                 sigma: float | None = None) -> CommandFit:
    """Fit the amplifier (gain, offset, bandwidth) that takes the recorded command to the recorded voltage.

    The command is exact (a generator's own samples), so the rebuilt stack voltage carries none of
    the channel's noise: the record only calibrates the amplifier, three numbers from thousands of
    samples. The bandwidth is searched on a log grid (and none), then refined (bounded search in log
    frequency). ``adequate``: the record minus the rebuilt voltage is no larger than ``ADEQUATE`` x
    the channel noise (or ``CLEAN_V`` on a clean record); otherwise the amplifier is not this one and
    the caller falls back to :func:`estimate` on the record.
    """
    from scipy.optimize import minimize_scalar

    cmd, record = np.asarray(cmd, float), np.asarray(record, float)
    s = noise_std(record) if sigma is None else float(sigma)
    trials = {bw: _fit_at(cmd, record, flat, dt, n_sub, bw) for bw in (None, *BANDWIDTHS_HZ)}
    best_bw = min(trials, key=lambda b: trials[b][0])
    if best_bw is not None:
        i = int(np.flatnonzero(BANDWIDTHS_HZ == best_bw)[0])
        lo, hi = np.log(BANDWIDTHS_HZ[max(i - 1, 0)]), np.log(BANDWIDTHS_HZ[min(i + 1, BANDWIDTHS_HZ.size - 1)])
        r = minimize_scalar(lambda lb: _fit_at(cmd, record, flat, dt, n_sub, float(np.exp(lb)))[0],
                            bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
        refined = _fit_at(cmd, record, flat, dt, n_sub, float(np.exp(r.x)))
        if refined[0] < trials[best_bw][0]:
            trials[best_bw] = refined
    if best_bw is not None and record.size * np.log(trials[None][0] / trials[best_bw][0]) < np.log(record.size):
        best_bw = None  # BIC: a bandwidth is one parameter more, kept only when it pays for itself
    rss, (at, sub, g, o, bw) = trials[best_bw]
    resid = float(np.sqrt(rss / record.size))
    return CommandFit(at, sub, g, o, bw, resid, s, resid <= max(ADEQUATE * s, CLEAN_V))
