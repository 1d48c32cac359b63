"""Fitting engine for the worm model: open-loop output error of both block positions.

Loss: for every run and measured block, ``(x_meas - mean) - (x_model - mean)`` over the samples
that exist (missing ones masked, so the per-run constant offset is removed by the masked means),
divided by the noise std, plus the Gaussian priors of :mod:`worm_pipe.sysid.effects` that regularise weakly
visible parameters toward nominal. Minimised by ``scipy.optimize.least_squares`` (trust region,
bounds) with the Jacobian from ``jax.jacfwd`` through the JAX rollout, one jit per model
structure (which terms are on and ``n_sub`` are static, so a fit compiles once). All runs of a fit
go through one ``vmap``ped evaluation (:class:`Batch`, padded and masked): the rollout's sequential
loop is paid once for all runs (one evaluation of 4 x 6000 samples: 1.98 s one run at a time, 0.28 s
batched, on the loaded 2-core machine). The model is driven by :meth:`RunData.drive`, the voltage
over every sub-step with the amplifier's slew-limit corners between samples put back.

Integrator: the default set-valued ``stick`` integrator, the same model that produced / will
replay the data. Its Jacobian misses the sensitivity of stick-slip switching instants (the
stuck branch is exactly flat), so it is an approximation of the true gradient; the fit therefore
runs from several starts, with horizon continuation (see :func:`fit`), and keeps the best cost;
a Gauss-Newton step that does not reduce the cost is simply rejected by the trust region. (The
seed's regularised integrator gives smooth gradients but creeps while "stuck" by far more than the
10 nm sensor noise over a run, so it is a different model for this data; it is not used.)
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from scipy import optimize

from worm_env.config import MachineConfig
from worm_env.physics import initial_state, make_params, rollout
from worm_env.physics.actuator import effective_actuator
from worm_env.simulate import substeps_for
from worm_pipe.sysid.dataset import Run
from worm_pipe.sysid.effects import HELD_NAMES, ParamSpec
from worm_pipe.sysid.threads import unwinding
from worm_pipe.sysid.voltage import substeps

# s, integrator step of the fit: twice worm_env.simulate.DEFAULT_MAX_DT, for speed. At 100 kHz samples that
# is 10 sub-steps; the lab twin (worm_pipe.sysid.synth) is simulated with the same step.
MAX_DT = 1e-6
CORR_UNIT = 1e-9  # m: scale of the output correction's coefficients in theta
COMPILED_MODELS = 32  # model structures whose compiled residual/Jacobian and simulator are kept (_compiled)
_COMPILED: dict = {}  # structure key -> (residual + Jacobian, simulator); filled on first use, oldest dropped
_COMPILED_LOCK = threading.Lock()  # the candidates build models in threads


@dataclass
class RunData:
    """A run as the loss sees it: fixed-size arrays, missing samples zeroed and masked."""

    name: str
    volt: np.ndarray  # (n,)
    meas: np.ndarray  # (n, 2), 0 where missing
    mask: np.ndarray  # (n, 2) float 0/1
    dt: float
    lib: np.ndarray | None = None  # (n, K) signals of an output correction (see Model)
    slew: float = np.inf  # V/s, the amplifier's slew limit the sidecar declares (to recognise its corners)
    horizon: int | None = None  # samples counted (and integrated) from the start; None: all
    sub: np.ndarray | None = None  # (n - 1, n_sub) the voltage over every sub-step when it is known (a command)

    @classmethod
    def from_run(cls, run: Run, volt: np.ndarray | None = None) -> RunData:
        """``volt``: the stack-voltage estimate to drive the model with (default: the record as it is)."""
        m = run.mask & np.array(run.has_block)[None, :]
        v = run.voltage.astype(float) if volt is None else np.asarray(volt, float)
        slew = float(effective_actuator(run.machine.flat, run.machine.kind)["slew"])
        return cls(run.name, v, np.where(m, run.x, 0.0), m.astype(float), run.dt, slew=slew)

    @property
    def n_valid(self) -> int:
        return int(self.mask.sum())

    def drive(self, n_sub: int) -> np.ndarray:
        """The model's input, the voltage over every one of ``n_sub`` sub-steps (n - 1, n_sub): the samples
        joined linearly, with the corners between samples put back (:func:`worm_pipe.sysid.voltage.substeps`),
        or, for a run whose command rebuilt the stack voltage, that voltage (``sub``)."""
        if self.sub is not None:
            if self.sub.shape[1] != n_sub:
                raise ValueError(f"run {self.name}: rebuilt voltage of {self.sub.shape[1]} sub-steps, model {n_sub}")
            return self.sub
        return substeps(self.volt, n_sub, self.slew * self.dt)


def demean(x, mask):
    """x minus its masked mean per column (jnp or np)."""
    cnt = jnp.maximum(mask.sum(axis=0), 1.0)
    return x - (x * mask).sum(axis=0) / cnt


class Model:
    """A model structure: base flat values, the free parameters and how theta maps to them."""

    def __init__(
        self, cfg: MachineConfig, specs: Sequence[ParamSpec], dt: float, corr_active: np.ndarray | None = None,
        max_dt: float | None = None,
    ):
        """``corr_active`` (K, 2) bool: a linear output correction ``x += lib @ C`` whose active
        coefficients (metres per unit of each library column, in units of ``CORR_UNIT``) follow the
        physical parameters in theta; ``lib`` comes with each :class:`RunData`. ``max_dt``: the integrator's
        step (default ``MAX_DT``; `worm_pipe.sysid.voltage_study --fit-step` measures what it leaves)."""
        self.cfg = cfg
        self.corr_active = None if corr_active is None else np.asarray(corr_active, bool)
        self.n_phys = len(specs)
        self.flat0 = dict(cfg.flat)
        self.specs = list(specs)
        self.names = [s.name for s in self.specs]
        self.n_sub = substeps_for(dt, MAX_DT if max_dt is None else max_dt)  # the integrator's sub-steps per sample
        self.dt = dt
        n_corr = 0 if self.corr_active is None else int(self.corr_active.sum())
        self.lo = np.concatenate([[s.lo for s in self.specs], np.full(n_corr, -np.inf)])
        self.hi = np.concatenate([[s.hi for s in self.specs], np.full(n_corr, np.inf)])
        pri = [(i, s.prior) for i, s in enumerate(self.specs) if s.prior]
        self.prior_idx = np.array([i for i, _ in pri], dtype=int)
        self.prior_std = np.array([p for _, p in pri], dtype=float)
        # the held values (the stack's stiffness and damping) are an argument, not constants: the stack
        # search refits the same structure at dozens of them, and each compile costs ~1.2 s where an
        # evaluation on a short horizon costs 0.02 s
        self.held_names = tuple(n for n in HELD_NAMES if n in self.flat0 and n not in self.names)
        self.held = jnp.asarray([self.flat0[n] for n in self.held_names], jnp.float64)  # on device once
        self._resjac, self._sim = _compiled(self)

    # ---- theta <-> values
    def flat(self, theta, held=None) -> dict:
        """Dotted names -> values (jnp when theta is traced); ``held`` overrides the held values."""
        flat = dict(self.flat0)
        if held is not None:
            flat.update(zip(self.held_names, held, strict=True))
        for i, s in enumerate(self.specs):
            if s.kind == "log":
                flat[s.name] = s.ref * jnp.exp(theta[i])
            elif s.kind == "lin":
                flat[s.name] = s.ref * theta[i]
            else:
                flat[s.name] = theta[i] * flat[s.of]
        return flat

    def values(self, theta) -> dict[str, float]:
        """Physical parameter values (without the correction's coefficients)."""
        f = self.flat(jnp.asarray(theta, jnp.float64))
        return {n: float(f[n]) for n in self.names}

    def theta_of(self, values: dict[str, float]) -> np.ndarray:
        """theta for the given physical values (missing names: theta 0 / ratio of flat0)."""
        th = np.zeros(len(self.specs))
        full = {**self.flat0, **values}
        for i, s in enumerate(self.specs):
            v = full.get(s.name, 0.0)
            if s.kind == "log":
                th[i] = math.log(max(v, 1e-300) / s.ref)
            elif s.kind == "lin":
                th[i] = v / s.ref
            else:
                th[i] = v / full[s.of]
        return np.clip(th, self.lo[: self.n_phys], self.hi[: self.n_phys])

    def config(self, theta) -> MachineConfig:
        """The validated machine for theta."""
        return self.cfg.with_values(self.values(theta))

    # ---- simulation
    def _simulate(self, theta, held, volt, drive, n_active):
        # the voltage of a measured run is the voltage AT the stack: the amplifier's slew limit and
        # range are already in it and are never applied to it again. `drive` (n - 1, n_sub): the
        # voltage over each sub-step (RunData.drive), `volt` (n,) the samples (the initial state)
        p = dataclasses.replace(make_params(self.flat(theta, held), self.cfg.kind, jnp.float64),
                                slew=jnp.asarray(jnp.inf), v_min=jnp.asarray(-jnp.inf), v_max=jnp.asarray(jnp.inf))
        s0 = initial_state(p, volt[0])
        # the centred step (the stack force at the sub-step's start; session 35): the old one took the
        # damper half a step late, and the fit paid for it with a stack damping 1.58x the truth on the
        # 12-bit no-effect twin (docs/sysid.md, "Session 34"); the env keeps the old one for throughput
        _, tr = rollout(p, s0, drive, self.dt, n_sub=self.n_sub, integrator="stick", n_active=n_active,
                        centred=True)
        return jnp.concatenate([jnp.zeros((1, 2)), tr.x], axis=0)

    def simulate(self, theta, rd: RunData) -> np.ndarray:
        """Positions (n, 2) of one run, from 0."""
        return predictions(self, theta, [rd])[0]

    def correction(self, theta, lib):
        """The output correction (n, 2); zero without one."""
        if self.corr_active is None:
            return 0.0
        c = jnp.zeros(self.corr_active.shape, jnp.float64)
        c = c.at[np.nonzero(self.corr_active)].set(theta[self.n_phys :] * CORR_UNIT)
        return jnp.asarray(lib) @ c

    def _res(self, theta, held, volt, drive, meas, mask, sigma, lib, n_active):
        x = self._simulate(theta, held, volt, drive, n_active) + self.correction(theta, lib)
        r = (demean(meas, mask) - demean(x, mask)) * mask / sigma
        r = r.ravel()
        return r, r

    def res_jac(self, theta, batch: Batch, sigma: float) -> tuple[np.ndarray, np.ndarray]:
        """Scaled residuals (R, 2n) and their Jacobian (R, 2n, k) of a padded batch of runs."""
        j, r = self._resjac(
            jnp.asarray(theta, jnp.float64), self.held, batch.volt, batch.drive, batch.meas, batch.mask,
            jnp.asarray(sigma, jnp.float64), batch.lib, batch.n_active,
        )
        return np.asarray(r), np.asarray(j)


def _compiled(model: Model):
    """The jitted, batched residual + Jacobian and simulator of ``model``'s structure, shared by every
    model that differs from it only in the held values (they are traced). One jit per structure: the
    vmap over runs pays the rollout's sequential loop once for all of them; JAX compiles once per batch
    shape. The functions close over the first model of that structure, which agrees with the others
    everywhere but in the held values, passed in."""
    key = (model.cfg.kind, model.dt, model.n_sub, tuple(model.specs), model.held_names,
           tuple(sorted((k, v) for k, v in model.flat0.items() if k not in model.held_names)),
           None if model.corr_active is None else (model.corr_active.shape, model.corr_active.tobytes()))
    with _COMPILED_LOCK:
        fns = _COMPILED.pop(key, None)
        if fns is None:
            batched = jax.vmap(model._res, in_axes=(None, None, 0, 0, 0, 0, None, 0, None))
            resjac = jax.jacfwd(batched, has_aux=True) if model.corr_active is None else _split_jacobian(model, batched)
            fns = (jax.jit(resjac), jax.jit(jax.vmap(model._simulate, in_axes=(None, None, 0, 0, None))))
            while len(_COMPILED) >= COMPILED_MODELS:
                _COMPILED.pop(next(iter(_COMPILED)))
        _COMPILED[key] = fns  # most recently used last
    return fns


def _split_jacobian(model: Model, batched):
    """Residual + Jacobian of a model with an output correction (``corr_active``): the rollout's tangents
    for the physical parameters only, the correction's columns from the correction alone.

    Why: the correction is linear in its coefficients and the rollout does not depend on them, so
    ``jacfwd`` over the whole theta pushes one identically zero tangent per coefficient through every
    sub-step. Measured on the 6 x 6000 Bouc-Wen twin's fit runs (4 x 6000 samples, 6 physical parameters
    and 8 coefficients): one evaluation 0.155-0.187 s -> 0.071-0.083 s. The same numbers to rounding
    (the rollout vectorised over fewer tangents: 5e-10 relative at most there; tested)."""
    k = model.n_phys

    def resjac(theta, held, volt, drive, meas, mask, sigma, lib, n_active):
        phys, coef = theta[:k], theta[k:]
        j_phys, r = jax.jacfwd(lambda tp: batched(jnp.concatenate([tp, coef]), held, volt, drive, meas, mask,
                                                  sigma, lib, n_active), has_aux=True)(phys)

        def correction_residual(c):  # the correction's part of the residual, run by run
            full = jnp.concatenate([phys, c])
            return jax.vmap(lambda lb, mk: (-demean(model.correction(full, lb), mk) * mk / sigma).ravel())(lib, mask)

        return jnp.concatenate([j_phys, jax.jacfwd(correction_residual)(coef)], axis=-1), r

    return resjac


@dataclass
class Batch:
    """Runs stacked for one vmapped evaluation: padded to the longest (padding masked), as JAX arrays."""

    volt: jax.Array  # (R, n)
    drive: jax.Array  # (R, n - 1, n_sub)
    meas: jax.Array  # (R, n, 2)
    mask: jax.Array  # (R, n, 2)
    lib: jax.Array  # (R, n, K)
    rows: tuple[int, ...]  # residual rows of each run that can be nonzero: 2 x its samples within its horizon
    n_active: jax.Array  # samples integrated: the longest horizon (traced: a horizon compiles nothing)

    @classmethod
    def of(cls, runs: Sequence[RunData], n_sub: int) -> Batch:
        n = max(rd.volt.size for rd in runs)
        k = 0 if runs[0].lib is None else runs[0].lib.shape[1]

        def pad(a, fill_edge, rd):  # the padding repeats the last voltage (a machine at rest) and is masked
            w = [(0, n - rd.volt.size)] + [(0, 0)] * (a.ndim - 1)
            return np.pad(a, w, mode="edge" if fill_edge else "constant")

        return cls(
            volt=jnp.asarray(np.stack([pad(rd.volt, True, rd) for rd in runs])),
            drive=jnp.asarray(np.stack([pad(rd.drive(n_sub), True, rd) for rd in runs])),
            meas=jnp.asarray(np.stack([pad(rd.meas, False, rd) for rd in runs])),
            mask=jnp.asarray(np.stack([pad(rd.mask, False, rd) for rd in runs])),
            lib=jnp.asarray(np.stack([pad(np.zeros((rd.volt.size, 0)) if rd.lib is None else rd.lib, False, rd)
                                      for rd in runs]).reshape(len(runs), n, k)),
            rows=tuple(2 * (rd.volt.size if rd.horizon is None else rd.horizon) for rd in runs),
            n_active=jnp.asarray(max(n if rd.horizon is None else rd.horizon for rd in runs), jnp.int32),
        )


@dataclass
class FitResult:
    model: Model
    theta: np.ndarray
    cost: float  # 0.5 * sum of squared scaled residuals incl. priors
    rss_m2: float  # data residual sum of squares on the fit runs, m^2
    n: int  # valid samples on the fit runs
    nfev: int
    starts: int
    jac: np.ndarray | None = field(default=None, repr=False)  # data Jacobian at theta (scaled)
    sigma: float = 0.0  # m, the noise std the residuals were scaled by
    resid: np.ndarray | None = field(default=None, repr=False)  # scaled data residuals at theta
    run_rows: tuple[int, ...] = ()  # residual rows per run (to split `resid` by run)
    held_out_s2: float = 0.0  # mean squared residual / sigma^2 on runs the fit never saw (0: not measured)

    @property
    def k(self) -> int:
        return len(self.theta)

    @property
    def values(self) -> dict[str, float]:
        return self.model.values(self.theta)


class Objective:
    """least_squares callbacks with a cache: fun and jac share one JAX evaluation."""

    def __init__(self, model: Model, runs: Sequence[RunData], sigma: float, stop: threading.Event | None = None):
        """``stop``: once set, the next evaluation raises (a start :func:`fit` no longer needs)."""
        self.model, self.runs, self.sigma, self.stop = model, list(runs), sigma, stop
        self.batch = Batch.of(self.runs, model.n_sub)
        self._key: bytes | None = None
        self._rj: tuple[np.ndarray, np.ndarray] | None = None

    def _eval(self, theta):
        key = np.asarray(theta).tobytes()
        if key != self._key:
            if (self.stop is not None and self.stop.is_set()) or unwinding():
                raise _Stopped
            rb, jb = self.model.res_jac(theta, self.batch, self.sigma)
            rs = [rb[i, :rows] for i, rows in enumerate(self.batch.rows)]
            js = [jb[i, :rows] for i, rows in enumerate(self.batch.rows)]
            m = self.model
            if m.prior_idx.size:
                rs.append(theta[m.prior_idx] / m.prior_std)
                jp = np.zeros((m.prior_idx.size, theta.size))
                jp[np.arange(m.prior_idx.size), m.prior_idx] = 1.0 / m.prior_std
                js.append(jp)
            r = np.concatenate(rs)
            j = np.concatenate(js)
            if not np.isfinite(r).all() or np.abs(r).max() > 1e6:
                # a diverged rollout: a large finite cost (no overflow in the solver's dot
                # products) makes the trust region reject the step
                r = np.clip(np.nan_to_num(r, nan=1e6), -1e6, 1e6)
                j = np.where(np.isfinite(j), j, 0.0)
            self._key, self._rj = key, (r, j)
        return self._rj

    def fun(self, theta):
        return self._eval(theta)[0]

    def jac(self, theta):
        return self._eval(theta)[1]

    def data_rows(self) -> int:
        """Data rows of the residual: past a run's horizon they are masked (exactly zero) and left out,
        which changes no cost or step and keeps the solver's SVD to the rows that count."""
        return sum(self.batch.rows)


def truncate(rd: RunData, n: int) -> RunData:
    """The run with only its first n samples counted and integrated: the rest is masked, not cut, so
    the arrays keep their shape and nothing compiles again (compiling costs ~3 s a shape); the
    rollout skips the samples past the horizon (``n_active``), so they cost nothing either."""
    mask = rd.mask.copy()
    mask[n:] = 0.0
    return dataclasses.replace(rd, mask=mask, horizon=min(n, rd.volt.size))


@dataclass(frozen=True)
class Start:
    """A starting point; ``staged`` fits it on growing horizons first (see :func:`fit`)."""

    theta: np.ndarray
    staged: bool = False


HORIZONS = (0.05, 0.1, 0.3)  # fractions of each run for the staged fit before the full horizon
MIN_HORIZONS = (300, 200)  # samples (3 ms, 2 ms at 100 kHz): the shortest stage of each continuation path


def stages(runs: Sequence[RunData], min_horizon: int = MIN_HORIZONS[0]) -> list[list[RunData]]:
    """The staged fit's truncated runs, shortest first: each of ``HORIZONS`` of every run, at least
    ``min_horizon`` samples, a horizon that repeats the one before it dropped.

    Why the first stage is short in time, not a fixed share of the run: on 6 x 6000 samples a
    first stage of 10 % (6 ms) left the compliance candidate's cold start in a basin at 1e6x the
    noise variance (full-run cost 2.3e10, named ``viscous_friction``); from 300 samples first it
    reached 1.0e5 (docs/sysid.md, "The staged fit's first horizon"). Why two floors (:func:`staged_start`):
    on 3 x 2000 samples neither floor alone served every twin (session 18): from 300 the seed-1
    bristle twin's compliance candidate stayed at the base model's nrmse (0.068; from 200: 0.0034),
    from 200 the sensor-crosstalk twin with its command recorded was named `none` instead of
    `unmodelled` (`test_outside_the_vocabulary_is_unmodelled[command]`).
    """
    out, last = [], None
    for frac in HORIZONS:
        lens = tuple(max(int(frac * rd.volt.size), min_horizon) for rd in runs)
        if lens != last:
            out.append([truncate(rd, n) for rd, n in zip(runs, lens, strict=True)])
            last = lens
    return out


def staged_start(full: Objective, th0: np.ndarray, max_nfev: int) -> tuple[np.ndarray, int]:
    """A staged start walked along each continuation path of ``MIN_HORIZONS`` (the paths whose stages
    coincide walked once) from ``th0``; returns the end point with the lowest full-horizon cost, and the evaluations.

    Why several paths, chosen by the full cost: which short horizon leads into the right basin differs
    from twin to twin (:func:`stages`), and the full-horizon cost of each path's end point, one
    evaluation, says which one got there; only that end point is fitted on the full runs.
    """
    model, sigma = full.model, full.sigma
    paths: dict[tuple, list[list[RunData]]] = {}
    for floor in MIN_HORIZONS:
        path = stages(full.runs, floor)
        paths.setdefault(tuple(tuple(rd.horizon for rd in short) for short in path), path)
    best, best_cost, nfev = th0, math.inf, 0
    for path in paths.values():
        th = th0
        for short in path:
            sol = _solve(Objective(model, short, sigma, full.stop), th, model, max(max_nfev // 2, 10))
            nfev += sol.nfev
            th = np.clip(sol.x, model.lo + 1e-12, model.hi - 1e-12)
        cost = float(np.sum(full.fun(th) ** 2))
        nfev += 1
        if cost < best_cost:
            best, best_cost = th, cost
    return best, nfev


def fit(
    model: Model,
    runs: Sequence[RunData],
    sigma: float,
    starts: Sequence[Start | np.ndarray],
    max_nfev: int = 40,
    enough_sigmas: float = 3.0,
    workers: int = 1,
) -> FitResult:
    """Least-squares fit from every start; the lowest cost wins.

    A ``staged`` start is first fitted on the first 5 %, 10 % and 30 % of every run (:func:`staged_start`; horizon
    continuation, a cheap cousin of multiple shooting): open-loop output error over a short
    horizon has not yet accumulated the stick-slip events that make the long-horizon cost
    rugged, so the fit walks into the right basin before it sees the whole run (measured: it
    takes the compliance model from a local minimum at 650x the noise variance to the noise).
    Later starts are skipped once a fit's data residual is as small as the noise alone would leave
    it: the sum of squares of the scaled residual within ``enough_sigmas`` standard deviations of
    its chi-square mean (n_data, sd sqrt(2 n_data)); nothing is left for another start to find.
    (This was "RMS within 1.5x the noise", which let a warm start at 1.19x stop a viscous candidate
    in a wrong basin, Stribeck velocity 45x the truth, when the next start reached 1.0x, the truth.)

    ``workers`` > 1 fits that many starts at once (threads), judged in their order: a start that
    the rule would have skipped is stopped at its next evaluation and counts nothing, so the result
    (and ``nfev``, ``starts``) is the one-at-a-time result.
    """
    n_data = sum(rd.n_valid for rd in runs)
    starts = [st if isinstance(st, Start) else Start(np.asarray(st, float)) for st in starts]
    best, best_obj, nfev, used = None, None, 0, 0
    with contextlib.closing(_start_fits(model, runs, sigma, starts, max_nfev, workers)) as fits:
        for obj, sol, n in fits:
            nfev += n
            used += 1
            if best is None or sol.cost < best.cost:
                best, best_obj = sol, obj
            if at_noise(best.cost, n_data, enough_sigmas):
                break
    r, j = best_obj._eval(best.x)
    nd = best_obj.data_rows()
    rss = float(np.sum(r[:nd] ** 2)) * sigma**2
    return FitResult(model, best.x, float(best.cost), rss, n_data, nfev, used, jac=j[:nd], sigma=sigma,
                     resid=r[:nd], run_rows=tuple(rd.meas.size for rd in runs))


class _Stopped(Exception):
    """Raised inside a start's evaluation once :func:`fit` no longer needs that start."""


def _start_fit(model: Model, runs, sigma: float, st: Start, max_nfev: int, stop: threading.Event | None = None):
    """One start fitted on the whole runs (staged first where asked): (objective, solution, evaluations)."""
    obj = Objective(model, runs, sigma, stop)
    th0 = np.clip(np.asarray(st.theta, float), model.lo + 1e-12, model.hi - 1e-12)
    n = 0
    if st.staged:
        th0, n = staged_start(obj, th0, max_nfev)
    sol = _solve(obj, th0, model, max_nfev)
    obj.stop = None  # solved: an evaluation after this (fit's residual at the winner) is wanted
    return obj, sol, n + sol.nfev


def _start_fits(model, runs, sigma, starts: list[Start], max_nfev: int, workers: int):
    """Each start's (objective, solution, evaluations), in order; with ``workers`` > 1 the next starts
    already run beside the one awaited, and those still running when the caller closes it are stopped."""
    if workers <= 1 or len(starts) <= 1:
        for st in starts:
            yield _start_fit(model, runs, sigma, st, max_nfev)
        return
    from concurrent.futures import ThreadPoolExecutor

    stop = threading.Event()
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(_start_fit, model, runs, sigma, st, max_nfev, stop) for st in starts]
        try:
            for fut in futures:
                yield fut.result()
        finally:
            stop.set()
            for fut in futures:
                fut.cancel()


def at_noise(cost: float, n_data: int, enough_sigmas: float = 3.0) -> bool:
    """Whether a fit leaves only what the noise alone would (the rule that stops :func:`fit`'s starts):
    the scaled residual's sum of squares within ``enough_sigmas`` sd of its chi-square mean (n_data)."""
    return 2.0 * cost < n_data + enough_sigmas * math.sqrt(2.0 * n_data)


def _solve(obj: Objective, th0: np.ndarray, model: Model, max_nfev: int):
    return optimize.least_squares(
        obj.fun, th0, jac=obj.jac, bounds=(model.lo, model.hi), method="trf",
        # ftol 1e-5: a relative cost change below that is far inside the noise (the cost is ~N at the
        # noise floor); stricter tolerances only spend evaluations on candidates that do not fit
        x_scale="jac", max_nfev=max_nfev, xtol=1e-7, ftol=1e-5, gtol=1e-10,
    )


def predictions(model: Model, theta, runs: Sequence[RunData]) -> list[np.ndarray]:
    """Model positions (n, 2) per run, from 0, with the model's output correction if it has one."""
    if not runs:
        return []
    if unwinding():  # a worker's products and checks stop too (threads.parallel_map)
        raise _Stopped
    batch = Batch.of(runs, model.n_sub)
    xs = np.asarray(model._sim(jnp.asarray(theta, jnp.float64), model.held, batch.volt, batch.drive,
                               batch.n_active))
    out = []
    for i, rd in enumerate(runs):
        x = xs[i, : rd.volt.size]
        if model.corr_active is not None:
            x = x + np.asarray(model.correction(jnp.asarray(theta, jnp.float64), rd.lib))
        out.append(x)
    return out


def pooled(runs: Sequence[RunData], preds: Sequence[np.ndarray], corrections=None) -> tuple[np.ndarray, np.ndarray]:
    """Measured and predicted positions, offsets removed, valid samples only, all runs pooled."""
    ms, ps = [], []
    for i, (rd, x) in enumerate(zip(runs, preds, strict=True)):
        if corrections is not None:
            x = x + corrections[i]
        m = rd.mask > 0
        dm = np.asarray(demean(rd.meas, rd.mask))
        dp = np.asarray(demean(x, rd.mask))
        ms.append(dm[m])
        ps.append(dp[m])
    return np.concatenate(ms), np.concatenate(ps)
