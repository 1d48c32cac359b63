"""The lab twin: measured-like runs that replay exactly on the true machine."""

from __future__ import annotations

import json

import numpy as np
import pytest

import worm_env  # noqa: F401  (float64)
from sysid.cli import main
from sysid.dataset import load_dataset
from sysid.fit import Model, RunData, pooled, predictions
from sysid.synth import CROSSTALK, EFFECTS, NOISE_STD, true_machine
from worm_env.config import TERMS, load_machine


def test_cli_writes_runs_and_true_machine(tmp_path, capsys):
    out = tmp_path / "twin"
    assert main(["synth", "--effect", "tether_drag", "--out", str(out), "--runs", "3", "--samples", "400"]) == 0
    assert "wrote 3 runs" in capsys.readouterr().out
    ds = load_dataset(out)
    assert len(ds.runs) == 3 and all(r.n == 400 for r in ds.runs)
    assert {r.name.split("_", 1)[1] for r in ds.runs} == {"sine_100Hz", "sine_500Hz_20-130V", "chirp_50-900Hz"}
    truth = load_machine(out / "true_machine.yaml")
    assert "tether_drag" in truth.terms
    assert dict(truth.flat) == pytest.approx(dict(true_machine("tether_drag").flat))
    # the runs' JSON declares the nominal machine: no term on, so the effect is not given away
    meta = json.loads(ds.runs[0].json_path.read_text())
    assert "terms" not in meta["machine"] and "tether" not in meta["notes"]
    assert ds.machine.terms == frozenset()
    assert sum(r.missing for r in ds.runs) > 0 and all(r.x[0].tolist() != [0.0, 0.0] for r in ds.runs)


def test_every_effect_switches_its_term_on():
    for effect in EFFECTS:
        cfg = true_machine(effect)
        if effect in TERMS:
            assert effect in cfg.terms
        else:
            assert cfg.terms == frozenset()


def test_runs_replay_on_the_true_machine_to_the_noise(tmp_path):
    """The CSV voltage drives the true machine to the CSV positions, up to sensor noise."""
    from sysid.synth import synth_dataset

    synth_dataset("piezo_hysteresis", tmp_path, n_runs=3, n_samples=1500, seed=1)
    ds = load_dataset(tmp_path)
    truth = load_machine(tmp_path / "true_machine.yaml")
    rd = [RunData.from_run(r) for r in ds.runs]
    model = Model(truth, [], rd[0].dt)
    m, p = pooled(rd, predictions(model, np.zeros(0), rd))
    resid = m - p
    assert np.std(resid) == pytest.approx(NOISE_STD, rel=0.1)
    # and the nominal machine does not: the twin's true machine really differs
    nominal = Model(ds.machine, [], rd[0].dt)
    m, p = pooled(rd, predictions(nominal, np.zeros(0), rd))
    assert np.std(m - p) > 20 * NOISE_STD


def test_crosstalk_is_in_the_measurement_only(tmp_path):
    from sysid.synth import synth_dataset

    synth_dataset("sensor_crosstalk", tmp_path, n_runs=1, n_samples=800, seed=2)
    ds = load_dataset(tmp_path)
    r = ds.runs[0]
    model = Model(load_machine(tmp_path / "true_machine.yaml"), [], r.dt)
    rd = RunData.from_run(r)
    x = predictions(model, np.zeros(0), [rd])[0]
    ok = rd.mask[:, 0] > 0
    resid = (rd.meas[ok, 0] - rd.meas[ok, 0].mean()) - (x[ok, 0] - x[ok, 0].mean())
    slope = np.polyfit(r.voltage[ok] - r.voltage[ok].mean(), resid, 1)[0]
    assert slope == pytest.approx(CROSSTALK[0], rel=0.05)


def test_unknown_effect_is_rejected(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["synth", "--effect", "gravity_waves", "--out", str(tmp_path)])
    assert exc.value.code == 2 and "invalid choice" in capsys.readouterr().err
