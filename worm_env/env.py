"""`WormPipe-v0`: the bristled in-pipe machine as a Gymnasium environment.

A thin host-side wrapper of the pure core `worm_env.core` (`reset`, `step`): the batched envs of
`worm_env.vec_env` and the JAX trainer step the very same jitted functions. Importing this module
registers `WormPipe-v0`.
"""

from __future__ import annotations

from collections.abc import Mapping

import gymnasium as gym
import jax
import numpy as np

from worm_env import core, precision
from worm_env.batch import spaces_of
from worm_env.core import (  # noqa: F401  (re-exported: the env's public option helpers)
    DEFAULTS,
    OBS_BOUND,
    EnvOptionError,
    action_to_drive,
    freq_bounds_option,
    freq_range,
    load_env_config,
    machine_config,
    resolve_options,
)
from worm_env.physics import MachineParams, position
from worm_env.registration import register_envs

RENDER_HISTORY = 8  # steps drawn by render()


_QUIET_KEY = np.zeros(2, np.uint32)  # a raw PRNG key for steps that draw nothing


def _seed_key(rng: np.random.Generator) -> jax.Array:
    """A JAX key drawn from Gymnasium's seeded generator (so reset(seed=...) fixes every draw)."""
    return jax.random.PRNGKey(int(rng.integers(0, np.iinfo(np.int32).max)))


