"""Physics of the hopper model: free fall, cable law, motors, pretension, MJX against native MuJoCo."""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Callable

import jax
import mujoco
import numpy as np
import pytest
from conftest import (
    DROP_HEIGHTS,
    NATIVE_DROP,
    NATIVE_TILT,
    ROW_NATIVE,
    ROW_SEED2,
    ROW_SLEW,
    SLEW_SWITCH,
    Run,
    first_done,
    quat_mat,
    tilts_deg,
)

from hopper_mjx.env import HopperEnv

with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

# The original's cable constants (NTRT, converted to SI): stiffness, damping, max tension, motor speed,
# pretension. The tests check the MJCF against these numbers, not against its own.
K = 3000.0  # N/m
C = 30.0  # N s/m
T_MAX = 300.0  # N
MOTOR_SPEED = 0.3  # m/s
PRETENSION = 120.0  # N
G = 9.81  # m/s^2
DT = 1e-3  # s
FOOT_RADIUS = 0.002  # m: the foot cap's radius; its lowest point is the foot site minus this
HALF_LEG = 0.1  # m
HALF_SIDE = 0.05  # m
CORNERS = np.array([[1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]]) * HALF_SIDE  # n0..n3 in the frame


def _com_vz(qvel: np.ndarray, m: mujoco.MjModel) -> np.ndarray:
    """Vertical velocity of the whole hopper's centre of mass, from qvel of shape (..., 12)."""
    mf, ml = m.body("frame").mass[0], m.body("leg").mass[0]
    return (mf * qvel[..., 2] + ml * qvel[..., 8]) / (mf + ml)


def _landing_step(run: Run, row: int, m: mujoco.MjModel) -> int:
    """The first simulation step in which the ground pushes: the centre of mass, which until then gains
    exactly -g*dt of vertical velocity per step, decelerates. Returns the step's start time in ms."""
    vz = np.concatenate([[_com_vz(np.asarray(run.start.data.qvel[row]), m)], _com_vz(run.traj.qvel[row], m)])
    dv = np.diff(vz)
    pushed = dv > -G * DT + 1e-4
    assert pushed.any(), "never landed"
    k = int(np.argmax(pushed))
    # Before touchdown the fall is free: the cables' forces are internal and cancel.
    np.testing.assert_allclose(dv[:k], -G * DT, atol=2e-5)
    return k


def _foot_gap(qpos: np.ndarray) -> float:
    """Height of the foot cap's lowest point above the floor."""
    leg_axis = quat_mat(qpos[10:14])[:, 2]
    return float(qpos[9] - HALF_LEG * leg_axis[2] - FOOT_RADIUS)


def test_free_fall_lands_when_gravity_predicts(env: HopperEnv, drop_run: Run) -> None:
    """From each drop height h the foot reaches the floor after sqrt(2h/g) (within 3 ms): the fall is free
    (cables internal, no drag) and the contact engages when the foot arrives, not before or after."""
    for row, height in enumerate(DROP_HEIGHTS):
        gap = _foot_gap(np.asarray(drop_run.start.data.qpos[row], np.float64))
        assert gap == pytest.approx(height, abs=1e-4), "the start must put the foot at the drop height"
        predicted_ms = 1e3 * math.sqrt(2 * gap / G)
        landed_ms = _landing_step(drop_run, row, env.mj_model)
        assert abs(landed_ms - predicted_ms) <= 3.0, (height, landed_ms, predicted_ms)


def test_landing_time_increases_with_drop_height(env: HopperEnv, drop_run: Run) -> None:
    """A batch of different drop heights lands at different times, in the order of the heights: each
    environment of the vmapped batch simulates its own height."""
    times = [_landing_step(drop_run, row, env.mj_model) for row in range(len(DROP_HEIGHTS))]
    order = np.argsort(DROP_HEIGHTS)
    assert np.all(np.diff(np.asarray(times)[order]) > 0), times


# --- The cable law -------------------------------------------------------------------------------------

LEG_RAISE = 0.03  # m: the leg sits this much above concentric, so bottom cables can be slack, top long
LEG_VEL = np.array([0.8, 0.1, -0.2])  # m/s: the leg's velocity in the moving case, frame at rest
# Stretch (length - rest length) per cable, chosen with LEG_VEL to cover every branch of the law:
# c0 stretched but shortening so fast that k*s + c*v < 0 (must give 0: a cable never pushes),
# c1 slack by 0.5 mm but lengthening fast (k*s + c*v > 0: the MJCF's documented small pull),
# c2 slack and lengthening slowly, c3 slack and shortening (0), c4 stretched and shortening,
# c5 stretched and lengthening, c6 / c7 stretched past the cap (300 N).
STRETCH = np.array([0.002, -0.0005, -0.02, -0.01, 0.03, 0.05, 0.0995, 0.12])


