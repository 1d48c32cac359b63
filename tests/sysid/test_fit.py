"""The fit engine's batching: one vmapped residual for all runs, padded runs unchanged, no recompiles."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from worm_pipe.sysid.effects import base_specs
from worm_pipe.sysid.fit import MIN_HORIZONS, Model, Objective, RunData, predictions, staged_start, stages, truncate
from worm_pipe.sysid.synth import DT, nominal_machine


def _runs(lengths=(900, 700)) -> list[RunData]:
    """Runs of different lengths: a 300 Hz sine drive, positions of some other machine plus a few holes."""
    rng = np.random.default_rng(0)
    out = []
    for i, n in enumerate(lengths):
        t = np.arange(n) * DT
        volt = 75.0 - 75.0 * np.cos(2 * np.pi * (300.0 + 50 * i) * t)
        meas = np.stack([1e-6 * t / t[-1], -1e-6 * t / t[-1]], axis=1) + rng.normal(0, 1e-8, (n, 2))
        mask = (rng.random((n, 2)) > 0.01).astype(float)
        out.append(RunData(f"r{i}", volt, meas * mask, mask, DT, slew=2.5e5))
    return out


@pytest.fixture(scope="module")
def model() -> Model:
    cfg = nominal_machine().without_terms()
    return Model(cfg, base_specs(cfg, ("m1", "m2")), DT)


def test_batched_residual_equals_each_run_alone(model):
    """Padding the shorter run (masked) changes nothing: the rows of each run equal its own evaluation."""
    runs = _runs()
    th = model.theta_of({}) + 0.05
    r_all, j_all = Objective(model, runs, 1e-8)._eval(th)
    start = 0
    for rd in runs:
        r1, j1 = Objective(model, [rd], 1e-8)._eval(th)
        rows = rd.meas.size
        np.testing.assert_allclose(r_all[start : start + rows], r1[:rows], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(j_all[start : start + rows], j1[:rows], rtol=1e-7, atol=1e-7)
        start += rows
    assert r_all.size == sum(rd.meas.size for rd in runs) + model.prior_idx.size


def test_the_correction_columns_come_without_the_rollout(model):
    """A model with an output correction gets its Jacobian in two parts (`fit._split_jacobian`): the
    rollout's tangents for the physical parameters, the correction's linear columns on their own. The
    same numbers as `jacfwd` over the whole theta, to rounding (the rollout's vectorisation differs)."""
    import jax
    import jax.numpy as jnp

    from worm_pipe.sysid.fit import Batch

    rng = np.random.default_rng(1)
    runs = [dataclasses.replace(rd, lib=rng.normal(size=(rd.volt.size, 3))) for rd in _runs()]
    active = np.array([[True, False], [True, True], [False, True]])
    cm = Model(model.cfg, model.specs, DT, corr_active=active)
    th = np.concatenate([model.theta_of({}) + 0.05, [2.0, -1.0, 0.5, 3.0]])
    b = Batch.of(runs, cm.n_sub)
    args = (jnp.asarray(th), cm.held, b.volt, b.drive, b.meas, b.mask, jnp.asarray(1e-8), b.lib, b.n_active)
    whole = jax.jit(jax.jacfwd(jax.vmap(cm._res, in_axes=(None, None, 0, 0, 0, 0, None, 0, None)), has_aux=True))
    j_whole, r_whole = whole(*args)
    j_split, r_split = cm._resjac(*args)
    np.testing.assert_allclose(r_split, r_whole, rtol=1e-12, atol=1e-12 * float(np.abs(r_whole).max()))
    assert j_split.shape == j_whole.shape == (2, 2 * 900, th.size)
    assert np.abs(j_whole[..., cm.n_phys:]).max() > 0  # the correction's columns are there and compared
    np.testing.assert_allclose(j_split, j_whole, rtol=1e-9, atol=1e-9 * float(np.abs(j_whole).max()))


def test_parameters_are_traced_not_compiled_in(model):
    """A new parameter set (another start, another candidate's step) reuses the compiled residual;
    only a new batch shape compiles (a short horizon: once)."""
    runs = _runs()
    model._resjac.clear_cache()
    obj = Objective(model, runs, 1e-8)
    for k in range(3):
        obj._eval(model.theta_of({}) + 0.01 * k)
    assert model._resjac._cache_size() == 1
    Objective(model, runs, 2e-8)._eval(model.theta_of({}) - 0.02)  # another noise level: traced too
    assert model._resjac._cache_size() == 1
    short = [truncate(rd, 300) for rd in runs]
    for k in range(2):
        Objective(model, short, 1e-8)._eval(model.theta_of({}) + 0.01 * k)
    assert model._resjac._cache_size() == 1  # a short horizon: the same shape, the rollout stops early


def test_held_values_are_traced_and_honoured(model):
    """A model that differs only in the stack's held stiffness and damping (the stack search builds
    dozens) shares the compiled residual and simulator, and still simulates its own values: its
    residual equals that of the same model compiled on its own."""
    from worm_pipe.sysid import fit as fit_mod

    runs = _runs()
    th = model.theta_of({})
    stiffer = Model(model.cfg.with_values({"actuator.stiffness": 6e7, "actuator.damping": 20.0}), model.specs, DT)
    assert stiffer._resjac is model._resjac and stiffer._sim is model._sim
    r_shared = Objective(stiffer, runs, 1e-8).fun(th)
    assert not np.allclose(r_shared, Objective(model, runs, 1e-8).fun(th))  # the held values are used
    saved = dict(fit_mod._COMPILED)
    fit_mod._COMPILED.clear()
    try:
        alone = Model(stiffer.cfg, stiffer.specs, DT)
        assert alone._resjac is not model._resjac
        np.testing.assert_allclose(r_shared, Objective(alone, runs, 1e-8).fun(th), rtol=1e-12, atol=1e-12)
    finally:
        fit_mod._COMPILED.clear()
        fit_mod._COMPILED.update(saved)


def test_short_horizon_equals_the_cut_run(model):
    """The horizon's samples are integrated as in a run cut there; nothing past it counts."""
    rd = _runs()[0]
    th = model.theta_of({}) + 0.03
    r_short, j_short = Objective(model, [truncate(rd, 300)], 1e-8)._eval(th)
    cut = dataclasses.replace(rd, volt=rd.volt[:300], meas=rd.meas[:300], mask=rd.mask[:300])
    r_cut, j_cut = Objective(model, [cut], 1e-8)._eval(th)
    np.testing.assert_allclose(r_short, r_cut, rtol=1e-9, atol=1e-9)  # the masked rows past it are left out
    np.testing.assert_allclose(j_short, j_cut, rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("n,expected", [(2000, [300, 600]), (3000, [300, 900]), (6000, [300, 600, 1800])])
def test_the_staged_fit_starts_short_however_long_the_runs(n, expected):
    """The first stage is 5 % of a run, at least the first of MIN_HORIZONS (300 samples, 3 ms); a stage that
    repeats the one before it is dropped. On 2000 samples that is 300 / 600, which is NOT the 10 % / 30 %
    schedule before session 16 (200 / 600: the second path, `staged_start`); on 6000 samples 300 / 600 / 1800."""
    assert MIN_HORIZONS == (300, 200)
    assert [sh[0].horizon for sh in stages(_runs((n, n)))] == expected
    old_schedule = [int(f * n) for f in (0.1, 0.3)]
    assert (expected == old_schedule) == (n == 3000)  # of these lengths, only 3000 keeps the old schedule
    mixed = stages(_runs((n, 4000)))  # each run's horizon follows its own length
    assert [[rd.horizon for rd in sh] for sh in mixed] == [
        [max(n // 20, 300), 300], [max(n // 10, 300), 400], [3 * n // 10, 1200]]


@pytest.mark.parametrize("n,paths,good", [
    (2000, [[300, 600], [200, 600]], 0), (2000, [[300, 600], [200, 600]], 1), (6000, [[300, 600, 1800]], 0)])
def test_the_staged_start_keeps_the_path_end_with_the_lower_full_cost(model, monkeypatch, n, paths, good):
    """Each distinct continuation path of MIN_HORIZONS is walked (on 6000 samples both floors give one
    path, walked once); the end point with the lower full-horizon cost is returned, whichever path it is."""
    import types

    from worm_pipe.sysid import fit as fit_mod

    th = model.theta_of({})
    runs = _runs((n, n))
    runs = [dataclasses.replace(rd, meas=x * rd.mask) for rd, x in zip(runs, predictions(model, th, runs), strict=True)]
    walked = []

    def fake_solve(obj, th0, model, max_nfev):  # each path ends at the truth or 5 % off it in every parameter
        horizons = [rd.horizon for rd in obj.runs]
        if not walked or horizons[0] <= walked[-1][-1]:
            walked.append([])
        walked[-1].append(horizons[0])
        return types.SimpleNamespace(x=th if len(walked) - 1 == good else th + 0.05, nfev=1)

    monkeypatch.setattr(fit_mod, "_solve", fake_solve)
    end, nfev = staged_start(Objective(model, runs, 1e-8), th + 0.1, 40)
    assert walked == paths
    np.testing.assert_allclose(end, th)
    assert nfev == sum(map(len, paths)) + len(paths)


@pytest.mark.parametrize("first_rms,tried", [(1.19, 2), (1.0, 1)])
def test_a_start_stops_the_search_only_at_the_noise(model, monkeypatch, first_rms, tried):
    """The next start is skipped only when a fit leaves what noise alone would (chi-square: within 3 sd
    of n_data); a first start at 1.19x the noise RMS (the viscous candidate's wrong basin) is not enough."""
    import types

    from worm_pipe.sysid import fit as fit_mod

    runs = _runs()
    n_data = sum(rd.n_valid for rd in runs)
    costs = iter([0.5 * n_data * first_rms**2, 0.5 * n_data * 1.0])
    calls = []

    def fake_solve(obj, th0, model, max_nfev):
        calls.append(th0)
        return types.SimpleNamespace(x=th0, cost=next(costs), nfev=1)

    monkeypatch.setattr(fit_mod, "_solve", fake_solve)
    th = model.theta_of({})
    res = fit_mod.fit(model, runs, 1e-8, [th, th + 0.01])
    assert len(calls) == tried and res.cost == pytest.approx(0.5 * n_data)


def test_starts_side_by_side_give_the_one_at_a_time_result(model):
    """``fit(..., workers=2)`` runs the starts in threads and judges them in order: the same winner,
    cost, evaluations and starts as one at a time (data of another machine, so no start reaches the noise)."""
    from worm_pipe.sysid import fit as fit_mod

    runs = _runs()
    th = model.theta_of({})
    starts = [fit_mod.Start(th, staged=True), th + 0.2, th - 0.2]
    one = fit_mod.fit(model, runs, 1e-8, starts, max_nfev=6)
    two = fit_mod.fit(model, runs, 1e-8, starts, max_nfev=6, workers=2)
    assert one.starts == two.starts == 3
    assert (one.cost, one.nfev) == (two.cost, two.nfev)
    np.testing.assert_array_equal(one.theta, two.theta)
    np.testing.assert_array_equal(one.jac, two.jac)


def test_a_start_side_by_side_that_is_not_needed_is_stopped(model, monkeypatch):
    """Where the first start reaches the noise, the one already running beside it is stopped at its next
    evaluation and counts nothing: the result is the first start's, as one at a time."""
    import threading
    import types

    from worm_pipe.sysid import fit as fit_mod

    runs = _runs()
    n_data = sum(rd.n_valid for rd in runs)
    th = model.theta_of({})
    running, stopped = threading.Event(), threading.Event()

    def fake_solve(obj, th0, model, max_nfev):
        if th0[0] == th[0]:  # the first start: at the noise, once the second runs beside it
            assert running.wait(30), "the second start never ran beside the first"
            return types.SimpleNamespace(x=th0, cost=0.5 * n_data, nfev=3)
        running.set()
        assert obj.stop.wait(30), "the second start was never told to stop"
        try:
            obj.fun(th0 + 1.0)
        except fit_mod._Stopped:
            stopped.set()
            raise
        return types.SimpleNamespace(x=th0, cost=0.0, nfev=100)  # never reached: it would win

    monkeypatch.setattr(fit_mod, "_solve", fake_solve)
    res = fit_mod.fit(model, runs, 1e-8, [th, th + 0.01], workers=2)
    assert stopped.is_set()
    assert (res.starts, res.nfev, res.cost) == (1, 3, 0.5 * n_data)
    np.testing.assert_array_equal(res.theta, np.clip(th, model.lo + 1e-12, model.hi - 1e-12))


def test_a_fit_in_a_worker_stops_when_its_map_unwinds(model):
    """Ctrl-C (here: an error in another item) while fits run side by side: the fit still running
    stops at its next model evaluation instead of running to its end (the pool's exit waits for it;
    a Ctrl-C among identify's candidates took 8.5-13 s to exit on a 6 x 6000 twin)."""
    from worm_pipe.sysid.fit import _Stopped
    from worm_pipe.sysid.threads import parallel_map, unwinding

    runs, th = _runs(), model.theta_of({})
    Objective(model, runs, 1e-8)._eval(th)  # compiled before the race
    stopped: list[int] = []

    def item(which: int):
        if which == 0:
            time.sleep(0.05)
            raise ValueError("a bad item")
        obj = Objective(model, runs, 1e-8)
        for k in range(400):
            try:
                obj._eval(th + 1e-4 * k)
            except _Stopped:
                stopped.append(k)
                raise
        return "ran to its end"

    with pytest.raises(ValueError, match="a bad item"):
        parallel_map(item, [0, 1], 2)
    assert stopped and stopped[0] < 400
    assert not unwinding()  # cleared once the map is down: the next identify runs
    assert parallel_map(lambda x: x + 1, [1, 2], 2) == [2, 3]
