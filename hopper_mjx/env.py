"""The tensegrity hopper as a functional, jittable, batchable MJX environment.

`HopperEnv(params)` compiles nothing by itself; `reset(rng, drop_height)` and `step(state, action)` are
pure functions of pytrees, so `jax.vmap` batches them (one drop height per environment) and `jax.jit`
compiles them. Physics facts (geometry, masses, cable law, motor limits) live in `assets/hopper.xml`;
this module reads them from the compiled model. `HopperPhysics` is what every task shares: the body's
observation, the action's meaning, the tilt limits and the seeded start; the task itself (what is
asked, its extra observations and its reward: `hopper_mjx.tasks`) sits on it, chosen by `EnvParams.task`.

Observation (44 numbers of the body, float32, in this order, then the task's own, if any):
  [0:8]   cable rest lengths l0 of c0..c7 (m)
  [8:26]  positions of nodes n0..n5 relative to the frame's centre of mass (m), xyz per node
  [26:44] velocities of nodes n0..n5 (m/s), xyz per node
The vectors are expressed in the axes named by `EnvParams.observation_frame`: "heading" (the default)
turns them by minus the frame's yaw about the vertical, "world" leaves them in world axes. Nothing
resists the frame's yaw, so in world axes a slow turn reads as a growing tilt pattern; in the heading
axes the observation, like the physics, does not change when the whole robot turns.

Action (8 numbers, m), by `EnvParams.action_meaning`:
  "target" (the default): each cable's target rest length, as an offset from its starting rest length;
      target = start + action, clamped to the rest-length range.
  "change": the change of each target for this control step, as in the authors' code: target = current
      rest length + action, the action clipped to +-`action_limit`, then clamped to the range.
Either way the motor then moves the rest length toward the target at its speed, and a target held for
k control steps (a slower controller) keeps its meaning only with "target": a held "change" is reached
in the first step and then stops the motor.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import math
from importlib import resources
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

# mujoco.mjx prints a line about its optional Warp backend on import; we use the JAX backend only.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

from hopper_mjx.conditions import MAX_LATENCY_STEPS, Conditions, scaled_fields
from hopper_mjx.tasks import TaskParams, make_task


def _model_path() -> Path:
    """`assets/hopper.xml` of the checkout this module runs from, else the copy a wheel carries.

    A checkout's own file comes first, so a worktree on `PYTHONPATH` loads its own model and not that of
    the checkout installed in editable mode; a wheel has no `assets/` beside the package and ships the
    file as `hopper_mjx/assets/hopper.xml` (pyproject.toml)."""
    checkout = Path(__file__).resolve().parent.parent / "assets" / "hopper.xml"
    if checkout.exists():
        return checkout
    return Path(str(resources.files("hopper_mjx.assets").joinpath("hopper.xml")))


MODEL_PATH = _model_path()
OBSERVATION_FRAMES = ("heading", "world")
ACTION_MEANINGS = ("target", "change")
NODE_SITES = ("n0", "n1", "n2", "n3", "n4", "n5")
CABLES = ("c0", "c1", "c2", "c3", "c4", "c5", "c6", "c7")
OBS_SIZE = len(CABLES) + 6 * len(NODE_SITES)
ACTION_SIZE = len(CABLES)


@dataclasses.dataclass(frozen=True)
class EnvParams:
    """The task's knobs, with the paper's defaults; see README for their meaning.

    `drop_height` is the gap (m) between the foot's lowest point and the floor at the start.
    `start_tilt_deg` / `start_ang_vel` bound the seeded start perturbation: a tilt of the whole hopper
    about a random horizontal axis, uniform in [0, start_tilt_deg], and a rotation rate about another
    random horizontal axis, uniform in [0, start_ang_vel] rad/s. Both zero give the exact symmetric drop.
    `rest_length_max` overrides the MJCF's upper rest-length limit (None keeps the MJCF value).
    `max_speed` (m/s and rad/s, any body coordinate): a state moving faster has blown up numerically (a
    1 m drop lands at 4.4 m/s); like a non-finite state or action, it ends the episode flagged `diverged`.
    `observation_frame` and `action_meaning`: see the module docstring (OBSERVATION_FRAMES,
    ACTION_MEANINGS); `action_limit` bounds a "change" action only. `task`: what is asked of the
    robot (`hopper_mjx.tasks`; the paper's standing task by default).
    """

    drop_height: float = 1.0
    control_frequency_hz: float = 1000.0
    horizon_steps: int = 20000
    leg_tilt_limit_deg: float = 20.0
    frame_tilt_limit_deg: float = 40.0
    start_tilt_deg: float = 1.0
    start_ang_vel: float = 0.05
    action_limit: float = 0.02
    rest_length_max: float | None = None
    max_speed: float = 100.0
    observation_frame: str = "heading"
    action_meaning: str = "target"
    task: TaskParams = dataclasses.field(default_factory=TaskParams)

    def validate(self) -> None:
        """Raise ValueError naming the first bad field; reads the MJCF (natively, without starting
        JAX) for the checks that depend on the model: the control period and the rest-length limit."""
        checks = {
            "drop_height": self.drop_height >= 0.0,
            "control_frequency_hz": self.control_frequency_hz > 0.0,
            "horizon_steps": 1 <= self.horizon_steps <= 2**31 - 1,  # State.steps is int32
            "leg_tilt_limit_deg": 0.0 < self.leg_tilt_limit_deg < 90.0,
            "frame_tilt_limit_deg": 0.0 < self.frame_tilt_limit_deg < 90.0,
            "start_tilt_deg": 0.0 <= self.start_tilt_deg < 90.0,
            "start_ang_vel": self.start_ang_vel >= 0.0,
            "action_limit": self.action_limit > 0.0,
            "rest_length_max": self.rest_length_max is None or self.rest_length_max > 0.0,
            "max_speed": self.max_speed > 0.0,
        }
        for name, ok in checks.items():
            if not (ok and math.isfinite(float(getattr(self, name) or 0.0))):
                raise ValueError(f"{name}: value {getattr(self, name)!r} is out of range")
        for name, options in (("observation_frame", OBSERVATION_FRAMES), ("action_meaning", ACTION_MEANINGS)):
            if getattr(self, name) not in options:
                raise ValueError(f"{name}: {getattr(self, name)!r} is not one of {', '.join(options)}")
        try:
            self.task.validate()
        except ValueError as err:
            raise ValueError(f"task.{err}") from None
        self.control_period()
        landing = math.sqrt(2.0 * _model_constants(self.rest_length_max)[1] * self.drop_height)
        if max(landing, self.start_ang_vel) >= self.max_speed:
            raise ValueError(
                f"max_speed: {self.max_speed} is not above the drop's landing speed ({landing:.3g} m/s) "
                f"and the start's rotation rate ({self.start_ang_vel} rad/s): every episode would diverge"
            )

    def horizon_s(self) -> float:
        """The episode's horizon in seconds (the MJCF's timestep, parsed once per process)."""
        return self.horizon_steps * _model_constants(self.rest_length_max)[0]

    def control_period(self) -> int:
        """Simulation steps per control step (the action is held that long); ValueError when the
        control frequency does not give a whole number of them."""
        return control_period_steps(self.control_frequency_hz, _model_constants(self.rest_length_max)[0])


@functools.cache
def _model_constants(rest_length_max: float | None) -> tuple[float, float]:
    """(timestep, gravity's magnitude) of the MJCF, parsed once per process for every validation;
    ValueError (not cached) when `rest_length_max` is below the starting rest length."""
    model = load_model(rest_length_max)
    return float(model.opt.timestep), abs(float(model.opt.gravity[2]))


def control_period_steps(control_frequency_hz: float, dt: float) -> int:
    """Simulation steps per control step; the control period must be a whole number of them."""
    period = 1.0 / (control_frequency_hz * dt) if control_frequency_hz * dt > 0 else math.inf
    if (
        not math.isfinite(period)
        or round(period) < 1
        or not math.isclose(period, round(period), rel_tol=1e-6)
    ):
        raise ValueError(
            f"control_frequency_hz: {control_frequency_hz} Hz is a control period "
            f"of {period:.4f} simulation steps of {dt * 1e3:g} ms; it must be a whole number "
            f"(e.g. {1.0 / (max(round(period), 1) * dt):.6g} Hz)"
        )
    return round(period)


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class State:
    """One environment's state. `steps` counts 1 ms simulation steps since the drop; `done` is sticky;
    `task` is what the task keeps between control steps (`hopper_mjx.tasks`; empty for standing);
    `diverged` marks an episode that ended on a numerical fault (non-finite or `max_speed`-exceeding
    state, non-finite action) rather than by falling or at the horizon. `obs` is what the policy reads:
    the true observation of `latency_steps` control steps ago (`history`, newest first) plus the
    episode's sensor noise, drawn from `rng`; both are zero under the nominal `conditions`."""

    data: mjx.Data
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    target: jax.Array
    steps: jax.Array
    diverged: jax.Array
    conditions: Conditions
    history: jax.Array
    rng: jax.Array
    task: Any


def load_model(rest_length_max: float | None = None) -> mujoco.MjModel:
    """The native model from `assets/hopper.xml`, with the upper rest-length limit optionally replaced."""
    model = mujoco.MjModel.from_xml_path(str(MODEL_PATH))
    if rest_length_max is not None:
        start = model.key("drop").act.max()
        if rest_length_max < start:
            raise ValueError(
                f"rest_length_max: {rest_length_max} is below the starting rest length {start:.5f}"
            )
        model.actuator_actrange[:, 1] = rest_length_max
    return model


def quat_to_mat(quat: jax.Array, xp: Any = jnp) -> jax.Array:
    """Rotation matrix of a unit quaternion (w, x, y, z); `xp` is jax.numpy or numpy."""
    w, x, y, z = quat
    return xp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


class HopperPhysics:
    """What every task shares, on the native model: the body's observation, the tilt limits, the
    action's meaning and the seeded start, as functions of (qpos, qvel, act) written once for
    jax.numpy and numpy (`xp`), so that the MJX environment and the native float64 engine
    (`hopper_mjx.native`) compute the same quantities; and the task on top (`task`,
    `hopper_mjx.tasks`), whose functions take this object. Starts no JAX backend."""

    def __init__(self, params: EnvParams = EnvParams()):
        params.validate()
        self.params = params
        self.mj_model = load_model(params.rest_length_max)
        m = self.mj_model
        self.dt = float(m.opt.timestep)
        self.action_repeat = control_period_steps(params.control_frequency_hz, self.dt)
        key = m.key("drop")
        self.qpos0, self.act0 = key.qpos.copy(), key.act.copy()
        self.frame_body = m.body("frame").id
        self._leg = m.body("leg").id
        self.frame_qadr = int(m.jnt_qposadr[m.body_jntadr[self.frame_body]])
        self.leg_qadr = int(m.jnt_qposadr[m.body_jntadr[self._leg]])
        self._frame_vadr = int(m.jnt_dofadr[m.body_jntadr[self.frame_body]])
        self._leg_vadr = int(m.jnt_dofadr[m.body_jntadr[self._leg]])
        sites = [m.site(name) for name in NODE_SITES]
        self._node_on_leg = np.array([int(s.bodyid[0]) == self._leg for s in sites])
        self._node_local = np.stack([s.pos for s in sites])
        self._frame_ipos = m.body_ipos[self.frame_body].copy()
        self.rest_range = m.actuator_actrange.copy()
        foot = m.site("n4")
        self._foot_local, self.foot_radius = foot.pos.copy(), float(m.geom("n4").size[0])
        foot_gap0 = key.qpos[self.leg_qadr + 2] + foot.pos[2] - self.foot_radius
        self._centre_offset = float(key.qpos[self.leg_qadr + 2] - foot_gap0)
        self._cos_leg_limit = math.cos(math.radians(params.leg_tilt_limit_deg))
        self._sin_frame_limit = math.sin(math.radians(params.frame_tilt_limit_deg))
        self.task = make_task(params.task, self.action_repeat * self.dt)

    @property
    def observation_size(self) -> int:
        """The body's observations and the task's."""
        return OBS_SIZE + self.task.observation_size

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    def interface(self) -> dict[str, Any]:
        """What another simulator needs to run a policy of this task, in words and numbers: the
        observation's order, units and axes, the action's meaning and limits, and the control rate.
        Stored in every policy file (`hopper_mjx.policy`)."""
        p, m = self.params, self.mj_model
        axes = (
            "heading axes: world axes turned by minus the frame's yaw (atan2 of the frame x axis's world "
            "y and x components) about the vertical"
            if p.observation_frame == "heading"
            else "world axes"
        )
        names = [f"rest_length_{c}" for c in CABLES]
        names += [f"{kind}_{n}_{a}" for kind in ("position", "velocity") for n in NODE_SITES for a in "xyz"]
        task = self.task.interface()
        names += task["observation"]
        if p.action_meaning == "target":
            meaning = (
                "target rest length of each cable = reference_rest_length_m + action, clamped to the range"
            )
        else:
            meaning = (
                "change of each cable's target rest length this control step: target = current rest "
                "length + clip(action, -change_limit_m, +change_limit_m), clamped to the range"
            )
        cables = {}
        for name in CABLES:
            adr = int(m.tendon_adr[m.tendon(name).id])
            cables[name] = [m.site(int(m.wrap_objid[adr + j])).name for j in range(2)]
        return {
            "observation": {
                "order": names,
                "units": "m, m/s" + ("; the task's: see task" if task["observation"] else ""),
                "positions": "node positions minus the frame's centre of mass, " + axes,
                "velocities": "node velocities in the world frame, expressed in the " + axes,
                "frame": p.observation_frame,
                "nodes": "n0..n3 frame corners at local (+x+y), (-x+y), (-x-y), (+x-y); n4 foot; n5 leg top",
            },
            "action": {
                "meaning": p.action_meaning,
                "description": meaning + "; the motor moves the rest length toward the target at up to "
                "motor_speed_m_per_s; between decisions the target is held",
                "cables": cables,
                "reference_rest_length_m": self.act0.tolist(),
                "rest_length_range_m": self.rest_range[0].tolist(),
                "change_limit_m": p.action_limit,
                "motor_speed_m_per_s": float(m.actuator_ctrlrange[0, 1]),
            },
            "task": task,
            "control_frequency_hz": p.control_frequency_hz,
            "timestep_s": self.dt,
            "policy": "action = action_scale * weights @ ((observation - mean) / std)",
            "model": "assets/hopper.xml",
        }

    def _bodies(self, qpos: jax.Array, qvel: jax.Array, xp: Any = jnp):
        """(origin, rotation, linear velocity, angular velocity world) of frame and leg, from qpos/qvel.

        Computed from the state itself rather than from `mjx.Data.xpos`, which after `mjx.step` still
        holds the kinematics of the step's start.
        """
        out = []
        for qadr, vadr in ((self.frame_qadr, self._frame_vadr), (self.leg_qadr, self._leg_vadr)):
            rot = quat_to_mat(qpos[qadr + 3 : qadr + 7], xp)
            out.append((qpos[qadr : qadr + 3], rot, qvel[vadr : vadr + 3], rot @ qvel[vadr + 3 : vadr + 6]))
        return out

    def observation(self, qpos: jax.Array, qvel: jax.Array, act: jax.Array, xp: Any = jnp) -> jax.Array:
        """The 44 observations (module docstring) of one state."""
        (fp, fr, fv, fw), (lp, lr, lv, lw) = self._bodies(qpos, qvel, xp)
        on_leg = self._node_on_leg[:, None]
        offset = xp.where(on_leg, self._node_local @ lr.T, self._node_local @ fr.T)
        pos = xp.where(on_leg, lp, fp) + offset
        vel = xp.where(on_leg, lv + xp.cross(lw, offset), fv + xp.cross(fw, offset))
        rel = pos - (fp + fr @ self._frame_ipos)
        if self.params.observation_frame == "heading":
            yaw = xp.arctan2(fr[1, 0], fr[0, 0])  # of the frame's x axis, projected on the floor
            c, s = xp.cos(yaw), xp.sin(yaw)
            unturn = xp.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # turns by -yaw
            rel, vel = rel @ unturn.T, vel @ unturn.T
        return xp.concatenate([act, rel.ravel(), vel.ravel()])

    def bottom_and_top_cables(self) -> np.ndarray:
        """(2, 8) masks of the cables from the foot n4 (bottom) and from the leg's top n5 (top), read
        from the tendons' sites: the two symmetric channels of a vertical bounce or hop."""
        cables = self.interface()["action"]["cables"].values()
        mix = np.array([[end in sites for sites in cables] for end in ("n4", "n5")], float)
        if not np.all(mix.sum(0) == 1.0):
            raise ValueError(f"a cable is neither a bottom nor a top cable: {list(cables)}")
        return mix

    def foot(self, qpos: jax.Array, xp: Any = jnp) -> jax.Array:
        """World position of the foot node (n4), the centre of its cap, for states `qpos` (leading
        axes); its clearance above the floor is z - `foot_radius`."""
        rot = quat_to_mat(xp.moveaxis(qpos[..., self.leg_qadr + 3 : self.leg_qadr + 7], -1, 0), xp)
        offset = xp.tensordot(self._foot_local, rot, axes=([0], [1]))
        return qpos[..., self.leg_qadr : self.leg_qadr + 3] + xp.moveaxis(offset, 0, -1)

    def clearance(self, qpos: jax.Array, xp: Any = jnp) -> jax.Array:
        """Height (m) of the foot cap's lowest point above the floor, for states `qpos` (leading axes)."""
        return self.foot(qpos, xp)[..., 2] - self.foot_radius

    def yaw(self, qpos: jax.Array, xp: Any = jnp) -> jax.Array:
        """The frame's yaw (radians) for states `qpos` (leading axes), as in `angles`."""
        w, x, y, z = (qpos[..., self.frame_qadr + i] for i in range(3, 7))
        return xp.arctan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))

    def angles(self, qpos: jax.Array, xp: Any = jnp) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(leg tilt from vertical, largest frame-edge elevation, frame yaw), radians. The leg's tilt is
        2 asin |(x, y)| of its quaternion rather than arccos of the float32 cosine, which cannot resolve
        tilts below 0.03 deg, the size a settled stance reaches."""
        leg = qpos[self.leg_qadr + 3 : self.leg_qadr + 7]
        w, x, y, z = qpos[self.frame_qadr + 3 : self.frame_qadr + 7]
        tilt = 2.0 * xp.arcsin(xp.minimum(xp.linalg.norm(leg[1:3]) / xp.linalg.norm(leg), 1.0))
        elevation = xp.arcsin(xp.clip(self._frame_edge(qpos, xp), 0.0, 1.0))
        return tilt, elevation, xp.arctan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))

    def _frame_edge(self, qpos: jax.Array, xp: Any) -> jax.Array:
        """Sine of the larger frame-edge elevation: the zx and zy entries of the frame's rotation."""
        w, x, y, z = (qpos[..., self.frame_qadr + i] for i in range(3, 7))
        return xp.maximum(xp.abs(2 * (x * z - w * y)), xp.abs(2 * (y * z + w * x)))

    def upright(self, qpos: jax.Array, xp: Any = jnp) -> jax.Array:
        """Within both tilt limits: the leg's axis (its rotation's zz entry, 1 - 2(x^2 + y^2)) and both
        frame edges (the zx and zy entries), read off the quaternions directly. Like `sane` and
        `target`, it also takes a batch of states (leading axes)."""
        x, y = qpos[..., self.leg_qadr + 4], qpos[..., self.leg_qadr + 5]
        leg_ok = 1 - 2 * (x * x + y * y) >= self._cos_leg_limit
        return leg_ok & (self._frame_edge(qpos, xp) <= self._sin_frame_limit)

    def sane(self, qpos: jax.Array, qvel: jax.Array, xp: Any = jnp) -> jax.Array:
        """False once the simulation has blown up (NaN compares False, so it fails too)."""
        return xp.all(xp.isfinite(qpos), axis=-1) & xp.all(xp.abs(qvel) <= self.params.max_speed, axis=-1)

    def standing_natively(self, d: mujoco.MjData) -> bool:
        """The termination test after a native `mj_step`: sane and upright, and not reset by MuJoCo
        for a diverged acceleration (the reset state would look upright)."""
        diverged = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0
        return not diverged and bool(self.sane(d.qpos, d.qvel, np) and self.upright(d.qpos, np))

    def target(self, act: jax.Array, action: jax.Array, xp: Any = jnp) -> jax.Array:
        """The rest-length targets an action sets from rest lengths `act` (module docstring)."""
        if self.params.action_meaning == "change":
            limit = self.params.action_limit
            target = act + xp.clip(action, -limit, limit)
        else:
            target = self.act0 + action
        return xp.clip(target, self.rest_range[:, 0], self.rest_range[:, 1])

    def action_for_target(self, act: jax.Array, target: jax.Array) -> jax.Array:
        """The action that sets `target` (before clamping) from rest lengths `act`: how a controller that
        thinks in targets, or one that holds its last target between decisions, speaks this action."""
        return target - (act if self.params.action_meaning == "change" else self.act0)

    def start(self, rng: jax.Array, conditions: Conditions) -> tuple[jax.Array, jax.Array]:
        """(qpos, qvel), float32, of a drop under `conditions` with a seeded tilt and rotation rate.

        `conditions.perturbation_scale` multiplies both the drawn tilt and rate (so their bounds), for
        measuring how large a start a controller recovers from; 1 is the task's start, bit for bit.
        Drawn with jax.random on jax.numpy alone (no MJX model), so that every engine (MJX, native
        MuJoCo, the Gymnasium environment) starts the episode of a key from the very same state.
        """
        p, c = self.params, conditions
        k_axis, k_tilt, k_rate_axis, k_rate = jax.random.split(rng, 4)
        phi = jax.random.uniform(k_axis, (), minval=0.0, maxval=2 * jnp.pi)
        tilt = c.perturbation_scale * jax.random.uniform(k_tilt, (), maxval=math.radians(p.start_tilt_deg))
        quat = jnp.array(
            [jnp.cos(tilt / 2), jnp.sin(tilt / 2) * jnp.cos(phi), jnp.sin(tilt / 2) * jnp.sin(phi), 0.0]
        )
        psi = jax.random.uniform(k_rate_axis, (), minval=0.0, maxval=2 * jnp.pi)
        rate = c.perturbation_scale * jax.random.uniform(k_rate, (), maxval=p.start_ang_vel)
        omega_world = rate * jnp.array([jnp.cos(psi), jnp.sin(psi), 0.0])
        omega_local = quat_to_mat(quat).T @ omega_world
        qpos = jnp.asarray(self.qpos0, dtype=jnp.float32)
        qvel = jnp.zeros(self.mj_model.nv, dtype=jnp.float32)
        for qadr, vadr in ((self.frame_qadr, self._frame_vadr), (self.leg_qadr, self._leg_vadr)):
            qpos = qpos.at[qadr + 2].set(jnp.asarray(c.drop_height, jnp.float32) + self._centre_offset)
            qpos = qpos.at[qadr + 3 : qadr + 7].set(quat)
            qvel = qvel.at[vadr + 3 : vadr + 6].set(omega_local)
        return qpos, qvel


