"""The admissible ranges of numeric hyperparameters, shared by the SB3 configs and the JAX PPO's.

Why a table: SB3 checks few of them itself (`gamma: 1.5` trained, its values diverging); a value out of
its range should be one line naming the key, not a failure later.
"""

from __future__ import annotations

import math
from typing import Any

# key -> (low, high, whole number), as SB3 defines them; None for an open end
RANGES = {
    "gamma": (0.0, 1.0, False), "gae_lambda": (0.0, 1.0, False), "tau": (0.0, 1.0, False),
    "batch_size": (1, None, True), "n_steps": (1, None, True), "n_epochs": (1, None, True),
    "buffer_size": (1, None, True), "learning_starts": (0, None, True), "policy_delay": (1, None, True),
    "vf_coef": (0.0, None, False), "max_grad_norm": (0.0, None, False), "noise_std": (0.0, None, False),
    "target_policy_noise": (0.0, None, False), "target_noise_clip": (0.0, None, False),
    "gradient_steps": (1, None, True), "target_kl": (0.0, None, False), "ent_coef": (0.0, None, False),
    "clip_range": (0.0, None, False), "reward_scale": (0.0, None, False),
}
SPECIAL = {"gradient_steps": (-1,), "target_kl": (None,)}  # values SB3 gives a meaning outside the range


def number_error(value: Any, low, high, whole: bool) -> str | None:
    """Why ``value`` is not a number in [low, high] (a whole one if ``whole``), or None."""
    kind = "a whole number" if whole else "a number"
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return f"expected {kind}, got {value!r}"
    if whole and value != int(value):
        return f"expected a whole number, got {value!r}"
    if value < low or (high is not None and value > high):
        return f"{value!r} is outside [{low}, {'inf' if high is None else high}]"
    return None
