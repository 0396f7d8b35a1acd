"""What one episode is run under, besides its policy and its seed: the per-episode conditions.

A `Conditions` holds an episode's drop height, start-perturbation scale, control hold (the policy
decides every `hold` control steps and its target is held between), a horizontal push on the frame,
scales of the model's physical parameters, and the sensor noise and latency of the observation the
policy reads. With a leading axis it holds a batch's, one row per episode: the MJX environment reads
them from its `State`, so the rows of one batch (ARS's rollouts, an evaluation's grid) may all differ
and still share one compiled step. The native engine (`hopper_mjx.native`) applies the same numbers.

`ConditionRanges` (a config's `conditions` section) says how training draws them: each field is a
[low, high] range, uniform; the default is the task as written (every range a single point), so a
config without the section trains as before. `ConditionRanges.sample` draws a batch, in JAX.

The parameter scales change the MJCF's numbers, the one place the physics lives (`scaled_fields`):
a body's mass scale multiplies its mass and inertia, and divides the inverse weights MuJoCo computes
from them at compile time (`mj_setConst` gives exactly that for these free bodies; see the tests);
the stiffness scale multiplies each cable's gain and the matching bias term (k), so the pretension
at the start scales with it; the damping scale the velocity bias term (c); the friction scale every
geom's sliding friction (a contact takes the larger of its pair's); the motor-speed scale the
actuators' control range (the rest-length speed limit).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

MAX_LATENCY_STEPS = 10
"""The longest sensor latency, in control steps (10 ms at the default 1 kHz): every environment
state carries this many past observations, so the latency of each row can be chosen per episode."""

SCALE_FIELDS = (
    "frame_mass_scale",
    "leg_mass_scale",
    "stiffness_scale",
    "damping_scale",
    "friction_scale",
    "motor_speed_scale",
)

VARIED_FIELDS = (
    "drop_height",
    "perturbation_scale",
    "hold",
    *SCALE_FIELDS,
    "position_noise_m",
    "velocity_noise_m_s",
    "latency_steps",
)
"""The conditions `ConditionRanges.vary_probability` leaves at the task's value: all but the push."""

NO_END_STEP = 2**31 - 1
"""`Conditions.end_step` of an episode that runs to the horizon."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Conditions:
    """One episode's conditions (or a batch's, with a leading axis). Push times are simulation steps
    since the drop: the force `push_force` (N, world axes, on the frame's centre of mass) acts from
    step `push_start_step` up to `push_end_step`. Noise is one standard deviation, added to every
    observation the policy reads: `position_noise_m` to the rest lengths and node positions,
    `velocity_noise_m_s` to the node velocities; `latency_steps` delays that observation by whole
    control steps (up to MAX_LATENCY_STEPS). The episode ends at simulation step `end_step` as it
    would at the horizon, if that comes first (training's `ConditionRanges.stop_after_push_s`).
    `command` (3,) holds a hop task's every command fixed for the episode (apex m, then dx dy m in
    the heading axes, as `hopper_mjx.tasks.HopTask` reads them): an evaluation's cell; a NaN entry
    is drawn by the task from its ranges, as training draws every command."""

    drop_height: Any
    perturbation_scale: Any
    hold: Any
    push_start_step: Any
    push_end_step: Any
    push_force: Any
    frame_mass_scale: Any
    leg_mass_scale: Any
    stiffness_scale: Any
    damping_scale: Any
    friction_scale: Any
    motor_speed_scale: Any
    position_noise_m: Any
    velocity_noise_m_s: Any
    latency_steps: Any
    end_step: Any
    command: Any

    @classmethod
    def nominal(cls, drop_height: float, n: int | None = None, xp: Any = jnp) -> Conditions:
        """The task as written, from `drop_height`: one episode's (n None) or n rows of them."""
        shape = () if n is None else (n,)

        def full(value: float, dtype: Any, extra: tuple[int, ...] = ()) -> Any:
            return xp.full(shape + extra, value, dtype)

        return cls(
            drop_height=full(drop_height, xp.float32),
            perturbation_scale=full(1.0, xp.float32),
            hold=full(1, xp.int32),
            push_start_step=full(0, xp.int32),
            push_end_step=full(0, xp.int32),
            push_force=full(0.0, xp.float32, (3,)),
            **{name: full(1.0, xp.float32) for name in SCALE_FIELDS},
            position_noise_m=full(0.0, xp.float32),
            velocity_noise_m_s=full(0.0, xp.float32),
            latency_steps=full(0, xp.int32),
            end_step=full(NO_END_STEP, xp.int32),
            command=full(math.nan, xp.float32, (3,)),
        )

    @classmethod
    def grid(cls, task_height: float, n: int, **columns: Any) -> Conditions:
        """n rows (numpy) of the task's conditions from `task_height`, with the named fields set per
        row from `columns` (each n values, or n x 3 for `push_force`)."""
        base = cls.nominal(task_height, n, np)
        return base.replace(
            **{
                k: np.asarray(v, getattr(base, k).dtype).reshape(getattr(base, k).shape)
                for k, v in columns.items()
            }
        )

    def replace(self, **changes: Any) -> Conditions:
        return dataclasses.replace(self, **changes)

    def per_episode(self, episodes: int) -> Conditions:
        """Flat rows (numpy), condition-major: rows of shape (c,) repeated `episodes` times each, or
        of shape (c, episodes) (each episode its own, e.g. its push time) flattened."""
        if np.ndim(self.hold) == 2:
            return jax.tree_util.tree_map(lambda x: np.asarray(x).reshape(-1, *np.shape(x)[2:]), self)
        return jax.tree_util.tree_map(lambda x: np.repeat(np.asarray(x), episodes, axis=0), self)

    def row(self, i: int) -> Conditions:
        """Row i as numpy scalars (native episodes)."""
        return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], self)

    def scales_parameters(self) -> bool:
        """Whether any row scales a model parameter (and so needs a model of its own)."""
        return any(bool(np.any(np.asarray(getattr(self, name)) != 1.0)) for name in SCALE_FIELDS)

    def noise_scale(self, xp: Any = jnp) -> Any:
        """Per-observation noise std (44,): positions for the 8 rest lengths and 18 node positions,
        velocities for the 18 node velocities."""
        pos = self.position_noise_m * xp.ones(26)
        vel = self.velocity_noise_m_s * xp.ones(18)
        return xp.concatenate([pos, vel])


