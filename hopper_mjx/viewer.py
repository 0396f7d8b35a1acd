"""Watching a policy on native MuJoCo: live in MuJoCo's interactive viewer, or recorded to an MP4.

Both run the episode `hopper-mjx evaluate --engine native` runs (`native.run_episodes`: the policy file's
task, observation and action meaning, deciding every `hold` control steps), from the seeded start the
evaluations draw for `seed`. The live viewer paces the simulation to real time and applies the pushes
and pulls made with the mouse (double-click a body, then Ctrl + drag), so the policy can be tried
against disturbances by hand; the episode ends when the robot falls, at the horizon, or when the
window is closed. Recording renders offscreen (`MUJOCO_GL=egl`, no display needed). A hop policy
draws its commands as in training, or holds `command` for every hop (a cell of the hop evaluation).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import mujoco
import numpy as np

from hopper_mjx.conditions import Conditions
from hopper_mjx.config import from_dict
from hopper_mjx.env import HopperEnv
from hopper_mjx.files import Outputs
from hopper_mjx.native import EpisodeSpec, NativeEvaluator, NativePolicy, run_episodes
from hopper_mjx.policy import load_policy
from hopper_mjx.render import render_frames, save_mp4
from hopper_mjx.tasks import HopTask


class LiveView:
    """`run_episodes`' `on_step` for the interactive viewer: opens it on the episode's own model and
    MjData at the first step, then syncs it every control step and waits so that simulated time keeps
    pace with the wall clock; False once the window is closed."""

    def __init__(self, launch: Callable[..., Any]):
        self.launch = launch
        self.handle: Any = None
        self.t0 = 0.0

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        if self.handle is None:
            self.handle = self.launch(model, data)
            self.t0 = time.perf_counter() - data.time
        self.handle.sync()
        ahead = data.time - (time.perf_counter() - self.t0)
        if ahead > 0:
            time.sleep(ahead)
        return bool(self.handle.is_running())

    def close(self) -> None:
        if self.handle is not None:
            self.handle.close()


class Recorder:
    """`run_episodes`' `on_step` that keeps the pose and rest lengths every `every` control steps."""

    def __init__(self, every: int):
        self.every, self.count = every, 0
        self.qpos: list[np.ndarray] = []
        self.act: list[np.ndarray] = []

    def __call__(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        if self.count % self.every == 0:
            self.qpos.append(data.qpos.copy())
            self.act.append(data.act.copy())
        self.count += 1
        return True


def watch(
    policy_path: str | Path,
    seed: int = 0,
    seconds: float | None = None,
    hold: int = 1,
    record: str | Path | None = None,
    fps: float = 50.0,
    size: tuple[int, int] = (640, 480),
    launch: Callable[..., Any] | None = None,
    command: tuple[float, float, float] | None = None,
) -> tuple[float, Path | None]:
    """Run one episode of the policy file; returns how long it stood (s) and the video written.
    `seconds` shortens the task's horizon; `record` writes the episode to that MP4 (or beside it, if
    a file hopper-mjx did not write has that name: `hopper_mjx.files.Outputs`) at `fps` frames per
    simulated second instead of opening the viewer (`launch`: `mujoco.viewer.launch_passive` unless given)."""
    policy, raw = load_policy(policy_path)
    params = from_dict(raw).env
    env = HopperEnv(params)
    if seconds is not None:
        params = dataclasses.replace(params, horizon_steps=max(1, round(seconds / env.dt)))
    rngs = jax.random.split(jax.random.PRNGKey(seed), 1)
    conditions = Conditions.grid(params.drop_height, 1, hold=[hold])
    if command is not None:
        if not isinstance(env.task, HopTask):
            raise ValueError(f"a command is for a policy of the hop task, not of {env.task.name!r}")
        conditions = conditions.replace(command=np.array([command], np.float32))
    qpos, qvel = NativeEvaluator(env, workers=1).starts(rngs, conditions)
    spec = EpisodeSpec(qpos[0], qvel[0], "policy", conditions.row(0))
    control_s = env.action_repeat * env.dt
    if record is not None:
        recorder = Recorder(max(1, round(1.0 / (fps * control_s))))
        ((steps, _),) = run_episodes(env, NativePolicy.of(policy), [spec], params.horizon_steps, recorder)
        frames = render_frames(env.mj_model, recorder.qpos, recorder.act, width=size[0], height=size[1])
        record = Path(record)
        video = Outputs(record.parent).write(
            record.name, lambda tmp: save_mp4(tmp, frames, fps=1.0 / (recorder.every * control_s))
        )
        return steps * env.dt, video
    if launch is None:
        import mujoco.viewer

        launch = mujoco.viewer.launch_passive
    view = LiveView(launch)
    try:
        ((steps, _),) = run_episodes(env, NativePolicy.of(policy), [spec], params.horizon_steps, view)
    finally:
        view.close()
    return steps * env.dt, None
