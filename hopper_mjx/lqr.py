"""LQR about the standing equilibrium: a model-based linear baseline for the hopper.

A learned policy needs a yardstick. Linearising the model where the hopper stands and solving the
discrete Riccati equation gives the best linear feedback for that point at no training cost, so it shows
what balancing alone can achieve and how much the rest-length range (a model parameter) helps or hinders.

State, as `mujoco.mjd_transitionFD` defines it: x = [dq, qvel, act], where dq (nv) is the position
difference in tangent space (world-frame translation, body-frame rotation vector per free joint), qvel
(nv) the velocities (linear in the world frame, angular in the body frame) and act (na) the cables' rest
lengths. Input u = ctrl, the rest-length velocity (m/s), saturated at the model's ctrlrange.

Neutral modes. The plant has exact symmetries no cable can act on: the floor is the same everywhere
(horizontal translation of the whole hopper), gravity is vertical (its heading), and every cable ends on
the leg's axis, so spinning the leg about that axis changes no cable length. To first order, turning the
frame about the upright leg changes none either. These modes have eigenvalue 1 and no input, so the
Riccati equation has no stabilising solution for the full state. Scaling A and B by 0.999 hides that by
discounting the cost, which solves a slightly different problem and still feeds back on absolute position
and heading. Here the 6 directions (two horizontal shifts, two yaw angles, two yaw rates) are removed
instead: the remaining coordinates do not depend on them (checked on the linearisation, `_reduce`), so the
reduced problem is exact and the gain is zero on them. Of the horizontal positions what remains is the
frame's offset from the leg, which the cables do see.

Zero gain on yaw is not yet invariance to it: a gain built at heading 0 would read a tilt of a hopper
turned by 90 deg as a tilt of another axis and pull the wrong cables. So the controller evaluates the
state in the frame's heading and strips the leg's spin about its own axis (`_coordinates`), which makes
it exactly invariant to both symmetries, not just to first order. That matters: contact friction at the
foot spins the light leg (axial inertia 2.5e-5 kg m^2). After one measured stance start at 1 rad/s it
kept spinning at 0.15 rad/s, which in 20 s turns the leg's body axes, and with them the tilt as a plain
tangent-space gain reads it, by 170 deg.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import jax.numpy as jnp
import mujoco
import numpy as np
import scipy.linalg
import scipy.optimize

from hopper_mjx.env import HopperPhysics, State

FreeJoints = tuple[tuple[int, int], tuple[int, int]]


@dataclasses.dataclass(frozen=True)
class _Ops:
    """The scalar functions `_coordinates` needs, so one formula serves Python floats and JAX arrays.

    Natively it runs every simulation step on 24 numbers, where `math` on floats takes 7 us and the
    same formula in numpy 34 us (measured), more than a simulation step; in JAX it must trace.
    """

    atan2: Callable[[Any, Any], Any]
    sqrt: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    sin: Callable[[Any], Any]
    where: Callable[[Any, Any, Any], Any]


_FLOAT_OPS = _Ops(math.atan2, math.sqrt, math.cos, math.sin, lambda c, a, b: a if c else b)
_JAX_OPS = _Ops(jnp.arctan2, jnp.sqrt, jnp.cos, jnp.sin, jnp.where)


def _swing_twist(quat: Sequence[Any], ops: _Ops) -> tuple[Any, Any, Any]:
    """(twist angle about the body z axis, swing rotation vector x, y) of a unit quaternion (w, x, y, z).

    quat = swing * twist, the twist about the body's z axis and the swing about a level axis; the swing
    is the tilt, and is the same for quat and -quat.
    """
    w, x, y, z = quat
    a = ops.sqrt(w * w + z * z)
    ct, st = w / a, z / a
    bx, by = ct * x - st * y, st * x + ct * y
    n = ops.sqrt(bx * bx + by * by)
    # angle / n tends to 2 / a as the tilt vanishes; the guard keeps both branches finite.
    scale = ops.where(n > 1e-9, 2.0 * ops.atan2(n, a) / ops.where(n > 1e-9, n, 1.0), 2.0 / a)
    return 2.0 * ops.atan2(z, w), scale * bx, scale * by


def _coordinates(qpos: Sequence[Any], qvel: Sequence[Any], free: FreeJoints, ops: _Ops) -> list[Any]:
    """[positions, velocities] in mjd_transitionFD's layout, seen from the frame's heading, leg spin removed.

    Turning the whole hopper by the frame's heading h about the vertical makes the frame's orientation
    a pure swing; the leg's orientation becomes swing * twist(leg twist - h), and dropping that twist
    turns its body-frame angular velocity by the same angle. Near the upright equilibrium this agrees to
    first order with the tangent coordinates of the linearisation, with zero on both yaw angles.
    """
    (fq, fv), (lq, lv) = free
    heading, frx, fry = _swing_twist(qpos[fq + 3 : fq + 7], ops)
    leg_twist, lrx, lry = _swing_twist(qpos[lq + 3 : lq + 7], ops)
    ch, sh = ops.cos(heading), ops.sin(heading)
    cl, sl = ops.cos(leg_twist - heading), ops.sin(leg_twist - heading)

    def level(vx: Any, vy: Any) -> list[Any]:
        return [ch * vx + sh * vy, ch * vy - sh * vx]

    nv = len(qvel)
    out: list[Any] = [0.0] * (2 * nv)
    for qadr, vadr, (rx, ry) in ((fq, fv, (frx, fry)), (lq, lv, (lrx, lry))):
        out[vadr : vadr + 6] = [*level(qpos[qadr], qpos[qadr + 1]), qpos[qadr + 2], *level(rx, ry), 0.0]
        out[nv + vadr : nv + vadr + 3] = [*level(qvel[vadr], qvel[vadr + 1]), qvel[vadr + 2]]
    out[nv + fv + 3 : nv + fv + 6] = qvel[fv + 3 : fv + 6]
    wx, wy, wz = qvel[lv + 3 : lv + 6]
    out[nv + lv + 3 : nv + lv + 6] = [cl * wx - sl * wy, sl * wx + cl * wy, wz]
    return out


@dataclasses.dataclass(frozen=True)
class LQRController:
    """Linear feedback u = -K (x - x_eq), clipped to the motor speed, usable natively and in MJX.

    The arrays are plain numpy so a jitted function can close over the object (they become float32
    constants there) and numpy code can use it without touching JAX.
    """

    gain: np.ndarray  # (nu, 2 nv + na), zero on the neutral directions
    coords_eq: np.ndarray  # (2 nv,) `_coordinates` of the standing equilibrium
    act_eq: np.ndarray  # (na,) operating rest lengths (m)
    free_joints: FreeJoints
    speed_limit: float  # motor speed (m/s), from the model's ctrlrange

    def native_velocity(self, qpos: np.ndarray, qvel: np.ndarray, act: np.ndarray) -> np.ndarray:
        """Motor command (m/s) in float64, e.g. from a native MjData's qpos, qvel and act."""
        coords = np.array(_coordinates(qpos.tolist(), qvel.tolist(), self.free_joints, _FLOAT_OPS))
        x = np.concatenate([coords - self.coords_eq, act - self.act_eq])
        return np.clip(-self.gain @ x, -self.speed_limit, self.speed_limit)

    def velocity(self, qpos: jnp.ndarray, qvel: jnp.ndarray, act: jnp.ndarray) -> jnp.ndarray:
        """Motor command (m/s), jittable and vmappable; the same law as `native_velocity`."""
        coords = jnp.stack(
            [jnp.asarray(c, qpos.dtype) for c in _coordinates(qpos, qvel, self.free_joints, _JAX_OPS)]
        )
        x = jnp.concatenate([coords - self.coords_eq, act - self.act_eq])
        return jnp.clip(-jnp.asarray(self.gain, x.dtype) @ x, -self.speed_limit, self.speed_limit)

    def target(self, state: State, control_period: float) -> jnp.ndarray:
        """The rest-length targets that run the motors at the commanded velocity for one control period.

        The motor runs toward its target at up to the motor speed, so velocity u held for
        `control_period` seconds (env.action_repeat * env.dt) is the target rest length + u *
        control_period. The gain is designed for the 1 ms simulation step; at lower control rates it
        is applied as a zero-order hold, which the design does not account for.
        """
        act = state.data.act
        return act + self.velocity(state.data.qpos, state.data.qvel, act) * control_period


