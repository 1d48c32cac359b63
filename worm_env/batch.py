"""The host-side state of n envs on the pure core: what both vector envs hold (and their float32 spaces).

`worm_env.core.reset` / `step` / `step_autoreset` under `vmap`, so the physics, observation, reward
and randomisation per env are exactly the single env's. Without randomisation the machine is shared
(unbatched params, ~1.5x faster); with it, each env's machine is drawn from its own JAX key.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from worm_env import core, precision

_b_reset = jax.jit(jax.vmap(core.reset, in_axes=(None, 0)))
_b_step = jax.jit(jax.vmap(core.step, in_axes=(None, 0, 0, 0)))
_b_step_autoreset = jax.jit(jax.vmap(core.step_autoreset, in_axes=(None, 0, 0, 0)))


@jax.jit
def _where_rows(mask, new, old):
    """Rows of pytree `new` where `mask`, else `old`'s."""
    def pick(a, b):
        return jnp.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)

    return jax.tree_util.tree_map(pick, new, old)


class Batch:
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



def spaces_of(spec: core.EnvSpec) -> tuple[spaces.Box, spaces.Box]:
    """(action space, observation space) of one env, float32 as SB3 expects."""
    return (spaces.Box(-1.0, 1.0, (spec.act_dim,), np.float32),
            spaces.Box(-core.OBS_BOUND, core.OBS_BOUND, (spec.obs_dim,), np.float32))
