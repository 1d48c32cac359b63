"""JAX's persistent compilation cache for the commands: a compile paid once per machine, not per run.

Why: a fit compiles one residual + Jacobian and one simulator per model structure, and `worm-sysid
identify` meets about a dozen structures (the base model, each candidate, the pair rule's nested
models), each compiled again by every process. Measured on a 3 x 2000 tether twin (README, "Compiles
are cached"): identify 61.0 s with an empty cache, 53.7 s on it (quiet machine), 248 s and 160 s on a
busy one; at 6 x 6000 on a quiet machine no measurable gain. The executables depend only on
the model structure, the machine's constants and the runs' shapes, so a second identify of the same
folder, another twin of the same preset and size, or `worm-design` after `worm-sysid identify`
load them from disk instead (JAX checks the cache key: the program, the compile options, the
backend and jaxlib version; a hit gives the same executable, so the same numbers).

Where: ``$WORM_PIPE_COMPILE_CACHE`` when set (``off``, ``0``, ``no`` or ``false`` turns it off), else
``$XDG_CACHE_HOME/worm-pipe/jax`` (``~/.cache/worm-pipe/jax``); a ``JAX_COMPILATION_CACHE_DIR`` the
user set wins over both. At most ``MAX_BYTES`` on disk (JAX evicts the least recently used entries).
Only compiles of at least a second are kept (JAX's default threshold). The commands turn it on after
parsing their arguments (`worm_env.cli_common.cli_main`); importing this module changes nothing, and
the benchmarks that time compiles (`worm-bench`, `benchmarks.trainers`) leave it off
(`benchmarks.trainers --warm` times a cold and a warm run on a cache of its own).

A leaf module: standard library only (JAX is configured through the environment it reads when it is
imported, which the processes started from a command inherit, and directly if it is already imported).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ENV = "WORM_PIPE_COMPILE_CACHE"
OFF = ("off", "0", "no", "false")
MAX_BYTES = 1 << 30  # 1 GiB: an identify of one dataset shape writes ~30 entries of 0.2-2 MB


def cache_dir(environ=os.environ) -> Path | None:
    """The folder the commands cache compiles in, or None when turned off."""
    choice = environ.get(ENV, "").strip()
    if choice.lower() in OFF:
        return None
    if choice:
        return Path(choice).expanduser()
    base = environ.get("XDG_CACHE_HOME", "").strip() or str(Path.home() / ".cache")
    return Path(base) / "worm-pipe" / "jax"


def enable() -> Path | None:
    """Turn the cache on for this process (and the processes it starts); returns its folder, or None
    where it is turned off or the folder cannot be written (then everything compiles as before)."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):  # the user's own choice, which JAX reads itself
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    path = cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    settings = {"jax_compilation_cache_dir": str(path), "jax_compilation_cache_max_size": MAX_BYTES}
    # the environment for JAX imported later and for the processes started from here (Ray's workers)
    os.environ.update({name.upper(): str(value) for name, value in settings.items()})
    jax = sys.modules.get("jax")
    if jax is not None:  # already imported: its config has read the environment, so set it directly
        for name, value in settings.items():
            jax.config.update(name, value)
    return path