def _subtree_masses(mass: Any, parents: np.ndarray, xp: Any) -> Any:
    """Each body's subtree mass, from the bodies' masses (children come after parents in MuJoCo)."""
    subtree = [mass[b] for b in range(len(parents))]
    for b in range(len(parents) - 1, 0, -1):
        subtree[int(parents[b])] = subtree[int(parents[b])] + subtree[b]
    return xp.stack(subtree)


def scaled_fields(model: mujoco.MjModel, c: Conditions, xp: Any = jnp) -> dict[str, Any]:
    """The model arrays that one episode's parameter scales change, from the native model's values:
    written once for jax.numpy (MJX, per row under `vmap`) and numpy (the native engine)."""
    cast = (lambda x: jnp.asarray(x, jnp.float32)) if xp is jnp else (lambda x: np.array(x, np.float64))
    gain, bias = cast(model.actuator_gainprm), cast(model.actuator_biasprm)
    k, c_damp = c.stiffness_scale, c.damping_scale
    fields = {
        "actuator_gainprm": xp.concatenate([gain[:, :1] * k, gain[:, 1:]], axis=1),
        "actuator_biasprm": xp.concatenate(
            [bias[:, :1], bias[:, 1:2] * k, bias[:, 2:3] * c_damp, bias[:, 3:]], axis=1
        ),
        "geom_friction": xp.concatenate(
            [cast(model.geom_friction)[:, :1] * c.friction_scale, cast(model.geom_friction)[:, 1:]], axis=1
        ),
        "actuator_ctrlrange": cast(model.actuator_ctrlrange) * c.motor_speed_scale,
    }
    frame, leg = model.body("frame").id, model.body("leg").id
    ones = xp.ones(())
    body = xp.stack(
        [
            c.frame_mass_scale * ones if b == frame else c.leg_mass_scale * ones if b == leg else ones
            for b in range(model.nbody)
        ]
    )
    mass = cast(model.body_mass) * body
    fields |= {
        "body_mass": mass,
        "body_inertia": cast(model.body_inertia) * body[:, None],
        "body_invweight0": cast(model.body_invweight0) / body[:, None],
        "dof_invweight0": cast(model.dof_invweight0) / body[model.dof_bodyid],
        "body_subtreemass": _subtree_masses(mass, model.body_parentid, xp),
    }
    return fields


