"""High-level runs of the JAX model: a periodic drive or a recorded voltage sequence.

These wrap `worm_env.physics.rollout` with the choices every caller would otherwise repeat: the
sub-step count for a wanted time step, the command samples of a waveform table, conversion of the
trace to NumPy and the per-cycle metrics.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from worm_env.config import MachineConfig
from worm_env.metrics import cycle_metrics
from worm_env.physics import MachineParams, initial_state, rollout
from worm_env.precision import with_dtype_scope
from worm_env.waveforms import sample_table

DEFAULT_MAX_DT = 5e-7  # s, integrator step ceiling: halving it moves a 1 kHz path < 1 % of the stroke (test_fidelity)
DEFAULT_SAMPLES_PER_CYCLE = 200


@dataclass
class Run:
    """A simulated run, NumPy arrays with one row per sample (row 0 is the initial state)."""

    t: np.ndarray  # (n,)
    command: np.ndarray  # (n,) commanded voltage (before the slew limit)
    volt: np.ndarray  # (n,) voltage at the stack
    x: np.ndarray  # (n, 2) positions, front and rear, from 0
    v: np.ndarray  # (n, 2) velocities
    force: np.ndarray  # (n,) actuator force
    friction: np.ndarray  # (n, 2) friction force (mean over the preceding sample)
    back: np.ndarray  # (n, 2) cumulative backward travel
    metrics: dict


def substeps_for(dt_sample: float, max_dt: float = DEFAULT_MAX_DT) -> int:
    """Smallest sub-step count that keeps the integrator step at or below `max_dt`."""
    return max(1, math.ceil(dt_sample / max_dt - 1e-9))


def _params(machine: MachineConfig | MachineParams, dtype) -> MachineParams:
    return machine.to_params(dtype) if isinstance(machine, MachineConfig) else machine


CHUNK_SUBSTEPS = 500_000  # sub-steps per jitted call in a long run (~0.05 s idle, 0.6 s on a loaded machine)
MAX_SUBSTEPS_PER_SAMPLE = 100_000  # above this a slow drive is integrated on finer samples, then decimated


def _rollout_chunked(p, s0, cmd, dt_sample, n_sub, integrator, eps, progress: bool):
    """`rollout` over `cmd` in equal chunks (the last padded, one compile), so a long run can be
    interrupted between chunks and shows a progress bar. Returns the trace as NumPy arrays."""
    n = int(cmd.shape[0]) - 1
    per = max(1, CHUNK_SUBSTEPS // n_sub)
    if n <= per:
        _, tr = rollout(p, s0, cmd, dt_sample, n_sub=n_sub, integrator=integrator, eps=eps)
        return {k: np.asarray(getattr(tr, k), float) for k in TRACE_FIELDS}
    from tqdm import tqdm

    parts: dict[str, list[np.ndarray]] = {k: [] for k in TRACE_FIELDS}
    s = s0
    with tqdm(total=n, unit="sample", disable=not progress, file=sys.stderr, leave=False) as bar:
        for start in range(0, n, per):
            piece = cmd[start:start + per + 1]
            used = int(piece.shape[0]) - 1
            if used < per:  # pad with the last command: same shape, no recompilation; extra rows dropped
                piece = jnp.concatenate([piece, jnp.repeat(piece[-1:], per - used)])
            s, tr = rollout(p, s, piece, dt_sample, n_sub=n_sub, integrator=integrator, eps=eps)
            for k in TRACE_FIELDS:
                parts[k].append(np.asarray(getattr(tr, k), float)[:used])
            bar.update(used)
    return {k: np.concatenate(v) for k, v in parts.items()}


TRACE_FIELDS = ("x", "v", "volt", "force", "friction", "back")



@with_dtype_scope
def simulate_samples(
    machine: MachineConfig | MachineParams,
    command,
    dt_sample: float,
    *,
    max_dt: float = DEFAULT_MAX_DT,
    integrator: str = "stick",
    eps: tuple[float, float] = (1e-5, 1e-5),
    dtype=jnp.float64,
    progress: bool = False,
) -> Run:
    """Drive with voltage samples at a fixed rate (a measured run's `voltage` column, say)."""
    p = _params(machine, dtype)
    cmd = jnp.asarray(np.asarray(command, dtype=float), p.dtype)
    n_sub = substeps_for(dt_sample, max_dt)
    s0 = initial_state(p, cmd[0])
    tr = _rollout_chunked(p, s0, cmd, dt_sample, n_sub, integrator, eps, progress)
    first = lambda a, row: np.concatenate([row[None], a])  # noqa: E731
    z2 = np.zeros(2)
    fa0 = 0.0  # the stack starts relaxed at the first command
    return Run(
        t=np.arange(len(cmd)) * dt_sample,
        command=np.asarray(command, float),
        volt=first(tr["volt"], np.asarray(float(s0.volt))),
        x=first(tr["x"], z2),
        v=first(tr["v"], z2),
        force=first(tr["force"], np.asarray(fa0)),
        friction=first(tr["friction"], z2),
        back=first(tr["back"], z2),
        metrics={},
    )


def run_cost(freq: float, cycles: int, samples_per_cycle: int, max_dt: float = DEFAULT_MAX_DT) -> dict:
    """What a periodic run costs before it starts: samples, sub-steps per sample, sub-steps in all."""
    k = oversampling(freq, samples_per_cycle, max_dt)
    n_sub = substeps_for(1.0 / (freq * samples_per_cycle * k), max_dt)
    samples = samples_per_cycle * cycles * k
    return {"samples": samples, "substeps_per_sample": n_sub * k, "substeps": samples * n_sub,
            "simulated_s": cycles / freq, "oversampling": k}



@with_dtype_scope
def simulate_waveform(
    machine: MachineConfig | MachineParams,
    table,
    freq: float,
    cycles: int,
    *,
    samples_per_cycle: int = DEFAULT_SAMPLES_PER_CYCLE,
    dtype=jnp.float64,
    **options,
) -> Run:
    """Drive `cycles` periods of a waveform table at `freq`; metrics after the first two cycles.

    `options` are `simulate_samples`' (max_dt, integrator, eps, progress), defined there once.
    A slow drive (more than MAX_SUBSTEPS_PER_SAMPLE sub-steps per output sample) is integrated on
    `k` times finer samples of the same table and decimated, so no single jitted sample runs for
    seconds (Ctrl-C is seen between chunks) and the command follows the table more closely."""
    k = oversampling(freq, samples_per_cycle, options.get("max_dt", DEFAULT_MAX_DT))
    dt_sample = 1.0 / (freq * samples_per_cycle * k)
    n = samples_per_cycle * cycles * k
    cmd = np.asarray(sample_table(jnp.asarray(np.asarray(table, float)), freq, dt_sample, n))
    run = simulate_samples(machine, cmd, dt_sample, dtype=dtype, **options)
    if k > 1:
        run = _decimate(run, k)
    if cycles > 2:
        run.metrics = cycle_metrics(run.x[1:], run.back[1:], samples_per_cycle, freq)
    return run


def oversampling(freq: float, samples_per_cycle: int, max_dt: float = DEFAULT_MAX_DT) -> int:
    """Internal samples per output sample (1 unless a sample would need more than MAX_SUBSTEPS_PER_SAMPLE)."""
    n_sub = substeps_for(1.0 / (freq * samples_per_cycle), max_dt)
    return max(1, math.ceil(n_sub / MAX_SUBSTEPS_PER_SAMPLE))


def _decimate(run: Run, k: int) -> Run:
    """Every k-th sample (states at sample ends); the friction is the mean over the k fine samples."""
    fr = run.friction[1:]
    friction = np.concatenate([run.friction[:1], fr.reshape(-1, k, *fr.shape[1:]).mean(axis=1)])
    pick = lambda a: a[::k]  # noqa: E731
    return Run(t=pick(run.t), command=pick(run.command), volt=pick(run.volt), x=pick(run.x), v=pick(run.v),
               force=pick(run.force), friction=friction, back=pick(run.back), metrics={})