def free_joints(model: mujoco.MjModel) -> FreeJoints:
    """(qpos address, dof address) of the frame's and of the leg's free joint, in that order."""
    frame, leg = (model.body(name).jntadr[0] for name in ("frame", "leg"))
    return (
        (int(model.jnt_qposadr[frame]), int(model.jnt_dofadr[frame])),
        (int(model.jnt_qposadr[leg]), int(model.jnt_dofadr[leg])),
    )


def standing_equilibrium(model: mujoco.MjModel, rest_lengths: np.ndarray) -> np.ndarray:
    """qpos where the hopper stands still on its foot, leg vertical, with the given rest lengths.

    Solved rather than settled: an upright inverted pendulum settles only by symmetry while round-off
    tips it, and the frame's bounce on its cables decays slowly (time constant ~0.4 s). By symmetry the
    equilibrium keeps both links upright and concentric, leaving two unknowns, the frame's and the leg's
    heights, fixed by zero vertical acceleration of each at zero velocity.
    """
    rest_lengths = np.broadcast_to(np.asarray(rest_lengths, float), (model.na,))
    data = mujoco.MjData(model)
    (fq, fv), (lq, lv) = free_joints(model)
    qpos = model.key("drop").qpos.copy()
    foot = model.site("n4").pos[2] - model.geom("n4").size[0]
    # Start with the foot cap 0.1 mm deep: at exactly zero distance the contact switches off and the
    # residual jumps.
    leg0 = -foot - 1e-4
    frame0 = leg0 + qpos[fq + 2] - qpos[lq + 2]

    def residual(z: np.ndarray) -> np.ndarray:
        qpos[fq + 2], qpos[lq + 2] = z
        data.qpos[:] = qpos
        data.qvel[:] = 0.0
        data.act[:] = rest_lengths
        data.ctrl[:] = 0.0
        mujoco.mj_forward(model, data)
        return np.array([data.qacc[fv + 2], data.qacc[lv + 2]])

    sol = scipy.optimize.root(residual, [frame0, leg0], tol=1e-12)
    if not sol.success or np.abs(residual(sol.x)).max() > 1e-8:
        raise RuntimeError(f"no standing equilibrium for rest lengths {rest_lengths}: {sol.message}")
    return data.qpos.copy()


