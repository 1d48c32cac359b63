"""PPO end to end in JAX (the PureJaxRL manner) on the pure env core `worm_env.core`.

## Why
SB3's PPO spends most of its wall-clock in Python and torch between env steps; here rollout, GAE
and the epochs of minibatch updates are one jitted function (`lax.scan` over rollout steps, epochs
and minibatches, the envs vmapped), so the machine's physics is nearly all that is left.
SB3 stays the user-facing default (`worm-train`); `python -m worm_pipe.benchmarks.trainers` compares the two.

## Algorithm
The SB3 defaults of `configs/train/ppo.yaml`: separate tanh MLPs for policy and value (orthogonal
init), a state-independent log-std, clipped surrogate, advantage normalisation per minibatch, Adam
(eps 1e-5) with gradient clipping, timeouts bootstrapped with the value of the terminal observation
(as SB3 does). Rewards are scaled by a fixed `reward_scale` instead of SB3's running normalisation.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, fields, replace
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree

from worm_env import core
from worm_env.errors import InputError
from worm_env.registration import ENV_ID
from worm_pipe.agents.ranges import RANGES, number_error
from worm_pipe.agents.schedules import LinearSchedule, parse_schedule


@dataclass(frozen=True)
class PPOConfig:
    """Hyperparameters (names as SB3's); `n_envs * n_steps` transitions per update."""

    n_envs: int = 16
    n_steps: int = 64
    n_epochs: int = 10
    batch_size: int = 256
    learning_rate: float | LinearSchedule = 3e-4  # rl_zoo3's lin_<v>: linearly to 0 over the run
    gamma: float = 0.5
    gae_lambda: float = 0.9
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: tuple[int, ...] = (64, 64)
    log_std_init: float = -0.5
    reward_scale: float = 0.01  # rewards are um per step (~100): scaled to order 1

    @property
    def n_minibatches(self) -> int:
        return max(1, self.n_envs * self.n_steps // self.batch_size)


def load_config(path: str | Path | None = None) -> PPOConfig:
    """The PPOConfig of `configs/train/ppo_jax.yaml` (or `path`): its `WormPipe-v0` block, every key a field."""
    from worm_env.files import load_yaml
    from worm_env.resources import config_dir

    path = Path(path) if path else config_dir("train") / "ppo_jax.yaml"
    raw = load_yaml(path, "train config", InputError)
    block = raw.get(ENV_ID) if isinstance(raw, dict) else None
    if not isinstance(block, dict):
        raise InputError(f"{path}: expected a mapping with a {ENV_ID!r} block (rl_zoo3 layout)")
    names = {f.name: f for f in fields(PPOConfig)}
    unknown = sorted(set(block) - set(names))
    if unknown:
        raise InputError(f"{path}: unknown key(s) {unknown}; valid: {sorted(names)}")
    out = {}
    for key, v in block.items():
        if key == "net_arch":
            if not (isinstance(v, list) and v and all(isinstance(n, int) and n > 0 for n in v)):
                raise InputError(f"{path}: net_arch must be a list of positive whole numbers, got {v!r}")
            out[key] = tuple(v)
        elif key == "learning_rate":
            out[key] = parse_schedule(str(path), key, v)
        elif isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
            raise InputError(f"{path}: {key} must be a number, got {v!r}")
        elif isinstance(names[key].default, int) and (v != int(v) or v < 1):
            raise InputError(f"{path}: {key} must be a whole number >= 1, got {v!r}")
        elif key in RANGES and (why := number_error(v, *RANGES[key])):
            raise InputError(f"{path}: {key}: {why}")
        else:
            out[key] = int(v) if isinstance(names[key].default, int) else float(v)
    return PPOConfig(**out)


# ---------------------------------------------------------------- networks


def _orthogonal(rng: np.random.Generator, n_in: int, n_out: int, gain: float) -> np.ndarray:
    """SB3's orthogonal initialisation, on the host: a JAX QR costs 1.4 s of compile on CPU for no gain."""
    q, r = np.linalg.qr(rng.standard_normal((max(n_in, n_out), min(n_in, n_out))))
    q = q * np.sign(np.diag(r))
    return (gain * (q if n_in >= n_out else q.T)).astype(np.float32)


def _mlp_init(rng: np.random.Generator, sizes: tuple[int, ...], out_gain: float) -> list[dict]:
    gains = [np.sqrt(2.0)] * (len(sizes) - 2) + [out_gain]
    return [{"w": _orthogonal(rng, a, b, g), "b": np.zeros(b, np.float32)}
            for a, b, g in zip(sizes[:-1], sizes[1:], gains, strict=True)]


def _mlp(layers: list[dict], x):
    for layer in layers[:-1]:
        x = jnp.tanh(x @ layer["w"] + layer["b"])
    return x @ layers[-1]["w"] + layers[-1]["b"]


def init_policy(key, obs_dim: int, act_dim: int, cfg: PPOConfig) -> dict:
    """Float32 weights from `key` (a JAX PRNG key; the draws are NumPy's, seeded by it)."""
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)))
    hidden = tuple(cfg.net_arch)
    policy = {"pi": _mlp_init(rng, (obs_dim, *hidden, act_dim), 0.01),
              "vf": _mlp_init(rng, (obs_dim, *hidden, 1), 1.0),
              "log_std": np.full(act_dim, cfg.log_std_init, np.float32)}  # not weak-typed: no recompile
    return jax.tree_util.tree_map(jax.device_put, policy)  # from NumPy: jnp.asarray would compile per shape


