"""worm-sweep: design and training studies as Ray Tune trials.

    worm-sweep configs/sweep/bristles_2x2.yaml --out out/sweep            # local embedded Ray
    worm-sweep SPEC.yaml --out DIR --address auto                         # join a running cluster
    worm-sweep SPEC.yaml --out DIR --resume                               # continue an interrupted sweep
    worm-sweep SPEC.yaml --out DIR --resume --retry-failed                # ... and run failed trials again

Writes DIR/results.csv and DIR/results.parquet (one row per trial), DIR/best_machine.yaml and
DIR/best_drive.csv, DIR/heatmap.png (2-D grids), DIR/pareto.png, DIR/summary.json, the resolved
SPEC DIR/sweep_spec.yaml, Tune's experiment DIR/tune/ and the per-trial markers DIR/trials/.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import time
from pathlib import Path

import yaml

OURS = ("sweep_spec.yaml", "tune", "trials", "results.csv", "results.parquet", "summary.json", "best_machine.yaml",
        "best_drive.csv", "heatmap.png", "pareto.png")
EXPERIMENT = "tune"
ASHA_MAX_T = 1000  # reports per trial at most (ASHA's top rung); SB3 trials report ~8 times


def UsageError(message: str) -> Exception:  # noqa: N802 (raised like a class)
    """Bad input: one line, exit 2 (`worm_env.errors.InputError`, imported late: worm_env starts JAX,
    and `--help` must not wait for it)."""
    from worm_env.errors import InputError

    return InputError(message)


def ray_address(text: str) -> str:
    """An argparse `type` for `--address`: the forms `ray.init` takes, checked before Ray starts (it
    raised ValueError with a traceback on anything else)."""
    import re

    if text in ("auto", "local") or re.fullmatch(r"(ray://)?[A-Za-z0-9_.\-\[\]:]*[A-Za-z0-9_.\-\]]:\d{1,5}", text):
        return text
    raise argparse.ArgumentTypeError(f"expected 'auto', 'HOST:PORT' or 'ray://HOST:PORT', got {text!r}")


ray_address.__name__ = "address"


def parse_args(argv=None) -> argparse.Namespace:
    from worm_env.cli_common import Parser, add_common_flags, path_arg, positive
    from worm_env.resources import shipped_names

    ap = Parser(prog="worm-sweep", description=__doc__.split("\n")[0])
    ap.add_argument("spec", help=f"the SPEC YAML, or a shipped SPEC by name ({', '.join(shipped_names('sweep'))}; "
                    "their files are in configs/sweep/)")
    ap.add_argument("--out", required=True, type=path_arg, help="output folder (refused if it holds another sweep)")
    ap.add_argument("--address", type=ray_address, default=None,
                    help="join a Ray cluster: 'auto' (this node's cluster), 'HOST:PORT' or 'ray://HOST:10001' "
                    "(default: local Ray)")
    ap.add_argument("--num-cpus", type=positive(int), default=None, help="CPUs of the local Ray (default: all cores)")
    ap.add_argument("--max-concurrent", type=positive(int), default=None,
                    help="trials at once at most (default: as CPUs allow)")
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--resume", action="store_true", help="continue the sweep in --out; finished trials are kept")
    group.add_argument("--overwrite", action="store_true", help="delete the sweep in --out and start over")
    ap.add_argument("--retry-failed", action="store_true", help="with --resume: run the failed trials again")
    add_common_flags(ap)  # -v, --json, --no-progress
    return ap.parse_args(argv)


def main(argv=None) -> int:
    from worm_env.cli_common import enable_compile_cache, run_main

    try:
        args = parse_args(argv)
    except SystemExit as exc:  # --help, or a one-line argparse error (exit 2)
        return exc.code if isinstance(exc.code, int) else 2
    enable_compile_cache()  # the trials of one sweep compile the same programs (worm_env.compile_cache)
    return run_main("worm-sweep", lambda: run(args))


def prepare_out(out: Path, resolved: dict, resume: bool, overwrite: bool) -> None:
    """Check DIR (writes nothing): a resume needs the same SPEC there; a new sweep an empty DIR (or --overwrite)."""
    saved = out / "sweep_spec.yaml"
    if resume:
        if not saved.exists():
            raise UsageError(f"--resume: {out} holds no sweep ({saved.name} is missing)")
        from worm_env.files import load_yaml

        if load_yaml(saved, "sweep SPEC", UsageError) != resolved:
            raise UsageError(f"--resume: {saved} is another SPEC than the one given; resume with that SPEC "
                             "or start over with --overwrite")
        return
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} is a file")
    from worm_env.cli_common import check_folder_creatable

    check_folder_creatable(out, "--out")  # a file on the way, or no write permission: one line, before Ray starts
    if out.exists() and any(out.iterdir()):
        if not saved.exists():  # someone else's folder: neither flag may touch it
            flag = "--overwrite" if overwrite else "--out"
            raise UsageError(f"{flag}: {out} is not empty and holds no sweep ({saved.name} is missing); "
                             "choose a new or empty folder")
        if not overwrite:
            raise UsageError(f"--out: {out} is not empty: it holds a sweep; --resume continues the sweep there, "
                             "--overwrite starts over")


def start_out(out: Path, resolved: dict, resume: bool, overwrite: bool) -> None:
    """Clear our files (with --overwrite) and write the resolved SPEC: DIR now holds this sweep."""
    if resume:
        return
    if overwrite:
        for name in OURS:
            path = out / name
            shutil.rmtree(path) if path.is_dir() else path.unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep_spec.yaml").write_text(yaml.safe_dump(resolved, sort_keys=False), encoding="utf-8")


PROBE_S = 5.0  # s: how long `--address HOST:PORT` may take to answer a TCP connection


def probe_address(address: str, timeout_s: float = PROBE_S) -> None:
    """Refuse a HOST:PORT where nothing accepts a connection. Why: `ray.init` waits on its own
    GCS timeout there (over 2 minutes, measured) before it says so; 'auto' and 'local' pass."""
    import socket

    if address in ("auto", "local"):
        return
    host, port = address.removeprefix("ray://").rsplit(":", 1)
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:  # refused, unreachable, unknown host, or no answer within timeout_s
        reason = f"no answer within {timeout_s:g} s" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise UsageError(f"--address {address}: nothing accepts a connection there ({reason}); "
                         "is the Ray head running (`ray start --head`)?") from None


def start_ray(address: str | None, num_cpus: int | None) -> None:
    """Local embedded Ray (no server to start), or a connection to a running cluster."""
    import ray

    quiet = {"logging_level": logging.ERROR, "log_to_driver": False}
    if address:
        probe_address(address)
        try:
            ray.init(address=address, **quiet)
        except (ConnectionError, TimeoutError, ValueError, RuntimeError) as exc:  # no cluster there
            from worm_env.errors import one_line

            raise UsageError(f"--address {address}: cannot join a Ray cluster: {one_line(exc)}") from None
    else:
        ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False, **quiet)


def check_fits(resources: dict, address: str | None) -> None:
    """A trial that asks for more than the local Ray has would wait forever: refuse it now."""
    import ray

    have = ray.cluster_resources()
    for key, name in (("cpu", "CPU"), ("gpu", "GPU")):
        if address is None and resources[key] > have.get(name, 0):
            raise UsageError(f"resources.{key}: a trial asks for {resources[key]:g} {name}, local Ray has "
                             f"{have.get(name, 0):g} (set --num-cpus, or lower resources.{key})")


def make_tuner(spec, out: Path, args: argparse.Namespace):
    """A Tuner for the SPEC, or the one restored from DIR/tune (finished trials kept, errored ones not rerun)."""
    from ray import tune

    from worm_pipe.sweep.progress import Progress
    from worm_pipe.sweep.spec import tune_space
    from worm_pipe.sweep.trial import run_trial

    trainable = tune.with_resources(
        tune.with_parameters(run_trial, spec=spec.resolved(), out_dir=str(out), retry_failed=args.retry_failed),
        {"cpu": spec.resources["cpu"], "gpu": spec.resources["gpu"]})
    space = tune_space(spec)
    path = str(out / EXPERIMENT)
    if args.resume and tune.Tuner.can_restore(path):
        return tune.Tuner.restore(path, trainable, resume_unfinished=True, resume_errored=False,
                                  restart_errored=args.retry_failed, param_space=space)
    tune_config = tune.TuneConfig(metric=spec.metric, mode=spec.mode, search_alg=_searcher(spec),
                                  scheduler=_scheduler(spec), max_concurrent_trials=args.max_concurrent,
                                  reuse_actors=True,  # a trial's process (JAX imported, jit warm) serves the next
                                  num_samples=spec.num_samples * (len(spec.seeds) if spec.search == "optuna" else 1))
    bar = Progress(spec.trials_total, spec.metric, spec.mode, enabled=not args.no_progress)
    run_config = tune.RunConfig(name=EXPERIMENT, storage_path=str(out), verbose=0, callbacks=[bar],
                                failure_config=tune.FailureConfig(max_failures=0, fail_fast=False))
    return tune.Tuner(trainable, param_space=space, tune_config=tune_config, run_config=run_config)


def _searcher(spec):
    if spec.search != "optuna":
        return None
    import optuna
    from ray.tune.search import Repeater
    from ray.tune.search.optuna import OptunaSearch

    optuna.logging.set_verbosity(optuna.logging.WARNING)  # one line per trial would break the progress bar
    searcher = OptunaSearch(seed=spec.seeds[0])
    return Repeater(searcher, repeat=len(spec.seeds)) if len(spec.seeds) > 1 else searcher


def _scheduler(spec):
    if spec.early_stopping is None:
        return None
    from ray.tune.schedulers import ASHAScheduler

    return ASHAScheduler(time_attr="training_iteration", max_t=ASHA_MAX_T, **spec.early_stopping)


def write_outputs(spec, out: Path, results) -> dict:
    """Table, best machine and drive, plots and summary.json; returns the summary."""
    from worm_pipe.sweep import results as res

    table = res.build_table(spec, out, results)
    res.write_table(table, out)
    best = res.best_row(table, spec.metric, spec.mode)
    files = {"table": "results.csv", "parquet": "results.parquet"}
    if best is not None:
        files.update(res.write_best(spec, out, best))
    if res.plot_heatmap(spec, table, out / "heatmap.png"):
        files["heatmap"] = "heatmap.png"
    if res.plot_pareto(spec, table, out / "pareto.png"):
        files["pareto"] = "pareto.png"
    info = res.summary(spec, table, best, files)
    res.write_summary(out, info)
    return info


def run(args: argparse.Namespace) -> int:
    from worm_pipe.sweep.spec import load_spec

    for name, value in (("--num-cpus", args.num_cpus), ("--max-concurrent", args.max_concurrent)):
        if value is not None and value < 1:
            raise UsageError(f"{name} must be positive, got {value}")
    if args.retry_failed and not args.resume:
        raise UsageError("--retry-failed goes with --resume")
    spec = load_spec(args.spec)
    out = Path(args.out).resolve()
    prepare_out(out, spec.resolved(), args.resume, args.overwrite)
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "1")  # snapshot the experiment often: resume loses little
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # the legacy output obeys verbose=0: our bar is the display
    # Ctrl-C / SIGTERM: Tune's own SIGINT handler ends the run quietly and fit() returns as if done (the
    # table was then built from trials that never wrote their config: a traceback, exit 1); with it off,
    # the signal is run_main's KeyboardInterrupt, one line and exit 130, and the state saved each
    # second above is what --resume continues from
    os.environ.setdefault("TUNE_DISABLE_SIGINT_HANDLER", "1")
    import ray

    t0 = time.perf_counter()
    start_ray(args.address, args.num_cpus)
    from worm_env.cli_common import reclaim_interrupts

    reclaim_interrupts()  # ray.init took SIGTERM over: a crash dump and exit 1 (a new-user pass)
    try:
        check_fits(spec.resources, args.address)
        start_out(out, spec.resolved(), args.resume, args.overwrite)
        tuner = make_tuner(spec, out, args)
        info = write_outputs(spec, out, tuner.fit())
    finally:
        ray.shutdown()
    best = info["best"]
    line = f"worm-sweep: {info['trials']} trials ({info['ok']} ok, {info['error']} failed) in " \
           f"{time.perf_counter() - t0:.1f} s; results in {out / 'results.csv'}"
    if best is not None:
        line += f"; best {spec.metric} = {best[spec.metric]:.6g} (trial {best['trial_id']})"
    if args.json:
        from worm_env.cli_common import print_json

        print(line, file=sys.stderr)
        print_json({"trials": info["trials"], "ok": info["ok"], "failed": info["error"],
                    "results": str(out / "results.csv"),
                    "best": None if best is None else {k: best[k] for k in ("trial_id", spec.metric) if k in best}})
    else:
        print(line)
    return 0 if info["ok"] or info["early_stopped"] else 1


if __name__ == "__main__":
    sys.exit(main())
