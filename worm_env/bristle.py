"""Bristle geometry to friction levels and pre-sliding stiffness: the seed's "bristle angle" future work.

Why: the seed gives friction levels per bristle type but says the bristle angle must come next and
that it is "very complicated, because of high deformation of bristles". Its group models the bristle
as an inclined cantilever whose large deflection in the pipe is an elastica (Ostertag et al., Int. J.
Adv. Robotic Systems 2014, doi 10.5772/59499), preloaded because the mounting span exceeds the pipe's
inner diameter (Kelemenova et al., Int. J. Adv. Robotic Systems 2018, doi 10.1177/1729881418775808);
tilted bristles give frictional anisotropy with a single friction coefficient (Foxtail robots,
Biomimetics 9(6):311, 2024). This module turns a bristle's geometry into the numbers the machine
config uses, so that a design study can vary the geometry instead of guessing levels.

Model (plane, per bristle; x along the pipe axis, forward positive; r radial, outward positive):

- The bristle is an inextensible Euler-Bernoulli rod of free length ``L`` and bending stiffness ``EI``,
  clamped at its root at ``mount_angle_deg`` (alpha) to the axis, leaning backward: its free direction
  is ``(-cos alpha, sin alpha)``. Free, its tip would stand ``L sin alpha`` above the root; the pipe
  wall is ``preload`` lower (the radial interference), so the wall pushes on the tip.
- Wall force on the tip ``(T, -N)``: normal ``N >= 0`` and, while the tip slides, Coulomb friction
  ``T = -s mu N`` against the sliding direction ``s`` (+1 forward, -1 backward).
- The elastica: with ``phi(s)`` the tangent angle and ``M = EI phi'``,
  ``EI phi'' = N cos(phi) - s mu N sin(phi)``, ``x' = cos(phi)``, ``r' = sin(phi)``, with
  ``phi(0) = pi - alpha``, ``x(0) = r(0) = 0``, ``phi'(L) = 0`` (no moment at the tip) and
  ``r(L) = L sin(alpha) - preload`` (the tip on the wall). ``N`` is the unknown parameter.
- The axial friction level of one bristle sliding in direction ``s`` is ``mu N_s(mu)``: kinetic with
  ``mu_kinetic``, static (the breakaway) with ``mu_static``, each solved with its own coefficient.
  Sliding backward the bristle wedges against the wall (``N`` grows): that is the anisotropy that
  drives the machine. Large deflection weakens it: the compressed rod bends further (beam-column)
  and its chord turns flatter, so the wedge angle falls as the preload grows.
- Small deflection (the straight cantilever, ``k_b = 3 EI / L^3``, preload ``d``) gives the closed
  forms that the tests check the elastica against: ``N_fwd = k_b d / (cos a (cos a + mu sin a))``
  and ``N_bwd = k_b d / (cos a (cos a - mu sin a))``, so the anisotropy is
  ``(1 + mu tan a) / (1 - mu tan a)`` whatever the section; the backward level is unbounded
  (self-locking) when ``mu tan a >= 1``: such a bristle cannot be pushed backward, which is reported.
- Pre-sliding stiffness: with the tip held (stuck) and the root moved axially, the tangential force
  changes by ``k_t`` per metre. A straight inextensible rod is rigid along its chord, so ``k_t``
  comes only from the rod's curvature: it is computed from the elastica with the tip position
  prescribed (the two tip forces unknown) by a central difference. For a nearly straight bristle it
  is large, so the contact (not the bristle) then limits the compliance; it is reported, not capped.

Everything here is NumPy/SciPy at design time (not jitted): it produces config numbers.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_bvp

from worm_env.errors import InputError

SECTIONS = ("round", "rectangular", "double_round")
N_MESH = 64
GRID = np.linspace(0.0, 1.0, 200)  # where solutions are sampled (units of L)
BVP_TOL = 1e-8


class BristleGeometryError(InputError):
    """A bristle geometry that is not physical or whose contact problem has no solution."""


@dataclass(frozen=True)
class BristleGeometry:
    """One bristle and its pipe (SI units). The defaults are ESTIMATES, not measured values.

    Spring-steel wire (E = 200 GPa, a handbook value for carbon spring steel); steel on steel
    friction mu = 0.3 static, 0.25 kinetic (dry, within the handbook range 0.15-0.6).
    """

    section: str = "round"
    wire_diameter: float = 2.0e-4  # m (round, double_round: each of the two wires)
    width: float = 0.0  # m (rectangular: in the plane of the pipe wall)
    thickness: float = 0.0  # m (rectangular: the bending direction)
    free_length: float = 0.010  # m
    mount_angle_deg: float = 70.0  # to the pipe axis, leaning backward
    preload: float = 1.0e-4  # m, radial interference: free tip height minus the wall's height
    youngs_modulus: float = 2.0e11  # Pa
    mu_static: float = 0.30
    mu_kinetic: float = 0.25

    def __post_init__(self) -> None:
        _check_geometry(self)

    @property
    def second_moment(self) -> float:
        """I (m^4) of the section about its bending axis."""
        if self.section == "rectangular":
            return self.width * self.thickness**3 / 12.0
        one = math.pi * self.wire_diameter**4 / 64.0
        return 2.0 * one if self.section == "double_round" else one  # two wires side by side

    @property
    def area(self) -> float:
        """Cross-section (m^2)."""
        if self.section == "rectangular":
            return self.width * self.thickness
        one = math.pi * self.wire_diameter**2 / 4.0
        return 2.0 * one if self.section == "double_round" else one

    @property
    def bending_stiffness(self) -> float:
        """EI (N m^2)."""
        return self.youngs_modulus * self.second_moment

    @property
    def alpha(self) -> float:
        return math.radians(self.mount_angle_deg)

    @property
    def wall_height(self) -> float:
        """Radial distance from the root to the wall (m)."""
        return self.free_length * math.sin(self.alpha) - self.preload


def _check_geometry(g: BristleGeometry) -> None:
    if g.section not in SECTIONS:
        raise BristleGeometryError(f"bristle section {g.section!r}: expected one of {', '.join(SECTIONS)}")
    sizes = {"free_length": g.free_length, "youngs_modulus": g.youngs_modulus, "preload": g.preload}
    sizes.update({"width": g.width, "thickness": g.thickness} if g.section == "rectangular"
                 else {"wire_diameter": g.wire_diameter})
    for name, value in sizes.items():
        if not (math.isfinite(value) and value > 0):
            raise BristleGeometryError(f"bristle {name} must be a positive number, got {value!r}")
    if not 0.0 < g.mount_angle_deg < 90.0:
        raise BristleGeometryError(f"bristle mount_angle_deg must be in (0, 90), got {g.mount_angle_deg!r}")
    if not 0.0 <= g.mu_kinetic <= g.mu_static:
        raise BristleGeometryError(f"need 0 <= mu_kinetic <= mu_static, got {g.mu_kinetic!r}, {g.mu_static!r}")
    if g.wall_height <= 0:
        raise BristleGeometryError(
            f"preload {g.preload:g} m is not below the free tip height {g.free_length * math.sin(g.alpha):g} m"
        )


@dataclass(frozen=True)
class Contact:
    """The solved contact of one bristle: the normal force and the deflected shape."""

    normal_force: float  # N
    tangential_force: float  # N, axial wall force on the tip (T)
    tip_angle_deg: float  # the tangent at the tip, to the axis
    shape: np.ndarray = field(repr=False)  # (n, 2): x, r along the bristle (m)
    state: np.ndarray = field(repr=False)  # (4, n): phi, phi' L, x / L, r / L on GRID (a solver start)


def _rhs(mu_s: float):
    """The elastica in units of L and EI/L^2 under the wall force (-mu_s n, -n), mu_s = s * mu."""

    def f(_s, y, p):
        phi, kappa, _x, _r = y
        n = p[0]
        return np.vstack([kappa, n * np.cos(phi) - mu_s * n * np.sin(phi), np.cos(phi), np.sin(phi)])

    return f


def _guess(g: BristleGeometry, s_mesh: np.ndarray) -> np.ndarray:
    phi0 = math.pi - g.alpha
    y = np.zeros((4, s_mesh.size))
    y[0] = phi0
    y[2] = s_mesh * math.cos(phi0)
    y[3] = s_mesh * math.sin(phi0)
    return y


def solve_contact(g: BristleGeometry, direction: int, mu: float | None = None) -> Contact:
    """The bristle on the wall while its tip slides `direction` (+1 forward, -1 backward, 0 no friction).

    `mu`: the friction coefficient of the sliding tip (default `mu_kinetic`).
    """
    if direction not in (-1, 0, 1):
        raise BristleGeometryError(f"direction must be -1, 0 or +1, got {direction!r}")
    mu = g.mu_kinetic if mu is None else mu
    mu_s = direction * mu
    h = g.wall_height / g.free_length
    phi0 = math.pi - g.alpha

    def bc(ya, yb, _p):
        return np.array([ya[0] - phi0, ya[2], ya[3], yb[1], yb[3] - h])

    s = np.linspace(0.0, 1.0, N_MESH)
    n_lin = linear_normal_force(g, direction, mu)
    n0 = n_lin * g.free_length**2 / g.bending_stiffness if math.isfinite(n_lin) else 1.0
    sol = solve_bvp(_rhs(mu_s), bc, s, _guess(g, s), p=[n0], tol=BVP_TOL, max_nodes=20000)
    if not sol.success or sol.p[0] < 0:
        raise BristleGeometryError(
            f"no contact solution for sliding {'forward' if direction > 0 else 'backward'}: "
            f"{sol.message} (the bristle may lock or flip: mu tan(angle) = {mu * math.tan(g.alpha):.2f})"
        )
    scale = g.bending_stiffness / g.free_length**2
    n = float(sol.p[0]) * scale
    y = sol.sol(GRID)
    return Contact(
        normal_force=n,
        tangential_force=-mu_s * n,
        tip_angle_deg=math.degrees(math.pi - y[0, -1]),
        shape=np.column_stack([y[2], y[3]]) * g.free_length,
        state=y,
    )


def linear_normal_force(g: BristleGeometry, direction: int, mu: float) -> float:
    """Small-deflection normal force of a straight cantilever (inf where the bristle self-locks)."""
    a = g.alpha
    k_b = 3.0 * g.bending_stiffness / g.free_length**3
    denom = math.cos(a) * (math.cos(a) + direction * mu * math.sin(a))
    return k_b * g.preload / denom if denom > 0 else math.inf


def _tip_forces(g: BristleGeometry, x_tip: float, r_tip: float, start: Contact) -> tuple[float, float]:
    """Wall forces (T, -N) that hold the tip at (x_tip, r_tip): the stuck tip (units: N)."""
    phi0 = math.pi - g.alpha
    xt, rt = x_tip / g.free_length, r_tip / g.free_length

    def f(_s, y, p):
        phi, kappa = y[0], y[1]
        fx, fr = p
        return np.vstack([kappa, -np.cos(phi) * fr + np.sin(phi) * fx, np.cos(phi), np.sin(phi)])

    def bc(ya, yb, _p):
        return np.array([ya[0] - phi0, ya[2], ya[3], yb[1], yb[2] - xt, yb[3] - rt])

    scale = g.bending_stiffness / g.free_length**2
    p0 = [start.tangential_force / scale, -start.normal_force / scale]
    sol = solve_bvp(f, bc, GRID, start.state, p=p0, tol=BVP_TOL, max_nodes=20000)
    if not sol.success:
        raise BristleGeometryError(f"no solution for a stuck bristle tip: {sol.message}")
    return float(sol.p[0]) * scale, float(sol.p[1]) * scale


def presliding_stiffness(g: BristleGeometry, rel_step: float = 1e-3) -> float:
    """Axial stiffness (N/m) of one bristle whose tip sticks, at the frictionless insertion state.

    The inextensible elastica's stiffness (from its curvature) in series with the rod's stretching
    along its chord, ``E A cos^2(angle) / L``: the first dominates a strongly bent bristle, the second
    a nearly straight one.
    """
    c = solve_contact(g, 0)
    x0, r0 = c.shape[-1]
    du = rel_step * g.preload
    try:
        k_bend = (_tip_forces(g, x0 + du, r0, c)[0] - _tip_forces(g, x0 - du, r0, c)[0]) / (2.0 * du)
    except BristleGeometryError:  # a nearly straight rod: its chord is rigid to the solver's tolerance
        k_bend = math.inf
    chord_angle = math.atan2(r0, -x0)
    k_stretch = g.youngs_modulus * g.area * math.cos(chord_angle) ** 2 / g.free_length
    return 1.0 / (1.0 / k_bend + 1.0 / k_stretch)


def friction_levels(g: BristleGeometry) -> dict[str, float]:
    """The `bristles` friction levels of the machine config for one bristle (N), and its normal forces."""
    n = {(d, kind): solve_contact(g, d, mu).normal_force
         for d in (+1, -1) for kind, mu in (("static", g.mu_static), ("kinetic", g.mu_kinetic))}
    return {
        "static_fwd": g.mu_static * n[+1, "static"],
        "kinetic_fwd": g.mu_kinetic * n[+1, "kinetic"],
        "static_bwd": g.mu_static * n[-1, "static"],
        "kinetic_bwd": g.mu_kinetic * n[-1, "kinetic"],
        "normal_force_fwd": n[+1, "kinetic"],
        "normal_force_bwd": n[-1, "kinetic"],
    }


# Geometry estimates for the presets' bristle types (NOT measured: the seed gives no geometry).
# Same spring steel and friction; the flat strip is mounted with a larger relative deflection
# (5 % of its length against 1 % for the wire) - one reading of the seed's finding that round
# bristles are faster: large deflection weakens the direction difference (see friction_levels).
GEOMETRY_ESTIMATES: dict[str, BristleGeometry] = {
    "round": BristleGeometry(section="round", wire_diameter=2.0e-4, preload=1.0e-4),
    "rectangular": BristleGeometry(section="rectangular", width=5.0e-4, thickness=1.0e-4, preload=5.0e-4),
    "double_round": BristleGeometry(section="double_round", wire_diameter=1.6e-4, preload=1.0e-4),
}


def bristles_block(g: BristleGeometry, count: int, stribeck_velocity: float = 5.0e-4) -> dict[str, float]:
    """The machine config's `bristles` block for `count` bristles of geometry `g` (levels per bristle)."""
    lv = friction_levels(g)
    from worm_env.physics.params import FRICTION_KEYS

    return {"type": g.section, "count": count, **{k: lv[k] for k in FRICTION_KEYS}, "viscous": 0.0,
            "stribeck_velocity": stribeck_velocity}


