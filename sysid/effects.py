"""Worm-model parameters for identification: how each dotted name is fitted, and the effects.

The fit works in a normalised coordinate per parameter (see :class:`ParamSpec`), which keeps the
Jacobian well scaled across quantities from 1e-7 m/V to 5e7 N/m:

- ``log``: ``value = ref * exp(theta)``, for positive quantities (masses, levels, gain);
- ``lin``: ``value = scale * theta``, for quantities that may be 0 or signed (an incline angle);
- ``ratio``: ``value = theta * value(of)``, for a kinetic level as a fraction of its static level,
  so that ``kinetic <= static`` (a schema rule) holds by the bounds ``theta in (0, 1]``.

``prior`` (in theta units) regularises a parameter toward its nominal value (theta = 0): the
parameters the positions barely show (actuator stiffness and damping under a 5e7 N/m stack, the
masses) are held near the nominal machine instead of wandering along flat directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from worm_env.config import TERMS, MachineConfig

# What the base model never fits: the drive range and the amplifier (the measured voltage is the
# voltage at the stack, so its slew limit is already in the data), integer bristle counts, and
# the viscous part (0 in the base model, docs/formats.md, report.json).
HELD_SUFFIXES = ("v_min", "v_max", "capacitance", "max_current", "max_slew_rate", "count", "viscous")
# Held at nominal because the positions show them only through the stack's ~20 kHz ringing: the
# output error is then rugged in them (1 % in stiffness changes the cost by 10x, non-monotonically)
# and a fit that frees them gets trapped, trading them against the friction levels.
HELD_NAMES = ("actuator.stiffness", "actuator.damping")

# Regularisation (theta units: a log-factor) toward nominal for the weakly visible parameters.
PRIORS = {
    "m1": 0.1,
    "m2": 0.1,
    "actuator.stiffness": 0.3,
    "actuator.damping": 0.5,
    "actuator.force_constant": 0.5,
    "actuator.resistance": 0.5,
    "stribeck_velocity": 1.0,
    "static_fwd": 2.0,
    "static_bwd": 2.0,
    "actuator.gain": 2.0,
}

# Bounds on fitted values (SI), inside the config schema's plausible ranges so that the fitted
# machine always validates.
BOUNDS = {
    "m": (1e-5, 10.0),
    "actuator.stiffness": (1e3, 1e10),
    "actuator.damping": (1e-3, 1e4),
    "actuator.gain": (1e-10, 1e-3),
    "actuator.force_constant": (1e-3, 1e3),
    "actuator.resistance": (1e-2, 1e4),
    "static": (1e-6, 1e2),
    "stribeck_velocity": (1e-7, 1.0),
}

VOCABULARY = tuple(TERMS)  # the effects identify may add: the config's optional terms, defined there once


@dataclass(frozen=True)
class ParamSpec:
    name: str
    kind: str  # "log" | "lin" | "ratio"
    ref: float  # log: value at theta = 0; lin: scale; ratio: unused
    lo: float  # bounds on theta
    hi: float
    prior: float | None = None  # std of a Gaussian prior on theta around 0
    of: str | None = None  # ratio: the static level this kinetic level is a fraction of


def _suffix(name: str) -> str:
    return name.split(".", 1)[1] if name.split(".", 1)[0] in ("bristles", "front", "rear") else name


def _log_spec(name: str, ref: float, lo: float, hi: float, prior: float | None) -> ParamSpec:
    import math

    return ParamSpec(name, "log", ref, math.log(lo / ref), math.log(hi / ref), prior)


def base_specs(cfg: MachineConfig, known: tuple[str, ...]) -> list[ParamSpec]:
    """The base model's free parameters: all but ``known`` and the held ones (see module doc)."""
    specs: list[ParamSpec] = []
    flat = cfg.flat
    for name, value in flat.items():
        if (
            name in known
            or name in HELD_NAMES
            or name.startswith("terms.")
            or _suffix(name).endswith(HELD_SUFFIXES)
        ):
            continue
        suf = _suffix(name)
        if suf.startswith("kinetic_"):
            static = name.replace("kinetic_", "static_")
            if static not in flat:  # a front/rear kinetic override under a shared static level
                static = "bristles." + suf.replace("kinetic_", "static_")
            specs.append(ParamSpec(name, "ratio", 1.0, 0.02, 1.0, None, of=static))
            continue
        if value <= 0:
            continue
        key = "m" if name in ("m1", "m2") else ("static" if suf.startswith("static_") else suf)
        lo, hi = BOUNDS.get(key, BOUNDS.get(name, (value * 1e-3, value * 1e3)))
        prior = PRIORS.get(name, PRIORS.get(suf))
        specs.append(_log_spec(name, value, lo, hi, prior))
    # ratio specs must come after their static level in evaluation order
    order = {s.name: i for i, s in enumerate(specs)}
    return sorted(specs, key=lambda s: (s.kind == "ratio", order[s.name]))


