"""The hop policy's evaluation on both engines, for the docs: `hopper-mjx evaluate --experiment hop`
on MJX (float32, batched) and on native MuJoCo (float64), the same cells and seeds, then one table of
the two side by side and the goals' verdicts.

    python experiments/hop_evaluation.py --policy policies/hop.npz --episodes 100 --out runs/hop_eval \
        [--results hop_evaluation]

With `--results NAME` it writes docs/results/NAME.json (the table), NAME_goals.json (the goals'
verdicts) and copies MJX's figure and one hop's strip beside them (NAME.png, NAME_strip.png).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

from hopper_mjx import cli
from hopper_mjx.intervals import wilson_interval
from hopper_mjx.report import provenance_here

ROOT = Path(__file__).resolve().parent.parent
ENGINES = ("mjx", "native")


def both(
    cells: dict[str, list[dict[str, Any]]], i: int, key: str, scale: float = 1.0, digits: int = 2
) -> str:
    """A field of cell i on both engines, "MJX / native"."""
    values = [cells[e][i][key] for e in ENGINES]
    return " / ".join("-" if v is None else f"{v * scale:.{digits}f}" for v in values)


def count(cell: dict[str, Any]) -> list[int]:
    return [round(cell["standing_fraction"] * cell["sequences"]), cell["sequences"]]


def inside(mjx: dict[str, Any], native: dict[str, Any]) -> bool:
    """Whether the native share of sequences ending standing lies in MJX's 95% interval."""
    low, high = wilson_interval(*count(mjx))
    return low - 1e-9 <= native["standing_fraction"] <= high + 1e-9


def table(cells: dict[str, list[dict[str, Any]]]) -> tuple[list[str], list[list[Any]]]:
    columns = [
        "cell",
        "ends standing: MJX",
        "ends standing: native",
        "native inside MJX's 95% interval",
        "hops landed, median (MJX / native)",
        "apex median, mm (MJX / native)",
        "apex error / command, median (MJX / native)",
        "apex error / command, p90 (MJX / native)",
        "landing error / distance, median (MJX / native)",
    ]
    rows = []
    for i, cell in enumerate(cells["mjx"]):
        native = cells["native"][i]
        rows.append(
            [
                cell["cell"],
                count(cell),
                count(native),
                "yes" if inside(cell, native) else "no",
                both(cells, i, "hops_median", digits=0),
                both(cells, i, "apex_median_m", 1e3, 1),
                both(cells, i, "apex_error_median_rel"),
                both(cells, i, "apex_error_p90_rel"),
                both(cells, i, "landing_error_median_rel"),
            ]
        )
    return columns, rows


