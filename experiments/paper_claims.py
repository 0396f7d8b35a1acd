"""The paper's three claims for one policy file, on MJX and on native MuJoCo, as the README's table.

Claims (paper Sec. V): the 1 m drop is stood; the policy trained at 1000 Hz still stands when run at
500 Hz and "in most cases" at 200 Hz, its target held between decisions; it stands "up to ten minutes".
Each condition is `--episodes` seeded 1 m drops (the 10-minute stand: `--long-episodes`), the same
seeds on both engines; success rates come with 95% Wilson intervals. Every table and figure of the
experiments (`frequency` with holds 1, 2, 5 and `long`) is written under `--out/<engine>/`.

Usage: python experiments/paper_claims.py --policy policies/paper.npz --out results/paper_claims
       [--episodes 100] [--long-episodes 20] [--seed 0] [--engines mjx native]
(About 15 minutes on 2 CPU cores at the defaults.)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

HOLDS = (1, 2, 5)  # 1000, 500, 200 Hz


def _cell(row: dict) -> str:
    return f"{row['success']:.0%} [{row['success_ci95_low']:.0%}, {row['success_ci95_high']:.0%}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="policies/paper.npz")
    parser.add_argument("--out", default="results/paper_claims")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--long-episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--engines", nargs="+", choices=("mjx", "native"), default=("mjx", "native"))
    args = parser.parse_args()

    import jax

    from hopper_mjx.distributed import available_cores

    jax.config.update("jax_num_cpu_devices", available_cores())
    from hopper_mjx import evaluate as ev
    from hopper_mjx.config import from_dict
    from hopper_mjx.policy import load_policy

    policy, raw = load_policy(args.policy)
    params = from_dict(raw).env
    table: dict[str, dict[str, str]] = {}
    for engine in args.engines:
        out = Path(args.out) / engine
        t0 = time.perf_counter()
        rates = ev.frequency_experiment(
            ev.build_evaluator(params, engine), policy, out, args.episodes, args.seed, HOLDS
        )
        rates_s = time.perf_counter() - t0
        long_params = dataclasses.replace(params, horizon_steps=ev.LONG_HORIZON_STEPS)
        t0 = time.perf_counter()
        stands = ev.long_experiment(
            ev.build_evaluator(long_params, engine), policy, out, args.long_episodes, args.seed
        )
        long_s = time.perf_counter() - t0
        column = {}
        for row in rates:
            if row["controller"] == "policy":
                column[f"{row['control_hz']:g} Hz, target held ({args.episodes} drops)"] = _cell(row)
        up = sum(r["stays_up"] for r in stands)
        low, high = ev.wilson_interval(up, len(stands))
        column[f"10 minutes ({args.long_episodes} drops)"] = f"{up / len(stands):.0%} [{low:.0%}, {high:.0%}]"
        yaw = [abs(r["final_yaw_deg"]) for r in stands if r["stays_up"]]
        column["largest yaw at 10 min (deg)"] = f"{max(yaw):.1f}" if yaw else "-"
        column["wall-clock (s)"] = f"{rates_s:.0f} + {long_s:.0f}"
        table[engine] = column
        print(f"{engine}: rates {rates_s:.0f} s, long stand {long_s:.0f} s", flush=True)

    rows = list(next(iter(table.values())))
    lines = [
        "| condition | " + " | ".join(table) + " |",
        "|---|" + "---|" * len(table),
        *(f"| {r} | " + " | ".join(table[e][r] for e in table) + " |" for r in rows),
    ]
    text = "\n".join(lines)
    print(text)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "claims.md").write_text(text + "\n")
    (Path(args.out) / "claims.json").write_text(json.dumps({"seed": args.seed, **table}, indent=1) + "\n")


if __name__ == "__main__":
    main()
