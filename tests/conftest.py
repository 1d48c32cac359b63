"""Shared fixtures. float64 runs choose x64 per call (worm_env.precision); importing worm_env changes nothing."""

import os
from pathlib import Path

import pytest

import worm_env  # noqa: F401

# the commands' persistent compilation cache (worm_env.compile_cache) stays off in the tests unless asked
# for: every run compiles from scratch, with nothing carried over from an earlier run in ~/.cache;
# tests/worm_env/test_compile_cache.py turns it on in a folder of its own
os.environ.setdefault("WORM_PIPE_COMPILE_CACHE", "off")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def seed_cfg():
    """The seed's own rigid machine (configs/machine/seed.yaml): what the seed-claim numbers are on."""
    from worm_env.config import load_machine

    return load_machine("seed")


@pytest.fixture(scope="session")
def round_cfg():
    from worm_env.config import load_machine

    return load_machine("round")


try:  # property tests (hypothesis): modest example counts so `make test` stays fast; no deadline (JAX compiles)
    from hypothesis import HealthCheck, settings

    settings.register_profile("project", max_examples=25, deadline=None,
                              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    settings.register_profile("thorough", max_examples=500, deadline=None,
                              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "project"))  # thorough: a longer search
except ImportError:  # pragma: no cover
    pass
