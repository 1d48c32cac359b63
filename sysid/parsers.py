"""Argument parsers of ``worm-sysid``: argparse only, so ``--help`` never imports JAX or SciPy.

Each subcommand's ``func`` is a ``"module:function"`` string that :mod:`worm_pipe.sysid.cli` imports only
after the arguments parsed. Choices that the commands also use live here (their one place).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from worm_env.cli_common import Parser, add_common_flags, path_arg, seed_value

HYSTERESIS_LAWS = ("bouc_wen", "prandtl_ishlinskii")
INTEGRATORS = ("oracle", "jax")
VOLTAGE_NOISE = 3e-4  # of the drive range: a typical acquisition card
ADC_BITS = 12


def add_identify_parser(sub) -> None:
    p = sub.add_parser(
        "identify",
        help="fit the worm model to measured runs, trace the residual to a missing effect, report",
        description="Identify the worm-robot model from a dataset folder (docs/formats.md, measured runs); writes "
        "report.json (docs/formats.md), report.md with plots, calibrated.yaml, "
        "calibrated_uncertainty.yaml and calibrated_draws.yaml into OUT_DIR.",
    )
    p.add_argument("dataset", type=Path, metavar="DATASET_DIR", help="folder of <stem>.csv + <stem>.json runs")
    p.add_argument("--out", type=path_arg, metavar="OUT_DIR", help="output folder (required unless --check)")
    p.add_argument("--bootstrap", type=int, default=0, metavar="N",
                   help="refit the accepted model on N resamplings of the fit runs to check the intervals "
                   "(default 0: Jacobian intervals only)")
    p.add_argument("--check", action="store_true",
                   help="a dry run: read and check the dataset as identify does (format, sample steps, motion, "
                   "each run's voltage estimate), print the runs, the split, the gaps and the noise; fit "
                   "and write nothing")
    add_common_flags(p, overwrite=True)
    p.set_defaults(func="worm_pipe.sysid.identify_command:run_command")


def add_synth_parser(sub) -> None:
    p = sub.add_parser(
        "synth",
        help="write measured-like runs of the lab twin with one effect switched on",
        description="Lab twin: measured-like runs (docs/formats.md, measured runs) of a machine off nominal with one "
        "effect on (a+b for two), simulated by the independent event-driven integrator, plus "
        "true_machine.yaml (the twin's true machine, not a run).",
    )
    p.add_argument("--effect", required=True, help="effect in the twin: none, a term of the machine schema "
                   "(viscous_friction, bristle_compliance, piezo_hysteresis, incline, tether_drag), "
                   "sensor_crosstalk (outside the vocabulary), or a+b")
    p.add_argument("--out", required=True, type=path_arg, help="output dataset folder")
    p.add_argument("--runs", type=int, default=6, help="number of runs (default 6)")
    p.add_argument("--samples", type=int, default=6000, help="samples per run at 100 kHz (default 6000)")
    p.add_argument("--seed", type=seed_value, default=0,
                   help="true parameters, noise, offsets, missing samples (default 0)")
    p.add_argument("--off-nominal", type=float, default=0.2,
                   help="largest relative error of each true base parameter (default 0.2)")
    p.add_argument("--voltage-noise", type=float, default=VOLTAGE_NOISE,
                   help=f"voltage channel noise std as a fraction of the range (default {VOLTAGE_NOISE:g}; 0 = clean)")
    p.add_argument("--adc-bits", type=int, default=ADC_BITS,
                   help=f"voltage converter bits (default {ADC_BITS}; 0 = none)")
    p.add_argument("--amp-bandwidth", type=float, default=None, metavar="HZ",
                   help="amplifier bandwidth (default: none)")
    p.add_argument("--record-command", action="store_true",
                   help="also write the commanded voltage (column 'command', before an amplifier with its own "
                        "gain and offset error): identify then rebuilds the stack voltage from it")
    p.add_argument("--hysteresis", choices=HYSTERESIS_LAWS, default="bouc_wen",
                   help="law of the stack's hysteresis when the effect includes piezo_hysteresis")
    p.add_argument("--integrator", choices=INTEGRATORS, default="oracle",
                   help="oracle: independent event-driven SciPy (default); jax: the fit's own model (comparison only)")
    p.add_argument("--friction-known", action="store_true",
                   help="declare the bristle friction known (exact); without it an incline is indistinguishable "
                   "from shifted friction levels")
    p.add_argument("--equal-masses", action="store_true",
                   help="m1 = m2 = 5 g: then a constant incline force equals shifted shared friction levels exactly")
    p.add_argument("--drive", type=Path, action="append", default=[], metavar="WAVEFORM_CSV",
                   help="also run this drive (a waveform file, one period: worm-design's drive.csv) at its own "
                        "period, after the standard runs; repeatable. A measured run of a designed drive, to "
                        "identify again with it (docs/formats.md#drive-files-worm-design)")
    add_common_flags(p, overwrite=True)
    p.set_defaults(func="worm_pipe.sysid.synth:run_command")


def default_emps_dir() -> Path | None:
    p = Path.cwd().parent / "shared" / "data" / "emps"
    return p if p.is_dir() else None


def add_emps_parser(sub) -> None:
    p = sub.add_parser(
        "emps",
        help="identify the EMPS benchmark rig (IDIM-LS, candidate effects, closed-loop simulation)",
        description=(
            "Identify the EMPS electro-mechanical positioning system from DATA_EMPS.mat (estimation) "
            "and DATA_EMPS_PULSES.mat (validation): benchmark IDIM-LS base model, candidate effects "
            "chosen by BIC and validation error, closed-loop position simulation. Writes report.json, "
            "report.md, plots and calibrated.yaml into OUT_DIR."
        ),
    )
    d = default_emps_dir()
    p.add_argument("data_dir", nargs="?" if d else None, default=d, type=Path, metavar="DATA_DIR",
                   help="folder with the EMPS .mat files" + (f" (default: {d})" if d else ""))
    p.add_argument("--out", type=path_arg, default=Path("out/emps"), metavar="OUT_DIR",
                   help="output folder (default: out/emps)")
    p.add_argument("--substeps", type=int, default=10, help="integration steps per 1 ms sample (default 10)")
    add_common_flags(p, overwrite=True)
    p.set_defaults(func="worm_pipe.sysid.emps_report:run_emps_command")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="worm-sysid",
        description="System identification: worm-robot runs and the EMPS benchmark rig.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add_identify_parser(sub)
    add_synth_parser(sub)
    add_emps_parser(sub)
    for name, p in sub.choices.items():  # errors after parsing carry argparse's prefix too: "worm-sysid identify"
        p.set_defaults(prog=f"worm-sysid {name}")
    return parser
