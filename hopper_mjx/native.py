"""The evaluator's second engine: the same episodes on native MuJoCo C in float64.

A result that holds only in MJX could live off float32 round-off or an MJX artefact; this engine runs
the same MJCF with MuJoCo's C step in double precision, with the action, hold and termination computed
by the same `HopperPhysics` functions on numpy, from the same seeded starts (drawn by the MJX
environment's `reset` and cast to float64). `NativeEvaluator` answers the MJX `Evaluator`'s
`lengths_s` and `trace`, so every experiment of `hopper_mjx.evaluate` runs on either engine.

Each worker process (spawned: it imports no JAX backend; as many as the cores this process may use)
advances a batch of episodes together, one `MjData` each, so that the observation, the policy and the
termination are a few numpy operations per control step for the whole batch rather than per episode.
Each simulation step is `mj_step1` (positions, velocities and the observation's sensors of the current
state) then `mj_step2` (forces, solver, Euler step), which for this model is `mj_step` split in two: the
observation the policy reads is the one MuJoCo has just computed for the step, not a second kinematics
pass. The solver's warm start carries over from step to step as in a plain `mj_step` loop.
"""

from __future__ import annotations

import concurrent.futures
import ctypes
import dataclasses
import functools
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
from hopper_mjx.env import MODEL_PATH, NODE_SITES, EnvParams, HopperEnv, HopperPhysics
from hopper_mjx.lqr import LQRController, design_lqr
from hopper_mjx.policy import LinearPolicy

BADQACC = mujoco.mjtWarning.mjWARN_BADQACC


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
        """Actions of a batch of observations (rows). A product and a sum over the last axis rather
        than a matrix product, whose BLAS kernel (and so its rounding) depends on the number of rows:
        an episode gets the same bits whichever batch it runs in."""
        whitened = (obs - self.mean) / self.std
        return self.action_scale * np.sum(whitened[:, None, :] * self.weights, axis=-1)


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """One native episode: its start, its controller ("policy", "lqr" or "zero" in `run_episodes`;
    "agent" when the Gymnasium environment's caller decides), its conditions (one
    row of numpy scalars: `Conditions.row`), the seed of its sensor noise, and, if `every` > 0, a
    trace of `count` + 1 records taken every `every` control steps."""

    qpos: np.ndarray
    qvel: np.ndarray
    controller: str
    conditions: Conditions
    noise_seed: int = 0
    every: int = 0
    count: int = 0


def sensing_model(physics: HopperPhysics) -> mujoco.MjModel:
    """The task model with the observation's inputs added as sensors, which MuJoCo computes in C
    within `mj_step1`: node positions and velocities (world), the frame's centre of mass and its x
    axis (for the heading). Sensors are outputs only: the physics is the model's."""
    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))
    site, body = mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_BODY
    for kind in (mujoco.mjtSensor.mjSENS_FRAMEPOS, mujoco.mjtSensor.mjSENS_FRAMELINVEL):
        for name in NODE_SITES:
            spec.add_sensor(type=kind, objtype=site, objname=name)
    spec.add_sensor(type=mujoco.mjtSensor.mjSENS_FRAMEPOS, objtype=body, objname="frame")
    spec.add_sensor(
        type=mujoco.mjtSensor.mjSENS_FRAMEXAXIS, objtype=mujoco.mjtObj.mjOBJ_XBODY, objname="frame"
    )
    model = spec.compile()
    model.actuator_actrange[:] = physics.mj_model.actuator_actrange  # a config's rest_length_max
    return model


