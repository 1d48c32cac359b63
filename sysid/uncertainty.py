"""Standard errors and 95 % intervals of fitted parameters, from the Jacobian at the optimum.

Linearised least squares: with J the data Jacobian of the scaled residuals (residual / sigma) in the
fit's coordinates theta and P the precision of the Gaussian priors on theta (the same priors the fit
used), cov(theta) = s^2 (J^T J + P)^-1 where s^2 = RSS / (sigma^2 (n - k)) is the residual variance
in units of the assumed noise (so a model that does not reach the noise widens its own intervals).
The interval for each parameter is theta_i +- t_{0.975, n-k} se_i (scipy.stats t-quantile) mapped to
its value (log parameters stay positive); the standard error of the value is the delta method.
Open-loop output errors are not white, so these intervals are optimistic where the residual has
structure; `sysid.identify` checks them against a bootstrap over runs when asked to
(``--bootstrap N``).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from sysid.fit import FitResult


def covariance(res: FitResult) -> np.ndarray:
    """cov(theta) of the physical parameters (k_phys x k_phys)."""
    m = res.model
    k = m.n_phys
    j = res.jac[:, :k]
    a = j.T @ j
    for i, std in zip(m.prior_idx, m.prior_std, strict=True):
        a[i, i] += 1.0 / std**2
    dof = max(res.n - res.k, 1)
    s2 = res.rss_m2 / (res.sigma**2 * dof) if res.sigma else 1.0
    return s2 * np.linalg.pinv(a)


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
    for i, name in enumerate(m.names):
        lo_t, hi_t = th.copy(), th.copy()
        lo_t[i] -= tq * se_th[i]
        hi_t[i] += tq * se_th[i]
        a, b = m.values(lo_t)[name], m.values(hi_t)[name]
        if m.specs[i].kind == "ratio":  # the kinetic level moves with its static level too
            a, b = v0[name] - tq * se_v[i], v0[name] + tq * se_v[i]
        stderr[name] = float(se_v[i])
        interval[name] = [float(min(a, b)), float(max(a, b))]
    return stderr, interval


def bootstrap_intervals(samples: list[dict[str, float]], level: float = 0.95) -> dict[str, list[float]]:
    """Percentile intervals of refits on resampled runs."""
    out = {}
    for name in samples[0]:
        vals = np.array([s[name] for s in samples])
        q = (1.0 - level) / 2.0
        out[name] = [float(np.quantile(vals, q)), float(np.quantile(vals, 1.0 - q))]
    return out
