"""The task layer of HopperEnv: shapes, termination, parameters, the observation, the seeded start."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import (
    BATCH,
    EDGE_ROWS,
    HORIZON_LEFT,
    LIMIT_MARGIN_DEG,
    SMALL_PARAMS,
    STAND_REFERENCE,
    STEPS,
    Run,
    fingerprint,
    first_done,
    quat_mat,
    take,
    tilts_deg,
)

from hopper_mjx.env import ACTION_SIZE, OBS_SIZE, EnvParams, HopperEnv, HopperPhysics

DT = 1e-3  # s
G = 9.81  # m/s^2
START_REST_LENGTH = 0.0824745  # m: 0.122474 node distance - 0.04 m pretension stretch
# Node positions relative to the frame's centre of mass at the symmetric start: n0..n3 frame corners,
# n4 the foot 0.1 m below, n5 the leg top 0.1 m above.
START_NODES = np.array(
    [
        [0.05, 0.05, 0.0],
        [-0.05, 0.05, 0.0],
        [-0.05, -0.05, 0.0],
        [0.05, -0.05, 0.0],
        [0, 0, -0.1],
        [0, 0, 0.1],
    ]
)


def _row(name: str) -> int:
    return EDGE_ROWS.index(name)


def _split_obs(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rest lengths (..., 8), node positions (..., 6, 3), node velocities (..., 6, 3))."""
    return (
        obs[..., :8],
        obs[..., 8:26].reshape(*obs.shape[:-1], 6, 3),
        obs[..., 26:].reshape(*obs.shape[:-1], 6, 3),
    )


# --- Shapes ---------------------------------------------------------------------------------------------


def test_observation_and_action_shapes(env: HopperEnv, drop_run: Run) -> None:
    """Observations are 44 float32 numbers (at reset and after every step), actions 8."""
    assert env.observation_size == OBS_SIZE == 44
    assert env.action_size == ACTION_SIZE == 8
    assert drop_run.start.obs.shape == (BATCH, 44) and drop_run.start.obs.dtype == jnp.float32
    assert drop_run.traj.obs.shape == (BATCH, STEPS, 44) and drop_run.traj.obs.dtype == np.float32
    assert drop_run.start.target.shape == (BATCH, 8)


# --- Termination ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "terminates"),
    [
        ("leg_over", True),
        ("leg_under", False),
        ("frame_over", True),
        ("frame_under", False),
        ("yaw", False),
        ("nan", True),
        ("plain", False),
    ],
)
def test_terminates_exactly_past_each_limit(
    env: HopperEnv, edge_run: Run, name: str, terminates: bool
) -> None:
    """A start 1 deg past the leg-tilt (20 deg) or frame-tilt (40 deg) limit, or with a NaN in its state,
    is done after the first step with no reward; 1 deg inside either limit, or yawed (not tilted), is not."""
    p = env.params
    row = _row(name)
    leg, frame = tilts_deg(np.asarray(edge_run.start.data.qpos[row], np.float64))
    if name.startswith("leg_"):
        sign = 1 if name == "leg_over" else -1
        assert leg == pytest.approx(p.leg_tilt_limit_deg + sign * LIMIT_MARGIN_DEG, abs=1e-4)
        assert frame < p.frame_tilt_limit_deg - 10
    if name.startswith("frame_"):
        sign = 1 if name == "frame_over" else -1
        assert frame == pytest.approx(p.frame_tilt_limit_deg + sign * LIMIT_MARGIN_DEG, abs=1e-4)
        assert leg < 1e-3
    traj = edge_run.traj
    if terminates:
        assert traj.done[row, 0]
        assert traj.steps[row, 0] == 0 and traj.reward[row, 0] == 0.0
        assert np.all(np.isfinite(traj.obs[row])), "a non-finite state must not leak into the observation"
    else:
        assert not traj.done[row, :HORIZON_LEFT].any()
        np.testing.assert_array_equal(traj.reward[row, :HORIZON_LEFT], 1.0)


def test_terminates_at_horizon(env: HopperEnv, edge_run: Run) -> None:
    """With the step counter `HORIZON_LEFT` short of horizon_steps, the episode ends exactly after that many
    more steps, each rewarded 1, and the counter stops at the horizon."""
    row = _row("horizon")
    traj = edge_run.traj
    assert first_done(traj.done[row]) == HORIZON_LEFT - 1
    assert traj.steps[row, HORIZON_LEFT - 1] == env.params.horizon_steps
    assert traj.reward[row].sum() == HORIZON_LEFT
    assert traj.steps[row, -1] == env.params.horizon_steps


