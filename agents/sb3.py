"""SB3 factories: hyperparameters from `configs/train/<algo>.yaml`, the model built from them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from worm_env.errors import InputError
from worm_env.resources import config_dir

ALGOS = ("ppo", "sac", "td3")
TRAIN_CONFIG_DIR = config_dir("train")
ENV_ID = "WormPipe-v0"
# keys of the YAML that are not constructor arguments of the SB3 algorithm
_META = ("policy", "n_envs", "n_timesteps", "normalize", "noise_type", "noise_std")


class TrainConfigError(InputError):
    """A train config that cannot be used."""


def load_hyperparams(algo: str, path: str | Path | None = None) -> dict[str, Any]:
    """The zoo-style block for WormPipe-v0 of `configs/train/<algo>.yaml` (or `path`)."""
    if algo not in ALGOS:
        raise TrainConfigError(f"unknown algorithm {algo!r}; expected one of {ALGOS}")
    path = Path(path) if path else TRAIN_CONFIG_DIR / f"{algo}.yaml"
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise TrainConfigError(f"{path}: cannot read train config: {exc}".splitlines()[0]) from None
    if not isinstance(raw, dict) or ENV_ID not in raw:
        raise TrainConfigError(f"{path}: expected a mapping with a {ENV_ID!r} block")
    return dict(raw[ENV_ID])


def algo_class(algo: str):
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[algo]


def make_model(algo: str, venv, hp: dict[str, Any], seed: int, tensorboard_log: str | None = None):
    """A fresh SB3 model for `venv` with the YAML hyperparameters `hp`."""
    from stable_baselines3.common.noise import NormalActionNoise

    kwargs = {k: v for k, v in hp.items() if k not in _META}
    if hp.get("noise_type") == "normal":
        dim = venv.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(np.zeros(dim), hp.get("noise_std", 0.1) * np.ones(dim))
    elif hp.get("noise_type") is not None:
        raise TrainConfigError(f"noise_type: only 'normal' is supported, got {hp['noise_type']!r}")
    try:
        return algo_class(algo)(hp.get("policy", "MlpPolicy"), venv, seed=seed, verbose=0,
                                tensorboard_log=tensorboard_log, device="cpu", **kwargs)
    except TypeError as exc:
        raise TrainConfigError(f"{algo}: bad hyperparameter: {exc}") from None


def load_model(algo: str, path: str | Path):
    return algo_class(algo).load(str(path), device="cpu")
