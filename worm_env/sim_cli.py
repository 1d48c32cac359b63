"""`worm-sim`: simulate the machine under a drive waveform (DESIGN section 5).

    worm-sim --machine round --waveform sine --freq 400 --cycles 20 --json
    worm-sim --waveform my_drive.csv --freq 800 --trace out/run.csv --plot out/run.png
    worm-sim paper --out out/paper      # the seed's Figures 6-9

Bad input (unknown preset, invalid config, unreadable waveform, non-positive frequency) prints one
line and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from worm_env.config import ConfigError, MachineConfig, load_machine, to_dict
from worm_env.errors import InputError
from worm_env.measured_run import write_run
from worm_env.simulate import DEFAULT_MAX_DT, DEFAULT_SAMPLES_PER_CYCLE, Run, simulate_waveform
from worm_env.waveforms import SHAPES, WaveformError, load_waveform_csv, shape_table


class UsageError(InputError):
    """Bad command-line input: reported as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="worm-sim",
        description="Simulate the bristled in-pipe machine under a periodic drive. "
        "Run `worm-sim paper --help` for the seed-figure reproduction.",
    )
    p.add_argument("--machine", default="round", help="preset name (round, rectangular, double_round, "
                   "linear_motor) or a machine YAML file (default: round)")
    p.add_argument("--waveform", default="sine",
                   help=f"{', '.join(SHAPES)} or a waveform CSV (t,voltage; one period) (default: sine)")
    p.add_argument("--freq", type=float, default=None,
                   help="drive frequency in Hz (default: 1000; for a CSV waveform: 1 / its period)")
    p.add_argument("--cycles", type=int, default=20, help="drive periods to simulate (> 2; default 20)")
    p.add_argument("--duty", type=float, default=None, help="shape parameter of sawtooth/trapezoid/square")
    p.add_argument("--samples-per-cycle", type=int, default=DEFAULT_SAMPLES_PER_CYCLE,
                   help=f"output samples per period (default {DEFAULT_SAMPLES_PER_CYCLE})")
    p.add_argument("--max-dt", type=float, default=DEFAULT_MAX_DT,
                   help=f"largest integrator step in s (default {DEFAULT_MAX_DT:g})")
    p.add_argument("--integrator", choices=("stick", "regularised"), default="stick",
                   help="set-valued stick/slip (default) or the seed's regularised friction")
    p.add_argument("--eps", type=float, nargs=2, default=(1e-5, 1e-5), metavar=("EPS1", "EPS2"),
                   help="regularisation interval (-eps1, eps2) in m/s (regularised integrator only)")
    p.add_argument("--float32", action="store_true", help="integrate in float32 (default float64)")
    p.add_argument("--json", action="store_true", help="print one JSON object with the summary")
    p.add_argument("--trace", type=Path, help="write the run as a measured-run pair FILE.csv + FILE.json")
    p.add_argument("--plot", type=Path, help="write a PNG of paths, velocities and voltage")
    return p


def _drive(args, cfg: MachineConfig) -> tuple[np.ndarray, float, str]:
    v_min, v_max = cfg.flat["actuator.v_min"], cfg.flat["actuator.v_max"]
    if args.waveform in SHAPES:
        table = shape_table(args.waveform, v_min, v_max, duty=args.duty)
        freq = 1000.0 if args.freq is None else args.freq
        label = args.waveform
    else:
        path = Path(args.waveform)
        if not path.suffix == ".csv":
            raise UsageError(f"--waveform: {args.waveform!r} is neither a shape {SHAPES} nor a .csv file")
        table, period = load_waveform_csv(path)  # rows are uniform in t, so they are the table
        freq = 1.0 / period if args.freq is None else args.freq
        label = str(path)
    if not np.isfinite(freq) or freq <= 0:
        raise UsageError(f"--freq must be a positive number of Hz, got {freq}")
    return table, freq, label


def write_trace(path: Path, run: Run, cfg: MachineConfig, notes: str) -> None:
    """Write a run in the measured-run format (DESIGN section 3): `<stem>.csv` + `<stem>.json`."""
    columns = {"t": run.t, "voltage": run.volt, "x1": run.x[:, 0], "x2": run.x[:, 1],
               "v1": run.v[:, 0], "v2": run.v[:, 1], "command": run.command}
    machine = {k: v for k, v in to_dict(cfg).items() if k not in ("name", "notes")}
    meta = {"machine": machine, "known": [], "sensor": {"noise_std_m": 0.0}, "notes": notes}
    write_run(path, columns, meta)


def plot_run(path: Path, run: Run, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    ms = run.t * 1e3
    ax[0].plot(ms, run.x[:, 0] * 1e6, label="x1 (front)")
    ax[0].plot(ms, run.x[:, 1] * 1e6, label="x2 (rear)")
    ax[0].set_ylabel("path [um]")
    ax[0].legend(loc="upper left")
    ax[1].plot(ms, run.v[:, 0] * 1e3, label="v1")
    ax[1].plot(ms, run.v[:, 1] * 1e3, label="v2")
    ax[1].set_ylabel("velocity [mm/s]")
    ax[1].legend(loc="upper left")
    ax[2].plot(ms, run.command, label="command", alpha=0.6)
    ax[2].plot(ms, run.volt, label="at the stack")
    ax[2].set_ylabel("voltage [V]")
    ax[2].set_xlabel("time [ms]")
    ax[2].legend(loc="upper left")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_sim(args) -> int:
    import jax.numpy as jnp

    if args.cycles < 3:
        raise UsageError(f"--cycles must be at least 3 (metrics skip the first two), got {args.cycles}")
    if args.samples_per_cycle < 16:
        raise UsageError(f"--samples-per-cycle must be at least 16, got {args.samples_per_cycle}")
    if not args.max_dt > 0:
        raise UsageError(f"--max-dt must be positive, got {args.max_dt}")
    start = time.perf_counter()
    cfg = load_machine(args.machine)
    table, freq, label = _drive(args, cfg)
    run = simulate_waveform(
        cfg, table, freq, args.cycles, samples_per_cycle=args.samples_per_cycle, max_dt=args.max_dt,
        integrator=args.integrator, eps=tuple(args.eps), dtype=jnp.float32 if args.float32 else jnp.float64,
    )
    summary = {
        "machine": cfg.name,
        "waveform": label,
        "frequency_hz": freq,
        "cycles": args.cycles,
        "integrator": args.integrator,
        "dtype": "float32" if args.float32 else "float64",
        **run.metrics,
        "wall_s": round(time.perf_counter() - start, 3),
    }
    if args.trace:
        notes = f"simulated by worm-sim: {label} at {freq:g} Hz, {args.cycles} cycles"
        write_trace(args.trace, run, cfg, notes)
        summary["trace"] = str(args.trace.with_suffix(".csv"))
    if args.plot:
        plot_run(args.plot, run, f"{cfg.name}: {label} at {freq:g} Hz")
        summary["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{cfg.name}, {label} at {freq:g} Hz: speed {run.metrics['speed_m_s'] * 1e3:.3f} mm/s, "
              f"advance {run.metrics['advance_per_cycle_m'] * 1e6:.3f} um/cycle, "
              f"regress {run.metrics['regress_per_cycle_m'] * 1e6:.3f} um/cycle")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "paper":
            from worm_env.paper import main as paper_main

            return paper_main(argv[1:])
        return run_sim(build_parser().parse_args(argv))
    except (UsageError, ConfigError, WaveformError) as exc:
        print(f"worm-sim: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
