"""worm-train: usage errors, a short run, resume, Ctrl-C."""

import json
import subprocess
import sys

import pytest
import yaml

from worm_pipe.train import cli


def test_help_exits_zero():
    res = subprocess.run([sys.executable, "-m", "worm_pipe.train.cli", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--algo" in res.stdout


@pytest.mark.parametrize("argv, needle", [
    (["--algo", "a2c", "--out", "x"], "invalid choice"),
    (["--algo", "sac", "--out", "x", "--env-config", "/nonexistent.yaml"], "nonexistent"),
    (["--algo", "sac", "--out", "x", "--timesteps", "-5"], "--timesteps"),
    (["--algo", "sac", "--out", "x", "--checkpoint-freq", "-1"], "--checkpoint-freq: must be >= 0"),
    (["--algo", "sac", "--out", "x", "--env-config", "/"], "is a folder"),
])
def test_bad_input_exits_two_with_one_line(argv, needle, capsys, tmp_path):
    argv = [a if a != "x" else str(tmp_path / "r") for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not (tmp_path / "r").exists()  # nothing written


def test_bad_env_option_in_yaml(tmp_path, capsys):
    bad = tmp_path / "env.yaml"
    bad.write_text("n_knotz: 4\n")
    assert cli.main(["--algo", "sac", "--out", str(tmp_path / "r"), "--env-config", str(bad)]) == 2
    assert "n_knotz" in capsys.readouterr().err


def test_frequency_action_out_of_band_refused_and_the_band_recorded(tmp_path, capsys):
    from worm_env.config import load_machine
    from worm_env.trusted import trusted_band_hz

    env_yaml = tmp_path / "env.yaml"
    env_yaml.write_text("freq_action: true\nfreq_bounds: [250.0, 1500.0]\n")
    assert cli.main(["--algo", "sac", "--out", str(tmp_path / "r"), "--env-config", str(env_yaml)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trusted band" in err[0] and "allow_untrusted_freq" in err[0]
    assert not (tmp_path / "r").exists()
    env_yaml.write_text("freq_action: true\n")  # the default: the machine's band, resolved into the run config
    plan = cli._fresh_plan(cli.parse_args(["--algo", "sac", "--out", str(tmp_path / "r"), "--env-config",
                                           str(env_yaml)]))
    cfg = load_machine("round")
    assert plan["env"]["freq_bounds"] == list(trusted_band_hz(cfg.flat, cfg.bristle_type))
    yaml.safe_dump(plan["env"])  # what config.yaml gets: plain YAML


def test_short_train_then_resume(tmp_path):
    out = tmp_path / "run"
    args = ["--algo", "td3", "--out", str(out), "--timesteps", "200", "--n-envs", "2", "--no-progress",
            "--eval-freq", "100", "--checkpoint-freq", "100"]
    assert cli.main(args) == 0
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["algo"] == "td3" and cfg["env"]["n_knots"] == 16 and "learning_rate" in cfg["hyperparams"]
    assert cfg["env"]["band_limit"] is True  # the resolved default: trained on drives cut to the band
    assert (out / "model.zip").exists() and list((out / "checkpoints").glob("*.zip"))
    assert cli.main(args[:4] + ["--resume", "--timesteps", "300"] + args[6:]) == 0
    assert json.loads((out / "train.json").read_text())["timesteps"] >= 300


def test_a_run_from_before_the_default_cut_keeps_its_uncut_env(tmp_path):
    """A config.yaml without `band_limit` was trained uncut: resumed or evaluated, it stays uncut."""
    from worm_pipe.agents.sb3 import read_run_config

    (tmp_path / "config.yaml").write_text(
        "algo: sac\nseed: 0\ntimesteps: 10\nn_envs: 1\nenv: {machine: seed}\nhyperparams: {}\n")
    assert read_run_config(tmp_path)["env"]["band_limit"] is False
    (tmp_path / "config.yaml").write_text(
        "algo: sac\nseed: 0\ntimesteps: 10\nn_envs: 1\nenv: {machine: seed, band_limit: true}\nhyperparams: {}\n")
    assert read_run_config(tmp_path)["env"]["band_limit"] is True
    (tmp_path / "config.yaml").write_text(  # an explicit null records nothing either
        "algo: sac\nseed: 0\ntimesteps: 10\nn_envs: 1\nenv: {machine: seed, band_limit: null}\nhyperparams: {}\n")
    assert read_run_config(tmp_path)["env"]["band_limit"] is False


def test_ppo_normalises_and_saves_stats(tmp_path, capsys):
    out = tmp_path / "ppo"
    args = ["--algo", "ppo", "--out", str(out), "--timesteps", "256", "--n-envs", "4", "--no-progress",
            "--eval-freq", "0", "--checkpoint-freq", "0"]
    assert cli.main(args) == 0
    assert (out / "vecnormalize.pkl").exists()
    assert not (out / "checkpoints").exists() and not (out / "eval").exists()  # 0: none, not an empty folder
    # a resume with nothing left to do names the total it read from the run, not a flag the user did not pass
    capsys.readouterr()
    assert cli.main(["--algo", "ppo", "--out", str(out), "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "its recorded total of 256 steps" in err[0] and "pass --timesteps N" in err[0]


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
    cmd = [sys.executable, "-m", "worm_pipe.train.cli", "--algo", "sac", "--out", str(out), "--timesteps", "50000",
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
    assert cli.main(["--algo", "td3", "--out", str(tmp_path / "new"), "--machine", str(tmp_path / "nope.yaml")]) == 2
    assert "no such machine file" in capsys.readouterr().err


def _short(out, algo="sac", *extra):
    return ["--algo", algo, "--out", str(out), "--timesteps", "64", "--n-envs", "1", "--no-progress",
            "--eval-freq", "0", *extra]


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
    """A short SAC run and its files as written (bytes), to check that refused commands touch nothing."""
    out = tmp_path_factory.mktemp("sac") / "run"
    hp = tmp_path_factory.mktemp("hp") / "sac.yaml"
    hp.write_text("WormPipe-v0:\n  policy: MlpPolicy\n  learning_starts: 16\n  batch_size: 16\n"
                  "  policy_kwargs: \"dict(net_arch=[32, 32])\"\n  learning_rate: lin_0.001\n  gamma: 0.0\n")
    assert cli.main(_short(out, "sac", "--train-config", str(hp))) == 0
    return out


def _snapshot(out):
    return {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}


def test_train_refuses_an_existing_run_and_touches_nothing(sac_run, capsys):
    before = _snapshot(sac_run)
    assert cli.main(_short(sac_run, "ppo")) == 2  # issue 10 (2, 3): a new run into an existing one
    assert "holds another run" in capsys.readouterr().err
    assert cli.main(_short(sac_run, "ppo", "--resume")) == 2  # --resume with the wrong --algo
    assert "is a sac run, not ppo" in capsys.readouterr().err
    assert _snapshot(sac_run) == before
    assert yaml.safe_load((sac_run / "config.yaml").read_text())["algo"] == "sac"


def test_train_bad_hyperparameter_is_one_line_before_any_write(tmp_path, capsys):
    hp = tmp_path / "hp.yaml"
    hp.write_text("WormPipe-v0:\n  learning_rate: fast\n")
    assert cli.main(_short(tmp_path / "r", "sac", "--train-config", str(hp))) == 2
    assert "learning_rate" in capsys.readouterr().err and not (tmp_path / "r").exists()
    hp.write_text("WormPipe-v0:\n  gamma: 0.5\n  gamma: 0.9\n")
    assert cli.main(_short(tmp_path / "r", "sac", "--train-config", str(hp))) == 2
    assert "duplicate key 'gamma'" in capsys.readouterr().err


def test_resume_restores_replay_buffer_and_keeps_segments(sac_run, capsys):
    from stable_baselines3 import SAC

    (sac_run / "eval.json").write_text("{}")  # a result of the first model
    assert (sac_run / "replay_buffer.pkl").exists()
    first = SAC.load(sac_run / "model.zip")
    first.load_replay_buffer(str(sac_run / "replay_buffer.pkl"))
    n_before = first.replay_buffer.size()
    assert n_before == 64
    assert cli.main(_short(sac_run, "sac", "--resume", "-v")[:4] + ["--timesteps", "96", "--no-progress",
                                                                     "--eval-freq", "0", "--resume", "-v"]) == 0
    assert "replay buffer restored (64 transitions)" in capsys.readouterr().err
    again = SAC.load(sac_run / "model.zip")
    again.load_replay_buffer(str(sac_run / "replay_buffer.pkl"))
    assert again.num_timesteps == 96 and again.replay_buffer.size() == 96
    info = json.loads((sac_run / "train.json").read_text())
    assert [s["timesteps"] for s in info["segments"]] == [64, 96]
    assert all(s["train_seconds"] > 0 for s in info["segments"])
    assert not (sac_run / "eval.json").exists() and (sac_run / "superseded_1" / "eval.json").exists()


def test_overwrite_clears_the_old_run(tmp_path):
    out = tmp_path / "r"
    assert cli.main(_short(out, "td3")) == 0
    (out / "eval.png").write_bytes(b"old")
    assert cli.main(_short(out, "td3", "--overwrite")) == 0
    assert not (out / "eval.png").exists() and (out / "model.zip").exists()


@pytest.mark.parametrize("content", [b"", b"PK\x03\x04truncated", b"not a zip"])
def test_resume_from_a_broken_model_is_one_line(tmp_path, capsys, content, sac_run):
    out = tmp_path / "broken"
    out.mkdir()
    (out / "config.yaml").write_text((sac_run / "config.yaml").read_text())
    (out / "model.zip").write_bytes(content)
    assert cli.main(_short(out, "sac", "--resume")[:4] + ["--resume", "--timesteps", "200"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "model.zip" in err[0]


def test_help_does_not_import_jax_or_torch():
    code = ("import sys; from train import cli\n"
            "try: cli.main(['--help'])\nexcept SystemExit: pass\n"
            "print('jax' in sys.modules, 'torch' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.stdout.split()[-2:] == ["False", "False"]  # jax: needs a lazy worm_env/__init__ (issue 8)


def test_failed_overwrite_leaves_the_old_run_untouched(sac_run, tmp_path, capsys):
    hp = tmp_path / "hp.yaml"
    hp.write_text("WormPipe-v0:\n  learning_rate: fast\n")
    before = _snapshot(sac_run)
    assert cli.main(_short(sac_run, "sac", "--overwrite", "--train-config", str(hp))) == 2
    assert "learning_rate" in capsys.readouterr().err
    assert _snapshot(sac_run) == before  # validated before the folder was cleared


def test_out_that_is_a_file_or_a_foreign_folder_is_refused(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert cli.main(_short(tmp_path / "file")) == 2
    assert "is a file" in capsys.readouterr().err
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "cat.jpg").write_bytes(b"\xff")
    assert cli.main(_short(tmp_path / "photos", "sac", "--overwrite")) == 2
    assert "holds no run" in capsys.readouterr().err and (tmp_path / "photos" / "cat.jpg").exists()


def test_json_prints_one_object_with_the_segments(tmp_path, capsys):
    assert cli.main(_short(tmp_path / "j", "td3", "--json")) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["timesteps"] == 64 and len(out["segments"]) == 1