def policy_mean(policy: dict, obs):
    """The deterministic action (the policy's mean; the env clips it to [-1, 1])."""
    return _mlp(policy["pi"], obs)


def value(policy: dict, obs):
    return _mlp(policy["vf"], obs)[..., 0]


def _log_prob(policy: dict, obs, action):
    mean, log_std = policy_mean(policy, obs), policy["log_std"]
    z = (action - mean) / jnp.exp(log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


# ---------------------------------------------------------------- the jitted update


class Runner(NamedTuple):
    policy: dict
    opt_state: Any
    env_state: core.EnvState
    obs: jax.Array
    key: jax.Array


class Transition(NamedTuple):
    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array  # scaled, timeouts bootstrapped
    done: jax.Array
    env_reward: jax.Array  # the env's reward (um per step)


def _optimiser(cfg: PPOConfig, n_updates: int = 1):
    """Adam with clipping; its step size from a schedule over the run's `n_updates` PPO iterations
    (either way a schedule, so the optimiser state has one structure whatever the run's length)."""
    lr = cfg.learning_rate
    if isinstance(lr, LinearSchedule):
        steps = n_updates * cfg.n_epochs * cfg.n_minibatches  # Adam steps in the run
        schedule = optax.linear_schedule(lr.initial_value, 0.0, steps)
    else:
        schedule = optax.constant_schedule(lr)
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(schedule, eps=1e-5))


def _rollout_step(params: core.EnvParams, cfg: PPOConfig, r: Runner, _):
    key, k_act, k_env = jax.random.split(r.key, 3)
    mean = policy_mean(r.policy, r.obs)
    action = mean + jnp.exp(r.policy["log_std"]) * jax.random.normal(k_act, mean.shape)
    step = jax.vmap(core.step_autoreset, in_axes=(None, 0, 0, 0))
    obs, env_state, reward, done, info = step(params, r.env_state, action, jax.random.split(k_env, cfg.n_envs))
    v_term = value(r.policy, info["terminal_obs"])
    scaled = reward.astype(jnp.float32) * cfg.reward_scale + cfg.gamma * done * v_term  # SB3's timeout bootstrap
    tr = Transition(r.obs, action, _log_prob(r.policy, r.obs, action), value(r.policy, r.obs), scaled,
                    done.astype(jnp.float32), reward.astype(jnp.float32))
    return r._replace(env_state=env_state, obs=obs, key=key), tr


def _gae(cfg: PPOConfig, traj: Transition, last_value):
    def back(carry, t: Transition):
        gae, next_value = carry
        delta = t.reward + cfg.gamma * next_value * (1.0 - t.done) - t.value
        gae = delta + cfg.gamma * cfg.gae_lambda * (1.0 - t.done) * gae
        return (gae, t.value), gae

    _, adv = jax.lax.scan(back, (jnp.zeros_like(last_value), last_value), traj, reverse=True)
    return adv, adv + traj.value


