"""Generic candidate-effect engine: fit each candidate, then accept at most one by a fixed rule.

Model-agnostic on purpose: the EMPS rig and the worm-robot identification both describe their
augmentations as :class:`Candidate` objects whose ``fit`` callable (bind the data with a closure
or ``functools.partial``) returns a :class:`CandidateFit` with the candidate's validation nrmse
and its BIC on the fit data. :func:`select` then applies the rule below to those numbers only.

Selection rule (documented contract, used by every report):

1. A candidate is *eligible* when both hold:

   a. it lowers the BIC of the base model by more than ``min_bic_drop`` (default 2, "positive
      evidence" on the Kass-Raftery scale) - the extra parameters pay for themselves on the fit
      data;
   b. it lowers the validation nrmse by at least
      ``margin = max(rel_margin * (base_nrmse - floor), noise_margin * floor)``, where ``floor``
      is the nrmse that measurement noise alone would give (noise std / signal std). The first
      term asks the candidate to remove a real share (default 5 %) of the error that lies above
      the noise; the second asks the improvement to be larger than the noise itself
      (default 1x), so nothing is accepted when the base model is already at the noise floor.
      Why a linear difference, not the floor in quadrature (tried in session 13 and undone): the
      quadrature share of one floor is a drop of only ``b - sqrt(b^2 - f^2)`` (at 7x the floor, 0.07
      floors), so between 4x and 21x the floor the 5 % share alone decides, and on the 3 x 2000
      matrix's no-effect twins (seed 0) piezo_hysteresis then took 4 of 5 cells, absorbing base-fit
      error: validation drops of 4-13 % (3-11 nm), each under one floor (10-27 nm), each refused
      by the linear rule;
   c. where its fit reports it (``CandidateFit.significance``), its own extra parameters are told
      apart from the effect's absence: the largest ``|value| / standard error`` among its ``k``
      extra parameters reaches ``significance_z(k)``, the two-sided 95 % normal quantile with a
      Bonferroni share for each of the ``k`` (1.96 for one parameter, 2.24 for two, 2.39 for three;
      ``scipy.stats.norm``). The test of an added term that stepwise regression makes, on the fit
      data's standard errors (`worm_pipe.sysid.identify.significance` says which). Why: on the
      3 x 2000 matrix's no-effect twins (seed 0, noisy and 12-bit) piezo_hysteresis passed a and b
      (validation error 1.7x and 1.5x lower) with its largest ratio 0.09 and 0.30: a term the data
      do not see, bending to absorb base-fit error; the true effects' candidates measured 27-114.
      A second effect left in the candidate's residual inflates those standard errors too, so the
      worm identification judges the lowest-BIC candidate that this rule alone refused once more in
      the model that holds the next-lowest-BIC candidate beside it (`worm_pipe.sysid.identify`,
      ``_beside_the_next``; measured there) and calls :func:`select` again with that value.

2. Among the eligible candidates the one with the lowest BIC is taken (ties: fewer extra
   parameters, then lower nrmse). If none is eligible the effect is ``"none"``.

3. Parsimony: the taken candidate gives way to an eligible one with fewer extra parameters unless
   it also beats that one's validation nrmse by the same kind of margin, computed against it
   (``max(rel_margin * (its nrmse - floor), noise_margin * floor)``); the smaller one (lowest BIC
   among such) is taken instead, and the check repeats. Why: on n ~ 1e4-1e5 correlated rows a BIC
   gap of hundreds is what a spare parameter buys by absorbing model error that is not the effect
   (measured: on incline twins with the friction known, a tether's distance term took a BIC
   margin of 325-1271 while the validation error moved 0.2-1.6 %, in either direction); the
   validation data must see the extra parameters pay, as they must for the base model.

Exactly one candidate is marked ``accepted`` when an effect is chosen, none otherwise.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class CandidateFit:
    """What a candidate's fit returns."""

    nrmse: float  # on the validation data
    bic: float  # on the fit data
    params: dict[str, float] = field(default_factory=dict)
    predictions: Any = None  # whatever the caller wants to plot later (arrays, dicts)
    significance: float | None = None  # largest |value| / stderr of the extra parameters (None: not tested)
    extra: dict[str, Any] = field(default_factory=dict)  # other numbers for the report


@dataclass(frozen=True)
class Candidate:
    """One named effect that may be added to the base model."""

    effect: str
    extra_params: tuple[str, ...]
    fit: Callable[..., CandidateFit]
    description: str = ""


@dataclass
class CandidateResult:
    effect: str
    nrmse: float
    bic: float
    n_extra: int
    accepted: bool = False
    eligible: bool = False
    reason: str = ""
    fit: CandidateFit | None = None

    def row(self) -> dict:
        """The docs/formats.md, report.json entry: effect, nrmse, bic, accepted."""
        return {"effect": self.effect, "nrmse": self.nrmse, "bic": self.bic, "accepted": self.accepted}


@dataclass
class Selection:
    effect: str  # the accepted effect or "none"
    results: list[CandidateResult]
    base_nrmse: float
    base_bic: float
    floor_nrmse: float
    margin: float
    reason: str

    @property
    def accepted(self) -> CandidateResult | None:
        return next((r for r in self.results if r.accepted), None)

    def rows(self) -> list[dict]:
        return [r.row() for r in self.results]


