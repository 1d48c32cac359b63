"""The two-mass machine: state pytree, one integrator sub-step, and a `lax.scan` rollout.

    F_a   = k * (g * V - h - d) - c * (v1 - v2)          d = x1 - x2 - l0 (stack elongation)
    m1 a1 =  F_a + f_ext1             - F_t1
    m2 a2 = -F_a + f_ext2 - F_tether  - F_t2

V is the voltage at the stack after the amplifier's slew limit, h the optional Bouc-Wen hysteresis
of the stack, F_t the friction of `worm_env.physics.friction`. Time stepping is semi-implicit
(symplectic) Euler with the friction solved at the new velocity, so a stuck block stays exactly
still. The positions advance as in leapfrog: the velocity a step ends with is its midpoint velocity,
so the stack's force belongs at the step's start, where the elongation is. The voltage and the
hysteresis there are the mean of the sub-step's two ends, and the damper's relative velocity is
extrapolated to it from the last two (1.5 v - 0.5 v_before; the state keeps v_before as ``vr``). Why:
taken half a step late (the damper) and half a step early (the voltage), they left a first-order error
against the independent integrator (`worm_pipe.sysid.oracle`): on synth's 500 Hz sine at the fit's 1 us
step 11.6 nm RMS, now 2.9 nm (session 34; `tests/sysid/test_oracle.py`), and the sub-noise error that
had moved a fit's stack damping to 1.58x its true value (docs/sysid.md). This centred step is
`rollout`'s default (the simulator: `worm-sim`, `simulate_samples`; the identification fit,
`worm_pipe.sysid.fit`, since session 35). The env's core runs the uncentred one for the batched
throughput (`worm_env.core.drive`).

Three details keep float32 honest at micrometre steps: the elongation d is its own state (never the
difference of two large positions), positions are accumulated per sample with Kahan compensation, and
within a sample displacements are summed from zero.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from worm_env.physics.friction import (
    Block,
    compliant_bristles,
    held_damping,
    regularised_friction,
    stick_slip_velocity,
)
from worm_env.physics.params import MachineParams

INTEGRATORS = ("stick", "regularised")


@dataclass(frozen=True)
class MachineState:
    """Dynamic state of one machine. Positions are relative to the start of the episode."""

    d: jax.Array  # stack elongation x1 - x2 - l0, m
    v: jax.Array  # (2,) block velocities, m/s
    volt: jax.Array  # voltage at the stack (after the slew limit), V
    h: jax.Array  # hysteresis state of the stack, m
    z: jax.Array  # (2,) bristle deflection (compliance term), m
    slip: jax.Array  # (2,) bristle tip sliding: +1 forward, -1 backward, 0 stuck (compliance term)
    pos: jax.Array  # (2,) block positions, m (Kahan sum)
    pos_c: jax.Array  # (2,) Kahan compensation of pos
    back: jax.Array  # (2,) backward travel of each block so far, m (Kahan sum)
    back_c: jax.Array  # (2,) Kahan compensation of back
    vr: jax.Array  # v1 - v2 one sub-step earlier, m/s (the stack damper's velocity at the step's start)


jax.tree_util.register_dataclass(
    MachineState, data_fields=[f.name for f in fields(MachineState)], meta_fields=[]
)


@dataclass(frozen=True)
class Trace:
    """Per-sample record of a rollout (values at the end of each sample interval)."""

    x: jax.Array  # (n, 2) positions
    v: jax.Array  # (n, 2) velocities
    volt: jax.Array  # (n,) stack voltage
    force: jax.Array  # (n,) actuator force F_a
    friction: jax.Array  # (n, 2) mean friction force over the sample (impulse / sample time)
    back: jax.Array  # (n, 2) cumulative backward travel


jax.tree_util.register_dataclass(Trace, data_fields=[f.name for f in fields(Trace)], meta_fields=[])


@jax.jit
def initial_state(p: MachineParams, volt0: jax.Array | float | None = None) -> MachineState:
    """Machine at rest with the stack relaxed at voltage `volt0` (default v_min)."""
    dt = p.dtype
    v0 = p.v_min if volt0 is None else jnp.clip(jnp.asarray(volt0, dt), p.v_min, p.v_max)
    z2 = jnp.zeros(p.m.shape, dt)  # every per-block quantity starts at zero
    d = p.g * v0
    return MachineState(d=d, v=z2, volt=jnp.asarray(v0, dt), h=jnp.zeros((), dt), z=z2, slip=z2,
                        pos=z2, pos_c=z2, back=z2, back_c=z2, vr=jnp.zeros_like(d))


def _kahan_add(total: jax.Array, comp: jax.Array, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    y = x - comp
    t = total + y
    return t, (t - total) - y


def position(s: MachineState) -> jax.Array:
    """Compensated block positions (2,)."""
    return s.pos - s.pos_c


def backward_travel(s: MachineState) -> jax.Array:
    """Compensated backward travel of each block (2,)."""
    return s.back - s.back_c


def _blocks(p: MachineParams) -> Block:
    """Both blocks' constants as (..., 2) arrays (index 0 front, 1 rear), as the state holds them.

    Why pairs and not an array per block: XLA's CPU backend runs each fusion of the sub-step loop's
    body as its own kernel, ~10^4-10^5 times a rollout; where the arrays are narrow (an identification
    fit: runs x Jacobian tangents) the body's kernel count, not its arithmetic, sets the cost. Measured
    (sessions 24-25): the sysid residual + Jacobian's sub-step body 28 kernels with an array per block,
    17 with pairs; one evaluation of 4 runs x 6000 samples 0.093-0.104 -> 0.068-0.070 s; identify on the
    6 x 6000 bristle twin 113.8 -> 89.4 s. The rigid path's numbers are bit for bit the per-block ones;
    the compliant law's move by rounding (1e-12 relative).
    """
    return Block(p.m, p.fs_f, p.fk_f, p.fs_b, p.fk_b, p.visc, 1.0 / p.vs, jnp.where(p.kb > 0, p.kb, 1.0), p.cb,
                 p.f_ext)


class _Carry(NamedTuple):
    """In-sample state; per-block quantities are (..., 2) pairs; dx/bk count from the sample start."""

    d: jax.Array
    v: jax.Array
    volt: jax.Array
    h: jax.Array
    z: jax.Array
    s: jax.Array
    dx: jax.Array
    bk: jax.Array
    imp: jax.Array
    vr: jax.Array


def _stack_force(p: MachineParams, volt, h, d, v) -> jax.Array:
    """The stack's force on the front block (the rear feels its negative): spring and damper."""
    return _stack_force_rel(p, volt, h, d, v[..., 0] - v[..., 1])


