"""Training: the ARS loop (`iterate`, storage-free) and a run on disk around it (`train`).

`iterate` yields one metrics row per ARS iteration, with the state after it; it evaluates the noiseless
policy every `evaluation.every` iterations and stops at the iteration budget or when
`evaluation.stop_when_solved` consecutive evaluations met config.SOLVED_SUCCESS. `train` adds what a
run on disk needs (`hopper_mjx.run_folder`): config and metrics files, orbax checkpoints, the best and
final policies, resuming, and stopping cleanly on a signal. A run starts from W = 0, or from the
policy file that `TrainConfig.start_from` names (hopper_mjx.warm_start).

Resuming restores the newest checkpoint that reads back whole, drops metric rows written after it, and
continues: because all randomness flows from the checkpointed RNG state and the seed, the resumed run
reproduces the uninterrupted one's metrics exactly (apart from the `machine/` columns) on the same
device layout; on another (config.LAYOUT_KEYS may change on resume) it agrees to float32 rounding.

A metrics row holds the counters `iteration` and `episodes` and three groups of keys: `training/`
(the perturbed rollouts of the iteration), `eval/` (the noiseless policy, on evaluation iterations
only) and `machine/` (timings, and the steps computed, which depend on the device layout: each device's
loop stops on its own). Only the machine's may differ between identical runs.

SIGINT (Ctrl-C) and SIGTERM (`kill`, a cluster's preemption) stop the run at the end of the iteration in
progress, after writing a checkpoint and both policies (marked unfinished); `train` then raises
`TrainingInterrupted`. A second Ctrl-C interrupts at once, losing at most the iterations since the last
checkpoint.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import functools
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hopper_mjx import config as config_lib
from hopper_mjx import distributed, programs
from hopper_mjx.ars import ARS, ARSState
from hopper_mjx.conditions import ConditionRanges
from hopper_mjx.config import ARSConfig, PolicyConfig, TrainConfig
from hopper_mjx.env import EnvParams, HopperEnv
from hopper_mjx.policy import LinearPolicy
from hopper_mjx.rollout import device_mesh, make_evaluator
from hopper_mjx.run_folder import Row, RunError, RunFolder, read_metrics
from hopper_mjx.warm_start import Start, read_start

MACHINE = "machine/"
"""Prefix of the metric keys that measure the machine, not the learning (see the module docstring)."""


class TrainingInterrupted(Exception):
    """Training stopped on a signal after checkpointing `iteration`; `--resume` continues from there."""

    def __init__(self, iteration: int, signal_name: str | None):
        source = signal_name or "a signal to another process of the run"
        super().__init__(f"{source}: stopped after iteration {iteration}, checkpoint written")
        self.iteration, self.signal_name = iteration, signal_name


@contextlib.contextmanager
def _stop_requests() -> Iterator[list[str]]:
    """Collect SIGINT / SIGTERM as a request to stop at the next iteration boundary (the list fills
    with the signal's name); a second SIGINT raises KeyboardInterrupt at once. Signal handlers can only
    be installed from the main thread; elsewhere the signals keep their usual effect."""
    requested: list[str] = []
    if threading.current_thread() is not threading.main_thread():
        yield requested
        return

    def handler(signum: int, frame: Any) -> None:
        if requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        requested.append(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield requested
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def build(cfg: TrainConfig) -> tuple[HopperEnv, ARS, Callable[..., jax.Array]]:
    """Environment, ARS and evaluator for a config, built once per process: runs that differ only in
    seed or bookkeeping (a resume, a sweep's seeds, tests) then share the compiled iteration instead of
    paying XLA's compile time again."""
    chunk, devices = cfg.runtime.chunk_control_steps, cfg.runtime.num_devices
    return _build(cfg.env, cfg.conditions, cfg.ars, cfg.policy, chunk, devices)


@functools.cache
def _build(
    env_params: EnvParams,
    ranges: ConditionRanges,
    ars_cfg: ARSConfig,
    policy_cfg: PolicyConfig,
    chunk_control_steps: int,
    num_devices: int | str,
) -> tuple[HopperEnv, ARS, Callable[..., jax.Array]]:
    env = HopperEnv(env_params, vary_parameters=ranges.varies_parameters)
    solver = ars_cfg.rollout_solver_tolerance, ars_cfg.rollout_solver_ls_iterations
    # The same env where it can be: the evaluation then shares the rollouts' trace of the step.
    rollout_env = env if solver == (None, None) else HopperEnv(env_params, ranges.varies_parameters, *solver)
    mesh = device_mesh(None if num_devices == "all" else int(num_devices))
    ars = ARS(rollout_env, ars_cfg, mesh, ranges, policy_cfg, chunk_control_steps)
    return env, ars, make_evaluator(env, mesh, chunk_control_steps)


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class TrainState:
    """Where a run stands between iterations: the ARS state, the best evaluated policy and its score
    (the task's `score`: for standing, the mean episode length in s; -1 before the first
    evaluation). Checkpointed as one pytree."""

    state: ARSState
    best: LinearPolicy
    best_score: jax.Array


def start(ars: ARS, seed: int, first: Start | None = None) -> TrainState:
    state = ars.init(seed, first)
    return TrainState(state, ars.policy(state), ars.replicate(jnp.asarray(-1.0)))


def taken_at(state: ARSState) -> dict[str, Any]:
    """Where in its run a policy of `state` was taken, for its file's info: the iteration, the
    episodes, and the number of states behind its whitening statistics (what a run that starts from
    the file, `TrainConfig.start_from`, needs)."""
    return {
        "iteration": int(state.iteration),
        "episodes": int(state.episodes),
        "observations": float(state.normalizer.count),
    }


def solved_in_a_row(rows: list[Row]) -> int:
    """How many of the last evaluations in `rows` were solved in a row (a resumed run keeps counting)."""
    count = 0
    for row in reversed([r for r in rows if "eval/success" in r]):
        if row["eval/success"] < config_lib.SOLVED_SUCCESS:
            break
        count += 1
    return count


@dataclasses.dataclass
class Step:
    """One iteration's outcome: its metrics row, the training state after it, whether its evaluation set a
    new best, and whether it is the run's last (budget reached or solved)."""

    row: Row
    train_state: TrainState
    new_best: bool
    last: bool


def evaluation_key(cfg: TrainConfig, iteration: int) -> jax.Array:
    """The key of the evaluation after `iteration`: its starts, noise and (folded in) conditions."""
    key = jax.random.PRNGKey(cfg.seed + 1)
    return key if cfg.evaluation.same_episodes else jax.random.fold_in(key, iteration)


def iterate(
    cfg: TrainConfig,
    env: HopperEnv,
    ars: ARS,
    evaluate: Callable[..., jax.Array],
    train_state: TrainState,
    solved_evals: int = 0,
    status: Callable[[str], None] | None = None,
) -> Iterator[Step]:
    """The ARS iterations from `train_state` to the end of the run, one Step each; touches no file.
    `solved_evals` continues a count of consecutive solved evaluations (a resumed run's). Each
    evaluation draws its episodes' conditions from the config's ranges, as training does. `status`
    hears, in a line each, what is compiled before it is, and when the first iteration starts."""
    draw_conditions = jax.jit(
        lambda key: cfg.conditions.sample(key, cfg.evaluation.episodes, cfg.env.drop_height, env.dt)
    )
    first = int(train_state.state.iteration)
    stop_when_solved = cfg.evaluation.stop_when_solved
    if first >= cfg.iterations or 0 < stop_when_solved <= solved_evals:  # a resumed run that had ended
        return

    def evaluation_inputs(state: ARSState, it: int) -> tuple[LinearPolicy, jax.Array, Any]:
        key = evaluation_key(cfg, it)
        return ars.policy(state), key, jax.device_get(draw_conditions(jax.random.fold_in(key, 1)))

    store, description = programs.folder(), program_description(cfg)
    stored = functools.partial(programs.stored, description=description, mesh=ars.mesh, store=store)
    if status is not None:
        status(_compile_message(cfg, ars, store, description, train_state.state))
    t0 = time.perf_counter()
    iteration = stored(ars.iteration, "iteration", train_state.state)
    lowered = iteration.lower(train_state.state)
    evaluation = _compile_in_background(
        lambda *args: stored(evaluate, "evaluate", *args),
        *evaluation_inputs(train_state.state, first),
    )
    lowered.compile()  # jax.jit keeps it for the loop's first call
    if status is not None:
        status(f"the ARS iteration is ready ({time.perf_counter() - t0:.0f} s); iteration {first + 1} runs")
    for it in range(first, cfg.iterations):
        t0 = time.perf_counter()
        state, m = iteration(train_state.state)
        m = jax.device_get(m)
        elapsed = time.perf_counter() - t0
        row: Row = {
            "iteration": it + 1,
            "episodes": int(state.episodes),
            "training/sim_steps": int(m["sim_steps"]),
            "training/mean_length_s": float(m["mean_length_s"]),
            "training/max_length_s": float(m["max_length_s"]),
            "training/sigma_returns": float(m["sigma_returns"]),
            "training/noise_std": float(m["noise_std"]),
            "training/diverged_episodes": int(m["diverged_episodes"]),
            "training/update_skipped": bool(m["update_skipped"]),
            "machine/sim_steps_computed": int(m["sim_steps_computed"]),
        }
        if env.task.name != "stand":  # standing's return is its length: not repeated
            row["training/mean_return"] = float(m["mean_return"])
        train_state = dataclasses.replace(train_state, state=state)
        last, new_best = it + 1 == cfg.iterations, False
        if (it + 1) % cfg.evaluation.every == 0 or last:
            policy, key, conditions = evaluation_inputs(state, it + 1)
            lengths, returns = (np.asarray(x) for x in evaluation.result()(policy, key, conditions))
            row["eval/mean_length_s"] = float(lengths.mean() * env.dt)
            row["eval/success"] = float((lengths >= cfg.env.horizon_steps).mean())
            score = env.task.score(lengths, returns, env.dt)
            row[env.task.score_key] = score  # standing's is its mean length, the same number again
            if score > float(train_state.best_score):
                best_score = ars.replicate(jnp.asarray(score))
                train_state = dataclasses.replace(train_state, best=policy, best_score=best_score)
                new_best = True
            solved_evals = solved_evals + 1 if row["eval/success"] >= config_lib.SOLVED_SUCCESS else 0
            last = last or 0 < stop_when_solved <= solved_evals
        row[MACHINE + "iteration_s"] = elapsed
        row[MACHINE + "steps_per_s"] = row["training/sim_steps"] / elapsed
        yield Step(row, train_state, new_best, last)
        if last:
            return


COLD_COMPILE = "about 1-2 minutes on a 2-core CPU"
"""How long the first compile of an ARS iteration and its evaluation takes, measured (quick.json and
paper.json, empty cache, the 2-core machine the docs' timings come from)."""


def _compile_message(
    cfg: TrainConfig, ars: ARS, store: Path | None, description: str, state: ARSState
) -> str:
    what = (
        f"the ARS iteration ({2 * cfg.ars.num_directions} rollouts of up to {cfg.env.horizon_s():g} s on "
        f"{ars.mesh.size} device(s)) and its evaluation ({cfg.evaluation.episodes} episodes)"
    )
    if store is None:
        return f"compiling {what}: {COLD_COMPILE}; the compilation cache is off (HOPPER_MJX_CACHE=off)"
    entry = programs.entry("iteration", state, description=description, mesh=ars.mesh, store=store)
    if entry.exists():
        return f"reading {what} from the compilation cache in {store.parent} (seconds)"
    return (
        f"compiling {what}: {COLD_COMPILE} the first time; kept in {store.parent}, so the next run of "
        "this config starts in seconds"
    )


def _compile_in_background(
    program: Callable[..., Callable[..., Any]], *args: Any
) -> concurrent.futures.Future[Callable[..., Any]]:
    """The jitted function `program(*args)` (the evaluation, from the program store), compiled for
    `args`' shapes in a thread, so that XLA builds it while it builds the first training iteration
    (cold, on the 2-core machine, a 10-iteration paper.json run reached its first evaluation at 87 s
    instead of 108 s). jax.jit keeps the executable for later calls of the future's result with the
    same shapes. Start it after the iteration is lowered, before it is compiled: its tracing (Python,
    holding the GIL) then runs beside XLA's compile or cache read, not beside the iteration's
    tracing, where the two threads slowed each other (warm, 22.5 s to both programs against 13.0 one
    after the other, measured)."""

    future: concurrent.futures.Future[Callable[..., Any]] = concurrent.futures.Future()

    def build() -> None:
        try:
            function = program(*args)
            function.lower(*args).compile()
            future.set_result(function)
        except BaseException as err:  # raised again where the result is asked for
            future.set_exception(err)

    threading.Thread(target=build, daemon=True).start()  # a stopped run does not wait for it
    return future


def program_description(cfg: TrainConfig) -> str:
    """What the ARS iteration and the evaluation of `cfg` compute besides their arguments: the config
    sections `build` reads (the program store's key, `hopper_mjx.programs`)."""
    parts = (cfg.env, cfg.conditions, cfg.ars, cfg.policy, cfg.runtime.chunk_control_steps)
    return repr(parts)


def _export(
    run: RunFolder, cfg: TrainConfig, env: HopperEnv, ars: ARS, p: TrainState, finished: bool
) -> None:
    info = {**taken_at(p.state), "finished": finished}
    run.export(cfg, env, ars.policy(p.state), info, p.best, float(p.best_score))


def export_run(out_dir: str | Path) -> int:
    """Write a run's policies from its newest readable checkpoint (a run stopped before its end, or
    one whose policy files were lost); returns the checkpoint's iteration."""
    run = RunFolder(out_dir)
    try:
        cfg = config_lib.load(run.config_path)
    except config_lib.ConfigError as err:
        raise RunError(f"{run.path}: not a run folder ({err})") from None
    env, ars, _ = build(cfg)
    with run.writing():
        restored = run.restore(start(ars, cfg.seed))
        if restored is None:
            raise RunError(f"{run.path / 'checkpoints'}: no checkpoint to export")
        step, restored_state = restored
        _export(run, cfg, env, ars, restored_state, finished=False)
    return step


def train(
    cfg: TrainConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress: Callable[[Row, TrainConfig], None] | None = None,
    status: Callable[[str], None] | None = None,
) -> list[Row]:
    """Train (or continue) the run in `out_dir`, holding its lock; returns all metric rows of the run.
    A folder that holds a user's files, or a run when `resume` is False, is refused (RunError).
    `progress` gets every metrics row, `status` the lines `iterate` says before its first iteration."""
    env, ars, evaluate = build(cfg)
    now = start(ars, cfg.seed, read_start(cfg, env))
    run = RunFolder(out_dir)  # every process runs the loop; process 0 alone writes files
    with run.writing():
        run.start(cfg, resume)
        rows: list[Row] = []
        restored = run.restore(now) if resume else None
        if restored is not None:
            step, tree = restored
            now = dataclasses.replace(tree, state=ars.replicate(tree.state))
            rows = [r for r in read_metrics(run.metrics_path) if r["iteration"] <= step]
        run.open_metrics(rows)
        run.open_checkpoints()
        start_wall = time.perf_counter() - (rows[-1][MACHINE + "wall_s"] if rows else 0.0)
        try:
            with _stop_requests() as stop:
                for step in iterate(cfg, env, ars, evaluate, now, solved_in_a_row(rows), status):
                    now, it = step.train_state, step.row["iteration"]
                    step.row[MACHINE + "wall_s"] = time.perf_counter() - start_wall
                    run.append(step.row)
                    rows.append(step.row)
                    if step.new_best:
                        run.save_best(cfg, env, now.best, float(now.best_score), taken_at(now.state))
                    if it % cfg.runtime.checkpoint_every == 0 or step.last:
                        run.save_checkpoint(it, now)
                    if progress is not None:
                        progress(step.row, cfg)
                    if not step.last and distributed.any_process(bool(stop)):
                        run.save_checkpoint(it, now)
                        _export(run, cfg, env, ars, now, finished=False)
                        raise TrainingInterrupted(it, stop[0] if stop else None)
        finally:
            run.close()
        _export(run, cfg, env, ars, now, finished=True)
        run.plot(rows, cfg.env.horizon_s())
    if stop:  # arrived during the last iteration: the run is complete, but the caller must stop too
        raise TrainingInterrupted(int(now.state.iteration), stop[0])
    return rows
