"""Execute the notebooks top to bottom from the current code and write them back with their
outputs, so that a reader sees the figures before running anything.

    python notebooks/execute.py                  # all three
    python notebooks/execute.py 02_population    # some (the name, with or without .ipynb)
    python notebooks/execute.py --check          # only check the stamps (exit 1 if one is stale)

Each notebook runs in a fresh python3 kernel (nbclient) in this folder, as Jupyter runs it:
before its cells the kernel imports ``coopjax`` (first, as every notebook's first cell does)
and draws figures as PNG at `DPI` dots per inch (the committed file stays small); nothing of
that setup is stored in the notebook.  A cell error leaves that notebook's file as it was and
makes the command exit 1.  The outputs are cleaned of what changes from run to run or machine
to machine (timings, progress bars, widget state, this machine's paths, the kernel's version
stamp), and the notebook is written atomically (a temporary file in this folder, then
`os.replace`).  Its metadata ``coopjax`` records `code_sha256` of its code cells and which
cells printed or drew something: tests/test_notebooks.py fails when a notebook's code changed
after its outputs were made, or when its outputs were stripped.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
NAMES = ("01_closed_loop", "02_population", "03_tuning")
#: dots per inch of the committed figures
DPI = 72
#: seconds a cell may run
CELL_TIMEOUT = 1500
#: run in the kernel before the notebook's cells, silently (no execution count, no output)
PREAMBLE = f"""\
import coopjax  # first, before JAX or MuJoCo start, as the notebooks' first cell
import matplotlib
matplotlib.rcParams["figure.dpi"] = {DPI}
get_ipython().run_line_magic("config", "InlineBackend.figure_formats = ['png']")
"""
#: output mime types that hold a live widget's state, not a result
WIDGET_MIME = ("application/vnd.jupyter.widget-view+json", "application/vnd.jupyter.widget-state+json")
#: stderr lines that are no result of the notebook's: a progress bar, and tqdm's warning that
#: this environment lacks ipywidgets (with the import line it names)
STDERR_NOISE = re.compile(r"\d+%\|.*\||TqdmWarning: IProgress not found|^\s*from \.autonotebook import tqdm")


def code_sha256(book) -> str:
    """The SHA-256 of a notebook's code cells' sources, in order (markdown and outputs do not
    count).  `book` is an nbformat notebook or its JSON as a dict (a source as one string or
    as a list of lines)."""
    sources = []
    for cell in book["cells"]:
        if cell["cell_type"] == "code":
            source = cell["source"]
            sources.append(source if isinstance(source, str) else "".join(source))
    return hashlib.sha256(json.dumps(sources, ensure_ascii=False).encode("utf-8")).hexdigest()


def notebook_path(name: str) -> Path:
    stem = Path(name).name.removesuffix(".ipynb")
    if stem not in NAMES:
        raise SystemExit(f"no notebook {name!r}: one of {', '.join(NAMES)}")
    return HERE / f"{stem}.ipynb"


def stale(path: Path) -> str | None:
    """Why `path`'s committed outputs do not belong to its code, or None when they do."""
    book = json.loads(path.read_text(encoding="utf-8"))
    stamp = book.get("metadata", {}).get("coopjax", {}).get("code_sha256")
    if stamp is None:
        return "it carries no stamp of the code its outputs came from"
    if stamp != code_sha256(book):
        return "its code cells changed after its outputs were made"
    return None


# ---------------------------------------------------------------- cleaning the outputs

def _replacements() -> list[tuple[re.Pattern, str]]:
    """This machine's paths, longest first, and what stands for them in a committed output."""
    import site
    import sysconfig

    tmp = tempfile.gettempdir()
    pairs = [(str(ROOT), "<repo>"), (tmp, "<tmp>"), (str(Path.home()), "~"), (sys.prefix, "<python>")]
    pairs += [(folder, "<site-packages>") for folder in
              {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()}]
    pairs = sorted({(a, b) for a, b in pairs if len(a) > 1}, key=lambda p: -len(p[0]))
    # tempfile.mkdtemp's random names first; a path only where it ends (not /tmpfoo for /tmp)
    return [(re.compile(re.escape(tmp) + r"/tmp[\w-]+(?![\w.-])"), "<tmp>/TMP")] + \
        [(re.compile(re.escape(a) + r"(?![\w.-])"), b) for a, b in pairs]


def _scrub(text: str, pairs) -> str:
    for pattern, token in pairs:
        text = pattern.sub(token, text)
    return text


def _last_state(text: str) -> str:
    """A stream as a terminal ends up showing it: what follows a line's last carriage return."""
    return "\n".join(line.rsplit("\r", 1)[-1] for line in text.split("\n"))


