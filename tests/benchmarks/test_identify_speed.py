"""`python -m worm_pipe.benchmarks.identify_speed`: refuses sizes identify would refuse, before any work.

Its timings are measured by running it and written in the README; they are never asserted here.
"""

import pytest

from worm_pipe.benchmarks.identify_speed import main


@pytest.mark.parametrize("argv", [["--runs", "1"], ["--samples", "100"]])
def test_too_small_is_refused_before_any_work(argv, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main([*argv, "--data", str(tmp_path / "twin")])
    assert e.value.code == 2 and "need --runs >= 2" in capsys.readouterr().err
    assert not (tmp_path / "twin").exists()


def test_data_that_is_a_file_is_refused_before_any_work(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(SystemExit) as e:
        main(["--data", str(tmp_path / "afile")])
    assert e.value.code == 2 and "neither a worm-sysid synth twin" in capsys.readouterr().err
    assert (tmp_path / "afile").read_text() == "x"


def test_the_cache_and_the_outputs_are_removed_after_the_timing(tmp_path, monkeypatch):
    """identify runs as a subprocess (replaced here by one that writes a report); every temporary
    folder the benchmark made is gone afterwards, and the twin given as --data is kept."""
    import json
    import tempfile
    from pathlib import Path

    from worm_pipe.benchmarks import identify_speed

    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    seen = []

    def fake_run(cmd, **kw):
        out = Path(cmd[cmd.index("--out") + 1])
        out.mkdir(parents=True)
        seen.append((out, Path(kw["env"]["WORM_PIPE_COMPILE_CACHE"])))
        assert seen[-1][1].is_dir()
        report = {"timing_s": {}, "evaluations": 1, "effect": "none", "error_before": {"rmse_m": 1e-7},
                  "error_after": {"rmse_m": 1e-7}, "noise_floor_m": 1e-8}
        (out / "report.json").write_text(json.dumps(report))
        return type("Proc", (), {"returncode": 0, "stderr": ""})()

    monkeypatch.setattr(identify_speed.subprocess, "run", fake_run)
    twin = tmp_path / "twin"
    twin.mkdir()
    (twin / "true_machine.yaml").write_text("x")
    res = identify_speed.run(twin, 2, 200, "none", 0, warm=True)
    assert res["effect"] == "none" and res["warm"]["effect"] == "none" and len(seen) == 2
    assert seen[0][1] == seen[1][1]  # the warm run reads the cache the cold one filled
    assert list(scratch.iterdir()) == [] and (twin / "true_machine.yaml").is_file()
