"""The sweep's outputs: the tidy table (CSV + Parquet), the best machine and its drive, the plots.

One row per trial: `trial_id`, `seed`, one column per swept name, one per metric
(`worm_pipe.sweep.methods.METRICS`), `seconds`, `status` (ok | error | early_stopped | unfinished), `error`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from worm_pipe.sweep import methods
from worm_pipe.sweep.spec import SweepSpec
from worm_pipe.sweep.trial import point_of, read_marker, trial_key

BASE_COLUMNS = ("trial_id", "seed")
TAIL_COLUMNS = ("seconds", "status", "error")


def _error_line(error: Any) -> str:
    """The cause of a Tune error in one line (Tune wraps it with a traceback)."""
    cause = getattr(error, "cause", None) or error
    text = str(cause).strip().splitlines()
    return " ".join(text[-1].split()) if text else type(cause).__name__


def row_of(spec: SweepSpec, out: Path, config: dict, metrics: dict, error: Any) -> dict[str, Any]:
    """One table row from a Tune result (config, last metrics, error) and the trial's marker."""
    values, seed = point_of(config, spec.seeds)
    marker = read_marker(out, trial_key(values, seed)) or {}
    recorded = marker.get("metrics", {}) if marker.get("status") == "ok" else {}
    row: dict[str, Any] = {"trial_id": marker.get("trial_id", metrics.get("trial_id", "")), "seed": seed}
    row.update({name: values.get(name) for name in spec.swept})
    row.update({k: float(recorded.get(k, metrics.get(k, math.nan))) for k in methods.METRICS})
    row["seconds"] = float(marker.get("seconds", metrics.get("seconds", math.nan)))
    if error is not None or marker.get("status") == "error":
        row["status"], row["error"] = "error", marker.get("error") or _error_line(error)
    elif marker.get("status") == "ok":
        row["status"], row["error"] = "ok", ""
    else:
        row["status"] = "early_stopped" if metrics.get("timesteps") is not None else "unfinished"
        row["error"] = ""
    return row


def config_of(result) -> dict:
    """A Tune result's trial config; a failed trial restored by --resume has none in its result,
    Tune's `params.json` in the trial's folder has it."""
    if result.config:
        return result.config
    return json.loads((Path(result.path) / "params.json").read_text(encoding="utf-8"))


def build_table(spec: SweepSpec, out: Path, results) -> Any:
    """The table (a pandas DataFrame) of a Tune ResultGrid, sorted by trial id."""
    import pandas as pd

    rows = [row_of(spec, out, config_of(r), r.metrics or {}, r.error) for r in results]
    columns = [*BASE_COLUMNS, *spec.swept, *methods.METRICS, *TAIL_COLUMNS]
    return pd.DataFrame(rows, columns=columns).sort_values("trial_id", kind="stable").reset_index(drop=True)


def write_table(table, out: Path) -> None:
    table.to_csv(out / "results.csv", index=False)
    table.to_parquet(out / "results.parquet", index=False)


def best_row(table, metric: str, mode: str) -> dict[str, Any] | None:
    """The finished trial with the best finite objective (None when there is none)."""
    ok = table[(table["status"] == "ok") & np.isfinite(table[metric].astype(float))]
    if ok.empty:
        return None
    i = ok[metric].astype(float).idxmax() if mode == "max" else ok[metric].astype(float).idxmin()
    return ok.loc[i].to_dict()


def write_best(spec: SweepSpec, out: Path, best: dict[str, Any]) -> dict[str, str]:
    """The best trial's machine (YAML) and drive (waveform CSV), from its marker."""
    from worm_pipe.sweep.trial import split_values

    values = {name: best[name] for name in spec.swept}
    marker = read_marker(out, trial_key(values, int(best["seed"])))
    machine_v, _, _ = split_values(values)
    cfg = methods.with_values(spec.machine, machine_v)
    header = (f"best of worm-sweep {spec.name}: {spec.metric} = {best[spec.metric]:.6g} ({spec.mode}), "
              f"drive {spec.method} at {marker['frequency_hz']:.6g} Hz, trial {best['trial_id']}, seed {best['seed']}")
    m, d = methods.save_best(cfg, marker["drive_table"], marker["frequency_hz"], out, header)
    return {"machine": m.name, "drive": d.name}


def summary(spec: SweepSpec, table, best: dict | None, files: dict) -> dict[str, Any]:
    counts = {s: int((table["status"] == s).sum()) for s in ("ok", "error", "early_stopped", "unfinished")}
    clean = None if best is None else {k: (v.item() if hasattr(v, "item") else v) for k, v in best.items()}
    return {"name": spec.name, "trials": int(len(table)), **counts, "objective": spec.metric, "mode": spec.mode,
            "best": clean, "files": files}


def write_summary(out: Path, info: dict) -> None:
    (out / "summary.json").write_text(json.dumps(info, indent=2, default=str), encoding="utf-8")


# ---------------------------------------------------------------- plots


def plot_heatmap(spec: SweepSpec, table, path: Path) -> bool:
    """Objective over a 2-D grid (mean over seeds); False (no plot) unless the sweep is a 2-D grid."""
    if len(spec.grid) != 2 or spec.space:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (xn, xs), (yn, ys) = spec.grid.items()
    z = np.full((len(ys), len(xs)), np.nan)
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            sel = table[(table[xn] == x) & (table[yn] == y) & (table["status"] == "ok")][spec.metric].astype(float)
            z[i, j] = sel.mean() if len(sel) else np.nan
    fig, ax = plt.subplots(figsize=(1.6 + 1.2 * len(xs), 1.4 + 0.9 * len(ys)))
    im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(xs)), [f"{x:g}" if isinstance(x, int | float) else str(x) for x in xs])
    ax.set_yticks(range(len(ys)), [f"{y:g}" if isinstance(y, int | float) else str(y) for y in ys])
    for (i, j), v in np.ndenumerate(z):
        ax.text(j, i, "failed" if np.isnan(v) else f"{v:.4g}", ha="center", va="center", color="w", fontsize=8)
    ax.set_xlabel(xn)
    ax.set_ylabel(yn)
    fig.colorbar(im, ax=ax, label=spec.metric)
    ax.set_title(f"{spec.name}: {spec.metric} ({spec.method})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def pareto_front(power: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated points (less power, more speed), by increasing power."""
    order = np.lexsort((-speed, power))
    front, best = [], -np.inf
    for i in order:
        if speed[i] > best:
            front.append(i)
            best = speed[i]
    return np.asarray(front, int)


def plot_pareto(spec: SweepSpec, table, path: Path) -> bool:
    """Speed against electrical power, the Pareto front marked; False when no trial has a power."""
    ok = table[(table["status"] == "ok")]
    power, speed = ok["power_w"].to_numpy(float), ok["speed_m_s"].to_numpy(float)
    keep = np.isfinite(power) & np.isfinite(speed)
    if not keep.any():
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    power, speed = power[keep], speed[keep]
    front = pareto_front(power, speed)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.scatter(power, 1e3 * speed, s=18, color="0.6", label="trials")
    ax.step(power[front], 1e3 * speed[front], where="post", color="C3", marker="o", label="Pareto front")
    ax.set_xlabel("electrical power (W, charge energy C V |dV| per second)")
    ax.set_ylabel("speed (mm/s)")
    ax.set_title(f"{spec.name}: speed versus power ({spec.method})")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True
