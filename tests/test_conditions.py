"""Per-episode conditions: drawn per rollout, applied by the environment, the same on both engines.

One batch of seven rows from one seed and one fixed action sequence, on an environment that reads
masses per row (one compile): nominal, both masses x0.8, x1.2, a push, a latency, sensor noise, an
early end. Rows that differ only in what the policy reads (latency, noise) must move exactly as the
nominal row does, since the actions are fixed; the pushed row exactly until its push starts, the
early-ended row until its end step.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hopper_mjx import cli
from hopper_mjx import evaluate as ev
from hopper_mjx.ars import ARS
from hopper_mjx.conditions import (
    MAX_LATENCY_STEPS,
    NO_END_STEP,
    SCALE_FIELDS,
    VARIED_FIELDS,
    ConditionRanges,
    Conditions,
    native_model,
    push,
)
from hopper_mjx.config import ARSConfig, ConfigError, TrainConfig, from_dict, to_dict
from hopper_mjx.env import EnvParams, HopperEnv, load_model
from hopper_mjx.policy import LinearPolicy
from hopper_mjx.rollout import device_mesh

STEPS = 600  # a 5 cm drop lands at about 0.1 s; the push starts at 0.3 s
PUSH_START_STEP = 300
LATENCY = 3
END_STEP = 350
NOISE = (0.001, 0.01)  # m, m/s


@pytest.fixture(scope="module")
def batch_run():
    """(env, conditions, per-step qpos and done, and while the nominal row is upright: sensed and true
    obs)."""
    env = HopperEnv(EnvParams(drop_height=0.05, start_tilt_deg=0.0, start_ang_vel=0.0), vary_parameters=True)
    base = Conditions.grid(
        0.05, 7, frame_mass_scale=[1, 0.8, 1.2, 1, 1, 1, 1], leg_mass_scale=[1, 0.8, 1.2, 1, 1, 1, 1]
    )
    pushed = push(
        base,
        np.array([0, 0, 0, 2.0, 0, 0, 0]),
        np.full(7, PUSH_START_STEP * env.dt),
        np.zeros(7),
        0.1,
        env.dt,
    )
    conditions = pushed.replace(
        latency_steps=np.array([0, 0, 0, 0, LATENCY, 0, 0], np.int32),
        position_noise_m=np.array([0, 0, 0, 0, 0, NOISE[0], 0], np.float32),
        velocity_noise_m_s=np.array([0, 0, 0, 0, 0, NOISE[1], 0], np.float32),
        end_step=np.array([NO_END_STEP] * 6 + [END_STEP], np.int32),
    )
    t = np.arange(STEPS) * env.dt
    actions = jnp.asarray(0.005 * np.sin(2 * np.pi * np.outer(t, np.linspace(2.0, 5.0, 8))), jnp.float32)

    @jax.jit
    def run(c):
        rngs = jnp.stack([jax.random.PRNGKey(0)] * 7)
        state = jax.vmap(env.reset)(rngs, c)

        def body(s, a):
            s = jax.vmap(lambda si: env.step(si, a))(s)
            return s, (s.data.qpos, s.obs, s.history[:, 0], s.done)

        return jax.lax.scan(body, state, actions)[1]

    qpos, obs, true_obs, done = jax.device_get(run(conditions))
    # The fixed actions tip the robot over at about 0.44 s; compare only while the nominal row stands.
    alive = int(np.argmax(done[:, 0])) if done[:, 0].any() else STEPS
    assert alive > PUSH_START_STEP + 100
    obs, true_obs = np.asarray(obs)[:alive], np.asarray(true_obs)[:alive]
    return env, conditions, np.asarray(qpos), np.asarray(done), obs, true_obs


def test_two_masses_give_two_different_landings(batch_run) -> None:
    """Heavier links sink the foot deeper into the floor and compress the cables more: the lowest
    centre height after touchdown is ordered by mass, a fraction of a millimetre apart or more."""
    env, _, qpos, _, _, _ = batch_run
    frame_z = qpos[:, :, env.frame_qadr + 2]  # (step, row)
    lowest = frame_z[:PUSH_START_STEP].min(axis=0)
    assert lowest[1] > lowest[0] > lowest[2], lowest[:3]
    assert min(lowest[1] - lowest[0], lowest[0] - lowest[2]) > 2e-4


def test_a_pushed_row_is_the_nominal_one_exactly_until_the_push(batch_run) -> None:
    env, _, qpos, _, _, _ = batch_run
    before = slice(0, PUSH_START_STEP)
    np.testing.assert_array_equal(qpos[before, 3], qpos[before, 0])
    after = np.abs(qpos[PUSH_START_STEP + 1 :, 3] - qpos[PUSH_START_STEP + 1 :, 0]).max(axis=1)
    assert after[0] > 0 and after[98] > 1e-3  # moved apart from the first pushed step, by mm by its end
    # 20 N along +x (angle 0) for 0.1 s moves 25-38 kg by 2.6-4 mm (less what the foot's friction
    # and the cables take up): the frame has moved along +x, by a millimetre or more.
    x = qpos[PUSH_START_STEP + 100, 3, env.frame_qadr] - qpos[PUSH_START_STEP + 100, 0, env.frame_qadr]
    assert x > 1e-3


def test_latency_and_noise_change_what_the_policy_reads_and_nothing_else(batch_run) -> None:
    _, _, qpos, _, obs, true_obs = batch_run
    for row in (4, 5):
        np.testing.assert_array_equal(qpos[:, row], qpos[:, 0])  # fixed actions: the same motion
    np.testing.assert_array_equal(true_obs[:, 4], obs[:, 0])
    np.testing.assert_array_equal(obs[LATENCY:, 4], obs[:-LATENCY, 0])  # three control steps old
    noise = obs[:, 5] - obs[:, 0]
    assert np.std(noise[:, :26]) == pytest.approx(NOISE[0], rel=0.05)
    assert np.std(noise[:, 26:]) == pytest.approx(NOISE[1], rel=0.05)
    assert abs(np.mean(noise[:, 26:])) < 1e-3


def test_an_end_step_ends_the_episode_there_as_the_horizon_would(batch_run) -> None:
    """The early-ended row moves as the nominal one and is done from its END_STEP-th step on, while the
    nominal row still stands; its motion then stops (a done state is left as it is)."""
    _, _, qpos, done, _, _ = batch_run
    assert not done[: END_STEP - 1, 6].any() and done[END_STEP - 1 :, 6].all()
    assert not done[: END_STEP + 50, 0].any()
    np.testing.assert_array_equal(qpos[:END_STEP, 6], qpos[:END_STEP, 0])
    np.testing.assert_array_equal(
        qpos[END_STEP:, 6], np.broadcast_to(qpos[END_STEP - 1, 6], qpos[END_STEP:, 6].shape)
    )


def test_mass_scales_match_mujocos_own_constants() -> None:
    """The inverse weights a mass scale divides are what `mj_setConst` computes for the scaled model."""
    model = load_model()
    c = Conditions.nominal(1.0, None, np).replace(
        frame_mass_scale=np.float32(0.8), leg_mass_scale=np.float32(1.25)
    )
    scaled = native_model(model, c)
    reference = native_model(model, c)
    mujoco.mj_setConst(reference, mujoco.MjData(reference))
    for name in ("body_invweight0", "dof_invweight0", "body_subtreemass"):
        np.testing.assert_allclose(getattr(scaled, name), getattr(reference, name), rtol=1e-6)
    np.testing.assert_allclose(scaled.body_mass[1:], model.body_mass[1:] * [0.8, 1.25], rtol=1e-6)


@pytest.mark.slow  # compiles an ARS iteration of its own: about 20-45 s cold
def test_ars_draws_conditions_per_direction_within_the_ranges() -> None:
    """Each direction's + and - rollout share their conditions; the directions' differ, inside the
    ranges; the task's own ranges give the nominal conditions exactly."""
    env = HopperEnv(EnvParams(horizon_steps=100))
    ranges = ConditionRanges(
        drop_height_m=(0.1, 1.5),
        hold=(1, 4),
        push_probability=0.5,
        push_impulse_n_s=(1.0, 3.0),
        stiffness_scale=(0.8, 1.2),
        latency_steps=(0, 2),
    )
    ars = ARS(env, ARSConfig(num_directions=64, top_directions=8), device_mesh(1), ranges)
    conditions = jax.device_get(jax.jit(ars.perturbations)(ars.init(0))[4])
    first, second = (
        jax.tree_util.tree_map(lambda x: x[:64], conditions),
        jax.tree_util.tree_map(lambda x: x[64:], conditions),
    )
    jax.tree_util.tree_map(np.testing.assert_array_equal, first, second)
    assert 0.1 <= first.drop_height.min() < 0.4 and 1.2 < first.drop_height.max() <= 1.5
    assert set(first.hold.tolist()) == {1, 2, 3, 4} and set(first.latency_steps.tolist()) == {0, 1, 2}
    impulse = np.linalg.norm(first.push_force[:, :2], axis=1) * 0.1  # N over 0.1 s
    pushed = impulse > 0
    assert (
        16 < pushed.sum() < 48 and impulse[pushed].min() >= 1.0 - 1e-5 and impulse[pushed].max() <= 3.0 + 1e-5
    )
    nominal = ARS(env, ARSConfig(num_directions=4, top_directions=4), device_mesh(1))
    drawn = jax.device_get(jax.jit(nominal.perturbations)(nominal.init(0))[4])
    jax.tree_util.tree_map(np.testing.assert_array_equal, drawn, Conditions.nominal(1.0, 8, np))
    # A ramp starts at the task's own conditions (the push's time is drawn, its force is zero).
    ramped = ARS(
        env,
        ARSConfig(num_directions=4, top_directions=4),
        device_mesh(1),
        dataclasses.replace(ranges, ramp_iterations=10),
    )
    first = jax.device_get(jax.jit(ramped.perturbations)(ramped.init(0))[4])
    first = first.replace(push_start_step=np.zeros(8, np.int32), push_end_step=np.zeros(8, np.int32))
    jax.tree_util.tree_map(np.testing.assert_array_equal, first, Conditions.nominal(1.0, 8, np))
    half = jax.device_get(ranges.sample(jax.random.PRNGKey(1), 64, 1.0, 1e-3, 0.5))
    full = jax.device_get(ranges.sample(jax.random.PRNGKey(1), 64, 1.0, 1e-3, 1.0))
    np.testing.assert_allclose(half.drop_height - 1.0, 0.5 * (full.drop_height - 1.0), atol=1e-6)
    np.testing.assert_array_equal(half.hold, np.round(1 + 0.5 * (full.hold - 1)))
    # A push ramp of its own: pushes at full force while the rest is still the task, and the reverse.
    pushes_first = dataclasses.replace(ranges, ramp_iterations=10, push_ramp=(0, 0))
    assert float(pushes_first.fraction(0)) == 0.0 and float(pushes_first.push_fraction(0)) == 1.0
    assert float(dataclasses.replace(ranges, push_ramp=(40, 20)).push_fraction(50)) == 0.5
    # A ramp from 60% of the force: 0.6 up to its start, 0.8 halfway, 1 from its end.
    from_part = dataclasses.replace(ranges, push_ramp=(10, 20), push_ramp_from=0.6)
    fractions = [round(float(from_part.push_fraction(i)), 6) for i in (0, 10, 20, 30, 99)]
    assert fractions == [0.6, 0.6, 0.8, 1.0, 1.0]
    ramped = ARS(env, ARSConfig(num_directions=4, top_directions=4), device_mesh(1), pushes_first)
    first = jax.device_get(jax.jit(ramped.perturbations)(ramped.init(0))[4])
    assert np.abs(first.push_force).max() > 0
    jax.tree_util.tree_map(
        np.testing.assert_array_equal,
        first.replace(push_start_step=0, push_end_step=0, push_force=0),
        Conditions.nominal(1.0, 8, np).replace(push_start_step=0, push_end_step=0, push_force=0),
    )
    only_push = jax.device_get(ranges.sample(jax.random.PRNGKey(1), 64, 1.0, 1e-3, 0.0, 1.0))
    np.testing.assert_array_equal(only_push.push_force, full.push_force)
    np.testing.assert_array_equal(only_push.drop_height, np.ones(64, np.float32))
    no_push = jax.device_get(ranges.sample(jax.random.PRNGKey(1), 64, 1.0, 1e-3, 1.0, 0.0))
    np.testing.assert_array_equal(no_push.push_force, np.zeros((64, 3), np.float32))
    np.testing.assert_array_equal(no_push.drop_height, full.drop_height)


