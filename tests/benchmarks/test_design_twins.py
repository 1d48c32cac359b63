"""`python -m worm_pipe.benchmarks.design_twins`: its scoring of the issue's targets, and its refusals.

The benchmark's numbers are measured by running it and written in the README; never asserted here.
"""

from pathlib import Path

import numpy as np
import pytest

from worm_pipe.benchmarks import design_twins as dt


def test_targets_are_met_and_missed_by_the_ratio_rule():
    s = dt.score_twin(designed=0.010, sine_true=0.0100, optimum_true=0.0125, nominal_designed=0.006,
                      predicted=0.0115, interval=[0.0112, 0.0118], effect=True)
    assert s["vs_sine_true"]["value"] == pytest.approx(1.0) and s["vs_sine_true"]["met"] is True
    assert s["vs_optimum_true"]["value"] == pytest.approx(0.8) and s["vs_optimum_true"]["met"] is False
    assert s["vs_nominal_design"]["value"] == pytest.approx(10 / 6) and s["vs_nominal_design"]["met"] is True
    p = s["prediction"]  # outside the interval, but 13 % off the prediction: the +-20 % rule holds
    assert not p["inside_interval"] and p["within_20_percent"] and p["met"]
    assert p["relative_error"] == pytest.approx(-0.0015 / 0.0115)


def test_the_best_known_drive_on_the_true_machine_bounds_the_nominal_target():
    # the true optimum (12.5) over the nominal design (10): 1.25x, so no known drive meets 1.5x
    s = dt.score_twin(designed=0.011, sine_true=0.009, optimum_true=0.0125, nominal_designed=0.010,
                      predicted=0.011, interval=[0.010, 0.012], effect=True)
    best = s["vs_nominal_design"]["best_known"]
    assert best["value"] == pytest.approx(1.25) and best["met"] is False
    # a designed drive faster than the search's optimum is itself the best known
    s = dt.score_twin(designed=0.016, sine_true=0.009, optimum_true=0.0125, nominal_designed=0.010,
                      predicted=0.016, interval=[0.015, 0.017], effect=True)
    assert s["vs_nominal_design"]["best_known"]["value"] == pytest.approx(1.6)
    assert s["vs_nominal_design"]["best_known"]["met"] is True


def test_a_ratio_over_a_backward_speed_is_undefined_not_a_win():
    s = dt.score_twin(designed=-0.002, sine_true=-0.004, optimum_true=0.001, nominal_designed=0.003,
                      predicted=0.01, interval=[0.009, 0.011], effect=True)
    assert s["vs_sine_true"]["value"] is None and s["vs_sine_true"]["met"] is None
    assert "<= 0" in s["vs_sine_true"]["why"]
    assert s["vs_optimum_true"]["met"] is None and s["prediction"]["met"] is False


def test_no_effect_twin_has_no_nominal_target_and_missing_numbers_are_not_measured():
    s = dt.score_twin(designed=0.01, sine_true=0.01, optimum_true=None, nominal_designed=None,
                      predicted=0.01, interval=[0.0099, 0.0101], effect=False)
    assert "vs_nominal_design" not in s
    assert s["vs_optimum_true"] == {"value": None, "target": 0.9, "met": None, "why": "not measured"}
    assert s["prediction"]["inside_interval"]


def test_summary_counts_met_out_of_measured():
    good = {"targets": dt.score_twin(0.01, 0.01, 0.01, 0.005, 0.01, [0.009, 0.011], True)}
    bad = {"targets": dt.score_twin(0.005, 0.01, None, 0.005, 0.01, [0.009, 0.011], True)}
    backward = {"targets": dt.score_twin(0.01, 0.01, 0.01, -0.002, 0.01, [0.009, 0.011], True)}
    summ = dt.summarise([good, bad, backward, {"cell": "x", "error": "not run"}])
    assert summ["twins"] == 4 and summ["done"] == 3
    assert summ["vs_sine_true"] == {"met": 2, "measured": 3, "undefined": 0}
    assert summ["vs_optimum_true"] == {"met": 2, "measured": 2, "undefined": 0}
    assert summ["vs_nominal_design"] == {"met": 1, "measured": 2, "undefined": 1, "attainable": 2}
    assert summ["prediction"] == {"met": 2, "measured": 3, "undefined": 0}


def test_the_interval_is_widened_by_the_measured_discrepancy():
    js = {"predicted_reward_speed_m_s": 0.02, "predicted_interval_parameters_m_s": [0.019, 0.021],
          "predicted_interval_m_s": [0.018, 0.022]}
    assert dt._combined_interval(js, {"relative": 0.1}) == pytest.approx([0.017, 0.023])
    old = {"predicted_reward_speed_m_s": 0.02, "predicted_interval_m_s": [0.019, 0.021]}  # before the term
    assert dt._combined_interval(old, {"relative": 0.0}) == pytest.approx([0.019, 0.021])


