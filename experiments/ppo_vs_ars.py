"""Brax PPO (on the Playground environment) against this project's ARS (`paper.json`) at equal wall-clock.

Each run has the machine to itself for `--minutes` (its own process, cold: no compilation cache, so
compiling is part of every budget) and keeps its policy at each of `--snapshots` minutes and at the end.
Every policy is then scored by the same code, the Gymnasium environment on native MuJoCo float64, on
`--episodes` seeded episodes of each condition: the 1 m drop, the drop with the target held at 200 Hz,
and the drop with a 1.5 N s push (at 2-15 s, any direction). Success is standing the whole 20 s.

    python experiments/ppo_vs_ars.py --out runs/ppo_vs_ars            # 3 seeds x 2 learners x 30 min
    python experiments/ppo_vs_ars.py --out runs/ppo_vs_ars --score    # score what is there again

Writes, under --out: `<learner>_seed<k>/` (its policies and `curve.jsonl`: wall-clock against the
training score), `scores.json`, and, with `--results NAME`, docs/results/NAME.json (the report's table)
and docs/results/NAME.png (success against wall-clock). PPO's hyperparameters: experiments/configs/ppo.json.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LEARNERS = ("ars", "ppo")
CONDITIONS = {
    "1 m drop": {},
    "held 200 Hz": {"hold_hz": 200.0},
    "1.5 N s push": {
        "push_probability": 1.0,
        "push_impulse_n_s": [1.5, 1.5],
        "push_time_s": [2.0, 15.0],
    },
}
FIRST_SEED = 500_000  # the scored episodes' seeds: none of training's, the tests' or the docs' others


def train_ars(seed: int, minutes: float, snapshots: list[float], out: Path) -> None:
    """paper.json's ARS for `minutes` of wall-clock (not stopping when solved), its current policy
    kept at each snapshot and at the end."""
    from hopper_mjx import cli

    cli.prepare_jax("all")
    from hopper_mjx import config as config_lib
    from hopper_mjx import train as training
    from hopper_mjx.policy import save_policy

    start = time.monotonic()
    cfg = config_lib.load(ROOT / "experiments/configs/paper.json")
    cfg = dataclasses.replace(
        cfg,
        seed=seed,
        iterations=1_000_000,
        evaluation=dataclasses.replace(cfg.evaluation, stop_when_solved=0),
    )
    env, ars, evaluate = training.build(cfg)
    state = training.start(ars, cfg.seed)
    marks = sorted(m for m in snapshots if m < minutes)
    out.mkdir(parents=True)
    with (out / "curve.jsonl").open("w") as curve:
        for step in training.iterate(cfg, env, ars, evaluate, state):
            elapsed = time.monotonic() - start
            row = {"wall_clock_s": round(elapsed, 1), "episodes": step.row["episodes"]}
            if "eval/success" in step.row:
                row["training_success"] = step.row["eval/success"]
            curve.write(json.dumps(row) + "\n")
            curve.flush()
            policy = ars.policy(step.train_state.state)
            info = {"learner": "ars", "seed": seed, "wall_clock_s": round(elapsed, 1)}
            info["episodes"] = step.row["episodes"]
            keep = []
            while marks and elapsed >= marks[0] * 60:
                keep.append(f"policy_{marks.pop(0):g}min.npz")
            done = elapsed >= minutes * 60
            for name in keep + (["policy.npz"] if done else []):
                save_policy(out / name, policy, config_lib.to_dict(cfg), info, env.interface())
            if done:
                return


def train_ppo(seed: int, minutes: float, snapshots: list[float], out: Path) -> None:
    from hopper_mjx import cli

    cli.prepare_jax("all")
    from hopper_mjx import ppo

    run = ppo.load(ROOT / "experiments/configs/ppo.json")
    ppo.train(run, minutes, out, seed, tuple(snapshots))


def load_any(path: Path):
    """(act on a batch of observations, the policy's task config) of a linear or an MLP policy file."""
    from hopper_mjx.mlp_policy import load_mlp_policy
    from hopper_mjx.native import NativePolicy
    from hopper_mjx.policy import PolicyFileError, load_policy

    try:
        policy = load_mlp_policy(path)
    except PolicyFileError:  # a linear policy file (or none: load_policy names the problem)
        linear, config = load_policy(path)
        return NativePolicy.of(linear), config
    return policy, policy.config


def score(args: tuple[str, str, int, int]) -> tuple[str, str, int, int]:
    """(policy file, condition, episodes standing, episodes) through the Gymnasium environment: its
    vector form, all episodes of the condition stepped together."""
    path, condition, episodes, first_seed = args
    import gymnasium
    import numpy as np

    from hopper_mjx.gym import ENV_ID

    act, config = load_any(Path(path))
    ranges = dict(CONDITIONS[condition])
    hold_hz = ranges.pop("hold_hz", None)
    if hold_hz is not None:
        hold = round(config["env"]["control_frequency_hz"] / hold_hz)
        ranges["hold"] = [hold, hold]
    task = {"env": config["env"], "conditions": ranges}
    env = gymnasium.make_vec(ENV_ID, num_envs=episodes, vectorization_mode="vector_entry_point", config=task)
    obs, _ = env.reset(seed=first_seed)
    standing, ended = np.zeros(episodes, bool), np.zeros(episodes, bool)
    while not ended.all():
        obs, _, terminated, truncated, _ = env.step(act(obs))
        standing |= truncated
        ended |= terminated | truncated
    return path, condition, int(standing.sum()), episodes


def policies(out: Path) -> list[Path]:
    return sorted(p for run in out.glob("*_seed*") for p in run.glob("policy*.npz"))


def budget_of(path: Path) -> float:
    """Minutes a policy file was taken at (its recorded wall-clock)."""
    from hopper_mjx.mlp_policy import load_mlp_policy
    from hopper_mjx.policy import load_info

    try:
        return load_mlp_policy(path).info["wall_clock_s"] / 60
    except ValueError:
        return load_info(path)["wall_clock_s"] / 60


def score_all(out: Path, episodes: int, workers: int) -> dict:
    jobs = [(str(p), c, episodes, FIRST_SEED) for p in policies(out) for c in CONDITIONS]
    context = multiprocessing.get_context("spawn")
    results: dict[str, dict[str, list[int]]] = {}
    with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as pool:
        for path, condition, standing, n in pool.map(score, jobs):
            results.setdefault(path, {})[condition] = [standing, n]
            print(
                f"scored {Path(path).parent.name}/{Path(path).name} {condition}: {standing}/{n}", flush=True
            )
    scores = {
        str(Path(p).relative_to(out)): {"minutes": round(budget_of(Path(p)), 2), **cells}
        for p, cells in results.items()
    }
    (out / "scores.json").write_text(json.dumps(scores, indent=1) + "\n")
    return scores


def write_results(out: Path, scores: dict, name: str, command: str) -> None:
    """The report's table (one row per learner, seed and budget) and the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hopper_mjx.report import provenance_here

    rows = []
    for key, cell in sorted(scores.items(), key=lambda kv: (kv[0].split("_")[0], kv[0], kv[1]["minutes"])):
        learner, seed = key.split("/")[0].split("_seed")
        rows.append([learner.upper(), int(seed), cell["minutes"], *(cell[c] for c in CONDITIONS)])
    rows.sort(key=lambda r: (r[0], r[2], r[1]))
    results = {
        "title": "PPO against ARS at equal wall-clock: success (20 s standing) of the policy each run held",
        "provenance": provenance_here(command),
        "columns": ["learner", "seed", "minutes", *CONDITIONS],
        "decimals": {"minutes": 1},
        "rows": rows,
    }
    (ROOT / "docs/results" / f"{name}.json").write_text(json.dumps(results, indent=1) + "\n")
    fig, axes = plt.subplots(1, len(CONDITIONS), figsize=(4 * len(CONDITIONS), 3.2), sharey=True)
    for ax, (j, condition) in zip(axes, enumerate(CONDITIONS), strict=True):
        for learner, colour in (("ARS", "tab:blue"), ("PPO", "tab:orange")):
            mine = [r for r in rows if r[0] == learner]
            for seed in sorted({r[1] for r in mine}):
                line = sorted((r[2], r[3 + j][0] / r[3 + j][1]) for r in mine if r[1] == seed)
                ax.plot(
                    *zip(*line, strict=True),
                    "o-",
                    color=colour,
                    alpha=0.7,
                    label=learner if seed == min(r[1] for r in mine) else None,
                )
        ax.set_title(condition)
        ax.set_xlabel("wall-clock (min)")
        ax.set_ylim(-0.05, 1.05)
    axes[0].set_ylabel("success rate")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(ROOT / "docs/results" / f"{name}.png", dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--snapshots", default="5,15", help="minutes at which each run's policy is kept")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--learners", default=",".join(LEARNERS))
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--score", action="store_true", help="only score the policies under --out")
    parser.add_argument("--results", default=None, help="write docs/results/NAME.json and NAME.png")
    parser.add_argument("--train", choices=LEARNERS, help=argparse.SUPPRESS)  # one run, in its own process
    parser.add_argument("--seed", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    snapshots = [float(m) for m in args.snapshots.split(",") if m]
    if args.train:
        trainer = train_ars if args.train == "ars" else train_ppo
        trainer(args.seed, args.minutes, snapshots, args.out / f"{args.train}_seed{args.seed}")
        return
    if not args.score:
        for seed in (int(s) for s in args.seeds.split(",")):
            for learner in args.learners.split(","):
                if (args.out / f"{learner}_seed{seed}").exists():
                    print(f"{learner} seed {seed}: already trained, kept", flush=True)
                    continue
                print(f"{learner} seed {seed}: training for {args.minutes:g} min", flush=True)
                command = [sys.executable, __file__, "--train", learner, "--seed", str(seed)]
                command += [
                    "--out",
                    str(args.out),
                    "--minutes",
                    str(args.minutes),
                    "--snapshots",
                    args.snapshots,
                ]
                subprocess.run(command, check=True, env={**os.environ, "HOPPER_MJX_CACHE": "off"})
    scores = score_all(args.out, args.episodes, os.cpu_count() or 1)
    if args.results:
        write_results(args.out, scores, args.results, " ".join(["python", *sys.argv]))


if __name__ == "__main__":
    main()
