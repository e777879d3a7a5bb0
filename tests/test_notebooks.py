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
(COOPJAX_JAX_CACHE, conftest).

The notebooks are committed with their outputs (`python notebooks/execute.py` makes them and
stamps each with the hash of its code cells); the runs here start from a copy with the
outputs cleared.  Two fast tests read the committed files: a notebook whose code changed after
its outputs were made fails, naming the command that regenerates them, and so does one whose
outputs were stripped."""

from __future__ import annotations

import importlib.util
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
    """The committed notebook, with its outputs."""
    return nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)


def _cleared(name: str):
    """The committed notebook with its outputs and execution counts cleared, to run."""
    book = _read(name)
    for cell in book.cells:
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    return book


def _execute_script():
    """notebooks/execute.py as a module: the one `code_sha256` that stamps and checks."""
    spec = importlib.util.spec_from_file_location("notebooks_execute", NOTEBOOKS / "execute.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
    book = _cleared(name)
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


def test_the_script_names_the_notebooks_here():
    assert _execute_script().NAMES == NAMES
    assert sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb")) == sorted(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_committed_outputs_come_from_the_committed_code(name):
    """The code cells hash to the stamp written when the outputs were made: a code change
    without regenerated outputs fails (markdown edits do not count)."""
    book = _read(name)
    stamp = book.metadata.get("coopjax", {}).get("code_sha256")
    fix = f"regenerate its outputs: python notebooks/execute.py {name}"
    assert stamp, f"{name}.ipynb carries no stamp of the code its outputs came from; {fix}"
    assert stamp == _execute_script().code_sha256(book), \
        f"{name}.ipynb: its code cells changed after its outputs were made; {fix}"


@pytest.mark.parametrize("name", NAMES)
def test_committed_outputs_are_there(name):
    """Every code cell that printed or drew something when the outputs were made (the stamp
    lists them) has its outputs committed, with no error among them, and the notebook
    carries a figure: a stripped notebook fails."""
    book = _read(name)
    fix = f"regenerate its outputs: python notebooks/execute.py {name}"
    code = {c.id: c for c in book.cells if c.cell_type == "code"}
    listed = book.metadata.get("coopjax", {}).get("cells_with_outputs")
    assert listed, f"{name}.ipynb lists no cell with outputs; {fix}"
    missing = [i for i in listed if i not in code or not code[i].outputs]
    assert not missing, f"{name}.ipynb: code cells {missing} have no outputs committed; {fix}"
    outputs = [o for c in code.values() for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"], f"{name}.ipynb has an error output; {fix}"
    assert [o for o in outputs if "image/png" in o.get("data", {})], f"{name}.ipynb holds no figure; {fix}"
