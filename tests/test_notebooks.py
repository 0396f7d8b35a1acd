"""The notebooks run top to bottom with small settings, so they never rot (the two that train and
evaluate are slow checks)."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
SMALL = {
    "01_model.ipynb": "DROP_STEPS = 300",
    "02_train_and_evaluate.ipynb": "ITERATIONS = 2\nEVAL_EPISODES = 2",
    "03_robustness.ipynb": "SECONDS = 1.0\nEPISODES = 2\nHORIZON_STEPS = 300",
    "04_hopping.ipynb": "SECONDS = 3.0\nEPISODES = 1",
}


LONG = {"02_train_and_evaluate.ipynb", "03_robustness.ipynb"}
"""Notebooks that train or evaluate even at their small settings (1.5-3 minutes each on 2 cores):
slow checks (`pytest -m slow`)."""


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in LONG else n for n in sorted(SMALL)]
)
def test_notebook_executes(name):
    """Every cell runs without error; the SMALL cell is swapped for test-sized settings."""
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    small = [c for c in nb.cells if c.cell_type == "code" and c.source.startswith("# SMALL")]
    assert len(small) == 1
    small[0].source = "# SMALL\n" + SMALL[name]
    NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    ).execute()
    errors = [
        o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"
    ]
    assert not errors
