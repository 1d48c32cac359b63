"""The one writer of the measured-run format (docs/formats.md, measured runs): ``<stem>.csv`` + ``<stem>.json``.

Used by everything that produces runs (``worm-sim --trace``, ``worm-sysid synth``), so that the
files the project writes are the files its reader accepts. Both files are written atomically
(a temporary file in the same folder, then a rename): a crash never leaves half a run.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from worm_env.files import atomic_path

FIRST_COLUMNS = ("t", "voltage", "x1", "x2")
FORMATS = {"t": "{:.9e}", "voltage": "{:.6f}", "x1": "{:.10e}", "x2": "{:.10e}"}
DEFAULT_FORMAT = "{:.6e}"


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write `text` to `path` via a temporary file and a rename (never a half-written file)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8", newline="")
    return Path(path)


def _cell(fmt: str, value: float) -> str:
    return "" if not np.isfinite(value) else fmt.format(value)  # empty cell = missing sample


def csv_text(columns: Mapping[str, np.ndarray]) -> str:
    """CSV text of equal-length columns, `t, voltage, x1, x2` first, NaN as an empty cell."""
    names = [c for c in FIRST_COLUMNS if c in columns] + [c for c in columns if c not in FIRST_COLUMNS]
    arrays = [np.asarray(columns[c], dtype=float) for c in names]
    if len({a.shape for a in arrays}) != 1 or arrays[0].ndim != 1:
        raise ValueError(f"columns must be 1-D and of equal length, got {[a.shape for a in arrays]}")
    fmts = [FORMATS.get(c, DEFAULT_FORMAT) for c in names]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for row in zip(*arrays, strict=True):
        w.writerow([_cell(f, v) for f, v in zip(fmts, row, strict=True)])
    return buf.getvalue()


def write_run(stem: str | Path, columns: Mapping[str, np.ndarray], meta: Mapping) -> tuple[Path, Path]:
    """Write ``<stem>.csv`` (the columns) and ``<stem>.json`` (`meta`: machine, known, sensor, notes)."""
    stem = Path(stem)
    csv_path = atomic_write_text(stem.with_suffix(".csv"), csv_text(columns))
    json_path = atomic_write_text(stem.with_suffix(".json"), json.dumps(dict(meta), indent=2) + "\n")
    return csv_path, json_path
