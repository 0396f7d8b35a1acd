"""Hyperparameter sweeps: a base config, a grid or list of overrides, and seeds; restartable.

Sweep file (JSON):
  {"base": "../configs/quick.json",                # a config file (relative to the sweep file) or object
   "grid": {"ars.step_size": [0.02, 0.05]},         # every combination of these values, and/or
   "list": [{"ars.num_directions": 8}],             # these override sets
   "seeds": [0, 1],
   "solved_success": 0.9}                           # evaluation success rate that counts as solved
Keys are dotted config paths. Every run's config is built and validated before the first run starts, so a
bad key fails the whole sweep at once, naming it. Each run lives in OUT/<name>/; a finished run (its
policy_final.npz exists) is skipped on restart, an unfinished one is resumed.
"""

from __future__ import annotations

import copy
import csv
import itertools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hopper_mjx.config import ConfigError, TrainConfig, from_dict, to_dict

SWEEP_KEYS = {"base", "grid", "list", "seeds", "solved_success"}


def _set(raw: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    node = raw
    for part in parents:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{dotted}: {part} is not a nested config")
        node = child
    node[leaf] = value


def _run_name(overrides: dict[str, Any], seed: int) -> str:
    parts = [f"{k}={v}" for k, v in overrides.items()] + [f"seed={seed}"]
    return ",".join(parts).replace("/", "_").replace(" ", "")


def plan(path: str | Path) -> tuple[list[tuple[str, dict[str, Any], TrainConfig]], float]:
    """All runs of a sweep file as (name, overrides, config), validated; and the solved threshold."""
    path = Path(path)
    try:
        spec = json.loads(path.read_text())
    except OSError as err:
        raise ConfigError(f"sweep: cannot read {path}: {err.strerror}") from None
    except json.JSONDecodeError as err:
        raise ConfigError(f"sweep: {path} is not valid JSON: {err}") from None
    if not isinstance(spec, dict):
        raise ConfigError("sweep: expected a JSON object")
    unknown = sorted(set(spec) - SWEEP_KEYS)
    if unknown:
        raise ConfigError(f"sweep.{unknown[0]}: unknown key (known: {', '.join(sorted(SWEEP_KEYS))})")
    base = spec.get("base", {})
    if isinstance(base, str):
        base_path = path.parent / base
        try:
            base = json.loads(base_path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ConfigError(f"sweep.base: cannot load {base_path}: {err}") from None
    if not isinstance(base, dict):
        raise ConfigError("sweep.base: expected a config file name or a config object")
    grid = spec.get("grid", {})
    if not isinstance(grid, dict) or not all(isinstance(v, list) and v for v in grid.values()):
        raise ConfigError("sweep.grid: expected an object of non-empty lists")
    extra = spec.get("list", [])
    if not isinstance(extra, list) or not all(isinstance(o, dict) for o in extra):
        raise ConfigError("sweep.list: expected a list of objects")
    seeds = spec.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds or not all(type(s) is int and s >= 0 for s in seeds):
        raise ConfigError("sweep.seeds: expected a non-empty list of non-negative integers")
    solved = spec.get("solved_success", 0.9)
    if type(solved) not in (int, float) or not 0 < solved <= 1:
        raise ConfigError(f"sweep.solved_success: expected a number in (0, 1], got {solved!r}")

    combos = [dict(zip(grid, values, strict=True)) for values in itertools.product(*grid.values())]
    combos = (combos if grid else []) + extra
    if any("seed" in overrides for overrides in combos):
        raise ConfigError("sweep: give seeds in 'seeds', not as an override of 'seed'")
    runs = []
    for overrides in combos or [{}]:
        for seed in seeds:
            raw = copy.deepcopy(base)
            for key, value in overrides.items():
                _set(raw, key, value)
            raw["seed"] = seed
            try:
                cfg = from_dict(raw)
            except ConfigError as err:
                raise ConfigError(f"sweep override {overrides}: {err}") from None
            runs.append((_run_name(overrides, seed), overrides, cfg))
    return runs, float(solved)


def summarize(rows: list[dict[str, Any]], solved_success: float) -> dict[str, Any]:
    """Final and best evaluation, and episodes and wall-clock to the first solved evaluation."""
    evals = [r for r in rows if "eval_mean_s" in r]
    solved = next((r for r in evals if r["eval_success"] >= solved_success), None)
    return {
        "final_eval_s": evals[-1]["eval_mean_s"] if evals else None,
        "best_eval_s": max(r["eval_mean_s"] for r in evals) if evals else None,
        "episodes_to_solve": solved["episodes"] if solved else None,
        "wall_s_to_solve": round(solved["wall_s"], 1) if solved else None,
        "episodes": rows[-1]["episodes"],
    }


def run_sweep(
    path: str | Path,
    out_dir: str | Path,
    train_fn: Callable[..., list[dict[str, Any]]],
    log: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """Run (or finish) every run of the sweep; write summary.csv, summary.md and learning_curves.png."""
    from hopper_mjx.env import load_model
    from hopper_mjx.plots import plot_learning_curves_by_group
    from hopper_mjx.train import read_metrics

    runs, solved_success = plan(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table, groups = [], {}
    for i, (name, overrides, cfg) in enumerate(runs, 1):
        run_dir = out / name
        if (run_dir / "policy_final.npz").exists():
            log(f"[{i}/{len(runs)}] {name}: finished earlier, skipped")
            rows = read_metrics(run_dir / "metrics.jsonl")
        else:
            resume = (run_dir / "config.json").exists()
            log(f"[{i}/{len(runs)}] {name}: {'resuming' if resume else 'training'}")
            rows = train_fn(cfg, run_dir, resume=resume)
        label = ",".join(f"{k}={v}" for k, v in overrides.items()) or "base"
        groups.setdefault(label, []).append(rows)
        table.append({"run": name, **overrides, "seed": cfg.seed, **summarize(rows, solved_success)})
    columns = list(dict.fromkeys(k for row in table for k in row))
    with (out / "summary.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(table)
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += [
        "| " + " | ".join("" if r.get(c) is None else str(r.get(c)) for c in columns) + " |" for r in table
    ]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    horizon_s = runs[0][2].env.horizon_steps * load_model().opt.timestep
    plot_learning_curves_by_group(groups, out / "learning_curves.png", horizon_s)
    (out / "sweep.json").write_text(json.dumps({n: to_dict(c) for n, _, c in runs}, indent=1))
    return table
