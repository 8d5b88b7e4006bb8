"""The example notebooks run as shipped: every cell executes without an error.

They are stored without outputs (docs/examples/_make_notebooks.py writes them); executing them
here means an example that stops working fails the suite instead of rotting.
"""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

# the notebooks run in `make test` (issue 19: they cannot rot): about 100 s on 2 cores

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"
BOOKS = sorted(EXAMPLES.glob("*.ipynb"))


def test_there_are_examples():
    assert len(BOOKS) >= 4, BOOKS


@pytest.mark.parametrize("path", BOOKS, ids=[p.stem for p in BOOKS])
def test_notebook_runs(path):
    nb = nbformat.read(path, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), \
        "store notebooks without outputs (run docs/examples/_make_notebooks.py)"
    client = NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(EXAMPLES)}})
    client.execute()  # raises CellExecutionError naming the cell on any error
    shown = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert shown, "the notebook showed nothing"
    # every figure a cell returns is displayed (a figure object, not an error)
    assert not any(o.get("output_type") == "error" for o in shown)
