"""EMPS rig: published benchmark numbers, augmented model, simulation, loader and CLI errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from worm_pipe.sysid import cli, emps, metrics
from worm_pipe.sysid.report import REPORT_KEYS

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "emps"
needs_data = pytest.mark.skipif(
    not (DATA / emps.ESTIMATION_FILE).is_file() or not (DATA / emps.VALIDATION_FILE).is_file(),
    reason=f"EMPS benchmark files not found in {DATA}",
)


@pytest.fixture(scope="module")
def study():
    est, val = emps.load_dataset(DATA)
    return emps.run_study(est, val, progress=False)


@needs_data
def test_base_model_reproduces_published_errors(study):
    assert study.base.rel_err_pct == pytest.approx(emps.PUBLISHED["estimation_pct"], abs=0.3)
    assert metrics.relative_error_pct(*study.base_val) == pytest.approx(
        emps.PUBLISHED["validation_pct"], abs=0.3
    )
    p = study.base.model.params  # Script_IDIM_LS prints M1 = 95.1089, FV1 = 203.5034, FC1 = 20.3935
    assert p["M_kg"] == pytest.approx(95.11, abs=0.05) and p["Fc_N"] == pytest.approx(20.39, abs=0.05)


@needs_data
def test_asymmetric_friction_matches_published(study):
    assert study.fits["asymmetric_friction"].rel_err_pct == pytest.approx(
        emps.PUBLISHED["asymmetric_estimation_pct"], abs=0.1
    )


@needs_data
def test_augmented_model_beats_target_and_is_selected(study):
    assert study.selection.effect != "none"
    assert [r.effect for r in study.selection.results if r.accepted] == [study.selection.effect]
    assert metrics.relative_error_pct(*study.after_val) < 5.2
    assert study.after.bic < study.base.bic


@needs_data
def test_closed_loop_simulation_tracks_and_improves(study):
    before = metrics.rmse(study.val.qm, study.sim_before["q"])
    after = metrics.rmse(study.val.qm, study.sim_after["q"])
    assert before < 1e-5 and after <= before
    # the simulated controller reproduces the logged one (pulses included) to a few %
    assert metrics.relative_error_pct(study.val.vir, study.sim_after["vir"]) < 6.0
    assert study.pulse_gain == pytest.approx(1.0, abs=0.05)


def test_scalar_friction_matches_regressors():
    rng = np.random.default_rng(3)
    effects = ("asymmetric_friction", "stribeck", "position_force")
    names = emps.column_names(effects)
    model = emps.EmpsModel(
        effects,
        {n: float(v) for n, v in zip(names, rng.normal(size=len(names)), strict=True)},
        vs=0.02,
        q_range=(0.0, 0.25),
    )
    q, v = rng.uniform(0, 0.25, 50), rng.uniform(-0.1, 0.1, 50)
    cols = emps.regressors(effects, q, v, np.zeros(50), model.vs, model.q_range)
    vec = np.column_stack(cols[1:]) @ model.theta()[1:]
    assert np.allclose(vec, [model.friction_scalar(a, b) for a, b in zip(q, v, strict=True)])


def test_fractional_sampling_is_exact_for_cubics():
    x = np.arange(100.0)
    f = 0.3 * x**3 - x**2 + 2
    xs = np.arange(10, 90, 7) + 0.37
    assert np.allclose(emps.sample_at(f, np.arange(10, 90, 7), 0.37), 0.3 * xs**3 - xs**2 + 2)


def test_loader_names_missing_file_and_variable(tmp_path):
    with pytest.raises(emps.EmpsDataError, match="file not found"):
        emps.load_run(tmp_path / "DATA_EMPS.mat")
    n = 2000
    scipy.io.savemat(
        tmp_path / "DATA_EMPS.mat",
        {"t": np.arange(n) * 1e-3, "qm": np.zeros(n), "qg": np.zeros(n), "kp": 1.0, "kv": 1.0, "gtau": 35.0},
    )
    with pytest.raises(emps.EmpsDataError, match="missing variable.*vir") as exc:
        emps.load_run(tmp_path / "DATA_EMPS.mat")
    assert "\n" not in str(exc.value)


def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys):
    assert cli.main(["emps", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no such directory" in err
    n = 2000  # a folder whose estimation file lacks `qm`
    scipy.io.savemat(tmp_path / emps.ESTIMATION_FILE, {"t": np.arange(n) * 1e-3, "vir": np.zeros(n)})
    assert cli.main(["emps", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "missing variable(s) qm" in err


def test_cli_help_works(capsys):
    for argv in (["--help"], ["emps", "--help"]):
        assert cli.main(argv) == 0
    assert "OUT_DIR" in capsys.readouterr().out


@needs_data
def test_cli_end_to_end_writes_files(tmp_path):
    out = tmp_path / "emps"
    assert cli.main(["emps", str(DATA), "--out", str(out), "--no-progress"]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert tuple(rep)[: len(REPORT_KEYS)] == REPORT_KEYS
    assert {"rmse_m", "nrmse", "relative_force_error"} <= set(rep["error_after"])
    assert rep["error_after"]["relative_force_error"] < 5.2 < rep["error_before"]["relative_force_error"]
    assert sum(c["accepted"] for c in rep["candidates"]) == 1
    assert (out / "report.md").read_text().count("](") >= 5
    assert (out / "calibrated.yaml").read_text().startswith("# EMPS rig parameters")
    assert (out / "position_validation.png").is_file() and (out / "force_validation.png").is_file()


def test_module_entry_point_reports_bad_input(tmp_path):
    """`python -m worm_pipe.sysid.cli` must catch the same InputError class as the console script."""
    res = subprocess.run(
        [sys.executable, "-m", "worm_pipe.sysid.cli", "emps", str(tmp_path / "nope"), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "no such directory" in res.stderr
