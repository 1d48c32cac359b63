"""``python -m worm_pipe.benchmarks.design_twins --out DIR``: issue 9's targets for `worm-design`, on lab twins.

Per effect cell (the vocabulary of :mod:`worm_pipe.sysid.matrix`, noisy voltage unless ``--condition``)
and seed: ``worm-sysid synth`` (the independent oracle integrator) and ``worm-design --quick`` as
subprocesses, exactly as a user types them; the same design stages on the dataset's NOMINAL machine (same budget, no
identification); on the twin's TRUE machine (``true_machine.yaml``, which the design never sees) the
tuned sine and the CMA-ES trajectory optimum (scored against the faster of that and the store's
fastest drive known on the same true machine, `best_known`: the search is stochastic). Every drive is
scored on the true machine by the project's evaluator (``worm_pipe.agents.baselines.evaluate_tables``);
the written drive and the true machine's tuned sine are confirmed by the oracle integrator too. A
Prandtl-Ishlinskii twin's stack has no config term, so its true machine exists only in the oracle:
there the drives are scored by the oracle alone and the sine is tuned by the oracle on a coarse grid
(no true trajectory optimum).

``--rounds 2``: the loop's next turn. Each written drive is measured on the twin's true machine (a
run of it by the oracle, ``worm-sysid synth --drive``) and the design runs again on all the runs;
that round's row adds the fit's own model on the drive's run at the truth (`drive_fidelity`).

Resumable: every stage writes its JSON next to the dataset and is skipped when that file exists
(``--collect`` only tabulates). Writes ``design_twins.json`` and ``design_twins.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from worm_pipe.benchmarks import best_known
from worm_pipe.sysid.matrix import CONDITIONS, EFFECT_CELLS, cell_commands, pi_plays

CONDITION = "noisy"  # the sysid matrix's noisy voltage column
TARGETS = {"vs_sine_true": 0.95, "vs_optimum_true": 0.9, "within_prediction": 0.2, "vs_nominal_design": 1.5}
ORACLE_SINE_GRID = 7  # frequencies of the oracle's sine search on a twin with no config of its stack


# ---------------------------------------------------------------- scoring (pure, tested)


def _ratio(num: float | None, den: float | None, target: float) -> dict:
    """`worm_env.metrics.speed_ratio` with its target: met only where the ratio is defined."""
    from worm_env.metrics import speed_ratio

    if num is None or den is None:
        return {"value": None, "target": target, "met": None, "why": "not measured"}
    r = speed_ratio(num, den)
    out = {"value": r.value, "target": target, "met": None if r.value is None else bool(r.value >= target)}
    if r.value is None:
        out["why"] = r.why
    return out


def prediction_check(true_speed: float, predicted: float, interval: list[float]) -> dict:
    """Is the true reward speed inside the predicted interval, or within +-20 % of the prediction?"""
    lo, hi = interval
    rel = (true_speed - predicted) / abs(predicted) if predicted else float("inf")
    inside = bool(lo <= true_speed <= hi)
    near = bool(abs(rel) <= TARGETS["within_prediction"])
    return {"true_m_s": true_speed, "predicted_m_s": predicted, "interval_m_s": [lo, hi], "relative_error": rel,
            "inside_interval": inside, "within_20_percent": near, "met": inside or near}


def score_twin(designed: float | None, sine_true: float | None, optimum_true: float | None,
               nominal_designed: float | None, predicted: float, interval: list[float], effect: bool) -> dict:
    """The issue's four targets for one twin, from reward speeds (m/s) on the true machine."""
    out = {
        "vs_sine_true": _ratio(designed, sine_true, TARGETS["vs_sine_true"]),
        "vs_optimum_true": _ratio(designed, optimum_true, TARGETS["vs_optimum_true"]),
        "prediction": (prediction_check(designed, predicted, interval) if designed is not None
                       else {"met": None, "why": "not measured"}),
    }
    if effect:
        out["vs_nominal_design"] = _ratio(designed, nominal_designed, TARGETS["vs_nominal_design"])
        out["vs_nominal_design"]["best_known"] = best_known_ratio(designed, sine_true, optimum_true, nominal_designed)
    return out


