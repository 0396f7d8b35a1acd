"""The paper's evaluations of a trained policy, against the LQR and the do-nothing baselines.

Each experiment writes a figure (PNG), a summary table (CSV) and the raw numbers (JSON) into one folder:

- `heights` (paper Fig. 4): episode length against the drop height;
- `frequency` (Fig. 5): the policy, trained at one control rate, run at lower rates;
- `perturbation`: success against the size of the seeded start perturbation;
- `push`: success against a horizontal push on the frame at a random time and direction;
- `parameters`: success with masses, cable stiffness and damping, friction and motor speed changed;
- `sensors`: success with noise on the observation and its latency;
- `long`: a few episodes of the whole horizon (10 minutes by default), traced at a reduced rate;
- `frames` (Fig. 3): rendered frames of one drop, as a strip, a GIF and an MP4 (both at half speed);
- `hop` (a policy of the hop task only): commanded 10-hop sequences (`hopper_mjx.evaluate.hopping`).

Each sweep runs its own controllers (the policy, the LQR, the zero policy where it means something),
or the ones its `controllers` argument names. `EXPERIMENTS` is the registry the command line reads its
choices and defaults from. Every experiment
runs on either engine (`hopper_mjx.evaluate.engine`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from hopper_mjx import __version__
from hopper_mjx.conditions import SCALE_FIELDS, Conditions, push
from hopper_mjx.evaluate.engine import CONTROLLERS, AnyEvaluator
from hopper_mjx.evaluate.hopping import HOP_HORIZON_STEPS, hop_experiment
from hopper_mjx.evaluate.reporting import (
    GIF_FPS,
    plot_long,
    plot_strip,
    plot_sweep,
    reached,
    write_csv,
    write_gif,
    write_json,
    write_outputs,
)
from hopper_mjx.files import Outputs
from hopper_mjx.native import NativeEvaluator
from hopper_mjx.policy import LinearPolicy
from hopper_mjx.render import render_frames, save_mp4

HEIGHTS_M = (0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
HOLDS = (1, 2, 3, 4, 5, 8, 10)  # control steps per decision: 1000, 500, 333, 250, 200, 125, 100 Hz
SCALES = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
PUSH_IMPULSES_N_S = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)
PUSH_TIME_S = (2.0, 15.0)
PUSH_DURATION_S = 0.1  # a shove, not a blow: 2 N s is 20 N for 0.1 s, a tenth of the robot's weight
PARAMETER_CHANGES = (
    ("mass", 0.8),
    ("mass", 1.2),
    ("stiffness", 0.8),
    ("stiffness", 1.2),
    ("damping", 0.8),
    ("damping", 1.2),
    ("friction", 0.8),
    ("friction", 1.2),
    ("motor_speed", 0.7),
    ("motor_speed", 0.5),
)
SENSOR_CASES = (  # (position noise m, velocity noise m/s, latency control steps)
    (0.0, 0.0, 0),
    (0.0005, 0.005, 0),
    (0.001, 0.01, 0),
    (0.002, 0.02, 0),
    (0.0, 0.0, 1),
    (0.0, 0.0, 2),
    (0.0, 0.0, 5),
    (0.001, 0.01, 2),
)
LONG_HORIZON_STEPS = 600_000  # 10 minutes of 1 ms steps
# 10 records per simulated second: 10 minutes is 6001 records (about 1.6 MB) per episode.
LONG_RECORD_S = 0.1
# Frames: a 3 s trace at 50 frames per second covers the fall, the landing and the settling; the GIF
# plays it at half speed, since the landing is over in tens of milliseconds.
FRAMES_RECORD_S = 0.02
FRAMES_SECONDS = 3.0
STRIP_AFTER_TOUCHDOWN_S = (0.03, 0.1, 0.3, 1.0)


def _sweep(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    conditions: Conditions,
    controllers: Sequence[str],
    episodes: int,
    seed: int,
) -> dict[str, np.ndarray]:
    """One batch per controller, so a baseline that falls early stops its batch early."""
    return {c: evaluator.lengths_s(policy, c, conditions, episodes, seed) for c in controllers}


def _meta(evaluator: AnyEvaluator, experiment: str, episodes: int, seed: int) -> dict[str, Any]:
    p = evaluator.env.params
    return {
        "experiment": experiment,
        "engine": "native" if isinstance(evaluator, NativeEvaluator) else "mjx",
        "episodes": episodes,
        "seed": seed,
        "horizon_s": evaluator.horizon_s,
        "control_frequency_hz": p.control_frequency_hz,
        "drop_height_m": p.drop_height,
        "start_tilt_deg": p.start_tilt_deg,
        "start_ang_vel": p.start_ang_vel,
        "hopper_mjx_version": __version__,
    }


def _report(
    evaluator: AnyEvaluator,
    out: Path,
    name: str,
    column: str,
    values: Sequence[Any],
    results: dict[str, np.ndarray],
    episodes: int,
    seed: int,
    xlabel: str,
    what: str,
    x: Sequence[float] | None = None,
    ticks: Sequence[str] | None = None,
    extra: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """A sweep's `name`.csv / .json (`extra` added to its meta) and `name`.png, with the conditions
    at `x` on the figure, or evenly spaced and labelled `ticks`; returns the CSV's rows."""
    meta = {**_meta(evaluator, name, episodes, seed), **(extra or {})}
    outputs = Outputs(out)
    table = write_outputs(outputs, name, column, list(values), results, meta)
    where = np.arange(len(values)) if x is None else np.asarray(x, float)
    title = f"{what} ({episodes} seeded episodes each)"
    outputs.write(
        f"{name}.png",
        lambda tmp: plot_sweep(tmp, where, results, evaluator.horizon_s, xlabel, title, ticks=ticks),
    )
    return table


