"""Measured worm-robot runs (docs/formats.md, measured runs): load a dataset folder and validate every run.

A run is ``<stem>.csv`` (columns ``t, voltage, x1, x2``; at least one position; extra columns
kept) plus ``<stem>.json`` (``machine``, ``known``, optional ``sensor`` and ``notes``). Every
problem raises :class:`DatasetError` (an ``InputError``: one line, exit 2) naming the file, the
row or field, and what was expected.

Missing samples: an empty position cell is a missing sample. It stays NaN in ``Run.x`` and the
fit masks it; no row is ever dropped. An empty voltage cell is filled by linear interpolation
between its neighbours (the model needs a drive at every sample) and counted in
``Run.filled_voltage``, so the report can say so. A literal ``nan`` / ``inf`` is not a missing
sample but a broken value and is rejected.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from worm_env.config import ConfigError, MachineConfig, from_dict
from worm_env.errors import InputError

REQUIRED_COLUMNS = ("t", "voltage")
POSITION_COLUMNS = ("x1", "x2")
JSON_KEYS = ("machine", "known", "sensor", "notes")
SENSOR_KEYS = ("noise_std_m", "voltage_noise_std_v", "voltage_bandwidth_hz")
DT_RANGE = (1e-8, 1e-3)  # s per sample: the model's dynamics need a sensor rate of 1 kHz or more
MAX_POSITION_SPAN_M = 0.5  # a run spanning more than this is not in metres (mm or um written as m)
NOISE_RANGE = (1e-13, 1e-3)  # m
SENSOR_RANGES = {  # (lo, hi, unit) of each sensor key
    "noise_std_m": (*NOISE_RANGE, "m"),
    "voltage_noise_std_v": (0.0, 10.0, "V"),  # of the recorded voltage channel
    "voltage_bandwidth_hz": (1.0, 1e8, "Hz"),  # of the voltage channel (informative)
}
UNIFORM_TOL = 0.01  # time steps uniform within 1 %


class DatasetError(InputError):
    """A run or dataset that breaks docs/formats.md, measured runs."""


@dataclass
class Run:
    """One validated run. ``x[:, b]`` is NaN where a sample is missing or the column is absent."""

    name: str
    csv_path: Path
    json_path: Path
    t: np.ndarray
    voltage: np.ndarray
    x: np.ndarray  # (n, 2) front, rear; measured, with the sensor's offsets
    has_block: tuple[bool, bool]
    machine: MachineConfig
    known: tuple[str, ...]
    noise_std_m: float | None = None
    notes: str = ""
    sensor: dict[str, float] = field(default_factory=dict)  # the sidecar's sensor block, validated
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # extra columns, kept as read
    filled_voltage: int = 0  # empty voltage cells filled by interpolation

    @property
    def n(self) -> int:
        return int(self.t.size)

    @property
    def dt(self) -> float:
        return float(np.median(np.diff(self.t)))

    @property
    def mask(self) -> np.ndarray:
        """(n, 2) True where a position sample exists."""
        return np.isfinite(self.x)

    @property
    def missing(self) -> int:
        """Missing position samples in the blocks that were measured."""
        return int(sum((~self.mask[:, b]).sum() for b in range(2) if self.has_block[b]))


@dataclass
class Dataset:
    path: Path
    runs: list[Run]

    @property
    def machine(self) -> MachineConfig:
        return self.runs[0].machine

    @property
    def known(self) -> tuple[str, ...]:
        return self.runs[0].known

    @property
    def filled_voltage(self) -> int:
        """Empty voltage cells filled by interpolation, over every run (the report should say so)."""
        return sum(r.filled_voltage for r in self.runs)

    def run(self, name: str) -> Run:
        return next(r for r in self.runs if r.name == name)


# ----------------------------------------------------------------------------- csv


def _parse_cell(path: Path, row: int, col: str, text: str) -> float:
    s = text.strip()
    if s == "":
        return math.nan
    try:
        value = float(s)
    except ValueError:
        raise DatasetError(f"{path}: row {row}, column {col}: expected a number, got {s!r}") from None
    if not math.isfinite(value):
        raise DatasetError(
            f"{path}: row {row}, column {col}: {s!r} is not a number; leave the cell empty for a "
            "missing sample"
        )
    return value


def _read_csv(path: Path) -> tuple[list[str], dict[str, np.ndarray], dict[str, list[str]]]:
    """Header and columns; numeric columns as float arrays (NaN = empty), others as text."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    rows = list(csv.reader(text.splitlines()))
    if not rows or not any(c.strip() for c in rows[0]):
        raise DatasetError(f"{path}: empty file; expected a header row t,voltage,x1,x2")
    header = [c.strip().lstrip("\ufeff") for c in rows[0]]
    seen: set[str] = set()
    for c in header:
        _check_name_case(path, c)
        if not c:
            raise DatasetError(f"{path}: row 1 (header): empty column name")
        if c in seen:
            raise DatasetError(f"{path}: row 1 (header): column {c!r} appears twice")
        seen.add(c)
    for c in REQUIRED_COLUMNS:
        if c not in header:
            one_field = len(header) == 1 and any(sep in header[0] for sep in ";\t")
            hint = " (the header is one field: is the delimiter ';' or a tab?)" if one_field else ""
            raise DatasetError(f"{path}: row 1 (header): missing column {c!r}{hint}; expected t,voltage,x1,x2, "
                               "comma-separated")
    if not any(c in header for c in POSITION_COLUMNS):
        raise DatasetError(f"{path}: row 1 (header): no position column; expected x1 and/or x2")
    body = [(i + 2, r) for i, r in enumerate(rows[1:]) if any(c.strip() for c in r)]
    if not body:
        raise DatasetError(f"{path}: no data rows after the header")
    for line, r in body:
        if len(r) != len(header):
            raise DatasetError(f"{path}: row {line}: {len(r)} fields, expected {len(header)} ({','.join(header)})")
    numeric = set(REQUIRED_COLUMNS) | set(POSITION_COLUMNS)
    cols: dict[str, np.ndarray] = {}
    text_cols: dict[str, list[str]] = {}
    for j, name in enumerate(header):
        cells = [r[j] for _, r in body]
        if name in numeric:
            cols[name] = np.array([_parse_cell(path, line, name, r[j]) for line, r in body])
        else:
            try:  # an extra column is kept: as numbers when it holds numbers, as text otherwise
                cols[name] = np.array([float(c) if c.strip() else math.nan for c in cells])
            except ValueError:
                text_cols[name] = cells
    return header, cols, text_cols


