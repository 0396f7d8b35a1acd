"""A quick screen of candidate policies at the conditions that have decided every robust candidate.

The full robustness table (`experiments/robustness.py`: 100 episodes per condition, two engines)
takes hours on this machine. Before a candidate earns that, this screen runs, on MJX, a few episodes
at each of: drops from 0.25, 0.3, 0.4, 1 and 1.5 m; pushes of 1.5, 2 and 2.5 N s on the frame at a
random time in the push experiment's window (from the 1 m drop); the target held for 125 and 100 Hz;
and motor speed x0.7, cable stiffness x1.2 and frame mass x1.2. The cells on the nominal model run
in one batch and the parameter cells in another: a batch with any scaled parameter runs on the
per-row-model program, several times slower per step, so mixing them would slow every cell.

Episode e of every cell starts from the same seed (`--seed`); push times and directions are drawn
from `--seed` + 1. Success is standing the whole horizon. One table row per policy, `k/n` per cell.

Usage: python experiments/screen.py [--episodes 20] [--seed 11] [--no-parameters] POLICY.npz [...]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hopper_mjx import cli
from hopper_mjx import evaluate as ev
from hopper_mjx.conditions import Conditions
from hopper_mjx.config import from_dict
from hopper_mjx.policy import load_policy

HEIGHTS_M = (0.25, 0.3, 0.4, 1.0, 1.5)
IMPULSES_N_S = (1.5, 2.0, 2.5)
HOLDS = (8, 10)  # control steps a target is held: 125 and 100 Hz at the policies' 1 kHz
PARAMETERS = {
    "motor x0.7": ("motor_speed_scale", 0.7),
    "stiffness x1.2": ("stiffness_scale", 1.2),
    "frame mass x1.2": ("frame_mass_scale", 1.2),
}


def nominal_cells(evaluator: ev.AnyEvaluator, episodes: int, seed: int) -> tuple[list[str], Conditions]:
    """(labels, conditions of shape (cell, episode)) of the cells on the nominal model."""
    env = evaluator.env
    rate_hz = env.params.control_frequency_hz
    labels = [f"{h:g} m" for h in HEIGHTS_M] + [f"{i:g} N s" for i in IMPULSES_N_S]
    labels += [f"{rate_hz / k:g} Hz" for k in HOLDS]
    c = len(labels)
    rows = Conditions.nominal(env.params.drop_height, c * episodes, np)
    rows = rows.replace(**{k: v.reshape(c, episodes, *v.shape[1:]) for k, v in vars(rows).items()})
    rows.drop_height[: len(HEIGHTS_M)] = np.array(HEIGHTS_M)[:, None]
    pushes, _, _ = ev.push_conditions(env.params.drop_height, IMPULSES_N_S, episodes, seed + 1, env.dt)
    cells = slice(len(HEIGHTS_M), len(HEIGHTS_M) + len(IMPULSES_N_S))
    for name in ("push_start_step", "push_end_step", "push_force"):
        getattr(rows, name)[cells] = getattr(pushes, name)
    for i, k in enumerate(HOLDS):
        rows.hold[len(HEIGHTS_M) + len(IMPULSES_N_S) + i] = k
    return labels, rows


def parameter_cells(evaluator: ev.AnyEvaluator) -> tuple[list[str], Conditions]:
    """(labels, one conditions row per cell) of the cells that scale a model parameter."""
    columns = {name: np.ones(len(PARAMETERS)) for name, _ in PARAMETERS.values()}
    for i, (name, scale) in enumerate(PARAMETERS.values()):
        columns[name][i] = scale
    return list(PARAMETERS), Conditions.grid(evaluator.env.params.drop_height, len(PARAMETERS), **columns)


def screen(path: str, episodes: int, seed: int, parameters: bool) -> tuple[list[str], list[int]]:
    """(cell labels, episodes that stood the horizon in each) of one policy file."""
    policy, raw = load_policy(path)
    evaluator = ev.build_evaluator(from_dict(raw).env)  # built once per task, shared by its policies
    batches = [nominal_cells(evaluator, episodes, seed)]
    if parameters:
        batches.append(parameter_cells(evaluator))
    labels, stood = [], []
    for names, conditions in batches:
        lengths = evaluator.lengths_s(policy, "policy", conditions, episodes, seed)
        labels += names
        stood += [int(n) for n in ev.reached(lengths, evaluator.horizon_s).sum(axis=1)]
    return labels, stood


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policies", nargs="+")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--no-parameters", action="store_true", help="skip the parameter cells")
    args = parser.parse_args()
    cli.prepare_jax("all")  # every core a device, the command's compilation cache, quiet collectives
    header_done = False
    for path in args.policies:
        t0 = time.perf_counter()
        labels, stood = screen(path, args.episodes, args.seed, not args.no_parameters)
        if not header_done:
            print("| policy | " + " | ".join(labels) + " | s |")
            print("|---" * (len(labels) + 2) + "|")
            header_done = True
        cells = " | ".join(f"{k}/{args.episodes}" for k in stood)
        print(f"| {path} | {cells} | {time.perf_counter() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    main()
