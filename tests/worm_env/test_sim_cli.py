"""`worm-sim`: the JSON contract, the measured-run trace, and exit status 2 on bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

from worm_env.config import from_dict
from worm_env.sim_cli import main
from worm_env.waveforms import save_waveform_csv, shape_table


def _json(capsys, *argv):
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_json_summary_contract(capsys):
    out = _json(capsys, "--machine", "round", "--waveform", "sine", "--freq", "400", "--cycles", "6", "--json")
    for key in ("advance_per_cycle_m", "regress_per_cycle_m", "speed_m_s"):
        assert isinstance(out[key], float)
    assert out["speed_m_s"] == pytest.approx(out["advance_per_cycle_m"] * 400.0)
    assert out["advance_per_cycle_m"] > 1e-5


def test_json_reward_speed_is_the_evaluators(capsys):
    """`reward_speed_m_s` is what worm-design predicts in (drive.json): the same sine scored by the
    project's evaluator (`agents.baselines.evaluate_table`, its own settling and window) agrees."""
    from agents.baselines import evaluate_table
    from worm_env.config import load_machine

    out = _json(capsys, "--machine", "round", "--waveform", "sine", "--freq", "400", "--cycles", "30", "--json")
    assert out["reward_speed_m_s"] == pytest.approx(
        (out["advance_per_cycle_m"] - out["regress_per_cycle_m"]) * 400.0, rel=1e-9)
    ref = evaluate_table(load_machine("round"), shape_table("sine", 0.0, 150.0), 400.0)
    assert out["reward_speed_m_s"] == pytest.approx(ref["reward_speed_m_s"], rel=0.01)
    assert out["regress_per_cycle_m"] > 0.01 * out["advance_per_cycle_m"]  # the regress term is felt


def test_json_reports_the_trusted_band_and_flags_a_drive_outside_it(capsys):
    from worm_env.config import load_machine
    from worm_env.trusted import trusted_band_hz

    cfg = load_machine("seed")  # worm-sim's default machine
    lo, hi = trusted_band_hz(cfg)
    inside = _json(capsys, "--freq", "400", "--cycles", "4", "--json")
    assert inside["trusted_band_hz"] == [lo, hi] and inside["in_trusted_band"] is True
    fast = _json(capsys, "--freq", "3200", "--cycles", "4", "--json")  # the rigid model's tuned sine
    assert fast["trusted_band_hz"] == [lo, hi] and fast["in_trusted_band"] is False
    assert main(["--freq", "3200", "--cycles", "4"]) == 0
    assert "outside the machine's trusted band" in capsys.readouterr().out


@pytest.mark.parametrize("shape", ["sawtooth", "trapezoid", "square"])
def test_other_shapes_run(capsys, shape):
    out = _json(capsys, "--waveform", shape, "--freq", "300", "--cycles", "4", "--json", "--float32")
    assert np.isfinite(out["speed_m_s"]) and out["dtype"] == "float32"


def test_the_default_run_lies_in_the_default_machine_s_trusted_band(capsys):
    """`worm-sim` with no options drives the seed machine inside its trusted band (1000 Hz did not)."""
    out = _json(capsys, "--cycles", "3", "--json")
    assert out["machine"] == "seed" and out["frequency_hz"] == 500.0 and out["in_trusted_band"] is True


def test_a_machine_file_is_named_by_its_path_not_its_inner_name(capsys, tmp_path):
    """A twin's truth carries `name: seed`; it must not read as the seed preset."""
    from worm_env.config import load_machine, save_machine

    path = tmp_path / "true_machine.yaml"
    save_machine(load_machine("seed").with_values({"m1": 0.004}), path)
    out = _json(capsys, "--machine", str(path), "--cycles", "3", "--json")
    assert out["machine"] == "seed" and out["machine_file"] == str(path)
    assert main(["--machine", str(path), "--cycles", "3"]) == 0
    assert capsys.readouterr().out.startswith(f"{path} (name: seed), sine at 500 Hz")
    assert "machine_file" not in _json(capsys, "--cycles", "3", "--json")


