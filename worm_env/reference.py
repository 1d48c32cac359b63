"""Independent NumPy/SciPy reference integrations of the two-mass bristled machine.

Written from the equations of motion alone (DESIGN section 2), not from `worm_env.physics`; the only
shared inputs are the flat machine parameters and the command samples. Two integrators:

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
plain states (no per-sample Kahan accumulation), float64 throughout. What they deliberately share is the
*input*: the command samples, their linear interpolation and the amplifier's discrete slew limiter
(see `stack_voltage`), which is input pre-processing, not mechanics.

Model (SI, index 0/1 = front/rear, x forward)::

    d     = x1 - x2 - l0                          (starts at g V(0): relaxed stack)
    F_a   = k (g V - d) - c (v1 - v2)
    m1 a1 =  F_a - Ft1,    m2 a2 = -F_a - Ft2     (Ft > 0 points backward)
    v > 0:  Ft =   fk_f + (fs_f - fk_f) exp(-(v/vs)^2)  + visc v
    v < 0:  Ft = -(fk_b + (fs_b - fk_b) exp(-(v/vs)^2)) + visc v
    v = 0:  Ft = applied force if that lies in [-fs_b, fs_f], else the block breaks away.

Friction levels are per-bristle values times the block's bristle count; `front.*` / `rear.*` keys
override `bristles.*` per block. Optional `terms.*` are not modelled here (a `ValueError` says so).
"""

from __future__ import annotations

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


def _machine(flat: Mapping[str, float]) -> _Machine:
    extra = sorted(k for k in flat if k.startswith("terms."))
    if extra:
        raise ValueError(f"the reference models the base machine only; optional terms present: {extra}")
    if "actuator.capacitance" not in flat or "actuator.max_current" not in flat:
        raise ValueError("the reference models a piezo actuator (needs capacitance and max_current)")

    def per_block(key: str) -> tuple[float, float]:
        front, rear = (float(flat.get(f"{b}.{key}", flat[f"bristles.{key}"])) for b in _BLOCKS)
        return front, rear

    count = per_block("count")

    def total(key: str) -> tuple[float, float]:
        v = per_block(key)
        return (v[0] * count[0], v[1] * count[1])

    return _Machine(
        m=(float(flat["m1"]), float(flat["m2"])),
        k=float(flat["actuator.stiffness"]),
        c=float(flat["actuator.damping"]),
        g=float(flat["actuator.gain"]),
        v_min=float(flat["actuator.v_min"]),
        v_max=float(flat["actuator.v_max"]),
        slew=float(flat["actuator.max_current"]) / float(flat["actuator.capacitance"]),
        fs_f=total("static_fwd"),
        fk_f=total("kinetic_fwd"),
        fs_b=total("static_bwd"),
        fk_b=total("kinetic_bwd"),
        visc=total("viscous"),
        vs=per_block("stribeck_velocity"),
    )


def stack_voltage(
    flat: Mapping[str, float], command: Sequence[float] | np.ndarray, dt_sample: float, n_fine: int
) -> tuple[np.ndarray, np.ndarray]:
    """Knots (tau, V) of the stack voltage, to be read with linear interpolation.

    The command is linearly interpolated between its samples and clipped to [v_min, v_max]; the
    amplifier's slew limit is the discrete limiter V_i = V_{i-1} + clip(u(t_i - h/2) - V_{i-1}, +-slew h)
    on a grid of step h = dt_sample / n_fine, fed with the command at the grid midpoints. The limiter's
    value V_i is the voltage *at the midpoint* t_i - h/2 (with the limit inactive it equals the command
    there; when slewing it rises by slew*h per step, the exact slope), so the knots are
    (0, V_0), (h/2, V_1), (3h/2, V_2), ... and, past the last midpoint, (T, V_last). Read linearly this
    is a second-order accurate continuous V(t), consistent with any integrator that applies V_i over the
    i-th step of the same grid. V_0 is the clipped first command (the stack starts relaxed there).
    """
    mc = _machine(flat)
    u = np.clip(np.asarray(command, dtype=np.float64), mc.v_min, mc.v_max)
    n = len(u) - 1
    h = dt_sample / n_fine
    mid = (np.arange(n * n_fine) + 0.5) / n_fine  # in sample units
    j = np.minimum(mid.astype(np.int64), n - 1)
    w = mid - j
    u_mid = u[j] * (1.0 - w) + u[j + 1] * w
    volt = np.empty(n * n_fine + 1)
    volt[0] = u[0]
    lim = mc.slew * h
    vcur = float(u[0])
    for i, ui in enumerate(u_mid.tolist(), start=1):  # a sequential recursion; ~0.1 s per 10^6 steps
        dv = ui - vcur
        vcur += lim if dv > lim else (-lim if dv < -lim else dv)
        volt[i] = vcur
    tau = np.concatenate([[0.0], (np.arange(n * n_fine) + 0.5) * h, [n * dt_sample]])
    volt = np.concatenate([volt, volt[-1:]])
    return tau, volt


