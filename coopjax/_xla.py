"""Process-level settings that must be in place before JAX initialises its backends (and
before MuJoCo picks its OpenGL backend).

XLA's CPU fusion emitters make the compile of MJX kinematics exponential in the depth of
the kinematic tree (docs/speed.md); turning them off removes the blow-up, and the GPU
backend is not affected.  Importing :mod:`coopjax` appends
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


def add_xla_flags(*flags: str) -> bool:
    """Append each ``--name=value`` of `flags` to ``XLA_FLAGS`` unless ``XLA_FLAGS`` already
    names it (a user's own choice is kept); returns whether any was added.  XLA reads the
    variable once, when JAX starts its backends."""
    current = os.environ.get("XLA_FLAGS", "")
    extra = [f for f in flags if f.split("=")[0].lstrip("-") not in current]
    if extra:
        os.environ["XLA_FLAGS"] = " ".join([current, *extra]).strip()
    return bool(extra)


def set_xla_cpu_flags() -> None:
    """Append ``--xla_cpu_use_fusion_emitters=false`` to ``XLA_FLAGS`` (idempotent).

    Only for jaxlib < 0.11: jaxlib 0.11.2 (seen on the GPU machine) no longer knows the
    flag and aborts on it."""
    if _jaxlib_version() < (0, 11):
        add_xla_flags(CPU_FUSION_FLAG)


#: LLVM's expensive passes off: a program that runs once compiles sooner than it would run
#: faster (docs/speed.md).
CPU_FAST_COMPILE_FLAG = "--xla_llvm_disable_expensive_passes=true"


def set_cpu_flags_for_short_jobs(n_scenarios: int) -> bool:
    """For a job whose CPU time goes mostly on compiling (``coopjax experiments``: six
    scenarios of 20 s): one XLA host device per core, at most `n_scenarios` (the batch is
    split over them, `coopjax.devices`), and `CPU_FAST_COMPILE_FLAG`.  Only before JAX has
    started its backends (else XLA would not read them) and never over a choice already in
    ``XLA_FLAGS``; returns whether it set them."""
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        return False
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    devices = min(cores, n_scenarios)
    split = (f"--xla_force_host_platform_device_count={devices}",) if devices > 1 else ()
    return add_xla_flags(*split, CPU_FAST_COMPILE_FLAG)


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
_compile_s = 0.0
_compiles = 0
_listening = False


def _on_duration(event: str, duration: float, **_kwargs) -> None:
    global _compile_s, _compiles
    if event in _COMPILE_EVENTS:
        _compile_s += duration
    if event == "/jax/core/compile/backend_compile_duration":
        _compiles += 1


def compile_count() -> int:
    """XLA compilations (a persistent-cache read included) this process has made since the
    first call of `compile_seconds` or this (which starts the count and returns 0)."""
    compile_seconds()
    return _compiles


def compile_seconds() -> float:
    """Seconds this process has spent lowering and compiling XLA programs since the first
    call (the first call starts the clock and returns 0)."""
    global _listening
    if not _listening:
        import jax.monitoring

        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        _listening = True
    return _compile_s
