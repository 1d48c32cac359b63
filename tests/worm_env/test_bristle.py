"""Bristle geometry -> contact forces: the elastica against closed forms and mechanical identities."""

import dataclasses
import math

import numpy as np
import pytest

from worm_env import bristle as B
from worm_env.errors import InputError

ROUND = B.BristleGeometry()


@pytest.mark.parametrize("direction", [-1, 0, 1])
def test_small_deflection_matches_the_straight_cantilever(direction):
    g = dataclasses.replace(ROUND, preload=1e-7)  # 1e-5 of the length
    n = B.solve_contact(g, direction).normal_force
    assert n == pytest.approx(B.linear_normal_force(g, direction, g.mu_kinetic), rel=2e-3)


def test_small_deflection_anisotropy_is_the_wedge_formula():
    g = dataclasses.replace(ROUND, preload=1e-7, mu_static=0.3, mu_kinetic=0.3)
    lv = B.friction_levels(g)
    mt = 0.3 * math.tan(g.alpha)
    assert lv["kinetic_bwd"] / lv["kinetic_fwd"] == pytest.approx((1 + mt) / (1 - mt), rel=5e-3)


def test_large_deflection_softens_the_bristle_and_the_anisotropy():
    """The seed's caveat ("high deformation of bristles"): more preload, less direction difference."""
    ratios, rel_n = [], []
    for pre in (1e-5, 1e-4, 1e-3):
        g = dataclasses.replace(ROUND, preload=pre)
        lv = B.friction_levels(g)
        ratios.append(lv["static_bwd"] / lv["static_fwd"])
        rel_n.append(B.solve_contact(g, 0).normal_force / B.linear_normal_force(g, 0, 0.0))
    assert ratios[0] > ratios[1] > ratios[2] > 1.0
    assert 1.0 > rel_n[0] > rel_n[1] > rel_n[2]


def test_normal_force_is_the_energy_gradient():
    """Frictionless contact: N = -dU/dh with U the bending energy (an identity the solver never uses)."""

    def energy(pre):
        g = dataclasses.replace(ROUND, preload=pre)
        c = B.solve_contact(g, 0)
        kappa = c.state[1] / g.free_length  # phi' in 1/m
        return 0.5 * g.bending_stiffness * np.trapezoid(kappa**2, B.GRID * g.free_length)

    pre, dh = 3e-4, 1e-7
    dU_dpre = (energy(pre + dh) - energy(pre - dh)) / (2 * dh)
    n = B.solve_contact(dataclasses.replace(ROUND, preload=pre), 0).normal_force
    assert dU_dpre == pytest.approx(n, rel=2e-3)  # the wall height drops by exactly the preload step


def test_stuck_tip_stiffness_is_symmetric_and_positive():
    """Maxwell-Betti: the tip's tangent stiffness matrix of an elastic rod is symmetric."""
    g = dataclasses.replace(ROUND, preload=1e-3)
    c = B.solve_contact(g, 0)
    x0, r0 = c.shape[-1]
    d = 1e-6
    fx_r = (B._tip_forces(g, x0, r0 + d, c)[0] - B._tip_forces(g, x0, r0 - d, c)[0]) / (2 * d)
    fr_x = (B._tip_forces(g, x0 + d, r0, c)[1] - B._tip_forces(g, x0 - d, r0, c)[1]) / (2 * d)
    assert fx_r == pytest.approx(fr_x, rel=2e-2)
    k = B.presliding_stiffness(g)
    k_stretch = g.youngs_modulus * g.area / g.free_length
    assert 0 < k < k_stretch
    straight = dataclasses.replace(ROUND, preload=1e-7)  # the chord's stretching takes over
    assert B.presliding_stiffness(straight) == pytest.approx(k_stretch * math.cos(straight.alpha) ** 2, rel=1e-2)