class _Voltage:
    """Fast scalar reader of the knots from `stack_voltage` (uniform spacing after the first half step)."""

    def __init__(self, tau: np.ndarray, volt: np.ndarray, h: float):
        self.tau, self.volt = tau, volt
        self.vl = volt.tolist()
        self.h, self.inv_h = h, 1.0 / h
        self.last = len(volt) - 1
        self.t_end = float(tau[-1])

    def __call__(self, t: float) -> float:
        vl = self.vl
        if t <= 0.5 * self.h:
            return vl[0] + (vl[1] - vl[0]) * (max(t, 0.0) * 2.0 * self.inv_h)
        s = t * self.inv_h + 0.5  # knot i >= 1 sits at s = i
        i = int(s)
        if i >= self.last - 1:  # the final half step is flat
            return vl[-1]
        w = s - i
        return vl[i] * (1.0 - w) + vl[i + 1] * w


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


def simulate_event_driven(
    flat: Mapping[str, float],
    command: Sequence[float] | np.ndarray,
    dt_sample: float,
    *,
    max_dt: float = 1e-6,
    method: str = "DOP853",
    rtol: float = 1e-10,
    atol_x: float = 1e-15,
    atol_v: float = 1e-10,
    v_tol: float = 1e-12,
    max_events: int = 200_000,
) -> ReferenceRun:
    """Event-driven hybrid integration of the set-valued friction model.

    State (x1, x2, v1, v2, b1, b2): positions from 0, velocities, backward travel. Modes per block:
    0 stuck (its equation is dropped, v = 0 and position frozen), +1 / -1 sliding forward / backward
    (smooth Stribeck law of that direction, used for either sign of v so the event function is smooth).
    Because F_a depends on the state only (not on accelerations), the stick test of one block is
    independent of the other: block i sticks iff its applied force (+F_a front, -F_a rear) lies in
    [-fs_b, fs_f]. Events:

    - sliding block i: v_i crosses -s * v_tol against its direction (a stop; v_tol, default 1e-12 m/s,
      keeps a slide that has just broken away from v = 0 from re-triggering at its start). Then v_i = 0
      and the block sticks or reverses by `_decide`.
    - stuck block i: the holding force leaves [-fs_b, fs_f] (breakaway in the direction of the force).
    - both stuck: F_a = k (g V(t) - d) is a known function of time (piecewise linear in t), so the
      breakaway time is found in closed form on the voltage knots, with no ODE solve at all.

    The voltage input is `stack_voltage` on a grid of step <= `max_dt` (the JAX model's sub-step grid,
    to share the discrete slew limiter exactly). Returns positions, velocities and backward travel at
    the sample times.

    Cost (round preset, sine 0-150 V, 20 cycles, one core): ~10 s at 100 Hz (~6000 mode changes: at
    such low sliding speeds the Stribeck drop acts as negative damping and the sliding block
    stick-slips at the internal mode, ~150 stop/breakaway pairs per block and cycle), ~7 s at 400 Hz,
    ~2 s at 1 kHz; the work is dominated by DOP853 resolving the 16-22 kHz internal mode.
    """
    mc = _machine(flat)
    u = np.asarray(command, dtype=np.float64)
    n = len(u) - 1
    n_fine = max(1, math.ceil(dt_sample / max_dt - 1e-9))
    h = dt_sample / n_fine
    tau, volt_knots = stack_voltage(flat, u, dt_sample, n_fine)
    V = _Voltage(tau, volt_knots, h)
    T = n * dt_sample
    t_s = np.arange(n + 1) * dt_sample
    d0 = mc.g * float(volt_knots[0])
    k, c, g = mc.k, mc.c, mc.g
    m1, m2 = mc.m
    atol = np.array([atol_x, atol_x, atol_v, atol_v, atol_x, atol_x])

    out = np.zeros((n + 1, 6))
    y = np.zeros(6)
    t = 0.0
    j_next = 1  # next sample row to fill
    counter = {"rhs": 0}

    def f_a(tt: float, x1: float, x2: float, v1: float, v2: float) -> float:
        return k * (g * V(tt) - (x1 - x2 + d0)) - c * (v1 - v2)

    fa0 = f_a(0.0, 0.0, 0.0, 0.0, 0.0)
    mode = [_decide(mc, 0, fa0), _decide(mc, 1, -fa0)]
    n_events = 0
    n_segments = 0

    def make_rhs(s1: int, s2: int):
        def rhs(tt, yy):
            counter["rhs"] += 1
            x1, x2, v1, v2 = yy[0], yy[1], yy[2], yy[3]
            fa = k * (g * V(tt) - (x1 - x2 + d0)) - c * (v1 - v2)
            a1 = (fa - _sliding_friction(mc, 0, s1, v1)) / m1 if s1 else 0.0
            a2 = (-fa - _sliding_friction(mc, 1, s2, v2)) / m2 if s2 else 0.0
            return np.array(
                [v1 if s1 else 0.0, v2 if s2 else 0.0, a1, a2, -v1 if s1 < 0 else 0.0, -v2 if s2 < 0 else 0.0]
            )

        return rhs

    def make_events(s1: int, s2: int):
        evs, tags = [], []
        for i, s in enumerate((s1, s2)):
            if s:
                def stop(tt, yy, i=i, s=s):
                    return yy[2 + i] + s * v_tol

                stop.terminal, stop.direction = True, -s
                evs.append(stop)
                tags.append((i, "stop"))
            else:
                sign = 1.0 if i == 0 else -1.0

                def up(tt, yy, i=i, sign=sign):
                    return sign * f_a(tt, yy[0], yy[1], yy[2], yy[3]) - mc.fs_f[i]

                def down(tt, yy, i=i, sign=sign):
                    return sign * f_a(tt, yy[0], yy[1], yy[2], yy[3]) + mc.fs_b[i]

                up.terminal, up.direction = True, 1.0
                down.terminal, down.direction = True, -1.0
                evs += [up, down]
                tags += [(i, "up"), (i, "down")]
        return evs, tags

    def settle(tt: float, yy: np.ndarray, md: list[int]) -> int:
        """Apply mode changes that are already due at a segment start (returns how many).

        solve_ivp reports only the first of two nearly simultaneous terminal events, and an event
        whose function has already crossed at the start of a segment is never reported; so a sliding
        block already past its stop threshold is stopped here, and a stuck block whose holding force
        is already outside its limits breaks away here.
        """
        changes = 0
        for _ in range(4):
            fa = f_a(tt, yy[0], yy[1], yy[2], yy[3])
            changed = False
            for i in (0, 1):
                fi = fa if i == 0 else -fa
                if md[i] != 0 and md[i] * yy[2 + i] + v_tol <= 0.0:
                    yy[2 + i] = 0.0
                    md[i] = _decide(mc, i, fi)
                    changed = True
                    changes += 1
                elif md[i] == 0 and _decide(mc, i, fi) != 0:
                    md[i] = _decide(mc, i, fi)
                    changed = True
                    changes += 1
            if not changed:
                break
        return changes

    lo = max(-mc.fs_b[0], -mc.fs_f[1])  # both hold while F_a lies in [lo, hi]
    hi = min(mc.fs_f[0], mc.fs_b[1])

    while t < T * (1.0 - 1e-14):
        if n_events > max_events:
            raise RuntimeError(f"more than {max_events} mode changes by t = {t:g} s (chattering?)")
        if mode == [0, 0]:
            # F_a(t) = k (g V(t) - d) with d frozen: find where it first leaves [lo, hi].
            d = y[0] - y[1] + d0
            v_lo, v_hi = (lo / k + d) / g, (hi / k + d) / g
            i0 = int(np.searchsorted(tau, t, side="right"))
            t_brk, which = T, None
            step = 4096
            while i0 < len(tau):
                seg = volt_knots[i0 : i0 + step]
                bad = np.nonzero((seg > v_hi) | (seg < v_lo))[0]
                if len(bad):
                    i = i0 + int(bad[0])
                    ta, va = (t, V(t)) if i == i0 else (float(tau[i - 1]), float(volt_knots[i - 1]))
                    tb, vb = float(tau[i]), float(volt_knots[i])
                    target = v_hi if vb > v_hi else v_lo
                    t_brk = ta + (tb - ta) * (target - va) / (vb - va) if vb != va else tb
                    t_brk = min(max(t_brk, t), tb)
                    which = "hi" if vb > v_hi else "lo"
                    break
                i0 += step
            j_end = int(np.searchsorted(t_s, t_brk, side="right"))
            out[j_next:j_end] = y
            j_next = max(j_next, j_end)
            t = t_brk
            if which is None:
                break
            n_events += 1
            # F_a reached hi (lo): the block(s) whose limit it is give; with equal limits (symmetric
            # friction) both break away at once, which a one-at-a-time choice would make asymmetric.
            if which == "hi":
                mode = [1 if mc.fs_f[0] <= hi else 0, -1 if mc.fs_b[1] <= hi else 0]
            else:
                mode = [-1 if -mc.fs_b[0] >= lo else 0, 1 if -mc.fs_f[1] >= lo else 0]
            continue

        n_events += settle(t, y, mode)
        if mode == [0, 0]:
            continue
        s1, s2 = mode
        evs, tags = make_events(s1, s2)
        sol = solve_ivp(
            make_rhs(s1, s2), (t, T), y, method=method, t_eval=t_s[j_next:], events=evs,
            rtol=rtol, atol=atol, max_step=dt_sample,
        )
        n_segments += 1
        if sol.status < 0:
            raise RuntimeError(f"solve_ivp failed at t = {t:g} s in mode {mode}: {sol.message}")
        m_pts = len(sol.t)
        if m_pts:  # (solve_ivp returns a list, not an array, when no t_eval point fell in the segment)
            out[j_next : j_next + m_pts] = np.asarray(sol.y).T
        j_next += m_pts
        if sol.status == 0:
            t = T
            break
        # terminal event: the earliest one (solve_ivp stops at the first).
        hits = [(float(te[0]), q) for q, te in enumerate(sol.t_events) if len(te)]
        t_ev, q = min(hits)
        y = np.array(sol.y_events[q][0], dtype=float)
        t = t_ev
        i, kind = tags[q]
        n_events += 1
        fa = f_a(t, y[0], y[1], y[2], y[3])
        if kind == "stop":
            y[2 + i] = 0.0
            mode[i] = _decide(mc, i, fa if i == 0 else -fa)
        else:
            mode[i] = 1 if kind == "up" else -1  # forced: the holding force is crossing outward
    if j_next <= n:
        out[j_next:] = y
    return ReferenceRun(
        t=t_s,
        x=out[:, 0:2].copy(),
        v=out[:, 2:4].copy(),
        back=out[:, 4:6].copy(),
        volt=np.array([V(tt) for tt in t_s]),
        n_events=n_events,
        n_rhs=counter["rhs"],
        n_segments=n_segments,
    )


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
    velocity errors). Same voltage input as `simulate_event_driven`.
    """
    mc = _machine(flat)
    u = np.asarray(command, dtype=np.float64)
    n = len(u) - 1
    n_fine = max(1, math.ceil(dt_sample / max_dt - 1e-9))
    tau, volt_knots = stack_voltage(flat, u, dt_sample, n_fine)
    V = _Voltage(tau, volt_knots, dt_sample / n_fine)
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
