"""`WormPipe-v0`: the bristled in-pipe machine as a Gymnasium environment.

The pure pieces (`EnvSpec`, `step_core`, `sample_machine`, `observe`) are shared with the batched
vector envs of `worm_env.vec_env`, so a single env and a batch of 64 step the very same jitted code.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import yaml
from gymnasium import spaces

from worm_env.config import ConfigError, MachineConfig, load_machine
from worm_env.errors import InputError
from worm_env.metrics import MICRO, reward_um
from worm_env.physics import (
    MachineParams,
    MachineState,
    backward_travel,
    initial_state,
    make_params,
    position,
    rollout,
)
from worm_env.simulate import DEFAULT_MAX_DT, substeps_for
from worm_env.waveforms import TABLE_SIZE, knots_table, sample_table

ACTION_MODES = ("waveform", "voltage")
ENV_CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs" / "env"
OBS_BOUND = 10.0  # every observation entry is clipped to [-OBS_BOUND, OBS_BOUND]
UM_SCALE = 50.0  # um per cycle that maps to 1.0 in the observation
VEL_SCALE = 0.05  # m/s that maps to 1.0 in the observation

DEFAULTS: dict[str, Any] = {
    "machine": "round",
    "action_mode": "waveform",
    "n_knots": 16,
    "frequency_hz": 500.0,
    "freq_action": False,
    "freq_bounds": (250.0, 1500.0),
    "cycles_per_step": 4,
    "samples_per_cycle": 64,
    "control_rate_hz": 20000.0,
    "max_episode_steps": None,
    "regress_weight": 1.0,
    "energy_weight": 0.0,
    "randomise": None,
    "max_dt": DEFAULT_MAX_DT,
    "dtype": "float32",
    "render_mode": None,
}


class EnvOptionError(InputError):
    """An env option (keyword or env-config YAML) that cannot be used."""


@dataclass(frozen=True)
class EnvSpec:
    """Static, hashable description of one env: what `step_core` is compiled for."""

    action_mode: str
    n_knots: int
    freq_action: bool
    freq_lo: float
    freq_hi: float
    frequency_hz: float
    cycles_per_step: int
    samples_per_cycle: int
    n_sub: int
    control_dt: float
    regress_weight: float
    energy_weight: float
    capacitance: float
    record: bool
    max_episode_steps: int
    dtype: str = "float32"

    @property
    def act_dim(self) -> int:
        return self.n_knots + int(self.freq_action) if self.action_mode == "waveform" else 1

    @property
    def obs_dim(self) -> int:
        return self.act_dim + 3 if self.action_mode == "waveform" else 5


def load_env_config(path: str | Path) -> dict[str, Any]:
    """Read an env-config YAML (the keys are `WormPipe-v0` options); name or path."""
    path = Path(path)
    if not path.suffix and (ENV_CONFIG_DIR / f"{path}.yaml").exists():
        path = ENV_CONFIG_DIR / f"{path}.yaml"
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except OSError as exc:
        raise EnvOptionError(f"{path}: cannot read env config: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise EnvOptionError(f"{path}: not valid YAML: {exc}".splitlines()[0]) from None
    if not isinstance(raw, Mapping):
        raise EnvOptionError(f"{path}: expected a mapping of env options")
    unknown = sorted(set(raw) - set(DEFAULTS))
    if unknown:
        raise EnvOptionError(f"{path}: unknown env option(s) {unknown}; valid: {sorted(DEFAULTS)}")
    return dict(raw)


def resolve_options(**kwargs) -> dict[str, Any]:
    """Defaults merged with `kwargs`; an unknown option is an error naming it."""
    unknown = sorted(set(kwargs) - set(DEFAULTS))
    if unknown:
        raise TypeError(f"WormPipe-v0: unknown option(s) {unknown}; valid options: {sorted(DEFAULTS)}")
    opts = {**DEFAULTS, **kwargs}
    if opts["action_mode"] not in ACTION_MODES:
        raise EnvOptionError(f"action_mode must be one of {ACTION_MODES}, got {opts['action_mode']!r}")
    if opts["dtype"] not in ("float32", "float64"):
        raise EnvOptionError(f"dtype must be 'float32' or 'float64', got {opts['dtype']!r}")
    for key in ("n_knots", "cycles_per_step", "samples_per_cycle"):
        if int(opts[key]) != opts[key] or opts[key] < (2 if key == "n_knots" else 1):
            raise EnvOptionError(f"{key} must be a positive whole number, got {opts[key]!r}")
    lo, hi = (float(v) for v in opts["freq_bounds"])
    if not 0 < lo < hi:
        raise EnvOptionError(f"freq_bounds must be 0 < low < high, got {opts['freq_bounds']!r}")
    if not opts["frequency_hz"] > 0 or not opts["control_rate_hz"] > 0:
        raise EnvOptionError("frequency_hz and control_rate_hz must be positive")
    if opts["render_mode"] not in (None, "rgb_array"):
        raise EnvOptionError(f"render_mode must be None or 'rgb_array', got {opts['render_mode']!r}")
    return opts


def machine_config(machine: str | Path | MachineConfig) -> MachineConfig:
    return machine if isinstance(machine, MachineConfig) else load_machine(machine)


def make_spec(opts: Mapping[str, Any], cfg: MachineConfig) -> EnvSpec:
    """The static spec of a resolved option set on a machine."""
    wave = opts["action_mode"] == "waveform"
    lo, hi = (float(v) for v in opts["freq_bounds"])
    spc = int(opts["samples_per_cycle"])
    if wave:  # the slowest period sets the sub-step count, so dt <= max_dt at every frequency
        f_min = lo if opts["freq_action"] else float(opts["frequency_hz"])
        n_sub = substeps_for(1.0 / (f_min * spc), opts["max_dt"])
    else:
        n_sub = substeps_for(1.0 / opts["control_rate_hz"], opts["max_dt"])
    steps = opts["max_episode_steps"] or (16 if wave else 400)
    if opts["energy_weight"] and cfg.kind != "piezo":
        raise EnvOptionError("energy_weight needs a piezo actuator (the energy is C * V * dV)")
    return EnvSpec(
        action_mode=opts["action_mode"],
        n_knots=int(opts["n_knots"]),
        freq_action=bool(opts["freq_action"]),
        freq_lo=lo,
        freq_hi=hi,
        frequency_hz=float(opts["frequency_hz"]),
        cycles_per_step=int(opts["cycles_per_step"]),
        samples_per_cycle=spc,
        n_sub=n_sub,
        control_dt=1.0 / float(opts["control_rate_hz"]),
        regress_weight=float(opts["regress_weight"]),
        energy_weight=float(opts["energy_weight"]),
        capacitance=float(cfg.flat.get("actuator.capacitance", 0.0)),
        record=bool(opts["energy_weight"]) or opts["render_mode"] is not None,
        max_episode_steps=int(steps),
        dtype=opts["dtype"],
    )


# ---------------------------------------------------------------- randomisation


def check_randomise(randomise: Mapping | None, cfg: MachineConfig) -> dict[str, dict[str, tuple]]:
    """Validate `randomise: {scale: {name: [lo, hi]}, log_uniform: {name: [lo, hi]}}`.

    `scale` multiplies a machine value by U(lo, hi) (`a+b` names share one factor, which keeps
    kinetic <= static); `log_uniform` sets a value drawn log-uniformly (it may switch a term on,
    e.g. `terms.bristle_compliance.stiffness`).
    """
    if not randomise:
        return {}
    if not isinstance(randomise, Mapping) or set(randomise) - {"scale", "log_uniform"}:
        raise EnvOptionError("randomise must be a mapping with keys 'scale' and/or 'log_uniform'")
    out: dict[str, dict[str, tuple]] = {}
    for kind, ranges in randomise.items():
        out[kind] = {}
        for name, bounds in (ranges or {}).items():
            missing = [n for n in name.split("+") if n not in cfg.flat]
            if kind == "scale" and missing:
                raise EnvOptionError(f"randomise.scale.{name}: {missing} not parameters of machine {cfg.name}")
            lo, hi = (float(b) for b in bounds)
            if not 0 < lo <= hi:
                raise EnvOptionError(f"randomise.{kind}.{name}: need 0 < low <= high, got {bounds}")
            out[kind][name] = (lo, hi)
    try:  # one validated draw at the range ends catches unit mistakes now, not mid-training
        cfg.with_values({n: hi for n, (_, hi) in out.get("log_uniform", {}).items()})
    except ConfigError as exc:
        raise EnvOptionError(f"randomise: {exc}") from None
    return out


def sample_machine(
    cfg: MachineConfig, ranges: Mapping[str, Mapping[str, tuple]], rng: np.random.Generator, dtype
) -> MachineParams:
    """Machine parameters for one episode: nominal, or drawn from `ranges`."""
    flat = dict(cfg.flat)
    for names, (lo, hi) in sorted(ranges.get("scale", {}).items()):
        factor = rng.uniform(lo, hi)
        for name in names.split("+"):
            flat[name] = flat[name] * factor
    for name, (lo, hi) in sorted(ranges.get("log_uniform", {}).items()):
        flat[name] = float(np.exp(rng.uniform(math.log(lo), math.log(hi))))
    return make_params(flat, cfg.kind, dtype)


# ---------------------------------------------------------------- the jitted step


def action_to_drive(spec: EnvSpec, action, v_min, v_max):
    """Waveform action -> (table of TABLE_SIZE voltages, frequency in Hz); jnp, vmappable."""
    table = knots_table(action[: spec.n_knots], v_min, v_max, TABLE_SIZE)
    if spec.freq_action:
        u = 0.5 * (jnp.clip(action[spec.n_knots], -1.0, 1.0) + 1.0)
        freq = spec.freq_lo * (spec.freq_hi / spec.freq_lo) ** u  # log scale: octaves equally likely
    else:
        freq = jnp.asarray(spec.frequency_hz, table.dtype)
    return table, freq


@partial(jax.jit, static_argnums=0)
def step_core(spec: EnvSpec, p: MachineParams, s: MachineState, action) -> tuple[MachineState, dict]:
    """Drive one env step from state `s`; returns the new state and the measurements (SI units)."""
    dtype = p.dtype
    action = jnp.asarray(action, dtype)
    if spec.action_mode == "waveform":
        table, freq = action_to_drive(spec, action, p.v_min, p.v_max)
        n = spec.samples_per_cycle * spec.cycles_per_step
        dt_sample = 1.0 / (freq * spec.samples_per_cycle)
        cmd = sample_table(table, freq, dt_sample, n)
        duration = spec.cycles_per_step / freq
    else:
        volt = p.v_min + (p.v_max - p.v_min) * 0.5 * (jnp.clip(action[0], -1.0, 1.0) + 1.0)
        cmd = jnp.stack([volt, volt])  # zero-order hold over one control period
        dt_sample = jnp.asarray(spec.control_dt, dtype)
        freq = jnp.asarray(0.0, dtype)
        duration = dt_sample
    s1, tr = rollout(p, s, cmd, dt_sample, n_sub=spec.n_sub, record=spec.record)
    advance = jnp.mean(position(s1) - position(s))
    regress = jnp.sum(backward_travel(s1) - backward_travel(s))
    if spec.record:  # charge energy C * V * |dV| moved through the stack
        v = jnp.concatenate([s.volt[None], tr.volt])
        energy = spec.capacitance * jnp.sum(0.5 * (v[1:] + v[:-1]) * jnp.abs(jnp.diff(v)))
    else:
        energy = jnp.zeros((), dtype)
    meas = {"advance_m": advance, "regress_m": regress, "energy_j": energy, "duration_s": duration,
            "frequency_hz": freq, "volt": s1.volt, "v": s1.v, "d": s1.d, "g": p.g, "vmin": p.v_min,
            "vmax": p.v_max}
    if spec.record:
        meas["trace_x"], meas["trace_volt"], meas["trace_cmd"] = tr.x, tr.volt, cmd[1:]
    return s1, meas


def step_reward(spec: EnvSpec, advance, regress, energy, freq):
    """Reward of a step in um (worm_env.metrics.reward_um) minus energy_weight * energy in mJ.

    With the frequency action the step lasts `cycles_per_step` periods of the chosen frequency; the
    reward is then scaled by freq / frequency_hz so it measures distance per fixed time (speed),
    otherwise slow drives would win by covering more per step.
    """
    r = reward_um(advance, regress, spec.regress_weight) - spec.energy_weight * 1e3 * energy
    if spec.action_mode == "waveform" and spec.freq_action:
        r = r * freq / spec.frequency_hz
    return r


def observe(spec: EnvSpec, action, meas: Mapping) -> np.ndarray:
    """What a real machine senses: its own last command, the stack voltage, block motion.

    waveform: [last action (K or K+1), advance per cycle, regress per cycle (both / 50 um),
    stack voltage in [-1, 1]]; voltage: [stack voltage, last command (both in [-1, 1]),
    v1, v2 (/ 0.05 m/s), stack elongation / full stroke]. Works batched (leading axis).
    """
    a = np.asarray(action, np.float64)
    vmin, vmax = np.asarray(meas["vmin"], np.float64), np.asarray(meas["vmax"], np.float64)
    vn = 2.0 * (np.asarray(meas["volt"], np.float64) - vmin) / (vmax - vmin) - 1.0
    if spec.action_mode == "waveform":
        cycles = np.asarray(meas["duration_s"]) * np.asarray(meas["frequency_hz"])
        cyc = np.maximum(cycles, 1e-12)
        adv = MICRO * np.asarray(meas["advance_m"]) / cyc / UM_SCALE
        reg = MICRO * np.asarray(meas["regress_m"]) / cyc / UM_SCALE
        obs = np.concatenate([a, adv[..., None], reg[..., None], vn[..., None]], axis=-1)
    else:
        v = np.asarray(meas["v"], np.float64) / VEL_SCALE
        stroke = np.asarray(meas["g"], np.float64) * (vmax - vmin)
        el = np.asarray(meas["d"], np.float64) / stroke
        obs = np.concatenate([vn[..., None], a, v, el[..., None]], axis=-1)
    return np.clip(obs, -OBS_BOUND, OBS_BOUND).astype(np.float32)


def initial_meas(spec: EnvSpec, p: MachineParams, s: MachineState) -> dict:
    """Measurements standing for 'nothing happened yet' (used by reset)."""
    zero = np.zeros(np.shape(s.d))
    return {"advance_m": zero, "regress_m": zero, "duration_s": zero + 1.0, "frequency_hz": zero + 1.0,
            "volt": s.volt, "v": s.v, "d": s.d, "g": p.g, "vmin": p.v_min, "vmax": p.v_max}


def rest_action(spec: EnvSpec) -> np.ndarray:
    """The action that holds the machine at v_min (what a reset observation reports)."""
    return -np.ones(spec.act_dim, np.float32) if spec.action_mode == "voltage" else np.concatenate(
        [-np.ones(spec.n_knots), np.zeros(int(spec.freq_action))]).astype(np.float32)


def check_action(action, act_dim: int) -> np.ndarray:
    """Float64 action of the right shape, clipped to [-1, 1]; NaN or inf is an error."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape[0] != act_dim:
        raise ValueError(f"action must have {act_dim} entries, got shape {np.shape(action)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action contains NaN or inf: {a.tolist()}")
    return np.clip(a, -1.0, 1.0)


