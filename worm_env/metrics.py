"""Locomotion metrics and the reward: the one place that defines them (docs/formats.md, metrics and reward).

- advance: net forward motion of the mean block position
- regress: backward travel of both blocks (sum over the two blocks of the distance moved backward)
- reward: advance minus regress_weight * regress, in micrometres
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MICRO = 1e6


def reward_um(advance_m, regress_m, regress_weight: float = 1.0):
    """Reward in micrometres: forward displacement minus weighted backward travel."""
    return MICRO * (advance_m - regress_weight * regress_m)


def cycle_metrics(
    x: np.ndarray, back: np.ndarray, samples_per_cycle: int, freq: float, skip: int = 2
) -> dict:
    """Per-cycle advance and regress after the first `skip` cycles, and the speed.

    `x`, `back`: (n, 2) positions and cumulative backward travel at the end of each sample, with
    `samples_per_cycle` samples per drive period. The window runs from the end of cycle `skip` to
    the last whole cycle.
    """
    x = np.asarray(x, dtype=np.float64)
    back = np.asarray(back, dtype=np.float64)
    cycles = len(x) // samples_per_cycle
    if cycles <= skip:
        raise ValueError(f"need more than {skip} cycles to measure, got {cycles}")
    i0, i1 = skip * samples_per_cycle - 1, cycles * samples_per_cycle - 1
    n = cycles - skip
    mean = x.mean(axis=1)
    advance = (mean[i1] - mean[i0]) / n
    regress = float((back[i1] - back[i0]).sum()) / n
    return {
        "advance_per_cycle_m": float(advance),
        "regress_per_cycle_m": regress,
        "speed_m_s": float(advance * freq),
        "reward_per_cycle_um": float(reward_um(advance, regress)),
        # the unit worm-design predicts in (drive.json's predicted_reward_speed_m_s), regress weight 1
        "reward_speed_m_s": float(reward_um(advance, regress) / MICRO * freq),
        "cycles_measured": int(n),
    }


@dataclass(frozen=True)
class Ratio:
    """`num / den` where it means "how many times as fast": `value` is None otherwise, `why` says why."""

    value: float | None
    why: str = ""

    def __str__(self) -> str:
        return f"{self.value:.2f}x" if self.value is not None else f"n/a ({self.why})"


def speed_ratio(num: float, den: float) -> Ratio:
    """The ratio of two speeds, defined only where both are positive and finite.

    Why: a ratio of two negative speeds (-20.67 / -18.45 mm/s = 1.12) reads as a win for a drive
    that goes backward faster, and a positive over a negative one has no meaning either. Every
    ratio the project prints or writes goes through this function.
    """
    num, den = float(num), float(den)
    if not (math.isfinite(num) and math.isfinite(den)):
        return Ratio(None, "a speed is not finite")
    bad = [name for name, v in (("drive", num), ("reference", den)) if v <= 0]
    if bad:
        both = "both speeds" if len(bad) == 2 else f"the {bad[0]}'s speed"
        return Ratio(None, f"{both} <= 0: {num * 1e3:.2f} / {den * 1e3:.2f} mm/s")
    return Ratio(num / den)
