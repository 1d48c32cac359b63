"""`python -m worm_pipe.benchmarks.best_known`: the store of the fastest drive known on each twin's true
machine, the oracle `design_twins` scores "vs true optimum" against.

The drives in the committed store were found by running it (README); no speed is asserted here.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from worm_pipe.benchmarks import best_known as bk
from worm_pipe.benchmarks import design_twins as dt


def _sine(cfg, freq: float) -> dict:
    from worm_env.waveforms import shape_table

    table = shape_table("sine", cfg.flat["actuator.v_min"], cfg.flat["actuator.v_max"])
    return {"method": "sine", "frequency_hz": freq, "table": [float(v) for v in table]}


@pytest.fixture(scope="module")
def twin(tmp_path_factory) -> Path:
    """A twin named as design_twins names it, with a true stage of two sines (no search needed)."""
    from worm_env.config import load_machine
    from worm_pipe.sysid.synth import synth_dataset

    data = tmp_path_factory.mktemp("twins") / "none__noisy__s2"
    synth_dataset("none", data, n_runs=1, n_samples=200, seed=2)
    true = load_machine(data / "true_machine.yaml")
    refs = {"band": [50.0, 700.0], "sine": _sine(true, 500.0), "optimum": _sine(true, 150.0)}
    Path(f"{data}_true.json").write_text(json.dumps(refs))
    return data


def test_the_key_follows_every_value_of_the_machine_and_nothing_else():
    from worm_env.config import load_machine

    flat = dict(load_machine("seed").flat)
    key = bk.machine_key(flat)
    assert bk.machine_key(dict(reversed(list(flat.items())))) == key  # the order of the names is not a value
    for name in ("actuator.damping", "bristles.static_fwd", "m1"):
        moved = {**flat, name: float(np.nextafter(flat[name], np.inf))}  # one ulp
        assert bk.machine_key(moved) != key, name


def test_the_reference_is_the_faster_of_the_search_and_the_store():
    assert bk.reference_optimum(0.018, 0.021) == (0.021, "stored")
    assert bk.reference_optimum(0.022, 0.021) == (0.022, "search")
    assert bk.reference_optimum(-0.002, -0.001) == (-0.001, "stored")  # backward speeds compare as numbers
    assert bk.reference_optimum(0.01, None) == (0.01, "search") and bk.reference_optimum(None, None) == (None, None)


def test_a_twin_keeps_the_fastest_drive_known_and_never_a_slower_one(twin, tmp_path):
    from worm_env.config import load_machine
    from worm_pipe.agents.baselines import evaluate_table

    true = load_machine(twin / "true_machine.yaml")
    speeds = {f: evaluate_table(true, np.asarray(_sine(true, f)["table"]), f)["reward_speed_m_s"]
              for f in (500.0, 150.0)}
    store: dict = {}
    row = bk.improve("none", twin, store, evals=0, seed=0, knots=(16,), progress=lambda m: None)
    fast = max(speeds, key=speeds.get)
    entry = store[bk.machine_key(true.flat)]
    assert entry["frequency_hz"] == fast and entry["reward_speed_m_s"] == pytest.approx(speeds[fast], rel=1e-12)
    assert row["stored_before_m_s"] is None and row["best_m_s"] == entry["reward_speed_m_s"]
    # a stored drive claimed faster than anything the folder knows is kept, not replaced by a slower one
    store[bk.machine_key(true.flat)] = {**entry, "reward_speed_m_s": 2 * entry["reward_speed_m_s"], "found_by": "x"}
    bk.improve("none", twin, store, evals=0, seed=0, knots=(16,), progress=lambda m: None)
    assert store[bk.machine_key(true.flat)]["found_by"] == "x"
    # and another machine finds no entry
    assert bk.stored_drive(store, {**true.flat, "m1": 2 * true.flat["m1"]}) is None


def test_the_search_scores_its_drive_as_the_evaluator_does_inside_the_band(twin):
    from worm_env.config import load_machine
    from worm_env.trusted import trusted_band_hz
    from worm_pipe.agents.baselines import evaluate_table

    true = load_machine(twin / "true_machine.yaml")
    start = bk.Known("sine", _sine(true, 300.0)["table"], 300.0)
    (found,) = bk.search(true, start, evals=64, seed=0, knots=(8,))
    lo, hi = trusted_band_hz(true)
    assert lo <= found.frequency_hz <= hi and len(found.table) == len(start.table)
    again = evaluate_table(true, np.asarray(found.table), found.frequency_hz)["reward_speed_m_s"]
    assert found.reward_speed_m_s == pytest.approx(again, rel=1e-9) and "8 knots x 64" in found.source


def test_only_twins_with_a_config_of_their_truth_and_no_later_rounds_are_searched(tmp_path):
    for name in ("none__noisy__s0", "none__noisy__s0_r2", "hysteresis_prandtl_ishlinskii__noisy__s0", "notacell"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "true_machine.yaml").write_text("x")
    assert bk.twin_folders(tmp_path) == [("none", tmp_path / "none__noisy__s0")]


def test_a_folder_without_twins_is_one_line_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        bk.main(["--twins", str(tmp_path), "--store", str(tmp_path / "store.json")])
    assert e.value.code == 2 and "holds no twin" in capsys.readouterr().err
    assert not (tmp_path / "store.json").exists()


def test_design_twins_scores_the_stored_drive_on_the_true_machine_now(twin, tmp_path, monkeypatch):
    """The store's speed is a claim; design_twins re-scores the drive on the twin's true machine, and a
    twin whose truth is not in the store has no stored reference."""
    from worm_env.config import load_machine

    true = load_machine(twin / "true_machine.yaml")
    drive = _sine(true, 150.0)
    store = {bk.machine_key(true.flat): {**drive, "reward_speed_m_s": 1.0, "found_by": "a test", "found": "today"}}
    monkeypatch.setattr(bk, "STORE", tmp_path / "store.json")
    assert dt._stored_on_true(twin) is None
    bk.save_store(store)
    got = dt._stored_on_true(twin)
    assert got["found_by"] == "a test" and got["evaluator"] < 1.0  # the claim is not taken on trust
    row = {"optimum_reference": {"m_s": got["evaluator"], "from": "stored"}}
    assert "(stored" in dt._stored_mark(row) and dt._stored_mark({"optimum_reference": {"from": "search"}}) == ""


@pytest.mark.parametrize("cell", ["bristle_compliance", "viscous_friction"])
def test_the_committed_store_still_fits_the_twins_synth_makes(cell):
    """The committed oracle is keyed by the true machine: a change to synth's truth (its draws, its
    defaults) would orphan it silently. The seed-0 twin's drive is there, inside the true band in
    every harmonic, and scores what the store says on that machine."""
    from worm_env.trusted import trusted_band_hz
    from worm_env.waveforms import out_of_band_fraction
    from worm_pipe.agents.baselines import evaluate_table
    from worm_pipe.sysid.synth import true_machine

    true = true_machine(cell, seed=0)
    entry = bk.stored_drive(bk.load_store(), true.flat)
    assert entry is not None and entry["cell"] == cell
    table = np.asarray(entry["table"])
    assert out_of_band_fraction(table, entry["frequency_hz"], trusted_band_hz(true)[1]) < 1e-12
    speed = evaluate_table(true, table, entry["frequency_hz"])["reward_speed_m_s"]
    assert speed == pytest.approx(entry["reward_speed_m_s"], rel=1e-6)


def test_rescore_replaces_a_stored_speed_by_the_evaluators_and_refuses_another_machine(tmp_path, capsys):
    """After a change to the model the stored speeds are the old model's: --rescore scores each drive again
    on its true machine (rebuilt from the entry's cell and seed) and keeps the drive; an entry whose key is
    not that machine's is refused (exit 2), the store left as it was."""
    from worm_env.config import load_machine
    from worm_pipe.agents.baselines import evaluate_table
    from worm_pipe.sysid.synth import true_machine

    true = true_machine("none", seed=2)
    drive = _sine(true, 500.0)
    entry = {"cell": "none", "twin": "none__noisy__s2", **drive, "reward_speed_m_s": 1.0, "found_by": "a test",
             "found": "today"}
    path = tmp_path / "store.json"
    bk.save_store({bk.machine_key(true.flat): entry}, path)
    assert bk.main(["--rescore", "--store", str(path)]) == 0
    got = bk.load_store(path)[bk.machine_key(true.flat)]
    want = evaluate_table(true, np.asarray(drive["table"]), 500.0)["reward_speed_m_s"]
    assert got["reward_speed_m_s"] == pytest.approx(want, rel=1e-12) and want < 0.1
    assert got["table"] == drive["table"] and got["found_by"] == "a test" and "rescored" in got
    capsys.readouterr()

    other = bk.machine_key(load_machine("seed").flat)  # a key that is not this cell's and seed's truth
    bk.save_store({other: entry}, path)
    before = path.read_text()
    assert bk.main(["--rescore", "--store", str(path)]) == 2
    assert "cannot be scored again" in capsys.readouterr().err and path.read_text() == before
