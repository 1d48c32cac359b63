"""``python -m worm_pipe.sysid.matrix --out DIR``: the identification benchmark matrix.

Every cell is one ``worm-sysid synth`` dataset from the independent event-driven integrator
(:mod:`worm_pipe.sysid.oracle`) with its true base parameters drawn off nominal by up to +-20 %, then one
``worm-sysid identify`` that is not told the effect. Cells: each effect of the vocabulary and none
(stack hysteresis twice: Bouc-Wen and Prandtl-Ishlinskii machines; the incline with the friction
declared known, since with free levels it is indistinguishable, see README) x voltage channel
{clean, noisy 0.03 % of the range, 12-bit quantised} x seeds (``--conditions noisy_command
adc12_command``: the noisy and 12-bit channels with the generator's command recorded too,
``synth --record-command``). Both commands run as subprocesses,
exactly as a user types them (each cell's commands are in ``matrix.json``), ``--jobs`` at a time.
Cells with a report already present are not run again (resume). Writes ``matrix.json`` and
``matrix.md`` (the README's table) and prints the summary against the issue's targets:
right effect named; error_after <= error_before / 3 where an effect is present; on no-effect cells
the base error <= 10x the position noise floor. Beside each cell, ``truth / floor``: the twin's TRUE
machine scored the same way, driven by the same voltage estimate (:mod:`worm_pipe.sysid.truth`, an oracle
the fit never sees; blank for the Prandtl-Ishlinskii machine, which the model cannot hold): how much of
a cell's error the data leave whatever the parameters, and how much is the fit's.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from worm_pipe.sysid import truth

EFFECT_CELLS = {  # cell name -> (synth --effect, extra synth options, effect identify must name)
    "none": ("none", [], "none"),
    "viscous_friction": ("viscous_friction", [], "viscous_friction"),
    "bristle_compliance": ("bristle_compliance", [], "bristle_compliance"),
    "hysteresis_bouc_wen": ("piezo_hysteresis", [], "piezo_hysteresis"),
    "hysteresis_prandtl_ishlinskii": ("piezo_hysteresis", ["--hysteresis", "prandtl_ishlinskii"], "piezo_hysteresis"),
    "incline_friction_known": ("incline", ["--friction-known"], "incline"),
    "tether_drag": ("tether_drag", [], "tether_drag"),
}
CONDITIONS = {
    "clean": ["--voltage-noise", "0", "--adc-bits", "0"],
    "noisy": ["--voltage-noise", "3e-4", "--adc-bits", "0"],
    "adc12": ["--voltage-noise", "0", "--adc-bits", "12"],
    # the same two channels with the generator's command recorded too (the stack voltage rebuilt from it)
    "noisy_command": ["--voltage-noise", "3e-4", "--adc-bits", "0", "--record-command"],
    "adc12_command": ["--voltage-noise", "0", "--adc-bits", "12", "--record-command"],
}
DEFAULT_CONDITIONS = ("clean", "noisy", "adc12")  # the three columns: what a record alone gives


def pi_plays(cell: str):
    """The Prandtl-Ishlinskii plays of a cell's stack (`synth.PI_PLAYS`), or None. Such a stack has no
    config term, so that cell's true machine exists only in the oracle integrator."""
    if "prandtl_ishlinskii" not in EFFECT_CELLS[cell][1]:
        return None
    from worm_pipe.sysid.synth import PI_PLAYS

    return PI_PLAYS


def cell_commands(out: Path, cell: str, cond: str, seed: int, runs: int, samples: int) -> tuple[list[str], list[str]]:
    effect, extra, _ = EFFECT_CELLS[cell]
    data = out / f"{cell}__{cond}__s{seed}"
    synth = ["worm-sysid", "synth", "--effect", effect, "--out", str(data), "--seed", str(seed),
             "--runs", str(runs), "--samples", str(samples), "--no-progress", *extra, *CONDITIONS[cond]]
    ident = ["worm-sysid", "identify", str(data), "--out", f"{data}_id", "--no-progress"]
    return synth, ident


def run_cell(out: Path, cell: str, cond: str, seed: int, runs: int, samples: int, collect: bool = False) -> dict:
    synth, ident = cell_commands(out, cell, cond, seed, runs, samples)
    rep_path = Path(ident[ident.index("--out") + 1]) / "report.json"
    row = {"cell": cell, "condition": cond, "seed": seed, "expected": EFFECT_CELLS[cell][2],
           "commands": [" ".join(synth), " ".join(ident)]}
    t0 = time.perf_counter()
    if collect and not rep_path.exists():
        row["error"] = "not run"
        return row
    if not rep_path.exists():
        for cmd in (synth, ident):
            p = subprocess.run([sys.executable, "-m", "worm_pipe.sysid.cli", *cmd[1:]], capture_output=True, text=True)
            if p.returncode != 0:
                row.update(error=(p.stderr or p.stdout).strip().splitlines()[-1:], seconds=time.perf_counter() - t0)
                return row
            row[f"{cmd[1]}_s"] = time.perf_counter() - t0
    rep = json.loads(rep_path.read_text())
    data = Path(synth[synth.index("--out") + 1])
    row.update(
        named=rep["effect"], ok=rep["effect"] == row["expected"], floor_m=rep["noise_floor_m"],
        before_m=rep["error_before"]["rmse_m"], after_m=rep["error_after"]["rmse_m"],
        identify_s=rep.get("timing_s", {}).get("total"), confidence=rep.get("confidence"),
        voltage_noise_std_v=rep.get("voltage_noise_std_v"),
        interval_holds=interval_coverage(rep, data / "true_machine.yaml"),
    )
    if truth.representable(data):  # the oracle: what the data allow (worm_pipe.sysid.truth)
        row["truth_m"] = truth.errors(data)["validation_m"]
    return row


