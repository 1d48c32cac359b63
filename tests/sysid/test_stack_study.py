"""The stack study's command: a folder that is not a synth twin is one line and exit 2."""

from __future__ import annotations

import shutil

from worm_pipe.sysid import stack_study


def test_a_folder_without_its_truth_is_refused(clean, tmp_path, capsys):
    d = tmp_path / "measured"
    shutil.copytree(clean, d)
    (d / "true_machine.yaml").unlink()  # measured runs: nobody knows the truth
    assert stack_study.main([str(d)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "true_machine.yaml" in err
