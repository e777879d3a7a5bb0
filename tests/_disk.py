"""A full device, simulated: `open` for a module (monkeypatched in as ``module.open``) whose
writes fail with ENOSPC once `room` bytes are spent, for the files whose names contain `only`
(all files where it is None)."""

from __future__ import annotations

import builtins
import errno


class FullDevice:
    def __init__(self, room: int, only: str | None = None):
        self.room, self.only = room, only

    def __call__(self, path, mode="r", *args, **kwargs):
        f = builtins.open(path, mode, *args, **kwargs)
        if "w" not in mode or (self.only is not None and self.only not in str(path)):
            return f
        device = self

        class Full:
            def __enter__(self):
                return self

            def __exit__(self, *exc):
                f.close()

            def write(self, data):
                device.room -= len(data)
                if device.room < 0:
                    raise OSError(errno.ENOSPC, "No space left on device")
                return f.write(data)

            def __getattr__(self, name):
                return getattr(f, name)
        return Full()
