"""The task seam: the hop task's command, measurements and reward, and its config's checks. (That the
standing task is unchanged bit for bit is checked where its shared fixtures are: test_env.py and
test_train.py.)"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hopper_mjx import cli, native
from hopper_mjx.conditions import Conditions
from hopper_mjx.config import ConfigError, TrainConfig, from_dict, to_dict
from hopper_mjx.env import OBS_SIZE, EnvParams, HopperEnv, HopperPhysics
from hopper_mjx.policy import LinearPolicy, PolicyFileError, load_policy, save_policy
from hopper_mjx.symmetry import representations
from hopper_mjx.tasks import HopTask, TaskParams
from hopper_mjx.warm_start import read_start

ROOT = Path(__file__).resolve().parent.parent

HOP = TaskParams(name="hop", apex_m=(0.03, 0.03), distance_m=(0.02, 0.02), settle_s=0.0, phase_hz=4.0)
GO_EAST = np.array([[0.5, 0.0, 0.0, 0.0]])  # uniforms of the command: move, apex and distance as set, +x
DRAWN = np.full((1, 3), np.nan)  # no command held fixed (`Conditions.command`): the task draws each


def _state_at(physics: HopperPhysics, clearance: float, x: float, yaw: float) -> np.ndarray:
    """The drop keyframe moved so that the foot's cap is `clearance` above the floor and `x` along
    world x, the whole robot turned by `yaw` about the vertical (the foot sits on that axis)."""
    qpos = physics.qpos0.astype(np.float64)
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    gap0 = physics.foot(qpos, np)[2] - physics.foot_radius
    for adr in (physics.frame_qadr, physics.leg_qadr):
        qpos[adr] += x
        qpos[adr + 2] += clearance - gap0
        qpos[adr + 3 : adr + 7] = quat
    return qpos


def _fly(
    task: HopTask, physics: HopperPhysics, apexes: tuple[float, ...], yaw: float, u: np.ndarray
) -> tuple:
    """The task along a scripted foot path (numpy, no simulation): the drop lands, then one flight per
    apex, each landing 20 mm further ahead in the heading axes. (Rewards, the apex and landing of
    each touchdown as `landing` measures it, the last state.)"""
    heading = np.array([math.cos(yaw), math.sin(yaw)])
    ahead = 0.0
    path = [(0.0, ahead)]  # the drop lands
    for apex in apexes:
        rise = np.sin(np.linspace(0.0, np.pi, 41)[1:]) * apex  # up to the apex and back to the floor
        path += [(h, ahead + 0.02 * (k + 1) / len(rise)) for k, h in enumerate(rise)]
        ahead += 0.02
    state = task.init(physics, _state_at(physics, 0.5, 0.0, yaw)[None], u, DRAWN, np)
    rewards, landed, moved = [], [], []
    for clearance, along in path:
        qpos = _state_at(physics, clearance, 0.0, yaw)
        qpos[[physics.frame_qadr, physics.leg_qadr]] += along * heading[0]
        qpos[[physics.frame_qadr + 1, physics.leg_qadr + 1]] += along * heading[1]
        _, lands, shift, _ = task.landing(physics, state, qpos[None], np)
        if lands[0]:
            landed.append(float(state.apex[0]))
            moved.append(shift[0])
        upright, standing = np.array([1]), np.array([True])
        state, reward = task.step(physics, state, qpos[None], upright, standing, u, DRAWN, np)
        rewards.append(float(reward[0]))
    return rewards, landed, moved, state


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0])
def test_a_scripted_hop_is_measured_and_paid_as_the_task_says(yaw_deg: float) -> None:
    """A foot path with known apexes and landings: the drop's landing pays nothing; a hop to the
    commanded 30 mm that lands the commanded 20 mm ahead (in the heading axes: world +y when the
    robot faces +y) pays the whole hop reward; one 10% too high (one tolerance) pays exp(-1) of it;
    one that stays under the flight clearance is no hop."""
    physics = HopperPhysics(EnvParams(task=HOP))
    task = physics.task
    assert isinstance(task, HopTask)
    rewards, apexes, moved, state = _fly(
        task, physics, (0.030, 0.033, 0.0015), math.radians(yaw_deg), GO_EAST
    )
    paid = [r - 1.0 for r in rewards if r != 1.0]
    assert len(apexes) == 3  # the drop and the two hops; the third flight stayed on the floor
    np.testing.assert_allclose(apexes[1:], [0.030, 0.033], atol=1e-9)
    np.testing.assert_allclose(moved[1:], [[0.02, 0.0], [0.02, 0.0]], atol=1e-9)
    np.testing.assert_allclose(paid, [HOP.hop_reward, HOP.hop_reward * math.exp(-1.0)], rtol=1e-5)
    assert int(state.hops[0]) == 2
    log = state.log[0]  # the commanded hops, as the evaluation reads them: apex, landing, touchdown step
    np.testing.assert_allclose(log[:2, :3], [[0.030, 0.02, 0.0], [0.033, 0.02, 0.0]], atol=1e-6)
    assert 0 < log[0, 3] < log[1, 3] and np.all(log[2:] == 0)


def test_a_flight_under_a_zero_command_costs_what_the_task_says() -> None:
    """Told to stand (a zero command), a 30 mm flight costs `still_cost` x the hop reward (its apex is
    the smallest commanded apex or more), a 15 mm one half that, and one under the flight clearance
    nothing; with no `still_cost`, flights cost nothing."""
    for still_cost in (0.5, 0.0):
        hop = dataclasses.replace(HOP, apex_m=(0.03, 0.04), stand_share=0.5, still_cost=still_cost)
        physics = HopperPhysics(EnvParams(task=hop))
        stand = np.array([[0.0, 0.5, 0.0, 0.0]])  # below stand_share: a zero command
        rewards, apexes, _, state = _fly(physics.task, physics, (0.030, 0.015, 0.0015), 0.0, stand)
        assert np.all(state.command == 0.0) and len(apexes) == 3
        cost = [1.0 - r for r in rewards if r != 1.0]
        expected = [still_cost * hop.hop_reward, 0.5 * still_cost * hop.hop_reward] if still_cost else []
        np.testing.assert_allclose(cost, expected, rtol=1e-5)


@pytest.fixture(scope="module")
def hop_env() -> HopperEnv:
    """The hop task at 100 Hz on a foot already on the floor, with no settling (its first control
    step is the drop's landing, and the command is in force from then on), hopping in place: every
    command the same in both engines."""
    params = EnvParams(
        drop_height=0.0, control_frequency_hz=100.0, horizon_steps=1000, start_tilt_deg=0.0, start_ang_vel=0.0
    )
    return HopperEnv(dataclasses.replace(params, task=dataclasses.replace(HOP, distance_m=(0.0, 0.0))))


@pytest.fixture(scope="module")
def hop_fns(hop_env: HopperEnv) -> tuple:
    return jax.jit(hop_env.reset), jax.jit(hop_env.step)


def test_the_command_enters_the_observation_where_the_interface_says(hop_env: HopperEnv, hop_fns) -> None:
    """Two episodes that differ only in their command observe the same body and differ exactly at
    the indices the policy file's interface names, by the command's value (and its phase features)."""
    reset, step = hop_fns
    state = step(reset(jax.random.PRNGKey(0)), jnp.zeros(8))
    assert int(state.task.hops) == 0 and int(state.task.since) == 0
    asked = jnp.array([0.025, -0.01, 0.005], jnp.float32)
    other = dataclasses.replace(state, task=dataclasses.replace(state.task, command=asked))
    obs, other_obs = (np.asarray(step(s, jnp.zeros(8)).obs) for s in (state, other))
    order = hop_env.interface()["observation"]["order"]
    assert len(order) == hop_env.observation_size == OBS_SIZE + 5 == obs.size
    differ = np.flatnonzero(obs != other_obs)
    names = ["command_apex_m", "command_dx_m", "command_dy_m"]
    phases = ["command_apex_m_times_cos_phase", "command_apex_m_times_sin_phase"]
    assert [order[i] for i in differ] == names + phases
    np.testing.assert_array_equal(other_obs[[order.index(n) for n in names]], np.asarray(asked))
    angle = 2 * math.pi * HOP.phase_hz * 0.01  # one control step of the new command's clock
    expected = 0.025 * np.array([math.cos(angle), math.sin(angle)])
    np.testing.assert_allclose(other_obs[[order.index(n) for n in phases]], expected, rtol=1e-5)


def test_the_symmetry_keeps_the_apex_and_turns_the_displacement(hop_env: HopperEnv) -> None:
    """A symmetric policy reads the apex and the clock as invariants and the displacement command as
    a horizontal vector, turned by each of the 8 symmetries as the body's vectors are."""
    p, _ = representations(hop_env)
    extra = p[:, OBS_SIZE:, OBS_SIZE:]
    assert np.all(p[:, OBS_SIZE:, :OBS_SIZE] == 0) and np.all(p[:, :OBS_SIZE, OBS_SIZE:] == 0)
    np.testing.assert_array_equal(extra[:, [0, 3, 4], [0, 3, 4]], 1.0)
    rotations = {tuple(np.round(e[1:3, 1:3]).ravel()) for e in extra}
    assert len(rotations) == 8  # every symmetry turns (dx, dy) its own way


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("name", "jump"),
        ("apex_m", [0.05, 0.01]),
        ("apex_m", [0.0, 1.5]),
        ("distance_m", [-0.1, 0.1]),
        ("stand_share", 1.5),
        ("apex_tolerance", 0.0),
        ("flight_clearance_m", 0.0),
        ("phase_hz", -1.0),
        ("settle_s", -1.0),
        ("still_cost", -1.0),
        ("bounce", 1),
    ],
)
def test_bad_hop_config_values_exit_2_naming_the_key(
    key: str, value: object, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    raw = to_dict(TrainConfig())
    raw["env"]["task"] = {**to_dict(TrainConfig())["env"]["task"], "name": "hop", key: value}
    with pytest.raises(ConfigError, match=rf"^env\.task\.{key}: "):
        from_dict(raw)
    path = tmp_path / "hop.json"
    path.write_text(json.dumps(raw))
    assert cli.main(["train", "--config", str(path), "--out", str(tmp_path / "run"), "--dry-run"]) == 2
    assert f"env.task.{key}: " in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_the_native_engine_runs_the_same_hop_task(hop_env: HopperEnv, hop_fns) -> None:
    """One episode of a policy that drives the cables by the task's clock (so its actions depend on
    the task's observations; it hops, then falls): native MuJoCo float64 (`native.Episodes`)
    observes what MJX observes, the command and clock included, counts the same hops and is paid
    the same reward at every control step."""
    reset, step = hop_fns
    rng = np.random.default_rng(0)
    weights = np.zeros((8, hop_env.observation_size))
    weights[:4, -2:], weights[4:, -2:] = 0.4, -0.4  # bottom cables against top ones, by the clock
    weights[:, :OBS_SIZE] = 0.001 * rng.standard_normal((8, OBS_SIZE))
    state = reset(jax.random.PRNGKey(1))
    qpos, qvel = (np.asarray(x, np.float64) for x in (state.data.qpos, state.data.qvel))
    spec = native.EpisodeSpec(qpos, qvel, "agent", Conditions.nominal(0.0, 1, np).row(0))
    episode = native.Episodes(hop_env, [spec], hop_env.params.horizon_steps)
    mjx_obs, native_obs, mjx_reward, native_reward = [], [], [], []
    while not state.done:
        obs = np.asarray(state.obs, np.float64)
        state = step(state, jnp.asarray(weights @ obs, jnp.float32))
        mjx_obs.append(np.asarray(state.obs))
        mjx_reward.append(float(state.reward))
        rows = episode.deciding()
        episode.decide(rows, episode.sensed(rows) @ weights.T)
        before = episode.returns.copy()
        episode.sense(episode.advance())
        native_obs.append(episode.sensed(np.array([0]))[0])
        native_reward.append(float((episode.returns - before)[0]))
    # Both end at the same control step; the state after it is not compared: MJX simulates the rest
    # of the control step in which an episode ends, the native engine stops where it ended.
    assert not episode.alive[0] and len(mjx_obs) == episode.control >= 50
    np.testing.assert_allclose(np.array(native_obs)[:-1], np.array(mjx_obs)[:-1], atol=1e-4)
    np.testing.assert_allclose(native_reward, mjx_reward, rtol=1e-3)  # a hop's pay: float32 vs 64
    assert max(mjx_reward) > 10.0 * 2  # a paid hop (a control step's survival reward is 10)
    assert int(state.task.hops) == int(episode.task_state.hops[0]) >= 1
    assert np.abs(np.array(mjx_obs)[:, -2:]).max() > 0.01  # the clock drove the cables


def test_a_hop_run_starts_from_a_standing_policy_with_the_tasks_drive(tmp_path: Path) -> None:
    """`start_from` a standing policy (44 observations) into the hop task: W on the body is the
    file's (rescaled to the config's action scale), the clock's sine drives the bottom cables against
    the top ones by `start_drive_m` at the middle of the apex range, and the new observations are
    whitened by the task's own scale. A policy file of the hop task reads back with its 49 inputs and
    is refused where its stored task disagrees with its shapes."""
    hop = dataclasses.replace(HOP, start_drive_m=0.015)
    cfg = dataclasses.replace(
        TrainConfig(), env=EnvParams(task=hop), start_from=str(ROOT / "policies" / "robust.npz")
    )
    cfg = dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, action_scale=0.02))
    env = HopperEnv(cfg.env)
    start = read_start(cfg, env)
    robust, _ = load_policy(ROOT / "policies" / "robust.npz")
    assert start.weights.shape == (8, OBS_SIZE + 5)
    np.testing.assert_allclose(start.weights[:, :OBS_SIZE], np.asarray(robust.weights) * 0.5, rtol=1e-6)
    bottom, top = env.bottom_and_top_cables()
    drive = start.weights[:, -1] * cfg.policy.action_scale * 0.03 / hop.clock_whitening_m
    np.testing.assert_allclose(drive, 0.015 * (bottom - top))
    assert np.all(start.weights[:, OBS_SIZE:-1] == 0.0)
    np.testing.assert_allclose(start.var[OBS_SIZE:], env.task.observation_scale() ** 2)
    path = tmp_path / "hop.npz"
    policy = LinearPolicy(jnp.asarray(start.weights), jnp.asarray(start.mean), jnp.sqrt(start.var), 0.02)
    save_policy(path, policy, to_dict(cfg), {}, env.interface())
    assert load_policy(path)[0].weights.shape == (8, OBS_SIZE + 5)
    save_policy(path, policy, to_dict(TrainConfig()), {}, env.interface())
    with pytest.raises(PolicyFileError, match="do not match its task's W"):
        load_policy(path)


