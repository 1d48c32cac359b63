"""The lab twin's independent integrator and test oracle: NumPy/SciPy integrations of the machine.

Written from the equations of motion alone (docs/formats.md, machine config), not from `worm_env.physics`; the only
shared inputs are the flat machine parameters and the command samples. It simulates every effect of
the identification vocabulary (viscous friction, bristle compliance with damping, stack hysteresis as
Bouc-Wen or as Prandtl-Ishlinskii, incline, tether drag), so `worm-sysid synth` never makes test data
with the fit's own rollout (no inverse crime). Two integrators:

- `simulate_event_driven`: the set-valued (Coulomb/Stribeck with true sticking) model as a hybrid
  system. Each block is in one of three modes, stuck (v = 0), sliding forward or sliding backward; each
  mode is a smooth ODE integrated by `scipy.integrate.solve_ivp` (DOP853, tight tolerances) with
  terminal events for the mode changes. The phase where both blocks stick is solved in closed form.
- `simulate_lsoda_regularised`: the seed's regularised friction (straight lines through the origin
  inside (-eps1, eps2)) as one smooth, stiff ODE for `solve_ivp(method="LSODA")` (the benchmark's
  speed comparison).

Why these are independent of the JAX model: different time stepping (adaptive high-order Runge-Kutta
or LSODA instead of fixed-step semi-implicit Euler), different handling of sticking (events on the
velocity and on the holding force, instead of solving the friction at the new velocity), positions as
plain states (no per-sample Kahan accumulation), float64 throughout. What they share is the *input*:
the command samples and their linear interpolation. The amplifier's slew limit is exact here, in
continuous time (`slew_limited`, `stack_voltage`), where the JAX model applies a discrete limiter per
sub-step; until session 15 the oracle applied that same discrete limiter, and so shared the model's
approximation (up to 1.1 um RMS on a designed drive).

Model (SI, index 0/1 = front/rear, x forward)::

    d     = x1 - x2 - l0                          (starts at g V(0): relaxed stack)
    F_a   = k (g V - d) - c (v1 - v2)
    m1 a1 =  F_a - Ft1,    m2 a2 = -F_a - Ft2     (Ft > 0 points backward)
    v > 0:  Ft =   fk_f + (fs_f - fk_f) exp(-(v/vs)^2)  + visc v
    v < 0:  Ft = -(fk_b + (fs_b - fk_b) exp(-(v/vs)^2)) + visc v
    v = 0:  Ft = applied force if that lies in [-fs_b, fs_f], else the block breaks away.

Friction levels are per-bristle values times the block's bristle count; `front.*` / `rear.*` keys
override `bristles.*` per block. Optional terms (independent formulations, same physics as docs/formats.md):

- incline: a constant force -m g sin(angle) on each block; tether drag: F + per_metre * max(x2, 0)
  pulling the rear block back;
- stack hysteresis: the free stroke is g V - h. h is a rate-independent function of the voltage path,
  precomputed exactly on the voltage knots (`stroke_knots`): Bouc-Wen
  dh = alpha g dV - beta |dV| h - gamma dV |h| solved in closed form per knot segment (linear in h
  for a fixed sign of dV and h), or Prandtl-Ishlinskii h = g sum_i w_i (V - play_{r_i}(V)) (play
  operators of radius r_i volts, weights w_i; not a config term: `pi_hysteresis=`);
- bristle compliance (elasto-plastic / reset-integrator family, see `worm_env.physics.friction`):
  the tip holds while the bristle force kb z + cb z' lies in [-fs_b, fs_f] (z' = v while held) and
  slides at the Stribeck level past it; it holds again when the block turns back. The block is then
  never stuck itself; its tip mode changes are the events.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

_BLOCKS = ("front", "rear")


@dataclass
class ReferenceRun:
    """A reference run; rows are the sample times t_j = j * dt_sample, j = 0..n."""

    t: np.ndarray  # (n+1,)
    x: np.ndarray  # (n+1, 2) positions from 0
    v: np.ndarray  # (n+1, 2) velocities
    back: np.ndarray  # (n+1, 2) cumulative backward travel
    volt: np.ndarray  # (n+1,) stack voltage (after the slew limit)
    n_events: int = 0  # mode changes (event-driven) or 0
    n_rhs: int = 0  # right-hand-side evaluations
    n_segments: int = 0  # solve_ivp calls


@dataclass(frozen=True)
class _Machine:
    m: tuple[float, float]
    k: float
    c: float
    g: float
    v_min: float
    v_max: float
    slew: float
    fs_f: tuple[float, float]
    fk_f: tuple[float, float]
    fs_b: tuple[float, float]
    fk_b: tuple[float, float]
    visc: tuple[float, float]
    vs: tuple[float, float]
    f_ext: tuple[float, float] = (0.0, 0.0)  # constant external force per block (incline), N
    tether: tuple[float, float] = (0.0, 0.0)  # (force N, per_metre N/m) on the rear block
    kb: tuple[float, float] | None = None  # bristle stiffness per block (compliance), N/m
    cb: tuple[float, float] = (0.0, 0.0)  # bristle damping per block, N*s/m
    bouc_wen: tuple[float, float, float] | None = None  # (alpha, beta, gamma)

    def rear_pull(self, x2: float) -> float:
        """Tether force on the rear block (positive = backward)."""
        return self.tether[0] + self.tether[1] * max(x2, 0.0)


KNOWN_TERMS = (
    "terms.incline.angle_deg", "terms.tether_drag.force", "terms.tether_drag.per_metre",
    "terms.bristle_compliance.stiffness", "terms.bristle_compliance.damping",
    "terms.piezo_hysteresis.alpha", "terms.piezo_hysteresis.beta", "terms.piezo_hysteresis.gamma",
)
GRAVITY = 9.80665


def _terms(flat: Mapping[str, float], m: tuple[float, float], count: tuple[float, float]) -> dict:
    extra = sorted(k for k in flat if k.startswith("terms.") and k not in KNOWN_TERMS)
    if extra:
        raise ValueError(f"the oracle does not model these terms: {extra}")
    out: dict = {}
    if "terms.incline.angle_deg" in flat:
        s = math.sin(math.radians(float(flat["terms.incline.angle_deg"])))
        out["f_ext"] = (-m[0] * GRAVITY * s, -m[1] * GRAVITY * s)
    if "terms.tether_drag.force" in flat:
        out["tether"] = (float(flat["terms.tether_drag.force"]), float(flat.get("terms.tether_drag.per_metre", 0.0)))
    if "terms.bristle_compliance.stiffness" in flat:
        kb = float(flat["terms.bristle_compliance.stiffness"])
        cb = float(flat.get("terms.bristle_compliance.damping", 0.0))
        out["kb"] = (kb * count[0], kb * count[1])
        out["cb"] = (cb * count[0], cb * count[1])
    if "terms.piezo_hysteresis.alpha" in flat:
        out["bouc_wen"] = tuple(float(flat.get(f"terms.piezo_hysteresis.{n}", 0.0)) for n in ("alpha", "beta", "gamma"))
    return out


def _machine(flat: Mapping[str, float]) -> _Machine:
    if "actuator.capacitance" not in flat or "actuator.max_current" not in flat:
        raise ValueError("the reference models a piezo actuator (needs capacitance and max_current)")

    def per_block(key: str) -> tuple[float, float]:
        front, rear = (float(flat.get(f"{b}.{key}", flat[f"bristles.{key}"])) for b in _BLOCKS)
        return front, rear

    count = per_block("count")

    def total(key: str) -> tuple[float, float]:
        v = per_block(key)
        return (v[0] * count[0], v[1] * count[1])

    m = (float(flat["m1"]), float(flat["m2"]))
    actuator = {field: float(flat[f"actuator.{key}"]) for field, key in (
        ("k", "stiffness"), ("c", "damping"), ("g", "gain"), ("v_min", "v_min"), ("v_max", "v_max"))}
    levels = {field: total(key) for field, key in (
        ("fs_f", "static_fwd"), ("fk_f", "kinetic_fwd"), ("fs_b", "static_bwd"), ("fk_b", "kinetic_bwd"),
        ("visc", "viscous"))}
    slew = float(flat["actuator.max_current"]) / float(flat["actuator.capacitance"])
    return _Machine(m=m, slew=slew, vs=per_block("stribeck_velocity"), **actuator, **levels, **_terms(flat, m, count))


def slew_limited(u: np.ndarray, dt: float, slew: float) -> tuple[np.ndarray, np.ndarray]:
    """Knots (t, V) of a continuous-time slew limiter told the samples ``u`` joined linearly: exact.

    The amplifier's output follows the command while the command moves no faster than ``slew`` (V/s);
    otherwise it ramps at +-slew until it meets the command again. For a piecewise-linear command the
    output is piecewise linear too, with a corner wherever it leaves or meets the command: both found
    in closed form (the meeting of two straight lines), so the result has no grid at all. It starts on
    the command (the stack relaxed at its first value)."""
    u = np.asarray(u, dtype=np.float64).tolist()
    ts, vs = [0.0], [u[0]]
    v, tracking = u[0], True
    lim = slew * (1.0 + 1e-12)  # a command at the limit itself is followed
    for k in range(len(u) - 1):
        t, t1, ua, ub = k * dt, (k + 1) * dt, u[k], u[k + 1]
        m = (ub - ua) / dt
        while True:
            if tracking and abs(m) <= lim:
                v = ub
                break
            if tracking:  # the command runs away faster than the limit: ramp after it, all interval long
                v, tracking = v + math.copysign(slew, m) * (t1 - t), False
                break
            gap = ua + m * (t - k * dt) - v
            sgn = 1.0 if gap > 0.0 else -1.0
            closing = slew - sgn * m  # the rate at which the ramp closes the gap
            t_meet = t + abs(gap) / closing if closing > 0.0 else math.inf
            if t_meet >= t1:
                v += sgn * slew * (t1 - t)
                break
            t, tracking = t_meet, True  # meets the command inside the interval: a corner
            v = ua + m * (t - k * dt)
            ts.append(t)
            vs.append(v)
        ts.append(t1)
        vs.append(v)
    return np.array(ts), np.array(vs)


def stack_voltage(
    flat: Mapping[str, float], command: Sequence[float] | np.ndarray, dt_sample: float, n_fine: int
) -> tuple[np.ndarray, np.ndarray]:
    """Knots (tau, V) of the stack voltage, to be read with linear interpolation: exact.

    The command is linearly interpolated between its samples and clipped to [v_min, v_max]; the
    amplifier's slew limit (max_current / capacitance) is the continuous-time limiter of
    `slew_limited`, whose corners lie wherever the voltage leaves or meets the command. The knots are
    those corners and the points of a uniform grid of step dt_sample / n_fine (V is linear between
    corners, so the grid adds nothing to V; it keeps the stack's hysteresis, read at the same knots,
    resolved, and puts a knot at every sub-step edge of a model that integrates on that grid).

    Before session 15 this was a discrete limiter on that grid, the law the JAX model applies per
    sub-step: the oracle shared the model's approximation. On a drive designed on the bristle twin
    the discrete limiter at 1 us was 1.1 um RMS of position from its own limit (1/64 us); on the six
    standard drives 0-10 nm.
    """
    mc = _machine(flat)
    u = np.clip(np.asarray(command, dtype=np.float64), mc.v_min, mc.v_max)
    t_c, v_c = slew_limited(u, dt_sample, mc.slew)
    n = len(u) - 1
    grid = np.arange(n * n_fine + 1) * (dt_sample / n_fine)
    tau = np.union1d(grid, t_c)
    return tau, np.interp(tau, t_c, v_c)


class _Voltage:
    """Fast scalar reader of knots (tau, V) by linear interpolation (any spacing)."""

    def __init__(self, tau: np.ndarray, volt: np.ndarray):
        self.tau, self.volt = tau.tolist(), volt.tolist()
        self.last = len(self.tau) - 1

    def __call__(self, t: float) -> float:
        tau, vl = self.tau, self.volt
        i = bisect.bisect_right(tau, t) - 1
        if i < 0:
            return vl[0]
        if i >= self.last:
            return vl[-1]
        t0 = tau[i]
        return vl[i] + (vl[i + 1] - vl[i]) * ((t - t0) / (tau[i + 1] - t0))


def _sliding_friction(mc: _Machine, i: int, s: int, v: float) -> float:
    """Friction of block i sliding in direction s (+1 fwd, -1 bwd) at velocity v (any sign)."""
    r = v / mc.vs[i]
    drop = -math.expm1(-r * r)  # 1 - exp(-(v/vs)^2), exact 0 at v = 0
    if s > 0:
        return mc.fs_f[i] - (mc.fs_f[i] - mc.fk_f[i]) * drop + mc.visc[i] * v
    return -(mc.fs_b[i] - (mc.fs_b[i] - mc.fk_b[i]) * drop) + mc.visc[i] * v


def _decide(mc: _Machine, i: int, f_applied: float) -> int:
    """Mode of block i at rest under the applied force: 0 stuck, +1 / -1 breaks away fwd / bwd."""
    if f_applied > mc.fs_f[i]:
        return 1
    if f_applied < -mc.fs_b[i]:
        return -1
    return 0


def stroke_knots(
    mc: _Machine, volt: np.ndarray, pi_hysteresis: Sequence[tuple[float, float]] | None = None
) -> np.ndarray:
    """Free stroke g V - h at the voltage knots (h: the stack's hysteresis, rate-independent).

    Bouc-Wen: on a knot segment dV has one sign s and (up to a sign change of h inside a ~1 us
    segment) h one sign, so dh/dV = alpha g - (beta s + gamma sign h) h is linear and solved
    exactly. Prandtl-Ishlinskii: play operators p_i = clip(p_i, V - r_i, V + r_i), exact at the knots.
    """
    g = mc.g
    if pi_hysteresis:
        r = np.array([float(a) for a, _ in pi_hysteresis])
        w = np.array([float(b) for _, b in pi_hysteresis])
        p = np.full(r.size, float(volt[0]))
        h = np.zeros(volt.size)
        for j, vj in enumerate(volt.tolist()):
            p = np.minimum(np.maximum(p, vj - r), vj + r)
            h[j] = g * float(w @ (vj - p))
        return g * volt - h
    if mc.bouc_wen is None:
        return g * volt
    alpha, beta, gamma = mc.bouc_wen
    h = np.zeros(volt.size)
    hc = 0.0
    dvs = np.diff(volt).tolist()
    for j, dv in enumerate(dvs, start=1):
        if dv != 0.0:
            lam = beta * (1.0 if dv > 0 else -1.0) + gamma * (1.0 if hc >= 0 else -1.0)
            # dh/dV = a - lam h; for V increasing by dv (either sign): h -> h_inf + (h - h_inf) e^{-lam dv}
            a = alpha * g
            if abs(lam * dv) < 1e-12:
                hc = hc + (a - lam * hc) * dv
            else:
                h_inf = a / lam
                hc = h_inf + (hc - h_inf) * math.exp(-lam * dv)
        h[j] = hc
    return g * volt - h


@dataclass
class _Input:
    """The sampled drive as the integrators read it."""

    tau: np.ndarray
    volt: np.ndarray
    stroke: np.ndarray
    U: _Voltage  # reader of the stroke knots
    t_s: np.ndarray
    d0: float

    @property
    def T(self) -> float:
        return float(self.t_s[-1])


def _input(flat, mc: _Machine, command, dt_sample: float, max_dt: float, pi_hysteresis) -> _Input:
    u = np.asarray(command, dtype=np.float64)
    n = len(u) - 1
    n_fine = max(1, math.ceil(dt_sample / max_dt - 1e-9))
    tau, volt = stack_voltage(flat, u, dt_sample, n_fine)
    stroke = stroke_knots(mc, volt, pi_hysteresis)
    return _Input(tau, volt, stroke, _Voltage(tau, stroke), np.arange(n + 1) * dt_sample,
                  float(stroke[0]))


def simulate_event_driven(
    flat: Mapping[str, float],
    command: Sequence[float] | np.ndarray,
    dt_sample: float,
    *,
    max_dt: float = 1e-6,
    method: str = "DOP853",
    rtol: float = 1e-10,
    atol_x: float = 1e-15,
    atol_v: float = 1e-12,
    v_tol: float = 1e-12,
    max_events: int = 200_000,
    pi_hysteresis: Sequence[tuple[float, float]] | None = None,
) -> ReferenceRun:
    """Event-driven hybrid integration of the set-valued friction model.

    State (x1, x2, v1, v2, b1, b2): positions from 0, velocities, backward travel. Modes per block:
    0 stuck (its equation is dropped, v = 0 and position frozen), +1 / -1 sliding forward / backward
    (smooth Stribeck law of that direction, used for either sign of v so the event function is smooth).
    Because F_a depends on the state only (not on accelerations), the stick test of one block is
    independent of the other: block i sticks iff its applied force (+F_a front, -F_a rear, plus the
    incline's and the tether's force) lies in [-fs_b, fs_f]. Events:

    - sliding block i: v_i crosses -s * v_tol against its direction (a stop; v_tol, default 1e-12 m/s,
      keeps a slide that has just broken away from v = 0 from re-triggering at its start). Then v_i = 0
      and the block sticks or reverses by `_decide`.
      The velocity's absolute tolerance `atol_v` is no coarser than v_tol: a stop is located on
      the velocity, and resolved 100x coarser than its threshold (atol_v 1e-10, the default before
      session 15) a block that grazes v = 0 was stopped or not by chance. On designed drives (the
      design twins' `drive.csv`; a slide that nearly stops and goes on is what such drives exploit)
      that moved the oracle by 19-1337 nm from its own result at rtol 1e-13 / atol_v 1e-13, and with
      atol_v 1e-12 by 0-25 nm, at 1.2-1.5x the time (5x on the Bouc-Wen twin). On the six standard
      drives the change moved nothing (0.0 nm, none and bristle twins).
    - stuck block i: the holding force leaves [-fs_b, fs_f] (breakaway in the direction of the force).
    - both stuck: F_a = k (u(t) - d) is a known function of time (piecewise linear in t on the stroke
      knots u = g V - h), so the breakaway time is found in closed form, with no ODE solve at all.

    With bristle compliance on (`terms.bristle_compliance.*`) the modes are those of the bristle tips
    instead (`_simulate_compliant`). The voltage input is `stack_voltage`, exact, with knots on a grid
    of step <= `max_dt` besides its corners (where the stack's hysteresis is read). `pi_hysteresis`:
    ((r_V, w), ...) play operators of a Prandtl-Ishlinskii stack (instead of Bouc-Wen terms). Returns
    positions, velocities and backward travel at the sample times.

    Cost (round preset, sine 0-150 V, 20 cycles, one core): ~10 s at 100 Hz (~6000 mode changes: at
    such low sliding speeds the Stribeck drop acts as negative damping and the sliding block
    stick-slips at the internal mode, ~150 stop/breakaway pairs per block and cycle), ~7 s at 400 Hz,
    ~2 s at 1 kHz; the work is dominated by DOP853 resolving the 16-22 kHz internal mode.
    """
    mc = _machine(flat)
    inp = _input(flat, mc, command, dt_sample, max_dt, pi_hysteresis)
    opts = dict(method=method, rtol=rtol, atol_x=atol_x, atol_v=atol_v, v_tol=v_tol, max_events=max_events)
    if mc.kb is not None:
        return _CompliantSim(mc, inp, dt_sample, **opts).run()
    return _RigidSim(mc, inp, dt_sample, **opts).run()


class _RigidSim:
    """The rigid-bristle hybrid system (blocks stick); see `simulate_event_driven`."""

    def __init__(self, mc: _Machine, inp: _Input, dt_sample: float, *, method, rtol, atol_x, atol_v, v_tol,
                 max_events):
        self.mc, self.inp, self.dt_sample = mc, inp, dt_sample
        self.method, self.rtol, self.v_tol, self.max_events = method, rtol, v_tol, max_events
        self.atol = np.array([atol_x, atol_x, atol_v, atol_v, atol_x, atol_x])
        self.n_rhs = 0

    def f_a(self, tt: float, yy) -> float:
        mc = self.mc
        return mc.k * (self.inp.U(tt) - (yy[0] - yy[1] + self.inp.d0)) - mc.c * (yy[2] - yy[3])

    def applied(self, tt: float, yy) -> tuple[float, float]:
        """Force on each block other than its friction (positive forward)."""
        fa = self.f_a(tt, yy)
        mc = self.mc
        return fa + mc.f_ext[0], -fa + mc.f_ext[1] - mc.rear_pull(yy[1])

    def make_rhs(self, s1: int, s2: int):
        mc = self.mc

        def rhs(tt, yy):
            self.n_rhs += 1
            p1, p2 = self.applied(tt, yy)
            v1, v2 = yy[2], yy[3]
            a1 = (p1 - _sliding_friction(mc, 0, s1, v1)) / mc.m[0] if s1 else 0.0
            a2 = (p2 - _sliding_friction(mc, 1, s2, v2)) / mc.m[1] if s2 else 0.0
            return np.array(
                [v1 if s1 else 0.0, v2 if s2 else 0.0, a1, a2, -v1 if s1 < 0 else 0.0, -v2 if s2 < 0 else 0.0]
            )

        return rhs

    def make_events(self, s1: int, s2: int):
        evs, tags = [], []
        mc, v_tol = self.mc, self.v_tol
        for i, s in enumerate((s1, s2)):
            if s:
                def stop(tt, yy, i=i, s=s):
                    return yy[2 + i] + s * v_tol

                stop.terminal, stop.direction = True, -s
                evs.append(stop)
                tags.append((i, "stop"))
            else:
                def up(tt, yy, i=i):
                    return self.applied(tt, yy)[i] - mc.fs_f[i]

                def down(tt, yy, i=i):
                    return self.applied(tt, yy)[i] + mc.fs_b[i]

                up.terminal, up.direction = True, 1.0
                down.terminal, down.direction = True, -1.0
                evs += [up, down]
                tags += [(i, "up"), (i, "down")]
        return evs, tags

    def settle(self, tt: float, yy: np.ndarray, md: list[int]) -> int:
        """Apply mode changes that are already due at a segment start (returns how many).

        solve_ivp reports only the first of two nearly simultaneous terminal events, and an event
        whose function has already crossed at the start of a segment is never reported; so a sliding
        block already past its stop threshold is stopped here, and a stuck block whose holding force
        is already outside its limits breaks away here.
        """
        changes = 0
        for _ in range(4):
            ap = self.applied(tt, yy)
            changed = False
            for i in (0, 1):
                if md[i] != 0 and md[i] * yy[2 + i] + self.v_tol <= 0.0:
                    yy[2 + i] = 0.0
                    md[i] = _decide(self.mc, i, ap[i])
                    changed = True
                    changes += 1
                elif md[i] == 0 and _decide(self.mc, i, ap[i]) != 0:
                    md[i] = _decide(self.mc, i, ap[i])
                    changed = True
                    changes += 1
            if not changed:
                break
        return changes

    def both_stuck(self, t: float, y: np.ndarray) -> tuple[float, str | None, float, float]:
        """Both blocks hold while F_a lies in [lo, hi]; the first time it leaves (closed form)."""
        mc, inp = self.mc, self.inp
        q = mc.f_ext[1] - mc.rear_pull(y[1])
        lo = max(-mc.fs_b[0] - mc.f_ext[0], q - mc.fs_f[1])
        hi = min(mc.fs_f[0] - mc.f_ext[0], q + mc.fs_b[1])
        d = y[0] - y[1] + inp.d0
        u_lo, u_hi = lo / mc.k + d, hi / mc.k + d
        tau, knots = inp.tau, inp.stroke
        i0 = int(np.searchsorted(tau, t, side="right"))
        step = 4096
        while i0 < len(tau):
            seg = knots[i0 : i0 + step]
            bad = np.nonzero((seg > u_hi) | (seg < u_lo))[0]
            if len(bad):
                i = i0 + int(bad[0])
                ta, ua = (t, inp.U(t)) if i == i0 else (float(tau[i - 1]), float(knots[i - 1]))
                tb, ub = float(tau[i]), float(knots[i])
                target = u_hi if ub > u_hi else u_lo
                t_brk = ta + (tb - ta) * (target - ua) / (ub - ua) if ub != ua else tb
                return min(max(t_brk, t), tb), ("hi" if ub > u_hi else "lo"), lo, hi
            i0 += step
        return inp.T, None, lo, hi

    def breakaway_modes(self, which: str, y, lo: float, hi: float) -> list[int]:
        # F_a reached hi (lo): the block(s) whose limit it is give; with equal limits (symmetric
        # friction) both break away at once, which a one-at-a-time choice would make asymmetric.
        mc = self.mc
        q = mc.f_ext[1] - mc.rear_pull(y[1])
        if which == "hi":
            return [1 if mc.fs_f[0] - mc.f_ext[0] <= hi else 0, -1 if q + mc.fs_b[1] <= hi else 0]
        return [-1 if -mc.fs_b[0] - mc.f_ext[0] >= lo else 0, 1 if q - mc.fs_f[1] >= lo else 0]

    def run(self) -> ReferenceRun:
        inp, T = self.inp, self.inp.T
        t_s = inp.t_s
        n = len(t_s) - 1
        out = np.zeros((n + 1, 6))
        y = np.zeros(6)
        t = 0.0
        j_next = 1  # next sample row to fill
        ap0 = self.applied(0.0, y)
        mode = [_decide(self.mc, 0, ap0[0]), _decide(self.mc, 1, ap0[1])]
        n_events = n_segments = 0
        while t < T * (1.0 - 1e-14):
            if n_events > self.max_events:
                raise RuntimeError(f"more than {self.max_events} mode changes by t = {t:g} s (chattering?)")
            if mode == [0, 0]:
                t_brk, which, lo, hi = self.both_stuck(t, y)
                j_end = int(np.searchsorted(t_s, t_brk, side="right"))
                out[j_next:j_end] = y
                j_next = max(j_next, j_end)
                t = t_brk
                if which is None:
                    break
                n_events += 1
                mode = self.breakaway_modes(which, y, lo, hi)
                continue
            n_events += self.settle(t, y, mode)
            if mode == [0, 0]:
                continue
            evs, tags = self.make_events(*mode)
            sol = solve_ivp(
                self.make_rhs(*mode), (t, T), y, method=self.method, t_eval=t_s[j_next:], events=evs,
                rtol=self.rtol, atol=self.atol, max_step=self.dt_sample,
            )
            n_segments += 1
            if sol.status < 0:
                raise RuntimeError(f"solve_ivp failed at t = {t:g} s in mode {mode}: {sol.message}")
            j_next = _store(out, j_next, sol)
            if sol.status == 0:
                t = T
                break
            t, y, (i, kind) = _first_event(sol, tags)
            n_events += 1
            if kind == "stop":
                y[2 + i] = 0.0
                mode[i] = _decide(self.mc, i, self.applied(t, y)[i])
            else:
                mode[i] = 1 if kind == "up" else -1  # forced: the holding force is crossing outward
        if j_next <= n:
            out[j_next:] = y
        return _result(inp, out, n_events, self.n_rhs, n_segments)


def _store(out: np.ndarray, j_next: int, sol) -> int:
    m_pts = len(sol.t)
    if m_pts:  # (solve_ivp returns a list, not an array, when no t_eval point fell in the segment)
        out[j_next : j_next + m_pts] = np.asarray(sol.y).T[:, : out.shape[1]]
    return j_next + m_pts


def _first_event(sol, tags):
    """The earliest terminal event (solve_ivp stops at the first): time, state, tag."""
    hits = [(float(te[0]), q) for q, te in enumerate(sol.t_events) if len(te)]
    t_ev, q = min(hits)
    return t_ev, np.array(sol.y_events[q][0], dtype=float), tags[q]


def _result(inp: _Input, out: np.ndarray, n_events: int, n_rhs: int, n_segments: int) -> ReferenceRun:
    return ReferenceRun(
        t=inp.t_s, x=out[:, 0:2].copy(), v=out[:, 2:4].copy(), back=out[:, 4:6].copy(),
        volt=np.interp(inp.t_s, inp.tau, inp.volt), n_events=n_events, n_rhs=n_rhs, n_segments=n_segments,
    )


class _CompliantSim(_RigidSim):
    """Bristle compliance: state (x1, x2, v1, v2, b1, b2, z1, z2); per block the TIP is held (0:
    z' = v, bristle force kb z + cb v) or slides (+1 / -1: Stribeck level, z frozen); events: the
    held force reaches fs_f / -fs_b (breakaway), a sliding block's velocity turns back (re-hold with
    z at the static level). The block itself never sticks: it rides on its bristles."""

    def __init__(self, mc: _Machine, inp: _Input, dt_sample: float, *, atol_x, **opts):
        super().__init__(mc, inp, dt_sample, atol_x=atol_x, **opts)
        assert mc.kb is not None
        self.atol = np.concatenate([self.atol, [atol_x, atol_x]])

    def bristle(self, i: int, yy) -> float:
        return self.mc.kb[i] * yy[6 + i] + self.mc.cb[i] * yy[2 + i]

    def make_rhs(self, md: list[int]):
        mc, md = self.mc, list(md)

        def rhs(tt, yy):
            self.n_rhs += 1
            ap = self.applied(tt, yy)
            dy = np.zeros(8)
            for i in (0, 1):
                v = yy[2 + i]
                if md[i] == 0:
                    fr = self.bristle(i, yy) + mc.visc[i] * v
                    dy[6 + i] = v
                else:
                    fr = _sliding_friction(mc, i, md[i], v)
                dy[i] = v
                dy[2 + i] = (ap[i] - fr) / mc.m[i]
                dy[4 + i] = max(-v, 0.0)
            return dy

        return rhs

    def make_events(self, md: list[int]):
        evs, tags = [], []
        for i in (0, 1):
            if md[i] == 0:
                evs += self.breakaway_events(i)
                tags += [(i, "up"), (i, "down")]
            else:
                def back(tt, yy, i=i, s=md[i]):
                    return yy[2 + i] + s * self.v_tol

                back.terminal, back.direction = True, -md[i]
                evs.append(back)
                tags.append((i, "hold"))
        return evs, tags

    def breakaway_events(self, i: int) -> list:
        """The held tip's force reaching the forward (up) or backward (down) static level."""
        mc = self.mc

        def up(tt, yy):
            return self.bristle(i, yy) - mc.fs_f[i]

        def down(tt, yy):
            return self.bristle(i, yy) + mc.fs_b[i]

        up.terminal, up.direction = True, 1.0
        down.terminal, down.direction = True, -1.0
        return [up, down]

    def hold(self, i: int, yy, s: int) -> None:
        """Re-hold the tip at the static level, the block's velocity at the stop's -s v_tol at least.

        The root of v + s v_tol is found to the solver's velocity tolerance (atol_v; 1e-10 m/s when
        this was found), not exactly at v_tol (1e-12): a root short of it left s v > -v_tol, so the
        tip's force kb z + cb v came out just above the static level, `settle_modes` broke it away
        again at the same instant, the stop fired again at once, and time stood still (200 000 mode
        changes at one t on a designed drive of the bristle twin). Moving v by at most the solver's
        tolerance ends the loop."""
        yy[6 + i] = (self.mc.fs_f[i] if s > 0 else -self.mc.fs_b[i]) / self.mc.kb[i]
        if s * yy[2 + i] > -self.v_tol:
            yy[2 + i] = -s * self.v_tol

    def settle_modes(self, yy, md: list[int]) -> int:
        """Mode changes already due at a segment start (see `_RigidSim.settle`); returns how many."""
        mc, changes = self.mc, 0
        for i in (0, 1):
            if md[i] == 0 and not -mc.fs_b[i] <= self.bristle(i, yy) <= mc.fs_f[i]:
                md[i] = 1 if self.bristle(i, yy) > 0 else -1
                changes += 1
            elif md[i] != 0 and md[i] * yy[2 + i] + self.v_tol <= 0.0:
                self.hold(i, yy, md[i])
                md[i] = 0
                changes += 1
        return changes

    def run(self) -> ReferenceRun:
        inp = self.inp
        T, t_s = inp.T, inp.t_s
        out = np.zeros((len(t_s), 8))
        y = np.zeros(8)
        t, j_next, n_events, n_segments = 0.0, 1, 0, 0
        mode = [0, 0]
        while t < T * (1.0 - 1e-14):
            if n_events > self.max_events:
                raise RuntimeError(f"more than {self.max_events} mode changes by t = {t:g} s (chattering?)")
            n_events += self.settle_modes(y, mode)
            evs, tags = self.make_events(mode)
            sol = solve_ivp(self.make_rhs(mode), (t, T), y, method=self.method, t_eval=t_s[j_next:], events=evs,
                            rtol=self.rtol, atol=self.atol, max_step=self.dt_sample)
            n_segments += 1
            if sol.status < 0:
                raise RuntimeError(f"solve_ivp failed at t = {t:g} s in mode {mode}: {sol.message}")
            j_next = _store(out, j_next, sol)
            if sol.status == 0:
                break
            t, y, (i, kind) = _first_event(sol, tags)
            n_events += 1
            if kind == "hold":
                self.hold(i, y, mode[i])
                mode[i] = 0
            else:
                mode[i] = 1 if kind == "up" else -1
        if j_next < len(t_s):
            out[j_next:] = y
        return _result(inp, out[:, :6], n_events, self.n_rhs, n_segments)


def regularised_friction(mc: _Machine, i: int, v: float, eps: tuple[float, float]) -> float:
    """The seed's regularised law: straight lines fs_b v/eps1, fs_f v/eps2 inside (-eps1, eps2)."""
    e1, e2 = eps
    if 0.0 <= v < e2:
        return mc.fs_f[i] * v / e2
    if -e1 < v < 0.0:
        return mc.fs_b[i] * v / e1
    return _sliding_friction(mc, i, 1 if v > 0 else -1, v)


def simulate_lsoda_regularised(
    flat: Mapping[str, float],
    command: Sequence[float] | np.ndarray,
    dt_sample: float,
    eps: tuple[float, float] = (1e-5, 1e-5),
    rtol: float = 1e-8,
    atol: float = 1e-14,
    *,
    max_dt: float = 1e-6,
) -> ReferenceRun:
    """The regularised model as one stiff ODE, integrated by `solve_ivp(method="LSODA")`.

    `atol` applies to positions and backward travel; velocities get `atol * omega` with
    omega = sqrt(k (m1 + m2) / (m1 m2)) the internal mode (the natural scale between position and
    velocity errors). Same voltage input as `simulate_event_driven`. Base machine only.
    """
    terms = sorted(k for k in flat if k.startswith("terms."))
    if terms:
        raise ValueError(f"the LSODA comparison models the base machine only; optional terms present: {terms}")
    mc = _machine(flat)
    u = np.asarray(command, dtype=np.float64)
    n = len(u) - 1
    n_fine = max(1, math.ceil(dt_sample / max_dt - 1e-9))
    tau, volt_knots = stack_voltage(flat, u, dt_sample, n_fine)
    V = _Voltage(tau, volt_knots)
    t_s = np.arange(n + 1) * dt_sample
    d0 = mc.g * float(volt_knots[0])
    k, c, g = mc.k, mc.c, mc.g
    m1, m2 = mc.m
    omega = math.sqrt(k * (m1 + m2) / (m1 * m2))
    atol_vec = np.array([atol, atol, atol * omega, atol * omega, atol, atol])
    e = (float(eps[0]), float(eps[1]))
    counter = {"rhs": 0}

    def rhs(tt, yy):
        counter["rhs"] += 1
        x1, x2, v1, v2 = yy[0], yy[1], yy[2], yy[3]
        fa = k * (g * V(tt) - (x1 - x2 + d0)) - c * (v1 - v2)
        a1 = (fa - regularised_friction(mc, 0, v1, e)) / m1
        a2 = (-fa - regularised_friction(mc, 1, v2, e)) / m2
        return np.array([v1, v2, a1, a2, max(-v1, 0.0), max(-v2, 0.0)])

    sol = solve_ivp(
        rhs, (0.0, n * dt_sample), np.zeros(6), method="LSODA", t_eval=t_s, rtol=rtol, atol=atol_vec,
        max_step=dt_sample,
    )
    if sol.status != 0:
        raise RuntimeError(f"LSODA failed: {sol.message}")
    return ReferenceRun(
        t=t_s,
        x=sol.y[0:2].T.copy(),
        v=sol.y[2:4].T.copy(),
        back=sol.y[4:6].T.copy(),
        volt=np.array([V(tt) for tt in t_s]),
        n_rhs=counter["rhs"],
        n_segments=1,
    )
