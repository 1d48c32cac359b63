"""What every command shares: the common flags, the one-line error exit, Ctrl-C, safe output paths.

Conventions (README "What each command refuses, and why"):

- ``--json``: print exactly one JSON object (the command's result) on stdout and nothing else there;
  human-readable lines, progress bars and notices go to stderr. Files are written by options that
  name them (``--out``, ``--results``, ``--trace``, ...), never by ``--json``.
- ``-v/--verbose``: more detail on stderr (repeat for more). ``--no-progress``: no tqdm bar.
- ``--overwrite``: allow replacing existing outputs (a run folder is cleared first, so nothing of the
  old run is left beside the new one). Without it, an existing output is refused before any work.
- Bad input: ``worm_env.errors.InputError`` -> ``<prog>: error: <one line>``, exit 2. Ctrl-C or
  SIGTERM -> ``<prog>: interrupted``, exit 130.

A leaf module (standard library, `worm_env.errors` and `worm_env.compile_cache` only), so a command
can parse and check its arguments before JAX, torch or SB3 are imported.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from worm_env.compile_cache import enable as enable_compile_cache
from worm_env.errors import EXIT_USAGE, InputError, one_line
from worm_env.files import atomic_path

EXIT_INTERRUPTED = 130


def add_common_flags(p: argparse.ArgumentParser, *, json_flag: bool = True, progress: bool = True,
                     overwrite: bool = False) -> None:
    """The flags every command spells the same way."""
    p.add_argument("-v", "--verbose", action="count", default=0, help="more detail on stderr (repeatable)")
    if json_flag:
        p.add_argument("--json", action="store_true",
                       help="print one JSON object (the result) on stdout and nothing else there")
    if progress:
        p.add_argument("--no-progress", action="store_true", help="no progress bar (tqdm, on stderr)")
    if overwrite:
        p.add_argument("--overwrite", action="store_true",
                       help="replace existing outputs (default: refuse to touch them)")


class Parser(argparse.ArgumentParser):
    """argparse, except that a usage error is one line (`prog: error: ... (see --help)`), exit 2, and a
    negative number in exponent form (`--noise -1e-8`) is a value, not an unknown option."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {one_line(message)} (see --help)\n")


def _number(text: str, kind: type):
    if kind is int:
        try:
            return int(text)
        except ValueError:
            value = float(text)  # "2e8" is the whole number meant
            if value != int(value):
                raise ValueError(text) from None
            return int(value)
    return kind(text)


def path_arg(text: str) -> Path:
    """An argparse `type` for a path: an empty one is argparse's exit 2 (``Path("")`` is the current
    folder, so `--out ""` used to write there)."""
    if text.strip() == "":
        raise argparse.ArgumentTypeError("empty path")
    return Path(text)


def positive(kind: type = int, allow_zero: bool = False) -> Callable[[str], float]:
    """An argparse `type` for a finite positive number (or >= 0): a bad value is argparse's exit 2."""

    def parse(text: str):
        try:
            value = _number(text, kind)
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(
                f"expected a {'whole ' if kind is int else ''}number, got {text!r}") from None
        if value != value or value in (float("inf"), float("-inf")):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
        if not (value >= 0 if allow_zero else value > 0):
            raise argparse.ArgumentTypeError(f"must be {'>= 0' if allow_zero else 'positive'}, got {text}")
        return value

    parse.__name__ = f"positive {kind.__name__}"
    return parse


#: Seeds are whole numbers in 0 .. 2**32 - 1: what NumPy, Gymnasium and JAX's PRNG keys all accept.
MAX_SEED = 2**32 - 1


def seed_value(text: str) -> int:
    """An argparse `type` for a random seed (0 .. 2**32 - 1): NumPy, Gymnasium and JAX refuse the rest,
    with a traceback after the work has started (a huge seed failed 24 s into worm-design)."""
    value = positive(int, allow_zero=True)(text)
    if value > MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be at most 2**32 - 1 = {MAX_SEED}, got {text}")
    return value


seed_value.__name__ = "seed"


