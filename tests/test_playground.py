"""The Playground environment over the MJX core, Brax PPO on it, and its policies replayed natively."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip(
    "mujoco_playground", reason="the Playground environment needs: pip install -e '.[playground]'"
)
pytest.importorskip("brax", reason="Brax PPO needs: pip install -e '.[playground]'")

from hopper_mjx import ppo
from hopper_mjx.gym import TensegrityHopperEnv
from hopper_mjx.mlp_policy import load_mlp_policy
from hopper_mjx.playground import TensegrityHopperStand, default_config

SHORT_TASK = {"env": {"drop_height": 0.05, "horizon_steps": 40}}


@pytest.fixture(scope="module")
def short_env() -> TensegrityHopperStand:
    return TensegrityHopperStand(default_config(SHORT_TASK))


def test_steps_are_the_mjx_environments_and_info_restarts_with_each_episode(short_env) -> None:
    """Playground's step is `HopperEnv.step` on the scaled action, bit for bit; when the episode ends
    (here at its 40-step horizon) the held target, step count and history restart for the next."""
    env, core = short_env, short_env.core
    rng = jax.random.PRNGKey(2)
    state = jax.jit(env.reset)(rng)
    mine = core.reset(jax.random.split(rng)[1], state.info["conditions"])
    step, core_step = jax.jit(env.step), jax.jit(core.step)
    actions = 0.5 * jnp.sin(jnp.arange(45)[:, None] * jnp.linspace(0.1, 0.8, 8)[None])
    for i, action in enumerate(actions[:40]):
        state = step(state, action)
        mine = core_step(mine, env.task_action(action))
        np.testing.assert_array_equal(np.asarray(state.obs), np.asarray(mine.obs))
        np.testing.assert_array_equal(np.asarray(state.data.qpos), np.asarray(mine.data.qpos))
        assert float(state.reward) == float(mine.reward) == 1.0
        assert float(state.done) == (i == 39)
    assert int(state.info["steps"]) == 0
    np.testing.assert_array_equal(np.asarray(state.info["target"]), np.asarray(core.act0, np.float32))
    np.testing.assert_array_equal(np.asarray(state.info["history"]), np.asarray(state.info["start_history"]))


def test_a_config_that_disagrees_with_its_task_is_refused() -> None:
    config = default_config(SHORT_TASK)
    config.ctrl_dt = 0.002
    with pytest.raises(ValueError, match="ctrl_dt"):
        TensegrityHopperStand(config)
    with pytest.raises(ValueError, match=r"env\.drop_height"):
        default_config({"env": {"drop_height": -1.0}})


def test_the_numpy_policy_is_braxs_deterministic_policy() -> None:
    """`mlp_of` reads Brax's PPO parameters into the file format; its numpy forward pass gives Brax's
    deterministic action (tanh of the mean), scaled to the task's metres."""
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    networks = ppo_networks.make_ppo_networks(44, 8, running_statistics.normalize)
    key = jax.random.PRNGKey(0)
    policy_params = networks.policy_network.init(key)
    obs = jax.random.normal(jax.random.PRNGKey(1), (5, 44))
    stats = running_statistics.update(running_statistics.init_state(jnp.zeros(44)), 3.0 * obs)
    make = ppo_networks.make_inference_fn(networks)
    brax_action, _ = make((stats, policy_params), deterministic=True)(obs, key)
    mine = ppo.mlp_of((stats, policy_params, None), 0.04, {}, {})
    np.testing.assert_allclose(mine(np.asarray(obs)), 0.04 * np.asarray(brax_action), rtol=1e-5, atol=1e-7)


@pytest.mark.slow  # Brax compiles its training epoch: about a minute
def test_brax_ppo_trains_for_its_budget_and_its_policy_replays_in_gymnasium(tmp_path: Path) -> None:
    run = ppo.RunConfig(
        task=ppo.config_lib.from_dict({"env": {"control_frequency_hz": 200.0, "horizon_steps": 2000}}),
        ppo=ppo.PPOConfig(
            num_envs=8,
            episode_length=100,
            unroll_length=10,
            batch_size=8,
            num_minibatches=2,
            value_hidden_layer_sizes=(32, 32),
            epoch_env_steps=160,
        ),
    )
    lines: list[str] = []
    written = ppo.train(run, 0.5, tmp_path / "ppo", seed=1, snapshots=(0.25,), say=lines.append)
    assert [p.name for p in written] == ["policy_0.25min.npz", "policy.npz"]
    final = load_mlp_policy(written[-1])
    assert final.info["wall_clock_s"] >= 30 and final.info["env_steps"] > 0
    assert lines[0].startswith("ppo: training for 0.5 min")
    env = TensegrityHopperEnv(final.config)
    assert env.task.action_repeat == 5
    obs, _ = env.reset(seed=0)
    total, ended = 0.0, False
    while not ended:
        obs, reward, terminated, truncated, _ = env.step(final(obs[None])[0])
        total, ended = total + reward, terminated or truncated
    assert 0 < total <= 2000
    with pytest.raises(FileExistsError, match="not empty"):
        ppo.train(run, 0.5, tmp_path / "ppo")
