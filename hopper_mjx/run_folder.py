"""A training run's folder: what is stored, how it is read back, and what survives a crash.

Layout:
  config.json          the resolved config (every default filled in)
  metrics.jsonl        one JSON object per iteration (`train.iterate`'s rows), flushed as written
  checkpoints/<it>/    orbax checkpoints: ARS state (W, normaliser, optimiser, RNG, counters) + best policy
  policy_final.npz     the last policy, `policy_best.npz` the best evaluated one (hopper_mjx.policy)
  learning_curve.png   mean episode length against episodes

Restoring takes the newest checkpoint that reads back whole and finite. Newer ones that do not
(truncated, corrupted, wrong shapes, non-finite) are moved to `checkpoints_unreadable/` with a warning;
when none reads back, nothing is moved and RunError says why. A write cut off by a crash never counts,
since orbax commits a checkpoint by renaming its finished temporary folder; every other file is
written atomically (`hopper_mjx.files`), except the metrics file, whose torn last line is ignored.

A run folder holds the run's files (RUN_ENTRIES) and nothing else of the run's making; files a user
put there are never deleted or written over. `check_folder` says what a command may do with a folder
before anything is computed: start a run (the folder is missing or empty), resume one (it holds a
run: a config.json that reads as a config), or replace one (`--overwrite`: it holds a run and
nothing else, and only RUN_ENTRIES are deleted). One process
writes a run at a time: `RunFolder.writing` holds `run.lock` (hopper_mjx.lock) for as long as it
writes.

In a multi-process run every process holds a RunFolder; process 0 alone writes the files and holds the
lock, and all write the checkpoints together (a shared filesystem is assumed).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from hopper_mjx import config as config_lib
from hopper_mjx import distributed, files, lock
from hopper_mjx.config import TrainConfig, to_dict
from hopper_mjx.env import HopperPhysics
from hopper_mjx.plots import plot_learning_curve
from hopper_mjx.policy import LinearPolicy, PolicyFileError, load_info, load_policy, save_policy

log = logging.getLogger(__name__)

Row = dict[str, Any]


class RunError(Exception):
    """A run folder that cannot be used as asked; the message names the file and what is wrong."""


RENAMED_METRICS = {
    "sim_steps": "training/sim_steps",
    "mean_length_s": "training/mean_length_s",
    "max_length_s": "training/max_length_s",
    "sigma_returns": "training/sigma_returns",
    "diverged_episodes": "training/diverged_episodes",
    "update_skipped": "training/update_skipped",
    "eval_mean_s": "eval/mean_length_s",
    "eval_success": "eval/success",
    "sim_steps_computed": "machine/sim_steps_computed",
    "iteration_s": "machine/iteration_s",
    "steps_per_s": "machine/steps_per_s",
    "wall_s": "machine/wall_s",
}
"""Each metric key of the files written before the keys were grouped, and its name now: those files
read back as if written today, so a run started before resumes and plots as any other."""


def read_metrics(path: Path) -> list[Row]:
    """Rows of a metrics file, keys as `train.iterate` names them; a torn last line (a crash
    mid-write) is ignored."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            break
        rows.append({RENAMED_METRICS.get(key, key): value for key, value in row.items()})
    return rows


LOCK = "run.lock"
RUN_ENTRIES = frozenset(
    {
        "config.json",
        "metrics.jsonl",
        "checkpoints",
        "checkpoints_unreadable",
        "policy_final.npz",
        "policy_best.npz",
        "learning_curve.png",
        LOCK,
    }
)
"""Every name a run writes in its folder (besides `hopper_mjx.files` temporaries): what `--overwrite`
deletes, and what may sit in a folder that a run starts in or resumes."""

Mode = Literal["new", "resume", "overwrite"]


