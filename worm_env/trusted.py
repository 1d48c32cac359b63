"""The frequency band in which a machine model is trusted: below the modes the model idealises.

Why: the rigid two-mass model turns any fast vibration into crawling (its best drives sit at
3-4 kHz and promise 165 mm/s, some 50x what comparable piezo pipe robots do). Two things it
idealises stop being fair well below that: the bristles are massless in the model (their first
bending mode, `worm_env.bristle.bending_mode_hz`, is about 1.4 kHz for the round estimate), and with
rigid contact the blocks do not ring on their stuck bristles (`contact_mode_hz`, about 1 kHz), unless
the machine carries the `bristle_compliance` term, which models exactly that mode.

Rule: the drive's fundamental stays below half the lowest idealised mode. A mode driven at half its
frequency responds with at most 1 / (1 - 0.5^2) = 1.33x its quasi-static deflection (undamped single
degree of freedom), so the quasi-static contact the model assumes is off by at most a third there.
The lower end is where a period of simulation stops being cheap, not a physical limit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Union

from worm_env.bristle import GEOMETRY_ESTIMATES, BristleGeometry, bending_mode_hz, contact_mode_hz
from worm_env.errors import InputError

if TYPE_CHECKING:
    from worm_env.config import MachineConfig

Machine = Union["MachineConfig", Mapping[str, float]]
MODE_FRACTION = 0.5  # the fundamental stays below this fraction of the lowest idealised mode
LOW_HZ = 50.0  # below this a drive period costs > 20 ms of simulation per cycle; not a physics limit


def _machine(machine: Machine, bristle_type: str | None, geometry: BristleGeometry | None):
    """(flat, geometry) of a MachineConfig (its `bristles.geometry` when present) or of a flat mapping.

    Without a geometry block, the estimate of the bristle type stands in (GEOMETRY_ESTIMATES; round
    when the type is unknown): the seed's rigid machines carry no geometry.
    """
    if hasattr(machine, "flat"):  # a MachineConfig
        flat, bristle_type = machine.flat, bristle_type or machine.bristle_type
        geometry = geometry or machine.geometry
    else:
        flat = machine
    g = geometry or GEOMETRY_ESTIMATES.get(bristle_type or "round", GEOMETRY_ESTIMATES["round"])
    return flat, g


def idealised_modes_hz(machine: Machine, bristle_type: str | None = None,
                       geometry: BristleGeometry | None = None) -> dict[str, float]:
    """The modes the model of `machine` (a MachineConfig or its flat mapping) leaves out, by name (Hz)."""
    flat, g = _machine(machine, bristle_type, geometry)
    modes = {"bristle_bending": bending_mode_hz(g)}
    if "terms.bristle_compliance.stiffness" not in flat:  # rigid contact: the block-on-bristles mode is missing
        count = int(flat["bristles.count"])
        modes["block_on_bristles"] = contact_mode_hz(g, count, min(flat["m1"], flat["m2"]))
    return modes


def trusted_band_hz(machine: Machine, bristle_type: str | None = None,
                    geometry: BristleGeometry | None = None) -> tuple[float, float]:
    """[lo, hi] of the drive frequencies at which the model of `machine` is trusted.

    `machine`: a MachineConfig (its geometry block is used when present) or a flat mapping with
    `bristle_type` / `geometry`.
    """
    hi = MODE_FRACTION * min(idealised_modes_hz(machine, bristle_type, geometry).values())
    return (min(LOW_HZ, hi), hi)


def in_band(freq: float, band: tuple[float, float], rel: float = 1e-9) -> bool:
    """Whether a drive frequency lies in the band (ends included, `rel` slack for values written to files)."""
    lo, hi = band
    return lo * (1.0 - rel) <= float(freq) <= hi * (1.0 + rel)


def check_band(band, where: str = "band") -> tuple[float, float]:
    """A (low, high) band in Hz, 0 < low <= high, finite; otherwise an InputError naming `where`."""
    try:
        lo, hi = (float(v) for v in band)
    except (TypeError, ValueError):
        raise InputError(f"{where} must be two numbers (low, high) in Hz, got {band!r}") from None
    if not (math.isfinite(hi) and 0.0 < lo <= hi):
        raise InputError(f"{where} must be 0 < low <= high (Hz, finite), got {band!r}")
    return lo, hi
