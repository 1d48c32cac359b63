"""``python -m worm_pipe.benchmarks.voltage_channels``: how close the stack-voltage estimate comes to
the true stack voltage on each voltage channel ``worm-sysid synth`` can record.

For each of synth's six standard drives, the independent oracle's amplifier (`oracle.stack_voltage`,
the nominal machine) gives the true stack voltage at the samples; synth's own channel
(`synth.record_voltage`: noise as a share of the range, then a converter over the range +-5 %,
written to 1 uV) records it; `voltage.estimate` gets the record alone (no declared noise). Prints
one markdown table: per channel and run length, the RMS error of the record and of the estimate
(mean and worst over drives and seeds, mV), and how many periodic drives were averaged. Voltages
only: the positions they give are `worm_pipe.sysid.voltage_study`'s question.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

CHANNELS = {  # name -> (noise as a share of the range, converter bits; 0: none)
    "noisy 0.03 %": (3e-4, 0),
    "12-bit": (0.0, 12),
    "noisy 0.03 % + 12-bit (synth's default)": (3e-4, 12),
    "10-bit": (0.0, 10),
    "noisy 0.003 % + 12-bit": (3e-5, 12),
}


def rows(lengths: tuple[int, ...], seeds: tuple[int, ...]) -> list[dict]:
    from worm_pipe.sysid import voltage
    from worm_pipe.sysid.oracle import stack_voltage
    from worm_pipe.sysid.synth import DRIVES, DT, drive, nominal_machine, record_voltage

    flat = nominal_machine().flat
    out = []
    for n in lengths:
        truths = []
        for spec in DRIVES:
            tau, v = stack_voltage(flat, drive(spec, n, flat["actuator.v_min"], flat["actuator.v_max"]), DT, 10)
            truths.append((spec[0], np.interp(np.arange(n) * DT, tau, v)))
        for name, (noise, bits) in CHANNELS.items():
            for label, truth in truths:
                for seed in seeds:
                    rec = record_voltage(truth, 0.0, 150.0, np.random.default_rng(seed), noise, bits)
                    est = voltage.estimate(rec, None, DT)
                    out.append({"channel": name, "samples": n, "drive": label, "seed": seed,
                                "record_mv": 1e3 * float(np.sqrt(np.mean((rec - truth) ** 2))),
                                "estimate_mv": 1e3 * float(np.sqrt(np.mean((est.volt - truth) ** 2))),
                                "period": est.period_samples})
    return out


def table(rs: list[dict]) -> str:
    lines = ["| channel | samples | record, mean (mV) | estimate, mean (mV) | estimate, worst (mV) | averaged |",
             "|---|---|---|---|---|---|"]
    keys = dict.fromkeys((r["channel"], r["samples"]) for r in rs)
    for ch, n in keys:
        sel = [r for r in rs if r["channel"] == ch and r["samples"] == n]
        est = [r["estimate_mv"] for r in sel]
        lines.append(f"| {ch} | {n} | {np.mean([r['record_mv'] for r in sel]):.1f} | {np.mean(est):.1f} | "
                     f"{max(est):.1f} | {sum(r['period'] is not None for r in sel)} of {len(sel)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m worm_pipe.benchmarks.voltage_channels",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, nargs="+", default=[2000, 6000], help="run lengths (default 2000 6000)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="noise seeds (default 0 1)")
    args = ap.parse_args(argv)
    if min(args.samples) < 100:
        print("voltage_channels: error: --samples must be at least 100", file=sys.stderr)
        return 2
    print(table(rows(tuple(args.samples), tuple(args.seeds))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
