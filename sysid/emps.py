"""EMPS benchmark rig (docs/formats.md; the EMPS benchmark): load, IDIM-LS identification, candidates, closed-loop sim.

Data: ``DATA_EMPS.mat`` (estimation) and ``DATA_EMPS_PULSES.mat`` (cross-test validation) of
Janot, Gautier and Brunot (2019), "Data set and reference models of EMPS". Base model (their
eq. 1): ``M*qdd + Fv*qd + Fc*sign(qd) + offset = gtau*vir``.

Identification follows their ``Script_IDIM_LS`` recipe so that the published numbers come out:
``qm`` is filtered forward and backward by a 4th-order Butterworth at 100 Hz (5 x the 20 Hz
position-loop bandwidth), velocity and acceleration are central differences of the filtered
position, the first 49 samples are dropped, then every regressor column and the force are
low-pass filtered and decimated by 10 (MATLAB ``decimate``: 8th-order Chebyshev I, 0.05 dB,
zero-phase, keeping the samples aligned with the end) before ordinary least squares. The
relative force error is ``100 ||y - X theta|| / ||y||`` on the decimated samples (eq. 11).

Candidate effects added to the base model (all fitted on the estimation file only):

- ``asymmetric_friction``: eq. (12) of the paper, viscous and Coulomb levels per direction
  (``Fv_pos, Fc_pos, Fv_neg, Fc_neg``; the offset is then collinear and absorbed).
- ``stribeck``: ``Fs * sign(qd) * exp(-(qd/vs)^2)``, ``vs`` fitted by a 1-D search.
- ``position_force``: ``Fq1*P1(u) + Fq2*P2(u)``, Legendre polynomials of the position scaled to
  [-1, 1] over the estimation stroke (cable, preload or wear along the screw).
- ``actuation_delay``: the force acts ``d`` samples after it is logged. The 1 kHz controller
  holds ``vir`` for a whole sample (zero-order hold: 0.5 sample on average) and the amplifier
  adds its own lag; the regressors are evaluated at ``k + d`` by cubic interpolation of the
  low-passed columns, ``d`` fitted by a 1-D search.

and every combination of them. The rig runs in closed loop, so simulation uses the logged
controller (their eq. 6 with the FIR velocity filter of section 2.2): ``vir = kp*kv*(qg - q) -
kv*qd_f`` with ``qd_f`` the backward difference of ``0.5 q(k) + 0.5 q(k-1)``, saturated at
+-10 V (their ``viradm``), held for one sample, plus the validation pulses (the part of the
logged ``vir`` that the control law does not explain, a least-squares gain times ``pulses_N``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path

import numpy as np
import scipy.io
from scipy import optimize
from scipy import signal as sps

from worm_env.errors import InputError
from worm_pipe.sysid import metrics
from worm_pipe.sysid.candidates import Candidate, CandidateFit, Selection, fit_candidates, select

ESTIMATION_FILE = "DATA_EMPS.mat"
VALIDATION_FILE = "DATA_EMPS_PULSES.mat"
REQUIRED_VARIABLES = ("t", "qm", "qg", "vir", "kp", "kv", "gtau")
EFFECTS = ("asymmetric_friction", "stribeck", "position_force", "actuation_delay")
SATURATION_V = 10.0  # viradm of the benchmark's Simulink model
PUBLISHED = {"estimation_pct": 4.08, "validation_pct": 5.98, "asymmetric_estimation_pct": 3.11}
UNITS = {
    "M_kg": "kg",
    "Fv_Ns_per_m": "N*s/m",
    "Fc_N": "N",
    "offset_N": "N",
    "Fv_pos_Ns_per_m": "N*s/m, viscous for qd > 0",
    "Fc_pos_N": "N, Coulomb level for qd > 0",
    "Fv_neg_Ns_per_m": "N*s/m, viscous for qd < 0",
    "Fc_neg_N": "N, Coulomb level for qd < 0",
    "Fs_N": "N, Stribeck amplitude",
    "vs_m_per_s": "m/s, Stribeck velocity",
    "Fq1_N": "N, position force, Legendre P1 of scaled position",
    "Fq2_N": "N, position force, Legendre P2 of scaled position",
    "delay_s": "s, force acts this long after vir is logged (0.5 ms = pure zero-order hold)",
}


class EmpsDataError(InputError):
    """Missing file or variable, or data of the wrong shape: one line for the user."""


# ----------------------------------------------------------------------------- data


@dataclass
class EmpsRun:
    name: str
    t: np.ndarray
    qm: np.ndarray
    qg: np.ndarray
    vir: np.ndarray
    kp: float
    kv: float
    gtau: float
    pulses: np.ndarray | None = None

    @property
    def dt(self) -> float:
        """Nominal sampling step: 1 / (sampling rate rounded to 1 Hz), 1 ms here (as in the benchmark)."""
        return 1.0 / round(1.0 / float(np.median(np.diff(self.t))))

    @property
    def force(self) -> np.ndarray:
        return self.gtau * self.vir


def load_run(path: str | Path) -> EmpsRun:
    """Read one EMPS .mat file; EmpsDataError names the file and what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise EmpsDataError(f"{path}: file not found (expected the EMPS benchmark file {path.name})")
    try:
        raw = scipy.io.loadmat(path)
    except Exception as exc:  # scipy raises several types for a bad file
        raise EmpsDataError(f"{path}: not a readable MATLAB file ({exc})") from exc
    missing = [v for v in REQUIRED_VARIABLES if v not in raw]
    if missing:
        raise EmpsDataError(
            f"{path}: missing variable(s) {', '.join(missing)} (need {', '.join(REQUIRED_VARIABLES)})"
        )
    vec = {k: np.asarray(raw[k], dtype=np.float64).ravel() for k in ("t", "qm", "qg", "vir")}
    n = vec["t"].size
    for k, v in vec.items():
        if v.size != n:
            raise EmpsDataError(f"{path}: variable {k} has {v.size} samples, t has {n}")
        if not np.all(np.isfinite(v)):
            raise EmpsDataError(f"{path}: variable {k} contains NaN or inf")
    if n < 1000:
        raise EmpsDataError(f"{path}: only {n} samples, expected about 24841 at 1 kHz")
    if np.any(np.diff(vec["t"]) <= 0):
        raise EmpsDataError(f"{path}: t is not strictly increasing")
    scal = {}
    for k in ("kp", "kv", "gtau"):
        a = np.asarray(raw[k], dtype=np.float64).ravel()
        if a.size != 1:
            raise EmpsDataError(f"{path}: variable {k} should be a scalar, has {a.size} values")
        scal[k] = float(a[0])
    pulses = None
    if "pulses_N" in raw:
        pulses = np.asarray(raw["pulses_N"], dtype=np.float64).ravel()
        if pulses.size != n:
            raise EmpsDataError(f"{path}: variable pulses_N has {pulses.size} samples, t has {n}")
    return EmpsRun(path.stem, **vec, **scal, pulses=pulses)


