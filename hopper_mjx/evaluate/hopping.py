"""The hop task's evaluation: commanded 10-hop sequences from a standing start, on either engine.

The cells are hops in place at `APEX_FRACTIONS` of the limit study's highest hop (`HOP_LIMIT_M`),
the same with the policy deciding at `HELD_HZ` (its target held between decisions, as the standing
task's held-rate sweep does), hops of the middle apex in `DIRECTIONS` directions at each of
`DISTANCES_M`, and the zero command (stand still). A cell's command is held for the whole episode
(`Conditions.command`), so every one of its hops asks the same; the direction is in the heading
axes of the frame at the last touchdown, as the policy reads it. Every episode starts with the
seeded drop, which lands and settles for the task's `settle_s` before the first command is in
force: that is the standing start.

A sequence is an episode's first `LOGGED_HOPS` commanded hops, measured by the task itself
(`hopper_mjx.tasks.TaskState.log`: apex, landing displacement, touchdown), so both engines measure
them with the definitions training is paid by. It ends standing when all of them landed and the
robot still stood `STAND_AFTER_S` after the last touchdown (or at the cell's end, `SEQUENCE_S`,
if that comes first). The zero command's episodes run the whole horizon (20 s) and end standing
when they reach it, as the standing task's do.

Per cell (`summary.json`): the command, `sequences`, `standing_fraction` with its 95% interval,
the median hops landed, and over every logged hop the median apex, `apex_error_median_rel` and
`apex_error_p90_rel` (|apex - command| / command) and `landing_error_median_rel` (|landing -
commanded displacement| / commanded distance; None in place, where `landing_drift_median_m` says
how far a hop landed from where it took off).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from hopper_mjx import __version__
from hopper_mjx.conditions import Conditions
from hopper_mjx.evaluate.engine import AnyEvaluator
from hopper_mjx.evaluate.reporting import plot_strip, plt, reached, write_csv, write_json
from hopper_mjx.files import Outputs
from hopper_mjx.intervals import wilson_interval
from hopper_mjx.policy import LinearPolicy
from hopper_mjx.render import Camera, render_frames, save_mp4
from hopper_mjx.tasks import LOGGED_HOPS, HopTask

HOP_LIMIT_M = 0.0488
"""The limit study's highest hop in place (foot clearance at the apex; `docs/results/hop_limit.json`,
seed 0, replayed natively): the ceiling the commanded heights are fractions of."""
APEX_FRACTIONS = (0.2, 0.35, 0.5, 0.65, 0.8)
DIRECTIONS = 8
DISTANCES_M = (0.02, 0.04)
SEQUENCE_S = 8.0  # the drop, 1 s of settling and ten hops at a few a second, with time to stand after
STAND_AFTER_S = 1.0
HELD_HZ = 500.0  # the in-place heights again, the policy deciding at this rate and its target held
HOP_HORIZON_STEPS = 20_000  # 20 s of 1 ms steps: the zero command stands as long as the standing task
MEDIA_RECORD_S = 0.01  # the sequence's strip: a record every 10 ms; its video shows every fourth
STRIP_HOP = 5  # the strip shows the sixth flight after the drop landed, past the first hops' build-up


def hop_cells(limit_m: float = HOP_LIMIT_M, control_hz: float = 1000.0) -> list[dict[str, Any]]:
    """The evaluation's cells in the table's order: a name (`kind`), the command (apex m, dx m, dy m)
    and the control hold (the policy deciding every `hold` control steps of `control_hz`)."""
    cells = [
        {"kind": f"in place, {f * limit_m * 1e3:.1f} mm", "command": [f * limit_m, 0.0, 0.0]}
        for f in APEX_FRACTIONS
    ]
    hold = max(1, round(control_hz / HELD_HZ))
    cells += [{**c, "kind": f"{c['kind']}, held {control_hz / hold:g} Hz", "hold": hold} for c in cells]
    middle = APEX_FRACTIONS[len(APEX_FRACTIONS) // 2] * limit_m
    for distance in DISTANCES_M:
        for k in range(DIRECTIONS):
            angle = 2.0 * math.pi * k / DIRECTIONS
            move = [middle, distance * math.cos(angle), distance * math.sin(angle)]
            cells.append({"kind": f"{distance * 1e3:g} mm at {math.degrees(angle):g} deg", "command": move})
    cells.append({"kind": "stand", "command": [0.0, 0.0, 0.0]})
    return [{"hold": 1, **c, "command": [round(v, 6) for v in c["command"]]} for c in cells]


def summarise_cell(
    command: np.ndarray,
    lengths_s: np.ndarray,
    hops: np.ndarray,
    log: np.ndarray,
    control_dt: float,
    end_s: float,
    horizon_s: float,
) -> dict[str, Any]:
    """One cell's numbers from its episodes' lengths (s), hops landed and hop logs (episode, hop, 4)."""
    apex_asked, moved_asked = float(command[0]), np.asarray(command[1:], float)
    logged = np.arange(LOGGED_HOPS)[None] < np.clip(hops, 0, LOGGED_HOPS)[:, None]
    apex, moved = log[..., 0][logged], log[..., 1:3][logged]
    if apex_asked > 0.0:
        last_touchdown_s = log[:, -1, 3] * control_dt
        needed = np.minimum(end_s, last_touchdown_s + STAND_AFTER_S)
        ok = (hops >= LOGGED_HOPS) & (lengths_s >= needed - 1e-9)
    else:
        ok = reached(lengths_s, horizon_s)
    low, high = wilson_interval(int(ok.sum()), ok.size)
    distance = float(np.linalg.norm(moved_asked))
    landing = np.linalg.norm(moved - moved_asked, axis=-1)

    def stat(values: np.ndarray, q: float) -> float | None:
        return float(np.percentile(values, q)) if values.size else None

    apex_error = np.abs(apex - apex_asked) / apex_asked if apex_asked > 0.0 else np.zeros(0)
    return {
        "command": [float(c) for c in command],
        "sequences": int(ok.size),
        "standing_fraction": float(ok.mean()),
        "standing_ci95": [low, high],
        "hops_median": float(np.median(hops.clip(0))),
        "hops_logged": int(apex.size),
        "apex_median_m": stat(apex, 50),
        "apex_p10_m": stat(apex, 10),
        "apex_p90_m": stat(apex, 90),
        "apex_error_median_rel": stat(apex_error, 50),
        "apex_error_p90_rel": stat(apex_error, 90),
        "landing_error_median_rel": stat(landing / distance, 50) if distance > 0.0 else None,
        "landing_drift_median_m": stat(landing, 50) if distance == 0.0 else None,
        "landing_median_m": [float(v) for v in np.median(moved, axis=0)] if apex.size else None,
    }


def hop_experiment(
    evaluator: AnyEvaluator,
    policy: LinearPolicy,
    out: Path,
    episodes: int = 100,
    seed: int = 0,
    limit_m: float = HOP_LIMIT_M,
    media: bool = True,
) -> list[dict[str, Any]]:
    """Every cell's `episodes` seeded sequences in one batch; writes `summary.json`, `summary.csv`
    and `hop.png` into `out`, and with `media` one sequence of the middle height (`write_sequence`);
    returns the table's rows."""
    env = evaluator.env
    if not isinstance(env.task, HopTask):
        raise ValueError(f"the hop evaluation needs a policy of the hop task, not {env.task.name!r}")
    cells = hop_cells(limit_m, env.params.control_frequency_hz)
    commands = np.array([c["command"] for c in cells], np.float32)
    end_step = round(SEQUENCE_S / env.dt)
    ends = [end_step if c[0] > 0.0 else env.params.horizon_steps for c in commands]
    conditions = Conditions.grid(
        env.params.drop_height,
        len(cells),
        command=commands,
        end_step=np.array(ends),
        hold=[c["hold"] for c in cells],
    )
    lengths, task = evaluator.final_task(policy, conditions, episodes, seed)
    control_dt = env.dt * env.action_repeat
    summaries = [
        {
            "cell": cell["kind"],
            "hold": cell["hold"],
            **summarise_cell(
                commands[i],
                lengths[i],
                task.hops[i],
                task.log[i],
                control_dt,
                SEQUENCE_S,
                evaluator.horizon_s,
            ),
        }
        for i, cell in enumerate(cells)
    ]
    outputs = Outputs(out)
    meta = {
        "experiment": "hop",
        "engine": evaluator.engine,
        "episodes": episodes,
        "seed": seed,
        "limit_m": limit_m,
        "sequence_hops": LOGGED_HOPS,
        "sequence_s": SEQUENCE_S,
        "stand_after_s": STAND_AFTER_S,
        "horizon_s": evaluator.horizon_s,
        "control_frequency_hz": env.params.control_frequency_hz,
        "drop_height_m": env.params.drop_height,
        "hopper_mjx_version": __version__,
    }
    write_json(outputs, "summary.json", {"meta": meta, "cells": summaries})
    table = [_table_row(s) for s in summaries]
    outputs.write("summary.csv", lambda tmp: write_csv(tmp, table))
    outputs.write("hop.png", lambda tmp: plot_hops(tmp, summaries, meta))
    if media:
        write_sequence(evaluator, policy, outputs, commands[len(APEX_FRACTIONS) // 2], seed)
    return table


def write_sequence(
    evaluator: AnyEvaluator, policy: LinearPolicy, outputs: Outputs, command: np.ndarray, seed: int
) -> None:
    """One seeded sequence of `command`, rendered: `sequence.mp4` (real time, from the drop) and
    `sequence_strip.png`, one hop phase by phase (`hop_phases`)."""
    env = evaluator.env
    control_s = env.action_repeat * env.dt
    every = max(1, round(MEDIA_RECORD_S / control_s))
    count = math.ceil(SEQUENCE_S / (every * control_s))
    conditions = Conditions.grid(env.params.drop_height, 1, command=command[None])
    lengths, records = evaluator.trace(policy, 1, seed, every, count, conditions)
    t = np.arange(count + 1) * every * control_s
    shown = t <= lengths[0] + 1e-9
    qpos, act, t = records["qpos"][0][shown], records["act"][0][shown], t[shown]
    gaps = env.clearance(qpos.astype(np.float64), np)
    # Fixed, near the floor's level and on the stance's foot, so that the floor shows under the foot.
    x, y, _ = env.foot(qpos[-1].astype(np.float64), np)
    camera = Camera(distance=0.5, elevation=-3.0, lookat=(float(x), float(y), 0.12))
    video = render_frames(env.mj_model, qpos[::4], act[::4], camera=camera, width=480, height=360)
    outputs.write("sequence.mp4", lambda tmp: save_mp4(tmp, video, fps=1.0 / (4 * every * control_s)))
    picks = hop_phases(gaps, qpos[:, env.frame_qadr + 2], env.params.task.flight_clearance_m, STRIP_HOP)
    if picks is None:
        return
    index = list(picks.values())
    images = render_frames(env.mj_model, qpos[index], act[index], camera=camera)
    asked = f"{1e3 * command[0]:.1f} mm commanded in place"
    title = f"flight {STRIP_HOP + 1} after the drop landed, {asked} (seed {seed})"
    outputs.write(
        "sequence_strip.png",
        lambda tmp: plot_strip(tmp, images, t[index], gaps[index], title, labels=list(picks)),
    )


def hop_phases(gaps: np.ndarray, frame_z: np.ndarray, clearance: float, hop: int) -> dict[str, int] | None:
    """Record indices of the `hop`-th flight's phases, from the foot's clearance and the frame's
    height: the crouch (the frame lowest since the last touchdown), the thrust (halfway from there to
    the take-off), the take-off, the apex and the touchdown. None if fewer flights were recorded."""
    up = gaps > clearance
    takeoffs = np.flatnonzero(up[1:] & ~up[:-1]) + 1
    landings = np.flatnonzero(~up[1:] & up[:-1]) + 1
    if len(takeoffs) <= hop or not np.any(landings > takeoffs[hop]):
        return None
    takeoff = int(takeoffs[hop])
    before = landings[landings < takeoff]
    stance = int(before[-1]) if before.size else 0
    touchdown = int(landings[landings > takeoff][0])
    crouch = stance + int(np.argmin(frame_z[stance:takeoff]))
    return {
        "crouch": crouch,
        "thrust": (crouch + takeoff) // 2,
        "take-off": takeoff,
        "apex": takeoff + int(np.argmax(gaps[takeoff:touchdown])),
        "touchdown": touchdown,
    }


def _table_row(s: dict[str, Any]) -> dict[str, Any]:
    def mm(v: float | None) -> float | None:
        return None if v is None else round(1e3 * v, 2)

    def rel(v: float | None) -> float | None:
        return None if v is None else round(v, 3)

    low, high = s["standing_ci95"]
    return {
        "cell": s["cell"],
        "apex_mm": mm(s["command"][0]),
        "standing": f"{s['standing_fraction']:.0%} [{low:.0%}, {high:.0%}]",
        "hops": s["hops_median"],
        "apex_median_mm": mm(s["apex_median_m"]),
        "apex_err_median": rel(s["apex_error_median_rel"]),
        "apex_err_p90": rel(s["apex_error_p90_rel"]),
        "landing_err_median": rel(s["landing_error_median_rel"]),
        "drift_median_mm": mm(s["landing_drift_median_m"]),
    }


def plot_hops(path: Path, summaries: list[dict[str, Any]], meta: dict[str, Any]) -> None:
    """The apex against the command (in place), the landings against the commanded displacements,
    and every cell's standing fraction."""
    fig, (apex_ax, land_ax, stand_ax) = plt.subplots(1, 3, figsize=(16, 4.8))
    in_place = [s for s in summaries if s["command"][0] > 0 and s["landing_drift_median_m"] is not None]
    apex_ax.plot(*[[1e3 * s["command"][0] for s in in_place]] * 2, "k:", label="apex = command")
    for hold in sorted({s["hold"] for s in in_place}):
        cells = [s for s in in_place if s["hold"] == hold]
        asked = np.array([1e3 * s["command"][0] for s in cells])
        rate = f"{meta['control_frequency_hz'] / hold:g} Hz"
        low = [1e3 * (s["apex_p10_m"] or np.nan) for s in cells]
        high = [1e3 * (s["apex_p90_m"] or np.nan) for s in cells]
        line = apex_ax.plot(asked, [1e3 * (s["apex_median_m"] or np.nan) for s in cells], "o-")[0]
        line.set_label(f"median apex, deciding at {rate}")
        apex_ax.fill_between(
            asked, low, high, alpha=0.2, color=line.get_color(), label="10th-90th percentile"
        )
    apex_ax.axhline(1e3 * meta["limit_m"], color="tab:red", lw=0.8, label="limit study's highest hop")
    apex_ax.set(xlabel="commanded apex (mm)", ylabel="apex: foot clearance (mm)", title="hops in place")
    apex_ax.legend(fontsize=7, loc="lower right")
    for s in summaries:
        if s["landing_error_median_rel"] is None:
            continue
        dx, dy = (1e3 * v for v in s["command"][1:])
        land_ax.plot(dx, dy, "kx")
        if s["landing_median_m"] is not None:
            mx, my = (1e3 * v for v in s["landing_median_m"])
            land_ax.annotate("", (mx, my), (0, 0), arrowprops={"arrowstyle": "->", "color": "tab:blue"})
    land_ax.plot([], [], "kx", label="commanded landing")
    land_ax.plot([], [], color="tab:blue", label="median landing")
    land_ax.set(xlabel="x, heading axes (mm)", ylabel="y (mm)", title="directional hops", aspect="equal")
    land_ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=2)
    fractions = [s["standing_fraction"] for s in summaries]
    errors = np.array(
        [
            [s["standing_fraction"] - s["standing_ci95"][0], s["standing_ci95"][1] - s["standing_fraction"]]
            for s in summaries
        ]
    )
    stand_ax.bar(range(len(summaries)), fractions, yerr=errors.clip(0.0).T, color="tab:green", capsize=2)
    stand_ax.set_xticks(range(len(summaries)), [s["cell"] for s in summaries], rotation=90, fontsize=6)
    stand_ax.set(ylabel="sequences that end standing", ylim=(0, 1.05), title="standing (95% interval)")
    fig.suptitle(
        f"hop evaluation, {meta['engine']}: {meta['episodes']} sequences of {meta['sequence_hops']} hops "
        f"per cell (seed {meta['seed']})"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
