"""Session-scoped fixtures shared by the test files.

XLA compiles each distinct jitted function (and each distinct input shape) in ~10-20 s on this machine, so
the suite compiles only a handful and reuses them:

- `reset_batch`: `jit(vmap(env.reset))` of the shared environment (`env`), always called with `BATCH` rngs;
- `rollout`: `jit(vmap(scan(env.step)))` over `STEPS` control steps, always called with `BATCH` states;
- `observe_batch`: `jit(vmap(env.observe))`, to refresh the observation of edited start states (small);
- `mjx_forward`: `jit(mjx.forward)`, always called on `mjx.put_data` of a native MjData;
- `small_env_fns`: `jit(reset)` / `jit(step)` of one non-default environment (100 Hz, horizon 50, no start
  perturbation), used for the action-repeat, horizon and symmetric-start tests.

Two rollouts are run once per session and shared: `drop_run` (drops of several heights, slew actions,
the MJX-vs-native trajectory) and `edge_run` (starts edited to sit just inside / outside each limit).
One training run is shared too: `uninterrupted`, the `TINY` config trained from scratch (the reference
for resume, determinism and fault tests).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

# Two CPU devices, as the CLI sets up on this 2-core machine, so the sharded rollout path is tested.
jax.config.update("jax_num_cpu_devices", 2)

from hopper_mjx import programs  # noqa: E402
from hopper_mjx.conditions import Conditions  # noqa: E402
from hopper_mjx.config import ARSConfig, EvaluationConfig, RuntimeConfig, TrainConfig  # noqa: E402
from hopper_mjx.env import ACTION_SIZE, EnvParams, HopperEnv, State  # noqa: E402
from hopper_mjx.train import MACHINE, train  # noqa: E402

with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

# The suite runs on two pytest-xdist workers (pyproject addopts: `-n 2 --dist loadfile`): XLA compiles
# on one core, so two workers compile two programs at once. A file's tests stay on one worker, so that
# its module fixtures compile once; a session fixture compiles once per worker that uses it (grouping
# the three files that share `uninterrupted` on one worker measured slower: 621 s against 586 s).

BATCH = 8  # environments per rollout call: every call uses this size, so one compile serves all
STEPS = 1000  # control steps per rollout call (1 s at the default 1000 Hz)

# Rows of `drop_run`.
DROP_HEIGHTS = (1.0, 0.6, 0.3, 0.1)  # rows 0-3: seeded (default-perturbed) drops, zero action
ROW_SLEW = 4  # 1 m symmetric drop, all cables commanded +-1 m (bang-bang): motors at full speed
SLEW_SWITCH = (150, 600)  # control steps where the slew row's command flips sign (+, then -, then +)
ROW_NATIVE = 5  # 0.05 m drop, 5e-5 rad tilt, sinusoidal actions: the MJX-vs-native trajectory
ROW_WOBBLE = 6  # 0.3 m drop, antisymmetric bang-bang actions that rock the leg inside the frame
ROW_SEED2 = 7  # 1 m drop, zero action, another seed
NATIVE_TILT = 5e-5  # rad, about the horizontal axis (0.6, 0.8, 0)
NATIVE_DROP = 0.05  # m

# Rows of `edge_run`: each start is the default 1 m drop (seed 0) edited as named.
LIMIT_MARGIN_DEG = 1.0
EDGE_ROWS = (
    "leg_over",  # both bodies tilted leg_limit + 1 deg about x (frame tilt stays far below its limit)
    "leg_under",  # both bodies tilted leg_limit - 1 deg
    "frame_over",  # frame alone tilted frame_limit + 1 deg about y, leg vertical
    "frame_under",  # frame alone tilted frame_limit - 1 deg about y
    "yaw",  # both bodies yawed 90 deg about z: not a tilt
    "nan",  # a NaN in the frame's velocity
    "horizon",  # step counter at horizon - HORIZON_LEFT
    "plain",  # untouched
)
HORIZON_LEFT = 10

# A training run small enough to repeat in every resume / fault test (4 iterations, ~1 s after compile).
TINY = TrainConfig(
    seed=3,
    iterations=4,
    env=EnvParams(drop_height=0.05, horizon_steps=1000),
    ars=ARSConfig(num_directions=2, top_directions=1),
    evaluation=EvaluationConfig(every=2, episodes=2),
    runtime=RuntimeConfig(num_devices=1, chunk_control_steps=50, checkpoint_every=2),
)

STAND_REFERENCE = json.loads((Path(__file__).parent / "data" / "stand_reference.json").read_text())
"""Fingerprints of `drop_run` and of `uninterrupted`'s metrics and policy, as recorded by the code
before tasks existed: the standing task must reproduce them bit for bit."""

SMALL_PARAMS = EnvParams(control_frequency_hz=100.0, horizon_steps=50, start_tilt_deg=0.0, start_ang_vel=0.0)


@dataclasses.dataclass
class Trajectory:
    """A batched rollout as numpy arrays; index [b, t] is environment b after control step t + 1."""

    qpos: np.ndarray
    qvel: np.ndarray
    act: np.ndarray
    obs: np.ndarray
    done: np.ndarray
    steps: np.ndarray
    reward: np.ndarray
    diverged: np.ndarray


@dataclasses.dataclass
class Run:
    """The start states, the actions and the trajectory of one `rollout` call."""

    start: State
    actions: np.ndarray
    traj: Trajectory


def axis_angle_quat(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation by `angle` (rad) about `axis`."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * a])


def edit_start(
    observe: Callable[[mjx.Data], jax.Array],
    state: State,
    qpos: np.ndarray | None = None,
    qvel: np.ndarray | None = None,
    steps: Any = None,
) -> State:
    """Batched `state` with its qpos / qvel / step counter replaced (float32 like the env) and its
    observation recomputed by `observe` (batched env.observe)."""
    data = state.data
    if qpos is not None:
        data = data.replace(qpos=jnp.asarray(qpos, jnp.float32))
    if qvel is not None:
        data = data.replace(qvel=jnp.asarray(qvel, jnp.float32))
    new = dataclasses.replace(state, data=data, obs=observe(data))
    if steps is not None:
        new = dataclasses.replace(new, steps=jnp.asarray(steps, jnp.int32))
    return new


@pytest.fixture(scope="session", autouse=True)
def no_program_store() -> Iterator[None]:
    """An in-process `hopper-mjx` command turns JAX's compilation cache on for the rest of the session,
    and with it the program store, which would then stand between a test and the functions it hands
    to `iterate` or the evaluator. The store is tested with folders of its own
    (tests/test_programs.py) and in the CLI's own processes (tests/test_faults.py). Session-wide, so
    that it also holds for the session's shared evaluators and builds."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(programs, "folder", lambda: None)
        yield