def best_known_ratio(designed, sine_true, optimum_true, nominal_designed) -> dict:
    """What the 1.5x target allows on this twin: the fastest drive known on the true machine (the
    designed drive, the true sine, the true optimum) over the nominal design. Below the target, no
    drive known could meet it, so a miss says more about the twin than about the design. It is a
    lower bound on the true ceiling: the true optimum comes from a finite search."""
    known = [v for v in (designed, sine_true, optimum_true) if v is not None]
    return _ratio(max(known) if known else None, nominal_designed, TARGETS["vs_nominal_design"])


def summarise(rows: list[dict]) -> dict:
    """Per target: how many twins met it, out of those where it was measured (met is not None), and how
    many ratios `speed_ratio` left undefined (a speed <= 0)."""
    out = {"twins": len(rows), "done": sum("targets" in r for r in rows)}
    for key in (*TARGETS, "prediction"):
        if key == "within_prediction":
            continue
        res = [r["targets"][key] for r in rows if "targets" in r and key in r["targets"]]
        out[key] = {"met": sum(v["met"] is True for v in res), "measured": sum(v["met"] is not None for v in res),
                    "undefined": sum(v["met"] is None and v.get("why") != "not measured" for v in res)}
    best = [r["targets"]["vs_nominal_design"].get("best_known") for r in rows
            if "targets" in r and "vs_nominal_design" in r["targets"]]
    out["vs_nominal_design"]["attainable"] = sum(b is not None and b["met"] is True for b in best)
    return out


# ---------------------------------------------------------------- the true machine


def oracle_rates(truth, table, freq: float, pi=None) -> dict:
    """Reward speed and speed of a periodic drive on the oracle integrator, on the evaluator's window
    (`worm_pipe.agents.baselines.SETTLE_S`, `WINDOW_S`, `EVAL_DT`): an independent check of the evaluator."""
    import jax.numpy as jnp
    import numpy as np

    from worm_env.core import whole_period_step
    from worm_env.metrics import MICRO, reward_um
    from worm_env.waveforms import sample_table
    from worm_pipe.agents.baselines import EVAL_DT, SETTLE_S, WINDOW_S
    from worm_pipe.sysid.oracle import simulate_event_driven
    from worm_pipe.sysid.synth import MAX_DT

    n_settle, n_window = round(SETTLE_S / EVAL_DT), round(WINDOW_S / EVAL_DT)
    step = float(whole_period_step(freq, EVAL_DT, n_window))  # whole periods, as the evaluator measures
    cmd = np.asarray(sample_table(jnp.asarray(np.asarray(table, float)), freq, step, n_settle + n_window))
    ref = simulate_event_driven(truth.flat, cmd, step, max_dt=MAX_DT, pi_hysteresis=pi)
    advance = float(np.mean(ref.x[-1] - ref.x[n_settle]))
    regress = float(np.sum(ref.back[-1] - ref.back[n_settle]))
    t = n_window * step
    return {"frequency_hz": float(freq), "speed_m_s": advance / t,
            "reward_speed_m_s": float(reward_um(advance, regress)) / MICRO / t}


def _drive_dict(d) -> dict:
    return {"method": d.method, "frequency_hz": d.frequency_hz, "table": [float(v) for v in d.table]}


def true_references(data: Path, cell: str, budget, seed: int) -> dict:
    """The tuned sine and the trajectory optimum of the TRUE machine (the oracles the design never sees)."""
    import numpy as np

    from worm_env.config import load_machine
    from worm_env.trusted import trusted_band_hz
    from worm_env.waveforms import shape_table
    from worm_pipe.design import pipeline

    true = load_machine(data / "true_machine.yaml")
    band = trusted_band_hz(true)
    pi = pi_plays(cell)
    if pi is None:
        sine = pipeline.tuned_sine(true, band, budget.sine_grid)
        opt = pipeline.trajectory_optimum(true, band, budget.trajopt_evals, seed, [sine], budget.trajopt_starts)
        return {"band": list(band), "sine": _drive_dict(sine), "optimum": _drive_dict(opt)}
    table = shape_table("sine", true.flat["actuator.v_min"], true.flat["actuator.v_max"])
    grid = []
    for f in np.geomspace(band[0], band[1], ORACLE_SINE_GRID):
        try:
            grid.append(oracle_rates(true, table, f, pi))
        except RuntimeError as exc:  # the oracle's cap on mode changes: that frequency is not scored
            grid.append({"frequency_hz": float(f), "error": str(exc)})
    scored = [r for r in grid if "error" not in r]
    if not scored:
        raise RuntimeError("the oracle scored no sine frequency of the true machine")
    best = max(scored, key=lambda r: r["reward_speed_m_s"])
    return {"band": list(band), "sine": {"method": "sine_tuned_by_oracle", "frequency_hz": best["frequency_hz"],
                                         "table": table.tolist()}, "oracle_sine_grid": grid, "optimum": None}


