"""`hopper-mjx` command line: train from a JSON config, redraw a learning curve, evaluate a policy.

Exit codes: 0 success, 2 bad input (config, arguments, an output folder that holds a user's files or is
being written by another process, unreadable checkpoints), 130 stopped by Ctrl-C or SIGTERM after a
checkpoint, 1 a file the disk refused to write or read (the line names it and the OS's reason), or
anything unexpected.
The config is validated, and the output folder checked, before JAX initialises or anything is written;
`--dry-run` stops there.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from hopper_mjx import __version__, distributed, files
from hopper_mjx import config as config_lib
from hopper_mjx.lock import LockedError
from hopper_mjx.run_folder import RunError
from hopper_mjx.train import TrainingInterrupted


class UsageError(Exception):
    """Bad input from the user: reported in one line, exit code 2."""


CACHE_ENV = "HOPPER_MJX_CACHE"
"""Environment variable naming the compilation cache folder; `off` disables the cache."""

QUIET_COLLECTIVES = "--xla_cpu_collective_call_warn_stuck_timeout_seconds=86400"
"""Each CPU device runs its own episode loop, so at the end of a rollout one device may wait for
another for a minute; XLA would print a "may be stuck" error every 10 s of such a wait."""


def compilation_cache_dir() -> Path | None:
    """Where compiled programs are kept between runs: `$HOPPER_MJX_CACHE`, else
    `$XDG_CACHE_HOME/hopper-mjx/xla` (`~/.cache/hopper-mjx/xla`); None when set to `off`."""
    named = os.environ.get(CACHE_ENV)
    if named == "off":
        return None
    if named:
        return Path(named)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "hopper-mjx" / "xla"


def prepare_jax(num_devices: int | str | None = None) -> None:
    """Before JAX starts: JAX's persistent compilation cache, so that a second run of the same shapes
    skips XLA's compile (tens of seconds for an ARS iteration), and no stuck-collective warnings.
    Scripts that start JAX themselves (`experiments/`) also pass `num_devices` ("all" or a count):
    that many CPU cores become JAX devices, as a `hopper-mjx` command's would."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "collective_call_warn_stuck" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {QUIET_COLLECTIVES}".strip()
    if num_devices is not None:
        _configure_devices(num_devices)
    folder = compilation_cache_dir()
    if folder is None:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _configure_devices(num_devices: int | str) -> None:
    """Expose the CPU cores this process may use as JAX devices before JAX initialises its backend.

    JAX on the CPU runs one small computation on one core; as separate devices, the cores each take a
    share of the rollouts. On a GPU machine this only changes the (unused) CPU backend.
    """
    import jax

    count = distributed.available_cores() if num_devices == "all" else int(num_devices)
    # If JAX already started in this process (a notebook, a test), it keeps its devices.
    with contextlib.suppress(RuntimeError):
        jax.config.update("jax_num_cpu_devices", count)


def _start_jax(cfg: config_lib.TrainConfig) -> None:
    """Join a multi-process run (each process keeps JAX's own device count: its GPUs, or
    JAX_NUM_CPU_DEVICES CPU devices), or make this machine's CPU cores the JAX devices."""
    if cfg.runtime.distributed:
        distributed.initialize()
    else:
        _configure_devices(cfg.runtime.num_devices)


def _check_device_count(num_devices: int | str) -> None:
    import jax

    if num_devices != "all" and int(num_devices) > len(jax.devices()):
        raise config_lib.ConfigError(
            f"runtime.num_devices: {num_devices} requested, {len(jax.devices())} JAX devices exist"
        )


def say(line: str) -> None:
    """One status line of a command on stderr, flushed (a log file shows it at once)."""
    print(f"hopper-mjx: {line}", file=sys.stderr, flush=True)


