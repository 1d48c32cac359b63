"""`worm-bench`: throughput of the JAX model, its speed-up over SciPy, and the batched VecEnv.

    worm-bench --json          # one JSON object (the README's table comes from it)
    worm-bench --quick --json  # small sizes, for a smoke test

The workload is the sine 0-150 V on the `round` machine, 20 cycles at 400 Hz (frequencies spread
over 300-500 Hz across a batch), 100 samples per cycle, the default integrator step (0.5 us, the
accuracy the fidelity tests check). A batch is split over the host's CPU devices: `worm-bench` asks XLA for one
device per core before JAX starts (`--xla_force_host_platform_device_count`), unless XLA_FLAGS is
already set.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Sequence

FREQ_HZ = 400.0
CYCLES = 20
SAMPLES_PER_CYCLE = 100


def prepare_devices() -> None:
    """One XLA host device per core, unless JAX is loaded or XLA_FLAGS is set (call before JAX starts)."""
    if "jax" not in sys.modules and "XLA_FLAGS" not in os.environ:
        os.environ["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={os.cpu_count() or 1}"


def _batched_runner(batch: int, dtype, cycles: int):
    """A jitted function running `batch` machines; split over devices with pmap when it divides."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from worm_env.config import load_machine
    from worm_env.physics import initial_state, rollout
    from worm_env.simulate import DEFAULT_MAX_DT, substeps_for
    from worm_env.waveforms import sample_table, shape_table

    cfg = load_machine("seed")
    p = cfg.to_params(dtype)
    table = jnp.asarray(shape_table("sine", 0.0, 150.0), dtype)
    dt_sample = 1.0 / (FREQ_HZ * SAMPLES_PER_CYCLE)
    n_sub = substeps_for(dt_sample, DEFAULT_MAX_DT)
    n = cycles * SAMPLES_PER_CYCLE

    def one(freq):
        v = sample_table(table, freq, dt_sample, n)
        s, _ = rollout(p, initial_state(p, v[0]), v, dt_sample, n_sub=n_sub, record=False, centred=False)  # the env's
        return s.pos - s.pos_c

    freqs = np.linspace(0.75, 1.25, batch) * FREQ_HZ
    ndev = jax.local_device_count()
    if batch >= ndev > 1 and batch % ndev == 0:
        fn = jax.pmap(jax.vmap(one))
        args = jnp.asarray(freqs.reshape(ndev, batch // ndev), dtype)
    else:
        ndev = 1
        fn = jax.jit(jax.vmap(one))
        args = jnp.asarray(freqs, dtype)
    def check(out) -> float:
        """Largest relative difference of the batched end positions from unbatched runs (first, last)."""
        out = np.asarray(out).reshape(batch, 2)
        worst = 0.0
        for i in (0, batch - 1):
            single = np.asarray(jax.jit(one)(jnp.asarray(freqs[i], dtype)))
            worst = max(worst, float(np.max(np.abs(out[i] - single)) / np.max(np.abs(single))))
        return worst

    return fn, args, batch * n * n_sub, ndev, check


def measure_throughput(batch: int, dtype, cycles: int = CYCLES, repeats: int = 3) -> dict:
    """Compile time and best-of-`repeats` sub-steps per second for one batch size and dtype."""
    import jax

    from worm_env.precision import scope

    with scope(dtype):
        return _measure(jax, batch, dtype, cycles, repeats)


def _measure(jax, batch: int, dtype, cycles: int, repeats: int) -> dict:

    fn, args, substeps, ndev, check = _batched_runner(batch, dtype, cycles)
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(args))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(args))
        best = min(best, time.perf_counter() - t0)
    return {
        "batch": batch,
        "dtype": str(jax.numpy.dtype(dtype)),
        "devices": ndev,
        "substeps_per_s": substeps / best,
        "run_s": best,
        "compile_s": max(first - best, 0.0),
        "trajectory_s": best / batch,
        "max_rel_diff_vs_unbatched": check(out),
    }


def measure_scipy(cycles: int = CYCLES) -> dict:
    """Time SciPy LSODA on the regularised model for one trajectory and check it against JAX.

    Same trajectory (the 400 Hz sine), same accuracy: the LSODA tolerances and eps are those at which
    the reference agrees with the stick integrator to 1 % of the path (tests/worm_env/test_fidelity.py).
    """
    import jax.numpy as jnp
    import numpy as np

    from worm_env.config import load_machine
    from worm_env.simulate import simulate_waveform
    from worm_env.waveforms import sample_table, shape_table
    from worm_pipe.sysid.oracle import simulate_lsoda_regularised

    cfg = load_machine("seed")
    table = shape_table("sine", 0.0, 150.0)
    dt_sample = 1.0 / (FREQ_HZ * SAMPLES_PER_CYCLE)
    cmd = np.asarray(sample_table(jnp.asarray(table), FREQ_HZ, dt_sample, cycles * SAMPLES_PER_CYCLE))
    t0 = time.perf_counter()
    ref = simulate_lsoda_regularised(cfg.flat, cmd, dt_sample, **LSODA_SETTINGS)
    scipy_s = time.perf_counter() - t0
    run = simulate_waveform(cfg, table, FREQ_HZ, cycles, samples_per_cycle=SAMPLES_PER_CYCLE)
    ref_x = np.asarray(ref.x)
    path_jax = run.x[-1].mean()
    path_ref = ref_x[-1].mean()
    return {"scipy_s": scipy_s, "path_rel_diff": float(abs(path_ref - path_jax) / abs(path_jax))}