@pytest.fixture(scope="session")
def env() -> HopperEnv:
    """The paper's environment (1000 Hz control, heading-axis observation) with "change" actions: the
    shared rollouts below drive the motors with per-step slews and bang-bang changes, the way the
    physics tests need them moved (to both rest-length limits, at the motor's speed)."""
    e = HopperEnv(EnvParams(action_meaning="change"))
    # The tests index qpos / qvel directly: frame free joint first, then the leg's.
    m = e.mj_model
    assert list(m.jnt_qposadr) == [0, 7] and list(m.jnt_dofadr) == [0, 6]
    assert [m.body(int(b)).name for b in m.jnt_bodyid] == ["frame", "leg"]
    return e


@pytest.fixture(scope="session")
def reset_batch(env: HopperEnv) -> Callable[[jax.Array, jax.Array], State]:
    """jit(vmap(env.reset)) from drop heights under otherwise nominal conditions; call it with BATCH rngs
    and BATCH drop heights only."""
    return jax.jit(jax.vmap(lambda rng, height: env.reset(rng, Conditions.nominal(height))))


@pytest.fixture(scope="session")
def observe_batch(env: HopperEnv) -> Callable[[mjx.Data], jax.Array]:
    """jit(vmap(env.observe)), to refresh the observation of edited start states."""
    return jax.jit(jax.vmap(env.observe))