def test_done_is_sticky(edge_run: Run, drop_run: Run) -> None:
    """Once done, an environment's state stays as it was and earns no reward, for every terminated row."""
    checked = 0
    for run in (edge_run, drop_run):
        traj = run.traj
        for row in range(BATCH):
            k = first_done(traj.done[row])
            if k is None or k == STEPS - 1:
                continue
            checked += 1
            assert traj.done[row, k:].all()
            assert np.all(traj.reward[row, k + 1 :] == 0.0)
            for field in (traj.qpos, traj.qvel, traj.act, traj.obs, traj.steps):
                np.testing.assert_array_equal(
                    field[row, k:], np.broadcast_to(field[row, k], field[row, k:].shape)
                )
    assert checked >= 8


def test_action_repeat_and_small_horizon(
    small_env: HopperEnv, small_env_fns: tuple[Callable, Callable]
) -> None:
    """At 100 Hz one env.step is 10 simulation steps (counter, clock, reward 10, and the free-fall height of
    10 Euler steps each), and horizon_steps=50 ends the episode after exactly 5 control steps."""
    reset, step = small_env_fns
    assert small_env.action_repeat == 10 and small_env.params.horizon_steps == 50
    state = reset(jax.random.key(0))
    z0 = float(state.data.qpos[9])
    zero = jnp.zeros(ACTION_SIZE)
    for k in range(1, 6):
        state = step(state, zero)
        n = 10 * k
        assert int(state.steps) == n and float(state.reward) == 10.0
        assert float(state.data.time) == pytest.approx(n * DT, abs=1e-6)
        # Semi-implicit Euler free fall from rest: z_n = z_0 - g dt^2 n (n + 1) / 2.
        assert float(state.data.qpos[9]) == pytest.approx(z0 - G * DT**2 * n * (n + 1) / 2, abs=2e-5)
        assert bool(state.done) == (k == 5)
    after = step(state, zero)
    assert float(after.reward) == 0.0 and int(after.steps) == 50
    np.testing.assert_array_equal(np.asarray(after.data.qpos), np.asarray(state.data.qpos))


# --- Parameters ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("drop_height", -0.1),
        ("drop_height", math.nan),
        ("control_frequency_hz", 300.0),
        ("control_frequency_hz", 2000.0),
        ("control_frequency_hz", 0.0),
        ("horizon_steps", 0),
        ("leg_tilt_limit_deg", 95.0),
        ("frame_tilt_limit_deg", -1.0),
        ("start_tilt_deg", -1.0),
        ("start_ang_vel", -0.1),
        ("action_limit", 0.0),
        ("rest_length_max", 0.05),  # below the starting rest length
    ],
)
def test_bad_params_raise_naming_the_field(field: str, value: float) -> None:
    """Each bad parameter raises ValueError at construction, with a message naming the field."""
    with pytest.raises(ValueError, match=field):
        HopperEnv(EnvParams(**{field: value}))


@pytest.mark.parametrize("hz", [995.0, 501.0, 334.0])
def test_control_period_must_be_a_whole_number_of_steps(hz: float) -> None:
    """A control frequency whose period is not a whole number of 1 ms steps is refused, however close:
    995 Hz (1.005 steps) or 501 Hz (1.996 steps) must not silently run at 1000 or 500 Hz."""
    with pytest.raises(ValueError, match="control_frequency_hz"):
        HopperEnv(EnvParams(control_frequency_hz=hz))


@pytest.mark.parametrize(
    ("hz", "repeat"), [(1000.0, 1), (500.0, 2), (200.0, 5), (100.0, 10), (1000.0 / 3, 3)]
)
def test_control_frequency_sets_action_repeat(hz: float, repeat: int) -> None:
    """500 / 200 / 100 Hz hold each action for 2 / 5 / 10 simulation steps of 1 ms."""
    assert HopperEnv(EnvParams(control_frequency_hz=hz)).action_repeat == repeat


@pytest.mark.parametrize("shape", [(7,), (9,), (1, 8), (8, 1), ()])
def test_action_of_wrong_shape_raises(env: HopperEnv, drop_run: Run, shape: tuple[int, ...]) -> None:
    """env.step refuses an action that is not shape (8,), naming the action, before simulating anything."""
    with pytest.raises(ValueError, match="action"):
        env.step(take(drop_run.start, 0), jnp.zeros(shape))