def test_stop_after_push_ends_pushed_training_rollouts_and_no_evaluation() -> None:
    """With `stop_after_push_s` 3, a pushed rollout of an iteration ends 3 s after its push ends, and
    an unpushed one at the horizon; the same ranges' draws for an evaluation (`sample`) all run to the
    horizon; during a ramp, a push scaled to zero force still ends its rollout early."""
    env = HopperEnv(EnvParams(horizon_steps=20000))
    ranges = ConditionRanges(push_probability=0.5, push_impulse_n_s=(1.0, 3.0), stop_after_push_s=3.0)
    for ramp in (0, 10):
        ars = ARS(
            env,
            ARSConfig(num_directions=32, top_directions=8),
            device_mesh(1),
            dataclasses.replace(ranges, ramp_iterations=ramp),
        )
        drawn = jax.device_get(jax.jit(ars.perturbations)(ars.init(0))[4])
        pushed = drawn.push_end_step > 0
        assert 8 < pushed.sum() < 56
        np.testing.assert_array_equal(drawn.end_step[pushed], drawn.push_end_step[pushed] + 3000)
        assert (drawn.end_step[~pushed] == NO_END_STEP).all()
    assert (np.abs(drawn.push_force[pushed]) == 0).all()  # the ramp's first iteration: zero force
    evaluation = jax.device_get(ranges.sample(jax.random.PRNGKey(3), 64, 1.0, env.dt))
    assert (evaluation.push_end_step > 0).any() and (evaluation.end_step == NO_END_STEP).all()


