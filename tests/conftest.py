"""Shared fixtures. float64 runs choose x64 per call (worm_env.precision); importing worm_env changes nothing."""

from pathlib import Path

import pytest

import worm_env  # noqa: F401

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def round_cfg():
    from worm_env.config import load_machine

    return load_machine("round")
