"""worm-eval: a trained policy against the sines, the shapes and the trajectory optimum.

    worm-eval --policy runs/NAME --episodes 5 --seed 0 --results out/eval.json --plot out/eval.png \
        --export-waveform out/learned.csv [--calibrated calibrated.yaml] [--true true_machine.yaml]

Machine rows: on the nominal machine, and on the --calibrated / --true machines where given, the
policy's drive against the sine tuned on THAT machine. Every sine is tuned inside its machine's
trusted band (`worm_env.trusted`); the results carry the band and name the drives outside it. A
ratio of two speeds is given only where both are positive (`worm_env.metrics.speed_ratio`).

Every output path is checked before the (minutes of) evaluation starts: an existing file is replaced
only with --overwrite. `--json` prints the results object on stdout (as every command's --json does);
`--results FILE` writes it. The 95 % intervals use Student's t (scipy.stats.t) for the episode count.

Every drive is scored by `worm_pipe.agents.baselines.evaluate_tables` (from rest, float64, first two cycles
skipped): `reward_speed_m_s` = (advance - regress_weight * regress) per cycle * frequency.
The policy's waveform is its action at the end of each episode (waveform mode) or one period of its
command at the dominant frequency (voltage mode); its closed-loop episode speed is reported too.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from worm_env.cli_common import (
    Parser,
    add_common_flags,
    check_output_file,
    cli_main,
    machine_spec,
    positive,
    print_json,
    seed_value,
)
from worm_env.errors import InputError

ROBUSTNESS = {  # name -> machine value changes (relative factors, or absolute for terms)
    "nominal": {},
    "friction_-20%": {"friction": 0.8},
    "friction_+20%": {"friction": 1.2},
    "mass_-10%": {"mass": 0.9},
    "mass_+10%": {"mass": 1.1},
    "compliant_bristles_300N/m": {"terms.bristle_compliance.stiffness": 300.0},
    "compliant_bristles_3000N/m": {"terms.bristle_compliance.stiffness": 3000.0},
    "compliant_bristles_30000N/m": {"terms.bristle_compliance.stiffness": 30000.0},
}


class UsageError(InputError):
    """Bad input: one line, exit 2."""


def build_parser() -> Parser:
    ap = Parser(prog="worm-eval", description=__doc__.split("\n")[0])
    ap.add_argument("--policy", required=True, help="run folder written by worm-train")
    ap.add_argument("--episodes", type=positive(int), default=5, help="episodes of the policy (default 5)")
    ap.add_argument("--seed", type=seed_value, default=0,
                    help="base seed of the episodes' resets and the reference optimum (default 0)")
    ap.add_argument("--results", default=None, help="write the results JSON to this file")
    ap.add_argument("--plot", default=None, help="write paths and voltage, learned vs sine (PNG)")
    ap.add_argument("--export-waveform", default=None, help="write one period of the learned drive (t,voltage)")
    ap.add_argument("--trajopt-budget", type=positive(int, allow_zero=True), default=51200,
                    help="max CMA-ES evaluations for the reference optimum (default 51200; 0: skip it)")
    ap.add_argument("--no-robustness", action="store_true", help="skip the perturbed-machine table")
    ap.add_argument("--calibrated", type=machine_spec, default=None,
                    help="a calibrated machine (calibrated.yaml of worm-sysid identify, or a preset): adds its row "
                         "to the machine table (the policy's drive against the sine tuned on that machine)")
    ap.add_argument("--true", type=machine_spec, default=None,
                    help="the true machine, where known (true_machine.yaml of worm-sysid synth): adds its row")
    ap.add_argument("--model", default="model.zip", help="model file inside the run folder")
    add_common_flags(ap, progress=False, overwrite=True)
    return ap


def parse_args(argv=None):
    return build_parser().parse_args(argv)


def perturbed(machine, change: dict):
    """The machine with one robustness perturbation applied."""
    from worm_env.physics.params import FRICTION_KEYS

    vals = {}
    for key, value in change.items():
        if key == "friction":
            vals.update({k: v * value for k, v in machine.flat.items() if k.split(".")[-1] in FRICTION_KEYS})
        elif key == "mass":
            vals.update({"m1": machine.flat["m1"] * value, "m2": machine.flat["m2"] * value})
        else:
            vals[key] = value
    return machine.with_values(vals)


def policy_episodes(model, run_cfg: dict, episodes: int, seed: int, vecnorm):
    """Closed-loop episodes: per episode (waveform table, frequency, closed-loop metrics, last action)."""
    import numpy as np

    from worm_env.env import WormPipeEnv, action_to_drive

    env_opts = dict(run_cfg["env"])
    env_opts["randomise"] = None  # evaluation is on the nominal machine; robustness is separate
    env = WormPipeEnv(**env_opts)
    sp = env.spec_
    out = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        acts, infos = [], []
        done = False
        while not done:
            o = vecnorm.normalize_obs(obs) if vecnorm is not None else obs
            a, _ = model.predict(o, deterministic=True)
            obs, _, term, trunc, info = env.step(a)
            acts.append(np.asarray(a, float))
            infos.append(info)
            done = term or trunc
        # the first step starts from rest; a voltage-mode episode's first half is its settling (through
        # the command filter a step's response lasts ~100 steps: a held +1 read 2.5 mm/s after one step)
        later = (infos[1:] if sp.action_mode == "waveform" else infos[len(infos) // 2:]) or infos
        dur = sum(i["duration_s"] for i in later)
        closed = {"speed_m_s": sum(i["advance_m"] for i in later) / dur,
                  "reward_speed_m_s": sum(i["reward_speed_m_s"] * i["duration_s"] for i in later) / dur}
        if sp.action_mode == "waveform":
            import jax.numpy as jnp

            table, freq = action_to_drive(sp, jnp.asarray(acts[-1]), env.params.v_min, env.params.v_max)
            table, freq = np.asarray(table, float), float(freq)
        else:
            table, freq = voltage_period(np.array([a[0] for a in acts]), sp.control_dt, env)
            table = stack_period(table, freq, sp, env)
        out.append((table, freq, closed, np.asarray(acts[-1], float)))
    return out, env.machine


def stack_period(table, freq: float, spec, env):
    """One period of a voltage-mode policy's command as the stack receives it: through the env's hold
    and command filter (`band_limit`), once settled; unchanged where the env has no filter. Why: the
    raw command of a filtered policy is not what the machine is driven with (a 2 kHz square command,
    replayed raw, scored 23 mm/s where the filtered env crawled at 0.3)."""
    import numpy as np

    from worm_env.command_filter import periodic_response
    from worm_env.core import command_filter_of
    from worm_env.precision import float64

    filt = command_filter_of(spec)
    if filt is None:
        return table
    if freq >= filt.nyquist_hz:  # a command alternating every control step: the hold's model has no drive
        return np.clip(np.full_like(np.asarray(table, float), np.mean(table)),  # there, its mean (as before)
                       float(env.params.v_min), float(env.params.v_max))
    with float64():
        return np.asarray(periodic_response(table, freq, filt, float(env.params.v_min), float(env.params.v_max)))


def reference_optimum(machine, env: dict, last_action, w: float, seed: int, budget: int) -> dict:
    """CMA-ES from a flat waveform and from the policy's own waveform; the optimum is the better.

    CMA-ES finds local optima on this multimodal landscape; restarting it at the policy's knots makes
    the reference at least as good as the policy (a policy "above the optimum" would mean a poor one).
    """
    import numpy as np

    from worm_env.core import band_top_hz, freq_range
    from worm_pipe.agents.trajopt import optimise_knots

    freq = None if env["freq_action"] else env["frequency_hz"]
    # the policy's own frequency range (its env checked it against the trusted band, or it opted out);
    # at a fixed frequency the optimum is sought at the policy's frequency, in the band or not (flagged);
    # its harmonics are cut where the policy's env cuts them (band_limit)
    band = freq_range(env, machine) if freq is None else (freq, freq)
    common = dict(regress_weight=w, seed=seed, first_budget=min(3200, budget), max_budget=budget, band=band,
                  band_limit=band_top_hz(env, machine) or False)
    runs = {"flat": optimise_knots(machine, env["n_knots"], freq, **common),
            "policy": optimise_knots(machine, env["n_knots"], freq, sigma0=0.2, x0=np.clip(last_action, -1, 1),
                                     **common)}
    res = {}
    for start, opt in runs.items():
        res[start] = {**opt.metrics, "start": start, "evaluations": opt.evaluations,
                      "history": [[int(n), float(f)] for n, f in opt.history],
                      "knots": [float(k) for k in opt.knots], "seconds": opt.seconds, "band_hi_hz": opt.band_hi}
    best = max(res.values(), key=lambda r: r["reward_speed_m_s"])
    return {"trajopt_optimum": best, "trajopt_from_flat": res["flat"]}


def voltage_period(cmd_u, dt: float, env):
    """One period (256 samples) of a closed-loop voltage command at its dominant frequency."""
    import numpy as np

    v_min, v_max = float(env.params.v_min), float(env.params.v_max)
    volt = v_min + (v_max - v_min) * 0.5 * (np.clip(cmd_u, -1, 1) + 1.0)
    half = volt[len(volt) // 2:]
    spec = np.abs(np.fft.rfft(half - half.mean()))
    k = int(np.argmax(spec[1:]) + 1)
    freq = k / (len(half) * dt)
    t = np.arange(256) / (256 * freq)
    tail_t = (np.arange(len(half)) * dt)
    t0 = tail_t[-1] - 1.0 / freq
    return np.interp(t0 + t, tail_t, half), float(freq)


def ci95(values) -> dict:
    """Mean and 95 % interval of the mean with Student's t for n - 1 degrees of freedom (n >= 2;
    one episode gives a zero-width interval, flagged by n = 1)."""
    import numpy as np
    from scipy import stats

    v = np.asarray(values, float)
    half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0
    return {"mean": float(v.mean()), "ci95": [float(v.mean() - half), float(v.mean() + half)], "n": len(v)}


def summarise(results: list[dict]) -> dict:
    """Mean metrics plus mean and 95 % interval per episode-level quantity."""
    import numpy as np

    keys = ("reward_speed_m_s", "speed_m_s", "regress_per_cycle_m", "advance_per_cycle_m", "frequency_hz")
    out = {k: float(np.mean([r[k] for r in results])) for k in keys}
    out["interval95"] = {k: ci95([r[k] for r in results])["ci95"] for k in keys[:3]}
    out["episodes"] = len(results)
    return out


def main(argv=None) -> int:
    return cli_main("worm-eval", build_parser(), run, argv)


def load_run(run_dir: Path, model_name: str):
    """The run's config, its model and its VecNormalize statistics (`VecNormalize.load`), checked."""
    from worm_pipe.agents.sb3 import load_model, load_vec_normalize, read_run_config

    if not Path(run_dir).is_dir():
        raise UsageError(f"--policy: {run_dir} is not a folder; expected a worm-train run folder")
    run_cfg = read_run_config(run_dir)
    model = load_model(run_cfg["algo"], Path(run_dir) / model_name)
    vecnorm = None
    stats = Path(run_dir) / "vecnormalize.pkl"
    if stats.exists():
        from worm_env.vec_env import JaxVecEnv

        env = dict(run_cfg["env"])
        vecnorm = load_vec_normalize(stats, JaxVecEnv(1, **env))
        vecnorm.training = False
        vecnorm.norm_reward = False
    return run_cfg, model, vecnorm