def load_dataset(data_dir: str | Path) -> tuple[EmpsRun, EmpsRun]:
    """(estimation, validation) runs from the benchmark folder."""
    d = Path(data_dir)
    if not d.is_dir():
        raise EmpsDataError(f"{d}: no such directory (expected the folder with {ESTIMATION_FILE})")
    return load_run(d / ESTIMATION_FILE), load_run(d / VALIDATION_FILE)


# ----------------------------------------------------------------------------- IDIM processing


@dataclass(frozen=True)
class IdimConfig:
    """Filter settings of the benchmark script (position-loop bandwidth 20 Hz)."""

    butter_order: int = 4
    butter_cutoff_hz: float = 100.0  # 5 x 20 Hz
    decim_band_hz: float = 40.0  # 2 x 20 Hz
    n_border: int = 50  # MATLAB keeps samples n_border:N (1-based)

    def ndecim(self, fs: float) -> int:
        return int(round(0.8 * (fs / 2.0) / self.decim_band_hz))


def _filtfilt_matlab(b, a, x):
    """Zero-phase filtering with MATLAB's edge padding (3 * (filter order) samples)."""
    return sps.filtfilt(b, a, x, axis=0, padlen=3 * (max(len(a), len(b)) - 1))


def diffcent(x: np.ndarray, dt: float) -> np.ndarray:
    """Central differences (one-sided at the ends), like the benchmark's ``diffcent``."""
    y = np.empty_like(x)
    y[1:-1] = (x[2:] - x[:-2]) / (2.0 * dt)
    y[0] = (x[1] - x[0]) / dt
    y[-1] = (x[-1] - x[-2]) / dt
    return y


