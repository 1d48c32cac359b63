"""Shared fixtures. Importing worm_env enables float64 in JAX before any test builds arrays."""

from pathlib import Path

import pytest

import worm_env  # noqa: F401

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def round_cfg():
    from worm_env.config import load_machine

    return load_machine("round")
