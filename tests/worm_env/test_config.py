"""Machine config loading: presets, round trip, and one clear error per kind of bad input."""

import pytest
import yaml

from worm_env.config import ConfigError, from_dict, load_machine, save_machine, to_dict


def _raw(name="seed"):
    from worm_env.config import MACHINE_DIR

    return yaml.safe_load((MACHINE_DIR / f"{name}.yaml").read_text())


GEOMETRY_PRESETS = ("round", "rectangular", "double_round")


def test_presets_load_with_canonical_names():
    for name in ("seed", "seed_rectangular", "linear_motor"):  # rigid: no term on
        cfg = load_machine(name)
        assert cfg.flat["bristles.count"] == 3
        assert cfg.terms == frozenset() and cfg.geometry is None
    for name in GEOMETRY_PRESETS:  # derived from a geometry: the pre-sliding stiffness is on
        cfg = load_machine(name)
        assert cfg.flat["bristles.count"] == 3
        assert cfg.terms == frozenset({"bristle_compliance"})
    cfg = load_machine("seed")
    assert cfg.flat["actuator.stiffness"] == 5.0e7
    assert cfg.kind == "piezo"


def test_presets_say_they_are_estimates():
    from worm_env.config import MACHINE_DIR

    for name in (*GEOMETRY_PRESETS, "seed", "seed_rectangular", "linear_motor"):
        assert "ESTIMATES" in (MACHINE_DIR / f"{name}.yaml").read_text()


@pytest.mark.parametrize("name", GEOMETRY_PRESETS)
def test_geometry_presets_hold_what_their_geometry_derives(name):
    """Every level and the pre-sliding stiffness of the preset is its geometry's (to the 6 digits written)."""
    from worm_env.bristle import DERIVED_KEYS, GEOMETRY_ESTIMATES, derived_values

    cfg = load_machine(name)
    assert cfg.geometry == GEOMETRY_ESTIMATES[name] and cfg.bristle_type == name
    expected = derived_values(GEOMETRY_ESTIMATES[name])  # solved afresh here, not read from the file
    for key in DERIVED_KEYS:
        assert cfg.flat[key] == pytest.approx(expected[key], rel=1e-5), key
    assert cfg.geometry_differences(rtol=1e-5) == {}