class WormPipeEnv(gym.Env):
    """The bristled worm-like in-pipe machine (two bristle blocks joined by a piezo stack).

    ## Description
    The JAX model of `worm_env.physics` (stick-slip friction, float32 by default). The agent drives
    the actuator voltage and is rewarded for crawling forward without sliding back.

    ## Action Space
    `action_mode="waveform"` (default): `Box(-1, 1, (K,))`, K = `n_knots`: one drive period as K knots
    equally spaced in phase, mapped linearly to [v_min, v_max] with periodic linear interpolation
    (`worm_env.waveforms.knots_table`). With `freq_action=True` one more entry sets the frequency,
    log-scaled within `freq_bounds`: by default ("trusted") the machine's trusted band
    (`worm_env.trusted.trusted_band_hz`: 50-706 Hz for `round`, 50-524 Hz for `seed`); explicit bounds outside it are
    refused unless `allow_untrusted_freq=True`. Each step drives `cycles_per_step` periods.
    `action_mode="voltage"`: `Box(-1, 1, (1,))`, the voltage command held for one control period
    (1 / `control_rate_hz`). In both modes the amplifier's slew limit applies (the model's), and
    out-of-range actions are clipped to [-1, 1]; NaN or inf raises `ValueError`.

    ## Observation Space
    `Box(-10, 10, float32)`, only what the machine itself can sense. waveform: the last action, the
    last step's advance and regress per cycle (in units of 50 um) and the stack voltage (in [-1, 1]).
    voltage: stack voltage, last command, both block velocities (units of 0.05 m/s), stack elongation
    over the full stroke; with `position_history=H` the sensor's view instead: stack voltage, last
    command, elongation and the H newest measured position increments per block (units of 1 um per
    control step), with white reading noise of `sensor_noise_m` (m). Through the command filter (the
    voltage mode's `band_limit`, on by default) either ends with the filter's 4 states: 9 entries by
    default, 7 + 2H with a history (docs/formats.md).

    ## Rewards
    `worm_env.metrics.reward_um`: forward displacement of the mean block position minus
    `regress_weight` times the backward travel of both blocks, in micrometres, minus
    `energy_weight` times the charge energy C * V * |dV| in mJ. With `freq_action` it is scaled by
    freq / `frequency_hz` (distance per fixed time). `info` has `advance_m`, `regress_m`, `energy_j`,
    `speed_m_s` (advance / step time), `reward_speed_m_s` ((advance - w * regress) / step time),
    `frequency_hz`, `duration_s`.

    ## Starting State
    Both blocks at rest with the stack relaxed at v_min. With `randomise` the machine parameters
    are drawn per episode from the configured ranges (JAX keys drawn from `reset(seed=...)`); a drawn
    bristle count is rounded to whole bristles, and a kinetic level drawn above its static one is taken
    at the static level (`core.physical_draw`).
    `reset(options={"values": {name: value}})` runs the episode on the nominal machine with those
    flat parameters changed (validated as a machine config).

    ## Episode End
    No termination. Truncation after `max_episode_steps` (default 16 waveform steps, 400 voltage
    steps = 20 ms at 20 kHz) when constructed directly; through `gym.make` the registered TimeLimit
    truncates instead (`gym.make(ID, max_episode_steps=N)`): `WormPipe-v0` 16 steps in either mode,
    `WormPipeVoltage-v0` (the voltage mode) 400, the 20 ms episode `JaxVecEnv` and `worm-train` run.

    ## Arguments
    `machine` ("round", the default | "rectangular" | "double_round" | "linear_motor" | "seed" |
    "seed_rectangular" | YAML path | MachineConfig),
    `action_mode`, `n_knots` (16, >= 2), `frequency_hz` (500), `freq_action` (False), `freq_bounds`
    ("trusted", or (low, high) Hz inside the band), `allow_untrusted_freq` (False), `band_limit` (by default
    True: every harmonic of the waveform above the trusted band's top is cut, and in the voltage mode
    the command passes a causal low-pass with its corner there, `worm_env.command_filter`; a number
    cuts above that many Hz, or is the filter's corner, below the control rate's Nyquist frequency and
    not below the trusted band; False keeps them; `allow_untrusted_freq` defaults it to False;
    docs/formats.md), `cycles_per_step` (4),
    `samples_per_cycle` (64, >= 2), `control_rate_hz` (20000),
    `max_episode_steps` (>= 1), `regress_weight` (1, >= 0), `energy_weight` (0, >= 0), `randomise`
    (None, or {scale: {name: [lo, hi]}, log_uniform: {name: [lo, hi]}}, see configs/env/randomised.yaml),
    `position_history` (0; voltage mode: observe the H newest measured position increments, <= 64),
    `sensor_noise_m` (0, >= 0: the position sensor's white reading noise, m; see configs/env/closed_loop.yaml),
    `max_dt` (integrator step ceiling > 0, default `worm_env.simulate.DEFAULT_MAX_DT` = 5e-7 s),
    `dtype` ("float32" | "float64"), `render_mode` (None | "rgb_array"). A value out of range is an
    `EnvOptionError` naming the option; any other keyword is a `TypeError` naming it. NumPy scalars
    are taken as the Python values (`core.plain_scalar`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, **kwargs):
        self.options = resolve_options(**kwargs)
        self.machine = machine_config(self.options["machine"])
        self.render_mode = self.options["render_mode"]
        with precision.scope(self.options["dtype"]):
            self.env_params = core.env_params(self.options, self.machine)
        self.spec_ = self.env_params.spec
        self.action_space, self.observation_space = spaces_of(self.spec_)
        self._state = None
        self._history: list[dict] = []

    def _scope(self):
        return precision.scope(self.spec_.dtype)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        key = _seed_key(self.np_random)
        with self._scope():
            if options:
                obs, self._state = core.reset_to(self.env_params, self._machine_with(options))
            else:
                obs, self._state = core.reset(self.env_params, key)
        self._history = []
        return np.asarray(obs), {}

    def _machine_with(self, options: Mapping) -> MachineParams:
        unknown = sorted(set(options) - set(core.RESET_OPTIONS))
        if unknown or not isinstance(options.get("values"), Mapping):
            raise EnvOptionError(f"reset options: expected {{'values': {{name: value}}}}, got keys {sorted(options)}")
        try:
            return self.machine.with_values(dict(options["values"])).to_params(self.spec_.dtype)
        except core.ConfigError as exc:
            raise EnvOptionError(f"reset options: {exc}") from None

    def step(self, action):
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = core.check_action(action, self.spec_.act_dim)
        key = _seed_key(self.np_random) if self.spec_.sensor_noise_m else _QUIET_KEY  # the sensor's noise
        with self._scope():
            obs, self._state, reward, done, info = core.step(self.env_params, self._state, a, key)
        host = {k: float(v) for k, v in core.host_info(info).items()}
        if self.render_mode is not None:
            self._history = [*self._history, jax.device_get(info)][-RENDER_HISTORY:]
        truncated = bool(done) and self.spec is None  # made by gym.make: its TimeLimit truncates
        return np.asarray(obs), float(reward), False, truncated, host

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from worm_env.render import draw

        return draw(self._history, np.asarray(position(self._state.sim)), self.machine)

    @property
    def params(self) -> MachineParams:
        """This episode's machine parameters."""
        if self._state is None or self._state.machine is None:
            return self.env_params.machine
        return self._state.machine


register_envs()
