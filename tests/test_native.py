"""The native MuJoCo engine (float64) against MJX (float32): the same step, the same episodes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hopper_mjx import evaluate as ev
from hopper_mjx.env import EnvParams, HopperEnv
from hopper_mjx.native import NativeObserver, control_step
from hopper_mjx.policy import LinearPolicy

STEPS = 400  # a 5 cm drop lands at about 0.1 s: the sequence covers the fall, the impact and after


def _actions(meaning: str) -> np.ndarray:
    """Each cable swept at its own frequency (2-9 Hz): every motor moves, both ways."""
    t = np.arange(STEPS) * 1e-3
    amplitude = 0.01 if meaning == "target" else 2e-4
    return amplitude * np.sin(2 * np.pi * np.outer(t, np.linspace(2.0, 9.0, 8)))


@pytest.mark.parametrize("meaning", ["target", "change"])
def test_native_step_follows_mjx_on_a_fixed_action_sequence(meaning: str) -> None:
    """Observation after every control step, native float64 against MJX float32, while both are
    upright: equal to float32 round-off grown over 400 steps (measured: 2e-7 m, 5e-6 m/s); and the
    native engine's observer (MuJoCo's kinematics) equal to the shared numpy definition."""
    env = HopperEnv(EnvParams(drop_height=0.05, action_meaning=meaning))
    state = env.reset(jax.random.PRNGKey(3))
    d = mujoco.MjData(env.mj_model)
    d.qpos[:], d.qvel[:], d.act[:] = np.asarray(state.data.qpos), np.asarray(state.data.qvel), env.act0
    step = jax.jit(env.step)
    observe = NativeObserver(env)
    steps, compared = 0, 0
    for action in _actions(meaning):
        state = step(state, jnp.asarray(action, jnp.float32))
        steps, alive = control_step(env, d, env.target(d.act, action, np), steps, env.params.horizon_steps)
        assert steps == int(state.steps) and alive == (not bool(state.done))
        if not alive:
            break
        native = env.observation(d.qpos, d.qvel, d.act, np)
        np.testing.assert_allclose(observe(d), native, atol=1e-12)  # the engine's own kinematics
        mjx_obs = np.asarray(state.obs, np.float64)
        np.testing.assert_allclose(mjx_obs[:26], native[:26], atol=2e-6)  # rest lengths, positions (m)
        np.testing.assert_allclose(mjx_obs[26:], native[26:], atol=5e-5)  # velocities (m/s)
        compared += 1
    assert compared >= 250  # the landing (about step 100) and well past it were compared
    assert np.ptp(d.act) > 1e-3  # the motors really moved apart


def test_native_and_mjx_evaluators_give_the_same_episodes() -> None:
    """The zero policy (falls in the rebound, at different times per seed) and the LQR (stands from
    some seeds, falls from others), each at two control rates: the same lengths to within a step."""
    params = EnvParams(horizon_steps=1500)
    mjx_ev, native_ev = ev.build_evaluator(params, "mjx"), ev.build_evaluator(params, "native")
    conditions = ev.Conditions.grid(params.drop_height, 2, hold=[1, 2])
    policy = LinearPolicy.zero()
    for controller in ("zero", "lqr"):
        a = mjx_ev.lengths_s(policy, controller, conditions, 4, seed=0)
        b = native_ev.lengths_s(policy, controller, conditions, 4, seed=0)
        np.testing.assert_allclose(a, b, atol=2e-3)
        assert len(np.unique(a)) >= 3  # the episodes differ from each other: the match is not trivial


def test_both_engines_trace_each_episode_under_its_own_conditions() -> None:
    """`trace` with one row of conditions per episode (two drop heights): each episode starts at its
    own height, 0.15 m apart, and both engines record the same start."""
    params = EnvParams(horizon_steps=300, start_tilt_deg=0.0, start_ang_vel=0.0)
    conditions = ev.Conditions.grid(params.drop_height, 2, drop_height=[0.05, 0.2])
    starts = []
    for engine in ("mjx", "native"):
        evaluator = ev.build_evaluator(params, engine)
        _, records = evaluator.trace(LinearPolicy.zero(), 2, 0, 50, 3, conditions)
        centre_z = records["qpos"][:, 0, evaluator.env.leg_qadr + 2]
        assert centre_z[1] - centre_z[0] == pytest.approx(0.15, abs=1e-6), engine
        starts.append(records["qpos"][:, 0])
    np.testing.assert_allclose(starts[0], starts[1], atol=1e-6)
