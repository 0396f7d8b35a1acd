"""Hyperparameter sweeps: a base config, a grid or list of overrides, and seeds; restartable.

Sweep file (JSON):
  {"base": "../configs/quick.json",                # a config file (relative to the sweep file) or object
   "grid": {"ars.step_size": [0.02, 0.05]},         # every combination of these values, and/or
   "list": [{"ars.num_directions": 8}],             # these override sets
   "seeds": [0, 1],
   "solved_success": 0.9}                           # evaluation success rate that counts as solved
Keys are dotted config paths (a key of the layout before the grouping by concern, `config.MOVED_KEYS`,
sets its new place, and the run keeps the name it had). Every run's config is built and validated
before the first run starts, so a bad key fails the whole sweep at once, naming it. Each run lives in
OUT/<name>/; a finished run (its policy_final.npz says so) is skipped on restart, an unfinished one is
resumed. A run's name is its overrides and seed, e.g. `ars.step_size=0.02,seed=0`; a name longer than a
file name may be (`NAME_MAX` bytes) keeps its start and ends in a hash of the whole; two runs whose
names coincide (a value or seed listed twice) would share a folder and fail the sweep. Every error
message starts with `sweep`.

On a cluster, an array job splits a sweep: shard I of N (`--shard I/N`, by default the scheduler's array
index in a SLURM array job) trains runs I, I + N, I + 2N, ... of the planned order; each shard is restartable
like a whole sweep, and each writes the summary of every run finished so far, its own and the others'.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import io
import itertools
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hopper_mjx import files
from hopper_mjx.config import (
    MOVED_KEYS,
    SEED_MAX,
    ConfigError,
    TrainConfig,
    from_dict,
    key_name,
    read_json,
    show,
    to_dict,
)

SWEEP_KEYS = {"base", "grid", "list", "seeds", "solved_success"}
MAX_RUNS = 10_000
"""Most runs one sweep may expand to (grid combinations plus listed sets, times seeds): checked before
expanding, so a grid of many long lists fails at once instead of filling the memory."""
NAME_MAX = 255
"""Longest file name, in bytes, of the usual file systems (ext4, APFS, NTFS)."""


def _set(raw: dict[str, Any], dotted: str, value: Any) -> None:
    """Set the dotted key in `raw`; the value is copied, so that a later dotted key below it (e.g.
    `env` then `env.drop_height`) edits this run's copy and not the sweep's override set."""
    *parents, leaf = dotted.split(".")
    node = raw
    for part in parents:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{dotted}: {part} is not a nested config")
        node = child
    node[leaf] = copy.deepcopy(value)


def _run_name(overrides: dict[str, Any], seed: int) -> str:
    parts = [f"{k}={v}" for k, v in overrides.items()] + [f"seed={seed}"]
    name = ",".join(parts).replace("/", "_").replace(" ", "")
    name = "".join(c if c.isprintable() else "_" for c in name)
    if len(name.encode()) > NAME_MAX:
        digest = hashlib.sha256(name.encode()).hexdigest()[:16]
        tail = f"~{digest},seed={seed}"
        head = name.encode()[: NAME_MAX - len(tail)].decode(errors="ignore")
        name = head + tail
    return name


def _check_keys(where: str, overrides: dict[str, Any]) -> None:
    for key in overrides:
        if not key or not all(key.split(".")):
            raise ConfigError(f"{where}: {key_name(key)} is not a dotted config key (e.g. ars.step_size)")


def plan(path: str | Path) -> tuple[list[tuple[str, dict[str, Any], TrainConfig]], float]:
    """All runs of a sweep file as (name, overrides, config), validated; and the solved threshold."""
    path = Path(path)
    spec = read_json(path, "sweep")
    if not isinstance(spec, dict):
        raise ConfigError(f"sweep: expected a JSON object, got {show(spec)}")
    unknown = sorted(set(spec) - SWEEP_KEYS)
    if unknown:
        raise ConfigError(
            f"sweep.{key_name(unknown[0])}: unknown key (known: {', '.join(sorted(SWEEP_KEYS))})"
        )
    base = spec.get("base", {})
    if isinstance(base, str):
        base = read_json(path.parent / base, "sweep.base")
    if not isinstance(base, dict):
        raise ConfigError(f"sweep.base: expected a config file name or a config object, got {show(base)}")
    grid = spec.get("grid", {})
    if not isinstance(grid, dict) or not all(isinstance(v, list) and v for v in grid.values()):
        raise ConfigError("sweep.grid: expected an object of non-empty lists")
    _check_keys("sweep.grid", grid)
    extra = spec.get("list", [])
    if not isinstance(extra, list) or not all(isinstance(o, dict) for o in extra):
        raise ConfigError("sweep.list: expected a list of objects")
    for overrides in extra:
        _check_keys("sweep.list", overrides)
    seeds = spec.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds or not all(type(s) is int and s >= 0 for s in seeds):
        raise ConfigError("sweep.seeds: expected a non-empty list of non-negative integers")
    too_large = [s for s in seeds if s > SEED_MAX]
    if too_large:
        raise ConfigError(f"sweep.seeds: seed {show(too_large[0])} is out of range (at most {SEED_MAX})")
    twice = [s for i, s in enumerate(seeds) if s in seeds[:i]]
    if twice:
        raise ConfigError(f"sweep.seeds: seed {twice[0]} is listed twice")
    solved = spec.get("solved_success", 0.9)
    if type(solved) not in (int, float) or not 0 < solved <= 1:
        raise ConfigError(f"sweep.solved_success: expected a number in (0, 1], got {show(solved)}")

    sets = (math.prod(len(v) for v in grid.values()) if grid else 0) + len(extra)
    count = max(sets, 1) * len(seeds)
    if count > MAX_RUNS:
        raise ConfigError(f"sweep: {count} runs, more than the {MAX_RUNS} one sweep may have")
    combos = [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]
    combos = (combos if grid else []) + extra
    if any("seed" in overrides for overrides in combos):
        raise ConfigError("sweep: give seeds in 'seeds', not as an override of 'seed'")
    runs = []
    names: dict[str, dict[str, Any]] = {}
    for overrides in combos or [{}]:
        for seed in seeds:
            raw = copy.deepcopy(base)
            try:
                for key, value in overrides.items():
                    _set(raw, MOVED_KEYS.get(key, key), value)
                raw["seed"] = seed
                cfg = from_dict(raw)
            except ConfigError as err:
                raise ConfigError(f"sweep override {show(overrides)}: {err}") from None
            name = _run_name(overrides, seed)
            if name in names:
                raise ConfigError(
                    f"sweep: the override sets {show(names[name], 60)} and {show(overrides, 60)} (seed "
                    f"{seed}) would share the run folder {show(name, 100)}; list each set once"
                )
            names[name] = overrides
            runs.append((name, overrides, cfg))
    return runs, float(solved)


def summarise(rows: list[dict[str, Any]], solved_success: float) -> dict[str, Any]:
    """Final and best evaluation, and episodes and wall-clock to the first solved evaluation."""
    evals = [r for r in rows if "eval/mean_length_s" in r]
    solved = next((r for r in evals if r["eval/success"] >= solved_success), None)
    return {
        "final_eval_s": evals[-1]["eval/mean_length_s"] if evals else None,
        "best_eval_s": max(r["eval/mean_length_s"] for r in evals) if evals else None,
        "episodes_to_solve": solved["episodes"] if solved else None,
        "wall_s_to_solve": round(solved["machine/wall_s"], 1) if solved else None,
        "episodes": rows[-1]["episodes"],
    }


def parse_shard(spec: str | None, environ: dict[str, str] | None = None) -> tuple[int, int]:
    """(index, count) from `I/N` (0 <= I < N), else from a SLURM array job (`--array=A-B` gives
    index SLURM_ARRAY_TASK_ID - A of SLURM_ARRAY_TASK_COUNT), else (0, 1), the whole sweep. Other
    schedulers: pass `--shard "$INDEX/$COUNT"` from their own variables."""
    if spec is not None:
        try:
            index, count = (int(x) for x in spec.split("/"))
        except ValueError:
            raise ConfigError(f"sweep --shard: expected I/N with whole numbers, got {spec!r}") from None
        if not 0 <= index < count:
            raise ConfigError(f"sweep --shard: {spec!r} needs 0 <= I < N")
        return index, count
    environ = os.environ if environ is None else environ
    if "SLURM_ARRAY_TASK_ID" in environ and "SLURM_ARRAY_TASK_COUNT" in environ:
        index = int(environ["SLURM_ARRAY_TASK_ID"]) - int(environ.get("SLURM_ARRAY_TASK_MIN", 0))
        return parse_shard(f"{index}/{environ['SLURM_ARRAY_TASK_COUNT']}")
    return 0, 1


def in_shard(runs: list[Any], shard: tuple[int, int]) -> list[tuple[int, Any]]:
    """(position in the plan, run) of the runs that shard (index, count) trains: every count-th one."""
    index, count = shard
    return [(i, run) for i, run in enumerate(runs) if i % count == index]


SWEEP_FILES = frozenset({"summary.csv", "summary.md", "learning_curves.png", "sweep.json"})
"""What a sweep writes in its folder besides its runs' folders (`write_summary`)."""