class Progress:
    """A one-line progress bar on a terminal, redrawn every iteration; elsewhere (logs, CI) a plain
    line after the first iteration, then at the first iteration end PLAIN_EVERY_S after the line
    before, and at the last iteration.

    It shows the time elapsed rather than an estimate of the time left: iterations grow from about a
    second to tens of seconds as episodes lengthen, and `stop_when_solved` may end the run long before
    its iteration budget, so no extrapolation from the iterations so far would be honest."""

    PLAIN_EVERY_S = 10.0

    def __init__(self, stream=sys.stderr):
        self.stream = stream
        self.tty = stream.isatty()
        self.longest = 0.0
        self.t0 = time.perf_counter()
        self.last_line: float | None = None
        self.evaluation = ""
        self.open_line = False

    def __call__(self, row: dict, cfg: config_lib.TrainConfig) -> None:
        self.longest = max(self.longest, row["training/max_length_s"])
        it, total = row["iteration"], cfg.iterations
        if "eval/mean_length_s" in row:
            returned = f", return {row['eval/mean_return']:.0f}" if "eval/mean_return" in row else ""
            length, success = row["eval/mean_length_s"], row["eval/success"]
            self.evaluation = f" | eval (it {it}) {length:.2f}s, {success:.0%} stand{returned}"
        now = time.perf_counter()
        bar = "#" * int(20 * it / total)
        text = (
            f"[{bar:<20}] it {it}/{total} | episodes {row['episodes']} | rollouts mean "
            f"{row['training/mean_length_s']:.2f}s, longest so far {self.longest:.2f}s{self.evaluation} | "
            f"{row['machine/steps_per_s'] / 1e3:.0f}k steps/s | {now - self.t0:.0f}s"
        )
        if self.tty:
            self.stream.write("\r" + text + "\033[K")
            self.open_line = True
        elif self.last_line is None or now - self.last_line >= self.PLAIN_EVERY_S or it == total:
            self.stream.write(text + "\n")
            self.last_line = now
        self.stream.flush()

    def finish(self) -> None:
        """End the bar's line, so that what is printed next starts on a line of its own."""
        if self.open_line:
            self.stream.write("\n")
            self.stream.flush()
            self.open_line = False


def _cmd_train(args: argparse.Namespace) -> None:
    from hopper_mjx.run_folder import RunFolder, check_folder

    cfg = config_lib.load(args.config)
    out = Path(args.out)
    mode = "resume" if args.resume else "overwrite" if args.overwrite else "new"
    check_folder(out, mode)
    if not (args.dry_run and cfg.runtime.distributed):  # a dry run does not wait for the other processes
        _start_jax(cfg)
        _check_device_count(cfg.runtime.num_devices)
    if cfg.start_from is not None:  # checked before a dry run's output or --overwrite's deletion
        from hopper_mjx.env import HopperEnv
        from hopper_mjx.warm_start import read_start

        read_start(cfg, HopperEnv(cfg.env))
    if args.dry_run:
        print(config_lib.to_json(cfg), end="")
        return
    doing = {"new": "a new run", "resume": "resuming", "overwrite": "replacing the run"}[mode]
    say(
        f"training {args.config} into {out} ({doing}): {cfg.iterations} iterations of "
        f"{2 * cfg.ars.num_directions} rollouts, an evaluation every {cfg.evaluation.every} iterations"
    )

    from hopper_mjx.train import train

    folder = RunFolder(out)
    with folder.writing():
        if args.overwrite and distributed.is_primary():
            check_folder(out, mode)  # again, now that no other process can write it
            say(f"--overwrite: deleting the run's files in {out}")
            folder.clear()
        distributed.barrier("old run removed")
        progress = Progress() if distributed.is_primary() else None
        try:
            rows = train(cfg, out, resume=args.resume, progress=progress, status=say if progress else None)
        finally:
            if progress is not None:
                progress.finish()
    if not distributed.is_primary():
        return
    last = rows[-1]
    print(
        f"done: {last['episodes']} episodes, {last['machine/wall_s']:.0f} s; final eval "
        f"{last.get('eval/mean_length_s', float('nan')):.2f} s mean, {last.get('eval/success', 0):.0%} of "
        f"{cfg.evaluation.episodes} episodes reach the horizon; outputs in {out}"
    )


def _cmd_plot(args: argparse.Namespace) -> None:
    from hopper_mjx.plots import plot_learning_curve
    from hopper_mjx.run_folder import read_metrics

    runs, labels = [], []
    horizon_s = None
    for run in args.runs:
        rows = read_metrics(Path(run) / "metrics.jsonl")
        if not rows:
            raise UsageError(f"{run}: no metrics.jsonl with rows")
        cfg = config_lib.load(Path(run) / "config.json")
        horizon_s = cfg.env.horizon_s()
        runs.append(rows)
        labels.append(Path(run).name)
    if args.out is None:  # the run's own figure
        out = Path(args.runs[0]) / "learning_curve.png"
        files.write_with(out, lambda tmp: plot_learning_curve(runs, tmp, horizon_s, labels=labels))
    else:
        named = Path(args.out)
        out = files.Outputs(named.parent).write(
            named.name, lambda tmp: plot_learning_curve(runs, tmp, horizon_s, labels=labels)
        )
    print(f"wrote {out}")