def _merge_streams(outputs) -> list:
    """Consecutive outputs to one stream as one (where the kernel splits a cell's prints
    depends on timing)."""
    merged = []
    for out in outputs:
        if out.output_type == "stream" and merged and merged[-1].output_type == "stream" \
                and merged[-1].name == out.name:
            merged[-1].text += out.text
        else:
            merged.append(out)
    return merged


def clean_outputs(book) -> None:
    """Drop what changes from run to run or machine to machine, in place."""
    pairs = _replacements()
    for cell in book.cells:
        cell.metadata.pop("execution", None)
        cell.metadata.pop("scrolled", None)
        if cell.cell_type != "code":
            continue
        kept = []
        for out in _merge_streams(cell.outputs):
            if out.output_type == "stream":
                text = _last_state(out.text)
                if out.name == "stderr":
                    text = "\n".join(line for line in text.split("\n") if not STDERR_NOISE.search(line))
                if not text.strip():
                    continue
                out.text = _scrub(text, pairs)
            elif out.output_type in ("display_data", "execute_result"):
                for mime in WIDGET_MIME:
                    out.data.pop(mime, None)
                if not out.data:
                    continue
                for mime, value in out.data.items():
                    if mime.startswith("text/"):
                        out.data[mime] = _scrub(value if isinstance(value, str) else "".join(value), pairs)
                out.metadata = {}
            elif out.output_type == "error":
                out.traceback = [_scrub(line, pairs) for line in out.traceback]
            kept.append(out)
        cell.outputs = _merge_streams(kept)
    book.metadata.pop("widgets", None)


# ---------------------------------------------------------------- running

def execute(path: Path, timeout: int = CELL_TIMEOUT):
    """`path`'s notebook run top to bottom in a fresh kernel in this folder: the notebook, with
    its outputs cleaned and stamped (`clean_outputs`, `code_sha256`).  Raises nbclient's
    CellExecutionError on the first cell that fails."""
    import nbformat
    from nbclient import NotebookClient

    book = nbformat.read(path, as_version=4)
    metadata = {k: v for k, v in book.metadata.items() if k != "coopjax"}
    for cell in book.cells:
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    client = NotebookClient(book, timeout=timeout, kernel_name="python3", record_timing=False,
                            resources={"metadata": {"path": str(path.parent)}})
    with client.setup_kernel():
        msg_id = client.kc.execute(PREAMBLE, silent=True, store_history=False)
        reply = client.wait_for_reply(msg_id)
        if reply is None or reply["content"]["status"] != "ok":
            raise RuntimeError(f"the kernel's setup failed: {reply and reply['content']}")
        for index, cell in enumerate(book.cells):
            client.execute_cell(cell, index)
    clean_outputs(book)
    book.metadata = nbformat.from_dict(metadata)  # the kernel's language_info (with its version) left out
    book.metadata["coopjax"] = {
        "code_sha256": code_sha256(book),
        # the code cells (by id) that printed or drew something: their outputs must be committed
        "cells_with_outputs": [c.id for c in book.cells if c.cell_type == "code" and c.outputs],
    }
    return book


def write_atomically(book, path: Path) -> None:
    import nbformat

    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".ipynb.tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            nbformat.write(book, f)
        os.chmod(tmp, path.stat().st_mode & 0o777 if path.exists() else 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python notebooks/execute.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", metavar="NAME", help=f"notebooks to run (default: all of {', '.join(NAMES)})")
    parser.add_argument("--check", action="store_true",
                        help="run nothing: exit 1 if a notebook's code changed after its outputs were made")
    parser.add_argument("--timeout", type=int, default=CELL_TIMEOUT, help="seconds a cell may run (%(default)s)")
    args = parser.parse_args(argv)
    paths = [notebook_path(n) for n in args.names] or [HERE / f"{n}.ipynb" for n in NAMES]

    if args.check:
        bad = [(p, why) for p in paths if (why := stale(p))]
        for p, why in bad:
            print(f"{p.name}: {why}; regenerate its outputs: python notebooks/execute.py {p.stem}", file=sys.stderr)
        return 1 if bad else 0

    from nbclient.exceptions import CellExecutionError

    failed = []
    for path in paths:
        start = time.perf_counter()
        print(f"{path.name}: running ...", flush=True)
        try:
            book = execute(path, args.timeout)
        except CellExecutionError as err:
            print(f"{path.name}: a cell failed, the file is left as it was:\n{err}", file=sys.stderr, flush=True)
            failed.append(path.name)
            continue
        write_atomically(book, path)
        print(f"{path.name}: written in {time.perf_counter() - start:.0f} s, {path.stat().st_size / 1024:.0f} KiB",
              flush=True)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
