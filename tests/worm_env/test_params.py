"""`make_params`: NumPy on concrete values (nothing compiled), jnp on traced ones, the same machine."""

import subprocess
import sys

import jax
import numpy as np
import pytest

from worm_env import precision
from worm_env.config import load_machine
from worm_env.physics.params import make_params

# every term on, an incline and per-block overrides: each branch of make_params
FLAT_EDITS = {"terms.incline.angle_deg": 7.5, "terms.bristle_compliance.stiffness": 3.0e4,
              "terms.bristle_compliance.damping": 0.2, "terms.piezo_hysteresis.alpha": 0.1,
              "terms.piezo_hysteresis.beta": 0.01, "terms.piezo_hysteresis.gamma": 0.01,
              "terms.tether_drag.force": 0.002, "terms.tether_drag.per_metre": 0.01, "rear.static_fwd": 0.02}


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_concrete_and_traced_builds_give_the_same_machine(dtype):
    cfg = load_machine("round")
    flat = {**cfg.flat, **FLAT_EDITS}
    with precision.scope(dtype):
        dt = jax.numpy.dtype(dtype)
        host = make_params(flat, cfg.kind, dt)
        traced = jax.jit(lambda f: make_params(f, cfg.kind, dt))(flat)
    assert (host.compliance, host.hysteresis, host.tether) == (True, True, True)
    for name, a in vars(host).items():
        if isinstance(a, bool):
            assert a == getattr(traced, name)
            continue
        assert isinstance(a, jax.Array) and a.dtype == dt, name  # device arrays, as the jnp build gives
        b = np.asarray(getattr(traced, name))
        # the same operations in the same precision; the incline's sine may round 1 ulp apart
        np.testing.assert_allclose(np.asarray(a), b, rtol=2 * np.finfo(dt).eps, atol=0, err_msg=name)


START_UP = """
import logging, jax, numpy as np
jax.config.update("jax_log_compiles", True)
compiles = []
class Count(logging.Handler):
    def emit(self, record):
        if record.getMessage().startswith("Compiling"):
            compiles.append(record.getMessage()[:80])
logging.getLogger("jax").addHandler(Count())
from worm_env import core
from worm_pipe.agents import ppo_jax
params = core.make_env_params(machine="round")
ppo_jax.init_policy(np.zeros(2, np.uint32), 19, 16, ppo_jax.PPOConfig())  # a raw key: PRNGKey(0) compiles
print(len(compiles), compiles)
"""


def test_building_the_env_and_the_policy_compiles_nothing():
    """Eager jnp compiles each operation once per process (~20 ms each: 19 of them at the JAX trainer's
    start-up before); built on the host, nothing is compiled until the first jitted call."""
    out = subprocess.run([sys.executable, "-c", START_UP], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[0] == "0", out.stdout
