"""The JAX PPO trainer learns: after a small seeded budget its policy beats random and rest drives."""

import jax.numpy as jnp
import numpy as np
import pytest

from worm_pipe.agents.ppo_jax import PPOConfig, _gae, mean_episode_reward, train
from worm_pipe.benchmarks.trainers import time_to_reward

ENV = {"cycles_per_step": 2}  # the default machine and drive, half the physics per step


@pytest.mark.slow  # about a minute on 2 shared cores
def test_ppo_beats_random_and_rest_policies():
    res = train(ENV, PPOConfig(n_envs=32, n_steps=16), total_timesteps=40_000, seed=0, chunk_updates=10)
    learned = mean_episode_reward(res.policy, ENV, episodes=4, seed=1)
    random = mean_episode_reward(None, ENV, episodes=4, seed=1)
    assert learned > 1.1 * random > 0  # the rest drive (all knots -1) does not move: reward 0
    assert res.history[-1][2] > res.history[0][2]  # the training rollouts improved too


def test_gae_matches_a_hand_computation():
    cfg = PPOConfig(gamma=0.5, gae_lambda=0.9)
    from worm_pipe.agents.ppo_jax import Transition

    z = jnp.zeros((2, 1))
    traj = Transition(obs=z, action=z, log_prob=z[:, 0], value=jnp.array([[1.0], [2.0]]),
                      reward=jnp.array([[1.0], [1.0]]), done=jnp.array([[0.0], [1.0]]), env_reward=z[:, 0])
    adv, target = _gae(cfg, traj, jnp.array([5.0]))
    d1 = 1.0 - 2.0  # done: no bootstrap
    d0 = 1.0 + 0.5 * 2.0 - 1.0
    np.testing.assert_allclose(np.asarray(adv[:, 0]), [d0 + 0.5 * 0.9 * d1, d1], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(target), np.asarray(adv + traj.value), rtol=1e-6)


def test_time_to_reward_uses_a_running_mean():
    hist = [(1, 1.0, 10.0), (2, 2.0, 30.0), (3, 3.0, 20.0), (4, 4.0, 40.0)]
    assert time_to_reward(hist, 20.0) == (2, 2.0)
    assert time_to_reward(hist, 30.0) == (4, 4.0)
    assert time_to_reward(hist, 99.0) == (None, None)


def test_shipped_config_poses_the_sb3_problem():
    """Same discount, GAE, epochs and transitions per update as SB3's PPO; only the env batch shape,
    the step size and the minibatch differ (configs/train/ppo_jax.yaml says why, and that SB3 gains
    nothing in wall-clock from the smaller minibatch)."""
    from worm_pipe.agents.ppo_jax import load_config
    from worm_pipe.agents.sb3 import load_hyperparams

    hp, cfg = load_hyperparams("ppo"), load_config()
    assert cfg.n_envs * cfg.n_steps == hp["n_envs"] * hp["n_steps"]
    assert (cfg.gamma, cfg.gae_lambda, cfg.n_epochs, cfg.clip_range) == (
        hp["gamma"], hp["gae_lambda"], hp["n_epochs"], hp["clip_range"])
    assert cfg.net_arch == tuple(hp["policy_kwargs"]["net_arch"])


@pytest.mark.parametrize("line, words", [
    ("n_envs: 256\n  gamma: \"0.5\"", "gamma must be a number"),  # quoted: a string
    ("n_envs: 25.5", "whole number"),
    ("n_env: 256", "unknown key"),
    ("net_arch: [64, -1]", "net_arch"),
    ("learning_rate: lin_fast", "lin_<number>"),
    ("learning_rate: -0.1", ">= 0"),
    ("gamma: 1.5", "gamma: 1.5 is outside"), ("gae_lambda: -0.1", "outside"), ("ent_coef: -1.0", "outside"),
    ("clip_range: -0.2", "outside"), ("reward_scale: -1.0", "outside"),
])
def test_bad_config_is_one_input_error(tmp_path, line, words):
    from worm_env.errors import InputError
    from worm_pipe.agents.ppo_jax import load_config

    path = tmp_path / "ppo_jax.yaml"
    path.write_text(f"WormPipe-v0:\n  {line}\n")
    with pytest.raises(InputError, match=words):
        load_config(path)


SHARDED = """
import jax, numpy as np
from worm_env import core
from worm_pipe.agents import ppo_jax as P
assert jax.local_device_count() == 2
cfg = P.PPOConfig(n_envs=8, n_steps=2, batch_size=8)
params = core.make_env_params(cycles_per_step=1, samples_per_cycle=16)
r0 = P.init_runner(params, cfg, jax.random.PRNGKey(0))
r1 = P.shard_envs(r0, cfg.n_envs)
assert len(r1.obs.sharding.device_set) == 2
def two(r):
    update, rewards = P.compile_update(params, cfg, r), []
    for _ in range(2):
        r, rew = update(r)
        rewards.append(float(rew))
    return r, rewards
out0, rew0 = two(r0)
out1, rew1 = two(r1)
assert len(out1.obs.sharding.device_set) == 2  # the envs stay split over the devices
np.testing.assert_allclose(rew1, rew0, rtol=1e-4)
# train() compiles the update for the runner's shapes and placement before the envs are reset (on a
# second thread): the same numbers as the steps taken by hand
hist = P.train({"cycles_per_step": 1, "samples_per_cycle": 16}, cfg, 2 * 16, seed=0, chunk_updates=1).history
assert [h[2] for h in hist] == rew1, (hist, rew1)
print("ok")
"""


