"""Open-loop baselines and the one evaluator every waveform (baseline, policy, optimum) goes through.

`reward_speed_m_s` is the reward rate: (advance - regress_weight * regress) per cycle times the
frequency, i.e. `worm_env.metrics.reward_um` per cycle in m, per second. The same function scores
the policy's waveform, the sines and the trajectory optimum, on the same machine, from rest, over a
window in time after the machine has settled (SETTLE_S, WINDOW_S), of whole periods
(`worm_env.core.settled_rates`).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from worm_env.command_filter import CommandFilter, checked_filter, periodic_response
from worm_env.config import MachineConfig
from worm_env.core import settled_rates
from worm_env.metrics import MICRO, reward_um
from worm_env.physics import MachineParams
from worm_env.precision import float64, with_dtype_scope
from worm_env.simulate import DEFAULT_MAX_DT, substeps_for
from worm_env.trusted import check_band, trusted_band_hz
from worm_env.waveforms import shape_table

EVAL_DT = 5e-6  # s, command sample step of the evaluator (tables are read with interpolation)
SETTLE_S = 0.05  # s skipped from rest: the blocks take ~20 ms to build up their sliding speed
WINDOW_S = 0.05  # s measured after that
# 100 Hz to 4 kHz: the band a 16-knot waveform at 500 Hz can express (8th harmonic). Above it the
# rigid-bristle model's speed jumps erratically with frequency (e.g. 48 mm/s at 7.7 kHz, 70 mm/s at
# 20 kHz near the stack's resonance) and collapses once the bristles are compliant: not a drive to tune.
SINE_GRID_HZ = tuple(float(f) for f in np.round(np.geomspace(100.0, 4000.0, 41)))


@partial(jax.jit, static_argnames=("n_settle", "n_window", "n_sub"))
def _rates(p: MachineParams, tables, freqs, dt, n_settle: int, n_window: int, n_sub: int):
    """`worm_env.core.settled_rates` of a batch of periodic drives (vmapped over tables, freqs)."""
    return jax.vmap(lambda table, freq: settled_rates(p, table, freq, dt, n_settle, n_window, n_sub))(tables, freqs)


@with_dtype_scope
def table_rates(
    machine: MachineParams,
    tables,
    freqs,
    *,
    settle_s: float = SETTLE_S,
    window_s: float = WINDOW_S,
    dt: float = EVAL_DT,
    max_dt: float = DEFAULT_MAX_DT,
) -> tuple[np.ndarray, np.ndarray]:
    """(advance, regress) per second of each (table, freq) pair, from rest after `settle_s`, in p's dtype."""
    p = machine
    tables = jnp.atleast_2d(jnp.asarray(np.asarray(tables, float), p.dtype))
    freqs = jnp.broadcast_to(jnp.asarray(np.asarray(freqs, float), p.dtype), tables.shape[:1])
    n_settle, n_window = int(round(settle_s / dt)), int(round(window_s / dt))
    adv, reg = jax.device_get(_rates(p, tables, freqs, jnp.asarray(dt, p.dtype), n_settle, n_window,
                                     substeps_for(dt, max_dt)))
    return np.asarray(adv, float), np.asarray(reg, float)


@with_dtype_scope
def evaluate_tables(
    machine: MachineConfig | MachineParams,
    tables,
    freqs,
    *,
    regress_weight: float = 1.0,
    settle_s: float = SETTLE_S,
    window_s: float = WINDOW_S,
    dt: float = EVAL_DT,
    max_dt: float = DEFAULT_MAX_DT,
    dtype=jnp.float64,
) -> list[dict]:
    """Metrics of each (table, freq) pair: the common scoring of every drive in the project."""
    p = machine.to_params(dtype) if isinstance(machine, MachineConfig) else machine
    tables = np.atleast_2d(np.asarray(tables, float))
    freqs = np.broadcast_to(np.asarray(freqs, float), tables.shape[:1])
    adv, reg = table_rates(p, tables, freqs, settle_s=settle_s, window_s=window_s, dt=dt, max_dt=max_dt)
    out = []
    for a, r, f in zip(adv, reg, freqs, strict=True):
        a_c, r_c = a / f, r / f  # per cycle
        out.append({
            "frequency_hz": float(f),
            "advance_per_cycle_m": float(a_c),
            "regress_per_cycle_m": float(r_c),
            "speed_m_s": float(a),
            "reward_per_cycle_um": float(reward_um(a_c, r_c, regress_weight)),
            "reward_speed_m_s": float(reward_um(a_c, r_c, regress_weight) / MICRO * f),
        })
    return out


