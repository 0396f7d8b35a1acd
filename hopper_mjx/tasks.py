"""What the hopper is asked to do, on top of its physics (`hopper_mjx.env.HopperPhysics`).

The physics (the model, the seeded start, the body's 44 observations, the action's meaning and the
tilt limits) is shared; a task adds what differs between jobs, as MuJoCo Playground has one
environment class per task over a shared base:
- observations of its own after the body's 44 (the command, and features the command drives),
- the reward of each control step, whose sum over an episode is the return ARS maximises,
- what it remembers between control steps (`TaskState`: the command, the hop in progress),
- how an evaluation scores a policy (`score`, logged and stored in the best policy's file as
  `score_key`).
Both tasks end an episode the same way (past a tilt limit, on the floor or in flight; diverged; at
the horizon), so a hop task's episode is the standing task's episode with more asked of it.

`StandTask` is the paper's: +1 per upright simulation step, no extra observations, no state, so its
episodes, returns and compiled programs are those of the code before tasks existed.

`HopTask` asks for hops: each command is an apex (the foot's clearance above the floor at the top of
the hop, m) and a landing displacement (m, in the heading axes of the frame when it was given), both
drawn within `TaskParams`' ranges, at the start and again at every touchdown. Nothing is asked before
the drop has landed and `settle_s` has passed (the command reads zero meanwhile, and a bounce off the
landing is no hop). A hop is a flight of the foot above
`flight_clearance_m`; at its touchdown, the task pays `hop_reward` times its accuracy,
exp(-(apex error / (apex_tolerance x commanded apex))^2 - (landing error / distance_tolerance_m)^2),
besides the survival reward. A zero apex command asks the robot to stand: a flight under it pays
nothing, and costs `still_cost` x `hop_reward` x its apex over the smallest commanded apex (at most
1), so that a policy is taught to stand still, not just not to fall, when told to. The extra
observations are the command (apex, then the displacement) and, with `phase_hz`, the commanded apex
times the cosine and sine of a clock started at the command: a static linear policy has no rhythm
of its own, and the hop found by the limit study (`experiments/hop_limit.py`) is pumped.

The functions are written once for jax.numpy (one episode, under `vmap`) and numpy (a batch of rows,
leading axes), so the native engine (`hopper_mjx.native`) runs the same definitions in float64.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

TASK_NAMES = ("stand", "hop")

LOGGED_HOPS = 10
"""How many of an episode's commanded hops `TaskState.log` keeps: the evaluation's 10-hop sequences
(`hopper_mjx.evaluate.hopping`) are measured from it, in both engines."""


@dataclasses.dataclass(frozen=True)
class TaskParams:
    """The task's config section (`env.task`): which task, and the hop task's commands and reward
    (ignored by "stand"). Ranges are [low, high]; `stand_share` of the commands are zero."""

    name: str = "stand"
    apex_m: tuple[float, float] = (0.01, 0.04)
    distance_m: tuple[float, float] = (0.0, 0.0)
    stand_share: float = 0.0
    hop_reward: float = 1000.0
    apex_tolerance: float = 0.1
    distance_tolerance_m: float = 0.02
    flight_clearance_m: float = 0.002
    phase_hz: float = 0.0
    settle_s: float = 1.0
    clock_whitening_m: float = 0.002
    start_drive_m: float = 0.0
    still_cost: float = 0.0

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        if self.name not in TASK_NAMES:
            raise ValueError(f"name: {self.name!r} is not one of {', '.join(TASK_NAMES)}")
        for name in ("apex_m", "distance_m"):
            low, high = getattr(self, name)
            if not (0.0 <= low <= high < 1.0):
                raise ValueError(f"{name}: {[low, high]!r} is not a range [low, high] within [0, 1) m")
        checks = {
            "stand_share": 0.0 <= self.stand_share <= 1.0,
            "hop_reward": self.hop_reward >= 0.0,
            "apex_tolerance": self.apex_tolerance > 0.0,
            "distance_tolerance_m": self.distance_tolerance_m > 0.0,
            "flight_clearance_m": 0.0 < self.flight_clearance_m < 0.1,
            "phase_hz": 0.0 <= self.phase_hz <= 100.0,
            "settle_s": 0.0 <= self.settle_s <= 60.0,
            "clock_whitening_m": 0.0 < self.clock_whitening_m < 1.0,
            "start_drive_m": 0.0 <= self.start_drive_m < 0.1,
            "still_cost": 0.0 <= self.still_cost <= 10.0,
        }
        for name, ok in checks.items():
            if not (ok and math.isfinite(getattr(self, name))):
                raise ValueError(f"{name}: value {getattr(self, name)!r} is out of range")
        if self.name == "hop" and self.apex_m[1] <= 0.0 and self.stand_share < 1.0:
            raise ValueError("apex_m: a hop task needs a positive apex to command")


def observation_count(name: str, phase_hz: float) -> int:
    """How many observations task `name` adds after the body's 44 (a policy file's shapes)."""
    return 0 if name == "stand" else 3 + (2 if phase_hz > 0.0 else 0)


class StandTask:
    """The paper's task: stand for the horizon. +1 per upright simulation step; nothing else."""

    name = "stand"
    score_key = "eval/mean_length_s"
    observation_size = 0
    draws = 0
    vector_observations: tuple[int, ...] = ()

    def __init__(self, params: TaskParams, control_dt: float):
        self.params = params

    def init(self, physics: Any, qpos: Any, u: Any, commanded: Any, xp: Any = jnp) -> tuple[()]:
        return ()

    def observation(self, state: tuple[()], xp: Any = jnp) -> Any:
        return xp.zeros(0, xp.float32)

    def step(
        self,
        physics: Any,
        state: tuple[()],
        qpos: Any,
        upright_steps: Any,
        standing: Any,
        u: Any,
        commanded: Any,
        xp: Any = jnp,
    ) -> tuple[tuple[()], Any]:
        return state, upright_steps.astype(xp.float32)

    def observation_scale(self) -> np.ndarray:
        return np.zeros(0)

    def starting_weights(self, physics: Any, action_scale: float) -> np.ndarray:
        return np.zeros((len(physics.act0), 0))

    def unexercised(self) -> tuple[int, ...]:
        return ()

    def score(self, lengths: np.ndarray, returns: np.ndarray, dt: float) -> float:
        """What training keeps its best policy by, from an evaluation's episode lengths (simulation
        steps of `dt` s) and returns: the mean episode length (s)."""
        return float(lengths.mean() * dt)

    def interface(self) -> dict[str, Any]:
        return {"name": self.name, "reward": "+1 per upright simulation step", "observation": []}


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class TaskState:
    """The hop task's memory of one episode: the command in force (apex m, displacement x y m in the
    heading axes at `heading`), control steps since it was given (negative while the landed drop
    settles), the foot's xy then (`origin`), whether the foot is in flight and its highest clearance
    so far, the hops landed (-1 until the drop has landed: that flight was not asked for), control
    steps since the episode began, and the first LOGGED_HOPS commanded hops: (apex m, landing
    displacement x y m in the command's axes, the control step of the touchdown), zero until landed."""

    command: Any
    since: Any
    origin: Any
    heading: Any
    airborne: Any
    apex: Any
    hops: Any
    control: Any
    log: Any


