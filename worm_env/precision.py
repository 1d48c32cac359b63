"""float64 per call: the model's arrays carry their dtype, and float64 needs JAX's x64 mode.

Importing `worm_env` leaves JAX's global config alone. A float64 computation runs inside
`float64()` (JAX's own `jax.enable_x64` context, thread-local), so float32 RL code and float64
evaluation or identification can share one process. jit caches key on the x64 state, so each
function compiles at most once per mode (`tests/worm_env/test_precision.py` checks it). Entering
and leaving the scope costs about 10 us (timeit, 2 shared cores), nothing next to a jitted step.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
from collections.abc import Callable, Iterator
from typing import Any


def is_float64(dtype: Any) -> bool:
    """True for float64 given as a string, a NumPy or a JAX dtype."""
    import numpy as np

    return np.dtype(dtype) == np.float64


@contextlib.contextmanager
def float64(enabled: bool = True) -> Iterator[None]:
    """JAX's x64 mode for the enclosed calls (`enabled=False`: leave the mode as it is)."""
    if not enabled:
        yield
        return
    import jax

    with jax.enable_x64(True):
        yield


def scope(dtype: Any) -> contextlib.AbstractContextManager:
    """The x64 scope a computation in `dtype` needs (a no-op for float32)."""
    return float64(is_float64(dtype))


def with_dtype_scope(fn: Callable) -> Callable:
    """Run `fn` inside `scope(...)` of its `dtype` argument, or of its `machine` if that is MachineParams."""
    sig = inspect.signature(fn)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        bound = sig.bind(*args, **kwargs)
        bound.apply_defaults()
        machine = bound.arguments.get("machine")
        dtype = machine.dtype if hasattr(machine, "v_min") else bound.arguments.get("dtype", "float32")
        with scope(dtype):
            return fn(*args, **kwargs)

    return wrapper


def enable_float64_process() -> None:
    """Turn x64 on for the whole process: for an application layer that computes in float64 throughout
    (`sysid` calls it on import). The core never calls it. Before JAX is imported this only sets
    JAX_ENABLE_X64 (so a command's `--help` need not load JAX)."""
    import os
    import sys

    if "jax" in sys.modules:
        sys.modules["jax"].config.update("jax_enable_x64", True)
    else:
        os.environ["JAX_ENABLE_X64"] = "1"
