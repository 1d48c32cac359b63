"""`worm-sim`: simulate the machine under a drive waveform (docs/formats.md, command outputs).

    worm-sim --machine round --waveform sine --freq 400 --cycles 20 --json
    worm-sim --waveform my_drive.csv --freq 800 --trace out/run.csv --plot out/run.png
    worm-sim paper --out out/paper      # the seed's Figures 6-9

Arguments are parsed and checked before JAX is imported; the run's cost (samples x sub-steps) is
estimated before it starts and refused above --max-substeps. Bad input prints one line and exits 2;
Ctrl-C stops a long run between chunks (exit 130).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from worm_env.cli_common import (
    Parser,
    add_common_flags,
    check_output_file,
    cli_main,
    machine_spec,
    path_arg,
    positive,
    print_json,
    save_figure,
    seed_value,
)
from worm_env.errors import InputError

SHAPES = ("sine", "sawtooth", "trapezoid", "square")  # = worm_env.waveforms.SHAPES (tested), without JAX
DEFAULT_FREQ_HZ = 500.0  # Hz: inside the default machine's trusted band (tested; worm_env.trusted); was 1000
DEFAULT_MAX_DT = 5e-7  # = worm_env.simulate.DEFAULT_MAX_DT (tested)
DEFAULT_SAMPLES_PER_CYCLE = 200
MAX_SUBSTEPS = 200_000_000  # ~20 s at 1.1e7 sub-steps/s (float64, one trajectory, idle machine)
MAX_SAMPLES = 10_000_000  # the trace holds ~100 bytes per sample: 1 GB
TRACE_FLOOR_M = 1e-12  # noise_std_m of an exact (noise-free) trace: below any real sensor, inside the reader's range
USAGE = """worm-sim [-h] [--machine M] [--waveform W] [--freq HZ] [--cycles N] [options]
       worm-sim paper [-h] [--out DIR] [-v] [--json] [--overwrite]"""


class UsageError(InputError):
    """Bad command-line input: reported as one line, exit status 2."""


def build_parser() -> Parser:
    p = Parser(
        prog="worm-sim", usage=USAGE,
        description="Simulate the bristled in-pipe machine under a periodic drive. "
        "`worm-sim paper --out DIR` reproduces the seed's Figures 6-9 (see `worm-sim paper --help`).",
    )
    p.add_argument("--machine", type=machine_spec, default="seed",
                   help="preset name (seed: the seed's rigid machine; round, rectangular, double_round: "
                   "derived from a bristle geometry; seed_rectangular, linear_motor) "
                   "or a machine YAML file (default: seed)")
    p.add_argument("--waveform", default="sine",
                   help=f"{', '.join(SHAPES)} or a waveform CSV (t,voltage; one period) (default: sine)")
    p.add_argument("--freq", type=positive(float), default=None,
                   help=f"drive frequency in Hz (default: {DEFAULT_FREQ_HZ:g}, inside the seed machine's trusted band; "
                   "a run outside its machine's band says so; for a CSV waveform: 1 / its period)")
    p.add_argument("--cycles", type=positive(int), default=20, help="drive periods to simulate (>= 3; default 20)")
    p.add_argument("--duty", type=float, default=None, help="shape parameter of sawtooth/trapezoid/square")
    p.add_argument("--samples-per-cycle", type=positive(int), default=DEFAULT_SAMPLES_PER_CYCLE,
                   help=f"output samples per period (>= 16; default {DEFAULT_SAMPLES_PER_CYCLE})")
    p.add_argument("--max-dt", type=positive(float), default=DEFAULT_MAX_DT,
                   help=f"largest integrator step in s (default {DEFAULT_MAX_DT:g})")
    p.add_argument("--integrator", choices=("stick", "regularised"), default="stick",
                   help="set-valued stick/slip (default) or the seed's regularised friction")
    p.add_argument("--eps", type=positive(float), nargs=2, default=None, metavar=("EPS1", "EPS2"),
                   help="regularisation interval (-eps1, eps2) in m/s (regularised integrator only; "
                   "default 1e-5 1e-5)")
    p.add_argument("--float32", action="store_true", help="integrate in float32 (default float64)")
    p.add_argument("--trace", type=_trace_path, help="write the run as a measured-run pair FILE.csv + FILE.json")
    p.add_argument("--noise", type=positive(float, allow_zero=True), default=0.0,
                   help="Gaussian position noise (m) added to the trace's x1, x2 (default 0: exact; the "
                   f"trace then declares noise_std_m = {TRACE_FLOOR_M:g}, the file's floor)")
    p.add_argument("--seed", type=seed_value, default=0, help="seed of the trace noise (default 0)")
    p.add_argument("--plot", type=Path, help="write a PNG of paths, velocities and voltage")
    p.add_argument("--max-substeps", type=positive(float), default=MAX_SUBSTEPS,
                   help=f"refuse a run above this many integrator sub-steps (default {MAX_SUBSTEPS:.0e}, "
                   "about 20 s); raise it to run longer")
    add_common_flags(p, overwrite=True)
    return p


MAX_DT_LIMIT = 1e-4  # s: `worm_env.core.LIMITS["max_dt"]`, without importing JAX for a check
TRACE_IS_FOLDER = "is a folder; give FILE or FILE.csv (FILE.csv + FILE.json are written)"


def _trace_path(text: str) -> Path:
    """--trace names a file stem; a trailing slash (a folder meant) is refused before Path drops it."""
    if text.endswith(("/", "\\")):
        raise argparse.ArgumentTypeError(f"{text} {TRACE_IS_FOLDER}")
    return path_arg(text)


def check_args(args) -> None:
    """Every check that needs no file and no JAX."""
    if args.cycles < 3:
        raise UsageError(f"--cycles must be at least 3 (metrics skip the first two), got {args.cycles}")
    if args.samples_per_cycle < 16:
        raise UsageError(f"--samples-per-cycle must be at least 16, got {args.samples_per_cycle}")
    if args.eps is not None and args.integrator != "regularised":
        raise UsageError("--eps applies to --integrator regularised only; the stick integrator has no eps")
    if args.noise > 1e-3:
        raise UsageError(f"--noise is in metres; {args.noise:g} m is larger than the machine (wrong units?)")
    if args.max_dt > MAX_DT_LIMIT:  # the env's limit: a coarser step was silently capped at the sample step
        raise UsageError(f"--max-dt {args.max_dt:g} s is above {MAX_DT_LIMIT:g} s, the env's largest integrator "
                         "step (the stick-slip events need a step far below a drive's period)")
    if args.trace is None and (args.noise != 0.0 or args.seed != 0):
        raise UsageError("--noise and --seed set the noise of the --trace file; without --trace they would be "
                         "ignored")
    if args.duty is not None and args.waveform == "sine":
        raise UsageError("--duty shapes sawtooth, trapezoid and square; a sine has none")
    if args.trace is not None:
        stem = Path(args.trace)
        if stem.is_dir():
            raise UsageError(f"--trace: {args.trace} {TRACE_IS_FOLDER}")
        if stem.suffix not in ("", ".csv"):
            raise UsageError(f"--trace: {stem} would be written as {stem.with_suffix('.csv').name} + "
                             f"{stem.with_suffix('.json').name}; give FILE or FILE.csv")
        for suffix in (".csv", ".json"):
            check_output_file(stem.with_suffix(suffix), "--trace", args.overwrite)
        trace_files = {stem.with_suffix(x).resolve() for x in (".csv", ".json")}
        if args.plot is not None and Path(args.plot).resolve() in trace_files:
            raise UsageError(f"--plot {args.plot} is one of the --trace files; --trace and --plot must name "
                             "different files")
    check_output_file(args.plot, "--plot", args.overwrite)


def _drive(args, cfg):
    """The waveform table, its frequency and a label (reads a waveform CSV)."""
    from worm_env.waveforms import check_drive_range, load_waveform_csv, shape_table

    v_min, v_max = cfg.flat["actuator.v_min"], cfg.flat["actuator.v_max"]
    if args.waveform in SHAPES:
        table = shape_table(args.waveform, v_min, v_max, duty=args.duty)
        return table, (DEFAULT_FREQ_HZ if args.freq is None else args.freq), args.waveform
    path = Path(args.waveform)
    if not path.suffix == ".csv":
        raise UsageError(f"--waveform: {args.waveform!r} is neither a shape {SHAPES} nor a .csv file")
    if args.duty is not None:
        raise UsageError("--duty applies to the named shapes only, not to a waveform file")
    table, period = load_waveform_csv(path)  # rows are uniform in t, so they are the table
    check_drive_range(path, table, v_min, v_max)
    if args.freq is not None and not math.isclose(args.freq * period, 1.0, rel_tol=1e-9):
        print(f"note: {path.name} has a period of {period:g} s ({1.0 / period:g} Hz); --freq {args.freq:g} plays "
              "its shape at that frequency instead", file=sys.stderr)
    return table, (1.0 / period if args.freq is None else args.freq), str(path)


def check_cost(args, freq: float) -> dict:
    """The run's cost, refused before it starts when it is above the limits."""
    from worm_env.simulate import run_cost

    cost = run_cost(freq, args.cycles, args.samples_per_cycle, args.max_dt)
    what = (f"{args.cycles} cycles at {freq:g} Hz ({cost['simulated_s']:g} s simulated) x "
            f"{args.samples_per_cycle} samples x {cost['substeps_per_sample']} sub-steps = "
            f"{cost['substeps']:.3g} sub-steps")
    if args.verbose:
        print(f"worm-sim: cost: {what}", file=sys.stderr)
    if cost["samples"] > MAX_SAMPLES:
        raise UsageError(f"{what}: {cost['samples']:.3g} samples exceed the memory limit of {MAX_SAMPLES:.0e} "
                         "(about 1 GB of trace); fewer --cycles or --samples-per-cycle")
    if cost["substeps"] > args.max_substeps:
        raise UsageError(f"{what}: above --max-substeps {args.max_substeps:.3g} (about "
                         f"{cost['substeps'] / 1.1e7:.0f} s of compute); check --freq and the waveform's period, "
                         "or raise --max-substeps")
    return cost


