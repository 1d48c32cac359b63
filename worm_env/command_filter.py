"""The voltage mode's command filter: a causal 4th-order Butterworth low-pass at the band's top.

## Why
The waveform mode keeps a drive inside the trusted band by cutting every harmonic above the band's
top (`worm_env.waveforms.band_limited`): a drive there has a period to cut. A voltage-mode policy
commands one sample per control step and has no period; at 20 kHz it could again learn the fast
vibration the rigid model rewards (README, "the trusted band"). What keeps it in the band is what
a real amplifier's bandwidth does: a causal low-pass between the command and the stack.

## The filter
- Butterworth, order 4, corner (-3 dB) at the cut frequency: at the corner 0.71 of an amplitude
  passes, at twice the corner (the lowest mode the band's rule keeps the drive below) 0.062, at three
  times 0.012 (power 0.4 % and 0.015 %). A first-order filter would pass 0.45 and 0.32 there. The
  price is paid inside the band: 0.93 of the amplitude at 0.8x the corner, 0.78 at 0.95x.
- The command is held for a control step (zero-order hold) and the filter is integrated exactly
  over each integrator sub-step (`step_matrices`), so the stack sees the filter's smooth output, not
  the hold's staircase.
- The output is clipped to the stack's range [v_min, v_max], as an amplifier saturates at its rails
  (a Butterworth step overshoots by up to 11 %). A clipped drive regains some harmonics;
  `high_band_power` (closed-loop benchmark) and `out_of_band_power` (worm-eval) measure what is left.
- `CommandFilter` (corner, and the control step the command is held for) is what an open-loop
  reference needs to be scored as the voltage mode would play it: `periodic_response` is the same
  filter on a periodic drive after its transient, each harmonic times the hold's and the filter's
  gains. Without the hold a 5 kHz policy could not reach the reference (a filtered optimum fed
  sample by sample at 5 kHz crawled at 0.96x its prediction; the hold's gain at 566 Hz is 0.98).
- The policy's observation carries the filter's state (`core.observe`), so the filtered voltage mode
  stays a Markov decision process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
from scipy import linalg, signal

from worm_env.errors import InputError

ORDER = 4
HOLD_SLACK = 1e-5  # a frequency search stops this far (relative) below the hold's Nyquist frequency
HIGHEST = jax.lax.Precision.HIGHEST  # no TF32 on a GPU: a 100 V hold would settle 0.05-0.5 V off


def _positive(name: str, value, *, zero_ok: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InputError(f"command filter: {name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not zero_ok):
        raise InputError(f"command filter: {name} must be finite and {'>= 0' if zero_ok else '> 0'}, got {value!r}")
    return v


@dataclass(frozen=True)
class CommandFilter:
    """The voltage mode's path from command to stack: the low-pass's corner (Hz) and the step (s) each
    command is held for (0: a continuous command). `core.command_filter_of(spec)` gives an env's."""

    corner_hz: float
    hold_s: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "corner_hz", _positive("corner_hz", self.corner_hz))
        object.__setattr__(self, "hold_s", _positive("hold_s", self.hold_s, zero_ok=True))

    @property
    def nyquist_hz(self) -> float:
        """The hold's Nyquist frequency 1 / (2 hold_s) (inf without a hold): a command held for `hold_s`
        carries no drive whose fundamental is at or above it (`gain` is 0 there, every drive a constant)."""
        return 0.5 / self.hold_s if self.hold_s else math.inf

    def _unplayable(self) -> str:
        return (f"at or above the command filter's hold Nyquist frequency {self.nyquist_hz:.6g} Hz "
                f"(1 / (2 hold_s), hold_s = {self.hold_s:g} s): a command held that long cannot carry such a drive "
                "(it would be scored as a constant)")

    def check_playable(self, freq_hz, where: str) -> None:
        """An InputError naming `where` when a drive frequency (a number or an array) is at or above
        `nyquist_hz`: a user's request for a drive the voltage mode cannot play."""
        f = np.asarray(freq_hz, float)
        if np.any(f >= self.nyquist_hz):
            raise InputError(f"{where}: {float(np.max(f)):g} Hz is {self._unplayable()}; use a frequency below "
                             f"{self.nyquist_hz:.6g} Hz or a shorter hold")

    def playable_band(self, lo: float, hi: float, where: str) -> tuple[float, float]:
        """The part of a searched band (lo, hi) Hz the hold can play: its top moved just below
        `nyquist_hz` (`HOLD_SLACK`), so a frequency search never scores an unplayable drive (as a
        constant it would win wherever every playable drive goes backward); an InputError naming
        `where` when none of the band is playable."""
        top = self.nyquist_hz * (1.0 - HOLD_SLACK)
        if lo > top:
            raise InputError(f"{where}: the band [{lo:.6g}, {hi:.6g}] Hz lies {self._unplayable()}; search below "
                             f"{self.nyquist_hz:.6g} Hz or shorten the hold")
        return lo, min(hi, top)

    def gain(self, freq_hz):
        """The complex gain from a periodic command's harmonic at `freq_hz` to the stack's command. A
        held command carries nothing at or above the hold's Nyquist frequency (it would alias). What
        the hold adds above it (images of lower harmonics, at the control rate minus them) is left out:
        the filter takes it away where the control rate is well above the corner (0.0006 of an
        amplitude at 4.4 kHz through a 706 Hz corner, at 5 kHz), not near it (at 2 kHz the prediction
        on `round` was 3.5 % high)."""
        f = jnp.asarray(freq_hz)
        if not self.hold_s:
            return gain(f, self.corner_hz)
        hold = jnp.sinc(f * self.hold_s) * jnp.exp(-1j * jnp.pi * f * self.hold_s)
        return jnp.where(f * self.hold_s < 0.5, hold, 0.0) * gain(f, self.corner_hz)


