"""worm-train: usage errors, a short run, resume, Ctrl-C."""

import json
import subprocess
import sys

import pytest
import yaml

from train import cli


def test_help_exits_zero():
    res = subprocess.run([sys.executable, "-m", "train.cli", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--algo" in res.stdout


@pytest.mark.parametrize("argv, needle", [
    (["--algo", "a2c", "--out", "x"], "invalid choice"),
    (["--algo", "sac", "--out", "x", "--env-config", "/nonexistent.yaml"], "nonexistent"),
    (["--algo", "sac", "--out", "x", "--timesteps", "-5"], "--timesteps"),
])
def test_bad_input_exits_two_with_one_line(argv, needle, capsys, tmp_path):
    argv = [a if a != "x" else str(tmp_path / "r") for a in argv]
    with pytest.raises(SystemExit) if "a2c" in argv else _nothing():
        code = cli.main(argv)
        assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert needle in err[-1]


def test_bad_env_option_in_yaml(tmp_path, capsys):
    bad = tmp_path / "env.yaml"
    bad.write_text("n_knotz: 4\n")
    assert cli.main(["--algo", "sac", "--out", str(tmp_path / "r"), "--env-config", str(bad)]) == 2
    assert "n_knotz" in capsys.readouterr().err


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_short_train_then_resume(tmp_path):
    out = tmp_path / "run"
    args = ["--algo", "td3", "--out", str(out), "--timesteps", "200", "--n-envs", "2", "--no-progress",
            "--eval-freq", "100", "--checkpoint-freq", "100"]
    assert cli.main(args) == 0
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["algo"] == "td3" and cfg["env"]["n_knots"] == 16 and "learning_rate" in cfg["hyperparams"]
    assert (out / "model.zip").exists() and list((out / "checkpoints").glob("*.zip"))
    assert cli.main(args[:4] + ["--resume", "--timesteps", "300"] + args[6:]) == 0
    assert json.loads((out / "train.json").read_text())["timesteps"] >= 300


def test_ppo_normalises_and_saves_stats(tmp_path):
    out = tmp_path / "ppo"
    assert cli.main(["--algo", "ppo", "--out", str(out), "--timesteps", "256", "--n-envs", "4",
                     "--no-progress", "--eval-freq", "0"]) == 0
    assert (out / "vecnormalize.pkl").exists()


def test_ctrl_c_leaves_a_usable_model(tmp_path, monkeypatch):
    from stable_baselines3 import SAC

    def interrupted(self, *a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(SAC, "learn", interrupted)
    out = tmp_path / "int"
    code = cli.main(["--algo", "sac", "--out", str(out), "--timesteps", "100", "--no-progress"])
    assert code == 130
    monkeypatch.undo()
    SAC.load(str(out / "model.zip"))
    assert json.loads((out / "train.json").read_text())["interrupted"] is True


@pytest.mark.slow
def test_real_sigint_saves_then_resume(tmp_path):
    import signal
    import time

    out = tmp_path / "sig"
    cmd = [sys.executable, "-m", "train.cli", "--algo", "sac", "--out", str(out), "--timesteps", "50000",
           "--no-progress", "--eval-freq", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "tb").exists() and time.time() < deadline:  # learning has started
        time.sleep(0.5)
    time.sleep(3)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=60) == 130
    done = json.loads((out / "train.json").read_text())["timesteps"]
    assert cli.main(cmd[3:7] + ["--timesteps", str(done + 50), "--resume", "--no-progress", "--eval-freq", "0"]) == 0


def test_machine_option_takes_a_calibrated_yaml(tmp_path, capsys):
    from worm_env.config import load_machine, save_machine

    path = tmp_path / "calibrated.yaml"
    save_machine(load_machine("round").with_values({"m1": 0.0061}), path, header="as worm-sysid writes it")
    out = tmp_path / "cal"
    assert cli.main(["--algo", "td3", "--out", str(out), "--timesteps", "50", "--n-envs", "1", "--no-progress",
                     "--eval-freq", "0", "--machine", str(path)]) == 0
    assert yaml.safe_load((out / "config.yaml").read_text())["env"]["machine"] == str(path)
    assert cli.main(["--algo", "td3", "--out", str(out), "--machine", str(tmp_path / "nope.yaml")]) == 2
    assert "no such machine file" in capsys.readouterr().err
