"""Fidelity of the JAX model: against an independent SciPy reference, time step, symmetries, balances.

The reference (`worm_pipe.sysid.oracle`) integrates the same equations as a hybrid system with events
(true sticking, DOP853 at rtol 1e-10) and shares only the input (command samples and slew limiter)
with the JAX model. Tolerances are relative to the stroke g * (v_max - v_min) = 16.2 um of the
`round` preset or to the travelled path (mean block position at the end); every assertion message
carries the measured numbers. Runs are 20 cycles of the sine 0-150 V unless a test says otherwise.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import worm_env  # noqa: F401
from worm_env.config import MachineConfig, from_dict, load_machine, to_dict
from worm_env.simulate import DEFAULT_MAX_DT, Run, simulate_waveform
from worm_env.waveforms import shape_table
from worm_pipe.sysid.oracle import simulate_event_driven, simulate_lsoda_regularised

CYCLES = 20
SAMPLES_PER_CYCLE = 200
FREQS = (100.0, 400.0, 1000.0)


def _swap_levels(d: dict) -> None:
    b = d["bristles"]
    b.pop("type", None)
    b["static_fwd"], b["static_bwd"] = b["static_bwd"], b["static_fwd"]
    b["kinetic_fwd"], b["kinetic_bwd"] = b["kinetic_bwd"], b["kinetic_fwd"]


def _symmetric(d: dict) -> None:
    b = d["bristles"]
    b.pop("type", None)
    b["static_bwd"], b["kinetic_bwd"] = b["static_fwd"], b["kinetic_fwd"]


def _unequal(d: dict) -> None:
    d["m1"], d["m2"] = 0.004, 0.006


def _unequal_mirrored(d: dict) -> None:
    _unequal(d)
    d["m1"], d["m2"] = d["m2"], d["m1"]  # the mirror image's front block is the original rear one
    _swap_levels(d)


_EDITS = {
    "seed": None,
    "mirrored": _swap_levels,
    "symmetric": _symmetric,
    "unequal": _unequal,
    "unequal_mirrored": _unequal_mirrored,
}


@functools.cache
def machine(name: str) -> MachineConfig:
    cfg = load_machine("seed")
    edit = _EDITS[name]
    if edit is None:
        return cfg
    d = to_dict(cfg)
    edit(d)
    return from_dict(d)


STROKE = machine("seed").flat["actuator.gain"] * (
    machine("seed").flat["actuator.v_max"] - machine("seed").flat["actuator.v_min"]
)


@functools.cache
def jax_run(
    name: str = "seed",
    freq: float = 400.0,
    cycles: int = CYCLES,
    shape: str = "sine",
    max_dt: float = DEFAULT_MAX_DT,
    integrator: str = "stick",
    eps: tuple[float, float] = (1e-5, 1e-5),
    f32: bool = False,
) -> Run:
    cfg = machine(name)
    table = shape_table(shape, cfg.flat["actuator.v_min"], cfg.flat["actuator.v_max"])
    return simulate_waveform(
        cfg, table, freq, cycles, samples_per_cycle=SAMPLES_PER_CYCLE, max_dt=max_dt,
        integrator=integrator, eps=eps, dtype=jnp.float32 if f32 else jnp.float64,
    )


def path(run) -> float:
    """Travelled path: mean block position at the end of the run."""
    return float(np.mean(run.x[-1]))


# --- the JAX stick integrator against the event-driven reference ----------------------------------

# Max trace difference allowed, in strokes (measured with max_dt = 1e-6: 0.19 %, 0.60 %, 2.0 %; the
# JAX error is first order in dt and the 22 kHz internal mode is excited harder at 1 kHz).
TRACE_TOL = {100.0: 0.005, 400.0: 0.02, 1000.0: 0.06}


@pytest.mark.slow
@pytest.mark.parametrize("freq", FREQS)
def test_stick_matches_event_driven_reference(freq):
    run = jax_run(freq=freq)
    ref = simulate_event_driven(machine("seed").flat, run.command, 1.0 / (freq * SAMPLES_PER_CYCLE))
    p_jax, p_ref = path(run), path(ref)
    rel = abs(p_jax - p_ref) / abs(p_ref)
    trace = np.abs(run.x - ref.x).max(axis=0) / STROKE
    back = np.abs(run.back[-1] - ref.back[-1])
    msg = (
        f"{freq:g} Hz: path jax {p_jax * 1e6:.4f} um, reference {p_ref * 1e6:.4f} um (rel diff {rel:.2e}); "
        f"max |dx1|, |dx2| = {trace[0]:.2e}, {trace[1]:.2e} strokes; backward travel jax "
        f"{run.back[-1] * 1e6} um, reference {ref.back[-1] * 1e6} um; reference {ref.n_events} events"
    )
    assert p_ref > 10 * STROKE, msg  # the machine really travels (20 cycles of ~1 stroke each)
    assert rel < 0.01, msg
    assert trace.max() < TRACE_TOL[freq], msg
    assert np.all(back <= 0.02 * np.abs(ref.back[-1]) + 0.01 * STROKE), msg


def test_reference_is_symmetric_and_matches_jax():
    """The reference itself keeps the mirror symmetry exactly (both blocks can break away at once)."""
    freq = 1000.0
    run = jax_run("symmetric", freq=freq, cycles=5)
    ref = simulate_event_driven(machine("symmetric").flat, run.command, 1.0 / (freq * SAMPLES_PER_CYCLE))
    asym = np.abs(ref.x.sum(axis=1)).max() / STROKE
    diff = np.abs(run.x - ref.x).max() / STROKE
    msg = f"reference max |x1 + x2| = {asym:.2e} strokes, max |x_jax - x_ref| = {diff:.2e} strokes"
    assert asym < 1e-9, msg
    assert diff < 0.01, msg
    assert np.abs(ref.x[-1]).min() > 0.01 * STROKE, msg  # the blocks did move, apart


def test_reference_rejects_unknown_terms():
    flat = dict(machine("seed").flat)
    flat["terms.magnetism.strength"] = 5.0
    with pytest.raises(ValueError, match="does not model"):
        simulate_event_driven(flat, np.zeros(3), 1e-5)
    flat = dict(machine("seed").flat)
    flat["terms.incline.angle_deg"] = 5.0
    with pytest.raises(ValueError, match="optional terms"):
        simulate_lsoda_regularised(flat, np.zeros(3), 1e-5)


TERM_CASES = {  # every effect of the vocabulary, at the lab twin's values
    "viscous_friction": {"bristles.viscous": 2.0},
    "incline": {"terms.incline.angle_deg": 20.0},
    "tether_drag": {"terms.tether_drag.force": 0.02, "terms.tether_drag.per_metre": 40.0},
    "piezo_hysteresis": {"terms.piezo_hysteresis.alpha": 0.15, "terms.piezo_hysteresis.beta": 0.01,
                         "terms.piezo_hysteresis.gamma": 0.004},
    "bristle_compliance": {"terms.bristle_compliance.stiffness": 3e4, "terms.bristle_compliance.damping": 2.0},
}


@pytest.mark.parametrize("term", list(TERM_CASES))
def test_every_term_matches_jax(term):
    """Each optional term, simulated by two independent codes (event-driven SciPy with the hysteresis
    solved exactly on the voltage knots, and the JAX time stepper), gives the same trajectories: the
    500 Hz sine, 2000 samples, unequal masses. (Measured at the introduction of the damped bristle:
    1-60 nm; a sliding tip re-held early in the JAX model before, 0.85 um.)"""
    from worm_env.simulate import simulate_samples
    from worm_pipe.sysid.synth import DRIVES, drive

    cfg = machine("seed").with_values({"m1": 0.006, "m2": 0.004, **TERM_CASES[term]})
    assert term in cfg.terms
    cmd = drive(DRIVES[1], 2000, 0.0, 150.0)
    ref = simulate_event_driven(cfg.flat, cmd, 1e-5, max_dt=5e-7)
    run = simulate_samples(cfg, cmd, 1e-5, max_dt=5e-7)
    diff = np.abs(np.asarray(run.x) - ref.x).max()
    base = simulate_event_driven(machine("seed").with_values({"m1": 0.006, "m2": 0.004}).flat, cmd, 1e-5,
                                 max_dt=5e-7)
    effect = np.abs(base.x - ref.x).max()
    msg = f"{term}: max |x_jax - x_oracle| = {diff * 1e9:.1f} nm, effect of the term {effect * 1e9:.0f} nm"
    assert diff < 1e-7 and diff < 0.05 * effect, msg


# Max RMS (nm) of x_jax - x_oracle at the fit's step (1 us) on synth's sines, unequal masses. Measured
# (session 34): 0.18, 2.86, 1.84 nm; the step before, which took the damper's velocity half a step late
# and the voltage half a step early: 2.23, 11.58, 6.69 nm (first order in the step).
SINE_TOL_NM = {"sine_100Hz": 0.5, "sine_500Hz_20-130V": 4.0, "sine_350Hz": 3.0}


@pytest.mark.parametrize("label", list(SINE_TOL_NM))
def test_the_step_takes_the_stack_force_at_its_start(label):
    """The positions advance as in leapfrog (the velocity is the step's midpoint one), so the force of a
    step belongs at its start: the voltage and the hysteresis there (the mean of the sub-step's ends) and
    the damper's relative velocity extrapolated from the last two. On sines where both blocks slide most
    of the time, that removes the first-order error the 1 us fit step left against the oracle."""
    from worm_env.simulate import simulate_samples
    from worm_pipe.sysid.synth import DRIVES, drive

    cfg = machine("seed").with_values({"m1": 0.006, "m2": 0.004})
    cmd = drive(next(d for d in DRIVES if d[0] == label), 2000, 0.0, 150.0)
    ref = simulate_event_driven(cfg.flat, cmd, 1e-5, max_dt=1e-6).x
    rms = {h: 1e9 * np.sqrt(np.mean((np.asarray(simulate_samples(cfg, cmd, 1e-5, max_dt=h).x) - ref) ** 2))
           for h in (1e-6, 5e-7)}
    msg = f"{label}: RMS x_jax - x_oracle {rms[1e-6]:.2f} nm at 1 us, {rms[5e-7]:.2f} nm at 0.5 us"
    assert rms[1e-6] < SINE_TOL_NM[label], msg
    assert rms[5e-7] < rms[1e-6], msg


def test_prandtl_ishlinskii_loop_width_is_exact():
    """On 0 -> 150 -> 0 V, a play of radius r has V - p = r at 75 V going up and max(r - 75, -r) coming
    down (it needs a 2r reversal to flip), so the stroke's loop width there is g sum(w min(2r, 75))."""
    from worm_pipe.sysid.oracle import _machine, stroke_knots
    from worm_pipe.sysid.synth import PI_PLAYS

    mc = _machine(machine("seed").flat)
    v = np.concatenate([np.linspace(0, 150, 1501), np.linspace(150, 0, 1501)[1:]])
    u = stroke_knots(mc, v, PI_PLAYS)
    up, down = u[750], u[1500 + 750]
    assert v[750] == v[2250] == 75.0
    assert down - up == pytest.approx(mc.g * sum(w * min(2 * r, 75.0) for r, w in PI_PLAYS), rel=1e-12)


# --- time step ------------------------------------------------------------------------------------


@pytest.mark.parametrize("freq", FREQS)
def test_halving_dt_changes_path_little(freq):
    """At the default step (5e-7 s; 1e-6 moved the 1 kHz path by 2.0 % of the stroke) halving it is harmless."""
    a, b = jax_run(freq=freq), jax_run(freq=freq, max_dt=DEFAULT_MAX_DT / 2)
    change = abs(path(a) - path(b)) / STROKE
    trace = np.abs(a.x - b.x).max() / STROKE
    msg = (
        f"{freq:g} Hz: path {path(a) * 1e6:.4f} um (max_dt {DEFAULT_MAX_DT:g}) vs {path(b) * 1e6:.4f} um "
        f"({DEFAULT_MAX_DT / 2:g}): {change:.2e} strokes; max trace change {trace:.2e} strokes"
    )
    assert change < 0.01, msg


def test_halving_dt_converges_at_1khz():
    """At 1 kHz the step needed for the 1 %-of-stroke criterion is 5e-7, hence the default."""
    a, b, c = (jax_run(freq=1000.0, max_dt=h) for h in (1e-6, 5e-7, 2.5e-7))
    d1, d2 = abs(path(a) - path(b)) / STROKE, abs(path(b) - path(c)) / STROKE
    msg = f"path change 1e-6 -> 5e-7: {d1:.2e} strokes, 5e-7 -> 2.5e-7: {d2:.2e} strokes"
    assert d2 < 0.01, msg
    assert d2 < 0.5 * d1, msg  # converging at least first order
    assert abs(path(a) - path(b)) / abs(path(b)) < 0.005, msg + f" (path {path(b) * 1e6:.3f} um)"


# --- regularised friction -------------------------------------------------------------------------


def test_regularised_converges_to_stick():
    stick = jax_run(freq=400.0)
    epss = (1e-3, 1e-4, 1e-5, 1e-6)
    diffs = [
        abs(path(jax_run(freq=400.0, integrator="regularised", eps=(e, e))) - path(stick)) / STROKE
        for e in epss
    ]
    msg = "path(regularised) - path(stick) in strokes: " + ", ".join(
        f"eps {e:g}: {d:.2e}" for e, d in zip(epss, diffs, strict=True)
    )
    assert all(d1 > d2 for d1, d2 in zip(diffs, diffs[1:], strict=False)), msg
    # within the project's accuracy criterion (1 % of the stroke). Measured at 400 Hz: 5.2e-3 at the
    # default step, 1.2e-3 at 1e-6 s, 5.5e-4 at 2.5e-7 s: below ~1e-5 m/s the finite step, not eps, sets it
    assert diffs[-1] < 0.01, msg


@pytest.mark.slow
def test_jax_regularised_matches_lsoda():
    """Same regularised ODE, two integrators: fixed-step JAX vs SciPy LSODA (rtol 1e-8)."""
    freq = 400.0
    run = jax_run(freq=freq, integrator="regularised", eps=(1e-5, 1e-5))
    ref = simulate_lsoda_regularised(
        machine("seed").flat, run.command, 1.0 / (freq * SAMPLES_PER_CYCLE), eps=(1e-5, 1e-5),
        rtol=1e-8, atol=1e-14,
    )
    trace = np.abs(run.x - ref.x).max() / STROKE
    rel = abs(path(run) - path(ref)) / abs(path(ref))
    msg = f"max trace diff {trace:.2e} strokes, path rel diff {rel:.2e}"
    assert trace < 0.005, msg
    assert rel < 0.001, msg


# --- symmetries -----------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", ["sine", "sawtooth"])
@pytest.mark.parametrize("freq", [400.0, 1000.0])
def test_symmetric_friction_no_net_motion(shape, freq):
    """Equal masses and fwd = bwd friction: the reflection x -> -x with front/rear relabelled maps
    the machine onto itself (elongation x1 - x2 is unchanged), so x1(t) = -x2(t) for ANY waveform,
    not only a symmetric one: the mean position stays 0. The sawtooth checks that stronger claim."""
    run = jax_run("symmetric", freq=freq, shape=shape)
    drift = np.abs(run.x.mean(axis=1)).max() / STROKE
    moved = np.abs(run.x[:, 0]).max() / STROKE
    msg = f"max |mean position| = {drift:.2e} strokes while the front block moved up to {moved:.3f}"
    assert moved > 0.05, msg
    assert drift < 1e-9, msg


@pytest.mark.parametrize(
    ("name", "mirror"), [("seed", "mirrored"), ("unequal", "unequal_mirrored")]
)
@pytest.mark.parametrize("shape", ["sine", "sawtooth"])
def test_mirrored_friction_mirrors_motion(name, mirror, shape):
    """Reflect x -> -x and relabel: the new front block is the old rear one, so x1' = -x2 and
    x2' = -x1, the elongation x1' - x2' = x1 - x2 is unchanged, so the SAME waveform drives the mirror
    image; forward and backward friction swap, and so do the masses (with equal masses nothing to do).
    The mean position, hence the advance, is exactly negated."""
    freq = 1000.0
    a, m = jax_run(name, freq=freq, shape=shape), jax_run(mirror, freq=freq, shape=shape)
    rel = abs(path(a) + path(m)) / abs(path(a))
    trace = max(np.abs(m.x[:, 0] + a.x[:, 1]).max(), np.abs(m.x[:, 1] + a.x[:, 0]).max()) / STROKE
    adv, adv_m = a.metrics["advance_per_cycle_m"], m.metrics["advance_per_cycle_m"]
    msg = (
        f"path {path(a) * 1e6:.6f} um, mirrored {path(m) * 1e6:.6f} um (rel {rel:.1e}); advance/cycle "
        f"{adv * 1e6:.6f} vs {adv_m * 1e6:.6f} um; max |x1' + x2|, |x2' + x1| = {trace:.1e} strokes"
    )
    assert path(a) > 5 * STROKE, msg
    assert rel < 1e-9, msg
    assert abs(adv + adv_m) < 1e-9 * abs(adv), msg
    assert trace < 1e-9, msg


def test_mirror_without_swapping_unequal_masses_is_not_exact():
    """Control for the test above: with unequal masses, swapping only the friction is not a mirror."""
    a = jax_run("unequal", freq=1000.0)
    d = to_dict(machine("unequal"))
    _swap_levels(d)
    cfg = from_dict(d)
    table = shape_table("sine", 0.0, 150.0)
    m = simulate_waveform(cfg, table, 1000.0, CYCLES, samples_per_cycle=SAMPLES_PER_CYCLE)
    rel = abs(path(a) + path(m)) / abs(path(a))
    assert 1e-6 < rel < 0.05, f"rel asymmetry {rel:.2e} (path {path(a) * 1e6:.4f}, {path(m) * 1e6:.4f} um)"


# --- balances -------------------------------------------------------------------------------------


@pytest.mark.parametrize("freq", [400.0, 1000.0])
def test_momentum_balance(freq):
    """Internal forces cancel: m1 dv1 + m2 dv2 = -sum(Ft) dt_sample (Ft > 0 points backward)."""
    run = jax_run(freq=freq)
    flat = machine("seed").flat
    m = np.array([flat["m1"], flat["m2"]])
    dt = 1.0 / (freq * SAMPLES_PER_CYCLE)
    dp = float((m * (run.v[-1] - run.v[0])).sum())
    impulse = float(run.friction[1:].sum()) * dt
    scale = float(np.abs(run.friction[1:]).sum()) * dt
    err = abs(dp + impulse) / scale
    msg = f"dp = {dp:.6e}, -friction impulse = {-impulse:.6e} N s, |sum| / impulse scale {scale:.3e} = {err:.2e}"
    assert scale > 1e-4, msg
    assert err < 1e-12, msg


# --- float32 --------------------------------------------------------------------------------------


def test_float32_matches_float64():
    a, b = jax_run(freq=1000.0), jax_run(freq=1000.0, f32=True)
    rel = abs(path(a) - path(b)) / abs(path(a))
    trace = np.abs(a.x - b.x).max() / STROKE
    msg = f"path f64 {path(a) * 1e6:.4f} um, f32 {path(b) * 1e6:.4f} um (rel {rel:.2e}); trace {trace:.2e} strokes"
    assert rel < 0.005, msg


@pytest.mark.slow
def test_float32_long_run_resolves_um_advance():
    """200 cycles at 1 kHz: positions of mm, per-cycle advance of um, still right in float32."""
    cyc = 200
    a, b = jax_run(freq=1000.0, cycles=cyc), jax_run(freq=1000.0, cycles=cyc, f32=True)
    adv, adv32 = a.metrics["advance_per_cycle_m"], b.metrics["advance_per_cycle_m"]
    rel = abs(adv32 - adv) / abs(adv)
    msg = (
        f"end position f64 {path(a) * 1e3:.5f} mm, f32 {path(b) * 1e3:.5f} mm; advance/cycle f64 "
        f"{adv * 1e6:.5f} um, f32 {adv32 * 1e6:.5f} um (rel {rel:.2e})"
    )
    assert path(a) > 2e-3, msg
    assert 1e-6 < adv < 1e-4, msg
    assert rel < 0.005, msg


def test_a_tip_held_where_the_stop_was_found_short_stays_held():
    """The stop's root is found to the solver's velocity tolerance, not to v_tol: a root just short of
    -v_tol must still leave the re-held tip inside its static levels, or `settle_modes` breaks it away at
    the same instant and time stands still (seen: 200 000 mode changes at one t on a designed drive)."""
    from worm_pipe.sysid import oracle
    from worm_pipe.sysid.synth import DT, MAX_DT, true_machine

    flat = true_machine("bristle_compliance").flat
    mc = oracle._machine(flat)
    inp = oracle._input(flat, mc, np.zeros(5), DT, MAX_DT, None)
    sim = oracle._CompliantSim(mc, inp, DT, method="DOP853", rtol=1e-10, atol_x=1e-15, atol_v=1e-10,
                               v_tol=1e-12, max_events=10)
    for s, v_short in ((1, 1.4e-13), (-1, -3e-13), (1, -0.5e-12)):
        y = np.zeros(8)
        y[2] = v_short  # block 0 was sliding in direction s; the stop's root left v this side of -s v_tol
        sim.hold(0, y, s)
        md = [0, 0]
        assert sim.settle_modes(y, md) == 0 and md == [0, 0], (s, v_short)
        assert -mc.fs_b[0] <= sim.bristle(0, y) <= mc.fs_f[0]
        assert abs(y[2] - v_short) <= 1e-10  # moved by less than the solver's velocity tolerance
    y = np.zeros(8)
    y[2] = -2e-12  # a root past -v_tol is kept as found
    sim.hold(0, y, 1)
    assert y[2] == -2e-12


GRAZING_DRIVE = Path(__file__).parent / "data" / "bristle_twin_designed_drive.csv"


def test_the_oracle_is_converged_in_its_tolerances_on_a_drive_that_grazes_a_stop():
    """The truth must not depend on its own solver settings. A drive designed on the bristle twin
    (worm-design's drive.csv, round 2 of benchmarks.design_twins, seed 0) slides its blocks nearly to
    a stop and on again; with the velocity resolved 100x coarser than the stop's threshold (atol_v
    1e-10 against v_tol 1e-12) the oracle's positions moved by 1.3 um RMS when both tolerances went to
    1e-13. Within 3x the twins' 10 nm position noise now."""
    from worm_env.waveforms import load_waveform_csv
    from worm_pipe.sysid.metrics import rmse_offset_free
    from worm_pipe.sysid.synth import DT, MAX_DT, played, true_machine

    flat = true_machine("bristle_compliance", seed=0).flat
    cmd = played(*load_waveform_csv(GRAZING_DRIVE), 2000, flat["actuator.v_min"], flat["actuator.v_max"])
    ref = simulate_event_driven(flat, cmd, DT, max_dt=MAX_DT)
    tight = simulate_event_driven(flat, cmd, DT, max_dt=MAX_DT, rtol=1e-13, atol_v=1e-13)
    assert rmse_offset_free(ref.x, tight.x) < 3e-8


def _discrete_limiter(u, dt, slew, n_fine):
    """The textbook discrete limiter, written out here (not the law under test), on a fine grid."""
    h = dt / n_fine
    t = np.arange((len(u) - 1) * n_fine + 1) * h
    cmd = np.interp(t, np.arange(len(u)) * dt, u)
    out, v = np.empty_like(cmd), float(cmd[0])
    for i, c in enumerate(cmd):
        v += float(np.clip(c - v, -slew * h, slew * h))
        out[i] = v
    return t, out


@given(u=st.lists(st.floats(0.0, 150.0), min_size=2, max_size=12), slew_v_per_sample=st.floats(0.5, 60.0))
def test_the_slew_limiter_is_exact_in_continuous_time(u, slew_v_per_sample):
    """Any piecewise-linear command: the output never moves faster than the limit, follows the
    command wherever the command is slower than the limit (then it equals it), and is the limit of the
    discrete limiter as its step h goes to 0: within that limiter's one-step lag, a step's worth of the
    faster of the limit and the command (a corner it finds up to h late)."""
    from worm_pipe.sysid.oracle import slew_limited

    dt = 1e-5
    slew = slew_v_per_sample / dt
    t, v = slew_limited(np.array(u), dt, slew)
    assert t[0] == 0.0 and v[0] == u[0] and np.all(np.diff(t) > -1e-18) and t[-1] == pytest.approx((len(u) - 1) * dt)
    seg = np.diff(t) > 1e-15
    assert np.all(np.abs(np.diff(v)[seg] / np.diff(t)[seg]) <= slew * (1 + 1e-9))
    fastest = max(slew, float(np.max(np.abs(np.diff(u)))) / dt)
    for n_fine in (50, 500):
        tf, vf = _discrete_limiter(np.array(u), dt, slew, n_fine)
        assert np.max(np.abs(np.interp(tf, t, v) - vf)) <= 2.0 * fastest * dt / n_fine + 1e-9, n_fine


def test_a_ramp_meets_the_command_at_the_corner_of_two_lines():
    """A step from 0 to 100 V at a limit of 40 V a sample: the ramp meets the flat command at 2.5
    samples, a knot the samples do not have; afterwards it is on the command."""
    from worm_pipe.sysid.oracle import slew_limited

    dt = 1e-5
    t, v = slew_limited(np.array([0.0, 100.0, 100.0, 100.0, 100.0]), dt, 40.0 / dt)
    assert np.min(np.abs(t - 2.5 * dt)) < 1e-12 * dt
    assert np.interp(2.5 * dt, t, v) == pytest.approx(100.0)
    assert np.interp(1.25 * dt, t, v) == pytest.approx(50.0)
    assert np.interp(4 * dt, t, v) == 100.0