def check_sweep_folder(out: Path) -> None:
    """RunError unless `out` is missing, empty, or holds only a sweep's files and run folders (each
    one holding a run, or empty): a sweep never writes among a user's files. Checked before any run
    starts, so nothing is written when it fails."""
    from hopper_mjx.run_folder import RunError, listing, names_in, run_config_problem

    if not out.exists():
        return
    if not out.is_dir():
        raise RunError(f"sweep --out: {out} is a file, not a folder")
    foreign = names_in(
        out,
        lambda e: (
            e.name in SWEEP_FILES
            or files.is_temporary(e.name)
            or (e.is_dir() and (run_config_problem(e) is None or not any(e.iterdir())))
        ),
    )
    if foreign:
        raise RunError(
            f"sweep --out: {out} holds files or folders that are not this sweep's ({listing(foreign)}); "
            "nothing was written: sweep into a new or empty folder"
        )


def run_sweep(
    path: str | Path,
    out_dir: str | Path,
    train_fn: Callable[..., list[dict[str, Any]]],
    log: Callable[[str], None] = print,
    shard: tuple[int, int] = (0, 1),
) -> list[dict[str, Any]]:
    """Run (or finish) this shard's runs of the sweep, then write summary.csv, summary.md and
    learning_curves.png over every finished run in `out_dir`; returns that summary's rows."""
    from hopper_mjx.run_folder import RunFolder

    runs, solved_success = plan(path)
    out = Path(out_dir)
    check_sweep_folder(out)
    out.mkdir(parents=True, exist_ok=True)
    for i, (name, _, cfg) in in_shard(runs, shard):
        run_dir = out / name
        prefix = f"[{i + 1}/{len(runs)}] {name}:"
        if RunFolder(run_dir).is_finished():
            log(f"{prefix} finished earlier, skipped")
        else:
            resume = (run_dir / "config.json").exists()
            log(f"{prefix} {'resuming' if resume else 'training'}")
            train_fn(cfg, run_dir, resume=resume)
    return write_summary(runs, out, solved_success)


