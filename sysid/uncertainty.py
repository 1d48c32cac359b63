"""Standard errors and 95 % intervals of fitted parameters, from the Jacobian at the optimum.

Linearised least squares: with J the data Jacobian of the scaled residuals (residual / sigma) in the
fit's coordinates theta and P the precision of the Gaussian priors on theta (the same priors the fit
used), cov(theta) = s^2 (J^T J + P)^-1 where s^2 is the residual variance in units of the assumed
noise (so a model that does not reach the noise widens its own intervals): the larger of the fit
runs' RSS / (sigma^2 (n - k)) and the validation runs' mean squared residual / sigma^2
(``FitResult.held_out_s2``). Why the held-out one: the fit absorbs model error into parameters the
fit runs pin weakly, so its own residual understates how wrong the model is (measured on the matrix's
no-effect twin, clean voltage, seed 1: the true parameters leave chi^2/n 1.17 on the fit runs, the
fit 1.04, but on the validation chirp the truth leaves 2.0x the noise and the fit 8.6x), and every
interval built on the in-sample s^2 excluded the truth there; the validation runs show that error.
The interval for each parameter is theta_i +- t_{0.975, n-k} se_i (scipy.stats t-quantile) mapped to
its value (log parameters stay positive); the standard error of the value is the delta method.
Open-loop output errors are not white: neighbouring samples share one model error, so the data
hold far fewer independent samples than rows. The covariance is therefore inflated by the residual's
integrated autocorrelation, 1 + 2 sum_k rho_k (Bartlett window, summed to the first negative
rho_k, per run and block, pooled), the long-run-variance correction of HAC estimators. Measured
before this correction on the matrix cells: 0-2 of 7-9 intervals held the true value. `worm_pipe.sysid.identify`
also checks them against a bootstrap over runs when asked to (``--bootstrap N``).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from worm_pipe.sysid.fit import FitResult


def covariance(res: FitResult) -> np.ndarray:
    """cov(theta) of the physical parameters (k_phys x k_phys)."""
    m = res.model
    k = m.n_phys
    j = res.jac[:, :k]
    a = j.T @ j
    for i, std in zip(m.prior_idx, m.prior_std, strict=True):
        a[i, i] += 1.0 / std**2
    return noise_scale(res) * np.linalg.pinv(a)


def noise_scale(res: FitResult) -> float:
    """s^2 x inflation: the residual variance in units of the assumed noise (the fit runs' or, where
    larger, the held-out runs'), times the residual's integrated autocorrelation time (what one unit
    of cost is worth in the covariance)."""
    return max(_fit_s2(res), res.held_out_s2) * inflation(res)


def _fit_s2(res: FitResult) -> float:
    return res.rss_m2 / (res.sigma**2 * max(res.n - res.k, 1)) if res.sigma else 1.0


def scale_summary(res: FitResult) -> dict[str, float]:
    """report.json ``uncertainty_scale``: the two residual variances (units of sigma^2), the inflation and the
    scale the covariance used."""
    fit_s2, tau = _fit_s2(res), inflation(res)  # the residual's FFT once
    return {"fit_s2": fit_s2, "held_out_s2": float(res.held_out_s2), "inflation": tau,
            "scale": max(fit_s2, res.held_out_s2) * tau}


def inflation(res: FitResult, max_lag: int = 2000) -> float:
    """Integrated autocorrelation time of the residual (>= 1): how many rows one independent
    sample is worth."""
    if res.resid is None or not res.run_rows:
        return 1.0
    taus, weights = [], []
    start = 0
    for rows in res.run_rows:
        r = res.resid[start : start + rows].reshape(-1, 2)
        start += rows
        for b in range(2):
            x = r[:, b][r[:, b] != 0.0]  # masked samples are exact zeros
            if x.size < 20:
                continue
            x = x - x.mean()
            f = np.fft.rfft(x, 2 * x.size)
            acf = np.fft.irfft(f * np.conj(f))[: min(max_lag, x.size // 2)]
            acf = acf / acf[0]
            neg = np.nonzero(acf < 0)[0]
            k = int(neg[0]) if neg.size else acf.size
            lags = np.arange(1, k)
            taus.append(1.0 + 2.0 * float(np.sum((1.0 - lags / x.size) * acf[1:k])))
            weights.append(x.size)
    return max(float(np.average(taus, weights=weights)), 1.0) if taus else 1.0


def intervals(res: FitResult, level: float = 0.95) -> tuple[dict[str, float], dict[str, list[float]]]:
    """(stderr, [lo, hi]) per physical parameter name, in SI units."""
    m = res.model
    k = m.n_phys
    cov = covariance(res)
    se_th = np.sqrt(np.maximum(np.diag(cov), 0.0))
    tq = float(stats.t.ppf(0.5 + level / 2.0, max(res.n - res.k, 1)))
    th = np.asarray(res.theta, float)
    v0 = m.values(th)
    # delta method: numeric derivative of the values in theta (ratio parameters depend on two thetas)
    jv = np.zeros((k, k))
    for i in range(k):
        h = 1e-6
        tp = th.copy()
        tp[i] += h
        vp = m.values(tp)
        jv[:, i] = [(vp[n] - v0[n]) / h for n in m.names]
    se_v = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", jv, cov, jv), 0.0))
    stderr, interval = {}, {}
    held = {n: float(v) for n, v in m.flat(th).items()}
    # the ratio parameters last: each is clipped to its static level's interval
    for i in sorted(range(k), key=lambda i: m.specs[i].kind == "ratio"):
        name, spec = m.names[i], m.specs[i]
        # within the fit's bounds on theta: where the data barely pin a log parameter its interval
        # would run past them (at 6 x 6000 samples exp() of it overflowed to inf); a bound reached
        # says the runs do not pin it, and values past it are not machines the fit admits
        lo_t, hi_t = th.copy(), th.copy()
        lo_t[i] = max(th[i] - tq * se_th[i], spec.lo)
        hi_t[i] = min(th[i] + tq * se_th[i], spec.hi)
        a, b = m.values(lo_t)[name], m.values(hi_t)[name]
        if spec.kind == "ratio":  # the kinetic level moves with its static level too (delta method), and
            # stays inside what the fit admits: its ratio's bounds times its static level's interval (a
            # barely seen one went to [-127, 127] N on 2 runs x 300 samples)
            of_lo, of_hi = interval.get(spec.of, [held[spec.of]] * 2)
            a = max(v0[name] - tq * se_v[i], spec.lo * of_lo)
            b = min(v0[name] + tq * se_v[i], spec.hi * of_hi)
        stderr[name] = float(se_v[i])
        interval[name] = [float(min(a, b)), float(max(a, b))]
    return stderr, {n: interval[n] for n in m.names}


def joint_draws(res: FitResult, runs, n: int, seed: int = 0,
                level: float = 0.95) -> tuple[list[dict[str, float]], dict]:
    """``n`` parameter sets over the joint uncertainty that the fit data do not rule out; and a summary.

    Start: the linearised joint distribution whose marginals the intervals are, in the fit's
    coordinates theta (mapped to values by the model: log parameters stay positive, a kinetic level
    stays its ratio of the static one, correlated parameters move together). Its principal axes are
    then checked against the fit runs, the stick-slip model being far from linear over some of them:
    along each axis, both ways, the step of 1.96 sd is kept if the cost rises by no more than
    chi2_1(0.95) (2 dcost / (s^2 x inflation), the linear model's rise), else bisected
    (``SHRINK_STEPS``) to where it does, and the axis's sd is cut to match. Draws (a Latin hypercube
    through the normal quantile, t-scaled like the intervals) come from that corrected Gaussian and
    are checked once more: ``accepted`` counts those within the joint 95 % region, chi2_k(0.95); the
    others are pulled toward the optimum to its edge. Why: where parameters trade off (a tether's pull
    against the friction levels) independent draws from the intervals' box are machines the data rule
    out (measured on a tether twin: one sliding backward at 28 mm/s where the calibrated machine crawls
    forward at 7), and a forward static level the data barely see (log-stderr 2.5) reaches levels that
    stop the machine, where the linearisation says the cost is flat. ``axis_factors`` say how far.
    """
    import time

    from scipy.stats import qmc

    t0 = time.perf_counter()
    m = res.model
    k = m.n_phys
    full = np.asarray(res.theta, float)
    cov = covariance(res)
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    sd = np.sqrt(np.maximum(w, 0.0))
    excess = _excess_cost(res, runs, max(noise_scale(res), 1e-12))
    z95 = float(stats.norm.ppf(0.5 + level / 2.0))
    factors = np.array([min(_step_within(excess, full[:k], z95 * sd[i] * v[:, i] * sign, z95**2)
                            for sign in (1.0, -1.0)) for i in range(k)])
    root = v * (sd * factors)
    scale = float(stats.t.ppf(0.5 + level / 2.0, max(res.n - res.k, 1))) / z95
    u = np.clip(qmc.LatinHypercube(d=k, seed=seed).random(n), 1e-9, 1.0 - 1e-9)
    th = np.clip(full[:k] + scale * stats.norm.ppf(u) @ root.T, m.lo[:k], m.hi[:k])
    bound = float(stats.chi2.ppf(level, k))
    draws, accepted = [], 0
    for t in th:
        step = _step_within(excess, full[:k], t - full[:k], bound)
        accepted += step == 1.0
        tt = np.concatenate([full[:k] + step * (t - full[:k]), full[k:]])
        draws.append({name: float(val) for name, val in m.values(tt).items()})
    return draws, {"drawn": int(n), "accepted": int(accepted), "chi2_bound": bound,
                   "axis_factors": [float(f) for f in factors],
                   "rule": "principal axes cut where the fit runs' cost rises past chi2_1(0.95); draws beyond "
                           "chi2_k(0.95) pulled toward the optimum to it", "seconds": time.perf_counter() - t0}


SHRINK_STEPS = 3  # bisections of a step that the data rule out (its length known to 1/8)


def _step_within(excess, th0: np.ndarray, delta: np.ndarray, bound: float) -> float:
    """The largest fraction of ``delta`` from ``th0`` (1, or bisected) whose excess cost stays within ``bound``."""
    if excess(th0 + delta) <= bound:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(SHRINK_STEPS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excess(th0 + mid * delta) <= bound else (lo, mid)
    return lo


def _excess_cost(res: FitResult, runs, s2i: float):
    """theta (physical part) -> 2 (cost - cost at the optimum) / (s^2 x inflation) on ``runs``."""
    from worm_pipe.sysid.fit import demean, predictions

    m = res.model
    full = np.asarray(res.theta, float)
    k = m.n_phys
    meas = [np.asarray(demean(rd.meas, rd.mask)) for rd in runs]

    def cost(t: np.ndarray) -> float:
        tt = np.concatenate([t, full[k:]])
        c = sum(float(np.sum(((y - demean(x, rd.mask)) * rd.mask / res.sigma) ** 2))
                for rd, y, x in zip(runs, meas, predictions(m, tt, runs), strict=True))
        return 0.5 * (c + float(np.sum((tt[m.prior_idx] / m.prior_std) ** 2)))

    base = cost(full[:k])
    return lambda t: 2.0 * (cost(np.asarray(t, float)) - base) / s2i


def profiled(stack: dict, scale: float, prior_log_std: dict[str, float], level: float = 0.95) -> dict[str, dict]:
    """Intervals of the values set by a profile of the cost (``identify.profile_stack``: the stack's
    stiffness and damping), which the Jacobian never saw: per name its ``value``, ``stderr``, ``interval``
    and the log-sd ``se_log``.

    Gaussian in log(value): the profile's curvature d2 cost / du^2 over ``scale`` (the same
    s^2 x inflation as every interval) is the data's precision, plus the precision of the prior the
    project declares for it (``effects.PRIORS``: how far off nominal such a value plausibly lies); a
    flat or concave profile leaves the prior alone. Why the prior: on a twin whose profile was flat in
    the damping, the data alone give no interval at all. A search that resolves its minimum to a
    ``step`` (log units, the last compass step) gives an interval no narrower than +-step: on a long
    run the cost is a needle in these values, and its curvature says how sharp the needle is, not
    where it lies within the search's last step. Where the search's result was refused on the
    validation runs (``kept`` = ``start``, `identify.held_out_check`), the fit runs put the minimum at
    ``searched_value`` and the held-out runs prefer the start: the interval reaches both.
    """
    z = float(stats.norm.ppf(0.5 + level / 2.0))
    out = {}
    for name, prof in stack.items():
        precision = max(float(prof.get("curvature", 0.0)), 0.0) / max(scale, 1e-300) + 1.0 / prior_log_std[name] ** 2
        # the search resolves its minimum only to its last step: the interval is never narrower than +-step
        se = max(1.0 / np.sqrt(precision), float(prof.get("step", 0.0)) / z)
        v = float(prof["value"])
        if prof.get("kept") == "start":  # the fit runs' minimum and the held-out runs disagree: span both
            se = max(se, abs(float(np.log(prof["searched_value"] / v))) / z)
        out[name] = {"value": v, "stderr": v * se, "se_log": float(se),
                     "interval": [v * float(np.exp(-z * se)), v * float(np.exp(z * se))]}
    return out


def with_profiled(draws: list[dict[str, float]], prof: dict[str, dict], seed: int = 0,
                  level: float = 0.95) -> list[dict[str, float]]:
    """The joint draws, each with the profiled values drawn too: independently (the profile refitted
    every other parameter at each value, so its curvature is already the marginal), a Latin hypercube
    through the normal quantile, within the 95 % interval."""
    from scipy.stats import qmc

    if not draws or not prof:
        return draws
    names = sorted(prof)
    z95 = float(stats.norm.ppf(0.5 + level / 2.0))
    u = qmc.LatinHypercube(d=len(names), seed=seed + 1).random(len(draws))
    z = np.clip(stats.norm.ppf(np.clip(u, 1e-9, 1.0 - 1e-9)), -z95, z95)
    out = []
    for d, row in zip(draws, z, strict=True):
        extra = {n: prof[n]["value"] * float(np.exp(prof[n]["se_log"] * zi)) for n, zi in zip(names, row, strict=True)}
        out.append({**d, **extra})
    return out


def bootstrap_intervals(samples: list[dict[str, float]], level: float = 0.95) -> dict[str, list[float]]:
    """Percentile intervals of refits on resampled runs."""
    out = {}
    for name in samples[0]:
        vals = np.array([s[name] for s in samples])
        q = (1.0 - level) / 2.0
        out[name] = [float(np.quantile(vals, q)), float(np.quantile(vals, 1.0 - q))]
    return out
