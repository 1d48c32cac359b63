"""Pure-JAX model of the two-mass bristled machine (no Gymnasium, SB3, torch or plotting here)."""

from worm_env.physics.model import (
    INTEGRATORS,
    MachineState,
    Trace,
    backward_travel,
    initial_state,
    position,
    rollout,
)
from worm_env.physics.params import MachineParams, make_params, stack_params

__all__ = [
    "INTEGRATORS",
    "MachineParams",
    "MachineState",
    "Trace",
    "backward_travel",
    "initial_state",
    "make_params",
    "position",
    "rollout",
    "stack_params",
]
