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


@pytest.mark.parametrize("shape", ["sawtooth", "trapezoid", "square"])
def test_other_shapes_run(capsys, shape):
    out = _json(capsys, "--waveform", shape, "--freq", "300", "--cycles", "4", "--json", "--float32")
    assert np.isfinite(out["speed_m_s"]) and out["dtype"] == "float32"


def test_waveform_file_sets_the_frequency(capsys, tmp_path):
    path = tmp_path / "w.csv"
    save_waveform_csv(path, shape_table("sine", 0.0, 150.0), period=1.0 / 400.0)
    from_file = _json(capsys, "--waveform", str(path), "--cycles", "6", "--json")
    builtin = _json(capsys, "--waveform", "sine", "--freq", "400", "--cycles", "6", "--json")
    assert from_file["frequency_hz"] == pytest.approx(400.0)
    assert from_file["advance_per_cycle_m"] == pytest.approx(builtin["advance_per_cycle_m"], rel=1e-6)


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
        (["--waveform", "missing.csv"], "cannot read"),
        (["--waveform", "sawtooth", "--duty", "1.5"], "duty must lie in"),
    ],
)
def test_bad_input_exits_2_with_one_line(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_help_and_console_script():
    for argv in (["--help"], ["paper", "--help"]):
        res = subprocess.run([sys.executable, "-m", "worm_env.sim_cli", *argv], capture_output=True, text=True)
        assert res.returncode == 0 and "usage: worm-sim" in res.stdout
