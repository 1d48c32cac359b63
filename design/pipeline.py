"""`worm-design`'s stages: measured runs -> calibrated machine -> candidate drives -> the best, scored.

Why this order: a drive is only worth what the model it was designed on is worth, so every
candidate is designed on the calibrated machine (never the nominal one), inside the frequency band
where that model is trusted (`worm_env.trusted`), and every candidate is scored the same way
(`worm_pipe.agents.baselines.evaluate_tables`, float64) on the calibrated machine and on machines drawn over
the identified 95 % intervals (`calibrated_uncertainty.yaml`). The user gets the candidate with the
best MEAN reward speed over those draws, whichever method found it; the report says which won.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import qmc

from worm_env.config import MachineConfig, load_machine
from worm_env.errors import InputError
from worm_env.files import load_yaml
from worm_env.trusted import trusted_band_hz
from worm_env.waveforms import shape_table
from worm_pipe.agents.baselines import best_tuned, evaluate_tables
from worm_pipe.agents.trajopt import action_of, action_spec, optimise_knots

Progress = Callable[[str], None]
N_KNOTS = 16  # knots of the trajectory optimum's waveform


class DesignError(InputError):
    """A dataset or an identification result that a drive cannot be designed from."""


@dataclass(frozen=True)
class Budget:
    """How much work each stage may do (`--quick` and the default)."""

    draws: int = 16  # machines drawn over the uncertainty
    sine_grid: int = 25  # frequencies of the tuned-sine search
    trajopt_evals: int = 6400  # CMA-ES evaluations of each start of the optimum
    trajopt_starts: int = 4  # independent CMA-ES runs (the best one is kept): the landscape has many optima
    ppo_timesteps: int = 60_000  # learner steps (0: no learner)
    bootstrap: int = 0  # identify's bootstrap over runs


# the learner runs the tuned JAX PPO (configs/train/ppo_jax.yaml, 1024 envs x 1 step): on a bristle twin's
# calibrated machine 8192 steps took 22 s (8.75 mm/s), 16 384 37 s (10.57), 32 768 63 s (15.68); with the
# dataclass's 16 x 64 shape 8192 steps took 117 s for -1.08 mm/s (session 10, README)
QUICK = Budget(draws=6, sine_grid=13, trajopt_evals=1600, trajopt_starts=4, ppo_timesteps=16_384)
DEFAULT = Budget()


@dataclass
class Drive:
    """One candidate drive: a period table at a frequency, and what the models predict for it."""

    method: str
    table: np.ndarray
    frequency_hz: float
    calibrated: dict = field(default_factory=dict)  # evaluate_tables metrics on the calibrated machine
    draws: list[float] = field(default_factory=list)  # reward speed on each uncertainty draw
    discrepancy: float = 0.0  # relative model-form error measured on held-out runs (`model_discrepancy`)

    @property
    def robust_reward_speed(self) -> float:
        return float(np.mean(self.draws)) if self.draws else self.calibrated["reward_speed_m_s"]

    def parameter_interval(self) -> list[float]:
        """[lo, hi] of the reward speed over the draws (2.5th and 97.5th percentiles), stretched to hold
        the calibrated machine's own speed. Why: the calibrated machine is the centre of the uncertainty,
        and a drive optimised on it sits at a speed maximum there, so every draw can lie below it
        (measured on a bristle twin: 20.59 mm/s calibrated, the draws' interval [11.85, 19.05])."""
        cal = float(self.calibrated["reward_speed_m_s"])
        vals = np.asarray(self.draws or [cal])
        return [min(float(np.percentile(vals, 2.5)), cal), max(float(np.percentile(vals, 97.5)), cal)]

    def interval(self) -> list[float]:
        """The parameter interval widened by the model-form error: +-discrepancy x |prediction|.

        Why: parameter intervals only say how well the data pin the parameters of THIS model; how
        wrong the model itself is shows only on runs the fit did not use (`model_discrepancy`).
        """
        lo, hi = self.parameter_interval()
        half = self.discrepancy * abs(self.calibrated["reward_speed_m_s"])
        return [lo - half, hi + half]

    def summary(self) -> dict:
        return {
            "frequency_hz": self.frequency_hz,
            "reward_speed_m_s": self.calibrated["reward_speed_m_s"],
            "speed_m_s": self.calibrated["speed_m_s"],
            "interval_m_s": self.interval(),
            "interval_parameters_m_s": self.parameter_interval(),
            "mean_over_uncertainty_m_s": self.robust_reward_speed,
        }


# ---------------------------------------------------------------- the calibrated machine


def load_intervals(path: Path, cfg: MachineConfig) -> dict[str, tuple[float, float]]:
    """`calibrated_uncertainty.yaml` -> {dotted name: (lo, hi)} of the names the machine has."""
    if not path.is_file():
        return {}
    raw = load_yaml(path, "uncertainty YAML", DesignError) or {}
    if not isinstance(raw, Mapping):
        raise DesignError(f"{path}: expected a mapping of dotted names to [lo, hi]")
    out = {}
    for name, bounds in raw.items():
        if name not in cfg.flat or not isinstance(bounds, list | tuple) or len(bounds) != 2:
            continue  # an effect's term the calibrated machine does not carry, or a malformed entry
        lo, hi = (float(b) for b in bounds)
        if math.isfinite(lo) and math.isfinite(hi) and lo < hi:
            out[name] = (lo, hi)
    return out


def draw_machines(cfg: MachineConfig, intervals: Mapping[str, tuple[float, float]], n: int,
                  seed: int) -> list[MachineConfig]:
    """`n` machines over the intervals (a Latin hypercube; draws the schema refuses are skipped)."""
    if not intervals or n <= 0:
        return []
    names = sorted(intervals)
    unit = qmc.LatinHypercube(d=len(names), seed=seed).random(n)
    out = []
    for row in unit:
        values = {k: intervals[k][0] + u * (intervals[k][1] - intervals[k][0]) for k, u in zip(names, row, strict=True)}
        values = {k: max(v, 1e-12) if cfg.flat[k] > 0 else v for k, v in values.items()}
        try:
            out.append(cfg.with_values(values))
        except InputError:
            continue  # e.g. a kinetic level drawn above its static one: not a machine
    return out


# ---------------------------------------------------------------- candidates


def score(drive: Drive, cfg: MachineConfig, machines: list[MachineConfig]) -> Drive:
    """Fill the drive's calibrated metrics and its reward speed on every draw."""
    drive.calibrated = evaluate_tables(cfg, drive.table[None], [drive.frequency_hz])[0]
    drive.draws = [evaluate_tables(m, drive.table[None], [drive.frequency_hz])[0]["reward_speed_m_s"]
                   for m in machines]
    return drive


def tuned_sine(cfg: MachineConfig, band: tuple[float, float], n_grid: int) -> Drive:
    """The full-swing sine at the frequency of best reward speed on the calibrated machine, in the band
    (`worm_pipe.agents.baselines.best_tuned` over `n_grid` log-spaced frequencies, then a finer grid)."""
    best = best_tuned(cfg, "sine", grid=tuple(np.geomspace(band[0], band[1], n_grid)), band=band)
    return Drive("sine_tuned", shape_table("sine", cfg.flat["actuator.v_min"], cfg.flat["actuator.v_max"]),
                 float(best["frequency_hz"]))


def trajectory_optimum(cfg: MachineConfig, band: tuple[float, float], evals: int, seed: int,
                       x0s: Sequence = (), starts: int = 1) -> Drive:
    """CMA-ES over 16 knots and the frequency (log-mapped onto the band) on the calibrated machine.

    ``starts`` independent runs (seeds ``seed``, ``seed + 1``, ...), ``evals`` evaluations each, the
    fastest on the evaluator kept (keeping the start of best mean over the draws instead was tried:
    worse on the true machines of two twins of seven, README); run i starts from ``x0s[i]`` (an
    action, or a `Drive` mapped by
    `worm_pipe.agents.trajopt.action_of`), the flat waveform past the list. Why several: on a compliant
    twin six seeds of 3200 evaluations from the flat waveform ended at 15.2-24.2 mm/s, one stuck at
    15.2 whatever the budget (README, "worm-design on twins of every effect"). Why from a drive: a
    start from the tuned sine gives CMA-ES the sine to beat instead of finding it again. Every
    candidate keeps its harmonics inside the band (`band_limit`): on a bristle twin the optimum
    without the cut held 96 % of its power above the band, and cut it did 0.2 mm/s (README).
    """
    spec = action_spec(cfg, N_KNOTS, None, band)
    x0s = [action_of(spec, cfg, x.table, x.frequency_hz) if isinstance(x, Drive) else x for x in x0s]
    runs = [optimise_knots(cfg, N_KNOTS, freq=None, freq_bounds=band, first_budget=evals, max_budget=evals,
                           seed=seed + i, x0=x0s[i] if i < len(x0s) else None, band_limit=True)
            for i in range(max(starts, 1))]
    res = max(runs, key=lambda r: r.metrics["reward_speed_m_s"])
    return Drive("trajopt", res.table(cfg), float(res.frequency_hz))


def learned(cfg: MachineConfig, intervals: Mapping[str, tuple[float, float]], band: tuple[float, float],
            timesteps: int, seed: int) -> tuple[Drive, np.ndarray]:
    """The JAX PPO on WormPipe-v0 (calibrated machine randomised over the intervals, frequency in the band),
    with the trainer's tuned config (`ppo_jax.load_config`: its 1024 envs run side by side, where the
    dataclass's SB3 shape, 16 x 64, steps 64 times in sequence at a width of 16).

    The env cuts every harmonic above the band (`band_limit`), so the learner trains on the drives
    it is scored by. Returns the policy's deterministic drive after an episode (its last action) and
    that action.
    """
    import jax
    import jax.numpy as jnp

    from worm_env import core
    from worm_pipe.agents import ppo_jax

    scale = {k: (lo / cfg.flat[k], hi / cfg.flat[k]) for k, (lo, hi) in intervals.items()
             if cfg.flat[k] > 0 and lo > 0}
    opts = {"machine": cfg, "freq_action": True, "freq_bounds": band, "dtype": "float32", "band_limit": float(band[1]),
            "randomise": {"scale": scale} if scale else None}
    result = ppo_jax.train(opts, ppo_jax.load_config(), total_timesteps=timesteps, seed=seed)
    params = core.make_env_params(**opts)
    obs, state = core.reset_to(params, None)
    action = None
    for _ in range(params.spec.max_episode_steps):
        action = jnp.clip(ppo_jax.policy_mean(result.policy, obs), -1.0, 1.0)
        obs, state, _, _, _ = core.step(params, state, action, jax.random.PRNGKey(0))
    table, freq = core.action_to_drive(params.spec, action, cfg.flat["actuator.v_min"], cfg.flat["actuator.v_max"])
    return Drive("ppo_jax", np.asarray(table, float), float(freq)), np.asarray(action, float)


TRAVEL_EDGE = 20  # samples averaged at each end of a run to read its travel (the 10 nm noise averages out)


def run_travel(x: np.ndarray, edge: int = TRAVEL_EDGE) -> float:
    """Net travel (m) of the mean block position over a run: mean of the last `edge` samples minus the
    first `edge`, per block (NaN-aware: measured runs have missing samples), then averaged."""
    x = np.asarray(x, float)
    return float(np.nanmean(np.nanmean(x[-edge:], axis=0) - np.nanmean(x[:edge], axis=0)))


def _validation(dataset: Path, names: list[str]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(measured positions, stack-voltage estimate as identify makes it, dt) of each named run."""
    from worm_pipe.sysid import voltage
    from worm_pipe.sysid.dataset import load_dataset

    ds = load_dataset(dataset)
    runs = [ds.run(n) for n in names]
    return [(r.x, voltage.estimate(r.voltage, r.sensor.get("voltage_noise_std_v"), r.dt)[0], r.dt) for r in runs]


def _predict(cfg: MachineConfig, volt: np.ndarray, dt: float) -> np.ndarray:
    from worm_env.simulate import simulate_samples
    from worm_pipe.sysid.fit import MAX_DT  # the fit's integrator step

    return np.asarray(simulate_samples(cfg, volt, dt, max_dt=MAX_DT).x, float)


def model_discrepancy(cfg: MachineConfig, dataset: Path, validation_runs: list[str], noise_m: float = 1e-8) -> dict:
    """Relative error of the calibrated model's travel on the held-out validation runs.

    Why: the fit never saw these runs, so how far the model's predicted travel (driven by the same
    stack-voltage estimate identify uses) lands from the measured travel is a measure of model-form
    error that parameter intervals cannot give. Travel is what a reward speed integrates (advance
    minus regress), so its relative error is taken as the relative error of a predicted speed;
    `relative` is the largest over the validation runs. Runs whose measured travel is within 100x the
    position noise of zero carry no speed information and are left out.
    """
    runs = {}
    for name, (x, volt, dt) in zip(validation_runs, _validation(dataset, validation_runs), strict=True):
        measured = run_travel(x)
        if abs(measured) <= 100.0 * noise_m:
            continue
        predicted = run_travel(_predict(cfg, volt, dt))
        runs[name] = {"measured_travel_m": measured, "predicted_travel_m": predicted,
                      "relative_error": (predicted - measured) / abs(measured)}
    rel = max((abs(v["relative_error"]) for v in runs.values()), default=0.0)
    return {"relative": float(rel), "runs": runs,
            "how": "largest |predicted - measured| / |measured| net travel over the held-out validation runs"}


def calibrated_machine(id_dir: Path) -> tuple[MachineConfig, dict[str, tuple[float, float]]]:
    cfg = load_machine(id_dir / "calibrated.yaml")
    return cfg, load_intervals(id_dir / "calibrated_uncertainty.yaml", cfg)


def load_draws(path: Path, cfg: MachineConfig) -> list[dict[str, float]]:
    """`calibrated_draws.yaml` (identify's joint draws) -> parameter sets of the names the machine has."""
    if not path.is_file():
        return []
    raw = load_yaml(path, "draws YAML", DesignError) or []
    if not isinstance(raw, list) or not all(isinstance(d, Mapping) for d in raw):
        raise DesignError(f"{path}: expected a list of mappings of dotted names to values")
    return [{k: float(v) for k, v in d.items() if k in cfg.flat} for d in raw]


def draws_box(draws: list[dict[str, float]]) -> dict[str, tuple[float, float]]:
    """The range each parameter spans over the joint draws: what the learner randomises over (its env
    draws every parameter on its own; the draws' box keeps it among machines the data allow, where the
    intervals' box of a poorly seen parameter would not)."""
    names = set().union(*draws) if draws else set()
    vals = {k: [d[k] for d in draws if k in d] for k in names}
    return {k: (min(v), max(v)) for k, v in vals.items() if min(v) < max(v)}


def machines_over(cfg: MachineConfig, intervals: Mapping[str, tuple[float, float]],
                  draws: list[dict[str, float]], n: int, seed: int) -> list[MachineConfig]:
    """The machines a drive is scored on: identify's joint draws when there are (correlations kept),
    else a Latin hypercube over the intervals' box (a user's own uncertainty file); schema misses skipped."""
    if not draws:
        return draw_machines(cfg, intervals, n, seed)
    out = []
    for values in draws[: max(n, 0)]:
        try:
            out.append(cfg.with_values(values))
        except InputError:
            continue
    return out


def speed_drivers(drive: Drive, machines: list[MachineConfig], top: int = 3) -> list[dict]:
    """The parameters the drive's speed over the draws follows most: Spearman's rank correlation of
    each parameter that varies over the machines with the drive's reward speed on them
    (`scipy.stats.spearmanr`), strongest first. Why: a wide predicted interval is only actionable when
    the user knows which value to measure better (a bristle twin's interval of 12-27 mm/s followed
    the stack damping, which its runs did not pin). Empty with fewer than 5 machines."""
    from scipy.stats import spearmanr

    if len(machines) < 5 or len(drive.draws) != len(machines):
        return []
    out = []
    for name in sorted(machines[0].flat):
        vals = np.array([m.flat.get(name, np.nan) for m in machines], float)
        if not np.all(np.isfinite(vals)) or np.ptp(vals) <= 1e-12 * max(np.abs(vals).max(), 1e-300):
            continue
        rho, p = spearmanr(vals, drive.draws)
        if np.isfinite(rho):
            p = _exact_rank_p(vals, drive.draws) if len(vals) <= EXACT_RANK_MAX_N else p
            out.append({"parameter": name, "spearman_rho": float(rho), "p_value": float(p)})
    return sorted(out, key=lambda d: -abs(d["spearman_rho"]))[:top]


EXACT_RANK_MAX_N = 8  # up to 8! = 40 320 orderings (0.14 s a parameter); above it spearmanr's t approximation


def _exact_rank_p(x, y) -> float:
    """Spearman's two-sided p over every ordering of `x` (`scipy.stats.permutation_test`). Why: with a
    few draws spearmanr's t approximation says p = 0 for rho = +-1, where six draws give 2 / 720."""
    from scipy.stats import permutation_test, rankdata

    ry = rankdata(y) - (len(y) + 1) / 2.0

    def rho(xs, axis):
        rx = rankdata(xs, axis=axis)
        rx = rx - rx.mean(axis=axis, keepdims=True)
        return (rx * ry).sum(axis=axis) / np.sqrt((rx**2).sum(axis=axis) * (ry**2).sum())

    return float(permutation_test((np.asarray(x, float),), rho, permutation_type="pairings", n_resamples=np.inf,
                                  vectorized=True).pvalue)


def _line(label: str, d: Drive) -> str:
    return (f"{label}: {d.frequency_hz:.0f} Hz, {1e3 * d.calibrated['reward_speed_m_s']:.2f} mm/s calibrated, "
            f"{1e3 * d.robust_reward_speed:.2f} mm/s over the uncertainty")


def design(cfg: MachineConfig, intervals: Mapping[str, tuple[float, float]], budget: Budget, seed: int,
           progress: Progress, discrepancy: float = 0.0, draws: list[dict[str, float]] | None = None) -> dict:
    """Every candidate on the calibrated machine, scored over the uncertainty; the best one first."""
    band = trusted_band_hz(cfg)  # the machine's bristles.geometry when it has one
    machines = machines_over(cfg, intervals, draws or [], budget.draws, seed)
    progress(f"trusted band {band[0]:.0f}-{band[1]:.0f} Hz; {len(machines)} machines over the uncertainty")
    cands = [score(tuned_sine(cfg, band, budget.sine_grid), cfg, machines)]
    progress(_line("tuned sine", cands[-1]))
    x0s = [cands[0]]  # CMA-ES starts from the tuned sine, the learner's drive, then the flat waveform
    if budget.ppo_timesteps > 0:
        drive, x0 = learned(cfg, draws_box(draws) if draws else intervals, band, budget.ppo_timesteps, seed)
        cands.append(score(drive, cfg, machines))
        progress(_line("learner (JAX PPO)", cands[-1]))
        x0s.append(x0)
    cands.append(score(trajectory_optimum(cfg, band, budget.trajopt_evals, seed, x0s, budget.trajopt_starts),
                       cfg, machines))
    progress(_line("trajectory optimum", cands[-1]))
    for d in cands:
        d.discrepancy = discrepancy
    best = max(cands, key=lambda d: d.robust_reward_speed)
    return {"band": band, "machines": machines, "candidates": cands, "best": best,
            "sampling": "joint" if draws else "box"}
