"""Fixtures shared by the sysid tests."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from worm_pipe.sysid.synth import synth_dataset


@pytest.fixture(scope="session")
def clean(tmp_path_factory) -> Path:
    """A small no-effect twin (2 runs x 300 samples, independent integrator); copy it before damaging it."""
    d = tmp_path_factory.mktemp("clean")
    synth_dataset("none", d, n_runs=2, n_samples=300, seed=3)
    return d


@pytest.fixture
def ds(clean, tmp_path) -> Path:
    """A fresh copy of `clean` a test may edit."""
    d = tmp_path / "ds"
    shutil.copytree(clean, d)
    return d
