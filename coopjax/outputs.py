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
import errno
import io
import json
import math
import os
import re
import shutil
import stat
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


@contextlib.contextmanager
def writer_lock(folder, flag: str = "--out") -> Iterator[None]:
    """Hold the write lock of `folder` (an advisory ``flock`` on ``.NAME.lock`` beside it) for
    the block: a second command writing the same folder at the same time is refused at once,
    naming it, instead of one result silently replacing the other.  The lock goes with the
    process, so a killed writer leaves none held."""
    import fcntl

    folder = Path(folder)
    parent = folder.parent if str(folder.parent) else Path(".")
    lock = parent / f".{folder.name}.lock"
    while True:
        try:
            handle = open(lock, "a")
        except OSError:  # no folder to race in (missing, not writable): the command's claim says why
            yield
            return
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise ValueError(f"{flag} {folder}: another coopjax command is writing this folder now; wait for it "
                             "to finish, or name another folder") from None
        try:  # the file may have been removed by the last holder between our open and our lock
            if os.stat(lock).st_ino == os.fstat(handle.fileno()).st_ino:
                break
        except FileNotFoundError:
            pass
        handle.close()
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)  # removed while held, so no later writer locks a stale file
        handle.close()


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


class NoSpace(ValueError):
    """A write that found its device full (ENOSPC, EDQUOT): nothing of the run was lost."""


def no_space(err: OSError, where, needs: int | None = None) -> NoSpace:
    """The one-line error of a full device at `where`: the folder, the space free there and,
    where known, what the write needed."""
    folder = Path(where)
    folder = folder if folder.is_dir() else folder.parent
    try:
        free = f"{shutil.disk_usage(folder).free:,} bytes free"
    except OSError:
        free = "no space free"
    need = f"; it needs about {needs:,} bytes" if needs else ""
    return NoSpace(f"no space left on the device of {folder} ({free}{need}): nothing earlier was lost and nothing "
                   f"half-written is left; free some space or name a folder elsewhere "
                   f"({errno.errorcode.get(err.errno, err.errno)})")


def is_no_space(err: BaseException) -> bool:
    """Whether `err` is a full device or quota."""
    return isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT)


@contextlib.contextmanager
def atomic_path(path) -> Iterator[Path]:
    """A temporary file of `path`'s folder, with its suffix (writers that pick the format by
    the name keep working), for the block to write; renamed onto `path` when the block ends,
    removed if it raises (a kill leaves the old file or the new one, never half of one).
    The file gets the usual permissions (0666 less the umask), not mkstemp's private 0600."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}{TEMPORARY}", suffix=path.suffix)
    except OSError as err:
        if is_no_space(err):
            raise no_space(err, path) from None
        raise
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, usual_mode(0o666))
        os.replace(tmp, path)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if is_no_space(err):
            raise no_space(err, path) from None
        raise


def atomic_write(path, write: Callable[[io.IOBase], None], binary: bool = True, needs: int | None = None) -> Path:
    """Write `path` by ``write(f)`` on an open temporary file, renamed into place
    (`atomic_path`).  needs: the bytes it writes, where known, for the message of a full
    device (`NoSpace`)."""
    try:
        with atomic_path(path) as tmp, open(tmp, "wb" if binary else "w") as f:
            write(f)
    except NoSpace as err:
        if needs:
            raise no_space(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), path, needs) from None
        raise err from None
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
    return atomic_write(path, lambda f: f.write(text), binary=False, needs=len(text.encode()))


#: The largest checkpoint the package reads back (the largest it writes, a 652-number CMA-ES
#: state, is 7 MB).
MAX_CHECKPOINT_BYTES = 2**30


def load_npz(path) -> dict:
    """Every array of an ``.npz`` (a checkpoint) as a dict; a file that is not a regular file
    under `MAX_CHECKPOINT_BYTES`, or cannot be read as an npz, is refused, naming it
    (``--resume``)."""
    try:
        data = read_input_bytes(path, "a checkpoint", limit=MAX_CHECKPOINT_BYTES)
    except ValueError as err:
        raise ValueError(f"--resume: {path} is not a checkpoint this package wrote: {err}") from None
    try:
        with np.load(io.BytesIO(data)) as z:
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


class DuplicateKey(ValueError):
    """A JSON object that names one key twice."""


def _no_duplicates(pairs):
    out = {}
    for key, value in pairs:
        if key in out:
            raise DuplicateKey(key)
        out[key] = value
    return out


def parse_json(text: str, name: str):
    """`text` as JSON, or a ValueError naming `name` (a file) and what is wrong: not JSON
    (with the parser's line and column), an object naming a key twice (JSON readers differ on
    which one counts), or nested too deeply to parse (naming the key whose value nests, where
    one does).  Integers too long for a float's precision read as floats (`JSON_INT_DIGITS`)."""
    try:
        return json.loads(text, parse_int=_json_int, object_pairs_hook=_no_duplicates)
    except DuplicateKey as err:
        raise ValueError(f"{name} names the key {err.args[0]!r} twice: keep one") from None
    except RecursionError:
        key = re.search(r'"([^"\\]{1,80})"\s*:\s*[\[{](\s*[\[{]){50}', text)
        where = f" (the value of {key.group(1)!r})" if key else ""
        raise ValueError(f"{name} nests arrays or objects too deeply to read{where}") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{name} is not valid JSON: {err}") from None