def native_model(model: mujoco.MjModel, c: Conditions) -> mujoco.MjModel:
    """A copy of the native model with one episode's parameter scales applied."""
    copy = model.__copy__()
    for name, value in scaled_fields(model, c, np).items():
        getattr(copy, name)[:] = value
    return copy


def _range(name: str, value: tuple[float, float], low: float, high: float = math.inf) -> None:
    lo, hi = value
    if not (low <= lo <= hi <= high):
        bound = f"[{low:g}, {high:g}]" if math.isfinite(high) else f"at least {low:g}"
        raise ValueError(f"{name}: [{lo!r}, {hi!r}] must be a range [low, high] with low <= high, {bound}")


def _fraction(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name}: {value!r} must be in [0, 1]")


@dataclasses.dataclass(frozen=True)
class ConditionRanges:
    """How training draws each rollout's conditions (the + and - rollout of a direction share them).

    Every field but the push's probability and duration is a [low, high] range drawn uniformly
    (`hold` and `latency_steps` as whole numbers, both ends included); the default is the task as
    written. `drop_height_m` None keeps the env's `drop_height`. A ramp (a curriculum; `sample`'s
    `fraction`) trains on the task's own conditions until `ramp_start_iteration`, then widens the
    draws linearly to the full ranges over `ramp_iterations`; evaluations always draw from the
    full ranges. `push_ramp` [start iteration, iterations] gives the push's force a ramp of its own
    (None: the same ramp), so that a curriculum can teach pushes before the other conditions; it
    rises from `push_ramp_from` of the full force (0 by default), so that a run started from a
    policy that already stands smaller pushes can begin its ramp there. A
    rollout is pushed with probability `push_probability`, once, with an impulse uniform in
    `push_impulse_n_s` (N s) spread evenly over `push_duration_s`, starting at a time uniform in
    `push_time_s`, in a uniformly drawn horizontal direction. With probability
    `drop_height_focus_probability` a rollout's drop height comes from `drop_height_focus_m` instead
    of `drop_height_m`: training can oversample the heights a policy finds hardest; with probability
    `hold_focus_probability` its hold comes from `hold_focus` instead of `hold` (the slowest rates,
    say). Each condition but the push (which has its own probability) is drawn from its range with
    probability `vary_probability`, and is the task's own otherwise, each condition independently of
    the others: below 1, fewer rollouts meet every hard condition at once. `stop_after_push_s`
    (None: never) ends a pushed training rollout that long after its push (`ended_after_push`), to spend less
    simulation on the seconds after a recovery; evaluations run every episode to the horizon.
    On the robust recipe's second stage, 3 s saved 31% of the simulated steps but slowed learning
    more than that (README, Robustness).
    """

    drop_height_m: tuple[float, float] | None = None
    drop_height_focus_m: tuple[float, float] = (1.0, 1.0)
    drop_height_focus_probability: float = 0.0
    perturbation_scale: tuple[float, float] = (1.0, 1.0)
    hold: tuple[int, int] = (1, 1)
    hold_focus: tuple[int, int] = (1, 1)
    hold_focus_probability: float = 0.0
    push_probability: float = 0.0
    push_impulse_n_s: tuple[float, float] = (0.0, 0.0)
    push_time_s: tuple[float, float] = (2.0, 15.0)
    push_duration_s: float = 0.1
    frame_mass_scale: tuple[float, float] = (1.0, 1.0)
    leg_mass_scale: tuple[float, float] = (1.0, 1.0)
    stiffness_scale: tuple[float, float] = (1.0, 1.0)
    damping_scale: tuple[float, float] = (1.0, 1.0)
    friction_scale: tuple[float, float] = (1.0, 1.0)
    motor_speed_scale: tuple[float, float] = (1.0, 1.0)
    position_noise_m: tuple[float, float] = (0.0, 0.0)
    velocity_noise_m_s: tuple[float, float] = (0.0, 0.0)
    latency_steps: tuple[int, int] = (0, 0)
    ramp_start_iteration: int = 0
    ramp_iterations: int = 0
    push_ramp: tuple[int, int] | None = None
    push_ramp_from: float = 0.0
    vary_probability: float = 1.0
    stop_after_push_s: float | None = None

    def validate(self) -> None:
        if self.drop_height_m is not None:
            _range("drop_height_m", self.drop_height_m, 0.0, 10.0)
        _range("drop_height_focus_m", self.drop_height_focus_m, 0.0, 10.0)
        _fraction("drop_height_focus_probability", self.drop_height_focus_probability)
        _range("perturbation_scale", self.perturbation_scale, 0.0, 100.0)
        _range("hold", self.hold, 1, 1000)
        _range("hold_focus", self.hold_focus, 1, 1000)
        _fraction("hold_focus_probability", self.hold_focus_probability)
        _fraction("push_probability", self.push_probability)
        _range("push_impulse_n_s", self.push_impulse_n_s, 0.0, 1000.0)
        _range("push_time_s", self.push_time_s, 0.0, 1e6)  # int32 steps of 1 ms reach 2e6 s
        if not 0.0 < self.push_duration_s <= 10.0:
            raise ValueError(f"push_duration_s: {self.push_duration_s!r} must be in (0, 10] s")
        for name in SCALE_FIELDS:
            _range(name, getattr(self, name), 0.1, 10.0)
        _range("position_noise_m", self.position_noise_m, 0.0, 1.0)
        _range("velocity_noise_m_s", self.velocity_noise_m_s, 0.0, 10.0)
        _range("latency_steps", self.latency_steps, 0, MAX_LATENCY_STEPS)
        _fraction("vary_probability", self.vary_probability)
        for name in ("ramp_start_iteration", "ramp_iterations"):
            if not 0 <= getattr(self, name) <= 1_000_000:
                raise ValueError(f"{name}: {getattr(self, name)!r} must be in [0, 1000000]")
        if self.push_ramp is not None and not all(0 <= v <= 1_000_000 for v in self.push_ramp):
            raise ValueError(
                f"push_ramp: {list(self.push_ramp)!r} must be [start, iterations], each in [0, 1000000]"
            )
        _fraction("push_ramp_from", self.push_ramp_from)
        if self.push_ramp_from > 0.0 and self.push_ramp is None:
            raise ValueError("push_ramp_from: needs a push_ramp of its own to start from")
        if self.stop_after_push_s is not None and not 0.0 < self.stop_after_push_s <= 1e6:
            raise ValueError(f"stop_after_push_s: {self.stop_after_push_s!r} must be null or in (0, 1e6] s")

    def fraction(self, iteration: jax.Array) -> jax.Array:
        """How far training's draws reach into the ranges at `iteration`: 0 (the task's own
        conditions) before `ramp_start_iteration`, then linearly up to 1 over `ramp_iterations`."""
        return linear_ramp(iteration, self.ramp_start_iteration, self.ramp_iterations)

    def push_fraction(self, iteration: jax.Array) -> jax.Array:
        """`fraction` for the push's force: its own ramp, from `push_ramp_from`, where `push_ramp`
        gives one."""
        if self.push_ramp is None:
            return self.fraction(iteration)
        return self.push_ramp_from + (1.0 - self.push_ramp_from) * linear_ramp(iteration, *self.push_ramp)

    def ended_after_push(self, c: Conditions, dt: float) -> Conditions:
        """Training rollouts `c` (from `sample`) under `stop_after_push_s`: a pushed row's `end_step`
        comes that long after its push ends (a push ramped to zero force still counts)."""
        if self.stop_after_push_s is None:
            return c
        end = c.push_end_step + round(self.stop_after_push_s / dt)
        return c.replace(end_step=jnp.where(c.push_end_step > 0, end, c.end_step))

    @property
    def varies_parameters(self) -> bool:
        return any(getattr(self, name) != (1.0, 1.0) for name in SCALE_FIELDS)

    def sample(
        self,
        rng: jax.Array,
        n: int,
        drop_height: float,
        dt: float,
        fraction: jax.Array | float = 1.0,
        push_fraction: jax.Array | float | None = None,
    ) -> Conditions:
        """n rows drawn from these ranges; `drop_height` stands in for `drop_height_m` None and `dt`
        (the simulation step, s) turns push times into steps. `fraction` < 1 (a ramp) moves every
        draw that far from the task's own value toward it (whole numbers rounded): 0 is the task;
        `push_fraction` does so for the push's force (None: `fraction`)."""
        keys = iter(jax.random.split(rng, 20))

        def uniform(bounds: tuple[float, float]) -> jax.Array:
            return jax.random.uniform(next(keys), (n,), minval=bounds[0], maxval=bounds[1])

        def integers(bounds: tuple[int, int], key: jax.Array | None = None) -> jax.Array:
            return jax.random.randint(
                next(keys) if key is None else key, (n,), bounds[0], bounds[1] + 1, jnp.int32
            )

        heights = self.drop_height_m or (drop_height, drop_height)
        pushed = jax.random.bernoulli(next(keys), self.push_probability, (n,))
        impulse = jnp.where(pushed, uniform(self.push_impulse_n_s), 0.0)
        angle = jax.random.uniform(next(keys), (n,), maxval=2 * jnp.pi)
        start, end, force = _push_fields(
            impulse, uniform(self.push_time_s), angle, self.push_duration_s, dt, jnp
        )
        drawn = Conditions(
            drop_height=uniform(heights),
            perturbation_scale=uniform(self.perturbation_scale),
            hold=integers(self.hold),
            push_start_step=jnp.where(pushed, start, 0),
            push_end_step=jnp.where(pushed, end, 0),
            push_force=force,
            **{name: uniform(getattr(self, name)) for name in SCALE_FIELDS},
            position_noise_m=uniform(self.position_noise_m),
            velocity_noise_m_s=uniform(self.velocity_noise_m_s),
            latency_steps=integers(self.latency_steps),
            end_step=jnp.full((n,), NO_END_STEP, jnp.int32),
            command=jnp.full((n, 3), jnp.nan, jnp.float32),
        )
        # Drawn last, so that the keys of every other draw are those of configs without a focus.
        focused = jax.random.bernoulli(next(keys), self.drop_height_focus_probability, (n,))
        drawn = drawn.replace(
            drop_height=jnp.where(focused, uniform(self.drop_height_focus_m), drawn.drop_height)
        )
        nominal = Conditions.nominal(drop_height, n)
        varied = jax.random.bernoulli(next(keys), self.vary_probability, (len(VARIED_FIELDS), n))
        # The last of the 20 keys, split: the hold's focus leaves every earlier draw as it was.
        focus_key, hold_key = jax.random.split(next(keys))
        held = jax.random.bernoulli(focus_key, self.hold_focus_probability, (n,))
        drawn = drawn.replace(hold=jnp.where(held, integers(self.hold_focus, hold_key), drawn.hold))
        drawn = drawn.replace(
            **{
                name: jnp.where(varied[i], getattr(drawn, name), getattr(nominal, name))
                for i, name in enumerate(VARIED_FIELDS)
            }
        )

        def toward(task: jax.Array, value: jax.Array, how_far: jax.Array | float = fraction) -> jax.Array:
            moved = task + how_far * (value - task)
            moved = jnp.round(moved).astype(value.dtype) if value.dtype == jnp.int32 else moved
            return jnp.where(jnp.asarray(how_far) >= 1.0, value, moved)

        moved = jax.tree_util.tree_map(toward, nominal, drawn)
        push_how_far = fraction if push_fraction is None else push_fraction
        return moved.replace(
            push_start_step=drawn.push_start_step,
            push_end_step=drawn.push_end_step,
            push_force=toward(nominal.push_force, drawn.push_force, push_how_far),
            end_step=drawn.end_step,
        )