def checked_filter(value) -> CommandFilter | None:
    """`value` if it is a CommandFilter or None; anything else (a bare corner in Hz, true) is an
    InputError: a number alone would not say the command's hold, and true no corner."""
    if value is None or isinstance(value, CommandFilter):
        return value
    raise InputError(f"command_filter must be a CommandFilter (e.g. core.command_filter_of(spec)) or None, "
                     f"got {value!r}")


@cache
def _prototype() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the Butterworth prototype with its corner at 1 rad/s (entries of order one)."""
    z, p, k = signal.butter(ORDER, 1.0, analog=True, output="zpk")
    a, b, c, _ = signal.zpk2ss(z, p, k)
    return a, b[:, 0], c[0]


def rest_state(v) -> jnp.ndarray:
    """The filter's state after a long hold at voltage `v` (its output is then `v`): jnp, traced `v`."""
    a, b, _ = _prototype()
    return jnp.asarray(-np.linalg.solve(a, b)) * v


@cache
def step_matrices(corner_hz: float, dt_step: float, n_sub: int) -> tuple[np.ndarray, ...]:
    """Exact zero-order-hold discretisation of one control step of `n_sub` sub-steps:
    (Yx (n_sub, N), Yu (n_sub,), Phi (N, N), Gamma (N,)) with the output at every sub-step's midpoint
    y = Yx @ x0 + Yu * u and the state after the step x1 = Phi @ x0 + Gamma * u."""
    a, b, c = _prototype()
    w = 2.0 * math.pi * corner_hz
    n = a.shape[0]

    def hold(h: float) -> tuple[np.ndarray, np.ndarray]:  # expm of [[A, B], [0, 0]] * h
        m = np.zeros((n + 1, n + 1))
        m[:n, :n], m[:n, n] = w * a * h, w * b * h
        e = linalg.expm(m)
        return e[:n, :n], e[:n, n]

    h = dt_step / n_sub
    phi_h, gam_h = hold(h)
    phi_m, gam_m = hold(0.5 * h)
    yx, yu = np.zeros((n_sub, n)), np.zeros(n_sub)
    x_of_x0, x_of_u = np.eye(n), np.zeros(n)  # the state at sub-step i's start
    for i in range(n_sub):
        yx[i] = c @ phi_m @ x_of_x0
        yu[i] = c @ (phi_m @ x_of_u + gam_m)
        x_of_x0, x_of_u = phi_h @ x_of_x0, phi_h @ x_of_u + gam_h
    return yx, yu, x_of_x0, x_of_u


def filter_step(corner_hz: float, dt_step: float, n_sub: int, x0, u, v_min, v_max):
    """One control step with the command `u` held: (the stack's command at each sub-step's midpoint,
    clipped to [v_min, v_max], (n_sub,); the filter's state after the step). jnp, vmappable."""
    yx, yu, phi, gam = (jnp.asarray(m, x0.dtype) for m in step_matrices(corner_hz, dt_step, n_sub))
    y = jnp.clip(jnp.matmul(yx, x0, precision=HIGHEST) + yu * u, v_min, v_max)
    return y, jnp.matmul(phi, x0, precision=HIGHEST) + gam * u


def gain(freq_hz, corner_hz: float):
    """The filter's complex gain at `freq_hz` (jnp or NumPy array; the Butterworth poles in closed form)."""
    s = 1j * jnp.asarray(freq_hz) / corner_hz
    k = np.arange(1, ORDER + 1)
    poles = np.exp(1j * np.pi * (2 * k + ORDER - 1) / (2 * ORDER))  # left half-plane, unit circle
    out = 1.0
    for p in poles:
        out = out * (-p) / (s - p)
    return out


def periodic_response(table, freq, filt: CommandFilter, v_min, v_max):
    """One period `table` of a drive at `freq` Hz as the command filter `filt` passes it once settled:
    each harmonic times `filt.gain`, clipped to [v_min, v_max] as the causal filter's output is. jnp;
    tables (..., n) with frequencies (...). A frequency at or above the hold's Nyquist frequency
    (`filt.nyquist_hz`) is an InputError where `freq` is concrete: the held command cannot carry that
    drive, which would otherwise be scored as a constant (under a trace it is not checked; the searches
    keep their frequencies below it, `CommandFilter.playable_band`)."""
    if not isinstance(freq, jax.core.Tracer):
        filt.check_playable(freq, "periodic_response")
    table = jnp.asarray(table)
    n = table.shape[-1]
    k = jnp.arange(n // 2 + 1)
    g = filt.gain(k * jnp.asarray(freq, table.dtype)[..., None])
    out = jnp.fft.irfft(jnp.fft.rfft(table, axis=-1) * g, n=n, axis=-1).astype(table.dtype)
    return jnp.clip(out, v_min, v_max)