def _check_name_case(path: Path, name: str) -> None:
    """`X1` is not `x1`: a column that differs from a known one only in case or spaces is refused
    (kept as an extra column it would leave that block silently unfitted, or a `Command` unused)."""
    from worm_pipe.sysid.voltage import COMMAND_COLUMN

    known = (*REQUIRED_COLUMNS, *POSITION_COLUMNS, COMMAND_COLUMN)
    folded = name.replace(" ", "").lower()
    if name not in known and folded in known:
        raise DatasetError(f"{path}: row 1 (header): column {name!r} is not {folded!r}; column names are "
                           "exact (case-sensitive); rename it")


def _check_time(path: Path, t: np.ndarray) -> None:
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise DatasetError(f"{path}: row {bad[0] + 2}, column t: empty; every row needs a time")
    if t.size < 2:
        raise DatasetError(f"{path}: only {t.size} row; expected a time series")
    d = np.diff(t)
    nonmono = np.flatnonzero(d <= 0)
    if nonmono.size:
        i = nonmono[0]
        raise DatasetError(
            f"{path}: row {i + 3}, column t: {t[i + 1]:.9g} s does not increase after {t[i]:.9g} s; "
            "expected strictly increasing time"
        )
    step = float(np.median(d))
    off = np.flatnonzero(np.abs(d - step) > UNIFORM_TOL * step)
    if off.size:
        i = off[0]
        change = np.flatnonzero(np.abs(d - d[0]) > UNIFORM_TOL * d[0])
        if i == 0 and change.size:  # most of the run is at another step than its start: say where it changes
            j = change[0]
            raise DatasetError(f"{path}: row {j + 3}, column t: the step changes from {d[0]:.6g} s (rows 2-{j + 2}) "
                               f"to {d[j]:.6g} s; expected uniform sampling")
        raise DatasetError(
            f"{path}: row {i + 3}, column t: step {d[i]:.6g} s differs from the median step {step:.6g} s "
            f"by more than {UNIFORM_TOL:.0%}; expected uniform sampling"
        )
    lo, hi = DT_RANGE
    if not lo <= step <= hi:
        raise DatasetError(
            f"{path}: column t: sample step {step:.6g} s is outside [{lo:g}, {hi:g}] s; expected seconds "
            "at a sensor rate of 1 kHz or more (wrong units?)"
        )


