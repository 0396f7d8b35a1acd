"""How the upper rest-length limit and the LQR's operating point change what a balance controller survives.

Prints seconds standing (native MuJoCo, 1 kHz control, 20 s horizon, the env's termination limits) for
stance starts and drops with a start rotation rate, under the LQR of `hopper_mjx.lqr` designed for each
(rest_length_max, operating rest length) pair, plus the motors held still as the no-control reference.
Every episode starts at the keyframe's rest lengths (0.0824745 m, 120 N pretension), whatever the limit.
A stance start is the standing equilibrium at those rest lengths (foot on the floor, frame sagged, at
rest); a drop is the env's (both links upright, the foot's lowest point at the given height).

The rotation axis is horizontal. The square frame makes any axis equivalent to one between 0 and 45 deg
from a frame side, so 0, 22.5 and 45 deg span all of them; a start without rotation has no axis and is
run once. Run: .venv/bin/python benchmarks/lqr_rest_length.py (6.6 min of one core here, beside
a training run).
"""

from __future__ import annotations

import math
import time

import mujoco
import numpy as np

from hopper_mjx.env import EnvParams, HopperPhysics
from hopper_mjx.lqr import design_lqr, free_joints, rollout_native, standing_equilibrium

AUTHORS_MAX = 0.0824745  # the starting rest length: the authors' motors could only shorten
RATE_AXES_DEG = (0.0, 22.5, 45.0)
STANCE_RATES = (0.05, 0.2, 0.5, 1.0, 1.5)
DROPS = tuple((h, r) for h in (0.1, 0.3, 1.0) for r in (0.0, 0.05, 0.2))
# (rest_length_max, operating rest length of the LQR, or None for the motors held still)
COLUMNS = (
    (AUTHORS_MAX, None),
    (AUTHORS_MAX, AUTHORS_MAX),
    (AUTHORS_MAX, 0.075),
    (0.1025, AUTHORS_MAX),
    (0.1225, AUTHORS_MAX),
)


def start_velocity(model: mujoco.MjModel, rate: float, axis_deg: float) -> np.ndarray:
    """Both links spinning at `rate` about a horizontal axis, as `HopperEnv.reset` starts them.

    The start orientations here are upright, so the body-frame angular velocity equals the world one.
    """
    qvel = np.zeros(model.nv)
    omega = rate * np.array([math.cos(math.radians(axis_deg)), math.sin(math.radians(axis_deg)), 0.0])
    for _, vadr in free_joints(model):
        qvel[vadr + 3 : vadr + 6] = omega
    return qvel


def drop_position(model: mujoco.MjModel, height: float) -> np.ndarray:
    """The keyframe pose lifted so the foot's lowest point is `height` above the floor (the env's drop)."""
    qpos = model.key("drop").qpos.copy()
    foot = model.site("n4").pos[2] - model.geom("n4").size[0]
    for qadr, _ in free_joints(model):
        qpos[qadr + 2] = height - foot
    return qpos


def main() -> None:
    t0 = time.perf_counter()
    rows = [(f"stance, {r:g} rad/s", None, r) for r in STANCE_RATES]
    rows += [(f"drop {h:g} m, {r:g} rad/s", h, r) for h, r in DROPS]
    table = {}
    for rest_max, op in COLUMNS:
        task = HopperPhysics(EnvParams(rest_length_max=rest_max))
        model = task.mj_model
        act0 = model.key("drop").act.copy()
        controller = None if op is None else design_lqr(model, op)
        stance = standing_equilibrium(model, act0)
        for name, height, rate in rows:
            qpos = stance if height is None else drop_position(model, height)
            axes = RATE_AXES_DEG if rate > 0.0 else RATE_AXES_DEG[:1]
            steps = [
                rollout_native(task, controller, qpos, start_velocity(model, rate, a), act0) for a in axes
            ]
            table[name, rest_max, op] = np.array(steps) * model.opt.timestep

    headers = [f"max {m:.4f} " + ("held" if op is None else f"LQR@{op:.4f}") for m, op in COLUMNS]
    lines = [("start", headers)]
    for name, _, _ in rows:
        lines.append((name, [" ".join(f"{s:4.1f}" for s in table[name, m, op]) for m, op in COLUMNS]))
    groups = {"stance starts": [n for n, h, _ in rows if h is None]}
    groups["drops"] = [n for n, h, _ in rows if h is not None]
    for label, names in groups.items():
        cells = []
        for m, op in COLUMNS:
            times = np.concatenate([table[n, m, op] for n in names])
            cells.append(f"{np.sum(times >= 20.0)}/{times.size} full, mean {times.mean():.1f}")
        lines.append((label, cells))
    width = max(len(c) for _, cells in lines for c in cells)
    print("seconds standing (20 s horizon) per start-rate axis 0 / 22.5 / 45 deg; one value: no rotation")
    for name, cells in lines:
        print(f"{name:<22}| " + " | ".join(f"{c:<{width}}" for c in cells).rstrip())
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
