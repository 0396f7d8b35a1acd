"""The evaluator's second engine: the same episodes on native MuJoCo C in float64.

A result that holds only in MJX could live off float32 round-off or an MJX artefact; this engine runs
the same MJCF with `mujoco.mj_step` in double precision, with the action, hold and termination
computed by the same `HopperTask` functions on numpy and the observation by MuJoCo's kinematics
(`NativeObserver`, checked against `HopperTask.observation`), from the same seeded starts (drawn by the
MJX environment's `reset` and cast to float64). `NativeEvaluator` answers the MJX `Evaluator`'s
`lengths_s` and `trace`, so every experiment of `hopper_mjx.evaluate` runs on either engine.

Episodes run one per task in worker processes (spawned: they import no JAX backend), as many as the
cores this process may use; the Python loop costs about 70 us per 1 ms step (36 us of it the
observation), measured here with other jobs on the cores.
"""

from __future__ import annotations

import collections
import concurrent.futures
import ctypes
import dataclasses
import functools
import math
import multiprocessing
import signal
import sys
from collections.abc import Callable
from typing import Any

import jax
import mujoco
import numpy as np

from hopper_mjx.conditions import MAX_LATENCY_STEPS, Conditions, native_model
from hopper_mjx.distributed import available_cores
from hopper_mjx.env import NODE_SITES, EnvParams, HopperEnv, HopperTask
from hopper_mjx.lqr import LQRController, design_lqr
from hopper_mjx.policy import LinearPolicy


@dataclasses.dataclass(frozen=True)
class NativePolicy:
    """A LinearPolicy's arrays in float64 numpy, picklable for the workers."""

    weights: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    action_scale: float

    @classmethod
    def of(cls, policy: LinearPolicy) -> NativePolicy:
        arrays = (np.asarray(a, np.float64) for a in (policy.weights, policy.mean, policy.std))
        return cls(*arrays, float(policy.action_scale))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.action_scale * (self.weights @ ((obs - self.mean) / self.std))


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """One native episode: its start, its controller ("policy", "lqr" or "zero"), its conditions (one
    row of numpy scalars: `Conditions.row`), the seed of its sensor noise, and, if `every` > 0, a
    trace of `count` + 1 records taken every `every` control steps."""

    qpos: np.ndarray
    qvel: np.ndarray
    controller: str
    conditions: Conditions
    noise_seed: int = 0
    every: int = 0
    count: int = 0


class NativeObserver:
    """The observation of a native `MjData`, by MuJoCo's own kinematics: site positions after
    `mj_kinematics`, site velocities by `mj_objectVelocity` after `mj_comPos` / `mj_comVel`, the
    heading from the frame's `xmat`. The same quantities as `HopperTask.observation` (which
    `test_native` checks against MJX along a trajectory, like this), at a tenth of its numpy cost:
    in a Python loop over steps, that path's small-array operations took about 200 us per step."""

    def __init__(self, task: HopperTask):
        m = self.model = task.mj_model
        self.heading = task.params.observation_frame == "heading"
        self.frame = m.body("frame").id
        self.sites = [m.site(name).id for name in NODE_SITES]
        self._velocity = np.zeros(6)

    def __call__(self, d: mujoco.MjData) -> np.ndarray:
        m = self.model
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        rel = d.site_xpos[self.sites] - d.xipos[self.frame]
        vel = np.empty((len(self.sites), 3))
        for i, site in enumerate(self.sites):
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, site, self._velocity, 0)
            vel[i] = self._velocity[3:]
        if self.heading:
            frame = d.xmat[self.frame]  # row-major 3x3: [0] is xx, [3] is yx
            yaw = math.atan2(frame[3], frame[0])
            c, s = math.cos(yaw), math.sin(yaw)
            unturn = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
            rel, vel = rel @ unturn.T, vel @ unturn.T
        return np.concatenate([d.act, rel.ravel(), vel.ravel()])


def probe(task: HopperTask, qpos: np.ndarray, act: np.ndarray, obs: np.ndarray) -> dict[str, Any]:
    """What a trace keeps, as the MJX evaluator's probe does."""
    leg, frame, yaw = task.angles(qpos, np)
    return {
        "leg_tilt_deg": np.degrees(leg),
        "frame_tilt_deg": np.degrees(frame),
        "yaw_deg": np.degrees(yaw),
        "obs": obs.astype(np.float32),
        "qpos": qpos.copy(),
        "act": act.copy(),
    }


