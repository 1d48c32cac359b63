"""`WormPipe-v0` and `WormPipeVoltage-v0` in Gymnasium's registry (imported only where Gymnasium is wanted)."""

from __future__ import annotations

from worm_env.core import VOLTAGE_EPISODE_STEPS, WAVEFORM_EPISODE_STEPS

ENV_ID = "WormPipe-v0"
VOLTAGE_ENV_ID = "WormPipeVoltage-v0"  # the voltage mode, with that mode's episode (20 ms at 20 kHz)


def register_envs() -> None:
    """Register both ids once, each with Gymnasium's TimeLimit (`gym.make(..., max_episode_steps=N)`):
    `WormPipe-v0` (the waveform mode by default, 16 steps) and `WormPipeVoltage-v0` (`action_mode="voltage"`,
    400 steps: the 20 ms episode `JaxVecEnv` and `worm-train` run).

    Why a second id and not a mode-aware default: `gym.make` builds the env without telling it the
    TimeLimit's length and wraps it afterwards, so the env cannot choose its own; one id per episode
    length is Gymnasium's way (CartPole-v0 and -v1). `gym.make("WormPipe-v0", action_mode="voltage")` still
    truncates at 16 steps unless `max_episode_steps` is given."""
    from gymnasium.envs.registration import register, registry

    for env_id, kwargs, steps in ((ENV_ID, {}, WAVEFORM_EPISODE_STEPS),
                                  (VOLTAGE_ENV_ID, {"action_mode": "voltage"}, VOLTAGE_EPISODE_STEPS)):
        if env_id not in registry:
            register(id=env_id, entry_point="worm_env.env:WormPipeEnv",
                     vector_entry_point="worm_env.vector_env:WormPipeVectorEnv", max_episode_steps=steps,
                     kwargs=kwargs)