def write_trace(path: Path, run, cfg, notes: str, noise: float = 0.0, seed: int = 0) -> None:
    """Write a run in the measured-run format (docs/formats.md, measured runs): `<stem>.csv` + `<stem>.json`.

    `noise` (m) is added to x1, x2 and declared; an exact trace declares TRACE_FLOOR_M, so that
    `worm-sysid identify` (which needs a positive sensor noise) accepts the simulator's own runs."""
    import numpy as np

    from worm_env.config import to_dict
    from worm_env.measured_run import write_run

    x = run.x + np.random.default_rng(seed).normal(0.0, noise, run.x.shape) if noise > 0 else run.x
    columns = {"t": run.t, "voltage": run.volt, "x1": x[:, 0], "x2": x[:, 1],
               "v1": run.v[:, 0], "v2": run.v[:, 1], "command": run.command}
    machine = {k: v for k, v in to_dict(cfg).items() if k != "notes"}  # its name: what identify --check shows
    declared = max(noise, TRACE_FLOOR_M)
    if noise == 0:
        notes += f"; exact (noise-free) positions, noise_std_m = {TRACE_FLOOR_M:g} is the file's floor"
    meta = {"machine": machine, "known": [], "sensor": {"noise_std_m": declared}, "notes": notes}
    write_run(path, columns, meta)