def fit_candidates(
    candidates: Sequence[Candidate], *args, progress: bool = True, desc: str = "candidates", workers: int = 1,
    **kwargs,
) -> list[tuple[Candidate, CandidateFit]]:
    """Run every candidate's fit (``fit(*args, **kwargs)``), with a tqdm bar on stderr.

    ``workers`` > 1 runs that many fits at once in threads (each fit is independent; JAX and the
    linear algebra release the GIL, so two cores fit two candidates); the results keep the order of
    ``candidates`` and do not depend on ``workers``.
    """
    from tqdm.auto import tqdm

    from worm_pipe.sysid.threads import parallel_map

    bar = tqdm(total=len(candidates), desc=desc, unit="fit", disable=not progress, leave=False)

    def one(cand: Candidate) -> tuple[Candidate, CandidateFit]:
        res = cand.fit(*args, **kwargs)
        if not isinstance(res, CandidateFit):
            raise TypeError(
                f"candidate {cand.effect!r}: fit must return CandidateFit, got {type(res).__name__}"
            )
        bar.set_postfix_str(cand.effect)
        bar.update(1)
        return cand, res

    out = parallel_map(one, candidates, workers)
    bar.close()
    return out


def selection_margin(ref_nrmse: float, floor_nrmse: float, rel_margin: float = 0.05,
                     noise_margin: float = 1.0) -> float:
    """The validation nrmse a candidate must take off ``ref_nrmse`` to be eligible (:func:`select`'s
    rule 2): a share of what lies above the noise floor, and never less than ``noise_margin`` floors."""
    floor = max(float(floor_nrmse), 0.0)
    return max(rel_margin * max(ref_nrmse - floor, 0.0), noise_margin * floor)


UNSEEN_REASON = "its parameters are within"  # how rule 1c's refusal reads (the report's evidence quotes it)
MARGIN_REASON = "validation nrmse"  # how rule 1b's refusal reads (quoted too)


def significance_z(k: int, level: float = 0.95) -> float:
    """Rule 1c's threshold: the two-sided normal quantile at ``level``, Bonferroni-shared over ``k`` parameters."""
    from scipy import stats

    return float(stats.norm.ppf(1.0 - (1.0 - level) / (2.0 * max(k, 1))))


def select(
    base_nrmse: float,
    base_bic: float,
    fitted: Iterable[tuple[Candidate, CandidateFit]],
    floor_nrmse: float = 0.0,
    rel_margin: float = 0.05,
    noise_margin: float = 1.0,
    min_bic_drop: float = 2.0,
) -> Selection:
    """Apply the module's selection rule; see the module docstring."""
    for name, v in (("base_nrmse", base_nrmse), ("base_bic", base_bic), ("floor_nrmse", floor_nrmse)):
        if not np.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v}")
    floor = max(float(floor_nrmse), 0.0)
    margin = selection_margin(base_nrmse, floor, rel_margin, noise_margin)
    results: list[CandidateResult] = []
    for cand, f in fitted:
        res = CandidateResult(cand.effect, float(f.nrmse), float(f.bic), len(cand.extra_params), fit=f)
        if not (np.isfinite(res.nrmse) and np.isfinite(res.bic)):
            res.reason = "fit failed (non-finite nrmse or BIC)"
        elif res.bic >= base_bic - min_bic_drop:
            res.reason = f"BIC {res.bic:.1f} does not beat base {base_bic:.1f} by {min_bic_drop:g}"
        elif base_nrmse - res.nrmse < margin:
            res.reason = (
                f"{MARGIN_REASON} {res.nrmse:.4g} does not beat base {base_nrmse:.4g} by margin {margin:.3g}"
            )
        elif f.significance is not None and not f.significance >= significance_z(res.n_extra):
            res.reason = (f"{UNSEEN_REASON} {f.significance:.2g} standard errors of the effect's absence "
                          f"(needs {significance_z(res.n_extra):.2f})")
        else:
            res.eligible = True
            res.reason = f"eligible: BIC {res.bic - base_bic:+.1f}, nrmse {res.nrmse - base_nrmse:+.4g}"
        results.append(res)
    eligible = [r for r in results if r.eligible]
    if not eligible:
        reason = "no candidate lowers BIC and validation nrmse by a margin above the noise floor"
        return Selection("none", results, base_nrmse, base_bic, floor, margin, reason)
    best = _parsimonious(min(eligible, key=lambda r: (r.bic, r.n_extra, r.nrmse)), eligible,
                         lambda ref: selection_margin(ref, floor, rel_margin, noise_margin))
    best.accepted = True
    lowest = "lowest BIC" if best.bic == min(r.bic for r in eligible) else "fewest parameters that validation supports"
    reason = (
        f"{best.effect}: {lowest} among {len(eligible)} eligible candidate(s) "
        f"(BIC {best.bic - base_bic:+.1f} on the base model's, validation nrmse {base_nrmse:.4g} -> {best.nrmse:.4g}, "
        f"margin {margin:.3g})"
    )
    return Selection(best.effect, results, base_nrmse, base_bic, floor, margin, reason)


def _parsimonious(best: CandidateResult, eligible: list[CandidateResult], margin) -> CandidateResult:
    """Rule 3 of the module docstring: give way to a smaller eligible candidate that validation cannot
    tell apart from ``best`` (``margin(nrmse)``: the margin a candidate must beat that nrmse by)."""
    while True:
        smaller = [r for r in eligible if r.n_extra < best.n_extra and r.nrmse - best.nrmse < margin(r.nrmse)]
        if not smaller:
            return best
        pick = min(smaller, key=lambda r: (r.bic, r.n_extra, r.nrmse))
        pick.reason += f"; taken over {best.effect}, which validation does not prefer by the margin"
        best = pick