@dataclass
class IdimSignals:
    """Full-rate filtered signals of one run after the border cut, and the decimation grid."""

    run: EmpsRun
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    force: np.ndarray
    t: np.ndarray
    idx: np.ndarray  # indices kept by the decimation (MATLAB alignment)
    ndecim: int
    lp_b: np.ndarray = field(repr=False)
    lp_a: np.ndarray = field(repr=False)

    def lowpass(self, x: np.ndarray) -> np.ndarray:
        """The anti-aliasing filter of the decimation, at full rate."""
        return _filtfilt_matlab(self.lp_b, self.lp_a, x)

    @property
    def y(self) -> np.ndarray:
        """Decimated measured force: the vector the relative force error is computed on."""
        return self.lowpass(self.force)[self.idx]

    @property
    def t_dec(self) -> np.ndarray:
        return self.t[self.idx]


def prepare(run: EmpsRun, cfg: IdimConfig = IdimConfig()) -> IdimSignals:
    """Bandpass filtering (Butterworth + central differences) and the decimation grid."""
    fs = 1.0 / run.dt
    b, a = sps.butter(cfg.butter_order, cfg.butter_cutoff_hz / (fs / 2.0))
    qf = _filtfilt_matlab(b, a, run.qm)
    qd = diffcent(qf, run.dt)
    qdd = diffcent(qd, run.dt)
    s = slice(cfg.n_border - 1, None)
    r = cfg.ndecim(fs)
    n = qf[s].size
    nout = int(math.ceil(n / r))
    start = r - (r * nout - n) - 1  # MATLAB decimate: odata(nbeg:r:nd), 1-based
    lb, la = sps.cheby1(8, 0.05, 0.8 / r)
    return IdimSignals(
        run=run,
        q=qf[s],
        qd=qd[s],
        qdd=qdd[s],
        force=run.force[s],
        t=run.t[s],
        idx=np.arange(start, n, r),
        ndecim=r,
        lp_b=lb,
        lp_a=la,
    )


def sample_at(x: np.ndarray, idx: np.ndarray, d: float) -> np.ndarray:
    """``x`` at fractional positions ``idx + d`` by 4-point (cubic) Lagrange interpolation."""
    if d == 0.0:
        return x[idx]
    k0 = int(math.floor(d))
    mu = d - k0
    n = x.size
    base = idx + k0
    w = (
        -mu * (mu - 1.0) * (mu - 2.0) / 6.0,
        (mu + 1.0) * (mu - 1.0) * (mu - 2.0) / 2.0,
        -(mu + 1.0) * mu * (mu - 2.0) / 2.0,
        (mu + 1.0) * mu * (mu - 1.0) / 6.0,
    )
    out = np.zeros(idx.size)
    for j, wj in zip((-1, 0, 1, 2), w, strict=True):
        out += wj * x[np.clip(base + j, 0, n - 1)]
    return out


# ----------------------------------------------------------------------------- model


