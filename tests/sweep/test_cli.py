"""worm-sweep end to end on local Ray: a 2x2 design sweep, its outputs, a failed trial, DIR rules."""

from __future__ import annotations

import copy
import math

import numpy as np
import pandas as pd
import pytest
import yaml

from tests.sweep.conftest import SMALL
from worm_pipe.sweep.cli import main


@pytest.fixture(scope="module")
def sweep_2x2(tmp_path_factory):
    """The 2x2 sweep, run once for the module (about 1 min on 2 shared cores)."""
    import ray

    root = tmp_path_factory.mktemp("sweep")
    spec = root / "spec.yaml"
    spec.write_text(yaml.safe_dump(SMALL), encoding="utf-8")
    try:
        code = main([str(spec), "--out", str(root / "out"), "--no-progress"])
    finally:
        if ray.is_initialized():
            ray.shutdown()
    assert code == 0
    return spec, root / "out"


def test_2x2_table_has_4_finite_rows_matching_a_direct_call(sweep_2x2):
    from worm_env.config import load_machine
    from worm_pipe.agents.baselines import best_tuned

    _, out = sweep_2x2
    table = pd.read_csv(out / "results.csv")
    assert len(table) == 4 and set(table["status"]) == {"ok"}
    for col in ("reward_speed_m_s", "speed_m_s", "frequency_hz", "power_w", "speed_per_watt", "seconds"):
        assert np.isfinite(table[col]).all(), col
    assert sorted(zip(table["bristles.count"], table["m1"], strict=True)) == [
        (2, 0.004), (2, 0.006), (4, 0.004), (4, 0.006)]
    row = table[(table["bristles.count"] == 4) & (table["m1"] == 0.006)].iloc[0]
    direct = best_tuned(load_machine("round").with_values({"bristles.count": 4, "m1": 0.006}), "sine",
                        grid=(1000.0, 3000.0))
    for key in ("reward_speed_m_s", "speed_m_s", "frequency_hz", "advance_per_cycle_m"):
        assert row[key] == pytest.approx(direct[key], rel=1e-9)
    parquet = pd.read_parquet(out / "results.parquet")
    assert list(parquet.columns) == list(table.columns) and len(parquet) == 4


def test_best_machine_drive_and_plots(sweep_2x2):
    from worm_env.config import load_machine
    from worm_env.waveforms import load_waveform_csv

    _, out = sweep_2x2
    table = pd.read_csv(out / "results.csv")
    best = table.loc[table["reward_speed_m_s"].idxmax()]
    cfg = load_machine(out / "best_machine.yaml")
    assert cfg.flat["m1"] == best["m1"] and cfg.flat["bristles.count"] == best["bristles.count"]
    volts, period = load_waveform_csv(out / "best_drive.csv")
    assert len(volts) >= 256 and period == pytest.approx(1.0 / best["frequency_hz"], rel=1e-6)
    assert volts.min() == pytest.approx(0.0, abs=1e-6) and volts.max() == pytest.approx(150.0, abs=0.1)
    summary = yaml.safe_load((out / "summary.json").read_text())
    assert summary["best"]["trial_id"] == best["trial_id"] and summary["ok"] == 4
    assert (out / "heatmap.png").stat().st_size > 0 and (out / "pareto.png").stat().st_size > 0
    assert yaml.safe_load((out / "sweep_spec.yaml").read_text())["drive"] == SMALL["drive"]
    _drive_file_scores_as_its_row(out, best)


def _drive_file_scores_as_its_row(out, best) -> None:
    """The exported best machine + drive, scored directly by the evaluator, give the row's numbers."""
    from worm_env.config import load_machine
    from worm_env.waveforms import load_waveform_csv
    from worm_pipe.agents.baselines import evaluate_table

    volts, period = load_waveform_csv(out / "best_drive.csv")
    direct = evaluate_table(load_machine(out / "best_machine.yaml"), volts, 1.0 / period)
    assert direct["reward_speed_m_s"] == pytest.approx(best["reward_speed_m_s"], rel=1e-4)


def test_refuses_a_dir_with_a_sweep_without_resume(sweep_2x2, capsys):
    spec, out = sweep_2x2
    assert main([str(spec), "--out", str(out)]) == 2
    assert "it holds a sweep; --resume continues" in capsys.readouterr().err


