"""Where results go: output paths checked before any work, files written atomically, JSON
kept strict.

Every command that writes checks its ``--out`` first (`output_dir`, `output_file`), so a
folder that cannot be written is refused in a second, not after the run.  Files are written
through a temporary file in the same folder and renamed into place (`atomic_write`), so a
kill leaves the old file or the new one, never half of one.  `strict_json` turns non-finite
floats (a statistic over no bounded scenario) into ``null``: the files stay JSON.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from coopjax.precision import MATMUL_PRECISION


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


#: What marks a temporary file of `atomic_path` (.NAME.tmp-XXXXXXXX.ext).
TEMPORARY = ".tmp-"
#: The temporaries of `atomic_path`, and those of earlier versions (.NAME.XXXXXXXX.ext).
_TEMPORARY_NAME = re.compile(r"^\.[^.].*?(\.tmp-[A-Za-z0-9_]{8}|\.[a-z0-9_]{8})(\.[A-Za-z0-9]+)?$")


def remove_temporaries(folder) -> list[Path]:
    """Remove the temporary files a killed write left in `folder` and below (`atomic_path`'s
    .NAME.tmp-XXXXXXXX.ext); called where a command claims or resumes its folder, before it
    writes, so no write of this run is in flight.  Returns what it removed."""
    folder = Path(folder)
    gone = [p for p in folder.rglob(".*") if p.is_file() and _TEMPORARY_NAME.match(p.name)] if folder.is_dir() else []
    for p in gone:
        p.unlink(missing_ok=True)
    return gone


def usual_mode(mode: int) -> int:
    """`mode` less this process's umask: the permissions open() would give (mkstemp and
    mkdtemp give 0600 and 0700)."""
    umask = os.umask(0)
    os.umask(umask)
    return mode & ~umask


@contextlib.contextmanager
def atomic_path(path) -> Iterator[Path]:
    """A temporary file of `path`'s folder, with its suffix (writers that pick the format by
    the name keep working), for the block to write; renamed onto `path` when the block ends,
    removed if it raises (a kill leaves the old file or the new one, never half of one).
    The file gets the usual permissions (0666 less the umask), not mkstemp's private 0600."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}{TEMPORARY}", suffix=path.suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, usual_mode(0o666))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write(path, write: Callable[[io.IOBase], None], binary: bool = True) -> Path:
    """Write `path` by ``write(f)`` on an open temporary file, renamed into place
    (`atomic_path`)."""
    with atomic_path(path) as tmp, open(tmp, "wb" if binary else "w") as f:
        write(f)
    return Path(path)


def save_figure(fig, path, **kwargs) -> Path:
    """``fig.savefig(path, **kwargs)`` atomically (the format from the suffix)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **kwargs)
    return Path(path)


def write_npz(path, compressed: bool = False, **arrays) -> Path:
    """``np.savez[_compressed](path, **arrays)`` atomically."""
    return atomic_write(path, lambda f: (np.savez_compressed if compressed else np.savez)(f, **arrays))


def write_text(path, text: str) -> Path:
    return atomic_write(path, lambda f: f.write(text), binary=False)


def load_npz(path) -> dict:
    """Every array of an ``.npz`` (a checkpoint) as a dict; a file that cannot be read as
    one is refused as corrupt, naming it (``--resume``)."""
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except Exception as err:  # noqa: BLE001 (a zip or npy error: the file is unusable)
        raise ValueError(f"--resume: {path} is corrupt or incomplete ({type(err).__name__}: {err})") from err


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


#: Integers of more digits than this are read as floats (a huge one becomes inf, which the
#: fields' finiteness checks then name); Python's int parser refuses over 4300 digits anyway.
JSON_INT_DIGITS = 18


def _json_int(text: str):
    return int(text) if len(text.lstrip("-")) <= JSON_INT_DIGITS else float(text)


def parse_json(text: str, name: str):
    """`text` as JSON, or a ValueError naming `name` (a file) and what is wrong: not JSON
    (with the parser's line and column), or nested too deeply to parse (naming the key whose
    value nests, where one does).  Integers too long for a float's precision read as floats
    (`JSON_INT_DIGITS`)."""
    try:
        return json.loads(text, parse_int=_json_int)
    except RecursionError:
        key = re.search(r'"([^"\\]{1,80})"\s*:\s*[\[{](\s*[\[{]){50}', text)
        where = f" (the value of {key.group(1)!r})" if key else ""
        raise ValueError(f"{name} nests arrays or objects too deeply to read{where}") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{name} is not valid JSON: {err}") from None


def read_json(path, what: str = "") -> dict:
    """The JSON object of file `path` (`parse_json`), or a ValueError naming the file: missing,
    unreadable, not JSON, truncated, or not an object.  `what`: what the file is for, added
    to the message."""
    path = Path(path)
    suffix = f" ({what})" if what else ""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ValueError(f"{path} does not exist{suffix}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"{path} cannot be read: {getattr(err, 'strerror', None) or err}{suffix}") from None
    value = parse_json(text, str(path))
    if not isinstance(value, dict):
        raise ValueError(f"{path} must hold a JSON object, got {type(value).__name__}{suffix}")
    return value


def write_json(path, value) -> Path:
    """`value` as strict JSON (`strict_json`), atomically."""
    return write_text(path, json.dumps(strict_json(value), indent=2, allow_nan=False) + "\n")


# ----------------------------------------------------------------------------- run folders

MANIFEST = "manifest.json"


def versions() -> dict:
    """The versions a result depends on."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("coopjax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "optax"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def read_manifest(folder: Path) -> dict | None:
    """The manifest of `folder` (an unreadable one as {}), or None where there is none."""
    manifest = folder / MANIFEST
    if not manifest.exists():
        return None
    try:
        return json.loads(manifest.read_text())
    except (OSError, ValueError):
        return {}