def write_summary(
    runs: list[tuple[str, dict[str, Any], TrainConfig]], out: Path, solved_success: float
) -> list[dict[str, Any]]:
    """The summary files over the runs in `out` that have finished (by any shard), in planned order."""
    from hopper_mjx.plots import plot_learning_curves_by_group
    from hopper_mjx.run_folder import RunFolder, read_metrics

    table, groups = [], {}
    for name, overrides, cfg in runs:
        folder = RunFolder(out / name)
        if not folder.is_finished():
            continue
        rows = read_metrics(folder.metrics_path)
        label = ",".join(f"{k}={v}" for k, v in overrides.items()) or "base"
        groups.setdefault(label, []).append(rows)
        table.append({"run": name, **overrides, "seed": cfg.seed, **summarise(rows, solved_success)})
    if not table:
        return table
    columns = list(dict.fromkeys(k for row in table for k in row))
    csv_text = io.StringIO()
    writer = csv.DictWriter(csv_text, columns)
    writer.writeheader()
    writer.writerows(table)
    files.write_text(out / "summary.csv", csv_text.getvalue())
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += [
        "| " + " | ".join("" if r.get(c) is None else str(r.get(c)) for c in columns) + " |" for r in table
    ]
    files.write_text(out / "summary.md", "\n".join(lines) + "\n")
    horizon_s = runs[0][2].env.horizon_s()
    files.write_with(
        out / "learning_curves.png", lambda tmp: plot_learning_curves_by_group(groups, tmp, horizon_s)
    )
    files.write_text(out / "sweep.json", json.dumps({n: to_dict(c) for n, _, c in runs}, indent=1))
    return table
