"""The notebooks run top to bottom on the CPU in an IPython kernel; any cell error fails the
test, and each must draw its figures.

`01_closed_loop` runs in a kernel of its own process (nbclient), as Jupyter starts it: its
first cell imports coopjax before JAX and MuJoCo start, the path every notebook's first cell
takes (`test_every_notebook_imports_coopjax_first`).  The other two run in an in-process
IPython kernel (ipykernel's `InProcessKernel`: the same kernel, shell, display and inline
figures, without the process), so that they use the programs their group's tests compiled
in this worker from its memory instead of tracing them again and loading them from the
compile cache in a new process: the tuning notebook took 30 s after its group's tests
against 153 s in a kernel process of its own from a warm cache (2-core CPU).  They run last
in their groups (conftest).  Every kernel shares the suite's persistent compile cache
(COOPJAX_JAX_CACHE, conftest)."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
NAMES = ("01_closed_loop", "02_population", "03_tuning")
#: executed in a kernel process of their own; the rest in this process
OWN_PROCESS = ("01_closed_loop",)
#: seconds a cell may run
CELL_TIMEOUT = 1500


def _read(name: str):
    book = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    assert all(not c.get("outputs") for c in book.cells if c.cell_type == "code"), "commit notebooks stripped"
    return book


def _execute_in_own_process(book) -> None:
    from nbclient import NotebookClient

    NotebookClient(book, timeout=CELL_TIMEOUT, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()


def _execute_in_this_process(book, monkeypatch) -> None:
    """Each code cell through an in-process IPython kernel, in the notebooks' folder, its
    outputs (streams, displays, results, errors) stored on the cell as nbclient stores them.
    Figures display inline as a kernel's do (the inline backend and its PNG format are set
    up explicitly: a kernel process does it when it imports the backend, once per process).
    Raises on the first cell that fails."""
    import matplotlib.pyplot as plt
    from ipykernel.inprocess.ipkernel import InProcessInteractiveShell
    from ipykernel.inprocess.manager import InProcessKernelManager

    monkeypatch.chdir(NOTEBOOKS)
    backend = plt.get_backend()
    manager = InProcessKernelManager()
    manager.start_kernel()
    client = manager.client()
    client.start_channels()

    def run(source):
        msg_id = client.execute(source)
        reply = client.get_shell_msg(timeout=CELL_TIMEOUT)
        assert reply["parent_header"]["msg_id"] == msg_id
        outputs = []
        while True:  # the cell's messages, up to the kernel's "idle" after it (its last, as nbclient reads them)
            msg = client.get_iopub_msg(timeout=CELL_TIMEOUT)
            if msg["msg_type"] in ("stream", "display_data", "execute_result", "error"):
                outputs.append(nbformat.v4.output_from_msg(msg))
            elif (msg["msg_type"] == "status" and msg["content"]["execution_state"] == "idle"
                  and msg["parent_header"].get("msg_id") == msg_id):
                break
        if reply["content"]["status"] != "ok":
            trace = "\n".join(reply["content"].get("traceback", []))
            raise AssertionError(f"cell failed:\n{source}\n{trace}")
        return outputs

    try:
        run("%matplotlib inline\nfrom matplotlib_inline.backend_inline import set_matplotlib_formats\n"
            "set_matplotlib_formats('png')")
        for cell in book.cells:
            if cell.cell_type == "code":
                cell.outputs = run(cell.source)
    finally:
        client.stop_channels()
        manager.shutdown_kernel()
        InProcessInteractiveShell.clear_instance()  # the next notebook gets a fresh namespace
        plt.switch_backend(backend)


@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs_top_to_bottom_and_draws(name, monkeypatch):
    assert os.environ.get("COOPJAX_JAX_CACHE")  # the suite's cache, which a kernel inherits (conftest)
    book = _read(name)
    if name in OWN_PROCESS:
        _execute_in_own_process(book)
    else:
        _execute_in_this_process(book, monkeypatch)
    outputs = [o for c in book.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 2, f"{name} drew {len(images)} figures"


def test_every_notebook_imports_coopjax_first():
    """A kernel must import coopjax before JAX or MuJoCo start (it sets the XLA CPU flag and
    the offscreen GL backend), so every notebook's first statement is that import, as in
    the notebook run in its own process above."""
    for name in NAMES:
        first = next(c for c in _read(name).cells if c.cell_type == "code")
        code = [line for line in first.source.splitlines() if line.strip() and not line.lstrip().startswith("#")]
        assert code[0].split("#")[0].strip() == "import coopjax", (name, code[0])