def refuse_foreign(folder: Path, old: dict | None, command: str, flag: str, settings: dict | None = None) -> None:
    """Refuse a folder whose manifest `old` is another command's run (or, given `settings`,
    a run of other settings), or that holds files of no run, naming them."""
    if old is not None:
        if old.get("command") != command or (settings is not None and old.get("settings") != strict_json(settings)):
            raise ValueError(f"{flag} {folder} holds the files of another run ({old.get('command')!r} with "
                             f"{old.get('settings')}): name another folder, or clear it first")
        return
    others = sorted(p.name for p in folder.iterdir() if not p.name.startswith(".")) if folder.is_dir() else []
    if others:
        raise ValueError(f"{flag} {folder} holds files of something else ({', '.join(others[:6])}"
                         f"{', ...' if len(others) > 6 else ''}): name an empty or new folder")


def claim_folder(folder, command: str, flag: str = "--out") -> Path:
    """Make `folder` the output of `command`, a command whose runs are not resumed through
    the manifest (`coopjax compare`; `coopjax tune`, which keeps its own checkpoint): a new or
    empty folder, or one holding this command's earlier output (written over).  Another
    run's folder and files of something else are refused, naming them, and nothing is
    created then.  The caller writes the manifest (`write_manifest`)."""
    path = Path(folder)
    refuse_foreign(path, read_manifest(path), command, flag)
    remove_temporaries(path)
    return output_dir(path, flag)


def claim_run_folder(folder, command: str, settings: dict, resume: bool, flag: str = "--out") -> Path:
    """Make `folder` this run's: refuse a folder that holds another run's files (naming
    them and what to do) and an incomplete run of the same settings unless ``resume``; a
    complete run of the same settings is written over (the same files).  ``resume`` needs
    the run there (nothing is created otherwise) and keeps the manifest's record of the
    parts done, so a kill right after the resume loses none of them.  Writes the manifest
    marked incomplete.  `settings` (JSON-able) identify the run."""
    path = Path(folder)
    old = read_manifest(path)
    if resume and old is None:
        raise ValueError(f"--resume {folder}: no run there ({MANIFEST} is missing)")
    refuse_foreign(path, old, command, flag, settings)
    folder = output_dir(path, "--resume" if resume else flag)
    remove_temporaries(folder)
    if old is not None and not resume and not old.get("complete"):
        raise ValueError(f"{flag} {folder} holds an incomplete run of these settings: pass --resume {folder} "
                         "to continue it, or clear it")
    if resume:  # the record of the parts done, and the files written so far
        kept = {k: v for k, v in old.items() if k not in ("command", "settings", "complete", "files", "versions",
                                                       "matmul_precision")}
        write_manifest(folder, command, settings, complete=False, files=[folder / f for f in old.get("files", [])],
                       extra=kept)
    else:
        write_manifest(folder, command, settings, complete=False)
    return folder


def write_manifest(folder, command: str, settings: dict, complete: bool, files=(), extra: dict | None = None) -> Path:
    """manifest.json: the command, its settings, the versions, and whether the run is
    complete (written last, so a folder whose manifest says complete holds every file);
    `extra`: what the command needs to resume (e.g. the parts done)."""
    folder = Path(folder)
    names = [str(Path(f).resolve().relative_to(folder.resolve())) if Path(f).resolve().is_relative_to(folder.resolve())
             else Path(f).name for f in files]
    return write_json(folder / MANIFEST, {"command": command, "settings": settings, "complete": complete,
                                          "files": names, "versions": versions(),
                                          "matmul_precision": MATMUL_PRECISION, **(extra or {})})
