"""The native MuJoCo engine (float64) against MJX (float32): the same step, the same episodes."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hopper_mjx import evaluate as ev
from hopper_mjx import native
from hopper_mjx.conditions import NO_END_STEP, Conditions
from hopper_mjx.config import from_dict
from hopper_mjx.env import EnvParams, HopperEnv, HopperPhysics
from hopper_mjx.policy import LinearPolicy, load_policy

PAPER_POLICY = Path(__file__).resolve().parent.parent / "policies" / "paper.npz"

STEPS = 400  # a 5 cm drop lands at about 0.1 s: the sequence covers the fall, the impact and after


def _actions(meaning: str) -> np.ndarray:
    """Each cable swept at its own frequency (2-9 Hz): every motor moves, both ways."""
    t = np.arange(STEPS) * 1e-3
    amplitude = 0.01 if meaning == "target" else 2e-4
    return amplitude * np.sin(2 * np.pi * np.outer(t, np.linspace(2.0, 9.0, 8)))


@pytest.mark.parametrize(
    "meaning",
    ["target", pytest.param("change", marks=pytest.mark.slow)],  # each about 20 s cold
)
def test_native_step_follows_mjx_on_a_fixed_action_sequence(meaning: str) -> None:
    """Observation after every control step, native float64 against MJX float32, while both are
    upright: equal to float32 round-off grown over 400 steps (measured: 2e-7 m, 5e-6 m/s). The
    engine's way of stepping, `mj_step1` then `mj_step2` on the model with the observation's sensors,
    gives the task model's plain `mj_step` bit for bit, and its observation from those sensors equals
    the shared numpy definition."""
    env = HopperEnv(EnvParams(drop_height=0.05, action_meaning=meaning))
    state = env.reset(jax.random.PRNGKey(3))
    sensing, plain = native.sensing_model(env), env.mj_model
    d, reference = mujoco.MjData(sensing), mujoco.MjData(plain)
    for data in (d, reference):
        data.qpos[:], data.qvel[:], data.act[:] = (
            np.asarray(state.data.qpos),
            np.asarray(state.data.qvel),
            env.act0,
        )
    step = jax.jit(env.step)
    compared = 0
    for action in _actions(meaning):
        state = step(state, jnp.asarray(action, jnp.float32))
        mujoco.mj_step1(sensing, d)
        d.ctrl[:] = (env.target(d.act, action, np) - d.act) / env.dt
        mujoco.mj_step2(sensing, d)
        reference.ctrl[:] = d.ctrl
        mujoco.mj_step(plain, reference)
        np.testing.assert_array_equal(d.qpos, reference.qpos)
        np.testing.assert_array_equal(d.qvel, reference.qvel)
        np.testing.assert_array_equal(d.act, reference.act)
        if bool(state.done) or not (env.sane(d.qpos, d.qvel, np) and env.upright(d.qpos, np)):
            break
        mujoco.mj_step1(sensing, d)
        true = env.observation(d.qpos, d.qvel, d.act, np)
        np.testing.assert_allclose(native.observe(env, d.act[None], d.sensordata[None])[0], true, atol=1e-12)
        mjx_obs = np.asarray(state.obs, np.float64)
        np.testing.assert_allclose(mjx_obs[:26], true[:26], atol=2e-6)  # rest lengths, positions (m)
        np.testing.assert_allclose(mjx_obs[26:], true[26:], atol=5e-5)  # velocities (m/s)
        compared += 1
    assert compared >= 250  # the landing (about step 100) and well past it were compared
    assert np.ptp(d.act) > 1e-3  # the motors really moved apart


def test_episodes_run_together_are_the_episodes_run_alone() -> None:
    """`run_episodes` on a batch whose episodes differ in everything a row can differ in (controller,
    hold, push, latency, noise, parameter scales, end step, trace) gives each episode exactly, bit for
    bit, what it gives that episode alone: rows do not leak into each other as others end."""
    loaded, raw = load_policy(PAPER_POLICY)
    params = dataclasses.replace(from_dict(raw).env, horizon_steps=2500)
    task = HopperPhysics(params)
    c = Conditions.nominal(params.drop_height, 6, np)
    fields = {
        "hold": [1, 3, 1, 2, 1, 1],
        "latency_steps": [0, 0, 2, 0, 1, 0],
        "position_noise_m": [0.0, 0.0, 0.0, 1e-3, 0.0, 0.0],
        "velocity_noise_m_s": [0.0, 0.0, 0.0, 1e-2, 0.0, 0.0],
        "frame_mass_scale": [1.0, 1.0, 1.0, 1.0, 1.2, 1.0],
        "push_start_step": [0, 0, 0, 0, 0, 600],
        "push_end_step": [0, 0, 0, 0, 0, 700],
        "end_step": [NO_END_STEP] * 5 + [2000],
    }
    c = dataclasses.replace(c, **{k: np.array(v, np.asarray(getattr(c, k)).dtype) for k, v in fields.items()})
    c = dataclasses.replace(c, push_force=np.array([[0.0, 0.0, 0.0]] * 5 + [[15.0, 5.0, 0.0]]))
    rngs = jax.random.split(jax.random.PRNGKey(4), 6)
    qpos, qvel = native.NativeEvaluator(HopperEnv(params), workers=1).starts(rngs, c)
    controllers = ["zero", "policy", "policy", "policy", "lqr", "policy"]
    specs = [
        native.EpisodeSpec(
            qpos[i], qvel[i], controllers[i], c.row(i), noise_seed=i, every=25 * (i % 2), count=60
        )
        for i in range(6)
    ]
    policy = native.NativePolicy.of(loaded)
    together = native.run_episodes(task, policy, specs, params.horizon_steps)
    lengths = [steps for steps, _ in together]
    assert len(set(lengths)) >= 4, lengths  # they end at different times
    for spec, (steps, trace) in zip(specs, together, strict=True):
        ((alone, alone_trace),) = native.run_episodes(task, policy, [spec], params.horizon_steps)
        assert steps == alone
        assert (trace is None) == (alone_trace is None) == (spec.every == 0)
        if trace is not None:
            for key in trace:
                np.testing.assert_array_equal(trace[key], alone_trace[key])
    assert native.run_episodes(task, policy, [], params.horizon_steps) == []  # no episodes, no error


@pytest.mark.slow  # both engines over a batch of drops: about 50 s cold on 2 cores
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


@pytest.mark.slow  # both engines traced: about 30 s cold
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


WORKER_OF_A_KILLED_PARENT = """
import concurrent.futures, multiprocessing, os, time
from hopper_mjx import native
from hopper_mjx.env import EnvParams
pool = concurrent.futures.ProcessPoolExecutor(
    1, mp_context=multiprocessing.get_context("spawn"), initializer=native._init_worker,
    initargs=(EnvParams(),),
)
print(pool.submit(os.getpid).result(), flush=True)
pool.submit(time.sleep, 300)
time.sleep(300)
"""


@pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="the parent-death signal and /proc are Linux's"
)
def test_a_native_worker_ends_when_its_parent_is_killed() -> None:
    """A worker as `NativeEvaluator` starts it, busy with a long job, is gone within seconds of its
    parent's SIGKILL (no chance to shut the pool down), instead of finishing the jobs it holds."""
    parent = subprocess.Popen(
        [sys.executable, "-c", WORKER_OF_A_KILLED_PARENT], stdout=subprocess.PIPE, text=True
    )
    worker = int(parent.stdout.readline())
    assert _running(worker)
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 20
    while _running(worker) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _running(worker)


def _running(pid: int) -> bool:
    """Whether `pid` exists and is not a zombie (an ended child nobody has reaped yet)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_an_episode_that_ends_within_a_control_step_ends_there() -> None:
    """At 200 Hz (5 simulation steps a control step) the last live episode may fall between two
    decisions: the control step stops there, as it does while others are still alive."""
    task = HopperPhysics(EnvParams(control_frequency_hz=200.0, horizon_steps=3000))
    zero = native.NativePolicy.of(LinearPolicy.zero())
    qpos, qvel = task.start(jax.random.PRNGKey(0), Conditions.nominal(1.0, None, np))
    spec = native.EpisodeSpec(
        np.asarray(qpos, np.float64),
        np.asarray(qvel, np.float64),
        "policy",
        Conditions.nominal(1.0, None, np),
    )
    ((steps, _),) = native.run_episodes(task, zero, [spec], 3000)
    assert 0 < steps < 3000 and steps % task.action_repeat != 0  # it fell, mid-way through a control step
