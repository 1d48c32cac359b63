"""N copies of `WormPipe-v0` stepped in one jitted, vmapped call.

`JaxVecEnv` is a Stable-Baselines3 `VecEnv` (auto-reset, `terminal_observation` in info, as SB3
expects); `WormPipeVectorEnv` is the Gymnasium `VectorEnv` entry point (next-step autoreset, as
Gymnasium's own vector envs). Both share `_Batch`, which runs `worm_env.env.step_core` under vmap,
so the physics per env is exactly the single env's.
"""

from __future__ import annotations

from functools import partial

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from worm_env.env import (
    OBS_BOUND,
    WormPipeEnv,
    check_action,
    check_randomise,
    initial_meas,
    machine_config,
    make_spec,
    observe,
    resolve_options,
    rest_action,
    sample_machine,
    step_core,
    step_reward,
)
from worm_env.physics import initial_state, stack_params


@partial(jax.jit, static_argnums=(0, 1))
def _batched_step(spec, shared: bool, p, s, actions):
    """One step of every env; `shared`: one machine for all (unbatched params: ~1.5x faster)."""
    return jax.vmap(lambda pi, si, ai: step_core(spec, pi, si, ai), in_axes=(None if shared else 0, 0, 0))(
        p, s, actions)


@jax.jit
def _reset_rows(state, fresh, mask):
    def pick(a, b):
        return jnp.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), b, a)

    return jax.tree_util.tree_map(pick, state, fresh)


@jax.jit
def _set_row(tree, row, i):
    return jax.tree_util.tree_map(lambda a, r: a.at[i].set(r), tree, row)


class _Batch:
    """Batched params and states of n envs, with per-env seeded RNGs for randomisation."""

    def __init__(self, n_envs: int, **kwargs):
        if int(n_envs) != n_envs or n_envs < 1:
            raise ValueError(f"n_envs must be a positive whole number, got {n_envs!r}")
        self.opts = resolve_options(**kwargs)
        if self.opts["render_mode"] is not None:
            raise ValueError("the batched env does not render; use WormPipeEnv(render_mode=...)")
        self.machine = machine_config(self.opts["machine"])
        self.spec = make_spec(self.opts, self.machine)
        self.ranges = check_randomise(self.opts["randomise"], self.machine)
        self.dtype = jnp.float32 if self.opts["dtype"] == "float32" else jnp.float64
        self.n = int(n_envs)
        self.shared = not self.ranges
        self.rngs = [np.random.default_rng(i) for i in range(self.n)]
        self.params = self._draw_all()
        self.state = self._initial_states()
        self.steps = np.zeros(self.n, np.int64)
        sp = self.spec
        self.action_space = spaces.Box(-1.0, 1.0, (sp.act_dim,), np.float32)
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, (sp.obs_dim,), np.float32)

    def _draw(self, i: int):
        return sample_machine(self.machine, self.ranges, self.rngs[i], self.dtype)

    def _draw_all(self):
        return self._draw(0) if self.shared else stack_params([self._draw(i) for i in range(self.n)])

    def _initial_states(self):
        if self.shared:
            s0 = initial_state(self.params)
            return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (self.n,) + a.shape), s0)
        return jax.vmap(initial_state)(self.params)

    def seed(self, seed: int | None) -> None:
        ss = np.random.SeedSequence(seed)
        self.rngs = [np.random.default_rng(c) for c in ss.spawn(self.n)]

    def reset_all(self) -> np.ndarray:
        self.params = self._draw_all()
        self.state = self._initial_states()
        self.steps[:] = 0
        return self.rest_obs(np.arange(self.n))

    def rest_obs(self, idx) -> np.ndarray:
        """Reset observations of the envs `idx` (batched: no per-env device round trips)."""
        meas = jax.device_get(initial_meas(self.spec, self.params, self.state))
        acts = np.broadcast_to(rest_action(self.spec), (self.n, self.spec.act_dim))
        return observe(self.spec, acts, meas)[np.asarray(idx, int)]

    def reset_many(self, idx) -> None:
        """Envs `idx` back to rest (with freshly drawn machines when randomising)."""
        idx = np.asarray(idx, int)
        if not len(idx):
            return
        if not self.shared:
            for i in idx:
                self.params = _set_row(self.params, self._draw(int(i)), int(i))
        mask = np.zeros(self.n, bool)
        mask[idx] = True
        self.state = _reset_rows(self.state, self._initial_states(), jnp.asarray(mask))
        self.steps[idx] = 0

    def step(self, actions):
        sp = self.spec
        acts = check_action(actions, self.n * sp.act_dim).reshape(self.n, sp.act_dim)
        self.state, meas = _batched_step(sp, self.shared, self.params, self.state, jnp.asarray(acts, self.dtype))
        meas = jax.device_get(meas)
        if not np.all(np.isfinite(meas["advance_m"])):
            raise FloatingPointError("the simulation diverged (non-finite position)")
        self.steps += 1
        rew = step_reward(sp, meas["advance_m"], meas["regress_m"], meas["energy_j"], meas["frequency_hz"])
        obs = observe(sp, acts, meas)
        dur = np.asarray(meas["duration_s"], np.float64)
        adv, reg = np.asarray(meas["advance_m"], np.float64), np.asarray(meas["regress_m"], np.float64)
        cols = {"advance_m": adv, "regress_m": reg, "energy_j": meas["energy_j"], "speed_m_s": adv / dur,
                "reward_speed_m_s": (adv - sp.regress_weight * reg) / dur,
                "frequency_hz": meas["frequency_hz"], "duration_s": dur}
        cols = {k: np.asarray(v, np.float64).tolist() for k, v in cols.items()}
        infos = [{k: v[i] for k, v in cols.items()} for i in range(self.n)]
        trunc = self.steps >= sp.max_episode_steps
        return obs, np.asarray(rew, np.float32), trunc, infos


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
        obs, rew, trunc, infos = self.batch.step(self._actions)
        done = trunc.copy()
        for i in np.flatnonzero(done):
            infos[i]["terminal_observation"] = obs[i]
            infos[i]["TimeLimit.truncated"] = True
        if done.any():
            self.batch.reset_many(np.flatnonzero(done))
            obs = obs.copy()
            obs[done] = self.batch.rest_obs(np.flatnonzero(done))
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
            self.batch.seed(seed if isinstance(seed, int) else seed[0])
            self._np_random, _ = gym.utils.seeding.np_random(seed if isinstance(seed, int) else seed[0])
        self._pending[:] = False
        return self.batch.reset_all(), {}

    def step(self, actions):
        pending = np.flatnonzero(self._pending)
        obs, rew, trunc, infos = self.batch.step(actions)
        if len(pending):  # an env that ended last step resets on this one; its step is discarded
            self.batch.reset_many(pending)
            obs[pending] = self.batch.rest_obs(pending)
            rew[pending] = 0.0
            trunc[pending] = False
        self._pending = trunc.copy()
        info = {k: np.array([d[k] for d in infos]) for k in infos[0]}
        return obs, rew.astype(np.float64), np.zeros(self.num_envs, bool), trunc, info


def make_dummy_vec_env(n_envs: int, **kwargs):
    """SB3 DummyVecEnv of WormPipeEnv copies (the reference the JAX batch is measured against)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    return DummyVecEnv([lambda: WormPipeEnv(**kwargs) for _ in range(n_envs)])