def observe(physics: HopperPhysics, act: np.ndarray, sensors: np.ndarray) -> np.ndarray:
    """The 44 observations (`HopperPhysics.observation`) of a batch of rows, from their rest lengths and
    `sensing_model`'s readings."""
    nodes = len(NODE_SITES)
    pos = sensors[:, : 3 * nodes].reshape(-1, nodes, 3)
    vel = sensors[:, 3 * nodes : 6 * nodes].reshape(-1, nodes, 3)
    rel = pos - sensors[:, None, 6 * nodes : 6 * nodes + 3]
    if physics.params.observation_frame == "heading":
        axis = sensors[:, 6 * nodes + 3 :]
        yaw = np.arctan2(axis[:, 1], axis[:, 0])
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        rel, vel = (
            np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)
            for v in (rel, vel)
        )
    return np.concatenate([act, rel.reshape(len(act), -1), vel.reshape(len(act), -1)], axis=1)


def probe(physics: HopperPhysics, qpos: np.ndarray, act: np.ndarray, obs: np.ndarray) -> dict[str, Any]:
    """What a trace keeps, as the MJX evaluator's probe does."""
    leg, frame, yaw = physics.angles(qpos, np)
    return {
        "leg_tilt_deg": np.degrees(leg),
        "frame_tilt_deg": np.degrees(frame),
        "yaw_deg": np.degrees(yaw),
        "obs": obs.astype(np.float32),
        "qpos": qpos.copy(),
        "act": act.copy(),
    }


@functools.cache
def _lqr(physics: HopperPhysics) -> LQRController:
    return design_lqr(physics.mj_model)


class _Batch:
    """The MjData of a batch of episodes (each with its own model) and views of the fields the loop
    reads and writes, taken once: going through MjData each step costs up to a microsecond an access
    (1.2 us for the warning counter, measured), more than copying out of a kept view."""

    def __init__(self, physics: HopperPhysics, specs: list[EpisodeSpec]):
        base = sensing_model(physics)
        self.models = [
            native_model(base, s.conditions) if s.conditions.scales_parameters() else base for s in specs
        ]
        self.datas = [mujoco.MjData(m) for m in self.models]
        for m, d, s in zip(self.models, self.datas, specs, strict=True):
            d.qpos[:], d.qvel[:], d.act[:] = s.qpos, s.qvel, physics.act0
            mujoco.mj_step1(m, d)
        self.qpos = [d.qpos for d in self.datas]
        self.qvel = [d.qvel for d in self.datas]
        self.act = [d.act for d in self.datas]
        self.ctrl = [d.ctrl for d in self.datas]
        self.sensors = [d.sensordata for d in self.datas]
        self.warnings = [d.warning.number for d in self.datas]
        self.push = [d.xfrc_applied[physics.frame_body, :3] for d in self.datas]

    def gather(self, field: list[np.ndarray], rows: list[int]) -> np.ndarray:
        return np.stack([field[i] for i in rows])

    def step(self, rows: list[int], ctrl: np.ndarray, first: bool) -> None:
        """One simulation step of `rows` with motor commands `ctrl`; `first`: their `mj_step1` is
        done (the loop's sensing after the last control step)."""
        for i, u in zip(rows, ctrl, strict=True):
            m, d = self.models[i], self.datas[i]
            if not first:
                mujoco.mj_step1(m, d)
            self.ctrl[i][:] = u
            mujoco.mj_step2(m, d)

    def sense(self, rows: list[int], alive: np.ndarray) -> None:
        """`mj_step1` of the rows still alive; for an ended row its kinematics and sensors only, without
        `mj_step1`'s checks, which would reset a non-finite last state."""
        for i in rows:
            m, d = self.models[i], self.datas[i]
            if alive[i]:
                mujoco.mj_step1(m, d)
            else:
                mujoco.mj_fwdPosition(m, d)
                mujoco.mj_sensorPos(m, d)
                mujoco.mj_fwdVelocity(m, d)
                mujoco.mj_sensorVel(m, d)


