"""worm-train: train a PPO / SAC / TD3 agent on WormPipe-v0 (JAX-batched envs).

    worm-train --algo sac --env-config configs/env/default.yaml --timesteps 20000 --seed 0 --out runs/sac

Writes OUT/config.yaml (resolved: algo, seed, env options, hyperparameters), OUT/model.zip (+
OUT/vecnormalize.pkl when the config normalises, OUT/replay_buffer.pkl for SAC/TD3), OUT/checkpoints/,
OUT/tb/ (TensorBoard), OUT/eval/ (periodic evaluation) and OUT/train.json (one entry per training
segment). Everything is validated before anything is written; an existing run is never replaced
without --overwrite, and --resume continues it (model, replay buffer, step count) up to --timesteps
in total. Ctrl-C (or SIGTERM) saves the model before exiting (130).
"""

from __future__ import annotations

import json
import os
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from worm_env.cli_common import (
    Parser,
    add_common_flags,
    check_out_folder,
    clear_folder,
    cli_main,
    interruptible,
    machine_spec,
    positive,
    print_json,
    seed_value,
)
from worm_env.errors import InputError

ENV_CONFIG_DEFAULT = Path(__file__).resolve().parent.parent / "configs" / "env" / "default.yaml"
TRAIN_OUTPUTS = ("config.yaml", "model.zip", "vecnormalize.pkl", "replay_buffer.pkl", "train.json",
                 "checkpoints", "tb", "eval")  # what a run folder holds; anything else is another tool's


class UsageError(InputError):
    """Bad input: reported as one line, exit 2."""


def build_parser() -> Parser:
    ap = Parser(prog="worm-train", description=__doc__.split("\n")[0])
    ap.add_argument("--algo", required=True, choices=["ppo", "sac", "td3"])
    ap.add_argument("--env-config", default=None,
                    help="env options YAML, or a shipped one by name (default, randomised, ...: configs/env/); "
                    "default: default")
    ap.add_argument("--machine", type=machine_spec, default=None,
                    help="machine preset or YAML (e.g. a calibrated.yaml from worm-sysid); overrides the env config's")
    ap.add_argument("--train-config", default=None,
                    help="hyperparameter YAML in rl_zoo3's format, or a shipped one by name (ppo, sac, td3: "
                    "configs/train/); default: the --algo's")
    ap.add_argument("--timesteps", type=positive(int), default=None, help="total env steps (default: the YAML's)")
    ap.add_argument("--seed", type=seed_value, default=None, help="random seed (default 0, or the resumed run's)")
    ap.add_argument("--out", required=True, help="run folder, e.g. runs/NAME")
    ap.add_argument("--n-envs", type=positive(int), default=None, help="parallel envs (default: the YAML's)")
    ap.add_argument("--eval-freq", type=positive(int, allow_zero=True), default=2000,
                    help="env steps between evaluations (default 2000; 0: none)")
    ap.add_argument("--checkpoint-freq", type=positive(int, allow_zero=True), default=5000,
                    help="env steps between checkpoints (default 5000; 0: none)")
    ap.add_argument("--resume", action="store_true",
                    help="continue OUT's run (its config, model, replay buffer and step count)")
    ap.add_argument("--threads", type=positive(int), default=1, help="torch threads (default 1: 2 cores are shared)")
    add_common_flags(ap, overwrite=True)
    return ap


def parse_args(argv=None):
    return build_parser().parse_args(argv)


def main(argv=None) -> int:
    return cli_main("worm-train", build_parser(), run, argv)


# ----------------------------------------------------------------------------- what to train


def _fresh_plan(args) -> dict:
    """The resolved config of a new run, every part validated."""
    from worm_env.env import freq_bounds_option, freq_range, load_env_config, machine_config, resolve_options
    from worm_env.files import exists, read_text
    from worm_pipe.agents.sb3 import load_hyperparams

    if args.env_config is not None and exists(args.env_config):  # a path: a folder, binary, non-UTF-8 is one line
        read_text(args.env_config, "env config YAML", UsageError)
    env_opts = load_env_config(args.env_config or ENV_CONFIG_DEFAULT)
    if args.machine is not None:
        env_opts["machine"] = args.machine
    try:
        env = resolve_options(**env_opts)
    except TypeError as exc:  # an unknown option
        raise UsageError(str(exc)) from None
    cfg = machine_config(env_opts.get("machine", "round"))
    hp = load_hyperparams(args.algo, args.train_config)
    # the band resolved on this machine (a resumed run keeps the action's meaning); a fixed frequency keeps the option
    env["freq_bounds"] = list(freq_range(env, cfg)) if env["freq_action"] else freq_bounds_option(env["freq_bounds"])
    return {"algo": args.algo, "seed": 0 if args.seed is None else args.seed,
            "timesteps": args.timesteps or int(hp.get("n_timesteps", 20000)),
            "n_envs": args.n_envs or int(hp.get("n_envs", 1)), "env": env, "hyperparams": hp,
            "env_opts": env_opts}


