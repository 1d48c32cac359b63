"""`WormPipe-v0` in Gymnasium's registry (imported only where Gymnasium is wanted)."""

from __future__ import annotations

from worm_env.core import WAVEFORM_EPISODE_STEPS

ENV_ID = "WormPipe-v0"


def register_envs() -> None:
    """Register WormPipe-v0 once, with Gymnasium's TimeLimit (`gym.make(..., max_episode_steps=N)`)."""
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(
            id=ENV_ID,
            entry_point="worm_env.env:WormPipeEnv",
            vector_entry_point="worm_env.vector_env:WormPipeVectorEnv",
            max_episode_steps=WAVEFORM_EPISODE_STEPS,
        )
