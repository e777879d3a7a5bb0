"""Worker processes that end with the process that started them.

A worker started by ``subprocess`` outlives a parent killed with SIGKILL (no Python runs in
the parent then, so nothing stops its children); it is re-parented and goes on computing.
`watch_parent` in the worker ends it within half a second of its parent's death, on every
platform: the kernel's parent-death signal (Linux ``PR_SET_PDEATHSIG``) fires when the
parent *thread* that forked the child ends, and the bench starts its workers from a pool's
threads, so the worker polls ``os.getppid()`` instead.
"""

from __future__ import annotations

import os
import threading
import time

#: How often a worker looks for its parent (s).
POLL_S = 0.5


def watch_parent(parent_pid: int, poll_s: float = POLL_S) -> threading.Thread:
    """End this process (exit code 1, no cleanup: the parent that wanted the result is gone)
    as soon as its parent is no longer `parent_pid`; returns the watching daemon thread."""
    if os.getppid() != parent_pid:  # the parent died before the worker got here
        os._exit(1)

    def watch():
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent_pid:
                os._exit(1)

    thread = threading.Thread(target=watch, name="watch-parent", daemon=True)
    thread.start()
    return thread
