"""One ARS iteration on MJX (this project) against the same iteration on native MuJoCo C, in one run.

Prints one markdown table. Both engines run the very same 2N episodes: the perturbed weights and
seeded starts that `ARS.perturbations` draws for the iteration, the task's observation (heading axes),
action meaning, termination and horizon. The project's row is `ARS.iteration` (jitted, compacting,
all CPU cores as JAX devices). The peer is what a user without JAX would write: `mujoco.rollout`
(float64 C, one thread per core; its state carries no solver warm start from one call to the next)
advances every live episode by one control step per call, and numpy computes the observation from
sensors, the policy and the termination between calls; finished episodes leave the batch. The peer's
model is the task's MJCF with position, velocity and axis sensors added (the observation's inputs,
`native.sensing_model`, as the native evaluator uses). `mujoco.rollout` returns the readings it
computed at the start of each step, before integrating, so the peer's policy reads the state one
simulation step (1 ms) old, where MJX's reads the current one: the exact reading would cost a forward
pass per episode per control step from Python.

Timed: the project's iteration (simulation, statistics and update) against the peer's episodes (its
update is a few microseconds of numpy and is not counted). Medians of `--reps` after a warm-up; the
peer's episode lengths are checked against MJX's (float32 vs float64: a few may differ near a limit).

    python benchmarks/peer_native.py [--policy policies/paper.npz] [--directions 32 128] [--reps 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import jax
import mujoco
import numpy as np
from mujoco import rollout

from hopper_mjx import config as config_lib
from hopper_mjx.distributed import available_cores
from hopper_mjx.native import observe, sensing_model

PAPER_CONFIG = "experiments/configs/paper.json"
STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # what `mujoco.rollout` takes and returns


def peer_episodes(env, model, pool, datas, weights, mean, std, scale, qpos, qvel) -> np.ndarray:
    """Simulation steps upright of each episode, natively: one rollout call per control step."""
    rows = len(qpos)
    scratch = mujoco.MjData(model)
    state = np.empty((rows, mujoco.mj_stateSize(model, STATE)))
    for i in range(rows):
        scratch.qpos, scratch.qvel, scratch.act = qpos[i], qvel[i], env.act0
        mujoco.mj_forward(model, scratch)
        mujoco.mj_getState(model, scratch, state[i], STATE)
    sensors = np.empty((rows, model.nsensordata))
    for i in range(rows):  # the start's readings
        mujoco.mj_setState(model, scratch, state[i], STATE)
        mujoco.mj_forward(model, scratch)
        sensors[i] = scratch.sensordata
    act_at = slice(1 + model.nq + model.nv, 1 + model.nq + model.nv + model.na)
    qpos_at, qvel_at = slice(1, 1 + model.nq), slice(1 + model.nq, 1 + model.nq + model.nv)
    steps = np.zeros(rows, np.int64)
    live = np.arange(rows)
    horizon = env.params.horizon_steps
    while live.size:
        act = state[live, act_at]
        obs = observe(env, act, sensors[live])
        action = scale * np.einsum("rao,ro->ra", weights[live], (obs - mean) / std)
        target = env.target(act, action, np)
        for _ in range(env.action_repeat):
            control = ((target - state[live, act_at]) / env.dt)[:, None, :]
            out, read = pool.rollout(model, datas, state[live], control, nstep=1)
            state[live], sensors[live] = out[:, 0], read[:, 0]
            ok = env.sane(state[live, qpos_at], state[live, qvel_at], np) & env.upright(
                state[live, qpos_at], np
            )
            steps[live] += ok
            ended = ~ok | (steps[live] >= horizon)
            live, target = live[~ended], target[~ended]
            if not live.size:
                break
    return steps


def measure(directions: int, policy_file: str | None, reps: int) -> dict:
    from hopper_mjx.ars import ARS, Normalizer
    from hopper_mjx.env import HopperEnv
    from hopper_mjx.policy import load_policy
    from hopper_mjx.rollout import device_mesh

    cfg = config_lib.load(PAPER_CONFIG)
    ars_cfg = dataclasses.replace(cfg.ars, num_directions=directions, top_directions=directions // 2)
    env = HopperEnv(cfg.env)
    ars = ARS(
        env, ars_cfg, device_mesh(), policy=cfg.policy, chunk_control_steps=cfg.runtime.chunk_control_steps
    )
    state = ars.init(0)
    if policy_file:
        policy, _ = load_policy(policy_file)
        # W acts on whitened observations: hand ARS the policy's whitening as its running statistics.
        normalizer = Normalizer(policy.mean, policy.std**2, jax.numpy.asarray(1e6))
        state = ars.replicate(dataclasses.replace(state, weights=policy.weights, normalizer=normalizer))
    mean, std = (np.asarray(x, np.float64) for x in ars.whitening(state.normalizer))
    draws = jax.jit(ars.perturbations)
    starts = jax.jit(jax.vmap(env.reset))
    model = sensing_model(env)
    threads = available_cores()
    datas = [mujoco.MjData(model) for _ in range(threads)]

    t0 = time.perf_counter()
    jax.block_until_ready(ars.iteration(state))
    compile_s = time.perf_counter() - t0
    mjx_s, peer_s, mjx_len, peer_len = [], [], [], []
    with rollout.Rollout(nthread=threads) as pool:
        for _ in range(reps + 1):
            _, _, weights, rngs, conditions = draws(state)
            first = starts(rngs, conditions)
            qpos, qvel = (np.asarray(x, np.float64) for x in (first.data.qpos, first.data.qvel))
            t0 = time.perf_counter()
            new_state, metrics = ars.iteration(state)
            metrics = jax.device_get(metrics)
            mjx_s.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            steps = peer_episodes(
                env,
                model,
                pool,
                datas,
                np.asarray(weights, np.float64),
                mean,
                std,
                cfg.policy.action_scale,
                qpos,
                qvel,
            )
            peer_s.append(time.perf_counter() - t0)
            mjx_len.append(float(metrics["sim_steps"]))
            peer_len.append(float(steps.sum()))
            state = new_state
            mean, std = (np.asarray(x, np.float64) for x in ars.whitening(state.normalizer))
    mjx_s, peer_s, mjx_len, peer_len = mjx_s[1:], peer_s[1:], mjx_len[1:], peer_len[1:]
    return {
        "batch": 2 * directions,
        "devices": len(jax.devices()),
        "threads": threads,
        "mjx_s": statistics.median(mjx_s),
        "peer_s": statistics.median(peer_s),
        "mjx_steps": statistics.median(mjx_len),
        "peer_steps": statistics.median(peer_len),
        "compile_s": compile_s,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="policies/paper.npz", help="'' starts from W = 0")
    parser.add_argument("--directions", type=int, nargs="+", default=[32, 128])
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    jax.config.update("jax_num_cpu_devices", available_cores())
    rows = [measure(n, args.policy or None, args.reps) for n in args.directions]
    start = f"policy {args.policy}" if args.policy else "W = 0"
    print(f"One ARS iteration, MJX vs native MuJoCo; {start}; medians of {args.reps} iterations\n")
    print(
        "| batch | MJX devices | native threads | MJX iteration s | native s | MJX useful steps/s "
        "| native steps/s | MJX / native speed | episode steps MJX / native | MJX compile s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['batch']} | {r['devices']} | {r['threads']} | {r['mjx_s']:.2f} | {r['peer_s']:.2f} "
            f"| {r['mjx_steps'] / r['mjx_s'] / 1e3:.1f}k | {r['peer_steps'] / r['peer_s'] / 1e3:.1f}k "
            f"| {r['peer_s'] / r['mjx_s']:.2f} | {r['mjx_steps'] / r['peer_steps']:.3f} "
            f"| {r['compile_s']:.0f} |"
        )


if __name__ == "__main__":
    main()