def test_the_preset_generator_has_nothing_to_change():
    import subprocess
    import sys

    from tests.conftest import REPO

    run = subprocess.run([sys.executable, str(REPO / "tools" / "machine_presets.py"), "--check"],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr


def _geometry_raw(levels: bool = False, compliance: bool | None = None) -> dict:
    """The seed machine's masses and stack with the round geometry estimate and no levels."""
    raw = _raw("round")
    if not levels:
        for key in ("static_fwd", "kinetic_fwd", "static_bwd", "kinetic_bwd"):
            del raw["bristles"][key]
    raw.pop("terms")
    if compliance is not None:
        raw["terms"] = {"bristle_compliance": {} if compliance else {"stiffness": 1.0e+4}}
    return raw


def test_a_geometry_without_levels_derives_them():
    from worm_env.bristle import GEOMETRY_ESTIMATES, derived_values

    d = derived_values(GEOMETRY_ESTIMATES["round"])
    rigid = from_dict(_geometry_raw())
    assert rigid.terms == frozenset()  # a term is on only where the file names it
    assert rigid.flat["bristles.static_bwd"] == d["bristles.static_bwd"]
    compliant = from_dict(_geometry_raw(compliance=True))  # the term without its stiffness: the geometry's
    assert compliant.flat["terms.bristle_compliance.stiffness"] == d["terms.bristle_compliance.stiffness"]
    assert d["normal_force_bwd"] > d["normal_force_fwd"] > 0  # the bristle wedges when pushed backward


def test_explicit_values_win_over_the_geometry_and_the_difference_is_reported():
    raw = _geometry_raw(compliance=False)
    raw["bristles"]["static_fwd"] = 0.009
    cfg = from_dict(raw)
    assert cfg.flat["bristles.static_fwd"] == 0.009
    assert cfg.flat["terms.bristle_compliance.stiffness"] == 1.0e4
    diff = cfg.geometry_differences()
    assert set(diff) == {"bristles.static_fwd", "terms.bristle_compliance.stiffness"}
    assert diff["bristles.static_fwd"] == (0.009, pytest.approx(cfg.derived["bristles.static_fwd"]))
    assert cfg.flat["bristles.kinetic_fwd"] == cfg.derived["bristles.kinetic_fwd"]  # the rest from the geometry


def test_a_geometry_config_round_trips_and_keeps_its_geometry(tmp_path):
    cfg = load_machine("rectangular").with_values({"bristles.static_bwd": 0.05})
    save_machine(cfg, tmp_path / "g.yaml")
    back = load_machine(tmp_path / "g.yaml")
    assert back.flat == cfg.flat and back.geometry == cfg.geometry
    assert from_dict(to_dict(cfg.without_terms())).terms == frozenset()  # the base model stays rigid


def _edit_geometry(raw, key, value):
    if value is None:
        del raw["bristles"]["geometry"][key]
    else:
        raw["bristles"]["geometry"][key] = value


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda r: r["bristles"].pop("type"), "bristles.type: needed with bristles.geometry"),
        (lambda r: _edit_geometry(r, "width", 1e-3), "bristles.geometry.width: unknown key for type round"),
        (lambda r: _edit_geometry(r, "preload", None), "bristles.geometry: missing preload"),
        (lambda r: _edit_geometry(r, "mount_angle_deg", 95.0), "bristles.geometry.mount_angle_deg = 95"),
        (lambda r: _edit_geometry(r, "mount_angle_deg", 90.0), "mount_angle_deg must be in"),
        (lambda r: _edit_geometry(r, "wire_diameter", 0.2), "wire_diameter = 0.2 is outside"),
        (lambda r: _edit_geometry(r, "preload", 0.05), "bristles.geometry: preload 0.05 m is not below"),
        (lambda r: _edit_geometry(r, "mu_kinetic", 0.5), "mu_kinetic <= mu_static"),
        (lambda r: _edit_geometry(r, "mu_static", "steel"), "mu_static: expected a number"),
        (lambda r: r["bristles"].update(geometry=[1, 2]), "bristles.geometry: expected a mapping"),
        (lambda r: _edit_geometry(r, "mount_angle_deg", 80.0), "no contact solution for sliding backward"),  # locks
        (lambda r: _edit_geometry(r, "mu_static", 0.0) or _edit_geometry(r, "mu_kinetic", 0.0),
         "bristles.geometry gives bristles.static_fwd = 0, outside the plausible range"),
    ],
)
def test_bad_geometry_is_one_config_error_naming_the_key(edit, message):
    raw = _geometry_raw()
    edit(raw)
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        from_dict(raw, source="g.yaml")


def test_round_trip_through_yaml(tmp_path, seed_cfg):
    cfg = seed_cfg.with_values({"terms.incline.angle_deg": 3.0, "bristles.viscous": 0.01})
    save_machine(cfg, tmp_path / "m.yaml", header="written by a test")
    back = load_machine(tmp_path / "m.yaml")
    assert back.flat == cfg.flat
    assert back.terms == {"incline", "viscous_friction"}


def test_bristle_type_preset_fills_missing_values():
    raw = _raw()
    raw["bristles"] = {"type": "rectangular", "count": 5}
    cfg = from_dict(raw)
    assert cfg.flat["bristles.count"] == 5
    assert cfg.flat["bristles.static_fwd"] == load_machine("rectangular").flat["bristles.static_fwd"]


def test_front_rear_overrides():
    raw = _raw()
    raw["rear"] = {"static_bwd": 0.05}
    p = from_dict(raw).to_params()
    assert float(p.fs_b[0]) == pytest.approx(3 * 0.040)
    assert float(p.fs_b[1]) == pytest.approx(3 * 0.05)