def test_directions_of_a_group_share_their_start_and_conditions() -> None:
    """`directions_per_condition` 4 of 16 directions: four groups, each with one start key and one
    draw of the conditions for all its + and - rollouts; the groups' draws differ."""
    env = HopperEnv(EnvParams(horizon_steps=100))
    ranges = ConditionRanges(drop_height_m=(0.1, 1.5), push_probability=0.5, push_impulse_n_s=(1.0, 3.0))
    cfg = ARSConfig(num_directions=16, top_directions=8, directions_per_condition=4)
    ars = ARS(env, cfg, device_mesh(1), ranges)
    _, _, _, starts, conditions = jax.device_get(jax.jit(ars.perturbations)(ars.init(0)))
    groups = np.arange(32) % 16 // 4
    for g in range(4):
        rows = groups == g
        assert len({tuple(k) for k in np.asarray(starts)[rows]}) == 1
        assert len(set(conditions.drop_height[rows].tolist())) == 1
        np.testing.assert_array_equal(
            conditions.push_force[rows], conditions.push_force[rows][:1].repeat(8, 0)
        )
    assert len(set(conditions.drop_height.tolist())) == 4
    assert len({tuple(k) for k in np.asarray(starts)}) == 4


def test_a_height_focus_draws_that_share_of_heights_from_its_range_and_leaves_the_rest() -> None:
    ranges = ConditionRanges(drop_height_m=(0.02, 1.5), push_probability=0.5, push_impulse_n_s=(0.0, 3.0))
    key, n = jax.random.PRNGKey(2), 4000
    plain = jax.device_get(ranges.sample(key, n, 1.0, 1e-3))
    focused = jax.device_get(
        dataclasses.replace(
            ranges, drop_height_focus_m=(0.25, 0.35), drop_height_focus_probability=0.4
        ).sample(key, n, 1.0, 1e-3)
    )
    moved = focused.drop_height != plain.drop_height
    assert 0.37 < moved.mean() < 0.43
    assert focused.drop_height[moved].min() >= 0.25 and focused.drop_height[moved].max() <= 0.35
    np.testing.assert_array_equal(focused.drop_height[~moved], plain.drop_height[~moved])
    np.testing.assert_array_equal(focused.push_force, plain.push_force)
    np.testing.assert_array_equal(focused.push_start_step, plain.push_start_step)


