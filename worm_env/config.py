"""Machine configuration: the one owner of the config schema (docs/formats.md, machine config).

A machine YAML is validated and flattened to canonical dotted names (`actuator.stiffness`,
`bristles.static_fwd`, `front.kinetic_bwd`, `terms.incline.angle_deg`, ...). Every key is checked:
an unknown or misspelt key, a wrong type, a value outside physical bounds or off by orders of
magnitude is a `ConfigError` naming the file and the key. There are no silent defaults.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from worm_env.errors import InputError
from worm_env.files import exists, load_yaml
from worm_env.measured_run import atomic_write_text
from worm_env.physics.actuator import ACTUATOR_KEYS, ACTUATOR_KINDS
from worm_env.physics.params import BRISTLE_KEYS, MachineParams, make_params
from worm_env.resources import config_dir, shipped_names

MACHINE_DIR = config_dir("machine")
BRISTLE_TYPES = ("round", "rectangular", "double_round")
DEFAULT_MACHINE = "seed"  # the seed's rigid machine: the numbers of the README and docs/rl_results.md
GEOMETRY_BLOCK = "geometry"  # bristles.geometry: the bristle's geometry (worm_env.bristle), levels derived


class ConfigError(InputError):
    """A machine config that cannot be used; the message names the file and the key."""


def _make_params_jit(flat: dict, kind: str, dtype) -> MachineParams:
    """`make_params` compiled once per config structure (eager jnp ops would each compile)."""
    import jax

    global _MAKE_PARAMS
    if _MAKE_PARAMS is None:
        _MAKE_PARAMS = jax.jit(make_params, static_argnames=("kind", "dtype"))
    return _MAKE_PARAMS(flat, kind, dtype)


_MAKE_PARAMS = None

# Plausible ranges (inclusive) in SI units; a value outside is rejected as a likely unit mistake.
_RANGES: dict[str, tuple[float, float, str]] = {
    "m1": (1e-5, 10.0, "kg"),
    "m2": (1e-5, 10.0, "kg"),
    "actuator.stiffness": (1e1, 1e10, "N/m"),
    "actuator.damping": (0.0, 1e4, "N*s/m"),
    "actuator.gain": (1e-10, 1e-3, "m/V"),
    "actuator.v_min": (-1e3, 1e3, "V"),
    "actuator.v_max": (-1e3, 1e3, "V"),
    "actuator.capacitance": (1e-10, 1e-1, "F"),
    "actuator.max_current": (1e-5, 1e2, "A"),
    "actuator.force_constant": (1e-3, 1e3, "N/A"),
    "actuator.resistance": (1e-2, 1e4, "ohm"),
    "actuator.max_slew_rate": (1e-1, 1e9, "V/s"),
    "count": (1, 1000, "bristles"),
    "static_fwd": (1e-7, 1e2, "N per bristle"),
    "kinetic_fwd": (1e-7, 1e2, "N per bristle"),
    "static_bwd": (1e-7, 1e2, "N per bristle"),
    "kinetic_bwd": (1e-7, 1e2, "N per bristle"),
    "viscous": (0.0, 1e3, "N*s/m per bristle"),
    "stribeck_velocity": (1e-8, 1.0, "m/s"),
    "geometry.wire_diameter": (1e-6, 1e-2, "m"),
    "geometry.width": (1e-6, 1e-1, "m"),
    "geometry.thickness": (1e-6, 1e-2, "m"),
    "geometry.free_length": (1e-4, 1.0, "m"),
    "geometry.mount_angle_deg": (0.0, 90.0, "deg"),
    "geometry.preload": (1e-8, 1e-1, "m"),
    "geometry.youngs_modulus": (1e6, 1e13, "Pa"),
    "geometry.mu_static": (0.0, 2.0, "(dimensionless)"),
    "geometry.mu_kinetic": (0.0, 2.0, "(dimensionless)"),
    "terms.bristle_compliance.stiffness": (1e-2, 1e9, "N/m per bristle"),
    "terms.bristle_compliance.damping": (0.0, 1e4, "N*s/m per bristle"),
    "terms.piezo_hysteresis.alpha": (0.0, 0.99, "(dimensionless)"),
    "terms.piezo_hysteresis.beta": (-1.0, 1.0, "1/V"),
    "terms.piezo_hysteresis.gamma": (-1.0, 1.0, "1/V"),
    "terms.incline.angle_deg": (-90.0, 90.0, "deg"),
    "terms.tether_drag.force": (0.0, 1e2, "N"),
    "terms.tether_drag.per_metre": (0.0, 1e4, "N/m"),
}

#: Optional model terms and their parameters (present = switched on). `viscous_friction` is the
#: bristles' own `viscous` coefficient (the seed's Fig. 5), 0 meaning off.
TERMS: dict[str, tuple[str, ...]] = {
    "viscous_friction": ("bristles.viscous",),
    "bristle_compliance": ("terms.bristle_compliance.stiffness", "terms.bristle_compliance.damping"),
    "piezo_hysteresis": (
        "terms.piezo_hysteresis.alpha",
        "terms.piezo_hysteresis.beta",
        "terms.piezo_hysteresis.gamma",
    ),
    "incline": ("terms.incline.angle_deg",),
    "tether_drag": ("terms.tether_drag.force", "terms.tether_drag.per_metre"),
}
#: Term parameters that may be left out (their default: 0, the undamped bristle).
OPTIONAL_TERM_KEYS = frozenset({"terms.bristle_compliance.damping"})
_TOP_KEYS = ("name", "notes", "m1", "m2", "actuator", "bristles", "front", "rear", "terms")


def check_plausible(where: str, name: str, value: float) -> None:
    """A ConfigError when a value lies outside its parameter's plausible range (wrong units?); a name
    without one passes. The single-parameter half of `MachineConfig` validation: what a range of
    values drawn one parameter at a time can be checked against without the others."""
    if _range_key(name) in _RANGES:
        _number(where, name, value)


def _range_key(name: str) -> str:
    head, _, tail = name.partition(".")
    return tail if head in ("bristles", "front", "rear") else name


def _number(where: str, name: str, value: Any) -> float:
    if isinstance(value, bool):
        raise ConfigError(f"{where}: {name}: expected a number, got {value!r}")
    if isinstance(value, str):
        try:  # YAML 1.1 reads 5.0e7 (no exponent sign) as a string; that is still the number meant
            value = float(value)
        except ValueError:
            raise ConfigError(f"{where}: {name}: expected a number, got the string {value!r}") from None
    if not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{where}: {name}: expected a finite number, got {value!r}")
    value = float(value)
    lo, hi, unit = _RANGES[_range_key(name)]
    if not lo <= value <= hi:
        raise ConfigError(
            f"{where}: {name} = {value:g} is outside the plausible range [{lo:g}, {hi:g}] {unit} "
            "(wrong units?)"
        )
    return value


@dataclass(frozen=True)
class MachineConfig:
    """A validated machine: actuator kind plus canonical dotted names -> values (SI).

    `geometry`: the bristle geometry of `bristles.geometry` (worm_env.bristle.BristleGeometry) or None;
    `derived`: what that geometry gives (`worm_env.bristle.derived_values`), whether or not the file
    wrote those values explicitly (explicit values win; `geometry_differences` lists where they differ).
    """

    flat: Mapping[str, float]
    kind: str = "piezo"
    name: str = "machine"
    bristle_type: str | None = None
    source: str = "<dict>"
    notes: str = field(default="", compare=False)
    geometry: Any = field(default=None, compare=False)
    derived: Mapping[str, float] = field(default_factory=dict, compare=False)

    def to_params(self, dtype=None) -> MachineParams:
        import jax.numpy as jnp

        return _make_params_jit(dict(self.flat), self.kind, jnp.dtype(jnp.float32 if dtype is None else dtype))

    @property
    def terms(self) -> frozenset[str]:
        """Optional terms that are switched on."""
        on = {t for t, keys in TERMS.items() if t != "viscous_friction" and keys[0] in self.flat}
        if any(self.flat.get(f"{b}.viscous", 0.0) > 0 for b in ("bristles", "front", "rear")):
            on.add("viscous_friction")
        return frozenset(on)

    def with_values(self, values: Mapping[str, float]) -> MachineConfig:
        """A copy with some dotted names set (validated like a loaded file)."""
        merged = dict(self.flat)
        merged.update({k: float(v) for k, v in values.items()})
        return from_dict(to_dict(self.replace_flat(merged)), source=self.source)

    def replace_flat(self, flat: Mapping[str, float]) -> MachineConfig:
        return MachineConfig(dict(flat), self.kind, self.name, self.bristle_type, self.source, self.notes,
                             self.geometry, self.derived)

    def geometry_differences(self, rtol: float = 1e-3) -> dict[str, tuple[float, float]]:
        """{dotted name: (value used, value the geometry derives)} where they differ by more than `rtol`."""
        return {k: (self.flat[k], d) for k, d in self.derived.items()
                if k in self.flat and abs(self.flat[k] - d) > rtol * abs(d)}

    def without_terms(self) -> MachineConfig:
        """The base model: viscous part 0 and every optional term off."""
        flat = {k: v for k, v in self.flat.items() if not k.startswith("terms.")}
        for b in ("bristles", "front", "rear"):
            if f"{b}.viscous" in flat:
                flat[f"{b}.viscous"] = 0.0
        return self.replace_flat(flat)


def _validate_bristles(where: str, block: str, raw: Any, need_all: bool) -> dict[str, float]:
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: {block}: expected a mapping of bristle parameters")
    out: dict[str, float] = {}
    for key, value in raw.items():
        if key in ("type", GEOMETRY_BLOCK) and block == "bristles":
            continue
        if key not in BRISTLE_KEYS:
            valid = (*BRISTLE_KEYS, "type", GEOMETRY_BLOCK) if block == "bristles" else BRISTLE_KEYS
            raise ConfigError(f"{where}: {block}.{key}: unknown key; expected one of {valid}")
        out[f"{block}.{key}"] = _number(where, f"{block}.{key}", value)
    if f"{block}.count" in out and out[f"{block}.count"] != int(out[f"{block}.count"]):
        raise ConfigError(f"{where}: {block}.count: expected a whole number of bristles")
    if need_all:
        missing = [k for k in BRISTLE_KEYS if f"{block}.{k}" not in out]
        if missing:
            raise ConfigError(f"{where}: {block}: missing {', '.join(missing)}")
    return out


def _check_type(where: str, btype: Any) -> None:
    if btype not in BRISTLE_TYPES:
        raise ConfigError(f"{where}: bristles.type: unknown type {btype!r}; expected one of {BRISTLE_TYPES}")


def _preset_bristles(where: str, btype: str) -> dict[str, float]:
    _check_type(where, btype)
    raw = load_yaml(MACHINE_DIR / f"{btype}.yaml", "machine YAML", ConfigError)["bristles"]
    return _validate_bristles(str(MACHINE_DIR / f"{btype}.yaml"), "bristles", raw, True)


def _check_top(where: str, raw: Any) -> None:
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: expected a mapping at the top level")
    for key in raw:
        if key not in _TOP_KEYS:
            raise ConfigError(f"{where}: {key}: unknown key; expected one of {_TOP_KEYS}")


#: The two blocks of one worm machine differ in mass by at most this factor: more is a unit mistake (5 g
#: written as 5.0 kg beside the other block's 0.005), which each mass's own range lets through.
MASS_RATIO_MAX = 100.0
#: A piezo actuator's free stroke over its voltage range, at most (m). A multilayer stack strains 0.1-0.15 %
#: of its length (a 100 mm stack: about 0.15 mm); flexure-amplified actuators reach about 1 mm. The seed's
#: stack: 16 um. A gain written 1000x too large gives metres of stroke per volt range.
PIEZO_MAX_STROKE_M = 2e-3


def _masses(where: str, raw: Mapping) -> dict[str, float]:
    out = {}
    for m in ("m1", "m2"):
        if m not in raw:
            raise ConfigError(f"{where}: {m}: missing (block mass in kg)")
        out[m] = _number(where, m, raw[m])
    ratio = max(out.values()) / min(out.values())
    if ratio > MASS_RATIO_MAX:
        raise ConfigError(f"{where}: m1 = {out['m1']:g} kg and m2 = {out['m2']:g} kg differ {ratio:.4g}x; the "
                          f"blocks of one machine differ by at most {MASS_RATIO_MAX:g}x (wrong units? both in kg)")
    return out


def _check_stroke(where: str, kind: str, flat: Mapping[str, float]) -> None:
    """A piezo's stroke over its voltage range within what a stack can do (a gain 1000x too large)."""
    if kind != "piezo":
        return
    stroke = flat["actuator.gain"] * (flat["actuator.v_max"] - flat["actuator.v_min"])
    if stroke > PIEZO_MAX_STROKE_M:
        raise ConfigError(f"{where}: actuator.gain = {flat['actuator.gain']:g} m/V gives a stroke of "
                          f"{stroke * 1e3:.3g} mm over v_min..v_max; a piezo actuator moves at most "
                          f"{PIEZO_MAX_STROKE_M * 1e3:g} mm (wrong units? gain in m/V)")


