"""Reading user files safely: the one place that turns a bad path or a bad file into an InputError.

Every reader of a user's file (machine YAML, env and train configs, waveform CSV, measured runs,
run folders) goes through `read_text` or `load_yaml`, so a folder, a binary file, a non-UTF-8 file,
an empty name or a huge file is one clear line (exit 2), never a traceback. YAML is read with a
SafeLoader that refuses duplicate keys (PyYAML would silently keep the last value). A leaf module:
imports only the standard library, PyYAML and `worm_env.errors` (no JAX: commands parse and check
their arguments before JAX starts).
"""

from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml

from worm_env.errors import InputError

MAX_TEXT_BYTES = 200 * 2**20  # a config, a waveform or a measured run larger than this is not one


@contextmanager
def atomic_path(path: str | Path, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary file beside `path` to write; renamed onto `path` when the block ends without an
    error, removed otherwise (never a half-written file). It gets the mode `open()` would give under
    the umask: mkstemp's 0600 would hide a lab's shared results from colleagues."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    mask = os.umask(0)
    os.umask(mask)
    try:
        os.chmod(tmp, 0o666 & ~mask)
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


def exists(path: str | Path) -> bool:
    """`Path.exists` that says False, instead of raising, for a name the OS cannot even look up."""
    try:
        return "\x00" not in str(path) and Path(path).exists()
    except (OSError, ValueError):
        return False


def read_text(path: str | Path, what: str = "file", error: type[InputError] = InputError,
              max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of `path`, or `error` naming the path and what is wrong with it."""
    if str(path).strip() == "":
        raise error(f"{what}: empty path")
    p = Path(path)
    if not exists(p):
        raise error(f"{p}: no such file; expected {_article(what)} {what}")
    if p.is_dir():
        raise error(f"{p}: is a folder; expected {_article(what)} {what}")
    try:
        size = p.stat().st_size
        if size > max_bytes:
            raise error(f"{p}: {size / 2**20:.0f} MiB is too large for a {what} (limit {max_bytes / 2**20:.0f} MiB)")
        data = p.read_bytes()
    except OSError as exc:
        raise error(f"{p}: cannot read {what}: {exc.strerror or exc}") from None
    if b"\x00" in data[:8192]:
        raise error(f"{p}: binary file; expected a text {what}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start}); "
                    f"expected {_article(what)} {what}") from None


class UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader, except that a key given twice in one mapping is an error."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=deep)
                try:
                    hash(key)
                except TypeError:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"unhashable key {key!r}", key_node.start_mark) from None
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r} (first on line {seen[key] + 1}, again on line "
                        f"{key_node.start_mark.line + 1})", key_node.start_mark)
                seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep=deep)


UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, UniqueKeyLoader.construct_mapping)
# YAML 1.1 (PyYAML) reads 1e-3 and 5.0e7 (no dot, or no exponent sign) as strings; YAML 1.2 and every
# user mean numbers. The second float pattern below takes what the first misses; ints are untouched.
UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def parse_yaml(text: str, source: str = "<yaml>", error: type[InputError] = InputError) -> Any:
    """YAML text -> Python object (duplicate keys refused), or `error` with the first line of the reason."""
    try:
        return yaml.load(text, Loader=UniqueKeyLoader)  # a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise error(f"{source}: not valid YAML: {' '.join(str(exc).split())}") from None
    except RecursionError:
        raise error(f"{source}: not valid YAML: nested too deeply") from None


def load_yaml(path: str | Path, what: str = "YAML file", error: type[InputError] = InputError) -> Any:
    """Read and parse a YAML file with `read_text` and `parse_yaml`."""
    return parse_yaml(read_text(path, what, error), str(path), error)


def _article(noun: str) -> str:
    """'a' or 'an' before ``noun`` (by its first letter: "an env config", "a machine config")."""
    return "an" if noun[:1].lower() in "aeiou" else "a"