#: The machine config's `bristles.geometry` keys per section (BristleGeometry's fields; SI units).
COMMON_GEOMETRY_KEYS = ("free_length", "mount_angle_deg", "preload", "youngs_modulus", "mu_static", "mu_kinetic")
GEOMETRY_KEYS: dict[str, tuple[str, ...]] = {
    "round": ("wire_diameter", *COMMON_GEOMETRY_KEYS),
    "double_round": ("wire_diameter", *COMMON_GEOMETRY_KEYS),
    "rectangular": ("width", "thickness", *COMMON_GEOMETRY_KEYS),
}
#: What a geometry gives the machine config (dotted names, per bristle): explicit values in a file win.
DERIVED_KEYS = ("bristles.static_fwd", "bristles.kinetic_fwd", "bristles.static_bwd", "bristles.kinetic_bwd",
                "terms.bristle_compliance.stiffness")


def geometry_from_block(section: str, block: Mapping[str, float]) -> BristleGeometry:
    """The geometry a config's `bristles.geometry` block (every key of its section) describes."""
    return BristleGeometry(section=section, **{k: float(block[k]) for k in GEOMETRY_KEYS[section]})


def geometry_block(g: BristleGeometry) -> dict[str, float]:
    """The config block of geometry `g` (what `geometry_from_block` reads back)."""
    return {k: float(getattr(g, k)) for k in GEOMETRY_KEYS[g.section]}


