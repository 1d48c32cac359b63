"""worm-eval end to end on a briefly trained policy: JSON contract, waveform file, plot."""

import json
import subprocess
import sys

import pytest

from worm_env.waveforms import load_waveform_csv
from worm_pipe.eval import cli as eval_cli
from worm_pipe.train import cli as train_cli


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "sac"
    assert train_cli.main(["--algo", "sac", "--out", str(out), "--timesteps", "300", "--n-envs", "2",
                           "--no-progress", "--eval-freq", "0"]) == 0
    return out


def test_help_exits_zero():
    res = subprocess.run([sys.executable, "-m", "worm_pipe.eval.cli", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "--export-waveform" in res.stdout


def test_missing_run_is_exit_two(tmp_path, capsys):
    assert eval_cli.main(["--policy", str(tmp_path / "nope")]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert eval_cli.main(["--policy", str(tmp_path)]) == 2
    assert "config.yaml" in capsys.readouterr().err


def test_bad_episodes_is_exit_two(run_dir, capsys):
    assert eval_cli.main(["--policy", str(run_dir), "--episodes", "0"]) == 2
    assert "--episodes" in capsys.readouterr().err.strip().splitlines()[-1]


def test_eval_end_to_end(run_dir, tmp_path):
    js, png, csv = tmp_path / "e.json", tmp_path / "e.png", tmp_path / "w.csv"
    code = eval_cli.main(["--policy", str(run_dir), "--episodes", "2", "--seed", "3", "--results", str(js),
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
    # trained and played with the env's default cut: nothing above the band, in the result and the file
    from worm_env.waveforms import out_of_band_fraction

    hi = res["trusted_band_hz"][1]
    assert res["policy"]["out_of_band_power"] < 1e-9 and out_of_band_fraction(volt, 500.0, hi) < 1e-6
    # the named shapes are played as named: a sawtooth holds harmonics above the band, the sine none
    assert res["baselines"]["sawtooth_same_freq"]["out_of_band_power"] > 0.01
    assert res["baselines"]["sine_same_freq"]["out_of_band_power"] < 1e-9
    # the robustness table plays the optimum as the optimiser did (cut): on the nominal machine it
    # scores what the optimiser reported
    opt = res["baselines"]["trajopt_optimum"]
    assert opt["band_hi_hz"] == pytest.approx(hi)
    assert res["robustness"]["nominal"]["trajopt_optimum"] == pytest.approx(opt["reward_speed_m_s"], rel=1e-9)
    assert png.stat().st_size > 10_000
    # the same outputs again: refused before any evaluation, then replaced with --overwrite
    again = ["--policy", str(run_dir), "--episodes", "1", "--results", str(js), "--trajopt-budget", "0",
             "--no-robustness"]
    assert eval_cli.main(again) == 2
    assert eval_cli.main([*again, "--overwrite"]) == 0
    assert json.loads(js.read_text())["episodes"] == 1


def test_an_uncut_run_reports_its_drive_s_power_above_the_band(run_dir, tmp_path, capsys):
    """A run trained with `band_limit: false` (or before the default cut) is played as trained, and
    the result says how much of its drive lies above the band."""
    import shutil

    import yaml

    uncut = tmp_path / "uncut"
    shutil.copytree(run_dir, uncut)
    cfg = yaml.safe_load((uncut / "config.yaml").read_text())
    del cfg["env"]["band_limit"]  # a config from before the option
    (uncut / "config.yaml").write_text(yaml.safe_dump(cfg))
    js = tmp_path / "u.json"
    assert eval_cli.main(["--policy", str(uncut), "--episodes", "1", "--results", str(js), "--trajopt-budget", "0",
                          "--no-robustness"]) == 0
    share = json.loads(js.read_text())["policy"]["out_of_band_power"]
    assert 1e-3 < share < 1.0
    assert f"policy {100 * share:.3g} %" in capsys.readouterr().out


def test_json_flag_prints_one_object(run_dir, capsys):
    assert eval_cli.main(["--policy", str(run_dir), "--episodes", "1", "--trajopt-budget", "0",
                          "--no-robustness", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)  # nothing else on stdout
    assert res["episodes"] == 1 and res["policy"]["closed_loop"]["speed_m_s"]["n"] == 1


def test_output_that_is_a_folder_is_refused_before_evaluating(run_dir, tmp_path, capsys):
    import time

    t0 = time.perf_counter()
    assert eval_cli.main(["--policy", str(run_dir), "--results", str(tmp_path)]) == 2  # issue 10: --json DIR
    assert "is a folder" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 20  # refused up front, not after minutes of evaluation


def test_an_exported_waveform_must_end_in_csv(run_dir, tmp_path, capsys):
    """worm-sim --waveform and synth --drive read .csv only: an export they cannot read is refused first."""
    assert eval_cli.main(["--policy", str(run_dir), "--export-waveform", str(tmp_path / "w.txt")]) == 2
    assert "a waveform file ends in .csv" in capsys.readouterr().err and not (tmp_path / "w.txt").exists()


@pytest.mark.parametrize("config", ["", "algo: sac\n", "{{{", "a: 1\na: 2\n"])
def test_bad_config_yaml_is_one_line(tmp_path, capsys, config):
    (tmp_path / "config.yaml").write_text(config)
    (tmp_path / "model.zip").write_bytes(b"")
    assert eval_cli.main(["--policy", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "config.yaml" in err[0]


def test_a_typo_d_env_key_in_config_yaml_is_one_line(run_dir, tmp_path, capsys):
    """`n_knot:` for `n_knots:` was a TypeError traceback from the env (a new-user pass)."""
    text = (run_dir / "config.yaml").read_text()
    assert "  n_knots:" in text
    (tmp_path / "config.yaml").write_text(text.replace("  n_knots:", "  n_knot:"))
    (tmp_path / "model.zip").write_bytes((run_dir / "model.zip").read_bytes())
    assert eval_cli.main(["--policy", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown env option(s) ['n_knot']" in err[0] and "config.yaml" in err[0]


def test_broken_model_is_one_line(run_dir, tmp_path, capsys):
    (tmp_path / "config.yaml").write_text((run_dir / "config.yaml").read_text())
    (tmp_path / "model.zip").write_bytes((run_dir / "model.zip").read_bytes()[:500])
    assert eval_cli.main(["--policy", str(tmp_path)]) == 2
    assert "model.zip" in capsys.readouterr().err


def test_t_quantile_interval():
    from scipy import stats

    r = eval_cli.ci95([1.0, 2.0, 3.0])
    half = stats.t.ppf(0.975, 2) * 1.0 / 3 ** 0.5  # 4.30 for 2 dof, not the normal 1.96
    assert r["ci95"] == pytest.approx([2.0 - half, 2.0 + half])


def _reversed(machine):
    """The machine with its bristles the other way round: every drive crawls backward."""
    f = machine.flat
    swap = {f"bristles.{a}_{d}": f[f"bristles.{a}_{o}"] for a in ("static", "kinetic")
            for d, o in (("fwd", "bwd"), ("bwd", "fwd"))}
    return machine.with_values(swap)


def test_machine_rows_for_calibrated_and_true_machines(run_dir, tmp_path, capsys):
    from worm_env.config import load_machine, save_machine
    from worm_pipe.agents.baselines import best_tuned, evaluate_table

    nominal = load_machine("round")
    cal = nominal.with_values({"terms.bristle_compliance.stiffness": 3e4, "m1": 0.0055})
    true = _reversed(nominal)
    save_machine(cal, tmp_path / "calibrated.yaml")
    save_machine(true, tmp_path / "true.yaml")
    js = tmp_path / "e.json"
    assert eval_cli.main(["--policy", str(run_dir), "--episodes", "1", "--trajopt-budget", "0", "--no-robustness",
                          "--calibrated", str(tmp_path / "calibrated.yaml"), "--true", str(tmp_path / "true.yaml"),
                          "--results", str(js)]) == 0
    printed = capsys.readouterr().out
    res = json.loads(js.read_text())
    rows = res["machines"]
    assert list(rows) == ["nominal", "calibrated", "true"]
    assert rows["calibrated"]["file"] == str(tmp_path / "calibrated.yaml") and "file" not in rows["nominal"]
    table, freq = res["waveform"]["table_v"], res["waveform"]["frequency_hz"]
    # the calibrated row: the policy's drive and the sine tuned on THAT machine, by direct calls
    direct_sine = best_tuned(load_machine(tmp_path / "calibrated.yaml"), "sine")
    assert rows["calibrated"]["sine_tuned"]["reward_speed_m_s"] == pytest.approx(direct_sine["reward_speed_m_s"])
    assert rows["calibrated"]["policy_reward_speed_m_s"] == pytest.approx(
        evaluate_table(cal, table, freq)["reward_speed_m_s"])
    assert rows["nominal"]["sine_tuned"]["reward_speed_m_s"] == res["baselines"]["sine_best_tuned"]["reward_speed_m_s"]
    for row in rows.values():
        pol, sine = row["policy_reward_speed_m_s"], row["sine_tuned"]["reward_speed_m_s"]
        if pol > 0 and sine > 0:
            assert row["ratio"] == pytest.approx(pol / sine) and row["ratio_note"] == ""
        else:
            assert row["ratio"] is None and "<= 0" in row["ratio_note"]
    # bristles the other way round: both go backward, so the row gives no ratio and says why
    assert rows["true"]["policy_reward_speed_m_s"] < 0 and rows["true"]["sine_tuned"]["reward_speed_m_s"] < 0
    assert rows["true"]["ratio"] is None
    true_line = next(line for line in printed.splitlines() if line.startswith("true "))
    assert "n/a (both speeds <= 0" in true_line
    # every result carries the band; the sines are tuned inside each machine's own band
    from worm_env.trusted import trusted_band_hz

    for name, m in (("nominal", nominal), ("calibrated", cal), ("true", true)):
        lo, hi = trusted_band_hz(m.flat, m.bristle_type)
        assert rows[name]["trusted_band_hz"] == [lo, hi]
        assert lo <= rows[name]["sine_tuned"]["frequency_hz"] <= hi
        assert rows[name]["policy_in_band"] == (lo <= freq <= hi)
    assert res["trusted_band_hz"] == rows["nominal"]["trusted_band_hz"]
    lo, hi = res["trusted_band_hz"]
    drives = {"policy": res["policy"], **res["baselines"]}
    assert res["outside_trusted_band"] == [k for k, d in drives.items() if not lo <= d["frequency_hz"] <= hi]
    assert "sine_best_tuned" not in res["outside_trusted_band"]
    assert "trusted band of round" in printed


def test_bad_calibrated_file_is_refused_before_evaluating(run_dir, tmp_path, capsys):
    (tmp_path / "cal.yaml").write_text("m1: [1, 2]\n")
    assert eval_cli.main(["--policy", str(run_dir), "--calibrated", str(tmp_path / "cal.yaml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cal.yaml" in err[0]
    assert eval_cli.main(["--policy", str(run_dir), "--true", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err


class _Square:
    """A stand-in voltage-mode policy: a full-swing square command, `half` control steps a half period."""

    def __init__(self, half: int):
        self.i, self.half = 0, half

    def predict(self, obs, deterministic=True):
        import numpy as np

        a = np.array([1.0 if (self.i // self.half) % 2 == 0 else -1.0], np.float32)
        self.i += 1
        return a, None


@pytest.mark.parametrize("half, slow", [(25, False), (5, True)])  # 400 Hz and 2 kHz at 20 kHz
def test_a_filtered_voltage_policy_is_scored_as_the_stack_receives_its_command(half, slow):
    """worm-eval replays one period of a voltage-mode policy open loop: through the env's command
    filter, as the env played it. Replayed raw, a 2 kHz square command scored 23 mm/s where the
    filtered env it ran in crawled at 0.7 mm/s; now the replay and the env agree."""
    from types import SimpleNamespace

    from worm_env.core import resolve_options

    opts = resolve_options(machine="seed", action_mode="voltage", control_rate_hz=20000.0, max_episode_steps=2000)
    args = SimpleNamespace(episodes=1, seed=0)
    policy, *_ = eval_cli._policy_result(args, {"algo": "sac", "env": opts}, _Square(half), None)
    closed = policy["closed_loop"]["speed_m_s"]["mean"]
    if slow:
        assert abs(policy["speed_m_s"]) < 0.002 and abs(closed) < 0.002
    else:
        assert policy["speed_m_s"] == pytest.approx(closed, rel=0.03) and closed > 0.005  # raw: 14 % off


class _Hold:
    """A stand-in voltage-mode policy that holds one command."""

    def predict(self, obs, deterministic=True):
        import numpy as np

        return np.array([1.0], np.float32), None


def test_a_held_command_does_not_crawl_in_the_closed_loop_reading():
    """A held command's settled speed is 0. worm-eval's closed-loop reading skips a voltage-mode
    episode's first half (its settling): after the first step alone, the filter's ringing read 2.5 mm/s."""
    from types import SimpleNamespace

    from worm_env.core import resolve_options

    opts = resolve_options(machine="seed", action_mode="voltage", max_episode_steps=400)
    policy, *_ = eval_cli._policy_result(SimpleNamespace(episodes=1, seed=0), {"algo": "sac", "env": opts}, _Hold(),
                                         None)
    assert abs(policy["closed_loop"]["speed_m_s"]["mean"]) < 1e-5


def test_a_filtered_policy_s_machine_rows_tune_their_sines_through_its_filter():
    """A row says what the policy is worth where the sine had the same chance: through the policy's
    own hold and filter, the sine tuned on that machine is slower than without them."""
    from worm_env.command_filter import CommandFilter
    from worm_env.config import load_machine
    from worm_env.waveforms import shape_table
    from worm_pipe.agents.baselines import best_tuned

    m = load_machine("seed")
    filt = CommandFilter(524.1, 5e-5)
    table = shape_table("sine", 0.0, 150.0)
    rows = eval_cli.machine_rows({"true": m}, table, 400.0, 1.0, None, filt)
    expected = best_tuned(m, "sine", command_filter=filt)["reward_speed_m_s"]
    assert rows["true"]["sine_tuned"]["reward_speed_m_s"] == pytest.approx(expected, rel=1e-12)
    assert expected < 0.9 * best_tuned(m, "sine")["reward_speed_m_s"]
