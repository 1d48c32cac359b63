"""`worm-sim paper --out DIR`: reproduce the seed's Figures 6-9 and the numbers behind its claims.

The seed gives no numbers, so the figures use one named operating point: the `seed` machine (the
seed's own rigid machine, round bristles, three per block) driven by the sine 0-150 V at 500 Hz, just
below the amplifier slew limit, where some regressive motion appears. Fig. 8 adds a viscous part of
0.05 N*s/m per bristle; Fig. 9 compares `seed_rectangular` (the same rigid model, rectangular
bristles). The geometry-derived presets (`round`, `rectangular`) are not the seed's model.

    Fig. 6  paths of m1 and m2 (forward net motion with regressive motion)
    Fig. 7  velocities of m1 and m2 (reversed phases)
    Fig. 8  paths with and without the viscous part (a shift, same path per cycle)
    Fig. 9  paths with round and rectangular bristles (round is faster)
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where used: `worm-sim paper --help` must not start JAX
    from worm_env.simulate import Run

OPERATING_FREQ_HZ = 500.0
OPERATING_CYCLES = 20
FIG8_VISCOUS = 0.05  # N*s/m per bristle
#: the machine of each bristle case: the seed's rigid model (configs/machine/seed*.yaml)
SEED_MACHINES = {"round": "seed", "rectangular": "seed_rectangular"}


def _sine_run(machine, cycles: int = OPERATING_CYCLES) -> Run:
    from worm_env.simulate import simulate_waveform
    from worm_env.waveforms import shape_table

    return simulate_waveform(
        machine, shape_table("sine", machine.flat["actuator.v_min"], machine.flat["actuator.v_max"]),
        OPERATING_FREQ_HZ, cycles,
    )


def reproduce(out: Path | None = None) -> dict:
    """Run the four cases; write the figures to `out` if given; return the numbers behind them."""
    import numpy as np

    from worm_env.config import load_machine

    round_cfg = load_machine(SEED_MACHINES["round"])
    runs = {
        "round": _sine_run(round_cfg),
        "round_viscous": _sine_run(round_cfg.with_values({"bristles.viscous": FIG8_VISCOUS})),
        "rectangular": _sine_run(load_machine(SEED_MACHINES["rectangular"])),
    }
    base = runs["round"]
    spc = len(base.t[1:]) // OPERATING_CYCLES
    steady = slice(2 * spc, None)
    first = slice(0, spc + 1)
    visc = runs["round_viscous"]
    summary = {
        "operating_point": {"machine": SEED_MACHINES["round"], "waveform": "sine", "v_min": 0.0, "v_max": 150.0,
                            "frequency_hz": OPERATING_FREQ_HZ, "cycles": OPERATING_CYCLES},
        "machines": dict(SEED_MACHINES),
        "cases": {name: r.metrics for name, r in runs.items()},
        "velocity_correlation": float(np.corrcoef(base.v[steady, 0], base.v[steady, 1])[0, 1]),
        "viscous_initial_shift_m": float(np.max(np.abs(visc.x[first] - base.x[first]))),
        "viscous_advance_change": float(
            visc.metrics["advance_per_cycle_m"] / base.metrics["advance_per_cycle_m"] - 1.0
        ),
        "round_over_rectangular_speed": float(
            base.metrics["speed_m_s"] / runs["rectangular"].metrics["speed_m_s"]
        ),
    }
    if out is not None:  # the figures, then paper.json (last, atomically: it marks a complete folder)
        from worm_env.measured_run import atomic_write_text

        out.mkdir(parents=True, exist_ok=True)
        _figures(out, runs)
        atomic_write_text(out / "paper.json", json.dumps(summary, indent=2))
    return summary


def _figures(out: Path, runs: dict[str, Run]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def paths(ax, run: Run, label: str, style: str = "-") -> None:
        ms = run.t * 1e3
        ax.plot(ms, run.x[:, 0] * 1e6, style, label=f"x1 (m1, front){label}")
        ax.plot(ms, run.x[:, 1] * 1e6, style, label=f"x2 (m2, rear){label}")

    def save(fig, name: str, title: str) -> None:
        fig.axes[0].set_title(title)
        for ax in fig.axes:
            ax.set_xlabel("time [ms]")
            ax.legend(loc="upper left", fontsize=8)
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)

    base = runs["round"]
    op = f"seed machine, round bristles, 3 per block, sine 0-150 V at {OPERATING_FREQ_HZ:g} Hz"
    fig, ax = plt.subplots(figsize=(7, 4))
    paths(ax, base, "")
    ax.set_ylabel("path [um]")
    save(fig, "fig6_paths.png", f"Fig. 6: paths of m1 and m2 ({op})")

    fig, ax = plt.subplots(figsize=(7, 4))
    n = len(base.t) // 5  # the first cycles, where the phases can be read
    ax.plot(base.t[:n] * 1e3, base.v[:n, 0] * 1e3, label="v1 (m1)")
    ax.plot(base.t[:n] * 1e3, base.v[:n, 1] * 1e3, label="v2 (m2)")
    ax.set_ylabel("velocity [mm/s]")
    save(fig, "fig7_velocities.png", "Fig. 7: velocities of m1 and m2")

    fig, ax = plt.subplots(figsize=(7, 4))
    paths(ax, base, ", adhesive only")
    paths(ax, runs["round_viscous"], f", + viscous {FIG8_VISCOUS:g} N*s/m", "--")
    ax.set_ylabel("path [um]")
    save(fig, "fig8_viscous.png", "Fig. 8: with and without the viscous part of friction")

    fig, ax = plt.subplots(figsize=(7, 4))
    paths(ax, base, ", round")
    paths(ax, runs["rectangular"], ", rectangular", "--")
    ax.set_ylabel("path [um]")
    save(fig, "fig9_round_vs_rectangular.png", "Fig. 9: round and rectangular bristles")


def main(argv: Sequence[str] | None = None) -> int:
    from worm_env.cli_common import Parser, add_common_flags, cli_main, path_arg

    parser = Parser(prog="worm-sim paper",
                    description="Reproduce the seed paper's Figures 6-9 (PNG) and paper.json.")
    parser.add_argument("--out", type=path_arg, default=Path("out/paper"), help="output folder (default: out/paper)")
    add_common_flags(parser, progress=False, overwrite=True)
    return cli_main("worm-sim paper", parser, _run, argv)


def _run(args) -> int:
    from worm_env.cli_common import check_out_folder, clear_folder, print_json

    out = check_out_folder(args.out, "--out", marker="paper.json", overwrite=args.overwrite)
    if out.exists() and args.overwrite:
        clear_folder(out, ("fig*.png", "paper.json"))  # what it writes; the rest stays
    summary = reproduce(out)
    if args.json:
        print_json(summary)
        return 0
    c = summary["cases"]
    print(f"wrote {args.out}/fig6..fig9 and paper.json: round {c['round']['speed_m_s'] * 1e3:.2f} mm/s "
          f"(regress {c['round']['regress_per_cycle_m'] * 1e6:.3f} um/cycle), rectangular "
          f"{c['rectangular']['speed_m_s'] * 1e3:.2f} mm/s, viscous changes the path per cycle by "
          f"{summary['viscous_advance_change'] * 100:+.2f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