class Episodes:
    """A batch of native episodes advanced one control step at a time, by whoever decides their actions:
    `run_episodes` (a policy, the LQR, zero) or the Gymnasium environment (an agent's action).

    Each episode's conditions apply as in `HopperEnv.step`: the parameter scales (`native_model`), the
    push on the frame, the hold, the end step, and the controller reading the observation
    `latency_steps` control steps old plus noise (numpy's, seeded by the spec's `noise_seed`: the same
    distribution as MJX's, not the same draws). Every `hold` control steps an episode decides a target
    (`decide`), held until its next decision; a non-finite action ends the episode. The motor command of
    every simulation step is (target - rest length) / dt, clamped by the model's ctrlrange. A step that
    leaves the hopper tilted past a limit or diverged (non-finite or too fast a state, or MuJoCo's own
    reset after a bad acceleration) ends the episode, as does reaching the horizon or its end step.
    The task (`physics.task`, `hopper_mjx.tasks`) runs on numpy after every control step, as in MJX:
    its observations follow the body's, its rewards add up in `returns`, and its commands are drawn
    from numpy's generator seeded by the spec's `noise_seed` (the same distribution as MJX's)."""

    def __init__(self, physics: HopperPhysics, specs: list[EpisodeSpec], horizon_steps: int):
        self.physics, self.n, self.batch = physics, len(specs), _Batch(physics, specs)
        self.rows = jax.tree_util.tree_map(lambda *x: np.stack(x), *(s.conditions for s in specs))
        rows = self.rows
        self.horizon = np.minimum(horizon_steps, rows.end_step.astype(np.int64))
        self.hold, self.latency = rows.hold.astype(np.int64), rows.latency_steps.astype(np.int64)
        self.push_start = rows.push_start_step.astype(np.int64)
        self.push_end = rows.push_end_step.astype(np.int64)
        self.noise_scale = np.stack([s.conditions.noise_scale(np) for s in specs])
        self.noise = {
            i: np.random.default_rng(s.noise_seed) for i, s in enumerate(specs) if np.any(self.noise_scale[i])
        }
        everyone = list(range(self.n))
        self.act = self.batch.gather(self.batch.act, everyone)
        obs = observe(physics, self.act, self.batch.gather(self.batch.sensors, everyone))
        self.history = np.repeat(obs[:, None], MAX_LATENCY_STEPS + 1, axis=1)
        self.target = np.tile(physics.act0, (self.n, 1))
        self.steps = np.zeros(self.n, np.int64)
        self.alive = np.ones(self.n, bool)
        self.pushing = np.zeros(self.n, bool)
        self.control = 0
        self.returns = np.zeros(self.n)
        draws = physics.task.draws
        self.commands = [np.random.default_rng((s.noise_seed, 1)) for s in specs] if draws else []
        qpos = self.batch.gather(self.batch.qpos, everyone)
        self.task_state = physics.task.init(
            physics, qpos, self._uniforms(np.arange(self.n)), self.rows.command, np
        )

    def _uniforms(self, rows: np.ndarray) -> np.ndarray:
        """The uniforms of the next commands of `rows` (none for standing)."""
        draws = self.physics.task.draws
        if not draws:
            return np.zeros((len(rows), 0))
        return np.array([self.commands[i].random(draws) for i in rows])

    def task_observation(self, rows: np.ndarray) -> np.ndarray:
        """The task's observations of `rows` (after the body's), exact."""
        task = self.physics.task
        return task.observation(_rows(self.task_state, rows), np).reshape(len(rows), task.observation_size)

    def deciding(self) -> np.ndarray:
        """The episodes that decide a target at this control step."""
        return np.flatnonzero(self.alive & (self.control % self.hold == 0))

    def sensed(self, rows: np.ndarray) -> np.ndarray:
        """What the controllers of `rows` read now: their observation `latency_steps` control steps
        old, plus this decision's draw of their sensor noise."""
        sensed = self.history[rows, self.latency[rows]]
        for j in np.flatnonzero([i in self.noise for i in rows]):
            i = rows[j]
            sensed[j] += self.noise_scale[i] * self.noise[i].standard_normal(sensed.shape[1])
        if not self.physics.task.observation_size:
            return sensed
        return np.concatenate([sensed, self.task_observation(rows)], axis=1)

    def decide(self, rows: np.ndarray, action: np.ndarray) -> None:
        """Set the targets of `rows` from their actions; a non-finite action ends its episode."""
        finite = np.all(np.isfinite(action), axis=1)
        self.alive[rows[~finite]] = False
        ok = rows[finite]
        self.target[ok] = self.physics.target(self.act[ok], action[finite], np)

    def advance(self) -> np.ndarray:
        """One control step (`action_repeat` simulation steps) of the episodes alive; returns them."""
        physics, batch, alive, steps = self.physics, self.batch, self.alive, self.steps
        stepping = live = np.flatnonzero(alive)
        before = steps[stepping].copy()
        for repeat in range(physics.action_repeat):
            if not live.size:  # the last episode ended within this control step
                break
            push = (self.push_start[live] <= steps[live]) & (steps[live] < self.push_end[live])
            for i in live[push != self.pushing[live]]:
                self.pushing[i] = not self.pushing[i]
                batch.push[i][:] = self.rows.push_force[i] if self.pushing[i] else 0.0
            rows_now = live.tolist()
            batch.step(rows_now, (self.target[live] - self.act[live]) / physics.dt, first=repeat == 0)
            qpos, qvel = batch.gather(batch.qpos, rows_now), batch.gather(batch.qvel, rows_now)
            self.act[live] = batch.gather(batch.act, rows_now)
            reset = batch.gather(batch.warnings, rows_now)[:, BADQACC] > 0
            upright = ~reset & physics.sane(qpos, qvel, np) & physics.upright(qpos, np)
            steps[live] += upright
            alive[live] = upright & (steps[live] < self.horizon[live])
            live = live[alive[live]]
        self.control += 1
        if stepping.size:
            self._task_step(stepping, steps[stepping] - before)
        return stepping

    def _task_step(self, rows: np.ndarray, upright_steps: np.ndarray) -> None:
        """The task's step for `rows` after their control step (`HopperEnv.step`'s, on numpy)."""
        standing = self.alive[rows] | (self.steps[rows] >= self.horizon[rows])
        qpos = self.batch.gather(self.batch.qpos, rows.tolist())
        task = self.physics.task
        state, reward = task.step(
            self.physics,
            _rows(self.task_state, rows),
            qpos,
            upright_steps,
            standing,
            self._uniforms(rows),
            self.rows.command[rows],
            np,
        )
        for mine, new in zip(
            jax.tree_util.tree_leaves(self.task_state), jax.tree_util.tree_leaves(state), strict=True
        ):
            mine[rows] = new
        self.returns[rows] += reward

    def sense(self, stepped: np.ndarray) -> np.ndarray:
        """After `advance` (and anything watching it): the new observations of `stepped`, kept in their
        histories; returned."""
        self.batch.sense(stepped.tolist(), self.alive)
        obs = observe(
            self.physics, self.act[stepped], self.batch.gather(self.batch.sensors, stepped.tolist())
        )
        self.history[stepped] = np.concatenate([obs[:, None], self.history[stepped, :-1]], axis=1)
        return obs


