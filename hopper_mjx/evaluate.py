"""The paper's evaluations of a trained policy, against the LQR and the do-nothing baselines.

Each experiment writes a figure (PNG), a summary table (CSV) and the raw numbers (JSON) into one folder:

- `heights` (paper Fig. 4): episode length against the drop height;
- `frequency` (Fig. 5): the policy, trained at one control rate, run at lower rates;
- `perturbation`: success against the size of the seeded start perturbation;
- `long`: a few episodes of the whole horizon (10 minutes by default), traced at a reduced rate;
- `frames` (Fig. 3): rendered frames of one drop, as a strip and a GIF.

A sweep is a grid of conditions times seeded episodes, and each controller's grid is one batch in one
jitted call (`rollout.make_row_evaluator`): the rows differ in their drop height, start-perturbation
scale and control period, all of which are per-row inputs, so one compile serves every sweep of a
size. Every condition sees the same seeds (common random numbers), so differences between conditions
are not differences between starts.

Lower control rates are emulated on the policy's own environment rather than by building one per rate:
between decisions a row's action is the one that keeps the previous target (`env.action_for_target`),
so deciding every k-th control step is the environment at 1/k of its rate (`tests/test_evaluate.py`
checks both against each other).

Every experiment runs on either engine (`build_evaluator(params, engine)`): MJX in float32, batched,
or native MuJoCo C in float64 (`hopper_mjx.native`), from the same seeded starts.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import matplotlib
import mujoco
import numpy as np
from jax.sharding import Mesh

from hopper_mjx.env import EnvParams, HopperEnv, State
from hopper_mjx.lqr import design_lqr
from hopper_mjx.native import NativeEvaluator
from hopper_mjx.policy import LinearPolicy
from hopper_mjx.render import render_frames
from hopper_mjx.rollout import device_mesh, make_row_evaluator, record

matplotlib.use("Agg")
import matplotlib.animation
import matplotlib.pyplot as plt

EXPERIMENTS = ("heights", "frequency", "perturbation", "long", "frames")
CONTROLLERS = ("policy", "lqr", "zero")
COLOURS = {"policy": "tab:blue", "lqr": "tab:orange", "zero": "tab:gray"}

HEIGHTS_M = (0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
HOLDS = (1, 2, 3, 4, 5, 8, 10)  # control steps per decision: 1000, 500, 333, 250, 200, 125, 100 Hz
SCALES = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
LONG_HORIZON_STEPS = 600_000  # 10 minutes of 1 ms steps
# 10 records per simulated second: 10 minutes is 6001 records (about 1.6 MB) per episode.
LONG_RECORD_S = 0.1
# Frames: a 3 s trace at 50 frames per second covers the fall, the landing and the settling; the GIF
# plays it at half speed, since the landing is over in tens of milliseconds.
FRAMES_RECORD_S = 0.02
FRAMES_SECONDS = 3.0
GIF_FPS = 25
STRIP_AFTER_TOUCHDOWN_S = (0.03, 0.1, 0.3, 1.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class Controller:
    """One batch row's controller: its linear policy, or the LQR if `use_lqr`, deciding every `hold`
    control steps."""

    policy: LinearPolicy
    use_lqr: jax.Array
    hold: jax.Array


@dataclasses.dataclass(frozen=True)
class Conditions:
    """A sweep's grid, one entry per condition: drop height (m), perturbation scale, control steps per
    decision."""

    heights: np.ndarray
    scales: np.ndarray
    holds: np.ndarray

    @classmethod
    def grid(
        cls,
        n: int,
        height: float,
        heights: Sequence[float] | None = None,
        scales: Sequence[float] | None = None,
        holds: Sequence[int] | None = None,
    ) -> Conditions:
        """`n` conditions; the ones not swept take the task's drop height, scale 1 and hold 1."""

        def column(values: Sequence[float] | None, default: float, dtype: type) -> np.ndarray:
            return np.full(n, default, dtype) if values is None else np.asarray(values, dtype)

        return cls(
            column(heights, height, np.float32), column(scales, 1.0, np.float32), column(holds, 1, np.int32)
        )


