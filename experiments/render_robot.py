"""Render the README picture of the hopper: standing, falling, and at touchdown, side by side.

The poses come from native MuJoCo (float64, open loop, motors still) on the model in `assets/hopper.xml`:
  standing   foot set on the floor, symmetric, then 1 s to settle under the 120 N cable pretension;
  falling    a 1 m drop tilted by 3 deg, 0.1 m before the foot lands, camera fixed on the floor so the gap
             shows;
  touchdown  the same drop at its deepest compression (lowest frame), where the frame has slid down the
             leg and the bottom cables carry the landing.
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
    """(qpos, act, foot gap) of the standing, falling and touchdown poses, one row each."""
    key_z = float(model.key("drop").qpos[2])
    stand = _start(model, key_z - 1.0, 0.0)
    for _ in range(1000):
        mujoco.mj_step(model, stand)
    mujoco.mj_fwdPosition(model, stand)

    drop = _start(model, key_z, FALL_TILT_DEG)
    frame_z = model.jnt_qposadr[model.body_jntadr[model.body("frame").id]] + 2
    falling, deepest = None, None
    for _ in range(1000):
        mujoco.mj_step(model, drop)
        mujoco.mj_fwdPosition(model, drop)
        if falling is None and _foot_gap(model, drop) < FALL_GAP:
            falling = (drop.qpos.copy(), drop.act.copy(), _foot_gap(model, drop))
        if falling is not None and (deepest is None or drop.qpos[frame_z] < deepest[0][frame_z]):
            deepest = (drop.qpos.copy(), drop.act.copy(), _foot_gap(model, drop))
    if falling is None or deepest is None:
        raise RuntimeError("the drop did not reach the floor within 1 s")
    rows = [(stand.qpos.copy(), stand.act.copy(), _foot_gap(model, stand)), falling, deepest]
    return tuple(np.array(column) for column in zip(*rows, strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/hopper.png"))
    args = parser.parse_args()

    model = load_model()
    qpos, act, gaps = poses(model)
    tracked = Camera()
    panels = render_frames(model, qpos[[0, 2]], act[[0, 2]], camera=tracked, width=PANEL, height=PANEL)
    floor_view = Camera(lookat=(float(qpos[1, 0]), float(qpos[1, 1]), 0.13))
    panels.insert(
        1, render_frames(model, qpos[[1]], act[[1]], camera=floor_view, width=PANEL, height=PANEL)[0]
    )
    titles = (
        "standing (foot on the floor)",
        f"falling: foot {gaps[1]:.2f} m up, {FALL_TILT_DEG:g} deg tilt",
        "touchdown: frame at its lowest; slack cables faded",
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
        f"wrote {args.out}: foot gaps standing / falling / touchdown = "
        + " / ".join(f"{g:+.4f} m" for g in gaps)
    )


if __name__ == "__main__":
    main()
