"""``python -m worm_pipe.sysid.stack_study DATASET_DIR``: what holding the stack's stiffness and
damping at nominal costs, and why :func:`worm_pipe.sysid.identify.profile_stack` sets them.

On a ``worm-sysid synth`` folder (its ``true_machine.yaml`` known): the base fit as ``identify``
makes it (stiffness and damping at nominal), the same fit with the TRUE stiffness and damping, and
the true machine itself, each as the validation and fit-run RMS error (m); then the profile: the
base fit refitted warm (as the profile does) at each factor on nominal stiffness x damping, with
its cost, fit-run and validation error. Prints markdown.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

FACTORS_K = (0.9, 1.0, 1.1, 1.2)
FACTORS_C = (0.8, 1.0, 1.12, 1.3)


def study(dataset: Path) -> tuple[list[tuple[str, float, float]], list[tuple[float, float, float, float, float]]]:
    from worm_env.config import load_machine
    from worm_pipe.sysid import identify as ident
    from worm_pipe.sysid.effects import HELD_NAMES
    from worm_pipe.sysid.truth import errors as true_errors
    from worm_pipe.sysid.truth import scores

    st = ident.load_state(dataset)
    truth = load_machine(dataset / "true_machine.yaml")
    cfg = st.ds.machine.without_terms()

    def pair(sc: dict[str, float]) -> tuple[float, float]:  # the table's columns: validation, fit runs
        return sc["validation_m"], sc["fit_m"]

    def errs(model, theta) -> tuple[float, float]:
        return pair(scores(st, model, theta))

    base = ident.fit_base(cfg, st.ds.known, st.fit_rd, st.floor)
    kc = {k: truth.flat[k] for k in HELD_NAMES}
    base_kc = ident.fit_base(cfg.with_values(kc), st.ds.known, st.fit_rd, st.floor)
    rows = [("base fit, stiffness and damping nominal", *errs(base.model, base.theta)),
            ("base fit, stiffness and damping TRUE", *errs(base_kc.model, base_kc.theta)),
            ("true machine", *pair(true_errors(dataset, st)))]
    k0, c0 = (cfg.flat[k] for k in HELD_NAMES)
    grid = []
    for fk in FACTORS_K:
        for fc in FACTORS_C:
            r = ident._refit_at(base, dict(zip(HELD_NAMES, (k0 * fk, c0 * fc), strict=True)), st.fit_rd, st.floor)
            grid.append((fk, fc, r.cost, *errs(r.model, r.theta)[::-1]))
    return rows, grid


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m worm_pipe.sysid.stack_study", description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path, help="a worm-sysid synth folder")
    args = ap.parse_args(argv)
    if not (args.dataset / "true_machine.yaml").is_file():
        print(f"error: {args.dataset}: no true_machine.yaml (not a worm-sysid synth folder)", file=sys.stderr)
        return 2
    rows, grid = study(args.dataset)
    print("| model | validation RMS (m) | fit-run RMS (m) |\n|---|---|---|")
    for label, val, fit_ in rows:
        print(f"| {label} | {val:.3g} | {fit_:.3g} |")
    print("\n| stiffness x | damping x | cost | fit-run RMS (m) | validation RMS (m) |\n|---|---|---|---|---|")
    for fk, fc, cost, fit_, val in grid:
        print(f"| {fk:g} | {fc:g} | {cost:.0f} | {fit_:.3g} | {val:.3g} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
