"""The paper's three claims for one policy file, on MJX and on native MuJoCo, as the README's table.

Claims (paper Sec. V): the 1 m drop is stood; the policy trained at 1000 Hz still stands when run at
500 Hz and "in most cases" at 200 Hz, its target held between decisions; it stands "up to ten minutes".
Each condition is `--episodes` seeded 1 m drops (the 10-minute stand: `--long-episodes`), the same
seeds on both engines; success rates come with 95% Wilson intervals. Every table and figure of the
experiments (`frequency` with holds 1, 2, 5 and `long`) is written under `--out/<engine>/`, and the
table (`--out/claims.md`) is read back from them.

Usage: python experiments/paper_claims.py --policy policies/paper.npz --out results/paper_claims
       [--episodes 100] [--long-episodes 20] [--seed 0] [--engines mjx native]
(About 15 minutes on 2 CPU cores at the defaults.)
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import time
from pathlib import Path

HOLDS = (1, 2, 5)  # 1000, 500, 200 Hz


def _column(folder: Path) -> dict[str, str]:
    """One engine's column, read back from the experiments' tables in `folder`."""
    from hopper_mjx.evaluate import success_cell  # after main() has set up JAX's devices

    column = {}
    meta = json.loads((folder / "frequency.json").read_text())
    with open(folder / "frequency.csv") as f:
        for row in csv.DictReader(f):
            if row["controller"] == "policy":
                hz = float(row["control_hz"])
                label = "(the trained rate)" if hz == meta["control_frequency_hz"] else "target held"
                up = round(float(row["success"]) * meta["episodes"])
                column[f"{hz:g} Hz, {label}".replace(", (", " (")] = success_cell(up, meta["episodes"])
    with open(folder / "long.csv") as f:
        stands = list(csv.DictReader(f))
    up = [r for r in stands if r["stays_up"] == "True"]
    column["10 minutes"] = success_cell(len(up), len(stands))
    yaw = [abs(float(r["final_yaw_deg"])) for r in up]
    column["largest yaw after 10 minutes (deg)"] = f"{max(yaw):.1f}" if yaw else "-"
    return column


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="policies/paper.npz")
    parser.add_argument("--out", default="results/paper_claims")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--long-episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--engines",
        nargs="*",
        choices=("mjx", "native"),
        default=("mjx", "native"),
        help="engines to run (none: only rebuild the table from the results already in --out)",
    )
    args = parser.parse_args()

    from hopper_mjx import cli

    cli.prepare_jax("all")  # every core a device, the command's compilation cache, quiet collectives
    from hopper_mjx import evaluate as ev
    from hopper_mjx.config import from_dict
    from hopper_mjx.policy import load_policy

    policy, raw = load_policy(args.policy)
    params = from_dict(raw).env
    for engine in args.engines:
        out = Path(args.out) / engine
        t0 = time.perf_counter()
        ev.frequency_experiment(
            ev.build_evaluator(params, engine), policy, out, args.episodes, args.seed, HOLDS
        )
        rates_s = time.perf_counter() - t0
        long_params = dataclasses.replace(params, horizon_steps=ev.LONG_HORIZON_STEPS)
        t0 = time.perf_counter()
        ev.long_experiment(
            ev.build_evaluator(long_params, engine), policy, out, args.long_episodes, args.seed
        )
        print(f"{engine}: rates {rates_s:.0f} s, long stand {time.perf_counter() - t0:.0f} s", flush=True)

    table = {
        e: _column(Path(args.out) / e)
        for e in ("mjx", "native")
        if (Path(args.out) / e / "long.csv").exists()
    }
    rows = list(next(iter(table.values())))
    lines = [
        "| condition (1 m drops) | " + " | ".join(table) + " |",
        "|---|" + "---|" * len(table),
        *(f"| {r} | " + " | ".join(table[e].get(r, "") for e in table) + " |" for r in rows),
    ]
    text = "\n".join(lines)
    print(text)
    (Path(args.out) / "claims.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
