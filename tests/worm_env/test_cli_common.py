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


@pytest.mark.parametrize("where", ["gc_callback", "__del__"])
def test_an_interrupt_where_python_ignores_exceptions_is_delivered_again(where, capsys):
    """A SIGINT whose handler ran inside a gc callback (or a ``__del__``) raised KeyboardInterrupt there,
    Python printed "Exception ignored" and dropped it, and the command ran on to exit 0 (the worm-sweep
    Ctrl-C test, CI session 33). The handler now sends the signal again once outside."""
    import gc
    import signal
    import sys
    import time

    from worm_env import cli_common

    fired: list[int] = []

    def cb(phase, info):  # the signal arrives while the collector runs this callback
        if phase == "start" and not fired:
            fired.append(1)
            cli_common._raise_interrupt(signal.SIGINT, sys._getframe())

    class Dying:
        def __del__(self):  # ... or while an object is finalised
            if not fired:
                fired.append(1)
                cli_common._raise_interrupt(signal.SIGINT, sys._getframe())

    def body() -> int:
        if where == "gc_callback":
            gc.callbacks.append(cb)
            try:
                gc.collect()
            finally:
                gc.callbacks.remove(cb)
        else:
            Dying()  # finalised at once: CPython's reference count
        for _ in range(300):  # 3 s: the interrupt comes back long before
            time.sleep(0.01)
        return 0

    assert cli_common.run_main("prog", body) == cli_common.EXIT_INTERRUPTED
    assert fired and "prog: interrupted" in capsys.readouterr().err
