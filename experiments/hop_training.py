"""The hop recipe's stages, from the metrics files shipped beside their policies: one row per stage
(its config, where it starts, its episodes and wall-clock, and its best evaluation), for the docs.

    python experiments/hop_training.py [--results hop_training]

Each stage's evaluation return is that stage's own reward (its apex tolerance and costs differ), so
returns compare within a stage, not across stages.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from hopper_mjx.report import provenance_here

ROOT = Path(__file__).resolve().parent.parent
STAGES = (  # config, the metrics shipped with its run, the policy file shipped from it
    ("hop.json", "hop_stage1.metrics.jsonl", "hop_stage1.npz (its final policy)"),
    ("hop_stage2.json", "hop_stage2.metrics.jsonl", "hop_stage2.npz (its best)"),
    ("hop_stage3.json", "hop.metrics.jsonl", "hop.npz (its best)"),
)
COLUMNS = [
    "stage",
    "config",
    "starts from",
    "apex tolerance",
    "stand share / still cost",
    "episodes",
    "training wall-clock (s)",
    "best evaluation return (iteration)",
    "shipped as",
]


def stage_row(number: int, config_name: str, metrics_name: str, shipped: str) -> list:
    config = json.loads((ROOT / "experiments" / "configs" / config_name).read_text())
    rows = [json.loads(line) for line in (ROOT / "policies" / metrics_name).read_text().splitlines()]
    evaluations = [r for r in rows if "eval/mean_return" in r]
    best = max(evaluations, key=lambda r: r["eval/mean_return"])
    task = config["env"]["task"]
    return [
        f"stage {number}",
        f"`experiments/configs/{config_name}`",
        f"`{config['start_from']}`",
        task["apex_tolerance"],
        f"{task['stand_share']:g} / {task.get('still_cost', 0.0):g}",
        rows[-1]["episodes"],
        round(rows[-1]["machine/wall_s"]),
        f"{best['eval/mean_return']:,.0f} ({best['iteration']})",
        f"`policies/{shipped.split(' ')[0]}` {shipped.split(' ', 1)[1]}",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", default="hop_training", help="write docs/results/NAME.json")
    args = parser.parse_args()
    rows = [stage_row(i + 1, *stage) for i, stage in enumerate(STAGES)]
    for row in rows:
        print(" | ".join(map(str, row)))
    commands = "; ".join(
        f"hopper-mjx train --config experiments/configs/{c} --out runs/{Path(c).stem}" for c, _, _ in STAGES
    )
    doc = {
        "title": "The hop recipe's three stages, each started from the previous stage's shipped policy",
        "provenance": provenance_here(f"{commands} (their metrics.jsonl, shipped in policies/)"),
        "note": "Stages 2 and 3 shared the 2-core machine with other work (tests, evaluations) for "
        "most of their run, so their wall-clock is longer than on an idle machine.",
        "columns": COLUMNS,
        "rows": rows,
    }
    path = ROOT / "docs" / "results" / f"{args.results}.json"
    path.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
