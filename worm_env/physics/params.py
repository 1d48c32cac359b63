"""Machine parameters as an immutable JAX pytree.

The YAML config (see `worm_env.config`) is flattened to canonical dotted names
(`m1`, `actuator.stiffness`, `bristles.static_fwd`, `front.kinetic_bwd`, `terms.incline.angle_deg`, ...).
`make_params` maps such a flat mapping to the effective quantities the integrator uses. It is written
against the array namespace of its inputs: `jnp` where a value is traced, so a system-identification fit
can differentiate through it; NumPy where every value is concrete, so building a machine compiles nothing.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields

import jax
import jax.numpy as jnp
import numpy as np

from worm_env.physics.actuator import effective_actuator

GRAVITY = 9.80665  # m/s^2

FRICTION_KEYS = ("static_fwd", "kinetic_fwd", "static_bwd", "kinetic_bwd")  # the adhesive levels per bristle
BRISTLE_KEYS = (
    "count",
    "static_fwd",
    "kinetic_fwd",
    "static_bwd",
    "kinetic_bwd",
    "viscous",
    "stribeck_velocity",
)


@dataclass(frozen=True)
class MachineParams:
    """Effective parameters of the two-mass machine; per-block quantities have shape (..., 2).

    Index 0 is the front block (m1), index 1 the rear block (m2). Friction levels are totals per
    block (per-bristle value times the bristle count).
    """

    m: jax.Array  # (2,) kg
    k: jax.Array  # actuator stiffness, N/m
    g: jax.Array  # free stroke per volt, m/V
    c: jax.Array  # actuator internal damping, N*s/m
    slew: jax.Array  # amplifier slew limit, V/s
    v_min: jax.Array
    v_max: jax.Array
    fs_f: jax.Array  # (2,) static level sliding forward, N
    fk_f: jax.Array  # (2,) kinetic level sliding forward, N
    fs_b: jax.Array  # (2,) static level sliding backward, N
    fk_b: jax.Array  # (2,) kinetic level sliding backward, N
    visc: jax.Array  # (2,) viscous coefficient, N*s/m
    vs: jax.Array  # (2,) Stribeck velocity, m/s
    kb: jax.Array  # (2,) bristle (pre-sliding) stiffness per block, N/m; used only if compliance
    cb: jax.Array  # (2,) bristle (pre-sliding) damping per block, N*s/m; used only if compliance
    hyst_alpha: jax.Array  # Bouc-Wen hysteresis of the stack, dimensionless
    hyst_beta: jax.Array  # 1/V
    hyst_gamma: jax.Array  # 1/V
    f_ext: jax.Array  # (2,) constant external force per block (incline), N
    tether_force: jax.Array  # constant tether pull on the rear block, N
    tether_per_metre: jax.Array  # tether pull growth per metre travelled, N/m
    compliance: bool = field(default=False, metadata={"static": True})
    hysteresis: bool = field(default=False, metadata={"static": True})
    tether: bool = field(default=False, metadata={"static": True})

    @property
    def dtype(self):
        return self.m.dtype


_DATA_FIELDS = [f.name for f in fields(MachineParams) if not f.metadata.get("static")]
_META_FIELDS = [f.name for f in fields(MachineParams) if f.metadata.get("static")]
jax.tree_util.register_dataclass(MachineParams, data_fields=_DATA_FIELDS, meta_fields=_META_FIELDS)


def _block_value(flat: Mapping, block: str, key: str):
    """Per-block bristle value: `front.X` / `rear.X` override the shared `bristles.X`."""
    name = f"{block}.{key}"
    if name in flat:
        return flat[name]
    return flat[f"bristles.{key}"]


def make_params(flat: Mapping[str, object], kind: str = "piezo", dtype=jnp.float32) -> MachineParams:
    """Build `MachineParams` from canonical dotted names (values may be JAX tracers).

    `kind` is the actuator kind (`piezo` or `linear_motor`). The terms `bristle_compliance`,
    `piezo_hysteresis` and `tether_drag` are switched on (static, compile-time choices that keep the
    base model's inner loop lean) when their parameters are present in `flat`.
    """

    if jnp.dtype(dtype) == jnp.float64 and not jax.config.jax_enable_x64:  # JAX would truncate silently
        raise RuntimeError("float64 parameters need JAX's x64 mode: compute inside worm_env.precision.float64()")
    traced = any(isinstance(v, jax.core.Tracer) for v in flat.values())
    xp = jnp if traced else np  # eager jnp would compile each operation once per process (~20 ms each)

    def arr(x):
        return xp.asarray(x, dtype=dtype)

    def per_block(key: str, scale_by_count: bool = True):
        vals = []
        for block in ("front", "rear"):
            v = arr(_block_value(flat, block, key))
            if scale_by_count:
                v = v * arr(_block_value(flat, block, "count"))
            vals.append(v)
        return xp.stack(vals)

    m = xp.stack([arr(flat["m1"]), arr(flat["m2"])])
    act = effective_actuator(flat, kind)
    compliance = "terms.bristle_compliance.stiffness" in flat
    if compliance:
        kb_one = arr(flat["terms.bristle_compliance.stiffness"])
        counts = xp.stack([arr(_block_value(flat, b, "count")) for b in ("front", "rear")])
        kb = kb_one * counts
        cb = arr(flat.get("terms.bristle_compliance.damping", 0.0)) * counts
    else:
        kb = xp.zeros(2, dtype)
        cb = xp.zeros(2, dtype)
    angle = arr(flat.get("terms.incline.angle_deg", 0.0)) * (np.pi / 180.0)
    f_ext = -m * GRAVITY * xp.sin(angle)
    params = MachineParams(
        m=m,
        k=arr(act["k"]),
        g=arr(act["g"]),
        c=arr(act["c"]),
        slew=arr(act["slew"]),
        v_min=arr(flat["actuator.v_min"]),
        v_max=arr(flat["actuator.v_max"]),
        fs_f=per_block("static_fwd"),
        fk_f=per_block("kinetic_fwd"),
        fs_b=per_block("static_bwd"),
        fk_b=per_block("kinetic_bwd"),
        visc=per_block("viscous"),
        vs=per_block("stribeck_velocity", False),
        kb=kb,
        cb=cb,
        hyst_alpha=arr(flat.get("terms.piezo_hysteresis.alpha", 0.0)),
        hyst_beta=arr(flat.get("terms.piezo_hysteresis.beta", 0.0)),
        hyst_gamma=arr(flat.get("terms.piezo_hysteresis.gamma", 0.0)),
        f_ext=f_ext,
        tether_force=arr(flat.get("terms.tether_drag.force", 0.0)),
        tether_per_metre=arr(flat.get("terms.tether_drag.per_metre", 0.0)),
        compliance=compliance,
        hysteresis="terms.piezo_hysteresis.alpha" in flat,
        tether="terms.tether_drag.force" in flat,
    )
    return params if traced else jax.tree_util.tree_map(jax.device_put, params)  # device_put compiles nothing


def stack_params(params: list[MachineParams]) -> MachineParams:
    """Stack machines of the same structure into one batched pytree (for `vmap`)."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params)
