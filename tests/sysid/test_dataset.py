"""Measured-run loading (docs/formats.md, measured runs): every malformed case names file, row/field, expectation."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

import worm_env  # noqa: F401  (float64)
from worm_pipe.sysid.cli import InputError, main
from worm_pipe.sysid.dataset import load_dataset, load_run


def _csv(ds: Path) -> Path:
    return sorted(ds.glob("*.csv"))[0]


def _rows(path: Path) -> list[list[str]]:
    """Rows of the file; rows[i] is line i + 1 (the header is line 1)."""
    return list(csv.reader(path.read_text().splitlines()))


def _write(path: Path, rows) -> None:
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")


def _edit_csv(ds: Path, edit) -> Path:
    """Apply `edit(rows)` (in place; rows[i] is line i + 1) to the first run's CSV; returns its path."""
    p = _csv(ds)
    rows = _rows(p)
    edit(rows)
    _write(p, rows)
    return p


def _scale_column(rows, col: int, factor: float) -> None:
    for r in rows[1:]:
        if r[col]:
            r[col] = repr(float(r[col]) * factor)


def _edit_json(path: Path, fn) -> None:
    meta = json.loads(path.read_text())
    fn(meta)
    path.write_text(json.dumps(meta))


def _error(ds: Path) -> str:
    with pytest.raises(InputError) as exc:
        load_dataset(ds)
    return str(exc.value)


def test_clean_dataset_loads_with_missing_samples_kept(clean):
    data = load_dataset(clean)
    assert [r.name for r in data.runs] == sorted(p.stem for p in clean.glob("*.csv"))
    r = data.runs[1]
    rows = _rows(r.csv_path)
    assert r.n == len(rows) - 1  # no row dropped
    empty = sum(1 for row in rows[1:] for c in row[2:4] if c == "")
    assert empty > 0 and r.missing == empty
    assert np.isnan(r.x).sum() == empty
    assert "temperature_C" in r.extra and r.extra["temperature_C"].shape == (r.n,)
    assert r.known == ("m1", "m2") and r.noise_std_m == pytest.approx(1e-8)


def test_missing_column(ds):
    p = _csv(ds)
    rows = [[c for j, c in enumerate(r) if j != 1] for r in _rows(p)]
    _write(p, rows)
    msg = _error(ds)
    assert p.name in msg and "row 1" in msg and "'voltage'" in msg


def test_no_position_column(ds):
    p = _csv(ds)
    _write(p, [[r[0], r[1]] for r in _rows(p)])
    msg = _error(ds)
    assert p.name in msg and "x1 and/or x2" in msg


def test_single_position_column_is_accepted(ds):
    p = _csv(ds)
    _write(p, [[r[0], r[1], r[3]] for r in _rows(p)])
    run = load_run(p)
    assert run.has_block == (False, True) and np.isnan(run.x[:, 0]).all()


def test_non_monotonic_time(ds):
    def edit(rows):
        rows[10][0], rows[11][0] = rows[11][0], rows[10][0]

    p = _edit_csv(ds, edit)
    msg = _error(ds)
    assert p.name in msg and "row 12, column t" in msg and "strictly increasing" in msg


def test_non_uniform_time(ds):
    def edit(rows):
        for r in rows[50:]:
            r[0] = f"{float(r[0]) + 3e-6:.8e}"

    p = _edit_csv(ds, edit)
    msg = _error(ds)
    assert p.name in msg and "row 51, column t" in msg and "uniform" in msg


def test_a_step_that_changes_halfway_is_named_where_it_changes(ds):
    """The median step is the later one: the first step 'differs from the median' at row 3, which is
    not where the user has to look (a new-user pass)."""
    def edit(rows):
        t0, dt = float(rows[1][0]), float(rows[2][0]) - float(rows[1][0])
        for i, r in enumerate(rows[1:]):
            r[0] = f"{t0 + dt * i if i < 100 else t0 + dt * 100 + 0.5 * dt * (i - 100):.10e}"

    p = _edit_csv(ds, edit)
    msg = _error(ds)
    assert p.name in msg and "row 103, column t: the step changes from 1e-05 s (rows 2-102) to 5e-06 s" in msg


def test_a_semicolon_file_is_told_its_delimiter(ds):
    p = _csv(ds)
    p.write_text(p.read_text().replace(",", ";"))
    msg = _error(ds)
    assert p.name in msg and "missing column 't'" in msg and "delimiter" in msg


def test_time_in_milliseconds(ds):
    _edit_csv(ds, lambda rows: _scale_column(rows, 0, 1e6))  # 10 ms steps: far too slow / wrong unit
    msg = _error(ds)
    assert "column t" in msg and "wrong units" in msg


def test_nan_in_the_middle_of_a_column(ds):
    p = _edit_csv(ds, lambda rows: rows[40].__setitem__(2, "nan"))
    msg = _error(ds)
    assert p.name in msg and "row 41, column x1" in msg and "empty" in msg


def test_text_in_a_number_cell(ds):
    _edit_csv(ds, lambda rows: rows[7].__setitem__(1, "12.5V"))
    msg = _error(ds)
    assert "row 8, column voltage" in msg and "expected a number" in msg


def test_wrong_field_count(ds):
    _edit_csv(ds, lambda rows: rows[5].pop())
    msg = _error(ds)
    assert "row 6" in msg and "expected 5" in msg


def test_positions_in_micrometres(ds):
    _edit_csv(ds, lambda rows: _scale_column(rows, 2, 1e6))
    msg = _error(ds)
    assert "column x1" in msg and "wrong units" in msg


