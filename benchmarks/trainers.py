"""Wall-clock to the same reward: SB3 PPO (the `worm-train` path) against the JAX PPO of `worm_pipe.agents.ppo_jax`.

    python -m worm_pipe.benchmarks.trainers --timesteps 100000 --json

Both train on the same env options (`configs/env/default.yaml` unless `--env-config`), SB3 with
`configs/train/ppo.yaml` (16 envs x 64 steps, as `worm-train` runs it), the JAX trainer with
`configs/train/ppo_jax.yaml` (1024 envs x 1 step: the same 1024 transitions per update, a larger
step size falling linearly to 0 over the run, rl_zoo3's `lin_`; its envs split over one XLA device
per core, set up before JAX starts as `worm-bench` does). Both log the mean env reward per step of
their training rollouts (stochastic policy); the target is the lower of the two final rewards (mean of the last three
logs), and each trainer's time is when its running mean of three logs first reaches it, compile
and set-up included. Timing is never asserted by a test; the README quotes this command's output.

    python -m worm_pipe.benchmarks.trainers --timesteps 100000 --warm --json

``--warm``: the JAX trainer runs in two fresh processes on one persistent compilation cache of their
own (`worm_env.compile_cache`, empty at first): the first run compiles and fills it, the second loads
what it can, as every later run of the same shapes does for a user (worm-design's learner, the
trials of a sweep). Both are reported (``jax`` the cold run, ``jax_warm`` the second); the target is
set by the cold run and SB3, as without ``--warm``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence


def time_to_reward(history: Sequence[tuple[int, float, float]], target: float, window: int = 3):
    """(timesteps, seconds) when the running mean of `window` logged rewards first reaches `target`."""
    for i in range(len(history)):
        recent = [h[2] for h in history[max(0, i - window + 1): i + 1]]
        if sum(recent) / len(recent) >= target:
            return history[i][0], history[i][1]
    return None, None


def final_reward(history: Sequence[tuple[int, float, float]], window: int = 3) -> float:
    tail = [h[2] for h in history[-window:]]
    return sum(tail) / len(tail)


def run_sb3(env_opts: dict, timesteps: int, seed: int) -> list[tuple[int, float, float]]:
    """SB3 PPO on JaxVecEnv + VecMonitor + VecNormalize, as worm-train builds it; history per rollout."""
    import numpy as np
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from worm_env.vec_env import JaxVecEnv
    from worm_pipe.agents.sb3 import load_hyperparams, make_model

    torch.set_num_threads(1)  # worm-train's default
    hp = load_hyperparams("ppo")
    t0 = time.perf_counter()
    venv = VecMonitor(JaxVecEnv(hp["n_envs"], **env_opts))
    venv.seed(seed)
    if hp.get("normalize"):
        venv = VecNormalize(venv, gamma=hp.get("gamma", 0.99))
    model = make_model("ppo", venv, hp, seed)
    history: list[tuple[int, float, float]] = []

    class Log(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            eps = list(self.model.ep_info_buffer)[-hp["n_envs"]:]
            if eps:
                per_step = float(np.mean([e["r"] / e["l"] for e in eps]))
                history.append((self.num_timesteps, time.perf_counter() - t0, per_step))

    model.learn(timesteps, callback=Log())
    return history


def run_jax(env_opts: dict, timesteps: int, seed: int) -> list[tuple[int, float, float]]:
    from worm_pipe.agents.ppo_jax import load_config, train

    return train(env_opts, load_config(), total_timesteps=timesteps, seed=seed, chunk_updates=1).history


def _jax_in_child(env_opts: dict, timesteps: int, seed: int, cache: str) -> list[tuple[int, float, float]]:
    """`run_jax` in a fresh (spawned) process on the compilation cache in `cache`."""
    os.environ["WORM_PIPE_COMPILE_CACHE"] = cache
    os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    from worm_env.compile_cache import enable
    from worm_pipe.benchmarks.bench import prepare_devices

    prepare_devices()
    enable()
    return run_jax(env_opts, timesteps, seed)


def run_jax_cold_warm(env_opts: dict, timesteps: int, seed: int, cache: str | None = None) -> tuple[list, list]:
    """The JAX trainer twice, each in a new process, on one compilation cache that starts empty
    (`cache`, an empty folder; default a temporary one)."""
    import multiprocessing
    import tempfile

    ctx = multiprocessing.get_context("spawn")  # a new interpreter: nothing compiled in memory
    with tempfile.TemporaryDirectory(prefix="trainers_cache_") as tmp:
        runs = []
        for _ in range(2):
            with ctx.Pool(1) as pool:
                runs.append(pool.apply(_jax_in_child, (env_opts, timesteps, seed, cache or tmp)))
    return runs[0], runs[1]


def compare(env_opts: dict, timesteps: int, seed: int = 0, warm: bool = False) -> dict:
    """Both trainers for `timesteps` env steps; the wall-clock each needs to the common target reward.
    `warm`: the JAX trainer also on a filled compilation cache (`run_jax_cold_warm`)."""
    hists = {}
    if warm:
        hists["jax"], hists["jax_warm"] = run_jax_cold_warm(env_opts, timesteps, seed)
    else:
        hists["jax"] = run_jax(env_opts, timesteps, seed)
    hists["sb3"] = sb3_hist = run_sb3(env_opts, timesteps, seed)
    target = min(final_reward(sb3_hist), final_reward(hists["jax"]))
    out = {"timesteps": timesteps, "env": env_opts, "target_reward_per_step_um": target}
    for name, hist in hists.items():
        steps, secs = time_to_reward(hist, target)
        out[name] = {"total_s": hist[-1][1], "final_reward_per_step_um": final_reward(hist),
                     "first_reward_per_step_um": hist[0][2], "to_target_s": secs, "to_target_timesteps": steps,
                     "steps_per_s": hist[-1][0] / hist[-1][1]}
    for name, key in (("jax", "speedup_to_target"), ("jax_warm", "speedup_to_target_warm")):
        if name in out and out["sb3"]["to_target_s"] and out[name]["to_target_s"]:
            out[key] = out["sb3"]["to_target_s"] / out[name]["to_target_s"]
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m worm_pipe.benchmarks.trainers", description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=100_000, help="env steps per trainer (default 100000)")
    ap.add_argument("--env-config", default="default", help="env config name or YAML path (default: default)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--warm", action="store_true",
                    help="also time the JAX trainer on a filled compilation cache (two fresh processes)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    from worm_pipe.benchmarks.bench import prepare_devices

    prepare_devices()  # before JAX starts (the spawned JAX runs inherit it)
    from worm_env.core import load_env_config
    from worm_env.errors import InputError

    try:
        env_opts = load_env_config(args.env_config)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.timesteps < 2048:
        print("error: --timesteps must be at least 2048", file=sys.stderr)
        return 2
    res = compare(env_opts, args.timesteps, args.seed, warm=args.warm)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for name in [n for n in ("sb3", "jax", "jax_warm") if n in res]:
            r = res[name]
            print(f"{name}: {r['steps_per_s']:.0f} steps/s, target {res['target_reward_per_step_um']:.1f} um/step "
                  f"after {r['to_target_s']} s")
        print(f"speed-up to the target: {res.get('speedup_to_target')}"
              + (f" (warm cache: {res.get('speedup_to_target_warm')})" if args.warm else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
