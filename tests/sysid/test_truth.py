"""The oracle of what a twin's data allow: its true machine scored as identify scores a fit."""

from __future__ import annotations

from worm_pipe.sysid import identify, truth
from worm_pipe.sysid.fit import Model, predictions
from worm_pipe.sysid.synth import synth_dataset


def test_the_true_machine_predicts_the_twin_far_better_than_the_nominal_one(clean):
    """The truth, driven by the estimated voltage, against the machine the fit starts from (every
    parameter off nominal by up to 20 %): the oracle holds the truth, not the nominal values."""
    st = identify.load_state(clean)
    got = truth.errors(clean, st)
    nominal = Model(st.ds.machine, [], st.fit_rd[0].dt)  # the runs' sidecar machine: the nominal one
    err_nominal = identify.errors(st.val_rd, predictions(nominal, [], st.val_rd))["rmse_m"]
    assert got["validation_m"] < err_nominal / 3.0
    assert got["fit_m"] > 0.5 * st.floor  # the position noise is in it: the truth scores no better than that
    assert truth.errors(clean)["validation_m"] == got["validation_m"]  # the same without a state passed


def test_a_prandtl_ishlinskii_machine_is_not_representable(tmp_path, clean):
    synth_dataset("piezo_hysteresis", tmp_path / "pi", n_runs=1, n_samples=50, seed=0, hysteresis="prandtl_ishlinskii")
    assert not truth.representable(tmp_path / "pi")
    assert truth.representable(clean)
    assert not truth.representable(tmp_path)  # no true_machine.yaml at all
