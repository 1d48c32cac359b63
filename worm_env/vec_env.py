"""`JaxVecEnv`: N copies of `WormPipe-v0` as one Stable-Baselines3 VecEnv, stepped in one jitted call.

The Gymnasium vector env is `worm_env.vector_env.WormPipeVectorEnv`; both hold a
`worm_env.batch.Batch` of the pure core.
"""

from __future__ import annotations

from functools import partial

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from worm_env.batch import Batch
from worm_env.env import WormPipeEnv


def _rows(cols: dict[str, np.ndarray], n: int) -> list[dict[str, float]]:
    lists = {k: v.tolist() for k, v in cols.items()}
    return [{k: v[i] for k, v in lists.items()} for i in range(n)]


class JaxVecEnv(VecEnv):
    """SB3 VecEnv of `n_envs` WormPipe-v0 copies stepped in one jitted, vmapped call.

    ## Description
    The same env as `worm_env.env.WormPipeEnv` (same options, spaces, reward and info keys), batched
    on the pure core through `worm_env.batch.Batch`.

    ## Spaces
    Per env: the single env's float32 `Box` spaces.

    ## Episode End
    Truncation after `max_episode_steps`; SB3's same-step auto-reset: the returned observation is
    the new episode's, `infos[i]["terminal_observation"]` the ended one's, with
    `"TimeLimit.truncated": True`.

    ## Seeding
    `seed(s)` then `reset()`: every episode's machine (with `randomise`) is drawn from JAX keys
    split from `s`.

    ## Arguments
    `n_envs` (64) and the keyword options of `WormPipeEnv` (no `render_mode`).
    """

    def __init__(self, n_envs: int = 64, **kwargs):
        self.batch = Batch(n_envs, **kwargs)
        super().__init__(n_envs, self.batch.observation_space, self.batch.action_space)
        self._actions = None
        self.render_mode = None

    def reset(self):
        if self._seeds[0] is not None:
            self.batch.seed(self._seeds[0])
        self._reset_seeds()
        self._reset_options()
        return self.batch.reset_all()

    def step_async(self, actions) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rew, done, cols, term_obs = self.batch.step(self._actions, autoreset=True)
        infos = _rows(cols, self.num_envs)
        for i in np.flatnonzero(done):
            infos[i]["terminal_observation"] = term_obs[i]
            infos[i]["TimeLimit.truncated"] = True
        return obs, rew, done, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.batch, attr_name, None) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self.batch, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        raise NotImplementedError("JaxVecEnv has no per-env objects; use WormPipeEnv for env methods")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]

    def _get_indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices


def make_dummy_vec_env(n_envs: int, **kwargs):
    """SB3 DummyVecEnv of WormPipeEnv copies (the reference the JAX batch is measured against)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    return DummyVecEnv([partial(WormPipeEnv, **kwargs) for _ in range(n_envs)])
