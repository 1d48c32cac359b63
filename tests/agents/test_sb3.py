"""The hyperparameter files in rl_zoo3's format: rl_zoo3 itself trains WormPipe-v0 from them, and
worm-train reads the zoo's conventions (lin_ schedules, string policy_kwargs, normalize) the same way."""

from __future__ import annotations

import subprocess
import sys

import pytest

from worm_pipe.agents.sb3 import (
    ALGOS,
    TrainConfigError,
    check_hyperparams,
    constructor_kwargs,
    load_hyperparams,
    load_model,
    make_model,
    parse_kwargs_string,
)
from worm_pipe.agents.schedules import LinearSchedule

ZOO_FILE = """WormPipe-v0:
  policy: MlpPolicy
  n_envs: 1
  n_timesteps: 64
  learning_rate: lin_0.001
  learning_starts: 16
  batch_size: 16
  gamma: 0.0
  policy_kwargs: "dict(net_arch=[32, 32], activation_fn=nn.Tanh)"
"""


def _zoo(cmd: list[str], tmp_path):
    """rl_zoo3 in a subprocess; its SB3 logger's $TMPDIR/SB3-<date> folder lands in tmp_path, not /tmp."""
    import os

    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp_path,
                          env={**os.environ, "TMPDIR": str(tmp_path)})


