"""The benchmark matrix: interval coverage against the twin's truth, the summary, the table, and its bad-input exits."""

from __future__ import annotations

import pytest

from worm_env.config import save_machine
from worm_pipe.sysid.matrix import interval_coverage, summarise, table
from worm_pipe.sysid.synth import nominal_machine


def test_intervals_are_counted_against_the_true_machine_and_foreign_names_skipped(tmp_path):
    truth = nominal_machine()
    save_machine(truth, tmp_path / "true_machine.yaml")
    k_fwd = truth.flat["bristles.static_fwd"]
    rep = {"params_interval": {
        "bristles.static_fwd": [0.9 * k_fwd, 1.1 * k_fwd],  # holds
        "bristles.stribeck_velocity": [0.0, 1e-9],  # misses
        "terms.viscous_friction.x": [0.0, 1.0],  # the twin has no such parameter: not counted
    }}
    assert interval_coverage(rep, tmp_path / "true_machine.yaml") == [1, 2]


def test_summary_and_table_carry_the_coverage():
    rows = [
        {"cell": "none", "condition": "noisy", "seed": 0, "expected": "none", "named": "none", "ok": True,
         "floor_m": 1e-8, "before_m": 3e-8, "after_m": 3e-8, "identify_s": 40.0, "interval_holds": [2, 6],
         "truth_m": 1.2e-7},
        {"cell": "viscous_friction", "condition": "noisy", "seed": 0, "expected": "viscous_friction",
         "named": "tether_drag", "ok": False, "floor_m": 1e-8, "before_m": 9e-7, "after_m": 4e-7,
         "identify_s": 50.0, "interval_holds": [1, 5]},
    ]
    s = summarise(rows)
    assert s["right_effect"] == 1 and s["error_down_3x"] == 0 and s["none_base_within_10x_floor"] == 1
    assert s["intervals_hold_truth"] == [3, 11]
    assert s["none_truth_within_10x_floor"] == 0  # the truth itself at 12x: the data, not the fit, miss 10x
    md = table(rows)
    assert "| 2/6 |" in md and "| NO |" in md and md.count("\n") == 3
    assert "| 3.0 | 12.0 | 2/6 |" in md  # before / floor, then truth / floor
    assert "| 90.0 |  | 1/5 |" in md  # no truth measured: a blank cell, not a number


@pytest.mark.parametrize("argv", [["--jobs", "0"], ["--runs", "-1"], ["--runs", "1"], ["--samples", "100"],
                                  ["--seeds", "-1"], ["--cells", "nosuch"]])
def test_bad_input_is_one_line_and_exit_2_before_any_work(argv, tmp_path, capsys):
    from worm_pipe.sysid.matrix import main

    assert main(["--out", str(tmp_path / "m"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error:" in err
    assert not (tmp_path / "m").exists()


def test_an_out_folder_under_a_file_is_refused(tmp_path, capsys):
    from worm_pipe.sysid.matrix import main

    (tmp_path / "afile").write_text("x")
    assert main(["--out", str(tmp_path / "afile" / "m")]) == 2
    assert "is a file, so" in capsys.readouterr().err