@dataclass
class EmpsModel:
    """Linear-in-parameters IDM plus the few nonlinear constants of its effects."""

    effects: tuple[str, ...] = ()
    params: dict[str, float] = field(default_factory=dict)  # linear coefficients, UNITS names
    vs: float = 0.01  # Stribeck velocity (m/s), used only with 'stribeck'
    delay: float = 0.0  # samples, used only with 'actuation_delay'
    q_range: tuple[float, float] = (0.0, 0.25)  # position scaling of 'position_force'
    dt: float = 1e-3

    @property
    def name(self) -> str:
        return "+".join(self.effects) if self.effects else "base"

    def n_params(self) -> int:
        k = len(column_names(self.effects))
        return k + ("stribeck" in self.effects) + ("actuation_delay" in self.effects)

    def all_params(self) -> dict[str, float]:
        """Linear coefficients plus the fitted nonlinear constants, for reports."""
        out = dict(self.params)
        if "stribeck" in self.effects:
            out["vs_m_per_s"] = self.vs
        if "actuation_delay" in self.effects:
            out["delay_s"] = self.delay * self.dt
        return out

    def theta(self) -> np.ndarray:
        return np.array([self.params[n] for n in column_names(self.effects)])

    def friction_scalar(self, q: float, v: float) -> float:
        """Every non-inertial force term at one (q, v): the simulation's friction call."""
        p = self.params
        s = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
        if "asymmetric_friction" in self.effects:
            f = p["Fv_pos_Ns_per_m"] * v + p["Fc_pos_N"] if v > 0.0 else 0.0
            if v < 0.0:
                f = p["Fv_neg_Ns_per_m"] * v - p["Fc_neg_N"]
        else:
            f = p["Fv_Ns_per_m"] * v + p["Fc_N"] * s + p["offset_N"]
        if "stribeck" in self.effects:
            f += p["Fs_N"] * s * math.exp(-((v / self.vs) ** 2))
        if "position_force" in self.effects:
            u = 2.0 * (q - self.q_range[0]) / (self.q_range[1] - self.q_range[0]) - 1.0
            f += p["Fq1_N"] * u + p["Fq2_N"] * 0.5 * (3.0 * u * u - 1.0)
        return f


def column_names(effects: tuple[str, ...]) -> list[str]:
    names = ["M_kg"]
    if "asymmetric_friction" in effects:
        names += ["Fv_pos_Ns_per_m", "Fc_pos_N", "Fv_neg_Ns_per_m", "Fc_neg_N"]
    else:
        names += ["Fv_Ns_per_m", "Fc_N", "offset_N"]
    if "stribeck" in effects:
        names += ["Fs_N"]
    if "position_force" in effects:
        names += ["Fq1_N", "Fq2_N"]
    return names


def regressors(effects, q, qd, qdd, vs: float, q_range) -> list[np.ndarray]:
    """Full-rate observation-matrix columns, in ``column_names`` order (vectorised)."""
    s = np.sign(qd)
    cols = [qdd]
    if "asymmetric_friction" in effects:
        pos, neg = qd > 0, qd < 0
        cols += [qd * pos, pos.astype(float), qd * neg, -neg.astype(float)]
    else:
        cols += [qd, s, np.ones_like(qd)]
    if "stribeck" in effects:
        cols.append(s * np.exp(-((qd / vs) ** 2)))
    if "position_force" in effects:
        u = 2.0 * (q - q_range[0]) / (q_range[1] - q_range[0]) - 1.0
        cols += [u, 0.5 * (3.0 * u**2 - 1.0)]
    return cols


@dataclass
class _Design:
    """Low-passed full-rate columns of one run, cached for the last Stribeck velocity."""

    sig: IdimSignals
    effects: tuple[str, ...]
    q_range: tuple[float, float]
    _cache: dict = field(default_factory=dict)

    def lowpassed(self, vs: float) -> list[np.ndarray]:
        key = round(vs, 12) if "stribeck" in self.effects else None
        if key not in self._cache:
            s = self.sig
            cols = regressors(self.effects, s.q, s.qd, s.qdd, vs, self.q_range)
            self._cache = {key: [s.lowpass(c) for c in cols]}  # the delay search reuses one vs
        return self._cache[key]

    def matrix(self, vs: float, d: float) -> np.ndarray:
        return np.column_stack([sample_at(c, self.sig.idx, d) for c in self.lowpassed(vs)])


@dataclass
class IdimFit:
    model: EmpsModel
    rss: float
    n: int
    bic: float
    rel_err_pct: float
    y: np.ndarray
    y_pred: np.ndarray


