"""The JAX model itself: exact sticking, batching without recompiles, actuators and optional terms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from worm_env.config import load_machine
from worm_env.physics import initial_state, rollout, stack_params
from worm_env.precision import float64
from worm_env.simulate import simulate_waveform
from worm_env.waveforms import sample_table, shape_table

SINE = shape_table("sine", 0.0, 150.0)


def _speed(cfg, freq=500.0, cycles=8, table=SINE):
    return simulate_waveform(cfg, table, freq, cycles, samples_per_cycle=100).metrics["speed_m_s"]


def test_stuck_blocks_stay_exactly_still(seed_cfg):
    # peak actuator force k*g*V = 5.4 N/V * 2 mV = 0.0108 N < forward static level 0.012 N
    run = simulate_waveform(seed_cfg, shape_table("sine", 0.0, 0.002), 100.0, 4)
    assert np.all(run.x == 0.0) and np.all(run.v == 0.0)
    assert np.ptp(run.force) > 0.01  # the stack is loaded all the while


def test_batch_matches_single_runs_and_compiles_once(seed_cfg):
    """A vmapped batch of machines is each machine run alone, to float64 rounding (1e-12).

    In float64, not float32: float32's own error on this stick-slip path is 1e-6 to 4e-5 of the travel
    (against float64, batched or single alike), and the batched and the single program fuse the
    sub-step differently, so a float32 comparison at 1e-5 would test XLA's fusion choices, not the
    batching. Measured (session 25, pairs layout): float64 batch vs single 5e-14, float32 1.9e-5."""
    cfgs = [seed_cfg, load_machine("seed_rectangular"), seed_cfg.with_values({"m1": 0.006})]
    spc, cycles = 50, 4
    with float64():
        p = stack_params([c.to_params(jnp.float64) for c in cfgs])
        freqs = jnp.array([300.0, 500.0, 800.0], jnp.float64)

        def one(pi, f):
            dt = 1.0 / (f * spc)
            v = sample_table(jnp.asarray(SINE, jnp.float64), f, dt, spc * cycles)
            s, _ = rollout(pi, initial_state(pi, v[0]), v, dt, n_sub=20, record=False)
            return s.pos - s.pos_c

        batched = jax.jit(jax.vmap(one))
        out = np.asarray(batched(p, freqs))
        for i, cfg in enumerate(cfgs):
            single = np.asarray(one(cfg.to_params(jnp.float64), freqs[i]))
            np.testing.assert_allclose(out[i], single, rtol=1e-12, atol=1e-18)
        size = batched._cache_size()
        batched(jax.tree_util.tree_map(lambda x: x * 1.01, p), freqs * 1.1)  # new values, same shapes
        assert batched._cache_size() == size


def test_rollout_does_not_recompile_for_new_values(seed_cfg):
    with float64():
        _rollout_twice(seed_cfg)


def _rollout_twice(seed_cfg):
    p = seed_cfg.to_params(jnp.float64)
    v = jnp.asarray(sample_table(SINE, 500.0, 1e-5, 100))
    rollout(p, initial_state(p, v[0]), v, 1e-5, n_sub=10)
    size = rollout._cache_size()
    p2 = seed_cfg.with_values({"bristles.static_bwd": 0.05}).to_params(jnp.float64)
    rollout(p2, initial_state(p2, v[0]), v * 0.9, 2e-5, n_sub=10)
    assert rollout._cache_size() == size


def test_linear_motor_actuator_crawls_forward():
    cfg = load_machine("linear_motor")
    table = shape_table("sine", 0.0, 12.0)
    run = simulate_waveform(cfg, table, 5.0, 5, samples_per_cycle=400, max_dt=2e-5)
    stroke = 2.0 / (8.0 * 400.0) * 12.0  # K_f / (R k_s) * V
    assert run.metrics["advance_per_cycle_m"] > 0.5 * stroke
    assert run.metrics["advance_per_cycle_m"] < 1.5 * stroke


def test_regularised_integrator_runs_and_moves_forward(seed_cfg):
    run = simulate_waveform(seed_cfg, SINE, 500.0, 5, integrator="regularised", eps=(1e-5, 1e-5))
    assert run.metrics["advance_per_cycle_m"] > 1e-5


def test_uphill_incline_slows_and_steep_incline_reverses(seed_cfg):
    base = _speed(seed_cfg)
    assert _speed(seed_cfg.with_values({"terms.incline.angle_deg": 5.0})) < 0.99 * base
    assert _speed(seed_cfg.with_values({"terms.incline.angle_deg": -5.0})) > base
    # m g sin(a) on each block beyond the backward static level: the machine slides back down
    assert _speed(seed_cfg.with_values({"terms.incline.angle_deg": 80.0}), freq=100.0) < 0


def test_tether_drag_slows(seed_cfg):
    base = _speed(seed_cfg)
    slowed = _speed(seed_cfg.with_values({"terms.tether_drag.force": 0.02, "terms.tether_drag.per_metre": 0.0}))
    assert slowed < 0.95 * base


def test_piezo_hysteresis_changes_the_stroke(seed_cfg):
    hyst = {"terms.piezo_hysteresis.alpha": 0.15, "terms.piezo_hysteresis.beta": 0.01,
            "terms.piezo_hysteresis.gamma": 0.0}
    slow = simulate_waveform(seed_cfg.with_values(hyst), SINE, 50.0, 4).metrics["advance_per_cycle_m"]
    rigid = simulate_waveform(seed_cfg, SINE, 50.0, 4).metrics["advance_per_cycle_m"]
    assert slow < 0.95 * rigid  # part of the free stroke is lost in the loop


def test_compliant_bristles_lose_part_of_the_stroke(seed_cfg):
    # very stiff bristles recover the rigid model; soft ones take up most of the stroke
    stiff = seed_cfg.with_values({"terms.bristle_compliance.stiffness": 1e6})
    soft = seed_cfg.with_values({"terms.bristle_compliance.stiffness": 1e3})
    rigid = _speed(seed_cfg, freq=200.0)
    assert _speed(stiff, freq=200.0) == pytest.approx(rigid, rel=0.05)
    assert _speed(soft, freq=200.0) < 0.2 * rigid
    # so soft that the static band holds more than the whole stroke: it vibrates in place
    never = seed_cfg.with_values({"terms.bristle_compliance.stiffness": 100.0})
    assert _speed(never, freq=200.0) == 0.0


def test_float32_state_keeps_micrometre_steps_at_millimetres(seed_cfg):
    p = seed_cfg.to_params(jnp.float32)
    spc = 50
    v = sample_table(jnp.asarray(SINE, jnp.float32), 500.0, 1.0 / (500.0 * spc), spc * 100)
    s, tr = rollout(p, initial_state(p, v[0]), v, 1.0 / (500.0 * spc), n_sub=40)
    x = np.asarray(tr.x, dtype=np.float64).mean(axis=1)
    assert x[-1] > 2e-3  # millimetres travelled
    per_cycle = np.diff(x[spc - 1 :: spc])
    assert np.ptp(per_cycle[5:]) < 0.01 * per_cycle[5:].mean()  # steady, not quantised by rounding


def test_per_substep_input_and_early_stop(round_cfg):
    """A (n, n_sub) input equal to the interpolated command gives the same run; one with a corner
    inside a sample gives another; ``n_active`` integrates only the first samples and holds the rest."""
    with float64():
        p = round_cfg.to_params(jnp.float64)
        n, n_sub, dt = 400, 10, 1e-5
        v = 75.0 - 75.0 * np.cos(2 * np.pi * 500.0 * np.arange(n + 1) * dt)
        fr = (np.arange(n_sub) + 0.5) / n_sub
        sub = v[:-1, None] + (v[1:] - v[:-1])[:, None] * fr[None, :]
        s0 = initial_state(p, v[0])
        _, a = rollout(p, s0, jnp.asarray(v), dt, n_sub=n_sub)
        _, b = rollout(p, s0, jnp.asarray(sub), dt, n_sub=n_sub)
        np.testing.assert_allclose(np.asarray(b.x), np.asarray(a.x), rtol=0, atol=1e-15)
        bent = sub.copy()
        bent[100, :5] += 0.5
        _, c = rollout(p, s0, jnp.asarray(bent), dt, n_sub=n_sub)
        assert np.abs(np.asarray(c.x) - np.asarray(a.x)).max() > 1e-10
        _, d = rollout(p, s0, jnp.asarray(v), dt, n_sub=n_sub, n_active=jnp.asarray(150))
        np.testing.assert_array_equal(np.asarray(d.x)[:150], np.asarray(a.x)[:150])
        assert (np.asarray(d.x)[150:] == np.asarray(d.x)[149]).all()
        with pytest.raises(ValueError, match="one column per sub-step"):
            rollout(p, s0, jnp.asarray(sub[:, :5]), dt, n_sub=n_sub)


def _bristles_per_direction(b, z, slip, v_new, dt):
    """The compliant-bristle law as first written: a Stribeck level per direction (two exps)."""
    from worm_env.physics.friction import held_damping, stribeck_level

    z_trial = z + v_new * dt
    lev_f = stribeck_level(b.fs_f, b.fk_f, b.inv_vs, jnp.maximum(v_new, 0.0))
    lev_b = stribeck_level(b.fs_b, b.fk_b, b.inv_vs, jnp.maximum(-v_new, 0.0))
    force = b.kb * z_trial + held_damping(b, slip) * v_new
    brk_f = jnp.where(slip > 0, v_new > 0.0, force >= b.fs_f)
    brk_b = jnp.where(slip < 0, v_new < 0.0, force <= -b.fs_b)
    slip = jnp.where(brk_f, 1.0, jnp.where(brk_b, -1.0, 0.0)).astype(z.dtype)
    return jnp.where(brk_f, lev_f / b.kb, jnp.where(brk_b, -lev_b / b.kb, z_trial)), slip


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_one_exp_bristle_law_gives_the_numbers_of_a_level_per_direction(dtype):
    """`compliant_bristles` takes both directions' Stribeck factor from one exp (the direction the
    block does not move in sits at speed 0, factor 1): bit for bit the law with a level per direction,
    values and derivatives, at rest, at both signs, held and sliding, in both precisions."""
    from worm_env.physics.friction import Block, compliant_bristles

    with float64():
        rng = np.random.default_rng(0)
        n = 4000
        arr = lambda x: jnp.asarray(x, dtype)  # noqa: E731
        b = Block(m=arr(0.005), fs_f=arr(0.012), fk_f=arr(0.009), fs_b=arr(0.12), fk_b=arr(0.1), visc=arr(0.0),
                  inv_vs=arr(1 / 6e-4), kb=arr(3e4), cb=arr(2.0), f_ext=arr(0.0))
        v = rng.normal(0.0, 1e-3, n) * rng.choice([0.0, 1e-3, 1.0, 10.0], n)  # a quarter exactly 0
        z = arr(rng.normal(0.0, 4e-6, n))
        slip = arr(rng.choice([-1.0, 0.0, 1.0], n))
        dt = arr(1e-6)
        new, old = jax.jit(compliant_bristles), jax.jit(_bristles_per_direction)
        for a, b_ in zip(new(b, z, slip, arr(v), dt), old(b, z, slip, arr(v), dt), strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b_))
        assert 0 < int(np.sum(np.asarray(new(b, z, slip, arr(v), dt)[1]) == 0)) < n  # both held and sliding met
        # the Stribeck velocity's derivative (sysid fits it): the same through both
        dz = [jax.jit(jax.vmap(jax.grad(lambda iv, zi, si, vi, f=f: f(b._replace(inv_vs=iv), zi, si, vi, dt)[0]),
                               in_axes=(None, 0, 0, 0)))(b.inv_vs, z, slip, arr(v)) for f in (new, old)]
        assert np.array_equal(np.asarray(dz[0]), np.asarray(dz[1]))
