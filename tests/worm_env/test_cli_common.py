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


@pytest.mark.parametrize("where", ["gc_callback", "__del__", "weakref_callback"])
def test_an_interrupt_where_python_drops_exceptions_is_delivered_again(where, capsys):
    """A SIGINT whose handler ran inside a gc callback (a ``__del__``, a weakref callback) raised
    KeyboardInterrupt there; Python printed "Exception ignored" and dropped it, and the command ran on
    to exit 0 (the worm-sweep Ctrl-C test, CI session 33). run_main's unraisable hook sends it again."""
    import gc
    import signal
    import time
    import weakref

    from worm_env import cli_common

    fired: list[int] = []

    def interrupt_here(*_):  # as if the signal arrived while this ran
        if not fired:
            fired.append(1)
            cli_common._raise_interrupt(signal.SIGINT, None)

    class Dying:
        def __del__(self):
            interrupt_here()

    class Referent:
        pass

    def body() -> int:
        if where == "gc_callback":
            gc.callbacks.append(interrupt_here)
            try:
                gc.collect()
            finally:
                gc.callbacks.remove(interrupt_here)
        elif where == "__del__":
            Dying()  # finalised at once (CPython's reference count)
        else:
            obj = Referent()
            ref = weakref.ref(obj, interrupt_here)
            del obj
            assert ref() is None
        for _ in range(300):  # 3 s: the interrupt comes back long before
            time.sleep(0.01)
        return 0

    assert cli_common.run_main("prog", body) == cli_common.EXIT_INTERRUPTED
    assert fired and "prog: interrupted" in capsys.readouterr().err