def _check_outputs(args) -> None:
    for option, path in (("--results", args.results), ("--plot", args.plot),
                         ("--export-waveform", args.export_waveform)):
        check_output_file(path, option, args.overwrite)
    if args.export_waveform:  # the suffix worm-sim --waveform and synth --drive read
        from worm_env.waveforms import check_waveform_suffix

        check_waveform_suffix("--export-waveform", args.export_waveform)
    paths = [Path(p).resolve() for p in (args.results, args.plot, args.export_waveform) if p]
    if len(set(paths)) != len(paths):
        raise UsageError("--results, --plot and --export-waveform must name different files")


def _policy_result(args, run_cfg, model, vecnorm):
    import numpy as np

    from worm_pipe.agents.baselines import evaluate_table, evaluate_tables

    w = float(run_cfg["env"].get("regress_weight", 1.0))
    eps, machine = policy_episodes(model, run_cfg, args.episodes, args.seed, vecnorm)
    tables = [e[0] for e in eps]
    freqs = [e[1] for e in eps]
    pol = evaluate_tables(machine, np.stack(tables), freqs[0], regress_weight=w) if len(set(freqs)) == 1 else [
        evaluate_table(machine, t, f, regress_weight=w) for t, f in zip(tables, freqs, strict=True)]
    policy = summarise(pol)
    policy["closed_loop"] = {k: ci95([e[2][k] for e in eps]) for k in ("speed_m_s", "reward_speed_m_s")}
    return policy, eps, machine, tables, w