def _rows(tree: Any, rows: np.ndarray) -> Any:
    return jax.tree_util.tree_map(lambda x: x[rows], tree)


def run_episodes(
    physics: HopperPhysics,
    policy: NativePolicy,
    specs: list[EpisodeSpec],
    horizon_steps: int,
    on_step: Callable[[mujoco.MjModel, mujoco.MjData], bool] | None = None,
) -> list[tuple[int, dict[str, np.ndarray] | None]]:
    """(simulation steps upright, trace or None) of each episode, run side by side (`Episodes`), each
    by its spec's controller; when traced, an episode also ends with its last record.
    `on_step(model, data)` (a viewer, a recorder; one episode only) sees the state after every control
    step, the start included; returning False ends the episode there.
    """
    if not specs:
        return []
    run, records = _play(physics, policy, specs, horizon_steps, on_step)
    results: list[tuple[int, dict[str, np.ndarray] | None]] = []
    for i in range(run.n):
        if not specs[i].every:
            results.append((int(run.steps[i]), None))
            continue
        final = probe(physics, run.batch.qpos[i], run.act[i], run.history[i, 0])
        trace = records[i] + [final] * (specs[i].count + 1 - len(records[i]))
        results.append((int(run.steps[i]), {k: np.stack([r[k] for r in trace]) for k in trace[0]}))
    return results


