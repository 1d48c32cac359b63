"""``worm-sysid synth``: the lab twin, measured-like runs from the model with one effect on.

The twin's TRUE machine is the nominal machine written into every run's JSON (the ``round``
preset with a heavier front block, m1 = 6 g, m2 = 4 g, both ``known``) with its base
parameters off by realistic amounts (gain +5 %, forward levels +25 %, backward levels -15 %,
Stribeck velocity x2), plus the chosen effect. With ``friction_known`` the bristle friction is
declared ``known`` (calibrated on a flat bench) and so the true levels are the nominal ones: only
then is an incline identifiable, because with free levels its constant force is absorbed exactly
by shifted friction levels: exactly with ``equal_masses`` (the shift of the shared levels by
m*g*sin(angle) per block reproduces every stick/slip threshold and sliding force), and up to a
small remainder with the default unequal masses. It is written to ``true_machine.yaml`` in the
output folder (not a run: ``identify`` reads only ``*.csv`` + ``*.json``), so that a later step
can evaluate a waveform on the machine the data came from.

Runs imitate a 100 kHz sensor: Gaussian noise (10 nm), a random constant offset per position
column, a few missing position samples (empty cells, isolated and one short gap), an extra
column that identify must keep, and the voltage at the stack (after the amplifier's slew limit).
Drives cycle through sines, a sawtooth, a trapezoid and a chirp from 50 Hz to 900 Hz, so that
quasi-static and inertia-limited motion are both present.

Effects outside the vocabulary (identify must answer ``unmodelled``):

- ``sensor_crosstalk``: the piezo drive voltage couples into the position sensors
  (``x_meas = x + kappa_b * V``, 3 nm/V front, 2 nm/V rear), a common pickup of capacitive
  sensors next to a high-voltage stack; no model term produces motion proportional to V on both
  blocks at once.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from sysid.effects import VOCABULARY
from sysid.fit import MAX_DT
from worm_env.config import MachineConfig, load_machine, save_machine, to_dict
from worm_env.errors import InputError
from worm_env.measured_run import write_run
from worm_env.simulate import simulate_samples
from worm_env.waveforms import sample_table, shape_table

OUTSIDE = ("sensor_crosstalk",)
EFFECTS = ("none", *VOCABULARY, *OUTSIDE)
DT = 1e-5  # 100 kHz
NOISE_STD = 1e-8
CROSSTALK = (3e-9, 2e-9)  # m/V, front and rear

# True values of each effect's term in the twin (visible above the 10 nm noise on 60 ms runs).
EFFECT_VALUES: dict[str, dict[str, float]] = {
    "none": {},
    "viscous_friction": {"bristles.viscous": 2.0},
    "bristle_compliance": {"terms.bristle_compliance.stiffness": 3e4},
    "piezo_hysteresis": {
        "terms.piezo_hysteresis.alpha": 0.15,
        "terms.piezo_hysteresis.beta": 0.01,
        "terms.piezo_hysteresis.gamma": 0.004,
    },
    "incline": {"terms.incline.angle_deg": 20.0},
    "tether_drag": {"terms.tether_drag.force": 0.02, "terms.tether_drag.per_metre": 40.0},
    "sensor_crosstalk": {},
}
BASE_ERROR = {  # true / nominal
    "actuator.gain": 1.05,
    "bristles.static_fwd": 1.25,
    "bristles.kinetic_fwd": 1.25,
    "bristles.static_bwd": 0.85,
    "bristles.kinetic_bwd": 0.85,
    "bristles.stribeck_velocity": 2.0,
}
# (label, shape, frequency Hz or (f0, f1) for a chirp, v_lo, v_hi, duty)
# Ordered so that even a 3-run dataset (2 fit runs + the chirp for validation, identify's split
# rule) fits on both a quasi-static and an inertia-limited drive: with slow drives only, wrong
# friction/viscous combinations fit the fit runs to the noise and fail on the fast validation run.
DRIVES = (
    ("sine_100Hz", "sine", 100.0, 0.0, 150.0, None),
    ("sine_500Hz_20-130V", "sine", 500.0, 20.0, 130.0, None),
    ("chirp_50-900Hz", "chirp", (50.0, 900.0), 0.0, 150.0, None),
    ("trapezoid_150Hz", "trapezoid", 150.0, 0.0, 150.0, 0.25),
    ("sawtooth_250Hz", "sawtooth", 250.0, 0.0, 150.0, 0.9),
    ("sine_350Hz", "sine", 350.0, 0.0, 150.0, None),
)


FRICTION_KEYS = tuple(f"bristles.{k}" for k in
                      ("static_fwd", "kinetic_fwd", "static_bwd", "kinetic_bwd", "stribeck_velocity"))


def nominal_machine(equal_masses: bool = False) -> MachineConfig:
    """The machine the runs' JSON declares (masses exact and ``known``)."""
    masses = {"m1": 0.005, "m2": 0.005} if equal_masses else {"m1": 0.006, "m2": 0.004}
    return load_machine("round").with_values(masses)


def true_machine(effect: str, friction_known: bool = False, equal_masses: bool = False) -> MachineConfig:
    """The twin's true machine: nominal with base errors plus the effect's term."""
    if effect not in EFFECTS:
        raise InputError(f"--effect {effect!r}: unknown; expected one of {', '.join(EFFECTS)}")
    nom = nominal_machine(equal_masses)
    values = {k: nom.flat[k] * f for k, f in BASE_ERROR.items() if not (friction_known and k in FRICTION_KEYS)}
    values.update(EFFECT_VALUES[effect])
    return nom.with_values(values)


