"""Simulated steps per second of a whole ARS iteration against raw batched MJX stepping, in one run.

Prints one markdown table. For each device count (each in its own process, since JAX fixes its CPU
device count at start-up) it measures, at the batch of one iteration (2N rollouts):
  raw        jit(vmap(scan(env.step))) with a zero action: the stepping rate with no policy, no
             normaliser statistics and no early stopping;
  iteration  the jitted ARS iteration: "computed" counts the environment steps the loop stepped
             (live rows and the finished rows that fill a group, in whole chunks), "useful" only the
             steps of episodes still upright.
computed/raw is the cost of the policy, the statistics, the loop and its compaction (small groups of
live rows cost more per row); useful/computed is what is left of the steps of episodes that ended
mid-chunk and of the filler rows. With `--policy FILE` the iterations start from a trained policy,
whose long episodes show the late-training regime. Medians of `--reps` timings after a warm-up.

    python benchmarks/iteration.py [--policy runs/paper/policy_best.npz] [--reps 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import time


def timed_iterations(ars, state, reps: int) -> tuple[float, list[tuple[float, dict]]]:
    """(seconds of the first, compiling iteration; (wall seconds, metrics) of the `reps` after it),
    continuing from `state`."""
    import jax

    t0 = time.perf_counter()
    state, m = ars.iteration(state)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    timed = []
    for _ in range(reps):
        t0 = time.perf_counter()
        state, m = ars.iteration(state)
        m = jax.device_get(m)
        timed.append((time.perf_counter() - t0, m))
    return compile_s, timed


def measure(devices: int, policy_file: str | None, reps: int, directions: int) -> dict:
    import jax

    jax.config.update("jax_num_cpu_devices", devices)
    import jax.numpy as jnp
    import numpy as np

    from hopper_mjx.ars import ARS, Normalizer
    from hopper_mjx.config import ARSConfig
    from hopper_mjx.env import EnvParams, HopperEnv
    from hopper_mjx.policy import load_policy
    from hopper_mjx.rollout import device_mesh

    env = HopperEnv(EnvParams())
    cfg = ARSConfig(num_directions=directions, top_directions=directions // 2, step_size=0.05, noise_std=0.1)
    ars = ARS(env, cfg, device_mesh(devices))
    batch, steps = 2 * directions, 1000

    def raw_rollout(rngs):
        def one(rng):
            state = env.reset(rng)
            state, _ = jax.lax.scan(
                lambda s, _: (env.step(s, jnp.zeros(env.action_size)), None), state, None, steps
            )
            return state.steps

        return jax.vmap(one)(rngs)

    raw = jax.jit(raw_rollout)
    rngs = jax.random.split(jax.random.PRNGKey(0), batch)
    t0 = time.perf_counter()
    raw(rngs).block_until_ready()
    raw_compile = time.perf_counter() - t0
    raw_rates = []
    for _ in range(reps):
        t0 = time.perf_counter()
        raw(rngs).block_until_ready()
        raw_rates.append(batch * steps / (time.perf_counter() - t0))

    state = ars.init(0)
    if policy_file:
        policy, _ = load_policy(policy_file)
        # W acts on whitened observations: hand ARS the policy's whitening as its running statistics.
        normalizer = Normalizer(policy.mean, policy.std**2, jnp.asarray(1e6))
        state = ars.replicate(dataclasses.replace(state, weights=policy.weights, normalizer=normalizer))
    it_compile, timed = timed_iterations(ars, state, reps)
    computed = [float(m["sim_steps_computed"]) / wall for wall, m in timed]
    useful = [float(m["sim_steps"]) / wall for wall, m in timed]
    lengths = [float(m["mean_length_s"]) for _, m in timed]
    return {
        "devices": devices,
        "batch": batch,
        "raw": statistics.median(raw_rates),
        "raw_compile": raw_compile,
        "computed": statistics.median(computed),
        "useful": statistics.median(useful),
        "iteration_compile": it_compile,
        "mean_length_s": float(np.median(lengths)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", help="start the iterations from this policy file")
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--directions", type=int, default=32)
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(measure(args.worker, args.policy, args.reps, args.directions)))
        return
    rows = []
    for n in args.devices:
        cmd = [sys.executable, __file__, "--worker", str(n), "--reps", str(args.reps)]
        cmd += ["--directions", str(args.directions)] + (["--policy", args.policy] if args.policy else [])
        out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=os.environ)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    start = f"policy {args.policy}" if args.policy else "W = 0 (start of training)"
    print(f"ARS iteration vs raw MJX stepping; batch = 2N; {start}; medians of {args.reps}\n")
    print(
        "| devices | batch | raw env.step steps/s | iteration computed steps/s | useful steps/s "
        "| computed/raw | useful/computed | mean episode s | compile s (raw / iteration) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['devices']} | {r['batch']} | {r['raw'] / 1e3:.1f}k | {r['computed'] / 1e3:.1f}k "
            f"| {r['useful'] / 1e3:.1f}k | {r['computed'] / r['raw']:.2f} "
            f"| {r['useful'] / r['computed']:.2f} "
            f"| {r['mean_length_s']:.2f} | {r['raw_compile']:.0f} / {r['iteration_compile']:.0f} |"
        )


if __name__ == "__main__":
    main()
