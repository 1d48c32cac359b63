"""The same sweep on local Ray with 1 and with 2 workers (CPUs), one after the other: the speed-up.

    python -m worm_pipe.benchmarks.sweep_scaling --json          # configs/sweep/scaling_16.yaml, 1 and 2 workers

Each run is a fresh `worm-sweep` process (Ray start-up included, as a user sees it). The load
average before and after is reported: on a shared machine the ratio moves with the other jobs.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPEC = Path(__file__).resolve().parent.parent / "configs" / "sweep" / "scaling_16.yaml"


def run_once(spec: Path, out: Path, workers: int) -> dict:
    """Wall time of one sweep with `workers` CPUs for local Ray, and its mean trial seconds."""
    cmd = [sys.executable, "-m", "worm_pipe.sweep.cli", str(spec), "--out", str(out), "--num-cpus", str(workers),
           "--no-progress"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"sweep_scaling: worm-sweep failed: {proc.stderr.strip().splitlines()[-1:]}")
    with (out / "results.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    ok = [r for r in rows if r["status"] == "ok"]
    return {"wall_s": round(wall, 1), "trials": len(rows), "ok": len(ok),
            "mean_trial_s": round(sum(float(r["seconds"]) for r in ok) / max(1, len(ok)), 2)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="sweep_scaling", description=__doc__.split("\n")[0])
    ap.add_argument("--spec", default=str(SPEC), help="the SPEC to run (default: the 16-trial scaling sweep)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="CPU counts of local Ray to compare")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    result = {"spec": args.spec, "cpu_count": os.cpu_count(), "loadavg_before": os.getloadavg()[0], "runs": {}}
    with tempfile.TemporaryDirectory(prefix="sweep_scaling_") as tmp:
        for n in args.workers:
            result["runs"][str(n)] = run_once(Path(args.spec), Path(tmp) / f"w{n}", n)
    result["loadavg_after"] = os.getloadavg()[0]
    first, last = (result["runs"][str(n)]["wall_s"] for n in (args.workers[0], args.workers[-1]))
    result["speedup"] = round(first / last, 2)
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