@functools.cache
def _lqr(task: HopperTask) -> LQRController:
    return design_lqr(task.mj_model)


def _decide(task: HopperTask, policy: NativePolicy, spec: EpisodeSpec, d: mujoco.MjData, obs: np.ndarray):
    if spec.controller == "lqr":
        period_s = int(spec.conditions.hold) * task.action_repeat * task.dt
        velocity = _lqr(task).native_velocity(d.qpos, d.qvel, d.act)
        return task.action_for_target(d.act, d.act + velocity * period_s)
    if spec.controller == "policy":
        return policy(obs)
    return np.zeros(task.action_size)


def control_step(
    task: HopperTask,
    d: mujoco.MjData,
    target: np.ndarray,
    steps: int,
    horizon_steps: int,
    conditions: Conditions | None = None,
    model: mujoco.MjModel | None = None,
) -> tuple[int, bool]:
    """`HopperEnv.step`'s simulation steps toward `target`, natively: (steps upright so far, alive).

    The motor command each simulation step is (target - rest length) / dt, clamped by the model's
    ctrlrange; the episode's push (`conditions`) acts on the frame while it lasts; `model` is the
    episode's (its parameter scales applied), the task's by default. A step that leaves the hopper
    tilted past a limit or diverged (non-finite or too fast a state, or MuJoCo's own reset after a bad
    acceleration) ends the episode, as does reaching `horizon_steps`.
    """
    model = task.mj_model if model is None else model
    for _ in range(task.action_repeat):
        d.ctrl[:] = (target - d.act) / task.dt
        if conditions is not None:
            pushing = int(conditions.push_start_step) <= steps < int(conditions.push_end_step)
            d.xfrc_applied[task.frame_body, :3] = conditions.push_force if pushing else 0.0
        mujoco.mj_step(model, d)
        if not task.standing_natively(d):
            return steps, False
        steps += 1
        if steps >= horizon_steps:
            return steps, False
    return steps, True


def run_episode(
    task: HopperTask,
    policy: NativePolicy,
    spec: EpisodeSpec,
    horizon_steps: int,
    observe: NativeObserver | None = None,
    on_step: Callable[[mujoco.MjData], bool] | None = None,
) -> tuple[int, dict[str, np.ndarray] | None]:
    """(simulation steps upright, trace or None) of one episode. Every `hold` control steps the
    controller decides a target, held until the next decision; a non-finite action ends the episode,
    as does, when traced, its last record. `on_step(data)` (a viewer, a recorder) sees the state after
    every control step, the start included; returning False ends the episode there.

    The episode's conditions apply as in `HopperEnv.step`: the parameter scales (`native_model`), the
    push, the hold, the end step (if before the horizon), and the policy reading the observation
    `latency_steps` control steps old plus noise (numpy's, seeded by `spec.noise_seed`: the same
    distribution as MJX's, not the same draws).
    """
    c = spec.conditions
    horizon_steps = min(horizon_steps, int(c.end_step))
    model = native_model(task.mj_model, c) if c.scales_parameters() else task.mj_model
    observe = observe or NativeObserver(task)
    noise = np.random.default_rng(spec.noise_seed)
    noise_scale = c.noise_scale(np)
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.act[:] = spec.qpos, spec.qvel, task.act0
    target = task.act0.copy()
    obs = observe(d)
    history = collections.deque([obs] * (MAX_LATENCY_STEPS + 1), maxlen=MAX_LATENCY_STEPS + 1)
    records = [probe(task, d.qpos, d.act, obs)] if spec.every else []
    steps, control, alive, hold = 0, 0, True, int(c.hold)
    if on_step is not None:
        alive = on_step(d)
    while alive and not (spec.every and len(records) > spec.count):
        if control % hold == 0:
            sensed = history[int(c.latency_steps)] + noise_scale * noise.standard_normal(len(obs))
            action = _decide(task, policy, spec, d, sensed)
            if not np.all(np.isfinite(action)):
                break
            target = task.target(d.act, action, np)
        steps, alive = control_step(task, d, target, steps, horizon_steps, c, model)
        control += 1
        if on_step is not None and not on_step(d):
            break
        obs = observe(d)
        history.appendleft(obs)
        if spec.every and control % spec.every == 0:
            records.append(probe(task, d.qpos, d.act, obs))
    if not spec.every:
        return steps, None
    records += [probe(task, d.qpos, d.act, obs)] * (spec.count + 1 - len(records))  # the final state
    return steps, {k: np.stack([r[k] for r in records]) for k in records[0]}


