"""Why drops from 0.3-0.5 m are the hardest: the frame's corners graze the ground at the landing.

Each policy lands `--episodes` seeded drops from each height (`hopper-mjx evaluate --experiment
heights`' start perturbation) and is traced for the first `--window` s. Per height the table gives
how many fell in that window, the clearance of the frame's lowest corner node (its centre's height
less the node's radius, both read from `assets/hopper.xml`; below zero the corner is in contact
with the ground), the peak frame-edge elevation (the 40 deg termination limit) and the frame's tilt
at the moment a corner first touches, for the episodes that stood and those that fell. The figure
plots falls and clearance against the drop height, one line per policy, and, for the drops from
`--scatter-height`, each episode's peak elevation against its elevation at the first touch.

Usage: python experiments/landing_contact.py
       [--policies policies/paper.npz policies/previous_robust_stage1.npz]
       [--heights 0.1 0.2 ...] [--episodes 20] [--engine mjx] [--scatter-height 0.3]
       [--out docs/results/landing_contact.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from hopper_mjx import cli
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
    (m), its peak frame-edge elevation (deg) and its frame-edge elevation when a corner first touched
    the ground (deg; NaN where none did)."""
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
    lowest = corner_z.min(-1) - radius  # the lowest corner's clearance at each record
    clearance = np.where(alive, lowest, np.inf).min(1)
    peak = np.where(alive, records["frame_tilt_deg"], 0.0).max(1)
    touching = alive & (lowest < 0.0)
    first = np.argmax(touching, axis=1)
    at_touch = np.where(touching.any(1), records["frame_tilt_deg"][np.arange(n), first], np.nan)
    shape = (len(heights), episodes)
    return {
        "fell": fell.reshape(shape),
        "clearance": clearance.reshape(shape),
        "peak": peak.reshape(shape),
        "tilt_at_touch": at_touch.reshape(shape),
    }


def _median(values: np.ndarray) -> str:
    """The median of the episodes whose corners touched ("-" where none did)."""
    return f"{np.nanmedian(values):.1f}" if np.isfinite(values).any() else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--policies", nargs="+", default=["policies/paper.npz", "policies/previous_robust_stage1.npz"]
    )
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
    parser.add_argument("--scatter-height", type=float, default=0.3, help="drop height of the scatter plot")
    parser.add_argument("--out", default="docs/results/landing_contact.png")
    args = parser.parse_args()
    cli.prepare_jax("all")  # every core a device, the command's compilation cache, quiet collectives
    if args.scatter_height not in args.heights:
        parser.error(f"--scatter-height {args.scatter_height:g} is not one of --heights")
    at = args.heights.index(args.scatter_height)

    runs = {
        Path(p).stem: landings(p, args.heights, args.episodes, args.window, args.engine, args.seed)
        for p in args.policies
    }
    print(
        f"| policy | drop (m) | fell within {args.window:g} s | lowest frame corner's clearance, median "
        "(mm) | peak frame-edge elevation, median (deg) | elevation at the first corner touch, median: "
        "stood / fell (deg) |"
    )
    print("|---|---|---|---|---|---|")
    for name, run in runs.items():
        for i, height in enumerate(args.heights):
            fell, at_touch = run["fell"][i], run["tilt_at_touch"][i]
            print(
                f"| {name} | {height:g} | {fell.sum()}/{args.episodes} | "
                f"{1000 * np.median(run['clearance'][i]):.1f} | {np.median(run['peak'][i]):.1f} | "
                f"{_median(at_touch[~fell])} / {_median(at_touch[fell])} |"
            )
    fig, (top, bottom, scatter) = plt.subplots(3, 1, figsize=(7, 9))
    bottom.sharex(top)
    for name, run in runs.items():
        top.plot(args.heights, run["fell"].mean(1), "o-", label=name)
        line = bottom.plot(args.heights, 1000 * np.median(run["clearance"], axis=1), "o-", label=name)
        colour = line[0].get_color()
        fell, at_touch, peak = run["fell"][at], run["tilt_at_touch"][at], run["peak"][at]
        scatter.scatter(at_touch[~fell], peak[~fell], s=10, color=colour, label=f"{name}: stood")
        scatter.scatter(at_touch[fell], peak[fell], s=25, color=colour, marker="x", label=f"{name}: fell")
    top.set_ylabel(f"fraction fallen within {args.window:g} s")
    bottom.axhline(0.0, color="k", lw=0.8, ls="--")
    bottom.set_ylabel("lowest frame corner's clearance\nat the landing, median (mm)")
    bottom.set_xlabel("drop height (m)")
    top.set_title(f"{args.episodes} seeded drops per height ({args.engine})")
    top.legend()
    scatter.axhline(40.0, color="k", lw=0.8, ls="--")
    scatter.set_title(f"drops from {args.scatter_height:g} m")
    scatter.set_xlabel("frame-edge elevation when a corner first touches the ground (deg)")
    scatter.set_ylabel("peak frame-edge\nelevation (deg)")
    scatter.legend(fontsize=8)
    for ax in (top, bottom, scatter):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
