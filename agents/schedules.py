"""rl_zoo3's learning-rate schedules, read once for both trainers (`lin_0.005` in a train YAML).

Why a module of its own: SB3 (`agents.sb3`) and the JAX PPO (`agents.ppo_jax`) read the same
convention, and neither should import the other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from worm_env.errors import InputError


@dataclass(frozen=True, repr=False)
class LinearSchedule:
    """rl_zoo3's `lin_<v>`: v * progress_remaining (v at the start, 0 at the end); picklable and hashable
    (a frozen config that holds one stays a static jit argument)."""

    initial_value: float

    def __call__(self, progress_remaining: float) -> float:
        return progress_remaining * self.initial_value

    def __repr__(self) -> str:
        return f"lin_{self.initial_value:g}"


def parse_schedule(where: str, key: str, value: Any, error: type[InputError] = InputError) -> float | LinearSchedule:
    """A number >= 0 or rl_zoo3's `lin_<number>`; anything else is `error` naming the key."""
    if isinstance(value, bool):
        raise error(f"{where}: {key}: expected a number or lin_<number>, got {value!r}")
    if isinstance(value, int | float):
        if not np.isfinite(value) or value < 0:
            raise error(f"{where}: {key}: expected a finite number >= 0, got {value!r}")
        return float(value)
    if isinstance(value, str) and value.startswith("lin_"):
        try:
            v = float(value[4:])
        except ValueError:
            v = float("nan")
        if np.isfinite(v) and v >= 0:
            return LinearSchedule(v)
    raise error(f"{where}: {key}: expected a number or lin_<number> (rl_zoo3 schedule), got {value!r}")
