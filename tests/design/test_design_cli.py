"""worm-design: refusals up front, and on a twin from the independent integrator a drive that holds
on the twin's TRUE machine (an oracle the design never sees)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from worm_pipe.design import pipeline
from worm_pipe.design.cli import main


def test_help_does_not_import_jax():
    code = "import sys; from worm_pipe.design.cli import main; rc = main(['--help']); print('jax' in sys.modules, rc)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().endswith("False 0")


def test_missing_dataset_is_one_line_exit_2(tmp_path, capsys):
    assert main([str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a folder" in err[0]


def test_foreign_out_folder_is_refused_before_any_work(tmp_path, capsys):
    (tmp_path / "data").mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main([str(tmp_path / "data"), "--out", str(out)]) == 2
    assert (out / "notes.txt").read_text() == "mine"


def test_draws_stay_inside_the_intervals(seed_cfg):
    iv = {"bristles.static_fwd": (0.0035, 0.0045), "actuator.gain": (1.0e-7, 1.1e-7)}
    ms = pipeline.draw_machines(seed_cfg, iv, 8, seed=0)
    assert len(ms) == 8
    for k, (lo, hi) in iv.items():
        vals = [m.flat[k] for m in ms]
        assert lo <= min(vals) and max(vals) <= hi and max(vals) - min(vals) > 0.5 * (hi - lo)


def test_identify_draws_are_used_when_present_and_schema_misses_skipped(seed_cfg, tmp_path):
    """calibrated_draws.yaml (joint, correlations kept) replaces the box; a draw the schema refuses (a kinetic
    level above its static one) is skipped, never clipped into a machine."""
    s = seed_cfg.flat["bristles.static_fwd"]
    good = [{"bristles.static_fwd": s * f, "bristles.kinetic_fwd": 0.8 * s * f} for f in (0.9, 1.0, 1.1)]
    bad = {"bristles.static_fwd": s, "bristles.kinetic_fwd": 2.0 * s}
    path = tmp_path / "calibrated_draws.yaml"
    path.write_text(yaml.safe_dump([*good, bad, {**good[0], "terms.unknown.x": 1.0}]))
    draws = pipeline.load_draws(path, seed_cfg)
    assert len(draws) == 5 and "terms.unknown.x" not in draws[4]
    ms = pipeline.machines_over(seed_cfg, {"actuator.gain": (1.0e-7, 1.1e-7)}, draws, 16, seed=0)
    assert [m.flat["bristles.static_fwd"] for m in ms] == pytest.approx([s * 0.9, s, s * 1.1, s * 0.9])
    assert all(m.flat["actuator.gain"] == seed_cfg.flat["actuator.gain"] for m in ms)  # not the box
    assert len(pipeline.machines_over(seed_cfg, {"actuator.gain": (1.0e-7, 1.1e-7)}, [], 4, seed=0)) == 4
    assert pipeline.load_draws(tmp_path / "absent.yaml", seed_cfg) == []
    box = pipeline.draws_box(good)
    assert box["bristles.static_fwd"] == pytest.approx((0.9 * s, 1.1 * s)) and pipeline.draws_box([]) == {}


def test_tuned_sine_stays_in_the_band(seed_cfg):
    d = pipeline.tuned_sine(seed_cfg, (100.0, 400.0), 7)
    assert 100.0 <= d.frequency_hz <= 400.0


@pytest.mark.slow
def test_learner_gives_a_drive_in_the_band(seed_cfg):
    drive, action = pipeline.learned(seed_cfg, {}, (100.0, 500.0), timesteps=1024, seed=0)
    assert 100.0 <= drive.frequency_hz <= 500.0
    assert drive.table.shape == (256,) and np.all(np.abs(action) <= 1.0)


@pytest.mark.slow
def test_designed_drive_holds_on_the_true_machine(tmp_path):
    from worm_env.config import load_machine
    from worm_env.trusted import trusted_band_hz
    from worm_env.waveforms import load_waveform_csv
    from worm_pipe.agents.baselines import evaluate_tables
    from worm_pipe.sysid.synth import synth_dataset

    data, out = tmp_path / "twin", tmp_path / "design"
    synth_dataset("bristle_compliance", data, n_runs=3, n_samples=3000, seed=1)
    assert main([str(data), "--out", str(out), "--quick", "--no-learner", "--no-progress"]) == 0
    rep = json.loads((out / "drive.json").read_text())
    options = json.loads((out / "design.json").read_text())  # the resolved options, written first
    assert options["quick"] is True and options["no_learner"] is True and options["budget"]["ppo_timesteps"] == 0
    for key in ("frequency_hz", "predicted_reward_speed_m_s", "predicted_speed_m_s", "predicted_interval_m_s",
                "trusted_band_hz", "method", "baselines", "machine"):
        assert key in rep
    lo, hi = rep["trusted_band_hz"]
    assert lo <= rep["frequency_hz"] <= hi
    assert rep["out_of_band_power"] < 1e-9  # every harmonic of the written drive inside the band too
    table, period = load_waveform_csv(out / "drive.csv")
    assert table.size >= 256 and abs(1.0 / period - rep["frequency_hz"]) < 1e-6 * rep["frequency_hz"]
    # the oracle: the twin's true machine, which the design never saw
    true = load_machine(data / "true_machine.yaml")
    designed = evaluate_tables(true, table[None], [1.0 / period])[0]["reward_speed_m_s"]
    sine = pipeline.tuned_sine(true, tuple(trusted_band_hz(true.flat, true.bristle_type)), 25)
    sine_true = evaluate_tables(true, sine.table[None], [sine.frequency_hz])[0]["reward_speed_m_s"]
    assert designed >= 0.95 * sine_true


def test_drive_json_carries_the_contract_keys(seed_cfg, tmp_path, monkeypatch):
    from worm_pipe.design.report import drive_json

    table = np.linspace(0.0, 150.0, 256)
    sine = pipeline.Drive("sine_tuned", table, 300.0, {"reward_speed_m_s": 0.01, "speed_m_s": 0.011}, [0.009, 0.01])
    opt = pipeline.Drive("trajopt", table, 400.0, {"reward_speed_m_s": 0.02, "speed_m_s": 0.021}, [0.018, 0.02])
    result = {"best": opt, "candidates": [sine, opt], "band": (50.0, 500.0), "machines": [seed_cfg]}
    monkeypatch.chdir(tmp_path)
    js = drive_json(seed_cfg, result, {"effect": "none"}, Path("design_out"), 1.0)
    assert js["machine"] == str(tmp_path.resolve() / "design_out" / "identify" / "calibrated.yaml")  # any folder
    assert js["predicted_reward_speed_m_s"] == 0.02 and js["predicted_speed_m_s"] == 0.021
    lo, hi = js["predicted_interval_m_s"]
    assert lo <= js["predicted_mean_over_uncertainty_m_s"] <= hi
    assert js["baselines"]["sine_tuned"]["frequency_hz"] == 300.0 and js["method"] == "trajopt"
    assert js["trusted_band_hz"] == [50.0, 500.0]
    # a ramp at 400 Hz has harmonics above 500 Hz: the report says how much (the design cuts its candidates)
    from worm_env.waveforms import out_of_band_fraction

    assert js["out_of_band_power"] == out_of_band_fraction(table, 400.0, 500.0) and js["out_of_band_power"] > 0.1


def test_interval_adds_the_model_discrepancy_to_the_parameter_interval():
    table = np.zeros(256)
    d = pipeline.Drive("trajopt", table, 400.0, {"reward_speed_m_s": 0.02, "speed_m_s": 0.021},
                       [0.019, 0.020, 0.021], discrepancy=0.1)
    lo, hi = d.parameter_interval()
    assert lo < hi and d.interval() == pytest.approx([lo - 0.002, hi + 0.002])
    assert d.summary()["interval_parameters_m_s"] == [lo, hi]


def test_parameter_interval_holds_the_calibrated_speed():
    """A drive optimised on the calibrated machine can beat it on every draw: the interval still holds it."""
    d = pipeline.Drive("trajopt", np.zeros(256), 700.0, {"reward_speed_m_s": 0.0206, "speed_m_s": 0.02},
                       [0.012, 0.015, 0.019])
    lo, hi = d.parameter_interval()
    assert lo == pytest.approx(np.percentile([0.012, 0.015, 0.019], 2.5)) and hi == 0.0206


def test_run_travel_reads_through_missing_samples():
    x = np.full((500, 2), np.nan)  # the middle of the run is all missing: only the ends count
    x[:30], x[-30:] = [3e-4, -2e-4], [3e-4 + 1e-4, -2e-4 + 3e-4]  # offsets cancel
    x[-5, 0] = x[3, 1] = np.nan
    assert pipeline.run_travel(x) == pytest.approx(2e-4, rel=1e-12)


@pytest.mark.slow
def test_discrepancy_is_small_for_the_true_machine_and_large_for_a_wrong_one(tmp_path):
    """Held-out runs of the oracle integrator: the true machine's travel error is the integrators'
    and the noise's; a machine with 20 % less stack gain misses the travel by much more."""
    from worm_env.config import load_machine
    from worm_pipe.sysid.identify import split_runs
    from worm_pipe.sysid.synth import synth_dataset

    synth_dataset("none", tmp_path, n_runs=3, n_samples=2000, seed=0)
    true = load_machine(tmp_path / "true_machine.yaml")
    names = split_runs(sorted(p.stem for p in tmp_path.glob("run*.csv")))[1]
    right = pipeline.model_discrepancy(true, tmp_path, names)
    wrong = pipeline.model_discrepancy(true.with_values({"actuator.gain": 0.8 * true.flat["actuator.gain"]}),
                                       tmp_path, names)
    assert set(right["runs"]) == set(names)
    assert right["relative"] < 0.05 and wrong["relative"] > max(0.1, 3 * right["relative"])