def nominal_design(data: Path, budget, seed: int) -> dict:
    """The same design stages on the dataset's nominal machine (no identification, no uncertainty)."""
    from worm_pipe.design import pipeline
    from worm_pipe.eval.payoff import nominal_of

    res = pipeline.design(nominal_of(data), {}, budget, seed, lambda msg: print(f"  nominal: {msg}", file=sys.stderr))
    return {"best": _drive_dict(res["best"]), "band": list(res["band"])}


# ---------------------------------------------------------------- one twin


def _paths(out: Path, cell: str, seed: int, runs: int, samples: int, condition: str = CONDITION) -> dict:
    synth, _ = cell_commands(out, cell, condition, seed, runs, samples)
    return _stage_paths(synth, Path(synth[synth.index("--out") + 1]))


def _stage_paths(synth: list[str], data: Path) -> dict:
    stages = {k: Path(f"{data}_{k}.json") for k in ("nominal", "true", "speeds", "held", "score", "fidelity")}
    return {"synth": synth, "data": data, "design": Path(f"{data}_design"), **stages}


def _round_paths(first: dict, k: int, played: list[Path]) -> dict:
    """Round k's twin: the first round's synth command into ``<data>_r<k>``, with every drive designed
    so far played as one more run each (``--drive``): the user measured the designs on the machine."""
    data = Path(f"{first['data']}_r{k}")
    synth = list(first["synth"])
    synth[synth.index("--out") + 1] = str(data)
    for f in played:
        synth += ["--drive", str(f)]
    return _stage_paths(synth, data)


def _stage(path: Path, make) -> dict:
    """Load a stage's JSON, or compute and write it (the resume rule)."""
    if path.exists():
        return json.loads(path.read_text())
    res = make()
    path.write_text(json.dumps(res, indent=1))
    return res


