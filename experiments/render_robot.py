"""Render the README picture of the hopper: standing, falling, and just after touchdown, side by side.

The poses come from native MuJoCo (float64, open loop, motors still) on the model in `assets/hopper.xml`:
  standing   foot set on the floor, symmetric, then 1 s to settle under the 120 N cable pretension;
  falling    a 1 m drop tilted by 3 deg, 0.1 m before the foot lands, camera fixed on the floor so the gap
             shows;
  landing    the same drop 18 ms after the foot lands: the leg has stopped, the heavier frame has slid
             down it to 2 cm above the floor, the bottom cables are slack and the top ones stretched by
             0.1 m, near their 300 N cap. (A few ms later the frame's corners hit the floor.)
Slack cables (length below rest length) are drawn faded.

Usage: python experiments/render_robot.py [--out docs/hopper.png]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import mujoco
import numpy as np

from hopper_mjx.env import load_model
from hopper_mjx.render import Camera, render_frames

PANEL = 420
FALL_TILT_DEG = 3.0
FALL_GAP = 0.1
AFTER_TOUCHDOWN_STEPS = 18


def _start(model: mujoco.MjModel, centre_z: float, tilt_deg: float) -> mujoco.MjData:
    """The "drop" keyframe with both bodies moved to `centre_z` and tilted about x."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("drop").id)
    half = math.radians(tilt_deg) / 2
    for body in ("frame", "leg"):
        adr = model.jnt_qposadr[model.body_jntadr[model.body(body).id]]
        data.qpos[adr + 2] = centre_z
        data.qpos[adr + 3 : adr + 7] = (math.cos(half), math.sin(half), 0.0, 0.0)
    return data


def _foot_gap(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    return float(data.site("n4").xpos[2] - model.geom("n4").size[0])


def poses(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(qpos, act, foot gap) of the standing, falling and landing poses, one row each."""
    key_z = float(model.key("drop").qpos[2])
    stand = _start(model, key_z - 1.0, 0.0)
    for _ in range(1000):
        mujoco.mj_step(model, stand)
    mujoco.mj_fwdPosition(model, stand)
    rows = [(stand.qpos.copy(), stand.act.copy(), _foot_gap(model, stand))]

    drop = _start(model, key_z, FALL_TILT_DEG)
    landed_at = None
    for step in range(1000):
        mujoco.mj_step(model, drop)
        mujoco.mj_fwdPosition(model, drop)
        gap = _foot_gap(model, drop)
        if len(rows) == 1 and gap < FALL_GAP:
            rows.append((drop.qpos.copy(), drop.act.copy(), gap))
        if landed_at is None and gap <= 0.0:
            landed_at = step
        if landed_at is not None and step == landed_at + AFTER_TOUCHDOWN_STEPS:
            rows.append((drop.qpos.copy(), drop.act.copy(), gap))
            return tuple(np.array(column) for column in zip(*rows, strict=True))
    raise RuntimeError("the drop did not reach the floor within 1 s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/hopper.png"))
    args = parser.parse_args()

    model = load_model()
    qpos, act, gaps = poses(model)
    cameras = (
        Camera(),
        # Fixed on the floor below the robot, so the remaining gap shows.
        Camera(lookat=(float(qpos[1, 0]), float(qpos[1, 1]), 0.13)),
        Camera(),
    )
    panels = [
        render_frames(model, qpos[[i]], act[[i]], camera=camera, width=PANEL, height=PANEL)[0]
        for i, camera in enumerate(cameras)
    ]
    titles = (
        "standing (foot on the floor)",
        f"falling: foot {gaps[1]:.2f} m up, {FALL_TILT_DEG:g} deg tilt",
        f"{AFTER_TOUCHDOWN_STEPS * model.opt.timestep * 1e3:g} ms after touchdown (slack cables faded)",
    )
    fig, axes = plt.subplots(1, len(panels), figsize=(len(panels) * PANEL / 100, PANEL / 100 + 0.35), dpi=100)
    for ax, image, title in zip(axes, panels, titles, strict=True):
        ax.imshow(image)
        ax.set_title(title, fontsize=10)
        ax.axis("off")
    fig.subplots_adjust(left=0.005, right=0.995, bottom=0.005, top=0.93, wspace=0.02)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(
        f"wrote {args.out}: foot gaps standing / falling / landing = "
        + " / ".join(f"{g:+.4f} m" for g in gaps)
    )


if __name__ == "__main__":
    main()
