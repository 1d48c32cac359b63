"""The trusted band: below the modes the model idealises, and the rigid model's fast drives outside it."""

import pytest

from worm_env.bristle import GEOMETRY_ESTIMATES, contact_mode_hz
from worm_env.config import load_machine
from worm_env.trusted import idealised_modes_hz, trusted_band_hz


def test_default_machine_band_excludes_the_rigid_models_fast_regime():
    cfg = load_machine("round")
    lo, hi = trusted_band_hz(cfg.flat, cfg.bristle_type)
    assert lo < 500.0 < hi  # the seed's operating point is inside
    assert hi < 3200.0 / 2  # the best-tuned rigid sine (3.2 kHz) and the 4 kHz learned vibration are not


def test_a_compliant_machine_models_the_contact_mode_itself():
    cfg = load_machine("round")
    rigid = idealised_modes_hz(cfg.flat, "round")
    compliant = idealised_modes_hz({**cfg.flat, "terms.bristle_compliance.stiffness": 3e4}, "round")
    assert "block_on_bristles" in rigid and "block_on_bristles" not in compliant
    assert trusted_band_hz({**cfg.flat, "terms.bristle_compliance.stiffness": 3e4}, "round")[1] >= \
        trusted_band_hz(cfg.flat, "round")[1]


def test_heavier_blocks_lower_the_band():
    cfg = load_machine("round")
    heavy = {**cfg.flat, "m1": 4 * cfg.flat["m1"], "m2": 4 * cfg.flat["m2"]}
    g = GEOMETRY_ESTIMATES["round"]
    assert idealised_modes_hz(heavy, "round")["block_on_bristles"] == pytest.approx(
        contact_mode_hz(g, int(cfg.flat["bristles.count"]), 4 * cfg.flat["m1"]))
    assert trusted_band_hz(heavy, "round")[1] < trusted_band_hz(cfg.flat, "round")[1]