def _cable_geometry(m: mujoco.MjModel, leg_vel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """By hand, at the keyframe centre with the leg raised by LEG_RAISE and moving at `leg_vel` (frame at
    rest): each cable's length, lengthening rate, and unit vector from its leg node to its frame node."""
    centre = m.key("drop").qpos[0:3]
    foot = centre + np.array([0.0, 0.0, -HALF_LEG + LEG_RAISE])
    top = centre + np.array([0.0, 0.0, HALF_LEG + LEG_RAISE])
    lengths, rates, units = [], [], []
    for i in range(8):
        a, b = (foot if i < 4 else top), centre + CORNERS[i % 4]
        length = np.linalg.norm(b - a)
        unit = (b - a) / length
        lengths.append(length)
        rates.append(unit @ (np.zeros(3) - leg_vel))
        units.append(unit)
    return np.array(lengths), np.array(rates), np.array(units)


def _cable_data(m: mujoco.MjModel, leg_vel: np.ndarray) -> mujoco.MjData:
    """Native data in the hand-computed pose, rest lengths set for STRETCH, after mj_forward."""
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("drop").id)
    d.qpos[9] += LEG_RAISE
    d.qvel[6:9] = leg_vel
    lengths, _, _ = _cable_geometry(m, leg_vel)
    d.act[:] = lengths - STRETCH
    lo, hi = m.actuator_actrange.T
    assert np.all((d.act >= lo) & (d.act <= hi)), "the test's rest lengths must be reachable"
    mujoco.mj_forward(m, d)
    return d


