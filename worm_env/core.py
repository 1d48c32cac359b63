"""The env's pure core, in the gymnax manner: options, params and state pytrees, `reset`, `step`.

## Why
One jitted step serves every wrapper: the Gymnasium env (`worm_env.env`), the SB3 and Gymnasium
vector envs (`worm_env.vec_env`) and the JAX PPO trainer (`worm_pipe.agents.ppo_jax`); the evaluator
and the trajectory optimiser (`worm_pipe.agents.baselines`, `.trajopt`) run the same transition
(`drive`) and map actions with the same `action_to_drive`. Nothing here imports
Gymnasium, SB3 or torch; randomisation uses JAX PRNG keys, so a vmapped batch and a single env draw
the same machines from the same keys.

## Pieces
- `resolve_options(**kw)`: every option range-checked (an `EnvOptionError` naming it).
- `make_env_params(**kw) -> EnvParams`: an immutable pytree; its static `EnvSpec` is what the step
  is compiled for, its data the nominal machine (MachineParams and its flat values).
- `reset(params, key) -> (obs, state)`, `step(params, state, action, key) -> (obs, state, reward,
  done, info)`, `step_autoreset` (SB3's and PPO's same-step reset): jitted once per spec.
- `drive(p, state, cmd, dt, n_sub)`: the transition under `step`; `settled_rates`: the evaluator's
  pure scoring of a periodic drive on it (`worm_pipe.agents.baselines` vmaps and jits it).
- `check_action`, `host_info`: the host-side checks the wrappers share.

## Precision
float32 by default; `dtype="float64"` runs inside `worm_env.precision.scope` (the wrappers do it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from worm_env import command_filter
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
from worm_env.resources import shipped_file
from worm_env.simulate import DEFAULT_MAX_DT, substeps_for
from worm_env.trusted import trusted_band_hz
from worm_env.waveforms import CUT_SLACK, TABLE_SIZE, band_limited, knots_table, log_frequency, sample_table

ACTION_MODES = ("waveform", "voltage")
OBS_BOUND = 10.0  # every observation entry is clipped to [-OBS_BOUND, OBS_BOUND]
UM_SCALE = 50.0  # um per cycle that maps to 1.0 in the observation
VEL_SCALE = 0.05  # m/s that maps to 1.0 in the observation
POS_SCALE = 1e-6  # m of measured position increment per control step that maps to 1.0
WAVEFORM_EPISODE_STEPS = 16  # default truncation, waveform mode
VOLTAGE_EPISODE_STEPS = 400  # default truncation, voltage mode (20 ms at 20 kHz)
INFO_KEYS = ("advance_m", "regress_m", "energy_j", "speed_m_s", "reward_speed_m_s", "frequency_hz", "duration_s")
RESET_OPTIONS = ("values",)
TRUSTED = "trusted"  # freq_bounds: the machine's trusted band (worm_env.trusted.trusted_band_hz)
MIN_CYCLES = 1e-12  # floor of the cycles per step in the observation (voltage mode has none)

DEFAULTS: dict[str, Any] = {
    "machine": "round",
    "action_mode": "waveform",
    "n_knots": 16,
    "frequency_hz": 500.0,
    "freq_action": False,
    "freq_bounds": "trusted",
    "allow_untrusted_freq": False,
    "band_limit": None,  # None: resolved by `resolve_band_limit` (cut at the band's top in the waveform mode)
    "cycles_per_step": 4,
    "samples_per_cycle": 64,
    "control_rate_hz": 20000.0,
    "max_episode_steps": None,
    "regress_weight": 1.0,
    "energy_weight": 0.0,
    "randomise": None,
    "position_history": 0,
    "sensor_noise_m": 0.0,
    "max_dt": DEFAULT_MAX_DT,
    "dtype": "float32",
    "render_mode": None,
}


class EnvOptionError(InputError):
    """An env option (keyword, env-config YAML or reset option) that cannot be used."""


# ---------------------------------------------------------------- options


def load_env_config(path: str | Path) -> dict[str, Any]:
    """Read an env-config YAML (the keys are `WormPipe-v0` options); a shipped name or a path."""
    path = shipped_file("env", path) or Path(path)
    from worm_env.files import load_yaml

    raw = load_yaml(path, "env config", EnvOptionError) or {}  # duplicate keys refused
    if not isinstance(raw, Mapping):
        raise EnvOptionError(f"{path}: expected a mapping of env options")
    unknown = sorted(set(raw) - set(DEFAULTS))
    if unknown:
        raise EnvOptionError(f"{path}: unknown env option(s) {unknown}; valid: {sorted(DEFAULTS)}")
    try:  # each value's own range, now, so that the error names the file
        resolve_options(**raw)
    except EnvOptionError as exc:
        raise EnvOptionError(f"{path}: {exc}") from None
    return dict(raw)


# Upper ends of the options: beyond them one env step allocates or integrates more than a machine
# holds (a float like 1e10 samples per cycle used to be accepted and killed the process).
LIMITS = {"n_knots": 256, "cycles_per_step": 1000, "samples_per_cycle": 4096, "max_episode_steps": 10**7,
          "frequency_hz": 1e5, "control_rate_hz": 1e7, "max_dt": 1e-4, "regress_weight": 1e6,
          "energy_weight": 1e6, "position_history": 64, "sensor_noise_m": 1e-4}
LOW = {"frequency_hz": 1.0, "control_rate_hz": 10.0, "max_dt": 1e-9}
MAX_STEP_SUBSTEPS = 5e7  # integrator sub-steps in one env step (about 5 s on one core)


def _whole(opts: Mapping, key: str, minimum: int) -> None:
    v = opts[key]
    top = LIMITS[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v != int(v) \
            or not minimum <= v <= top:
        raise EnvOptionError(f"{key} must be a whole number in [{minimum}, {top}], got {v!r}")


def _real(opts: Mapping, key: str, *, positive: bool) -> None:
    v = opts[key]
    ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
    lo, hi = LOW.get(key, 0.0), LIMITS[key]
    if not ok or (v <= 0 if positive else v < 0) or not lo <= v <= hi:
        raise EnvOptionError(f"{key} must be a finite number in [{lo:g}, {hi:g}]{' (> 0)' if positive else ''}, "
                             f"got {v!r}")


def _choice(opts: Mapping, key: str, allowed: tuple) -> None:
    v = opts[key]  # a string or None: an array would compare elementwise (or not at all)
    if not (v is None or isinstance(v, str)) or v not in allowed:
        raise EnvOptionError(f"{key} must be one of {allowed}, got {v!r}")


def _flag(opts: dict, key: str) -> None:
    """A flag: a bool, or 1 / 0 (stored as True / False, so a run config says `true`)."""
    v = opts[key]
    if not (isinstance(v, bool | int | float) and v in (False, True)):
        raise EnvOptionError(f"{key} must be one of {(False, True)}, got {v!r}")
    opts[key] = bool(v)


def plain_scalar(value):
    """A NumPy bool, integer or real number as Python's bool / int / float (a NumPy string as str),
    inside lists, tuples and mappings too; anything else (an array, 0-d included, a complex number)
    unchanged, and so refused where it was.

    Why: an option computed with NumPy (`np.float32(0.5)`, `np.int64(8)`, `np.bool_(True)`) failed the
    checks (`isinstance(v, int | float)`, `v is True`), and `np.float64`, a float subclass, passed but
    was stored as itself, which `yaml.safe_dump` refuses (worm-train's `config.yaml`). A NumPy bool
    stays a bool: `np.True_` is not an integer, and as a `band_limit` it must not become a 1 Hz cut.
    """
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.str_):
        return str(value)
    if type(value) in (list, tuple):
        return type(value)(plain_scalar(v) for v in value)
    if isinstance(value, Mapping):
        return {k: plain_scalar(v) for k, v in value.items()}
    return value


def resolve_options(**kwargs) -> dict[str, Any]:
    """Defaults merged with `kwargs`, each range-checked; an unknown option is a TypeError naming it."""
    unknown = sorted(set(kwargs) - set(DEFAULTS))
    if unknown:
        raise TypeError(f"WormPipe-v0: unknown option(s) {unknown}; valid options: {sorted(DEFAULTS)}")
    opts = {**DEFAULTS, **{k: plain_scalar(v) for k, v in kwargs.items()}}  # NumPy scalars as Python's, once
    _choice(opts, "action_mode", ACTION_MODES)
    _choice(opts, "dtype", ("float32", "float64"))
    _choice(opts, "render_mode", (None, "rgb_array"))
    for flag in ("freq_action", "allow_untrusted_freq"):
        _flag(opts, flag)
    _whole(opts, "n_knots", 2)
    _whole(opts, "cycles_per_step", 1)
    _whole(opts, "samples_per_cycle", 2)
    if opts["max_episode_steps"] is not None:
        _whole(opts, "max_episode_steps", 1)
    _whole(opts, "position_history", 0)
    _real(opts, "sensor_noise_m", positive=False)
    if opts["position_history"] and opts["action_mode"] != "voltage":
        raise EnvOptionError("position_history is an observation of the voltage mode (action_mode='voltage')")
    for key in ("frequency_hz", "control_rate_hz", "max_dt"):
        _real(opts, key, positive=True)
    for key in ("regress_weight", "energy_weight"):
        _real(opts, key, positive=False)
    _check_freq_bounds(opts["freq_bounds"])
    opts["band_limit"] = resolve_band_limit(opts)
    _check_band_limit(opts)
    return opts


def resolve_band_limit(opts: Mapping[str, Any]):
    """`band_limit` when it is not given (None): true (the trusted band's top) in either mode, false
    where `allow_untrusted_freq` opts out of the band (a cut at the band's top would erase a drive
    above it). The waveform mode cuts every harmonic above it; the voltage mode, which has no period to
    cut, passes its command through a causal low-pass with its corner there (`worm_env.command_filter`).

    Why the cut is the default: the band bounds every component of a drive, not only its fundamental.
    The SAC policy committed before session 29 (trained uncut) held 75 % of its drive's swing power
    above the `seed` machine's 524 Hz band top; its 33.6 mm/s fell to 3.9 mm/s when cut (README).
    """
    value = opts["band_limit"]
    if value is not None:
        return value
    return not opts["allow_untrusted_freq"]


def check_band_limit(value) -> bool | int | float:
    """`band_limit` (env option or `optimise_knots` argument): false, true or a frequency in Hz (> 0);
    returned as a plain Python value (a NumPy bool or number converted, `plain_scalar`)."""
    value = plain_scalar(value)
    if value is False or value is True:
        return value
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise EnvOptionError(f"band_limit must be true, false or a frequency in Hz (> 0), got {value!r}")
    return value


def _check_band_limit(opts: Mapping[str, Any]) -> None:
    """`band_limit`: false, true (the trusted band's top) or a frequency in Hz."""
    check_band_limit(opts["band_limit"])


def _check_filter_corner(opts: Mapping[str, Any], cfg: MachineConfig, corner: float) -> None:
    """Refuse a voltage-mode command filter whose corner (`band_limit`, resolved: `corner` Hz) cannot
    do its job; the waveform mode's numeric cut is bounded by `_check_drive_below_cut` instead.

    - At or above the control rate's Nyquist frequency (0.5 * `control_rate_hz`): the policy holds
      one command per control step, so nothing it commands lies above that frequency; a corner there
      bounds nothing the policy chooses (1e5 Hz at 20 kHz is `band_limit: false` in all but name),
      and the open-loop references' prediction through the filter (`command_filter.CommandFilter.gain`,
      which leaves out the hold's images) no longer holds (3.5 % high already at 3x the corner).
      The default `band_limit: true` is not refused there (a control rate below twice the trusted
      band's top): a default that refuses a plain control rate is no default, and at the band's top
      the filter still takes the hold's staircase images above the band out of the stack's command.
    - Below the machine's trusted band (`trusted_band_hz(cfg)[0]`, 50 Hz): the filter would pass only
      drives below the band, where no reference is searched (`best_tuned`, `optimise_knots` stay in the
      band), and it settles in about 1.6 / corner seconds (2 %: 31 ms at 50 Hz, longer than the
      voltage mode's 20 ms episode; 26 min at 1e-3 Hz, a frozen machine). `allow_untrusted_freq: true`,
      the opt-out of the band, lowers the floor to 1 Hz (`LOW["frequency_hz"]`, the lowest drive
      frequency any option accepts).
    """
    if opts["action_mode"] != "voltage" or corner <= 0.0 or opts["band_limit"] is True:
        return  # the default corner is the band's own top: never below the band, and exempt from the Nyquist rule
    what = f"band_limit {corner:.6g} Hz"
    nyquist = 0.5 * float(opts["control_rate_hz"])
    if corner >= nyquist:
        raise EnvOptionError(f"{what}: the command filter's corner is at or above the control rate's Nyquist "
                             f"frequency {nyquist:.6g} Hz (control_rate_hz / 2), where it passes every frequency "
                             f"a command held for one control step can carry; give a corner below {nyquist:.6g} Hz, "
                             f"raise control_rate_hz above {2.0 * corner:.6g} Hz, or band_limit: false")
    band = trusted_band_hz(cfg)
    untrusted = opts["allow_untrusted_freq"]
    if corner < (LOW["frequency_hz"] if untrusted else band[0]):
        where = (f"{LOW['frequency_hz']:g} Hz, the lowest drive frequency" if untrusted else
                 f"machine {cfg.name}'s trusted band [{band[0]:.4g}, {band[1]:.4g}] Hz (worm_env.trusted)")
        fix = (f"a corner of at least {LOW['frequency_hz']:g} Hz" if untrusted else
               "a corner inside the band, band_limit: true (its top), or allow_untrusted_freq: true to opt out "
               f"(down to {LOW['frequency_hz']:g} Hz)")
        raise EnvOptionError(f"{what} is below {where}: the command filter would pass only drives below it and "
                             f"take about {1.6 / corner:.3g} s to settle; give {fix}")


def band_top_hz(opts: Mapping[str, Any], cfg: MachineConfig) -> float:
    """The frequency above which `band_limit` cuts every harmonic of a drive, or the voltage mode's
    command filter has its corner (0.0: no cut, no filter).

    Why: the trusted band's rule (a drive below half the lowest mode the model idealises) holds for
    every component of a drive, not only its fundamental; a waveform whose power lies in its
    harmonics above the band is the rigid model's fast vibration again (`worm_env.waveforms.band_limited`).
    """
    value = opts["band_limit"]
    if value is False:
        return 0.0
    return float(trusted_band_hz(cfg)[1]) if value is True else float(value)


def _is_trusted(bounds) -> bool:
    return isinstance(bounds, str) and bounds == TRUSTED


def _check_freq_bounds(bounds) -> None:
    if _is_trusted(bounds):
        return
    try:
        if isinstance(bounds, str):
            raise TypeError
        lo, hi = (float(v) for v in bounds)
    except (TypeError, ValueError):
        raise EnvOptionError(f"freq_bounds must be {TRUSTED!r} or two numbers (low, high), got {bounds!r}") from None
    if not (math.isfinite(hi) and LOW["frequency_hz"] <= lo < hi <= LIMITS["frequency_hz"]):
        raise EnvOptionError(f"freq_bounds must be {LOW['frequency_hz']:g} <= low < high <= "
                             f"{LIMITS['frequency_hz']:g} Hz, got {bounds!r}")


def freq_bounds_option(bounds) -> str | list[float]:
    """`freq_bounds` as a run config stores it: "trusted" or [low, high] as plain floats (YAML-safe)."""
    return TRUSTED if _is_trusted(bounds) else [float(v) for v in bounds]


def freq_range(opts: Mapping[str, Any], cfg: MachineConfig) -> tuple[float, float]:
    """The frequency action's (low, high) Hz on machine `cfg`: its trusted band by default.

    Why: outside the band (`worm_env.trusted`) the model's idealisations (massless bristles, rigid
    contact) stop being fair and the rigid model turns fast vibration into implausible crawling; a
    frequency action that roams there learns an artefact. Explicit bounds outside the band are
    refused when the frequency is an action, unless `allow_untrusted_freq` opts out.
    """
    band = trusted_band_hz(cfg)
    if _is_trusted(opts["freq_bounds"]):
        return band
    lo, hi = (float(v) for v in opts["freq_bounds"])
    if not opts["freq_action"] or opts.get("allow_untrusted_freq", False):  # (run configs from before the option)
        return lo, hi
    slack = 1e-9 * band[1]  # bounds written from the band itself (a YAML round trip) are inside it
    if lo < band[0] - slack or hi > band[1] + slack:
        raise EnvOptionError(f"freq_bounds [{lo:g}, {hi:g}] Hz leave machine {cfg.name}'s trusted band "
                             f"[{band[0]:.4g}, {band[1]:.4g}] Hz (worm_env.trusted); use freq_bounds: {TRUSTED}, "
                             "bounds inside the band, or allow_untrusted_freq: true to opt out")
    return lo, hi


def machine_config(machine: str | Path | MachineConfig) -> MachineConfig:
    return machine if isinstance(machine, MachineConfig) else load_machine(machine)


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
        if ranges is not None and not isinstance(ranges, Mapping):
            raise EnvOptionError(f"randomise.{kind} must map parameter names to [low, high], got {ranges!r}")
        out[kind] = {}
        for name, bounds in (ranges or {}).items():
            missing = [n for n in str(name).split("+") if n not in cfg.flat]
            if kind == "scale" and missing:
                raise EnvOptionError(f"randomise.scale.{name}: {missing} not parameters of machine {cfg.name}")
            out[kind][name] = _range_of(f"randomise.{kind}.{name}", bounds)
    _check_range_ends(out, cfg)
    return out


def _range_of(where: str, bounds) -> tuple[float, float]:
    """[low, high]: two real numbers with 0 < low <= high < inf (a bare number, a string or one bound is
    the one line, not a Python error from unpacking it)."""
    ok = isinstance(bounds, list | tuple) and len(bounds) == 2 and all(
        isinstance(b, int | float) and not isinstance(b, bool) for b in bounds)
    lo, hi = (float(b) for b in bounds) if ok else (math.nan, math.nan)
    if not (math.isfinite(hi) and 0 < lo <= hi):
        raise EnvOptionError(f"{where}: need [low, high] with 0 < low <= high, got {bounds!r}")
    return lo, hi


def _check_range_ends(ranges: Mapping[str, Mapping[str, tuple]], cfg: MachineConfig) -> None:
    """Each end of each range inside its parameter's plausible range (`config.check_plausible`): a unit
    mistake (`m1: [1e-4, 1e-4]` drew 5e-7 kg and diverged mid-training, after a checkpoint) is one line
    now. The rules between parameters (kinetic <= static, the blocks' mass ratio, the stroke) are not
    checked per end: the env draws each range on its own, and worm-design's learner randomises the
    calibrated intervals that way, whose ends may cross where no joint draw does. A validated machine
    at log_uniform's high ends, as before (a term switched on at its largest)."""
    from worm_env.config import check_plausible

    try:
        for kind, named in ranges.items():
            for name, (lo, hi) in named.items():
                for part in name.split("+"):
                    for end in (lo, hi):
                        value = cfg.flat[part] * end if kind == "scale" else end
                        check_plausible(f"randomise.{kind}.{name} at {end:g}", part, value)
        cfg.with_values({n: hi for n, (_, hi) in ranges.get("log_uniform", {}).items()})
    except ConfigError as exc:
        raise EnvOptionError(f"randomise: {exc}") from None


# ---------------------------------------------------------------- params and state


@dataclass(frozen=True)
class EnvSpec:
    """Static, hashable description of one env: what `step` is compiled for."""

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
    kind: str = "piezo"
    scale: tuple[tuple[str, float, float], ...] = ()  # (names joined by '+', lo, hi), sorted
    log_uniform: tuple[tuple[str, float, float], ...] = ()
    dtype: str = "float32"
    position_history: int = 0  # voltage mode: measured position increments observed (0: velocities)
    sensor_noise_m: float = 0.0  # std of the position sensor's noise per sample
    band_hi: float = 0.0  # every harmonic above this (Hz) cut from each drive, voltage mode: the command
    # filter's corner (0: none)

    @property
    def act_dim(self) -> int:
        return self.n_knots + int(self.freq_action) if self.action_mode == "waveform" else 1

    @property
    def obs_dim(self) -> int:
        if self.action_mode == "waveform":
            return self.act_dim + 3
        filt = command_filter.ORDER if self.band_hi > 0.0 else 0
        return (3 + 2 * self.position_history if self.position_history else 5) + filt

    @property
    def randomised(self) -> bool:
        return bool(self.scale or self.log_uniform)


@dataclass(frozen=True)
class EnvParams:
    """Everything an episode is drawn from: the static spec and the nominal machine."""

    machine: MachineParams  # the nominal machine (episodes use it unless randomised)
    flat: dict  # the nominal machine's flat values, as arrays (randomisation scales them)
    spec: EnvSpec = field(metadata={"static": True})


@dataclass(frozen=True)
class EnvState:
    """One episode: the simulator state, this episode's machine (None: the nominal one), steps done,
    what the position sensor reported: the last `position_history` measured increments per block
    (newest first, (H, 2)) and the noise of the last reading (2,), and the voltage mode's command
    filter state (`worm_env.command_filter`, (4,) in volts; (0,) without the filter)."""

    sim: MachineState
    machine: MachineParams | None
    steps: jax.Array
    sensed: jax.Array
    noise: jax.Array
    command: jax.Array


jax.tree_util.register_dataclass(EnvParams, data_fields=["machine", "flat"], meta_fields=["spec"])
jax.tree_util.register_dataclass(EnvState, data_fields=[f.name for f in fields(EnvState)], meta_fields=[])


def make_spec(opts: Mapping[str, Any], cfg: MachineConfig, ranges: Mapping | None = None) -> EnvSpec:
    """The static spec of a resolved option set on a machine."""
    wave = opts["action_mode"] == "waveform"
    lo, hi = freq_range(opts, cfg)
    spc = int(opts["samples_per_cycle"])
    if wave:  # the slowest period sets the sub-step count, so dt <= max_dt at every frequency
        f_min = lo if opts["freq_action"] else float(opts["frequency_hz"])
        n_sub = substeps_for(1.0 / (f_min * spc), opts["max_dt"])
    else:
        n_sub = substeps_for(1.0 / opts["control_rate_hz"], opts["max_dt"])
    per_step = n_sub * (int(opts["cycles_per_step"]) * spc if wave else 1)
    if per_step > MAX_STEP_SUBSTEPS:
        raise EnvOptionError(f"one env step would take {per_step:.3g} integrator sub-steps (limit "
                             f"{MAX_STEP_SUBSTEPS:g}): raise max_dt or the frequency, or lower "
                             "cycles_per_step / samples_per_cycle")
    steps = opts["max_episode_steps"] or (WAVEFORM_EPISODE_STEPS if wave else VOLTAGE_EPISODE_STEPS)
    if opts["energy_weight"] and cfg.kind != "piezo":
        raise EnvOptionError("energy_weight needs a piezo actuator (the energy is C * V * dV)")
    band_hi = band_top_hz(opts, cfg)
    _check_drive_below_cut(opts, hi, band_hi)
    _check_filter_corner(opts, cfg, band_hi)
    ranges = ranges or {}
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
        kind=cfg.kind,
        scale=tuple((n, lo_, hi_) for n, (lo_, hi_) in sorted(ranges.get("scale", {}).items())),
        log_uniform=tuple((n, lo_, hi_) for n, (lo_, hi_) in sorted(ranges.get("log_uniform", {}).items())),
        dtype=opts["dtype"],
        position_history=int(opts["position_history"]),
        sensor_noise_m=float(opts["sensor_noise_m"]),
        band_hi=band_hi,
    )


def _check_drive_below_cut(opts: Mapping[str, Any], hi: float, band_hi: float) -> None:
    """Refuse a waveform frequency above the cut: `band_limit` would leave a constant drive there (for
    the frequency action, the top of its range: above the cut part of the action would be dead)."""
    f_top = hi if opts["freq_action"] else float(opts["frequency_hz"])
    if opts["action_mode"] == "waveform" and band_hi > 0.0 and f_top > band_hi * (1.0 + CUT_SLACK):
        what = "the frequency action's top" if opts["freq_action"] else "frequency_hz"
        raise EnvOptionError(f"{what} {f_top:g} Hz is above the band_limit cut at {band_hi:.4g} Hz (the "
                             "trusted band's top unless a number is given): a drive there would be a constant; "
                             "lower the frequency (freq_bounds), raise band_limit, or band_limit: false to keep "
                             "the harmonics")


def env_params(opts: Mapping[str, Any], cfg: MachineConfig) -> EnvParams:
    """The params pytree of resolved options `opts` on machine `cfg` (host side, validating)."""
    ranges = check_randomise(opts["randomise"], cfg)
    spec = make_spec(opts, cfg, ranges)
    dtype = jnp.dtype(spec.dtype)
    flat = {k: jax.device_put(np.asarray(v, dtype)) for k, v in cfg.flat.items()}  # jnp.asarray would compile
    return EnvParams(machine=make_params(cfg.flat, cfg.kind, dtype), flat=flat, spec=spec)


def make_env_params(**kwargs) -> EnvParams:
    """`EnvParams` from `WormPipe-v0` keyword options (call inside `precision.scope(dtype)` for float64)."""
    opts = resolve_options(**kwargs)
    return env_params(opts, machine_config(opts["machine"]))


def draw_machine(params: EnvParams, key: jax.Array) -> MachineParams:
    """This episode's machine: the nominal values scaled / replaced by draws from the spec's ranges."""
    sp = params.spec
    dtype = params.machine.dtype
    flat = dict(params.flat)
    keys = jax.random.split(key, len(sp.scale) + len(sp.log_uniform))
    for k, (names, lo, hi) in zip(keys, sp.scale, strict=False):
        factor = jax.random.uniform(k, (), dtype, lo, hi)
        for name in names.split("+"):
            flat[name] = flat[name] * factor
    for k, (name, lo, hi) in zip(keys[len(sp.scale):], sp.log_uniform, strict=True):
        flat[name] = jnp.exp(jax.random.uniform(k, (), dtype, math.log(lo), math.log(hi)))
    return physical_draw(make_params(_whole_counts(flat, sp), sp.kind, dtype))


def _whole_counts(flat: dict, spec: EnvSpec) -> dict:
    """Randomised bristle counts rounded to whole bristles (at least one), as the schema holds them."""
    drawn = {n for names, _, _ in spec.scale for n in names.split("+")} | {n for n, _, _ in spec.log_uniform}
    return {k: jnp.maximum(jnp.round(v), 1.0) if k in drawn and k.endswith(".count") else v for k, v in flat.items()}


def physical_draw(p: MachineParams) -> MachineParams:
    """A drawn machine with each kinetic level at most its static one (the schema's rule).

    Why: ranges are drawn one at a time, and two whose boxes overlap (worm-design's learner randomises
    each identified interval on its own) can put kinetic above static, a machine the loader refuses and
    on which the stick-slip step's sign argument fails. Such a draw takes kinetic = static.
    """
    return replace(p, fk_f=jnp.minimum(p.fk_f, p.fs_f), fk_b=jnp.minimum(p.fk_b, p.fs_b))


def machine_of(params: EnvParams, state: EnvState) -> MachineParams:
    return params.machine if state.machine is None else state.machine


# ---------------------------------------------------------------- observation, reward, drive


def rest_action(spec: EnvSpec) -> jax.Array:
    """The action that holds the machine at v_min (what a reset observation reports)."""
    if spec.action_mode == "voltage":
        return -jnp.ones(1)
    return jnp.concatenate([-jnp.ones(spec.n_knots), jnp.zeros(int(spec.freq_action))])


def action_to_drive(spec: EnvSpec, action, v_min, v_max):
    """Waveform action -> (table of TABLE_SIZE voltages, frequency in Hz); jnp, vmappable. With
    `band_limit` (`spec.band_hi` > 0) every harmonic above the band's top is cut (`band_limited`)."""
    table = knots_table(action[: spec.n_knots], v_min, v_max, TABLE_SIZE)
    if spec.freq_action:
        freq = log_frequency(action[spec.n_knots], spec.freq_lo, spec.freq_hi)
    else:
        freq = jnp.asarray(spec.frequency_hz, table.dtype)
    if spec.band_hi > 0.0:
        table = band_limited(table, freq, spec.band_hi, v_min, v_max)
    return table, freq


def observe(spec: EnvSpec, p: MachineParams, s: MachineState, action, advance, regress, cycles,
            sensed=None, command=None) -> jax.Array:
    """What a real machine senses: its own last command, the stack voltage, block motion.

    waveform: [last action (K or K+1), advance per cycle, regress per cycle (both / 50 um),
    stack voltage in [-1, 1]]; voltage: [stack voltage, last command (both in [-1, 1]),
    v1, v2 (/ 0.05 m/s), stack elongation / full stroke], or with `position_history` H the
    sensor's view: [stack voltage, last command, elongation, then the H newest measured position
    increments of (front, rear) per control step, / 1 um] (noisy when `sensor_noise_m` > 0).
    Through the command filter (`band_limit`) the voltage mode's observation ends with the filter's
    state (4, about the mid-range rest state, / half the range): the controller's own memory, without
    which the next stack voltage is not a function of what it observes.
    """
    vn = 2.0 * (s.volt - p.v_min) / (p.v_max - p.v_min) - 1.0
    a = jnp.asarray(action, vn.dtype)
    if spec.action_mode == "waveform":
        cyc = jnp.maximum(cycles, MIN_CYCLES)
        per = MICRO / UM_SCALE / cyc
        obs = jnp.concatenate([a, jnp.stack([advance * per, regress * per, vn])])
    elif spec.position_history:
        el = s.d / (p.g * (p.v_max - p.v_min))
        obs = jnp.concatenate([vn[None], a, el[None], jnp.reshape(sensed, (-1,)).astype(vn.dtype) / POS_SCALE])
    else:
        el = s.d / (p.g * (p.v_max - p.v_min))
        obs = jnp.concatenate([vn[None], a, s.v / VEL_SCALE, el[None]])
    if filtered(spec):
        half = 0.5 * (p.v_max - p.v_min)
        rest = command_filter.rest_state(p.v_min + half).astype(vn.dtype)
        obs = jnp.concatenate([obs, (command.astype(vn.dtype) - rest) / half])
    return jnp.clip(obs, -OBS_BOUND, OBS_BOUND).astype(jnp.float32)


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


def filtered(spec: EnvSpec) -> bool:
    """Whether the voltage mode's command passes the command filter (`band_limit`)."""
    return spec.action_mode == "voltage" and spec.band_hi > 0.0


def command_filter_of(spec: EnvSpec) -> command_filter.CommandFilter | None:
    """The voltage mode's command filter as an open-loop reference needs it (its corner and the
    control step each command is held for); None where the env has none."""
    return command_filter.CommandFilter(spec.band_hi, spec.control_dt) if filtered(spec) else None


def rest_command(spec: EnvSpec, p: MachineParams) -> jax.Array:
    """The command filter's state at rest (held at v_min), (0,) where there is none."""
    if filtered(spec):
        return command_filter.rest_state(p.v_min).astype(p.dtype)
    return jnp.zeros(0, p.dtype)


def _command(spec: EnvSpec, p: MachineParams, action, command):
    """Command samples, sample step, frequency and duration of one step, and the command filter's
    state after it. The voltage mode holds its command for the step (zero-order hold); through the
    filter the stack is commanded at every sub-step (a 2-D command, `rollout`)."""
    dtype = p.dtype
    if spec.action_mode == "waveform":
        table, freq = action_to_drive(spec, action, p.v_min, p.v_max)
        dt_sample = 1.0 / (freq * spec.samples_per_cycle)
        cmd = sample_table(table, freq, dt_sample, spec.samples_per_cycle * spec.cycles_per_step)
        return cmd, dt_sample, freq, spec.cycles_per_step / freq, command
    volt = p.v_min + (p.v_max - p.v_min) * 0.5 * (jnp.clip(action[0], -1.0, 1.0) + 1.0)
    dt_sample = jnp.asarray(spec.control_dt, dtype)
    cmd = jnp.stack([volt, volt])
    if filtered(spec):
        y, command = command_filter.filter_step(spec.band_hi, spec.control_dt, spec.n_sub, command, volt,
                                                p.v_min, p.v_max)
        cmd = y[None, :]
    return cmd, dt_sample, jnp.asarray(0.0, dtype), dt_sample, command


# ---------------------------------------------------------------- the transition


def drive(p: MachineParams, s: MachineState, cmd, dt_sample, n_sub: int, *, record: bool = False):
    """The one transition every wrapper shares: command samples `cmd` (n + 1, from the current one) ->
    (state, trace or None, advance m of the mean block position, regress m of both blocks backward).

    `step` wraps it with an action, a reward and an observation; `settled_rates` (the evaluator of
    every drive: baselines, policies, the trajectory optimum) runs it twice, to settle and to measure.
    The sub-step is the uncentred one (`rollout`'s ``centred=False``): the centred step's carried damper
    velocity costs the batched rollouts 0.6-0.7x their throughput (float32, 1024 machines; session 34),
    and at the env's 0.5 us step the two differ by 0.1 % in a drive's speed (``best_known --rescore``).
    """
    s1, tr = rollout(p, s, cmd, dt_sample, n_sub=n_sub, record=record, centred=False)
    return s1, tr, jnp.mean(position(s1) - position(s)), jnp.sum(backward_travel(s1) - backward_travel(s))


def whole_period_step(freq, dt, n_window: int):
    """The sample step, at most `dt`, at which `n_window` samples are whole periods of `freq` (as many as
    fit in `n_window * dt`, at least one); jnp. The evaluator's window (`settled_rates`)."""
    periods = jnp.maximum(jnp.floor(n_window * dt * freq + 1e-6), 1.0)  # 1e-6: a window of exactly k periods
    return jnp.minimum(periods / (freq * n_window), dt)


def settled_rates(p: MachineParams, table, freq, dt, n_settle: int, n_window: int, n_sub: int):
    """Advance and regress per second of a periodic drive (one period `table` at `freq`), from rest.

    `n_settle` samples are skipped, the next `n_window` measured. A window in time, not in cycles,
    keeps every frequency on equal terms (a window of N cycles after two skipped measures fast drives
    before they have settled); but it holds whole periods: the sample step is `dt` shortened so that
    the window is the whole periods that fit in `n_window * dt` (at least one), the settling time
    shortened with it. Why: a crawl advances in bursts within a period, and a window of 14.34 periods
    (a 287 Hz drive in 50 ms) read 0.5 % high, twice the width of the interval worm-design predicted;
    the score rippled +-0.6 % with the frequency (a new-user pass). The shorter step keeps the
    integrator's sub-step under its limit and costs nothing. jnp, vmappable over (table, freq).
    """
    dt = whole_period_step(freq, dt, n_window)
    cmd = sample_table(table, freq, dt, n_settle + n_window)
    s1, _, _, _ = drive(p, initial_state(p, cmd[0]), cmd[: n_settle + 1], dt, n_sub)
    _, _, advance, regress = drive(p, s1, cmd[n_settle:], dt, n_sub)
    t = n_window * dt
    return advance / t, regress / t


# ---------------------------------------------------------------- reset and step


def reset_to(params: EnvParams, machine: MachineParams | None) -> tuple[jax.Array, EnvState]:
    """Rest state on `machine` (None: the nominal one) and its observation."""
    p = params.machine if machine is None else machine
    sim = initial_state(p)
    zero = jnp.zeros((), p.dtype)
    sensed = jnp.zeros((params.spec.position_history, 2), p.dtype)  # at rest: no motion reported yet
    command = rest_command(params.spec, p)
    obs = observe(params.spec, p, sim, rest_action(params.spec), zero, zero, zero + 1.0, sensed, command)
    return obs, EnvState(sim=sim, machine=machine, steps=jnp.zeros((), jnp.int32), sensed=sensed,
                         noise=jnp.zeros(2, p.dtype), command=command)


def sense(spec: EnvSpec, state: EnvState, s1: MachineState, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The position sensor after a step: (history with the newest measured increment first, its noise).

    A reading is the true position plus white noise of `sensor_noise_m`, so an increment carries the
    difference of two readings' noise, as a differenced encoder or interferometer signal does.
    """
    if not spec.position_history:
        return state.sensed, state.noise
    noise = spec.sensor_noise_m * jax.random.normal(key, (2,), state.noise.dtype)
    increment = position(s1) - position(state.sim) + noise - state.noise
    return jnp.concatenate([increment[None], state.sensed[:-1]]), noise


@jax.jit
def reset(params: EnvParams, key: jax.Array) -> tuple[jax.Array, EnvState]:
    """A new episode: the nominal machine, or one drawn with `key` when the spec randomises."""
    return reset_to(params, draw_machine(params, key) if params.spec.randomised else None)


@jax.jit
def step(params: EnvParams, state: EnvState, action, key: jax.Array):
    """One env step -> (obs, state, reward, done, info); `done` is the time-limit truncation.

    `key` draws the position sensor's noise (`sensor_noise_m`); the physics is deterministic.
    info: INFO_KEYS (SI units), plus trace_x / trace_volt / trace_cmd when the spec records (trace_cmd:
    the stack's command, after the voltage mode's command filter where there is one).
    """
    spec = params.spec
    p = machine_of(params, state)
    s = state.sim
    action = jnp.clip(jnp.asarray(action, p.dtype), -1.0, 1.0)
    cmd, dt_sample, freq, duration, command = _command(spec, p, action, state.command)
    s1, tr, advance, regress = drive(p, s, cmd, dt_sample, spec.n_sub, record=spec.record)
    energy = jnp.zeros((), p.dtype)
    if spec.record:  # charge energy C * V * |dV| moved through the stack
        v = jnp.concatenate([s.volt[None], tr.volt])
        energy = spec.capacitance * jnp.sum(0.5 * (v[1:] + v[:-1]) * jnp.abs(jnp.diff(v)))
    reward = step_reward(spec, advance, regress, energy, freq)
    steps = state.steps + 1
    info = {"advance_m": advance, "regress_m": regress, "energy_j": energy, "speed_m_s": advance / duration,
            "reward_speed_m_s": (advance - spec.regress_weight * regress) / duration, "frequency_hz": freq,
            "duration_s": duration}
    if spec.record:
        info.update(trace_x=tr.x, trace_volt=tr.volt, trace_cmd=cmd[:, -1] if cmd.ndim == 2 else cmd[1:])
    sensed, noise = sense(spec, state, s1, key)
    obs = observe(spec, p, s1, action, advance, regress, duration * freq, sensed, command)
    new = EnvState(sim=s1, machine=state.machine, steps=steps, sensed=sensed, noise=noise, command=command)
    return obs, new, reward, steps >= spec.max_episode_steps, info


@jax.jit
def step_autoreset(params: EnvParams, state: EnvState, action, key: jax.Array):
    """`step`, and a fresh episode (drawn with `key`) where it ended: SB3's same-step reset.

    info["terminal_obs"] is the observation the ended episode saw last.
    """
    k_step, k_reset = jax.random.split(key)
    obs, state1, reward, done, info = step(params, state, action, k_step)
    obs0, state0 = reset(params, k_reset)
    state_out = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state0, state1)
    return jnp.where(done, obs0, obs), state_out, reward, done, {**info, "terminal_obs": obs}


# ---------------------------------------------------------------- host-side checks


def check_action(action, act_dim: int) -> np.ndarray:
    """Float64 action of the right shape, clipped to [-1, 1]; NaN or inf is an error."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape[0] != act_dim:
        raise ValueError(f"action must have {act_dim} entries, got shape {np.shape(action)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action contains NaN or inf: {a.tolist()}")
    return np.clip(a, -1.0, 1.0)


def host_info(info: Mapping) -> dict[str, np.ndarray]:
    """The INFO_KEYS of a (batched) step's info as float64 NumPy; a diverged run is an error."""
    out = {k: np.asarray(jax.device_get(info[k]), np.float64) for k in INFO_KEYS}
    if not np.all(np.isfinite(out["advance_m"])):
        raise FloatingPointError("the simulation diverged (non-finite position)")
    return out
