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

In a multi-process run every process holds a RunFolder; process 0 alone writes the files, and all
write the checkpoints together (a shared filesystem is assumed).
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from typing import IO, Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from hopper_mjx import config as config_lib
from hopper_mjx import distributed, files
from hopper_mjx.config import TrainConfig, to_dict
from hopper_mjx.env import HopperTask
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

    # --- config -------------------------------------------------------------------------------------

    def saved_config(self) -> TrainConfig:
        try:
            return config_lib.load(self.config_path)
        except config_lib.ConfigError as err:
            raise RunError(f"{self.config_path}: unreadable ({err})") from None

    def start(self, cfg: TrainConfig, resume: bool) -> None:
        """Check that a resumed run was started with `cfg`'s experiment, then (re)write config.json."""
        if resume and self.config_path.exists() and not config_lib.same_experiment(self.saved_config(), cfg):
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
        if self._metrics is not None:
            self._metrics.write(json.dumps(row) + "\n")
            self._metrics.flush()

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
        if self._manager.latest_step() != step:
            self._manager.save(step, args=ocp.args.StandardSave(tree))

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
        task: HopperTask,
        best: LinearPolicy,
        score: float,
        taken_at: dict[str, Any] | None = None,
    ) -> None:
        """`policy_best.npz`, its info the evaluation's mean episode length (s) and `taken_at` (the
        iteration, episodes and observations of the state it was taken from)."""
        if self.primary:
            info = {"eval/mean_length_s": float(score), **(taken_at or {})}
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
        task: HopperTask,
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
