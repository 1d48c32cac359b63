"""Drive waveforms: the one place that owns the waveform parameterisation.

A periodic drive is a table of voltages at phases k / n (k = 0..n-1) of one period, read with
periodic linear interpolation. The shapes start at v_min so a drive begins without a jump.
These are commanded voltages, before the amplifier's slew limit (the model applies that).
"""

from __future__ import annotations

import csv
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from worm_env.errors import InputError

SHAPES = ("sine", "sawtooth", "trapezoid", "square")
TABLE_SIZE = 256  # voltages per period of a drive table (phases k / TABLE_SIZE)
MIN_FILE_ROWS = TABLE_SIZE  # a waveform file resolves a period at least as finely as a table


class WaveformError(InputError):
    """A waveform file or specification that cannot be used."""


def shape_table(
    shape: str, v_min: float, v_max: float, n: int = TABLE_SIZE, duty: float | None = None
) -> np.ndarray:
    """One period of a named shape at phases k / n.

    - sine: v_min + (v_max - v_min) * (1 - cos(2 pi phi)) / 2 (the seed's harmonic drive)
    - sawtooth: linear rise over `duty` of the period (default 0.9), linear fall over the rest
    - trapezoid: rise, hold, fall, hold; `duty` is the rise (= fall) fraction (default 0.25)
    - square: low for the first half, high for the last `duty` of the period (default 0.5)
    """
    if duty is not None and not 0.0 < duty < (0.5 if shape == "trapezoid" else 1.0):
        raise WaveformError(f"duty must lie in (0, {0.5 if shape == 'trapezoid' else 1}), got {duty}")
    phi = np.arange(n) / n
    if shape == "sine":
        u = 0.5 * (1.0 - np.cos(2.0 * np.pi * phi))
    elif shape == "sawtooth":
        r = 0.9 if duty is None else duty
        u = np.where(phi < r, phi / r, (1.0 - phi) / (1.0 - r))
    elif shape == "trapezoid":
        r = 0.25 if duty is None else duty
        u = np.interp(phi, [0.0, r, 0.5, 0.5 + r, 1.0], [0.0, 1.0, 1.0, 0.0, 0.0])
    elif shape == "square":
        r = 0.5 if duty is None else duty
        u = (phi >= 1.0 - r).astype(float)
    else:
        raise WaveformError(f"unknown waveform {shape!r}; expected one of {SHAPES} or a CSV file")
    return v_min + (v_max - v_min) * u


def knots_table(knots, v_min, v_max, n: int = TABLE_SIZE):
    """K knots in [-1, 1] (equally spaced in phase, periodic) -> a table of n voltages.

    Linear periodic interpolation keeps the drive inside [v_min, v_max]; works on jnp arrays, so a
    trajectory optimiser can differentiate through it.
    """
    knots = jnp.clip(jnp.asarray(knots), -1.0, 1.0)
    k = knots.shape[-1]
    pos = jnp.arange(n) * (k / n)
    i0 = jnp.floor(pos).astype(jnp.int32)
    w = (pos - i0).astype(knots.dtype)
    u = knots[..., i0 % k] * (1.0 - w) + knots[..., (i0 + 1) % k] * w
    return v_min + (v_max - v_min) * 0.5 * (u + 1.0)


CUT_SLACK = 1e-6  # a harmonic this much (relative) above the cut is kept: float32's frequency at the band's top
# (log_frequency at u = 1) lands ~6e-8 above it, and a tighter test cut the fundamental itself (session 29)


