"""Why drops from 0.3-0.5 m are the hardest: the frame's corners graze the ground at the landing.

Each policy lands `--episodes` seeded drops from each height (`hopper-mjx evaluate --experiment
heights`' start perturbation) and is traced for the first `--window` s. Per height the table gives
how many fell in that window, the clearance of the frame's lowest corner node (its centre's height
less the node's radius, both read from `assets/hopper.xml`; below zero the corner is in contact
with the ground) and the peak frame-edge elevation (the 40 deg termination limit). The figure plots
both against the drop height, one line per policy.

Usage: python experiments/landing_contact.py [--policies policies/paper.npz policies/robust.npz]
       [--heights 0.1 0.2 ...] [--episodes 20] [--engine mjx] [--out docs/results/landing_contact.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from hopper_mjx import evaluate as ev
from hopper_mjx.conditions import Conditions
from hopper_mjx.config import from_dict
from hopper_mjx.env import quat_to_mat
from hopper_mjx.policy import load_policy

FRAME_CORNERS = ("n0", "n1", "n2", "n3")
"""The frame's four corner nodes (geoms of the frame body in the MJCF)."""
RECORD_EVERY = 2
"""Control steps between records: 2 ms at 1 kHz, finer than a landing's few-millisecond contact."""


def landings(path: str, heights: list[float], episodes: int, window_s: float, engine: str, seed: int) -> dict:
    """Per (height, episode): whether it fell within the window, its frame's lowest corner clearance
    (m) and its peak frame-edge elevation (deg)."""
    policy, raw = load_policy(path)
    evaluator = ev.build_evaluator(from_dict(raw).env, engine)
    env = evaluator.env
    n = len(heights) * episodes
    conditions = Conditions.grid(env.params.drop_height, n, drop_height=np.repeat(heights, episodes))
    count = round(window_s / (env.dt * env.action_repeat * RECORD_EVERY))
    lengths, records = evaluator.trace(policy, n, seed, RECORD_EVERY, count, conditions)
    t = np.arange(count + 1) * env.dt * env.action_repeat * RECORD_EVERY
    model = env.mj_model
    corners = np.stack([model.geom(name).pos for name in FRAME_CORNERS])  # frame axes, (4, 3)
    radius = float(model.geom(FRAME_CORNERS[0]).size[0])
    qpos, start = records["qpos"], env.frame_qadr
    position, quat = qpos[..., start : start + 3], qpos[..., start + 3 : start + 7]
    z_row = quat_to_mat(np.moveaxis(quat, -1, 0), np)[2]  # world z of each frame axis, (3, ...)
    corner_z = position[..., 2:3] + np.einsum("j...,cj->...c", z_row, corners)
    alive = t[None, :] < lengths[:, None]
    fell = lengths < t[-1]
    clearance = np.where(alive[..., None], corner_z - radius, np.inf).min(axis=(1, 2))
    peak = np.where(alive, records["frame_tilt_deg"], 0.0).max(1)
    shape = (len(heights), episodes)
    return {"fell": fell.reshape(shape), "clearance": clearance.reshape(shape), "peak": peak.reshape(shape)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", nargs="+", default=["policies/paper.npz", "policies/robust.npz"])
    parser.add_argument(
        "--heights",
        nargs="+",
        type=float,
        default=[0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.6, 0.75, 1.0, 1.5],
    )
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--window", type=float, default=2.0, help="seconds traced from the drop")
    parser.add_argument("--engine", choices=("mjx", "native"), default="mjx")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes' starts")
    parser.add_argument("--out", default="docs/results/landing_contact.png")
    args = parser.parse_args()

    runs = {
        Path(p).stem: landings(p, args.heights, args.episodes, args.window, args.engine, args.seed)
        for p in args.policies
    }
    print(
        f"| policy | drop (m) | fell within {args.window:g} s | lowest frame corner's clearance, median "
        "(mm) | peak frame-edge elevation, median (deg) |"
    )
    print("|---|---|---|---|---|")
    for name, run in runs.items():
        for i, height in enumerate(args.heights):
            print(
                f"| {name} | {height:g} | {run['fell'][i].sum()}/{args.episodes} | "
                f"{1000 * np.median(run['clearance'][i]):.1f} | {np.median(run['peak'][i]):.1f} |"
            )
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for name, run in runs.items():
        top.plot(args.heights, run["fell"].mean(1), "o-", label=name)
        bottom.plot(args.heights, 1000 * np.median(run["clearance"], axis=1), "o-", label=name)
    top.set_ylabel(f"fraction fallen within {args.window:g} s")
    bottom.axhline(0.0, color="k", lw=0.8, ls="--")
    bottom.set_ylabel("lowest frame corner's clearance\nat the landing, median (mm)")
    bottom.set_xlabel("drop height (m)")
    top.set_title(f"{args.episodes} seeded drops per height ({args.engine})")
    top.legend()
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
