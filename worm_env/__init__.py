"""Worm-pipe lab: JAX model of the bristled in-pipe machine and its Gymnasium environment.

Importing the package enables JAX's float64 support (every array in the model carries an explicit
dtype: float32 for RL speed, float64 where precision matters) and registers `WormPipe-v0`.
"""

import jax

jax.config.update("jax_enable_x64", True)

from gymnasium.envs.registration import register, registry  # noqa: E402

if "WormPipe-v0" not in registry:
    register(
        id="WormPipe-v0",
        entry_point="worm_env.env:WormPipeEnv",
        vector_entry_point="worm_env.vec_env:WormPipeVectorEnv",
    )