class HopperEnv(HopperPhysics):
    """Batchable hopper task on MJX. Construct once; `reset` and `step` are pure and jittable.

    Each state carries its episode's `Conditions` (`hopper_mjx.conditions`), which `step` applies:
    the control hold, the push, the sensor noise and latency, and, if `vary_parameters`, the
    parameter scales. Without it the model stays the compiled constant it was before conditions
    existed and the scales are ignored: batching the model per row costs about a quarter more per
    MJX step (0.146 s against 0.118 s for 100 steps of 64 rows, measured; nearly all of it the
    masses), and it changes how XLA vectorises the physics, so float32 results of the task's own
    runs would change in their last bits.

    `solver_tolerance` and `solver_ls_iterations` replace the MJCF's Newton `tolerance` and
    `ls_iterations` in this environment's MJX model (None: as written), for ARS's perturbed rollouts
    (`ARSConfig.rollout_solver_tolerance`); what a run reports is evaluated on the model as written."""

    def __init__(
        self,
        params: EnvParams = EnvParams(),
        vary_parameters: bool = False,
        solver_tolerance: float | None = None,
        solver_ls_iterations: int | None = None,
    ):
        super().__init__(params)
        self.vary_parameters = vary_parameters
        if solver_tolerance is not None:
            self.mj_model.opt.tolerance = solver_tolerance
        if solver_ls_iterations is not None:
            self.mj_model.opt.ls_iterations = solver_ls_iterations
        # On this process's own device: in a multi-process run jax.devices()[0] may belong to another.
        device = jax.local_devices()[0]
        self.model = mjx.put_model(self.mj_model, device=device)
        self._act0 = jnp.asarray(self.act0, dtype=jnp.float32)
        self._data0 = mjx.make_data(self.model, device=device)
        # `step` for batched programs (hopper_mjx.rollout): Python traces MJX's step once per process
        # and every program and batch size batches that trace, instead of tracing it again under each
        # vmap (a paper.json iteration traced in 6 s instead of 12). `inline` keeps the compiled
        # programs as they were: as a nested call, the iterations ran 20-50% slower (measured).
        self.traced_step = jax.jit(self.step, inline=True)

    def nominal(self) -> Conditions:
        """One episode's conditions as the task is written."""
        return Conditions.nominal(self.params.drop_height)

    def observe(self, data: mjx.Data) -> jax.Array:
        """The body's 44 observations, true (without latency and noise)."""
        return self.observation(data.qpos, data.qvel, data.act)

    def tilts(self, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """(leg tilt from vertical, largest frame-edge elevation), both in radians (see `angles`)."""
        leg, frame, _ = self.angles(data.qpos)
        return leg, frame

    def model_for(self, conditions: Conditions) -> mjx.Model:
        """The MJX model under one episode's parameter scales (under `vmap`, one per row); the
        compiled model itself without `vary_parameters`."""
        if not self.vary_parameters:
            return self.model
        return self.model.replace(**scaled_fields(self.mj_model, conditions, jnp))

    def reset(self, rng: jax.Array, conditions: Conditions | None = None) -> State:
        """A drop under `conditions` (default: the task's own) from the seeded start (`start`).
        The noise stream is drawn from `rng` folded, so the start itself does not depend on it."""
        c = self.nominal() if conditions is None else conditions
        qpos, qvel = self.start(rng, c)
        data = self._data0.replace(qpos=qpos, qvel=qvel, act=self._act0, ctrl=jnp.zeros_like(self._act0))
        history = jnp.broadcast_to(self.observe(data), (MAX_LATENCY_STEPS + 1, OBS_SIZE))
        noise_rng, k_noise = jax.random.split(jax.random.fold_in(rng, 1))
        if jax.dtypes.issubdtype(noise_rng.dtype, jax.dtypes.prng_key):  # a typed key: keep its raw bits,
            noise_rng = jax.random.key_data(noise_rng)  # so that a State stays a tree of plain arrays
        zero = jnp.zeros((), jnp.float32)
        task = self.task.init(self, qpos, self._uniforms(jax.random.fold_in(rng, 2)), c.command)
        return State(
            data=data,
            obs=self._policy_input(self._sensed(history, c, k_noise), task),
            reward=zero,
            done=jnp.zeros((), bool),
            target=self._act0,
            steps=jnp.zeros((), jnp.int32),
            diverged=jnp.zeros((), bool),
            conditions=c,
            history=history,
            rng=noise_rng,
            task=task,
        )

    def _uniforms(self, key: jax.Array) -> jax.Array:
        """The uniforms a task draws its next command from (none for standing)."""
        return jax.random.uniform(key, (self.task.draws,))

    def _policy_input(self, sensed: jax.Array, task: Any) -> jax.Array:
        """What the policy reads: the body's observation as sensed, then the task's own, exact."""
        if not self.task.observation_size:
            return sensed
        return jnp.concatenate([sensed, self.task.observation(task)])

    def _sensed(self, history: jax.Array, c: Conditions, key: jax.Array) -> jax.Array:
        """What the policy reads: the observation of `latency_steps` control steps ago, plus noise."""
        noise = c.noise_scale() * jax.random.normal(key, (OBS_SIZE,))
        return history[c.latency_steps] + noise

    def step(self, state: State, action: jax.Array) -> State:
        """Advance one control step (`action_repeat` simulation steps). A done state stays as it is.

        The action sets a new target only on every `hold`-th control step of the episode (a decision);
        between decisions the target is held, as an environment at 1 / hold of the rate would hold it,
        and the action is not read."""
        action = jnp.asarray(action)
        if action.shape != (ACTION_SIZE,):
            raise ValueError(f"action must have shape ({ACTION_SIZE},), got {action.shape}")
        c = state.conditions
        model = self.model_for(c)
        decide = state.steps % (c.hold * self.action_repeat) == 0
        action_ok = jnp.all(jnp.isfinite(action)) | ~decide
        act = state.data.act
        target = jnp.where(decide & action_ok, self.target(act, action), state.target)

        def sim_step(carry, _):
            data, alive, diverged, steps = carry
            pushing = (steps >= c.push_start_step) & (steps < c.push_end_step)
            force = data.xfrc_applied.at[self.frame_body, :3].set(jnp.where(pushing, c.push_force, 0.0))
            data = mjx.step(model, data.replace(ctrl=(target - data.act) / self.dt, xfrc_applied=force))
            sane = self.sane(data.qpos, data.qvel)
            diverged = diverged | (alive & ~sane)
            alive = alive & sane & self.upright(data.qpos)
            steps = steps + alive.astype(jnp.int32)
            alive = alive & (steps < jnp.minimum(self.params.horizon_steps, c.end_step))
            return (data, alive, diverged, steps), None

        alive0 = ~state.done & action_ok
        diverged0 = state.diverged | (~state.done & ~action_ok)
        (data, alive, diverged, steps), _ = jax.lax.scan(
            sim_step, (state.data, alive0, diverged0, state.steps), None, length=self.action_repeat
        )
        true_obs = self.observe(data)
        history = jnp.concatenate(
            [jnp.where(jnp.isfinite(true_obs), true_obs, 0.0)[None], state.history[:-1]]
        )
        rng, key = jax.random.split(state.rng)
        standing = alive | (steps >= jnp.minimum(self.params.horizon_steps, c.end_step))
        uniforms = self._uniforms(jax.random.fold_in(key, 1))
        task, reward = self.task.step(
            self, state.task, data.qpos, steps - state.steps, standing, uniforms, c.command
        )
        new = State(
            data=data,
            obs=self._policy_input(self._sensed(history, c, key), task),
            reward=reward,
            done=~alive,
            target=target,
            steps=steps,
            diverged=diverged,
            conditions=c,
            history=history,
            rng=rng,
            task=task,
        )
        kept = jax.tree_util.tree_map(lambda old, nxt: jnp.where(state.done, old, nxt), state, new)
        return dataclasses.replace(kept, reward=jnp.where(state.done, 0.0, new.reward))