# --- Observation ---------------------------------------------------------------------------------------


def test_observation_starts_with_rest_lengths(drop_run: Run) -> None:
    """obs[0:8] are the cables' rest lengths (the actuators' activations), at reset and along rollouts."""
    np.testing.assert_array_equal(np.asarray(drop_run.start.obs[:, :8]), np.asarray(drop_run.start.data.act))
    np.testing.assert_array_equal(drop_run.traj.obs[..., :8], drop_run.traj.act)
    assert np.ptp(drop_run.traj.act) > 0.05  # the rollout moved them


def test_observation_at_symmetric_start(small_env_fns: tuple[Callable, Callable]) -> None:
    """At the unperturbed start: rest lengths 0.0824745 m; node positions relative to the frame's centre of
    mass are the corners (+-0.05, +-0.05, 0) in order n0..n3, the foot 0.1 m below, the top 0.1 m above;
    all node velocities zero."""
    reset, _ = small_env_fns
    obs = np.asarray(reset(jax.random.key(3)).obs)
    rest, pos, vel = _split_obs(obs)
    np.testing.assert_allclose(rest, START_REST_LENGTH, atol=1e-7)
    np.testing.assert_allclose(pos, START_NODES, atol=1e-6)
    np.testing.assert_array_equal(vel, 0.0)


def _unturn(frame_mat: np.ndarray) -> np.ndarray:
    """The rotation (..., 3, 3) by minus the yaw of a frame orientation's x axis: world to heading axes."""
    yaw = np.arctan2(frame_mat[..., 1, 0], frame_mat[..., 0, 0])
    c, s, zero, one = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw), np.ones_like(yaw)
    rows = [[c, s, zero], [-s, c, zero], [zero, zero, one]]
    return np.moveaxis(np.array(rows), (0, 1), (-2, -1))


