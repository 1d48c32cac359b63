"""Does closing the loop pay? One sensing voltage-mode policy against each machine's open-loop drives.

    python -m worm_pipe.benchmarks.closed_loop --json

A JAX PPO policy (`configs/train/ppo_jax_closed_loop.yaml`) is trained in the voltage mode on the
randomised family of `configs/env/closed_loop.yaml`: it sees the stack voltage, its last command,
the stack elongation and the newest measured position increments (10 nm sensor noise), never the
machine's parameters. On each test machine of the family (the nominal friction, bristle stiffness
from soft to stiff) its deterministic drive is run from rest with the sensor noise on and measured
as the evaluator measures every drive (`worm_pipe.agents.baselines`: 50 ms settling, the next
50 ms; a closed-loop drive has no period, so all of them, where the open-loop drives are measured over
their whole periods in it); beside it, on THAT machine, the full-swing sine tuned in the machine's trusted band and the
trajectory optimum (CMA-ES over 16 knots and the frequency, every candidate cut to the band in all
its harmonics, started from the tuned sine); and the same two through the policy's own command filter
(`sine_filtered`, `optimum_filtered`: the voltage mode's `band_limit`, a causal low-pass at the band's
top, `worm_env.command_filter`), the open-loop drives of the actuator the policy drives, against
which closing the loop is judged; and `nominal_design`, the filtered optimum designed on the
family's nominal machine and played on each test machine (the open-loop drive a user without the
sensor loop would run: does sensing pay across the family?). `high_band_power` is the
share of the stack voltage's AC power above the trusted band's upper end: a closed-loop drive that
wins by fast vibration is winning where the model is not trusted, and this says so.
`spectrum_diff_from_first` compares the drive's amplitude spectrum with that on the first machine:
0 when the policy plays the same drive everywhere, whatever the phase at which it started.
Timing is never asserted by a test; the README quotes this command's output.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence

ENV_CONFIG = "closed_loop"
STIFFNESS_N_M = (3000.0, 10000.0, 30000.0, 100000.0)  # test machines: bristle stiffness per bristle
STIFFNESS = "terms.bristle_compliance.stiffness"


def closed_loop_drive(policy: dict, env_opts: dict, machine, seed: int, settle_s: float, window_s: float) -> dict:
    """The policy's deterministic drive on `machine` from rest: reward speed over the window, in SI."""
    import jax
    import numpy as np

    from worm_env import core
    from worm_pipe.agents.ppo_jax import policy_mean

    opts = {**env_opts, "machine": machine, "randomise": None}
    params = core.make_env_params(**opts)
    rate = float(opts["control_rate_hz"])
    n_settle, n_window = round(settle_s * rate), round(window_s * rate)

    @jax.jit
    def run(key):
        obs, state = core.reset_to(params, None)

        def body(carry, k):
            obs, state = carry
            obs, state, _, _, info = core.step(params, state, policy_mean(policy, obs), k)
            return (obs, state), (info["advance_m"], info["regress_m"], state.sim.volt)

        _, out = jax.lax.scan(body, (obs, state), jax.random.split(key, n_settle + n_window))
        return out

    adv, reg, volt = (np.asarray(a, float)[n_settle:] for a in run(jax.random.PRNGKey(seed)))
    w = float(opts.get("regress_weight", 1.0))
    return {"reward_speed_m_s": (adv.sum() - w * reg.sum()) / window_s, "speed_m_s": adv.sum() / window_s,
            "volt": volt, "rate_hz": rate}


def _periodogram(volt, rate_hz: float):
    """(frequencies, power) of a sampled signal's AC part."""
    import numpy as np

    power = np.abs(np.fft.rfft(np.asarray(volt) - np.mean(volt))) ** 2
    return np.fft.rfftfreq(len(volt), 1.0 / rate_hz), power


def high_band_power(volt, rate_hz: float, f_hi: float) -> float:
    """Share of the AC power of a sampled signal above `f_hi`: the record read as one period of a
    drive at rate / length Hz (`worm_env.waveforms.out_of_band_fraction`, the share every drive reports)."""
    from worm_env.waveforms import out_of_band_fraction

    return out_of_band_fraction(volt, rate_hz / len(volt), f_hi)