def drive(label_shape, n_samples: int, v_min: float, v_max: float) -> np.ndarray:
    """Commanded voltage, n_samples values at 100 kHz, starting at the drive's low voltage."""
    _, shape, freq, lo, hi, duty = label_shape
    lo, hi = max(lo, v_min), min(hi, v_max)
    if shape == "chirp":
        f0, f1 = freq
        t = np.arange(n_samples) * DT
        span = (n_samples - 1) * DT
        phase = 2 * np.pi * (f0 * t + 0.5 * (f1 - f0) * t**2 / span)
        return lo + (hi - lo) * 0.5 * (1.0 - np.cos(phase))
    table = jnp.asarray(shape_table(shape, lo, hi, duty=duty))
    return np.asarray(sample_table(table, freq, DT, n_samples - 1))


def synth_dataset(
    effect: str,
    out: str | Path,
    *,
    n_runs: int = 6,
    n_samples: int = 6000,
    seed: int = 0,
    friction_known: bool = False,
    equal_masses: bool = False,
) -> list[Path]:
    """Write ``n_runs`` runs and ``true_machine.yaml`` into ``out``; returns the CSV paths."""
    if n_runs < 1 or n_samples < 10:
        raise InputError(f"need at least 1 run of 10 samples, got {n_runs} runs of {n_samples}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    truth = true_machine(effect, friction_known, equal_masses)
    nom = nominal_machine(equal_masses)
    known = ["m1", "m2", *(FRICTION_KEYS if friction_known else ())]
    rng = np.random.default_rng(seed)
    v_min, v_max = nom.flat["actuator.v_min"], nom.flat["actuator.v_max"]
    paths = []
    for i in range(n_runs):
        spec = DRIVES[i % len(DRIVES)]
        cmd = drive(spec, n_samples, v_min, v_max)
        # the CSV holds the voltage at the stack, and the twin is driven by exactly that signal (as
        # written, 1 uV resolution), so replaying a run's voltage column reproduces the run
        volt = np.round(simulate_samples(truth, cmd, DT, max_dt=MAX_DT).volt, 6)
        run = simulate_samples(truth, volt, DT, max_dt=MAX_DT)
        x = run.x.copy()
        if effect == "sensor_crosstalk":
            x += np.outer(volt, CROSSTALK)
        x += rng.normal(0.0, NOISE_STD, x.shape) + rng.uniform(-5e-4, 5e-4, 2)
        holes = rng.random(x.shape) < 0.002
        holes[0] = False
        x[holes] = np.nan
        if i == 1:  # one short gap in the rear sensor
            x[n_samples // 2 : n_samples // 2 + 25, 1] = np.nan
        stem = f"run{i + 1:02d}_{spec[0]}"
        temperature = 23.0 + 0.01 * rng.standard_normal(n_samples)
        meta = {
            "machine": to_dict(nom),
            "known": known,
            "sensor": {"noise_std_m": NOISE_STD},
            "notes": f"lab twin run, drive {spec[0]}, seed {seed}; the effect is not declared",
        }
        columns = {"t": run.t, "voltage": volt, "x1": x[:, 0], "x2": x[:, 1], "temperature_C": temperature}
        write_run(out / stem, columns, meta)
        paths.append(out / f"{stem}.csv")
    header = (
        f"TRUE machine of the lab twin (effect: {effect}; not a run).\n"
        f"Runs in this folder were simulated from it with noise {NOISE_STD:g} m"
        + (f" and sensor crosstalk {CROSSTALK} m/V." if effect == "sensor_crosstalk" else ".")
    )
    save_machine(truth, out / "true_machine.yaml", header=header)
    return paths


def add_synth_parser(sub) -> None:
    p = sub.add_parser(
        "synth",
        help="write measured-like runs of the lab twin with one effect switched on",
        description="Lab twin: measured-like runs (DESIGN section 3) from the model with one effect on, "
        "plus true_machine.yaml (the twin's true machine, not a run).",
    )
    p.add_argument("--effect", required=True, choices=EFFECTS, help="effect switched on in the twin")
    p.add_argument("--out", required=True, type=Path, help="output dataset folder")
    p.add_argument("--runs", type=int, default=6, help="number of runs (default 6)")
    p.add_argument("--samples", type=int, default=6000, help="samples per run at 100 kHz (default 6000)")
    p.add_argument("--seed", type=int, default=0, help="noise, offsets and missing samples (default 0)")
    p.add_argument(
        "--friction-known",
        action="store_true",
        help="declare the bristle friction known (exact); without it an incline is indistinguishable "
        "from shifted friction levels",
    )
    p.add_argument(
        "--equal-masses",
        action="store_true",
        help="m1 = m2 = 5 g: then a constant incline force equals shifted shared friction levels exactly",
    )
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    paths = synth_dataset(
        args.effect, args.out, n_runs=args.runs, n_samples=args.samples, seed=args.seed,
        friction_known=args.friction_known, equal_masses=args.equal_masses,
    )
    print(f"wrote {len(paths)} runs and true_machine.yaml to {args.out}")
    return 0