def _print_table(rows: list[dict]) -> None:
    """Aligned columns, floats to 4 significant digits: readable in a terminal and in a log."""
    cells = [[f"{v:.4g}" if isinstance(v, float) else str(v) for v in r.values()] for r in rows]
    header = list(rows[0])
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(header)]
    for line in (header, *cells):
        print("  ".join(c.rjust(w) for c, w in zip(line, widths, strict=True)))


COLD_EVALUATOR = "about 30-60 s on a 2-core CPU"
"""How long the first compile of an evaluation batch takes; each experiment's batch size compiles once
and is kept in the cache. Measured on the 2-core machine of the docs' timings (2026-12-22, 4d1d151,
`--episodes 2 --controllers policy`, an empty cache, then the same command warm): heights 63 s cold
against 20 s warm, frequency 49 s against 11 s, so 38-43 s of tracing and compiling."""


def _evaluation_message(name: str, engine: str, evaluator: Any) -> str:
    if engine == "native":
        return f"{name} on native MuJoCo (float64, {evaluator.workers} process(es)); nothing to compile"
    cache = compilation_cache_dir()
    kept = f"kept in {cache}, seconds the next time" if cache else "the compilation cache is off"
    return f"{name} on MJX: compiling its batch of episodes, {COLD_EVALUATOR} the first time ({kept})"


@contextlib.contextmanager
def _progress_lines(name: str, evaluator: Any, every_s: float = Progress.PLAIN_EVERY_S):
    """A line every `every_s` while an experiment runs: an evaluation is a few long batches, the first
    of them compiled first, and would otherwise print nothing for minutes."""
    t0, finished = time.perf_counter(), threading.Event()
    before = evaluator.episodes_done

    def tick() -> None:
        while not finished.wait(every_s):
            done = evaluator.episodes_done - before
            first = "running" if evaluator.engine == "native" else "compiling and running"
            doing = f"{first} its first batch" if done == 0 else f"{done} episodes finished"
            say(f"{name}: {time.perf_counter() - t0:.0f} s, {doing}")

    threading.Thread(target=tick, daemon=True).start()
    try:
        yield
    finally:
        finished.set()


def _cmd_evaluate(args: argparse.Namespace) -> None:
    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes: must be at least 1, got {args.episodes}")
    if args.horizon_steps is not None and args.horizon_steps < 1:
        raise UsageError(f"--horizon-steps: must be at least 1, got {args.horizon_steps}")
    from hopper_mjx.policy import PolicyFileError, load_policy

    try:
        policy, raw = load_policy(args.policy)
    except PolicyFileError as err:
        raise UsageError(str(err)) from None
    try:
        env_params = config_lib.from_dict(raw).env
    except config_lib.ConfigError as err:
        raise UsageError(f"{args.policy}: the config stored in the policy file is invalid: {err}") from None
    _configure_devices("all")
    from hopper_mjx import evaluate as ev

    out = Path(args.out)
    task = env_params.task.name
    if args.experiment == "all":
        names = [n for n, e in ev.EXPERIMENTS.items() if e.task in (None, task)]
    else:
        names = [args.experiment]
        try:
            ev.check_controllers(args.experiment, args.controllers)
        except ValueError as err:
            raise UsageError(f"--controllers: {err}") from None
        needs = ev.EXPERIMENTS[args.experiment].task
        if needs not in (None, task):
            raise UsageError(
                f"--experiment {args.experiment}: needs a policy of the {needs} task; "
                f"{args.policy} is of the {task} task"
            )
    for name in names:
        experiment = ev.EXPERIMENTS[name]
        horizon = args.horizon_steps or experiment.horizon_steps or env_params.horizon_steps
        evaluator = ev.build_evaluator(dataclasses.replace(env_params, horizon_steps=horizon), args.engine)
        say(_evaluation_message(name, args.engine, evaluator))
        t0 = time.perf_counter()
        controllers = args.controllers if experiment.takes_controllers else None
        with _progress_lines(name, evaluator):
            table = ev.run_experiment(name, evaluator, policy, out, args.episodes, args.seed, controllers)
        print(
            f"{name} ({args.engine}): {time.perf_counter() - t0:.0f} s, horizon {evaluator.horizon_s:g} s, "
            f"outputs in {out}"
        )
        _print_table(table)
        if experiment.breaking_column is not None:
            column = experiment.breaking_column
            for ctrl, point in ev.breaking_points(table, column).items():
                up, below = point["last_all_success"], point["first_below_half"]
                reach = f"all reach the horizon up to {column} {up}" if up is not None else "never all"
                fall = f"fewer than half from {below}" if below is not None else "never fewer than half"
                print(f"  {ctrl}: {reach}, {fall}")