def _expected_tension(stretch: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """Tension of the MJCF's cable law: k*stretch + c*lengthening rate, clipped to [0, T_MAX]."""
    return np.clip(K * stretch + C * rate, 0.0, T_MAX)


def test_cable_at_rest_slack_is_zero_stretched_is_spring_capped(env: HopperEnv) -> None:
    """With no motion, a slack cable exerts exactly 0 N, a stretched one k*stretch, and never more than the
    300 N cap. MuJoCo's actuator_force is the force along the tendon: negative is a pull (tension)."""
    m = env.mj_model
    d = _cable_data(m, np.zeros(3))
    lengths, _, _ = _cable_geometry(m, np.zeros(3))
    np.testing.assert_allclose(d.ten_length, lengths, atol=1e-12)
    np.testing.assert_allclose(d.ten_velocity, 0.0, atol=1e-12)
    tension = -d.actuator_force
    slack = STRETCH < 0
    assert slack.sum() == 3
    assert np.all(tension[slack] == 0.0)
    np.testing.assert_allclose(tension, np.minimum(K * STRETCH, T_MAX).clip(0.0), atol=1e-8)
    assert tension.max() == pytest.approx(T_MAX) and K * STRETCH.max() > T_MAX


def test_cable_law_with_damping_and_pull_direction(env: HopperEnv) -> None:
    """Moving: tension = clip(k*stretch + c*dL/dt, 0, 300) on every branch (slack, stretched lengthening /
    shortening, damping that would push, cap), with length and rate matching hand geometry; and the
    force pulls each leg node toward its frame node (equal and opposite on the frame)."""
    m = env.mj_model
    d = _cable_data(m, LEG_VEL)
    lengths, rates, units = _cable_geometry(m, LEG_VEL)
    np.testing.assert_allclose(d.ten_length, lengths, atol=1e-12)
    np.testing.assert_allclose(d.ten_velocity, rates, atol=1e-12)
    tension = -d.actuator_force
    expected = _expected_tension(STRETCH, rates)
    np.testing.assert_allclose(tension, expected, atol=1e-8)
    # The cases really cover the branches listed at STRETCH.
    raw = K * STRETCH + C * rates
    assert raw[0] < 0 < STRETCH[0] and tension[0] == 0.0  # stretched, damping would push: no push
    assert STRETCH[1] < 0 < raw[1] and tension[1] > 0.0  # slack, lengthening fast: small pull
    assert np.all(tension[2:4] == 0.0) and rates[2] > 0 > rates[3]  # slack either way: 0
    assert rates[4] < 0 < rates[5] and 0 < tension[4] < K * STRETCH[4] < K * STRETCH[5] < tension[5]
    assert np.all(tension[6:] == T_MAX) and np.all(raw[6:] > T_MAX)
    # Sign: the generalised force on the leg's free joint (world linear part) is the sum of tension
    # times the unit vector from the leg node toward the frame node; the frame gets the opposite.
    pull = (tension[:, None] * units).sum(axis=0)
    np.testing.assert_allclose(d.qfrc_actuator[6:9], pull, atol=1e-8)
    np.testing.assert_allclose(d.qfrc_actuator[0:3], -pull, atol=1e-8)


def test_mjx_cable_law_matches_native(env: HopperEnv, mjx_forward: Callable) -> None:
    """mjx.forward (float32) gives the same tendon lengths, rates and cable forces as native MuJoCo on the
    moving case, every branch included: MJX implements the cable law identically."""
    m = env.mj_model
    d = _cable_data(m, LEG_VEL)
    dx = jax.device_get(mjx_forward(env.model, mjx.put_data(m, d)))
    assert np.asarray(dx.actuator_force).dtype == np.float32
    np.testing.assert_allclose(np.asarray(dx.ten_length), d.ten_length, atol=1e-6)
    # float32: k * (rest length - length) with both ~0.1 m carries ~3000 * 1e-8 N of round-off. The
    # damping term (up to 22 N here) is inside the force, so this also pins MJX's tendon rates to ~3e-5 m/s.
    np.testing.assert_allclose(np.asarray(dx.actuator_force), d.actuator_force, atol=1e-3)
    np.testing.assert_allclose(np.asarray(dx.qfrc_actuator), d.qfrc_actuator, atol=1e-3)


# --- Motors and pretension ----------------------------------------------------------------------------


def test_rest_length_moves_at_most_motor_speed_within_limits(env: HopperEnv, drop_run: Run) -> None:
    """Under +-1 m actions (50x the action limit), env.step moves each rest length by at most 0.3 mm per
    1 ms step, does move at that full speed, and stops exactly at the MJCF's actrange limits."""
    lo, hi = env.mj_model.actuator_actrange.T
    start = np.asarray(drop_run.start.data.act)
    act = np.concatenate([start[:, None], drop_run.traj.act], axis=1).astype(np.float64)
    steps = np.abs(np.diff(act, axis=1))
    eps = 2e-7  # float32 round-off of rest lengths ~0.1 m
    assert steps.max() <= MOTOR_SPEED * DT + eps
    assert np.all(act >= lo - eps) and np.all(act <= hi + eps)

    slew = act[ROW_SLEW]
    assert not drop_run.traj.done[ROW_SLEW].any(), "the slew row must stay up for the whole rollout"
    np.testing.assert_allclose(steps[ROW_SLEW, 0], MOTOR_SPEED * DT, atol=eps)  # full speed from the start
    first, second = SLEW_SWITCH
    # Commanded up, each cable reaches the upper limit and stays there; commanded down, the lower limit.
    np.testing.assert_allclose(slew[first], hi, atol=eps)
    np.testing.assert_allclose(slew[second], lo, atol=eps)
    # Reaching a limit takes exactly (distance / 0.3 mm) steps: the speed is never exceeded, even briefly.
    up_steps = int(np.argmax(slew[:, 0] >= hi[0] - eps))
    assert up_steps == math.ceil((hi[0] - start[ROW_SLEW, 0]) / (MOTOR_SPEED * DT) - 1e-3)


def test_pretension_at_start(env: HopperEnv, drop_run: Run, mjx_forward: Callable) -> None:
    """At the start every cable pulls with 120 N +- 1%: natively on the keyframe, and through MJX on the
    env's seeded (tilted, rotating) reset state, whose rigid perturbation leaves the cables unchanged."""
    m = env.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("drop").id)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(-d.actuator_force, PRETENSION, rtol=0.01)

    # The env's seeded reset state, through MJX (put_data of the same state: one compile serves both tests).
    start = drop_run.start.data
    assert np.abs(np.asarray(start.qvel[0])).max() > 0, "the reset state should be perturbed"
    d.qpos[:], d.qvel[:], d.act[:] = (
        np.asarray(x[0], np.float64) for x in (start.qpos, start.qvel, start.act)
    )
    dx = jax.device_get(mjx_forward(env.model, mjx.put_data(m, d)))
    np.testing.assert_allclose(-np.asarray(dx.actuator_force), PRETENSION, rtol=0.01)


# --- MJX against native MuJoCo -----------------------------------------------------------------------


def _native_trajectory(env: HopperEnv, run: Run, row: int) -> tuple[np.ndarray, np.ndarray]:
    """The same start and action sequence on native MuJoCo (float64, mj_step), applying the env's control
    law: target = clip(starting rest length + action, limits) for "target" actions, clip(rest length +
    clip(action), limits) for "change" actions; ctrl = (target - rest length) / dt."""
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(run.start.data.qpos[row], np.float64)
    d.qvel[:] = np.asarray(run.start.data.qvel[row], np.float64)
    d.act[:] = np.asarray(run.start.data.act[row], np.float64)
    lo, hi = m.actuator_actrange.T
    limit = env.params.action_limit
    qpos, act = [], []
    for action in run.actions[row]:
        if env.params.action_meaning == "change":
            target = np.clip(d.act + np.clip(action, -limit, limit), lo, hi)
        else:
            target = np.clip(m.key("drop").act + action, lo, hi)
        d.ctrl[:] = (target - d.act) / m.opt.timestep
        mujoco.mj_step(m, d)
        qpos.append(d.qpos.copy())
        act.append(d.act.copy())
    return np.array(qpos), np.array(act)