def _resume_plan(args, out: Path) -> dict:
    from worm_env.env import freq_bounds_option
    from worm_pipe.agents.sb3 import check_hyperparams, read_run_config

    cfg = read_run_config(out)
    if cfg["algo"] != args.algo:
        raise UsageError(f"--resume: {out} is a {cfg['algo']} run, not {args.algo}; nothing was changed")
    for flag, value in (("--env-config", args.env_config), ("--machine", args.machine),
                        ("--train-config", args.train_config), ("--n-envs", args.n_envs)):
        if value is not None and not (flag == "--n-envs" and value == cfg["n_envs"]):
            raise UsageError(f"--resume continues the run's own {out / 'config.yaml'}; {flag} cannot change it")
    check_hyperparams(cfg["algo"], cfg["hyperparams"], str(out / "config.yaml"))
    env_opts = dict(cfg["env"])
    env_opts["freq_bounds"] = freq_bounds_option(env_opts["freq_bounds"])
    return {**cfg, "seed": cfg["seed"] if args.seed is None else args.seed,
            "timesteps": args.timesteps or cfg["timesteps"], "env_opts": env_opts}


# ----------------------------------------------------------------------------- building


def build_envs(env_opts: dict, hp: dict, n_envs: int, seed: int, out: Path, resume: bool):
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from worm_env.vec_env import JaxVecEnv
    from worm_pipe.agents.sb3 import load_vec_normalize, normalize_kwargs

    venv = VecMonitor(JaxVecEnv(n_envs, **env_opts))
    venv.seed(seed)
    eval_env = VecMonitor(JaxVecEnv(1, **env_opts))
    eval_env.seed(seed + 10_000)
    norm = normalize_kwargs(hp)
    if norm is not None:
        stats = out / "vecnormalize.pkl"
        if resume and stats.exists():
            venv = load_vec_normalize(stats, venv)
        else:
            venv = VecNormalize(venv, gamma=hp.get("gamma", 0.99), **norm)
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
    return venv, eval_env


def _resumed_model(args, plan: dict, venv, out: Path):
    from worm_pipe.agents.sb3 import OFF_POLICY, load_model

    model = load_model(plan["algo"], out / "model.zip", env=venv)
    if plan["timesteps"] <= model.num_timesteps:
        given = (f"--timesteps {plan['timesteps']}" if args.timesteps is not None
                 else f"its recorded total of {plan['timesteps']} steps")
        raise UsageError(f"--resume: {out} already has {model.num_timesteps} steps and {given} is no more; "
                         f"pass --timesteps N with N above {model.num_timesteps} (it is the total)")
    model.tensorboard_log = str(out / "tb")
    buffer = out / "replay_buffer.pkl"
    if plan["algo"] in OFF_POLICY:
        if buffer.exists():
            model.load_replay_buffer(str(buffer))
            if args.verbose:
                print(f"worm-train: replay buffer restored ({model.replay_buffer.size()} transitions)",
                      file=sys.stderr)
        else:
            print(f"worm-train: warning: {buffer} is missing; learning continues from an empty replay buffer",
                  file=sys.stderr)
    return model


def _supersede(out: Path, segment: int) -> None:
    """Files of other tools in a resumed run folder (eval.json, plots, waveforms) describe the old
    model: move them to OUT/superseded_<segment>/ so no result sits beside a newer model."""
    stale = [q for q in out.iterdir() if q.name not in TRAIN_OUTPUTS and not q.name.startswith("superseded_")]
    if not stale:
        return
    dest = out / f"superseded_{segment}"
    dest.mkdir(exist_ok=True)
    for q in stale:
        os.replace(q, dest / q.name)
    print(f"worm-train: moved {', '.join(q.name for q in stale)} (results of the earlier model) to {dest}",
          file=sys.stderr)


def _atomic_save(save, path: Path) -> None:
    """SB3 savers write in place; write to a temporary name with the same suffix, then rename."""
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    save(str(tmp))
    os.replace(tmp, path)


def _save(model, out: Path, plan: dict) -> None:
    from worm_pipe.agents.sb3 import OFF_POLICY, normalize_kwargs

    _atomic_save(model.save, out / "model.zip")
    if plan["algo"] in OFF_POLICY:
        _atomic_save(model.save_replay_buffer, out / "replay_buffer.pkl")
    if normalize_kwargs(plan["hyperparams"]) is not None:
        _atomic_save(model.get_vec_normalize_env().save, out / "vecnormalize.pkl")


