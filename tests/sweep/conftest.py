"""Fixtures of the sweep tests: a SPEC writer and a Ray that is always shut down."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml


@pytest.fixture
def write_spec(tmp_path):
    """Write a SPEC mapping as YAML and return its path."""

    def write(spec: dict, name: str = "spec.yaml") -> Path:
        path = tmp_path / name
        path.write_text(yaml.safe_dump(spec, sort_keys=False), encoding="utf-8")
        return path

    return write


@pytest.fixture
def ray_shutdown():
    """Every test that may start Ray ends with it shut down, whatever happened."""
    yield
    import ray

    if ray.is_initialized():
        ray.shutdown()


SMALL = {  # a 2x2 design sweep with a short frequency grid (the CI budget)
    "name": "small",
    "machine": "round",
    "grid": {"bristles.count": [2, 4], "m1": [0.004, 0.006]},
    "drive": {"method": "best_sine", "freqs": [1000.0, 3000.0]},
    "seeds": [0],
    "objective": {"metric": "reward_speed_m_s", "mode": "max"},
}
