"""The perturbed rollouts' solver settings, paired: the same ARS iterations with the MJCF's solver and
with `ars.rollout_solver_tolerance` / `rollout_solver_ls_iterations`, in one run.

Both iterations of a config are built in one process and each is run on the same input state, so
on the same directions, starts and conditions; which runs first alternates, and the state then moves
on with the MJCF's iteration. A shared, noisy machine changes both timings of a pair alike, which
unpaired runs on different days could not separate from the solver's effect. Prints one markdown
row per state and the medians.

    python benchmarks/rollout_solver.py [--config experiments/configs/previous_robust_stage2.json]
        [--tolerance 1e-5] [--ls-iterations 3] [--states 6]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

from hopper_mjx import cli


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="experiments/configs/previous_robust_stage2.json")
    parser.add_argument("--tolerance", type=float, default=1e-5)
    parser.add_argument("--ls-iterations", type=int, default=3)
    parser.add_argument("--states", type=int, default=6)
    args = parser.parse_args()
    cli.prepare_jax("all")
    import jax

    from hopper_mjx import config as config_lib
    from hopper_mjx.train import build, start
    from hopper_mjx.warm_start import read_start

    loaded = config_lib.load(args.config)

    def with_solver(tolerance: float | None, ls_iterations: int | None) -> config_lib.TrainConfig:
        ars = dataclasses.replace(
            loaded.ars, rollout_solver_tolerance=tolerance, rollout_solver_ls_iterations=ls_iterations
        )
        return dataclasses.replace(loaded, ars=ars)

    cfg = with_solver(None, None)  # the MJCF's settings, whatever the config sets
    loose = with_solver(args.tolerance, args.ls_iterations)
    env, written, _ = build(cfg)
    _, looser, _ = build(loose)
    state = start(written, cfg.seed, read_start(cfg, env)).state
    for ars in (written, looser):
        jax.block_until_ready(ars.iteration(state))  # compile

    def timed(ars, state):
        t0 = time.perf_counter()
        after, metrics = jax.block_until_ready(ars.iteration(state))
        # `after` stays on the devices: fed back as host arrays, it would compile both programs again.
        return time.perf_counter() - t0, int(metrics["sim_steps"]), after

    print(
        f"{jax.device_count()} devices; {args.config}; looser: tolerance {args.tolerance:g}, "
        f"ls_iterations {args.ls_iterations}\n"
    )
    print("| state | MJCF's s | looser s | looser / MJCF's | useful steps MJCF's | useful steps looser |")
    print("|---|---|---|---|---|---|")
    ratios, times = [], ([], [])
    for i in range(args.states):
        if i % 2 == 0:
            a, b = timed(written, state), timed(looser, state)
        else:
            b, a = timed(looser, state), timed(written, state)
        ratios.append(b[0] / a[0])
        times[0].append(a[0])
        times[1].append(b[0])
        print(f"| {i} | {a[0]:.2f} | {b[0]:.2f} | {ratios[-1]:.3f} | {a[1]:,} | {b[1]:,} |", flush=True)
        state = a[2]
    median = statistics.median
    print(
        f"\nmedians: {median(times[0]):.2f} s against {median(times[1]):.2f} s; "
        f"ratio per state {median(ratios):.3f}"
    )


if __name__ == "__main__":
    main()