def _callbacks(args, plan: dict, eval_env, out: Path):
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback

    from worm_pipe.agents.sb3 import OFF_POLICY

    n_envs = plan["n_envs"]
    callbacks = []
    if args.checkpoint_freq > 0:
        callbacks.append(CheckpointCallback(max(1, args.checkpoint_freq // n_envs), str(out / "checkpoints"),
                                            name_prefix=plan["algo"], save_vecnormalize=True,
                                            save_replay_buffer=plan["algo"] in OFF_POLICY))
    if args.eval_freq > 0:
        callbacks.append(EvalCallback(eval_env, n_eval_episodes=1, eval_freq=max(1, args.eval_freq // n_envs),
                                      log_path=str(out / "eval"), best_model_save_path=str(out / "eval"),
                                      deterministic=True, verbose=0))
    return CallbackList(callbacks)


# ----------------------------------------------------------------------------- the command


def _prepare(args) -> tuple[dict, Path, object, object]:
    """Validate everything and build the model; nothing is written yet."""
    from worm_pipe.agents.sb3 import make_model

    out = check_out_folder(args.out, "--out", marker="config.yaml", resume=args.resume,
                           overwrite=args.overwrite, resumable=True)
    if args.resume and not (out / "model.zip").exists():
        raise UsageError(f"--resume: {out / 'model.zip'} does not exist")
    plan = _resume_plan(args, out) if args.resume else _fresh_plan(args)
    _warn_short_horizon(plan)
    venv, eval_env = build_envs(plan["env_opts"], plan["hyperparams"], plan["n_envs"], plan["seed"], out,
                                args.resume)
    if args.resume:
        model = _resumed_model(args, plan, venv, out)
    else:
        model = make_model(plan["algo"], venv, plan["hyperparams"], plan["seed"], tensorboard_log=str(out / "tb"),
                           verbose=max(0, args.verbose - 1))
    return plan, out, model, eval_env


def _warn_short_horizon(plan: dict) -> None:
    """One line where a voltage-mode run discounts the future away: a command reaches the stack over
    many control steps (slew limit; through the command filter a pulse peaks 13 steps later at
    20 kHz), so gamma 0 (the waveform mode's SAC/TD3 setting, one step one whole drive) cannot credit
    an action with the motion it causes."""
    gamma = float(plan["hyperparams"].get("gamma", 0.99))
    if plan["env_opts"].get("action_mode") == "voltage" and gamma < 0.9:
        print(f"worm-train: warning: gamma {gamma:g} in the voltage mode: an action's effect arrives over many "
              "control steps; give --train-config a YAML with gamma: 0.99 (the closed-loop study's)", file=sys.stderr)


def _segments(out: Path, resume: bool) -> list[dict]:
    if not resume or not (out / "train.json").exists():
        return []
    try:
        old = json.loads((out / "train.json").read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError):
        return []
    return list(old.get("segments", [{k: old.get(k) for k in ("timesteps", "train_seconds", "interrupted")}]))


def _write_run_files(plan: dict, out: Path, args) -> list[dict]:
    """The first write of the command: clear (overwrite) or supersede (resume), then config.yaml."""
    import yaml

    from worm_env.measured_run import atomic_write_text

    segments = _segments(out, args.resume)
    if args.overwrite and out.exists():
        clear_folder(out)
    if args.resume:
        _supersede(out, len(segments))
    resolved = {k: plan[k] for k in ("algo", "seed", "timesteps", "n_envs", "env", "hyperparams")}
    atomic_write_text(out / "config.yaml", yaml.safe_dump(resolved, sort_keys=False))
    return segments


def run(args) -> int:
    import torch

    torch.set_num_threads(args.threads)
    plan, out, model, eval_env = _prepare(args)
    segments = _write_run_files(plan, out, args)
    start_steps = int(model.num_timesteps)
    t0, started = time.perf_counter(), datetime.now(UTC).isoformat(timespec="seconds")
    interrupted = False
    try:
        with interruptible():
            model.learn(plan["timesteps"] - start_steps, callback=_callbacks(args, plan, eval_env, out),
                        progress_bar=not (args.no_progress or args.json), reset_num_timesteps=not args.resume,
                        tb_log_name=plan["algo"])
    except KeyboardInterrupt:
        interrupted = True
    finally:  # Ctrl-C or not, leave a usable model, its replay buffer and its normalisation statistics
        _save(model, out, plan)
    segments.append({"started": started, "start_timesteps": start_steps, "timesteps": int(model.num_timesteps),
                     "train_seconds": time.perf_counter() - t0, "interrupted": interrupted})
    summary = {"algo": plan["algo"], "seed": plan["seed"], "timesteps": int(model.num_timesteps),
               "train_seconds": sum(s["train_seconds"] or 0.0 for s in segments), "interrupted": interrupted,
               "segments": segments}
    from worm_env.measured_run import atomic_write_text

    atomic_write_text(out / "train.json", json.dumps(summary, indent=2))
    if args.json:
        print_json(summary)
    else:
        print(f"worm-train: {plan['algo']} {summary['timesteps']} steps in {segments[-1]['train_seconds']:.1f} s"
              f"{' (interrupted)' if interrupted else ''}: {out / 'model.zip'}")
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