def _native_obs(env: HopperEnv, qpos: np.ndarray, qvel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Node positions relative to the frame's centre of mass and node world velocities, by native MuJoCo,
    in the heading axes (world axes turned by minus the frame's yaw, read off MuJoCo's frame xmat)."""
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(m, d)
    com = d.xipos[m.body("frame").id]
    unturn = _unturn(d.xmat[m.body("frame").id].reshape(3, 3))
    pos, vel = [], []
    for name in ("n0", "n1", "n2", "n3", "n4", "n5"):
        sid = m.site(name).id
        pos.append(d.site_xpos[sid] - com)
        res = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, sid, res, 0)
        vel.append(res[3:])
    return np.array(pos) @ unturn.T, np.array(vel) @ unturn.T


def test_observation_nodes_match_native_kinematics(env: HopperEnv, drop_run: Run) -> None:
    """Node positions (relative to the frame's centre of mass) and world velocities in the observation equal
    native MuJoCo's site positions and site velocities in the heading axes, at a tilted rotating reset
    and at fast-rotating states mid-rollout (just before a fall)."""
    traj = drop_run.traj
    cases = [
        (
            np.asarray(drop_run.start.data.qpos[0]),
            np.asarray(drop_run.start.data.qvel[0]),
            drop_run.start.obs[0],
        )
    ]
    for row in (0, 6):
        k = first_done(traj.done[row])
        assert k is not None
        for t in (k // 2, k - 1):
            cases.append((traj.qpos[row, t], traj.qvel[row, t], traj.obs[row, t]))
    spin = max(float(np.abs(qvel[3:6]).max()) for _, qvel, _ in cases)
    assert spin > 1.0, "the cases should include fast rotation"
    for qpos, qvel, obs in cases:
        pos, vel = _native_obs(env, np.asarray(qpos, np.float64), np.asarray(qvel, np.float64))
        _, obs_pos, obs_vel = _split_obs(np.asarray(obs, np.float64))
        np.testing.assert_allclose(obs_pos, pos, atol=1e-6)
        np.testing.assert_allclose(obs_vel, vel, atol=1e-5)


def test_node_velocities_are_position_differences(env: HopperEnv, drop_run: Run) -> None:
    """Along every rollout row, each node's observed velocity equals the finite difference of its world
    position (observed position, turned back to world axes, + frame centre of mass) over the step that
    produced it.

    Tolerance 5e-3 m/s: MuJoCo's Euler step moves positions by exactly dt * (new velocity), but rotation
    moves a node along a chord, not the tangent, off by ~|w|^2 r dt / 2 (<= 1.5e-3 m/s at 5 rad/s and
    0.1 m; measured max 1.4e-3 m/s); float32 positions ~1 m add ~1e-4 m/s. Gravity alone changes a
    velocity by 9.8e-3 m/s per step (contacts by up to 0.8 m/s here), so a velocity one step stale would
    fail. (Frame conventions of the angular part are pinned tighter by the native-kinematics test.)"""
    traj = drop_run.traj
    ipos = env.mj_model.body_ipos[env.mj_model.body("frame").id]
    qpos = np.concatenate([np.asarray(drop_run.start.data.qpos)[:, None], traj.qpos], axis=1).astype(
        np.float64
    )
    obs = np.concatenate([np.asarray(drop_run.start.obs)[:, None], traj.obs], axis=1).astype(np.float64)
    frame = quat_mat(qpos[..., 3:7])
    com = qpos[..., 0:3] + frame @ ipos
    _, rel, vel = _split_obs(obs)
    turn = np.swapaxes(_unturn(frame), -1, -2)[..., None, :, :]  # heading axes back to world axes
    world = (turn @ rel[..., None])[..., 0] + com[..., None, :]
    vel = (turn @ vel[..., None])[..., 0]
    fd = np.diff(world, axis=1) / DT
    # Steps that simulated: those taken while not yet done (the terminating step's result is kept too).
    alive = ~np.concatenate([np.zeros((BATCH, 1), bool), traj.done[:, :-1]], axis=1)
    err = np.abs(fd - vel[:, 1:])[alive]
    assert alive.sum() > 3000
    assert err.max() < 5e-3, err.max()


# --- Reset ---------------------------------------------------------------------------------------------


def test_reset_without_perturbation_is_exactly_symmetric(small_env_fns: tuple[Callable, Callable]) -> None:
    """With start_tilt_deg = 0 and start_ang_vel = 0 the start is the same for every rng, bit for bit (all
    but the sensor-noise stream, seeded by design): upright, at rest, at the drop height,
    mirror-symmetric (n0 = -n2, n1 = -n3 about the frame's centre)."""
    assert SMALL_PARAMS.start_tilt_deg == 0 and SMALL_PARAMS.start_ang_vel == 0
    reset, _ = small_env_fns
    a, b = reset(jax.random.key(1)), reset(jax.random.key(2))
    assert not np.array_equal(a.rng, b.rng)
    a = dataclasses.replace(a, rng=b.rng)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    qpos = np.asarray(a.data.qpos)
    np.testing.assert_array_equal(qpos[[3, 4, 5, 6, 10, 11, 12, 13]], [1, 0, 0, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(np.asarray(a.data.qvel), 0.0)
    assert qpos[9] - 0.1 - 0.002 == pytest.approx(SMALL_PARAMS.drop_height, abs=1e-6)
    _, pos, _ = _split_obs(np.asarray(a.obs))
    np.testing.assert_array_equal(pos[0], -pos[2])
    np.testing.assert_array_equal(pos[1], -pos[3])


def test_reset_perturbation_is_seeded_and_bounded(env: HopperEnv, reset_batch: Callable) -> None:
    """With the default perturbation, different rngs give different starts and the same rng the same one;
    each start is a rigid tilt about a horizontal axis of at most start_tilt_deg plus a horizontal rotation
    rate of at most start_ang_vel, shared by both bodies, with the foot at the drop height."""
    p = env.params
    seeds = [0, 1, 2, 3, 4, 5, 0, 1]
    heights = jnp.array([1.0, 1.0, 0.5, 0.5, 0.2, 0.0, 1.0, 1.0])
    start = reset_batch(jnp.stack([jax.random.key(s) for s in seeds]), heights)
    qpos, qvel = np.asarray(start.data.qpos, np.float64), np.asarray(start.data.qvel, np.float64)
    np.testing.assert_array_equal(qpos[6], qpos[0])
    np.testing.assert_array_equal(qvel[7], qvel[1])
    for i in range(6):
        for j in range(i + 1, 6):
            assert not np.allclose(qpos[i, 3:7], qpos[j, 3:7]) and not np.allclose(qvel[i], qvel[j])
    np.testing.assert_array_equal(qpos[:, 3:7], qpos[:, 10:14])  # one rigid tilt of both bodies
    np.testing.assert_array_equal(qpos[:, 0:3], qpos[:, 7:10])  # concentric
    np.testing.assert_array_equal(qvel[:, 3:6], qvel[:, 9:12])
    np.testing.assert_array_equal(qvel[:, [0, 1, 2, 6, 7, 8]], 0.0)
    assert np.all(qpos[:, 6] == 0.0), "the tilt axis is horizontal (no yaw)"
    leg, _ = tilts_deg(qpos)
    assert np.all(leg <= p.start_tilt_deg + 1e-4) and np.all(leg > 0)
    omega = np.einsum("bij,bj->bi", quat_mat(qpos[:, 3:7]), qvel[:, 3:6])  # world angular velocity
    np.testing.assert_allclose(omega[:, 2], 0.0, atol=1e-8)
    speed = np.linalg.norm(omega, axis=1)
    assert np.all(speed <= p.start_ang_vel * (1 + 1e-6)) and np.all(speed > 0)
    axis = quat_mat(qpos[:, 10:14])[:, :, 2]
    gap = qpos[:, 9] - 0.1 * axis[:, 2] - 0.002
    # The centre is placed at the drop height + 0.102 m whatever the tilt: a 1 deg tilt lifts the foot 15 um.
    np.testing.assert_allclose(gap, np.asarray(heights), atol=2e-5)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def test_heading_observation_does_not_change_when_the_whole_robot_turns(drop_run: Run) -> None:
    """A state and the same state turned 0.7 rad about the vertical (both bodies, their velocities):
    in heading axes the observations are equal, as the physics is; in world axes every node vector is
    turned by 0.7 rad (the yaw drift a world-axis policy reads as a tilt pattern)."""
    qpos = np.asarray(drop_run.traj.qpos[0, 100], np.float64)
    qvel = np.asarray(drop_run.traj.qvel[0, 100], np.float64)
    act = np.asarray(drop_run.traj.obs[0, 100, :8], np.float64)
    for qadr in (0, 7):  # unit to float64 precision, so that both turns are exact rotations
        qpos[qadr + 3 : qadr + 7] /= np.linalg.norm(qpos[qadr + 3 : qadr + 7])
    angle = 0.7
    turn = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    yaw_quat = np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])
    turned_qpos, turned_qvel = qpos.copy(), qvel.copy()
    for qadr, vadr in ((0, 0), (7, 6)):  # free joints: world position and linear velocity, local rate
        turned_qpos[qadr : qadr + 3] = turn @ qpos[qadr : qadr + 3]
        turned_qpos[qadr + 3 : qadr + 7] = _quat_mul(yaw_quat, qpos[qadr + 3 : qadr + 7])
        turned_qvel[vadr : vadr + 3] = turn @ qvel[vadr : vadr + 3]
    heading = HopperPhysics(EnvParams(observation_frame="heading"))
    world = HopperPhysics(EnvParams(observation_frame="world"))
    a, b = heading.observation(qpos, qvel, act, np), heading.observation(turned_qpos, turned_qvel, act, np)
    np.testing.assert_allclose(a, b, atol=1e-12)
    a, b = world.observation(qpos, qvel, act, np), world.observation(turned_qpos, turned_qvel, act, np)
    _, pos, vel = _split_obs(a)
    _, turned_pos, turned_vel = _split_obs(b)
    np.testing.assert_allclose(turned_pos, pos @ turn.T, atol=1e-12)
    np.testing.assert_allclose(turned_vel, vel @ turn.T, atol=1e-12)
    assert np.abs(turned_pos - pos).max() > 0.01  # the turn really moves the world-axis vectors


@pytest.mark.parametrize(("key", "value"), [("observation_frame", "body"), ("action_meaning", "velocity")])
def test_unknown_observation_frame_or_action_meaning_is_refused(key: str, value: str) -> None:
    with pytest.raises(ValueError, match=f"^{key}: 'velocity'|^{key}: 'body'"):
        EnvParams(**{key: value}).validate()


def test_the_stand_task_is_unchanged_bit_for_bit(drop_run: Run) -> None:
    """The shared drops (zero, slewing, sinusoidal and rocking actions) give the very bits they gave
    before tasks existed: every state, observation, reward and flag of every control step."""
    t = drop_run.traj
    parts = (t.qpos, t.qvel, t.act, t.obs, t.done, t.steps, t.reward, t.diverged)
    assert fingerprint(*parts) == STAND_REFERENCE["drop_run"]
