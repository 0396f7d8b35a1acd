"""When a policy falls at a slow control rate: per drop height, how many episodes stand and when the
others end, against the time the drop takes to reach the ground.

A policy that stands at 1 kHz but not with its target held for 10 ms may fail to balance at that
rate, or only fail to absorb the landing: the first falls at any time, the second within a few
tenths of a second of touchdown, and stands once the drop is too low to hit hard. Each height runs
`--episodes` seeded episodes (the same seeds at every height) with the target held `--hold`
control steps, on `--engine` (native MuJoCo by default). The free-fall time is sqrt(2 h / g), g
read from the model.

Usage: python experiments/landing_rate.py POLICY.npz [--hold 10] [--heights 1 0.3 0.05]
       [--episodes 20] [--seed 0] [--engine native]
"""

from __future__ import annotations

import argparse

import numpy as np

from hopper_mjx import cli
from hopper_mjx import evaluate as ev
from hopper_mjx.conditions import Conditions
from hopper_mjx.config import from_dict
from hopper_mjx.policy import load_policy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy")
    parser.add_argument("--hold", type=int, default=10, help="control steps a target is held")
    parser.add_argument("--heights", type=float, nargs="+", default=(1.0, 0.3, 0.05))
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--engine", choices=ev.ENGINES, default="native")
    args = parser.parse_args()
    cli.prepare_jax("all")  # every core a device, the command's compilation cache, quiet collectives

    policy, raw = load_policy(args.policy)
    evaluator = ev.build_evaluator(from_dict(raw).env, args.engine)
    env = evaluator.env
    heights = np.array(args.heights)
    conditions = Conditions.grid(
        env.params.drop_height, len(heights), drop_height=heights, hold=np.full(len(heights), args.hold)
    )
    lengths = evaluator.lengths_s(policy, "policy", conditions, args.episodes, args.seed)
    gravity = float(np.linalg.norm(env.mj_model.opt.gravity))
    rate_hz = env.params.control_frequency_hz / args.hold
    print(f"{args.policy}: target held {args.hold} steps ({rate_hz:g} Hz), {args.engine}, seed {args.seed}")
    print("| drop (m) | free fall (s) | stood | falls at (s after release): min / median / max |")
    print("|---|---|---|---|")
    for height, row in zip(heights, lengths, strict=True):
        stood = ev.reached(row, evaluator.horizon_s)
        falls = row[~stood]
        when = f"{falls.min():.2f} / {np.median(falls):.2f} / {falls.max():.2f}" if falls.size else "-"
        fall_s = np.sqrt(2 * height / gravity)
        print(f"| {height:g} | {fall_s:.2f} | {int(stood.sum())}/{args.episodes} | {when} |")


if __name__ == "__main__":
    main()