def listing(names: list[str], most: int = 5) -> str:
    """The first `most` names for a one-line message, and how many more there are."""
    shown = ", ".join(names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


def names_in(path: Path, ignored: Callable[[Path], bool]) -> list[str]:
    """The entries of folder `path` that `ignored` does not pass, sorted, folders ending in "/"."""
    return sorted(e.name + ("/" if e.is_dir() else "") for e in path.iterdir() if not ignored(e))


def foreign_entries(path: Path) -> list[str]:
    """The names in folder `path` that no run writes (a user's files)."""
    return names_in(path, lambda e: e.name in RUN_ENTRIES or files.is_temporary(e.name))


def run_config_problem(path: Path) -> str | None:
    """None if folder `path` holds a run (a config.json that reads as a config), else why not."""
    config = path / "config.json"
    if not config.is_file():
        return "no config.json"
    try:
        config_lib.load(config)
    except config_lib.ConfigError as err:
        return f"its config.json is not a hopper-mjx config ({err})"
    return None


def check_folder(path: str | Path, mode: Mode, lock_is_ours: bool = False) -> None:
    """RunError (lock.LockedError if another process writes it), in one line naming what is in the
    way, unless a run may `mode` in folder `path`:
    "new" needs a missing or empty folder, "resume" a folder that holds a run, "overwrite" one that
    holds a run and nothing else, or a missing or empty folder. A lock left by a dead run and
    temporaries of an interrupted write count as empty. `lock_is_ours`: a process of a multi-process
    run, whose process 0 holds the lock."""
    path = Path(path)
    if not path.exists():
        if mode == "resume":
            raise RunError(f"--resume: {path} does not exist, so there is no run to resume")
        return
    if not path.is_dir():
        raise RunError(f"{path} is a file, not a folder")
    if not lock_is_ours:
        lock.check_free(path / LOCK)
    problem = run_config_problem(path)
    if mode == "resume":
        if problem is not None:
            raise RunError(f"--resume: {path} holds no run to resume ({problem})")
        return
    if problem is None:
        if mode == "new":
            raise RunError(
                f"{path} already holds a run; pass --resume to continue it or --overwrite to replace it"
            )
        foreign = foreign_entries(path)
        if foreign:
            raise RunError(
                f"--overwrite: {path} holds files that are not the run's ({listing(foreign)}); nothing "
                "was deleted: move them, or train into another folder"
            )
        return
    entries = names_in(path, lambda e: e.name == LOCK or files.is_temporary(e.name))
    if entries:
        raise RunError(
            f"{path} is not empty and holds no run ({problem}; it holds {listing(entries)}); nothing was "
            "written or deleted: train into a new or empty folder"
        )


def _unused(path: Path) -> Path:
    """`path`, or `path.1`, `path.2`, ... : the first that does not exist yet."""
    candidate, n = path, 0
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.name}.{n}")
    return candidate