def test_exponent_without_sign_is_read_as_the_number():
    raw = yaml.safe_load(yaml.safe_dump(_raw()).replace("50000000.0", "5.0e7"))
    assert isinstance(raw["actuator"]["stiffness"], str)  # what PyYAML does with YAML 1.1
    assert from_dict(raw).flat["actuator.stiffness"] == 5.0e7


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda r: r.__setitem__("m1", -0.005), "m1 = -0.005 is outside the plausible range"),
        (lambda r: r["actuator"].__setitem__("v_min", 200.0), "actuator.v_min = 200 must be below actuator.v_max"),
        (lambda r: r["bristles"].__setitem__("statik_fwd", 0.004), "bristles.statik_fwd: unknown key"),
        # the valid keys it names include type and geometry (they were left out; a new-user pass)
        (lambda r: r["bristles"].__setitem__("typ", "round"), "'stribeck_velocity', 'type', 'geometry')"),
        (lambda r: r.__setitem__("mass", 1.0), "mass: unknown key"),
        (lambda r: r["actuator"].__setitem__("stiffness", 5.0e13), "actuator.stiffness = 5e+13 is outside"),
        (lambda r: r["actuator"].__setitem__("gain", 108.0), "actuator.gain = 108 is outside"),
        (lambda r: r["bristles"].__setitem__("kinetic_fwd", 0.01), "bristles.kinetic_fwd = 0.01 must not exceed"),
        (lambda r: r["actuator"].__setitem__("kind", "hydraulic"), "actuator.kind: unknown kind 'hydraulic'"),
        (lambda r: r["actuator"].pop("gain"), "actuator: missing gain"),
        (lambda r: r.__setitem__("terms", {"incline": {"angel_deg": 3}}), "terms.incline.angel_deg: unknown key"),
        (lambda r: r.__setitem__("terms", {"wind": {}}), "terms.wind: unknown term"),
        (lambda r: r["bristles"].__setitem__("count", 2.5), "bristles.count: expected a whole number"),
        (lambda r: r.__setitem__("m2", "heavy"), "m2: expected a number, got the string 'heavy'"),
        # unit mistakes each value's own range lets through (1000x): 5 g written as kg, a gain in um/V
        (lambda r: r.__setitem__("m1", 5.0), "m1 = 5 kg and m2 = 0.005 kg differ 1000x"),
        (lambda r: r["actuator"].__setitem__("gain", 1.08e-4),
         "actuator.gain = 0.000108 m/V gives a stroke of 16.2 mm"),
    ],
)
def test_bad_config_names_the_key(edit, message):
    raw = _raw()
    edit(raw)
    with pytest.raises(ConfigError) as err:
        from_dict(raw, source="bad.yaml")
    assert str(err.value).startswith("bad.yaml: ")
    assert message in str(err.value)


def test_the_unit_checks_leave_plausible_machines_alone():
    """A 100x mass ratio and a 2 mm stroke are the limits, not refused; every preset loads."""
    from worm_env.config import MASS_RATIO_MAX, PIEZO_MAX_STROKE_M

    raw = _raw()
    raw["m1"], raw["m2"] = 0.005 * MASS_RATIO_MAX, 0.005
    v_range = raw["actuator"]["v_max"] - raw["actuator"]["v_min"]
    raw["actuator"]["gain"] = PIEZO_MAX_STROKE_M / v_range
    assert from_dict(raw).flat["m1"] == 0.5
    for preset in ("seed", "round", "rectangular", "double_round", "seed_rectangular", "linear_motor"):
        load_machine(preset)


def test_missing_file_lists_presets(tmp_path):
    with pytest.raises(ConfigError, match="no such machine file or preset"):
        load_machine(tmp_path / "missing.yaml")