def spectrum_difference(volt, first) -> float:
    """Relative L2 difference of two sampled signals' AC amplitude spectra (same length and rate): 0
    for the same drive at another phase (a time shift), where the RMS difference of the signals is not."""
    import numpy as np

    a, b = (np.sqrt(_periodogram(v, 1.0)[1]) for v in (volt, first))
    norm = np.linalg.norm(b)
    return float(np.linalg.norm(a - b) / norm) if norm > 0 else float(np.linalg.norm(a) > 0)


def dominant_hz(volt, rate_hz: float) -> float:
    """The frequency of the largest periodogram peak of a sampled signal (its fundamental, usually)."""
    f, power = _periodogram(volt, rate_hz)
    return float(f[int(power.argmax())])


def open_loop(cfg, band: tuple[float, float], evals: int, seed: int, command_filter) -> dict[str, dict]:
    """On machine `cfg`, the sine tuned in the band and the trajectory optimum, twice: cut to the band
    as the waveform mode cuts (`sine_tuned`, `optimum`), and through the policy's own command filter
    (`sine_filtered`, `optimum_filtered`: the open-loop drives of the actuator the policy drives)."""
    sine, opt = sine_and_optimum(cfg, band, evals, seed, None)
    sine_f, opt_f = sine_and_optimum(cfg, band, evals, seed, command_filter, filtered=True)
    return {"sine_tuned": sine, "optimum": opt, "sine_filtered": sine_f, "optimum_filtered": opt_f}


def sine_and_optimum(cfg, band: tuple[float, float], evals: int, seed: int, command_filter,
                     filtered: bool = False) -> tuple[dict, dict]:
    """The sine tuned in the band and the trajectory optimum started from it: cut to the band, or with
    `filtered` uncut and through `command_filter` (None: no filter).

    The optimum starts from its tuned sine (as worm-design's does): from the flat waveform 3200
    evaluations ended below the tuned sine on three of the four machines once every candidate was
    cut to the band (session 29), a reference weaker than the sine it should bound. Sixteen knots do
    not draw a sine exactly, so a search can still end a little below it; the optimum is then the
    sine (`from`: which of the two it is), the best open-loop drive known.
    """
    import numpy as np

    from worm_env.command_filter import periodic_response
    from worm_env.precision import float64
    from worm_env.waveforms import out_of_band_fraction, shape_table
    from worm_pipe.agents.baselines import best_tuned
    from worm_pipe.agents.trajopt import action_of, action_spec, optimise_knots

    volts = cfg.flat["actuator.v_min"], cfg.flat["actuator.v_max"]
    table = shape_table("sine", *volts)
    cut = {"command_filter": command_filter, "band_limit": False} if filtered else {}
    sine = best_tuned(cfg, "sine", grid=tuple(np.geomspace(band[0], band[1], 25)), band=band,
                      command_filter=cut.get("command_filter"))
    x0 = action_of(action_spec(cfg, 16, None, band), cfg, table, sine["frequency_hz"])
    opt = optimise_knots(cfg, freq=None, freq_bounds=band, first_budget=evals, max_budget=evals, seed=seed, x0=x0,
                         **cut)
    if opt.metrics["reward_speed_m_s"] >= sine["reward_speed_m_s"]:
        best = {**opt.metrics, "table": opt.table(cfg), "from": "cma-es"}
    else:
        if cut.get("command_filter") is not None:
            with float64():
                table = np.asarray(periodic_response(table, sine["frequency_hz"], command_filter, *volts))
        best = {**sine, "table": table, "from": "sine"}
    return sine, {**best, "out_of_band_power": out_of_band_fraction(best["table"], best["frequency_hz"], band[1])}


