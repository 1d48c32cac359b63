"""N copies of `WormPipe-v0` stepped in one jitted, vmapped call of the pure core.

## Classes
`JaxVecEnv` is a Stable-Baselines3 `VecEnv` (same-step auto-reset, `terminal_observation` in info,
as SB3 expects); `WormPipeVectorEnv` is the Gymnasium `VectorEnv` entry point (next-step autoreset,
as Gymnasium's own vector envs).

## Shared core
Both hold a `_Batch`: `worm_env.core.reset` / `step` / `step_autoreset` under `vmap`, so the
physics, observation, reward and randomisation per env are exactly the single env's. Without
randomisation the machine is shared (unbatched params, ~1.5x faster); with it, each env's machine
is drawn from its own JAX key.
"""

from __future__ import annotations

from functools import partial

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from worm_env import core, precision
from worm_env.env import WormPipeEnv, spaces_of

_b_reset = jax.jit(jax.vmap(core.reset, in_axes=(None, 0)))
_b_step = jax.jit(jax.vmap(core.step, in_axes=(None, 0, 0, 0)))
_b_step_autoreset = jax.jit(jax.vmap(core.step_autoreset, in_axes=(None, 0, 0, 0)))


@jax.jit
def _where_rows(mask, new, old):
    """Rows of pytree `new` where `mask`, else `old`'s."""
    def pick(a, b):
        return jnp.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)

    return jax.tree_util.tree_map(pick, new, old)


class _Batch:
    """The params and batched state of n envs, and the JAX key their episodes are drawn from."""

    def __init__(self, n_envs: int, **kwargs):
        if isinstance(n_envs, bool) or int(n_envs) != n_envs or n_envs < 1:
            raise core.EnvOptionError(f"n_envs must be a positive whole number, got {n_envs!r}")
        self.opts = core.resolve_options(**kwargs)
        if self.opts["render_mode"] is not None:
            raise core.EnvOptionError("the batched env does not render; use WormPipeEnv(render_mode=...)")
        self.machine = core.machine_config(self.opts["machine"])
        self.n = int(n_envs)
        with self._scope():
            self.params = core.env_params(self.opts, self.machine)
        self.spec = self.params.spec
        self.action_space, self.observation_space = spaces_of(self.spec)
        self.key = jax.random.PRNGKey(0)
        self.state = None

    def _scope(self):
        return precision.scope(self.opts["dtype"])

    def _keys(self) -> jax.Array:
        self.key, sub = jax.random.split(self.key)
        return jax.random.split(sub, self.n)

    def seed(self, seed: int | None) -> None:
        self.key = jax.random.PRNGKey(np.random.SeedSequence(seed).generate_state(1)[0])

    def reset_all(self) -> np.ndarray:
        with self._scope():
            obs, self.state = _b_reset(self.params, self._keys())
        return np.asarray(obs)

    def machines(self):
        """Each env's machine parameters (batched MachineParams; the nominal one broadcast if shared)."""
        if self.state.machine is not None:
            return self.state.machine
        return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (self.n,) + a.shape), self.params.machine)

    def _acts(self, actions) -> jax.Array:
        acts = core.check_action(actions, self.n * self.spec.act_dim).reshape(self.n, self.spec.act_dim)
        return jnp.asarray(acts, self.params.machine.dtype)

    def step(self, actions, autoreset: bool):
        """One step of every env -> (obs, reward, truncated, infos as float64 columns, terminal obs)."""
        with self._scope():
            fn = _b_step_autoreset if autoreset else _b_step
            obs, self.state, rew, done, info = fn(self.params, self.state, self._acts(actions), self._keys())
        cols = core.host_info(info)
        term_obs = np.asarray(info["terminal_obs"]) if autoreset else None
        return np.array(obs), np.array(rew, np.float32), np.array(done), cols, term_obs

    def reset_rows(self, mask: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Envs where `mask` back to a fresh episode; returns `obs` with their reset observations."""
        with self._scope():
            obs0, state0 = _b_reset(self.params, self._keys())
            m = jnp.asarray(mask)
            self.state = _where_rows(m, state0, self.state)
        return np.where(mask[:, None], np.asarray(obs0), obs)


def _rows(cols: dict[str, np.ndarray], n: int) -> list[dict[str, float]]:
    lists = {k: v.tolist() for k, v in cols.items()}
    return [{k: v[i] for k, v in lists.items()} for i in range(n)]


class JaxVecEnv(VecEnv):
    """SB3 VecEnv of `n_envs` WormPipe-v0 copies (same keyword options as `gym.make`)."""

    def __init__(self, n_envs: int = 64, **kwargs):
        self.batch = _Batch(n_envs, **kwargs)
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


class WormPipeVectorEnv(gym.vector.VectorEnv):
    """Gymnasium vector entry point: `WormPipeVectorEnv(num_envs, **options)` (next-step autoreset)."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 64, **kwargs):
        self.batch = _Batch(num_envs, **kwargs)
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


def make_dummy_vec_env(n_envs: int, **kwargs):
    """SB3 DummyVecEnv of WormPipeEnv copies (the reference the JAX batch is measured against)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    return DummyVecEnv([partial(WormPipeEnv, **kwargs) for _ in range(n_envs)])