class HopTask:
    """Hops on command (module docstring)."""

    name = "hop"
    score_key = "eval/mean_return"
    draws = 4
    vector_observations: tuple[int, ...] = (1,)  # the displacement command (x, y) turns with the robot

    def __init__(self, params: TaskParams, control_dt: float):
        self.params, self.control_dt = params, control_dt
        self.observation_size = observation_count(params.name, params.phase_hz)
        self.settle_steps = round(params.settle_s / control_dt)

    def draw(self, u: Any, commanded: Any, xp: Any = jnp) -> Any:
        """A command (apex, dx, dy) from `draws` uniforms in [0, 1): whether to stand, the apex, the
        distance and the direction. JAX or numpy draws the uniforms; this maps them the same way.
        Each entry `commanded` holds (`Conditions.command`, not NaN) replaces the drawn one."""
        p = self.params
        apex = p.apex_m[0] + u[..., 1] * (p.apex_m[1] - p.apex_m[0])
        distance = p.distance_m[0] + u[..., 2] * (p.distance_m[1] - p.distance_m[0])
        angle = 2.0 * math.pi * u[..., 3]
        move = u[..., 0] >= p.stand_share
        command = [apex, distance * xp.cos(angle), distance * xp.sin(angle)]
        drawn = xp.stack([xp.where(move, c, 0.0) for c in command], axis=-1)
        return xp.where(xp.isnan(commanded), drawn, commanded).astype(xp.float32)

    def init(self, physics: Any, qpos: Any, u: Any, commanded: Any, xp: Any = jnp) -> TaskState:
        """Airborne from the start: the drop is the episode's first flight, and pays nothing."""
        shape = qpos.shape[:-1]
        return TaskState(
            command=self.draw(u, commanded, xp),
            since=xp.zeros(shape, xp.int32),
            origin=physics.foot(qpos, xp)[..., :2].astype(xp.float32),
            heading=physics.yaw(qpos, xp).astype(xp.float32),
            airborne=xp.ones(shape, bool),
            apex=xp.zeros(shape, xp.float32),
            hops=-xp.ones(shape, xp.int32),
            control=xp.zeros(shape, xp.int32),
            log=xp.zeros((*shape, LOGGED_HOPS, 4), xp.float32),
        )

    def observation(self, state: TaskState, xp: Any = jnp) -> Any:
        """The command (zero until it is in force), then (with `phase_hz`) the commanded apex times cos
        and sin of its clock."""
        in_force = (state.since >= 0) & (state.hops >= 0)
        command = xp.where(in_force[..., None], state.command, 0.0).astype(xp.float32)
        if self.params.phase_hz <= 0.0:
            return command
        angle = (2.0 * math.pi * self.params.phase_hz * self.control_dt) * xp.where(in_force, state.since, 0)
        apex = command[..., 0]
        phase = xp.stack([apex * xp.cos(angle), apex * xp.sin(angle)], axis=-1).astype(xp.float32)
        return xp.concatenate([command, phase], axis=-1)

    def landing(self, physics: Any, state: TaskState, qpos: Any, xp: Any = jnp) -> tuple[Any, Any, Any, Any]:
        """At a state `qpos` after a control step: (the foot's position, whether the state ends a
        flight, the landing's displacement in the command's axes, the hop's accuracy in [0, 1])."""
        p = self.params
        foot = physics.foot(qpos, xp)
        clear = foot[..., 2] - physics.foot_radius
        lands = state.airborne & (clear <= p.flight_clearance_m)
        c, s = xp.cos(state.heading), xp.sin(state.heading)
        dx, dy = foot[..., 0] - state.origin[..., 0], foot[..., 1] - state.origin[..., 1]
        moved = xp.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)
        asked = state.command[..., 0]
        apex_err = (state.apex - asked) / (p.apex_tolerance * xp.maximum(asked, 1e-6))
        landing_err = xp.linalg.norm(moved - state.command[..., 1:], axis=-1) / p.distance_tolerance_m
        accuracy = xp.where(asked > 0.0, xp.exp(-(apex_err**2) - landing_err**2), 0.0)
        return foot, lands, moved, accuracy

    def step(
        self,
        physics: Any,
        state: TaskState,
        qpos: Any,
        upright_steps: Any,
        standing: Any,
        u: Any,
        commanded: Any,
        xp: Any = jnp,
    ) -> tuple[TaskState, Any]:
        """The state and reward after a control step that ended at `qpos` with `upright_steps`
        upright simulation steps, `standing` if within the tilt limits (and sane) there; `u` and
        `commanded`: the next command's (`draw`), used if the foot lands. Only a commanded hop that
        lands standing pays; a flight under a zero command costs (`still_cost`)."""
        p = self.params
        foot, lands, moved, accuracy = self.landing(physics, state, qpos, xp)
        clear = foot[..., 2] - physics.foot_radius
        commanded_hop = lands & (state.hops >= 0)
        in_flight = xp.where(state.airborne, xp.maximum(state.apex, clear), 0.0)
        unasked = xp.minimum(in_flight / max(p.apex_m[0], 1e-3), 1.0)  # a flight under a zero command
        pay = xp.where(
            state.command[..., 0] > 0.0, xp.where(standing, accuracy, 0.0), -p.still_cost * unasked
        )
        reward = upright_steps.astype(xp.float32) + xp.where(commanded_hop, p.hop_reward * pay, 0.0)
        takes_off = ~state.airborne & (clear > p.flight_clearance_m) & (state.since >= 0)
        restart = xp.where(state.hops < 0, -self.settle_steps, 0)  # the drop's landing settles first
        control = state.control + 1
        entry = xp.concatenate([in_flight[..., None], moved, control[..., None].astype(moved.dtype)], axis=-1)
        logged = (xp.arange(LOGGED_HOPS) == state.hops[..., None]) & lands[..., None]
        new = TaskState(
            command=xp.where(lands[..., None], self.draw(u, commanded, xp), state.command),
            since=xp.where(lands, restart, state.since + 1).astype(xp.int32),
            origin=xp.where(lands[..., None], foot[..., :2], state.origin).astype(xp.float32),
            heading=xp.where(lands, physics.yaw(qpos, xp), state.heading).astype(xp.float32),
            airborne=(state.airborne & ~lands) | takes_off,
            apex=xp.where(takes_off, clear, in_flight).astype(xp.float32),
            hops=(state.hops + lands).astype(xp.int32),
            control=control.astype(xp.int32),
            log=xp.where(logged[..., None], entry[..., None, :], state.log).astype(xp.float32),
        )
        return new, reward.astype(xp.float32)

    def observation_scale(self) -> np.ndarray:
        """What a policy that starts from a standing one whitens these observations by
        (`hopper_mjx.warm_start`): the largest commanded apex and distance, and `clock_whitening_m`
        for the clock. A hop needs a drive the size of the stance's own corrections (measured: the
        robust stance plus a 15 mm, 4 Hz drive of the bottom against the top cables hops 13 mm, 15
        times in 4.5 s, and stands; a 10 mm drive lifts the foot 1.8 mm), so ARS's perturbations of
        W on the clock must reach that size for a hop to be found and paid at all."""
        p = self.params
        apex, distance = max(p.apex_m[1], 1e-3), max(p.distance_m[1], p.distance_tolerance_m)
        clock = p.clock_whitening_m
        return np.array([apex, distance, distance, clock, clock][: self.observation_size])

    def starting_weights(self, physics: Any, action_scale: float) -> np.ndarray:
        """W's columns on these observations for a run that starts from a standing policy: zero, or
        with `start_drive_m` and a clock, the bottom cables driven against the top ones by the
        clock's sine (the last observation), `start_drive_m` back and forth at the middle of the
        apex range (the limit study's hop is such a pumping of the two channels, and a drive of
        15 mm at 4 Hz on the robust stance hops; ARS then tunes it and everything else)."""
        p = self.params
        weights = np.zeros((len(physics.act0), self.observation_size))
        if p.phase_hz > 0.0 and p.start_drive_m > 0.0:
            bottom, top = physics.bottom_and_top_cables()
            apex = 0.5 * (p.apex_m[0] + p.apex_m[1])
            weights[:, -1] = (bottom - top) * p.start_drive_m * p.clock_whitening_m / (action_scale * apex)
        return weights

    def unexercised(self) -> tuple[int, ...]:
        """This task's observations (indices after the body's 44) that read zero in every episode of
        its configured ranges: the displacement command when `distance_m` is [0, 0]. ARS keeps W's
        columns on them at zero (`hopper_mjx.ars.ARS`). Perturbing them changes no return, so their
        weights would only random-walk, and an evaluation that then gives such a command would
        drive the cables through that noise: an in-place policy told to move tipped over."""
        return (1, 2) if self.params.distance_m[1] <= 0.0 else ()

    def score(self, lengths: np.ndarray, returns: np.ndarray, dt: float) -> float:
        """What training keeps its best policy by: the mean return."""
        return float(returns.mean())

    def interface(self) -> dict[str, Any]:
        p = self.params
        names = ["command_apex_m", "command_dx_m", "command_dy_m"]
        if p.phase_hz > 0.0:
            names += ["command_apex_m_times_cos_phase", "command_apex_m_times_sin_phase"]
        return {
            "name": self.name,
            "observation": names,
            "command": (
                "apex: the foot's clearance above the floor at the top of the next hop (m); dx, dy: "
                "the foot's displacement from its last touchdown point to the next one, in the heading "
                "axes at the last touchdown (m); a zero apex asks to stand. A command is drawn at "
                "each touchdown (MJX: jax.random; native: numpy, same distribution); it reads zero "
                "until the drop has landed and settle_s has passed."
            ),
            "phase": (
                f"angle = 2 pi x {p.phase_hz:g} Hz x time since the command was given"
                if p.phase_hz > 0.0
                else None
            ),
            "flight_clearance_m": p.flight_clearance_m,
            "settle_s": p.settle_s,
            "reward": (
                f"+1 per upright simulation step; at each commanded hop's touchdown, {p.hop_reward:g} x "
                f"exp(-(apex error / ({p.apex_tolerance:g} x commanded apex))^2 - (landing error / "
                f"{p.distance_tolerance_m:g} m)^2); at the touchdown of a flight under a zero command, "
                f"-{p.still_cost * p.hop_reward:g} x min(1, apex / {p.apex_m[0]:g} m)"
            ),
            "unexercised_observations": [names[k] for k in self.unexercised()],
            "apex_range_m": list(p.apex_m),
            "distance_range_m": list(p.distance_m),
            "stand_share": p.stand_share,
        }


Task = StandTask | HopTask


def make_task(params: TaskParams, control_dt: float) -> Task:
    """The task a config section names, on an environment of control period `control_dt` (s)."""
    return (StandTask if params.name == "stand" else HopTask)(params, control_dt)
