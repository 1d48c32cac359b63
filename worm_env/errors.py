"""The project's one error family for bad user input (a leaf module: imports nothing).

Every command catches :class:`InputError` (and only it) at its top, prints one line and exits 2;
any other exception is a bug and keeps its traceback. The specific errors of each layer
(``ConfigError``, ``WaveformError``, ``EnvOptionError``, dataset errors, ...) subclass it, so a
caller can catch one class, and property tests can check that arbitrary input gives either a
valid object or an ``InputError``, never another exception.
"""

from __future__ import annotations

EXIT_USAGE = 2


class InputError(ValueError):
    """Bad user input (a path, a file's content, an option's value): one clear line, exit 2."""


def one_line(exc: BaseException) -> str:
    """The message of `exc` folded onto one line (what every command prints before exit 2)."""
    return " ".join(str(exc).split())
