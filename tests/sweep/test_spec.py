"""SPEC validation: every bad SPEC is one SpecError line (exit 2 from the command, before Ray starts)."""

from __future__ import annotations

import copy

import pytest

from tests.sweep.conftest import SMALL
from worm_pipe.sweep.cli import main
from worm_pipe.sweep.spec import SpecError, from_mapping, load_spec, tune_space


def _with(**changes) -> dict:
    spec = copy.deepcopy(SMALL)
    for key, value in changes.items():
        if value is None:
            spec.pop(key, None)
        else:
            spec[key] = value
    return spec


BAD = [
    ("unknown parameter", _with(grid={"bristles.cont": [2, 3]}), "bristles.cont: unknown parameter; did you mean"),
    ("empty space", _with(grid=None, space={}), "space: expected a non-empty mapping"),
    ("empty grid", _with(grid={}), "grid: expected a non-empty mapping"),
    ("empty grid list", _with(grid={"m1": []}), "grid.m1: expected a non-empty list"),
    ("nothing to sweep", _with(grid=None), "needs a grid and/or a space"),
    ("wrong type", _with(grid={"m1": ["heavy"]}), "grid.m1: expected a number, got the string 'heavy'"),
    ("bool is no number", _with(grid={"m1": [True]}), "grid.m1: expected a finite number"),
    ("unknown top key", _with(gird={"m1": [0.1]}), "gird: unknown key"),
    ("unknown distribution", _with(grid=None, space={"m1": {"gauss": [0, 1]}}), "space.m1: expected one of"),
    ("reversed bounds", _with(grid=None, space={"m1": {"uniform": [0.006, 0.004]}}), "needs low < high"),
    ("loguniform at 0", _with(grid=None, space={"m1": {"loguniform": [0, 1]}}), "loguniform needs 0 < low"),
    ("unknown method", _with(drive={"method": "dqn"}), "drive.method: unknown method 'dqn'"),
    ("unknown drive option", _with(drive={"method": "best_sine", "budget": 3}), "drive.budget: unknown option"),
    ("unknown metric", _with(objective={"metric": "speed", "mode": "max"}), "objective.metric: unknown metric"),
    ("bad mode", _with(objective={"metric": "speed_m_s", "mode": "up"}), "objective.mode: expected max or min"),
    ("bad env option", _with(env={"n_knot": 16}), "env: WormPipe-v0: unknown option(s) ['n_knot']"),
    ("unknown env name", _with(grid={"env.frequency": [400.0]}), "grid.env.frequency: unknown parameter"),
    ("frequency action outside the band", _with(env={"freq_action": True, "freq_bounds": [250.0, 1500.0]}),
     "env: freq_bounds [250, 1500] Hz leave machine round's trusted band"),
    ("a command filter above the control rate's Nyquist", _with(env={"action_mode": "voltage", "band_limit": 5e4}),
     "env: band_limit 50000 Hz: the command filter's corner is at or above the control rate's Nyquist"),
    ("repeated seed", _with(seeds=[1, 1]), "seeds: repeated seed"),
    ("negative seed", _with(seeds=[-1]), "seeds: expected a whole number >= 0"),
    ("seed too large", _with(seeds=[2**32]), "seeds: 4294967296 is above 2**32 - 1"),
    ("negative frequency", _with(drive={"method": "best_sine", "freqs": [300.0, -5]}),
     "drive.freqs: expected a number > 0, got -5"),
    ("zero step size", _with(drive={"method": "trajopt", "sigma0": 0}), "drive.sigma0: expected a number > 0"),
    ("optuna on a grid", _with(search="optuna"), "search: optuna searches a `space` only"),
    ("ASHA without training", _with(early_stopping={"grace_period": 1}), "early_stopping: ASHA stops training"),
    ("no such machine", _with(machine="hexagonal"), "machine: hexagonal: no such machine file or preset"),
    ("power needs a piezo", _with(machine="linear_motor", objective={"metric": "speed_per_watt"}),
     "speed_per_watt needs a piezo actuator"),
    ("zero cpus", _with(resources={"cpu": 0}), "resources: need cpu > 0"),
    ("same name twice", _with(space={"m1": {"uniform": [0.004, 0.006]}}, num_samples=2), "m1: in both grid and space"),
    ("grid point the machine refuses", _with(grid={"m1": [0.005, -0.004]}),
     "grid point m1=-0.004: "),
    ("grid point the machine refuses, the reason", _with(grid={"m1": [-0.004]}),
     "m1 = -0.004 is outside the plausible range"),
    ("grid points as combinations", _with(grid={"bristles.static_fwd": [1e-4], "bristles.count": [2, 3]}),
     "grid point bristles.static_fwd=0.0001, bristles.count=2: "),
]


