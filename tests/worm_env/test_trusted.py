"""The trusted band: below the modes the model idealises, and the rigid model's fast drives outside it."""

import pytest

from worm_env.bristle import GEOMETRY_ESTIMATES, contact_mode_hz
from worm_env.config import load_machine
from worm_env.trusted import idealised_modes_hz, trusted_band_hz


def test_default_machine_band_excludes_the_rigid_models_fast_regime():
    cfg = load_machine("seed")
    lo, hi = trusted_band_hz(cfg.flat, cfg.bristle_type)
    assert lo < 500.0 < hi  # the seed's operating point is inside
    assert hi < 3200.0 / 2  # the best-tuned rigid sine (3.2 kHz) and the 4 kHz learned vibration are not


def test_a_compliant_machine_models_the_contact_mode_itself():
    cfg = load_machine("seed")
    rigid = idealised_modes_hz(cfg.flat, "round")
    compliant = idealised_modes_hz({**cfg.flat, "terms.bristle_compliance.stiffness": 3e4}, "round")
    assert "block_on_bristles" in rigid and "block_on_bristles" not in compliant
    assert trusted_band_hz({**cfg.flat, "terms.bristle_compliance.stiffness": 3e4}, "round")[1] >= \
        trusted_band_hz(cfg.flat, "round")[1]


def test_heavier_blocks_lower_the_band():
    cfg = load_machine("seed")
    heavy = {**cfg.flat, "m1": 4 * cfg.flat["m1"], "m2": 4 * cfg.flat["m2"]}
    g = GEOMETRY_ESTIMATES["round"]
    assert idealised_modes_hz(heavy, "round")["block_on_bristles"] == pytest.approx(
        contact_mode_hz(g, int(cfg.flat["bristles.count"]), 4 * cfg.flat["m1"]))
    assert trusted_band_hz(heavy, "round")[1] < trusted_band_hz(cfg.flat, "round")[1]


@pytest.mark.parametrize("name", ["round", "rectangular", "double_round"])
def test_a_geometry_preset_band_comes_from_its_own_geometry(name):
    """The preset models its contact mode (compliance on), so its bending mode sets the band."""
    from worm_env.bristle import bending_mode_hz

    cfg = load_machine(name)
    assert set(idealised_modes_hz(cfg)) == {"bristle_bending"}
    assert trusted_band_hz(cfg)[1] == pytest.approx(0.5 * bending_mode_hz(cfg.geometry))


def test_the_geometry_block_is_read_not_the_estimate_of_the_type(tmp_path):
    from worm_env.config import from_dict, save_machine, to_dict

    raw = to_dict(load_machine("round"))
    raw["bristles"]["geometry"]["free_length"] = 0.02  # twice as long: the bending mode falls 4x
    longer = from_dict(raw)
    save_machine(longer, tmp_path / "long.yaml")
    back = load_machine(tmp_path / "long.yaml")
    assert trusted_band_hz(back)[1] == pytest.approx(trusted_band_hz(load_machine("round"))[1] / 4, rel=1e-6)
    assert trusted_band_hz(back.flat, back.bristle_type) == trusted_band_hz(load_machine("round"))  # the estimate


def test_a_rigid_geometry_machine_keeps_the_contact_mode_of_its_geometry():
    cfg = load_machine("rectangular").without_terms()
    modes = idealised_modes_hz(cfg)
    assert modes["block_on_bristles"] == pytest.approx(contact_mode_hz(cfg.geometry, 3, 0.005))