def test_mjx_matches_native_along_one_second(env: HopperEnv, drop_run: Run) -> None:
    """Over 1000 steps of a 5 cm drop with a 5e-5 rad tilt (landing, rebound, stance, a tilt that grows by
    instability) under sinusoidal cable commands, MJX float32 and native MuJoCo float64 agree on both
    bodies' positions and orientations and on all rest lengths at several times."""
    traj = drop_run.traj
    qpos, act = _native_trajectory(env, drop_run, ROW_NATIVE)
    assert not traj.done[ROW_NATIVE].any()
    # The trajectory is not trivial: it lands, the cables move, the structure tilts and drifts sideways.
    start_z = float(drop_run.start.data.qpos[ROW_NATIVE, 9])
    assert start_z == pytest.approx(NATIVE_DROP + HALF_LEG + FOOT_RADIUS, abs=1e-5)
    assert qpos[:, 9].min() < start_z - NATIVE_DROP - 0.001
    assert np.ptp(act, axis=0).min() > 0.01
    leg_tilt, _ = tilts_deg(qpos)
    assert leg_tilt[-1] > 1000 * math.degrees(NATIVE_TILT) and np.hypot(*qpos[-1, 7:9]) > 0.005
    # Tolerances. float32 rounds positions ~0.1-1 m by ~1e-8-1e-7 m per step. Until touchdown and in
    # the first stance the two agree to that level; then the tilt's instability (e-folding in ~0.1 s)
    # amplifies the difference ~10x per 0.25 s. Measured here (m / rotation-matrix entries):
    #   t = 0.1-0.5 s: <= 2.4e-7 / 1.6e-6,   t = 0.75 s: 1.9e-6 / 2.0e-5,   t = 1 s: 2.0e-5 / 2.0e-4.
    # The tolerances below are ~50x those, and at 1 s (1e-3 m) the design notes' own figure for float32
    # against float64; they are still far below the motions compared (5 cm of landing, 1 cm of drift,
    # 8 deg of tilt), so a modelling difference between the two engines would fail them.
    # Rest lengths are integrated in float32 with ~1e-8 m per step; measured <= 3.2e-7 m: allow 2e-6 m.
    checkpoints = {
        99: (1e-5, 1e-4),
        249: (1e-5, 1e-4),
        499: (1e-5, 1e-4),
        749: (1e-4, 1e-3),
        999: (1e-3, 1e-2),
    }
    for t, (pos_tol, rot_tol) in checkpoints.items():
        mjx_q, nat_q = traj.qpos[ROW_NATIVE, t], qpos[t]
        for body in (slice(0, 3), slice(7, 10)):
            np.testing.assert_allclose(mjx_q[body], nat_q[body], atol=pos_tol, err_msg=f"step {t}")
        for quat in (slice(3, 7), slice(10, 14)):
            np.testing.assert_allclose(
                quat_mat(mjx_q[quat]), quat_mat(nat_q[quat]), atol=rot_tol, err_msg=f"step {t}"
            )
        np.testing.assert_allclose(traj.act[ROW_NATIVE, t], act[t], atol=2e-6, err_msg=f"step {t}")


# --- The unaided drop ---------------------------------------------------------------------------------


def test_zero_action_drop_falls_over_before_horizon(env: HopperEnv, drop_run: Run) -> None:
    """With zero action, a 1 m drop with the default seeded perturbation tips over (leg or frame past its
    limit) in the rebound after touchdown, well before the horizon: doing nothing does not succeed."""
    p = env.params
    assert p.start_tilt_deg > 0 and p.start_ang_vel > 0
    for row in (0, ROW_SEED2):
        assert DROP_HEIGHTS[0] == 1.0 and not drop_run.actions[row].any()
        k = first_done(drop_run.traj.done[row])
        assert k is not None, "the unaided hopper should fall within 1 s"
        assert k > 1e3 * math.sqrt(2 * 1.0 / G), "it falls after touching down, not in the air"
        final = drop_run.traj.qpos[row, -1]
        assert np.all(np.isfinite(final))
        leg, frame = tilts_deg(final)
        assert leg > p.leg_tilt_limit_deg or frame > p.frame_tilt_limit_deg
        # The step counter stops at the last upright step: the failing step earns nothing.
        assert drop_run.traj.steps[row, -1] == k < p.horizon_steps