def linear_ramp(iteration: jax.Array, start: int, iterations: int) -> jax.Array:
    """0 before `start`, then linearly up to 1 over `iterations` (1 throughout with no ramp at all)."""
    if start == 0 and iterations == 0:
        return jnp.ones(())
    return jnp.clip((iteration - start) / max(iterations, 1), 0.0, 1.0)


def _push_fields(impulse_n_s: Any, start_s: Any, angle: Any, duration_s: float, dt: float, xp: Any) -> tuple:
    """(start step, end step, force vector in N) of pushes given as impulse (N s) spread evenly over
    `duration_s` from `start_s`, in the horizontal direction `angle` (rad); for jax.numpy or numpy."""
    steps = max(1, round(duration_s / dt))
    start = xp.round(xp.asarray(start_s) / dt).astype(xp.int32)
    force = xp.asarray(impulse_n_s, xp.float32) / (steps * dt)
    angle = xp.asarray(angle)
    vector = xp.stack([force * xp.cos(angle), force * xp.sin(angle), xp.zeros_like(force)], axis=-1)
    return start, start + steps, vector.astype(xp.float32)


def push(
    base: Conditions, impulse_n_s: Any, start_s: Any, angle: Any, duration_s: float, dt: float
) -> Conditions:
    """`base` (numpy rows) with one push each: impulse (N s) spread over `duration_s`, from `start_s`,
    in the horizontal direction `angle` (rad)."""
    start, end, force = _push_fields(impulse_n_s, start_s, angle, duration_s, dt, np)
    return base.replace(push_start_step=start, push_end_step=end, push_force=force)
