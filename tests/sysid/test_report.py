"""report.json: exactly the docs/formats.md, report.json keys, plain JSON, NaN rejected."""

import json

import numpy as np
import pytest

from worm_pipe.sysid.report import REPORT_KEYS, build_report, write_report


def _kwargs(**over):
    kw = dict(
        dataset="data/x",
        fit_runs=["a"],
        validation_runs=["b"],
        noise_floor_m=np.float64(1e-8),
        error_before={"rmse_m": np.float32(2e-6), "nrmse": 0.2},
        error_after={"rmse_m": 1e-6, "nrmse": 0.1},
        effect="viscous_friction",
        evidence="residual grows with velocity",
        candidates=[
            {"effect": "viscous_friction", "nrmse": 0.1, "bic": np.float64(-5.0), "accepted": np.bool_(True)},
            {"effect": "incline", "nrmse": 0.19, "bic": 3.0, "accepted": False},
        ],
        params_before={"m1": 0.005},
        params_after={"m1": 0.005, "viscous": np.array(0.3)},
    )
    kw.update(over)
    return kw


def test_the_keys_are_the_documented_ones_in_order():
    """REPORT_KEYS against the user-facing copy of the contract (docs/formats.md), not against itself."""
    from pathlib import Path

    doc = (Path(__file__).parents[2] / "docs" / "formats.md").read_text()
    block = doc.split("## Identification report (`report.json`)", 1)[1].split("```json", 1)[1].split("```", 1)[0]
    documented = json.loads(block)
    assert tuple(documented)[: len(REPORT_KEYS)] == REPORT_KEYS


def test_exact_keys_and_plain_types(tmp_path):
    rep = build_report(**_kwargs())
    assert tuple(rep) == REPORT_KEYS
    jpath, mpath = write_report(tmp_path, rep, plots=[("fit", tmp_path / "fit.png")])
    back = json.loads(jpath.read_text())
    assert tuple(back) == REPORT_KEYS
    assert back["candidates"][0]["accepted"] is True
    assert isinstance(back["noise_floor_m"], float)
    md = mpath.read_text()
    assert "| viscous_friction | 0.1 | -5 | yes |" in md
    assert "![fit](fit.png)" in md  # relative link


def test_extra_keys_allowed_after_required():
    rep = build_report(
        **_kwargs(error_after={"rmse_m": 1e-6, "nrmse": 0.1, "relative_force_error": 3.0}),
        extra_block={"x": 1},
    )
    assert tuple(rep)[: len(REPORT_KEYS)] == REPORT_KEYS and list(rep)[-1] == "extra_block"
    assert rep["error_after"]["relative_force_error"] == 3.0


@pytest.mark.parametrize(
    "over",
    [
        {"error_after": {"rmse_m": float("nan"), "nrmse": 0.1}},
        {"params_after": {"viscous": np.inf}},
        {"noise_floor_m": np.float64("nan")},
    ],
)
def test_nan_or_inf_rejected(over, tmp_path):
    with pytest.raises(ValueError, match="finite"):
        build_report(**_kwargs(**over))


@pytest.mark.parametrize(
    "over, msg",
    [
        ({"error_before": {"nrmse": 0.2}}, "rmse_m"),
        ({"effect": "incline"}, "accepted"),
        ({"effect": "none"}, "accepted"),
        ({"candidates": [{"effect": "incline", "nrmse": 0.1, "bic": 1.0}]}, "exactly the keys"),
    ],
)
def test_contract_violations_rejected(over, msg):
    with pytest.raises(ValueError, match=msg):
        build_report(**_kwargs(**over))


def test_markdown_counts_filled_voltage_and_missing_samples():
    """Issue 10: an interpolated voltage cell is reported with its count, never silent."""
    from worm_pipe.sysid.report import render_markdown

    rep = {"dataset": "d", "fit_runs": ["a"], "validation_runs": ["b"], "noise_floor_m": 1e-8,
           "effect": "none", "evidence": "e", "error_before": {"rmse_m": 1.0}, "error_after": {"rmse_m": 1.0},
           "candidates": [], "params_before": {}, "params_after": {},
           "missing_samples": {"a": 0, "b": 4}, "filled_voltage_samples": {"a": 2, "b": 0}}
    text = render_markdown(rep)
    assert "empty voltage cells filled by interpolation: 2 (a: 2)" in text
    assert "missing position samples (masked in the loss): 4 (b: 4)" in text


def test_markdown_names_the_floor_selection_uses_beside_the_position_noise():
    """report.md gave the position noise alone, ten times under the floor the selection and
    `rms_over_floor` divide by (a new-user pass): both are printed where identify has both."""
    from worm_pipe.sysid.report import render_markdown

    rep = {"dataset": "d", "fit_runs": ["a"], "validation_runs": ["b"], "noise_floor_m": 1e-8,
           "effect": "none", "evidence": "e", "error_before": {"rmse_m": 1.0}, "error_after": {"rmse_m": 1.0},
           "candidates": [], "params_before": {}, "params_after": {}}
    assert "effective floor" not in render_markdown(rep)  # EMPS: no voltage noise, one floor
    text = render_markdown({**rep, "effective_floor_m": 1.2e-7})
    assert "- noise floor: 1e-08 m (positions); effective floor 1.2e-07 m (with the voltage noise)" in text