def test_rl_zoo3_trains_the_env_from_a_project_style_file(tmp_path):
    conf = tmp_path / "sac.yml"
    conf.write_text(ZOO_FILE)
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--gym-packages", "worm_env", "--env", "WormPipe-v0",
           "--algo", "sac", "--conf-file", str(conf), "-n", "64", "--log-folder", str(tmp_path / "logs"),
           "--seed", "0", "--eval-freq", "-1", "--device", "cpu"]
    res = _zoo(cmd, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    saved = list((tmp_path / "logs" / "sac").glob("WormPipe-v0_*/WormPipe-v0.zip"))
    assert len(saved) == 1
    model = load_model("sac", saved[0])
    assert model.num_timesteps == 64
    assert model.policy.net_arch == [32, 32]
    assert model.lr_schedule(1.0) == pytest.approx(1e-3) and model.lr_schedule(0.5) == pytest.approx(5e-4)
    # the same file through our loader gives the same constructor arguments
    hp = load_hyperparams("sac", conf)
    kw = constructor_kwargs(hp, action_dim=16)
    assert isinstance(kw["learning_rate"], LinearSchedule) and kw["learning_rate"](0.5) == pytest.approx(5e-4)
    import torch

    assert kw["policy_kwargs"] == {"net_arch": [32, 32], "activation_fn": torch.nn.Tanh}


def test_a_shipped_train_config_is_found_by_name_from_any_folder(tmp_path, monkeypatch):
    """A bare name is the shipped file (as `--machine seed`, `--env-config default`); one's own by its path."""
    monkeypatch.chdir(tmp_path)
    assert load_hyperparams("sac", "sac") == load_hyperparams("sac")
    (tmp_path / "sac").write_text("WormPipe-v0: {n_timesteps: 100}\n")
    assert load_hyperparams("sac", "sac") == load_hyperparams("sac")
    assert load_hyperparams("sac", "./sac")["n_timesteps"] == 100


@pytest.mark.parametrize("algo", ALGOS)
def test_project_files_are_in_the_zoo_layout(algo):
    hp = load_hyperparams(algo)
    assert {"policy", "n_envs", "n_timesteps"} <= set(hp)


@pytest.mark.parametrize(("key", "value", "needle"), [
    ("learning_rate", "fast", "lin_<number>"), ("learning_rate", "lin_x", "lin_<number>"),
    ("learning_rate", -1.0, ">= 0"), ("policy_kwargs", "__import__('os').system('true')", "cannot read"),
    ("policy_kwargs", "[1, 2]", "expected a mapping"), ("normalize", "dict(norm_obz=True)", "norm_obz"),
    ("n_envs", 0, "positive whole"), ("learnin_rate", 0.1, "not a hyperparameter"),
    ("noise_type", "ornstein", "only 'normal'"), ("n_timesteps", 4.5e4 + 0.5, "positive whole"),
    ("n_timesteps", float("nan"), "positive whole"),
    ("gamma", 1.5, r"outside \[0.0, 1.0\]"), ("gamma", "0.9x", "expected a number"), ("tau", -0.1, "outside"),
    ("batch_size", 0, "outside"), ("batch_size", 64.5, "whole number"), ("buffer_size", True, "expected a whole"),
    ("gradient_steps", -2, "outside"), ("ent_coef", "automatic", "'auto'"), ("ent_coef", -0.01, "outside"),
    ("train_freq", [4, "steps"], "train_freq"), ("train_freq", 0, "train_freq"),
    ("learning_starts", float("inf"), "expected a whole"),
])
def test_bad_hyperparameters_name_the_key(key, value, needle):
    with pytest.raises(TrainConfigError, match=needle):
        check_hyperparams("sac", {key: value})


@pytest.mark.parametrize("hp", [
    {"gamma": 0.0}, {"gamma": 1.0}, {"gradient_steps": -1}, {"ent_coef": "auto"}, {"ent_coef": "auto_0.1"},
    {"ent_coef": 0.01}, {"train_freq": [1, "episode"]}, {"train_freq": 4}, {"batch_size": 256.0},
])
def test_sb3_s_own_special_values_are_accepted(hp):
    check_hyperparams("sac", hp)


def test_zoo_float_timesteps_are_accepted(tmp_path):
    """rl_zoo3's own files write `n_timesteps: !!float 1e6`."""
    from worm_pipe.agents.sb3 import load_hyperparams

    path = tmp_path / "sac.yaml"
    path.write_text("WormPipe-v0:\n  policy: MlpPolicy\n  n_timesteps: !!float 4e4\n  learning_rate: 1e-3\n")
    hp = load_hyperparams("sac", path)
    assert hp["n_timesteps"] == 40000 and hp["learning_rate"] == 1e-3


def test_kwargs_strings_accept_the_zoo_forms():
    import torch

    assert parse_kwargs_string("f", "policy_kwargs", "dict(log_std_init=-0.5, net_arch=dict(pi=[64], vf=[64]))") == {
        "log_std_init": -0.5, "net_arch": {"pi": [64], "vf": [64]}}
    assert parse_kwargs_string("f", "k", "{'activation_fn': nn.ReLU}") == {"activation_fn": torch.nn.ReLU}


@pytest.mark.slow
def test_rl_zoo3_trains_from_the_projects_own_sac_file(tmp_path):
    from worm_pipe.agents.sb3 import TRAIN_CONFIG_DIR

    cmd = [sys.executable, "-m", "rl_zoo3.train", "--gym-packages", "worm_env", "--env", "WormPipe-v0",
           "--algo", "sac", "--conf-file", str(TRAIN_CONFIG_DIR / "sac.yaml"), "-n", "64", "--log-folder",
           str(tmp_path / "logs"), "--eval-freq", "-1", "--device", "cpu"]
    res = _zoo(cmd, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "Using 4 environments" in res.stdout


@pytest.mark.parametrize("verbose", [0, 1])
def test_a_model_without_a_log_folder_leaves_no_folder_behind(tmp_path, monkeypatch, capsys, verbose):
    """SB3 makes an empty $TMPDIR/SB3-<date> folder on every learn() without a tensorboard folder; the
    project's models (`make_model`) keep SB3's console output and make none."""
    import tempfile

    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    venv = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    model = make_model("ppo", venv, {"n_steps": 64, "batch_size": 32, "n_epochs": 1}, seed=0, verbose=verbose)
    model.learn(128)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith("SB3-")] == []
    assert ("total_timesteps" in capsys.readouterr().out) == bool(verbose)