def _fill_voltage(path: Path, v: np.ndarray) -> tuple[np.ndarray, int]:
    gaps = ~np.isfinite(v)
    if not gaps.any():
        return v, 0
    if gaps.all():
        raise DatasetError(f"{path}: column voltage: every cell is empty; expected the actuator voltage")
    i = np.arange(v.size)
    out = v.copy()
    out[gaps] = np.interp(i[gaps], i[~gaps], v[~gaps])
    return out, int(gaps.sum())


STROKE_FACTOR = 50.0  # motion this many times the machine's stroke (or stroke rate) is not in metres


def _check_positions(path: Path, x: np.ndarray, has: tuple[bool, bool], cfg: MachineConfig | None = None,
                     noise: float | None = None, dt: float | None = None) -> None:
    """Every measured column has samples, spans less than MAX_POSITION_SPAN_M, keeps its digits under its
    offset, and (with a machine) moves in steps and elongations of the order of its free stroke."""
    for b, name in enumerate(POSITION_COLUMNS):
        if not has[b]:
            continue
        col = x[:, b]
        ok = np.isfinite(col)
        if not ok.any():
            raise DatasetError(f"{path}: column {name}: every cell is empty; expected positions in m")
        span = float(np.ptp(col[ok]))
        if span > MAX_POSITION_SPAN_M:
            raise DatasetError(
                f"{path}: column {name}: positions span {span:.6g} m within one run; expected metres "
                f"(a span above {MAX_POSITION_SPAN_M} m suggests mm or um; wrong units?)"
            )
        _check_offset(path, name, col[ok], noise)
    if cfg is not None and dt is not None:
        _check_stroke(path, x, has, cfg, dt)


def _check_offset(path: Path, name: str, col: np.ndarray, noise: float | None) -> None:
    """A constant offset is allowed, but not one so large that float64 has lost the motion's digits."""
    offset = float(col[0])
    resolution = float(np.spacing(abs(offset)))
    limit = 0.1 * (noise if noise else 1e-8)
    if resolution > limit:
        raise DatasetError(
            f"{path}: column {name}: offset {offset:.6g} m leaves a resolution of {resolution:.2g} m, coarser "
            f"than {limit:.2g} m (a tenth of the sensor noise); remove the offset before writing the file"
        )


def _check_stroke(path: Path, x: np.ndarray, has: tuple[bool, bool], cfg: MachineConfig, dt: float) -> None:
    """Units against the machine: the free stroke g * (v_max - v_min) sets the scale of the elongation,
    and the stroke rate g * (slew limit) the scale of the blocks' speed (mm written as m is 1000x)."""
    flat = cfg.flat
    gain = abs(flat["actuator.gain"])
    stroke = gain * (flat["actuator.v_max"] - flat["actuator.v_min"])
    slew = flat.get("actuator.max_slew_rate")
    if slew is None and "actuator.capacitance" in flat:
        slew = flat["actuator.max_current"] / flat["actuator.capacitance"]
    checks = []
    if all(has):
        d = x[:, 0] - x[:, 1]
        d = d[np.isfinite(d)]
        if d.size > 1:
            checks.append(("x1 - x2 (the elongation) spans", float(np.ptp(d)), stroke, "free stroke", "m"))
    for b, name in enumerate(POSITION_COLUMNS):
        speed = np.abs(np.diff(x[:, b])) / dt
        speed = speed[np.isfinite(speed)]
        if has[b] and speed.size and slew:
            checks.append((f"column {name} moves at (99th percentile)", float(np.percentile(speed, 99)),
                           gain * slew, "stroke rate (gain x slew limit)", "m/s"))
    for what, value, scale, name, unit in checks:
        if value > STROKE_FACTOR * scale:
            raise DatasetError(
                f"{path}: {what} {value:.3g} {unit}, {value / scale:.0f}x the machine's {name} {scale:.3g} {unit}; "
                "expected metres (mm or um written as m?)"
            )


