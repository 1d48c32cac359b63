"""Reference optimum: CMA-ES over the env's waveform action (K knots, + frequency).

The action space is the env's own: candidates are mapped to drives by `worm_env.core.action_to_drive`
of a `WormPipe-v0` spec with the same knots and frequency bounds, and scored by the evaluator
(`worm_pipe.agents.baselines.table_rates`, i.e. `worm_env.core.settled_rates`: the env's transition),
on the same machine, voltage range and slew limit. The budget doubles until doubling it gains under
`tol` (the issue's stopping rule).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import partial

import cma
import jax
import jax.numpy as jnp
import numpy as np

from worm_env import core
from worm_env.command_filter import CommandFilter, checked_filter, periodic_response
from worm_env.config import MachineConfig
from worm_env.errors import InputError
from worm_env.metrics import MICRO, reward_um
from worm_env.precision import with_dtype_scope
from worm_env.trusted import check_band, in_band, trusted_band_hz
from worm_pipe.agents.baselines import evaluate_table, table_rates

# The search scores a candidate as the evaluator does (its settle, window and sample step; float32
# instead of float64). Why: a shorter search window (20 ms + 20 ms) was 0.3 % off on the default
# machine but not on a machine whose speed changes as it travels: on a tether twin's calibrated
# machine (drag growing with distance) CMA-ES started from the tuned sine (7.13 mm/s) returned a
# drive the evaluator scored at 5.50 mm/s; searching with the evaluator's windows it returned 8.84
# (session 9, README "worm-design on twins of every effect"). It costs about 1.7x the time.


def _bounds_in_band(machine: MachineConfig, freq, freq_bounds, band) -> tuple[tuple[float, float], tuple[float, float]]:
    """(the frequency bounds searched, the band they were checked against)."""
    given = band is not None
    band = check_band(band, "optimise_knots: band") if given else trusted_band_hz(machine)
    bounds = band if freq_bounds is None else check_band(freq_bounds, "optimise_knots: freq_bounds")
    for f in (bounds if freq is None else (freq,)):
        if not in_band(f, band):
            raise InputError(f"optimise_knots: {f:g} Hz is outside the band [{band[0]:.4g}, {band[1]:.4g}] Hz "
                             f"({'given' if given else 'trusted'} for machine {machine.name}); "
                             "pass band= to opt out")
    return bounds, band


@dataclass
class TrajoptResult:
    knots: np.ndarray
    frequency_hz: float
    metrics: dict  # re-scored with worm_pipe.agents.baselines.evaluate_table (float64, the full window)
    evaluations: int
    history: list = field(default_factory=list)  # (evaluations, best reward speed m/s) per doubling
    seconds: float = 0.0
    band_hi: float | None = None  # harmonics above this were cut from every drive searched (`band_limit`)
    command_filter: CommandFilter | None = None  # every drive searched passed the voltage mode's filter

    def table(self, machine: MachineConfig) -> np.ndarray:
        return knots_drive(machine, self.knots, self.frequency_hz, self.band_hi, self.command_filter)


def knots_drive(machine: MachineConfig, knots, freq: float, band_hi: float | None = None,
                command_filter: CommandFilter | None = None) -> np.ndarray:
    """One period of the drive of `knots` at `freq` as the env plays it (cut above `band_hi` when given,
    as the stack receives it through `command_filter` when given)."""
    knots = np.asarray(knots, float)
    spec = action_spec(machine, len(knots), freq, band_hi=band_hi)
    return drives(spec, machine, knots[None], command_filter=command_filter)[0][0]


def action_spec(machine: MachineConfig, n_knots: int, freq: float | None,
                freq_bounds: tuple[float, float] | str = core.TRUSTED, band_hi: float | None = None) -> core.EnvSpec:
    """The `WormPipe-v0` spec whose waveform action the optimiser searches (frequency free if None;
    with `band_hi`, the env's `band_limit` at that frequency: every harmonic above it cut).

    The bounds are the optimiser's, already checked against its band (`_bounds_in_band`), so the
    env's own trusted-band check is not repeated here.
    """
    opts = {"machine": machine, "n_knots": n_knots, "freq_action": freq is None, "allow_untrusted_freq": True,
            "band_limit": float(band_hi) if band_hi else False}
    if freq is None:
        opts["freq_bounds"] = freq_bounds
    else:  # a fixed frequency: the bounds play no part in the action mapping
        opts["frequency_hz"] = float(freq)
    return core.make_env_params(**opts).spec


def action_of(spec: core.EnvSpec, machine: MachineConfig, table, freq: float) -> np.ndarray:
    """The action nearest a drive: the table at the knots' phases and the frequency's log position
    (the inverse of `drives` for a table made from knots; a warm start for any other one)."""
    v_min, v_max = machine.flat["actuator.v_min"], machine.flat["actuator.v_max"]
    table = np.asarray(table, float)
    knots = table[(np.arange(spec.n_knots) * table.size) // spec.n_knots]
    out = [np.clip(2.0 * (knots - v_min) / (v_max - v_min) - 1.0, -1.0, 1.0)]
    if spec.freq_action:
        u = 2.0 * math.log(freq / spec.freq_lo) / math.log(spec.freq_hi / spec.freq_lo) - 1.0
        out.append([float(np.clip(u, -1.0, 1.0))])
    return np.concatenate(out)


@with_dtype_scope
def drives(spec: core.EnvSpec, machine: MachineConfig, X, dtype=jnp.float64,
           command_filter: CommandFilter | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(tables, frequencies) of a batch of actions, mapped exactly as the env maps them (its
    `band_limit` cut included), then, with `command_filter`, as the voltage mode's hold and filter
    pass them once settled (`worm_env.command_filter.periodic_response`)."""
    v_min, v_max = machine.flat["actuator.v_min"], machine.flat["actuator.v_max"]
    to_drive = jax.vmap(partial(core.action_to_drive, spec), in_axes=(0, None, None))
    tables, freqs = to_drive(jnp.asarray(X, dtype), v_min, v_max)
    if command_filter is not None:
        tables = periodic_response(tables, freqs, command_filter, v_min, v_max)
    return np.asarray(tables, float), np.asarray(freqs, float)


def search_score(spec: core.EnvSpec, machine: MachineConfig, p, X: np.ndarray,
                 regress_weight: float = 1.0, command_filter: CommandFilter | None = None) -> np.ndarray:
    """Reward speed (m/s) of a batch of actions as the search sees it: `table_rates` with the evaluator's
    own defaults (settle, window, step), in float32 (`p`: the machine's float32 parameters, made once
    per search)."""
    tables, fr = drives(spec, machine, X, jnp.float32, command_filter)
    adv, reg = table_rates(p, tables, fr)
    return reward_um(adv, reg, regress_weight) / MICRO


def optimise_knots(
    machine: MachineConfig,
    n_knots: int = 16,
    freq: float | None = 500.0,
    freq_bounds: tuple[float, float] | None = None,
    *,
    band: tuple[float, float] | None = None,
    regress_weight: float = 1.0,
    popsize: int = 32,
    first_budget: int = 3200,
    max_budget: int = 51200,
    tol: float = 0.01,
    seed: int = 0,
    sigma0: float = 0.5,
    x0=None,
    band_limit: bool | float | None = True,
    command_filter: CommandFilter | None = None,
) -> TrajoptResult:
    """CMA-ES from a flat waveform (or `x0`); `freq=None` optimises the frequency too, in `freq_bounds`.

    `band` (default: the machine's trusted band, `worm_env.trusted`) bounds every frequency it may
    return: `freq_bounds` (default: the band) and a fixed `freq` outside it are an InputError.
    `band_limit` (the env's option, on by default; None as the env: the default) bounds the drive's
    other harmonics by the top of `band` too (a number: at that many Hz; False: no cut; anything else
    is an InputError, as in the env): every candidate is cut
    (`worm_env.waveforms.band_limited`). The band's rule holds for every component of a drive, and
    without the cut the optimum hides its power in harmonics above the band (README).
    `command_filter` (`worm_env.command_filter.CommandFilter`, e.g. `core.command_filter_of(spec)`)
    scores every candidate as the voltage mode's hold and filter pass it: the open-loop optimum of the
    actuator a voltage-mode policy drives. A fixed `freq` at or above the hold's Nyquist frequency
    (`CommandFilter.nyquist_hz`) is an InputError (the hold cannot play it); with the frequency free,
    the searched bounds end just below it (`CommandFilter.playable_band`; none left: an InputError).
    """
    t0 = time.perf_counter()
    freq_bounds, band = _bounds_in_band(machine, freq, freq_bounds, band)
    if band_limit is None:  # as in the env: the default
        band_limit = True
    band_limit = core.check_band_limit(band_limit)  # a NumPy bool or number as Python's
    command_filter = checked_filter(command_filter)
    if command_filter is not None:  # a held command plays nothing at or above its Nyquist frequency
        if freq is not None:
            command_filter.check_playable(freq, "optimise_knots: freq")
        else:
            freq_bounds = command_filter.playable_band(*freq_bounds, "optimise_knots: freq_bounds")
    band_hi = None if band_limit is False else float(band[1]) if band_limit is True else float(band_limit)
    spec = action_spec(machine, n_knots, freq, freq_bounds, band_hi)
    dim = spec.act_dim
    score = partial(search_score, spec, machine, machine.to_params(jnp.float32), regress_weight=regress_weight,
                    command_filter=command_filter)

    start = np.zeros(dim) if x0 is None else np.asarray(x0, float)
    es = cma.CMAEvolutionStrategy(start, sigma0, {"popsize": popsize, "bounds": [-1, 1], "seed": seed + 1,
                                                   "verbose": -9, "tolfun": 0, "tolx": 0})
    if x0 is not None:  # the start is a candidate too: CMA-ES samples around its mean, never the mean itself
        es.inject([start], force=True)  # the first generation holds it (no batch of another shape to compile)
    best_x, best_f, evals, history = start, -math.inf, 0, []
    budget = first_budget
    while True:
        while evals < budget:
            X = np.asarray(es.ask())
            f = score(X)
            es.tell(X, -f)
            evals += len(X)
            if f.max() > best_f:
                best_f, best_x = float(f.max()), X[int(np.argmax(f))].copy()
        history.append((evals, best_f))
        gain = history[-1][1] - history[-2][1] if len(history) >= 2 else math.inf  # sign-safe: speeds may be < 0
        if gain < tol * abs(history[-2][1] if len(history) >= 2 else 0.0) or budget >= max_budget:
            break
        budget *= 2
    tables, freqs = drives(spec, machine, best_x[None], command_filter=command_filter)
    f_best = float(freqs[0])
    metrics = evaluate_table(machine, tables[0], f_best, regress_weight=regress_weight)
    knots = best_x[:n_knots]
    return TrajoptResult(knots, f_best, metrics, evals, history, time.perf_counter() - t0, band_hi, command_filter)