def _cmd_view(args: argparse.Namespace) -> None:
    from hopper_mjx.policy import PolicyFileError
    from hopper_mjx.viewer import watch

    if args.seconds is not None and args.seconds <= 0:
        raise UsageError(f"--seconds: must be positive, got {args.seconds}")
    if args.hold < 1:
        raise UsageError(f"--hold: must be at least 1, got {args.hold}")
    command = None
    if args.command is not None:
        if len(args.command) not in (1, 3) or args.command[0] < 0.0:
            raise UsageError(f"--command: an apex >= 0 (mm), then optionally dx dy (mm), got {args.command}")
        command = tuple(v / 1e3 for v in (*args.command, 0.0, 0.0)[:3])
    try:
        stood, video = watch(args.policy, args.seed, args.seconds, args.hold, args.record, command=command)
    except PolicyFileError as err:
        raise UsageError(str(err)) from None
    except ValueError as err:
        raise UsageError(f"--command: {err}") from None
    where = f"; video in {video}" if video else ""
    decides = f"deciding every {args.hold} control steps"
    print(f"the policy stood {stood:.2f} s (seed {args.seed}, {decides}){where}")


def _cmd_export(args: argparse.Namespace) -> None:

    run = Path(args.run)
    if not (run / "config.json").exists():
        raise UsageError(f"{run}: holds no run (no config.json)")
    cfg = config_lib.load(run / "config.json")
    _start_jax(dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, distributed=False)))
    from hopper_mjx.train import export_run

    step = export_run(run)
    print(f"wrote {run / 'policy_final.npz'} and {run / 'policy_best.npz'} from checkpoint {step}")


def _cmd_sweep(args: argparse.Namespace) -> None:
    from hopper_mjx.sweep import check_sweep_folder, in_shard, parse_shard, plan, run_sweep

    runs, _ = plan(args.sweep)
    index, count = parse_shard(args.shard)
    check_sweep_folder(Path(args.out))
    if args.dry_run:
        for _, (name, _, _) in in_shard(runs, (index, count)):
            print(Path(args.out) / name)
        return
    if any(cfg.runtime.distributed for _, _, cfg in runs):
        raise UsageError(f"{args.sweep}: a sweep runs in one process; `distributed` is for `train`")
    wanted = max((cfg.runtime.num_devices for _, _, cfg in runs), key=lambda n: 1 << 30 if n == "all" else n)
    _configure_devices(wanted)
    _check_device_count(wanted)
    from hopper_mjx.train import train

    def train_with_progress(cfg, out, resume=False):
        progress = Progress()
        try:
            return train(cfg, out, resume=resume, progress=progress, status=say)
        finally:
            progress.finish()

    table = run_sweep(args.sweep, args.out, train_with_progress, shard=(index, count))
    shard = f"shard {index}/{count} done" if count > 1 else "done"
    print(f"{shard}: {len(table)} of {len(runs)} runs finished; summary in {Path(args.out) / 'summary.md'}")


def _cmd_report(args: argparse.Namespace) -> None:
    from hopper_mjx import report

    code = report.main([*(["--check"] if args.check else []), *(["--root", args.root] if args.root else [])])
    if code:
        raise SystemExit(code)


