"""The standing task as a Gymnasium environment, on native MuJoCo C in float64.

    import gymnasium, hopper_mjx.gym
    env = gymnasium.make("hopper_mjx/TensegrityHopper-v0", config="experiments/configs/robust.json")

(or `gymnasium.make("hopper_mjx.gym:hopper_mjx/TensegrityHopper-v0")`, which imports this module itself).
It is the evaluator's own native engine (`hopper_mjx.native.Episodes`) driven by the agent's actions, so
an episode here is, step for step, the episode `hopper-mjx evaluate --engine native` runs: the same start
(`HopperPhysics.start`), the same observation, action meaning, termination and per-episode conditions.

- `config`: a training config (path, dict or `TrainConfig`); its `env` and `conditions` sections are
  the task (default: the paper's task). Each episode's conditions are drawn from `conditions`.
- One `step` is one decision: the action sets the cables' targets, held for the episode's `hold`
  control steps. The observation is what the controller reads at that decision (44 numbers, latency
  and sensor noise included; `HopperPhysics.interface`, stored in every policy file, gives the order,
  units and axes); the action is the task's (metres, `env.action_meaning`).
- The reward is the task's, as in the MJX environment (`hopper_mjx.tasks`): for standing, the number
  of simulation steps the hopper stayed upright during the step, so an episode's return is its length
  in steps. `terminated`: it fell or the
  simulation diverged; `truncated`: it reached the horizon or its conditions' end.
- `reset(seed=s)` starts the episode of key `jax.random.PRNGKey(s)` with sensor-noise seed `s`; later
  resets without a seed take the next episodes of that seed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

try:
    import gymnasium
    from gymnasium import spaces
    from gymnasium.vector import AutoresetMode
    from gymnasium.vector.utils import batch_space
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError("hopper_mjx.gym needs Gymnasium: pip install -e '.[gym]' (or '.[playground]')") from err
import jax
import mujoco
import numpy as np

from hopper_mjx import config as config_lib
from hopper_mjx.conditions import Conditions
from hopper_mjx.env import HopperPhysics
from hopper_mjx.native import Episodes, EpisodeSpec

ENV_ID = "hopper_mjx/TensegrityHopper-v0"
NOISE_SEED_STRIDE = 1_000_003


class EpisodeSource:
    """The seeded episodes of a config, as both environments start them: episode e of seed s starts
    from key `PRNGKey(s)` (folded with e after the first), under conditions drawn from the config's
    ranges as training draws them, with sensor-noise seed s * NOISE_SEED_STRIDE + e."""

    def __init__(self, config: str | Path | dict[str, Any] | config_lib.TrainConfig | None):
        self.config = config_lib.given(config)
        self.task = HopperPhysics(self.config.env)
        self._draw = jax.jit(self.draw)
        self._seed: int | None = None
        self._episode = 0

    def draw(self, key: jax.Array) -> tuple[jax.Array, jax.Array, Conditions]:
        """(qpos, qvel, conditions) of the episode of `key`."""
        ranges, p = self.config.conditions, self.config.env
        drawn = ranges.sample(jax.random.fold_in(key, 1), 1, p.drop_height, self.task.dt)
        drawn = jax.tree_util.tree_map(lambda x: x[0], ranges.ended_after_push(drawn, self.task.dt))
        qpos, qvel = self.task.start(key, drawn)
        return qpos, qvel, drawn

    def next_episode(self, seed: int | None, np_random: np.random.Generator) -> tuple[int, int]:
        """(seed, episode) a reset starts: episode 0 of a given seed, else the next episode of the
        last seed (the first drawn from the environment's `np_random`)."""
        if seed is not None or self._seed is None:
            self._seed = int(seed) if seed is not None else int(np_random.integers(2**31))
            self._episode = 0
        else:
            self._episode += 1
        return self._seed, self._episode

    def spec(self, seed: int, episode: int, conditions: Conditions | None = None) -> EpisodeSpec:
        key = jax.random.PRNGKey(seed)
        if episode:
            key = jax.random.fold_in(key, episode)
        qpos, qvel, drawn = self._draw(key)
        chosen = jax.tree_util.tree_map(np.asarray, drawn if conditions is None else conditions)
        return EpisodeSpec(
            np.asarray(qpos, np.float64),
            np.asarray(qvel, np.float64),
            "agent",
            chosen,
            noise_seed=seed * NOISE_SEED_STRIDE + episode,
        )

    def spaces(self) -> tuple[spaces.Box, spaces.Box]:
        """(observation space, action space) of one episode."""
        task = self.task
        observation = spaces.Box(-np.inf, np.inf, (task.observation_size,), np.float64)
        if self.config.env.action_meaning == "target":
            low, high = task.rest_range[:, 0] - task.act0, task.rest_range[:, 1] - task.act0
        else:
            limit = np.full(task.action_size, self.config.env.action_limit)
            low, high = -limit, limit
        return observation, spaces.Box(low, high, dtype=np.float64)

    def start(self, specs: list[EpisodeSpec]) -> Episodes:
        return Episodes(self.task, specs, self.config.env.horizon_steps)


def decide_and_hold(run: Episodes, rows: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """One decision of `rows`: their targets from `actions`, then control steps until each episode
    still alive is at its next decision; returns each episode's reward meanwhile (the task's: for
    standing, the simulation steps it stood)."""
    before = run.returns.copy()
    run.decide(rows, actions)
    while run.alive.any():
        run.sense(run.advance())
        if np.array_equal(run.deciding(), np.flatnonzero(run.alive)):
            break
    return run.returns - before


def observations(run: Episodes) -> np.ndarray:
    """What each controller reads at its next decision (drawing its noise, as the evaluator does when
    it decides); for an ended episode, its plain latest observation."""
    obs = run.history[:, 0].copy()
    if run.physics.task.observation_size:
        obs = np.concatenate([obs, run.task_observation(np.arange(run.n))], axis=1)
    alive = np.flatnonzero(run.alive)
    if alive.size:
        obs[alive] = run.sensed(alive)
    return obs


class TensegrityHopperEnv(gymnasium.Env):
    """The hopper's standing task (module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        config: str | Path | dict[str, Any] | config_lib.TrainConfig | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: {render_mode!r} is not one of None, 'rgb_array'")
        self.source = EpisodeSource(config)
        self.config, self.task = self.source.config, self.source.task
        self.render_mode, self.width, self.height = render_mode, width, height
        self.metadata = {**self.metadata, "render_fps": self.config.env.control_frequency_hz}
        self.observation_space, self.action_space = self.source.spaces()
        self._run: Episodes | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """The next episode; `options={"conditions": Conditions}` (one row) replaces the drawn ones."""
        super().reset(seed=seed)
        first, episode = self.source.next_episode(seed, self.np_random)
        spec = self.source.spec(first, episode, (options or {}).get("conditions"))
        self._run = self.source.start([spec])
        return observations(self._run)[0], self._info()

    def step(self, action):
        run = self._run
        if run is None or not run.alive[0]:
            raise RuntimeError("step() called on an ended episode: call reset() first")
        action = np.asarray(action, np.float64).reshape(1, self.task.action_size)
        (reward,) = decide_and_hold(run, np.array([0]), action)
        ended = not run.alive[0]
        fell = ended and run.steps[0] < run.horizon[0]
        return observations(run)[0], float(reward), fell, ended and not fell, self._info()

    def _info(self) -> dict[str, Any]:
        run = self._run
        return {"upright_s": float(run.steps[0]) * self.task.dt, "hold": int(run.hold[0])}

    @property
    def model(self) -> mujoco.MjModel:
        """The episode's MuJoCo model (its parameter scales applied), as Gymnasium's MuJoCo envs have."""
        return self._run.batch.models[0]

    @property
    def data(self) -> mujoco.MjData:
        """The episode's MuJoCo data: the state after the last step."""
        return self._run.batch.datas[0]

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self._run is None:
            return None
        from hopper_mjx.render import render_frames

        batch = self._run.batch
        (frame,) = render_frames(
            self.task.mj_model, [batch.qpos[0]], [batch.act[0]], width=self.width, height=self.height
        )
        return frame


class TensegrityHopperVectorEnv(gymnasium.vector.VectorEnv):
    """`num_envs` episodes of the task stepped together, as the native evaluator batches them: far
    faster per episode than one environment each. Env i of `reset(seed=s)` is the episode
    `TensegrityHopperEnv.reset(seed=s + i)` starts, and its steps are that environment's.

    The episodes run in lockstep, so the config's conditions must give one hold (`conditions.hold`
    [k, k]). Autoreset is off (`AutoresetMode.DISABLED`): an ended episode stays ended, with zero
    reward and no flags after the step that ended it, until `reset()` restarts all of them (a
    partial `reset_mask` is refused)."""

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.DISABLED}

    def __init__(
        self, num_envs: int, config: str | Path | dict[str, Any] | config_lib.TrainConfig | None = None
    ):
        self.source = EpisodeSource(config)
        self.config, self.task = self.source.config, self.source.task
        hold = self.config.conditions.hold
        if hold[0] != hold[1]:
            raise ValueError(
                f"conditions.hold: {list(hold)} draws several holds; the vector environment steps its "
                "episodes in lockstep and needs one (e.g. [5, 5])"
            )
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = self.source.spaces()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._run: Episodes | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        mask = (options or {}).get("reset_mask")
        if mask is not None and not np.all(mask):
            raise NotImplementedError("the episodes run in lockstep: reset all of them (no reset_mask)")
        super().reset(seed=seed)
        first, episode = self.source.next_episode(seed, self.np_random)
        specs = [self.source.spec(first + i, episode) for i in range(self.num_envs)]
        self._run = self.source.start(specs)
        return observations(self._run), {}

    def step(self, actions):
        run = self._run
        if run is None:
            raise RuntimeError("step() called before reset()")
        alive = run.alive.copy()
        actions = np.asarray(actions, np.float64).reshape(self.num_envs, self.task.action_size)
        rewards = decide_and_hold(run, np.flatnonzero(alive), actions[alive])
        ended = alive & ~run.alive
        fell = ended & (run.steps < run.horizon)
        info = {"upright_s": run.steps * self.task.dt}
        return observations(run), rewards.astype(np.float64), fell, ended & ~fell, info


gymnasium.register(
    ENV_ID,
    entry_point=TensegrityHopperEnv,
    vector_entry_point=TensegrityHopperVectorEnv,
    disable_env_checker=False,
)
