"""The notebooks run top to bottom on the CPU (nbclient); any cell error fails the test.

They reuse the programs the other tests compile (the paper study's 6-scenario chunk, the
tuner's 2-person 10-tick chunks, the margin program) through the persistent
compile cache, which the kernels inherit (COOPJAX_JAX_CACHE)."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


@pytest.mark.parametrize("name", ["01_closed_loop", "02_population", "03_tuning"])
def test_notebook_runs_top_to_bottom_and_draws(name):
    assert os.environ.get("COOPJAX_JAX_CACHE")  # the suite's cache, which the kernel inherits (conftest)
    book = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    assert all(not c.get("outputs") for c in book.cells if c.cell_type == "code"), "commit notebooks stripped"
    NotebookClient(book, timeout=1500, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    outputs = [o for c in book.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 2, f"{name} drew {len(images)} figures"
