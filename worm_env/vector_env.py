"""`WormPipeVectorEnv`: the Gymnasium vector entry point of `WormPipe-v0` (next-step autoreset)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from worm_env.batch import Batch


class WormPipeVectorEnv(gym.vector.VectorEnv):
    """Gymnasium vector env of WormPipe-v0: `gym.make_vec("WormPipe-v0", vectorization_mode="vector_entry_point")`.

    ## Description
    The same env as `worm_env.env.WormPipeEnv`, batched on the pure core (`worm_env.batch.Batch`).

    ## Spaces
    `single_action_space` / `single_observation_space`: the single env's float32 `Box` spaces;
    `action_space` / `observation_space` batch them.

    ## Episode End
    Truncation after `max_episode_steps`, next-step autoreset (as Gymnasium's own vector envs): the
    step after a truncation resets that env, reports its reset observation, reward 0, not truncated.
    `info` holds one array per info key.

    ## Seeding
    `reset(seed=s)`: machines drawn from JAX keys split from `s`.

    ## Arguments
    `num_envs` (64) and the keyword options of `WormPipeEnv` (no `render_mode`).
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 64, **kwargs):
        self.batch = Batch(num_envs, **kwargs)
        self.num_envs = self.batch.n
        self.single_action_space = self.batch.action_space
        self.single_observation_space = self.batch.observation_space
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self._pending = np.zeros(self.num_envs, bool)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            first = seed if isinstance(seed, int) else seed[0]
            self.batch.seed(first)
            self._np_random, _ = gym.utils.seeding.np_random(first)
        self._pending[:] = False
        return self.batch.reset_all(), {}

    def step(self, actions):
        pending = self._pending
        obs, rew, trunc, cols, _ = self.batch.step(actions, autoreset=False)
        if pending.any():  # an env that ended last step resets on this one; its step is discarded
            obs = self.batch.reset_rows(pending, obs)
            rew[pending] = 0.0
            trunc[pending] = False
        self._pending = trunc.copy()
        return obs, rew.astype(np.float64), np.zeros(self.num_envs, bool), trunc, cols