class WormPipeEnv(gym.Env):
    """The bristled worm-like in-pipe machine (two bristle blocks joined by a piezo stack).

    ## Description
    The JAX model of `worm_env.physics` (stick-slip friction, float32 by default). The agent drives
    the actuator voltage and is rewarded for crawling forward without sliding back.

    ## Action Space
    `action_mode="waveform"` (default): `Box(-1, 1, (K,))`, K = `n_knots`: one drive period as K knots
    equally spaced in phase, mapped linearly to [v_min, v_max] with periodic linear interpolation
    (`worm_env.waveforms.knots_table`). With `freq_action=True` one more entry sets the frequency,
    log-scaled within `freq_bounds`. Each step drives `cycles_per_step` periods.
    `action_mode="voltage"`: `Box(-1, 1, (1,))`, the voltage command held for one control period
    (1 / `control_rate_hz`). In both modes the amplifier's slew limit applies (the model's), and
    out-of-range actions are clipped to [-1, 1]; NaN or inf raises `ValueError`.

    ## Observation Space
    `Box(-10, 10, float32)`, only what the machine itself can sense. waveform: the last action, the
    last step's advance and regress per cycle (in units of 50 um) and the stack voltage (in [-1, 1]).
    voltage: stack voltage, last command, both block velocities (units of 0.05 m/s), stack elongation
    over the full stroke.

    ## Rewards
    `worm_env.metrics.reward_um`: forward displacement of the mean block position minus
    `regress_weight` times the backward travel of both blocks, in micrometres, minus
    `energy_weight` times the charge energy C * V * |dV| in mJ. With `freq_action` it is scaled by
    freq / `frequency_hz` (distance per fixed time). `info` has `advance_m`, `regress_m`, `energy_j`,
    `speed_m_s` (advance / step time), `reward_speed_m_s` ((advance - w * regress) / step time),
    `frequency_hz`.

    ## Starting State
    Both blocks at rest with the stack relaxed at v_min. With `randomise` the machine parameters
    are drawn per episode from the configured ranges (seeded by `reset(seed=...)`).

    ## Episode End
    No termination; truncation after `max_episode_steps` (default 16 waveform steps, 400 voltage
    steps = 20 ms at 20 kHz).

    ## Arguments
    `machine` ("round" | "rectangular" | "double_round" | YAML path | MachineConfig),
    `action_mode`, `n_knots` (16), `frequency_hz` (500), `freq_action` (False), `freq_bounds`
    ((250, 1500)), `cycles_per_step` (4), `samples_per_cycle` (64), `control_rate_hz` (20000),
    `max_episode_steps`, `regress_weight` (1), `energy_weight` (0), `randomise` (None, or
    {scale: {name: [lo, hi]}, log_uniform: {name: [lo, hi]}}, see configs/env/randomised.yaml),
    `max_dt` (integrator step ceiling, default `worm_env.simulate.DEFAULT_MAX_DT` = 5e-7 s),
    `dtype` ("float32"), `render_mode` (None | "rgb_array"). Any other keyword is a `TypeError` naming it.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, **kwargs):
        opts = resolve_options(**kwargs)
        self.options = opts
        self.machine = machine_config(opts["machine"])
        self.spec_ = make_spec(opts, self.machine)
        self.ranges = check_randomise(opts["randomise"], self.machine)
        self.dtype = jnp.float32 if opts["dtype"] == "float32" else jnp.float64
        self.render_mode = opts["render_mode"]
        sp = self.spec_
        self.action_space = spaces.Box(-1.0, 1.0, (sp.act_dim,), np.float32)
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (sp.obs_dim,), np.float32)
        self._rng = np.random.default_rng()
        self._params = sample_machine(self.machine, {}, self._rng, self.dtype)
        self._state = initial_state(self._params)
        self._steps = 0
        self._history: list[dict] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        if self.ranges:
            self._params = sample_machine(self.machine, self.ranges, self._rng, self.dtype)
        self._state = initial_state(self._params)
        self._steps = 0
        self._history = []
        meas = initial_meas(self.spec_, self._params, self._state)
        return observe(self.spec_, rest_action(self.spec_), meas), {}

    def step(self, action):
        sp = self.spec_
        a = check_action(action, sp.act_dim)
        self._state, meas = step_core(sp, self._params, self._state, a)
        meas = jax.device_get(meas)
        if not np.isfinite(meas["advance_m"]):
            raise FloatingPointError("the simulation diverged (non-finite position)")
        self._steps += 1
        reward = step_reward(sp, meas["advance_m"], meas["regress_m"], meas["energy_j"],
                             meas["frequency_hz"])
        info = step_info(sp, meas)
        if self.render_mode is not None:
            self._history.append(meas)
            self._history = self._history[-8:]
        obs = observe(sp, a, meas)
        return obs, float(reward), False, self._steps >= sp.max_episode_steps, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from worm_env.render import draw

        return draw(self._history, np.asarray(position(self._state)), self.machine)

    @property
    def params(self) -> MachineParams:
        """This episode's machine parameters."""
        return self._params


def step_info(spec: EnvSpec, meas: Mapping) -> dict[str, float]:
    dur = float(meas["duration_s"])
    adv, reg = float(meas["advance_m"]), float(meas["regress_m"])
    return {
        "advance_m": adv,
        "regress_m": reg,
        "energy_j": float(meas["energy_j"]),
        "speed_m_s": adv / dur,
        "reward_speed_m_s": (adv - spec.regress_weight * reg) / dur,
        "frequency_hz": float(meas["frequency_hz"]),
        "duration_s": dur,
    }
