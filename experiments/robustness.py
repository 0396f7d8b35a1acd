"""How robust the shipped policies are, on MJX and on native MuJoCo: the README's robustness table.

For each policy file and engine, the experiments of `hopper-mjx evaluate` run into
`--out/<policy>/<engine>/<experiment>/` (figures, CSV, JSON): drop heights, control rate (target held),
a push on the frame, model parameters, sensor noise and latency, and the 10-minute stand. The LQR
acts on the true state and does not depend on a policy: it runs once per engine and experiment (on
the first policy's task) into `--out/lqr/<engine>/<experiment>/`, which `--no-lqr` leaves as it is,
so that rerunning a policy keeps the LQR's results. Every condition sees the same seeds on both
engines; success (the whole 20 s horizon, or 10 minutes) comes with its 95% Wilson interval.
`--out/robustness.md` is then read back from the CSVs, one row per condition, so `--engines` with no
engine rebuilds it from results already there.

Usage: python experiments/robustness.py [--policies policies/paper.npz policies/robust.npz]
       [--out results/robustness] [--episodes 100] [--long-episodes 20] [--seed 0]
       [--engines mjx native] [--experiments heights frequency push parameters sensors long] [--no-lqr]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import time
from pathlib import Path

SWEEPS = ("heights", "frequency", "push", "parameters", "sensors")
COLUMNS = {  # experiment -> its condition column and how a value reads in the table
    "heights": ("height_m", lambda v: f"drop {float(v):g} m"),
    "frequency": ("control_hz", lambda v: f"{float(v):g} Hz (held)"),
    "push": ("impulse_n_s", lambda v: f"push {float(v):g} N s"),
    "parameters": ("change", str),
    "sensors": ("noise_pos_vel_latency", lambda v: f"sensors {v}"),
}
MAX_HEIGHT_M = 1.5  # the robustness target's range: 0.02 to 1.5 m
LQR = "lqr"  # the LQR's results folder under --out, beside the policies'


def _read(folder: Path, experiment: str) -> dict[str, dict[str, str]]:
    """{controller: {condition label: cell}} of one experiment's results in `folder`."""
    from hopper_mjx.evaluate import success_cell  # after main() has set up JAX's devices

    cells: dict[str, dict[str, str]] = {}
    if experiment == "long":
        if not (folder / "long.csv").exists():
            return cells
        with open(folder / "long.csv") as f:
            stands = list(csv.DictReader(f))
        up = sum(r["stays_up"] == "True" for r in stands)
        return {"policy": {"stand 10 minutes": success_cell(up, len(stands))}}
    path = folder / f"{experiment}.csv"
    if not path.exists():
        return cells
    episodes = json.loads((folder / f"{experiment}.json").read_text())["episodes"]
    column, label = COLUMNS[experiment]
    with open(path) as f:
        for row in csv.DictReader(f):
            if experiment == "heights" and float(row[column]) > MAX_HEIGHT_M + 1e-9:
                continue
            up = round(float(row["success"]) * episodes)
            cells.setdefault(row["controller"], {})[label(row[column])] = success_cell(up, episodes)
    return cells


def write_table(out: Path, policies: list[str], engines: tuple[str, ...]) -> str:
    """The markdown table of every result under `out`, columns policy x engine then the LQR's."""
    columns: dict[str, dict[str, str]] = {}
    for name in policies:
        for engine in engines:
            for experiment in (*SWEEPS, "long"):
                found = _read(out / name / engine / experiment, experiment)
                columns.setdefault(f"{name} ({engine})", {}).update(found.get("policy", {}))
                if name == policies[0]:
                    found = _read(out / LQR / engine / experiment, experiment)
                    columns.setdefault(f"LQR ({engine})", {}).update(found.get("lqr", {}))
    rows = list(dict.fromkeys(label for column in columns.values() for label in column))
    names = [c for c in columns if columns[c]]
    lines = ["| condition | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for label in rows:
        lines.append(f"| {label} | " + " | ".join(columns[c].get(label, "-") for c in names) + " |")
    table = "\n".join(lines) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "robustness.md").write_text(table)
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", nargs="+", default=["policies/paper.npz", "policies/robust.npz"])
    parser.add_argument("--out", default="results/robustness")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--long-episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--engines", nargs="*", choices=("mjx", "native"), default=("mjx", "native"))
    parser.add_argument("--experiments", nargs="+", choices=(*SWEEPS, "long"), default=(*SWEEPS, "long"))
    parser.add_argument("--no-lqr", action="store_true", help="evaluate the policies only")
    args = parser.parse_args()
    names = [Path(p).stem for p in args.policies]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated or LQR in names:  # one policy's results would overwrite another's, or the LQR's
        what = f"{', '.join(repeated)} named twice" if repeated else f"'{LQR}' is the LQR's folder"
        parser.error(f"--policies: {what}: each policy's results go to --out/<its file name>/; rename one")

    from hopper_mjx import cli

    cli.prepare_jax("all")  # every core a device, the command's compilation cache, quiet collectives
    from hopper_mjx import evaluate as ev
    from hopper_mjx.config import from_dict
    from hopper_mjx.policy import load_policy

    out = Path(args.out)
    runs = [(name, path, "policy") for name, path in zip(names, args.policies, strict=True)]
    if not args.no_lqr:
        runs.append((LQR, args.policies[0], "lqr"))
    for name, path, controller in runs:
        policy, raw = load_policy(path)
        params = from_dict(raw).env
        for engine in args.engines:
            for experiment in args.experiments:
                if controller == "lqr" and experiment in ("sensors", "long"):
                    continue  # the LQR reads the true state and has no 10-minute row
                folder = out / name / engine / experiment
                t0 = time.perf_counter()
                horizon = ev.EXPERIMENTS[experiment].horizon_steps or params.horizon_steps
                evaluator = ev.build_evaluator(dataclasses.replace(params, horizon_steps=horizon), engine)
                episodes = args.long_episodes if experiment == "long" else args.episodes
                ev.run_experiment(experiment, evaluator, policy, folder, episodes, args.seed, (controller,))
                print(f"{name} {engine} {experiment}: {time.perf_counter() - t0:.0f} s", flush=True)
    print(write_table(out, names, ("mjx", "native")))


if __name__ == "__main__":
    main()
