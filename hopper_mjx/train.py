"""A training run on disk: iterate ARS, evaluate, log, checkpoint, export; resume where it stopped.

Run folder layout:
  config.json          the resolved config (every default filled in)
  metrics.jsonl        one JSON object per iteration (see `Row`), flushed as it is written
  checkpoints/<it>/    orbax checkpoints: ARS state (W, normaliser, optimiser, RNG, counters) + best policy
  policy_final.npz     the last policy, `policy_best.npz` the best evaluated one (hopper_mjx.policy)
  learning_curve.png   mean episode length against episodes

Resuming restores the newest checkpoint that reads back whole, drops metric rows written after it, and
continues: because all randomness flows from the checkpointed RNG state and the seed, the resumed run
reproduces the uninterrupted one's metrics exactly (apart from the MACHINE_KEYS columns) on the same
device layout; on another (config.LAYOUT_KEYS may change on resume) it agrees to float32 rounding.
Checkpoints newer than the one restored that do not read back (truncated, corrupted, wrong shapes,
non-finite) are moved to `checkpoints_unreadable/` with a warning; when none reads back, nothing is
moved and RunError says why. A write cut off by a crash never counts, since orbax commits a
checkpoint by renaming its finished temporary folder.

SIGINT (Ctrl-C) and SIGTERM (`kill`, a cluster's preemption) stop the run at the end of the iteration in
progress, after writing a checkpoint; `train` then raises `TrainingInterrupted`. A second Ctrl-C
interrupts at once, losing at most the iterations since the last checkpoint.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from hopper_mjx import config as config_lib
from hopper_mjx import distributed, files
from hopper_mjx.ars import ARS, ARSState
from hopper_mjx.config import ARSConfig, TrainConfig, to_dict
from hopper_mjx.env import EnvParams, HopperEnv
from hopper_mjx.plots import plot_learning_curve
from hopper_mjx.policy import LinearPolicy, save_policy
from hopper_mjx.rollout import device_mesh, make_evaluator

log = logging.getLogger(__name__)

Row = dict[str, Any]
MACHINE_KEYS = ("wall_s", "iteration_s", "steps_per_s", "sim_steps_computed")
"""Metric columns that measure the machine (timings) or the device layout (each device's loop stops on
its own), not the learning: they may differ between identical runs."""


class RunError(Exception):
    """A run folder that cannot be used as asked; the message names the file and what is wrong."""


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


def read_metrics(path: Path) -> list[Row]:
    """Rows of a metrics file; a torn last line (a crash mid-write) is ignored."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return rows


def _checkpoint_tree(state: ARSState, best: LinearPolicy, best_score: jax.Array) -> dict[str, Any]:
    return {"state": state, "best": best, "best_score": best_score}


def _open_checkpoints(out: Path) -> ocp.CheckpointManager:
    return ocp.CheckpointManager(
        out / "checkpoints",
        options=ocp.CheckpointManagerOptions(
            max_to_keep=3, enable_async_checkpointing=False, cleanup_tmp_directories=True
        ),
    )


def _restore_newest_good(out: Path, template: dict[str, Any]) -> tuple[int, dict[str, Any]] | None:
    """(step, tree) of the newest checkpoint that restores completely and finitely. The unreadable
    newer ones are then moved to checkpoints_unreadable/ (never deleted); when none restores nothing is
    moved and RunError says why, so a second attempt fails the same way instead of starting over.
    None when the run has no checkpoint yet. All processes must agree on the step restored."""
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, template)
    manager = _open_checkpoints(out)
    problems: dict[int, str] = {}
    found: tuple[int, dict[str, Any]] | None = None
    try:
        for step in sorted(manager.all_steps(), reverse=True):
            try:
                tree = manager.restore(step, args=ocp.args.StandardRestore(abstract))
                if not all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(tree)):
                    raise ValueError("non-finite values")
            except Exception as err:  # orbax and tensorstore raise many types for a damaged file
                text = str(err).strip()
                problems[step] = (text.splitlines()[0] if text else type(err).__name__)[:200]
                continue
            found = (step, tree)
            break
    finally:
        manager.close()
    chosen = distributed.gather_int(found[0] if found else -1)
    if len(set(chosen)) > 1:
        raise RunError(f"{out / 'checkpoints'}: the processes restored different checkpoints {chosen}")
    if problems and found is None:
        listed = "; ".join(f"step {k}: {v}" for k, v in problems.items())
        raise RunError(f"{out / 'checkpoints'}: no readable checkpoint ({listed})")
    for step, reason in problems.items():
        path = out / "checkpoints" / str(step)
        aside = _unused(out / "checkpoints_unreadable" / str(step))
        if distributed.is_primary():
            aside.parent.mkdir(exist_ok=True)
            shutil.move(path, aside)
            log.warning("%s is unreadable (%s); moved to %s", path, reason, aside)
    if problems and distributed.is_primary():
        log.warning("resuming from the older checkpoint %s", found[0])
    distributed.barrier("checkpoints restored")
    return found


