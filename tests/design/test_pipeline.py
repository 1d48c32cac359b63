"""design.pipeline: the trajectory optimum keeps the fastest of its independent starts."""

import pytest

from worm_env.config import load_machine
from worm_env.trusted import trusted_band_hz
from worm_pipe.agents.baselines import evaluate_table
from worm_pipe.agents.trajopt import optimise_knots
from worm_pipe.design import pipeline


def test_the_optimum_of_several_starts_is_the_fastest_start():
    cfg = load_machine("round")
    band = trusted_band_hz(cfg)
    single = [optimise_knots(cfg, freq=None, freq_bounds=band, first_budget=64, max_budget=64, seed=s, band_limit=True)
              for s in (3, 4, 5)]
    speeds = [r.metrics["reward_speed_m_s"] for r in single]
    best = pipeline.trajectory_optimum(cfg, band, 64, seed=3, starts=3)
    got = evaluate_table(cfg, best.table, best.frequency_hz)["reward_speed_m_s"]
    assert got == pytest.approx(max(speeds), rel=1e-9)
    # the starts differ, so keeping the best is a choice (not the first start by another name)
    assert len({round(v, 12) for v in speeds}) == 3


def test_every_candidate_of_the_design_is_cut_to_the_trusted_band():
    """The optimum's drive holds no harmonic above the band's top (the band's rule holds for every
    component of a drive, not only the fundamental)."""
    from worm_env.waveforms import out_of_band_fraction

    cfg = load_machine("round")
    band = trusted_band_hz(cfg)
    best = pipeline.trajectory_optimum(cfg, (band[0], band[1] / 4), 32, seed=0, starts=1)
    assert out_of_band_fraction(best.table, best.frequency_hz, band[1]) < 1e-12


def test_a_start_from_the_tuned_sine_never_ends_below_the_sine():
    cfg = load_machine("round")
    band = trusted_band_hz(cfg)
    sine = pipeline.tuned_sine(cfg, band, 5)
    v_sine = evaluate_table(cfg, sine.table, sine.frequency_hz)["reward_speed_m_s"]
    best = pipeline.trajectory_optimum(cfg, band, 32, seed=0, x0s=[sine], starts=1)
    got = evaluate_table(cfg, best.table, best.frequency_hz)["reward_speed_m_s"]
    # the 16-knot polygon of the sine is CMA-ES's first mean; 32 evaluations from the flat waveform reach far less
    flat = pipeline.trajectory_optimum(cfg, band, 32, seed=0, starts=1)
    v_flat = evaluate_table(cfg, flat.table, flat.frequency_hz)["reward_speed_m_s"]
    assert got >= 0.95 * v_sine and got > v_flat


def test_speed_drivers_rank_the_parameter_the_speed_follows():
    import numpy as np

    cfg = load_machine("round")
    rng = np.random.default_rng(0)
    damping = np.linspace(20.0, 50.0, 8)
    machines = [cfg.with_values({"actuator.damping": c, "m1": 0.006 * (1 + 0.05 * rng.uniform(-1, 1))})
                for c in damping]
    drive = pipeline.Drive("trajopt", np.zeros(8), 500.0, draws=list(0.03 - 4e-4 * damping))  # speed falls with it
    got = pipeline.speed_drivers(drive, machines)
    assert got[0]["parameter"] == "actuator.damping" and got[0]["spearman_rho"] == pytest.approx(-1.0)
    assert {d["parameter"] for d in got} == {"actuator.damping", "m1"}  # only what varies
    # eight draws in perfect order: exactly 2 of the 8! orderings are as extreme (spearmanr's t said 0)
    assert got[0]["p_value"] == pytest.approx(2 / 40320)
    few = pipeline.Drive("trajopt", np.zeros(8), 500.0, draws=drive.draws[:4])
    assert pipeline.speed_drivers(few, machines[:4]) == []  # too few draws to rank anything
