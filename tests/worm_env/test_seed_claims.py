"""The seed paper's stated findings, at the named operating point of `worm_env.paper`, on the `seed` machine."""

import json

import numpy as np
import pytest

from worm_env.paper import reproduce
from worm_env.simulate import simulate_waveform
from worm_env.waveforms import shape_table


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    return out, reproduce(out)


def test_forward_net_motion_with_regressive_motion(paper):
    m = paper[1]["cases"]["round"]
    assert m["advance_per_cycle_m"] > 10e-6
    assert m["regress_per_cycle_m"] > 1e-9  # regressive motion exists ...
    assert m["regress_per_cycle_m"] < 0.1 * m["advance_per_cycle_m"]  # ... but the net motion is forward


def test_the_seed_machine_gives_the_recorded_numbers(paper):
    """README's table: the `seed` machine is the rigid machine those numbers were measured on, unchanged."""
    s = paper[1]
    assert s["operating_point"]["machine"] == "seed"
    m = s["cases"]["round"]
    assert m["advance_per_cycle_m"] == pytest.approx(23.94e-6, rel=1e-3)
    assert m["regress_per_cycle_m"] == pytest.approx(0.068e-6, rel=2e-2)
    assert m["speed_m_s"] == pytest.approx(11.97e-3, rel=1e-3)
    assert s["cases"]["rectangular"]["speed_m_s"] == pytest.approx(9.45e-3, rel=1e-3)
    assert s["round_over_rectangular_speed"] == pytest.approx(1.27, abs=5e-3)


def test_the_seed_machine_is_rigid(seed_cfg):
    from worm_env.config import load_machine

    assert seed_cfg.terms == frozenset()
    assert load_machine("seed_rectangular").terms == frozenset()


def test_velocities_in_antiphase(paper):
    assert paper[1]["velocity_correlation"] < -0.9


def test_viscous_part_shifts_but_keeps_path_per_cycle(paper):
    s = paper[1]
    assert s["viscous_initial_shift_m"] > 1e-8  # a visible shift of the initial deformation
    assert abs(s["viscous_advance_change"]) < 0.05


def test_round_faster_than_rectangular(paper):
    assert paper[1]["round_over_rectangular_speed"] > 1.1


def test_round_faster_than_rectangular_across_frequencies(seed_cfg):
    from worm_env.config import load_machine

    rect = load_machine("seed_rectangular")
    table = shape_table("sine", 0.0, 150.0)
    for f in (300.0, 1000.0, 2000.0):
        r = simulate_waveform(seed_cfg, table, f, 8, samples_per_cycle=100).metrics["speed_m_s"]
        q = simulate_waveform(rect, table, f, 8, samples_per_cycle=100).metrics["speed_m_s"]
        assert r > q, f"at {f} Hz round {r} <= rectangular {q}"


def test_no_locomotion_below_adhesive_friction_and_locomotion_above(seed_cfg):
    k_g = seed_cfg.flat["actuator.stiffness"] * seed_cfg.flat["actuator.gain"]  # N per volt
    f_static = 3 * seed_cfg.flat["bristles.static_fwd"]  # weakest holding force: front, forward
    below, above = 0.9 * f_static / k_g, 1.5 * f_static / k_g
    still = simulate_waveform(seed_cfg, shape_table("sine", 0.0, below), 100.0, 5)
    moving = simulate_waveform(seed_cfg, shape_table("sine", 0.0, above), 100.0, 5)
    assert np.max(np.abs(still.x)) == 0.0
    assert moving.metrics["advance_per_cycle_m"] > 0.0
    assert np.max(np.abs(moving.x)) > 1e-12


def test_figures_and_summary_written(paper):
    out, summary = paper
    for name in ("fig6_paths", "fig7_velocities", "fig8_viscous", "fig9_round_vs_rectangular"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    assert json.loads((out / "paper.json").read_text()) == json.loads(json.dumps(summary))