def final_task(
    physics: HopperPhysics, policy: NativePolicy, specs: list[EpisodeSpec], horizon_steps: int
) -> list[tuple[int, Any]]:
    """(simulation steps upright, the task's state at the end) of each episode, as `run_episodes`."""
    if not specs:
        return []
    run, _ = _play(physics, policy, specs, horizon_steps, None)
    return [(int(run.steps[i]), _rows(run.task_state, np.array(i))) for i in range(run.n)]


def _play(
    physics: HopperPhysics,
    policy: NativePolicy,
    specs: list[EpisodeSpec],
    horizon_steps: int,
    on_step: Callable[[mujoco.MjModel, mujoco.MjData], bool] | None,
) -> tuple[Episodes, list[list[dict[str, np.ndarray]]]]:
    """The episodes of `specs` run to their ends (`run_episodes`), with the records traced so far."""
    if on_step is not None and len(specs) != 1:
        raise ValueError("on_step watches one episode")
    run = Episodes(physics, specs, horizon_steps)
    batch, alive = run.batch, run.alive
    controller = np.array([s.controller for s in specs])
    every = np.array([s.every for s in specs])
    count = np.array([s.count for s in specs])
    everyone = range(run.n)
    records = [
        [probe(physics, batch.qpos[i], run.act[i], run.history[i, 0])] if every[i] else [] for i in everyone
    ]
    if on_step is not None:
        alive[0] = on_step(batch.models[0], batch.datas[0])
    while alive.any():
        deciding = run.deciding()
        if deciding.size:
            sensed = run.sensed(deciding)
            action = _decide(
                physics,
                policy,
                controller[deciding],
                run.act[deciding],
                run.hold[deciding],
                sensed,
                batch,
                deciding,
            )
            run.decide(deciding, action)
        stepping = run.advance()
        if on_step is not None and stepping.size:
            alive[0] &= on_step(batch.models[0], batch.datas[0])
        obs = run.sense(stepping)
        for j in np.flatnonzero((every[stepping] > 0) & (run.control % np.maximum(every[stepping], 1) == 0)):
            i = stepping[j]
            records[i].append(probe(physics, batch.qpos[i], run.act[i], obs[j]))
            alive[i] &= len(records[i]) <= count[i]
    return run, records


def _decide(
    physics: HopperPhysics,
    policy: NativePolicy,
    controllers: np.ndarray,
    act: np.ndarray,
    hold: np.ndarray,
    sensed: np.ndarray,
    batch: _Batch,
    rows: np.ndarray,
) -> np.ndarray:
    """The actions of the episodes `rows` of `batch` deciding this control step (their controllers,
    rest lengths, holds and sensed observations), each by its own controller: the policy on what it
    senses, the LQR on the true state over its hold, or zero."""
    action = np.zeros((len(rows), physics.action_size))
    by_policy = controllers == "policy"
    if by_policy.any():
        action[by_policy] = policy(sensed[by_policy])
    for j in np.flatnonzero(controllers == "lqr"):
        i = rows[j]
        period_s = int(hold[j]) * physics.action_repeat * physics.dt
        velocity = _lqr(physics).native_velocity(batch.qpos[i], batch.qvel[i], act[j])
        action[j] = physics.action_for_target(act[j], act[j] + velocity * period_s)
    return action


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
    _WORKER["physics"] = HopperPhysics(params)


def _run(args: tuple[Callable[..., list[tuple[int, Any]]], NativePolicy, list[EpisodeSpec], int]) -> Any:
    play, *rest = args
    return play(_WORKER["physics"], *rest)