@pytest.fixture(scope="session")
def rollout(env: HopperEnv) -> Callable[[State, np.ndarray], Trajectory]:
    """Run BATCH environments for STEPS control steps of env.step under the given actions."""

    def one(state: State, actions: jax.Array):
        def body(s: State, a: jax.Array):
            s = env.step(s, a)
            return s, (s.data.qpos, s.data.qvel, s.data.act, s.obs, s.done, s.steps, s.reward, s.diverged)

        return jax.lax.scan(body, state, actions)[1]

    compiled = jax.jit(jax.vmap(one))

    def run(start: State, actions: np.ndarray) -> Trajectory:
        assert actions.shape == (BATCH, STEPS, ACTION_SIZE)
        out = jax.device_get(compiled(start, jnp.asarray(actions, jnp.float32)))
        return Trajectory(*(np.asarray(x) for x in out))

    return run


@pytest.fixture(scope="session")
def mjx_forward() -> Callable[[Any, mjx.Data], mjx.Data]:
    """jit(mjx.forward), shared by the cable-law and pretension tests."""
    return jax.jit(mjx.forward)


def _native_actions() -> np.ndarray:
    """Bottom cables 0.4 mm * sin(2 pi 2 t), top cables 0.4 mm * cos(2 pi 3 t): moves every rest length
    (at or near the motor's speed limit) while keeping the structure upright for the whole second."""
    t = np.arange(STEPS) * 1e-3
    bottom = 4e-4 * np.sin(2 * np.pi * 2.0 * t)
    top = 4e-4 * np.cos(2 * np.pi * 3.0 * t)
    return np.concatenate([np.repeat(bottom[:, None], 4, 1), np.repeat(top[:, None], 4, 1)], axis=1)


@pytest.fixture(scope="session")
def drop_run(reset_batch: Callable, observe_batch: Callable, rollout: Callable) -> Run:
    """One rollout of BATCH seeded drops; see the ROW_* constants for what each row is."""
    heights = np.array([*DROP_HEIGHTS, 1.0, NATIVE_DROP, 0.3, 1.0], dtype=np.float32)
    rngs = jax.random.split(jax.random.key(0), BATCH)
    start = reset_batch(rngs, jnp.asarray(heights))

    qpos = np.array(start.data.qpos)
    qvel = np.array(start.data.qvel)
    quat = axis_angle_quat((0.6, 0.8, 0.0), NATIVE_TILT)
    qpos[ROW_NATIVE, 3:7] = quat
    qpos[ROW_NATIVE, 10:14] = quat
    qvel[ROW_NATIVE] = 0.0
    # The slew row starts exactly upright and still, so that it stays up while the cables run from one
    # rest-length limit to the other (a perturbed start falls once the cables go slack).
    qpos[ROW_SLEW, 3:7] = qpos[ROW_SLEW, 10:14] = (1.0, 0.0, 0.0, 0.0)
    qvel[ROW_SLEW] = 0.0
    start = edit_start(observe_batch, start, qpos=qpos, qvel=qvel)

    actions = np.zeros((BATCH, STEPS, ACTION_SIZE))
    first, second = SLEW_SWITCH
    actions[ROW_SLEW, :first] = 1.0
    actions[ROW_SLEW, first:second] = -1.0
    actions[ROW_SLEW, second:] = 1.0
    actions[ROW_NATIVE] = _native_actions()
    square = np.sign(np.sin(2 * np.pi * 4.0 * np.arange(STEPS) * 1e-3 + 0.1))[:, None]
    actions[ROW_WOBBLE] = 0.02 * square * np.array([1, 0, -1, 0, -1, 0, 1, 0])
    return Run(start=start, actions=actions, traj=rollout(start, actions))