def interval_coverage(rep: dict, truth_path: Path) -> list[int]:
    """[intervals holding the true value, intervals with a true value to hold]: the 95 % intervals of
    report.json checked against the twin's true machine (names it lacks, e.g. a wrongly named term, are
    not counted)."""
    from worm_env.config import load_machine

    truth = load_machine(truth_path).flat
    names = [k for k in rep.get("params_interval", {}) if k in truth]
    inside = sum(rep["params_interval"][k][0] <= truth[k] <= rep["params_interval"][k][1] for k in names)
    return [int(inside), len(names)]


def summarise(rows: list[dict]) -> dict:
    done = [r for r in rows if "named" in r]
    eff = [r for r in done if r["expected"] != "none"]
    none = [r for r in done if r["expected"] == "none"]
    return {
        "cells": len(rows), "done": len(done),
        "right_effect": sum(r["ok"] for r in done),
        "error_down_3x": sum(r["after_m"] <= r["before_m"] / 3.0 for r in eff), "effect_cells": len(eff),
        "none_base_within_10x_floor": sum(r["before_m"] <= 10.0 * r["floor_m"] for r in none), "none_cells": len(none),
        "none_truth_within_10x_floor": sum(r.get("truth_m", math.inf) <= 10.0 * r["floor_m"] for r in none),
        "intervals_hold_truth": [sum(r["interval_holds"][i] for r in done if "interval_holds" in r) for i in (0, 1)],
    }


def table(rows: list[dict]) -> str:
    lines = ["| cell | voltage | seed | named | ok | before (m) | after (m) | before / floor | truth / floor "
             "| intervals hold truth | identify (s) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "named" not in r:
            lines.append(f"| {r['cell']} | {r['condition']} | {r['seed']} | error: {r.get('error')} | | | | | | | |")
            continue
        lines.append(
            f"| {r['cell']} | {r['condition']} | {r['seed']} | {r['named']} | {'yes' if r['ok'] else 'NO'} | "
            f"{r['before_m']:.3g} | {r['after_m']:.3g} | {r['before_m'] / r['floor_m']:.1f} | "
            f"{format(r['truth_m'] / r['floor_m'], '.1f') if 'truth_m' in r else ''} | "
            f"{'/'.join(map(str, r.get('interval_holds', [])))} | {(r['identify_s'] or 0):.0f} |"
        )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    from worm_env.cli_common import Parser, path_arg, positive

    ap = Parser(prog="python -m worm_pipe.sysid.matrix", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=path_arg, required=True, help="folder for the cells' datasets, reports and the table")
    ap.add_argument("--seeds", type=positive(int, allow_zero=True), nargs="+", default=[0, 1],
                    help="seeds (default 0 1)")
    ap.add_argument("--cells", nargs="+", choices=list(EFFECT_CELLS), default=list(EFFECT_CELLS))
    ap.add_argument("--conditions", nargs="+", choices=list(CONDITIONS), default=list(DEFAULT_CONDITIONS),
                    help="voltage channels (default: %(default)s; the *_command ones record the command too)")
    ap.add_argument("--runs", type=positive(int), default=6,
                    help="runs per dataset (default 6, the issue's full size; the README's table: 3)")
    ap.add_argument("--samples", type=positive(int), default=6000,
                    help="samples per run (default 6000; the README's table: 2000)")
    ap.add_argument("--jobs", type=positive(int), default=1, help="cells at a time (default 1)")
    ap.add_argument("--collect", action="store_true", help="only tabulate the cells whose report exists")
    return ap


def main(argv: list[str] | None = None) -> int:
    from worm_env.cli_common import cli_main

    return cli_main("python -m worm_pipe.sysid.matrix", build_parser(), _run, argv)


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from worm_env.cli_common import check_folder_creatable
    from worm_env.errors import InputError

    if args.runs < 2 or args.samples < 200:  # identify's own minimum (a fit run and a validation run)
        raise InputError(f"need --runs >= 2 and --samples >= 200 (identify's minimum), got {args.runs} x "
                         f"{args.samples}")
    if args.out.exists() and not args.out.is_dir():
        raise InputError(f"--out: {args.out} is a file; expected a folder")
    check_folder_creatable(args.out, "--out")
    args.out.mkdir(parents=True, exist_ok=True)
    specs = [(c, k, s) for s in args.seeds for c in args.cells for k in args.conditions]
    t0 = time.perf_counter()
    rows: list[dict] = []
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futs = [pool.submit(run_cell, args.out, c, k, s, args.runs, args.samples, args.collect) for c, k, s in specs]
        for f in tqdm(futs, desc="matrix cells"):
            rows.append(f.result())
            _write(args.out, rows, t0, args)
    summ = _write(args.out, rows, t0, args)
    print(json.dumps(summ))
    return 0


def _write(out: Path, rows: list[dict], t0: float, args) -> dict:
    summ = {**summarise(rows), "wall_s": time.perf_counter() - t0, "runs": args.runs, "samples": args.samples,
            "jobs": args.jobs}
    (out / "matrix.json").write_text(json.dumps({"summary": summ, "rows": rows}, indent=1))
    (out / "matrix.md").write_text(table(rows) + "\n\n" + json.dumps(summ) + "\n")
    return summ


if __name__ == "__main__":
    sys.exit(main())