def test_sections_differ_only_through_their_bending_stiffness():
    """Forces scale with EI at a fixed shape: a rectangular strip of the same EI gives the same levels."""
    rect = B.BristleGeometry(section="rectangular", width=5e-4, thickness=1e-4)
    scale = rect.bending_stiffness / ROUND.bending_stiffness
    a, b = B.friction_levels(ROUND), B.friction_levels(rect)
    for key in ("static_fwd", "kinetic_bwd"):
        assert b[key] == pytest.approx(a[key] * scale, rel=1e-4)
    double = dataclasses.replace(ROUND, section="double_round")
    assert double.bending_stiffness == pytest.approx(2 * ROUND.bending_stiffness)


@pytest.mark.parametrize(
    "change",
    [
        {"section": "square"},
        {"free_length": -0.01},
        {"mount_angle_deg": 95.0},
        {"preload": 0.02},  # deeper than the free tip height
        {"mu_kinetic": 0.5},  # above mu_static
        {"wire_diameter": float("nan")},
    ],
)
def test_unphysical_geometry_is_one_input_error(change):
    with pytest.raises(InputError):
        dataclasses.replace(ROUND, **change)


def test_direction_must_be_a_sign():
    with pytest.raises(InputError, match="direction"):
        B.solve_contact(ROUND, 2)


@pytest.mark.parametrize("freq", [300.0, 500.0, 700.0])
def test_geometry_presets_keep_round_faster_than_rectangular(freq):
    """The seed's Fig. 9 finding, now from geometry: the preset with round bristles crawls faster,
    compliant contact included (each preset's own pre-sliding stiffness), inside both trusted bands."""
    from worm_env.config import load_machine
    from worm_env.simulate import simulate_waveform
    from worm_env.waveforms import shape_table

    speeds = {}
    for name in ("round", "rectangular"):
        cfg = load_machine(name)
        assert "bristle_compliance" in cfg.terms
        table = shape_table("sine", cfg.flat["actuator.v_min"], cfg.flat["actuator.v_max"])
        speeds[name] = simulate_waveform(cfg, table, freq=freq, cycles=12).metrics["speed_m_s"]
    assert speeds["round"] > 1.1 * speeds["rectangular"] > 0


def test_bending_mode_matches_a_beam_finite_element_model():
    """The closed-form first mode against Hermite-cubic Euler-Bernoulli elements (clamped-free)."""
    from scipy.linalg import eigh

    g, n = ROUND, 40
    le = g.free_length / n
    ke = np.array([[12, 6 * le, -12, 6 * le], [6 * le, 4 * le**2, -6 * le, 2 * le**2],
                   [-12, -6 * le, 12, -6 * le], [6 * le, 2 * le**2, -6 * le, 4 * le**2]]) * g.bending_stiffness / le**3
    me = np.array([[156, 22 * le, 54, -13 * le], [22 * le, 4 * le**2, 13 * le, -3 * le**2],
                   [54, 13 * le, 156, -22 * le], [-13 * le, -3 * le**2, -22 * le, 4 * le**2]])
    me = me * B.STEEL_DENSITY * g.area * le / 420
    k, m = np.zeros((2 * n + 2, 2 * n + 2)), np.zeros((2 * n + 2, 2 * n + 2))
    for e in range(n):
        sl = slice(2 * e, 2 * e + 4)
        k[sl, sl] += ke
        m[sl, sl] += me
    lam = eigh(k[2:, 2:], m[2:, 2:], eigvals_only=True, subset_by_index=[0, 0])  # clamp: drop w0, w0'
    assert math.sqrt(lam[0]) / (2 * math.pi) == pytest.approx(B.bending_mode_hz(g), rel=1e-4)


def test_contact_mode_grows_with_the_bristle_count():
    g = B.GEOMETRY_ESTIMATES["round"]
    f3, f12 = B.contact_mode_hz(g, 3, 0.005), B.contact_mode_hz(g, 12, 0.005)
    assert f12 == pytest.approx(2 * f3, rel=1e-9)
