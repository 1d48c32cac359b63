"""worm-eval end to end on a briefly trained policy: JSON contract, waveform file, plot."""

import json
import subprocess
import sys

import pytest

from eval import cli as eval_cli
from train import cli as train_cli
from worm_env.waveforms import load_waveform_csv


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "sac"
    assert train_cli.main(["--algo", "sac", "--out", str(out), "--timesteps", "300", "--n-envs", "2",
                           "--no-progress", "--eval-freq", "0"]) == 0
    return out


def test_help_exits_zero():
    res = subprocess.run([sys.executable, "-m", "eval.cli", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--export-waveform" in res.stdout


def test_missing_run_is_exit_two(tmp_path, capsys):
    assert eval_cli.main(["--policy", str(tmp_path / "nope")]) == 2
    assert "config.yaml" in capsys.readouterr().err


def test_bad_episodes_is_exit_two(run_dir, capsys):
    assert eval_cli.main(["--policy", str(run_dir), "--episodes", "0"]) == 2
    assert "--episodes" in capsys.readouterr().err.strip().splitlines()[-1]


def test_eval_end_to_end(run_dir, tmp_path):
    js, png, csv = tmp_path / "e.json", tmp_path / "e.png", tmp_path / "w.csv"
    code = eval_cli.main(["--policy", str(run_dir), "--episodes", "2", "--seed", "3", "--json", str(js),
                          "--plot", str(png), "--export-waveform", str(csv), "--trajopt-budget", "64"])
    assert code == 0
    res = json.loads(js.read_text())
    for r in [res["policy"], *res["baselines"].values()]:
        assert {"reward_speed_m_s", "speed_m_s", "regress_per_cycle_m"} <= set(r)
    assert {"sine_same_freq", "sine_best_tuned", "trajopt_optimum"} <= set(res["baselines"])
    assert res["waveform"]["frequency_hz"] == pytest.approx(500.0)
    assert "nominal" in res["robustness"] and "compliant_bristles_3000N/m" in res["robustness"]
    volt, period = load_waveform_csv(csv)
    assert len(volt) >= 256 and period == pytest.approx(1 / 500.0, rel=1e-6)
    assert volt.min() >= 0.0 and volt.max() <= 150.0
    assert png.stat().st_size > 10_000