def _loss(policy: dict, cfg: PPOConfig, batch):
    t, adv, target = batch
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    ratio = jnp.exp(_log_prob(policy, t.obs, t.action) - t.log_prob)
    surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - cfg.clip_range, 1 + cfg.clip_range) * adv)
    v_loss = jnp.mean((value(policy, t.obs) - target) ** 2)
    entropy = jnp.sum(policy["log_std"] + 0.5 * jnp.log(2 * jnp.pi * jnp.e))
    return -surrogate.mean() + cfg.vf_coef * v_loss - cfg.ent_coef * entropy


def _collect(params: core.EnvParams, cfg: PPOConfig, r: Runner) -> tuple[Runner, tuple]:
    """The env half of an update: a rollout of n_steps in every env and its GAE, flattened to a batch."""
    r, traj = jax.lax.scan(partial(_rollout_step, params, cfg), r, None, cfg.n_steps)
    adv, target = _gae(cfg, traj, value(r.policy, r.obs))
    n = cfg.n_envs * cfg.n_steps
    return r, jax.tree_util.tree_map(lambda a: a.reshape((n,) + a.shape[2:]), (traj, adv, target))


def _learn(cfg: PPOConfig, n_updates: int, r: Runner, flat: tuple) -> tuple[Runner, jax.Array]:
    """The learner half: n_epochs over shuffled minibatches of the batch -> (runner, mean env reward)."""
    n = cfg.n_envs * cfg.n_steps
    opt = _optimiser(cfg, n_updates)
    # the optimiser runs on the policy as one flat vector: one Adam kernel instead of one per layer
    # (measured on the default config: compile 2.8 -> 1.5 s, the epochs 97 -> 46 ms per update)
    vec, unravel = ravel_pytree(r.policy)

    def minibatch(carry, batch):
        theta, opt_state = carry
        grads = jax.grad(lambda th: _loss(unravel(th), cfg, batch))(theta)
        updates, opt_state = opt.update(grads, opt_state, theta)
        return (optax.apply_updates(theta, updates), opt_state), None

    def epoch(carry, key):
        perm = jax.random.permutation(key, n)
        size = n // cfg.n_minibatches
        mbs = jax.tree_util.tree_map(
            lambda a: a[perm[: size * cfg.n_minibatches]].reshape((cfg.n_minibatches, size) + a.shape[1:]), flat)
        return jax.lax.scan(minibatch, carry, mbs)[0], None

    key, k_epochs = jax.random.split(r.key)
    (vec, opt_state), _ = jax.lax.scan(epoch, (vec, r.opt_state), jax.random.split(k_epochs, cfg.n_epochs))
    return r._replace(policy=unravel(vec), opt_state=opt_state, key=key), flat[0].env_reward.mean()


def compile_update(params: core.EnvParams, cfg: PPOConfig, r: Runner,
                   n_updates: int = 1) -> Callable[[Runner], tuple[Runner, jax.Array]]:
    """One PPO iteration (collect, then learn) for runners shaped and placed like `r`: -> (runner, mean
    env reward of the rollout). `n_updates`: the run's length, for a scheduled learning rate.

    The halves are compiled ahead of time, on two threads at once. Why: XLA compiles a program on one
    thread; the fused update took 2.1-2.2 s to compile on the 2-core machine, the halves alone 1.1 and
    1.0 s, side by side 1.5 and 1.8 s (the cores are shared): the first log at 3.2 s instead of 3.5
    (session 8). Their outputs are placed as their
    inputs (the envs split over the devices, `shard_envs`), so neither compiles again.
    """
    placed = jax.tree_util.tree_map(lambda a: a.sharding, r)
    by_env, whole = r.obs.sharding, r.key.sharding
    collect = jax.jit(lambda p, run: _collect(p, cfg, run), out_shardings=(placed, by_env)).lower(params, r)
    flat = jax.tree_util.tree_map(lambda o: jax.ShapeDtypeStruct(o.shape, o.dtype, sharding=by_env),
                                  collect.out_info[1])
    learn = jax.jit(lambda run, f: _learn(cfg, n_updates, run, f), out_shardings=(placed, whole)).lower(r, flat)
    with ThreadPoolExecutor(2) as pool:
        collect, learn = pool.map(lambda lowered: lowered.compile(), (collect, learn))

    def update(run: Runner) -> tuple[Runner, jax.Array]:
        return learn(*collect(params, run))

    return update