def test_grid_points_are_checked_as_combinations():
    """A lower static level alone is refused (kinetic above static), beside a lower kinetic one it is valid."""
    spec = from_mapping(_with(grid={"bristles.static_fwd": [1e-4, 6e-3], "bristles.kinetic_fwd": [5e-5]}))
    assert spec.grid["bristles.static_fwd"] == [1e-4, 6e-3]


def test_a_machine_space_leaves_the_grid_points_to_the_trials():
    """With machine values drawn beside a grid point, the point may be valid for some draws only."""
    spec = from_mapping(_with(grid={"m1": [-0.001, 0.005]}, space={"m2": {"choice": [0.005]}}))
    assert spec.grid["m1"] == [-0.001, 0.005]


@pytest.mark.parametrize("case,spec,message", BAD, ids=[b[0] for b in BAD])
def test_bad_spec_is_one_clear_error(case, spec, message):
    with pytest.raises(SpecError) as err:
        from_mapping(spec, source="s.yaml")
    assert message in str(err.value)
    assert str(err.value).startswith("s.yaml: ")


@pytest.mark.parametrize("case,spec,message", BAD[:3], ids=[b[0] for b in BAD[:3]])
def test_command_exits_2_with_one_line(case, spec, message, write_spec, tmp_path, capsys):
    code = main([str(write_spec(spec)), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("worm-sweep: error: ") and message in err
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(SpecError, match="no such file"):
        load_spec(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("grid: [1, 2\n", encoding="utf-8")
    with pytest.raises(SpecError, match="not valid YAML"):
        load_spec(bad)
    dup = tmp_path / "dup.yaml"
    dup.write_text("machine: round\nmachine: rectangular\n", encoding="utf-8")
    with pytest.raises(SpecError, match="duplicate key 'machine'"):
        load_spec(dup)


def test_example_spec_resolves_with_defaults():
    spec = load_spec("configs/sweep/bristles_2x2.yaml")
    res = spec.resolved()
    assert spec.swept == ["bristles.count", "m1"] and spec.trials_total == 4
    assert res["env"]["n_knots"] == 16 and res["resources"] == {"cpu": 1, "gpu": 0}
    assert res["machine_config"]["m1"] == 0.005 and res["early_stopping"] is None


def test_space_names_env_and_drive_options():
    spec = from_mapping(_with(grid={"env.regress_weight": [0.5, 1.0]}, space={"m1": {"loguniform": [0.004, 0.006]},
                                                                            "bristles.count": {"randint": [2, 4]}},
                              num_samples=3), source="s.yaml")
    assert spec.trials_total == 2 * 3
    space = tune_space(spec)
    assert set(space) == {"env.regress_weight", "m1", "bristles.count", "seed"}
    assert space["bristles.count"].upper == 5  # the SPEC's randint bound is inclusive, Tune's exclusive


def test_sb3_hyperparameter_names_are_checked():
    base = _with(drive={"method": "sac", "timesteps": 400})
    ok = from_mapping({**base, "grid": {"drive.hyperparams.learning_rate": [1e-3, 3e-4]}}, source="s.yaml")
    assert ok.early_stopping == {"grace_period": 2, "reduction_factor": 2}
    with pytest.raises(SpecError, match="unknown sac hyperparameter"):
        from_mapping({**base, "grid": {"drive.hyperparams.learning_rat": [1e-3]}}, source="s.yaml")


def test_readme_spec_example_is_valid():
    """The SPEC listed in the README's sweep section validates (every key it shows exists)."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    section = text.split("## Sweeps on Ray", 1)[1]
    block = re.search(r"```yaml\n(.*?)```", section, re.S).group(1)
    import yaml

    spec = from_mapping(yaml.safe_load(block), source="README")
    assert spec.swept == ["bristles.count", "m1", "actuator.gain"] and spec.trials_total == 4 * 8 * 2


def test_a_shipped_spec_is_found_by_its_name_from_any_folder(tmp_path, monkeypatch):
    """`worm-sweep bristles_2x2` works outside the repository: the SPECs ship as package data."""
    from worm_env.resources import config_dir

    monkeypatch.chdir(tmp_path)
    by_name = load_spec("bristles_2x2")
    assert by_name.grid == load_spec(config_dir("sweep") / "bristles_2x2.yaml").grid
    with pytest.raises(SpecError, match=r"bristles_3x3: no such file or shipped SPEC; .*'bristles_2x2'"):
        load_spec("bristles_3x3")
    (tmp_path / "bristles_2x2").mkdir()  # an --out folder of that name hides nothing
    assert load_spec("bristles_2x2.yaml").grid == by_name.grid and load_spec("bristles_2x2").grid == by_name.grid
    (tmp_path / "bristles_2x2.yaml").write_text("machine: round\ngrid: {m1: [0.004]}\ndrive: {method: best_sine}\n")
    assert load_spec("bristles_2x2").grid == by_name.grid  # a bare name is the shipped SPEC, as --machine seed
    assert load_spec("bristles_2x2.yaml").grid == load_spec("./bristles_2x2.yaml").grid == {"m1": [0.004]}
