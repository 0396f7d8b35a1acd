"""The headline result, end to end: paper.json from scratch stands the 1 m drop. About 20 minutes here;
run with `pytest -m slow`."""

from pathlib import Path

import pytest

from hopper_mjx.config import load
from hopper_mjx.train import train

PAPER = Path(__file__).resolve().parent.parent / "experiments" / "configs" / "paper.json"


@pytest.mark.slow
def test_paper_config_solves_the_drop_within_10000_episodes(tmp_path):
    """Some evaluation of the noiseless policy (10 fresh seeded 1 m drops) stands the full 20 s in at
    least 9 of 10 episodes before 10,000 training episodes, and the final evaluation does too."""
    rows = train(load(PAPER), tmp_path)
    evals = [r for r in rows if "eval/success" in r]
    solved = [r for r in evals if r["eval/success"] >= 0.9]
    assert solved, [(r["episodes"], r["eval/success"]) for r in evals]
    assert solved[0]["episodes"] < 10_000
    assert evals[-1]["eval/success"] >= 0.9
