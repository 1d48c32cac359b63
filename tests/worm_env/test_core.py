"""The pure env core: no import side effects, one compile, JAX-key randomisation, every option checked."""

import math
import os
import subprocess
import sys

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from worm_env import core
from worm_env.env import WormPipeEnv
from worm_env.errors import InputError

CORE_MODULES = ("worm_env", "worm_env.physics", "worm_env.config", "worm_env.waveforms", "worm_env.simulate",
                "worm_env.metrics", "worm_env.errors", "worm_env.measured_run", "worm_env.core",
                "worm_env.precision", "worm_env.resources")


def _python(code: str) -> str:
    """Run `code` in a fresh interpreter (x64 off: nothing else in it, e.g. sysid, switched it on)."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    return res.stdout.strip()


def test_importing_the_core_changes_no_jax_config_and_loads_no_rl_stack():
    out = _python(
        "import sys\n"
        + "".join(f"import {m}\n" for m in CORE_MODULES)
        + "import jax\n"
        "heavy = sorted(m for m in ('gymnasium', 'stable_baselines3', 'torch') if m in sys.modules)\n"
        "print(heavy, jax.config.jax_enable_x64)"
    )
    assert out == "[] False"


@pytest.mark.parametrize("code", [
    "import gymnasium as gym; import worm_env; gym.make('WormPipe-v0').reset(seed=0)",
    "import gymnasium as gym; gym.make('worm_env:WormPipe-v0').reset(seed=0)",
    "import importlib, gymnasium as gym; importlib.import_module('worm_env'); gym.make('WormPipe-v0')",  # rl_zoo3
    "import worm_env.env, gymnasium as gym; gym.make('WormPipe-v0')",
])
def test_registration_rules(code):
    _python(code + "; print('ok')")


def test_float64_env_leaves_x64_off_outside_its_calls():
    out = _python(
        "import math, jax, numpy as np\n"
        "from worm_env.env import WormPipeEnv\n"
        "env = WormPipeEnv(dtype='float64')\n"
        "env.reset(seed=0)\n"
        "_, r, *_ = env.step(np.zeros(16))\n"
        "print(env.params.dtype, math.isfinite(r), jax.config.jax_enable_x64)"
    )
    assert out == "float64 True False"


def test_float64_outside_the_x64_scope_is_an_error():
    out = _python(
        "import jax.numpy as jnp\n"
        "from worm_env.config import load_machine\n"
        "from worm_env.precision import float64\n"
        "cfg = load_machine('round')\n"
        "with float64():\n"
        "    print(cfg.to_params(jnp.float64).dtype)\n"
        "try:\n"
        "    cfg.to_params(jnp.float64)\n"
        "except RuntimeError as exc:\n"
        "    print('x64' in str(exc))"
    )
    assert out == "float64\nTrue"


def test_reset_and_step_compile_once_per_spec():
    env = WormPipeEnv()
    env.reset(seed=0)
    env.step(np.zeros(16))
    sizes = core.reset._cache_size(), core.step._cache_size()
    rng = np.random.default_rng(0)
    for seed in range(3):
        env.reset(seed=seed)
        for _ in range(2):
            env.step(rng.uniform(-1, 1, 16))
    assert (core.reset._cache_size(), core.step._cache_size()) == sizes


def test_step_is_pure_and_randomisation_follows_the_key():
    params = core.make_env_params(**core.load_env_config("randomised"))
    obs0, s0 = core.reset(params, jax.random.PRNGKey(3))
    _, s0b = core.reset(params, jax.random.PRNGKey(3))
    _, s1 = core.reset(params, jax.random.PRNGKey(4))
    np.testing.assert_array_equal(s0.machine.m, s0b.machine.m)
    assert not np.array_equal(s0.machine.m, s1.machine.m)
    a = jnp.linspace(-1, 1, 16)
    out1 = core.step(params, s0, a, jax.random.PRNGKey(0))
    out2 = core.step(params, s0, a, jax.random.PRNGKey(0))
    jax.tree_util.tree_map(np.testing.assert_array_equal, out1, out2)
    assert float(s0.sim.pos.sum()) == 0.0 and int(s0.steps) == 0  # the input state is untouched
    assert obs0.shape == (params.spec.obs_dim,) and obs0.dtype == jnp.float32


def test_step_autoreset_starts_a_fresh_episode_when_done():
    params = core.make_env_params(max_episode_steps=1)
    obs0, s = core.reset(params, jax.random.PRNGKey(0))
    obs, s2, _, done, info = core.step_autoreset(params, s, jnp.zeros(16), jax.random.PRNGKey(1))
    assert bool(done) and int(s2.steps) == 0 and float(jnp.abs(s2.sim.pos).sum()) == 0.0
    np.testing.assert_array_equal(obs, obs0)
    assert not np.array_equal(info["terminal_obs"], obs0)


@pytest.mark.parametrize("option, value", [
    ("max_dt", 0.0), ("max_dt", -1e-7), ("max_dt", math.inf), ("n_knots", 1), ("n_knots", 2.5),
    ("regress_weight", math.nan), ("regress_weight", -1.0), ("energy_weight", math.nan),
    ("samples_per_cycle", 1), ("max_episode_steps", -1), ("max_episode_steps", 0), ("cycles_per_step", 0),
    ("frequency_hz", 0.0), ("control_rate_hz", math.inf), ("freq_bounds", (300.0,)),
    ("freq_bounds", (500.0, 250.0)), ("freq_action", "yes"), ("dtype", "float16"), ("n_knots", True),
])
def test_every_option_is_range_checked_at_construction(option, value):
    with pytest.raises(core.EnvOptionError, match=option) as err:
        WormPipeEnv(**{option: value})
    assert isinstance(err.value, InputError)


def test_gym_make_max_episode_steps_goes_past_the_default():
    env = gym.make("WormPipe-v0", max_episode_steps=20)
    env.reset(seed=0)
    truncs = [env.step(np.zeros(16))[3] for _ in range(20)]
    assert truncs == [False] * 19 + [True]
    default = gym.make("WormPipe-v0")
    default.reset(seed=0)
    assert [default.step(np.zeros(16))[3] for _ in range(core.WAVEFORM_EPISODE_STEPS)][-1]


def test_reset_options_set_this_episodes_machine():
    env = WormPipeEnv()
    env.reset(seed=0, options={"values": {"m1": 0.01}})
    assert float(env.params.m[0]) == pytest.approx(0.01)
    env.reset(seed=0)
    assert float(env.params.m[0]) == pytest.approx(0.005)
    with pytest.raises(core.EnvOptionError, match="reset options"):
        env.reset(options={"machine": "rectangular"})
    with pytest.raises(core.EnvOptionError, match="m1"):
        env.reset(options={"values": {"m1": -1.0}})


def test_vector_envs_compile_their_batched_step_once():
    from worm_env import batch
    from worm_env.vec_env import JaxVecEnv

    venv = JaxVecEnv(3, max_episode_steps=2)
    venv.reset()
    acts = np.zeros((3, 16))
    venv.step(acts)
    size = batch._b_step_autoreset._cache_size()
    for _ in range(4):  # two auto-resets
        venv.step(np.random.default_rng(0).uniform(-1, 1, (3, 16)))
    assert batch._b_step_autoreset._cache_size() == size


def test_the_evaluator_runs_the_env_transition():
    """`settled_rates` (every drive's score) over whole env steps equals what `step` reports for them."""
    from worm_env.precision import float64

    with float64():
        # uncut: the action starts at v_min, where reset leaves the stack (the cut would move the start)
        params = core.make_env_params(machine="round", n_knots=8, frequency_hz=700.0, cycles_per_step=2,
                                      samples_per_cycle=32, dtype="float64", band_limit=False)
        spec, p, key = params.spec, params.machine, jax.random.PRNGKey(0)
        action = jnp.cos(jnp.linspace(0.0, 2 * jnp.pi, 8)) * -1.0  # starts at -1: v_min, as reset's state
        _, state = core.reset(params, key)
        infos = []
        for _ in range(4):
            _, state, _, _, info = core.step(params, state, action, key)
            infos.append(info)
        table, freq = core.action_to_drive(spec, action, p.v_min, p.v_max)
        n = spec.samples_per_cycle * spec.cycles_per_step
        dt = 1.0 / (freq * spec.samples_per_cycle)
        adv, reg = core.settled_rates(p, table, freq, dt, 2 * n, 2 * n, spec.n_sub)
        window = 2 * n * dt
        assert float(adv * window) == pytest.approx(float(infos[2]["advance_m"] + infos[3]["advance_m"]), rel=1e-6)
        assert float(reg * window) == pytest.approx(float(infos[2]["regress_m"] + infos[3]["regress_m"]), rel=1e-6)
        assert float(adv) > 0  # a drive that crawls: the comparison is not 0 == 0


def test_position_history_is_a_voltage_mode_observation():
    with pytest.raises(InputError, match="position_history"):
        core.make_env_params(position_history=4)  # waveform mode
    params = core.make_env_params(action_mode="voltage", position_history=4)
    obs, _ = core.reset(params, jax.random.PRNGKey(0))
    assert params.spec.obs_dim == 3 + 2 * 4 + 4 == obs.shape[0]  # + the command filter's state (band_limit)
    unfiltered = core.make_env_params(action_mode="voltage", position_history=4, band_limit=False)
    assert unfiltered.spec.obs_dim == 3 + 2 * 4


def test_sensed_increments_are_the_motion_plus_differenced_reading_noise():
    """Noise-free, the newest increment is the blocks' motion (its mean is the step's advance); with
    noise sigma, the error is n_k - n_(k-1): std sigma * sqrt(2), lag-one correlation -1/2."""
    sigma, n = 2e-8, 400
    quiet = core.make_env_params(action_mode="voltage", position_history=3, dtype="float32")
    noisy = core.make_env_params(action_mode="voltage", position_history=3, sensor_noise_m=sigma)
    action = jnp.array([0.8])
    _, s_q = core.reset(quiet, jax.random.PRNGKey(0))
    _, s_n = core.reset(noisy, jax.random.PRNGKey(0))
    errors = []
    for k in jax.random.split(jax.random.PRNGKey(1), n):
        _, s_q, _, _, info = core.step(quiet, s_q, action, k)
        _, s_n, _, _, _ = core.step(noisy, s_n, action, k)
        assert float(jnp.mean(s_q.sensed[0])) == pytest.approx(float(info["advance_m"]), abs=1e-12)
        errors.append(np.asarray(s_n.sensed[0] - s_q.sensed[0], float))
    e = np.asarray(errors)[1:, 0]  # the first reading follows a noise-free rest
    assert np.std(e) == pytest.approx(sigma * math.sqrt(2), rel=0.15)
    assert np.corrcoef(e[1:], e[:-1])[0, 1] == pytest.approx(-0.5, abs=0.12)
    np.testing.assert_allclose(np.asarray(s_n.sensed[1]), np.asarray(errors[-2]) + np.asarray(s_q.sensed[1]),
                               rtol=1e-5, atol=1e-15)


def _draws(randomise: dict, n: int = 64):
    params = core.make_env_params(machine="round", randomise=randomise)
    return [core.draw_machine(params, k) for k in jax.random.split(jax.random.PRNGKey(0), n)]


def test_a_draw_never_puts_kinetic_above_static():
    """Ranges are drawn one at a time (worm-design's learner randomises each identified interval on its
    own); where the static and kinetic boxes overlap, a draw could cross. Each such draw is taken at
    kinetic = static, and the draws that do not cross keep their kinetic level."""
    machines = _draws({"scale": {"bristles.static_fwd": [0.5, 1.0], "bristles.kinetic_fwd": [1.0, 2.5]}})
    fs = np.array([m.fs_f for m in machines])
    fk = np.array([m.fk_f for m in machines])
    assert np.all(fk <= fs)
    crossed = np.isclose(fk, fs)
    assert crossed.any() and not crossed.all()  # both kinds of draw happened: the test can tell


def test_a_randomised_bristle_count_is_whole():
    nominal = core.make_env_params(machine="round").machine
    machines = _draws({"scale": {"bristles.count": [0.73, 1.37]}})
    per_bristle = float(nominal.fs_f[0]) / core.machine_config("round").flat["bristles.count"]
    counts = np.array([m.fs_f for m in machines]) / per_bristle
    np.testing.assert_allclose(counts, np.round(counts), rtol=1e-5)
    assert len(np.unique(np.round(counts))) > 2
