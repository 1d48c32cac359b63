"""The residual-correlation inflation of the Jacobian covariance (worm_pipe.sysid.uncertainty)."""

from __future__ import annotations

import numpy as np
import pytest

from worm_pipe.sysid.fit import FitResult
from worm_pipe.sysid.uncertainty import bootstrap_intervals, inflation


def _res(resid: np.ndarray) -> FitResult:
    return FitResult(None, np.zeros(1), 0.0, 0.0, resid.size // 2, 0, 1, resid=resid, run_rows=(resid.size,))


def test_white_residual_is_not_inflated():
    r = np.random.default_rng(0).normal(size=(20000, 2)).ravel()
    assert inflation(_res(r)) == pytest.approx(1.0, abs=0.1)


def test_ar1_residual_is_inflated_by_its_correlation_time():
    """AR(1) with rho = 0.9: integrated autocorrelation time (1 + rho) / (1 - rho) = 19."""
    rng = np.random.default_rng(1)
    e = rng.normal(size=(40000, 2))
    x = np.zeros_like(e)
    for i in range(1, e.shape[0]):
        x[i] = 0.9 * x[i - 1] + e[i]
    assert inflation(_res(x.ravel())) == pytest.approx(19.0, rel=0.15)


def test_bootstrap_percentiles():
    samples = [{"a": float(v)} for v in range(101)]
    assert bootstrap_intervals(samples)["a"] == pytest.approx([2.5, 97.5])


def test_a_step_inside_the_region_is_kept_whole():
    from worm_pipe.sysid.uncertainty import _step_within

    quadratic = lambda t: float(np.sum(t**2))  # noqa: E731  the linear model's cost rise
    assert _step_within(quadratic, np.zeros(3), np.array([1.0, 1.0, 0.5]), 3.84) == 1.0


def test_a_step_past_a_cliff_is_cut_to_where_the_data_still_allow_it():
    """Flat, then a wall at 30 % of the way (a static level that stops the machine): the step is bisected to
    the last eighth inside, never past the wall."""
    from worm_pipe.sysid.uncertainty import SHRINK_STEPS, _step_within

    cliff = lambda t: 0.0 if t[0] < 0.3 else 1e9  # noqa: E731
    step = _step_within(cliff, np.zeros(2), np.array([1.0, 0.0]), 3.84)
    assert step == 0.25 and step < 0.3 and SHRINK_STEPS == 3
    assert _step_within(lambda t: 1e9 if t[0] > 0 else 0.0, np.zeros(2), np.array([1.0, 0.0]), 3.84) == 0.0


def test_held_out_error_widens_the_covariance_only_where_it_exceeds_the_fit_runs():
    """s^2 is the larger of the fit runs' and the validation runs' residual variance (module doc)."""
    import dataclasses

    from worm_pipe.sysid.uncertainty import noise_scale, scale_summary

    r = np.random.default_rng(2).normal(size=(20000, 2)).ravel()
    res = FitResult(None, np.zeros(1), 0.0, float(np.sum(r**2)), r.size, 0, 1, sigma=1.0, resid=r, run_rows=(r.size,))
    base = noise_scale(res)
    assert base == pytest.approx(1.0, abs=0.1)
    assert noise_scale(dataclasses.replace(res, held_out_s2=0.5)) == base  # the fit runs' is larger
    wide = dataclasses.replace(res, held_out_s2=64.0)
    assert noise_scale(wide) == pytest.approx(64.0 * inflation(res))
    assert scale_summary(wide)["held_out_s2"] == 64.0 and scale_summary(wide)["scale"] == noise_scale(wide)


def test_profiled_intervals_combine_the_profile_curvature_with_the_prior():
    """A sharp profile pins the value (the data's precision dominates); a flat or concave one leaves the
    prior's width; the draws keep each value within its interval and leave the joint draws' values alone."""
    from worm_pipe.sysid.uncertainty import profiled, with_profiled

    stack = {"actuator.stiffness": {"value": 5e7, "curvature": 1e6},
             "actuator.damping": {"value": 35.0, "curvature": -50.0}}
    out = profiled(stack, scale=100.0, prior_log_std={"actuator.stiffness": 0.3, "actuator.damping": 0.5})
    k, c = out["actuator.stiffness"], out["actuator.damping"]
    assert k["se_log"] == pytest.approx(1.0 / np.sqrt(1e6 / 100.0 + 1.0 / 0.09))
    assert c["se_log"] == pytest.approx(0.5)
    lo, hi = c["interval"]
    assert lo == pytest.approx(35.0 * np.exp(-1.96 * 0.5), rel=1e-3) and hi * lo == pytest.approx(35.0**2)
    draws = with_profiled([{"a": 1.0}] * 8, out)
    assert all(d["a"] == 1.0 for d in draws)
    for name, p in out.items():
        vals = [d[name] for d in draws]
        assert all(p["interval"][0] <= v <= p["interval"][1] for v in vals) and len(set(vals)) == 8
    assert with_profiled([], out) == []


def test_a_searched_value_is_never_narrower_than_the_search_step():
    """A needle-sharp curvature with a 4.8 % last step: the 95 % interval spans +-step in log (the search
    does not know where in its last step the minimum lies); a wide one is left as the curvature gives it."""
    from worm_pipe.sysid.uncertainty import profiled

    step = float(np.log(1.1) / 2)
    sharp = profiled({"actuator.stiffness": {"value": 5e7, "curvature": 1e9, "step": step}}, scale=1.0,
                     prior_log_std={"actuator.stiffness": 0.3})["actuator.stiffness"]
    lo, hi = sharp["interval"]
    assert np.log(hi / 5e7) == pytest.approx(step) and np.log(5e7 / lo) == pytest.approx(step)
    wide = profiled({"actuator.stiffness": {"value": 5e7, "curvature": 1.0, "step": step}}, scale=1.0,
                    prior_log_std={"actuator.stiffness": 0.3})["actuator.stiffness"]
    assert wide["se_log"] == pytest.approx(1.0 / np.sqrt(1.0 + 1.0 / 0.09))


def test_a_refused_search_widens_the_interval_to_its_result():
    """The search put the stiffness at 0.74x but the validation runs kept the start: the interval is
    centred on the start and reaches 0.74x, however sharp the curvature; an accepted search is not widened."""
    from worm_pipe.sysid.uncertainty import profiled

    step = float(np.log(1.1) / 2)
    rec = {"value": 5e7, "curvature": 1e9, "step": step, "searched_value": 3.7e7}
    prior = {"actuator.stiffness": 0.3}
    refused = profiled({"actuator.stiffness": {**rec, "kept": "start"}}, 1.0, prior)["actuator.stiffness"]
    lo, hi = refused["interval"]
    assert refused["value"] == 5e7 and lo == pytest.approx(3.7e7) and hi == pytest.approx(5e7 * 5e7 / 3.7e7)
    kept = profiled({"actuator.stiffness": {**rec, "kept": "searched"}}, 1.0, prior)["actuator.stiffness"]
    assert np.log(kept["interval"][1] / 5e7) == pytest.approx(step)


def test_an_interval_the_runs_do_not_close_ends_at_the_fit_bounds():
    """A log parameter the runs do not see (only its prior holds it) with a large held-out variance: its
    t-interval in theta runs past the fit's bounds and exp() of it overflowed to inf (found on the 6 x 6000
    matrix, where report.json refused it); it ends at the bounds. A parameter the runs pin keeps its interval."""
    import dataclasses

    from worm_pipe.sysid.effects import base_specs
    from worm_pipe.sysid.fit import Model
    from worm_pipe.sysid.synth import DT, nominal_machine
    from worm_pipe.sysid.uncertainty import intervals

    cfg = nominal_machine().without_terms()
    model = Model(cfg, base_specs(cfg, ("m1", "m2")), DT)
    names = [s.name for s in model.specs]
    weak, pinned = names.index("bristles.static_fwd"), names.index("actuator.gain")
    n = 4000
    jac = np.random.default_rng(3).normal(size=(n, len(names)))
    jac[:, weak] *= 1e-2  # the runs barely see it: its prior (sd 2 in theta) holds it
    jac[:, pinned] *= 1e3
    resid = np.random.default_rng(4).normal(size=n)
    res = FitResult(model, model.theta_of({}), 0.0, float(np.sum(resid**2)) * 1e-16, n, 0, 1, jac=jac,
                    sigma=1e-8, resid=resid, run_rows=(n,))
    res = dataclasses.replace(res, held_out_s2=1e6)  # validation error 1000x the noise: sd 1000x the prior's
    _, interval = intervals(res)
    assert all(np.isfinite(v).all() for v in interval.values()), interval
    spec = model.specs[weak]
    assert interval[spec.name] == pytest.approx([spec.ref * np.exp(spec.lo), spec.ref * np.exp(spec.hi)])
    lo, hi = interval["actuator.gain"]
    assert lo < res.values["actuator.gain"] < hi and hi / lo < 1.2


def test_a_kinetic_level_interval_stays_inside_what_the_fit_admits():
    """A kinetic level (a ratio of its static level) the runs barely see: its delta-method interval went
    negative (2 runs x 300 samples: [-127, 127] N); it ends at its ratio's bounds times its static level's
    interval, and it still holds the fitted value."""
    import dataclasses

    from worm_pipe.sysid.effects import base_specs
    from worm_pipe.sysid.fit import Model
    from worm_pipe.sysid.synth import DT, nominal_machine
    from worm_pipe.sysid.uncertainty import intervals

    cfg = nominal_machine().without_terms()
    model = Model(cfg, base_specs(cfg, ("m1", "m2")), DT)
    names = [s.name for s in model.specs]
    weak = names.index("bristles.kinetic_bwd")
    n = 4000
    jac = np.random.default_rng(3).normal(size=(n, len(names)))
    jac[:, weak] *= 1e-3
    resid = np.random.default_rng(4).normal(size=n)
    res = FitResult(model, model.theta_of({}), 0.0, float(np.sum(resid**2)) * 1e-16, n, 0, 1, jac=jac,
                    sigma=1e-8, resid=resid, run_rows=(n,))
    res = dataclasses.replace(res, held_out_s2=1e4)
    _, interval = intervals(res)
    spec = model.specs[weak]
    lo, hi = interval[spec.name]
    s_lo, s_hi = interval[spec.of]
    assert lo >= spec.lo * s_lo > 0 and hi <= spec.hi * s_hi
    assert lo <= res.values[spec.name] <= hi
    assert list(interval) == names  # in the model's order