#: The largest input file the package reads (a gains file, a manifest, a report): far above any
#: it writes (the largest, a tuning config, is a few kB), far below what could fill the memory.
MAX_INPUT_BYTES = 16 * 2**20


def read_input_bytes(path, what: str = "", limit: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of input file `path`, or a ValueError naming it: missing, a folder, not a
    regular file (a device, a pipe, a link to one: /dev/zero would never end), larger than
    `limit` bytes, or unreadable.  `what`: what the file is for, added to the message."""
    path = Path(path)
    suffix = f" ({what})" if what else ""
    try:
        info = path.stat()
    except FileNotFoundError:
        raise ValueError(f"{path} does not exist{suffix}") from None
    except OSError as err:
        raise ValueError(f"{path} cannot be read: {err.strerror or err}{suffix}") from None
    if stat.S_ISDIR(info.st_mode):
        raise ValueError(f"{path} is a folder; a file was expected{suffix}")
    if not stat.S_ISREG(info.st_mode):
        raise ValueError(f"{path} is not a regular file (a device, pipe or socket); a file was expected{suffix}")
    if info.st_size > limit:
        raise ValueError(f"{path} is {info.st_size:,} bytes; an input file may hold at most {limit:,}{suffix}")
    try:
        with open(path, "rb") as f:
            data = f.read(limit + 1)
    except OSError as err:
        raise ValueError(f"{path} cannot be read: {err.strerror or err}{suffix}") from None
    if len(data) > limit:  # it grew after the stat
        raise ValueError(f"{path} is over {limit:,} bytes; an input file may hold at most {limit:,}{suffix}")
    return data


def read_json(path, what: str = "") -> dict:
    """The JSON object of file `path` (`parse_json`), or a ValueError naming the file: missing,
    not a regular file, too large (`read_input_bytes`), not UTF-8, not JSON, truncated, naming
    a key twice, or not an object.  `what`: what the file is for, added to the message."""
    path = Path(path)
    suffix = f" ({what})" if what else ""
    data = read_input_bytes(path, what)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"{path} is not UTF-8 text (byte {err.start}){suffix}") from None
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


def read_manifest(folder: Path, flag: str = "--out") -> dict | None:
    """The manifest of `folder`, or None where there is none; one that cannot be read (not
    JSON, not an object, not a regular file) is a ValueError naming the flag that named the
    folder and what to do."""
    manifest = Path(folder) / MANIFEST
    if not manifest.exists() and not manifest.is_symlink():
        return None
    try:
        return read_json(manifest, "the record of the run in this folder")
    except ValueError as err:
        raise ValueError(f"{flag} {folder}: {err}; clear the folder or name another") from None


def refuse_other_version(folder: Path, old: dict, flag: str) -> None:
    """Refuse a run folder written by another version of coopjax, naming both: its results
    stand as that version computed them, and a resume would mix two versions' numbers."""
    theirs = (old.get("versions") or {}).get("coopjax") if isinstance(old.get("versions"), dict) else None
    ours = versions()["coopjax"]
    if theirs is not None and ours is not None and theirs != ours:
        state = "a complete" if old.get("complete") else "an incomplete"
        raise ValueError(f"{flag} {folder} holds {state} run of coopjax {theirs}; this is coopjax {ours}: its files "
                         "stay as they are; to run it with this version, name another folder (or clear this one)")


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
    refuse_foreign(path, read_manifest(path, flag), command, flag)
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
    flag = "--resume" if resume else flag
    old = read_manifest(path, flag)
    if resume and old is None:
        raise ValueError(f"--resume {folder}: no run there ({MANIFEST} is missing)")
    refuse_foreign(path, old, command, flag, settings)
    if old is not None:
        refuse_other_version(path, old, flag)
    folder = output_dir(path, flag)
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
