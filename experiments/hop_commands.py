"""How a hop policy answers each commanded apex, on native MuJoCo float64.

For each command (an apex in metres, in place), seeded episodes of the policy's own task with that
command fixed (the task's apex range narrowed to it, no standing commands): the share that stands to
the horizon, the hops landed, and each hop's apex against the command. Every number comes from the
task's own definition (`hopper_mjx.tasks.HopTask`) run by the native engine, not from a second
measurement.

    python experiments/hop_commands.py --policy runs/hop/policy_best.npz --apex-mm 10 20 30 40 \
        --episodes 20 [--results NAME]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

from hopper_mjx import native
from hopper_mjx.conditions import Conditions
from hopper_mjx.config import from_dict
from hopper_mjx.env import HopperEnv
from hopper_mjx.policy import load_policy
from hopper_mjx.report import provenance_here

ROOT = Path(__file__).resolve().parent.parent


def run(env: HopperEnv, policy: native.NativePolicy, episodes: int, seed: int) -> dict[str, np.ndarray]:
    """`episodes` seeded drops of `env`'s task, decided by `policy`: lengths (steps) and each landed
    hop's apex (m), episode by episode."""
    rngs = jax.random.split(jax.random.PRNGKey(seed), episodes)
    rows = Conditions.nominal(env.params.drop_height, episodes, np)
    qpos, qvel = native.NativeEvaluator(env, workers=1).starts(rngs, rows)
    specs = [
        native.EpisodeSpec(qpos[i], qvel[i], "agent", rows.row(i), noise_seed=seed * 1_000_003 + i)
        for i in range(episodes)
    ]
    episode = native.Episodes(env, specs, env.params.horizon_steps)
    apexes: list[list[float]] = [[] for _ in range(episodes)]
    while episode.alive.any():
        deciding = episode.deciding()
        if deciding.size:
            episode.decide(deciding, policy(episode.sensed(deciding)))
        hops = episode.task_state.hops.copy()
        stepped = episode.advance()
        for i in stepped[episode.task_state.hops[stepped] > np.maximum(hops[stepped], 0)]:
            apexes[i].append(float(episode.task_state.apex[i]))
        episode.sense(stepped)
    return {"lengths": episode.steps.copy(), "apexes": apexes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", type=Path, required=True)
    parser.add_argument("--apex-mm", type=float, nargs="+", default=[10.0, 20.0, 30.0, 40.0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=500_000)
    parser.add_argument("--results", help="write docs/results/NAME.json")
    args = parser.parse_args()
    loaded, raw = load_policy(args.policy)
    params = from_dict(raw).env
    policy = native.NativePolicy.of(loaded)
    header = [
        "command apex (mm)",
        "stood to the horizon",
        "hops landed (median)",
        "apex (mm): median",
        "apex error / command: median",
        "apex error / command: p90",
    ]
    rows = []
    print("  ".join(header))
    for apex_mm in args.apex_mm:
        task = dataclasses.replace(params.task, apex_m=(apex_mm / 1e3, apex_mm / 1e3), stand_share=0.0)
        env = HopperEnv(dataclasses.replace(params, task=task))
        t0 = time.perf_counter()
        out = run(env, policy, args.episodes, args.seed)
        stood = int((out["lengths"] >= params.horizon_steps).sum())
        hops = [len(a) for a in out["apexes"]]
        every = np.array([h for a in out["apexes"] for h in a]) * 1e3
        error = np.abs(every - apex_mm) / apex_mm if every.size else np.array([np.nan])
        row = [
            apex_mm,
            [stood, args.episodes],
            float(np.median(hops)),
            round(float(np.median(every)), 1) if every.size else None,
            round(float(np.median(error)), 3),
            round(float(np.percentile(error, 90)), 3),
        ]
        rows.append(row)
        print("  ".join(str(v) for v in row), f"({time.perf_counter() - t0:.0f} s)", flush=True)
    if args.results:
        doc = {
            "title": f"The hop policy {args.policy.name} at fixed commanded apexes, native MuJoCo float64, "
            f"{params.horizon_steps / 1000:g} s episodes from a {params.drop_height:g} m drop",
            "provenance": provenance_here(
                "python experiments/hop_commands.py "
                + " ".join(
                    f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
                    for k, v in vars(args).items()
                    if v is not None and k != "results"
                )
            ),
            "columns": header,
            "rows": rows,
        }
        path = ROOT / "docs" / "results" / f"{args.results}.json"
        path.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
