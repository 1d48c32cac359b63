"""`worm-design`'s outputs: drive.csv (a waveform file), drive.json and report.md with plots."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from worm_env.config import MachineConfig
from worm_env.measured_run import atomic_write_text
from worm_env.waveforms import out_of_band_fraction, save_waveform_csv
from worm_pipe.design.pipeline import speed_drivers

PLOT_CYCLES = 12


def drive_json(cfg: MachineConfig, result: dict, rep: dict, out: Path, seconds: float) -> dict:
    best = result["best"]
    by = {d.method: d for d in result["candidates"]}
    opt = by.get("trajopt")
    predicted = {f"predicted_{k}": v for k, v in best.summary().items() if k != "frequency_hz"}
    return {
        "frequency_hz": best.frequency_hz,
        **predicted,  # reward_speed_m_s, speed_m_s, interval_m_s, interval_parameters_m_s, mean_over_uncertainty_m_s
        "model_discrepancy": result.get("discrepancy", {"relative": best.discrepancy, "runs": {}}),
        "trusted_band_hz": [float(result["band"][0]), float(result["band"][1])],
        # the written drive's swing power above the band's top: every candidate is cut to the band (0 up to rounding)
        "out_of_band_power": out_of_band_fraction(best.table, best.frequency_hz, float(result["band"][1])),
        "method": best.method,
        "baselines": {"sine_tuned": by["sine_tuned"].summary(), "optimum": (opt or best).summary()},
        "candidates": {d.method: d.summary() for d in result["candidates"]},
        "machine": str((out / "identify" / "calibrated.yaml").resolve()),  # absolute: read from any folder
        "effect": rep["effect"],
        "uncertainty_draws": len(result["machines"]),
        "uncertainty_drivers": speed_drivers(best, result["machines"]),
        "uncertainty_sampling": result.get("sampling", "box"),
        "seconds": seconds,
    }


def _plots(out: Path, cfg: MachineConfig, result: dict) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from worm_env.cli_common import save_figure
    from worm_env.simulate import simulate_waveform

    best, sine = result["best"], next(d for d in result["candidates"] if d.method == "sine_tuned")
    figs = []
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for d in (best, sine):
        phase = np.arange(d.table.size) / d.table.size
        ax.plot(phase, d.table, label=f"{d.method} ({d.frequency_hz:.0f} Hz)")
    ax.set(xlabel="phase (periods)", ylabel="command (V)", title="designed drive against the tuned sine")
    ax.legend()
    save_figure(fig, out / "drive_vs_sine.png")
    figs.append(("The drive against the sine tuned on the calibrated machine", "drive_vs_sine.png"))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    for d in (best, sine):
        run = simulate_waveform(cfg, d.table, d.frequency_hz, PLOT_CYCLES)
        ax.plot(run.t * 1e3, run.x.mean(axis=1) * 1e6, label=d.method)
    ax.set(xlabel="time (ms)", ylabel="mean block position (um)", title="predicted paths, calibrated machine")
    ax.legend()
    save_figure(fig, out / "predicted_paths.png")
    figs.append(("Predicted paths on the calibrated machine", "predicted_paths.png"))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    cands = result["candidates"]
    ax.boxplot([np.asarray(d.draws or [d.calibrated["reward_speed_m_s"]]) * 1e3 for d in cands])
    ax.set_xticks(range(1, len(cands) + 1), [d.method for d in cands])
    ax.set(ylabel="reward speed (mm/s)", title="speed over the identified uncertainty")
    save_figure(fig, out / "speed_over_uncertainty.png")
    figs.append(("Reward speed of each candidate over machines drawn in the 95 % intervals",
                 "speed_over_uncertainty.png"))
    return figs


def _markdown(summary: Mapping, result: dict, figs: list[tuple[str, str]]) -> str:
    best = result["best"]
    lines = [
        "# worm-design report", "",
        f"Identified effect: `{summary['effect']}`; calibrated machine `{summary['machine']}`; "
        f"trusted band {summary['trusted_band_hz'][0]:.0f}-{summary['trusted_band_hz'][1]:.0f} Hz "
        "(docs/bristle_model.md), for the fundamental and every harmonic of every candidate; "
        f"{summary['uncertainty_draws']} machines drawn over the identified uncertainty ("
        + ("joint draws of identify, correlations kept" if summary["uncertainty_sampling"] == "joint"
           else "a Latin hypercube over the 95 % intervals' box") + ").", "",
        "| candidate | frequency (Hz) | reward speed, calibrated (mm/s) | mean over uncertainty (mm/s) | "
        "interval: 2.5-97.5 % over the draws +- model discrepancy (mm/s) |",
        "|---|---|---|---|---|",
    ]
    for d in result["candidates"]:
        lo, hi = d.interval()
        lines.append(f"| {d.method}{' (written)' if d is best else ''} | {d.frequency_hz:.0f} | "
                     f"{1e3 * d.calibrated['reward_speed_m_s']:.3f} | {1e3 * d.robust_reward_speed:.3f} | "
                     f"{1e3 * lo:.3f} - {1e3 * hi:.3f} |")
    learner = next((d for d in result["candidates"] if d.method == "ppo_jax"), None)
    disc = summary["model_discrepancy"]
    lines += ["", f"Model discrepancy: the calibrated model's net travel on the held-out validation runs is off the "
              f"measured by up to {100 * disc['relative']:.1f} %; every interval is widened by that fraction of its "
              "prediction (parameter intervals alone miss model-form error)."]
    lines.append("")
    if learner is not None and learner is not best:
        lines.append(f"The learner lost to `{best.method}` ({1e3 * learner.robust_reward_speed:.3f} against "
                     f"{1e3 * best.robust_reward_speed:.3f} mm/s over the uncertainty): `{best.method}`'s drive is "
                     "written.")
    lines.append("The candidate with the best mean reward speed over the uncertainty is written to drive.csv.")
    lines.append("")
    lines += _drivers_lines(summary.get("uncertainty_drivers", []))
    for title, name in figs:
        lines += [f"## {title}", "", f"![{title}]({name})", ""]
    return "\n".join(lines)


def _drivers_lines(drivers: list[dict]) -> list[str]:
    """What the written drive's predicted speed follows over the draws, and what to measure next."""
    if not drivers:
        return []
    first = drivers[0]
    ranked = "; ".join(f"`{d['parameter']}` (Spearman rho {d['spearman_rho']:+.2f}, p {d['p_value']:.2g})"
                       for d in drivers)
    return ["## What the prediction depends on", "",
            f"Over the machines drawn, the written drive's reward speed follows {ranked}. A run that pins "
            f"`{first['parameter']}` better would narrow the predicted interval most (with few draws a rank "
            "correlation is rough: read the p-values).", ""]


def write(out: Path, cfg: MachineConfig, intervals: Mapping, result: dict, rep: dict, seconds: float) -> dict:
    best = result["best"]
    save_waveform_csv(out / "drive.csv", best.table, 1.0 / best.frequency_hz)
    summary = drive_json(cfg, result, rep, out, seconds)
    figs = _plots(out, cfg, result)
    atomic_write_text(out / "report.md", _markdown(summary, result, figs))
    atomic_write_text(out / "drive.json", json.dumps(summary, indent=2) + "\n")  # last: the run's marker
    return summary