@functools.lru_cache(maxsize=128)
def _derived(g: BristleGeometry) -> tuple[tuple[str, float], ...]:
    lv = friction_levels(g)
    out = {f"bristles.{k}": lv[k] for k in ("static_fwd", "kinetic_fwd", "static_bwd", "kinetic_bwd")}
    out["terms.bristle_compliance.stiffness"] = presliding_stiffness(g)
    out["normal_force_fwd"] = lv["normal_force_fwd"]
    out["normal_force_bwd"] = lv["normal_force_bwd"]
    return tuple(out.items())


def derived_values(g: BristleGeometry) -> dict[str, float]:
    """`DERIVED_KEYS` from geometry `g`, plus the kinetic normal forces `normal_force_fwd/bwd` (N per bristle).

    Cached per geometry: a config is re-validated often (`MachineConfig.with_values`), the solve is 0.1 s.
    """
    return dict(_derived(g))


BETA1_L = 1.8751040687  # first root of 1 + cos(b) cosh(b) = 0: the clamped-free beam's first mode
STEEL_DENSITY = 7850.0  # kg/m^3, carbon steel (handbook value)


def bending_mode_hz(g: BristleGeometry, density: float = STEEL_DENSITY) -> float:
    """First bending frequency of the free bristle (clamped root): the model treats bristles as massless.

    Near it the bristle's own inertia matters and the quasi-static contact of this module stops
    being a fair description: an upper end of the frequency band in which the model is trusted.
    """
    return BETA1_L**2 / (2.0 * math.pi) * math.sqrt(g.bending_stiffness / (density * g.area * g.free_length**4))


def contact_mode_hz(g: BristleGeometry, count: int, block_mass: float) -> float:
    """The block on its stuck bristles (`count` pre-sliding springs): rigid contact ignores this mode."""
    return math.sqrt(count * presliding_stiffness(g) / block_mass) / (2.0 * math.pi)