def test_a_hold_focus_draws_that_share_of_holds_from_its_range_and_leaves_every_other_draw() -> None:
    ranges = ConditionRanges(drop_height_m=(0.02, 1.5), hold=(1, 10), push_probability=0.5)
    key, n = jax.random.PRNGKey(3), 4000
    plain = jax.device_get(ranges.sample(key, n, 1.0, 1e-3))
    focused = jax.device_get(
        dataclasses.replace(ranges, hold_focus=(9, 10), hold_focus_probability=0.4).sample(key, n, 1.0, 1e-3)
    )
    moved = focused.hold != plain.hold
    assert 0.3 < moved.mean() < 0.4  # 40% focused, less the tenth whose own draw was that hold
    assert set(focused.hold[moved].tolist()) == {9, 10}
    assert 0.48 < (focused.hold >= 9).mean() < 0.56  # 0.4 + 0.6 * 0.2
    for name in ("drop_height", "push_force", "push_start_step", "perturbation_scale"):
        np.testing.assert_array_equal(getattr(focused, name), getattr(plain, name))


def test_vary_probability_leaves_that_share_of_each_condition_at_the_task_and_keeps_the_rest() -> None:
    """Below 1, each condition (not the push) of a row is either the full draw's value or the task's,
    independently per condition, about `vary_probability` of the rows the former."""
    ranges = dataclasses.replace(
        ConditionRanges(**{name: (0.8, 1.2) for name in SCALE_FIELDS}),
        drop_height_m=(0.02, 1.5),
        perturbation_scale=(0.0, 2.0),
        hold=(2, 10),
        push_probability=0.5,
        push_impulse_n_s=(0.0, 3.0),
        position_noise_m=(0.0001, 0.001),
        velocity_noise_m_s=(0.001, 0.01),
        latency_steps=(1, 2),
    )
    key, n = jax.random.PRNGKey(3), 4000
    full = jax.device_get(ranges.sample(key, n, 1.0, 1e-3))
    some = jax.device_get(dataclasses.replace(ranges, vary_probability=0.3).sample(key, n, 1.0, 1e-3))
    task = jax.device_get(Conditions.nominal(1.0, n))
    kept = []
    for name in VARIED_FIELDS:
        value, drawn, nominal = (np.asarray(getattr(c, name)) for c in (some, full, task))
        varied = value == drawn
        assert not (drawn == nominal).any(), name  # every full draw differs from the task here
        np.testing.assert_array_equal(value[~varied], nominal[~varied])
        assert 0.27 < varied.mean() < 0.33, name
        kept.append(varied)
    assert abs(np.corrcoef(kept[0], kept[1])[0, 1]) < 0.05  # drawn independently per condition
    for name in ("push_start_step", "push_end_step", "push_force"):
        np.testing.assert_array_equal(getattr(some, name), getattr(full, name))