def test_too_few_runs_is_one_line_exit_2_before_any_work(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        dt.main(["--out", str(tmp_path / "b"), "--runs", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and "at least 2" in err[0]
    assert not (tmp_path / "b").exists()


@pytest.mark.slow
def test_oracle_scoring_agrees_with_the_evaluator():
    """Two integrators written independently, one drive (a bristle-compliance twin's true machine, the
    full-swing sine at 700 Hz), the evaluator's window: within 2 %."""
    from worm_env.waveforms import shape_table
    from worm_pipe.agents.baselines import evaluate_table
    from worm_pipe.sysid.synth import true_machine

    truth = true_machine("bristle_compliance", seed=0)
    table = shape_table("sine", 0.0, 150.0)
    ref = dt.oracle_rates(truth, table, 700.0)
    jax_rate = evaluate_table(truth, table, 700.0)["reward_speed_m_s"]
    assert ref["reward_speed_m_s"] > 0 and jax_rate > 0
    assert abs(ref["reward_speed_m_s"] - jax_rate) <= 0.02 * jax_rate
    assert np.isfinite(ref["speed_m_s"])


def test_a_condition_picks_the_matrix_column_of_the_twins(tmp_path):
    """``--condition noisy_command``: the same noisy channel, with the generator's command recorded."""
    plain = dt._paths(tmp_path, "none", 0, 3, 2000)
    cmd = dt._paths(tmp_path, "none", 0, 3, 2000, "noisy_command")
    assert "--record-command" in cmd["synth"] and "--record-command" not in plain["synth"]
    assert cmd["data"] != plain["data"] and "3e-4" in cmd["synth"]


def test_a_later_round_measures_every_earlier_design_on_the_same_twin(tmp_path):
    """Round k: the first round's synth (same twin, seed and channel) into its own folder, one
    ``--drive`` per earlier design; its stages write next to its data, never over round 1's."""
    first = dt._paths(tmp_path, "bristle_compliance", 0, 3, 2000, "noisy_command")
    played = [first["design"] / "drive.csv", tmp_path / "r2_design" / "drive.csv"]
    r3 = dt._round_paths(first, 3, played)
    out = r3["synth"].index("--out")  # only --out differs, and the drives follow
    assert r3["synth"][:out + 1] == first["synth"][:out + 1] and r3["synth"][out + 2: len(first["synth"])] == \
        first["synth"][out + 2:]
    assert r3["synth"][len(first["synth"]):] == ["--drive", str(played[0]), "--drive", str(played[1])]
    assert r3["data"] == Path(f"{first['data']}_r3")
    assert {r3[k] for k in ("design", "speeds", "held", "score")}.isdisjoint(
        {first[k] for k in ("design", "speeds", "held", "score")})


def test_the_summary_of_later_rounds_is_kept_apart(tmp_path):
    from types import SimpleNamespace

    rows = [{"cell": "none", "seed": 0, "round": k, "error": "not run"} for k in (1, 2)]
    args = SimpleNamespace(rounds=2, runs=3, samples=2000, quick=True, condition="noisy")
    summ = dt._write(tmp_path, rows, 0.0, args)
    assert summ["twins"] == 1 and summ["rounds"]["2"]["twins"] == 1
    assert "none s0 round 2 | error: not run" in (tmp_path / "design_twins.md").read_text()


def test_the_fit_models_error_on_a_measured_drive_is_measured_against_the_oracle(tmp_path):
    """On a smooth drive the fit's integrator at the truth stays within the position noise (the
    oracle agrees to nm there); a Prandtl-Ishlinskii twin has no term to run it with."""
    from worm_env.waveforms import save_waveform_csv
    from worm_pipe.sysid.synth import NOISE_STD, synth_dataset

    synth_dataset("none", tmp_path / "twin", n_runs=1, n_samples=200, seed=2)
    save_waveform_csv(tmp_path / "drive.csv", 75.0 - 75.0 * np.cos(2 * np.pi * np.arange(256) / 256), 1 / 300.0)
    fid = dt.drive_fidelity(tmp_path / "twin", "none", tmp_path / "drive.csv", 1500)
    assert 0.0 < fid["rmse_m_fit_step"] < NOISE_STD and 0.0 < fid["rmse_m_quarter_step"] < NOISE_STD
    assert fid["oracle_rmse_m_quarter_grid"] < NOISE_STD and fid["oracle_rmse_m_tight_tolerances"] < NOISE_STD
    pi = dt.drive_fidelity(tmp_path / "twin", "hysteresis_prandtl_ishlinskii", tmp_path / "drive.csv", 10)
    assert "skipped" in pi