def test_a_folder_without_a_sweep_is_refused_without_a_resume_hint(tmp_path, write_spec, capsys):
    out = tmp_path / "data"
    out.mkdir()
    (out / "run01.csv").write_text("t,voltage\n")
    assert main([str(write_spec(SMALL)), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds no sweep" in err and "--resume" not in err and (out / "run01.csv").exists()


def test_an_out_folder_under_a_file_is_one_line_before_ray(tmp_path, write_spec, capsys):
    (tmp_path / "afile").write_text("x")
    assert main([str(write_spec(SMALL)), "--out", str(tmp_path / "afile" / "sw")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "is a file, so" in err and "Traceback" not in err
    assert (tmp_path / "afile").read_text() == "x"


@pytest.mark.parametrize("address,ok", [("auto", True), ("ray://10.0.0.1:10001", True), ("head-node:6379", True),
                                        ("nowhere", False), ("ray://host", False), ("host:port", False)])
def test_an_address_ray_cannot_take_is_argparse_s_one_line(tmp_path, write_spec, capsys, address, ok):
    from worm_pipe.sweep.cli import parse_args

    argv = [str(write_spec(SMALL)), "--out", str(tmp_path / "o"), "--address", address]
    if ok:
        assert parse_args(argv).address == address
        return
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "argument --address: expected 'auto', 'HOST:PORT'" in err
    assert not (tmp_path / "o").exists()


def test_a_cluster_that_cannot_be_joined_is_one_line(monkeypatch):
    """ray.init's ConnectionError (no Ray at the address) was a traceback and exit 1."""
    import ray

    from worm_pipe.sweep.cli import start_ray
    from worm_pipe.sweep.methods import InputError

    def refuse(**kwargs):
        raise ConnectionError("Could not find any running Ray instance.")

    monkeypatch.setattr(ray, "init", refuse)
    with pytest.raises(InputError, match="--address auto: cannot join a Ray cluster: Could not find any running"):
        start_ray("auto", None)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("form", ["127.0.0.1:{}", "ray://127.0.0.1:{}"])
def test_a_host_port_where_nothing_listens_is_refused_before_ray_init(monkeypatch, form):
    """ray.init waited on its GCS timeout (over 2 minutes) at a HOST:PORT with no Ray head."""
    import ray

    from worm_pipe.sweep.cli import start_ray
    from worm_pipe.sweep.methods import InputError

    monkeypatch.setattr(ray, "init", lambda **kw: pytest.fail("ray.init must not be reached"))
    address = form.format(_free_port())
    with pytest.raises(InputError, match=f"--address {address}: nothing accepts a connection there"):
        start_ray(address, None)


def test_a_listening_host_port_goes_on_to_ray_init(monkeypatch):
    import socket

    import ray

    from worm_pipe.sweep.cli import probe_address, start_ray

    called = {}
    monkeypatch.setattr(ray, "init", lambda **kw: called.update(kw))
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        address = f"127.0.0.1:{server.getsockname()[1]}"
        probe_address(address)
        start_ray(address, None)
    assert called["address"] == address
    probe_address("auto")  # no probe: ray.init finds the cluster itself


def test_resume_with_another_spec_is_refused(sweep_2x2, tmp_path, capsys):
    _, out = sweep_2x2
    other = copy.deepcopy(SMALL)
    other["grid"]["m1"] = [0.004, 0.007]
    path = tmp_path / "other.yaml"
    path.write_text(yaml.safe_dump(other), encoding="utf-8")
    assert main([str(path), "--out", str(out), "--resume"]) == 2
    assert "is another SPEC" in capsys.readouterr().err


def test_overwrite_keeps_foreign_folders(tmp_path, write_spec, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main([str(write_spec(SMALL)), "--out", str(out), "--overwrite"]) == 2
    assert "holds no sweep" in capsys.readouterr().err and (out / "notes.txt").exists()


def _failing_spec() -> dict:
    spec = copy.deepcopy(SMALL)
    # a negative mass: that trial fails, the other runs. A grid alone is checked before Ray starts; with
    # machine values drawn beside it (here one choice), its points are the trials' to check
    spec["grid"] = {"m1": [-0.001, 0.005]}
    spec["space"] = {"m2": {"choice": [0.005]}}
    spec["num_samples"] = 1
    spec["drive"]["freqs"] = [3000.0]
    return spec


def test_failed_trial_is_recorded_and_the_sweep_goes_on(tmp_path, write_spec, ray_shutdown):
    out = tmp_path / "out"
    assert main([str(write_spec(_failing_spec())), "--out", str(out), "--no-progress"]) == 0
    table = pd.read_csv(out / "results.csv", keep_default_na=False)
    bad, good = (table[table["m1"] == m].iloc[0] for m in (-0.001, 0.005))
    assert bad["status"] == "error" and "ConfigError" in bad["error"] and "m1 = -0.001" in bad["error"]
    assert bad["reward_speed_m_s"] == "" or math.isnan(float(bad["reward_speed_m_s"]))
    assert good["status"] == "ok" and good["error"] == "" and float(good["reward_speed_m_s"]) > 0


def _finished(out) -> dict[str, str]:
    """key -> trial id of every point whose marker says it finished."""
    import json

    found = {}
    for path in (out / "trials").glob("*.json"):
        record = json.loads(path.read_text())
        if record["status"] == "ok":
            found[path.stem] = record["trial_id"]
    return found


@pytest.mark.slow
def test_kill_midway_then_resume_loses_and_repeats_no_trial(tmp_path, write_spec):
    """SIGKILL the whole sweep (driver and its Ray) after a trial finished; --resume completes it."""
    import os
    import signal
    import subprocess
    import sys
    import time

    spec = copy.deepcopy(SMALL)
    spec["grid"] = {"m1": [0.004, 0.005, 0.006, 0.007]}
    spec["resources"] = {"cpu": 2}  # one trial at a time on 2 cores: the kill lands between trials
    path, out = write_spec(spec), tmp_path / "out"
    cmd = [sys.executable, "-m", "worm_pipe.sweep.cli", str(path), "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    try:
        while not _finished(out) and proc.poll() is None and time.monotonic() - t0 < 300:
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = _finished(out)
    assert 1 <= len(before) < 4, "the kill must land after a trial finished and before the last"
    assert not (out / "results.csv").exists()

    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    table = pd.read_csv(out / "results.csv")
    assert len(table) == 4 and set(table["status"]) == {"ok"}
    assert sorted(table["m1"]) == [0.004, 0.005, 0.006, 0.007]
    computed = [line.split() for line in (out / "trials" / "computed.log").read_text().splitlines()]
    keys = [k for k, _ in computed]
    assert len(keys) == len(set(keys)) == 4  # every point computed exactly once, before or after the kill
    ids = dict(computed)
    for key, trial_id in before.items():  # the finished trials kept their ids: kept, not redone
        assert ids[key] == trial_id and trial_id in set(table["trial_id"])


@pytest.mark.slow
def test_sac_trials_report_to_asha(tmp_path, write_spec, ray_shutdown):
    """Two short SAC trials (learning rates), intermediate reports every 200 steps, ASHA may stop one."""
    spec = {"name": "sac", "machine": "round", "grid": {"drive.hyperparams.learning_rate": [1e-3, 1e-4]},
            "drive": {"method": "sac", "timesteps": 800, "n_envs": 4, "report_every": 200,
                      "hyperparams": {"learning_starts": 100, "batch_size": 64}},
            "early_stopping": {"grace_period": 1, "reduction_factor": 2}}
    out = tmp_path / "out"
    assert main([str(write_spec(spec)), "--out", str(out), "--no-progress"]) == 0
    table = pd.read_csv(out / "results.csv", keep_default_na=False)
    assert len(table) == 2 and set(table["status"]) <= {"ok", "early_stopped"} and "ok" in set(table["status"])
    assert sorted(table["drive.hyperparams.learning_rate"]) == [1e-4, 1e-3]
    assert (table["frequency_hz"] == 500.0).all() and np.isfinite(table["reward_speed_m_s"].astype(float)).all()
    results = list((out / "tune").glob("run_trial_*/result.json"))
    reports = [len(p.read_text().splitlines()) for p in results]
    assert max(reports) == 4  # 200, 400, 600 during training and the final one at 800
    best = table[table["status"] == "ok"].sort_values("reward_speed_m_s").iloc[-1]
    _drive_file_scores_as_its_row(out, best)


@pytest.mark.slow
def test_optuna_space_with_two_seeds(tmp_path, write_spec, ray_shutdown):
    """Optuna through Tune over a space; each sampled point runs once per seed (Tune's Repeater)."""
    spec = {"name": "opt", "machine": "round", "space": {"m2": {"uniform": [0.004, 0.006]}}, "num_samples": 2,
            "search": "optuna", "seeds": [0, 1], "env": {"n_knots": 8},
            "drive": {"method": "trajopt", "popsize": 8, "first_budget": 16, "max_budget": 16},
            "objective": {"metric": "speed_per_watt", "mode": "max"}}
    out = tmp_path / "out"
    assert main([str(write_spec(spec)), "--out", str(out), "--no-progress"]) == 0
    table = pd.read_csv(out / "results.csv")
    assert len(table) == 4 and set(table["status"]) == {"ok"}
    assert ((table["m2"] >= 0.004) & (table["m2"] <= 0.006)).all()
    assert sorted(table.groupby("m2")["seed"].apply(sorted).tolist()) == [[0, 1], [0, 1]]
    assert np.isfinite(table["speed_per_watt"]).all() and (table["power_w"] > 0).all()


def test_a_trial_larger_than_local_ray_is_refused(tmp_path, write_spec, capsys, ray_shutdown):
    spec = {**SMALL, "resources": {"cpu": 1, "gpu": 1}}  # no GPU on this machine's local Ray
    assert main([str(write_spec(spec)), "--out", str(tmp_path / "out"), "--num-cpus", "1"]) == 2
    assert "resources.gpu: a trial asks for 1 GPU, local Ray has 0" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # nothing written: the same command with --num-cpus fixed just runs


@pytest.mark.slow
def test_resume_keeps_failed_trials_unless_retry_failed(tmp_path, write_spec, ray_shutdown):
    from worm_pipe.sweep.trial import trial_key

    path, out = write_spec(_failing_spec()), tmp_path / "out"
    assert main([str(path), "--out", str(out), "--no-progress"]) == 0
    marker = out / "trials" / f"{trial_key({'m1': -0.001, 'm2': 0.005}, 0)}.json"
    first = marker.stat().st_mtime_ns
    assert main([str(path), "--out", str(out), "--no-progress", "--resume"]) == 0
    assert marker.stat().st_mtime_ns == first  # kept as failed, not run again
    assert main([str(path), "--out", str(out), "--no-progress", "--resume", "--retry-failed"]) == 0
    assert marker.stat().st_mtime_ns > first  # run again (and failed again: the mass is still negative)
    table = pd.read_csv(out / "results.csv", keep_default_na=False)
    assert sorted(table["status"]) == ["error", "ok"] and len(table) == 2
    assert (out / "trials" / "computed.log").read_text().count("\n") == 1  # the good point: computed once


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_ctrl_c_is_one_line_exit_130_and_resume_completes(tmp_path, write_spec, sig):
    """SIGINT to the sweep (Ctrl-C) after a trial finished: `worm-sweep: interrupted`, exit 130, no
    traceback, no table; --resume then completes every trial. SIGTERM (`kill PID`) the same: it was
    Ray's handler's crash dump and exit 1 (a new-user pass)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    spec = copy.deepcopy(SMALL)
    spec["grid"] = {"m1": [0.004, 0.005, 0.006, 0.007]}
    spec["resources"] = {"cpu": 2}  # one trial at a time: the signal lands between trials
    path, out = write_spec(spec), tmp_path / "out"
    cmd = [sys.executable, "-m", "worm_pipe.sweep.cli", str(path), "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not _finished(out) and proc.poll() is None and time.monotonic() - t0 < 300:
        time.sleep(0.2)
    if sig == "SIGINT":
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends: the whole foreground group
    else:
        proc.send_signal(signal.SIGTERM)  # what `kill PID` sends: the sweep's process alone
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err[-2000:]
    assert err.strip().splitlines()[-1] == "worm-sweep: interrupted" and "Traceback" not in err, err[-2000:]
    assert not (out / "results.csv").exists()
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    table = pd.read_csv(out / "results.csv")
    assert len(table) == 4 and set(table["status"]) == {"ok"}
