"""``python -m worm_pipe.benchmarks.best_known --twins DIR``: the fastest drive known on each twin's TRUE
machine, kept in ``benchmarks/best_known_drives.json``, so that `design_twins`' "vs true optimum" stands on a
fixed oracle and not on one run's search.

Why: the true optimum is a search's result, and the search is stochastic. On the bristle twin (seed 0)
two runs of the quick budget found 21.3 and 18.85 mm/s, so one and the same designed drive scored
0.88x in one table and 1.00x in the next. Every drive's speed is a lower bound on the machine's optimum,
so the fastest drive ever found on a machine is the tightest bound known; `design_twins` scores a twin
against the better of that and its own run's search (`reference_optimum`).

The store is keyed by the true machine's values (`machine_key`): a twin whose truth changed (another
synth, another seed) finds no entry, never a wrong one. An entry is replaced only by a drive faster on
the same machine, scored by the project's evaluator (`evaluate_table`, float64).

The search (`search`): CMA-ES on the true machine (`agents.trajopt.optimise_knots`, the design's
optimiser) from the fastest drive the twin's folder knows (the stored one, the design's, the true
sine and optimum, the nominal design), with 16 knots (the design's own family) and with 32 (a finer
waveform than the design ever searches, so the oracle is not held to the design's family), inside
the true machine's trusted band (`worm_env.trusted`): the fundamental AND every other harmonic
(`band_limit`). Every known drive is cut to the band before it is scored: a drive of an earlier run
may hold harmonics above it.

    python -m worm_pipe.benchmarks.design_twins --out DIR --quick --condition noisy_command
    python -m worm_pipe.benchmarks.best_known --twins DIR              # search; update the store
    python -m worm_pipe.benchmarks.design_twins --out DIR --quick --condition noisy_command --collect

After a change to the model (its physics or its integrator), the stored speeds are the old model's:
``--rescore`` scores every stored drive again on its true machine, rebuilt from the entry's cell and seed
(`rescore`), and keeps the drive.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

STORE = Path(__file__).with_name("best_known_drives.json")
KNOTS = (16, 32)  # the design's family, and a finer one


def machine_key(flat: dict[str, float]) -> str:
    """A digest of every value of a machine (exact: the floats' hex), the store's key."""
    text = json.dumps({k: float(v).hex() for k, v in sorted(flat.items())}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_store(path: Path | None = None) -> dict:
    """The store (default `STORE`): {machine_key: the fastest drive known on that machine}."""
    path = path or STORE
    return json.loads(path.read_text()) if path.is_file() else {}


def save_store(store: dict, path: Path | None = None) -> None:
    from worm_env.files import atomic_path

    with atomic_path(path or STORE) as tmp:
        tmp.write_text(json.dumps(dict(sorted(store.items())), indent=1) + "\n")


def stored_drive(store: dict, flat: dict[str, float]) -> dict | None:
    """The store's drive for this machine, or None."""
    return store.get(machine_key(flat))


def reference_optimum(searched: float | None, stored: float | None) -> tuple[float | None, str | None]:
    """The optimum a twin is scored against: the faster of this run's search and the stored drive, both
    scored on the true machine (either may be missing), and which one it was."""
    known = [(v, name) for v, name in ((searched, "search"), (stored, "stored")) if v is not None]
    if not known:
        return None, None
    return max(known)


# ---------------------------------------------------------------- the search


@dataclass
class Known:
    """A drive on the true machine, with its evaluator score and where it came from."""

    source: str
    table: list[float]
    frequency_hz: float
    reward_speed_m_s: float = float("nan")


def twin_folders(twins: Path) -> list[tuple[str, Path]]:
    """(cell, data folder) of every twin under `twins` named as `design_twins` names them
    (``<cell>__<condition>__s<seed>``; its later rounds share the true machine and are left out) whose true
    machine has a config: a Prandtl-Ishlinskii stack has no term, so it has no search here."""
    from worm_pipe.sysid.matrix import EFFECT_CELLS, pi_plays

    out = []
    for f in sorted(twins.glob("*/true_machine.yaml")):
        cell = f.parent.name.split("__")[0]
        if cell in EFFECT_CELLS and pi_plays(cell) is None and not re.search(r"_r\d+$", f.parent.name):
            out.append((cell, f.parent))
    return out


def known_drives(true, data: Path, stored: dict | None) -> list[Known]:
    """Every drive the twin's folder and the store hold (the stored drive, the true sine and optimum of
    `design_twins`' true stage, the nominal design, the designs of every round), the candidates to
    start the search from; the true machine's tuned sine when the folder has no true stage."""
    from worm_env.trusted import trusted_band_hz
    from worm_env.waveforms import load_waveform_csv
    from worm_pipe.design import pipeline

    out = [Known("stored: " + stored["found_by"], stored["table"], stored["frequency_hz"])] if stored else []
    true_stage = Path(f"{data}_true.json")
    if true_stage.is_file():
        refs = json.loads(true_stage.read_text())
        out += [Known(f"true {k}", refs[k]["table"], refs[k]["frequency_hz"]) for k in ("sine", "optimum") if refs[k]]
    else:
        sine = pipeline.tuned_sine(true, trusted_band_hz(true), pipeline.DEFAULT.sine_grid)
        out.append(Known("true sine", sine.table.tolist(), sine.frequency_hz))
    nominal = Path(f"{data}_nominal.json")
    if nominal.is_file():
        best = json.loads(nominal.read_text())["best"]
        out.append(Known("nominal design", best["table"], best["frequency_hz"]))
    for csv in sorted(data.parent.glob(f"{data.name}*_design/drive.csv")):
        table, period = load_waveform_csv(csv)
        out.append(Known(f"design {csv.parent.name}", table.tolist(), 1.0 / period))
    return out


def search(true, start: Known, evals: int, seed: int, knots: tuple[int, ...] = KNOTS) -> list[Known]:
    """CMA-ES on the true machine from `start`, once per knot count, in the true trusted band."""
    from worm_env.trusted import trusted_band_hz
    from worm_pipe.agents.trajopt import action_of, action_spec, optimise_knots

    band = trusted_band_hz(true)
    out = []
    for n in knots:
        x0 = action_of(action_spec(true, n, None, band), true, start.table, start.frequency_hz)
        res = optimise_knots(true, n, freq=None, freq_bounds=band, first_budget=evals, max_budget=evals,
                             seed=seed, x0=x0, band_limit=True)
        out.append(Known(f"CMA-ES {n} knots x {evals} from {start.source} (seed {seed})",
                         res.table(true).tolist(), float(res.frequency_hz), res.metrics["reward_speed_m_s"]))
    return out


def improve(cell: str, data: Path, store: dict, evals: int, seed: int, knots: tuple[int, ...],
            progress=print) -> dict:
    """Score every known drive on the twin's true machine, search from the fastest, and put the
    fastest of all in the store when it beats the stored one. Returns the twin's line of the summary."""
    import numpy as np

    from worm_env.config import load_machine
    from worm_env.trusted import trusted_band_hz
    from worm_env.waveforms import band_limited
    from worm_pipe.agents.baselines import evaluate_table

    true = load_machine(data / "true_machine.yaml")
    key, before = machine_key(true.flat), stored_drive(store, true.flat)
    known = known_drives(true, data, before)
    hi, v_min, v_max = trusted_band_hz(true)[1], true.flat["actuator.v_min"], true.flat["actuator.v_max"]
    for k in known:  # a drive of an earlier run may hold harmonics above the band: only its cut is trusted
        k.table = np.asarray(band_limited(np.asarray(k.table, float), k.frequency_hz, hi, v_min, v_max)).tolist()
        k.reward_speed_m_s = evaluate_table(true, np.asarray(k.table, float), k.frequency_hz)["reward_speed_m_s"]
    start = max(known, key=lambda k: k.reward_speed_m_s)
    progress(f"best_known: {data.name}: fastest known {1e3 * start.reward_speed_m_s:.2f} mm/s ({start.source})")
    found = search(true, start, evals, seed, knots) if evals > 0 else []
    for f in found:
        progress(f"best_known: {data.name}: {f.source}: {1e3 * f.reward_speed_m_s:.2f} mm/s at {f.frequency_hz:.0f} Hz")
    best = max([*known, *found], key=lambda k: k.reward_speed_m_s)
    old = before["reward_speed_m_s"] if before else None
    if old is None or best.reward_speed_m_s > old:
        store[key] = {"cell": cell, "twin": data.name, "frequency_hz": best.frequency_hz,
                      "reward_speed_m_s": best.reward_speed_m_s, "found_by": best.source.removeprefix("stored: "),
                      "found": datetime.now(UTC).strftime("%Y-%m-%d"), "table": best.table}
    return {"twin": data.name, "key": key, "stored_before_m_s": old, "best_m_s": store[key]["reward_speed_m_s"],
            "found_by": store[key]["found_by"], "frequency_hz": store[key]["frequency_hz"],
            "known": {k.source: k.reward_speed_m_s for k in known}, "searched": [f.reward_speed_m_s for f in found]}


def rescore(store: dict, progress=print) -> list[dict]:
    """Every stored drive scored again by the evaluator as it is now, on its twin's true machine rebuilt
    from the entry (``synth.true_machine`` of its cell's effect and its seed; the key must match, so a
    drive is never scored on another machine). The drive and its provenance stay; the speed is replaced
    and the entry gains ``rescored`` (the date). Returns one row per entry: the speed before and now."""
    import numpy as np

    from worm_env.errors import InputError
    from worm_pipe.agents.baselines import evaluate_table
    from worm_pipe.sysid.matrix import EFFECT_CELLS
    from worm_pipe.sysid.synth import true_machine

    rows = []
    for key, entry in sorted(store.items()):
        effect, extra, _ = EFFECT_CELLS[entry["cell"]]
        seed = int(re.search(r"__s(\d+)$", entry["twin"]).group(1))
        true = true_machine(effect, friction_known="--friction-known" in extra, seed=seed)
        if machine_key(true.flat) != key:
            raise InputError(f"store entry {key} ({entry['twin']}): synth's true machine of that cell and seed "
                             "has another key; its truth changed, so the drive cannot be scored again")
        now = evaluate_table(true, np.asarray(entry["table"], float), entry["frequency_hz"])["reward_speed_m_s"]
        rows.append({"twin": entry["twin"], "key": key, "before_m_s": entry["reward_speed_m_s"], "now_m_s": now})
        progress(f"best_known: {entry['twin']}: {1e3 * entry['reward_speed_m_s']:.4f} -> {1e3 * now:.4f} mm/s")
        entry.update(reward_speed_m_s=now, rescored=datetime.now(UTC).strftime("%Y-%m-%d"))
    return rows


def build_parser() -> argparse.ArgumentParser:
    from worm_env.cli_common import Parser, positive

    ap = Parser(prog="python -m worm_pipe.benchmarks.best_known", description=__doc__.split("\n\n")[0])
    ap.add_argument("--twins", type=Path, default=None,
                    help="a `design_twins --out` folder (or one of twins synthesized by its commands)")
    ap.add_argument("--rescore", action="store_true",
                    help="only score every stored drive again on its true machine (after a change to the model); "
                         "needs no --twins")
    ap.add_argument("--evals", type=positive(int, allow_zero=True), default=6400,
                    help="CMA-ES evaluations per knot count (default 6400, the default design's; 0: only score "
                         "the drives the folder holds)")
    ap.add_argument("--knots", type=positive(int), nargs="+", default=list(KNOTS), help="knot counts searched")
    ap.add_argument("--seed", type=positive(int, allow_zero=True), default=0, help="CMA-ES seed (default 0)")
    ap.add_argument("--store", type=Path, default=None, help=f"the store (default: the committed one, {STORE.name})")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.rescore:
        return _rescore_main(args)
    if args.twins is None:
        ap.error("--twins is required (or --rescore)")
    if not args.twins.is_dir():
        ap.error(f"--twins: {args.twins} is not a folder")
    twins = twin_folders(args.twins)
    if not twins:
        ap.error(f"--twins: {args.twins} holds no twin (<cell>__<condition>__s<seed>/true_machine.yaml) with a "
                 "config of its true machine")
    store, t0, rows = load_store(args.store), time.perf_counter(), []
    for cell, data in twins:
        rows.append(improve(cell, data, store, args.evals, args.seed, tuple(args.knots),
                            progress=lambda m: print(m, file=sys.stderr, flush=True)))
        save_store(store, args.store)  # after every twin: an interrupted search keeps what it found
    if args.json:
        print(json.dumps({"rows": rows, "wall_s": time.perf_counter() - t0, "store": str(args.store or STORE)}))
        return 0
    print("| twin | stored before (mm/s) | best known now (mm/s) | at (Hz) | found by |\n|---|---|---|---|---|")
    for r in rows:
        before = "" if r["stored_before_m_s"] is None else f"{1e3 * r['stored_before_m_s']:.2f}"
        print(f"| {r['twin']} | {before} | {1e3 * r['best_m_s']:.2f} | {r['frequency_hz']:.0f} | {r['found_by']} |")
    return 0


def _rescore_main(args) -> int:
    from worm_env.cli_common import run_main
    from worm_env.errors import InputError

    def body() -> int:
        store = load_store(args.store)
        if not store:
            raise InputError(f"the store {args.store or STORE} holds no drive")
        rows = rescore(store, progress=lambda m: print(m, file=sys.stderr, flush=True))
        save_store(store, args.store)
        if args.json:
            print(json.dumps({"rescored": rows, "store": str(args.store or STORE)}))
            return 0
        print("| twin | stored (mm/s) | now (mm/s) |\n|---|---|---|")
        for r in rows:
            print(f"| {r['twin']} | {1e3 * r['before_m_s']:.4f} | {1e3 * r['now_m_s']:.4f} |")
        return 0

    return run_main("best_known", body)


if __name__ == "__main__":
    sys.exit(main())
