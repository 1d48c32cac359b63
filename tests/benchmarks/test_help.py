"""Every benchmark entry point answers --help with its usage and runs nothing (a fresh process each)."""

from __future__ import annotations

import subprocess
import sys

import pytest

MODULES = ["bench", "best_known", "closed_loop", "design_twins", "identify_speed", "sweep_scaling", "trainers",
           "vec_env", "voltage_channels"]


@pytest.mark.parametrize("name", MODULES)
def test_help_prints_usage_and_runs_nothing(name):
    res = subprocess.run([sys.executable, "-m", f"worm_pipe.benchmarks.{name}", "--help"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-500:]
    assert res.stdout.lower().startswith("usage:"), res.stdout[:200]  # a benchmark ignoring --help prints results