def test_a_held_command_is_every_command_of_its_episode_in_both_engines(hop_env: HopperEnv, hop_fns) -> None:
    """`Conditions.command` (an evaluation's cell) replaces each command the task would draw, at the
    start and at every touchdown, in MJX and in the native engine, and the policy reads it."""
    _, step = hop_fns
    held = np.array([0.02, 0.01, -0.005], np.float32)
    conditions = Conditions.nominal(0.0).replace(command=jnp.asarray(held))
    state = jax.jit(hop_env.reset)(jax.random.PRNGKey(1), conditions)
    weights = np.zeros((8, hop_env.observation_size))
    weights[:4, -2:], weights[4:, -2:] = 0.4, -0.4  # the clock drives the cables: it hops
    order = hop_env.interface()["observation"]["order"]
    command_at = [order.index(n) for n in ("command_apex_m", "command_dx_m", "command_dy_m")]
    spec = native.EpisodeSpec(
        np.asarray(state.data.qpos, np.float64),
        np.asarray(state.data.qvel, np.float64),
        "agent",
        Conditions.nominal(0.0, 1, np).replace(command=held[None]).row(0),
    )
    episode = native.Episodes(hop_env, [spec], hop_env.params.horizon_steps)
    for _ in range(60):
        state = step(state, jnp.asarray(weights @ np.asarray(state.obs), jnp.float32))
        rows = episode.deciding()
        episode.decide(rows, episode.sensed(rows) @ weights.T)
        episode.sense(episode.advance())
        np.testing.assert_array_equal(np.asarray(state.task.command), held)
        np.testing.assert_array_equal(episode.task_state.command[0], held)
    assert int(state.task.hops) >= 1 and int(episode.task_state.hops[0]) >= 1  # drawn again, twice
    np.testing.assert_array_equal(np.asarray(state.obs)[command_at], held)