def _actuator(where: str, act: Any) -> tuple[str, dict[str, float]]:
    """The actuator kind and its `actuator.*` values (every key of the kind, v_min below v_max)."""
    if not isinstance(act, Mapping):
        raise ConfigError(f"{where}: actuator: missing or not a mapping")
    kind = act.get("kind", "piezo")
    if not isinstance(kind, str) or kind not in ACTUATOR_KINDS:
        raise ConfigError(f"{where}: actuator.kind: unknown kind {kind!r}; expected one of {ACTUATOR_KINDS}")
    allowed = ACTUATOR_KEYS[kind]
    flat: dict[str, float] = {}
    for key, value in act.items():
        if key == "kind":
            continue
        if key not in allowed:
            raise ConfigError(f"{where}: actuator.{key}: unknown key for kind {kind}; expected one of {allowed}")
        flat[f"actuator.{key}"] = _number(where, f"actuator.{key}", value)
    missing = [k for k in allowed if f"actuator.{k}" not in flat]
    if missing:
        raise ConfigError(f"{where}: actuator: missing {', '.join(missing)}")
    if flat["actuator.v_min"] >= flat["actuator.v_max"]:
        raise ConfigError(
            f"{where}: actuator.v_min = {flat['actuator.v_min']:g} must be below "
            f"actuator.v_max = {flat['actuator.v_max']:g}"
        )
    return kind, flat