def _neutral_directions(model: mujoco.MjModel) -> np.ndarray:
    """Orthonormal columns spanning the neutral modes (see the module docstring), in x coordinates."""
    nx = 2 * model.nv + model.na
    (_, fv), (_, lv) = free_joints(model)
    cols = []
    for axis in (0, 1):  # the whole hopper shifted along x or y
        c = np.zeros(nx)
        c[[fv + axis, lv + axis]] = 1.0 / math.sqrt(2.0)
        cols.append(c)
    for dof in (fv + 5, lv + 5, model.nv + fv + 5, model.nv + lv + 5):  # yaw angles and rates
        c = np.zeros(nx)
        c[dof] = 1.0
        cols.append(c)
    return np.stack(cols, axis=1)


def _reduce(a: np.ndarray, b: np.ndarray, neutral: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_r, B_r, P): the dynamics of the coordinates z = P^T x complementary to the neutral modes.

    Exact only if those coordinates ignore the neutral ones (P^T A V = 0); raise otherwise, since then
    dropping them would hide real coupling.
    """
    p = scipy.linalg.null_space(neutral.T)
    leak = np.abs(p.T @ a @ neutral).max()
    if leak > 1e-6:
        raise RuntimeError(f"neutral modes couple into the rest of the state (|P^T A V| = {leak:.2e})")
    return p.T @ a @ p, p.T @ b, p


def _without_leg_height(gain: np.ndarray, free: FreeJoints, nv: int) -> np.ndarray:
    """The gain with the frame's height and vertical speed taken relative to the leg's, and none on the leg's.

    In stance the contact pins the leg's height to within a fraction of a millimetre, so the LQR's
    feedback on it does almost nothing there (the closed loop's spectral radius is unchanged to 1e-12).
    In flight the same feedback reads the height above the stance as a huge error: for the whole fall it
    drives every bottom cable to its upper limit and every top cable to its lower one, and the hopper
    lands on a distorted frame. The stance model says nothing about flight, so the gain is made blind to
    it. Measured on the 21 drops of `benchmarks/lqr_rest_length.py` (operating point at the start rest
    lengths): episodes reaching 20 s went from 8 to 12 with rest_length_max 0.0824745 and from 9 to 11
    with 0.1225.
    """
    (_, fv), (_, lv) = free
    gain = gain.copy()
    for offset in (0, nv):  # height, then vertical speed
        gain[:, offset + lv + 2] = -gain[:, offset + fv + 2]
    return gain


def design_lqr(
    model: mujoco.MjModel,
    rest_lengths: float | np.ndarray | None = None,
    *,
    position_scale: float = 0.01,
    angle_scale: float = 0.3,
    velocity_scale: float = 0.1,
    rate_scale: float = 0.5,
    rest_length_scale: float = 0.01,
    speed_scale: float = 0.3,
) -> LQRController:
    """LQR gain about the standing equilibrium at the operating rest lengths (m; None: the start's).

    The weights follow Bryson's rule: each scale is the deviation worth one unit of cost (positions m,
    angles rad, linear m/s, angular rad/s, rest lengths m, motor speed m/s). Tilt is priced near its
    termination limit (0.3 rad against the leg's 20 deg = 0.35 rad) rather than tightly: at 0.05 rad the
    controller spends its motor speed on small tilts and loses hard starts. Measured on 36 of them
    (stance at 0.5 and 1 rad/s; drops from 0.1 m at 0.2 rad/s, 0.3 m at 0.05 and 0.2, 1 m at 0.05; 3 axes
    each; rest_length_max 0.0824745 and 0.1225), standing after 5 s: 14 at 0.05 rad, 23 to 24 at 0.15 to
    0.6 rad.
    The model is linearised with its rest-length limits lifted, so that an operating point on a limit
    (the authors' range, whose upper end is the starting rest length) still gives the two-sided response
    the Riccati equation assumes; in the plant the limits act as saturation.
    """
    free = free_joints(model)
    lin = copy.deepcopy(model)
    lin.actuator_actlimited[:] = 0
    if rest_lengths is None:
        rest_lengths = model.key("drop").act
    act_eq = np.broadcast_to(np.asarray(rest_lengths, float), (model.na,)).copy()
    qpos_eq = standing_equilibrium(lin, act_eq)
    # `_coordinates` measures rotations from the identity; the linearisation from the equilibrium.
    for qadr, _ in free:
        if not np.allclose(qpos_eq[qadr + 3 : qadr + 7], [1.0, 0.0, 0.0, 0.0]):
            raise RuntimeError("the standing equilibrium must have both links in the keyframe's orientation")

    data = mujoco.MjData(lin)
    data.qpos[:] = qpos_eq
    data.act[:] = act_eq
    mujoco.mj_forward(lin, data)
    nx = 2 * lin.nv + lin.na
    a = np.zeros((nx, nx))
    b = np.zeros((nx, lin.nu))
    mujoco.mjd_transitionFD(lin, data, 1e-6, True, a, b, None, None)

    scale = np.empty(nx)
    for _, vadr in free:
        scale[vadr : vadr + 3] = position_scale
        scale[vadr + 3 : vadr + 6] = angle_scale
        scale[lin.nv + vadr : lin.nv + vadr + 3] = velocity_scale
        scale[lin.nv + vadr + 3 : lin.nv + vadr + 6] = rate_scale
    scale[2 * lin.nv :] = rest_length_scale
    q = np.diag(scale**-2.0)
    r = np.eye(lin.nu) * speed_scale**-2.0

    a_r, b_r, p = _reduce(a, b, _neutral_directions(lin))
    s = scipy.linalg.solve_discrete_are(a_r, b_r, p.T @ q @ p, r)
    gain = np.linalg.solve(r + b_r.T @ s @ b_r, b_r.T @ s @ a_r) @ p.T
    gain = _without_leg_height(gain, free, lin.nv)
    radius = np.abs(np.linalg.eigvals(a_r - b_r @ gain @ p)).max()
    if radius >= 1.0:
        raise RuntimeError(f"the closed loop is unstable (spectral radius {radius:.6f})")
    zero = np.zeros(lin.nv)
    return LQRController(
        gain=gain,
        coords_eq=np.array(_coordinates(qpos_eq.tolist(), zero.tolist(), free, _FLOAT_OPS)),
        act_eq=act_eq,
        free_joints=free,
        speed_limit=float(model.actuator_ctrlrange[:, 1].min()),
    )


def rollout_native(
    task: HopperPhysics,
    controller: LQRController | None,
    qpos: np.ndarray,
    qvel: np.ndarray,
    act: np.ndarray,
    horizon_steps: int = 20000,
) -> int:
    """Simulation steps the hopper stays upright under `controller` (None: motors held), natively, on
    `task`'s model and ended by its termination test (`HopperPhysics.standing_natively`).

    The command is applied every step, as the env does at its default 1 kHz; the motor limit is the
    model's ctrlrange and the rest-length limit its actrange, as in the env.
    """
    model = task.mj_model
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:], data.act[:] = qpos, qvel, act
    for step in range(horizon_steps):
        if controller is not None:
            data.ctrl[:] = controller.native_velocity(data.qpos, data.qvel, data.act)
        mujoco.mj_step(model, data)
        if not task.standing_natively(data):
            return step
    return horizon_steps
