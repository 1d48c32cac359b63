"""Steps per second of the JAX-batched VecEnv against SB3's DummyVecEnv (same env, same N)."""

from __future__ import annotations

import time

import numpy as np


def _rate(venv, n_envs: int, seconds: float) -> float:
    rng = np.random.default_rng(0)
    venv.reset()
    acts = rng.uniform(-1, 1, (n_envs,) + venv.action_space.shape).astype(np.float32)
    venv.step(acts)  # compile
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        venv.step(acts)
        steps += n_envs
    return steps / (time.perf_counter() - t0)


def measure_vec_env(n_envs: int = 64, seconds: float = 3.0, **env_kwargs) -> dict:
    """`vec_env_steps_per_s` of JaxVecEnv and DummyVecEnv at `n_envs` (env steps, all envs counted)."""
    from worm_env.vec_env import JaxVecEnv, make_dummy_vec_env

    jax_rate = _rate(JaxVecEnv(n_envs, **env_kwargs), n_envs, seconds)
    dummy_rate = _rate(make_dummy_vec_env(n_envs, **env_kwargs), n_envs, seconds)
    return {
        "n_envs": n_envs,
        "env_kwargs": env_kwargs,
        "vec_env_steps_per_s": {"jax": jax_rate, "dummy": dummy_rate},
        "vec_env_speedup": jax_rate / dummy_rate,
    }


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m worm_pipe.benchmarks.vec_env",
                                 description="env steps per second of JaxVecEnv against SB3's DummyVecEnv "
                                             "(worm-bench's vec_env_steps_per_s); one JSON object on stdout")
    ap.add_argument("--n-envs", type=int, default=64, help="envs in each vector env (default 64)")
    ap.add_argument("--seconds", type=float, default=3.0, help="seconds of stepping each (default 3)")
    args = ap.parse_args(argv)
    print(json.dumps(measure_vec_env(args.n_envs, args.seconds), indent=2))
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
