"""The standing task as a MuJoCo Playground environment (`mujoco_playground.MjxEnv`).

    from hopper_mjx.playground import TensegrityHopperStand, default_config
    env = TensegrityHopperStand(config_overrides={"task": "experiments/configs/robust.json"})

It is a thin face over this project's MJX environment (`hopper_mjx.env.HopperEnv`), not a copy: the
physics, the seeded start, the per-episode conditions (drawn from the task config's `conditions`, as
ARS draws them), the observation and the termination are `HopperEnv`'s. What Playground's trainers
expect is added here:

- the action is in [-1, 1] per cable (Brax PPO's tanh-squashed actions): the task's action (a target
  rest-length offset, m, with `env.action_meaning` "target") is `action_scale_m` times it;
- `State.done` is a float, `State.metrics["upright_steps"]` the reward (simulation steps upright during
  the step: an episode's return is its length in steps, as in ARS), and the rest of `HopperEnv`'s
  state (held target, step count, latency history, conditions, noise stream) lives in `State.info`;
- when an episode ends, `step` resets that info for the next one, because Playground's auto-reset
  wrapper restores only `data` and `obs` (the first episode's start of each row, unless
  `full_reset`): the next episode then starts as `reset` started this one.

`ctrl_dt` and `sim_dt` follow from the task (its control frequency and the MJCF's timestep); a config
whose values disagree is refused, naming the key.
"""

from __future__ import annotations

import json
from typing import Any

try:
    from ml_collections import config_dict
    from mujoco_playground import MjxEnv, State
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError("hopper_mjx.playground needs the extra: pip install -e '.[playground]'") from err
import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from hopper_mjx import config as config_lib
from hopper_mjx.env import ACTION_SIZE, MODEL_PATH, HopperEnv, HopperPhysics
from hopper_mjx.env import State as HopperState

ACTION_SCALE_M = 0.04
"""m of target offset per unit of action: the distance from the starting rest length to the upper end
of the rest-length range (`assets/hopper.xml`), so that +-1 spans at least the shorter side."""

CORE_FIELDS = ("target", "steps", "diverged", "conditions", "history", "rng", "task")


def default_config(task: str | dict[str, Any] | None = None) -> config_dict.ConfigDict:
    """Playground's config: the task (a training config's path or object, of which the `env` and
    `conditions` sections are used; default the paper's task), the action scale, and the control and
    simulation periods that follow from the task."""
    cfg = config_lib.given(task)
    env = HopperPhysics(cfg.env)
    return config_dict.ConfigDict(
        {
            "task": json.loads(config_lib.to_json(cfg)),
            "action_scale_m": ACTION_SCALE_M,
            "ctrl_dt": env.action_repeat * env.dt,
            "sim_dt": env.dt,
        }
    )


class TensegrityHopperStand(MjxEnv):
    """The hopper's standing task for Playground and Brax (module docstring)."""

    def __init__(
        self,
        config: config_dict.ConfigDict | None = None,
        config_overrides: dict[str, Any] | None = None,
    ):
        config = default_config() if config is None else config
        if config_overrides and "task" in config_overrides:
            task = config_overrides["task"]
            rest = {k: v for k, v in config_overrides.items() if k != "task"}
            config = default_config(task)
            config_overrides = rest
        super().__init__(config, config_overrides)
        task = self._config.task
        self.task_config = config_lib.given(task.to_dict())
        conditions = self.task_config.conditions
        self.core = HopperEnv(self.task_config.env, vary_parameters=conditions.varies_parameters)
        expected = {"ctrl_dt": self.core.action_repeat * self.core.dt, "sim_dt": self.core.dt}
        for key, value in expected.items():
            if abs(float(self._config[key]) - value) > 1e-12:
                raise ValueError(
                    f"{key}: {self._config[key]} disagrees with the task ({value} s from "
                    "env.control_frequency_hz and the MJCF's timestep); leave it to the task"
                )
        if not float(self._config.action_scale_m) > 0.0:
            raise ValueError(f"action_scale_m: {self._config.action_scale_m} must be positive")
        self.action_scale_m = float(self._config.action_scale_m)

    @property
    def xml_path(self) -> str:
        return str(MODEL_PATH)

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self.core.mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        return self.core.model

    def task_action(self, action: jax.Array) -> jax.Array:
        """The task's action (m) of an action in [-1, 1]."""
        return self.action_scale_m * jnp.clip(action, -1.0, 1.0)

    def reset(self, rng: jax.Array) -> State:
        """An episode under conditions drawn from the task's ranges, from `HopperEnv.reset`."""
        ranges, p = self.task_config.conditions, self.core.params
        k_conditions, k_start = jax.random.split(rng)
        drawn = ranges.sample(k_conditions, 1, p.drop_height, self.core.dt)
        conditions = jax.tree_util.tree_map(lambda x: x[0], ranges.ended_after_push(drawn, self.core.dt))
        core = self.core.reset(k_start, conditions)
        info = {name: getattr(core, name) for name in CORE_FIELDS}
        info["start_history"], info["start_task"] = core.history, core.task
        zero = jnp.zeros((), jnp.float32)
        return State(core.data, core.obs, zero, zero, {"upright_steps": zero}, info)

    def step(self, state: State, action: jax.Array) -> State:
        info = state.info
        core = HopperState(
            data=state.data,
            obs=state.obs,
            reward=state.reward,
            done=state.done > 0.5,
            **{name: info[name] for name in CORE_FIELDS},
        )
        new = self.core.step(core, self.task_action(action))
        fresh = {
            "target": self.core.act0.astype(jnp.float32),
            "steps": jnp.zeros_like(new.steps),
            "diverged": jnp.zeros_like(new.diverged),
            "conditions": new.conditions,
            "history": info["start_history"],
            "rng": new.rng,
            "task": info["start_task"],
        }
        kept = {name: getattr(new, name) for name in CORE_FIELDS}
        next_info = dict(info)
        next_info.update(jax.tree_util.tree_map(lambda f, k: jnp.where(new.done, f, k), fresh, kept))
        done = new.done.astype(jnp.float32)
        return state.replace(
            data=new.data,
            obs=new.obs,
            reward=new.reward,
            done=done,
            metrics={"upright_steps": new.reward},
            info=next_info,
        )
