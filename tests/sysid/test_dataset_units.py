"""Measured-run reader, issue 10: units caught by magnitude, exact header names, offsets that keep
their digits, interpolated voltage counted, the simulator's own traces accepted; and a property test
(arbitrary CSV text gives a Run or the project's one error, never another exception)."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import worm_env  # noqa: F401  (float64)
from worm_env.errors import InputError
from worm_pipe.sysid.dataset import DatasetError, load_dataset, load_run


@pytest.fixture
def run_csv(ds) -> Path:
    return sorted(ds.glob("*.csv"))[0]


def _map_column(path: Path, name: str, fn) -> None:
    rows = list(csv.reader(path.read_text().splitlines()))
    j = rows[0].index(name)
    for r in rows[1:]:
        if r[j].strip():
            r[j] = repr(fn(float(r[j])))
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")


def test_positions_in_millimetres_are_refused(run_csv):
    for col in ("x1", "x2"):
        _map_column(run_csv, col, lambda v: v * 1e3)
    with pytest.raises(DatasetError, match="free stroke"):
        load_run(run_csv)


def test_one_position_column_in_millimetres_is_refused(run_csv):
    rows = list(csv.reader(run_csv.read_text().splitlines()))
    j = rows[0].index("x2")
    run_csv.write_text("\n".join(",".join(r[:j] + r[j + 1:]) for r in rows) + "\n")
    load_run(run_csv)  # x1 alone, in metres: fine
    _map_column(run_csv, "x1", lambda v: v * 1e3)
    with pytest.raises(DatasetError, match="x1 moves at"):
        load_run(run_csv)


def test_time_in_milliseconds_and_voltage_in_millivolts_are_refused(run_csv, tmp_path):
    shutil.copy(run_csv, tmp_path / "orig.csv")
    _map_column(run_csv, "t", lambda v: v * 1e3)
    with pytest.raises(DatasetError, match="wrong units"):
        load_run(run_csv)
    shutil.copy(tmp_path / "orig.csv", run_csv)
    _map_column(run_csv, "voltage", lambda v: v * 1e3)
    with pytest.raises(DatasetError, match="wrong units"):
        load_run(run_csv)


@pytest.mark.parametrize("bad", ["X1", "X2", "Voltage", "T", " x1 ".replace(" ", "") + " "])
def test_header_names_are_exact(run_csv, bad):
    text = run_csv.read_text().splitlines()
    good = bad.strip().lower()
    header = [bad if c == good else c for c in text[0].split(",")]
    run_csv.write_text("\n".join([",".join(header), *text[1:]]) + "\n")
    if bad.strip() == good:  # surrounding spaces are stripped: the same name
        load_run(run_csv)
        return
    with pytest.raises(DatasetError, match="names are exact"):
        load_run(run_csv)


def test_absurd_offset_is_refused_a_moderate_one_kept(run_csv, tmp_path):
    shutil.copy(run_csv, tmp_path / "orig.csv")
    _map_column(run_csv, "x1", lambda v: v + 1.0)  # 1 m: float64 keeps 2e-16 m
    assert load_run(run_csv).x[0, 0] == pytest.approx(1.0, abs=1e-3)
    shutil.copy(tmp_path / "orig.csv", run_csv)
    _map_column(run_csv, "x1", lambda v: v + 1e9)
    with pytest.raises(DatasetError, match="offset"):
        load_run(run_csv)


def test_interpolated_voltage_is_counted_on_run_and_dataset(run_csv):
    rows = list(csv.reader(run_csv.read_text().splitlines()))
    j = rows[0].index("voltage")
    rows[10][j] = rows[20][j] = ""
    run_csv.write_text("\n".join(",".join(r) for r in rows) + "\n")
    assert load_run(run_csv).filled_voltage == 2
    assert load_dataset(run_csv.parent).filled_voltage == 2


def test_worm_sim_trace_is_an_identifiable_run(tmp_path, capsys):
    from worm_env.sim_cli import main

    assert main(["--freq", "500", "--cycles", "4", "--trace", str(tmp_path / "run"), "--json"]) == 0
    run = load_run(tmp_path / "run.csv")  # issue 10: noise_std_m 0.0 was refused
    assert run.noise_std_m > 0 and run.has_block == (True, True)
    assert main(["--freq", "500", "--cycles", "4", "--trace", str(tmp_path / "noisy"), "--noise", "1e-8"]) == 0
    noisy = load_run(tmp_path / "noisy.csv")
    assert noisy.noise_std_m == 1e-8
    assert np.std(noisy.x[:, 0] - run.x[:, 0]) == pytest.approx(1e-8, rel=0.2)


@pytest.mark.parametrize("content", [b"\x00\x01\x02binary", "t,voltage,x1\n1,2,3\n".encode("utf-16")])
def test_binary_or_non_utf8_csv_is_one_error(run_csv, content):
    run_csv.write_bytes(content)
    with pytest.raises(InputError):
        load_run(run_csv)


_cell = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.just(""),
                  st.text(max_size=4), st.integers(-10, 10).map(str))


@given(header=st.lists(st.sampled_from(["t", "voltage", "x1", "x2", "X1", "extra", ""]), min_size=0, max_size=5),
       rows=st.lists(st.lists(_cell, min_size=0, max_size=5), max_size=8), raw=st.binary(max_size=40))
def test_arbitrary_csv_gives_a_run_or_an_input_error(clean, tmp_path_factory, header, rows, raw):
    d = tmp_path_factory.mktemp("prop")
    src = sorted(clean.glob("*.csv"))[0]
    shutil.copy(src.with_suffix(".json"), d / "r.json")
    text = "\n".join(",".join(r) for r in [header, *rows])
    (d / "r.csv").write_bytes(text.encode("utf-8") + raw)
    try:
        run = load_run(d / "r.csv")
    except InputError:
        return
    assert run.n >= 2 and np.all(np.diff(run.t) > 0)


def test_a_command_column_in_another_case_is_refused_not_kept_as_an_extra(run_csv):
    """`Command` would stay an extra column and the recorded command would go unused without a word."""
    lines = run_csv.read_text().splitlines()
    rows = [lines[0] + ",Command", *(ln + ",0.0" for ln in lines[1:])]
    run_csv.write_text("\n".join(rows) + "\n")
    with pytest.raises(DatasetError, match="column 'Command' is not 'command'"):
        load_run(run_csv)