def _stack_force_rel(p: MachineParams, volt, h, d, vrel) -> jax.Array:
    """`_stack_force` from the blocks' relative velocity v1 - v2."""
    return p.k * (p.g * volt - h - d) - p.c * vrel


def _substep(p: MachineParams, b: Block, c: _Carry, v_cmd, dt, integrator, eps, origin2, record, centred):
    """One sub-step of length dt; `origin2` is the rear block's position at the sample start. `centred`:
    the stack force at the step's start (module docstring); else the voltage and hysteresis at its end
    and the damper at the velocity it starts with (and ``vr`` passes through untouched)."""
    vc = jnp.clip(v_cmd, p.v_min, p.v_max)
    dv = jnp.clip(vc - c.volt, -p.slew * dt, p.slew * dt)
    volt = c.volt + dv
    h = c.h
    if p.hysteresis:  # Bouc-Wen: dh = alpha g dV - beta |dV| h - gamma dV |h|
        h = h + p.hyst_alpha * p.g * dv - p.hyst_beta * jnp.abs(dv) * h - p.hyst_gamma * dv * jnp.abs(h)
    vrel = c.v[..., 0] - c.v[..., 1]
    if centred:
        fa = _stack_force_rel(p, 0.5 * (c.volt + volt), 0.5 * (c.h + h), c.d, 1.5 * vrel - 0.5 * c.vr)
    else:
        fa = _stack_force_rel(p, volt, h, c.d, vrel)
    f2 = -fa + b.f_ext[..., 1]
    if p.tether:  # the cable pays out behind the rear block and pulls it back
        f2 = f2 - (p.tether_force + p.tether_per_metre * jnp.maximum(origin2 + c.dx[..., 1], 0.0))
    f = jnp.stack([fa + b.f_ext[..., 0], f2], axis=-1)
    z, s = c.z, c.s
    if p.compliance:
        # the block is a free mass held by its deflected (damped) bristles; damping implicit
        v = (c.v + dt / b.m * (f - b.kb * c.z)) / (1.0 + dt * (b.visc + held_damping(b, c.s)) / b.m)
        z, s = compliant_bristles(b, c.z, c.s, v, dt)
    elif integrator == "stick":
        v = stick_slip_velocity(b, c.v, f, dt)
    else:
        fr, sl = regularised_friction(b, c.v, eps[0], eps[1])
        v = c.v + (dt / b.m) * (f - fr) / (1.0 + dt * sl / b.m)
    imp = c.imp
    if record:  # friction actually applied, from momentum: m (v_new - v) = (f_app - ft) dt
        imp = imp + f - b.m * (v - c.v) / dt
    e = v * dt
    return _Carry(d=c.d + (e[..., 0] - e[..., 1]), v=v, volt=volt, h=h, z=z, s=s, dx=c.dx + e,
                  bk=c.bk + jnp.maximum(-e, 0.0), imp=imp, vr=vrel if centred else c.vr)