_WORKER: dict[str, Any] = {}


PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


def _die_with_parent() -> None:
    """Have Linux end this worker when the process that started it dies. A killed evaluation (e.g.
    `pkill -f robustness.py`) would otherwise leave its workers running the episodes they hold, for
    as long as an hour of both cores; Ctrl-C reaches them anyway (same process group)."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _init_worker(params: EnvParams) -> None:
    _die_with_parent()
    _WORKER["task"] = HopperTask(params)
    _WORKER["observe"] = NativeObserver(_WORKER["task"])


def _run(args: tuple[NativePolicy, EpisodeSpec, int]) -> tuple[int, dict[str, np.ndarray] | None]:
    return run_episode(_WORKER["task"], *args, observe=_WORKER["observe"])


class NativeEvaluator:
    """The MJX `Evaluator`'s interface (`lengths_s`, `trace`, `env`, `horizon_s`) on native MuJoCo."""

    engine = "native"

    def __init__(self, env: HopperEnv, workers: int | None = None):
        self.env = env
        self.workers = workers or available_cores()
        self._starts = jax.jit(jax.vmap(env.reset))

    @property
    def horizon_s(self) -> float:
        return self.env.params.horizon_steps * self.env.dt

    def starts(self, rngs: jax.Array, conditions: Conditions) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) in float64 of the MJX environment's seeded starts under `conditions` (rows)."""
        state = self._starts(rngs, conditions)
        return np.asarray(state.data.qpos, np.float64), np.asarray(state.data.qvel, np.float64)

    def _map(self, policy: LinearPolicy, specs: list[EpisodeSpec]) -> list[tuple[int, Any]]:
        native, horizon = NativePolicy.of(policy), self.env.params.horizon_steps
        jobs = [(native, spec, horizon) for spec in specs]
        if self.workers == 1:
            _init_worker(self.env.params)
            return [_run(job) for job in jobs]
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(
            self.workers, mp_context=context, initializer=_init_worker, initargs=(self.env.params,)
        ) as pool:
            return list(pool.map(_run, jobs, chunksize=max(1, len(jobs) // (8 * self.workers))))

    def lengths_s(
        self, policy: LinearPolicy, controller: str, conditions, episodes: int, seed: int
    ) -> np.ndarray:
        """Episode lengths (s), shape (conditions, episodes), from the seeds the MJX evaluator uses."""
        c = len(conditions.hold)
        rngs = np.tile(np.asarray(jax.random.split(jax.random.PRNGKey(seed), episodes)), (c, 1))
        rows = conditions.per_episode(episodes)
        qpos, qvel = self.starts(rngs, rows)
        specs = [
            EpisodeSpec(qpos[i], qvel[i], controller, rows.row(i), noise_seed=seed * 1_000_003 + i)
            for i in range(c * episodes)
        ]
        steps = np.array([s for s, _ in self._map(policy, specs)])
        return steps.reshape(c, episodes) * self.env.dt

    def trace(
        self,
        policy: LinearPolicy,
        episodes: int,
        seed: int,
        every: int,
        count: int,
        conditions: Conditions | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """As `Evaluator.trace`: episodes under `conditions` (one row each; default the task's),
        recorded every `every` steps."""
        rngs = jax.random.split(jax.random.PRNGKey(seed), episodes)
        if conditions is None:
            conditions = Conditions.nominal(self.env.params.drop_height, episodes, np)
        qpos, qvel = self.starts(rngs, conditions)
        specs = [
            EpisodeSpec(qpos[i], qvel[i], "policy", conditions.row(i), every=every, count=count)
            for i in range(episodes)
        ]
        results = self._map(policy, specs)
        records = {k: np.stack([r[k] for _, r in results]) for k in results[0][1]}
        return np.array([s for s, _ in results]) * self.env.dt, records