def heights_experiment(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    episodes: int = 10,
    seed: int = 0,
    heights: Sequence[float] = HEIGHTS_M,
    controllers: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """Episode length against the drop height (paper Fig. 4) for the policy, the LQR and doing nothing."""
    conditions = Conditions.grid(evaluator.env.params.drop_height, len(heights), drop_height=heights)
    results = _sweep(evaluator, policy, conditions, controllers or CONTROLLERS, episodes, seed)
    return _report(
        evaluator,
        out,
        "heights",
        "height_m",
        heights,
        results,
        episodes,
        seed,
        "drop height (m)",
        "episode length against drop height",
        x=heights,
    )


def frequency_experiment(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    episodes: int = 10,
    seed: int = 0,
    holds: Sequence[int] = HOLDS,
    controllers: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """Episode length against the control rate (paper Fig. 5): the policy decides every k-th control
    step of its own rate and holds its target between, k = `holds`; the LQR likewise."""
    conditions = Conditions.grid(evaluator.env.params.drop_height, len(holds), hold=holds)
    results = _sweep(evaluator, policy, conditions, controllers or CONTROLLERS, episodes, seed)
    hz = evaluator.env.params.control_frequency_hz / np.asarray(holds, float)
    return _report(
        evaluator,
        out,
        "frequency",
        "control_hz",
        [round(float(f), 3) for f in hz],
        results,
        episodes,
        seed,
        "control frequency (Hz)",
        "episode length against control rate",
        ticks=[f"{f:.0f}" for f in hz],
        extra={"holds": list(holds)},
    )


def perturbation_experiment(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    episodes: int = 10,
    seed: int = 0,
    scales: Sequence[float] = SCALES,
    controllers: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """Success against the start perturbation: scale s bounds the start tilt by s * start_tilt_deg and
    the rotation rate by s * start_ang_vel. The zero policy is left out: it falls at the task's start."""
    conditions = Conditions.grid(evaluator.env.params.drop_height, len(scales), perturbation_scale=scales)
    results = _sweep(evaluator, policy, conditions, controllers or ("policy", "lqr"), episodes, seed)
    p = evaluator.env.params
    tilt, rate = p.start_tilt_deg, p.start_ang_vel
    xlabel = f"perturbation scale s: tilt up to s x {tilt:g} deg, rate up to s x {rate:g} rad/s"
    return _report(
        evaluator,
        out,
        "perturbation",
        "scale",
        scales,
        results,
        episodes,
        seed,
        xlabel,
        "success against start perturbation",
        ticks=[f"{s:g}" for s in scales],
    )


def push_conditions(
    task_height: float, impulses: Sequence[float], episodes: int, seed: int, dt: float
) -> tuple[Conditions, np.ndarray, np.ndarray]:
    """(conditions of shape (impulse, episode), push start times s, push angles rad): each episode's
    time uniform in PUSH_TIME_S and direction uniform, drawn from `seed`, the same at every impulse."""
    draws = np.random.default_rng(seed)
    start_s = draws.uniform(*PUSH_TIME_S, episodes)
    angle = draws.uniform(0.0, 2 * np.pi, episodes)
    c = len(impulses)
    base = Conditions.nominal(task_height, c * episodes, np)
    rows = push(
        base, np.repeat(impulses, episodes), np.tile(start_s, c), np.tile(angle, c), PUSH_DURATION_S, dt
    )
    return jax.tree_util.tree_map(lambda x: x.reshape(c, episodes, *x.shape[1:]), rows), start_s, angle


def push_experiment(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    episodes: int = 10,
    seed: int = 0,
    impulses: Sequence[float] = PUSH_IMPULSES_N_S,
    controllers: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """Success against a horizontal push on the frame: an impulse (N s) spread over PUSH_DURATION_S,
    at a time uniform in PUSH_TIME_S and in a uniform direction, both drawn per episode from `seed`
    (the same draws at every impulse). The zero policy is left out: it falls before any push."""
    env = evaluator.env
    conditions, start_s, angle = push_conditions(env.params.drop_height, impulses, episodes, seed, env.dt)
    results = _sweep(evaluator, policy, conditions, controllers or ("policy", "lqr"), episodes, seed)
    extra = {
        "push_duration_s": PUSH_DURATION_S,
        "push_time_s": list(PUSH_TIME_S),
        "push_start_s": start_s.tolist(),
        "push_angle_rad": angle.tolist(),
    }
    xlabel = (
        f"horizontal impulse on the frame (N s, over {PUSH_DURATION_S:g} s, at {PUSH_TIME_S[0]:g}-"
        f"{PUSH_TIME_S[1]:g} s)"
    )
    return _report(
        evaluator,
        out,
        "push",
        "impulse_n_s",
        impulses,
        results,
        episodes,
        seed,
        xlabel,
        "success against a push",
        x=impulses,
        extra=extra,
    )


def parameters_experiment(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    episodes: int = 10,
    seed: int = 0,
    changes: Sequence[tuple[str, float]] = PARAMETER_CHANGES,
    controllers: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """Success with the model's parameters changed, one at a time (`PARAMETER_CHANGES`: "mass"
    scales both links' masses together, the rest name a `Conditions` scale field without its
    `_scale`)."""
    env = evaluator.env
    columns: dict[str, list[float]] = {name: [1.0] * len(changes) for name in SCALE_FIELDS}
    for i, (name, scale) in enumerate(changes):
        for field in ("frame_mass_scale", "leg_mass_scale") if name == "mass" else (f"{name}_scale",):
            columns[field][i] = scale
    conditions = Conditions.grid(env.params.drop_height, len(changes), **columns)
    results = _sweep(evaluator, policy, conditions, controllers or ("policy", "lqr"), episodes, seed)
    labels = [f"{name} x{scale:g}" for name, scale in changes]
    return _report(
        evaluator,
        out,
        "parameters",
        "change",
        labels,
        results,
        episodes,
        seed,
        "parameter change (the LQR is designed for the nominal model)",
        "success against model parameters",
        ticks=labels,
    )


def sensors_experiment(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    episodes: int = 10,
    seed: int = 0,
    cases: Sequence[tuple[float, float, int]] = SENSOR_CASES,
    controllers: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """Success with sensor noise and latency: each case is (position noise std m, velocity noise std
    m/s, latency in control steps). The policy alone: the LQR reads the true state."""
    env = evaluator.env
    pos, vel, lat = (list(x) for x in zip(*cases, strict=True))
    conditions = Conditions.grid(
        env.params.drop_height, len(cases), position_noise_m=pos, velocity_noise_m_s=vel, latency_steps=lat
    )
    results = _sweep(evaluator, policy, conditions, controllers or ("policy",), episodes, seed)
    control_ms = env.action_repeat * env.dt * 1e3
    labels = [f"{p * 1e3:g} mm, {v:g} m/s, {n * control_ms:g} ms" for p, v, n in cases]
    return _report(
        evaluator,
        out,
        "sensors",
        "noise_pos_vel_latency",
        labels,
        results,
        episodes,
        seed,
        "sensor noise std (positions, velocities) and latency",
        "success against sensor noise and latency",
        ticks=labels,
    )


def long_experiment(
    evaluator: AnyEvaluator, policy: LinearPolicy, out: Path, episodes: int = 4, seed: int = 0
) -> list[dict[str, Any]]:
    """The policy for the environment's whole horizon (10 minutes on the CLI's default), traced every
    LONG_RECORD_S: does it stay up, and what state does it settle into?"""
    env = evaluator.env
    every = max(1, round(LONG_RECORD_S / (env.action_repeat * env.dt)))
    count = math.ceil(env.params.horizon_steps / (every * env.action_repeat))
    lengths, records = evaluator.trace(policy, episodes, seed, every, count)
    t = np.arange(count + 1) * every * env.action_repeat * env.dt
    alive = t[None, :] <= lengths[:, None] + 1e-9
    outputs = Outputs(out)
    outputs.write(
        "long_trace.npz",
        lambda tmp: np.savez_compressed(tmp, t_s=t, lengths_s=lengths, alive=alive, **records),
    )
    record_bytes = sum(v.nbytes for v in records.values())

    last = t >= t[-1] - min(60.0, t[-1] / 2)  # the final minute (or half) of the horizon
    table = []
    for e in range(episodes):
        leg, frame, obs = records["leg_tilt_deg"][e], records["frame_tilt_deg"][e], records["obs"][e]
        keep = last & alive[e]
        speeds = np.linalg.norm(obs[:, 26:44].reshape(-1, 6, 3), axis=2).max(1)
        table.append(
            {
                "episode": e,
                "length_s": float(lengths[e]),
                "stays_up": bool(reached(lengths[e], evaluator.horizon_s)),
                "max_leg_tilt_deg": float(leg[alive[e]].max()),
                "max_frame_tilt_deg": float(frame[alive[e]].max()),
                "final_leg_tilt_deg_mean": float(leg[keep].mean()) if keep.any() else math.nan,
                "final_node_speed_max": float(speeds[keep].max()) if keep.any() else math.nan,
                "final_yaw_deg": float(records["yaw_deg"][e][alive[e]][-1]),
                "final_rest_lengths_m": " ".join(f"{x:.5f}" for x in obs[alive[e]][-1, :8]),
            }
        )
    outputs.write("long.csv", lambda tmp: write_csv(tmp, table))
    meta = {
        **_meta(evaluator, "long", episodes, seed),
        "record_every_s": float(t[1] - t[0]),
        "records_per_episode": count + 1,
        "recorded_bytes": record_bytes,
        "episodes_table": table,
    }
    write_json(outputs, "long.json", meta)
    outputs.write("long.png", lambda tmp: plot_long(tmp, t, records, alive, evaluator))
    return table


def strip_indices(t: np.ndarray, gaps: np.ndarray, length_s: float) -> list[int]:
    """Record indices for the strip: the drop, mid-fall, touchdown, then STRIP_AFTER_TOUCHDOWN_S after it
    and the end of the trace (or of the episode, if it fell)."""
    end = int(np.searchsorted(t, min(length_s, t[-1]), side="right")) - 1
    touch = int(np.argmax(gaps <= 1e-3)) if np.any(gaps <= 1e-3) else end
    times = [0.0, t[touch] / 2, t[touch], *(t[touch] + s for s in STRIP_AFTER_TOUCHDOWN_S), t[end]]
    return sorted({min(int(np.argmin(np.abs(t - x))), end) for x in times})


def frames_experiment(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    seed: int = 0,
    width: int = 320,
    height: int = 240,
) -> list[dict[str, Any]]:
    """One seeded drop of the policy (paper Fig. 3): qpos and rest lengths recorded in the jitted
    rollout at 1 / FRAMES_RECORD_S frames per second, then rendered natively."""
    env = evaluator.env
    every = max(1, round(FRAMES_RECORD_S / (env.action_repeat * env.dt)))
    seconds = min(FRAMES_SECONDS, evaluator.horizon_s)
    count = max(1, math.ceil(seconds / (every * env.action_repeat * env.dt)))
    lengths, records = evaluator.trace(policy, 1, seed, every, count)
    t = np.arange(count + 1) * every * env.action_repeat * env.dt
    shown = t <= lengths[0] + 1e-9
    qpos, act = records["qpos"][0][shown], records["act"][0][shown]
    t = t[shown]
    gaps = env.clearance(qpos.astype(np.float64), np)
    images = render_frames(env.mj_model, qpos, act, width=width, height=height)

    outputs = Outputs(out)
    picks = strip_indices(t, gaps, float(lengths[0]))
    window = count * every * env.action_repeat * env.dt
    if reached(lengths[0], evaluator.horizon_s):
        fate = f"reached the {evaluator.horizon_s:g} s horizon"
    elif lengths[0] < window - 1e-9:
        fate = f"fell at {lengths[0]:.2f} s"
    else:
        fate = f"upright for the {window:g} s shown"
    title = f"the policy, dropped from {env.params.drop_height:g} m (seed {seed}): {fate}"
    outputs.write(
        "frames.png", lambda tmp: plot_strip(tmp, [images[i] for i in picks], t[picks], gaps[picks], title)
    )
    outputs.write("frames.gif", lambda tmp: write_gif(tmp, images, t))
    outputs.write("frames.mp4", lambda tmp: save_mp4(tmp, images, fps=GIF_FPS))

    tilts = ("leg_tilt_deg", "frame_tilt_deg")
    table = [
        {"frame": int(i), "t_s": float(t[i]), "foot_gap_m": float(gaps[i])}
        | {k: float(records[k][0][i]) for k in tilts}
        for i in picks
    ]
    outputs.write("frames.csv", lambda tmp: write_csv(tmp, table))
    return table


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One entry of the registry: how to run it, its default episode count, the horizon it runs for
    (None: the task's own), the condition column whose breaking points the command line prints, and
    whether it compares controllers (a sweep) or runs the policy alone, and the task its policy must
    be of (None: any; `all` skips the others)."""

    run: Callable[..., list[dict[str, Any]]]
    episodes: int | None
    horizon_steps: int | None = None
    breaking_column: str | None = None
    takes_controllers: bool = True
    task: str | None = None


EXPERIMENTS: dict[str, Experiment] = {
    "heights": Experiment(heights_experiment, 10, breaking_column="height_m"),
    "frequency": Experiment(frequency_experiment, 10),
    "perturbation": Experiment(perturbation_experiment, 10, breaking_column="scale"),
    "push": Experiment(push_experiment, 10, breaking_column="impulse_n_s"),
    "parameters": Experiment(parameters_experiment, 10),
    "sensors": Experiment(sensors_experiment, 10),
    "long": Experiment(long_experiment, 4, horizon_steps=LONG_HORIZON_STEPS, takes_controllers=False),
    "frames": Experiment(frames_experiment, None, takes_controllers=False),
    "hop": Experiment(
        hop_experiment, 100, horizon_steps=HOP_HORIZON_STEPS, takes_controllers=False, task="hop"
    ),
}


def run_experiment(
    name: str,
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    episodes: int | None,
    seed: int,
    controllers: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """Run EXPERIMENTS[name] with `episodes` (None: its default; `frames` shows one episode) for
    `controllers` (None: the experiment's own; `long` and `frames` run the policy alone)."""
    experiment = EXPERIMENTS[name]
    kwargs: dict[str, Any] = {"seed": seed}
    if experiment.episodes is not None:
        kwargs["episodes"] = episodes or experiment.episodes
    check_controllers(name, controllers)
    if controllers is not None and experiment.takes_controllers:
        kwargs["controllers"] = tuple(controllers)
    return experiment.run(evaluator, policy, out, **kwargs)


def check_controllers(name: str, controllers: Sequence[str] | None) -> None:
    """ValueError when EXPERIMENTS[name] runs the policy alone and `controllers` names another."""
    other = controllers is not None and tuple(controllers) != ("policy",)
    if other and not EXPERIMENTS[name].takes_controllers:
        raise ValueError(f"{name} runs the policy alone, not {', '.join(controllers)}")