def _unused(path: Path) -> Path:
    """`path`, or `path.1`, `path.2`, ... : the first that does not exist yet."""
    candidate, n = path, 0
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.name}.{n}")
    return candidate


def build(cfg: TrainConfig) -> tuple[HopperEnv, ARS, Callable[..., jax.Array]]:
    """Environment, ARS and evaluator for a config, built once per process: runs that differ only in
    seed or bookkeeping (a resume, a sweep's seeds, tests) then share the compiled iteration instead of
    paying XLA's compile time again."""
    return _build(cfg.env, cfg.ars, cfg.num_devices)


@functools.cache
def _build(
    env_params: EnvParams, ars_cfg: ARSConfig, num_devices: int | str
) -> tuple[HopperEnv, ARS, Callable[..., jax.Array]]:
    env = HopperEnv(env_params)
    mesh = device_mesh(None if num_devices == "all" else int(num_devices))
    ars = ARS(env, ars_cfg, mesh, env_params.drop_height)
    return env, ars, make_evaluator(env, mesh, ars_cfg.chunk_control_steps)


def _trailing_solved(rows: list[Row]) -> int:
    """How many of the last evaluations in `rows` were solved in a row (a resumed run keeps counting)."""
    count = 0
    for row in reversed([r for r in rows if "eval_success" in r]):
        if row["eval_success"] < config_lib.SOLVED_SUCCESS:
            break
        count += 1
    return count


def _save_best(
    out: Path, best: LinearPolicy, best_score: jax.Array, cfg: TrainConfig, env: HopperEnv
) -> None:
    info = {"eval_mean_s": float(best_score)}
    save_policy(out / "policy_best.npz", best, to_dict(cfg), info, env.interface())


def export_policies(
    out: Path,
    cfg: TrainConfig,
    env: HopperEnv,
    ars: ARS,
    state: ARSState,
    best: LinearPolicy,
    best_score: jax.Array,
    finished: bool = False,
) -> None:
    """`policy_final.npz` (the state's noiseless policy) and `policy_best.npz` (the best evaluated
    one), each with the config, the task's interface and where it came from; `finished` marks a run
    that ended by its budget or by `stop_when_solved`, not by a signal or an export."""
    info = {"iteration": int(state.iteration), "episodes": int(state.episodes), "finished": finished}
    save_policy(out / "policy_final.npz", ars.policy(state), to_dict(cfg), info, env.interface())
    _save_best(out, best, best_score, cfg, env)


def is_finished(out_dir: str | Path) -> bool:
    """Whether the run in `out_dir` ended (its final policy says so; files from before that mark
    existed only at the end)."""
    path = Path(out_dir) / "policy_final.npz"
    if not path.exists():
        return False
    with np.load(path, allow_pickle=False) as f:
        info = json.loads(str(f["info"])) if "info" in f.files else {}
    return bool(info.get("finished", True))


def export_run(out_dir: str | Path) -> int:
    """Write a run's policies from its newest readable checkpoint (a run stopped before its end, or
    one whose policy files were lost); returns the checkpoint's iteration."""
    out = Path(out_dir).resolve()
    try:
        cfg = config_lib.load(out / "config.json")
    except config_lib.ConfigError as err:
        raise RunError(f"{out}: not a run folder ({err})") from None
    env, ars, _ = build(cfg)
    state = ars.init(cfg.seed)
    best = ars.policy(state)
    restored = _restore_newest_good(out, _checkpoint_tree(state, best, ars.replicate(jnp.asarray(-1.0))))
    if restored is None:
        raise RunError(f"{out / 'checkpoints'}: no checkpoint to export")
    step, tree = restored
    export_policies(out, cfg, env, ars, tree["state"], tree["best"], tree["best_score"])
    return step


