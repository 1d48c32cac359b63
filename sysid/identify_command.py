"""The ``worm-sysid identify`` command: the whole identification, or ``--check``, a dry run.

Why ``--check``: identify is the only reader of a dataset, and at full size it fits for minutes as soon
as the data pass. A user with lab files wants a dry run first: every check identify makes on the data
(the same ``load_state``: the format, the sample steps, the motion, each run's voltage estimate), then
the runs as identify would use them, printed. Nothing is fitted or written.
"""

from __future__ import annotations

import argparse
import sys

from worm_env.cli_common import check_out_folder, print_json
from worm_env.errors import InputError
from worm_pipe.sysid.identify import identify, load_state
from worm_pipe.sysid.threads import one_blas_thread


def run_command(args: argparse.Namespace) -> int:
    if args.bootstrap < 0:
        raise InputError(f"--bootstrap must be >= 0, got {args.bootstrap}")
    if args.check:
        ignored = [o for o, v in (("--out", args.out), ("--bootstrap", args.bootstrap), ("--overwrite", args.overwrite))
                   if v]
        if ignored:
            raise InputError(f"--check fits and writes nothing; leave out {', '.join(ignored)}")
        return _check(args)
    if args.out is None:
        raise InputError("--out OUT_DIR is required (or --check, which writes nothing)")
    out = check_out_folder(args.out, "--out", marker="report.json", overwrite=args.overwrite)
    rep = identify(args.dataset, out, progress=not args.no_progress, bootstrap=args.bootstrap,
                   clear_out=args.overwrite)
    line = (f"effect: {rep['effect']}; validation nrmse {rep['error_before']['nrmse']:.4g} -> "
            f"{rep['error_after']['nrmse']:.4g}; report: {out / 'report.md'}")
    if args.json:
        print(line, file=sys.stderr)
        print_json({k: rep[k] for k in ("effect", "error_before", "error_after", "confidence") if k in rep})
    else:
        print(line)
    return 0


def _check(args: argparse.Namespace) -> int:
    """Read and check the dataset as identify does, print what it would fit; exit 0, or 2 on bad data."""
    summary = dataset_summary(args.dataset)
    if args.json:
        print_json(summary)
    else:
        print("\n".join(summary_lines(summary)))
    return 0


def dataset_summary(dataset_dir) -> dict:
    """The dataset as identify reads it: the split, each run's samples, gaps and voltage channel."""
    with one_blas_thread():  # as identify reads it (its estimates run side by side)
        st = load_state(dataset_dir)
    ds = st.ds
    role = {**{n: "fit" for n in st.fit_names}, **{n: "validation" for n in st.val_names}}
    runs = []
    for r in ds.runs:
        est = st.vest[r.name]
        cmd = st.commands.get(r.name)
        runs.append({
            "name": r.name,
            "role": role[r.name],
            "samples": r.n,
            "dt_s": r.dt,
            "blocks": [f"x{b + 1}" for b in (0, 1) if r.has_block[b]],
            "missing_samples": r.missing,
            "filled_voltage_samples": r.filled_voltage,
            "voltage_source": "command" if cmd is not None and cmd.adequate else "record",
            "command_recorded": cmd is not None,
            "voltage_noise_std_v": float(est.noise_v),
            "voltage_noise_declared": "voltage_noise_std_v" in r.sensor,
            "sensor_noise_declared_m": r.noise_std_m,
        })
    declared = sorted({r.noise_std_m for r in ds.runs if r.noise_std_m is not None})
    return {
        "dataset": str(ds.path),
        "machine": ds.machine.name,
        "known": list(ds.known),
        "noise_floor_m": st.floor,
        "sensor_noise_declared_m": declared,
        "fit_runs": st.fit_names,
        "validation_runs": st.val_names,
        "runs": runs,
    }


def summary_lines(s: dict) -> list[str]:
    """The summary as a table a person reads."""
    lines = [f"{s['dataset']}: {len(s['runs'])} runs of machine '{s['machine']}'; known: "
             f"{', '.join(s['known']) or 'none'}",
             f"position noise floor {s['noise_floor_m']:.3g} m (estimated from the positions)"
             + (f"; declared {', '.join(f'{v:g}' for v in s['sensor_noise_declared_m'])} m"
                if s["sensor_noise_declared_m"] else "")]
    if len(s["sensor_noise_declared_m"]) > 1:
        lines.append("note: the runs declare different position noise levels; identify weights every run "
                     "by one floor estimated from the data")
    head = f"{'run':<32} {'role':<10} {'samples':>7} {'dt (us)':>8} {'missing':>7} {'filled V':>8}  voltage"
    lines += [head, "-" * len(head)]
    for r in s["runs"]:
        noise = f"{r['voltage_noise_std_v']:.3g} V noise ({'declared' if r['voltage_noise_declared'] else 'estimated'})"
        lines.append(f"{r['name']:<32} {r['role']:<10} {r['samples']:>7} {r['dt_s'] * 1e6:>8.3g} "
                     f"{r['missing_samples']:>7} {r['filled_voltage_samples']:>8}  {r['voltage_source']}, {noise}")
    n_fit = len(s["fit_runs"])
    lines.append(f"identify would fit {n_fit} run{'s' * (n_fit != 1)} and validate on {len(s['validation_runs'])}; "
                 "nothing was fitted or written (--check)")
    return lines