def machine_row(policy: dict, env_opts: dict, cfg, evals: int, seed: int, nominal: dict) -> dict:
    """One test machine: the policy through its command filter (the corner it was trained with, on
    every machine: the actuator is the same) against that machine's open-loop drives, and against
    `nominal`, the filtered optimum designed on the family's nominal machine and played on this one
    (what a user without the sensor loop would run)."""
    from worm_env.metrics import speed_ratio
    from worm_env.trusted import trusted_band_hz
    from worm_pipe.agents.baselines import evaluate_table

    band = trusted_band_hz(cfg)
    filt = nominal["command_filter"]
    loop = closed_loop_drive(policy, {**env_opts, "band_limit": filt.corner_hz if filt else False}, cfg, seed,
                             0.05, 0.05)
    base = open_loop(cfg, band, evals, seed, filt)
    base["nominal_design"] = evaluate_table(cfg, nominal["table"], nominal["frequency_hz"])
    row = {"stiffness_n_m": cfg.flat[STIFFNESS], "trusted_band_hz": list(band),
           "command_filter_hz": filt.corner_hz if filt else 0.0,
           "closed_loop_m_s": loop["reward_speed_m_s"], "closed_loop_hz": dominant_hz(loop["volt"], loop["rate_hz"]),
           "high_band_power": high_band_power(loop["volt"], loop["rate_hz"], band[1]), "volt": loop["volt"]}
    for name, r in base.items():
        row[f"{name}_m_s"] = r["reward_speed_m_s"]
        row[f"{name}_hz"] = r["frequency_hz"]
        row[f"closed_loop_over_{name}"] = speed_ratio(loop["reward_speed_m_s"], r["reward_speed_m_s"]).value
        for key in ("out_of_band_power", "from"):  # the optimum's share above the band, and CMA-ES or its sine
            if key in r:
                row[f"{name}_{key}"] = r[key]
    return row


def study(timesteps: int, evals: int, seed: int, progress=print) -> dict:
    """Train once on the family, then one row per test machine."""
    import numpy as np

    from worm_env.core import command_filter_of, load_env_config, machine_config, make_env_params
    from worm_env.resources import config_dir
    from worm_env.trusted import trusted_band_hz
    from worm_pipe.agents.ppo_jax import load_config, train

    env_opts = load_env_config(ENV_CONFIG)
    cfg_ppo = load_config(config_dir("train") / "ppo_jax_closed_loop.yaml")
    t0 = time.perf_counter()
    res = train(env_opts, cfg_ppo, total_timesteps=timesteps, seed=seed, chunk_updates=20,
                callback=lambda n, s, r: progress(f"  {n} steps, {s:.0f} s, {r:.3f} um/step"))
    out = {"env": env_opts, "timesteps": timesteps, "train_s": time.perf_counter() - t0,
           "final_reward_per_step_um": res.history[-1][2], "trajopt_evals": evals, "machines": []}
    base = machine_config(env_opts["machine"])
    filt = command_filter_of(make_env_params(**{**env_opts, "randomise": None}).spec)
    # the nominal design needs only the filtered optimum (not open_loop's four references)
    _, nominal = sine_and_optimum(base, trusted_band_hz(base), evals, seed, filt, filtered=True)
    nominal["command_filter"] = filt
    out["nominal_design"] = {"stiffness_n_m": base.flat[STIFFNESS], "reward_speed_m_s": nominal["reward_speed_m_s"],
                             "frequency_hz": nominal["frequency_hz"]}
    for k in STIFFNESS_N_M:
        row = machine_row(res.policy, env_opts, base.with_values({STIFFNESS: k}), evals, seed, nominal)
        first = out["machines"][0]["volt"] if out["machines"] else row["volt"]
        # does the policy use what it senses? its stack voltage on this machine against the first one's
        row["volt_rms_diff_from_first_v"] = float(np.sqrt(np.mean((row["volt"] - first) ** 2)))
        # the same, blind to phase: a drive that only started its oscillation at another moment is the same
        row["spectrum_diff_from_first"] = spectrum_difference(row["volt"], first)
        out["machines"].append(row)
        progress(json.dumps({k: v for k, v in row.items() if k != "volt"}))
    for row in out["machines"]:
        row.pop("volt")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m worm_pipe.benchmarks.closed_loop", description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=600_000, help="policy training steps (default 600000)")
    ap.add_argument("--trajopt-evals", type=int, default=3200, help="CMA-ES evaluations per machine (default 3200)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.timesteps < 4096 or args.trajopt_evals < 64:
        print("error: --timesteps must be >= 4096 and --trajopt-evals >= 64", file=sys.stderr)
        return 2
    res = study(args.timesteps, args.trajopt_evals, args.seed,
                progress=lambda m: print(m, file=sys.stderr, flush=True))
    print(json.dumps(res, indent=2) if args.json else "\n".join(json.dumps(r) for r in res["machines"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
