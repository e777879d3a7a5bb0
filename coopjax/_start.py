"""What the ``coopjax`` command does before anything heavy is imported.

Importing the package (JAX, MuJoCo, MJX) takes seconds, 11-14 s on a loaded machine; a
Ctrl-C then would print the traceback of whatever import it landed in.  When the process is
the command line, the package's first statement installs a SIGINT handler that ends it at
once with exit status 130 and one line; `coopjax.cli.main` replaces it with its own once the
command starts.  Importing coopjax from Python (a notebook, a script) changes nothing.
"""

from __future__ import annotations

import os
import signal
import sys

#: Exit status of a run stopped by Ctrl-C (128 + SIGINT, as a shell reports it).
INTERRUPTED = 128 + signal.SIGINT


def _is_command_line() -> bool:
    """Whether this process is the ``coopjax`` console script or ``python -m coopjax.cli``."""
    name = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    return name == "coopjax" or (name in ("-m", "cli.py") and "coopjax" in " ".join(sys.orig_argv[1:3])
                                 if hasattr(sys, "orig_argv") else False)


def _interrupted_while_starting(signum, frame):
    os.write(2, b"coopjax: interrupted while starting; nothing was done\n")
    os._exit(INTERRUPTED)


def quiet_interrupt_while_starting() -> bool:
    """Install the starting-up SIGINT handler (module docstring) where the process is the
    command line and SIGINT still has Python's default handler; returns whether it did."""
    if not _is_command_line() or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        return False
    try:
        signal.signal(signal.SIGINT, _interrupted_while_starting)
    except ValueError:  # not the main thread
        return False
    return True
