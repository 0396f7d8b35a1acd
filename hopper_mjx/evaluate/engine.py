"""The evaluation engines: every experiment's episodes as batches of (controller, condition, seed) rows.

A sweep is a grid of conditions times seeded episodes, and each controller's grid is one batch in one
jitted call (`rollout.make_row_evaluator`): the rows differ in their `Conditions` (drop height,
start-perturbation scale, control hold, push, parameter scales, sensor noise and latency), all of
which are per-row inputs, so one compile serves every sweep of a size. Every condition sees the same
seeds (common random numbers), so differences between conditions are not differences between starts.

Lower control rates are run on the policy's own environment rather than by building one per rate:
the environment holds a row's target between its decisions (`Conditions.hold`), so deciding every
k-th control step is the environment at 1/k of its rate (`tests/test_evaluate.py` checks both
against each other).

Both engines answer `lengths_s` and `trace`: MJX in float32, batched (`Evaluator`), or native MuJoCo C
in float64 (`hopper_mjx.native.NativeEvaluator`), from the same seeded starts.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from hopper_mjx import programs
from hopper_mjx.conditions import Conditions
from hopper_mjx.env import EnvParams, HopperEnv, State
from hopper_mjx.lqr import design_lqr
from hopper_mjx.native import NativeEvaluator
from hopper_mjx.policy import LinearPolicy
from hopper_mjx.rollout import device_mesh, final, make_row_evaluator, record

CONTROLLERS = ("policy", "lqr", "zero")


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class Controller:
    """One batch row's controller: its linear policy, or the LQR if `use_lqr`."""

    policy: LinearPolicy
    use_lqr: jax.Array