def effect_specs(effect: str) -> tuple[list[ParamSpec], dict[str, float], list[dict[str, float]]]:
    """The candidate's extra parameters, its null start and a grid of starting values (theta).

    The null start warm-starts the augmented model at the base fit with the effect small but not off: a
    kick off the base fit, not the base fit itself. From the effect exactly off the solver barely moves
    its parameters (Bouc-Wen's beta and gamma are invisible at alpha 0): on 3 x 2000 noisy twins the
    right effect's warm fit from 1e-6 ended at 0.84x (viscous) and 0.40x (Bouc-Wen) of the base fit's
    cost, from these values at 0.50x and 0.015x (tether: the same). So the first evaluation costs more
    than the base fit (measured 1.8x-4500x) and a warm fit is not guaranteed to end below it; the
    selection compares each candidate with the base model, so one that ends above it is simply not
    chosen.
    The grid spans the plausible range of the effect's main parameter (deliberately not the
    twin's true values); the staged fit starts from the grid point with the lowest short-horizon
    cost.
    """
    if effect == "viscous_friction":  # N*s/m per bristle; theta = value
        n = "bristles.viscous"
        return [ParamSpec(n, "lin", 1.0, 0.0, 1e3)], {n: 0.05}, [{n: v} for v in (0.2, 0.7, 5.0, 20.0)]
    if effect == "bristle_compliance":  # N/m per bristle, log around 3e4; damping N*s/m per bristle
        n, c = "terms.bristle_compliance.stiffness", "terms.bristle_compliance.damping"
        grid = [{n: float(np.log(v / 3e4)), c: 0.5} for v in (2e3, 6e3, 2e4, 6e4, 2e5, 6e5, 2e6)]
        specs = [_log_spec(n, 3e4, 1e1, 1e9, None), ParamSpec(c, "lin", 1.0, 0.0, 1e3)]
        return specs, {n: float(np.log(1e8 / 3e4)), c: 0.01}, grid
    if effect == "piezo_hysteresis":
        specs = [
            ParamSpec("terms.piezo_hysteresis.alpha", "lin", 1.0, 0.0, 0.99),
            ParamSpec("terms.piezo_hysteresis.beta", "lin", 0.01, -100.0, 100.0),  # 1/V
            ParamSpec("terms.piezo_hysteresis.gamma", "lin", 0.01, -100.0, 100.0),
        ]
        a, b, g = (s.name for s in specs)
        grid = [{a: al, b: be, g: 0.0} for al in (0.05, 0.25) for be in (0.3, 3.0)]
        return specs, {a: 0.01, b: 0.0, g: 0.0}, grid
    if effect == "incline":
        n = "terms.incline.angle_deg"
        return [ParamSpec(n, "lin", 1.0, -89.0, 89.0)], {n: 0.0}, [{n: v} for v in (-30.0, -8.0, 8.0, 30.0)]
    if effect == "tether_drag":
        specs = [
            ParamSpec("terms.tether_drag.force", "lin", 0.01, 0.0, 1e4),  # N
            ParamSpec("terms.tether_drag.per_metre", "lin", 10.0, 0.0, 1e3),  # N/m
        ]
        f, pm = (s.name for s in specs)
        grid = [{f: fv, pm: pv} for fv in (0.3, 3.0) for pv in (0.3, 3.0)]
        return specs, {f: 0.05, pm: 0.05}, grid
    raise ValueError(f"unknown effect {effect!r}; expected one of {VOCABULARY}")