def _check_voltage(path: Path, v: np.ndarray, cfg: MachineConfig) -> None:
    from worm_env.waveforms import far_outside

    v_min, v_max = cfg.flat["actuator.v_min"], cfg.flat["actuator.v_max"]
    i = far_outside(v, v_min, v_max)
    if i is not None:
        raise DatasetError(
            f"{path}: row {i + 2}, column voltage: {v[i]:.6g} V is far outside the machine's range "
            f"[{v_min:g}, {v_max:g}] V; expected volts at the actuator (wrong units?)"
        )


# ----------------------------------------------------------------------------- json


class _DuplicateKey(Exception):
    pass


def _unique_keys(pairs: list[tuple[str, object]]) -> dict:
    """json's object hook: an object with a key given twice is an error, as in the YAML reader."""
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def _json_object(path: Path) -> dict:
    from worm_env.files import read_text

    if not path.exists():
        raise DatasetError(f"{path}: missing; every run needs <stem>.csv and <stem>.json")
    try:
        meta = json.loads(read_text(path, "run sidecar JSON", DatasetError), object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except _DuplicateKey as exc:
        raise DatasetError(f"{path}: duplicate key {exc.args[0]!r} in one object (JSON keeps the last "
                           "value silently); give each key once") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{path}: expected a JSON object with keys {', '.join(JSON_KEYS)}")
    for key in meta:
        if key not in JSON_KEYS:
            raise DatasetError(f"{path}: {key}: unknown key; expected one of {', '.join(JSON_KEYS)}")
    return meta


def _known(path: Path, known, cfg: MachineConfig) -> tuple[str, ...]:
    if not isinstance(known, list) or not all(isinstance(k, str) for k in known):
        raise DatasetError(f"{path}: known: expected a list of dotted parameter names, got {known!r}")
    for k in known:
        if k not in cfg.flat:
            raise DatasetError(
                f"{path}: known: unknown parameter name {k!r}; expected one of the machine's names "
                f"({', '.join(sorted(cfg.flat))})"
            )
    return tuple(known)


def _sensor(path: Path, sensor) -> dict[str, float]:
    if not isinstance(sensor, dict):
        raise DatasetError(f"{path}: sensor: expected an object like {{\"noise_std_m\": 1e-8}}")
    for key, value in sensor.items():
        if key not in SENSOR_KEYS:
            raise DatasetError(f"{path}: sensor.{key}: unknown key; expected one of {', '.join(SENSOR_KEYS)}")
        lo, hi, unit = SENSOR_RANGES[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise DatasetError(f"{path}: sensor.{key} = {value!r}: a {type(value).__name__}; expected a JSON "
                               f"number in [{lo:g}, {hi:g}] {unit}")
        if not math.isfinite(value):
            raise DatasetError(f"{path}: sensor.{key} = {value!r}: expected a finite number in [{lo:g}, {hi:g}] {unit}")
        if not lo <= value <= hi:
            raise DatasetError(
                f"{path}: sensor.{key} = {value!r}: expected a number in [{lo:g}, {hi:g}] {unit} (wrong units?)"
            )
    return {k: float(v) for k, v in sensor.items()}


TEXT_KEYS = ("name", "notes")  # a machine's text: a machine file named 2.yaml is called "2"


def _quoted_number(obj, where: str = "") -> tuple[str, str] | None:
    """The first (dotted key, value) in a JSON tree whose value is a string that spells a number.

    Why: the machine schema reads a YAML file's quoted ``"3"`` as the number (PyYAML's ``5.0e7`` is a
    string), but a JSON sidecar has numbers of its own; a quoted one there is a writer's slip that
    would otherwise pass unseen (docs/formats.md: the sidecar's numbers must be numbers)."""
    if isinstance(obj, dict):
        items = obj.items()
    elif isinstance(obj, list):
        items = ((str(i), v) for i, v in enumerate(obj))
    else:
        return None
    for key, value in items:
        name = f"{where}.{key}" if where else str(key)
        if key in TEXT_KEYS:
            continue
        if isinstance(value, str):
            try:
                float(value)
            except ValueError:
                continue
            return name, value
        found = _quoted_number(value, name)
        if found:
            return found
    return None


def _read_meta(path: Path) -> tuple[MachineConfig, tuple[str, ...], dict[str, float], str]:
    meta = _json_object(path)
    if "machine" not in meta:
        raise DatasetError(f"{path}: machine: missing; expected the nominal machine (docs/formats.md, machine config)")
    quoted = _quoted_number(meta["machine"])
    if quoted:
        raise DatasetError(f"{path}: machine.{quoted[0]} = {quoted[1]!r}: a string; expected a JSON number "
                           f"(write {quoted[1]} without the quotes)")
    try:
        cfg = from_dict(meta["machine"], source=f"{path}: machine")
    except ConfigError as exc:
        raise DatasetError(str(exc)) from None
    notes = meta.get("notes", "")
    if not isinstance(notes, str):
        raise DatasetError(f"{path}: notes: expected a string")
    return cfg, _known(path, meta.get("known", []), cfg), _sensor(path, meta.get("sensor", {})), notes


# ----------------------------------------------------------------------------- public


def load_run(csv_path: str | Path) -> Run:
    """Load and validate one run from its CSV path (the JSON is found by stem)."""
    csv_path = Path(csv_path)
    json_path = csv_path.with_suffix(".json")
    cfg, known, sensor, notes = _read_meta(json_path)
    header, cols, text_cols = _read_csv(csv_path)
    t = cols["t"]
    _check_time(csv_path, t)
    voltage, filled = _fill_voltage(csv_path, cols["voltage"])
    _check_voltage(csv_path, voltage, cfg)
    has = tuple(c in header for c in POSITION_COLUMNS)
    x = np.full((t.size, 2), np.nan)
    for b, c in enumerate(POSITION_COLUMNS):
        if has[b]:
            x[:, b] = cols[c]
    _check_positions(csv_path, x, has, cfg, sensor.get("noise_std_m"), float(np.median(np.diff(t))))
    extra: dict = {c: cols[c] for c in header if c not in (*REQUIRED_COLUMNS, *POSITION_COLUMNS) and c in cols}
    extra.update({c: np.array(v, dtype=object) for c, v in text_cols.items()})
    return Run(
        name=csv_path.stem,
        csv_path=csv_path,
        json_path=json_path,
        t=t,
        voltage=voltage,
        x=x,
        has_block=has,  # type: ignore[arg-type]
        machine=cfg,
        known=known,
        noise_std_m=sensor.get("noise_std_m"),
        sensor=sensor,
        notes=notes,
        extra=extra,
        filled_voltage=filled,
    )


def load_dataset(path: str | Path) -> Dataset:
    """Every run of a dataset folder, sorted by stem; the runs must describe one machine."""
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"{path}: not a folder; expected a dataset folder of <stem>.csv + <stem>.json runs")
    odd = sorted(p.name for p in path.iterdir() if p.suffix.lower() in (".csv", ".json") and p.suffix not in
                 (".csv", ".json"))
    if odd:  # not read as runs, so refused rather than left out without a word
        raise DatasetError(f"{path}: {', '.join(odd[:3])}{' ...' if len(odd) > 3 else ''}: run files end in "
                           "lower-case .csv and .json; rename them")
    csvs = sorted(path.glob("*.csv"))
    if not csvs:
        raise DatasetError(f"{path}: no runs (*.csv with a matching *.json) in the folder")
    stems = {p.stem for p in csvs}
    for j in sorted(path.glob("*.json")):
        if j.stem not in stems:
            raise DatasetError(f"{j}: no matching {j.stem}.csv; every run needs both files")
    runs = [load_run(p) for p in csvs]
    first = runs[0]
    for r in runs[1:]:
        if r.machine.kind != first.machine.kind or dict(r.machine.flat) != dict(first.machine.flat):
            diff = sorted(
                k
                for k in set(r.machine.flat) | set(first.machine.flat)
                if r.machine.flat.get(k) != first.machine.flat.get(k)
            )
            shown = ", ".join(f"{k} ({r.machine.flat.get(k)!r} here, {first.machine.flat.get(k)!r} there)"
                              for k in diff[:3]) + (f" and {len(diff) - 3} more" if len(diff) > 3 else "")
            raise DatasetError(
                f"{r.json_path}: machine: differs from {first.json_path.name} in {shown or 'kind'}; "
                "expected every run of a dataset to give the same nominal machine"
            )
        if set(r.known) != set(first.known):
            raise DatasetError(
                f"{r.json_path}: known: {sorted(r.known)} differs from {sorted(first.known)} in "
                f"{first.json_path.name}; expected the same list in every run"
            )
    return Dataset(path=path, runs=runs)
