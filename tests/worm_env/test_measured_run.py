"""The measured-run writer: what it writes, the project's reader accepts, NaN as an empty cell."""

import numpy as np
import pytest

from worm_env.config import load_machine, to_dict
from worm_env.measured_run import csv_text, write_run
from worm_pipe.sysid.dataset import load_run


def test_nan_is_an_empty_cell_and_known_columns_come_first():
    text = csv_text({"extra": np.array([1.0, 2.0]), "x1": np.array([0.0, np.nan]), "t": np.array([0.0, 1e-5])})
    lines = text.splitlines()
    assert lines[0] == "t,x1,extra"
    assert lines[2].split(",")[1] == ""


def test_unequal_columns_are_refused():
    with pytest.raises(ValueError, match="equal length"):
        csv_text({"t": np.zeros(3), "x1": np.zeros(2)})


def test_written_run_reads_back(tmp_path):
    n = 400
    t = np.arange(n) * 1e-5
    volt = 75 + 75 * np.sin(2 * np.pi * 500 * t)
    x1 = 1e-6 * np.sin(2 * np.pi * 500 * t)
    x1[7] = np.nan
    meta = {"machine": to_dict(load_machine("round")), "known": ["m1"], "sensor": {"noise_std_m": 1e-8}}
    write_run(tmp_path / "r1", {"t": t, "voltage": volt, "x1": x1, "x2": -x1, "temp": t * 0 + 23}, meta)
    run = load_run(tmp_path / "r1.csv")
    assert run.t.size == n
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left behind
    assert "temp" in run.extra