def evaluate_table(machine, table, freq: float, **kw) -> dict:
    return evaluate_tables(machine, np.asarray(table)[None], [freq], **kw)[0]


def shape_baseline(machine: MachineConfig, shape: str, freq: float, **kw) -> dict:
    """A named shape (sine | sawtooth | trapezoid | square) at one frequency over the full range."""
    from worm_env.trusted import trusted_band_hz
    from worm_env.waveforms import out_of_band_fraction

    v_min, v_max = machine.flat["actuator.v_min"], machine.flat["actuator.v_max"]
    table = shape_table(shape, v_min, v_max)
    res = evaluate_table(machine, table, freq, **kw)
    # a named shape is played as named, uncut: say how much of it lies above the trusted band
    return {"shape": shape, **res, "out_of_band_power": out_of_band_fraction(table, freq, trusted_band_hz(machine)[1])}


def best_tuned(machine: MachineConfig, shape: str = "sine", grid=SINE_GRID_HZ, band=None,
               command_filter: CommandFilter | None = None, **kw) -> dict:
    """The shape at the frequency (grid, then a finer grid around the best) of best reward speed.

    The search stays in `band` (low, high) Hz, by default the machine's trusted band
    (`worm_env.trusted`): grid points outside it are moved to its ends. `band_hz` says what was searched.
    With `command_filter` the shape is scored as the voltage mode's hold and filter pass it once
    settled (`worm_env.command_filter.periodic_response`); the result records it. The search then
    stays below the hold's Nyquist frequency (`CommandFilter.playable_band`: `band_hz` ends just below
    it; a band wholly above it is an InputError): a drive there is unplayable, and, scored as the
    constant it would be, it beat every playable drive of a machine that goes backward.
    """
    v_min, v_max = machine.flat["actuator.v_min"], machine.flat["actuator.v_max"]
    table = shape_table(shape, v_min, v_max)
    lo, hi = check_band(band, "best_tuned: band") if band is not None else trusted_band_hz(machine)
    command_filter = checked_filter(command_filter)
    if command_filter is not None:  # a held command plays nothing at or above its Nyquist frequency
        lo, hi = command_filter.playable_band(lo, hi, "best_tuned")
    freqs = np.unique(np.clip(np.asarray(grid, float), lo, hi))

    def search(freqs):
        tables = np.repeat(table[None], len(freqs), 0)
        if command_filter is not None:
            with float64():
                tables = np.asarray(periodic_response(tables, np.asarray(freqs), command_filter, v_min, v_max))
        res = evaluate_tables(machine, tables, freqs, **kw)
        return max(res, key=lambda r: r["reward_speed_m_s"])

    best = search(freqs)
    f0 = best["frequency_hz"]
    fine = search(np.clip(np.geomspace(f0 / 1.1, f0 * 1.1, 17), freqs[0], freqs[-1]))
    out = {"shape": shape, **max(best, fine, key=lambda r: r["reward_speed_m_s"]), "band_hz": [lo, hi]}
    if command_filter is not None:
        out["command_filter"] = {"corner_hz": command_filter.corner_hz, "hold_s": command_filter.hold_s}
    return out


def all_baselines(machine: MachineConfig, freq: float, **kw) -> dict[str, dict]:
    """The named baselines of worm-eval: same-frequency shapes and the best-tuned sine."""
    return {
        "sine_same_freq": shape_baseline(machine, "sine", freq, **kw),
        "sine_best_tuned": best_tuned(machine, "sine", **kw),
        "sawtooth_same_freq": shape_baseline(machine, "sawtooth", freq, **kw),
        "trapezoid_same_freq": shape_baseline(machine, "trapezoid", freq, **kw),
    }