@partial(jax.jit, static_argnames=("n_sub", "integrator", "record", "centred"))
def rollout(
    p: MachineParams,
    s: MachineState,
    v_cmd: jax.Array,
    dt_sample: jax.Array | float,
    n_sub: int = 20,
    integrator: str = "stick",
    eps: tuple[float, float] = (1e-5, 1e-5),
    record: bool = True,
    n_active: jax.Array | int | None = None,
    centred: bool = True,
) -> tuple[MachineState, Trace | None]:
    """Drive the machine with the command samples `v_cmd` (n + 1,), linearly interpolated.

    Sample j covers [j, j+1] * dt_sample and is integrated with `n_sub` sub-steps; the command at a
    sub-step is the interpolated value at its midpoint. A 2-D `v_cmd` (n, n_sub) gives the command of
    every sub-step instead (a finer input than the samples, e.g. a voltage with corners between
    samples). Returns the final state and, if `record`, a `Trace` of n samples. `eps` is the seed's
    (eps1, eps2) interval, used by `integrator="regularised"`. `n_active` (traced): samples from
    there on are not integrated (the state holds; the trace repeats it), so a short horizon of a
    long run costs what its samples cost with the compiled shape of the whole run. `centred` (static):
    the stack force at each sub-step's start (the module docstring; the simulator and the
    identification fit); False gives the step as it was before session 34, which the env's batched
    rollouts keep for their throughput (`worm_env.core.drive`).
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    dtype = p.dtype
    dt_sample = jnp.asarray(dt_sample, dtype)
    dt = dt_sample / n_sub
    eps = (jnp.asarray(eps[0], dtype), jnp.asarray(eps[1], dtype))
    v_cmd = jnp.asarray(v_cmd, dtype)
    fracs = (jnp.arange(n_sub, dtype=dtype) + 0.5) / n_sub

    b = _blocks(p)

    def sample(s: MachineState, cmd):
        zero2 = jnp.zeros_like(s.v)
        carry = _Carry(s.d, s.v, s.volt, s.h, s.z, s.slip, zero2, zero2, zero2, s.vr)
        origin2 = s.pos[..., 1] - s.pos_c[..., 1]

        def body(i, c: _Carry) -> _Carry:
            vi = cmd[i] if per_substep else cmd[0] + (cmd[1] - cmd[0]) * fracs[i]
            return _substep(p, b, c, vi, dt, integrator, eps, origin2, record, centred)

        # unroll=1 on purpose: unrolled sub-steps make XLA duplicate work inside one fusion (measured
        # 3x-1000x slower on CPU)
        c = lax.fori_loop(0, n_sub, body, carry)
        pos, pos_c = _kahan_add(s.pos, s.pos_c, c.dx)
        back, back_c = _kahan_add(s.back, s.back_c, c.bk)
        out = MachineState(d=c.d, v=c.v, volt=c.volt, h=c.h, z=c.z, slip=c.s, pos=pos, pos_c=pos_c, back=back,
                           back_c=back_c, vr=c.vr)
        if not record:
            return out, None
        fa = _stack_force(p, c.volt, c.h, c.d, c.v)
        rec = Trace(x=position(out), v=out.v, volt=out.volt, force=fa, friction=c.imp / n_sub,
                    back=backward_travel(out))
        return out, rec

    def hold(s: MachineState, cmd):
        if not record:
            return s, None
        zero = jnp.zeros_like(s.d)
        return s, Trace(x=position(s), v=s.v, volt=s.volt, force=zero, friction=jnp.zeros_like(s.v),
                        back=backward_travel(s))

    per_substep = v_cmd.ndim == 2
    if per_substep and v_cmd.shape[1] != n_sub:
        raise ValueError(f"v_cmd of shape {v_cmd.shape}: one column per sub-step needs {n_sub}")
    xs = v_cmd if per_substep else jnp.stack([v_cmd[:-1], v_cmd[1:]], axis=1)
    if n_active is None:
        return lax.scan(sample, s, xs)

    def gated(s: MachineState, jx):
        j, cmd = jx
        return lax.cond(j < n_active, sample, hold, s, cmd)

    return lax.scan(gated, s, (jnp.arange(xs.shape[0]), xs))