def test_overwrite_with_refused_data_keeps_the_old_design(tmp_path, capsys):
    """`--overwrite` clears OUT only after the dataset is checked: data identify would refuse leave it."""
    from worm_pipe.design.cli import MARKER

    (tmp_path / "data").mkdir()  # a folder with no runs in it
    out = tmp_path / "out"
    out.mkdir()
    (out / MARKER[0]).write_text("{}")
    (out / "notes.txt").write_text("mine")
    assert main([str(tmp_path / "data"), "--out", str(out), "--overwrite"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert (out / "notes.txt").read_text() == "mine" and (out / MARKER[0]).exists()


def test_overwrite_with_a_one_run_dataset_keeps_the_old_design(tmp_path, capsys):
    """A dataset of one run (identify needs one to fit and one to validate) was refused only after
    `--overwrite` had deleted the old drive.csv, drive.json and report.md (a new-user pass)."""
    from worm_pipe.sysid.synth import synth_dataset

    synth_dataset("none", tmp_path / "data", n_runs=1, n_samples=400, seed=0)
    out = tmp_path / "out"
    out.mkdir()
    old = {"drive.json": '{"frequency_hz": 1}', "drive.csv": "t,voltage\n", "report.md": "# old\n", "mine.txt": "x"}
    for name, text in old.items():
        (out / name).write_text(text)
    assert main([str(tmp_path / "data"), "--out", str(out), "--overwrite", "--quick"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "need at least 2" in err[-1] and str(tmp_path / "data") in err[-1]
    assert {p.name: p.read_text() for p in out.iterdir()} == old  # nothing cleared, nothing added


@pytest.mark.parametrize("left", [["design.json", "identify"], ["drive.json", "drive.csv"]])
def test_an_interrupted_or_older_design_folder_is_a_design_folder(tmp_path, capsys, left):
    """An interrupted design leaves design.json (written first) beside identify/: --overwrite replaces it
    (it blocked every rerun as 'holds no run'); a finished one from before design.json has drive.json."""
    out = tmp_path / "out"
    out.mkdir()
    for name in left:
        (out / name).mkdir() if "." not in name else (out / name).write_text("{}")
    (tmp_path / "data").mkdir()
    assert main([str(tmp_path / "data"), "--out", str(out)]) == 2
    assert f"holds another run ({left[0]}); pass --overwrite" in capsys.readouterr().err
    assert main([str(tmp_path / "data"), "--out", str(out), "--overwrite"]) == 2
    assert "holds" not in capsys.readouterr().err  # past the folder check, refused for the data
