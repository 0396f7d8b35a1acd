"""Simulated 1 ms steps per second of the hopper: MJX on 1 and 2 CPU devices against native MuJoCo.

Prints one markdown table, measured in one run on one model (`assets/hopper.xml`, optionally changed by
`--opt`, the same change for MJX and native). Every trajectory is the "drop" keyframe's symmetric 1 m
drop (`HopperEnv.reset` with the start perturbation off) for `--steps` steps with the motors still: the
fall, the touchdown at about 450 steps, the rebound and the stance. Seeded, tilted starts would tip over
by about 0.6 s and spend the rest of the rollout tumbling on the frame's corners, which training never
simulates (those episodes end at 20 deg); the symmetric drop stays upright for 2 s, so no episode ends
here and the mjx.step and env.step rows integrate the same trajectories.

Rows:
  mjx.step   `jit(vmap(scan(mjx.step)))` on `env.model`, constant ctrl: the physics alone.
  env.step   the same scan over `env.step` with a zero action: adds observation, termination check and
             the freeze of finished episodes, i.e. what training pays.
  native     `mujoco.rollout` (C, float64) from the same starts, open loop, 1 or 2 threads.
Each MJX device count runs in its own subprocess, pinned to that many cores, because JAX fixes the number
of CPU devices (and the size of its thread pool) when its backend starts; 2 devices split the batch
across both cores through a sharded `jit`.
Each rate is the median (and min-max) of `--repeats` timed calls after one untimed warm-up call.
`CPU us/step` is process CPU time, summed over cores, per simulated step: other jobs on a shared machine
inflate it much less than they do wall time, so it is the column to compare across runs.

The full run (about 4 minutes on an idle 2-core machine, most of it XLA compiling one executable per
row) times mjx.step at 3 batch sizes and env.step at one, whose overhead hardly depends on the batch;
`--quick` (about a minute) keeps batch 128 on 2 devices only.

XLA_FLAGS set in the environment reach the MJX workers unchanged, so XLA:CPU options can be compared too.

Usage: python benchmarks/throughput.py [--quick] [--batches 32 128 512] [--env-batches 128]
                                       [--devices 1 2] [--opt iterations=2 ...]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout

from hopper_mjx.env import EnvParams, HopperEnv, State

with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

PHYSICS_BATCHES = (32, 128, 512)
ENV_BATCHES = (128,)
QUICK = {"batches": [128], "env_batches": [128], "devices": [2]}
NATIVE_BATCH = 256
ENUM_OPTIONS = {"cone": mujoco.mjtCone, "jacobian": mujoco.mjtJacobian, "solver": mujoco.mjtSolver}


def apply_options(model: mujoco.MjModel, options: list[str]) -> mujoco.MjModel:
    """Set `name=value` fields of `model.opt`, so variants are measured without editing the MJCF.

    Enum fields take MuJoCo's suffix, lower case: cone=elliptic, jacobian=sparse, solver=cg.
    """
    for item in options:
        name, sep, value = item.partition("=")
        if not sep or not hasattr(model.opt, name):
            raise ValueError(f"--opt {item!r}: expected FIELD=VALUE with FIELD a field of MjOption")
        if name in ENUM_OPTIONS:
            enum = ENUM_OPTIONS[name]
            prefix = next(iter(enum.__members__)).split("_")[0]
            setattr(model.opt, name, enum.__members__[f"{prefix}_{value.upper()}"])
        else:
            setattr(model.opt, name, type(getattr(model.opt, name))(value))
    return model


def make_env(options: list[str]) -> HopperEnv:
    """The task with the symmetric drop as its start, on the (optionally changed) model."""
    env = HopperEnv(EnvParams(start_tilt_deg=0.0, start_ang_vel=0.0))
    if options:
        env.mj_model = apply_options(env.mj_model, options)
        env.model = mjx.put_model(env.mj_model)
    return env


def starts(env: HopperEnv, batch: int) -> State:
    """`batch` copies of the start, made by the environment's own (batched) reset."""
    return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), batch))


def timed(fn: Callable[[], object], repeats: int) -> tuple[list[float], list[float]]:
    """(wall seconds, process CPU seconds) of `repeats` calls, after one warm-up call."""
    fn()
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return walls, cpus


def row(
    what: str, cores: int, batch: int, steps: int, walls: list[float], cpus: list[float], **extra
) -> dict:
    """One table row as a JSON-able dict; rates in steps per second."""
    n = batch * steps
    return {
        "what": what,
        "cores": cores,
        "batch": batch,
        "rate": n / statistics.median(walls),
        "rate_lo": n / max(walls),
        "rate_hi": n / min(walls),
        "cpu_us": 1e6 * statistics.median(cpus) / n,
        **extra,
    }


