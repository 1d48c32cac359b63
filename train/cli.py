"""worm-train: train a PPO / SAC / TD3 agent on WormPipe-v0 (JAX-batched envs).

    worm-train --algo sac --env-config configs/env/default.yaml --timesteps 20000 --seed 0 --out runs/sac

Writes OUT/config.yaml (resolved: algo, seed, env options, hyperparameters), OUT/model.zip (+
OUT/vecnormalize.pkl when the config normalises), OUT/checkpoints/, OUT/tb/ (TensorBoard),
OUT/eval/ (periodic evaluation) and OUT/train.json. Ctrl-C (or SIGTERM) saves OUT/model.zip before
exiting (130); `--resume` continues from it up to --timesteps in total.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

import yaml

from worm_env.errors import InputError

ENV_CONFIG_DEFAULT = Path(__file__).resolve().parent.parent / "configs" / "env" / "default.yaml"


class UsageError(InputError):
    """Bad input: reported as one line, exit 2."""


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="worm-train", description=__doc__.split("\n")[0])
    ap.add_argument("--algo", required=True, choices=["ppo", "sac", "td3"])
    ap.add_argument("--env-config", default=str(ENV_CONFIG_DEFAULT), help="env options YAML (configs/env/)")
    ap.add_argument("--machine", default=None,
                    help="machine preset or YAML (e.g. a calibrated.yaml from worm-sysid); overrides the env config's")
    ap.add_argument("--train-config", default=None, help="hyperparameter YAML (default configs/train/ALGO.yaml)")
    ap.add_argument("--timesteps", type=int, default=None, help="total env steps (default: the YAML's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="run folder, e.g. runs/NAME")
    ap.add_argument("--n-envs", type=int, default=None, help="parallel envs (default: the YAML's)")
    ap.add_argument("--eval-freq", type=int, default=2000, help="env steps between evaluations (0: none)")
    ap.add_argument("--checkpoint-freq", type=int, default=5000, help="env steps between checkpoints")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/model.zip")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (2 cores are shared)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap.parse_args(argv)


def build_envs(env_opts: dict, hp: dict, n_envs: int, seed: int, out: Path, resume: bool):
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from worm_env.vec_env import JaxVecEnv

    venv = VecMonitor(JaxVecEnv(n_envs, **env_opts))
    venv.seed(seed)
    eval_env = VecMonitor(JaxVecEnv(1, **env_opts))
    eval_env.seed(seed + 10_000)
    if hp.get("normalize"):
        stats = out / "vecnormalize.pkl"
        if resume and stats.exists():
            venv = VecNormalize.load(str(stats), venv)
        else:
            venv = VecNormalize(venv, gamma=hp.get("gamma", 0.99))
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
    return venv, eval_env


def _interrupt_on_signals() -> dict:
    """Ctrl-C and SIGTERM both end training through KeyboardInterrupt (so the model is saved), even
    when the shell started us in the background with SIGINT ignored. Returns the old handlers."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        return run(args)
    except UsageError as exc:
        print(f"worm-train: error: {exc}", file=sys.stderr)
        return 2


def run(args: argparse.Namespace) -> int:
    import torch

    from agents.sb3 import TrainConfigError, load_hyperparams, load_model, make_model
    from worm_env.config import ConfigError
    from worm_env.env import EnvOptionError, load_env_config, machine_config, resolve_options

    torch.set_num_threads(max(1, args.threads))
    out = Path(args.out)
    for name, value in (("--timesteps", args.timesteps), ("--n-envs", args.n_envs)):
        if value is not None and value < 1:
            raise UsageError(f"{name} must be positive, got {value}")
    try:
        env_opts = load_env_config(args.env_config)
        if args.machine is not None:
            env_opts["machine"] = args.machine
        resolve_options(**env_opts)
        machine_config(env_opts.get("machine", "round"))
        hp = load_hyperparams(args.algo, args.train_config)
    except (EnvOptionError, ConfigError, TrainConfigError, TypeError) as exc:
        raise UsageError(str(exc)) from None
    if args.resume and not (out / "model.zip").exists():
        raise UsageError(f"--resume: {out / 'model.zip'} does not exist")
    total = args.timesteps or int(hp.get("n_timesteps", 20000))
    n_envs = args.n_envs or int(hp.get("n_envs", 1))
    out.mkdir(parents=True, exist_ok=True)
    resolved = {"algo": args.algo, "seed": args.seed, "timesteps": total, "n_envs": n_envs,
                "env": resolve_options(**env_opts), "hyperparams": hp}
    resolved["env"]["freq_bounds"] = list(resolved["env"]["freq_bounds"])
    (out / "config.yaml").write_text(yaml.safe_dump(resolved, sort_keys=False), encoding="utf-8")

    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback

    venv, eval_env = build_envs(env_opts, hp, n_envs, args.seed, out, args.resume)
    if args.resume:
        model = load_model(args.algo, out / "model.zip")
        model.set_env(venv)
        model.tensorboard_log = str(out / "tb")
    else:
        try:
            model = make_model(args.algo, venv, hp, args.seed, tensorboard_log=str(out / "tb"))
        except TrainConfigError as exc:
            raise UsageError(str(exc)) from None
    callbacks = [CheckpointCallback(max(1, args.checkpoint_freq // n_envs), str(out / "checkpoints"),
                                    name_prefix=args.algo, save_vecnormalize=True)]
    if args.eval_freq > 0:
        callbacks.append(EvalCallback(eval_env, n_eval_episodes=1, eval_freq=max(1, args.eval_freq // n_envs),
                                      log_path=str(out / "eval"), best_model_save_path=str(out / "eval"),
                                      deterministic=True, verbose=0))
    old_handlers = _interrupt_on_signals()
    remaining = max(0, total - model.num_timesteps)
    t0 = time.perf_counter()
    interrupted = False
    try:
        model.learn(remaining, callback=CallbackList(callbacks), progress_bar=not args.no_progress,
                    reset_num_timesteps=not args.resume, tb_log_name=args.algo)
    except KeyboardInterrupt:
        interrupted = True
    finally:  # Ctrl-C or not, leave a usable model and its normalisation statistics
        for sig, h in old_handlers.items():
            signal.signal(sig, h)
        model.save(str(out / "model.zip"))
        if hp.get("normalize"):
            model.get_vec_normalize_env().save(str(out / "vecnormalize.pkl"))
    summary = {"algo": args.algo, "seed": args.seed, "timesteps": int(model.num_timesteps),
               "train_seconds": time.perf_counter() - t0, "interrupted": interrupted}
    (out / "train.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    print(json.dumps(summary))
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