@partial(jax.jit, static_argnames="cfg")
def _start(params: core.EnvParams, cfg: PPOConfig, policy: dict, key) -> Runner:
    """Reset every env and the optimiser, as one compiled call (eager splits compile one by one).

    Each env starts at a random step of its first episode (its machine at rest all the same), so the
    envs' episodes stay out of phase. Why: episodes have a fixed length, so envs reset together would
    all be at the same step in every rollout; with one-step rollouts every batch (and every logged
    reward) would then hold one phase of the episode only: measured, the logged reward swung 50 <-> 90
    um/step with the phase on the default env.
    """
    k_env, k_phase, key = jax.random.split(key, 3)
    obs, env_state = jax.vmap(core.reset, in_axes=(None, 0))(params, jax.random.split(k_env, cfg.n_envs))
    phase = jax.random.randint(k_phase, (cfg.n_envs,), 0, params.spec.max_episode_steps, env_state.steps.dtype)
    env_state = replace(env_state, steps=phase)
    return Runner(policy, _optimiser(cfg).init(ravel_pytree(policy)[0]), env_state, obs, key)


def init_runner(params: core.EnvParams, cfg: PPOConfig, key) -> Runner:
    """The policy drawn on the host from `key`'s bits, the envs reset from its JAX stream."""
    return _start(params, cfg, init_policy(key, params.spec.obs_dim, params.spec.act_dim, cfg), key)


# ---------------------------------------------------------------- host side


def _placement(r: Runner, n_envs: int) -> Runner:
    """Where each leaf of a runner shaped like `r` goes: all on the first device when the host has one (or its
    devices do not divide n_envs); else every env-batched leaf split on its leading axis, the rest replicated."""
    devices = jax.local_devices()
    if len(devices) < 2 or n_envs % len(devices):
        return jax.tree_util.tree_map(lambda _: jax.sharding.SingleDeviceSharding(devices[0]), r)
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.asarray(devices), ("env",))
    by_env, whole = NamedSharding(mesh, PartitionSpec("env")), NamedSharding(mesh, PartitionSpec())
    # empty leaves (e.g. no position history) stay replicated, as jit returns them: the second call
    # then sees the first one's shardings and does not compile again
    everywhere = partial(jax.tree_util.tree_map, lambda _: whole)
    return r._replace(env_state=jax.tree_util.tree_map(lambda a: by_env if np.prod(a.shape) else whole,
                                                       r.env_state),
                      obs=by_env, policy=everywhere(r.policy), opt_state=everywhere(r.opt_state), key=whole)


def shard_envs(r: Runner, n_envs: int) -> Runner:
    """The envs split over the host's devices (when there are several and they divide n_envs).

    Every env-batched leaf is sharded on its leading axis, the rest replicated; jit then runs each
    device's envs on its own core (XLA's CPU backend runs one device's while-loop on one thread).
    """
    # split from host copies: a split from one device to several compiles a slicing program per leaf
    # shape (~45 ms each at start-up)
    return jax.tree_util.tree_map(lambda a, s: jax.device_put(a if s.is_fully_replicated else np.asarray(a), s),
                                  r, _placement(r, n_envs))


def _abstract_runner(params: core.EnvParams, cfg: PPOConfig, policy: dict, key, n_envs: int) -> Runner:
    """The shapes, types and placement `shard_envs(_start(...))` will have, without computing it."""
    shapes = jax.eval_shape(lambda p, pol, k: _start(p, cfg, pol, k), params, policy, key)
    return jax.tree_util.tree_map(lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s), shapes,
                                  _placement(shapes, n_envs))


@dataclass
class PPOResult:
    policy: dict
    history: list[tuple[int, float, float]] = field(default_factory=list)  # (timesteps, seconds, mean reward)


