"""The generic selection rule: picks the true effect, 'none' when nothing beats the noise."""

import numpy as np
import pytest

from worm_pipe.sysid import metrics
from worm_pipe.sysid.candidates import Candidate, CandidateFit, fit_candidates, select


def _data(quadratic: float, seed: int = 0, n: int = 2000, sigma: float = 0.05):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (2, n))
    y = 2.0 * x + quadratic * x**2 + sigma * rng.standard_normal((2, n))
    return x, y, sigma


def _ls_fit(cols, x, y):
    """Fit on run 0, validate on run 1: the contract a candidate's fit must meet."""
    a_fit, a_val = (np.column_stack([c(x[i]) for c in cols]) for i in (0, 1))
    th, *_ = np.linalg.lstsq(a_fit, y[0], rcond=None)
    r = metrics.rss(y[0], a_fit @ th)
    return CandidateFit(
        nrmse=metrics.nrmse(y[1], a_val @ th),
        bic=metrics.bic_gaussian(r, y.shape[1], len(cols)),
        params={f"c{i}": float(v) for i, v in enumerate(th)},
    )


BASE = [np.ones_like, lambda x: x]
EXTRA = {"quadratic": lambda x: x**2, "cubic": lambda x: x**3, "sine": lambda x: np.sin(9 * x)}


def _study(quadratic: float):
    x, y, sigma = _data(quadratic)
    base = _ls_fit(BASE, x, y)
    cands = [Candidate(name, ("c2",), lambda c=col: _ls_fit([*BASE, c], x, y)) for name, col in EXTRA.items()]
    fitted = fit_candidates(cands, progress=False)
    floor = sigma / float(np.std(y[1]))
    return select(base.nrmse, base.bic, fitted, floor_nrmse=floor)


def test_picks_the_true_effect():
    sel = _study(quadratic=0.5)
    assert sel.effect == "quadratic"
    assert [r.effect for r in sel.results if r.accepted] == ["quadratic"]
    assert sel.accepted.nrmse < sel.base_nrmse


def test_picks_none_when_nothing_beats_the_noise():
    sel = _study(quadratic=0.0)
    assert sel.effect == "none"
    assert not any(r.accepted for r in sel.results)
    assert all(row.keys() == {"effect", "nrmse", "bic", "accepted"} for row in sel.rows())


def _fits(*pairs):
    return [
        (Candidate(f"e{i}", ("p",), lambda: None), CandidateFit(nrmse=n, bic=b))
        for i, (n, b) in enumerate(pairs)
    ]


def test_rule_needs_both_bic_and_validation_margin():
    # e0: better BIC but validation gain below margin; e1: big validation gain, BIC worse;
    # e2: both; e3: both and lower BIC still -> e3 wins
    sel = select(
        0.30, 100.0, _fits((0.299, 50.0), (0.10, 120.0), (0.20, 80.0), (0.22, 60.0)), floor_nrmse=0.01
    )
    assert sel.effect == "e3"
    assert [r.eligible for r in sel.results] == [False, False, True, True]


def test_a_richer_candidate_must_beat_a_smaller_eligible_one_on_validation():
    """Rule 3: e1 (two parameters) has the lower BIC but validates no better than e0 (one): e0 is
    taken; where e1 also beats e0's nrmse by the margin (5 % of its excess over the floor, at least
    the floor), e1 stays."""
    def fits(n1):
        return [(Candidate("e0", ("p",), lambda: None), CandidateFit(nrmse=0.0500, bic=50.0)),
                (Candidate("e1", ("p", "q"), lambda: None), CandidateFit(nrmse=n1, bic=-300.0))]

    tied = select(0.30, 100.0, fits(0.0495), floor_nrmse=0.001)
    assert tied.effect == "e0" and "fewest parameters" in tied.reason
    assert [r.accepted for r in tied.results] == [True, False]
    assert select(0.30, 100.0, fits(0.0470), floor_nrmse=0.001).effect == "e1"  # 0.003 > 0.05 * 0.049
    assert select(0.30, 100.0, fits(0.0470), floor_nrmse=0.004).effect == "e0"  # 0.003 < the floor


def test_a_candidate_whose_parameters_the_data_do_not_see_is_not_eligible():
    """Rule 1c: passing BIC and validation is not enough when every extra parameter lies within the
    Bonferroni-shared 95 % quantile of its absence; not tested where the fit reports no significance."""
    from worm_pipe.sysid.candidates import significance_z

    assert significance_z(1) == pytest.approx(1.95996, abs=1e-4)
    assert significance_z(3) == pytest.approx(2.39398, abs=1e-4) and significance_z(2) < significance_z(3)

    def fits(z, k=3):
        return [(Candidate("e0", tuple("pqr"[:k]), lambda: None), CandidateFit(nrmse=0.05, bic=50.0, significance=z))]

    unseen = select(0.30, 100.0, fits(0.02), floor_nrmse=0.01)
    assert unseen.effect == "none" and "within 0.02 standard errors" in unseen.results[0].reason
    assert select(0.30, 100.0, fits(2.3), floor_nrmse=0.01).effect == "none"  # 2.3 < 2.39 for three
    assert select(0.30, 100.0, fits(2.3, k=2), floor_nrmse=0.01).effect == "e0"  # 2.3 > 2.24 for two
    assert select(0.30, 100.0, fits(None), floor_nrmse=0.01).effect == "e0"
    assert select(0.30, 100.0, fits(float("nan")), floor_nrmse=0.01).effect == "none"


def test_nothing_accepted_when_base_is_at_the_noise_floor():
    # improvement 0.004 is smaller than the noise floor itself (0.05)
    sel = select(0.055, 100.0, _fits((0.051, 10.0)), floor_nrmse=0.05)
    assert sel.effect == "none"


def test_fit_must_return_candidatefit():
    with pytest.raises(TypeError, match="CandidateFit"):
        fit_candidates([Candidate("bad", (), lambda: 1.0)], progress=False)
    with pytest.raises(ValueError):
        select(float("nan"), 1.0, [])


def test_workers_keep_the_order_and_the_results():
    """Fits in two threads (the slow one first, so they finish out of order): same list as one by one."""
    import time

    def fit(delay, value):
        time.sleep(delay)
        return CandidateFit(nrmse=value, bic=-value)

    cands = [Candidate(f"c{i}", (), lambda d=d, i=i: fit(d, float(i))) for i, d in enumerate((0.2, 0.0, 0.1))]
    one = fit_candidates(cands, progress=False)
    two = fit_candidates(cands, progress=False, workers=2)
    assert [(c.effect, f.nrmse) for c, f in two] == [(c.effect, f.nrmse) for c, f in one] == [
        ("c0", 0.0), ("c1", 1.0), ("c2", 2.0)]