def test_to_dict_is_canonical_layout(seed_cfg):
    d = to_dict(seed_cfg)
    assert d["actuator"]["kind"] == "piezo"
    assert set(d["bristles"]) >= {"count", "static_fwd", "kinetic_fwd", "static_bwd", "kinetic_bwd"}


# ---------------------------------------------------------------- issue 10: YAML and property tests
from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from worm_env.errors import InputError  # noqa: E402
from worm_env.files import parse_yaml  # noqa: E402


def test_duplicate_keys_are_refused(tmp_path):
    text = yaml.safe_dump(_raw()) + "m1: 0.5\n"
    assert yaml.safe_load(text)["m1"] == 0.5  # what PyYAML alone does: the last value, silently
    (tmp_path / "m.yaml").write_text(text)
    with pytest.raises(ConfigError, match="duplicate key 'm1'"):
        load_machine(tmp_path / "m.yaml")
    with pytest.raises(InputError, match="duplicate key 'stiffness'"):
        parse_yaml("actuator:\n  stiffness: 1\n  stiffness: 2\n")


@pytest.mark.parametrize("spec", ["", "   ", "a\x00b", "x" * 5000])
def test_unusable_machine_names_are_config_errors(spec):
    with pytest.raises(ConfigError):
        load_machine(spec)


_scalar = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                    st.text(max_size=8), st.sampled_from(["5.0e7", "round", "piezo", "1e-3", "nan"]))
_keys = st.sampled_from(["m1", "m2", "actuator", "bristles", "front", "rear", "terms", "name", "notes", "kind",
                         "stiffness", "gain", "v_min", "v_max", "type", "count", "static_fwd", "incline",
                         "angle_deg", "bogus"])
_tree = st.recursive(_scalar, lambda kids: st.one_of(st.lists(kids, max_size=3),
                                                     st.dictionaries(_keys, kids, max_size=5)), max_leaves=20)


@given(raw=_tree)
def test_arbitrary_mappings_give_a_config_or_a_config_error(raw):
    try:
        cfg = from_dict(raw)
    except ConfigError:
        return
    assert all(isinstance(v, float) for v in cfg.flat.values())


@given(edits=st.dictionaries(st.sampled_from(["m1", "m2"]), _scalar, max_size=2),
       act=st.dictionaries(st.sampled_from(["stiffness", "gain", "v_min", "v_max", "damping", "kind", "bogus"]),
                           _scalar, max_size=3))
def test_perturbed_presets_give_a_config_or_a_config_error(edits, act):
    raw = _raw()
    raw.update(edits)
    raw["actuator"].update(act)
    try:
        cfg = from_dict(raw)
    except ConfigError:
        return
    assert cfg.flat["actuator.v_min"] < cfg.flat["actuator.v_max"]


@given(text=st.text(max_size=200))
def test_arbitrary_yaml_text_gives_a_config_or_an_input_error(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("y") / "m.yaml"
    path.write_text(text, encoding="utf-8")
    try:
        load_machine(path)
    except InputError:
        pass


_GEOMETRY_VALUES = st.fixed_dictionaries({
    "wire_diameter": st.floats(1e-7, 1e-1), "free_length": st.floats(1e-5, 2.0),
    "mount_angle_deg": st.floats(-10.0, 100.0), "preload": st.floats(1e-9, 1e-1),
    "youngs_modulus": st.floats(1e5, 1e14), "mu_static": st.floats(0.0, 1.5), "mu_kinetic": st.floats(0.0, 1.5),
})


@given(_GEOMETRY_VALUES)
def test_arbitrary_geometry_gives_a_config_or_a_config_error(values):
    """The contact solve is inside the loader: whatever the numbers, a config or one ConfigError."""
    raw = _geometry_raw()
    raw["bristles"]["geometry"] = values
    try:
        cfg = from_dict(raw, source="g.yaml")
    except ConfigError:
        return
    assert cfg.flat["bristles.kinetic_bwd"] <= cfg.flat["bristles.static_bwd"]