class Evaluator:
    """Batched evaluation of a policy and the baselines on one environment, compiled once per batch size.

    The LQR is designed for this environment's (nominal) model and closed over as constants; it acts
    on the full, true state, the linear policies on the observation as sensed (noise and latency).
    Conditions that scale a model parameter run on a second compiled program, of an environment that
    reads the model per row (`HopperEnv.vary_parameters`), built on first use.
    """

    engine = "mjx"

    def __init__(self, env: HopperEnv, mesh: Mesh, chunk: int = 100):
        self.env, self.mesh, self.chunk = env, mesh, chunk
        self.lqr = design_lqr(env.mj_model)
        self._lengths = make_row_evaluator(env, mesh, self.act, chunk)
        self._traces: dict[tuple[int, int], Any] = {}
        self._final_tasks = jax.jit(
            lambda rows, rngs, conditions: final(
                self.mesh, self.env, self.act, rows, rngs, conditions, lambda s: s.task, self.chunk
            )
        )
        self.episodes_done = 0  # read by a command's progress lines, from another thread

    @functools.cached_property
    def _lengths_varying_parameters(self) -> Any:
        return make_row_evaluator(
            HopperEnv(self.env.params, vary_parameters=True), self.mesh, self.act, self.chunk
        )

    @property
    def horizon_s(self) -> float:
        return self.env.params.horizon_steps * self.env.dt

    def act(self, row: Controller, state: State) -> jax.Array:
        """The row's decision (the environment holds it between decisions, `Conditions.hold`)."""
        period = state.conditions.hold * self.env.action_repeat  # simulation steps per decision
        lqr = self.env.action_for_target(state.data.act, self.lqr.target(state, period * self.env.dt))
        return jnp.where(row.use_lqr, lqr, row.policy(state.obs))

    def rows(self, policy: LinearPolicy, controller: str, n: int) -> Controller:
        """n batch rows of `controller` (one of CONTROLLERS). Every kind carries a policy of the same
        action scale, since that is a static field: any mix of rows shares one compile."""
        if controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
        linear = (
            policy
            if controller == "policy"
            else LinearPolicy.zero(policy.action_scale, policy.weights.shape[1])
        )
        return Controller(
            policy=jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), linear),
            use_lqr=jnp.full(n, controller == "lqr"),
        )

    def lengths_s(
        self, policy: LinearPolicy, controller: str, conditions: Conditions, episodes: int, seed: int
    ) -> np.ndarray:
        """Episode lengths (s), shape (conditions, episodes), all in one batch; episode e of every
        condition starts from the same seed, the e-th of `jax.random.split(PRNGKey(seed), episodes)`.
        `conditions` has one row per condition, or (condition, episode) rows (`Conditions.per_episode`)."""
        c, rngs, rows = self._grid(conditions, episodes, seed)
        vary = rows.scales_parameters()
        args = (self.rows(policy, controller, c * episodes), rngs, rows)
        lengths = self._lengths_varying_parameters if vary else self._lengths
        steps = np.asarray(self._stored("lengths", lengths, (vary,), *args)(*args)[0])
        self.episodes_done += c * episodes
        return steps.reshape(c, episodes) * self.env.dt

    def trace(
        self,
        policy: LinearPolicy,
        episodes: int,
        seed: int,
        every: int,
        count: int,
        conditions: Conditions | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The policy's episodes under `conditions` (one row each; default the task's), recorded every
        `every` control steps: (lengths in s, records of leg and frame tilt (deg), observation, qpos
        and rest lengths, each of shape (episode, count + 1, ...))."""
        key = (every, count)
        if key not in self._traces:
            self._traces[key] = jax.jit(
                lambda rows, rngs, conditions: record(
                    self.mesh, self.env, self.act, rows, rngs, conditions, self._probe, every, count
                )
            )
        if conditions is None:
            conditions = Conditions.nominal(self.env.params.drop_height, episodes, np)
        rngs = jax.random.split(jax.random.PRNGKey(seed), episodes)
        args = (self.rows(policy, "policy", episodes), rngs, conditions)
        steps, records = self._stored("trace", self._traces[key], key, *args)(*args)
        records = {k: np.asarray(v) for k, v in records.items()}
        self.episodes_done += episodes
        return np.asarray(steps) * self.env.dt, records

    def final_task(
        self, policy: LinearPolicy, conditions: Conditions, episodes: int, seed: int
    ) -> tuple[np.ndarray, Any]:
        """As `lengths_s` for the policy, with the task's state at each episode's end (its leaves of
        shape (condition, episode, ...)): what a task accumulates, the hop task's log of hops."""
        c, rngs, rows = self._grid(conditions, episodes, seed)
        args = (self.rows(policy, "policy", c * episodes), rngs, rows)
        steps, task = self._stored("final_task", self._final_tasks, (), *args)(*args)
        task = jax.tree_util.tree_map(lambda x: np.asarray(x).reshape(c, episodes, *x.shape[1:]), task)
        self.episodes_done += c * episodes  # after the results are here: the call returns before
        return np.asarray(steps).reshape(c, episodes) * self.env.dt, task

    @staticmethod
    def _grid(conditions: Conditions, episodes: int, seed: int) -> tuple[int, jax.Array, Conditions]:
        """(conditions, keys, flat rows) of `lengths_s`' grid: episode e of every condition starts
        from the e-th key of `jax.random.split(PRNGKey(seed), episodes)`."""
        c = len(conditions.hold)
        rngs = jnp.tile(jax.random.split(jax.random.PRNGKey(seed), episodes), (c, 1))
        return c, rngs, conditions.per_episode(episodes)

    def _stored(self, name: str, function: Any, variant: tuple[Any, ...], *args: Any) -> Any:
        """`function` (one of this evaluator's jitted programs, `variant` saying which) for `args`'
        shapes from the program store (`hopper_mjx.programs`, which reads each entry once per
        process)."""
        description = repr((self.env.params, self.chunk, variant))
        store = programs.folder()
        return programs.stored(function, name, *args, description=description, mesh=self.mesh, store=store)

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