def _geometry(where: str, btype: Any, raw: Any) -> tuple[Any, dict[str, float]]:
    """The bristle geometry of `bristles.geometry` and what it derives (one ConfigError if unusable)."""
    from worm_env.bristle import DERIVED_KEYS, GEOMETRY_KEYS, BristleGeometryError, derived_values, geometry_from_block

    if btype is None:
        raise ConfigError(f"{where}: bristles.type: needed with bristles.geometry (the section: {BRISTLE_TYPES})")
    _check_type(where, btype)
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: bristles.geometry: expected a mapping of geometry values")
    allowed = GEOMETRY_KEYS[btype]
    values = {}
    for key, value in raw.items():
        if key not in allowed:
            raise ConfigError(f"{where}: bristles.geometry.{key}: unknown key for type {btype}; expected one of "
                              f"{allowed}")
        values[key] = _number(where, f"bristles.geometry.{key}", value)
    missing = [k for k in allowed if k not in values]
    if missing:
        raise ConfigError(f"{where}: bristles.geometry: missing {', '.join(missing)}")
    try:
        g = geometry_from_block(btype, values)
        derived = derived_values(g)
    except BristleGeometryError as e:
        raise ConfigError(f"{where}: bristles.geometry: {e}") from None
    for key in DERIVED_KEYS:  # what the geometry gives must pass the checks a written value passes
        lo, hi, unit = _RANGES[_range_key(key)]
        if not (math.isfinite(derived[key]) and lo <= derived[key] <= hi):
            raise ConfigError(f"{where}: bristles.geometry gives {key} = {derived[key]:g}, outside the "
                              f"plausible range [{lo:g}, {hi:g}] {unit}")
    return g, derived


