"""The Gymnasium environment: Gymnasium's own checker, and its episodes against the native evaluator's."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest

gymnasium = pytest.importorskip(
    "gymnasium", reason="the Gymnasium environment needs the extra: pip install -e '.[gym]'"
)

from gymnasium.utils.env_checker import check_env  # noqa: E402

from hopper_mjx import native  # noqa: E402
from hopper_mjx.conditions import ConditionRanges, Conditions  # noqa: E402
from hopper_mjx.config import TrainConfig  # noqa: E402
from hopper_mjx.env import EnvParams  # noqa: E402
from hopper_mjx.gym import ENV_ID, TensegrityHopperEnv, TensegrityHopperVectorEnv  # noqa: E402
from hopper_mjx.policy import load_policy  # noqa: E402

PAPER_POLICY = Path(__file__).resolve().parent.parent / "policies" / "paper.npz"
SHORT = 3000  # simulation steps: the fall, the landing and two seconds of standing


def _paper() -> tuple[native.NativePolicy, dict]:
    policy, config = load_policy(PAPER_POLICY)
    return native.NativePolicy.of(policy), config


def _gym_episode(env: TensegrityHopperEnv, policy: native.NativePolicy, seed: int, options=None):
    """(return, per-step qpos, act and true observation, how it ended) of one episode."""
    obs, _ = env.reset(seed=seed, options=options)
    total, qpos, act, true_obs = 0.0, [], [], []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs[None])[0])
        total += reward
        qpos.append(env.data.qpos.copy())
        act.append(env.data.act.copy())
        true_obs.append(env.unwrapped._run.history[0, 0].astype(np.float32))
        if terminated or truncated:
            return total, np.array(qpos), np.array(act), np.array(true_obs), (terminated, truncated, info)


def _native_episode(task, policy, seed: int, conditions: Conditions, horizon: int, hold: int):
    """The same episode from `native.run_episodes`, traced at every decision."""
    qpos, qvel = task.start(jax.random.PRNGKey(seed), conditions)
    spec = native.EpisodeSpec(
        np.asarray(qpos, np.float64),
        np.asarray(qvel, np.float64),
        "policy",
        conditions,
        noise_seed=seed * 1_000_003,
        every=hold,
        count=-(-horizon // hold),
    )
    ((steps, trace),) = native.run_episodes(task, policy, [spec], horizon)
    return steps, trace


def test_gymnasium_checker_passes() -> None:
    check_env(gymnasium.make(ENV_ID, render_mode="rgb_array", width=64, height=48).unwrapped)


def test_registered_id_makes_the_task_of_a_config() -> None:
    env = gymnasium.make(ENV_ID, config={"env": {"drop_height": 0.3, "control_frequency_hz": 500.0}})
    assert env.unwrapped.task.params.drop_height == 0.3
    assert env.unwrapped.task.action_repeat == 2
    obs, _ = env.reset(seed=0)
    assert obs.shape == (44,) and obs.dtype == np.float64
    with pytest.raises(ValueError, match=r"env\.drop_height"):
        TensegrityHopperEnv({"env": {"drop_height": -1.0}})


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("horizon", [SHORT, pytest.param(20000, marks=pytest.mark.slow)])  # whole: ~15 s each
def test_paper_policy_episodes_equal_the_native_engines(seed: int, horizon: int) -> None:
    """Step for step: the pose, the rest lengths and the observation after every step, and the
    episode's length, equal to the last bit those of `native.run_episodes` for the same start key
    (the default tests: the first 3 s; the slow checks: the task's whole 20 s)."""
    policy, config = _paper()
    env = TensegrityHopperEnv(
        {"env": {**config["env"], "horizon_steps": horizon}, "conditions": {}}
    ).unwrapped
    total, qpos, act, obs, (terminated, truncated, info) = _gym_episode(env, policy, seed)
    nominal = Conditions.nominal(env.task.params.drop_height, None, np)
    steps, trace = _native_episode(env.task, policy, seed, nominal, horizon, 1)
    assert total == steps == len(qpos) and info["upright_s"] == steps * env.task.dt
    assert truncated and not terminated  # the paper policy stands its whole (short) episode
    np.testing.assert_array_equal(qpos, trace["qpos"][1 : steps + 1])
    np.testing.assert_array_equal(act, trace["act"][1 : steps + 1])
    np.testing.assert_array_equal(obs, trace["obs"][1 : steps + 1])


def test_held_pushed_noisy_episodes_equal_the_native_engines() -> None:
    """Under a slow controller (target held 5 control steps), a push, sensor noise and latency, drawn
    from a config's condition ranges: the same conditions, noise and episode as the native engine."""
    policy, config = _paper()
    ranges = {
        "hold": [5, 5],
        "push_probability": 1.0,
        "push_impulse_n_s": [4.0, 4.0],
        "push_time_s": [0.6, 0.9],
        "position_noise_m": [0.0005, 0.0005],
        "latency_steps": [2, 2],
    }
    env = TensegrityHopperEnv({"env": {**config["env"], "horizon_steps": SHORT}, "conditions": ranges})
    for seed in (1, 2):
        total, qpos, _, obs, (_, _, info) = _gym_episode(env, policy, seed)
        drawn = env.source.spec(seed, 0).conditions
        assert int(drawn.hold) == info["hold"] == 5 and int(drawn.push_end_step) > 0
        assert int(drawn.latency_steps) == 2
        steps, trace = _native_episode(env.task, policy, seed, drawn, SHORT, 5)
        assert total == steps
        np.testing.assert_array_equal(qpos, trace["qpos"][1 : len(qpos) + 1])
        np.testing.assert_array_equal(obs, trace["obs"][1 : len(obs) + 1])
    assert 0 < total < SHORT  # a 4 N s push fells the paper policy: the termination is the engine's too


def test_reset_without_a_seed_takes_the_next_episode_of_the_seed() -> None:
    env = TensegrityHopperEnv({"env": {"horizon_steps": 20}})
    first, _ = env.reset(seed=5)
    second, _ = env.reset()
    again, _ = env.reset(seed=5)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, second)
    env.step(np.full(8, np.nan))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(8))


