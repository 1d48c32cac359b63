"""``python -m worm_pipe.sysid.voltage_study DATASET_DIR``: why the fit drives the model with
`worm_pipe.sysid.voltage.estimate`.

For each run of a ``worm-sysid synth`` folder (its ``true_machine.yaml`` and drives known), the TRUE
machine is simulated by the fit's JAX model, driven by five voltages, and compared with the clean
positions of the independent oracle (no sensor noise): the true stack voltage at the samples joined
linearly (the floor that sampling alone leaves) and with the slew-limit corners between samples put
back (`worm_pipe.sysid.voltage.substeps`, what `identify` drives with), the record as it is, a
zero-phase 5 kHz low-pass of it, the l1 trend filter alone, and the estimate, linear and with its
corners put back (used), and, where the run records its command (``synth --record-command``), the
voltage rebuilt from it (`worm_pipe.sysid.voltage.from_command`, what identify then uses); and, to
show what holding the stack's stiffness and damping at nominal leaves, the true machine with those
two at their nominal values driven by the true stack voltage.
``--fit-step`` sets the model's integrator step (default the fit's, `worm_pipe.sysid.fit.MAX_DT`): what the
1 us step itself leaves (docs/sysid.md, "What limits the no-effect cells").
Prints one markdown table of RMS errors (nm).
Bouc-Wen / no-term machines only (the JAX model has no Prandtl-Ishlinskii term).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np


def study(dataset: Path, fit_step: float | None = None) -> list[tuple[str, dict[str, float]]]:
    from scipy.signal import butter, sosfiltfilt

    from worm_env.config import load_machine
    from worm_pipe.sysid import voltage
    from worm_pipe.sysid.dataset import load_dataset
    from worm_pipe.sysid.fit import Model, RunData, predictions
    from worm_pipe.sysid.metrics import rmse_offset_free as _rms
    from worm_pipe.sysid.oracle import simulate_event_driven
    from worm_pipe.sysid.synth import DRIVES, DT, MAX_DT, drive

    ds = load_dataset(dataset)
    truth = load_machine(dataset / "true_machine.yaml")
    model = Model(truth, [], DT, max_dt=fit_step)
    held = {k: ds.machine.flat[k] for k in ("actuator.stiffness", "actuator.damping")}
    model_held = Model(truth.with_values(held), [], DT, max_dt=fit_step)
    rows = []
    specs = {spec[0]: spec for spec in DRIVES}
    for r in ds.runs:
        spec = specs.get(r.name.split("_", 1)[-1])
        if spec is None:  # e.g. a run of a drive file (synth --drive): no standard command to rebuild
            continue
        ref = simulate_event_driven(truth.flat, drive(spec, r.n, 0.0, 150.0), DT, max_dt=MAX_DT)
        s = voltage.noise_std(r.voltage)
        inputs = {
            "true stack voltage": ref.volt,
            "record": r.voltage,
            "low-pass 5 kHz": sosfiltfilt(butter(4, 5000.0, fs=1.0 / DT, output="sos"), r.voltage),
            "trend filter": voltage.trend_filter(r.voltage, 10.0 * s)[0] if s > voltage.CLEAN_V else r.voltage,
            "estimate": voltage.estimate(r.voltage)[0],
        }
        errs = {}
        for label, v in inputs.items():
            rd = RunData.from_run(r, v)
            errs[label] = _rms(ref.x, predictions(model, np.zeros(0), [dataclasses.replace(rd, slew=np.inf)])[0])
            if label in ("true stack voltage", "estimate"):  # with the slew-limit corners put back (used)
                errs[label + " + corners"] = _rms(ref.x, predictions(model, np.zeros(0), [rd])[0])
        if voltage.COMMAND_COLUMN in r.extra:  # what identify drives with when the run records its command
            cf = voltage.from_command(r.extra[voltage.COMMAND_COLUMN], r.voltage, r.machine.flat, r.dt, model.n_sub)
            rd = dataclasses.replace(RunData.from_run(r, cf.volt), sub=cf.sub)
            errs["rebuilt from the command"] = _rms(ref.x, predictions(model, np.zeros(0), [rd])[0])
        x = predictions(model_held, np.zeros(0), [RunData.from_run(r, ref.volt)])[0]
        errs["true V + corners, k and c nominal"] = _rms(ref.x, x)
        rows.append((r.name, errs))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m worm_pipe.sysid.voltage_study", description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path, help="a worm-sysid synth folder")
    ap.add_argument("--fit-step", type=float, default=None, metavar="S",
                    help="the model's integrator step in seconds (default: the fit's, 1e-6)")
    args = ap.parse_args(argv)
    if args.fit_step is not None and not 1e-8 <= args.fit_step <= 1e-5:
        print("voltage_study: error: --fit-step must lie in [1e-8, 1e-5] s", file=sys.stderr)
        return 2
    rows = study(args.dataset, args.fit_step)
    labels = list(rows[0][1])
    print("| run | " + " | ".join(labels) + " |")
    print("|---|" + "---|" * len(labels))
    for name, errs in rows:
        print(f"| {name} | " + " | ".join(f"{errs[k] * 1e9:.0f}" for k in labels) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