def load_row_machines(args) -> dict:
    """The machines named by --calibrated / --true, loaded (and so checked) before any evaluation."""
    from worm_env.config import load_machine

    return {name: load_machine(path) for name, path in (("calibrated", args.calibrated), ("true", args.true))
            if path is not None}


def run(args) -> int:
    _check_outputs(args)
    others = load_row_machines(args)
    import torch

    torch.set_num_threads(1)
    run_cfg, model, vecnorm = load_run(Path(args.policy), args.model)

    from worm_env.measured_run import atomic_write_text
    from worm_env.waveforms import out_of_band_fraction, save_waveform_csv
    from worm_pipe.agents.baselines import all_baselines, best_tuned

    policy, eps, machine, tables, w = _policy_result(args, run_cfg, model, vecnorm)
    freq = policy["frequency_hz"]
    baselines = all_baselines(machine, freq, regress_weight=w)
    env = run_cfg["env"]
    if args.trajopt_budget > 0 and env["action_mode"] == "waveform":
        baselines.update(reference_optimum(machine, env, eps[0][3], w, args.seed, args.trajopt_budget))
    elif args.trajopt_budget > 0:
        print("worm-eval: no trajectory optimum for a voltage-mode policy (it has no knots to search); "
              "python -m worm_pipe.benchmarks.closed_loop searches one through the command filter", file=sys.stderr)
    filt = env_command_filter(machine, env)
    if filt is not None:
        baselines["sine_tuned_filtered"] = best_tuned(machine, "sine", command_filter=filt, regress_weight=w)
    ratios = policy_ratios(policy, baselines)
    result = {"args": vars(args), "policy_run": str(args.policy), "algo": run_cfg["algo"], "episodes": args.episodes,
              "seed": args.seed, "machine": machine.name, "policy": policy, "baselines": baselines,
              "ratios": {k: r.value for k, r in ratios.items()},
              "ratio_notes": {k: r.why for k, r in ratios.items() if r.value is None},
              "waveform": {"frequency_hz": freq, "table_v": [float(v) for v in tables[0]]},
              "machines": machine_rows({"nominal": machine, **others}, tables[0], freq, w,
                                       baselines.get("sine_tuned_filtered", baselines["sine_best_tuned"]), filt),
              **band_flags(machine, {"policy": policy, **baselines})}
    policy["out_of_band_power"] = out_of_band_fraction(tables[0], freq, result["trusted_band_hz"][1])
    for name in others:
        result["machines"][name]["file"] = str(getattr(args, name))
    if not args.no_robustness:
        result["robustness"] = robustness(machine, tables[0], freq, baselines, w)
    if args.json:
        print_json(result)
    else:
        print_table(result)
    if args.results:
        atomic_write_text(args.results, json.dumps(result, indent=2))
    if args.export_waveform:
        save_waveform_csv(args.export_waveform, tables[0], 1.0 / freq)
    if args.plot:
        plot(args.plot, machine, tables[0], freq, baselines["sine_best_tuned"]["frequency_hz"])
    return 0


