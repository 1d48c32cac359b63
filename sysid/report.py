"""Identification report writer: ``report.json`` with the docs/formats.md, report.json keys and ``report.md``.

The JSON is strict: every value is plain JSON (numpy scalars and arrays, paths and tuples are
converted), and a NaN or infinite number anywhere raises ``ValueError`` naming where it is,
because a report with NaN in it is a bug upstream, not a result. ``error_before`` /
``error_after`` must carry ``rmse_m`` and ``nrmse`` and may carry more (EMPS adds
``relative_force_error``); extra top-level keys are allowed and come after the required ones.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: What an identification writes into its folder (identify and emps): `--overwrite` removes these and
#: keeps anything else there (worm_env.cli_common.clear_folder).
REPORT_OUTPUTS = ("report.json", "report.md", "calibrated*.yaml", "*.png")

REPORT_KEYS: tuple[str, ...] = (
    "dataset",
    "fit_runs",
    "validation_runs",
    "noise_floor_m",
    "error_before",
    "error_after",
    "effect",
    "evidence",
    "candidates",
    "params_before",
    "params_after",
)
ERROR_KEYS: tuple[str, ...] = ("rmse_m", "nrmse")
CANDIDATE_KEYS: tuple[str, ...] = ("effect", "nrmse", "bic", "accepted")


def to_jsonable(obj: Any, where: str = "report") -> Any:
    """Plain-JSON copy of ``obj``; raises ValueError on NaN/inf, TypeError on unknown types."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v, f"{where}.{k}") for k, v in obj.items()}
    if is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(asdict(obj), where)
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), where)
    if obj is None or isinstance(obj, (str, bool, np.bool_)):
        return bool(obj) if isinstance(obj, np.bool_) else obj
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if not math.isfinite(x):
            raise ValueError(f"{where} is {x}: report values must be finite")
        return x
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{where}: cannot write {type(obj).__name__} to JSON")


def build_report(
    *,
    dataset: str | Path,
    fit_runs: Sequence[str],
    validation_runs: Sequence[str],
    noise_floor_m: float,
    error_before: dict,
    error_after: dict,
    effect: str,
    evidence: str,
    candidates: Sequence[dict],
    params_before: dict,
    params_after: dict,
    **extra: Any,
) -> dict:
    """Assemble and check a report dict (required keys first, in the documented order, then extras)."""
    rep = {
        "dataset": str(dataset),
        "fit_runs": list(fit_runs),
        "validation_runs": list(validation_runs),
        "noise_floor_m": noise_floor_m,
        "error_before": dict(error_before),
        "error_after": dict(error_after),
        "effect": effect,
        "evidence": evidence,
        "candidates": [dict(c) for c in candidates],
        "params_before": dict(params_before),
        "params_after": dict(params_after),
    }
    rep.update(extra)
    rep = to_jsonable(rep)
    validate_report(rep)
    return rep


def validate_report(rep: dict) -> None:
    """Raise ValueError when ``rep`` breaks the docs/formats.md, report.json contract."""
    missing = [k for k in REPORT_KEYS if k not in rep]
    if missing:
        raise ValueError(f"report lacks key(s): {', '.join(missing)}")
    for key in ("error_before", "error_after"):
        lacks = [k for k in ERROR_KEYS if k not in rep[key]]
        if lacks:
            raise ValueError(f"report {key} lacks {', '.join(lacks)}")
    if not isinstance(rep["effect"], str) or not rep["effect"]:
        raise ValueError("report effect must be a non-empty string")
    if not isinstance(rep["evidence"], str):
        raise ValueError("report evidence must be a sentence (string)")
    accepted = []
    for i, c in enumerate(rep["candidates"]):
        if set(c) != set(CANDIDATE_KEYS):
            raise ValueError(
                f"candidates[{i}] must have exactly the keys {', '.join(CANDIDATE_KEYS)}, got {sorted(c)}"
            )
        if c["accepted"]:
            accepted.append(c["effect"])
    if rep["effect"] == "none":
        if accepted:
            raise ValueError(f"effect is 'none' but candidate(s) {accepted} are marked accepted")
    elif rep["candidates"] and accepted != [rep["effect"]]:
        raise ValueError(f"effect {rep['effect']!r} must be the one accepted candidate, accepted: {accepted}")
    to_jsonable(rep)  # finiteness