def machine_spec(text: str) -> str:
    """An argparse `type` for a machine option: a shipped preset's name or an existing file, checked
    before JAX loads (the YAML itself is validated by `worm_env.config.load_machine`, after it).

    A file comes back as its absolute path: a run folder that records the machine (worm-train's
    config.yaml) then names the same file from any working directory (a relative path broke
    worm-eval and --resume run from elsewhere)."""
    from worm_env.resources import shipped_names

    presets = shipped_names("machine")
    if text.strip() == "":
        raise argparse.ArgumentTypeError(f"empty name; expected a preset {presets} or a machine YAML file")
    if text in presets:
        return text
    if Path(text).is_file():
        return str(Path(text).resolve())
    what = "is a folder, not a machine YAML file" if Path(text).is_dir() else "no such machine file or preset"
    raise argparse.ArgumentTypeError(f"{text}: {what}; presets are {presets}")


machine_spec.__name__ = "machine"


def run_main(prog: str, fn: Callable[[], int]) -> int:
    """Run a command body: InputError -> one line + exit 2; Ctrl-C / SIGTERM -> one line + exit 130."""
    try:
        with interruptible():
            return fn()
    except InputError as exc:
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `... --json | head`: the reader left; not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def cli_main(prog: str, parser: argparse.ArgumentParser, body: Callable[[argparse.Namespace], int],
             argv: Sequence[str] | None, compile_cache: bool = True,
             prog_of: Callable[[argparse.Namespace], str] | None = None) -> int:
    """Parse (before anything heavy is imported), then `run_main` the body; returns the exit status
    (argparse's own exits, --help included, become return values too). ``compile_cache``: JAX's
    persistent compilation cache on for the body (`worm_env.compile_cache`; off for benchmarks that
    time compiles). ``prog_of``: the prefix of the body's errors from the parsed arguments (a
    subcommand's, so that they read like argparse's own)."""
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    if compile_cache:
        enable_compile_cache()
    return run_main(prog_of(args) if prog_of else prog, lambda: body(args))


REDELIVER_S = 0.01  # how soon an interrupt that Python dropped is sent again


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(signum)


def _redeliver_dropped(hook):
    """``sys.unraisablehook`` that sends a dropped interrupt again instead of printing it.

    An exception raised in a garbage-collector callback, a ``__del__`` or a weakref callback is printed
    ("Exception ignored in: <function _xla_gc_callback ...>") and dropped. The worm-sweep Ctrl-C test
    saw it once (CI, session 33), and the sweep ran on to exit 0. Sent again a moment later, the signal
    lands where it is raised."""

    def handle(unraisable) -> None:
        exc = unraisable.exc_value
        if isinstance(exc, KeyboardInterrupt):
            import threading

            signum = exc.args[0] if exc.args and isinstance(exc.args[0], int) else signal.SIGINT
            threading.Timer(REDELIVER_S, os.kill, (os.getpid(), signum)).start()
            return
        hook(unraisable)

    return handle


