"""Figures from metric rows (paper Fig. 2 style): episode length in seconds against episodes."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

if "inline" not in matplotlib.get_backend():  # a notebook keeps its inline figures
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def plot_learning_curve(
    runs: Sequence[Sequence[dict[str, Any]]],
    path: str | Path,
    horizon_s: float,
    labels: Sequence[str] | None = None,
    title: str = "ARS on the tensegrity hopper",
) -> None:
    """One curve per run; with several runs, also their mean and min-max band on a common episode grid.

    The solid line is the mean length of the iteration's perturbed rollouts (what the paper plots);
    dots are evaluations of the noiseless policy, where the run recorded them.
    """
    fig, ax = plt.subplots(figsize=(7, 4))
    labels = labels or [f"run {i}" for i in range(len(runs))]
    for rows, label in zip(runs, labels, strict=True):
        episodes = [r["episodes"] for r in rows]
        ax.plot(
            episodes,
            [r["training/mean_length_s"] for r in rows],
            lw=1,
            alpha=0.5 if len(runs) > 1 else 1.0,
            label=f"{label}: rollouts",
        )
        evals = [(r["episodes"], r["eval/mean_length_s"]) for r in rows if "eval/mean_length_s" in r]
        if evals:
            ax.plot(*zip(*evals, strict=True), "o", ms=3, label=f"{label}: evaluation")
    if len(runs) > 1:
        grid, curves = _on_common_grid(runs)
        ax.fill_between(grid, curves.min(0), curves.max(0), color="k", alpha=0.15, label="min-max")
        ax.plot(grid, curves.mean(0), "k", lw=2, label=f"mean of {len(runs)} runs")
    _finish(fig, ax, path, horizon_s, title)


def _on_common_grid(runs: Sequence[Sequence[dict[str, Any]]]) -> tuple[np.ndarray, np.ndarray]:
    """Rollout mean lengths of several runs interpolated onto one episode grid (up to the shortest run)."""
    end = min(rows[-1]["episodes"] for rows in runs)
    grid = np.linspace(0, end, 200)
    curves = np.stack(
        [
            np.interp(grid, [r["episodes"] for r in rows], [r["training/mean_length_s"] for r in rows])
            for rows in runs
        ]
    )
    return grid, curves


def plot_learning_curves_by_group(
    groups: dict[str, Sequence[Sequence[dict[str, Any]]]], path: str | Path, horizon_s: float
) -> None:
    """A sweep's comparison: per setting, the mean over its seeds and the min-max band."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, runs in groups.items():
        grid, curves = _on_common_grid(runs)
        (line,) = ax.plot(grid, curves.mean(0), lw=1.5, label=f"{label} ({len(runs)} seeds)")
        ax.fill_between(grid, curves.min(0), curves.max(0), color=line.get_color(), alpha=0.15)
    _finish(fig, ax, path, horizon_s, "ARS sweep: mean episode length of the rollouts")


def _finish(fig, ax, path: str | Path, horizon_s: float, title: str) -> None:
    ax.axhline(horizon_s, color="gray", ls="--", lw=0.8)
    ax.set_xlabel("episodes")
    ax.set_ylabel("mean episode length (s)")
    ax.set_ylim(0, horizon_s * 1.05)
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