def _lstsq(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    th, *_ = np.linalg.lstsq(x, y, rcond=None)
    return th, float(np.sum((y - x @ th) ** 2))


def fit_idim(sig: IdimSignals, effects: tuple[str, ...] = (), q_range=None) -> IdimFit:
    """IDIM-LS on one run; nonlinear constants (vs, d) by 1-D bounded searches on the RSS."""
    unknown = set(effects) - set(EFFECTS)
    if unknown:
        raise ValueError(f"unknown EMPS effect(s): {sorted(unknown)}")
    effects = tuple(e for e in EFFECTS if e in effects)  # canonical order
    q_range = q_range or (float(sig.run.qm.min()), float(sig.run.qm.max()))
    design = _Design(sig, effects, q_range)
    y = sig.y
    has_d = "actuation_delay" in effects

    def best_d(vs: float) -> tuple[float, float]:
        if not has_d:
            return 0.0, _lstsq(design.matrix(vs, 0.0), y)[1]
        r = optimize.minimize_scalar(
            lambda d: _lstsq(design.matrix(vs, d), y)[1],
            bounds=(0.0, 3.0),
            method="bounded",
            options={"xatol": 1e-3},
        )
        return float(r.x), float(r.fun)

    vs = 0.01
    if "stribeck" in effects:
        grid = np.linspace(np.log10(1e-3), np.log10(0.1), 11)
        vals = [best_d(10**g)[1] for g in grid]
        i = int(np.argmin(vals))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
        r = optimize.minimize_scalar(
            lambda g: best_d(10**g)[1], bounds=(lo, hi), method="bounded", options={"xatol": 1e-3}
        )
        vs = float(10 ** (r.x if r.fun < vals[i] else grid[i]))
    d, _ = best_d(vs)
    x = design.matrix(vs, d)
    th, rss = _lstsq(x, y)
    model = EmpsModel(
        effects, dict(zip(column_names(effects), map(float, th), strict=True)), vs, d, q_range, sig.run.dt
    )
    n = y.size
    y_pred = x @ th
    return IdimFit(
        model,
        rss,
        n,
        metrics.bic_gaussian(rss, n, model.n_params()),
        metrics.relative_error_pct(y, y_pred),
        y,
        y_pred,
    )


def predict_force(model: EmpsModel, sig: IdimSignals) -> tuple[np.ndarray, np.ndarray]:
    """(measured, predicted) decimated force of a run with fixed parameters (cross-test)."""
    x = _Design(sig, model.effects, model.q_range).matrix(model.vs, model.delay)
    return sig.y, x @ model.theta()


# ----------------------------------------------------------------------------- closed loop


def pulse_voltage(run: EmpsRun) -> tuple[np.ndarray, float]:
    """Exogenous voltage added to the controller output: gain * pulses_N (LS gain), or zeros."""
    if run.pulses is None or not np.any(run.pulses):
        return np.zeros_like(run.t), 0.0
    qf = np.concatenate([[run.qm[0]], 0.5 * (run.qm[1:] + run.qm[:-1])])
    vel = np.concatenate([[0.0], np.diff(qf)]) / run.dt
    law = run.kp * run.kv * (run.qg - run.qm) - run.kv * vel
    g = float(np.dot(run.vir - law, run.pulses) / np.dot(run.pulses, run.pulses))
    return g * run.pulses, g


def simulate_closed_loop(model: EmpsModel, run: EmpsRun, substeps: int = 10) -> dict[str, np.ndarray]:
    """Simulate the identified rig under the logged controller on the run's reference ``qg``.

    Semi-implicit Euler with ``substeps`` steps per 1 ms sample; the controller output is held
    for one sample and, with 'actuation_delay', switches ``delay - 0.5`` samples late (the 0.5
    sample of the zero-order hold is already in the simulation). Returns q, vir, force.
    """
    m = model.params["M_kg"]
    dt = run.dt
    h = dt / substeps
    extra = max(model.delay - 0.5, 0.0) if "actuation_delay" in model.effects else 0.0
    lag = int(round(extra * substeps))
    w, _ = pulse_voltage(run)
    qg, kp, kv, gt = run.qg.tolist(), run.kp, run.kv, run.gtau
    wl = w.tolist()
    n = run.t.size
    q_out = np.empty(n)
    u_out = np.empty(n)
    fric = model.friction_scalar
    q = float(run.qm[0])
    v = float(run.qm[1] - run.qm[0]) / dt
    q_prev, qf_prev = q, q
    forces = []  # applied force per sample, for the delayed hold
    for k in range(n):
        qf = 0.5 * q + 0.5 * q_prev
        u = kp * kv * (qg[k] - q) - kv * (qf - qf_prev) / dt + wl[k]
        u = min(max(u, -SATURATION_V), SATURATION_V)
        q_out[k], u_out[k] = q, u
        forces.append(gt * u)
        q_prev, qf_prev = q, qf
        for j in range(substeps):
            g = k * substeps + j - lag
            f = forces[g // substeps] if g >= 0 else forces[0]
            v += h * (f - fric(q, v)) / m
            q += h * v
    return {"q": q_out, "vir": u_out, "force": gt * u_out}


def position_errors(run: EmpsRun, q_sim: np.ndarray) -> dict[str, float]:
    return {
        "rmse_m": metrics.rmse(run.qm, q_sim),
        "nrmse": metrics.nrmse(run.qm, q_sim),
        "relative_position_error_pct": metrics.relative_error_pct(run.qm, q_sim),
    }


# ----------------------------------------------------------------------------- the study


def all_effect_sets() -> list[tuple[str, ...]]:
    return [c for k in range(1, len(EFFECTS) + 1) for c in combinations(EFFECTS, k)]


def force_noise_floor(sig: IdimSignals) -> float:
    """White-noise std of the force after the decimation filter (N).

    ``metrics.noise_floor`` of the full-rate force, scaled by the square root of the share of
    the band the anti-aliasing filter keeps (0.8 / ndecim).
    """
    return metrics.noise_floor(sig.force) * math.sqrt(0.8 / sig.ndecim)


@dataclass
class EmpsStudy:
    est: EmpsRun
    val: EmpsRun
    base: IdimFit
    base_val: tuple[np.ndarray, np.ndarray]
    fits: dict[str, IdimFit]
    selection: Selection
    after: IdimFit
    after_val: tuple[np.ndarray, np.ndarray]
    sim_before: dict  # closed-loop simulations on the validation run
    sim_after: dict
    sim_est_before: dict  # and on the estimation run (the writer only reads them)
    sim_est_after: dict
    sig_est: IdimSignals
    sig_val: IdimSignals
    force_floor_nrmse: float
    pulse_gain: float


def run_study(est: EmpsRun, val: EmpsRun, progress: bool = True, substeps: int = 10) -> EmpsStudy:
    """Base fit, every candidate through the generic engine, selection, closed-loop sims."""
    se, sv = prepare(est), prepare(val)
    q_range = (float(est.qm.min()), float(est.qm.max()))
    base = fit_idim(se, (), q_range)
    ybv, ypv = predict_force(base.model, sv)
    fits: dict[str, IdimFit] = {}

    def make_fit(effects: tuple[str, ...]):
        def fit() -> CandidateFit:
            f = fit_idim(se, effects, q_range)
            fits["+".join(effects)] = f
            yv, yp = predict_force(f.model, sv)
            return CandidateFit(
                nrmse=metrics.nrmse(yv, yp),
                bic=f.bic,
                params=f.model.all_params(),
                predictions=yp,
                extra={
                    "rel_err_est_pct": f.rel_err_pct,
                    "rel_err_val_pct": metrics.relative_error_pct(yv, yp),
                },
            )

        return fit

    cands = []
    for effects in all_effect_sets():
        extra = tuple(n for n in column_names(effects) if n not in column_names(()))
        extra += ("vs_m_per_s",) * ("stribeck" in effects) + ("delay_s",) * ("actuation_delay" in effects)
        cands.append(Candidate("+".join(effects), extra, make_fit(effects)))
    fitted = fit_candidates(cands, progress=progress, desc="EMPS candidates")
    floor = force_noise_floor(sv) / float(np.std(sv.y))
    sel = select(metrics.nrmse(ybv, ypv), base.bic, fitted, floor_nrmse=floor)
    after = fits[sel.effect] if sel.effect != "none" else base
    after_val = predict_force(after.model, sv)
    sim_b = simulate_closed_loop(base.model, val, substeps)
    sim_a = simulate_closed_loop(after.model, val, substeps) if after is not base else sim_b
    sim_eb = simulate_closed_loop(base.model, est)
    sim_ea = simulate_closed_loop(after.model, est) if after is not base else sim_eb
    _, g = pulse_voltage(val)
    return EmpsStudy(est, val, base, (ybv, ypv), fits, sel, after, after_val, sim_b, sim_a, sim_eb, sim_ea, se, sv,
                     floor, g)


# ----------------------------------------------------------------------------- command line
