"""Direction-dependent Stribeck friction between the bristle tips and the pipe wall.

Sign convention: the friction force `ft` on a block is positive when it points backward (it opposes
forward sliding), so a block obeys m * a = f_applied - ft. Sliding forward meets the forward levels
(small: the bristles lean back), sliding backward the backward levels (large).

The functions here work elementwise on one block's quantities (`Block`), so the integrator can keep
each block in its own contiguous array: that layout vectorises over a batch of machines.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Block(NamedTuple):
    """Per-block constants of one rollout (arrays broadcast over a batch)."""

    m: jax.Array
    fs_f: jax.Array
    fk_f: jax.Array
    fs_b: jax.Array
    fk_b: jax.Array
    visc: jax.Array
    inv_vs: jax.Array
    kb: jax.Array
    cb: jax.Array
    f_ext: jax.Array


def stribeck_level(fs, fk, inv_vs, speed):
    """Adhesive level at a sliding speed >= 0: static at rest, kinetic above the Stribeck velocity."""
    return fk + (fs - fk) * jnp.exp(-jnp.square(speed * inv_vs))


def directional_level(b: Block, forward, v):
    """Stribeck level for sliding forward (`forward` true) or backward at the speed implied by v."""
    speed = jnp.where(forward, jnp.maximum(v, 0.0), jnp.maximum(-v, 0.0))
    fs = jnp.where(forward, b.fs_f, b.fs_b)
    fk = jnp.where(forward, b.fk_f, b.fk_b)
    return stribeck_level(fs, fk, b.inv_vs, speed)


def sliding_friction(b: Block, v):
    """Friction on a block sliding at velocity v (adhesive Stribeck part plus viscous part)."""
    forward = v >= 0.0
    lev = directional_level(b, forward, v)
    return jnp.where(forward, lev, -lev) + b.visc * v


def stick_slip_velocity(b: Block, v, f_app, dt):
    """Set-valued (time-stepping) friction: the block velocity at the end of a step of length dt.

    `need` is the friction force that would bring the block to rest within this step. If the static
    band [-fs_b, fs_f] can supply it, the block sticks: its new velocity is exactly 0. Otherwise it
    slides in the direction of `need`, against the Stribeck level at its current speed and the
    (implicitly treated) viscous part; that level never exceeds the static one, so the sign is right.
    """
    need = b.m * v / dt + f_app
    stick = (need <= b.fs_f) & (need >= -b.fs_b)
    forward = need > b.fs_f
    lev = directional_level(b, forward, v)
    scale = (dt / b.m) / (1.0 + dt * b.visc / b.m)
    return jnp.where(stick, 0.0, scale * (need - jnp.where(forward, lev, -lev)))


def regularised_friction(b: Block, v, eps1, eps2):
    """The seed's regularised law and its slope dF/dv (for a linearly implicit step).

    Inside the interval (-eps1, eps2) around v = 0 the discontinuity is replaced by straight lines from
    0 to the static levels; outside it is `sliding_friction`. The slope is clipped at 0 (the Stribeck
    dip would otherwise make the linearly implicit step anti-damped).
    """
    forward = v >= 0.0
    in_band = (v < eps2) & (v > -eps1)
    inside = jnp.where(forward, b.fs_f * v / eps2, b.fs_b * v / eps1)
    force = jnp.where(in_band, inside, sliding_friction(b, v))
    slope_in = jnp.where(forward, b.fs_f / eps2, b.fs_b / eps1)
    speed = jnp.abs(v)
    dfs = jnp.where(forward, b.fs_f - b.fk_f, b.fs_b - b.fk_b)
    u = speed * b.inv_vs
    slope_out = jnp.maximum(b.visc - dfs * 2.0 * u * b.inv_vs * jnp.exp(-u * u), 0.0)
    return force, jnp.where(in_band, slope_in, slope_out)


def held_damping(b: Block, slip):
    """Damping the held bristles add to the block (implicit in its velocity update): cb while the
    tip holds, 0 while it slides."""
    return jnp.where(slip == 0, b.cb, 0.0)


def compliant_bristles(b: Block, z, slip, v_new, dt):
    """Bristle tips as a damped pre-sliding spring (the `bristle_compliance` term).

    An elasto-plastic (reset-integrator, Haessig & Friedland 1991) law, the member of the Dahl /
    LuGre family that keeps true sticking: while the tip holds, z' = v and the bristle force is
    kb z + cb z' (a Kelvin-Voigt bristle: stiffness and damping of the pre-sliding regime); when
    that force leaves the static band [-fs_b, fs_f] the tip slides and the force is the Stribeck level
    at the block's speed (z = level / kb); it holds again as soon as the block turns back. Unlike
    Dahl or LuGre it does not creep under a force inside the band (the base model's stick is stick),
    and as kb -> inf it tends to the rigid set-valued law. Returns the new (z, slip) with
    slip = +1 / -1 / 0 for forward / backward / held. One implementation for the simulator, the env
    and the identification candidate (`worm_pipe.sysid.oracle` is the independent check).
    """
    z_trial = z + v_new * dt
    # the Stribeck factor of both directions from one exp: a direction the block does not move in
    # sits at speed 0, factor exactly 1 (the same numbers as a level per direction, half the exps)
    decay = jnp.exp(-jnp.square(jnp.abs(v_new) * b.inv_vs))
    lev_f = b.fk_f + (b.fs_f - b.fk_f) * jnp.where(v_new > 0.0, decay, 1.0)
    lev_b = b.fk_b + (b.fs_b - b.fk_b) * jnp.where(v_new < 0.0, decay, 1.0)
    force = b.kb * z_trial + held_damping(b, slip) * v_new
    # a sliding tip keeps sliding until the block turns back (a rising Stribeck level while the
    # block slows down does not re-hold it); a held tip breaks away when its force leaves the band
    brk_f = jnp.where(slip > 0, v_new > 0.0, force >= b.fs_f)
    brk_b = jnp.where(slip < 0, v_new < 0.0, force <= -b.fs_b)
    slip = jnp.where(brk_f, 1.0, jnp.where(brk_b, -1.0, 0.0)).astype(z.dtype)
    z = jnp.where(brk_f | brk_b, jnp.where(brk_f, lev_f, -lev_b) / b.kb, z_trial)
    return z, slip