def test_voltage_in_millivolts(ds):
    _edit_csv(ds, lambda rows: _scale_column(rows, 1, 1e3))
    msg = _error(ds)
    assert "column voltage" in msg and "wrong units" in msg


def test_empty_voltage_cell_is_filled_and_counted(ds):
    p = _edit_csv(ds, lambda rows: rows[30].__setitem__(1, ""))
    run = load_run(p)
    assert run.filled_voltage == 1 and np.isfinite(run.voltage).all()
    rows = _rows(p)
    v = [float(r[1]) for r in (rows[29], rows[31])]
    assert run.voltage[29] == pytest.approx(np.mean(v))


def test_unknown_parameter_name(ds):
    j = _csv(ds).with_suffix(".json")
    _edit_json(j, lambda m: m["machine"]["bristles"].update({"static_forward": 0.004}))
    msg = _error(ds)
    assert j.name in msg and "bristles.static_forward" in msg and "unknown key" in msg


def test_unknown_known_name(ds):
    j = _csv(ds).with_suffix(".json")
    _edit_json(j, lambda m: m.update({"known": ["m1", "mass_front"]}))
    msg = _error(ds)
    assert j.name in msg and "known" in msg and "'mass_front'" in msg


def test_machine_value_off_by_orders_of_magnitude(ds):
    j = _csv(ds).with_suffix(".json")
    _edit_json(j, lambda m: m["machine"].update({"m1": 6.0e3}))  # grams written as kg
    msg = _error(ds)
    assert j.name in msg and "m1" in msg and "wrong units" in msg


def test_sensor_noise_in_nanometres(ds):
    j = _csv(ds).with_suffix(".json")
    _edit_json(j, lambda m: m.update({"sensor": {"noise_std_m": 10.0}}))
    msg = _error(ds)
    assert "sensor.noise_std_m" in msg and "wrong units" in msg


@pytest.mark.parametrize("where,value", [(("m1",), "0.006"), (("actuator", "stiffness"), "5.0e7"),
                                         (("bristles", "count"), "3")])
def test_a_quoted_number_in_the_sidecar_machine_is_refused(ds, where, value):
    """A JSON sidecar has numbers of its own: a quoted one is a slip, not read as the number it spells."""
    j = _csv(ds).with_suffix(".json")

    def quote(meta):
        block = meta["machine"]
        for key in where[:-1]:
            block = block[key]
        block[where[-1]] = value

    _edit_json(j, quote)
    msg = _error(ds)
    assert j.name in msg and f"machine.{'.'.join(where)} = {value!r}" in msg and "a string" in msg
    assert "wrong units" not in msg


def test_a_machine_named_by_a_number_is_not_a_quoted_number(ds):
    for j in ds.glob("*.json"):
        _edit_json(j, lambda m: m["machine"].update({"name": "2", "notes": "3"}))
    assert load_dataset(ds).machine.name == "2"


@pytest.mark.parametrize("value,says", [("1e-8", "a str"), (float("nan"), "finite"), (None, "a NoneType")])
def test_a_sensor_value_that_is_not_a_number_says_so(ds, value, says):
    j = _csv(ds).with_suffix(".json")
    _edit_json(j, lambda m: m.update({"sensor": {"noise_std_m": value}}))
    msg = _error(ds)
    assert "sensor.noise_std_m" in msg and says in msg and "wrong units" not in msg


def test_unknown_json_key_and_bad_json(ds):
    j = _csv(ds).with_suffix(".json")
    _edit_json(j, lambda m: m.update({"machina": {}}))
    assert "machina: unknown key" in _error(ds)
    j.write_text("{not json")
    msg = _error(ds)
    assert j.name in msg and "not valid JSON" in msg


def test_missing_json_and_orphan_json(ds):
    p = _csv(ds)
    p.with_suffix(".json").unlink()
    msg = _error(ds)
    assert p.with_suffix(".json").name in msg and "missing" in msg
    (ds / "lonely.json").write_text("{}")
    p.unlink()
    assert "lonely.json: no matching lonely.csv" in _error(ds)


def test_runs_must_share_the_machine(ds):
    j = sorted(ds.glob("*.json"))[1]
    _edit_json(j, lambda m: m["machine"]["actuator"].update({"gain": 1.2e-7}))
    msg = _error(ds)
    assert j.name in msg and "actuator.gain (1.2e-07 here" in msg  # both values: which file is wrong


def test_not_a_folder_and_empty_folder(tmp_path):
    with pytest.raises(InputError, match="not a folder"):
        load_dataset(tmp_path / "nope")
    with pytest.raises(InputError, match="no runs"):
        load_dataset(tmp_path)


def test_cli_bad_dataset_exits_2_with_one_line(ds, tmp_path, capsys):
    _edit_csv(ds, lambda rows: rows[12].__setitem__(0, rows[11][0]))
    code = main(["identify", str(ds), "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "row 13, column t" in err


def test_a_key_given_twice_in_a_sidecar_is_refused(ds):
    """JSON keeps the last of two equal keys without a word; the reader refuses them, as the YAML one does."""
    j = _csv(ds).with_suffix(".json")
    text = j.read_text()
    j.write_text(text.replace('"known":', '"known": ["m1"], "known":', 1))
    msg = _error(ds)
    assert j.name in msg and "duplicate key 'known'" in msg


def test_run_files_in_upper_case_are_refused_not_dropped(ds):
    p = _csv(ds)
    p.rename(p.with_suffix(".CSV"))
    p.with_suffix(".json").rename(p.with_suffix(".JSON"))
    msg = _error(ds)
    assert p.with_suffix(".CSV").name in msg and "lower-case .csv and .json" in msg