@pytest.mark.parametrize("scale,offset", [(1e3, 0.0), (1.0, -575.0)])
def test_a_waveform_far_outside_the_voltage_range_is_refused(capsys, tmp_path, scale, offset):
    """Millivolts, or a drive wholly below v_min, ran and crawled (clipped) without a word."""
    path = tmp_path / "w.csv"
    save_waveform_csv(path, scale * shape_table("sine", 0.0, 150.0) + offset, period=1.0 / 400.0)
    assert main(["--waveform", str(path), "--cycles", "3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is far outside the machine's range [0, 150] V" in err


def test_a_waveform_a_little_outside_the_range_is_the_amplifier_s_to_clip(capsys, tmp_path):
    path = tmp_path / "w.csv"
    save_waveform_csv(path, shape_table("sine", -20.0, 170.0), period=1.0 / 400.0)
    assert _json(capsys, "--waveform", str(path), "--cycles", "3", "--json")["speed_m_s"] > 0


def test_waveform_file_sets_the_frequency(capsys, tmp_path):
    path = tmp_path / "w.csv"
    save_waveform_csv(path, shape_table("sine", 0.0, 150.0), period=1.0 / 400.0)
    from_file = _json(capsys, "--waveform", str(path), "--cycles", "6", "--json")
    builtin = _json(capsys, "--waveform", "sine", "--freq", "400", "--cycles", "6", "--json")
    assert from_file["frequency_hz"] == pytest.approx(400.0)
    assert from_file["advance_per_cycle_m"] == pytest.approx(builtin["advance_per_cycle_m"], rel=1e-6)
    assert main(["--waveform", str(path), "--freq", "300", "--cycles", "4", "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["frequency_hz"] == 300.0
    assert "period of 0.0025 s (400 Hz); --freq 300 plays its shape at that frequency" in out.err
    assert main(["--waveform", str(path), "--freq", "400", "--cycles", "4", "--json"]) == 0
    assert "plays its shape" not in capsys.readouterr().err  # --freq equal to the file's own: no note


def test_trace_is_a_measured_run(capsys, tmp_path):
    out = _json(capsys, "--freq", "500", "--cycles", "4", "--json", "--trace", str(tmp_path / "run"),
                "--plot", str(tmp_path / "run.png"))
    header = (tmp_path / "run.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["t", "voltage", "x1", "x2"]
    data = np.loadtxt(tmp_path / "run.csv", delimiter=",", skiprows=1)
    assert np.all(np.diff(data[:, 0]) > 0)
    assert data.shape[0] == 4 * 200 + 1
    meta = json.loads((tmp_path / "run.json").read_text())
    assert from_dict(meta["machine"]).flat["actuator.stiffness"] == 5.0e7  # the machine block validates
    mean = data[:, 2:4].mean(axis=1)
    assert (mean[-1] - mean[400]) / 2 == pytest.approx(out["advance_per_cycle_m"], rel=1e-6)
    assert (tmp_path / "run.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--machine", "nope"], "no such machine file or preset"),
        (["--freq", "-5"], "--freq: must be positive"),
        (["--cycles", "2"], "--cycles must be at least 3"),
        (["--waveform", "triangle"], "neither a shape"),
        (["--waveform", "missing.csv"], "no such file"),
        (["--waveform", "sawtooth", "--duty", "1.5"], "duty must lie in"),
        (["--waveform", "sine", "--duty", "0.5"], "a sine has none"),
        (["--trace", "run.txt"], "give FILE or FILE.csv"),
        (["--trace", "newdir/"], "newdir/ is a folder"),
        (["--noise", "1e-8"], "without --trace they would be ignored"),
        (["--seed", "3"], "without --trace they would be ignored"),
        (["--max-dt", "1"], "above 0.0001 s, the env's largest"),  # was capped at the sample step, silently
        (["--trace", "same.csv", "--plot", "same.csv"], "--trace and --plot must name different files"),
        (["--trace", "same", "--plot", "same.json"], "--trace and --plot must name different files"),
    ],
)
def test_bad_input_exits_2_with_one_line(capsys, tmp_path, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_a_trace_into_an_existing_folder_is_refused(capsys, tmp_path):
    (tmp_path / "adir").mkdir()
    assert main(["--trace", str(tmp_path / "adir"), "--cycles", "3"]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir"]


def test_help_and_console_script():
    for argv in (["--help"], ["paper", "--help"]):
        res = subprocess.run([sys.executable, "-m", "worm_env.sim_cli", *argv], capture_output=True, text=True)
        assert res.returncode == 0 and "usage: worm-sim" in res.stdout


def _one_line_error(capsys, argv, needle):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err
    return err


def test_long_runs_are_refused_before_they_start(capsys, tmp_path):
    # issue 10 (1): an 11-minute hang and an XLA abort, now refused up front with the cost
    _one_line_error(capsys, ["--freq", "0.01", "--cycles", "3", "--samples-per-cycle", "16", "--json"],
                    "--max-substeps")
    _one_line_error(capsys, ["--cycles", "2e8"], "memory limit")
    slow = tmp_path / "slow.csv"
    save_waveform_csv(slow, shape_table("sine", 0.0, 150.0), period=1000.0)
    err = _one_line_error(capsys, ["--waveform", str(slow)], "--max-substeps")
    assert "1000 s" not in err or "simulated" in err


@pytest.mark.parametrize("kind", ["empty", "folder", "binary", "latin1", "dupkey"])
def test_bad_machine_files_are_one_line(capsys, tmp_path, kind):
    from worm_env.config import MACHINE_DIR

    path = tmp_path / "m.yaml"
    if kind == "empty":
        arg = ""
    elif kind == "folder":
        path.mkdir()
        arg = str(path)
    else:
        text = (MACHINE_DIR / "round.yaml").read_text()
        data = {"binary": b"\x00\x01" + text.encode(), "latin1": ("# caf\u00e9\n" + text).encode("latin-1"),
                "dupkey": (text + "\nm1: 0.006\n").encode()}[kind]
        path.write_bytes(data)
        arg = str(path)
    needle = {"empty": "empty name", "folder": "is a folder", "binary": "binary file", "latin1": "not UTF-8",
              "dupkey": "duplicate key 'm1'"}[kind]
    _one_line_error(capsys, ["--machine", arg], needle)


@pytest.mark.parametrize("kind", ["folder", "binary", "latin1", "header"])
def test_bad_waveform_files_are_one_line(capsys, tmp_path, kind):
    path = tmp_path / "w.csv"
    save_waveform_csv(path, shape_table("sine", 0.0, 150.0), period=1.0 / 400.0)
    text = path.read_text()
    if kind == "folder":
        path.unlink()
        path.mkdir()
    else:
        path.write_bytes({"binary": b"\x00" + text.encode(), "latin1": ("t,voltage\n0,\u00e9\n").encode("latin-1"),
                          "header": text.replace("t,voltage", "T,Voltage").encode()}[kind])
    needle = {"folder": "is a folder", "binary": "binary", "latin1": "not UTF-8", "header": "case-sensitive"}[kind]
    _one_line_error(capsys, ["--waveform", str(path)], needle)


def test_eps_without_the_regularised_integrator_is_refused(capsys):
    _one_line_error(capsys, ["--eps", "1e-4", "1e-4"], "--integrator regularised only")
    assert main(["--integrator", "regularised", "--eps", "1e-4", "1e-4", "--cycles", "3", "--freq", "500",
                 "--json"]) == 0


def test_outputs_are_not_overwritten_without_the_flag(capsys, tmp_path):
    argv = ["--freq", "500", "--cycles", "3", "--trace", str(tmp_path / "run"), "--json"]
    assert main(argv) == 0
    capsys.readouterr()
    before = (tmp_path / "run.csv").read_bytes()
    _one_line_error(capsys, [*argv[:-1], "--freq", "400"], "--overwrite")
    assert (tmp_path / "run.csv").read_bytes() == before
    assert main([*argv, "--overwrite", "--freq", "400"]) == 0
    (tmp_path / "file").write_text("x")
    _one_line_error(capsys, ["--plot", str(tmp_path / "file" / "p.png")], "is a file")


def test_ctrl_c_stops_a_long_run_within_seconds(tmp_path):
    """SIGINT during the work (seen on the progress bar) ends it at the next chunk; inherited SIG_IGN
    (a background job, a test worker) does not make it unstoppable."""
    import re
    import signal
    import threading
    import time

    cmd = [sys.executable, "-m", "worm_env.sim_cli", "--freq", "0.01", "--cycles", "3", "--max-substeps", "1e12",
           "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(iter(lambda: proc.stderr.read(1), "")), daemon=True)
    reader.start()
    deadline = time.time() + 180
    while not re.search(r"\| [1-9]\d*/6000", "".join(err)) and time.time() < deadline:  # the first chunk is done
        time.sleep(0.1)
    assert proc.poll() is None, "".join(err)[-500:]
    sent = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    rc = proc.wait(timeout=60)
    waited = time.perf_counter() - sent
    reader.join(timeout=5)
    text = "".join(err)
    assert rc == 130 and "worm-sim: interrupted" in text
    done = max(int(n) for n in re.findall(r"\| (\d+)/6000", text))
    # at the next chunk (5 of 6000 samples; 0.6-0.8 s here, 2-3 s at a load average of 18), not at the end
    assert done < 600 and waited < 30, (done, waited)


def test_help_names_paper_and_does_not_import_jax():
    res = subprocess.run([sys.executable, "-m", "worm_env.sim_cli", "--help"], capture_output=True, text=True)
    assert "worm-sim paper" in res.stdout.split("options:")[0]  # the usage line names the subcommand
    code = ("import sys; from worm_env.sim_cli import main\nmain(['--help'])\n"
            "print('jax' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.stdout.split()[-1] == "False"  # needs a worm_env/__init__ that does not import JAX (issue 8)


def test_shared_constants_match_the_modules_they_mirror():
    from worm_env import sim_cli, simulate, waveforms

    assert sim_cli.SHAPES == waveforms.SHAPES
    assert sim_cli.DEFAULT_MAX_DT == simulate.DEFAULT_MAX_DT
    assert sim_cli.DEFAULT_SAMPLES_PER_CYCLE == simulate.DEFAULT_SAMPLES_PER_CYCLE


def test_paper_refuses_an_existing_folder(capsys, tmp_path):
    (tmp_path / "paper.json").write_text("{}")
    assert main(["paper", "--out", str(tmp_path)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    (tmp_path / "other").mkdir()
    assert main(["paper", "--out", str(tmp_path / "other" / "..")]) == 2


def test_slow_drive_is_oversampled_then_decimated_exactly():
    from worm_env.config import load_machine
    from worm_env.simulate import oversampling, run_cost, simulate_waveform

    cfg, table = load_machine("round"), shape_table("sine", 0.0, 150.0)
    assert oversampling(0.5, 16) == 3  # 250000 sub-steps per output sample would block Ctrl-C for seconds
    coarse = simulate_waveform(cfg, table, 0.5, 3, samples_per_cycle=16)
    fine = simulate_waveform(cfg, table, 0.5, 3, samples_per_cycle=48)
    assert coarse.x.shape == (49, 2)
    np.testing.assert_array_equal(coarse.x, fine.x[::3])
    assert coarse.metrics["advance_per_cycle_m"] == pytest.approx(fine.metrics["advance_per_cycle_m"], rel=1e-12)
    assert run_cost(0.5, 3, 16)["substeps"] == 3 * 48 * 83334


def test_a_bad_bristle_geometry_is_one_line(capsys, tmp_path):
    from worm_env.config import MACHINE_DIR

    text = (MACHINE_DIR / "round.yaml").read_text().replace("mount_angle_deg: 70.0", "mount_angle_deg: 80.0")
    (tmp_path / "locked.yaml").write_text(text)
    err = _one_line_error(capsys, ["--machine", str(tmp_path / "locked.yaml"), "--json"], "bristles.geometry")
    assert "lock" in err


def test_the_step_limit_is_the_env_s():
    from worm_env import sim_cli
    from worm_env.core import LIMITS

    assert sim_cli.MAX_DT_LIMIT == LIMITS["max_dt"]