def band_limited(table, freq, hi, v_min, v_max):
    """One period `table` of a drive at `freq` Hz with every harmonic above `hi` Hz removed, then its
    swing about its mean scaled down just enough to stay inside [v_min, v_max] (the cut's overshoot);
    jnp, vmappable over tables and frequencies.

    Why: the trusted band (`worm_env.trusted`) bounds a drive's fundamental by half the lowest mode
    the model idealises, and the same reason bounds every other component of the drive. Without the
    cut, CMA-ES with 32 knots on a bristle twin found 46 mm/s "at 688 Hz" with 99 % of the drive's
    power in harmonics 2-8 (1.4-5.5 kHz, the bristles' unmodelled bending mode and above). Scaling,
    not clipping: a clipped drive would carry harmonics above `hi` again.
    """
    table = jnp.asarray(table)
    n = table.shape[-1]
    k = jnp.arange(n // 2 + 1)
    keep = k * jnp.asarray(freq, table.dtype)[..., None] <= hi * (1.0 + CUT_SLACK)
    cut = jnp.fft.irfft(jnp.fft.rfft(table, axis=-1) * keep, n=n, axis=-1).astype(table.dtype)
    mean = jnp.mean(cut, axis=-1, keepdims=True)
    up = jnp.max(cut, axis=-1, keepdims=True) - mean
    down = mean - jnp.min(cut, axis=-1, keepdims=True)
    tiny = jnp.finfo(table.dtype).tiny
    scale = jnp.minimum((v_max - mean) / jnp.maximum(up, tiny), (mean - v_min) / jnp.maximum(down, tiny))
    return mean + jnp.clip(scale, 0.0, 1.0) * (cut - mean)


def out_of_band_fraction(table, freq: float, hi: float) -> float:
    """The share of a drive's swing power (its harmonics' power, the mean left out) above `hi` Hz:
    0 for a drive inside the trusted band, 0.99 for the 46 mm/s drive in `band_limited`'s note."""
    power = np.abs(np.fft.rfft(np.asarray(table, float)))[1:] ** 2
    k = np.arange(1, power.size + 1)
    total = power.sum()
    return float(power[k * float(freq) > hi * (1.0 + CUT_SLACK)].sum() / total) if total > 0 else 0.0


def log_frequency(u, lo: float, hi: float):
    """u in [-1, 1] -> a frequency in [lo, hi] on a log scale (octaves equally likely); jnp or NumPy in."""
    return lo * (hi / lo) ** (0.5 * (jnp.clip(u, -1.0, 1.0) + 1.0))


@partial(jax.jit, static_argnames="n_samples")
def sample_table(table, freq, dt_sample, n_samples: int, phase0=0.0):
    """Command samples at t_j = j * dt_sample, j = 0..n_samples (n_samples + 1 values).

    `table` is one period; `freq` and `dt_sample` may be traced. Phases wrap, so any frequency works.
    """
    table = jnp.asarray(table)
    n = table.shape[-1]
    j = jnp.arange(n_samples + 1, dtype=table.dtype)
    phase = jnp.mod(phase0 + j * (dt_sample * freq), 1.0) * n
    i0 = jnp.floor(phase).astype(jnp.int32)
    w = phase - i0
    return table[..., i0 % n] * (1.0 - w) + table[..., (i0 + 1) % n] * w


def _waveform_rows(path: Path) -> np.ndarray:
    """The (t, voltage) rows of a waveform file as floats, header checked exactly."""
    from worm_env.files import read_text

    try:
        rows = [r for r in csv.reader(read_text(path, "waveform CSV (t,voltage)", WaveformError).splitlines())
                if any(c.strip() for c in r)]
    except csv.Error as exc:
        raise WaveformError(f"{path}: not a CSV file ({exc})") from None
    head = [c.strip().lstrip("\ufeff") for c in rows[0][:2]] if rows else []
    if head != ["t", "voltage"]:
        hint = " (column names are case-sensitive)" if [c.lower() for c in head] == ["t", "voltage"] else ""
        raise WaveformError(f"{path}: expected a header row starting with 't,voltage', found {head}{hint}")
    data = np.empty((len(rows) - 1, 2))
    for i, r in enumerate(rows[1:]):
        try:
            data[i] = float(r[0]), float(r[1])
        except (ValueError, IndexError):
            raise WaveformError(f"{path}: row {i + 2}: expected numeric t and voltage, got {r[:2]}") from None
    if not np.all(np.isfinite(data)):
        row = int(np.argmax(~np.all(np.isfinite(data), axis=1))) + 2
        raise WaveformError(f"{path}: row {row}: t and voltage must be finite numbers")
    return data


#: A voltage more than this share of the drive range beyond [v_min, v_max] is a unit mistake (mV, kV),
#: not a drive the amplifier clips: the measured-run reader and the waveform readers refuse it.
FAR_OUTSIDE = 0.5


def far_outside(v: np.ndarray, v_min: float, v_max: float) -> int | None:
    """The index of the sample farthest outside [v_min, v_max] when any lies beyond ``FAR_OUTSIDE`` of
    the range (a likely unit mistake); None when every sample is within it."""
    width = v_max - v_min
    lo, hi = float(np.min(v)), float(np.max(v))
    if hi > v_max + FAR_OUTSIDE * width:
        return int(np.argmax(v))
    if lo < v_min - FAR_OUTSIDE * width:
        return int(np.argmin(v))
    return None


def check_waveform_suffix(option: str, path: str | Path) -> None:
    """A waveform file ends in .csv, for every command that reads or writes one (docs/formats.md)."""
    if Path(path).suffix != ".csv":
        raise WaveformError(f"{option}: {path}: a waveform file ends in .csv (docs/formats.md)")


def check_drive_range(path: str | Path, table: np.ndarray, v_min: float, v_max: float) -> None:
    """A waveform file's voltages within reach of the machine's range (`far_outside`); a
    `WaveformError` naming the row otherwise. Values a little outside are the amplifier's to clip."""
    i = far_outside(table, v_min, v_max)
    if i is not None:
        raise WaveformError(f"{path}: row {i + 2}, column voltage: {table[i]:.6g} V is far outside the machine's "
                            f"range [{v_min:g}, {v_max:g}] V; expected volts of the command (wrong units?)")


def load_waveform_csv(path: str | Path) -> tuple[np.ndarray, float]:
    """Read a waveform file (docs/formats.md, waveform files): columns t,voltage; returns (voltages, period).

    Every problem is a `WaveformError` naming the file (and the row): a folder, a binary or non-UTF-8
    file, a wrong header, a non-numeric or non-finite cell, too few rows, time not from 0, not
    increasing or not uniform. The period's cost is the caller's check (worm-sim refuses a long run)."""
    path = Path(path)
    data = _waveform_rows(path)
    if len(data) < MIN_FILE_ROWS:
        raise WaveformError(f"{path}: needs at least {MIN_FILE_ROWS} rows for one period, found {len(data)}")
    t, v = data[:, 0], data[:, 1]
    if abs(t[0]) > 1e-12:
        raise WaveformError(f"{path}: the period must start at t = 0, found t = {t[0]:g}")
    step = np.diff(t)
    if np.any(step <= 0):
        raise WaveformError(f"{path}: row {int(np.argmax(step <= 0)) + 3}: t must increase strictly")
    if np.ptp(step) > 0.01 * step.mean():
        raise WaveformError(f"{path}: the time step must be uniform within 1 %")
    if np.max(np.abs(v)) > 1e6:
        raise WaveformError(f"{path}: voltage {np.max(np.abs(v)):g} V is not a drive voltage (wrong units?)")
    period = float(t[-1] + step.mean())
    if not np.isfinite(1.0 / period):
        raise WaveformError(f"{path}: period {period:g} s is not usable")
    return v, period


def save_waveform_csv(path: str | Path, table, period: float) -> None:
    """Write one period as `t,voltage` rows (at least 256; tables are resampled up if shorter), atomically."""
    import io

    from worm_env.measured_run import atomic_write_text

    table = np.asarray(table, dtype=float)
    if len(table) < MIN_FILE_ROWS:
        table = np.asarray(sample_table(jnp.asarray(table), 1.0, 1.0 / MIN_FILE_ROWS, MIN_FILE_ROWS - 1))
    n = len(table)
    t = np.arange(n) * (period / n)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t", "voltage"])
    for ti, vi in zip(t, table, strict=True):
        w.writerow([f"{ti:.9e}", f"{vi:.6f}"])
    atomic_write_text(path, buf.getvalue())
