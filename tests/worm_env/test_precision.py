"""float64 per call: the x64 scope is local, and jit compiles once per mode, not once per call."""

import jax
import jax.numpy as jnp

from worm_env.precision import float64, is_float64, scope


def test_scope_is_local_and_jit_caches_per_mode():
    @jax.jit
    def f(x):
        return x * 2.0

    before = jax.config.jax_enable_x64
    for _ in range(3):
        with float64():
            assert f(jnp.ones(2, jnp.float64)).dtype == jnp.float64
        assert f(jnp.ones(2, jnp.float32)).dtype == jnp.float32
    assert f._cache_size() == 2  # one trace per (x64 mode, dtype): six calls, two compiles
    assert jax.config.jax_enable_x64 == before


def test_scope_follows_the_dtype():
    assert is_float64("float64") and is_float64(jnp.float64) and not is_float64("float32")
    with scope("float64"):
        assert jax.config.jax_enable_x64
    with scope(jnp.float32):
        assert jnp.zeros(1, jnp.float32).dtype == jnp.float32