def train(
    env_options: dict,
    cfg: PPOConfig | None = None,
    total_timesteps: int = 100_000,
    seed: int = 0,
    chunk_updates: int = 4,
    callback: Callable[[int, float, float], None] | None = None,
) -> PPOResult:
    """Train for `total_timesteps` env steps; the history is logged every `chunk_updates` iterations.

    `cfg` defaults to the tuned `configs/train/ppo_jax.yaml` (`load_config()`), not to the dataclass's
    SB3-shaped defaults (16 envs x 64 steps at 3e-4): `worm-design` once left it out and got a learner
    3x slower that drove its machine backward (README, session 10).
    """
    cfg = load_config() if cfg is None else cfg
    t0 = time.perf_counter()  # the env's construction counts, as it does in the benchmark's SB3 time
    params = core.make_env_params(**env_options)
    if params.spec.dtype != "float32":
        raise core.EnvOptionError("the JAX PPO trainer runs float32 envs (dtype='float32')")
    per_update = cfg.n_envs * cfg.n_steps
    n_updates = max(1, total_timesteps // per_update)
    key = jax.random.PRNGKey(seed)
    policy = init_policy(key, params.spec.obs_dim, params.spec.act_dim, cfg)
    # the envs are reset (and their program compiled) on a second thread while this one traces the
    # update's two halves for the runner's shapes: XLA compiles without Python's lock
    with ThreadPoolExecutor(1) as pool:
        started = pool.submit(lambda: shard_envs(_start(params, cfg, policy, key), cfg.n_envs))
        update = compile_update(params, cfg, _abstract_runner(params, cfg, policy, key, cfg.n_envs), n_updates)
        r = started.result()
    result = PPOResult(policy=r.policy)
    done = 0
    while done < n_updates:
        for _ in range(min(chunk_updates, n_updates - done)):
            r, reward = update(r)
            done += 1
        entry = (done * per_update, time.perf_counter() - t0, float(reward))  # blocks until computed
        result.history.append(entry)
        if callback is not None:
            callback(*entry)
    result.policy = jax.device_get(r.policy)
    return result


def mean_episode_reward(policy: dict | None, env_options: dict, episodes: int = 4, seed: int = 0) -> float:
    """Mean reward per step of the deterministic policy (`None`: uniform random actions) over episodes."""
    params = core.make_env_params(**env_options)
    act_dim = params.spec.act_dim

    @jax.jit
    def episode(key):
        k_reset, k_act = jax.random.split(key)
        obs, state = core.reset(params, k_reset)

        def body(carry, k):
            obs, state = carry
            if policy is None:
                a = jax.random.uniform(k, (act_dim,), minval=-1.0, maxval=1.0)
            else:
                a = policy_mean(policy, obs)
            obs, state, reward, _, _ = core.step(params, state, a, k)
            return (obs, state), reward

        _, rewards = jax.lax.scan(body, (obs, state), jax.random.split(k_act, params.spec.max_episode_steps))
        return rewards.mean()

    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    return float(np.mean([float(episode(k)) for k in keys]))


def save_policy(path, policy: dict) -> None:
    """The policy as an .npz of named arrays (`pi.0.w`, ..., `log_std`): no pickle, readable anywhere."""
    arrays = {"log_std": np.asarray(policy["log_std"])}
    for net in ("pi", "vf"):
        for i, layer in enumerate(policy[net]):
            arrays.update({f"{net}.{i}.{k}": np.asarray(v) for k, v in layer.items()})
    np.savez(path, **arrays)


def load_policy(path) -> dict:
    """The inverse of `save_policy`."""
    with np.load(path) as z:
        arrays = {k: jnp.asarray(z[k]) for k in z.files}
    policy: dict = {"log_std": arrays.pop("log_std"), "pi": [], "vf": []}
    for name in sorted(arrays, key=lambda n: (n.split(".")[0], int(n.split(".")[1]))):
        net, i, k = name.split(".")
        while len(policy[net]) <= int(i):
            policy[net].append({})
        policy[net][int(i)][k] = arrays[name]
    return policy
