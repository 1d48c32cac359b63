"""Reference optimum: CMA-ES over the K knots of `worm_env.waveforms.knots_table` (+ frequency).

Same machine, voltage range and slew limit as the env; scored by `worm_pipe.agents.baselines`' evaluator (its
reward speed). The budget doubles until doubling it gains under `tol` (the issue's stopping rule).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cma
import jax.numpy as jnp
import numpy as np

from worm_env.config import MachineConfig
from worm_env.errors import InputError
from worm_env.metrics import MICRO, reward_um
from worm_env.trusted import check_band, in_band, machine_band_hz
from worm_env.waveforms import TABLE_SIZE, knots_table, log_frequency
from worm_pipe.agents.baselines import evaluate_table, table_rates

SEARCH_S = 0.02  # s settle and s window during the search (the evaluation uses 0.05 s each: 0.3 % apart)
SEARCH_DT = 5e-6


def _bounds_in_band(machine: MachineConfig, freq, freq_bounds, band) -> tuple[float, float]:
    given = band is not None
    band = check_band(band, "optimise_knots: band") if given else machine_band_hz(machine)
    bounds = band if freq_bounds is None else check_band(freq_bounds, "optimise_knots: freq_bounds")
    for f in (bounds if freq is None else (freq,)):
        if not in_band(f, band):
            raise InputError(f"optimise_knots: {f:g} Hz is outside the band [{band[0]:.4g}, {band[1]:.4g}] Hz "
                             f"({'given' if given else 'trusted'} for machine {machine.name}); "
                             "pass band= to opt out")
    return bounds


@dataclass
class TrajoptResult:
    knots: np.ndarray
    frequency_hz: float
    metrics: dict  # re-scored with worm_pipe.agents.baselines.evaluate_table (float64, the full window)
    evaluations: int
    history: list = field(default_factory=list)  # (evaluations, best reward speed m/s) per doubling
    seconds: float = 0.0

    def table(self, machine: MachineConfig) -> np.ndarray:
        v_min, v_max = machine.flat["actuator.v_min"], machine.flat["actuator.v_max"]
        return np.asarray(knots_table(jnp.asarray(self.knots), v_min, v_max, TABLE_SIZE))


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
) -> TrajoptResult:
    """CMA-ES from a flat waveform (or `x0`); `freq=None` optimises the frequency too, in `freq_bounds`.

    `band` (default: the machine's trusted band, `worm_env.trusted`) bounds every frequency it may
    return: `freq_bounds` (default: the band) and a fixed `freq` outside it are an InputError.
    """
    t0 = time.perf_counter()
    freq_bounds = _bounds_in_band(machine, freq, freq_bounds, band)
    p = machine.to_params(jnp.float32)
    v_min, v_max = machine.flat["actuator.v_min"], machine.flat["actuator.v_max"]
    dim = n_knots + (freq is None)

    def score(X: np.ndarray) -> np.ndarray:
        tables = knots_table(jnp.asarray(X[:, :n_knots], jnp.float32), v_min, v_max, TABLE_SIZE)
        fr = np.full(len(X), freq) if freq is not None else np.asarray(log_frequency(X[:, -1], *freq_bounds))
        adv, reg = table_rates(p, tables, fr, settle_s=SEARCH_S, window_s=SEARCH_S, dt=SEARCH_DT)
        return reward_um(adv, reg, regress_weight) / MICRO

    start = np.zeros(dim) if x0 is None else np.asarray(x0, float)
    es = cma.CMAEvolutionStrategy(start, sigma0, {"popsize": popsize, "bounds": [-1, 1], "seed": seed + 1,
                                                   "verbose": -9, "tolfun": 0, "tolx": 0})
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
        if len(history) >= 2 and history[-1][1] < (1 + tol) * history[-2][1] or budget >= max_budget:
            break
        budget *= 2
    knots = best_x[:n_knots]
    f_best = float(freq) if freq is not None else float(log_frequency(best_x[-1], *freq_bounds))
    table = knots_table(jnp.asarray(knots), v_min, v_max, TABLE_SIZE)
    metrics = evaluate_table(machine, np.asarray(table), f_best, regress_weight=regress_weight)
    return TrajoptResult(knots, f_best, metrics, evals, history, time.perf_counter() - t0)