def reclaim_interrupts() -> None:
    """Ctrl-C and SIGTERM raise KeyboardInterrupt again after a library took them over (`ray.init`
    installs its own SIGTERM handler, which printed a crash dump and exited 1 instead of run_main's
    `<prog>: interrupted`, exit 130)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _raise_interrupt)


@contextmanager
def interruptible() -> Iterator[None]:
    """Ctrl-C and SIGTERM raise KeyboardInterrupt inside the block, even where SIGINT was inherited as
    ignored (a shell's background job, a test runner's worker): a long command must always be
    stoppable. One that Python drops (raised in a gc callback) is sent again (:func:`_redeliver_dropped`)."""
    old = {sig: signal.signal(sig, _raise_interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    old_hook, sys.unraisablehook = sys.unraisablehook, _redeliver_dropped(sys.unraisablehook)
    try:
        yield
    finally:
        sys.unraisablehook = old_hook
        for sig, h in old.items():
            signal.signal(sig, h)


def print_json(obj) -> None:
    print(json.dumps(obj))


def check_output_file(path: str | Path | None, option: str, overwrite: bool = False) -> Path | None:
    """Refuse, before any work, an output file that cannot be written or would replace another."""
    if path is None:
        return None
    if str(path).strip() == "":
        raise InputError(f"{option}: empty path")
    p = Path(path)
    if "\x00" in str(path):
        raise InputError(f"{option}: {path!r} is not a valid path")
    if p.is_dir():
        raise InputError(f"{option}: {p} is a folder; expected a file name")
    if p.exists() and not overwrite:
        raise InputError(f"{option}: {p} exists; pass --overwrite to replace it")
    _check_parent(p, option)
    return p


def _check_parent(p: Path, option: str) -> None:
    check_folder_creatable(p.parent, option, shown=p)


def check_folder_creatable(folder: str | Path, option: str, shown: Path | None = None) -> None:
    """Refuse, before any work, a folder that cannot be made or written: its nearest existing ancestor
    (itself, if it exists) must be a writable folder. ``shown``: the path the message names."""
    folder = Path(folder)
    shown = folder if shown is None else shown
    for parent in (folder, *folder.parents):
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{option}: {parent} is a file, so {shown} cannot be created")
            if not _can_create_in(parent):
                raise InputError(f"{option}: {parent} is not writable")
            return


def _can_create_in(folder: Path) -> bool:
    """Whether a file can really be made there (os.access would say yes to root, even on /proc)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".write-check.")
    except OSError:
        return False
    os.close(fd)
    Path(tmp).unlink(missing_ok=True)
    return True


def check_out_folder(out: str | Path, option: str, *, marker: str | tuple[str, ...], resume: bool = False,
                     overwrite: bool = False, resumable: bool = False) -> Path:
    """A run folder that may be written: new, empty, or a run of ours (`marker` inside; any of several
    names) with --resume / --overwrite. A non-empty folder that is not such a run is never written into."""
    if str(out).strip() == "":
        raise InputError(f"{option}: empty path")
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise InputError(f"{option}: {p} is a file; expected a run folder")
    check_folder_creatable(p, option)
    if resume and overwrite:
        raise InputError(f"{option}: --resume and --overwrite exclude each other")
    contents = sorted(q.name for q in p.iterdir()) if p.is_dir() else []
    markers = (marker,) if isinstance(marker, str) else marker
    marker = next((m for m in markers if m in contents), markers[0])
    if resume:
        if marker not in contents:
            raise InputError(f"--resume: {p / marker} does not exist; nothing to resume")
        return p
    if not contents:
        return p
    if marker not in contents:
        shown = ", ".join(contents[:5]) + (" ..." if len(contents) > 5 else "")
        raise InputError(f"{option}: {p} is not empty and holds no run of this command ({' or '.join(markers)} "
                         f"is missing; it has {shown}); choose a new or empty folder")
    if not overwrite:
        how = "--resume to continue it or --overwrite" if resumable else "--overwrite"
        raise InputError(f"{option}: {p} holds another run ({marker}); pass {how} to replace it")
    return p


def clear_folder(p: Path, ours: tuple[str, ...] | None = None) -> None:
    """Remove the old run inside a run folder (called only after --overwrite was checked). ``ours``: the
    glob patterns of what the command writes; only those entries go, the user's own files stay (None:
    everything goes, for commands whose folder holds nothing else, as worm-train's)."""
    import shutil
    from fnmatch import fnmatch

    for q in p.iterdir():
        if ours is not None and not any(fnmatch(q.name, pat) for pat in ours):
            continue
        if q.is_dir() and not q.is_symlink():
            shutil.rmtree(q)
        else:
            q.unlink()


def save_figure(fig, path: str | Path, dpi: int = 110) -> None:
    """Save a figure atomically (a temporary file beside `path`, then a rename), in the format its
    suffix names where matplotlib writes it (`.pdf`, `.svg`, ...), else PNG."""
    fmt = Path(path).suffix.lower().lstrip(".")
    if fmt not in fig.canvas.get_supported_filetypes():
        fmt = "png"
    with atomic_path(path, suffix=f".{fmt}") as tmp:
        fig.savefig(tmp, dpi=dpi, format=fmt)