def _all_bristles(where: str, raw: Mapping) -> tuple[str | None, dict[str, float], Any, dict[str, float]]:
    """The bristle type, the `bristles.*`, `front.*`, `rear.*` values (kinetic <= static), the geometry
    and what it derives. Levels come from, in rising precedence: the preset of `type` (no geometry) or the
    geometry, then the file's own values."""
    bristles = raw.get("bristles")
    if not isinstance(bristles, Mapping):
        raise ConfigError(f"{where}: bristles: missing or not a mapping")
    btype = bristles.get("type")
    geometry, derived = None, {}
    if GEOMETRY_BLOCK in bristles:
        geometry, derived = _geometry(where, btype, bristles[GEOMETRY_BLOCK])
        flat = {k: v for k, v in derived.items() if k.startswith("bristles.")}
    else:
        flat = _preset_bristles(where, btype) if btype is not None else {}
    flat.update(_validate_bristles(where, "bristles", bristles, need_all=False))
    missing = [k for k in BRISTLE_KEYS if f"bristles.{k}" not in flat]
    if missing:
        raise ConfigError(f"{where}: bristles: missing {', '.join(missing)}")
    for block in ("front", "rear"):
        if block in raw:
            flat.update(_validate_bristles(where, block, raw[block], need_all=False))
    for block in ("bristles", "front", "rear"):
        for direction in ("fwd", "bwd"):
            s_key, k_key = f"{block}.static_{direction}", f"{block}.kinetic_{direction}"
            s = flat.get(s_key, flat[f"bristles.static_{direction}"])
            k = flat.get(k_key, flat[f"bristles.kinetic_{direction}"])
            if k > s:
                raise ConfigError(f"{where}: {k_key} = {k:g} must not exceed {s_key} = {s:g}")
    return btype, flat, geometry, derived


