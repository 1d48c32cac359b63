"""The Tune trainable: one point of the SPEC (machine values, env and drive options, seed) -> metrics.

Each trial leaves a marker `DIR/trials/<key>.json` (its status, metrics, drive table, error) where
`key` is a hash of the point. A finished point is never computed twice: when Tune restarts a trial
whose marker says it finished (it was killed after the trial ended but before Tune's experiment
snapshot), the marker's result is reported again. `DIR/trials/computed.log` gets one line per
computation that finished (the resume test reads it), `replayed.log` one per replay.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

MARKERS = "trials"
COMPUTED_LOG = "computed.log"
REPLAYED_LOG = "replayed.log"  # points Tune ran again although their marker says finished
INDEX_KEY = "__trial_index__"  # set by Tune's Repeater (optuna search over several seeds)


class TrialFailed(RuntimeError):
    """Raised to Tune so the trial is recorded as ERROR; the message is the clean one-line cause."""


def point_of(config: Mapping[str, Any], seeds: list[int]) -> tuple[dict[str, Any], int]:
    """The swept values and the seed of a Tune config."""
    values = {k: v for k, v in config.items() if k not in ("seed", INDEX_KEY)}
    seed = int(config["seed"]) if "seed" in config else int(seeds[int(config.get(INDEX_KEY, 0))])
    return values, seed


def trial_key(values: Mapping[str, Any], seed: int) -> str:
    """A stable name of a point: the same values and seed give the same key in any process."""
    text = json.dumps({"values": {k: values[k] for k in sorted(values)}, "seed": seed}, sort_keys=True, default=float)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def marker_path(out_dir: str | Path, key: str) -> Path:
    return Path(out_dir) / MARKERS / f"{key}.json"


def read_marker(out_dir: str | Path, key: str) -> dict | None:
    path = marker_path(out_dir, key)
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else None


def _write_marker(out_dir: str | Path, key: str, record: dict) -> None:
    """Atomic: a reader sees the old marker or the new one, never half of one."""
    path = marker_path(out_dir, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(record), encoding="utf-8")
    os.replace(tmp, path)


def split_values(values: Mapping[str, Any]) -> tuple[dict, dict, dict]:
    """Swept values by where they go: machine dotted names, env options, drive options."""
    machine, env, drive = {}, {}, {}
    for name, value in values.items():
        head, _, tail = name.partition(".")
        if head == "env":
            env[tail] = value
        elif head == "drive":
            sub, _, hp = tail.partition(".")
            if sub == "hyperparams" and hp:
                drive.setdefault("hyperparams", {})[hp] = value
            else:
                drive[tail] = value
        else:
            machine[name] = value
    return machine, env, drive


def evaluate_point(spec: Mapping[str, Any], values: Mapping[str, Any], seed: int, report=None):
    """Metrics, drive table and frequency of one point of a resolved SPEC (no Tune: tests call it too)."""
    from worm_pipe.sweep import methods

    base = methods.from_dict(spec["machine_config"], source=spec["machine"])
    machine_v, env_v, drive_v = split_values(values)
    cfg = methods.with_values(base, machine_v)
    env = methods.check_env_options({**spec["env"], **env_v})
    drive = {**spec["drive"], **drive_v, "hyperparams": {**spec["drive"].get("hyperparams", {}),
                                                          **drive_v.get("hyperparams", {})}}
    method = drive.pop("method")
    if not drive["hyperparams"]:
        drive.pop("hyperparams")
    return methods.run_drive(cfg, method, drive, env, seed, report=report)


def run_trial(config: dict, spec: dict, out_dir: str, retry_failed: bool = False) -> None:
    """The trainable (`tune.with_parameters(run_trial, spec=..., out_dir=...)`); `retry_failed`
    computes a point again whose marker records an error (`worm-sweep --resume --retry-failed`)."""
    # several trials may share a GPU: JAX must not grab 75 % of its memory at start (before JAX's import)
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    from ray import tune

    from worm_pipe.sweep.methods import one_line

    values, seed = point_of(config, spec["seeds"])
    key = trial_key(values, seed)
    trial_id = tune.get_context().get_trial_id()
    meta = {"trial_key": key, "trial_id": trial_id, "seed": seed}
    done = read_marker(out_dir, key)
    if done is not None and (done["status"] == "ok" or done["status"] == "error" and not retry_failed):
        with (Path(out_dir) / MARKERS / REPLAYED_LOG).open("a", encoding="utf-8") as fh:
            fh.write(f"{key} {trial_id}\n")
        _replay(done)
        return
    t0 = time.perf_counter()

    def report(metrics: dict) -> None:
        tune.report({**metrics, **meta, "seconds": time.perf_counter() - t0})

    try:
        metrics, table, freq = evaluate_point(spec, values, seed, report=report)
    except Exception as exc:  # any failure of a point is recorded and the sweep goes on
        error = f"{type(exc).__name__}: {one_line(exc)}"
        _write_marker(out_dir, key, {"status": "error", "error": error, "trial_id": trial_id, "seed": seed,
                                     "values": values, "seconds": time.perf_counter() - t0})
        raise TrialFailed(error) from None
    seconds = time.perf_counter() - t0
    _write_marker(out_dir, key, {"status": "ok", "error": "", "trial_id": trial_id, "seed": seed, "values": values,
                                 "metrics": metrics, "seconds": seconds, "frequency_hz": freq,
                                 "drive_table": [float(v) for v in table]})
    with (Path(out_dir) / MARKERS / COMPUTED_LOG).open("a", encoding="utf-8") as fh:
        fh.write(f"{key} {trial_id}\n")
    tune.report({**metrics, **meta, "seconds": seconds, "done": True})


def _replay(done: dict) -> None:
    """Report (or fail with) a finished point's recorded result without computing it again."""
    from ray import tune

    if done["status"] == "error":
        raise TrialFailed(done["error"])
    tune.report({**done["metrics"], "trial_key": trial_key(done["values"], done["seed"]),
                 "trial_id": done["trial_id"], "seed": done["seed"], "seconds": done["seconds"], "done": True})