def goals(cells: dict[str, list[dict[str, Any]]], limit_m: float) -> tuple[list[str], list[list[Any]]]:
    """Each goal of a hopping policy against what both engines measured: met only if met on both."""

    def every(test: Any, pick: Any) -> list[bool]:
        return [all(test(c) for c in cells[e] if pick(c)) for e in ENGINES]

    def in_place(c: dict[str, Any]) -> bool:
        return c["cell"].startswith("in place") and c["hold"] == 1

    def held(c: dict[str, Any]) -> bool:
        return c["hold"] > 1

    def directional(c: dict[str, Any]) -> bool:
        return c["landing_error_median_rel"] is not None

    def commanded(c: dict[str, Any]) -> bool:
        return c["command"][0] > 0.0 and not held(c)

    def highest(engine: str) -> float:
        reliable = [
            c["apex_median_m"] for c in cells[engine] if in_place(c) and c["standing_fraction"] >= 0.95
        ]
        return max(reliable, default=0.0)

    rows = []

    def add(goal: str, results: list[bool], measured: str) -> None:
        rows.append([goal, measured, "met" if all(results) else "not met"])

    add(
        "highest reliable hop (in place, >= 95% end standing) >= 80% of the limit",
        [highest(e) >= 0.8 * limit_m for e in ENGINES],
        " / ".join(f"{highest(e) * 1e3:.1f} mm = {highest(e) / limit_m:.0%}" for e in ENGINES)
        + f" of {limit_m * 1e3:.1f} mm",
    )

    def bound(goal: str, key: str, pick: Any, limit: float, at_most: bool) -> None:
        """A goal on the worst cell `pick` selects: `key` at most (or at least) `limit` everywhere."""
        extreme = {e: (max if at_most else min)(c[key] for c in cells[e] if pick(c)) for e in ENGINES}
        met = [extreme[e] <= limit if at_most else extreme[e] >= limit for e in ENGINES]
        word = "worst " if at_most else "least "
        add(goal, met, word + " / ".join(f"{extreme[e]:.0%}" for e in ENGINES))

    bound(
        "apex error median <= 10% of the command at every commanded height",
        "apex_error_median_rel",
        in_place,
        0.10,
        True,
    )
    bound("apex error p90 <= 20% at every commanded height", "apex_error_p90_rel", in_place, 0.20, True)
    bound(
        ">= 95% of 10-hop sequences end standing at every commanded cell",
        "standing_fraction",
        commanded,
        0.95,
        False,
    )
    still = {e: next(c for c in cells[e] if c["command"][0] == 0.0) for e in ENGINES}
    add(
        "a zero command stands 20 s in >= 95% of drops",
        [still[e]["standing_fraction"] >= 0.95 for e in ENGINES],
        " / ".join(
            f"{still[e]['standing_fraction']:.0%}, {still[e]['hops_median']:g} flights (median)"
            for e in ENGINES
        ),
    )
    bound(
        "directional hops: landing error median <= 25% of the distance in every direction",
        "landing_error_median_rel",
        directional,
        0.25,
        True,
    )
    bound("held at 500 Hz: >= 90% of sequences end standing", "standing_fraction", held, 0.90, False)
    outside = [c["cell"] for c, n in zip(cells["mjx"], cells["native"], strict=True) if not inside(c, n)]
    add(
        "native success inside MJX's 95% interval at every cell",
        [not outside],
        f"{len(cells['mjx']) - len(outside)}/{len(cells['mjx'])} cells"
        + (f" (not: {', '.join(outside)})" if outside else ""),
    )
    return ["goal", "measured (MJX / native)", "verdict"], rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", type=Path, required=True)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=500_000)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--results", help="write docs/results/NAME.json and NAME_goals.json")
    args = parser.parse_args()
    for engine in ENGINES:
        command = ["evaluate", "--policy", str(args.policy), "--experiment", "hop", "--engine", engine]
        command += [
            "--episodes",
            str(args.episodes),
            "--seed",
            str(args.seed),
            "--out",
            str(args.out / engine),
        ]
        if cli.main(command) != 0:
            raise SystemExit(f"hopper-mjx {' '.join(command)} failed")
    summaries = {e: json.loads((args.out / e / "summary.json").read_text()) for e in ENGINES}
    cells = {e: summaries[e]["cells"] for e in ENGINES}
    limit = summaries["mjx"]["meta"]["limit_m"]
    columns, rows = table(cells)
    goal_columns, goal_rows = goals(cells, limit)
    for row in goal_rows:
        print(" | ".join(map(str, row)))
    if not args.results:
        return
    run = (
        f"python experiments/hop_evaluation.py --policy {args.policy} --episodes {args.episodes} "
        f"--seed {args.seed} --out {args.out}"
    )
    provenance = provenance_here(run)
    results = ROOT / "docs" / "results"
    title = (
        f"The hop policy {args.policy.name}: {args.episodes} seeded 10-hop sequences per cell from the "
        f"standing start, MJX float32 and native MuJoCo float64"
    )
    for name, cols, body in (
        (args.results, columns, rows),
        (f"{args.results}_goals", goal_columns, goal_rows),
    ):
        doc = {"title": title, "provenance": provenance, "columns": cols, "rows": body}
        (results / f"{name}.json").write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {results / name}.json")
    shutil.copyfile(args.out / "mjx" / "hop.png", results / f"{args.results}.png")
    shutil.copyfile(args.out / "mjx" / "sequence_strip.png", results / f"{args.results}_strip.png")


if __name__ == "__main__":
    main()