class NativeEvaluator:
    """The MJX `Evaluator`'s interface (`lengths_s`, `trace`, `env`, `horizon_s`) on native MuJoCo."""

    engine = "native"

    def __init__(self, env: HopperEnv, workers: int | None = None):
        self.env = env
        self.workers = workers or available_cores()
        self._starts = jax.jit(jax.vmap(env.reset))
        self.episodes_done = 0  # read by a command's progress lines, from another thread

    @property
    def horizon_s(self) -> float:
        return self.env.params.horizon_steps * self.env.dt

    def starts(self, rngs: jax.Array, conditions: Conditions) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) in float64 of the MJX environment's seeded starts under `conditions` (rows)."""
        state = self._starts(rngs, conditions)
        return np.asarray(state.data.qpos, np.float64), np.asarray(state.data.qvel, np.float64)

    def _map(
        self, policy: LinearPolicy, specs: list[EpisodeSpec], play: Callable[..., Any] = run_episodes
    ) -> list[tuple[int, Any]]:
        """`play` (`run_episodes` or `final_task`) of `specs`, in order, dealt round-robin into one
        batch per worker, so that each worker gets a share of every condition. One batch each was
        faster than two (measured: 1.3-1.4x, 20 episodes per condition): a batch's numpy work per
        control step is shared by more episodes, and the share of a worker whose episodes end early
        is small."""
        native, horizon = NativePolicy.of(policy), self.env.params.horizon_steps
        if self.workers == 1:
            return play(self.env, native, specs, horizon)
        batches = min(len(specs), self.workers)
        jobs = [(play, native, specs[b::batches], horizon) for b in range(batches)]
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(
            self.workers, mp_context=context, initializer=_init_worker, initargs=(self.env.params,)
        ) as pool:
            done = list(pool.map(_run, jobs))
        results: list[tuple[int, Any]] = [(0, None)] * len(specs)
        for b, batch in enumerate(done):
            results[b::batches] = batch
        return results

    def lengths_s(
        self, policy: LinearPolicy, controller: str, conditions, episodes: int, seed: int
    ) -> np.ndarray:
        """Episode lengths (s), shape (conditions, episodes), from the seeds the MJX evaluator uses."""
        c, specs = self._grid(controller, conditions, episodes, seed)
        steps = np.array([s for s, _ in self._map(policy, specs)])
        self.episodes_done += len(specs)
        return steps.reshape(c, episodes) * self.env.dt

    def _grid(
        self, controller: str, conditions: Conditions, episodes: int, seed: int
    ) -> tuple[int, list[EpisodeSpec]]:
        """(conditions, the episodes' specs, condition-major): episode e of every condition starts
        from the e-th seeded start of `seed`, as in the MJX evaluator."""
        c = len(conditions.hold)
        rngs = np.tile(np.asarray(jax.random.split(jax.random.PRNGKey(seed), episodes)), (c, 1))
        rows = conditions.per_episode(episodes)
        qpos, qvel = self.starts(rngs, rows)
        return c, [
            EpisodeSpec(qpos[i], qvel[i], controller, rows.row(i), noise_seed=seed * 1_000_003 + i)
            for i in range(c * episodes)
        ]

    def final_task(
        self, policy: LinearPolicy, conditions: Conditions, episodes: int, seed: int
    ) -> tuple[np.ndarray, Any]:
        """As `Evaluator.final_task`: lengths (s) and the task's state at each episode's end, leaves
        of shape (condition, episode, ...), from the seeds the MJX evaluator uses."""
        c, specs = self._grid("policy", conditions, episodes, seed)
        results = self._map(policy, specs, final_task)
        self.episodes_done += len(specs)
        task = jax.tree_util.tree_map(
            lambda *x: np.stack(x).reshape(c, episodes, *np.shape(x[0])), *(t for _, t in results)
        )
        return np.array([s for s, _ in results]).reshape(c, episodes) * self.env.dt, task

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
        self.episodes_done += len(specs)
        records = {k: np.stack([r[k] for _, r in results]) for k in results[0][1]}
        return np.array([s for s, _ in results]) * self.env.dt, records
