"""Process-level settings that must be in place before JAX initialises its backends (and
before MuJoCo picks its OpenGL backend).

XLA's CPU fusion emitters make MJX kinematics exponentially slow in the depth of the
kinematic tree (measured with jax 0.10: 0.02 s at depth 6, 78 s at depth 9).  Turning them
off removes the blow-up; the GPU backend is not affected.  Importing :mod:`coopjax` appends
the flag to ``XLA_FLAGS`` unless the user already chose a value for it.

MuJoCo picks its offscreen OpenGL backend from ``MUJOCO_GL`` when it is imported.  With no
display and no choice made, `set_gl_backend` picks EGL on a machine with an NVIDIA GPU and
OSMesa where its library is installed (``coopjax render`` and the notebooks' frames).
"""

from __future__ import annotations

import contextlib
import ctypes.util
import io
import os
from pathlib import Path

CPU_FUSION_FLAG = "--xla_cpu_use_fusion_emitters=false"


def _jaxlib_version() -> tuple[int, ...]:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return tuple(int(p) for p in version("jaxlib").split(".")[:2])
    except (PackageNotFoundError, ValueError):
        return (0, 0)


def set_xla_cpu_flags() -> None:
    """Append ``--xla_cpu_use_fusion_emitters=false`` to ``XLA_FLAGS`` (idempotent).

    Only for jaxlib < 0.11: jaxlib 0.11.2 (seen on the GPU machine) no longer knows the
    flag and aborts on it."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _jaxlib_version() < (0, 11) and "xla_cpu_use_fusion_emitters" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {CPU_FUSION_FLAG}".strip()


def import_mjx():
    """Import ``mujoco.mjx`` without the optional-backend chatter it prints to stdout."""
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


def set_gl_backend() -> str | None:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) for offscreen rendering when neither
    a display nor a user's choice is there: ``egl`` with an NVIDIA GPU, else ``osmesa``
    if libOSMesa is installed; returns the backend (None: left to MuJoCo)."""
    backend = os.environ.get("MUJOCO_GL")
    if not backend and not os.environ.get("DISPLAY"):
        if Path("/dev/nvidia0").exists() and ctypes.util.find_library("EGL"):
            backend = "egl"
        elif ctypes.util.find_library("OSMesa"):
            backend = "osmesa"
        if backend:
            os.environ["MUJOCO_GL"] = backend
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


# Seconds of lowering to MLIR and of XLA compilation (a persistent-cache read included),
# summed over the process by a `jax.monitoring` listener.  Tracing is left out: a jit
# traced inside another reports its time inside the outer one's.
_COMPILE_EVENTS = frozenset({"/jax/core/compile/jaxpr_to_mlir_module_duration",
                             "/jax/core/compile/backend_compile_duration"})
_compile_total = [0.0, False]  # seconds, listener registered


def _on_duration(event: str, duration: float, **_kwargs) -> None:
    if event in _COMPILE_EVENTS:
        _compile_total[0] += duration


def compile_seconds() -> float:
    """Seconds this process has spent lowering and compiling XLA programs since the first
    call (the first call starts the clock and returns 0)."""
    if not _compile_total[1]:
        import jax.monitoring

        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        _compile_total[1] = True
    return _compile_total[0]
