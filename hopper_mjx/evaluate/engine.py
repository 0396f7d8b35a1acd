"""The evaluation engines: every experiment's episodes as batches of (controller, condition, seed) rows.

A sweep is a grid of conditions times seeded episodes, and each controller's grid is one batch in one
jitted call (`rollout.make_row_evaluator`): the rows differ in their drop height, start-perturbation
scale and control period, all of which are per-row inputs, so one compile serves every sweep of a
size. Every condition sees the same seeds (common random numbers), so differences between conditions
are not differences between starts.

Lower control rates are emulated on the policy's own environment rather than by building one per rate:
between decisions a row's action is the one that keeps the previous target (`env.action_for_target`),
so deciding every k-th control step is the environment at 1/k of its rate (`tests/test_evaluate.py`
checks both against each other).

Both engines answer `lengths_s` and `trace`: MJX in float32, batched (`Evaluator`), or native MuJoCo C
in float64 (`hopper_mjx.native.NativeEvaluator`), from the same seeded starts.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from hopper_mjx.env import EnvParams, HopperEnv, State
from hopper_mjx.lqr import design_lqr
from hopper_mjx.native import NativeEvaluator
from hopper_mjx.policy import LinearPolicy
from hopper_mjx.rollout import device_mesh, make_row_evaluator, record

CONTROLLERS = ("policy", "lqr", "zero")


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class Controller:
    """One batch row's controller: its linear policy, or the LQR if `use_lqr`, deciding every `hold`
    control steps."""

    policy: LinearPolicy
    use_lqr: jax.Array
    hold: jax.Array


@dataclasses.dataclass(frozen=True)
class Conditions:
    """A sweep's grid, one entry per condition: drop height (m), perturbation scale, control steps per
    decision."""

    heights: np.ndarray
    scales: np.ndarray
    holds: np.ndarray

    @classmethod
    def grid(
        cls,
        n: int,
        height: float,
        heights: Sequence[float] | None = None,
        scales: Sequence[float] | None = None,
        holds: Sequence[int] | None = None,
    ) -> Conditions:
        """`n` conditions; the ones not swept take the task's drop height, scale 1 and hold 1."""

        def column(values: Sequence[float] | None, default: float, dtype: type) -> np.ndarray:
            return np.full(n, default, dtype) if values is None else np.asarray(values, dtype)

        return cls(
            column(heights, height, np.float32), column(scales, 1.0, np.float32), column(holds, 1, np.int32)
        )


class Evaluator:
    """Batched evaluation of a policy and the baselines on one environment, compiled once per batch size.

    The LQR is designed for this environment's model and closed over as constants; it acts on the full
    state, the linear policies on the observation.
    """

    def __init__(self, env: HopperEnv, mesh: Mesh, chunk: int = 100):
        self.env, self.mesh = env, mesh
        self.lqr = design_lqr(env.mj_model)
        self._lengths = make_row_evaluator(env, mesh, self.act, chunk)
        self._traces: dict[tuple[int, int], Any] = {}

    @property
    def horizon_s(self) -> float:
        return self.env.params.horizon_steps * self.env.dt

    def act(self, row: Controller, state: State) -> jax.Array:
        """The row's decision every `hold` control steps; between them the action whose target is the
        previous one, as an environment at 1 / hold of the rate would hold it."""
        period = row.hold * self.env.action_repeat  # simulation steps per decision
        linear = row.policy(state.obs)
        act = state.data.act
        lqr = self.env.action_for_target(act, self.lqr.target(state, period * self.env.dt))
        decided = jnp.where(row.use_lqr, lqr, linear)
        return jnp.where(state.steps % period == 0, decided, self.env.action_for_target(act, state.target))

    def rows(self, policy: LinearPolicy, controller: str, holds: np.ndarray) -> Controller:
        """Batch rows of `controller` (one of CONTROLLERS). Every kind carries a policy of the same
        action scale, since that is a static field: any mix of rows shares one compile."""
        if controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
        linear = policy if controller == "policy" else LinearPolicy.zero(policy.action_scale)
        n = len(holds)
        return Controller(
            policy=jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), linear),
            use_lqr=jnp.full(n, controller == "lqr"),
            hold=jnp.asarray(holds, jnp.int32),
        )

    def lengths_s(
        self, policy: LinearPolicy, controller: str, conditions: Conditions, episodes: int, seed: int
    ) -> np.ndarray:
        """Episode lengths (s), shape (conditions, episodes), all in one batch; episode e of every
        condition starts from the same seed, the e-th of `jax.random.split(PRNGKey(seed), episodes)`."""
        c = len(conditions.heights)
        rngs = jnp.tile(jax.random.split(jax.random.PRNGKey(seed), episodes), (c, 1))
        rows = self.rows(policy, controller, np.repeat(conditions.holds, episodes))
        steps = self._lengths(
            rows,
            rngs,
            jnp.asarray(np.repeat(conditions.heights, episodes)),
            jnp.asarray(np.repeat(conditions.scales, episodes)),
        )
        return np.asarray(steps).reshape(c, episodes) * self.env.dt

    def trace(
        self, policy: LinearPolicy, episodes: int, seed: int, every: int, count: int
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The policy's episodes from the task's drop height, recorded every `every` control steps:
        (lengths in s, records of leg and frame tilt (deg), observation, qpos and rest lengths, each of
        shape (episode, count + 1, ...))."""
        key = (every, count)
        if key not in self._traces:
            self._traces[key] = jax.jit(
                lambda rows, rngs, heights: record(
                    self.mesh, self.env, self.act, rows, rngs, heights, self._probe, every, count
                )
            )
        rows = self.rows(policy, "policy", np.ones(episodes, np.int32))
        heights = jnp.full(episodes, self.env.params.drop_height, jnp.float32)
        steps, records = self._traces[key](
            rows, jax.random.split(jax.random.PRNGKey(seed), episodes), heights
        )
        return np.asarray(steps) * self.env.dt, {k: np.asarray(v) for k, v in records.items()}

    def _probe(self, state: State) -> dict[str, jax.Array]:
        """What a trace keeps (as `native.probe`): tilts and yaw (deg), observation, qpos, rest lengths."""
        leg, frame, yaw = self.env.angles(state.data.qpos)
        return {
            "leg_tilt_deg": jnp.degrees(leg),
            "frame_tilt_deg": jnp.degrees(frame),
            "yaw_deg": jnp.degrees(yaw),
            "obs": state.obs,
            "qpos": state.data.qpos,
            "act": state.data.act,
        }


ENGINES = ("mjx", "native")
AnyEvaluator = Evaluator | NativeEvaluator


@functools.cache
def build_evaluator(params: EnvParams, engine: str = "mjx") -> AnyEvaluator:
    """The evaluator of a task, built once per process: evaluations of the same task (the experiments
    of one command, a test and the command it runs) share its compiled functions. "mjx" runs on all
    JAX devices, "native" on native MuJoCo in float64 over this process's cores (`hopper_mjx.native`)."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    env = HopperEnv(params)
    return Evaluator(env, device_mesh()) if engine == "mjx" else NativeEvaluator(env)