def _term(where: str, term: Any, tparams: Any, derived: Mapping[str, float]) -> dict[str, float]:
    if not isinstance(term, str) or term not in TERMS or term == "viscous_friction":
        names = [t for t in TERMS if t != "viscous_friction"]
        hint = " (set bristles.viscous instead)" if term == "viscous_friction" else ""
        raise ConfigError(f"{where}: terms.{term}: unknown term{hint}; expected one of {names}")
    if not isinstance(tparams, Mapping):
        raise ConfigError(f"{where}: terms.{term}: expected a mapping of its parameters")
    allowed = TERMS[term]
    flat: dict[str, float] = {}
    for key, value in tparams.items():
        name = f"terms.{term}.{key}"
        if name not in allowed:
            raise ConfigError(f"{where}: {name}: unknown key; expected one of {allowed}")
        flat[name] = _number(where, name, value)
    for k in allowed:  # a bristle geometry gives the pre-sliding stiffness where the file does not
        if k not in flat and k in derived:
            flat[k] = derived[k]
    missing = [k for k in allowed if k not in flat and k not in OPTIONAL_TERM_KEYS]
    if missing:
        raise ConfigError(f"{where}: terms.{term}: missing {', '.join(missing)}")
    return flat


def _terms(where: str, raw: Mapping, derived: Mapping[str, float]) -> dict[str, float]:
    terms = raw.get("terms") or {}
    if not isinstance(terms, Mapping):
        raise ConfigError(f"{where}: terms: expected a mapping of term name to its parameters")
    flat: dict[str, float] = {}
    for term, tparams in terms.items():
        flat.update(_term(where, term, tparams, derived))
    return flat


def _text(where: str, raw: Mapping, key: str, default: str) -> str:
    value = raw.get(key, default)
    if not isinstance(value, str | int | float) or isinstance(value, bool):
        raise ConfigError(f"{where}: {key}: expected a string, got {type(value).__name__}")
    return str(value)


def from_dict(raw: Any, source: str = "<dict>") -> MachineConfig:
    """Validate a machine mapping (as read from YAML) and flatten it."""
    where = source
    _check_top(where, raw)
    flat = _masses(where, raw)
    kind, actuator = _actuator(where, raw.get("actuator"))
    _check_stroke(where, kind, actuator)
    btype, bristles, geometry, derived = _all_bristles(where, raw)
    flat.update(actuator)
    flat.update(bristles)
    flat.update(_terms(where, raw, derived))
    name = _text(where, raw, "name", Path(source).stem if source != "<dict>" else "machine")
    return MachineConfig(flat, kind, name, btype, source, _text(where, raw, "notes", ""), geometry, derived)


def load_machine(spec: str | Path | None = None) -> MachineConfig:
    """Load a preset name (`seed`, `round`, `rectangular`, `double_round`, ...) or a YAML file path."""
    spec = DEFAULT_MACHINE if spec is None else spec
    presets = shipped_names("machine")
    if not isinstance(spec, str | Path):
        raise ConfigError(f"machine: expected a preset name {presets} or a machine YAML path, got {spec!r}")
    if str(spec).strip() == "":
        raise ConfigError(f"--machine: empty name; expected a preset {presets} or a machine YAML file")
    path = Path(spec)
    if not path.suffix and exists(MACHINE_DIR / f"{spec}.yaml"):
        path = MACHINE_DIR / f"{spec}.yaml"
    if not exists(path):
        raise ConfigError(f"{spec}: no such machine file or preset; presets are {presets}")
    return from_dict(load_yaml(path, "machine YAML", ConfigError), source=str(path))


def to_dict(cfg: MachineConfig) -> dict[str, Any]:
    """Nested mapping in the canonical layout (what `save_machine` writes and `from_dict` reads)."""
    out: dict[str, Any] = {"name": cfg.name}
    if cfg.notes:
        out["notes"] = cfg.notes
    for key, value in cfg.flat.items():
        parts = key.split(".")
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        leaf = parts[-1]
        node[leaf] = int(value) if leaf == "count" else float(value)
    out["actuator"] = {"kind": cfg.kind, **out["actuator"]}
    if cfg.geometry is not None:  # every level is written too, so the file reloads to the same values
        from worm_env.bristle import geometry_block

        out["bristles"] = {"type": cfg.geometry.section, **out["bristles"],
                           GEOMETRY_BLOCK: geometry_block(cfg.geometry)}
    return out


def save_machine(cfg: MachineConfig, path: str | Path, header: str = "") -> None:
    """Write a machine YAML that `load_machine` reads back (exponents keep their sign)."""
    text = yaml.safe_dump(to_dict(cfg), sort_keys=False)
    prefix = "".join(f"# {line}\n" for line in header.splitlines())
    atomic_write_text(path, prefix + text)