class RunFolder:
    """One run's files. Open the checkpoint manager with `open_checkpoints` before saving; writes of
    the files are no-ops on processes other than 0."""

    def __init__(self, path: str | Path):
        self.path = Path(path).resolve()
        self.config_path = self.path / "config.json"
        self.metrics_path = self.path / "metrics.jsonl"
        self.primary = distributed.is_primary()
        self._manager: ocp.CheckpointManager | None = None
        self._metrics: IO[str] | None = None

    # --- the folder ---------------------------------------------------------------------------------

    @contextlib.contextmanager
    def writing(self) -> Iterator[None]:
        """Hold the folder's lock for the block (process 0; creating the folder), so that no second
        process writes this run meanwhile: lock.LockedError names the holder otherwise."""
        if not self.primary:
            yield
            return
        self.path.mkdir(parents=True, exist_ok=True)
        with lock.hold(self.path / LOCK):
            yield

    def clear(self) -> None:
        """Delete the run's own files (RUN_ENTRIES but the lock, and temporaries) and nothing else;
        call inside `writing` after `check_folder(..., "overwrite")`."""
        if not self.primary or not self.path.exists():
            return
        for entry in self.path.iterdir():
            if entry.name == LOCK or not (entry.name in RUN_ENTRIES or files.is_temporary(entry.name)):
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()

    # --- config -------------------------------------------------------------------------------------

    def saved_config(self) -> TrainConfig:
        try:
            return config_lib.load(self.config_path)
        except config_lib.ConfigError as err:
            raise RunError(f"{self.config_path}: unreadable ({err})") from None

    def start(self, cfg: TrainConfig, resume: bool) -> None:
        """Check the folder (`check_folder`) and that a resumed run was started with `cfg`'s
        experiment, then (re)write config.json."""
        check_folder(self.path, "resume" if resume else "new", lock_is_ours=not self.primary)
        if resume and not config_lib.same_experiment(self.saved_config(), cfg):
            raise RunError(
                f"{self.config_path}: the run was started with another config; resume it with that one"
            )
        distributed.barrier("config read")
        if self.primary:
            self.path.mkdir(parents=True, exist_ok=True)
            files.write_text(self.config_path, config_lib.to_json(cfg))
        distributed.barrier("run folder ready")

    # --- metrics ------------------------------------------------------------------------------------

    def open_metrics(self, rows: list[Row]) -> None:
        """Rewrite metrics.jsonl with `rows` (a resume drops rows newer than its checkpoint), then keep
        it open for `append`."""
        if self.primary:
            files.write_text(self.metrics_path, "".join(json.dumps(r) + "\n" for r in rows))
            self._metrics = self.metrics_path.open("a")

    def append(self, row: Row) -> None:
        """Add a row to metrics.jsonl. If the disk refuses it, the file is closed (what reached it is
        kept; a torn last line is ignored on resume) and OSError names it."""
        if self._metrics is not None:
            try:
                self._metrics.write(json.dumps(row) + "\n")
                self._metrics.flush()
            except OSError as err:
                with contextlib.suppress(OSError):
                    self._metrics.close()
                self._metrics = None
                raise OSError(err.errno, err.strerror, str(self.metrics_path)) from err

    # --- checkpoints --------------------------------------------------------------------------------

    def _checkpoint_manager(self, writes: bool) -> ocp.CheckpointManager:
        """A manager of the run's checkpoints. Only the one that `writes` removes the unfinished writes
        a killed run left: orbax does that in a background thread, and a reading manager's thread,
        still deleting when the writer's started on the same folders, made the writer's fail
        (FileNotFoundError in `save`, seen once in the SIGKILL-during-a-write test)."""
        return ocp.CheckpointManager(
            self.path / "checkpoints",
            options=ocp.CheckpointManagerOptions(
                max_to_keep=3, enable_async_checkpointing=False, cleanup_tmp_directories=writes
            ),
        )

    def open_checkpoints(self) -> None:
        self._manager = self._checkpoint_manager(writes=True)

    def save_checkpoint(self, step: int, tree: Any) -> None:
        """Write checkpoint `step` unless it is already the newest one."""
        assert self._manager is not None, "open_checkpoints first"
        if self._manager.latest_step() == step:
            return
        try:
            self._manager.save(step, args=ocp.args.StandardSave(tree))
        except ValueError as err:  # tensorstore reports the OS's refusal as a ValueError
            code = re.search(r"os_error_code='?([0-9]+)", str(err))
            if code is None:
                raise
            errno = int(code.group(1))
            raise OSError(errno, os.strerror(errno), str(self.path / "checkpoints" / str(step))) from err

    def close(self) -> None:
        """Finish pending checkpoint writes and close the metrics file."""
        if self._manager is not None:
            self._manager.wait_until_finished()
            self._manager.close()
            self._manager = None
        if self._metrics is not None:
            self._metrics.close()
            self._metrics = None

    def restore(self, template: Any) -> tuple[int, Any] | None:
        """(step, tree) of the newest checkpoint that restores completely and finitely into the shapes
        of `template`, or None when the run has no checkpoint yet (see the module docstring for the
        unreadable ones). All processes must agree on the step restored."""
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, template)
        manager = self._checkpoint_manager(writes=False)
        problems: dict[int, str] = {}
        found: tuple[int, Any] | None = None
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
        self._set_aside(problems, found)
        return found

    def _set_aside(self, problems: dict[int, str], found: tuple[int, Any] | None) -> None:
        checkpoints = self.path / "checkpoints"
        chosen = distributed.gather_int(found[0] if found else -1)
        if len(set(chosen)) > 1:
            raise RunError(f"{checkpoints}: the processes restored different checkpoints {chosen}")
        if problems and found is None:
            listed = "; ".join(f"step {k}: {v}" for k, v in problems.items())
            raise RunError(f"{checkpoints}: no readable checkpoint ({listed})")
        for step, reason in problems.items():
            aside = _unused(self.path / "checkpoints_unreadable" / str(step))
            if self.primary:
                aside.parent.mkdir(exist_ok=True)
                shutil.move(checkpoints / str(step), aside)
                log.warning("%s is unreadable (%s); moved to %s", checkpoints / str(step), reason, aside)
        if problems and self.primary:
            log.warning("resuming from the older checkpoint %s", found[0])
        distributed.barrier("checkpoints restored")

    # --- policies and figure ------------------------------------------------------------------------

    def save_best(
        self,
        cfg: TrainConfig,
        task: HopperPhysics,
        best: LinearPolicy,
        score: float,
        taken_at: dict[str, Any] | None = None,
    ) -> None:
        """`policy_best.npz`, its info the evaluation's score (the task's `score`: for standing, the
        mean episode length in s) and `taken_at` (the iteration, episodes and observations of the
        state it was taken from)."""
        if self.primary:
            info = {task.task.score_key: float(score), **(taken_at or {})}
            save_policy(self.path / "policy_best.npz", best, to_dict(cfg), info, task.interface())

    def _recorded_best_info(self, best: LinearPolicy) -> dict[str, Any]:
        path = self.path / "policy_best.npz"
        try:
            saved, _ = load_policy(path)
            info = load_info(path)
        except PolicyFileError:
            return {}
        if not np.array_equal(np.asarray(saved.weights), np.asarray(best.weights, np.float32)):
            return {}
        return {key: info[key] for key in ("iteration", "episodes", "observations") if key in info}

    def export(
        self,
        cfg: TrainConfig,
        task: HopperPhysics,
        final: LinearPolicy,
        info: dict[str, Any],
        best: LinearPolicy,
        best_score: float,
    ) -> None:
        """`policy_final.npz` (with `info`: iteration, episodes, observations, `finished`: whether the
        run ended by its budget or by `evaluation.stop_when_solved`, not by a signal or an export) and
        `policy_best.npz`, each with the config and the task's interface. A checkpoint knows the best
        policy but not where in the run it was taken: that part of its info is kept from the
        `policy_best.npz` saved then, if the file still holds that policy."""
        if self.primary:
            save_policy(self.path / "policy_final.npz", final, to_dict(cfg), info, task.interface())
            self.save_best(cfg, task, best, best_score, self._recorded_best_info(best))

    def plot(self, rows: list[Row], horizon_s: float) -> None:
        if self.primary:
            files.write_with(
                self.path / "learning_curve.png",
                lambda tmp: plot_learning_curve([rows], tmp, horizon_s, labels=[self.path.name]),
            )

    def is_finished(self) -> bool:
        """Whether the run ended (its final policy says so; files from before that mark existed only
        at the end)."""
        path = self.path / "policy_final.npz"
        if not path.exists():
            return False
        return bool(load_info(path).get("finished", True))