class Evaluator:
    """Batched evaluation of a policy and the baselines on one environment, compiled once per batch size.

    The LQR is designed for this environment's model and closed over as constants; it acts on the full
    state, the linear policies on the observation.
    """

    def __init__(self, env: HopperEnv, mesh: Mesh, chunk: int = 100):
        self.env, self.mesh = env, mesh
        self.lqr = design_lqr(env.mj_model)
        self._lengths = make_row_evaluator(env, mesh, self.act, chunk)
        self._traces: dict[tuple[int, int], Any] = {}

    @property
    def horizon_s(self) -> float:
        return self.env.params.horizon_steps * self.env.dt

    def act(self, row: Controller, state: State) -> jax.Array:
        """The row's decision every `hold` control steps; between them the action whose target is the
        previous one, as an environment at 1 / hold of the rate would hold it."""
        period = row.hold * self.env.action_repeat  # simulation steps per decision
        linear = row.policy(state.obs)
        act = state.data.act
        lqr = self.env.action_for_target(act, self.lqr.target(state, period * self.env.dt))
        decided = jnp.where(row.use_lqr, lqr, linear)
        return jnp.where(state.steps % period == 0, decided, self.env.action_for_target(act, state.target))

    def rows(self, policy: LinearPolicy, controller: str, holds: np.ndarray) -> Controller:
        """Batch rows of `controller` (one of CONTROLLERS). Every kind carries a policy of the same
        action scale, since that is a static field: any mix of rows shares one compile."""
        if controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
        linear = policy if controller == "policy" else LinearPolicy.zero(policy.action_scale)
        n = len(holds)
        return Controller(
            policy=jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), linear),
            use_lqr=jnp.full(n, controller == "lqr"),
            hold=jnp.asarray(holds, jnp.int32),
        )

    def lengths(
        self, policy: LinearPolicy, controller: str, conditions: Conditions, episodes: int, seed: int
    ) -> np.ndarray:
        """Episode lengths (s), shape (conditions, episodes), all in one batch; episode e of every
        condition starts from the same seed, the e-th of `jax.random.split(PRNGKey(seed), episodes)`."""
        c = len(conditions.heights)
        rngs = jnp.tile(jax.random.split(jax.random.PRNGKey(seed), episodes), (c, 1))
        rows = self.rows(policy, controller, np.repeat(conditions.holds, episodes))
        steps = self._lengths(
            rows,
            rngs,
            jnp.asarray(np.repeat(conditions.heights, episodes)),
            jnp.asarray(np.repeat(conditions.scales, episodes)),
        )
        return np.asarray(steps).reshape(c, episodes) * self.env.dt

    def trace(
        self, policy: LinearPolicy, episodes: int, seed: int, every: int, count: int
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The policy's episodes from the task's drop height, recorded every `every` control steps:
        (lengths in s, records of leg and frame tilt (deg), observation, qpos and rest lengths, each of
        shape (episode, count + 1, ...))."""
        key = (every, count)
        if key not in self._traces:
            self._traces[key] = jax.jit(
                lambda rows, rngs, heights: record(
                    self.mesh, self.env, self.act, rows, rngs, heights, self._probe, every, count
                )
            )
        rows = self.rows(policy, "policy", np.ones(episodes, np.int32))
        heights = jnp.full(episodes, self.env.params.drop_height, jnp.float32)
        steps, records = self._traces[key](
            rows, jax.random.split(jax.random.PRNGKey(seed), episodes), heights
        )
        return np.asarray(steps) * self.env.dt, {k: np.asarray(v) for k, v in records.items()}

    def _probe(self, state: State) -> dict[str, jax.Array]:
        """What a trace keeps (as `native.probe`): tilts and yaw (deg), observation, qpos, rest lengths."""
        leg, frame, yaw = self.env.angles(state.data.qpos)
        return {
            "leg_tilt_deg": jnp.degrees(leg),
            "frame_tilt_deg": jnp.degrees(frame),
            "yaw_deg": jnp.degrees(yaw),
            "obs": state.obs,
            "qpos": state.data.qpos,
            "act": state.data.act,
        }


ENGINES = ("mjx", "native")
AnyEvaluator = Evaluator | NativeEvaluator


@functools.cache
def build_evaluator(params: EnvParams, engine: str = "mjx") -> AnyEvaluator:
    """The evaluator of a task, built once per process: evaluations of the same task (the experiments
    of one command, a test and the command it runs) share its compiled functions. "mjx" runs on all
    JAX devices, "native" on native MuJoCo in float64 over this process's cores (`hopper_mjx.native`)."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    env = HopperEnv(params)
    return Evaluator(env, device_mesh()) if engine == "mjx" else NativeEvaluator(env)


def reached(lengths_s: np.ndarray, horizon_s: float) -> np.ndarray:
    """Which episodes lasted the horizon (lengths are whole steps, so exact up to round-off)."""
    return lengths_s >= horizon_s - 1e-9


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a success rate: still an interval at 0/n and n/n, where the normal
    approximation collapses to a point."""
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def summarise(lengths_s: np.ndarray, horizon_s: float) -> dict[str, float]:
    """Mean, spread and success fraction (episodes that reached the horizon) of one condition, with the
    success fraction's 95% confidence interval."""
    up = reached(lengths_s, horizon_s)
    low, high = wilson_interval(int(up.sum()), up.size)
    return {
        "mean_s": float(lengths_s.mean()),
        "std_s": float(lengths_s.std()),
        "min_s": float(lengths_s.min()),
        "max_s": float(lengths_s.max()),
        "success": float(np.mean(up)),
        "success_ci95_low": low,
        "success_ci95_high": high,
    }


def _write_csv(path: Path, table: list[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)


def _write_outputs(
    out: Path, name: str, column: str, values: Sequence[float], results: dict[str, np.ndarray], meta: dict
) -> list[dict[str, Any]]:
    """`name`.csv (one row per controller and condition) and `name`.json (meta and every episode)."""
    out.mkdir(parents=True, exist_ok=True)
    table = [
        {"controller": ctrl, column: value, **summarise(lengths[i], meta["horizon_s"])}
        for ctrl, lengths in results.items()
        for i, value in enumerate(values)
    ]
    _write_csv(out / f"{name}.csv", table)
    raw = {**meta, column: list(values), "lengths_s": {k: v.tolist() for k, v in results.items()}}
    (out / f"{name}.json").write_text(json.dumps(raw, indent=1) + "\n")
    return table


def _plot_sweep(
    path: Path,
    x: np.ndarray,
    results: dict[str, np.ndarray],
    horizon_s: float,
    xlabel: str,
    title: str,
    ticks: Sequence[str] | None = None,
) -> None:
    """Mean episode length as a line, every episode as a dot (top), and the fraction reaching the horizon
    (bottom). Dots rather than a band: episodes mostly either fall early or reach the horizon, so a
    min-max band spans everything and a std band crosses both bounds."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True, height_ratios=(2, 1))
    offset = 0.018 * (x.max() - x.min() if len(x) > 1 else 1.0)  # side by side, not on top of each other
    for j, (ctrl, lengths) in enumerate(results.items()):
        colour = COLOURS[ctrl]
        dx = (j - (len(results) - 1) / 2) * offset
        xs = np.repeat(x + dx, lengths.shape[1])
        top.plot(xs, lengths.ravel(), "o", color=colour, ms=3.5, alpha=0.3, mec="none")
        top.plot(x, lengths.mean(1), "o-", color=colour, ms=4, label=f"{ctrl} (mean; dots: episodes)")
        success = np.mean(reached(lengths, horizon_s), axis=1)
        bottom.plot(x, success, "o-", color=colour, ms=4, label=ctrl)
    top.axhline(horizon_s, color="k", ls="--", lw=0.8)
    top.set_ylim(0, horizon_s * 1.05)
    top.set_ylabel("episode length (s)")
    top.set_title(title)
    top.legend(fontsize=8)
    bottom.set_ylim(-0.05, 1.05)
    bottom.set_ylabel("reach the horizon")
    bottom.set_xlabel(xlabel)
    if ticks is not None:
        bottom.set_xticks(x, ticks)
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _sweep(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    conditions: Conditions,
    controllers: Sequence[str],
    episodes: int,
    seed: int,
) -> dict[str, np.ndarray]:
    """One batch per controller, so a baseline that falls early stops its batch early."""
    return {c: evaluator.lengths(policy, c, conditions, episodes, seed) for c in controllers}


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
    }


def heights_experiment(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    episodes: int = 10,
    seed: int = 0,
    heights: Sequence[float] = HEIGHTS_M,
) -> list[dict[str, Any]]:
    """Episode length against the drop height (paper Fig. 4) for the policy, the LQR and doing nothing."""
    conditions = Conditions.grid(len(heights), evaluator.env.params.drop_height, heights=heights)
    results = _sweep(evaluator, policy, conditions, CONTROLLERS, episodes, seed)
    meta = _meta(evaluator, "heights", episodes, seed)
    table = _write_outputs(out, "heights", "height_m", list(heights), results, meta)
    _plot_sweep(
        out / "heights.png",
        np.asarray(heights),
        results,
        evaluator.horizon_s,
        "drop height (m)",
        f"episode length against drop height ({episodes} seeded episodes each)",
    )
    return table


def frequency_experiment(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    episodes: int = 10,
    seed: int = 0,
    holds: Sequence[int] = HOLDS,
) -> list[dict[str, Any]]:
    """Episode length against the control rate (paper Fig. 5): the policy decides every k-th control
    step of its own rate and holds its target between, k = `holds`; the LQR likewise."""
    conditions = Conditions.grid(len(holds), evaluator.env.params.drop_height, holds=holds)
    results = _sweep(evaluator, policy, conditions, CONTROLLERS, episodes, seed)
    hz = evaluator.env.params.control_frequency_hz / np.asarray(holds, float)
    meta = {**_meta(evaluator, "frequency", episodes, seed), "holds": list(holds)}
    table = _write_outputs(out, "frequency", "control_hz", [round(float(f), 3) for f in hz], results, meta)
    _plot_sweep(
        out / "frequency.png",
        np.arange(len(holds)),
        results,
        evaluator.horizon_s,
        "control frequency (Hz)",
        f"episode length against control rate ({episodes} seeded episodes each)",
        ticks=[f"{f:.0f}" for f in hz],
    )
    return table


def perturbation_experiment(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    episodes: int = 10,
    seed: int = 0,
    scales: Sequence[float] = SCALES,
) -> list[dict[str, Any]]:
    """Success against the start perturbation: scale s bounds the start tilt by s * start_tilt_deg and
    the rotation rate by s * start_ang_vel. The zero policy is left out: it falls at the task's start."""
    conditions = Conditions.grid(len(scales), evaluator.env.params.drop_height, scales=scales)
    results = _sweep(evaluator, policy, conditions, ("policy", "lqr"), episodes, seed)
    meta = _meta(evaluator, "perturbation", episodes, seed)
    table = _write_outputs(out, "perturbation", "scale", list(scales), results, meta)
    p = evaluator.env.params
    _plot_sweep(
        out / "perturbation.png",
        np.arange(len(scales)),
        results,
        evaluator.horizon_s,
        f"perturbation scale s: tilt up to s x {p.start_tilt_deg:g} deg, rate up to s x "
        f"{p.start_ang_vel:g} rad/s",
        f"success against start perturbation ({episodes} seeded episodes each)",
        ticks=[f"{s:g}" for s in scales],
    )
    return table


def breaking_points(table: list[dict[str, Any]], column: str) -> dict[str, dict[str, float | None]]:
    """Per controller: the largest condition value with every episode successful before the first one
    without, and the first value where fewer than half succeed (None where there is none)."""
    points = {}
    for ctrl in dict.fromkeys(r["controller"] for r in table):
        rows = [r for r in table if r["controller"] == ctrl]
        all_up = None
        for r in rows:
            if r["success"] < 1.0:
                break
            all_up = r[column]
        half = next((r[column] for r in rows if r["success"] < 0.5), None)
        points[ctrl] = {"last_all_success": all_up, "first_below_half": half}
    return points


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
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / "long_trace.npz", t_s=t, lengths_s=lengths, alive=alive, **records)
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
    _write_csv(out / "long.csv", table)
    meta = {
        **_meta(evaluator, "long", episodes, seed),
        "record_every_s": float(t[1] - t[0]),
        "records_per_episode": count + 1,
        "recorded_bytes": record_bytes,
        "episodes_table": table,
    }
    (out / "long.json").write_text(json.dumps(meta, indent=1) + "\n")
    _plot_long(out / "long.png", t, records, alive, evaluator)
    return table


def _plot_long(
    path: Path, t: np.ndarray, records: dict[str, np.ndarray], alive: np.ndarray, evaluator: AnyEvaluator
) -> None:
    """Tilts (log scale: a settled stance is at thousandths of a degree) and rest lengths over time. The
    rest lengths are shown as the mean of the bottom (c0-c3) and of the top (c4-c7) cables, which move
    together when the stance is symmetric, so slow drifts of the whole structure stand out; and the
    frame's yaw, which nothing resists and which a world-axis observation reads as a tilt pattern."""
    p = evaluator.env.params
    minutes = t / 60.0
    fig, axes = plt.subplots(4, 1, figsize=(8, 9.5), sharex=True)
    for e in range(alive.shape[0]):
        colour = f"C{e}"
        for ax, key in zip(axes[:2], ("leg_tilt_deg", "frame_tilt_deg"), strict=True):
            ax.plot(
                minutes,
                np.where(alive[e], records[key][e], np.nan),
                lw=0.6,
                color=colour,
                label=f"episode {e}",
            )
        rest = np.where(alive[e][:, None], records["act"][e], np.nan) * 100
        axes[2].plot(minutes, rest[:, :4].mean(1), lw=0.8, color=colour)
        axes[2].plot(minutes, rest[:, 4:].mean(1), lw=0.8, color=colour, ls="--")
        axes[3].plot(minutes, np.where(alive[e], records["yaw_deg"][e], np.nan), lw=0.8, color=colour)
    axes[0].axhline(p.leg_tilt_limit_deg, color="k", ls="--", lw=0.8)
    axes[1].axhline(p.frame_tilt_limit_deg, color="k", ls="--", lw=0.8)
    axes[0].set_ylabel("leg tilt (deg)")
    axes[1].set_ylabel("frame-edge elevation (deg)")
    axes[0].set_yscale("log")
    axes[1].set_yscale("log")
    if alive.shape[0] <= 10:
        axes[0].legend(fontsize=7, loc="upper right")
    axes[2].set_ylabel("mean rest length (cm)\nbottom solid, top dashed")
    axes[3].set_ylabel("frame yaw (deg)")
    axes[3].set_xlabel("time (min)")
    axes[0].set_title(f"{evaluator.horizon_s / 60:g} simulated minutes of the policy")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _foot_gaps(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """Height (m) of the foot cap's lowest point above the floor, per recorded qpos."""
    data = mujoco.MjData(model)
    foot, radius = model.site("n4").id, model.geom("n4").size[0]
    gaps = []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        gaps.append(data.site_xpos[foot, 2] - radius)
    return np.array(gaps)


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
    gaps = _foot_gaps(env.mj_model, qpos)
    images = render_frames(env.mj_model, qpos, act, width=width, height=height)

    out.mkdir(parents=True, exist_ok=True)
    picks = strip_indices(t, gaps, float(lengths[0]))
    cols = min(len(picks), 4)
    rows = -(-len(picks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.3 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, i in zip(axes.ravel(), picks, strict=False):
        ax.imshow(images[i])
        # Below 1 mm the cap is in contact (soft contacts let it sink a little at impact).
        where = "foot on the floor" if gaps[i] <= 1e-3 else f"foot {gaps[i] * 100:.1f} cm up"
        ax.set_title(f"t = {t[i]:.2f} s, {where}", fontsize=8)
    window = count * every * env.action_repeat * env.dt
    if reached(lengths[0], evaluator.horizon_s):
        fate = f"reached the {evaluator.horizon_s:g} s horizon"
    elif lengths[0] < window - 1e-9:
        fate = f"fell at {lengths[0]:.2f} s"
    else:
        fate = f"upright for the {window:g} s shown"
    fig.suptitle(f"the policy, dropped from {env.params.drop_height:g} m (seed {seed}): {fate}", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "frames.png", dpi=120)
    plt.close(fig)
    _write_gif(out / "frames.gif", images, t)

    tilts = ("leg_tilt_deg", "frame_tilt_deg")
    table = [
        {"frame": int(i), "t_s": float(t[i]), "foot_gap_m": float(gaps[i])}
        | {k: float(records[k][0][i]) for k in tilts}
        for i in picks
    ]
    _write_csv(out / "frames.csv", table)
    return table


def _write_gif(path: Path, images: list[np.ndarray], t: np.ndarray) -> None:
    h, w, _ = images[0].shape
    fig = plt.figure(figsize=(w / 100, h / 100), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.axis("off")
    shown = ax.imshow(images[0])
    label = ax.text(5, 15, "", fontsize=9)
    writer = matplotlib.animation.PillowWriter(fps=GIF_FPS)
    with writer.saving(fig, str(path), dpi=100):
        for image, time in zip(images, t, strict=True):
            shown.set_data(image)
            label.set_text(f"t = {time:.2f} s")
            writer.grab_frame()
    plt.close(fig)