def _cmd(args: list[str]) -> None:
    p = subprocess.run(args, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(((p.stderr or p.stdout).strip().splitlines() or ["failed"])[-1])


def _designed_drive(ps: dict, quick: bool) -> tuple[dict, dict]:
    """Run worm-design (a subprocess) unless its drive.json exists; (drive.json, model discrepancy)."""
    from worm_env.config import load_machine
    from worm_pipe.design import pipeline

    if not (ps["design"] / "drive.json").exists():
        _cmd([sys.executable, "-m", "worm_pipe.design.cli", str(ps["data"]), "--out", str(ps["design"]),
              "--no-progress", *(["--quick"] if quick else [])])
    js = json.loads((ps["design"] / "drive.json").read_text())
    if "model_discrepancy" in js:
        return js, js["model_discrepancy"]
    # a design written before the discrepancy term: measure it from its identify outputs (no re-design)
    rep = json.loads((ps["design"] / "identify" / "report.json").read_text())
    cfg = load_machine(ps["design"] / "identify" / "calibrated.yaml")
    return js, pipeline.model_discrepancy(cfg, ps["data"], rep["validation_runs"])


def _on_true(data: Path, cell: str, drives: dict, oracle: tuple[str, ...]) -> dict:
    """Reward speed of each named drive on the true machine: evaluator (unless PI) and oracle for `oracle`."""
    import numpy as np

    from worm_env.config import load_machine
    from worm_pipe.agents.baselines import evaluate_table

    true = load_machine(data / "true_machine.yaml")
    pi = pi_plays(cell)
    out = {}
    for name, d in drives.items():
        if d is None:
            continue
        table = np.asarray(d["table"], float)
        row = {"frequency_hz": d["frequency_hz"]}
        if pi is None:
            row["evaluator"] = evaluate_table(true, table, d["frequency_hz"])["reward_speed_m_s"]
        if name in oracle or pi is not None:
            try:
                row["oracle"] = oracle_rates(true, table, d["frequency_hz"], pi)["reward_speed_m_s"]
            except RuntimeError as exc:  # e.g. the event-driven oracle's cap on mode changes
                row["oracle"], row["oracle_error"] = None, str(exc)
        out[name] = row
    return out


def _out_of_band(drives: dict, hi: float) -> dict:
    """Each drive's swing power above the true band's top (`worm_env.waveforms.out_of_band_fraction`):
    the designs and optima of earlier code were not cut to the band."""
    from worm_env.waveforms import out_of_band_fraction

    return {k: out_of_band_fraction(d["table"], d["frequency_hz"], hi) for k, d in drives.items() if d}


def _stored_on_true(data: Path) -> dict | None:
    """The store's fastest known drive for this twin's true machine (`best_known`), scored on it now by
    the evaluator; None when the store has none for this machine."""
    import numpy as np

    from worm_env.config import load_machine
    from worm_pipe.agents.baselines import evaluate_table

    true = load_machine(data / "true_machine.yaml")
    entry = best_known.stored_drive(best_known.load_store(), true.flat)
    if entry is None:
        return None
    speed = evaluate_table(true, np.asarray(entry["table"], float), entry["frequency_hz"])["reward_speed_m_s"]
    return {"frequency_hz": entry["frequency_hz"], "evaluator": speed, "found_by": entry["found_by"],
            "found": entry["found"]}


def held_diagnosis(design_dir: Path, data: Path, designed: dict) -> dict:
    """The written drive on the calibrated machine with only the parameters no Jacobian fitted (held at
    nominal, or set by the stack's profile) set to the true values: how much of the prediction's miss
    they explain."""
    import numpy as np

    from worm_env.config import load_machine
    from worm_pipe.agents.baselines import evaluate_table

    rep = json.loads((design_dir / "identify" / "report.json").read_text())
    cal, true = load_machine(design_dir / "identify" / "calibrated.yaml"), load_machine(data / "true_machine.yaml")
    unfitted = {**rep.get("held_at_nominal", {}), **rep.get("stack_profile", {})}  # no Jacobian fitted these
    held = sorted(k for k in unfitted if k in true.flat and true.flat[k] != cal.flat.get(k))
    machine = cal.with_values({k: true.flat[k] for k in held})
    speed = evaluate_table(machine, np.asarray(designed["table"], float), designed["frequency_hz"])["reward_speed_m_s"]
    return {"held_set_to_true": {k: [cal.flat.get(k), true.flat[k]] for k in held}, "reward_speed_m_s": speed}


TIGHT_TOLERANCES = {"rtol": 1e-13, "atol_v": 1e-13}  # the oracle's check on its own solver (defaults 1e-10, 1e-12)


def drive_fidelity(data: Path, cell: str, drive_csv: Path, n_samples: int) -> dict:
    """The model identify fits (`fit.Model` at the fit's step, `synth.MAX_DT`, and at a quarter of it)
    at the TRUE machine against the oracle, on a run of the drive in ``drive_csv`` with no noise, driven
    as identify drives a run that records its command (the amplifier's exact limit over every sub-step,
    `voltage.amplifier`): how well the fit's own integrator could reproduce that run even with every
    parameter right. Beside it, the oracle against itself with its knots on a 4x finer grid and with
    its solver's tolerances at 1e-13 (`TIGHT_TOLERANCES`): how converged the truth is."""
    import dataclasses

    import numpy as np

    from worm_env.config import load_machine
    from worm_env.waveforms import load_waveform_csv
    from worm_pipe.sysid import voltage
    from worm_pipe.sysid.fit import Model, RunData, predictions
    from worm_pipe.sysid.metrics import rmse_offset_free
    from worm_pipe.sysid.oracle import simulate_event_driven
    from worm_pipe.sysid.synth import DT, MAX_DT, played

    if pi_plays(cell) is not None:
        return {"skipped": "the Prandtl-Ishlinskii stack has no term in the fit's model"}
    true = load_machine(data / "true_machine.yaml")
    cmd = played(*load_waveform_csv(drive_csv), n_samples, true.flat["actuator.v_min"], true.flat["actuator.v_max"])
    ref = simulate_event_driven(true.flat, cmd, DT, max_dt=MAX_DT)
    fine = simulate_event_driven(true.flat, cmd, DT, max_dt=MAX_DT / 4)
    tight = simulate_event_driven(true.flat, cmd, DT, max_dt=MAX_DT, **TIGHT_TOLERANCES)
    # offsets are not errors: identify removes them too
    out = {"drive": str(drive_csv), "samples": n_samples, "oracle_rmse_m_quarter_grid": rmse_offset_free(ref.x, fine.x),
           "oracle_rmse_m_tight_tolerances": rmse_offset_free(ref.x, tight.x)}
    blank = RunData("drive", np.zeros(n_samples), np.zeros((n_samples, 2)), np.ones((n_samples, 2)), DT)
    for key, step in (("rmse_m_fit_step", MAX_DT), ("rmse_m_quarter_step", MAX_DT / 4)):
        model = Model(true, [], DT, max_dt=step)
        at, sub = voltage.amplifier(cmd, true.flat, DT, model.n_sub)
        x = predictions(model, np.zeros(0), [dataclasses.replace(blank, volt=at, sub=sub)])[0]
        out[key] = rmse_offset_free(ref.x, x)
    return out


def _combined_interval(js: dict, disc: dict) -> list[float]:
    lo, hi = js.get("predicted_interval_parameters_m_s", js["predicted_interval_m_s"])
    half = disc["relative"] * abs(js["predicted_reward_speed_m_s"])
    return [lo - half, hi + half]


def run_twin(out: Path, cell: str, seed: int, runs: int, samples: int, quick: bool, collect: bool,
             condition: str = CONDITION, rounds: int = 1) -> list[dict]:
    """Every stage of one twin (each skipped when its file exists), then its scores; one row a round.

    Round k > 1 measures the designs of the rounds before it on the twin's true machine (by the oracle,
    through ``worm-sysid synth --drive``, with the same acquisition) and designs again from all the
    runs: what a user does who plays the written drive and adds its run to the data. The true
    references and the nominal design are the first round's (the same true machine)."""
    first = _paths(out, cell, seed, runs, samples, condition)
    rows: list[dict] = []
    played: list[Path] = []
    for k in range(1, rounds + 1):
        ps = first if k == 1 else _round_paths(first, k, played)
        try:
            rows.append(_run_round(ps, first, cell, seed, quick, collect, k, played[-1] if played else None, samples))
        except RuntimeError as exc:  # a round's failure ends this twin, and keeps the rounds before it
            rows.append({"cell": cell, "seed": seed, "round": k, "error": str(exc)})
        if "targets" not in rows[-1]:
            break
        played.append(ps["design"] / "drive.csv")
    return rows


def _run_round(ps: dict, first: dict, cell: str, seed: int, quick: bool, collect: bool, k: int,
               measured: Path | None, samples: int) -> dict:
    """One round of one twin: synth, worm-design, and the scores on the true machine; ``measured``, the
    newest drive played into this round's runs (None in round 1)."""
    from worm_env.waveforms import load_waveform_csv
    from worm_pipe.design import pipeline

    row: dict = {"cell": cell, "seed": seed, "round": k, "effect": EFFECT_CELLS[cell][0],
                 "commands": [" ".join(ps["synth"])]}
    if collect and not ps["speeds"].exists():  # --collect never runs a heavy stage
        return {**row, "error": "not run"}
    budget = pipeline.QUICK if quick else pipeline.DEFAULT
    t0 = time.perf_counter()
    if not (ps["data"] / "true_machine.yaml").exists():
        _cmd([sys.executable, "-m", "worm_pipe.sysid.cli", *ps["synth"][1:]])
    js, disc = _designed_drive(ps, quick)
    row["commands"].append(f"worm-design {ps['data']} --out {ps['design']}{' --quick' if quick else ''}")
    table, period = load_waveform_csv(ps["design"] / "drive.csv")
    designed = {"method": js["method"], "frequency_hz": 1.0 / period, "table": table.tolist()}
    effect = row["effect"] != "none"
    nominal = _stage(first["nominal"], lambda: nominal_design(first["data"], budget, seed)) if effect else None
    true = _stage(first["true"], lambda: true_references(first["data"], cell, budget, seed))
    drives = {"designed": designed, "sine_true": true["sine"], "optimum_true": true["optimum"],
              "nominal_design": nominal and nominal["best"]}
    speeds = _stage(ps["speeds"], lambda: _on_true(ps["data"], cell, drives, oracle=("designed", "sine_true")))
    held = _stage(ps["held"], lambda: held_diagnosis(ps["design"], ps["data"], designed))
    if measured is not None:  # the newest measured design: could the fit's model reproduce it?
        row["fit_model_on_drive"] = _stage(ps["fidelity"], lambda: drive_fidelity(ps["data"], cell, measured, samples))
    key = "oracle" if pi_plays(cell) is not None else "evaluator"
    get = lambda name: speeds[name][key] if name in speeds else None  # noqa: E731
    stored = _stored_on_true(ps["data"]) if key == "evaluator" else None  # scored afresh: the store grows
    optimum, optimum_from = best_known.reference_optimum(get("optimum_true"), stored and stored["evaluator"])
    interval = _combined_interval(js, disc)
    row.update(
        identified=js["effect"], method=js["method"], frequency_hz=js["frequency_hz"], scored_by=key,
        predicted_m_s=js["predicted_reward_speed_m_s"], interval_m_s=interval, discrepancy=disc["relative"],
        interval_parameters_m_s=js.get("predicted_interval_parameters_m_s", js["predicted_interval_m_s"]),
        on_true=speeds, band_true_hz=true["band"], calibrated_with_true_held=held,
        best_known_true=stored, optimum_reference={"m_s": optimum, "from": optimum_from},
        out_of_band_power=_out_of_band(drives, true["band"][1]),
        oracle_vs_sine_true=_ratio(speeds["designed"].get("oracle"), speeds["sine_true"].get("oracle"),
                                   TARGETS["vs_sine_true"]),
        targets=score_twin(get("designed"), get("sine_true"), optimum, get("nominal_design"),
                           js["predicted_reward_speed_m_s"], interval, effect),
        seconds=time.perf_counter() - t0, design_s=js.get("seconds"),
    )
    ps["score"].write_text(json.dumps(row, indent=1))
    return row


# ---------------------------------------------------------------- table and command


def _fmt(r: dict | None) -> str:
    if not r or r.get("why") == "not measured":
        return "n/a" if not r else "not measured"
    if r.get("value") is None:
        return f"undefined ({r.get('why', '')})"
    return f"{r['value']:.2f} {'yes' if r['met'] else 'NO'}"


def _mm(v) -> str:
    return "" if v is None else f"{1e3 * v:.2f}"


def _fidelity(f: dict | None) -> str:
    if not f:
        return ""
    if "skipped" in f:
        return "n/a"
    own = [f"{label} {1e9 * f[key]:.0f}" for key, label in
           (("oracle_rmse_m_quarter_grid", "oracle on a 4x finer grid"), ("oracle_rmse_m_tight_tolerances", "at 1e-13"))
           if key in f]
    own = f" ({'; '.join(own)})" if own else ""
    return f"{1e9 * f['rmse_m_fit_step']:.0f} / {1e9 * f['rmse_m_quarter_step']:.0f}{own}"


def _stored_mark(r: dict) -> str:
    """Marks a twin scored against the store's drive (`best_known`) rather than its own run's search."""
    ref = r.get("optimum_reference") or {}
    return f" (stored {_mm(ref['m_s'])})" if ref.get("from") == "stored" else ""


def table(rows: list[dict]) -> str:
    lines = ["| twin | identified | written | designed on true (mm/s) | oracle (mm/s) | predicted [interval] (mm/s) | "
             "discrepancy | calibrated, held values true (mm/s) | true / predicted - 1 | vs true sine (>= 0.95) | "
             "vs true optimum (>= 0.9) | "
             "vs nominal design (>= 1.5) | best known on true vs nominal design | fit's model on the measured "
             "design, at the truth (nm RMS, fit step / a quarter) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        twin = f"{r['cell']} s{r['seed']}" + (f" round {r['round']}" if r.get("round", 1) > 1 else "")
        if "targets" not in r:
            lines.append(f"| {twin} | error: {r.get('error')} | | | | | | | | | | | | |")
            continue
        t, d = r["targets"], r["on_true"]["designed"]
        oracle = "failed" if d.get("oracle_error") else _mm(d.get("oracle"))
        lo, hi = r["interval_m_s"]
        pred = t["prediction"]
        lines.append(
            f"| {twin} | {r['identified']} | {r['method']} {r['frequency_hz']:.0f} Hz | "
            f"{_mm(d.get('evaluator'))} | {oracle} | {_mm(r['predicted_m_s'])} [{_mm(lo)}, {_mm(hi)}] | "
            f"{100 * r['discrepancy']:.2f} % | {_mm(r['calibrated_with_true_held']['reward_speed_m_s'])} | "
            f"{100 * pred['relative_error']:+.0f} % {'yes' if pred['met'] else 'NO'} | {_fmt(t['vs_sine_true'])} | "
            f"{_fmt(t['vs_optimum_true'])}{_stored_mark(r)} | {_fmt(t.get('vs_nominal_design'))} | "
            f"{_fmt((t.get('vs_nominal_design') or {}).get('best_known'))} | "
            f"{_fidelity(r.get('fit_model_on_drive'))} |")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    from worm_env.cli_common import Parser, positive

    ap = Parser(prog="python -m worm_pipe.benchmarks.design_twins",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder for the twins, their designs and the table")
    ap.add_argument("--effects", nargs="+", choices=list(EFFECT_CELLS), default=list(EFFECT_CELLS),
                    help="cells of the sysid matrix (default: all)")
    ap.add_argument("--seeds", type=positive(int, allow_zero=True), nargs="+", default=[0],
                    help="twin seeds (default 0)")
    ap.add_argument("--runs", type=positive(int), default=3, help="runs per dataset (default 3)")
    ap.add_argument("--samples", type=positive(int), default=2000, help="samples per run (default 2000)")
    ap.add_argument("--quick", action="store_true", help="worm-design --quick budgets (and the same for the rest)")
    ap.add_argument("--condition", choices=list(CONDITIONS), default=CONDITION,
                    help="the twins' voltage channel, a column of the sysid matrix (default %(default)s; "
                         "noisy_command: the same channel with the generator's command recorded)")
    ap.add_argument("--rounds", type=positive(int), default=1,
                    help="design rounds per twin (default 1); round k > 1 adds a run of each earlier round's "
                         "drive, measured on the true machine (worm-sysid synth --drive), and designs again")
    ap.add_argument("--collect", action="store_true", help="only tabulate the twins whose heavy stages are done")
    ap.add_argument("--json", action="store_true", help="print the summary as JSON")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.runs < 2:
        ap.error(f"--runs {args.runs}: identify needs at least 2 (one to fit, one to validate)")
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows: list[dict] = []
    for seed in args.seeds:
        for cell in args.effects:
            print(f"design_twins: {cell} seed {seed} [{time.perf_counter() - t0:.0f} s]", file=sys.stderr, flush=True)
            rows.extend(run_twin(args.out, cell, seed, args.runs, args.samples, args.quick, args.collect,
                                 args.condition, args.rounds))
            summ = _write(args.out, rows, t0, args)
    summ = _write(args.out, rows, t0, args)
    print(json.dumps(summ) if args.json else table(rows))
    return 0


def _write(out: Path, rows: list[dict], t0: float, args) -> dict:
    """The first round's summary at the top (as with one round), each later round's under ``rounds``."""
    by_round = {k: [r for r in rows if r.get("round", 1) == k] for k in range(1, args.rounds + 1)}
    summ = {**summarise(by_round[1]), "wall_s": time.perf_counter() - t0, "runs": args.runs, "samples": args.samples,
            "quick": args.quick, "condition": args.condition}
    if args.rounds > 1:
        summ["rounds"] = {str(k): summarise(v) for k, v in by_round.items()}
    (out / "design_twins.json").write_text(json.dumps({"summary": summ, "rows": rows}, indent=1))
    (out / "design_twins.md").write_text(table(rows) + "\n\n" + json.dumps(summ) + "\n")
    return summ


if __name__ == "__main__":
    sys.exit(main())
