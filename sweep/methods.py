"""The one adapter between worm-sweep and the project: config schema, drive methods, file writers.

Only this module imports `agents` and `worm_env`; when a signature there changes, this file is the
one to fix. Every drive is scored by `worm_pipe.agents.baselines.evaluate_table` (via `best_tuned`,
`optimise_knots` or directly for a policy's waveform), so a trial's numbers equal a direct call.
The electrical power is the env's own charge energy C * V * |dV| (WormPipe-v0's `energy_j`) per
second, measured with the drive's table as a waveform action on the same machine.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from worm_env.config import ConfigError, MachineConfig, from_dict, load_machine, save_machine, to_dict
from worm_env.errors import InputError, one_line

__all__ = ["ConfigError", "InputError", "MachineConfig", "from_dict", "load_machine", "one_line", "to_dict"]

SB3_ALGOS = ("ppo", "sac", "td3")  # worm_pipe.agents.sb3.ALGOS (not imported here: that would import SB3 eagerly)
METHODS = ("best_sine", "trajopt", *SB3_ALGOS)
#: drive options per method: name -> expected type ("int", "number", "str", "numbers", "mapping", "path")
DRIVE_OPTIONS: dict[str, dict[str, str]] = {
    "best_sine": {"shape": "str", "freqs": "numbers"},
    "trajopt": {"popsize": "int", "first_budget": "int", "max_budget": "int", "tol": "number", "sigma0": "number"},
    **{a: {"timesteps": "int", "n_envs": "int", "report_every": "int", "hyperparams": "mapping",
           "train_config": "path", "threads": "int"} for a in SB3_ALGOS},
}
#: what a trial reports besides the swept values (the table's metric columns)
METRICS = ("reward_speed_m_s", "speed_m_s", "frequency_hz", "advance_per_cycle_m", "regress_per_cycle_m",
           "power_w", "speed_per_watt", "trusted_band_lo_hz", "trusted_band_hi_hz", "in_trusted_band",
           "out_of_band_power")
OBJECTIVES = ("reward_speed_m_s", "speed_m_s", "speed_per_watt")
Report = Callable[[dict], None]


class TrialError(RuntimeError):
    """A trial that could not give finite metrics (a diverged rollout, a bad machine value)."""


# ---------------------------------------------------------------- schema


def machine_keys(cfg: MachineConfig) -> tuple[str, ...]:
    """Every dotted name a machine of this actuator kind may carry (the config schema's key set)."""
    from worm_env import config as c

    keys = ["m1", "m2", *(f"actuator.{k}" for k in c.ACTUATOR_KEYS[cfg.kind])]
    keys += [f"{b}.{k}" for b in ("bristles", "front", "rear") for k in c.BRISTLE_KEYS]
    keys += [k for names in c.TERMS.values() for k in names if k not in keys]
    return tuple(keys)


def env_options() -> dict[str, Any]:
    """WormPipe-v0's options and their defaults."""
    from worm_env.env import DEFAULTS

    return dict(DEFAULTS)


def sb3_hyperparam_names(algo: str) -> tuple[str, ...]:
    """Names a `hyperparams` block may set: the algorithm's constructor arguments and the zoo keys."""
    import inspect

    from worm_pipe.agents.sb3 import _META, algo_class

    skip = {"self", "policy", "env", "seed", "verbose", "device", "tensorboard_log", "_init_setup_model"}
    params = [p for p in inspect.signature(algo_class(algo)).parameters if p not in skip]
    return tuple(sorted({*params, *_META} - {"policy"}))


def check_env_options(opts: Mapping[str, Any], cfg: MachineConfig | None = None) -> dict[str, Any]:
    """The resolved env options (defaults filled in); a bad option is an InputError.

    With `cfg`, every rule the env checks against that machine is applied too (the env's params built
    on it, `worm_env.core.env_params`: frequency-action bounds outside the trusted band, a command
    filter above the control rate's Nyquist frequency, randomise ranges), so a SPEC fails before Ray
    starts rather than in every trial (a new-user pass: `band_limit` above Nyquist was a Ray traceback).
    """
    from worm_env.core import env_params
    from worm_env.env import resolve_options

    try:
        resolved = resolve_options(**opts)
    except TypeError as exc:
        raise InputError(one_line(exc)) from None
    if cfg is not None:
        env_params(resolved, cfg)
    return resolved


def with_values(base: MachineConfig, values: Mapping[str, float]) -> MachineConfig:
    """The base machine with swept dotted names set, validated like a machine file."""
    return base.with_values(values) if values else base


# ---------------------------------------------------------------- drives


def run_drive(cfg: MachineConfig, method: str, options: Mapping[str, Any], env: Mapping[str, Any], seed: int,
              report: Report | None = None) -> tuple[dict, np.ndarray, float]:
    """Find the drive of one method on machine `cfg`: (metrics, table of voltages, frequency in Hz).

    `report` (SB3 only) is called with intermediate metrics during training (for early stopping).
    """
    if method == "best_sine":
        metrics, table, freq = _best_sine(cfg, options, env)
    elif method == "trajopt":
        metrics, table, freq = _trajopt(cfg, options, env, seed)
    elif method in SB3_ALGOS:
        metrics, table, freq = _sb3(cfg, method, options, env, seed, report)
    else:
        raise InputError(f"drive.method: unknown method {method!r}; expected one of {METHODS}")
    return finish_metrics(cfg, metrics, table, freq), table, freq


def finish_metrics(cfg: MachineConfig, metrics: Mapping[str, float], table, freq: float) -> dict:
    """The evaluator's metrics plus power, speed per watt and the machine's trusted band (`worm_env.trusted`;
    `in_trusted_band` 1.0 where the drive's frequency lies in it, 0.0 where not; `out_of_band_power` the
    share of the drive's swing power above the band's top); non-finite speed is a TrialError."""
    from worm_env.trusted import in_band, trusted_band_hz
    from worm_env.waveforms import out_of_band_fraction

    out = {k: float(metrics[k]) for k in METRICS if k in metrics}
    if not all(math.isfinite(out[k]) for k in ("speed_m_s", "reward_speed_m_s")):
        raise TrialError(f"the rollout diverged (speed {out['speed_m_s']}, reward speed {out['reward_speed_m_s']})")
    out["power_w"] = drive_power_w(cfg, table, freq)
    out["speed_per_watt"] = out["speed_m_s"] / out["power_w"] if out["power_w"] > 0 else math.nan
    band = trusted_band_hz(cfg)
    out["trusted_band_lo_hz"], out["trusted_band_hi_hz"] = band
    out["in_trusted_band"] = float(in_band(freq, band))
    out["out_of_band_power"] = out_of_band_fraction(table, freq, band[1])
    return out


def _best_sine(cfg: MachineConfig, options, env) -> tuple[dict, np.ndarray, float]:
    from worm_env.waveforms import shape_table
    from worm_pipe.agents.baselines import SINE_GRID_HZ, best_tuned

    shape = options.get("shape", "sine")
    grid = tuple(float(f) for f in options.get("freqs", SINE_GRID_HZ))
    band = (min(grid), max(grid)) if env["allow_untrusted_freq"] else None  # None: the machine's trusted band
    res = best_tuned(cfg, shape, grid=grid, band=band, regress_weight=float(env["regress_weight"]))
    table = shape_table(shape, cfg.flat["actuator.v_min"], cfg.flat["actuator.v_max"])
    return res, np.asarray(table, float), float(res["frequency_hz"])


def _trajopt(cfg: MachineConfig, options, env, seed: int) -> tuple[dict, np.ndarray, float]:
    from worm_env.core import band_top_hz, freq_range
    from worm_pipe.agents.trajopt import optimise_knots

    freq = None if env["freq_action"] else float(env["frequency_hz"])
    # the env's rule: its frequency range is the trial machine's trusted band unless the SPEC opts out
    # (env.allow_untrusted_freq), which then also admits a fixed env.frequency_hz outside the band;
    # the harmonics are cut where the env cuts them (its band_limit, at the trial machine's band)
    band = freq_range(env, cfg) if freq is None else (freq, freq) if env["allow_untrusted_freq"] else None
    res = optimise_knots(cfg, int(env["n_knots"]), freq, band=band, regress_weight=float(env["regress_weight"]),
                         seed=seed, band_limit=band_top_hz(env, cfg) or False, **dict(options))
    return res.metrics, np.asarray(res.table(cfg), float), float(res.frequency_hz)


def _sb3(cfg: MachineConfig, algo: str, options, env, seed: int, report: Report | None):
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from worm_env.vec_env import JaxVecEnv
    from worm_pipe.agents.sb3 import load_hyperparams, make_model

    torch.set_num_threads(int(options.get("threads", 1)))
    hp = {**load_hyperparams(algo, options.get("train_config")), **dict(options.get("hyperparams", {}))}
    total = int(options.get("timesteps", hp.get("n_timesteps", 20000)))
    n_envs = int(options.get("n_envs", hp.get("n_envs", 1)))
    every = int(options.get("report_every", max(1, total // 8)))
    opts = {**env, "machine": cfg}
    venv = VecMonitor(JaxVecEnv(n_envs, **opts))
    venv.seed(seed)
    if hp.get("normalize"):
        venv = VecNormalize(venv, gamma=hp.get("gamma", 0.99))
    model = make_model(algo, venv, hp, seed)

    class _Report(BaseCallback):
        """Scores the current policy's drive every `every` steps and hands it to Tune (for ASHA)."""

        next_at = every

        def _on_step(self) -> bool:
            if report is not None and self.num_timesteps >= self.next_at and self.num_timesteps < total:
                self.next_at += every
                m, table, freq = policy_drive(cfg, model, opts, seed)
                report({**finish_metrics(cfg, m, table, freq), "timesteps": int(self.num_timesteps),
                        "done": False})
            return True

    model.learn(total, callback=_Report())
    return policy_drive(cfg, model, opts, seed)


def policy_drive(cfg: MachineConfig, model, opts: Mapping[str, Any], seed: int) -> tuple[dict, np.ndarray, float]:
    """A waveform policy's drive (its deterministic action at the end of an episode, as worm-eval), scored."""
    import jax.numpy as jnp

    from worm_env.env import WormPipeEnv, action_to_drive
    from worm_pipe.agents.baselines import evaluate_table

    env = WormPipeEnv(**{**opts, "randomise": None})
    if env.spec_.action_mode != "waveform":
        raise InputError("env.action_mode: worm-sweep trains waveform policies only (action_mode: waveform)")
    vecnorm = model.get_vec_normalize_env()
    obs, _ = env.reset(seed=seed)
    done, action = False, None
    while not done:
        action, _ = model.predict(vecnorm.normalize_obs(obs) if vecnorm is not None else obs, deterministic=True)
        obs, _, term, trunc, _ = env.step(action)
        done = term or trunc
    table, freq = action_to_drive(env.spec_, jnp.asarray(action, jnp.float64), env.params.v_min, env.params.v_max)
    table, freq = np.asarray(table, float), float(freq)
    return evaluate_table(cfg, table, freq, regress_weight=float(opts["regress_weight"])), table, freq


def drive_power_w(cfg: MachineConfig, table, freq: float, cycles: int = 4) -> float:
    """Mean electrical power (W) of a periodic drive in steady state: WormPipe-v0's `energy_j` per second.

    The table becomes a waveform action with one knot per entry (knots_table then reproduces it
    exactly); the second env step (after `cycles` periods from rest) is measured. NaN for actuators
    whose energy the env does not report (not piezo).
    """
    from worm_env.env import WormPipeEnv

    if cfg.kind != "piezo":
        return math.nan
    table = np.asarray(table, float)
    v_min, v_max = cfg.flat["actuator.v_min"], cfg.flat["actuator.v_max"]
    knots = 2.0 * (table - v_min) / (v_max - v_min) - 1.0
    # energy_weight only switches the env's energy recording on; its reward is not used here. The drive
    # is the one given (already cut or not by whoever made it): the env must not cut it again
    env = WormPipeEnv(machine=cfg, n_knots=len(table), frequency_hz=float(freq), samples_per_cycle=len(table),
                      cycles_per_step=cycles, energy_weight=1e-12, dtype="float64", max_episode_steps=2,
                      band_limit=False)
    env.reset(seed=0)
    env.step(knots)
    _, _, _, _, info = env.step(knots)
    return float(info["energy_j"] / info["duration_s"])


# ---------------------------------------------------------------- files


def save_best(cfg: MachineConfig, table, freq: float, out: Path, header: str) -> tuple[Path, Path]:
    """The best machine as a machine YAML and its drive as a waveform CSV (docs/formats.md, command outputs)."""
    from worm_env.waveforms import save_waveform_csv

    machine_path, drive_path = out / "best_machine.yaml", out / "best_drive.csv"
    save_machine(cfg, machine_path, header=header)
    save_waveform_csv(drive_path, np.asarray(table, float), 1.0 / float(freq))
    return machine_path, drive_path
