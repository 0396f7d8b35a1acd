"""The standing task as a Gymnasium environment, on native MuJoCo C in float64.

    import gymnasium, hopper_mjx.gym
    env = gymnasium.make("hopper_mjx/TensegrityHopper-v0", config="experiments/configs/robust.json")

(or `gymnasium.make("hopper_mjx.gym:hopper_mjx/TensegrityHopper-v0")`, which imports this module itself).
It is the evaluator's own native engine (`hopper_mjx.native.Episodes`) driven by the agent's actions, so
an episode here is, step for step, the episode `hopper-mjx evaluate --engine native` runs: the same start
(`HopperTask.start`), the same observation, action meaning, termination and per-episode conditions.

- `config`: a training config (path, dict or `TrainConfig`); its `env` and `conditions` sections are
  the task (default: the paper's task). Each episode's conditions are drawn from `conditions`.
- One `step` is one decision: the action sets the cables' targets, held for the episode's `hold`
  control steps. The observation is what the controller reads at that decision (44 numbers, latency
  and sensor noise included; `HopperTask.interface`, stored in every policy file, gives the order,
  units and axes); the action is the task's (metres, `env.action_meaning`).
- The reward is the number of simulation steps the hopper stayed upright during the step, as in the
  MJX environment, so an episode's return is its length in steps. `terminated`: it fell or the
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
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError("hopper_mjx.gym needs Gymnasium: pip install -e '.[gym]' (or '.[playground]')") from err
import jax
import mujoco
import numpy as np

from hopper_mjx import config as config_lib
from hopper_mjx.conditions import Conditions
from hopper_mjx.env import HopperTask
from hopper_mjx.native import Episodes, EpisodeSpec

ENV_ID = "hopper_mjx/TensegrityHopper-v0"
NOISE_SEED_STRIDE = 1_000_003


def task_config(
    config: str | Path | dict[str, Any] | config_lib.TrainConfig | None,
) -> config_lib.TrainConfig:
    """A config from a path, a JSON object or itself; None is the default (paper) task."""
    if config is None:
        return config_lib.TrainConfig()
    if isinstance(config, config_lib.TrainConfig):
        return config
    if isinstance(config, dict):
        return config_lib.from_dict(config)
    return config_lib.load(config)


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
        self.config = task_config(config)
        self.task = HopperTask(self.config.env)
        self.render_mode, self.width, self.height = render_mode, width, height
        self.metadata = {**self.metadata, "render_fps": self.config.env.control_frequency_hz}
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.task.observation_size,), np.float64)
        if self.config.env.action_meaning == "target":
            low, high = (
                self.task.rest_range[:, 0] - self.task.act0,
                self.task.rest_range[:, 1] - self.task.act0,
            )
        else:
            limit = np.full(self.task.action_size, self.config.env.action_limit)
            low, high = -limit, limit
        self.action_space = spaces.Box(low, high, dtype=np.float64)
        self._draw = jax.jit(self._draw_episode)
        self._seed: int | None = None
        self._episode = 0
        self._run: Episodes | None = None

    def _draw_episode(self, key: jax.Array) -> tuple[jax.Array, jax.Array, Conditions]:
        """The episode of `key`: its conditions (from the config's ranges, as training draws them) and
        its seeded start."""
        ranges, p = self.config.conditions, self.config.env
        drawn = ranges.sample(jax.random.fold_in(key, 1), 1, p.drop_height, self.task.dt)
        drawn = jax.tree_util.tree_map(lambda x: x[0], ranges.ended_after_push(drawn, self.task.dt))
        qpos, qvel = self.task.start(key, drawn)
        return qpos, qvel, drawn

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """The next episode; `options={"conditions": Conditions}` (one row) replaces the drawn ones."""
        super().reset(seed=seed)
        if seed is not None:
            self._seed, self._episode = int(seed), 0
        elif self._seed is None:
            self._seed, self._episode = int(self.np_random.integers(2**31)), 0
        key = jax.random.PRNGKey(self._seed)
        if self._episode:
            key = jax.random.fold_in(key, self._episode)
        qpos, qvel, drawn = self._draw(key)
        conditions = (options or {}).get("conditions", drawn)
        conditions = jax.tree_util.tree_map(np.asarray, conditions)
        spec = EpisodeSpec(
            np.asarray(qpos, np.float64),
            np.asarray(qvel, np.float64),
            "agent",
            conditions,
            noise_seed=self._seed * NOISE_SEED_STRIDE + self._episode,
        )
        self._episode += 1
        self._run = Episodes(self.task, [spec], self.config.env.horizon_steps)
        return self._observation(), self._info()

    def step(self, action):
        run = self._run
        if run is None or not run.alive[0]:
            raise RuntimeError("step() called on an ended episode: call reset() first")
        action = np.asarray(action, np.float64).reshape(1, self.task.action_size)
        before = int(run.steps[0])
        run.decide(np.array([0]), action)
        while run.alive[0]:
            run.sense(run.advance())
            if run.deciding().size:
                break
        ended = not run.alive[0]
        fell = ended and run.steps[0] < run.horizon[0]
        return self._observation(), float(run.steps[0] - before), fell, ended and not fell, self._info()

    def _observation(self) -> np.ndarray:
        """What the controller reads at its next decision (drawing its noise, as the evaluator does
        when it decides); the plain latest observation once the episode has ended."""
        run = self._run
        if run.alive[0]:
            return run.sensed(np.array([0]))[0]
        return run.history[0, 0].copy()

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


gymnasium.register(ENV_ID, entry_point=TensegrityHopperEnv, disable_env_checker=False)
