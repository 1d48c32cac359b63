"""WormPipe-v0: API checks, determinism, bad input, reward bookkeeping."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import worm_env  # noqa: F401  (registers WormPipe-v0)
from worm_env.env import EnvOptionError, WormPipeEnv, load_env_config
from worm_env.metrics import reward_um


@pytest.mark.parametrize("mode", ["waveform", "voltage"])
def test_gymnasium_and_sb3_checkers_pass(mode):
    env = WormPipeEnv(action_mode=mode, max_episode_steps=4)
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(WormPipeEnv(action_mode=mode, max_episode_steps=4), warn=True)


def test_make_and_episode_truncates():
    env = gym.make("WormPipe-v0", machine="round", max_episode_steps=3)
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    for i in range(3):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert isinstance(r, float) and term is False
        assert trunc is (i == 2)
    assert set(info) >= {"advance_m", "regress_m", "energy_j", "speed_m_s", "reward_speed_m_s"}


def test_the_voltage_id_runs_the_voltage_mode_for_its_20_ms():
    """`WormPipeVoltage-v0`: the voltage mode with its own TimeLimit of 400 control steps (20 ms at
    20 kHz), where `gym.make("WormPipe-v0", action_mode="voltage")` truncates at the waveform mode's 16."""
    from worm_env.core import VOLTAGE_EPISODE_STEPS

    env = gym.make("WormPipeVoltage-v0")
    assert env.unwrapped.options["action_mode"] == "voltage" and env.action_space.shape == (1,)
    assert env.spec.max_episode_steps == VOLTAGE_EPISODE_STEPS == 400
    env.reset(seed=0)
    steps, trunc = 0, False
    while not trunc:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        assert term is False
        steps += 1
    assert steps == 400
    assert gym.make("WormPipe-v0", action_mode="voltage").spec.max_episode_steps == 16
    vec = gym.make_vec("WormPipeVoltage-v0", num_envs=2, vectorization_mode="vector_entry_point")
    assert vec.single_action_space.shape == (1,)


def test_reward_is_metrics_definition():
    env = WormPipeEnv(regress_weight=2.0)
    env.reset(seed=0)
    a = np.random.default_rng(0).uniform(-1, 1, 16)
    _, r, _, _, info = env.step(a)
    assert r == pytest.approx(float(reward_um(info["advance_m"], info["regress_m"], 2.0)), rel=1e-6)
    assert info["speed_m_s"] == pytest.approx(info["advance_m"] / info["duration_s"])
    assert info["advance_m"] > 0  # random knots drive it forward


def test_deterministic_under_seed_with_randomisation():
    opts = load_env_config("randomised")

    def roll(seed):
        env = gym.make("WormPipe-v0", **opts)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(3)
        for _ in range(3):
            out.append(env.step(rng.uniform(-1, 1, 16))[0])
        return np.stack(out), env.unwrapped.params.m

    a, ma = roll(7)
    b, mb = roll(7)
    c, mc = roll(8)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ma, mb)
    assert not np.array_equal(np.asarray(ma), np.asarray(mc))


def test_nan_action_is_a_clear_error():
    env = WormPipeEnv()
    env.reset(seed=0)
    a = np.zeros(16)
    a[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(a)


def test_out_of_range_action_is_clipped():
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, 16)
    big = a * 5.0
    res = []
    for act in (np.clip(big, -1, 1), big):
        env = WormPipeEnv()
        env.reset(seed=0)
        res.append(env.step(act)[:2])
    np.testing.assert_array_equal(res[0][0], res[1][0])
    assert res[0][1] == res[1][1]


def test_unknown_option_names_it():
    with pytest.raises(TypeError, match="bogus_option"):
        gym.make("WormPipe-v0", bogus_option=3)


def test_bad_option_values():
    with pytest.raises(EnvOptionError, match="action_mode"):
        WormPipeEnv(action_mode="torque")
    with pytest.raises(EnvOptionError, match="not parameters"):
        WormPipeEnv(randomise={"scale": {"bristles.nonsense": [0.9, 1.1]}})


def test_env_config_files(tmp_path):
    assert load_env_config("default")["action_mode"] == "waveform"
    bad = tmp_path / "bad.yaml"
    bad.write_text("n_knotz: 8\n")
    with pytest.raises(EnvOptionError, match="n_knotz"):
        load_env_config(bad)
    bad.write_text("n_knots: 1\n")  # a value out of range: the error names the file too
    with pytest.raises(EnvOptionError, match=r"bad\.yaml: n_knots must be a whole number"):
        load_env_config(bad)


def test_frequency_action_and_energy():
    env = WormPipeEnv(freq_action=True, energy_weight=0.01)
    assert env.action_space.shape == (17,)
    env.reset(seed=0)
    a = np.concatenate([np.random.default_rng(0).uniform(-1, 1, 16), [1.0]])
    _, r, _, _, info = env.step(a)
    top = env.spec_.freq_hi  # the machine's trusted band by default (tests/worm_env/test_env_options.py)
    assert info["frequency_hz"] == pytest.approx(top, rel=1e-5)
    assert info["energy_j"] > 0
    expect = (reward_um(info["advance_m"], info["regress_m"]) - 0.01 * 1e3 * info["energy_j"]) * top / 500
    assert r == pytest.approx(expect, rel=1e-5)


def test_voltage_mode_moves_with_a_square_drive():
    env = WormPipeEnv(action_mode="voltage", max_episode_steps=200)
    env.reset(seed=0)
    total = 0.0
    for i in range(200):  # 20 kHz control, 1 kHz square wave
        total += env.step(np.array([1.0 if (i // 10) % 2 else -1.0]))[4]["advance_m"]
    assert total > 1e-6


def test_render_rgb_array():
    env = gym.make("WormPipe-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(16))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
