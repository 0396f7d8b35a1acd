"""Which perturbation directions ARS's top-b keeps under randomised conditions: a table per iteration.

ARS ranks its directions by max(r+, r-) and keeps the best `top_directions`. When each direction
draws its own conditions (`ars.directions_per_condition` 1), that ranking compares a direction that
drew a hard push with one that drew none. This script draws real iterations of a config around a
policy's W (the policy's observation statistics as the normaliser), runs every rollout, and counts,
per iteration: the directions whose + and - rollouts both stood the horizon (r+ = r-: no signal for
the update) and those pushed at `--hard-push` N s or more, and how many of each the ranking kept,
and the std of the returns the update is divided by: around the mean of all (the paper's) and around
each group's mean (`ars.returns_std_within_groups`; the same with groups of one).

Usage: python experiments/direction_ranking.py [--config experiments/configs/previous_robust.json]
       [--policy policies/previous_robust_stage1.npz] [--noise 0.1 0.03 0.01] [--iterations 2] [--seed 100]
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from hopper_mjx import cli
from hopper_mjx import config as config_lib
from hopper_mjx.ars import ascent_direction, best_directions
from hopper_mjx.train import build
from hopper_mjx.warm_start import read_start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="experiments/configs/previous_robust.json")
    parser.add_argument("--policy", default="policies/previous_robust_stage1.npz")
    parser.add_argument("--noise", type=float, nargs="+", default=[0.1, 0.03, 0.01], help="noise_std")
    parser.add_argument("--iterations", type=int, default=2, help="iterations drawn per noise")
    parser.add_argument("--seed", type=int, default=100, help="RNG seed of the first iteration")
    parser.add_argument("--hard-push", type=float, default=1.5, help="N s")
    args = parser.parse_args()
    cli.prepare_jax("all")  # every core a device, the command's compilation cache, quiet collectives

    cfg = dataclasses.replace(config_lib.load(args.config), start_from=args.policy)
    n, top, group = cfg.ars.num_directions, cfg.ars.top_directions, cfg.ars.directions_per_condition
    print(f"{args.config} around {args.policy}: {n} directions, top {top}, groups of {group}\n")
    print(
        "| noise | seed | mean length s | stood both | kept | pushed >= hard | kept"
        " | std of all, within groups (s) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    env, base, _ = build(cfg)
    around = read_start(cfg, env)  # the policy's W and whitening statistics, as a run from it starts
    normalizer = base.init(args.seed, around).normalizer
    # Only the perturbations depend on the noise; the rollouts are compiled once.
    lengths = jax.jit(lambda w, r, c: base.rollouts(normalizer, w, r, c).length_steps)

    for noise in args.noise:
        _, ars, _ = build(
            dataclasses.replace(cfg, ars=dataclasses.replace(cfg.ars, noise_std=noise, noise_std_end=None))
        )
        for seed in range(args.seed, args.seed + args.iterations):
            past_ramps = jnp.asarray(cfg.iterations, jnp.int32)  # the full ranges
            state = dataclasses.replace(ars.init(seed, around), iteration=past_ramps)
            _, _, weights, rngs, conditions = ars.perturbations(state)
            returns = np.asarray(lengths(weights, rngs, conditions), float)
            r_plus, r_minus = returns[:n], returns[n:]
            kept = np.zeros(n, bool)
            kept[np.asarray(best_directions(jnp.asarray(r_plus), jnp.asarray(r_minus), top, group))] = True
            stood = (r_plus >= cfg.env.horizon_steps) & (r_minus >= cfg.env.horizon_steps)
            impulse = (
                np.linalg.norm(np.asarray(conditions.push_force[:n]), axis=1) * cfg.conditions.push_duration_s
            )
            hard = impulse >= args.hard_push - 1e-6
            stds = [
                float(
                    ascent_direction(jnp.eye(n), jnp.asarray(r_plus), jnp.asarray(r_minus), top, group, w)[1]
                )
                * env.dt
                for w in (False, group > 1)
            ]
            print(
                f"| {noise:g} | {seed} | {returns.mean() * env.dt:.1f} | {stood.sum()}/{n} | "
                f"{(stood & kept).sum()} | {hard.sum()}/{n} | {(hard & kept).sum()} | "
                f"{stds[0]:.2f}, {stds[1]:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
