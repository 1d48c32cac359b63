"""JAX-batched vector envs: same physics as the single env, SB3 and Gymnasium conventions."""

import numpy as np
import pytest

from worm_env.env import WormPipeEnv
from worm_env.vec_env import JaxVecEnv
from worm_env.vector_env import WormPipeVectorEnv
from worm_pipe.benchmarks.vec_env import measure_vec_env


def test_batch_matches_single_env():
    acts = np.random.default_rng(0).uniform(-1, 1, (3, 16))
    venv = JaxVecEnv(3, machine="seed")
    venv.reset()
    obs, rew, done, infos = venv.step(acts)
    for i in range(3):
        env = WormPipeEnv(machine="seed")
        env.reset(seed=0)
        o, r, *_ = env.step(acts[i])
        np.testing.assert_allclose(obs[i], o, atol=1e-5)
        assert rew[i] == pytest.approx(r, rel=1e-4)
    assert infos[0]["speed_m_s"] > 0


def test_sb3_autoreset_and_nan():
    venv = JaxVecEnv(2, max_episode_steps=2)
    first = venv.reset()
    a = np.zeros((2, 16))
    venv.step(a)
    obs, _, done, infos = venv.step(a)
    assert done.all() and "terminal_observation" in infos[0] and infos[0]["TimeLimit.truncated"]
    np.testing.assert_array_equal(obs, first)
    a[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        venv.step(a)


def test_gymnasium_vector_entry_point():
    venv = WormPipeVectorEnv(2, max_episode_steps=1, action_mode="voltage")
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (2, 5 + 4) and obs.dtype == np.float32  # + the command filter's state (band_limit)
    _, _, term, trunc, info = venv.step(np.ones((2, 1)))
    assert trunc.all() and not term.any() and info["advance_m"].shape == (2,)
    obs2, rew, _, trunc, _ = venv.step(np.ones((2, 1)))  # next-step autoreset
    np.testing.assert_array_equal(obs2, obs)
    assert not trunc.any() and (rew == 0).all()


def test_randomised_batch_draws_per_env():
    venv = JaxVecEnv(3, randomise={"scale": {"m1": [0.5, 1.5]}})
    venv.seed(5)
    venv.reset()
    m1 = np.asarray(venv.batch.machines().m[:, 0])
    assert len(set(m1.tolist())) == 3


def test_measure_vec_env_keys():
    res = measure_vec_env(4, seconds=0.2, max_episode_steps=4)
    assert set(res["vec_env_steps_per_s"]) == {"jax", "dummy"} and res["vec_env_speedup"] > 0


def test_make_vec_with_the_vector_entry_point():

    import gymnasium as gym

    spec = gym.spec("WormPipe-v0")
    assert spec.vector_entry_point == "worm_env.vector_env:WormPipeVectorEnv"
    venv = gym.make_vec("WormPipe-v0", num_envs=2, vectorization_mode="vector_entry_point", max_episode_steps=2)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (2, 19)