def env_command_filter(machine, env: dict):
    """The command filter of a policy's env (a voltage-mode policy behind `band_limit`), else None:
    its sines are then tuned as the same hold and filter pass them (`sine_tuned_filtered`, the
    `machines` rows), the sines it had the same chance as."""
    from worm_env.core import command_filter_of, make_env_params

    return command_filter_of(make_env_params(**{**env, "machine": machine, "randomise": None}).spec)


def policy_ratios(policy: dict, baselines: dict) -> dict:
    """The policy's reward speed over each reference's (`worm_env.metrics.speed_ratio`: positive pairs only)."""
    from worm_env.metrics import speed_ratio

    refs = ("sine_best_tuned", "sine_same_freq", "trajopt_optimum", "sine_tuned_filtered")
    return {f"vs_{k}": speed_ratio(policy["reward_speed_m_s"], baselines[k]["reward_speed_m_s"])
            for k in refs if k in baselines}


def band_flags(machine, drives: dict) -> dict:
    """The machine's trusted band and the drives (by name) whose frequency lies outside it."""
    from worm_env.trusted import in_band, trusted_band_hz

    band = trusted_band_hz(machine)
    return {"trusted_band_hz": [float(band[0]), float(band[1])],
            "outside_trusted_band": [k for k, d in drives.items() if not in_band(d["frequency_hz"], band)]}


