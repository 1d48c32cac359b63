"""Actuators behind one interface: a linear force law F_a = k * (g * V - d) - c * d_dot.

The piezo stack of the seed is that law directly. The linear electromagnetic motor of the seed's
experimental model (force constant K_f, coil resistance R, return spring k_s, damping c_m) gives
F_a = K_f * (V - K_f * d_dot) / R - k_s * d - c_m * d_dot, which is the same law with
k = k_s, g = K_f / (R * k_s), c = c_m + K_f**2 / R. One integrator therefore serves both.
"""

from __future__ import annotations

from collections.abc import Mapping

ACTUATOR_KINDS = ("piezo", "linear_motor")

#: Parameter names each actuator kind takes in the `actuator:` block of a machine config.
ACTUATOR_KEYS: dict[str, tuple[str, ...]] = {
    "piezo": ("stiffness", "damping", "gain", "v_min", "v_max", "capacitance", "max_current"),
    "linear_motor": (
        "force_constant",
        "resistance",
        "stiffness",
        "damping",
        "v_min",
        "v_max",
        "max_slew_rate",
    ),
}


def effective_actuator(flat: Mapping[str, object], kind: str) -> dict[str, object]:
    """Return k (N/m), g (m/V), c (N*s/m) and slew (V/s) of the linear force law for `kind`."""
    if kind == "piezo":
        return {
            "k": flat["actuator.stiffness"],
            "g": flat["actuator.gain"],
            "c": flat["actuator.damping"],
            # the amplifier can drive at most max_current into the stack's capacitance
            "slew": flat["actuator.max_current"] / flat["actuator.capacitance"],
        }
    if kind == "linear_motor":
        kf = flat["actuator.force_constant"]
        r = flat["actuator.resistance"]
        ks = flat["actuator.stiffness"]
        return {
            "k": ks,
            "g": kf / (r * ks),
            "c": flat["actuator.damping"] + kf * kf / r,
            "slew": flat["actuator.max_slew_rate"],
        }
    raise ValueError(f"actuator.kind: unknown kind {kind!r}; expected one of {ACTUATOR_KINDS}")
