"""The LQR baseline: it balances the standing hopper, and its JAX form commands what its native form does."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hopper_mjx.conditions import Conditions
from hopper_mjx.env import HopperEnv, HopperPhysics, load_model
from hopper_mjx.lqr import LQRController, design_lqr, free_joints, rollout_native, standing_equilibrium


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return load_model()


@pytest.fixture(scope="module")
def controller(model: mujoco.MjModel) -> LQRController:
    return design_lqr(model)


def _perturbed_stance(model: mujoco.MjModel, seed: int, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """The standing equilibrium at the start rest lengths, spinning at `rate` about a seeded level axis."""
    qpos = standing_equilibrium(model, model.key("drop").act)
    angle = np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi)
    qvel = np.zeros(model.nv)
    for _, vadr in free_joints(model):
        qvel[vadr + 3 : vadr + 5] = rate * np.array([math.cos(angle), math.sin(angle)])
    return qpos, qvel


def _tilted(model: mujoco.MjModel, qpos: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """qpos with both links turned by `rotation` (rotation vector, rad, body frame)."""
    qpos = qpos.copy()
    for qadr, _ in free_joints(model):
        mujoco.mju_quatIntegrate(qpos[qadr + 3 : qadr + 7], rotation, 1.0)
    return qpos


def test_equilibrium_is_at_rest_on_the_foot(model: mujoco.MjModel) -> None:
    act = model.key("drop").act
    data = mujoco.MjData(model)
    data.qpos[:] = standing_equilibrium(model, act)
    data.act[:] = act
    mujoco.mj_forward(model, data)
    assert np.abs(data.qacc).max() < 1e-8
    assert data.ncon == 1  # the foot alone
    (fq, _), (lq, _) = free_joints(model)
    assert data.qpos[fq + 2] < data.qpos[lq + 2]  # the frame sags on its cables


def test_lqr_keeps_the_hopper_standing_for_the_full_horizon(
    model: mujoco.MjModel, controller: LQRController
) -> None:
    qpos, qvel = _perturbed_stance(model, seed=7, rate=0.2)
    act = model.key("drop").act
    # Without control the same start falls within a second, so the perturbation is a real test.
    task = HopperPhysics()
    assert rollout_native(task, None, qpos, qvel, act, horizon_steps=2000) < 1000
    assert rollout_native(task, controller, qpos, qvel, act, horizon_steps=20000) == 20000


def test_command_ignores_position_heading_and_leg_spin(
    model: mujoco.MjModel, controller: LQRController
) -> None:
    """Moving or turning the whole hopper, or spinning the leg about its axis, changes no cable."""
    qpos, qvel = _perturbed_stance(model, seed=3, rate=0.1)
    qpos = _tilted(model, qpos, np.array([0.002, -0.001, 0.0]))
    act = model.key("drop").act - 0.001
    reference = controller.native_velocity(qpos, qvel, act)
    assert np.abs(reference).max() > 1e-3  # the command itself is not trivially zero

    (fq, fv), (lq, lv) = free_joints(model)
    heading, spin = 2.0, 1.3  # rad
    turn = np.array([math.cos(heading / 2), 0.0, 0.0, math.sin(heading / 2)])
    rot = np.array([[math.cos(heading), -math.sin(heading)], [math.sin(heading), math.cos(heading)]])
    moved, moved_vel = qpos.copy(), qvel.copy()
    for qadr, vadr in ((fq, fv), (lq, lv)):
        moved[qadr : qadr + 2] = rot @ qpos[qadr : qadr + 2] + [0.3, -0.2]
        mujoco.mju_mulQuat(moved[qadr + 3 : qadr + 7], turn, qpos[qadr + 3 : qadr + 7].copy())
        moved_vel[vadr : vadr + 2] = rot @ qvel[vadr : vadr + 2]
    # Spin the leg about its own axis: its body-frame angular velocity turns the other way.
    mujoco.mju_mulQuat(
        moved[lq + 3 : lq + 7], moved[lq + 3 : lq + 7].copy(), [math.cos(spin / 2), 0, 0, math.sin(spin / 2)]
    )
    c, s = math.cos(spin), math.sin(spin)
    moved_vel[lv + 3 : lv + 5] = np.array([[c, s], [-s, c]]) @ qvel[lv + 3 : lv + 5]
    np.testing.assert_allclose(controller.native_velocity(moved, moved_vel, act), reference, atol=1e-9)


def test_jitted_target_matches_native(
    model: mujoco.MjModel, controller: LQRController, env: HopperEnv
) -> None:
    """`env` is the shared environment (conftest), of the model `model` is loaded from."""
    period = env.action_repeat * env.dt
    qpos, qvel = _perturbed_stance(model, seed=11, rate=0.005)
    qpos = _tilted(model, qpos, np.array([4e-4, -3e-4, 0.5]))  # the 0.5 rad about z tests the heading
    act = model.key("drop").act + np.linspace(-2e-4, 2e-4, model.na)

    state = env.reset(jax.random.PRNGKey(0), Conditions.nominal(0.0))
    f32 = [jnp.asarray(v, jnp.float32) for v in (qpos, qvel, act)]
    state = dataclasses.replace(state, data=state.data.replace(qpos=f32[0], qvel=f32[1], act=f32[2]))
    got = np.asarray(jax.jit(controller.target, static_argnums=1)(state, period)) - np.asarray(f32[2])

    want = controller.native_velocity(*(np.asarray(v, np.float64) for v in f32)) * period
    assert np.all(np.abs(want) < 0.99 * controller.speed_limit * period)  # compare the law, not the clip
    assert np.abs(want).max() > 0.05 * controller.speed_limit * period
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=2e-5 * period)
