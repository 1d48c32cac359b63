"""The commands' shared argument checks (`worm_env.cli_common`)."""

from __future__ import annotations

import pytest


def _mains():
    from worm_env.sim_cli import main as sim
    from worm_pipe.sweep.cli import main as sweep
    from worm_pipe.sysid.cli import main as sysid
    from worm_pipe.sysid.matrix import main as matrix

    return {
        "worm-sim paper": lambda: sim(["paper", "--out", ""]),
        "worm-sim --trace": lambda: sim(["--trace", ""]),
        "worm-sysid synth": lambda: sysid(["synth", "--effect", "none", "--out", "", "--runs", "1"]),
        "worm-sysid identify": lambda: sysid(["identify", "data", "--out", ""]),
        "worm-sysid emps": lambda: sysid(["emps", "data", "--out", ""]),
        "worm-sweep": lambda: sweep(["bristles_2x2", "--out", ""]),
        "sysid.matrix": lambda: matrix(["--out", ""]),
    }


@pytest.mark.parametrize("command", list(_mains()))
def test_an_empty_output_path_is_refused_and_nothing_is_written_here(command, tmp_path, monkeypatch, capsys):
    """`Path("")` is the current folder: `worm-sim paper --out ""` wrote its figures there and `worm-sysid
    synth --out ""` its runs (a new-user pass). Every output option now refuses an empty path."""
    monkeypatch.chdir(tmp_path)
    try:
        rc = _mains()[command]()
    except SystemExit as exc:  # a main that lets argparse exit
        rc = exc.code
    assert rc == 2
    assert "empty path" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