def write_json(rep: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(to_jsonable(rep), indent=2, allow_nan=False)
    path.write_text(text + "\n", encoding="utf-8")
    return path


def _fmt(x: Any) -> str:
    if isinstance(x, bool):
        return "yes" if x else ""
    if isinstance(x, float):
        return f"{x:.6g}"
    return str(x)


def _params_table(before: dict, after: dict) -> list[str]:
    names = list(dict.fromkeys([*before, *after]))
    lines = ["| parameter | before | after |", "|---|---|---|"]
    for n in names:
        lines.append(f"| {n} | {_fmt(before.get(n, ''))} | {_fmt(after.get(n, ''))} |")
    return lines


def render_markdown(
    rep: dict, plots: Sequence[tuple[str, str]] = (), title: str = "Identification report", notes: str = ""
) -> str:
    """Readable report: summary, errors, candidate table, parameters, plots as relative links."""
    eb, ea = rep["error_before"], rep["error_after"]
    lines = [f"# {title}", "", f"Dataset: `{rep['dataset']}`", ""]
    lines += [
        f"- fit runs: {', '.join(rep['fit_runs'])}",
        f"- validation runs: {', '.join(rep['validation_runs'])}",
    ]
    floor = f"- noise floor: {_fmt(rep['noise_floor_m'])} m"
    if rep.get("effective_floor_m") is not None:  # identify's; EMPS has no voltage noise in it
        floor += f" (positions); effective floor {_fmt(rep['effective_floor_m'])} m (with the voltage noise)"
    lines += [floor, f"- accepted effect: **{rep['effect']}**"]
    lines += [f"- evidence: {rep['evidence']}"]
    for key, what in (("missing_samples", "missing position samples (masked in the loss)"),
                      ("filled_voltage_samples", "empty voltage cells filled by interpolation")):
        counts = {k: v for k, v in (rep.get(key) or {}).items() if v}
        if counts:
            lines.append(f"- {what}: {sum(counts.values())} ({', '.join(f'{k}: {v}' for k, v in counts.items())})")
    lines.append("")
    if notes:
        lines += [notes.strip(), ""]
    lines += ["## Errors on the validation runs", "", "| metric | before | after |", "|---|---|---|"]
    for k in dict.fromkeys([*eb, *ea]):
        lines.append(f"| {k} | {_fmt(eb.get(k, ''))} | {_fmt(ea.get(k, ''))} |")
    lines += ["", "## Candidates", "", "| effect | validation nrmse | BIC | accepted |", "|---|---|---|---|"]
    for c in rep["candidates"]:
        lines.append(f"| {c['effect']} | {_fmt(c['nrmse'])} | {_fmt(c['bic'])} | {_fmt(c['accepted'])} |")
    lines += ["", "## Parameters", ""] + _params_table(rep["params_before"], rep["params_after"])
    if plots:
        lines += ["", "## Plots", ""]
        for caption, rel in plots:
            lines += [f"### {caption}", "", f"![{caption}]({rel})", ""]
    return "\n".join(lines).rstrip() + "\n"


def write_report(
    out_dir: str | Path,
    rep: dict,
    plots: Sequence[tuple[str, str | Path]] = (),
    title: str = "Identification report",
    notes: str = "",
) -> tuple[Path, Path]:
    """Write ``report.json`` and ``report.md`` into ``out_dir``; plot paths become relative links."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    validate_report(rep)
    rel = []
    for caption, p in plots:
        p = Path(p)
        try:
            p = p.resolve().relative_to(out.resolve())
        except ValueError:
            pass
        rel.append((caption, p.as_posix()))
    jpath = write_json(rep, out / "report.json")
    mpath = out / "report.md"
    mpath.write_text(render_markdown(rep, rel, title, notes), encoding="utf-8")
    return jpath, mpath
