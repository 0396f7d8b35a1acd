"""Headless pictures of the hopper with MuJoCo's offscreen OpenGL renderer.

MuJoCo picks the OpenGL backend of `mujoco.Renderer` from MUJOCO_GL once, when `mujoco` is first
imported, and its default (GLFW) needs a display. `import hopper_mjx.render` runs the package's
`__init__`, which imports `hopper_mjx.env` and with it `mujoco`, before this module's first line, so no
setting made here reaches that choice. This module therefore creates its GL context itself, of the
backend MUJOCO_GL names when `render_frames` runs (EGL unless the caller chose another), and drives the
`mjr_*` renderer directly rather than through `mujoco.Renderer`.

The robot is small (0.2 m tall, rods of 2 mm radius, cables 1.5 mm wide): at a useful camera distance the
rods and cables are a pixel or two wide. `widen` thickens them in the rendered scene only; the model's
geometry, and so the physics, are untouched.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from collections.abc import Sequence
from pathlib import Path

# The one place the default lives: `_gl_context` reads it, and child processes inherit it, so their own
# first `import mujoco` picks EGL as well.
os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib.image
import mujoco
import numpy as np

SLACK_RGBA = (0.6, 0.6, 0.6, 0.35)
# The model has no skybox, so MuJoCo leaves the sky black, which swallows the dark node caps.
SKY_RGB = (225, 232, 240)


@dataclasses.dataclass(frozen=True)
class Camera:
    """A free camera that looks at the hopper from the side.

    `azimuth` 90 deg looks along +y; a few degrees off it, every cable and frame edge gets a line of its
    own instead of hiding behind its twin. A slight downward `elevation` shows the floor.
    `lookat` None re-centres on the robot's node centroid every frame, so a falling or drifting hopper
    stays in view; a fixed point instead shows motion against the floor (how high a drop still is).
    """

    distance: float = 0.6
    azimuth: float = 105.0
    elevation: float = -12.0
    lookat: tuple[float, float, float] | None = None


def _gl_context(width: int, height: int):
    """An offscreen GL context of the backend MUJOCO_GL names (see the module docstring for why here)."""
    backend = os.environ["MUJOCO_GL"].lower()
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        from mujoco.glfw import GLContext
    return GLContext(width, height)


def _restyle(mj_model: mujoco.MjModel, data: mujoco.MjData, scene: mujoco.MjvScene, widen: float) -> None:
    """Thicken rods and cables in the scene, and fade cables that are slack (length below rest length).

    Without given rest lengths `data.act` is zero, so no cable counts as slack.
    """
    rest = {
        int(mj_model.actuator_trnid[a, 0]): data.act[a]
        for a in range(mj_model.nu)
        if mj_model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_TENDON
    }
    for geom in scene.geoms[: scene.ngeom]:
        if geom.objtype == mujoco.mjtObj.mjOBJ_TENDON:
            geom.size[:2] *= widen
            if data.ten_length[geom.objid] < rest.get(geom.objid, -np.inf):
                geom.rgba[:] = SLACK_RGBA
        elif geom.objtype == mujoco.mjtObj.mjOBJ_GEOM and geom.type == mujoco.mjtGeom.mjGEOM_CAPSULE:
            geom.size[:2] *= widen


def render_frames(
    mj_model: mujoco.MjModel,
    qpos_seq: Sequence[np.ndarray] | np.ndarray,
    act_seq: Sequence[np.ndarray] | np.ndarray | None = None,
    *,
    camera: Camera = Camera(),
    width: int = 640,
    height: int = 480,
    widen: float = 2.0,
    sky: tuple[int, int, int] | None = SKY_RGB,
) -> list[np.ndarray]:
    """One RGB uint8 image (height x width x 3) per qpos.

    `act_seq` (cable rest lengths, one row per qpos) is optional because poses alone fix the geometry;
    given, it lets slack cables be drawn faded, which shows at a glance which cables carry load.
    `width` and `height` are bounded by the model's offscreen buffer (`<visual><global offwidth=...>`).
    `sky` paints the pixels nothing was drawn on (depth at the far plane); None keeps MuJoCo's black.
    """
    qpos_seq = np.asarray(qpos_seq, dtype=float)
    if qpos_seq.ndim != 2 or qpos_seq.shape[1] != mj_model.nq:
        raise ValueError(f"qpos_seq must have shape (frames, {mj_model.nq}), got {qpos_seq.shape}")
    if act_seq is not None:
        act_seq = np.asarray(act_seq, dtype=float)
        if act_seq.shape != (len(qpos_seq), mj_model.na):
            raise ValueError(f"act_seq must have shape ({len(qpos_seq)}, {mj_model.na}), got {act_seq.shape}")
    offscreen = (mj_model.vis.global_.offwidth, mj_model.vis.global_.offheight)
    if width > offscreen[0] or height > offscreen[1]:
        raise ValueError(
            f"{width}x{height} exceeds the model's offscreen buffer {offscreen[0]}x{offscreen[1]}"
        )

    data = mujoco.MjData(mj_model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = camera.distance, camera.azimuth, camera.elevation
    option = mujoco.MjvOption()
    scene = mujoco.MjvScene(mj_model, maxgeom=1000)
    rect = mujoco.MjrRect(0, 0, width, height)
    pixels = np.empty((height, width, 3), dtype=np.uint8)
    depth = np.empty((height, width), dtype=np.float32)

    gl = _gl_context(width, height)
    gl.make_current()
    context = mujoco.MjrContext(mj_model, mujoco.mjtFontScale.mjFONTSCALE_100)
    try:
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, context)
        frames = []
        for i, qpos in enumerate(qpos_seq):
            data.qpos[:] = qpos
            if act_seq is not None:
                data.act[:] = act_seq[i]
            mujoco.mj_fwdPosition(mj_model, data)
            # The node centroid is the middle of the drawing; the centre of mass sits low on the leg.
            cam.lookat[:] = data.site_xpos.mean(axis=0) if camera.lookat is None else camera.lookat
            mujoco.mjv_updateScene(mj_model, data, option, None, cam, mujoco.mjtCatBit.mjCAT_ALL, scene)
            _restyle(mj_model, data, scene, widen)
            mujoco.mjr_render(rect, scene, context)
            mujoco.mjr_readPixels(pixels, depth, rect, context)
            if sky is not None:
                pixels[depth >= 1.0] = sky
            frames.append(np.flipud(pixels).copy())
    finally:
        context.free()
        gl.free()
    return frames


def save_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an RGB uint8 image, creating the folder; returns the path for logging."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(path, image)
    return path


def save_mp4(path: str | Path, images: Sequence[np.ndarray], fps: float) -> Path:
    """Write RGB uint8 images of one size as an H.264 MP4 (the ffmpeg that imageio-ffmpeg ships), which
    every browser, slide deck and paper supplement plays; returns the path."""
    import imageio_ffmpeg

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    height, width, _ = images[0].shape
    writer = imageio_ffmpeg.write_frames(str(path), (width, height), fps=fps, macro_block_size=1)
    with warnings.catch_warnings():
        # subprocess forks and at once execs ffmpeg: JAX's warning about forking its threads is moot.
        warnings.filterwarnings("ignore", "os.fork", RuntimeWarning)
        writer.send(None)
    for image in images:
        writer.send(np.ascontiguousarray(image, dtype=np.uint8))
    writer.close()
    return path