def test_a_config_object_is_its_own_task() -> None:
    cfg = TrainConfig(env=EnvParams(drop_height=0.2), conditions=ConditionRanges(hold=(2, 2)))
    env = TensegrityHopperEnv(dataclasses.replace(cfg, seed=1))
    assert env.reset(seed=0)[1]["hold"] == 2


def test_starts_are_the_native_evaluators() -> None:
    """The start of seed s is the one `hopper-mjx evaluate --engine native` draws for key s (through
    the MJX environment's batched reset), so a Gymnasium episode is an evaluator's episode."""
    from hopper_mjx.env import HopperEnv

    env = HopperEnv(EnvParams())
    keys = jax.random.split(jax.random.PRNGKey(4), 3)
    qpos, qvel = native.NativeEvaluator(env, workers=1).starts(keys, Conditions.nominal(1.0, 3, np))
    for i, key in enumerate(keys):
        own = env.start(key, Conditions.nominal(1.0, None, np))
        np.testing.assert_array_equal(qpos[i], np.asarray(own[0], np.float64))
        np.testing.assert_array_equal(qvel[i], np.asarray(own[1], np.float64))


def test_the_vector_environment_runs_the_single_environments_episodes() -> None:
    """`gymnasium.make_vec` gives the batched environment; env i of seed s is the single
    environment's episode of seed s + i, return and final state to the last bit, under a held
    target, pushes and sensor noise; an ended episode stays ended until the next reset."""
    policy, config = _paper()
    task = {
        "env": {**config["env"], "horizon_steps": 1500},
        "conditions": {
            "hold": [5, 5],
            "push_probability": 1.0,
            "push_impulse_n_s": [4.0, 6.0],
            "push_time_s": [0.6, 1.2],
            "velocity_noise_m_s": [0.001, 0.001],
        },
    }
    vector = gymnasium.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", config=task)
    obs, _ = vector.reset(seed=10)
    returns, ended_at = np.zeros(4), np.full(4, -1)
    for step in range(400):
        obs, reward, terminated, truncated, _ = vector.step(policy(obs))
        returns += reward
        ended_at[(terminated | truncated) & (ended_at < 0)] = step
        if (ended_at >= 0).all():
            break
    single = TensegrityHopperEnv(task)
    for i in range(4):
        total, qpos, *_ = _gym_episode(single, policy, 10 + i)
        assert returns[i] == total and ended_at[i] == len(qpos) - 1
        np.testing.assert_array_equal(vector.unwrapped._run.batch.qpos[i], qpos[-1])
    assert 0 < returns.min() < 1500  # some pushes fell it: ends at different steps were exercised
    with pytest.raises(ValueError, match=r"conditions\.hold"):
        TensegrityHopperVectorEnv(2, {"conditions": {"hold": [1, 5]}})
