"""Where results go: output paths checked before any work, files written atomically, JSON
kept strict.

Every command that writes checks its ``--out`` first (`output_dir`, `output_file`), so a
folder that cannot be written is refused in a second, not after the run.  Files are written
through a temporary file in the same folder and renamed into place (`atomic_write`), so a
kill leaves the old file or the new one, never half of one.  `strict_json` turns non-finite
floats (a statistic over no bounded scenario) into ``null``: the files stay JSON.
"""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np


def output_dir(path, flag: str = "--out") -> Path:
    """`path` as a folder this process can write into (created if missing); otherwise a
    ValueError that names `flag` and says why."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {path} is a file, not a folder: name a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as err:
        raise ValueError(f"{flag} {path} cannot be written: {err.strerror or err}") from None
    return path


def output_file(path, flag: str = "--out", suffixes: tuple[str, ...] = ()) -> Path:
    """`path` as a file this process can write (its folder created if missing); refuses a
    folder, a suffix not in `suffixes` (when given) or an unwritable folder, naming `flag`."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path} is a folder: name a file")
    if suffixes and path.suffix.lower() not in suffixes:
        raise ValueError(f"{flag} must end in {' or '.join(suffixes)}, got {path.name!r}")
    output_dir(path.parent if str(path.parent) else Path("."), flag=f"{flag} {path}: its folder")
    return path


def atomic_write(path, write: Callable[[io.IOBase], None], binary: bool = True) -> Path:
    """Write `path` by ``write(f)`` into a temporary file of the same folder, then rename
    it into place (a kill leaves the old file or the new one).  The file gets the usual
    permissions (0666 less the umask), not mkstemp's private 0600."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text(path, text: str) -> Path:
    return atomic_write(path, lambda f: f.write(text), binary=False)


def strict_json(value):
    """`value` with NumPy arrays and scalars as lists and numbers, and every NaN or
    infinity as None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return strict_json(value.tolist())
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path, value) -> Path:
    """`value` as strict JSON (`strict_json`), atomically."""
    return write_text(path, json.dumps(strict_json(value), indent=2, allow_nan=False) + "\n")
