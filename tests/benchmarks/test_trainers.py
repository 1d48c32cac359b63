"""benchmarks.trainers --warm: the second JAX run loads the first one's compiles and learns the same."""

from __future__ import annotations

import pytest


@pytest.mark.slow
def test_the_warm_run_uses_the_cold_run_s_cache_and_learns_the_same(tmp_path):
    from worm_env.core import load_env_config
    from worm_pipe.benchmarks.trainers import run_jax_cold_warm

    cold, warm = run_jax_cold_warm(load_env_config("default"), 2048, seed=0, cache=str(tmp_path))
    assert any(p.is_file() for p in tmp_path.rglob("*"))  # the cold process wrote compiles there
    # a cache hit is the same executable: the same numbers, step for step (times aside)
    assert [(t, r) for t, _, r in cold] == [(t, r) for t, _, r in warm] and len(cold) == 2
