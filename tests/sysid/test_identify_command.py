"""`worm-sysid identify`'s command line: the run and `--check`, the dry run that fits and writes nothing."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from worm_pipe.sysid.cli import main


def _blank_x1(csv_path: Path, count: int) -> None:
    """Empty ``count`` x1 cells that hold a sample: that many more missing samples."""
    lines = list(csv.reader(csv_path.read_text().splitlines()))
    col = lines[0].index("x1")
    present = [row for row in lines[1:] if row[col].strip()]
    for row in present[40:40 + count]:
        row[col] = ""
    csv_path.write_text("\n".join(",".join(r) for r in lines) + "\n")


def _summary(capsys, ds: Path) -> dict:
    assert main(["identify", str(ds), "--check", "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_check_reports_the_runs_split_and_gaps_and_writes_nothing(ds, tmp_path, monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    before = {r["name"]: r["missing_samples"] for r in _summary(capsys, ds)["runs"]}
    first = sorted(ds.glob("*.csv"))[0]
    _blank_x1(first, 7)
    files = sorted(p.name for p in ds.iterdir())
    s = _summary(capsys, ds)
    names = sorted(p.stem for p in ds.glob("*.csv"))
    assert [r["name"] for r in s["runs"]] == names
    assert sorted(s["fit_runs"] + s["validation_runs"]) == names and s["fit_runs"] and s["validation_runs"]
    missing = {r["name"]: r["missing_samples"] for r in s["runs"]}
    assert missing == {n: before[n] + (7 if n == first.stem else 0) for n in names}
    assert all(r["samples"] == 300 and r["voltage_source"] == "record" for r in s["runs"])
    assert s["noise_floor_m"] > 0
    assert list(work.iterdir()) == [] and sorted(p.name for p in ds.iterdir()) == files


def test_check_prints_a_table_a_person_reads(clean, capsys):
    assert main(["identify", str(clean), "--check"]) == 0
    out = capsys.readouterr().out
    for name in (p.stem for p in clean.glob("*.csv")):
        assert name in out
    assert "nothing was fitted or written (--check)" in out
    assert "identify would fit 1 run and validate on 1;" in out  # two runs: one fits, one validates


def test_check_refuses_bad_data_in_one_line(ds, capsys):
    first = sorted(ds.glob("*.csv"))[0]
    first.write_text("\n".join(first.read_text().splitlines()[:101]) + "\n")
    assert main(["identify", str(ds), "--check"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("worm-sysid identify: error: ") and "too short" in err


def test_check_refuses_the_options_it_would_ignore_and_a_run_needs_out(clean, tmp_path, capsys):
    assert main(["identify", str(clean), "--check", "--out", str(tmp_path / "o")]) == 2
    assert "leave out --out" in capsys.readouterr().err
    assert main(["identify", str(clean), "--check", "--bootstrap", "5"]) == 2
    assert "leave out --bootstrap" in capsys.readouterr().err
    assert main(["identify", str(clean)]) == 2
    assert "--out OUT_DIR is required" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
