"""What the experiments write: summaries of episode lengths, CSV and JSON files, figures, the GIF.
Everything goes through `hopper_mjx.files.Outputs`: atomically, and never over a file of the user's."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

from hopper_mjx.evaluate.engine import AnyEvaluator
from hopper_mjx.files import Outputs
from hopper_mjx.intervals import wilson_interval

if "inline" not in matplotlib.get_backend():  # a notebook keeps its inline figures
    matplotlib.use("Agg")
import matplotlib.animation
import matplotlib.pyplot as plt

GIF_FPS = 25  # half the frames experiment's 50 records per second: the landing in slow motion
COLOURS = {"policy": "tab:blue", "lqr": "tab:orange", "zero": "tab:gray"}


def reached(lengths_s: np.ndarray, horizon_s: float) -> np.ndarray:
    """Which episodes lasted the horizon (lengths are whole steps, so exact up to round-off)."""
    return lengths_s >= horizon_s - 1e-9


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


def write_csv(path: Path, table: list[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)


def write_json(out: Outputs, name: str, value: Any) -> Path:
    return out.write_text(name, json.dumps(value, indent=1) + "\n")


def write_outputs(
    out: Outputs, name: str, column: str, values: Sequence[float], results: dict[str, np.ndarray], meta: dict
) -> list[dict[str, Any]]:
    """`name`.csv (one row per controller and condition) and `name`.json (meta and every episode)."""
    table = [
        {"controller": ctrl, column: value, **summarise(lengths[i], meta["horizon_s"])}
        for ctrl, lengths in results.items()
        for i, value in enumerate(values)
    ]
    out.write(f"{name}.csv", lambda tmp: write_csv(tmp, table))
    raw = {**meta, column: list(values), "lengths_s": {k: v.tolist() for k, v in results.items()}}
    write_json(out, f"{name}.json", raw)
    return table


def plot_sweep(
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
        long = max(len(t) for t in ticks) > 6  # labels like "stiffness x0.8" would overlap
        bottom.set_xticks(x, ticks, rotation=25 if long else 0, ha="right" if long else "center")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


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


def plot_long(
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


def plot_strip(
    path: Path,
    images: list[np.ndarray],
    t: np.ndarray,
    gaps: np.ndarray,
    title: str,
    labels: Sequence[str] | None = None,
) -> None:
    """Rendered frames in rows of four, each titled with its label (if any), time and the foot's height."""
    cols = min(len(images), 4)
    rows = -(-len(images) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.3 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    names = labels or [""] * len(images)
    for ax, image, time, gap, name in zip(axes.ravel(), images, t, gaps, names, strict=False):
        ax.imshow(image)
        # Below 1 mm the cap is in contact (soft contacts let it sink a little at impact).
        where = "foot on the floor" if gap <= 1e-3 else f"foot {gap * 100:.1f} cm up"
        ax.set_title(f"{name + ': ' if name else ''}t = {time:.2f} s, {where}", fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_gif(path: Path, images: list[np.ndarray], t: np.ndarray) -> None:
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
