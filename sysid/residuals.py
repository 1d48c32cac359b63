"""Residual analysis on plain arrays: what does the model error depend on?

Model-agnostic: it sees a residual ``r(t)`` and a dict of candidate signals of the same length
(velocity, position, input, recent history, travelled distance, time, ...). For each signal it
bins the residual by the signal (equal-count bins) and reports the binned conditional mean and
the fraction of the residual variance that this mean explains (an R^2, corrected for the number
of bins so that pure noise scores about 0). A residual that depends on velocity points at
friction, one that depends on position at a position-dependent force, and so on.

It also reports the autocorrelation, a Ljung-Box whiteness test and a Welch spectrum. Results
are dataclasses with ``to_dict()`` so that report writers can serialise them; plots are written
as PNG files without touching pyplot's global state.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy import signal as sps
from scipy import stats


@dataclass
class BinnedDependence:
    """Binned conditional mean of the residual given one signal."""

    signal: str
    centers: list[float]
    means: list[float]
    counts: list[int]
    r2: float  # fraction of residual variance explained by the binned mean (bias-corrected)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class WhitenessTest:
    """Ljung-Box portmanteau test of 'no autocorrelation up to ``lags``'."""

    statistic: float
    p_value: float
    lags: int
    alpha: float
    white: bool  # True when the test does not reject whiteness at level alpha

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Spectrum:
    freq: list[float]
    psd: list[float]
    peak_freq: float  # frequency of the largest PSD value above DC

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class ResidualAnalysis:
    n: int
    rms: float
    dependences: list[BinnedDependence]  # sorted, strongest first
    acf: list[float]
    whiteness: WhitenessTest
    spectrum: Spectrum
    extra: dict = field(default_factory=dict)

    @property
    def strongest(self) -> BinnedDependence | None:
        return self.dependences[0] if self.dependences else None

    def to_dict(self) -> dict:
        return {
            "n": self.n,
            "rms": self.rms,
            "dependences": [d.to_dict() for d in self.dependences],
            "acf": self.acf,
            "whiteness": self.whiteness.to_dict(),
            "spectrum": self.spectrum.to_dict(),
            **self.extra,
        }

    def summary(self) -> str:
        """One sentence naming the strongest dependence and the whiteness verdict."""
        top = self.strongest
        dep = f"depends most on {top.signal} (binned-mean R^2 = {top.r2:.3f})" if top else "was analysed"
        w = self.whiteness
        verdict = "white" if w.white else "not white"
        return (
            f"the residual {dep} and is {verdict} (Ljung-Box Q = {w.statistic:.3g} over {w.lags} lags, "
            f"p = {w.p_value:.2g})"
        )


def _clean(r, s) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(r, dtype=np.float64).ravel()
    s = np.asarray(s, dtype=np.float64).ravel()
    if r.shape != s.shape:
        raise ValueError(f"residual and signal differ in length: {r.size} vs {s.size}")
    ok = np.isfinite(r) & np.isfinite(s)
    return r[ok], s[ok]


def binned_dependence(residual, signal, name: str = "signal", n_bins: int = 20) -> BinnedDependence:
    """Equal-count bins of ``signal``; conditional mean of the residual in each.

    R^2 = 1 - SS_within / SS_total, adjusted by the degrees of freedom ``(n-1)/(n-b)`` so that a
    residual independent of the signal gives about 0 (and never less than 0).
    """
    r, s = _clean(residual, signal)
    n = r.size
    if n < 2 * n_bins:
        raise ValueError(f"need at least {2 * n_bins} samples for {n_bins} bins, got {n}")
    edges = np.unique(np.quantile(s, np.linspace(0.0, 1.0, n_bins + 1)))
    if edges.size < 2:  # constant signal: explains nothing
        return BinnedDependence(name, [float(s[0])], [float(r.mean())], [n], 0.0)
    idx = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, edges.size - 2)
    b = edges.size - 1
    counts = np.bincount(idx, minlength=b)
    sums = np.bincount(idx, weights=r, minlength=b)
    ssum = np.bincount(idx, weights=s, minlength=b)
    used = counts > 0
    means = np.where(used, sums / np.maximum(counts, 1), np.nan)
    centers = np.where(used, ssum / np.maximum(counts, 1), np.nan)
    ss_tot = float(np.sum((r - r.mean()) ** 2))
    ss_in = float(np.sum((r - means[idx]) ** 2))
    k = int(used.sum())
    if ss_tot == 0.0 or n <= k:
        r2 = 0.0
    else:
        r2 = 1.0 - (ss_in / (n - k)) / (ss_tot / (n - 1))
    return BinnedDependence(
        signal=name,
        centers=[float(c) for c in centers[used]],
        means=[float(m) for m in means[used]],
        counts=[int(c) for c in counts[used]],
        r2=float(max(r2, 0.0)),
    )


def rank_dependences(residual, signals: dict[str, np.ndarray], n_bins: int = 20) -> list[BinnedDependence]:
    """Binned dependence on every signal, strongest (largest R^2) first."""
    deps = [binned_dependence(residual, s, name, n_bins) for name, s in signals.items()]
    return sorted(deps, key=lambda d: d.r2, reverse=True)


def autocorrelation(residual, max_lag: int = 50) -> np.ndarray:
    """Sample autocorrelation rho_0..rho_max_lag (rho_0 = 1), via FFT."""
    r = np.asarray(residual, dtype=np.float64).ravel()
    r = r[np.isfinite(r)] - np.nanmean(r)
    n = r.size
    max_lag = int(min(max_lag, n - 1))
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    f = np.fft.rfft(r, nfft)
    acov = np.fft.irfft(f * np.conj(f), nfft)[: max_lag + 1]
    if acov[0] == 0.0:
        return np.zeros(max_lag + 1)
    return acov / acov[0]


def ljung_box(residual, lags: int = 20, alpha: float = 0.05) -> WhitenessTest:
    """Ljung-Box Q = n (n + 2) sum_k rho_k^2 / (n - k), chi-square with ``lags`` dof under H0."""
    r = np.asarray(residual, dtype=np.float64).ravel()
    r = r[np.isfinite(r)]
    n = r.size
    if n <= lags + 1:
        raise ValueError(f"need more than {lags + 1} samples for {lags} lags, got {n}")
    rho = autocorrelation(r, lags)[1:]
    k = np.arange(1, lags + 1)
    q = float(n * (n + 2) * np.sum(rho**2 / (n - k)))
    p = float(stats.chi2.sf(q, lags))
    return WhitenessTest(statistic=q, p_value=p, lags=lags, alpha=alpha, white=bool(p >= alpha))


def spectrum(residual, fs: float, nperseg: int | None = None) -> Spectrum:
    """Welch power spectral density of the residual (unit^2 / Hz)."""
    r = np.asarray(residual, dtype=np.float64).ravel()
    r = r[np.isfinite(r)]
    nperseg = int(min(nperseg or 1024, r.size))
    f, p = sps.welch(r, fs=fs, nperseg=nperseg)
    peak = float(f[1:][np.argmax(p[1:])]) if f.size > 1 else 0.0
    return Spectrum(freq=[float(x) for x in f], psd=[float(x) for x in p], peak_freq=peak)


def analyse(
    residual,
    signals: dict[str, np.ndarray],
    fs: float,
    n_bins: int = 20,
    max_lag: int = 50,
    lb_lags: int = 20,
    alpha: float = 0.05,
) -> ResidualAnalysis:
    """Everything above in one call."""
    r = np.asarray(residual, dtype=np.float64).ravel()
    fin = r[np.isfinite(r)]
    return ResidualAnalysis(
        n=int(fin.size),
        rms=float(np.sqrt(np.mean(fin**2))),
        dependences=rank_dependences(r, signals, n_bins),
        acf=[float(x) for x in autocorrelation(r, max_lag)],
        whiteness=ljung_box(r, lb_lags, alpha),
        spectrum=spectrum(r, fs),
    )


def standard_signals(
    t,
    position,
    velocity=None,
    inputs=None,
    history_s: float = 0.05,
) -> dict[str, np.ndarray]:
    """The usual candidate signals from a time base, a position and optionally an input.

    ``velocity`` defaults to the gradient of ``position``; ``recent_velocity`` and
    ``recent_input`` are trailing moving means over ``history_s`` (memory effects: hysteresis,
    thermal drift); ``distance`` is the travelled distance sum |dx| (wear, tether drag).
    """
    t = np.asarray(t, dtype=np.float64).ravel()
    x = np.asarray(position, dtype=np.float64).ravel()
    v = np.gradient(x, t) if velocity is None else np.asarray(velocity, dtype=np.float64).ravel()
    dt = float(np.median(np.diff(t)))
    w = max(int(round(history_s / dt)), 1)
    out = {"time": t, "position": x, "velocity": v, "recent_velocity": _trailing_mean(v, w)}
    if inputs is not None:
        u = np.asarray(inputs, dtype=np.float64).ravel()
        out["input"] = u
        out["recent_input"] = _trailing_mean(u, w)
    out["distance"] = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(x)))])
    return out


def _trailing_mean(x: np.ndarray, w: int) -> np.ndarray:
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(1, x.size + 1)
    lo = np.maximum(i - w, 0)
    return (c[i] - c[lo]) / (i - lo)


# ----------------------------------------------------------------------------- plots


def _figure(nrows: int = 1, ncols: int = 1, size=(7.0, 4.0)):
    from matplotlib.figure import Figure  # no pyplot: no global backend state, Agg canvas

    fig = Figure(figsize=size, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def plot_dependences(
    residual,
    signals: dict[str, np.ndarray],
    analysis: ResidualAnalysis,
    path,
    unit: str = "",
    max_points=4000,
) -> Path:
    """Residual against each signal (thinned scatter) with the binned conditional mean."""
    r = np.asarray(residual, dtype=np.float64).ravel()
    deps = analysis.dependences
    ncols = min(3, len(deps))
    nrows = int(np.ceil(len(deps) / ncols))
    fig, axes = _figure(nrows, ncols, size=(4.0 * ncols, 3.0 * nrows))
    step = max(1, r.size // max_points)
    for ax, dep in zip(axes.ravel(), deps, strict=False):
        s = np.asarray(signals[dep.signal], dtype=np.float64).ravel()
        ax.plot(s[::step], r[::step], ".", ms=1.5, alpha=0.3, color="0.5")
        ax.plot(dep.centers, dep.means, "o-", color="C3", ms=3)
        ax.set_xlabel(dep.signal)
        ax.set_ylabel(f"residual {unit}".strip())
        ax.set_title(f"R^2 = {dep.r2:.3f}", fontsize=9)
    for ax in axes.ravel()[len(deps) :]:
        ax.set_visible(False)
    return _save(fig, path)


def plot_autocorrelation(analysis: ResidualAnalysis, path) -> Path:
    fig, ax = _figure()
    ax = ax[0, 0]
    acf = np.asarray(analysis.acf)
    ax.stem(np.arange(acf.size), acf)
    band = 1.96 / np.sqrt(max(analysis.n, 1))
    ax.axhspan(-band, band, color="C0", alpha=0.15, label="95 % band for white noise")
    w = analysis.whiteness
    ax.set_title(f"Ljung-Box Q = {w.statistic:.3g}, p = {w.p_value:.2g}", fontsize=9)
    ax.set_xlabel("lag (samples)")
    ax.set_ylabel("autocorrelation")
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_spectrum(analysis: ResidualAnalysis, path, unit: str = "") -> Path:
    fig, ax = _figure()
    ax = ax[0, 0]
    f = np.asarray(analysis.spectrum.freq)
    p = np.asarray(analysis.spectrum.psd)
    ax.semilogy(f[1:], p[1:])
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel(f"PSD ({unit}^2/Hz)" if unit else "PSD")
    ax.set_title(f"peak at {analysis.spectrum.peak_freq:.3g} Hz", fontsize=9)
    return _save(fig, path)


def plot_timeseries(
    t,
    series: dict[str, np.ndarray],
    path,
    ylabel: str = "",
    title: str = "",
    lower: dict[str, np.ndarray] | None = None,
    lower_ylabel: str = "",
) -> Path:
    """Signals against time (e.g. measured and predicted); ``lower``: a second panel (residuals)."""
    t = np.asarray(t, dtype=np.float64).ravel()
    panels = [(series, ylabel)] + ([(lower, lower_ylabel)] if lower else [])
    fig, axes = _figure(len(panels), 1, size=(9.0, 3.2 * len(panels)))
    for ax, (group, label) in zip(axes[:, 0], panels, strict=True):
        for i, (name, y) in enumerate(group.items()):
            ax.plot(t, np.asarray(y).ravel(), lw=1.0 if i == 0 else 0.8, label=name)
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    if title:
        axes[0, 0].set_title(title, fontsize=10)
    return _save(fig, path)
