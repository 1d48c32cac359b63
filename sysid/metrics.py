"""Error metrics of the identification: the one place that defines them (README, Architecture).

Every report (EMPS, worm runs) takes its numbers from here so that "nrmse" or "relative force
error" means the same thing everywhere:

- ``rmse``: root mean square of ``measured - predicted``.
- ``nrmse``: ``rmse / std(measured)`` (population std); 0 is perfect, 1 is as good as predicting
  the mean.
- ``relative_error_pct``: ``100 * ||measured - predicted||_2 / ||measured||_2``, the relative
  error of the EMPS benchmark (Janot, Gautier, Brunot 2019, eq. 11).
- ``bic_gaussian``: Bayesian information criterion of a least-squares fit with i.i.d. Gaussian
  errors of unknown variance, ``n * ln(RSS / n) + k * ln(n)`` (additive constants dropped, so
  only differences between models fitted to the same samples mean anything).
- ``noise_floor``: standard deviation of the white measurement noise on a signal, estimated from
  its finite differences (see the function).
"""

from __future__ import annotations

from math import comb

import numpy as np

# 1 / Phi^-1(3/4): turns a median absolute deviation into a Gaussian standard deviation.
MAD_TO_STD = 1.482602218505602


def _pair(measured, predicted) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(measured, dtype=np.float64)
    p = np.asarray(predicted, dtype=np.float64)
    if m.shape != p.shape:
        raise ValueError(f"measured and predicted differ in shape: {m.shape} vs {p.shape}")
    if m.size == 0:
        raise ValueError("cannot compute an error on empty arrays")
    return m, p


def rmse(measured, predicted) -> float:
    """Root mean square error, in the unit of the signal."""
    m, p = _pair(measured, predicted)
    return float(np.sqrt(np.mean((m - p) ** 2)))


def rmse_offset_free(measured, predicted) -> float:
    """RMSE after removing each column's mean from both: positions whose origins differ (a sensor's
    offset, two integrators' start) compared by their paths."""
    m, p = np.asarray(measured, float), np.asarray(predicted, float)
    return float(np.sqrt(np.mean(((m - m.mean(0)) - (p - p.mean(0))) ** 2)))


def nrmse(measured, predicted) -> float:
    """RMSE divided by the standard deviation of the measured signal (docs/formats.md, report.json)."""
    m, p = _pair(measured, predicted)
    scale = float(np.std(m))
    if scale == 0.0:
        raise ValueError("measured signal is constant: nrmse is undefined")
    return rmse(m, p) / scale


def relative_error_pct(measured, predicted) -> float:
    """EMPS relative error in %: ``100 * ||measured - predicted|| / ||measured||``."""
    m, p = _pair(measured, predicted)
    norm = float(np.linalg.norm(m))
    if norm == 0.0:
        raise ValueError("measured signal is zero: relative error is undefined")
    return 100.0 * float(np.linalg.norm(m - p)) / norm


def rss(measured, predicted) -> float:
    """Residual sum of squares."""
    m, p = _pair(measured, predicted)
    return float(np.sum((m - p) ** 2))


def bic_gaussian(rss_value: float, n_samples: int, n_params: int) -> float:
    """BIC of a Gaussian least-squares fit: ``n * ln(RSS / n) + k * ln(n)``.

    ``k`` counts every fitted parameter (linear coefficients and nonlinear ones such as a
    Stribeck velocity or a delay). Lower is better; a drop of more than 2 is conventionally
    "positive" evidence, more than 6 "strong" (Kass and Raftery 1995).
    """
    if n_samples <= 0:
        raise ValueError("BIC needs at least one sample")
    if n_params < 0:
        raise ValueError("number of parameters cannot be negative")
    if not np.isfinite(rss_value) or rss_value < 0:
        raise ValueError(f"residual sum of squares must be finite and >= 0, got {rss_value}")
    rss_value = max(float(rss_value), np.finfo(float).tiny)  # a perfect fit would give ln(0)
    return float(n_samples * np.log(rss_value / n_samples) + n_params * np.log(n_samples))


def noise_floor(signal, order: int = 3, robust: bool = True) -> float:
    """Standard deviation of the white noise on a uniformly sampled signal.

    The ``order``-th difference of white noise of std ``s`` has variance ``C(2*order, order)
    * s**2`` (6 for second differences, 20 for third), while a smooth signal contributes only
    ``x^(order) * dt**order``, which is tiny at the sampling rates used here. So
    ``std(diff(x, order)) / sqrt(C(2*order, order))`` estimates ``s``. Third differences
    (the default) also cancel piecewise-constant accelerations such as bang-bang trajectories;
    with ``robust`` the std comes from the median absolute deviation, so that the few steps
    at switching instants (or pulses) do not count as noise. For quantised positions this
    gives about ``step / sqrt(12)``. Missing samples (NaN) are skipped.
    """
    x = np.asarray(signal, dtype=np.float64).ravel()
    if order < 1:
        raise ValueError("order must be >= 1")
    d = np.diff(x, n=order)
    d = d[np.isfinite(d)]
    if d.size < 8:
        raise ValueError(f"need at least {order + 8} finite samples to estimate the noise floor")
    if robust:
        spread = MAD_TO_STD * float(np.median(np.abs(d - np.median(d))))
    else:
        spread = float(np.std(d))
    return spread / float(np.sqrt(comb(2 * order, order)))
