"""How a policy answers a push on the frame, and where that answer runs out: traces and a table.

Each policy stands the task's drop; at `--push-time` s a horizontal push of each impulse (N s, over
the 0.1 s `PUSH_DURATION_S` of `hopper-mjx evaluate --experiment push`) hits the frame's centre
of mass, from each of `--directions` evenly spaced directions. Per impulse the table gives how many
directions stood `--after` s more, the peak frame-edge elevation (the 40 deg termination limit) and
leg tilt, how long the motor of the cable the policy shortens most ran at its full speed (its
`ctrlrange`, 0.3 m/s in `assets/hopper.xml`) and how short that cable's rest length got (the model's
floor is 1 mm). The figure shows one direction's traces around the push, one column per policy.

Usage: python experiments/push_response.py [--policies policies/previous_robust_stage1.npz]
       [--impulses 1 1.5 1.75 2 2.5] [--engine mjx] [--seed 0] [--out docs/results/push_response.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from hopper_mjx import cli
from hopper_mjx import evaluate as ev
from hopper_mjx.conditions import Conditions, push
from hopper_mjx.config import from_dict
from hopper_mjx.policy import load_policy

FULL_SPEED = 0.98  # a motor within 2% of its speed limit counts as running at full speed


def traces(
    path: str, impulses: list[float], directions: int, push_s: float, after_s: float, engine: str, seed: int
) -> dict:
    """Per (impulse, direction) episode and control step (`trace`, recorded every step from the start):
    leg tilt and frame-edge elevation (deg), rest lengths (m) and whether the episode is still up;
    plus the env that ran them."""
    policy, raw = load_policy(path)
    evaluator = ev.build_evaluator(from_dict(raw).env, engine)
    env = evaluator.env
    angles = np.linspace(0.0, 2 * np.pi, directions, endpoint=False)
    n = len(impulses) * directions
    conditions = push(
        Conditions.nominal(env.params.drop_height, n, np),
        np.repeat(impulses, directions),
        np.full(n, push_s),
        np.tile(angles, len(impulses)),
        ev.PUSH_DURATION_S,
        env.dt,
    )
    steps = round((push_s + after_s) / (env.dt * env.action_repeat))
    lengths, records = evaluator.trace(policy, n, seed, 1, steps, conditions)
    t = np.arange(steps + 1) * env.dt * env.action_repeat
    # The trace ends with its last record, so an episode up until then has that length: it stood
    # (one that fell at the very last step would read the same). Else the record where it fell is out.
    stood = lengths >= t[-1]
    shape = (len(impulses), directions, steps + 1)
    return {
        "env": env,
        "leg": records["leg_tilt_deg"].reshape(shape),
        "frame": records["frame_tilt_deg"].reshape(shape),
        "act": records["act"].reshape(*shape, -1),
        "alive": ((t[None, :] < lengths[:, None]) | stood[:, None]).reshape(shape),
        "t": t,
    }


def table(name: str, run: dict, impulses: list[float], push_s: float) -> list[str]:
    """Markdown rows: medians over the directions, measured from the push to the episode's end."""
    env, t = run["env"], run["t"]
    after = t >= push_s
    speed_limit = float(env.mj_model.actuator_ctrlrange[0, 1])
    rows = []
    for i, impulse in enumerate(impulses):
        alive = run["alive"][i] & after
        frame = np.where(alive, run["frame"][i], 0.0).max(1)
        leg = np.where(alive, run["leg"][i], 0.0).max(1)
        act = run["act"][i]  # (direction, step, cable)
        start = act[:, np.argmax(after) - 1]
        lead = np.argmax(start - np.where(alive[..., None], act, np.inf).min(1), axis=1)
        lead_act = act[np.arange(len(lead)), :, lead]
        speed = np.abs(np.diff(lead_act, axis=1, prepend=lead_act[:, :1])) / (t[1] - t[0])
        full_s = ((speed >= FULL_SPEED * speed_limit) & alive).sum(1) * (t[1] - t[0])
        shortest = np.where(alive, lead_act, np.inf).min(1)
        stood = int(run["alive"][i][:, -1].sum())
        rows.append(
            f"| {name} | {impulse:g} | {stood}/{len(frame)} | {np.median(frame):.1f} | "
            f"{np.median(leg):.1f} | {np.median(full_s):.3f} | {100 * np.median(shortest):.2f} |"
        )
    return rows


def figure(runs: dict[str, dict], impulses: list[float], push_s: float, out: Path) -> None:
    fig, axes = plt.subplots(3, len(runs), figsize=(6 * len(runs), 8), sharex=True, squeeze=False)
    for col, (name, run) in enumerate(runs.items()):
        t = run["t"]
        window = (t >= push_s - 0.2) & (t <= push_s + 1.5)
        for i, impulse in enumerate(impulses):
            alive = run["alive"][i, 0]
            act = run["act"][i, 0]
            lead = np.argmax(act[np.argmax(t >= push_s)] - np.where(alive[:, None], act, np.inf).min(0))
            for ax, y in zip(
                axes[:, col],
                (run["frame"][i, 0], run["leg"][i, 0], 100 * act[:, lead]),
                strict=True,
            ):
                ax.plot(t[window], np.where(alive, y, np.nan)[window], label=f"{impulse:g} N s")
        axes[0, col].axhline(run["env"].params.frame_tilt_limit_deg, color="k", lw=0.8, ls="--")
        axes[0, col].set_title(f"{name}: push at {push_s:g} s, direction 0")
        axes[0, col].legend(fontsize=8)
        axes[2, col].set_xlabel("time (s)")
    axes[0, 0].set_ylabel("frame-edge elevation (deg)")
    axes[1, 0].set_ylabel("leg tilt (deg)")
    axes[2, 0].set_ylabel("rest length of the cable\nshortened most (cm)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", nargs="+", default=["policies/previous_robust_stage1.npz"])
    parser.add_argument("--impulses", nargs="+", type=float, default=[1.0, 1.5, 1.75, 2.0, 2.5])
    parser.add_argument("--directions", type=int, default=8)
    parser.add_argument("--push-time", type=float, default=5.0)
    parser.add_argument("--after", type=float, default=2.0)
    parser.add_argument("--engine", choices=("mjx", "native"), default="mjx")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes' starts")
    parser.add_argument("--out", default="docs/results/push_response.png")
    args = parser.parse_args()
    cli.prepare_jax("all")  # every core a device, the command's compilation cache, quiet collectives

    settings = (args.impulses, args.directions, args.push_time, args.after, args.engine, args.seed)
    runs = {Path(p).stem: traces(p, *settings) for p in args.policies}
    lines = [
        "| policy | impulse (N s) | stood | peak frame-edge elevation (deg) | peak leg tilt (deg) | "
        "lead motor at full speed (s) | shortest rest length (cm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, run in runs.items():
        lines += table(name, run, args.impulses, args.push_time)
    print("\n".join(lines))
    print(f"medians over {args.directions} directions; figure: {args.out}")
    figure(runs, args.impulses, args.push_time, Path(args.out))


if __name__ == "__main__":
    main()
