"""``worm-sysid identify DATASET_DIR --out OUT_DIR``: fit, residual analysis, candidates, report.

Steps (each documented where it is done):

1. Load and validate every run (:mod:`worm_pipe.sysid.dataset`); refuse data that cannot be fitted.
2. Split: runs sorted by stem, every third run (3rd, 6th, ...) is a validation run; with fewer
   than three runs the last one is. Validation runs are never used in a fit.
3. Noise floor: :func:`worm_pipe.sysid.metrics.noise_floor` of every measured position column (third
   differences, robust), pooled as an RMS; it weights the loss and sets the selection margin.
4. Base model (docs/formats.md, report.json): nominal machine without terms; fitted as in :mod:`worm_pipe.sysid.fit`
   (parameters of :func:`worm_pipe.sysid.effects.base_specs`; starts: nominal, staged, then friction levels
   x0.6 / x1.6 unless the first start already reaches the noise); then the stack's stiffness and
   damping by a search over growing horizons (:func:`profile_stack`), again on the accepted effect's
   model after step 6 (:func:`_stack_effect_stage`).
5. Residual analysis of the base model on the validation runs (:mod:`worm_pipe.sysid.residuals`).
6. Candidates: every vocabulary effect added to the base model (``CANDIDATE_WORKERS`` fitted at once,
   in threads), all parameters refitted from two starts: the base fit with the effect at its null
   value (small, not off: :func:`worm_pipe.sysid.effects.effect_specs` says why), and a staged fit from the nominal
   values with the effect's grid point of lowest short-horizon cost
   (:func:`worm_pipe.sysid.effects.effect_specs`); accepted by
   :func:`worm_pipe.sysid.candidates.select`.
   For each candidate the Jacobian tells whether its effect can be told apart from changes of
   the base parameters on these data (its sensitivity columns inside their span).
7. ``unmodelled``: when even the best named model leaves an error above twice the noise floor,
   a sparse output correction (sequentially thresholded least squares over a library of
   drive signals: voltage, voltage squared, voltage rate, time) is fitted to the base model's
   residual on the fit runs and refitted jointly; it goes through the same
   :func:`worm_pipe.sysid.candidates.select` rule as the named effects, against the best model so far (the
   accepted named model, else the base model; its nrmse no better than the best named one's); if
   selected, the effect is ``unmodelled`` and the evidence names the signals it uses.

``error_before`` is the fitted base model, ``error_after`` the accepted model (= before when the
effect is ``none``); ``params_before`` are the nominal values (the fit's start),
``params_after`` the accepted model's values. Extra keys: ``error_nominal``, ``params_base_fit``,
``indistinguishable``, ``timing_s``, ``missing_samples``.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from worm_env.config import TERMS, save_machine
from worm_env.errors import InputError
from worm_env.simulate import substeps_for
from worm_pipe.sysid import metrics, residuals, uncertainty, voltage
from worm_pipe.sysid.candidates import (
    MARGIN_REASON,
    UNSEEN_REASON,
    Candidate,
    CandidateFit,
    Selection,
    fit_candidates,
    select,
    selection_margin,
)
from worm_pipe.sysid.dataset import Dataset, load_dataset
from worm_pipe.sysid.effects import HELD_NAMES, PRIORS, VOCABULARY, base_specs, effect_specs
from worm_pipe.sysid.fit import (
    CORR_UNIT,
    MAX_DT,
    FitResult,
    Model,
    Objective,
    RunData,
    Start,
    at_noise,
    demean,
    fit,
    pooled,
    predictions,
    stages,
    truncate,
)
from worm_pipe.sysid.report import REPORT_OUTPUTS, build_report, write_report
from worm_pipe.sysid.threads import one_blas_thread, parallel_map

MIN_SAMPLES = 200
JOINT_DRAWS = 16  # parameter sets in calibrated_draws.yaml (worm-design scores on the first --draws of them)
INDISTINGUISHABLE_TOL = 1e-4  # fraction of an effect's sensitivity outside the base span (structural
# degeneracies such as incline vs friction levels sit near 1e-6; local near-collinearity near 1e-3)
UNMODELLED_FACTOR = 2.0  # best named model rmse above this x noise floor = structure left
LIBRARY = ("voltage", "voltage^2", "voltage_rate", "time")
CANDIDATE_WORKERS = 2  # candidates fitted at once (threads): the 2-core machine of the speed target
STACK_STEP = math.log(1.1)  # first search step of the stack's stiffness and damping (log units, 10 %)
STACK_NFEV = 20  # evaluations of each warm refit of the stack search on its short horizons
STACK_FULL_MOVE_NFEV = 8  # the same on the whole runs (the last compass), but for the base model's search
STACK_HORIZONS = (600, 1200)  # samples: the stack search's horizons (halving the step at each)
STACK_MOVES = 4  # compass moves at most per horizon
STACK_FULL_NFEV = 40  # evaluations of the whole-run refit at the values found
STACK_FULL_MOVES = 3  # compass moves at most on the whole runs, from the better of the search and the base fit


def split_runs(names: list[str]) -> tuple[list[str], list[str]]:
    """Every third run (sorted by stem) validates; with fewer than three runs, the last one."""
    names = sorted(names)
    if len(names) < 2:
        raise InputError(
            f"dataset has {len(names)} run; need at least 2 (one to fit, one to validate)"
        )
    val = [n for i, n in enumerate(names) if i % 3 == 2] or [names[-1]]
    return [n for n in names if n not in val], val


def check_fittable(ds: Dataset) -> float:
    """Refuse data that cannot identify anything, instead of reporting numbers; the noise floor."""
    if len(ds.runs) < 2:  # here, not only at the split: worm-design's --overwrite clears OUT after this check
        raise InputError(f"{ds.path}: dataset has {len(ds.runs)} run; need at least 2 (one to fit, one to validate)")
    dts = [r.dt for r in ds.runs]
    if max(dts) > 1.01 * min(dts):
        raise InputError(f"{ds.path}: runs have different sample steps ({min(dts):g} to {max(dts):g} s); "
                         "record every run of a dataset at one rate (docs/formats.md)")
    for r in ds.runs:
        if r.n < MIN_SAMPLES:
            raise InputError(
                f"{r.csv_path}: {r.n} samples is too short to fit; need at least {MIN_SAMPLES}"
            )
        for b in (0, 1):
            if r.has_block[b] and np.isfinite(r.x[:, b]).sum() < MIN_SAMPLES // 2:
                raise InputError(
                    f"{r.csv_path}: column x{b + 1}: only {np.isfinite(r.x[:, b]).sum()} samples present; "
                    f"too few to fit (need {MIN_SAMPLES // 2})"
                )
    floor = estimate_noise(ds)
    v_range = ds.machine.flat["actuator.v_max"] - ds.machine.flat["actuator.v_min"]
    if all(np.ptp(r.voltage) < 0.01 * v_range for r in ds.runs):
        raise InputError(f"{ds.path}: the voltage does not vary in any run; nothing drives the machine")
    spans = [np.nanmax(r.x[:, b]) - np.nanmin(r.x[:, b]) for r in ds.runs for b in (0, 1) if r.has_block[b]]
    if max(spans) < 10.0 * floor:
        raise InputError(
            f"{ds.path}: no motion: positions span at most {max(spans):.3g} m, within 10x the noise "
            f"floor {floor:.3g} m; nothing to fit"
        )
    if floor <= 0.0:  # noiseless (simulated, or quantised to a constant): weight by the declared noise
        floor = ds.runs[0].noise_std_m or 1e-12
    return floor


def estimate_noise(ds: Dataset) -> float:
    vals = [metrics.noise_floor(r.x[:, b]) for r in ds.runs for b in (0, 1) if r.has_block[b]]
    return float(np.sqrt(np.mean(np.square(vals))))


def errors(val, preds, corr=None) -> dict[str, float]:
    """RMS and normalised RMS error of predictions on runs, offsets removed, all runs pooled (the report's
    ``error_before``/``error_after`` rule)."""
    m, p = pooled(val, preds, corr)
    return {"rmse_m": metrics.rmse(m, p), "nrmse": metrics.nrmse(m, p)}


def _bic(res: FitResult, extra_k: int = 0, rss: float | None = None) -> float:
    return metrics.bic_gaussian(res.rss_m2 if rss is None else rss, res.n, res.k + extra_k)


# ----------------------------------------------------------------------------- base and candidates


def fit_base(cfg, known, fit_rd, sigma) -> FitResult:
    model = Model(cfg, base_specs(cfg, known), fit_rd[0].dt)
    th0 = model.theta_of({})
    starts = [Start(th0, staged=True)]
    for f in (0.6, 1.6):  # friction levels scaled: the cost is sharp in them
        th = th0.copy()
        for i, s in enumerate(model.specs):
            if s.kind == "log" and "static_" in s.name:
                th[i] += math.log(f)
        starts.append(Start(th))
    return fit(model, fit_rd, sigma, starts, workers=CANDIDATE_WORKERS)


def _refit_at(res: FitResult, values: dict[str, float], fit_rd, sigma, max_nfev: int = STACK_NFEV) -> FitResult:
    """The fit ``res`` refitted (warm, few evaluations) with held parameters set to ``values``."""
    model = Model(res.model.cfg.with_values(values), res.model.specs, res.model.dt, corr_active=res.model.corr_active)
    return fit(model, fit_rd, sigma, [Start(res.theta)], max_nfev=max_nfev)


def _stack_at(res: FitResult, u: tuple[float, float], ref: dict[str, float], runs, sigma,
              nfev: int = STACK_NFEV) -> FitResult:
    """``res`` refitted with the stack at log factors ``u`` on ``ref`` (stiffness, damping)."""
    return _refit_at(res, {n: ref[n] * math.exp(x) for n, x in zip(HELD_NAMES, u, strict=True)}, runs, sigma,
                     max_nfev=nfev)


def _pattern_search(center: FitResult, u0: tuple[float, float], step: float, ref, runs, sigma,
                    moves: int = STACK_MOVES, nfev: int = STACK_NFEV):
    """Compass search on the stack's log factors: the four neighbours at +-``step``, move to the best
    while it beats the centre (at most ``moves`` moves). Returns the centre, its u and every cost tried."""
    u, costs = u0, {u0: center}
    for _ in range(moves):
        around = [(round(u[0] + d[0], 9), round(u[1] + d[1], 9))
                  for d in ((step, 0.0), (-step, 0.0), (0.0, step), (0.0, -step))]
        todo = [v for v in around if v not in costs]
        # the neighbours are independent refits from the same centre: side by side, in this order
        costs.update(zip(todo, parallel_map(lambda v, c=costs[u]: _stack_at(c, v, ref, runs, sigma, nfev), todo,
                                            CANDIDATE_WORKERS), strict=True))
        best = min(costs, key=lambda k: costs[k].cost)
        if best == u:
            break
        u = best
    return costs[u], u, costs


def _curvature(costs: dict, u: tuple[float, float], step: float, axis: int) -> float:
    """d2 cost / du^2 along one axis through the centre and its two neighbours (0 where one is missing)."""
    pts = []
    for s in (-step, 0.0, step):
        v = list(u)
        v[axis] = round(v[axis] + s, 9)
        if tuple(v) not in costs:
            return 0.0
        pts.append(costs[tuple(v)].cost)
    return (pts[0] + pts[2] - 2.0 * pts[1]) / (step * step)


def profile_stack(base: FitResult, fit_rd, sigma, full_nfev: int = STACK_FULL_MOVE_NFEV) -> tuple[FitResult, dict]:
    """Actuator stiffness and damping by a search of the refitted cost over growing horizons.

    Why not in the gradient fit: the positions show them only through the stack's ringing, and over a
    long run the stick-slip events it shifts make the output error a needle in them (measured on a
    6 x 6000 no-effect twin with the command: 1 % in stiffness moves the cost 10-20x, the true values
    leave the noise, 5 % off leaves 24x on validation). On short horizons, with the friction refitted
    at each point, the cost is smooth on a few-% scale and lowest near the truth. So: a compass
    search on (log stiffness, log damping) at each horizon of ``STACK_HORIZONS`` (samples; the first
    ``STACK_STEP``, halved at each longer horizon), every point the base model refitted warm
    (``STACK_NFEV`` evaluations) on that horizon; then the whole runs refitted at the values found
    (``search_cost``). From the better of that and the base fit, a last compass on the whole runs at
    the last step (at most ``STACK_FULL_MOVES`` moves, ``full_nfev`` evaluations a refit) moves only where
    the fit's own cost falls, so the
    search never ends worse than the base fit. Per parameter: the value, its factor on the start, the
    costs tried on the last short horizon, that horizon's curvature (d2 cost / d(log value)^2; fewer
    samples than the fit, so the interval it gives is on the wide side) and its step.
    """
    ref = {n: float(base.model.flat0[n]) for n in HELD_NAMES}
    n = min(rd.volt.size for rd in fit_rd)
    horizons = [h for h in STACK_HORIZONS if h < n] or [n]
    u, step, center, costs = (0.0, 0.0), STACK_STEP, base, {}
    for i, h in enumerate(horizons):
        runs = [truncate(rd, h) for rd in fit_rd] if h < n else list(fit_rd)
        center = _stack_at(center, u, ref, runs, sigma)
        step = STACK_STEP / 2**i
        center, u, costs = _pattern_search(center, u, step, ref, runs, sigma)
    values = {nm: ref[nm] * math.exp(x) for nm, x in zip(HELD_NAMES, u, strict=True)}
    full = _refit_at(center, values, fit_rd, sigma, max_nfev=STACK_FULL_NFEV)
    start, u_start = (full, u) if full.cost < base.cost else (base, (0.0, 0.0))
    # a last compass on the whole runs from the better of the two: it only lowers the fit's own cost
    best, u_best, _ = _pattern_search(start, u_start, step, ref, fit_rd, sigma, moves=STACK_FULL_MOVES,
                                      nfev=full_nfev)
    out = {}
    for axis, name in enumerate(HELD_NAMES):
        value = float(best.model.flat0[name])
        out[name] = {"value": value, "factor_on_start": value / ref[name],
                     "costs": {f"{math.exp(k[axis]):.4g}": float(r.cost) for k, r in sorted(costs.items())
                               if k[1 - axis] == u[1 - axis]},
                     "curvature": _curvature(costs, u, step, axis), "step": float(step), "horizon": int(horizons[-1]),
                     "search_cost": float(full.cost), "base_cost": float(base.cost), "full_cost": float(best.cost),
                     "full_moves": int(round(abs(u_best[axis] - u_start[axis]) / step))}
    return best, out


def held_out_check(start: FitResult, start_rmse: float, searched: FitResult, prof: dict,
                   val_rd) -> tuple[FitResult, dict, tuple[list, dict] | None]:
    """The stack search's result, kept only where it predicts the validation runs no worse than its start.

    ``start_rmse``: the start's validation error (the caller has it). Returns the kept fit, the
    record, and the searched fit's (validation predictions, errors) where it was evaluated.

    Why: the fit runs' cost can fall along the stack's values for a reason the held-out runs do not
    share (model error that a softer or stiffer stack absorbs). Measured on the 3 x 2000
    bristle-compliance twin with the command recorded: the search on the accepted model lowered the
    fit cost 4059 -> 3887 by moving the stiffness to 0.74x and the damping to 1.25x the truth, and
    raised the validation error 2.9e-8 -> 1.4e-7 m (the truth: 2.9e-8); a drive designed on that
    machine did 11.75 mm/s on the true one, where one designed at the nominal stack did 21.76. One
    held-out comparison per search, a single yes or no, so the validation error it reports stays
    nearly an out-of-sample number. Per name the record gains ``searched_value``, ``held_out_rmse_m``
    (``start``, ``searched``) and ``kept`` (``searched`` or ``start``); ``value`` and
    ``factor_on_start`` are the kept model's. Where the start is kept, the two disagree, and the
    value's interval reaches the searched value (`worm_pipe.sysid.uncertainty.profiled`).

    Applied to every search: the base model's (since session 35, measured in session 34), the accepted effect's and the
    accepted correction's. On the base model's it was tried twice before and not kept (session 32:
    better no-effect cells, but the noisy tether twin down 2.72x, under 3x). Session 34, once the
    integrator took the stack force at the step's start: driven by the noisy channel's estimate, the
    base search on the seed-1 no-effect twin went to 0.72x / 0.68x the true stack (fit cost 5207
    against the truth's 7604; with the TRUE voltage the truth wins, 3768 against 4684) and validated
    at 24.6x the floor; checked, 8.7x, and the noisy tether twins are down 5.5x and 23x (docs/sysid.md).
    Session 12: on the 3 x 2000 sensor-crosstalk twin it
    refused the base search (validation 4.18e-7 against the start's 1.92e-7 m), and from that better base the unmodelled
    correction, which finds the crosstalk exactly either way (3.08 and 1.77 nm/V, true 3 and 2), took
    21 nm of RMS off, under the selection's margin (one 28 nm floor); the twin was named ``none``. A
    margin in quadrature would accept it (87 nm explained) but took 4 of 5 no-effect twins too
    (:mod:`worm_pipe.sysid.candidates`, rule 1b).
    """
    evaluated = None
    if searched is not start:
        preds = predictions(searched.model, searched.theta, val_rd)
        evaluated = (preds, errors(val_rd, preds))
    err = {"start": float(start_rmse), "searched": float(start_rmse if evaluated is None else evaluated[1]["rmse_m"])}
    kept, which = (searched, "searched") if err["searched"] <= err["start"] else (start, "start")
    out = {}
    for name, rec in prof.items():
        value = float(kept.model.flat0[name])
        out[name] = {**rec, "value": value, "factor_on_start": value / float(start.model.flat0[name]),
                     "searched_value": float(searched.model.flat0[name]), "held_out_rmse_m": dict(err), "kept": which}
    return kept, out, evaluated


def _effect_model(base: FitResult, effect: str, fit_rd, sigma, stack0: dict[str, float] | None = None):
    """The candidate's model and its two starts: (model, warm start, cold model, cold start).

    1: warm, the base fit with the effect at its null value (small, not off: a kick off the base fit,
       `worm_pipe.sysid.effects.effect_specs`);
    2: cold, staged from the nominal base values (the base fit may be distorted by the missing effect),
       the stack at ``stack0`` (its nominal values; the base's stack search absorbs the effect too:
       on a 6 x 6000 compliant-bristle record the candidate from the searched stack, 1.40x / 0.83x,
       stayed at the base's error, 0.119 nrmse, and from the nominal stack reached 0.0054), and the
       grid point of lowest cost over the first stage's horizon.
    """
    especs, null, grid = effect_specs(effect)
    flat = dict(base.model.flat0)
    for s in especs:  # the key's presence switches the term on; theta sets its value in the fit
        th = grid[0][s.name]
        flat[s.name] = s.ref * math.exp(th) if s.kind == "log" else s.ref * th
    cfg = base.model.cfg.replace_flat(flat)
    model = Model(cfg, [*base.model.specs, *especs], base.model.dt)
    cold = Model(cfg.with_values(stack0), model.specs, model.dt) if stack0 else model
    warm = Start(np.concatenate([base.theta, [null[s.name] for s in especs]]))
    nominal = base.model.theta_of({})
    cands = [np.concatenate([nominal, [g[s.name] for s in especs]]) for g in grid]
    obj = Objective(cold, stages(fit_rd)[0], sigma)
    costs = [float(np.sum(obj.fun(c) ** 2)) for c in cands]
    return model, warm, cold, Start(cands[int(np.argmin(costs))], staged=True)


def span_residual(jac: np.ndarray, k_base: int) -> np.ndarray:
    """For each extra column: the fraction of its norm outside the span of the base columns."""
    b, e = jac[:, :k_base], jac[:, k_base:]
    coef, *_ = np.linalg.lstsq(b, e, rcond=None)
    out = np.linalg.norm(e - b @ coef, axis=0) / np.maximum(np.linalg.norm(e, axis=0), 1e-300)
    return out


def significance(res: FitResult, names) -> float:
    """The largest |value| / standard error among ``names`` (an effect's own parameters; 0 is each one's
    absence, and for a stiffness the ratio is that of its compliance 1 / k by the delta method): the
    candidate rule's test that the fit data see the effect (`worm_pipe.sysid.candidates`, rule 1c).

    The standard errors are the in-sample ones of the Wald test: the fit runs' residual variance,
    inflated for the residual's autocorrelation (`worm_pipe.sysid.uncertainty`), without the report's
    held-out scale. Why: that scale is the validation error, so it also grows with what the candidate's
    structure cannot represent; measured on the 3 x 2000 matrix's Prandtl-Ishlinskii twins of seed 1,
    whose Bouc-Wen candidate lowers the validation error 3x, it put the candidate at 1.8-2.0 standard
    errors (in-sample: 27-37), while the no-effect twins' false hysteresis candidates stay at 0.01-0.30
    in-sample. NaN standard errors are skipped; none finite gives NaN (not significant)."""
    res = dataclasses.replace(res, held_out_s2=0.0)
    stderr, _ = uncertainty.intervals(res)
    vals = res.values
    with np.errstate(divide="ignore", invalid="ignore"):  # x / 0 -> inf, 0 / 0 and NaN -> NaN
        z = np.abs([vals[n] for n in names]) / np.asarray([stderr[n] for n in names], float)
    return float(np.nanmax(z)) if not np.all(np.isnan(z)) else math.nan


def candidate_fit(effect, base: FitResult, fit_rd, val_rd, sigma,
                  stack0: dict[str, float] | None = None, cold_start: bool = True) -> CandidateFit:
    """The effect added to ``base`` and fitted from the warm and the cold start (:func:`_effect_model`;
    the cold one is skipped where the warm one reaches the noise, or where ``cold_start`` is False);
    the lower cost is kept."""
    t0 = time.perf_counter()
    model, warm, cold, cold_th = _effect_model(base, effect, fit_rd, sigma, stack0)
    res = fit(model, fit_rd, sigma, [warm])
    if cold_start and not at_noise(res.cost, res.n):
        res_c = fit(cold, fit_rd, sigma, [cold_th])
        res = dataclasses.replace(min(res, res_c, key=lambda r: r.cost), nfev=res.nfev + res_c.nfev, starts=2)
    model = res.model
    preds = predictions(model, res.theta, val_rd)
    err = errors(val_rd, preds)
    outside = span_residual(res.jac, base.k)
    kb = base.k
    coef, *_ = np.linalg.lstsq(res.jac[:, :kb], res.jac[:, kb:], rcond=None)
    weight = np.abs(coef).max(axis=1) * np.linalg.norm(res.jac[:, :kb], axis=0)
    absorbers = [model.names[i] for i in np.argsort(weight)[::-1][:4] if weight[i] > 0.05 * weight.max()]
    return CandidateFit(
        nrmse=err["nrmse"], bic=_bic(res), params=res.values, predictions=preds,
        significance=significance(res, TERMS[effect]),
        extra={"result": res, "errors": err, "outside_span": float(outside.max()), "absorbers": absorbers,
               "seconds": time.perf_counter() - t0, "nfev": res.nfev},
    )


# ----------------------------------------------------------------------------- unmodelled


def library(runs: list[RunData], scale: np.ndarray | None = None) -> tuple[list[np.ndarray], np.ndarray]:
    """Library columns (n, K) per run, divided by their std over ``runs`` (or by ``scale``).

    Built from the drive only (voltage, its square, its rate, time), so the columns are data, not
    model outputs, and the correction can be fitted jointly with the physical parameters.
    """
    cols = []
    for rd in runs:
        v = rd.volt
        t = np.arange(v.size) * rd.dt
        cols.append(np.stack([v, v**2, np.gradient(v, rd.dt), t], axis=1))
    if scale is None:
        scale = np.maximum(np.concatenate(cols).std(axis=0), 1e-300)
    return [c / scale for c in cols], scale


def stlsq(runs: list[RunData], preds, threshold: float = 0.02, iters: int = 5) -> np.ndarray:
    """Sequentially thresholded least squares of the residual on the library, per block.

    Returns coefficients (K, 2) in metres per unit (normalised) column; a term whose
    contribution is below ``threshold`` of the largest is dropped and the rest refitted.
    """
    coef = np.zeros((len(LIBRARY), 2))
    for b in range(2):
        rows_a, rows_y = [], []
        for rd, x in zip(runs, preds, strict=True):
            m = rd.mask[:, b] > 0
            if not m.any():
                continue
            r = np.asarray(demean(rd.meas, rd.mask) - demean(x, rd.mask))[:, b]
            lib = np.asarray(demean(rd.lib, np.repeat(rd.mask[:, b : b + 1], rd.lib.shape[1], axis=1)))
            rows_a.append(lib[m])
            rows_y.append(r[m])
        if not rows_a:
            continue
        a, y = np.concatenate(rows_a), np.concatenate(rows_y)
        active = np.ones(a.shape[1], bool)
        c = np.zeros(a.shape[1])
        for _ in range(iters):
            c = np.zeros(a.shape[1])
            c[active] = np.linalg.lstsq(a[:, active], y, rcond=None)[0]
            keep = np.abs(c) >= threshold * max(np.abs(c).max(), 1e-300)
            if (keep == active).all():
                break
            active = keep
        coef[:, b] = c
    return coef


@dataclasses.dataclass
class Correction:
    """A fitted output correction: the joint fit, its validation predictions, its SI coefficients by
    name, and the fit and validation runs with their library columns (what refits of it need)."""

    res: FitResult
    preds: list
    named: dict[str, float]
    fit_rd: list[RunData]
    val_rd: list[RunData]
    scale: np.ndarray


def _named_correction(model: Model, theta: np.ndarray, scale: np.ndarray) -> dict[str, float]:
    """The correction's active coefficients in SI per column unit, by ``correction.<block>.<column>``."""
    coef = np.zeros(model.corr_active.shape)
    coef[model.corr_active] = theta[model.n_phys :] * CORR_UNIT
    return {f"correction.{blk}.{name}": float(coef[j, b] / scale[j])
            for j, name in enumerate(LIBRARY) for b, blk in enumerate(("x1", "x2")) if model.corr_active[j, b]}


def fit_correction(base: FitResult, fit_rd, val_rd, sigma) -> Correction:
    """Sparse output correction, its terms chosen by STLSQ on the base residual, then refitted
    jointly with the base parameters (the base fit was distorted by what it could not model)."""
    libs, scale = library(fit_rd)
    fit_c = [dataclasses.replace(r, lib=lb) for r, lb in zip(fit_rd, libs, strict=True)]
    vlibs, _ = library(val_rd, scale)
    val_c = [dataclasses.replace(r, lib=lb) for r, lb in zip(val_rd, vlibs, strict=True)]
    coef0 = stlsq(fit_c, predictions(base.model, base.theta, fit_rd))
    active = coef0 != 0.0
    model = Model(base.model.cfg, base.model.specs, base.model.dt, corr_active=active)
    c0 = coef0[active] / CORR_UNIT
    starts = [
        Start(np.concatenate([base.model.theta_of({}), c0]), staged=True),
        Start(np.concatenate([base.theta, c0])),
    ]
    res = fit(model, fit_c, sigma, starts)
    return Correction(res, predictions(model, res.theta, val_c), _named_correction(model, res.theta, scale),
                      fit_c, val_c, scale)


# ----------------------------------------------------------------------------- driver


def _analysis_signals(val_rd, preds) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Pooled residual (both blocks, validation runs) and the signals it is analysed against."""
    rs, sig = [], {k: [] for k in ("velocity", "position", "voltage", "recent_voltage", "voltage_rate",
                                   "distance", "time")}
    for rd, x in zip(val_rd, preds, strict=True):
        r = np.asarray(demean(rd.meas, rd.mask) - demean(x, rd.mask))
        t = np.arange(rd.volt.size) * rd.dt
        for b in range(2):
            m = rd.mask[:, b] > 0
            if not m.any():
                continue
            s = residuals.standard_signals(t, x[:, b], inputs=rd.volt, history_s=1e-3)
            rs.append(r[m, b])
            sig["velocity"].append(s["velocity"][m])
            sig["position"].append(x[m, b])
            sig["voltage"].append(rd.volt[m])
            sig["recent_voltage"].append(s["recent_input"][m])
            sig["voltage_rate"].append(np.gradient(rd.volt, rd.dt)[m])
            sig["distance"].append(s["distance"][m])
            sig["time"].append(t[m])
    return np.concatenate(rs), {k: np.concatenate(v) for k, v in sig.items()}


@dataclasses.dataclass
class _State:
    """What the stages of :func:`identify` hand on (filled stage by stage)."""

    ds: Dataset
    floor: float
    fit_names: list[str]
    val_names: list[str]
    fit_rd: list[RunData]
    val_rd: list[RunData]
    vest: dict[str, voltage.Estimate]
    t_start: float
    commands: dict = dataclasses.field(default_factory=dict)  # run -> voltage.CommandFit (runs with a command)
    err_nominal: dict = dataclasses.field(default_factory=dict)
    base: FitResult | None = None
    base_preds: list = dataclasses.field(default_factory=list)
    err_base: dict = dataclasses.field(default_factory=dict)
    base_bic: float = 0.0
    t_base: float = 0.0
    an_base: residuals.ResidualAnalysis | None = None
    r_base: np.ndarray | None = None
    signals: dict = dataclasses.field(default_factory=dict)
    fitted: list = dataclasses.field(default_factory=list)
    sel: object = None
    floor_nrmse: float = 0.0
    indist: list = dataclasses.field(default_factory=list)
    effect: str = "none"
    rows: list = dataclasses.field(default_factory=list)
    final_res: FitResult | None = None
    final_preds: list = dataclasses.field(default_factory=list)
    err_after: dict = dataclasses.field(default_factory=dict)
    correction: dict = dataclasses.field(default_factory=dict)
    best_named_rmse: float = 0.0
    structure: dict = dataclasses.field(default_factory=dict)
    input_floor: float = 0.0  # m: what the voltage estimate's own uncertainty moves the predictions
    eff_floor: float = 0.0  # m: sqrt(position floor^2 + input floor^2), the selection's floor
    stack: dict = dataclasses.field(default_factory=dict)  # the stack stiffness/damping search
    stack_on: str = "base"  # the model the stack search of `stack` ran on: base, the accepted effect, or unmodelled
    timing: dict = dataclasses.field(default_factory=dict)  # s, later stages' fits (report.json timing_s)


def identify(dataset_dir: str | Path, out_dir: str | Path, progress: bool = True, bootstrap: int = 0,
             clear_out: bool = False) -> dict:
    """Run the whole identification and write the report; returns the report dict.

    ``clear_out``: empty ``out_dir`` first (``--overwrite``), only once the results are there to
    write: bad data, a failed fit or Ctrl-C leave the previous results as they were.

    Stages: :func:`load_state` (validate, split, voltage estimate), :func:`_fit_base_stage`,
    :func:`_analyse_base`, :func:`_candidates_stage`, then :func:`_final_stages` (side by side: the
    accepted model's stack search and second-effect fits; the correction's fit, :func:`_unmodelled_stage`
    and the report's :func:`_products`), then :func:`_write`.
    BLAS runs on one thread throughout (`worm_pipe.sysid.threads.one_blas_thread`: the fits are two
    threads of their own).
    """
    with one_blas_thread():
        return _identify(dataset_dir, out_dir, progress, bootstrap, clear_out)


def _identify(dataset_dir, out_dir, progress: bool, bootstrap: int, clear_out: bool) -> dict:
    st = load_state(dataset_dir)
    _fit_base_stage(st)
    st.input_floor = input_floor(st.base, st.val_rd, st.vest)
    st.eff_floor = float(np.hypot(st.floor, st.input_floor))
    _analyse_base(st)
    _candidates_stage(st, progress)
    with tempfile.TemporaryDirectory(prefix="worm_identify_") as staging:  # the plots, until they are written
        second, products = _final_stages(st, progress, bootstrap, Path(staging))
        st.structure = residual_structure(st.val_rd, st.final_preds, st.eff_floor, st.err_after["rmse_m"], second)
        if clear_out and Path(out_dir).is_dir():
            from worm_env.cli_common import clear_folder

            clear_folder(Path(out_dir), REPORT_OUTPUTS)
        return _write(st, Path(out_dir), products)


def _final_stages(st: _State, progress: bool, bootstrap: int, staging: Path) -> tuple[Selection | None, _Products]:
    """After the candidates, two jobs side by side (threads); returns the pair rule's selection and the
    report's products.

    - the accepted model's stack search (:func:`_stack_effect_stage`), then the pair rule's fits on it
      (:func:`_second_effect_stage`);
    - the unmodelled correction's fit (:func:`_correction_fit`: it needs only the base model), then,
      once the search is done, the unmodelled decision (:func:`_unmodelled_stage`) and the report's
      products on the final model (:func:`_products`: intervals, joint draws, plots into ``staging``).

    The pair rule's fits do not change the final model (they say only whether the residual holds
    structure), so the products are made beside them; where the correction wins, their answer is
    dropped (the rule asks about a named model). Run one after the other in this order, the jobs give
    the same report (a slow test). Why side by side: on the 6 x 6000 noisy Bouc-Wen twin (seed 0) the
    products took 9.8 s on one core after the pair rule's four fits, whose last one ran alone for ~10 s.
    """
    best_named = _best_named_rmse(st)  # before the search changes the accepted candidate's errors
    searched = threading.Event()

    def accepted() -> Selection | None:
        try:
            _stack_effect_stage(st)
        finally:
            searched.set()
        return _second_effect_stage(st, progress)

    def final() -> _Products:
        corr = _correction_fit(st, best_named)
        searched.wait()  # the decision compares with the searched accepted model
        _unmodelled_stage(st, corr)
        return _products(st, bootstrap, staging)

    second, products = parallel_map(lambda job: job(), [accepted, final], 2)
    return (None if st.effect == "unmodelled" else second), products


def load_state(dataset_dir) -> _State:
    """Load and validate every run, split them, estimate each run's stack voltage (what every fit and
    every study of a folder starts from: `worm_pipe.sysid.stack_study`, `worm_pipe.sysid.truth`)."""
    t_start = time.perf_counter()
    ds = load_dataset(dataset_dir)
    floor = check_fittable(ds)
    fit_names, val_names = split_runs([r.name for r in ds.runs])
    commands = {r.name: _command_fit(r) for r in ds.runs if voltage.COMMAND_COLUMN in r.extra}
    # each run's estimate is its own (numpy and scipy, which release the GIL): the runs side by side
    inputs = dict(zip([r.name for r in ds.runs],
                      parallel_map(lambda r: _run_input(r, commands.get(r.name)), ds.runs, CANDIDATE_WORKERS),
                      strict=True))
    vest = {n: e for n, (e, _) in inputs.items()}
    rd = {n: d for n, (_, d) in inputs.items()}
    return _State(ds, floor, fit_names, val_names, [rd[n] for n in fit_names], [rd[n] for n in val_names],
                  vest, t_start, commands=commands)


def _run_input(r, cf: voltage.CommandFit | None) -> tuple[voltage.Estimate, RunData]:
    """A run's stack-voltage estimate and the run as the fit sees it, driven by that estimate."""
    if cf is not None and cf.adequate:  # the stack voltage rebuilt from the command: no estimate needed
        return (voltage.Estimate(cf.volt, cf.noise_v, 0.0, None),
                dataclasses.replace(RunData.from_run(r, cf.volt), sub=cf.sub))
    est = voltage.estimate(r.voltage, r.sensor.get("voltage_noise_std_v"), r.dt)
    return est, RunData.from_run(r, est.volt)


def _command_fit(run) -> voltage.CommandFit:
    """The amplifier fitted from a run's recorded command to its recorded voltage (one exit-2 error if unusable)."""
    cmd = run.extra[voltage.COMMAND_COLUMN]
    if cmd.dtype.kind != "f" or not np.all(np.isfinite(cmd)):
        raise InputError(f"{run.csv_path}: column '{voltage.COMMAND_COLUMN}' must hold a number (V) in every row")
    n_sub = substeps_for(run.dt, MAX_DT)  # the fit's sub-step grid
    sigma = run.sensor.get("voltage_noise_std_v")
    return voltage.from_command(cmd, run.voltage, run.machine.flat, run.dt, n_sub, sigma)


def _fit_base_stage(st: _State) -> None:
    """The base fit, its stack search (held-out checked: :func:`held_out_check`) and its validation error.

    Every warm refit of the search gets ``STACK_NFEV`` (20) evaluations, the last compass on the whole
    runs too; the later searches give that compass ``STACK_FULL_MOVE_NFEV`` (8). Why 20 (was 8 everywhere;
    on the centred step with the held-out check): with 8, the clean seed-0 tether twin's base stack stayed
    at the nominal 0.90x / 0.89x of the truth, where the chirp scores 12-14x the floor whatever the
    friction, and the tether candidate took the error down only 2.87x; with 20 on the base search, 20.4x,
    but on the accepted model's search too, or it fell back to 2.86x (session 35's matrices). Why 8 on the
    later whole-run compass: with 20 there the 6 x 6000 Bouc-Wen twin (noisy, seed 0) took 128 s (its
    accepted model's search 39.3 s), over the 2-minute target; with 8, 113.7 s (30.2 s), the same 7.8x
    down, and the tether twin 20.4x again."""
    base_cfg = st.ds.machine.without_terms()
    nominal_model = Model(base_cfg, base_specs(base_cfg, st.ds.known), st.fit_rd[0].dt)
    st.err_nominal = errors(st.val_rd, predictions(nominal_model, nominal_model.theta_of({}), st.val_rd))
    start = fit_base(base_cfg, st.ds.known, st.fit_rd, st.floor)
    searched, prof = profile_stack(start, st.fit_rd, st.floor, full_nfev=STACK_NFEV)
    start_preds = predictions(start.model, start.theta, st.val_rd)
    start_err = errors(st.val_rd, start_preds)
    st.base, st.stack, evaluated = held_out_check(start, start_err["rmse_m"], searched, prof, st.val_rd)
    st.base_preds, st.err_base = evaluated if st.base is searched else (start_preds, start_err)
    st.base_bic = _bic(st.base)
    st.t_base = time.perf_counter() - st.t_start


def _analyse_base(st: _State) -> None:
    st.r_base, st.signals = _analysis_signals(st.val_rd, st.base_preds)
    st.an_base = residuals.analyse(st.r_base, st.signals, 1.0 / st.fit_rd[0].dt)


def _fit_effects(st: _State, on: FitResult, effects, progress: bool, desc: str, cold_start: bool = True) -> list:
    """Each effect added to the model `on` and fitted (`candidate_fit`), CANDIDATE_WORKERS at a time."""
    stack0 = {n: float(st.ds.machine.flat[n]) for n in HELD_NAMES}  # the cold starts' stack: nominal
    cands = [Candidate(e, TERMS[e], lambda e=e: candidate_fit(e, on, st.fit_rd, st.val_rd, st.floor, stack0,
                                                                cold_start))
             for e in effects]
    return fit_candidates(cands, progress=progress, desc=desc, workers=CANDIDATE_WORKERS)


def _candidates_stage(st: _State, progress: bool) -> None:
    st.fitted = _fit_effects(st, st.base, VOCABULARY, progress, "candidates")
    meas_val, _ = pooled(st.val_rd, st.base_preds)
    st.floor_nrmse = st.eff_floor / float(np.std(meas_val))
    st.sel = sel = _beside_the_next(st, select(st.err_base["nrmse"], st.base_bic, st.fitted,
                                               floor_nrmse=st.floor_nrmse), progress)
    st.indist = [{"effect": c.effect, "like": f.extra["absorbers"], "outside_span": f.extra["outside_span"]}
                 for c, f in st.fitted if f.extra["outside_span"] < INDISTINGUISHABLE_TOL]
    acc = sel.accepted
    if acc is not None:
        st.final_res, st.final_preds = acc.fit.extra["result"], acc.fit.predictions
        st.err_after = acc.fit.extra["errors"]
    else:
        st.final_res, st.final_preds, st.err_after = st.base, st.base_preds, st.err_base
    st.rows = sel.rows()
    st.effect = sel.effect


def _beside_the_next(st: _State, sel: Selection, progress: bool) -> Selection:
    """Rule 1c (`worm_pipe.sysid.candidates`) judged again for the candidate with the lowest BIC, where rule
    1c alone refused it: its significance is taken in the model that holds the candidate with the next
    lowest BIC beside it (one warm fit), and the selection is made again with that value.

    Why: the test's standard errors scale with the candidate's own residual, and a second effect of the
    vocabulary left in that residual inflates them. Measured (session 35) on the slow suite's viscous +
    tether twins (noisy, seed 0, 3 x 2000, the fit on the centred step): viscous friction lowered the
    validation nrmse 0.35 -> 0.022 and BIC by 9700, and its likelihood ratio on the test's own scale was
    100, yet it lay 1.4 standard errors from its absence: its residual, 5.7x the noise RMS with an
    autocorrelation time of 187 samples, still held the tether, and the viscous term trades locally
    against the kinetic level and the Stribeck velocity (correlations -0.96 and +0.94; with those held,
    its standard error is 600x smaller). Beside the tether, the residual is the noise's. A term the data
    do not see stays refused: the no-effect twins' Bouc-Wen candidates, the case rule 1c was made for,
    bend to absorb base-fit error that is no effect of the vocabulary, and a second term does not take
    that error away.
    Only the lowest-BIC candidate is judged again: a refused candidate with a higher BIC than another
    that passes would not be taken anyway (rule 2)."""
    passed = [r for r in sel.results if r.eligible or r.reason.startswith(UNSEEN_REASON)]
    top = min(passed, key=lambda r: r.bic, default=None)
    if top is None or top.eligible:
        return sel
    others = [r for r in sel.results if r is not top and np.isfinite(r.bic)]
    if not others:
        return sel
    nxt = min(others, key=lambda r: r.bic)
    t0 = time.perf_counter()
    [(_, joint)] = _fit_effects(st, top.fit.extra["result"], [nxt.effect], progress, "beside", cold_start=False)
    st.timing[f"beside.{top.effect}+{nxt.effect}"] = time.perf_counter() - t0
    z = significance(joint.extra["result"], TERMS[top.effect])
    judged = dataclasses.replace(top.fit, significance=z,
                                 extra={**top.fit.extra, "alone": top.fit.significance, "beside": nxt.effect})
    st.fitted = [(c, judged if c.effect == top.effect else f) for c, f in st.fitted]
    return select(sel.base_nrmse, sel.base_bic, st.fitted, floor_nrmse=sel.floor_nrmse)


def _stack_effect_stage(st: _State) -> None:
    """The stack search again, on the accepted effect's model (kept where the fit runs' cost falls and
    the validation runs are predicted no worse: :func:`held_out_check`).

    Why: the base model's search sets the stack to what the base model needs, and where an effect is
    present the stack absorbs it (a compliant-bristle twin: stiffness 1.33-1.54x nominal, true 1.11x);
    the candidates are fitted with the stack held there. Searched again with the effect in the model,
    on the 6 x 6000 bristle twins the validation error fell 66x -> 13x the noise (command recorded) and
    176x -> 89x (record only), every bristle and friction value within 5 % of the truth. The accepted
    model's numbers (its row, error_after, the pair rule's reference) are then those of the searched one.
    """
    acc = st.sel.accepted
    if acc is None:
        return
    t0 = time.perf_counter()
    res0 = acc.fit.extra["result"]
    searched, prof = profile_stack(res0, st.fit_rd, st.floor)
    best, prof, evaluated = held_out_check(res0, acc.fit.extra["errors"]["rmse_m"], searched, prof, st.val_rd)
    st.timing["stack_search.effect"] = time.perf_counter() - t0
    st.stack, st.stack_on = prof, st.effect
    if best is res0:
        return
    preds, err = evaluated  # the searched fit's validation run, made once by the check
    acc.nrmse = acc.fit.nrmse = err["nrmse"]
    acc.bic = acc.fit.bic = _bic(best)
    acc.fit.params, acc.fit.predictions = best.values, preds
    acc.fit.extra.update(result=best, errors=err)
    st.final_res, st.final_preds, st.err_after = best, preds, err
    st.rows = st.sel.rows()


def _best_named_rmse(st: _State) -> float:
    """The lowest validation error of the base model and every fitted candidate."""
    return min([st.err_base["rmse_m"], *[f.extra["errors"]["rmse_m"] for _, f in st.fitted]])


def _correction_fit(st: _State, best_named_rmse: float) -> Correction | None:
    """The unmodelled correction's fit (:func:`fit_correction`) where the best named model so far leaves
    structure above the noise (``UNMODELLED_FACTOR``), else None.

    Run beside the accepted model's stack search (:func:`_final_stages`), on the best named error from
    before it. That search is kept only where it predicts the validation runs no worse
    (:func:`held_out_check`), so the error after it is no larger: wherever :func:`_unmodelled_stage`
    needs the correction, it was fitted here; where the search brought the error under the factor, it is
    not used. Measured on the 6 x 6000 noisy Prandtl-Ishlinskii twin (seed 0): the correction's fit took
    20.6 s, after the search and before the second-effect fits."""
    if best_named_rmse <= UNMODELLED_FACTOR * st.eff_floor:
        return None
    t0 = time.perf_counter()
    corr = fit_correction(st.base, st.fit_rd, st.val_rd, st.floor)
    st.timing["unmodelled"] = time.perf_counter() - t0
    return corr


def _unmodelled_stage(st: _State, corr: Correction | None) -> None:
    """When every named model leaves structure above the noise: a sparse data-driven correction
    (``corr``, from :func:`_correction_fit`), through the same :func:`worm_pipe.sysid.candidates.select`
    rule, against the best model so far (the accepted named one, else the base; its nrmse no better than
    the best named one's)."""
    fitted, acc = st.fitted, st.sel.accepted
    st.best_named_rmse = _best_named_rmse(st)
    if st.best_named_rmse <= UNMODELLED_FACTOR * st.eff_floor:
        return
    err_corr = errors(st.val_rd, corr.preds)
    bic_corr = _bic(corr.res)
    best_named_nrmse = min([st.err_base["nrmse"], *[f.nrmse for _, f in fitted]])
    row = {"effect": "unmodelled", "nrmse": err_corr["nrmse"], "bic": bic_corr, "accepted": False}
    ref_nrmse, ref_bic = (acc.nrmse, acc.bic) if acc is not None else (st.err_base["nrmse"], st.base_bic)
    corr_fit = CandidateFit(nrmse=err_corr["nrmse"], bic=bic_corr)
    sel_u = select(min(ref_nrmse, best_named_nrmse), ref_bic,
                   [(Candidate("unmodelled", tuple(corr.named), lambda: corr_fit), corr_fit)],
                   floor_nrmse=st.floor_nrmse)
    if sel_u.effect == "unmodelled":
        st.effect = "unmodelled"
        for r in st.rows:
            r["accepted"] = False
        row["accepted"] = True
        corr, err_corr = _stack_correction(st, corr, err_corr)
        row.update(nrmse=err_corr["nrmse"], bic=_bic(corr.res))
        st.final_res, st.final_preds, st.correction, st.err_after = corr.res, corr.preds, corr.named, err_corr
    st.rows.append(row)


def _stack_correction(st: _State, corr: Correction, err: dict) -> tuple[Correction, dict]:
    """The stack search on the accepted correction's model, held-out checked (:func:`held_out_check`).

    Why: the base model's stack absorbs what the correction explains (sensor crosstalk, position
    proportional to the voltage, looks like a stack that stretches more: on the 3 x 2000 crosstalk twin
    with the command recorded the base search ends at 0.71x / 0.74x the true stiffness / damping), and
    the correction is fitted with the stack held there. Measured on that twin's record-only slice
    (session 13): the search on the correction kept, validation 1.29e-7 -> 7.89e-8 m; with the command
    it was refused (1.55e-7 against 1.32e-7).
    """
    t0 = time.perf_counter()
    searched, prof = profile_stack(corr.res, corr.fit_rd, st.floor)
    kept, prof, evaluated = held_out_check(corr.res, err["rmse_m"], searched, prof, corr.val_rd)
    st.timing["stack_search.correction"] = time.perf_counter() - t0
    st.stack, st.stack_on = prof, "unmodelled"
    if kept is corr.res:
        return corr, err
    preds, err = evaluated
    return dataclasses.replace(corr, res=kept, preds=preds,
                               named=_named_correction(kept.model, kept.theta, corr.scale)), err


def _second_effect_stage(st: _State, progress: bool) -> Selection | None:
    """The pair rule's fit: every other effect of the vocabulary, added to the accepted model, through
    the same :func:`worm_pipe.sysid.candidates.select` rule with the accepted model as the reference
    (None when no named effect was accepted).

    Why nested fits: statistics of the accepted model's residual cannot tell a second effect from the
    base model's own floor (measured on the two-seed matrix: RMS over twice the floor and not white on
    35 of 42 single-effect cells); whether a second term pays on the validation runs, by the margin the
    first one had to pay, asks the question directly. Every other effect, not only those eligible on
    their own: beside a dominant effect the second may not pay against the base model (measured: viscous
    friction and tether drag at once, the tether alone was not eligible).

    From the accepted model only (each candidate's warm start, no cold one): the question is whether the
    second term improves on the accepted fit, the nested comparison. The cold start refits both effects
    from the nominal machine and can leave the accepted model's basin, which says the accepted fit is not
    its model's best, not that a second effect is there. Measured on the 42-cell 3 x 2000 matrix (33
    cells fit the rule; session 21): with the cold start 4 single-effect twins were flagged (on
    the seed-1 bristle twin, 12-bit, bristle + viscous from cold reached a fit cost of 4075 where the
    accepted bristle model stood at 8.7e4, and bristle + incline 4066: the noise's level, whatever the
    second term), from the warm start alone 1; on the viscous + tether twins (noisy, seeds 0 and 1, the
    record alone and with the command) both flag the tether on the same three of four, with the same
    nrmse (the warm start had found it there too); the four fits take about a sixth of the time.

    Not fitted where the accepted model's validation nrmse is no larger than the rule's margin
    (`candidates.selection_margin`, at least the effective noise floor): a second effect would need an
    nrmse of zero or less.
    The answer is the same without the fits (four nested fits, 26-50 s each on 6 x 6000 samples).
    The effect is the accepted candidate's own (not ``st.effect``, which the unmodelled decision beside
    this stage may change, :func:`_final_stages`).
    """
    acc = st.sel.accepted
    if acc is None:
        return None
    margin = selection_margin(acc.nrmse, st.floor_nrmse)
    if acc.nrmse <= margin:  # no fit could pass (it would need nrmse <= 0): the docstring's last paragraph
        return Selection("none", [], acc.nrmse, acc.bic, st.floor_nrmse, margin,
                         f"not fitted: the accepted model's validation error is at the noise floor "
                         f"(nrmse {acc.nrmse:.4g}, floor {st.floor_nrmse:.4g}), and a second effect must "
                         "lower it by at least the floor")
    others = [e for e in VOCABULARY if e != acc.effect]
    fitted = _fit_effects(st, acc.fit.extra["result"], others, progress, "second effect", cold_start=False)
    st.timing.update({f"second.{c.effect}": f.extra["seconds"] for c, f in fitted})
    return select(acc.nrmse, acc.bic, fitted, floor_nrmse=st.floor_nrmse)


def _refusal(r, base_bic: float) -> str:
    """Why a candidate that lowers BIC was refused (the `none` evidence): the validation margin (rule 1b)
    or rule 1c, with the value beside another effect where it was judged there too; '' for the rest."""
    if r.reason.startswith(UNSEEN_REASON):
        beside = r.fit.extra.get("beside") if r.fit is not None else None
        where = f" beside {beside} (alone {r.fit.extra['alone']:.2g})" if beside else ""
        return f" ({r.effect} does, but {r.reason}{where})"
    if r.reason.startswith(MARGIN_REASON):
        return f" ({r.effect} lowers BIC by {base_bic - r.bic:.0f}, but its {r.reason})"
    return ""


def _evidence(st: _State) -> str:
    """One sentence: what in the residual pointed to the answer (plus what is left and what is not
    identifiable)."""
    acc, an_base, err_base, effect = st.sel.accepted, st.an_base, st.err_base, st.effect
    if effect == "unmodelled":
        corr = st.correction
        deps = {d.signal: d.r2 for d in an_base.dependences}
        used = sorted({k.split(".")[2] for k in corr},
                      key=lambda s: -max(abs(corr.get(f"correction.x{b}.{s}", 0.0)) for b in (1, 2)))
        evidence = (
            f"every named model leaves an error of {st.best_named_rmse / st.eff_floor:.1f}x the noise floor; "
            f"the base-model residual depends on {', '.join(sorted(deps, key=lambda s: -deps[s])[:2])} "
            f"(binned R^2 {max(deps.values()):.2f}) and a sparse correction in {', '.join(used)} "
            f"lowers the validation nrmse from {err_base['nrmse']:.3g} to {st.err_after['nrmse']:.3g}"
        )
    elif acc is not None:
        evidence = (
            f"adding {effect} lowered the validation nrmse from {err_base['nrmse']:.3g} to "
            f"{acc.nrmse:.3g} and BIC by {st.base_bic - acc.bic:.0f}; before it, {an_base.summary()}"
        )
    else:
        evidence = ("no candidate lowers BIC and validation nrmse beyond the noise floor"
                    + "".join(_refusal(r, st.base_bic) for r in st.sel.results) + f"; {an_base.summary()}")
    if st.err_nominal and st.err_nominal["rmse_m"] < st.err_base["rmse_m"]:
        evidence += (
            f"; WARNING: the base fit predicts the validation runs worse than the nominal machine it "
            f"started from ({st.err_base['rmse_m']:.3g} against {st.err_nominal['rmse_m']:.3g} m RMS): "
            "the fit runs do not pin its parameters, so compare the two before trusting the fit"
        )
    structure = st.structure
    if effect != "none" and structure["holds"]:
        evidence += (
            f"; the residual still holds structure ({structure['rms_over_floor']:.1f}x the effective floor, "
            f"depends most on {structure['strongest']}, binned R^2 {structure['r2']:.2f}): "
            f"another effect may be present ({structure['second_effect']} added to {effect} passes the "
            "same selection rule)"
        )
    for d in st.indist:
        evidence += (
            f"; {d['effect']} cannot be told apart from shifted base parameters ({', '.join(d['like'])}) "
            f"on these data (only {d['outside_span']:.1e} of its sensitivity lies outside their span)"
        )
    return evidence


@dataclasses.dataclass
class _Products:
    """The slow part of the report, made on the final model (:func:`_products`) before anything is written."""

    final_res: FitResult  # the final fit with the validation runs' residual variance (``held_out_s2``)
    stderr: dict
    interval: dict
    boot: dict | None
    draws: list
    draws_summary: dict
    plots: list  # (caption, path in the staging folder)


def _products(st: _State, bootstrap: int, staging: Path) -> _Products:
    """The final model's standard errors and intervals (the stack's from its search), the bootstrap if
    asked, the joint draws and the plots (written into ``staging``)."""
    effect, base = st.effect, st.base
    # the validation runs' error sets the residual variance where it exceeds the fit runs' (uncertainty doc)
    final_res = _with_held_out(st.final_res, st.err_after, st.floor)
    stderr, interval = uncertainty.intervals(final_res)
    # the search's curvature is the cost of the model it ran on, so its scale is that model's (fit and held-out)
    stack_scale = uncertainty.noise_scale(final_res if st.stack_on != "base" else
                                          _with_held_out(base, st.err_base, st.floor))
    stack_se = uncertainty.profiled(st.stack, stack_scale, {n: PRIORS[n] for n in st.stack})
    stderr.update({n: v["stderr"] for n, v in stack_se.items()})
    interval.update({n: v["interval"] for n, v in stack_se.items()})
    boot = _bootstrap(final_res, st.fit_rd, st.floor, bootstrap) if bootstrap and effect != "unmodelled" else None
    draws, draws_summary = _joint_draws(final_res, st, stack_se)
    plots = _plots(staging, st.val_rd, st.base_preds, st.final_preds, None, st.an_base, st.r_base, st.signals,
                   final_res)
    return _Products(final_res, stderr, interval, boot, draws, draws_summary, plots)


def _write(st: _State, out: Path, pr: _Products) -> dict:
    """calibrated.yaml, calibrated_uncertainty.yaml, calibrated_draws.yaml, report.json and report.md with
    the plots (moved from the staging folder)."""
    ds, effect, base = st.ds, st.effect, st.base
    out.mkdir(parents=True, exist_ok=True)
    final_cfg = dataclasses.replace(st.final_res.model.config(st.final_res.theta), name=f"calibrated_{ds.path.name}")
    header = (
        f"Calibrated by worm-sysid identify from {ds.path} (effect: {effect}).\n"
        f"Validation nrmse {st.err_base['nrmse']:.4g} (base fit) -> {st.err_after['nrmse']:.4g}."
    )
    if effect == "unmodelled":
        header += "\nThe data-driven output correction of report.json is not part of this machine."
    save_machine(final_cfg, out / "calibrated.yaml", header=header)
    final_res = pr.final_res
    _write_intervals(out / "calibrated_uncertainty.yaml", pr.interval, effect)
    _write_draws(out / "calibrated_draws.yaml", pr.draws, effect)
    nominal = ds.machine
    plots = [(caption, Path(shutil.move(str(path), str(out / Path(path).name)))) for caption, path in pr.plots]
    rep = build_report(
        dataset=str(ds.path),
        fit_runs=st.fit_names,
        validation_runs=st.val_names,
        noise_floor_m=st.floor,
        error_before=st.err_base,
        error_after=st.err_after,
        effect=effect,
        evidence=_evidence(st),
        candidates=st.rows,
        params_before={**{s.name: float(nominal.flat.get(s.name, 0.0)) for s in final_res.model.specs},
                       **{n: float(nominal.flat[n]) for n in st.stack}},
        params_after={**final_res.values, **{n: v["value"] for n, v in st.stack.items()}, **st.correction},
        params_stderr=pr.stderr,
        params_interval=pr.interval,
        confidence=_confidence(st.rows, effect, st.err_base, st.base_bic),
        voltage_noise_std_v=float(np.sqrt(np.mean([v.noise_v ** 2 for v in st.vest.values()]))),
        voltage_noise_declared=all("voltage_noise_std_v" in r.sensor for r in ds.runs),
        voltage_estimate={"method": "synchronous average over the record's repeats where it repeats "
                          "(period_samples; folded_period_samples where no whole number of samples does), "
                          "then corner-aware: l1 trend filter (lam by SURE) near corners, "
                          f"zero-phase {voltage.LOWPASS_HZ:g} Hz low-pass elsewhere (worm_pipe.sysid.voltage)",
                          "lam_v": {n: v.lam for n, v in st.vest.items()},
                          "period_samples": {n: v.period_samples for n, v in st.vest.items()},
                          "folded_period_samples": {n: v.folded_period for n, v in st.vest.items()},
                          "source": {n: "command" if n in st.commands and st.commands[n].adequate else "record"
                                     for n in st.vest},
                          "command": {n: cf.summary() for n, cf in st.commands.items()}},
        params_bootstrap_interval=pr.boot,
        input_noise_floor_m=st.input_floor,
        effective_floor_m=st.eff_floor,
        residual_structure=st.structure,
        error_nominal=st.err_nominal,
        params_base_fit=base.values,
        held_at_nominal={k: v for k, v in nominal.flat.items() if k not in base.model.names
                         and k not in ds.known and k not in st.stack and not k.startswith("terms.")},
        stack_profile={n: {**v, "model": st.stack_on} for n, v in st.stack.items()},
        joint_draws=pr.draws_summary,
        uncertainty_scale=uncertainty.scale_summary(final_res),
        known=list(ds.known),
        indistinguishable=st.indist,
        sensor_noise_declared_m=ds.runs[0].noise_std_m,
        missing_samples={r.name: r.missing for r in ds.runs},
        filled_voltage_samples={r.name: r.filled_voltage for r in ds.runs},
        selection=st.sel.reason,
        timing_s={"base_fit": st.t_base, **{f"candidate.{c.effect}": f.extra["seconds"] for c, f in st.fitted},
                  **st.timing,
                  "total": time.perf_counter() - st.t_start},
        evaluations={"base_fit": base.nfev, **{c.effect: f.extra["nfev"] for c, f in st.fitted}},
    )
    notes = (
        "error_before: the fitted base model; error_after: the accepted model; both open-loop on the "
        "validation runs, both blocks, offsets removed. params_before: nominal values (the fit's start). "
        "Held at nominal (not visible or not fittable): see held_at_nominal in report.json. "
        "Runs: every third run (sorted by name) validates; with two runs, the second. "
        f"{_stack_note(rep['stack_profile'])}Selection: {st.sel.reason}. {_voltage_note(st)}"
    )
    write_report(out, rep, plots, title="Worm-robot identification report", notes=notes)
    return rep


def _voltage_note(st: _State) -> str:
    """One sentence: where the stack voltage that drove the model came from, run by run."""
    used = sorted(n for n, cf in st.commands.items() if cf.adequate)
    refused = {n: cf for n, cf in st.commands.items() if not cf.adequate}
    text = (f"Stack voltage: rebuilt from the recorded command in {len(used)} of {len(st.vest)} runs"
            + (f" (amplifier gain {st.commands[used[0]].gain:.4f}, offset {st.commands[used[0]].offset_v:.3f} V)"
               if used else "") + ", estimated from the recorded channel in the others.")
    for n, cf in sorted(refused.items()):
        quiet = cf.noise_v <= 1e-9 * max(cf.residual_v, 1e-300)
        ratio = "where the channel shows no noise" if quiet else f"{cf.residual_v / cf.noise_v:.1f}x the channel noise"
        text += (f" {n}: its command was not used (the record differs from the rebuilt voltage by "
                 f"{cf.residual_v:.3g} V RMS, {ratio}).")
    return text


def input_floor(base: FitResult, val_rd: list[RunData], vest: dict, seed: int = 0) -> float:
    """The part of the validation error that the voltage estimate's own uncertainty makes (m, RMS).

    A parametric bootstrap of the input: noise of the estimated std is added to each validation
    run's estimate, the estimate is made again from that, and the fitted base model is driven by
    both; the RMS difference of the (offset-free) positions is what the input alone can move. The
    selection margin, the ``unmodelled`` trigger and the residual-structure rule use
    ``hypot(position floor, input floor)``: a candidate has to explain more than the input's noise.
    """
    rng = np.random.default_rng(seed)
    diffs = []
    for rd in val_rd:
        s = vest[rd.name].noise_v
        if s < voltage.CLEAN_V or rd.sub is not None:  # clean, or rebuilt from the command: no channel noise in it
            continue
        v2 = voltage.estimate(rd.volt + rng.normal(0.0, s, rd.volt.size), s, rd.dt).volt
        a, b = predictions(base.model, base.theta, [rd, dataclasses.replace(rd, volt=v2)])
        m = rd.mask > 0
        diffs.append((np.asarray(demean(a, rd.mask)) - np.asarray(demean(b, rd.mask)))[m])
    return float(np.sqrt(np.mean(np.square(np.concatenate(diffs))))) if diffs else 0.0


def _stack_note(profile: dict) -> str:
    """report.md's line on the actuator's stiffness and damping: a value left at its start looks unfitted."""
    if not profile:
        return ""
    recs = list(profile.values())
    factors = ", ".join(f"x{r['factor_on_start']:.3g}" for r in recs)
    line = f"Stack ({', '.join(profile)}), searched on the {recs[0]['model']} model: {factors} on its start"
    if recs[0].get("kept") == "start":
        err = recs[0]["held_out_rmse_m"]
        searched = ", ".join(f"{r['searched_value']:.4g}" for r in recs)
        line += (f"; the search's values ({searched}) predicted the "
                 f"validation runs worse ({err['searched']:.3g} against {err['start']:.3g} m), so the start's are "
                 "kept and their intervals reach the searched ones")
    return line + ". "


def residual_structure(val_rd, preds, floor: float, rmse: float, second: Selection | None) -> dict:
    """Does the accepted model's validation residual still hold structure? (documented rule)

    Yes when a second effect of the vocabulary, added to the accepted one, passes the selection rule
    against it (`second`, from :func:`_second_effect_stage`; `second_effect` names it). With two
    effects in the data and one named, this is what says the naming is incomplete. The residual's
    statistics are reported beside it (RMS over the noise floor, the strongest binned dependence and
    its R^2, Ljung-Box whiteness) but no longer decide: they flagged the base model's own floor too.
    """
    r, sig = _analysis_signals(val_rd, preds)
    an = residuals.analyse(r, sig, 1.0 / val_rd[0].dt)
    top = an.strongest
    second_effect = second.effect if second is not None else "none"
    return {"holds": second_effect != "none", "second_effect": second_effect,
            "second_candidates": second.rows() if second is not None else [],
            "second_reason": second.reason if second is not None else "no named effect accepted",
            "rms_over_floor": float(rmse / floor), "strongest": top.signal if top else None,
            "r2": float(top.r2) if top else 0.0, "white": bool(an.whiteness.white)}


def _bootstrap(res: FitResult, fit_rd, sigma: float, n: int) -> dict[str, list[float]]:
    """Percentile intervals of the accepted model refitted on ``n`` resamplings (with replacement)
    of the fit runs, each started at the optimum (a check of the Jacobian intervals)."""
    from tqdm.auto import tqdm

    rng = np.random.default_rng(0)
    samples = []
    for _ in tqdm(range(n), desc="bootstrap", leave=False):
        pick = [fit_rd[i] for i in rng.integers(0, len(fit_rd), len(fit_rd))]
        r = fit(res.model, pick, sigma, [Start(res.theta)], max_nfev=15)
        samples.append(r.values)
    return uncertainty.bootstrap_intervals(samples)


def _confidence(rows: list[dict], effect: str, err_base: dict, base_bic: float) -> dict[str, float]:
    """How clearly the named effect (or ``none``) wins: BIC of the runner-up minus the chosen model's
    BIC (> 0: the chosen one is better), and the runner-up's validation nrmse over the chosen one's."""
    models = [{"effect": "none", "nrmse": err_base["nrmse"], "bic": base_bic}, *rows]
    chosen = next(m for m in models if m["effect"] == effect)
    others = [m for m in models if m["effect"] != effect and np.isfinite(m["bic"])]
    if not others:
        return {"bic_margin": float("nan"), "validation_error_ratio": float("nan")}
    runner = min(others, key=lambda m: m["bic"])
    return {"bic_margin": float(runner["bic"] - chosen["bic"]),
            "validation_error_ratio": float(runner["nrmse"] / max(chosen["nrmse"], 1e-300))}


def _write_intervals(path: Path, interval: dict[str, list[float]], effect: str) -> None:
    """``{dotted name: [lo, hi]}`` (95 %), next to calibrated.yaml, for drive design to randomise over."""
    import yaml

    text = yaml.safe_dump({k: [float(lo), float(hi)] for k, (lo, hi) in interval.items()}, sort_keys=False)
    path.write_text(f"# 95 % intervals of the calibrated parameters (effect: {effect}); worm-sysid identify\n"
                    + text, encoding="utf-8")


def _with_held_out(res: FitResult, err: dict[str, float], sigma: float) -> FitResult:
    """``res`` with the validation runs' mean squared residual in units of sigma^2 (``held_out_s2``)."""
    return dataclasses.replace(res, held_out_s2=(err["rmse_m"] / sigma) ** 2)


def _joint_draws(final_res: FitResult, st: _State, stack_se: dict) -> tuple[list[dict[str, float]], dict]:
    """Machines over the joint uncertainty, checked against the fit runs, with the profiled stack values
    drawn over their own intervals (for calibrated_draws.yaml), and their summary."""
    if final_res.model.corr_active is not None:  # an output correction is not a machine
        return [], {"drawn": 0, "why": "the accepted model is a data-driven correction"}
    draws, summary = uncertainty.joint_draws(final_res, st.fit_rd, JOINT_DRAWS)
    return uncertainty.with_profiled(draws, stack_se), summary


def _write_draws(path: Path, draws: list[dict[str, float]], effect: str) -> None:
    """Machines drawn over the joint uncertainty (``uncertainty.joint_draws``), for drive design to score on."""
    import yaml

    path.write_text(f"# {len(draws)} parameter sets drawn from the joint 95 % uncertainty of the calibrated "
                    f"parameters (effect: {effect}; correlations kept); worm-sysid identify\n"
                    + yaml.safe_dump(draws, sort_keys=False), encoding="utf-8")


def _plots(out, val_rd, base_preds, final_preds, corr, an_base, r_base, signals, final_res):
    plots = []
    p = residuals.plot_dependences(r_base, signals, an_base, out / "residual_base_vs_signals.png", unit="m")
    plots.append(("Base-model residual against each signal (validation runs)", p))
    plots.append(("Base-model residual autocorrelation",
                  residuals.plot_autocorrelation(an_base, out / "residual_base_acf.png")))
    plots.append(("Base-model residual spectrum",
                  residuals.plot_spectrum(an_base, out / "residual_base_spectrum.png", unit="m")))
    after = [x + (corr[i] if corr else 0.0) for i, x in enumerate(final_preds)]
    r_after, sig_after = _analysis_signals(val_rd, after)
    an_after = residuals.analyse(r_after, sig_after, 1.0 / val_rd[0].dt)
    p = residuals.plot_dependences(r_after, sig_after, an_after, out / "residual_after_vs_signals.png", unit="m")
    plots.append(("Final-model residual against each signal (validation runs)", p))
    rd, xb, xa = val_rd[0], base_preds[0], after[0]
    t = np.arange(rd.volt.size) * rd.dt
    meas = np.where(rd.mask > 0, np.asarray(demean(rd.meas, rd.mask)), np.nan)
    xb_d, xa_d = np.asarray(demean(xb, rd.mask)), np.asarray(demean(xa, rd.mask))
    p = residuals.plot_timeseries(
        t, {"measured x1": meas[:, 0], "base x1": xb_d[:, 0], "after x1": xa_d[:, 0]},
        out / "validation_trace.png", ylabel="x1 - mean (m)", title=f"validation run {rd.name}",
        lower={"residual base": meas[:, 0] - xb_d[:, 0], "residual after": meas[:, 0] - xa_d[:, 0]},
        lower_ylabel="residual (m)",
    )
    plots.append((f"Validation run {rd.name}: measured, base and final model", p))
    return plots