@pytest.fixture(scope="session")
def edge_run(env: HopperEnv, reset_batch: Callable, observe_batch: Callable, rollout: Callable) -> Run:
    """One rollout of BATCH 1 m drops whose starts are edited as EDGE_ROWS names, under zero action."""
    p = env.params
    rngs = jnp.stack([jax.random.key(0)] * BATCH)
    start = reset_batch(rngs, jnp.full((BATCH,), 1.0, jnp.float32))
    qpos = np.array(start.data.qpos)
    qvel = np.array(start.data.qvel)
    steps = np.zeros(BATCH, np.int32)
    upright = np.array([1.0, 0.0, 0.0, 0.0])
    qpos[:, 3:7] = upright
    qpos[:, 10:14] = upright
    qvel[:] = 0.0
    row = {name: i for i, name in enumerate(EDGE_ROWS)}
    for name, deg in (("leg_over", LIMIT_MARGIN_DEG), ("leg_under", -LIMIT_MARGIN_DEG)):
        q = axis_angle_quat((1.0, 0.0, 0.0), math.radians(p.leg_tilt_limit_deg + deg))
        qpos[row[name], 3:7] = q
        qpos[row[name], 10:14] = q
    for name, deg in (("frame_over", LIMIT_MARGIN_DEG), ("frame_under", -LIMIT_MARGIN_DEG)):
        qpos[row[name], 3:7] = axis_angle_quat((0.0, 1.0, 0.0), math.radians(p.frame_tilt_limit_deg + deg))
    yaw = axis_angle_quat((0.0, 0.0, 1.0), math.pi / 2)
    qpos[row["yaw"], 3:7] = yaw
    qpos[row["yaw"], 10:14] = yaw
    qvel[row["nan"], 0] = np.nan
    steps[row["horizon"]] = p.horizon_steps - HORIZON_LEFT
    start = edit_start(observe_batch, start, qpos=qpos, qvel=qvel, steps=steps)
    actions = np.zeros((BATCH, STEPS, ACTION_SIZE))
    return Run(start=start, actions=actions, traj=rollout(start, actions))


@pytest.fixture(scope="session")
def small_env() -> HopperEnv:
    """A non-default environment: 100 Hz control (10 simulation steps per env.step), horizon 50 steps,
    no start perturbation."""
    return HopperEnv(SMALL_PARAMS)


@pytest.fixture(scope="session")
def small_env_fns(small_env: HopperEnv) -> tuple[Callable, Callable]:
    """(jit(small_env.reset), jit(small_env.step))."""
    return jax.jit(small_env.reset), jax.jit(small_env.step)


def quat_mat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions (w, x, y, z), shape (..., 4) -> (..., 3, 3)."""
    w, x, y, z = np.moveaxis(np.asarray(quat, np.float64), -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def tilts_deg(qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(leg tilt from vertical, largest frame-edge elevation) in degrees, from qpos of shape (..., 14)."""
    frame, leg = quat_mat(qpos[..., 3:7]), quat_mat(qpos[..., 10:14])
    leg_tilt = np.degrees(np.arccos(np.clip(leg[..., 2, 2], -1.0, 1.0)))
    edge = np.maximum(np.abs(frame[..., 2, 0]), np.abs(frame[..., 2, 1]))
    return leg_tilt, np.degrees(np.arcsin(np.clip(edge, 0.0, 1.0)))


def first_done(done: np.ndarray) -> int | None:
    """Index of the first True in a 1-D array, or None."""
    return int(np.argmax(done)) if done.any() else None


def take(tree: Any, row: int) -> Any:
    """One environment of a batched pytree, as numpy (no per-leaf XLA dispatch)."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[row], tree)


def checkpoint_steps(run: Path) -> list[int]:
    """The committed checkpoint steps of a run folder (orbax's temporary folders excluded)."""
    return sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit())


def fingerprint(*parts: Any) -> str:
    """SHA-256 of arrays (their dtype, shape and bytes) and JSON-able values, in order: equal only
    when every bit is."""
    digest = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray | jax.Array):
            a = np.ascontiguousarray(np.asarray(part))
            digest.update(f"{a.dtype}{a.shape}".encode() + a.tobytes())
        else:
            digest.update(json.dumps(part, sort_keys=True).encode())
    return digest.hexdigest()


def learning_columns(rows: list[dict]) -> list[dict]:
    """Metric rows without the columns that measure the machine (`machine/`)."""
    return [{k: v for k, v in r.items() if not k.startswith(MACHINE)} for r in rows]


@pytest.fixture(scope="session")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, list[dict]]:
    """(run folder, metric rows) of TINY trained from scratch without interruption."""
    out = tmp_path_factory.mktemp("full")
    return out, train(TINY, out)
