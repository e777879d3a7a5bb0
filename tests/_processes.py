"""Helpers of the tests that kill processes: poll for a moment, SIGKILL, look at /proc."""

from __future__ import annotations

import signal
import time
from pathlib import Path


def wait_for(probe, timeout_s: float = 30.0, every_s: float = 0.05):
    """The first truthy value of ``probe()``, polled every `every_s` for up to `timeout_s`
    (the last value, falsy, if it never comes)."""
    deadline = time.monotonic() + timeout_s
    while not (value := probe()) and time.monotonic() < deadline:
        time.sleep(every_s)
    return value


def sigkill(child) -> None:
    """SIGKILL a `subprocess.Popen` (no Python of it runs again) and reap it."""
    child.send_signal(signal.SIGKILL)
    child.wait(10)


def children(pid: int) -> list[int]:
    """The processes whose parent is `pid` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def alive(pid: int) -> bool:
    """Whether process `pid` runs (exists and is no zombie)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