# eps 1e-5 with rtol 1e-6: LSODA's path is within 0.06 % of the stick integrator's at 400 Hz, the
# same order as the JAX model's own distance from the event-driven reference (0.02 %).
LSODA_SETTINGS: dict = {"eps": (1e-5, 1e-5), "rtol": 1e-6, "atol": 1e-12}


def measure_vec_env_safe(n_envs: int = 64) -> dict:
    try:
        from worm_pipe.benchmarks.vec_env import measure_vec_env
    except ImportError as exc:  # the environment is optional for the model benchmark
        return {"error": f"vec env benchmark unavailable: {exc}"}
    return measure_vec_env(n_envs=n_envs)


def run(quick: bool = False, vec_env: bool = True, scipy: bool = True) -> dict:
    import jax.numpy as jnp
    from tqdm import tqdm

    from worm_env.simulate import DEFAULT_MAX_DT

    cycles = 4 if quick else CYCLES
    batches = (1, 8) if quick else (1, 64, 1024)
    cells = [(b, d) for d in (jnp.float32, jnp.float64) for b in batches]
    table = [measure_throughput(b, d, cycles) for b, d in tqdm(cells, desc="worm-bench", file=sys.stderr)]
    f32 = [r for r in table if r["dtype"] == "float32"]
    best = max(f32, key=lambda r: r["substeps_per_s"])
    single = next(r for r in f32 if r["batch"] == 1)
    big = next(r for r in f32 if r["batch"] == max(batches))
    out = {
        "batched_substeps_per_s": best["substeps_per_s"],
        "best_batch": best["batch"],
        "single_substeps_per_s": single["substeps_per_s"],
        "compile_s": big["compile_s"],
        "workload": {"machine": "seed", "waveform": "sine", "frequency_hz": FREQ_HZ, "cycles": cycles,
                     "samples_per_cycle": SAMPLES_PER_CYCLE, "max_dt_s": DEFAULT_MAX_DT},
        "table": table,
    }
    if scipy:
        sp = measure_scipy(cycles)
        f64_single = next(r for r in table if r["dtype"] == "float64" and r["batch"] == 1)
        f64_best = max((r for r in table if r["dtype"] == "float64"), key=lambda r: r["substeps_per_s"])
        out["scipy"] = {**sp, "method": "LSODA", **{k: list(v) if isinstance(v, tuple) else v
                                                    for k, v in LSODA_SETTINGS.items()}}
        # per trajectory, float64 against float64 (same accuracy): best batch, and one at a time
        out["speedup_vs_scipy"] = sp["scipy_s"] / f64_best["trajectory_s"]
        out["speedup_vs_scipy_single"] = sp["scipy_s"] / f64_single["trajectory_s"]
    if vec_env:
        out.update(measure_vec_env_safe(8 if quick else 64))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    prepare_devices()  # before anything imports JAX (worm_env does)
    from worm_env.cli_common import Parser, add_common_flags, cli_main

    parser = Parser(prog="worm-bench", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke test, not a measurement)")
    parser.add_argument("--no-vec-env", action="store_true", help="skip the VecEnv comparison")
    parser.add_argument("--no-scipy", action="store_true", help="skip the SciPy comparison")
    add_common_flags(parser, progress=False)
    return cli_main("worm-bench", parser, _run, argv, compile_cache=False)  # it times compiles cold


def _run(args) -> int:
    result = run(quick=args.quick, vec_env=not args.no_vec_env, scipy=not args.no_scipy)
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{'batch':>6} {'dtype':>8} {'devices':>7} {'substeps/s':>12} {'compile s':>9}")
    for r in result["table"]:
        print(f"{r['batch']:>6} {r['dtype']:>8} {r['devices']:>7} {r['substeps_per_s']:>12.3g} {r['compile_s']:>9.2f}")
    for key in ("batched_substeps_per_s", "single_substeps_per_s", "speedup_vs_scipy", "vec_env_steps_per_s"):
        if key in result:
            print(f"{key}: {result[key]:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
