"""Wall time of ``worm-sysid identify`` on a lab twin, as a user runs it (issue 7's speed target).

    python -m worm_pipe.benchmarks.identify_speed --json          # 6 runs x 6000 samples, effect none, seed 0
    python -m worm_pipe.benchmarks.identify_speed --runs 3 --samples 2000 --effect viscous_friction
    python -m worm_pipe.benchmarks.identify_speed --warm --json   # and again on the compiles of the first

The twin is made once by ``worm-sysid synth`` into ``--data`` (kept: a second call times identify
alone on the same data), then ``worm-sysid identify`` runs as a fresh process (start-up and JAX
compiles included) with an empty compilation cache of its own: the first identify of data of that
shape on a machine (`worm_env.compile_cache`). ``--warm`` runs it a second time on that cache, as
every later identify of such data runs, and reports both. Reports wall and CPU seconds of identify,
the machine's load average before and after (on a shared machine the wall time moves with the other
jobs), the report's stage times and what it named.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "worm_pipe.sysid.cli", *args]


def run(data: Path, runs: int, samples: int, effect: str, seed: int, warm: bool = False) -> dict:
    """Synthesize (unless ``data`` holds a twin already) and time one identify on an empty compilation
    cache; with ``warm``, a second one on the cache the first filled (under ``"warm"``). The cache and
    identify's outputs live in temporary folders removed on return (94 of them had piled up in /tmp)."""
    if not (data / "true_machine.yaml").exists():
        subprocess.run(_cli("synth", "--effect", effect, "--out", str(data), "--runs", str(runs), "--samples",
                            str(samples), "--seed", str(seed), "--no-progress"), check=True, capture_output=True)
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    with tempfile.TemporaryDirectory(prefix="identify_bench_cache_") as cache:
        env["WORM_PIPE_COMPILE_CACHE"] = cache
        res = _timed_identify(data, env)
        if warm:
            res["warm"] = _timed_identify(data, env)
    return res


def _timed_identify(data: Path, env: dict) -> dict:
    with tempfile.TemporaryDirectory(prefix="identify_bench_") as tmp:
        out = Path(tmp) / "id"
        load0 = os.getloadavg()
        cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        cmd = _cli("identify", str(data), "--out", str(out), "--no-progress")
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
        cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise SystemExit(f"identify bench: identify failed: {proc.stderr.strip().splitlines()[-1:]}")
        rep = json.loads((out / "report.json").read_text())
    return {
        "data": str(data), "identify_wall_s": round(wall, 1),
        "identify_cpu_s": round((cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime), 1),
        "load_before": [round(x, 2) for x in load0], "load_after": [round(x, 2) for x in os.getloadavg()],
        "cpus": os.cpu_count(), "timing_s": rep["timing_s"], "evaluations": rep["evaluations"],
        "effect": rep["effect"], "error_before_m": rep["error_before"]["rmse_m"],
        "error_after_m": rep["error_after"]["rmse_m"], "noise_floor_m": rep["noise_floor_m"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m worm_pipe.benchmarks.identify_speed",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=None,
                    help="twin folder (made if missing, and kept; default: a temporary one, removed after)")
    ap.add_argument("--runs", type=int, default=6, help="runs (default 6)")
    ap.add_argument("--samples", type=int, default=6000, help="samples per run (default 6000)")
    ap.add_argument("--effect", default="none", help="the twin's effect (default none)")
    ap.add_argument("--seed", type=int, default=0, help="twin seed (default 0)")
    ap.add_argument("--warm", action="store_true",
                    help="time identify a second time, on the compiles the first one cached")
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = ap.parse_args(argv)
    if args.runs < 2 or args.samples < 200:
        ap.error("need --runs >= 2 and --samples >= 200 (identify's minimum)")
    if args.data is not None and not (args.data / "true_machine.yaml").is_file():
        from worm_env.cli_common import check_folder_creatable
        from worm_env.errors import InputError

        if args.data.exists() and (not args.data.is_dir() or any(args.data.iterdir())):
            ap.error(f"--data: {args.data} is neither a worm-sysid synth twin (no true_machine.yaml) nor a new folder")
        try:
            check_folder_creatable(args.data, "--data")
        except InputError as exc:
            ap.error(str(exc))
    with tempfile.TemporaryDirectory(prefix="identify_twin_") as tmp:  # the twin, unless --data keeps it
        data = args.data or Path(tmp) / "twin"
        res = run(data, args.runs, args.samples, args.effect, args.seed, warm=args.warm)
    if args.json:
        print(json.dumps(res))
        return 0
    for label, r in (("cold cache", res), ("warm cache", res.get("warm"))):
        if r is not None:
            print(f"identify {args.runs} x {args.samples}, {label}: {r['identify_wall_s']} s wall, "
                  f"{r['identify_cpu_s']} s CPU (load {r['load_before'][0]} -> {r['load_after'][0]} on {r['cpus']} "
                  f"CPUs); named {r['effect']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