def test_envs_split_over_host_devices_give_the_same_training():
    import os
    import subprocess
    import sys

    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    out = subprocess.run([sys.executable, "-c", SHARDED], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("ok")


def test_train_gives_the_numbers_of_the_update_taken_by_hand():
    """One device: `train` (the update compiled for the runner's abstract shapes while the envs are reset
    on another thread) against init_runner + compile_update step by step."""
    import jax

    from worm_env import core
    from worm_pipe.agents.ppo_jax import compile_update, init_runner

    cfg = PPOConfig(n_envs=8, n_steps=2, batch_size=8)
    opts = {"cycles_per_step": 1, "samples_per_cycle": 16}
    params = core.make_env_params(**opts)
    r = init_runner(params, cfg, jax.random.PRNGKey(3))
    update, by_hand = compile_update(params, cfg, r, n_updates=3), []
    for _ in range(3):
        r, reward = update(r)
        by_hand.append(float(reward))
    res = train(opts, cfg, 3 * 16, seed=3, chunk_updates=1)
    assert [h[2] for h in res.history] == by_hand
    leaves = zip(jax.tree_util.tree_leaves(res.policy), jax.tree_util.tree_leaves(r.policy), strict=True)
    assert all(np.array_equal(a, b) for a, b in leaves)


def test_policy_round_trips_through_npz(tmp_path):
    import jax

    from worm_pipe.agents.ppo_jax import init_policy, load_policy, policy_mean, save_policy

    policy = init_policy(jax.random.PRNGKey(0), 19, 16, PPOConfig(net_arch=(8, 8)))
    save_policy(tmp_path / "p.npz", policy)
    back = load_policy(tmp_path / "p.npz")
    obs = jnp.linspace(-1, 1, 19)
    np.testing.assert_array_equal(policy_mean(back, obs), policy_mean(policy, obs))
    assert len(back["vf"]) == 3 and back["log_std"].shape == (16,)


def test_envs_start_out_of_phase_and_stay_so():
    """Fixed-length episodes reset together would put every env at the same step of every rollout."""
    import jax

    from worm_env import core
    from worm_pipe.agents.ppo_jax import compile_update, init_runner

    params = core.make_env_params(**ENV, dtype="float32", max_episode_steps=8)
    cfg = PPOConfig(n_envs=64, n_steps=1, batch_size=64, n_epochs=1)
    r = init_runner(params, cfg, jax.random.PRNGKey(0))
    steps = np.asarray(r.env_state.steps)
    assert steps.min() >= 0 and steps.max() < 8 and len(np.unique(steps)) >= 6
    assert np.allclose(np.asarray(r.env_state.sim.pos), 0.0)  # all at rest alike
    update = compile_update(params, cfg, r)
    for _ in range(8):  # a whole episode length later: every env reset once
        r, _ = update(r)
    np.testing.assert_array_equal(np.asarray(r.env_state.steps), steps)


def test_lin_learning_rate_falls_to_zero_over_the_run(tmp_path):
    """rl_zoo3's `lin_<v>`: the policy moves on the run's first update and not once the run is over."""
    import jax
    from jax.flatten_util import ravel_pytree

    from worm_env import core
    from worm_pipe.agents.ppo_jax import compile_update, init_runner, load_config
    from worm_pipe.agents.schedules import LinearSchedule

    path = tmp_path / "ppo_jax.yaml"
    path.write_text("WormPipe-v0:\n  n_envs: 16\n  n_steps: 2\n  batch_size: 16\n  n_epochs: 2\n"
                    "  learning_rate: lin_0.01\n")
    cfg = load_config(path)
    assert cfg.learning_rate == LinearSchedule(0.01)
    params = core.make_env_params(**ENV, dtype="float32", max_episode_steps=8)
    r = init_runner(params, cfg, jax.random.PRNGKey(0))
    update = compile_update(params, cfg, r, n_updates=2)
    flat = lambda run: np.asarray(ravel_pytree(run.policy)[0])  # noqa: E731
    moved = []
    for _ in range(3):  # two updates of the run, then one past its end
        before = flat(r)
        r, _ = update(r)
        moved.append(float(np.abs(flat(r) - before).max()))
    assert moved[0] > 1e-5 and moved[1] > 0.0
    assert moved[2] == 0.0  # the step size reached 0 at the end of the run


def test_train_without_a_config_reads_the_tuned_file(monkeypatch):
    """Leaving `cfg` out means the tuned configs/train/ppo_jax.yaml, not the dataclass's SB3 shape."""
    from worm_pipe.agents import ppo_jax

    class Read(Exception):
        pass

    def load_config(path=None):
        raise Read

    monkeypatch.setattr(ppo_jax, "load_config", load_config)
    with pytest.raises(Read):
        ppo_jax.train(ENV, total_timesteps=1024)
