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


def test_hyperparameters_follow_the_sb3_config():
    from worm_pipe.agents.ppo_jax import config_from_hyperparams
    from worm_pipe.agents.sb3 import load_hyperparams

    hp = load_hyperparams("ppo")
    cfg = config_from_hyperparams(hp)
    assert cfg.n_envs * cfg.n_steps == hp["n_envs"] * hp["n_steps"]  # same transitions per update
    assert (cfg.gamma, cfg.gae_lambda, cfg.n_epochs, cfg.batch_size) == (hp["gamma"], hp["gae_lambda"],
                                                                         hp["n_epochs"], hp["batch_size"])
    assert cfg.net_arch == tuple(hp["policy_kwargs"]["net_arch"])


def test_policy_round_trips_through_npz(tmp_path):
    import jax

    from worm_pipe.agents.ppo_jax import init_policy, load_policy, policy_mean, save_policy

    policy = init_policy(jax.random.PRNGKey(0), 19, 16, PPOConfig(net_arch=(8, 8)))
    save_policy(tmp_path / "p.npz", policy)
    back = load_policy(tmp_path / "p.npz")
    obs = jnp.linspace(-1, 1, 19)
    np.testing.assert_array_equal(policy_mean(back, obs), policy_mean(policy, obs))
    assert len(back["vf"]) == 3 and back["log_std"].shape == (16,)