@pytest.mark.slow  # two engines, five conditions, their own compile: about 50 s on 2 cores
def test_both_engines_agree_under_changed_conditions() -> None:
    """The LQR on MJX and on native MuJoCo under a push, heavier links, weaker cables, slower motors
    and an end step before the landing (each its own condition): the same episode lengths to within a
    step, and they differ; the ended episodes last exactly to their end step on both."""
    params = EnvParams(horizon_steps=1500)
    mjx_ev, native_ev = ev.build_evaluator(params, "mjx"), ev.build_evaluator(params, "native")
    conditions = Conditions.grid(
        params.drop_height,
        5,
        frame_mass_scale=[1, 1.3, 1, 1, 1],
        leg_mass_scale=[1, 1.3, 1, 1, 1],
        stiffness_scale=[1, 1, 0.6, 1, 1],
        motor_speed_scale=[1, 1, 1, 0.4, 1],
        end_step=[NO_END_STEP] * 4 + [300],
    )
    conditions = push(conditions, np.array([12.0, 0, 0, 0, 0]), np.full(5, 0.6), np.full(5, 0.5), 0.1, 1e-3)
    policy = LinearPolicy.zero()
    a = mjx_ev.lengths_s(policy, "lqr", conditions, 3, seed=0)
    b = native_ev.lengths_s(policy, "lqr", conditions, 3, seed=0)
    np.testing.assert_allclose(a, b, atol=2e-3)
    assert len(np.unique(a[:4])) >= 3
    np.testing.assert_allclose(a[4], 0.3, atol=1e-6)
    np.testing.assert_allclose(b[4], 0.3, atol=1e-6)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("hold", [0, 2]),
        ("push_probability", 1.5),
        ("latency_steps", [0, MAX_LATENCY_STEPS + 1]),
        ("stiffness_scale", [1.2, 0.8]),
        ("drop_height_m", [0.5]),
        ("friction_scale", "1.0"),
        ("sensor_noise", 0.1),
        ("push_ramp", [40, -1]),
        ("push_ramp_from", 1.5),
        ("push_ramp_from", 0.5),
        ("stop_after_push_s", 0.0),
        ("drop_height_focus_m", [0.5, 0.2]),
        ("drop_height_focus_probability", -0.1),
        ("hold_focus", [0, 10]),
        ("hold_focus_probability", 1.5),
        ("vary_probability", 1.5),
    ],
)
def test_bad_condition_ranges_name_the_key(key: str, value, tmp_path, capsys) -> None:
    raw = to_dict(TrainConfig())
    raw["conditions"][key] = value
    with pytest.raises(ConfigError, match=f"^conditions.{key}"):
        from_dict(raw)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(raw))
    assert cli.main(["train", "--config", str(path), "--out", str(tmp_path / "run")]) == 2
    assert f"conditions.{key}" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
