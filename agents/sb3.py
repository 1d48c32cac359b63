"""SB3 factories: hyperparameters from `configs/train/<algo>.yaml`, the model built from them.

The files are in rl-baselines3-zoo's format (one block per env id), so the same file trains through
`python -m rl_zoo3.train --gym-packages worm_env --env WormPipe-v0 --algo sac --conf-file
configs/train/sac.yaml`. The zoo's conventions are read the zoo's way: `lin_0.001` is a schedule
falling linearly to 0, `policy_kwargs` may be a Python-like string such as
`"dict(net_arch=[256, 256], activation_fn=nn.ReLU)"` (evaluated here without `eval`: only literals,
`dict(...)` and `nn.<name>`), `normalize` may be true/false, a mapping or such a string,
`noise_type: normal` with `noise_std`. Anything else is a `TrainConfigError` naming the key.
"""

from __future__ import annotations

import ast
import inspect
from pathlib import Path
from typing import Any

import numpy as np

from worm_env.errors import InputError
from worm_env.files import load_yaml
from worm_env.registration import ENV_ID
from worm_env.resources import config_dir, shipped_file
from worm_pipe.agents.ranges import RANGES, SPECIAL, number_error
from worm_pipe.agents.schedules import parse_schedule

ALGOS = ("ppo", "sac", "td3")
OFF_POLICY = ("sac", "td3")  # these keep a replay buffer (saved beside the model, restored on --resume)
TRAIN_CONFIG_DIR = config_dir("train")
# keys of the YAML that are not constructor arguments of the SB3 algorithm (rl_zoo3's meta keys)
_META = ("policy", "n_envs", "n_timesteps", "normalize", "noise_type", "noise_std")
_SCHEDULED = ("learning_rate", "clip_range", "clip_range_vf")
_STRING_KWARGS = ("policy_kwargs", "replay_buffer_kwargs")


class TrainConfigError(InputError):
    """A train config that cannot be used."""


def load_hyperparams(algo: str, path: str | Path | None = None) -> dict[str, Any]:
    """The zoo-style block for WormPipe-v0 of `configs/train/<algo>.yaml` (or `path`), as written."""
    if algo not in ALGOS:
        raise TrainConfigError(f"unknown algorithm {algo!r}; expected one of {ALGOS}")
    path = (shipped_file("train", path) or Path(path)) if path else TRAIN_CONFIG_DIR / f"{algo}.yaml"
    raw = load_yaml(path, "train config", TrainConfigError)
    if not isinstance(raw, dict) or ENV_ID not in raw or not isinstance(raw[ENV_ID], dict):
        raise TrainConfigError(f"{path}: expected a mapping with a {ENV_ID!r} block (rl_zoo3 layout)")
    hp = dict(raw[ENV_ID])
    check_hyperparams(algo, hp, str(path))
    return hp


def _literal(node: ast.AST):
    """A Python-literal subset: constants, lists, tuples, dicts, dict(k=v), nn.<Module>, -x."""
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.List | ast.Tuple):
        items = [_literal(e) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict):
        return {_literal(k): _literal(v) for k, v in zip(node.keys, node.values, strict=True)}
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return -_literal(node.operand)
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
        return {kw.arg: _literal(kw.value) for kw in node.keywords}
    if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
            and node.value.id in ("nn", "th.nn", "torch.nn")):
        from torch import nn

        if isinstance(getattr(nn, node.attr, None), type):
            return getattr(nn, node.attr)
    raise ValueError(ast.dump(node)[:60])


def parse_kwargs_string(where: str, key: str, text: str) -> dict:
    """rl_zoo3's string form of a kwargs mapping, e.g. "dict(net_arch=[64, 64], activation_fn=nn.Tanh)"."""
    try:
        value = _literal(ast.parse(text.strip(), mode="eval").body)
    except (SyntaxError, ValueError, TypeError, RecursionError) as exc:
        raise TrainConfigError(f"{where}: {key}: cannot read {text!r} as a mapping (literals, dict(...), "
                               f"nn.<Module> only): {type(exc).__name__}") from None
    if not isinstance(value, dict):
        raise TrainConfigError(f"{where}: {key}: expected a mapping, got {text!r}")
    return value