def machine_rows(machines: dict, table, freq: float, w: float, nominal_sine: dict | None = None,
                 command_filter=None) -> dict:
    """Per machine (nominal, calibrated, true): the policy's drive against the sine tuned on THAT machine.

    The policy's drive is its waveform as found on the nominal machine, played open loop on each
    machine; the sine is re-tuned on each (`best_tuned`, in that machine's trusted band, through the
    policy's `command_filter` where it has one), so a row says what the policy is worth where the sine
    had the same chance. `nominal_sine` reuses the nominal machine's tuned sine already computed.
    """
    from worm_env.metrics import speed_ratio
    from worm_env.trusted import in_band, trusted_band_hz
    from worm_pipe.agents.baselines import best_tuned, evaluate_table

    rows = {}
    for name, m in machines.items():
        pol = evaluate_table(m, table, freq, regress_weight=w)
        sine = nominal_sine if name == "nominal" and nominal_sine else best_tuned(
            m, "sine", command_filter=command_filter, regress_weight=w)
        r = speed_ratio(pol["reward_speed_m_s"], sine["reward_speed_m_s"])
        band = trusted_band_hz(m)
        rows[name] = {"machine": m.name, "policy_reward_speed_m_s": pol["reward_speed_m_s"],
                      "policy_speed_m_s": pol["speed_m_s"],
                      "sine_tuned": {"frequency_hz": sine["frequency_hz"],
                                     "reward_speed_m_s": sine["reward_speed_m_s"]},
                      "ratio": r.value, "ratio_note": r.why,
                      "trusted_band_hz": [float(band[0]), float(band[1])], "policy_in_band": in_band(freq, band)}
    return rows


def robustness(machine, table, freq: float, baselines: dict, w: float) -> dict:
    """Reward speed (and speed) of the learned waveform, the sines and the optimum on perturbed machines.

    Drives are fixed as found on the nominal machine (frequencies included): how much gain survives.
    """

    from worm_env.metrics import speed_ratio
    from worm_env.waveforms import shape_table
    from worm_pipe.agents.baselines import evaluate_table

    sine = shape_table("sine", machine.flat["actuator.v_min"], machine.flat["actuator.v_max"])
    f_best = baselines["sine_best_tuned"]["frequency_hz"]
    drives = {"policy": (table, freq), "sine_same_freq": (sine, freq), "sine_best_tuned": (sine, f_best)}
    if "trajopt_optimum" in baselines:
        from worm_pipe.agents.trajopt import knots_drive

        opt = baselines["trajopt_optimum"]  # its table as the optimiser played it (the cut included)
        drives["trajopt_optimum"] = (knots_drive(machine, opt["knots"], opt["frequency_hz"], opt.get("band_hi_hz")),
                                     opt["frequency_hz"])
    out = {}
    for name, change in ROBUSTNESS.items():
        m = perturbed(machine, change)
        res = {d: evaluate_table(m, t, f, regress_weight=w) for d, (t, f) in drives.items()}
        row = {d: r["reward_speed_m_s"] for d, r in res.items()}
        row["speed_m_s"] = {d: r["speed_m_s"] for d, r in res.items()}
        r = speed_ratio(row["policy"], row["sine_best_tuned"])
        row["policy_vs_sine_best_tuned"], row["ratio_note"] = r.value, r.why
        out[name] = row
    return out