def train(
    cfg: TrainConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress: Callable[[Row, TrainConfig], None] | None = None,
) -> list[Row]:
    """Train (or continue) the run in `out_dir`; returns all metric rows of the run."""
    out = Path(out_dir).resolve()
    primary = distributed.is_primary()  # every process runs the loop; process 0 alone writes files
    saved_config = out / "config.json"
    if resume and saved_config.exists():
        try:
            saved = config_lib.load(saved_config)
        except config_lib.ConfigError as err:
            raise RunError(f"{saved_config}: unreadable ({err})") from None
        if not config_lib.same_experiment(saved, cfg):
            raise RunError(
                f"{saved_config}: the run was started with another config; resume it with that one"
            )
    distributed.barrier("config read")
    if primary:
        out.mkdir(parents=True, exist_ok=True)
        files.write_text(saved_config, json.dumps(to_dict(cfg), indent=2) + "\n")
    distributed.barrier("run folder ready")
    env, ars, evaluate = build(cfg)
    eval_heights = jnp.full((cfg.eval_episodes,), cfg.env.drop_height)
    eval_key = jax.random.PRNGKey(cfg.seed + 1)

    state = ars.init(cfg.seed)
    best, best_score = ars.policy(state), ars.replicate(jnp.asarray(-1.0))
    metrics_path = out / "metrics.jsonl"
    rows: list[Row] = []
    restored = _restore_newest_good(out, _checkpoint_tree(state, best, best_score)) if resume else None
    if restored is not None:
        step, tree = restored
        state, best, best_score = ars.replicate(tree["state"]), tree["best"], tree["best_score"]
        rows = [r for r in read_metrics(metrics_path) if r["iteration"] <= step]
    if primary:
        files.write_text(metrics_path, "".join(json.dumps(r) + "\n" for r in rows))
    manager = _open_checkpoints(out)

    start_wall = time.perf_counter() - (rows[-1]["wall_s"] if rows else 0.0)
    solved_evals = _trailing_solved(rows)
    metrics_file = metrics_path.open("a") if primary else contextlib.nullcontext()
    with metrics_file, _stop_requests() as stop:
        solved = 0 < cfg.stop_when_solved <= solved_evals  # a resumed run that had already stopped
        for it in range(int(state.iteration), int(state.iteration) if solved else cfg.iterations):
            t0 = time.perf_counter()
            state, m = ars.iteration(state)
            m = jax.device_get(m)
            elapsed = time.perf_counter() - t0
            row: Row = {
                "iteration": it + 1,
                "episodes": int(state.episodes),
                "sim_steps": int(m["sim_steps"]),
                "sim_steps_computed": int(m["sim_steps_computed"]),
                "mean_length_s": float(m["mean_length_s"]),
                "max_length_s": float(m["max_length_s"]),
                "drop_height": float(m["drop_height"]),
                "sigma_returns": float(m["sigma_returns"]),
                "diverged_episodes": int(m["diverged_episodes"]),
                "update_skipped": bool(m["update_skipped"]),
            }
            last = it + 1 == cfg.iterations
            if (it + 1) % cfg.eval_every == 0 or last:
                policy = ars.policy(state)
                lengths = np.asarray(evaluate(policy, jax.random.fold_in(eval_key, it + 1), eval_heights))
                row["eval_mean_s"] = float(lengths.mean() * env.dt)
                row["eval_success"] = float((lengths >= cfg.env.horizon_steps).mean())
                if row["eval_mean_s"] > float(best_score):
                    best, best_score = policy, ars.replicate(jnp.asarray(row["eval_mean_s"]))
                    if primary:
                        _save_best(out, best, best_score, cfg, env)
                solved_evals = solved_evals + 1 if row["eval_success"] >= config_lib.SOLVED_SUCCESS else 0
                last = last or 0 < cfg.stop_when_solved <= solved_evals
            row["iteration_s"] = elapsed
            row["steps_per_s"] = row["sim_steps"] / elapsed
            row["wall_s"] = time.perf_counter() - start_wall
            if primary:
                metrics_file.write(json.dumps(row) + "\n")
                metrics_file.flush()
            rows.append(row)
            tree = _checkpoint_tree(state, best, best_score)
            if (it + 1) % cfg.checkpoint_every == 0 or last:
                manager.save(it + 1, args=ocp.args.StandardSave(tree))
            if progress is not None:
                progress(row, cfg)
            if last:
                break
            if distributed.any_process(bool(stop)) and not last:
                if manager.latest_step() != it + 1:
                    manager.save(it + 1, args=ocp.args.StandardSave(tree))
                manager.close()
                if primary:
                    export_policies(out, cfg, env, ars, state, best, best_score)
                raise TrainingInterrupted(it + 1, stop[0] if stop else None)
    manager.wait_until_finished()
    manager.close()
    if primary:
        export_policies(out, cfg, env, ars, state, best, best_score, finished=True)
        plot_learning_curve(
            [rows], out / "learning_curve.png", cfg.env.horizon_steps * env.dt, labels=[out.name]
        )
    if stop:  # arrived during the last iteration: the run is complete, but the caller must stop too
        raise TrainingInterrupted(cfg.iterations, stop[0])
    return rows