def _normalize(where: str, value: Any) -> dict | None:
    """VecNormalize keyword arguments, or None when not normalising."""
    if value is None or value is False:
        return None
    if value is True:
        return {}
    if isinstance(value, str):
        value = parse_kwargs_string(where, "normalize", value)
    if not isinstance(value, dict):
        raise TrainConfigError(f"{where}: normalize: expected true/false, a mapping or a dict(...) string")
    allowed = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "epsilon")
    bad = sorted(set(value) - set(allowed))
    if bad:
        raise TrainConfigError(f"{where}: normalize: unknown key(s) {bad}; expected some of {allowed}")
    return dict(value)


def normalize_kwargs(hp: dict[str, Any]) -> dict | None:
    """The run's VecNormalize keyword arguments (None: no normalisation)."""
    return _normalize("hyperparams", hp.get("normalize"))


def _check_ranges(hp: dict[str, Any], where: str) -> None:
    for key, (low, high, whole) in RANGES.items():  # ent_coef has string values, the scheduled ones their own check
        if key in hp and key != "ent_coef" and key not in _SCHEDULED and hp[key] not in SPECIAL.get(key, ()):
            why = number_error(hp[key], low, high, whole)
            if why:
                raise TrainConfigError(f"{where}: {key}: {why}")
    freq = hp.get("train_freq", 1)
    count, unit = (freq[0], freq[1]) if isinstance(freq, list | tuple) and len(freq) == 2 else (freq, "step")
    if unit not in ("step", "episode") or number_error(count, 1, None, True):
        raise TrainConfigError(f"{where}: train_freq: expected a whole number >= 1 or [n, 'step' | 'episode'], "
                               f"got {freq!r}")
    ent = hp.get("ent_coef", 0.0)
    if not (isinstance(ent, str) and (ent == "auto" or ent.startswith("auto_"))):
        why = number_error(ent, *RANGES["ent_coef"])
        if why:
            raise TrainConfigError(f"{where}: ent_coef: {why} (or 'auto', 'auto_<initial value>')")


def check_hyperparams(algo: str, hp: dict[str, Any], where: str = "hyperparams") -> None:
    """Every key known to rl_zoo3 or to the SB3 constructor, the zoo's special values readable, and the
    numeric ones in the ranges SB3 defines (`RANGES`)."""
    params = inspect.signature(algo_class(algo).__init__).parameters
    for key in hp:
        if key not in _META and key not in params:
            raise TrainConfigError(f"{where}: {key}: not a hyperparameter of {algo.upper()} (nor an rl_zoo3 key)")
    for key in ("n_envs", "n_timesteps"):
        v = hp.get(key, 1)  # rl_zoo3 writes `n_timesteps: !!float 1e6`: a whole float is the number meant
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v != int(v) or v < 1:
            raise TrainConfigError(f"{where}: {key}: expected a positive whole number, got {v!r}")
    for key in _SCHEDULED:
        if key in hp:
            parse_schedule(where, key, hp[key], TrainConfigError)
    for key in _STRING_KWARGS:
        if isinstance(hp.get(key), str):
            parse_kwargs_string(where, key, hp[key])
        elif key in hp and not isinstance(hp[key], dict):
            raise TrainConfigError(f"{where}: {key}: expected a mapping or a dict(...) string")
    _normalize(where, hp.get("normalize"))
    _check_ranges(hp, where)
    if hp.get("noise_type") not in (None, "normal"):
        raise TrainConfigError(f"{where}: noise_type: only 'normal' is supported, got {hp['noise_type']!r}")


def constructor_kwargs(hp: dict[str, Any], action_dim: int) -> dict[str, Any]:
    """The SB3 constructor's keyword arguments from a (checked) zoo block."""
    from stable_baselines3.common.noise import NormalActionNoise

    kwargs = {k: v for k, v in hp.items() if k not in _META}
    for key in _SCHEDULED:
        if key in kwargs:
            kwargs[key] = parse_schedule("hyperparams", key, kwargs[key], TrainConfigError)
    for key in _STRING_KWARGS:
        if isinstance(kwargs.get(key), str):
            kwargs[key] = parse_kwargs_string("hyperparams", key, kwargs[key])
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    if hp.get("noise_type") == "normal":
        std = float(hp.get("noise_std", 0.1))
        kwargs["action_noise"] = NormalActionNoise(np.zeros(action_dim), std * np.ones(action_dim))
    return kwargs


