"""Success rates with their 95% Wilson interval, in plain Python: the evaluations print them and the
docs' report renders them (`hopper_mjx.report`, which imports no numpy), from this one formula."""

from __future__ import annotations

import math

Z_95 = 1.959964
"""The normal quantile of a two-sided 95% interval."""


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """95% Wilson score interval of a success rate: still an interval at 0/n and n/n, where the normal
    approximation collapses to a point."""
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def success_cell(successes: int, n: int) -> str:
    """A success count as a table shows it: "k/n = rate [95% interval]"."""
    low, high = wilson_interval(successes, n)
    return f"{successes}/{n} = {successes / n:.0%} [{low:.0%}, {high:.0%}]"