def plot_run(path: Path, run, title: str) -> None:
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
    save_figure(fig, path)
    plt.close(fig)


def run_sim(args) -> int:
    check_args(args)
    start = time.perf_counter()
    import jax.numpy as jnp

    from worm_env.config import load_machine
    from worm_env.simulate import simulate_waveform

    cfg = load_machine(args.machine)
    table, freq, label = _drive(args, cfg)
    cost = check_cost(args, freq)
    run = simulate_waveform(
        cfg, table, freq, args.cycles, samples_per_cycle=args.samples_per_cycle, max_dt=args.max_dt,
        integrator=args.integrator, eps=tuple(args.eps or (1e-5, 1e-5)),
        dtype=jnp.float32 if args.float32 else jnp.float64, progress=not args.no_progress,
    )
    # a file is named by its path: its inner `name` may be a preset's (a twin's truth says `seed`)
    shown = cfg.name if args.machine == cfg.name else f"{args.machine} (name: {cfg.name})"
    summary = {
        "machine": cfg.name, **({} if shown == cfg.name else {"machine_file": str(args.machine)}),
        "waveform": label, "frequency_hz": freq, "cycles": args.cycles,
        "integrator": args.integrator, "dtype": "float32" if args.float32 else "float64",
        **run.metrics, "substeps": cost["substeps"], "wall_s": round(time.perf_counter() - start, 3),
        **band_fields(cfg, freq),
    }
    if args.trace:
        notes = f"simulated by worm-sim: {label} at {freq:g} Hz, {args.cycles} cycles"
        write_trace(args.trace, run, cfg, notes, args.noise, args.seed)
        summary["trace"] = str(args.trace.with_suffix(".csv"))
    if args.plot:
        plot_run(args.plot, run, f"{shown}: {label} at {freq:g} Hz")
        summary["plot"] = str(args.plot)
    if args.json:
        print_json(summary)
    else:
        print(f"{shown}, {label} at {freq:g} Hz: speed {run.metrics['speed_m_s'] * 1e3:.3f} mm/s, "
              f"advance {run.metrics['advance_per_cycle_m'] * 1e6:.3f} um/cycle, "
              f"regress {run.metrics['regress_per_cycle_m'] * 1e6:.3f} um/cycle")
        if not summary["in_trusted_band"]:
            lo, hi = summary["trusted_band_hz"]
            print(f"note: {freq:g} Hz is outside the machine's trusted band {lo:.0f}-{hi:.0f} Hz (worm_env.trusted)")
    return 0


def band_fields(cfg, freq: float) -> dict:
    """`trusted_band_hz` [lo, hi] of the machine and whether the drive's frequency lies in it."""
    from worm_env.trusted import in_band, trusted_band_hz

    band = trusted_band_hz(cfg)
    return {"trusted_band_hz": [float(band[0]), float(band[1])], "in_trusted_band": in_band(freq, band)}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "paper":
        from worm_env.paper import main as paper_main

        return paper_main(argv[1:])
    return cli_main("worm-sim", build_parser(), run_sim, argv)


if __name__ == "__main__":
    sys.exit(main())