def algo_class(algo: str):
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[algo]


def make_model(algo: str, venv, hp: dict[str, Any], seed: int, tensorboard_log: str | None = None,
               verbose: int = 0):
    """A fresh SB3 model for `venv` with the YAML hyperparameters `hp`."""
    check_hyperparams(algo, hp)
    kwargs = constructor_kwargs(hp, venv.action_space.shape[0])
    try:
        model = algo_class(algo)(hp.get("policy", "MlpPolicy"), venv, seed=seed, verbose=verbose,
                                 tensorboard_log=tensorboard_log, device="cpu", **kwargs)
    except (TypeError, ValueError, AssertionError, KeyError) as exc:
        raise TrainConfigError(f"{algo}: bad hyperparameter: {' '.join(str(exc).split())}") from None
    return model if tensorboard_log else quiet_logger(model, verbose)


def quiet_logger(model, verbose: int = 0):
    """``model`` with SB3's own outputs (stdout where ``verbose``) and no log folder.

    Why: without a tensorboard folder SB3 still makes an empty ``$TMPDIR/SB3-<date>`` folder on every
    ``learn`` (``stable_baselines3.common.logger.configure(None, ...)``); the runs leave nothing behind.
    """
    import sys

    from stable_baselines3.common.logger import HumanOutputFormat, Logger

    model.set_logger(Logger(None, [HumanOutputFormat(sys.stdout)] if verbose else []))
    return model


def load_model(algo: str, path: str | Path, env=None):
    """A saved model; a missing, empty, truncated or foreign file is a TrainConfigError, not a traceback."""
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise TrainConfigError(f"{path}: no such model file")
    if path.stat().st_size == 0 or not zipfile.is_zipfile(path):
        raise TrainConfigError(f"{path}: not an SB3 model (empty, truncated or not a zip file)")
    try:
        return algo_class(algo).load(str(path), env=env, device="cpu")
    except (zipfile.BadZipFile, EOFError, KeyError, ValueError, RuntimeError, OSError, TypeError,
            AttributeError) as exc:
        raise TrainConfigError(f"{path}: cannot load a {algo.upper()} model: {type(exc).__name__}: "
                               f"{' '.join(str(exc).split())[:200]}") from None


def load_vec_normalize(path: str | Path, venv):
    """VecNormalize statistics saved by a run (`VecNormalize.load`), one line on a broken file."""
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    try:
        return VecNormalize.load(str(path), venv)
    except (pickle.UnpicklingError, EOFError, AttributeError, ValueError, TypeError, KeyError, ImportError,
            AssertionError) as exc:
        raise TrainConfigError(f"{path}: cannot load the normalisation statistics: {type(exc).__name__}") from None


def read_run_config(out: str | Path) -> dict:
    """OUT/config.yaml of a worm-train run, checked (a broken one is one line, not a KeyError)."""
    path = Path(out) / "config.yaml"
    if not path.is_file():
        raise TrainConfigError(f"{out}: not a worm-train run folder (no config.yaml)")
    cfg = load_yaml(path, "worm-train config.yaml", TrainConfigError)
    need = ("algo", "seed", "timesteps", "n_envs", "env", "hyperparams")
    if not isinstance(cfg, dict) or any(k not in cfg for k in need):
        raise TrainConfigError(f"{path}: not a worm-train run config; expected the keys {', '.join(need)}")
    if cfg["algo"] not in ALGOS:
        raise TrainConfigError(f"{path}: algo: {cfg['algo']!r} is not one of {ALGOS}")
    if not isinstance(cfg["env"], dict) or not isinstance(cfg["hyperparams"], dict):
        raise TrainConfigError(f"{path}: env and hyperparams must be mappings")
    from worm_env.core import DEFAULTS

    unknown = sorted(set(cfg["env"]) - set(DEFAULTS))  # a typo'd key was a TypeError traceback in worm-eval
    if unknown:
        raise TrainConfigError(f"{path}: env: unknown env option(s) {unknown}; valid: {sorted(DEFAULTS)}")
    # a run written before the env cut harmonics by default (band_limit) was trained uncut: it keeps
    # that meaning when resumed or evaluated (worm-eval reports the share of its drive above the band)
    if cfg["env"].get("band_limit") is None:  # absent (or an explicit null: nothing recorded)
        cfg["env"]["band_limit"] = False
    return cfg