def print_table(result: dict) -> None:
    rows = [("policy", result["policy"])] + list(result["baselines"].items())
    print(f"{'drive':22s} {'freq Hz':>8s} {'speed mm/s':>11s} {'regress um/cyc':>15s} "
          f"{'reward mm/s':>12s}  95% (reward)")
    for name, r in rows:
        iv = r.get("interval95", {}).get("reward_speed_m_s")
        ivs = f"[{iv[0] * 1e3:.2f}, {iv[1] * 1e3:.2f}]" if iv else "(deterministic)"
        print(f"{name:22s} {r['frequency_hz']:8.1f} {r['speed_m_s'] * 1e3:11.2f} "
              f"{r['regress_per_cycle_m'] * 1e6:15.3f} {r['reward_speed_m_s'] * 1e3:12.2f}  {ivs}")
    from worm_env.metrics import Ratio

    notes = result.get("ratio_notes", {})
    print("ratios: " + ", ".join(f"{k} {Ratio(v, notes.get(k, ''))}" for k, v in result["ratios"].items()))
    lo, hi = result["trusted_band_hz"]
    outside = ", ".join(result["outside_trusted_band"]) or "none"
    print(f"trusted band of {result['machine']}: {lo:.0f}-{hi:.0f} Hz (worm_env.trusted); drives outside it: {outside}")
    above = [f"{name} {100 * r['out_of_band_power']:.3g} %" for name, r in rows if r.get("out_of_band_power", 0) > 1e-6]
    print(f"harmonics above {hi:.0f} Hz, where the model is not trusted (share of the swing power): "
          f"{', '.join(above) or 'none'}")
    print_machine_rows(result["machines"])
    if "robustness" in result:
        print(f"{'machine':28s} {'policy':>8s} {'sine@f':>8s} {'best sine':>10s} {'optimum':>8s} {'ratio':>6s}"
              "  (reward mm/s; speed mm/s in brackets)")
        for name, r in result["robustness"].items():
            sp = r["speed_m_s"]
            print(f"{name:28s} {r['policy'] * 1e3:8.2f} {r['sine_same_freq'] * 1e3:8.2f} "
                  f"{r['sine_best_tuned'] * 1e3:10.2f} {r.get('trajopt_optimum', float('nan')) * 1e3:8.2f} "
                  f"{_ratio_cell(r['policy_vs_sine_best_tuned']):>6s}  [{sp['policy'] * 1e3:.1f} / "
                  f"{sp['sine_same_freq'] * 1e3:.1f} / {sp['sine_best_tuned'] * 1e3:.1f}]")


def _ratio_cell(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"


def print_machine_rows(rows: dict) -> None:
    """One line per machine: the policy's drive, the sine tuned there, and their ratio (or why none)."""
    from worm_env.metrics import Ratio

    print(f"{'machine row':12s} {'policy mm/s':>12s} {'tuned sine mm/s':>16s} {'at Hz':>7s} {'band Hz':>9s}  ratio")
    for name, r in rows.items():
        s, (lo, hi) = r["sine_tuned"], r["trusted_band_hz"]
        flag = "" if r["policy_in_band"] else "  (the policy's frequency is outside this band)"
        print(f"{name:12s} {r['policy_reward_speed_m_s'] * 1e3:12.2f} {s['reward_speed_m_s'] * 1e3:16.2f} "
              f"{s['frequency_hz']:7.0f} {f'{lo:.0f}-{hi:.0f}':>9s}  {Ratio(r['ratio'], r['ratio_note'])}{flag}")


def plot(path: str, machine, table, freq: float, f_sine: float) -> None:
    """Paths (mean block position) and stack voltage: learned vs sine (the seed's Figs. 6 and 9)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from worm_env.simulate import simulate_waveform
    from worm_env.waveforms import shape_table

    sine = shape_table("sine", machine.flat["actuator.v_min"], machine.flat["actuator.v_max"])
    duration = 20e-3
    runs = {f"learned {freq:.0f} Hz": (table, freq), f"sine {freq:.0f} Hz": (sine, freq),
            f"best sine {f_sine:.0f} Hz": (sine, f_sine)}
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(8, 6.5))
    for label, (t, f) in runs.items():
        r = simulate_waveform(machine, t, f, max(3, int(round(duration * f))), samples_per_cycle=128)
        ax0.plot(r.t * 1e3, r.x.mean(axis=1) * 1e3, label=label)
        if not label.startswith("best"):
            n = 2 * 128 + 1
            ax1.plot(r.t[:n] * 1e3, r.volt[:n], label=f"{label}: stack voltage")
            ax1.plot(r.t[:n] * 1e3, r.command[:n], ls=":", color=ax1.lines[-1].get_color())
    ax0.set_xlabel("t (ms)")
    ax0.set_ylabel("mean block position (mm)")
    ax0.legend()
    ax0.set_title(f"{machine.name}: paths from rest (cf. seed Fig. 6)")
    ax1.set_xlabel("t (ms)")
    ax1.set_ylabel("voltage (V); dotted: command\n(hidden where the slew limit does not bite)")
    ax1.legend(fontsize=8)
    ax1.set_title("two periods of drive, after the slew limit (cf. seed Fig. 9)")
    fig.tight_layout()
    from worm_env.cli_common import save_figure

    save_figure(fig, path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