def worker(
    devices: int, batches: list[int], env_batches: list[int], steps: int, repeats: int, options: list[str]
) -> None:
    """Time MJX on `devices` CPU devices; one JSON line per (function, batch) on stdout.

    The process is pinned to `devices` cores before JAX starts: XLA sizes its thread pool from the cores
    it may use, and unpinned, a 1-device run also keeps the second core busy stealing work, which is
    both not a 1-core measurement and slower.
    """
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) < devices:
        raise RuntimeError(f"{devices} devices need {devices} cores; this process may use {len(allowed)}")
    os.sched_setaffinity(0, allowed[:devices])
    jax.config.update("jax_num_cpu_devices", devices)
    if jax.device_count() != devices:
        raise RuntimeError(f"asked for {devices} CPU devices, JAX has {jax.device_count()}")
    env = make_env(options)
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("batch",))
    shard = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))
    action = jnp.zeros(env.action_size)

    def physics(data: mjx.Data) -> mjx.Data:
        return jax.lax.scan(lambda d, _: (mjx.step(env.model, d), None), data, None, length=steps)[0]

    def task(state: State) -> State:
        return jax.lax.scan(lambda s, _: (env.step(s, action), None), state, None, length=steps)[0]

    runs = [("mjx.step", physics, b) for b in batches] + [("env.step", task, b) for b in env_batches]
    for what, fn, batch in runs:
        if batch % devices:
            raise ValueError(f"batch {batch} does not split over {devices} devices")
        state = jax.device_put(starts(env, batch), shard)
        arg = state.data if fn is physics else state
        began = time.perf_counter()
        compiled = jax.jit(jax.vmap(fn), in_shardings=shard, out_shardings=shard).lower(arg).compile()
        compile_s = time.perf_counter() - began
        walls, cpus = timed(lambda c=compiled, a=arg: jax.block_until_ready(c(a)), repeats)
        print(json.dumps(row(what, devices, batch, steps, walls, cpus, compile_s=compile_s)), flush=True)


def native(threads: int, batch: int, steps: int, repeats: int, options: list[str]) -> dict:
    """Time `mujoco.rollout` from the MJX rows' start, with a persistent pool of `threads`."""
    env = make_env(options)
    model = env.mj_model
    data = starts(env, batch).data
    qpos, qvel, act = (np.asarray(x, dtype=np.float64) for x in (data.qpos, data.qvel, data.act))
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    scratch = mujoco.MjData(model)
    initial = np.empty((batch, mujoco.mj_stateSize(model, spec)))
    for i in range(batch):
        scratch.qpos, scratch.qvel, scratch.act = qpos[i], qvel[i], act[i]
        mujoco.mj_getState(model, scratch, initial[i], spec)
    control = np.zeros((batch, steps, model.nu))
    out = np.empty((batch, steps, initial.shape[1]))
    datas = [mujoco.MjData(model) for _ in range(threads)]
    # nthread=0 runs on the calling thread, the honest 1-core baseline (no pool hand-off).
    with rollout.Rollout(nthread=threads if threads > 1 else 0) as pool:
        walls, cpus = timed(lambda: pool.rollout(model, datas, initial, control, state=out), repeats)
    return row("native", threads, batch, steps, walls, cpus, compile_s=None)


def table(rows: list[dict], steps: int, options: list[str]) -> str:
    """The markdown table; `vs native` divides by the native row with the same number of cores."""
    baseline = {r["cores"]: r["rate"] for r in rows if r["what"] == "native"}
    lines = [
        f"{steps}-step rollouts; model option changes: {' '.join(options) or 'none'}",
        "",
        "| engine | cores | batch | steps/s | min-max | CPU us/step | vs native | compile s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = r["rate"] / baseline[r["cores"]] if r["cores"] in baseline else float("nan")
        compile_s = "" if r["compile_s"] is None else f"{r['compile_s']:.1f}"
        spread = f"{r['rate_lo'] / 1e3:.1f}-{r['rate_hi'] / 1e3:.1f}k"
        lines.append(
            f"| {r['what']} | {r['cores']} | {r['batch']} | {r['rate'] / 1e3:.1f}k | {spread} "
            f"| {r['cpu_us']:.1f} | {ratio:.2f} | {compile_s} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"shorthand for {QUICK} (about a minute)")
    parser.add_argument("--batches", type=int, nargs="+", default=list(PHYSICS_BATCHES), help="mjx.step")
    parser.add_argument("--env-batches", type=int, nargs="+", default=list(ENV_BATCHES), help="env.step")
    parser.add_argument("--native-batch", type=int, default=NATIVE_BATCH)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--opt", nargs="*", default=[], metavar="FIELD=VALUE", help="MjOption changes")
    parser.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.quick:
        vars(args).update(QUICK)
    if args.repeats < 3:
        parser.error("--repeats must be at least 3 (the table reports medians)")
    if args.worker:
        worker(args.worker, args.batches, args.env_batches, args.steps, args.repeats, args.opt)
        return

    began = time.perf_counter()
    rows = []
    for devices in args.devices:
        command = [sys.executable, __file__, "--worker", str(devices), "--steps", str(args.steps)]
        command += ["--batches", *map(str, args.batches), "--env-batches", *map(str, args.env_batches)]
        command += ["--repeats", str(args.repeats), "--opt", *args.opt]
        out = subprocess.run(command, check=True, stdout=subprocess.PIPE, text=True).stdout
        rows += [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    for threads in (1, 2):
        rows.append(native(threads, args.native_batch, args.steps, args.repeats, args.opt))
    print(table(rows, args.steps, args.opt))
    print(f"\n(measured in {time.perf_counter() - began:.0f} s)")


if __name__ == "__main__":
    main()
