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
