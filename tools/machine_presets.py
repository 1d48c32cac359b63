"""Write the bristle-type presets from their geometry: configs/machine/{round,rectangular,double_round}.yaml.

    python tools/machine_presets.py            # (re)write the three files
    python tools/machine_presets.py --check    # exit 1 and name the files a run would change

Why: each preset's friction levels and pre-sliding stiffness are what its bristle geometry derives
(`worm_env.bristle.derived_values` of `GEOMETRY_ESTIMATES`), so nobody edits those numbers by hand;
the files still write them out, so a reader sees the numbers the model uses. The masses and the
piezo stack are the seed machine's (configs/machine/seed.yaml). Levels are written to 6 significant
digits: `tests/worm_env/test_config.py` checks them against the geometry at 1e-5.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MACHINE_DIR = REPO / "configs" / "machine"

HEADERS = {
    "round": (
        "Round bristles, three per block (the seed's Figs. 6-8), their levels and stiffness DERIVED from\n"
        "the bristle geometry below (docs/bristle_model.md): an inclined spring-steel wire preloaded against\n"
        "the pipe wall, solved as an elastica with wall friction. ESTIMATES, not measured values: the seed\n"
        "gives no geometry and no numbers. Compliant contact: the geometry's pre-sliding stiffness is on\n"
        "(terms.bristle_compliance). The seed's own rigid machine is `seed`."
    ),
    "rectangular": (
        "Rectangular bristles, three per block (the seed's Fig. 9), levels and stiffness DERIVED from the\n"
        "geometry below (docs/bristle_model.md). ESTIMATES, not measured values: the seed gives no numbers.\n"
        "The flat strip is mounted with a larger relative deflection (5 % of its length against 1 % for the\n"
        "round wire); large deflection weakens the forward/backward difference, which keeps the seed's\n"
        "finding that round bristles are faster. The seed's rigid rectangular machine is `seed_rectangular`."
    ),
    "double_round": (
        "Double-round bristles (two round wires per bristle), three per block, levels and stiffness DERIVED\n"
        "from the geometry below (docs/bristle_model.md). ESTIMATES, not measured values: the seed gives no\n"
        "numbers. Two thinner wires side by side: a softer bristle than the single round wire, the same\n"
        "forward/backward ratio at the same relative preload."
    ),
}
GEOMETRY_COMMENTS = {
    "wire_diameter": "m, each wire",
    "width": "m, in the plane of the wall",
    "thickness": "m, the bending direction",
    "free_length": "m",
    "mount_angle_deg": "deg to the pipe axis, leaning backward",
    "preload": "m, radial interference: free tip height minus the wall's",
    "youngs_modulus": "Pa, spring steel (handbook)",
    "mu_static": "tip on the wall, steel on steel (handbook 0.15-0.6)",
    "mu_kinetic": "",
}


def number(x: float) -> str:
    """A float YAML 1.1 reads as a number: 6 significant digits, an exponent always with its sign and a dot."""
    text = f"{x:.6g}"
    if "e" in text:
        mant, exp = text.split("e")
        mant = mant if "." in mant else mant + ".0"
        text = f"{mant}e{'+' if not exp.startswith(('-', '+')) else ''}{exp}"
    elif "." not in text:
        text += ".0"
    return text


def preset_text(name: str) -> str:
    """The YAML of preset `name`: the seed machine's masses and stack, the geometry's bristles."""
    from worm_env.bristle import GEOMETRY_ESTIMATES, derived_values, geometry_block

    g = GEOMETRY_ESTIMATES[name]
    d = derived_values(g)
    seed = (MACHINE_DIR / "seed.yaml").read_text(encoding="utf-8")
    body = seed[seed.index("m1:"):seed.index("bristles:")]
    lines = ["# " + line for line in HEADERS[name].splitlines()]
    lines += ["# Written by tools/machine_presets.py from worm_env.bristle.GEOMETRY_ESTIMATES; do not edit the",
              "# numbers by hand. Normal force per bristle, kinetic: "
              f"{d['normal_force_fwd'] * 1e3:.2f} mN sliding forward, {d['normal_force_bwd'] * 1e3:.2f} mN backward.",
              f"name: {name}", body.rstrip("\n"), "bristles:", f"  type: {name}", "  count: 3"]
    for key in ("static_fwd", "kinetic_fwd", "static_bwd", "kinetic_bwd"):
        lines.append(f"  {key}: {number(d['bristles.' + key])}  # N per bristle, from the geometry")
    lines += ["  viscous: 0.0", "  stribeck_velocity: 5.0e-4  # m/s", "  geometry:"]
    for key, value in geometry_block(g).items():
        comment = GEOMETRY_COMMENTS[key]
        lines.append(f"    {key}: {number(value)}" + (f"  # {comment}" if comment else ""))
    stiffness = number(d["terms.bristle_compliance.stiffness"])
    lines += ["terms:", "  bristle_compliance:",
              f"    stiffness: {stiffness}  # N/m per bristle, pre-sliding stiffness from the geometry", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a file differs from what a run writes")
    args = parser.parse_args(argv)
    from worm_env.bristle import GEOMETRY_ESTIMATES

    stale = []
    for name in GEOMETRY_ESTIMATES:
        path = MACHINE_DIR / f"{name}.yaml"
        text = preset_text(name)
        if path.exists() and path.read_text(encoding="utf-8") == text:
            continue
        stale.append(path)
        if not args.check:
            path.write_text(text, encoding="utf-8")
    for path in stale:
        print(f"{'stale' if args.check else 'wrote'}: {path.relative_to(REPO)}")
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