def build_parser() -> argparse.ArgumentParser:
    from hopper_mjx import evaluate as ev

    parser = argparse.ArgumentParser(prog="hopper-mjx", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"hopper-mjx {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("train", help="train a linear policy with ARS")
    p.add_argument("--config", required=True, help="JSON config file (see experiments/configs)")
    p.add_argument("--out", required=True, help="run folder for metrics, checkpoints and policies")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", help="continue the run in --out")
    mode.add_argument(
        "--overwrite",
        action="store_true",
        help="delete the run's own files in --out and start over (a folder holding other files is refused)",
    )
    p.add_argument("--dry-run", action="store_true", help="check the config and --out, print the config")
    p.set_defaults(func=_cmd_train)
    p = sub.add_parser("plot", help="redraw the learning curve of one or more runs")
    p.add_argument("runs", nargs="+", help="run folders")
    p.add_argument("--out", help="PNG path (default: RUN/learning_curve.png)")
    p.set_defaults(func=_cmd_plot)
    p = sub.add_parser("export", help="write a run's policy files from its newest checkpoint")
    p.add_argument("run", help="run folder")
    p.set_defaults(func=_cmd_export)
    p = sub.add_parser("view", help="watch a policy in MuJoCo's viewer, or record it to an MP4")
    p.add_argument("--policy", required=True, help="policy file (.npz), e.g. policies/paper.npz")
    p.add_argument("--seed", type=int, default=0, help="seed of the start (as in evaluate)")
    p.add_argument("--seconds", type=float, help="shorter than the task's horizon")
    p.add_argument("--hold", type=int, default=1, help="decide every k-th control step, hold between")
    p.add_argument("--record", metavar="FILE.mp4", help="render offscreen to this MP4 instead of a window")
    p.add_argument(
        "--command",
        type=float,
        nargs="+",
        metavar="MM",
        help="a hop policy's every command: apex, then optionally dx dy in the heading axes (mm); "
        "default: commands drawn as in training",
    )
    p.set_defaults(func=_cmd_view)
    p = sub.add_parser("sweep", help="train every combination of a sweep file (skips finished runs)")
    p.add_argument("sweep", help="sweep JSON file (see experiments/sweeps)")
    p.add_argument("--out", required=True, help="folder for the runs and the summary")
    p.add_argument("--dry-run", action="store_true", help="check every run's config, list the runs")
    p.add_argument(
        "--shard",
        metavar="I/N",
        help="train runs I, I+N, I+2N, ... only (0 <= I < N); default: a SLURM array job's index "
        "(SLURM_ARRAY_TASK_ID), else the whole sweep",
    )
    p.set_defaults(func=_cmd_sweep)
    p = sub.add_parser("evaluate", help="run the paper's evaluations of a policy file")
    p.add_argument("--policy", required=True, help="policy file (.npz), e.g. runs/paper/policy_best.npz")
    p.add_argument(
        "--experiment",
        required=True,
        choices=(*ev.EXPERIMENTS, "all"),
        help="which evaluation (see hopper_mjx/evaluate/experiments.py)",
    )
    p.add_argument("--out", required=True, help="folder for the figures and tables")
    p.add_argument(
        "--episodes",
        type=int,
        help="seeded episodes per condition (default 10; long: 4; frames: 1; hop: 100 sequences per cell)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes' starts")
    p.add_argument(
        "--engine",
        choices=ev.ENGINES,
        default="mjx",
        help="mjx (float32, batched) or native MuJoCo C (float64, one episode per core)",
    )
    p.add_argument(
        "--horizon-steps",
        type=int,
        help="episode horizon in simulation steps (default: the policy's task; long: 600000)",
    )
    p.add_argument(
        "--controllers",
        nargs="+",
        choices=ev.CONTROLLERS,
        help="which controllers the sweeps run (default: each sweep's own, e.g. policy lqr zero for "
        "heights); `--controllers policy` skips the baselines",
    )
    p.set_defaults(func=_cmd_evaluate)
    p = sub.add_parser("report", help="render the docs' results tables from docs/results/")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 naming the pages that differ")
    p.add_argument("--root", help="the checkout whose pages to render (default: the installed one)")
    p.set_defaults(func=_cmd_report)
    return parser


class _StderrHandler(logging.Handler):
    """Writes to whatever sys.stderr is when a record arrives (a notebook's or a test's capture)."""

    def emit(self, record: logging.LogRecord) -> None:
        print(self.format(record), file=sys.stderr)


def _show_warnings() -> None:
    """The package's warnings (e.g. a checkpoint skipped on resume) as one stderr line each; orbax's own
    log lines about a damaged checkpoint are silenced, since the warning or error states the reason."""
    logging.getLogger("absl").setLevel(logging.CRITICAL)
    logger = logging.getLogger("hopper_mjx")
    if not any(isinstance(h, _StderrHandler) for h in logger.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("hopper-mjx: warning: %(message)s"))
        logger.addHandler(handler)
        logger.setLevel(logging.WARNING)
        logger.propagate = False  # absl gives the root logger a handler of its own: no second copy


def _resume_hint(args: argparse.Namespace) -> str:
    if args.command == "sweep":
        return f"hopper-mjx sweep {args.sweep} --out {args.out}"
    return f"hopper-mjx train --config {args.config} --out {args.out} --resume"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _show_warnings()
    prepare_jax()
    try:
        args.func(args)
    except config_lib.ConfigError as err:
        print(f"hopper-mjx: config error: {err}", file=sys.stderr)
        return 2
    except (UsageError, RunError, LockedError) as err:
        print(f"hopper-mjx: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # the disk refused a write (full, read-only, no permission): say which file
        where = f"{err.filename}: " if err.filename else ""
        print(f"hopper-mjx: {where}{err.strerror or err}", file=sys.stderr)
        return 1
    except TrainingInterrupted as err:
        print(f"hopper-mjx: {err}; continue with: {_resume_hint(args)}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        resumable = args.command in ("train", "sweep")
        hint = f"; continue from the last checkpoint with: {_resume_hint(args)}" if resumable else ""
        print(f"hopper-mjx: interrupted{hint}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
