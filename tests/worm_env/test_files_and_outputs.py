"""User files read as users mean them; outputs refused before any work when they cannot be written."""

import os
import stat
import sys

import pytest

from worm_env.cli_common import check_out_folder, check_output_file
from worm_env.errors import InputError
from worm_env.files import parse_yaml
from worm_env.measured_run import atomic_write_text


def test_exponent_numbers_are_numbers_and_quoted_ones_strings():
    got = parse_yaml('a: 1e-3\nb: 5.0e7\nc: 5.0e+7\nd: 12\ne: -2E-4\nf: "1e-3"\ng: 1e3x\nh: .5e2')
    assert got == {"a": 1e-3, "b": 5.0e7, "c": 5.0e7, "d": 12, "e": -2e-4, "f": "1e-3", "g": "1e3x", "h": 50.0}
    assert isinstance(got["d"], int)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
def test_a_folder_where_nothing_can_be_created_is_refused_before_work():
    """os.access says yes to root on /proc; the check must really try."""
    with pytest.raises(InputError, match="not writable"):
        check_out_folder("/proc/worm_out", "--out", marker="report.json")
    with pytest.raises(InputError, match="not writable"):
        check_output_file("/proc/trace.csv", "--trace")


def test_a_run_folder_under_a_file_is_refused_by_its_own_name(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError) as e:
        check_out_folder(tmp_path / "afile" / "run", "--out", marker="report.json")
    assert str(e.value) == f"--out: {tmp_path / 'afile'} is a file, so {tmp_path / 'afile' / 'run'} cannot be created"


def test_written_files_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert not list(tmp_path.glob(".a.txt.*"))  # no temporary file left


@pytest.mark.parametrize("argv", [
    ["worm_env.sim_cli", "--machine", "hexagonal"],
    ["worm_pipe.train.cli", "--algo", "sac", "--out", "OUT", "--machine", "hexagonal"],
    ["worm_pipe.eval.cli", "--policy", "OUT", "--true", "hexagonal"],
])
def test_an_unknown_machine_is_refused_before_jax_loads(tmp_path, argv):
    """A preset name that does not exist is argparse's one line and exit 2, with JAX never imported
    (`worm_env.cli_common.machine_spec`)."""
    import subprocess

    module, *args = [a.replace("OUT", str(tmp_path / "run")) for a in argv]
    code = (f"import sys\nfrom {module} import main\nrc = main({args!r})\n"
            "print('exit', rc, 'jax' in sys.modules)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.stdout.split()[-3:] == ["exit", "2", "False"], (res.stdout, res.stderr)
    assert "hexagonal: no such machine file or preset" in res.stderr and res.stderr.count("\n") == 1
    assert not (tmp_path / "run").exists()


def test_a_machine_file_is_recorded_by_its_absolute_path(tmp_path, monkeypatch):
    """`machine_spec` keeps a preset's name and turns a file into its absolute path, so a run folder
    that records it works from any working directory (a new user's audit, session 24)."""
    from worm_env.cli_common import machine_spec

    (tmp_path / "mine.yaml").write_text("name: mine\n")
    monkeypatch.chdir(tmp_path)
    assert machine_spec("mine.yaml") == str(tmp_path / "mine.yaml")
    assert machine_spec("./mine.yaml") == str(tmp_path / "mine.yaml")
    assert machine_spec("seed") == "seed"


@pytest.mark.parametrize("name,magic", [("p.pdf", b"%PDF"), ("p.svg", b"<?xml"), ("p.png", b"\x89PNG"),
                                        ("p.plot", b"\x89PNG")])
def test_a_figure_is_written_in_the_format_its_suffix_names(tmp_path, name, magic):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from worm_env.cli_common import save_figure

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    save_figure(fig, tmp_path / name)
    plt.close(fig)
    assert (tmp_path / name).read_bytes().startswith(magic)
    assert [p.name for p in tmp_path.iterdir()] == [name]  # no temporary file left


@pytest.mark.parametrize("argv,needle", [
    (["--noise", "-1e-8", "--trace", "T"], "argument --noise: must be >= 0, got -1e-8"),
    (["--freq", "-.5e2"], "argument --freq: must be positive, got -.5e2"),
    (["--freq", "inf"], "argument --freq: must be a finite number, got inf"),
])
def test_a_negative_or_infinite_number_is_named_as_such(tmp_path, capsys, argv, needle):
    """`-1e-8` is a negative number, not an unknown option ("expected one argument" was the message)."""
    from worm_env.sim_cli import main

    argv = [a.replace("T", str(tmp_path / "t")) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


@pytest.mark.parametrize("argv", [
    ["worm_env.sim_cli", "--seed", "SEED", "--trace", "OUT"],
    ["worm_pipe.sysid.cli", "synth", "--effect", "none", "--out", "OUT", "--seed", "SEED"],
    ["worm_pipe.train.cli", "--algo", "sac", "--out", "OUT", "--seed", "SEED"],
    ["worm_pipe.eval.cli", "--policy", "OUT", "--seed", "SEED"],
    ["worm_pipe.design.cli", "DATA", "--out", "OUT", "--seed", "SEED"],
])
@pytest.mark.parametrize("seed,needle", [("-3", "must be >= 0, got -3"),
                                         (str(2**32), "must be at most 2**32 - 1 = 4294967295, got 4294967296")])
def test_a_seed_outside_what_numpy_and_jax_take_is_one_line_before_any_work(tmp_path, capsys, argv, seed, needle):
    """NumPy, Gymnasium and JAX refuse seeds outside 0 .. 2**32 - 1 with a traceback, after work began
    (`worm_env.cli_common.seed_value`)."""
    import importlib

    module, *args = argv
    args = [a.replace("OUT", str(tmp_path / "o")).replace("DATA", str(tmp_path)).replace("SEED", seed)
            for a in args]
    assert importlib.import_module(module).main(args) == 2
    err = capsys.readouterr().err
    assert f"argument --seed: {needle}" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_clear_folder_removes_what_the_command_writes_and_keeps_the_rest(tmp_path):
    from worm_env.cli_common import clear_folder

    for name in ("report.json", "calibrated_draws.yaml", "plot.png", "notes.txt"):
        (tmp_path / name).write_text("x")
    (tmp_path / "identify").mkdir()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "f").write_text("x")
    clear_folder(tmp_path, ("report.json", "calibrated*.yaml", "*.png", "identify"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine", "notes.txt"]
    clear_folder(tmp_path)  # no patterns: the whole folder is the run's
    assert list(tmp_path.iterdir()) == []
