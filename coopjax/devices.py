"""Spreading a batch of scenarios over devices: a one-axis mesh.

Every batched run (`coopjax.batch`: the paper's study, the Monte Carlo, the bench, the tuner)
lays the scenario axis over all visible devices, `jax.devices()`, with the mesh axis
``"batch"``: the scenarios and the loop states are split along their leading axis, the
gains and the reference are replicated, and XLA partitions the vmapped program so that
each device runs its share with no communication.  The same code runs on one CPU, one
GPU, several GPUs, and on several hosts once `jax.distributed.initialize()` has been
called (then `jax.devices()` lists every host's devices; each host builds the same
batch from the same seed and hands in only the rows its devices hold).

A batch whose size is not a multiple of the device count is padded by repeating its
last scenario; `unpad` drops the copies again.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "batch"


def configure(dtype="float64", cache: bool = True, distributed: bool = False, coordinator: str | None = None,
              num_processes: int | None = None, process_id: int | None = None) -> np.dtype:
    """Process settings, before any array exists (the CLI's commands and the notebooks
    start here): jax.distributed (when asked: the cluster's own settings where JAX detects
    them, e.g. under SLURM, or `coordinator` "HOST:PORT", `num_processes` and this process's
    `process_id`; CPU collectives through gloo, so CPU hosts can gather), the precision
    (MJX computes in JAX's default float: float64 turns on jax_enable_x64) and the
    persistent compile cache (`enable_cache`).  Returns the dtype."""
    explicit = (coordinator, num_processes, process_id)
    if any(v is not None for v in explicit):
        if not distributed or any(v is None for v in explicit):
            raise ValueError("--coordinator, --num-processes and --process-id go together, with --distributed")
        if not (isinstance(num_processes, int) and num_processes >= 1 and isinstance(process_id, int)
                and 0 <= process_id < num_processes):
            raise ValueError(f"--process-id must be in [0, --num-processes), got {process_id} of {num_processes}")
    if distributed:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                   process_id=process_id)
    dtype = np.dtype(dtype)
    if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    jax.config.update("jax_enable_x64", dtype == np.float64)
    if cache:
        enable_cache()
    return dtype


def enable_cache() -> str:
    """Turn on JAX's persistent compile cache in COOPJAX_JAX_CACHE (default
    ~/.cache/coopjax/jax; delete the folder to clear it) and return the folder.  Programs
    that took over a second to compile are kept, keyed by their HLO and the JAX and XLA
    versions, so a second run of the same command skips its compiles."""
    cache = os.environ.get("COOPJAX_JAX_CACHE", str(Path.home() / ".cache" / "coopjax" / "jax"))
    os.environ["COOPJAX_JAX_CACHE"] = cache  # bench workers (subprocesses) share it
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return cache


def batch_mesh(devices=None) -> Mesh:
    """A one-axis mesh named ``"batch"`` over `devices` (default: all of `jax.devices()`)."""
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("batch_mesh needs at least one device")
    return Mesh(np.asarray(devices), (BATCH_AXIS,))


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis split over the mesh, the rest whole."""
    return NamedSharding(mesh, PartitionSpec(BATCH_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def padded_size(n: int, mesh: Mesh) -> int:
    """The smallest multiple of the mesh size that holds n scenarios."""
    k = mesh.devices.size
    return -(-n // k) * k


def pad(tree, size: int):
    """Repeat the last row of every leaf (leading axis = batch) up to `size` rows."""
    def one(a):
        a = np.asarray(a)
        if a.shape[0] > size:
            raise ValueError(f"cannot pad a batch of {a.shape[0]} down to {size}")
        return np.concatenate([a, np.repeat(a[-1:], size - a.shape[0], axis=0)]) if a.shape[0] < size else a
    return jax.tree_util.tree_map(one, tree)


def unpad(tree, n: int):
    """The first n rows of every leaf."""
    return jax.tree_util.tree_map(lambda a: a[:n], tree)


def _put(a, sharding: NamedSharding):
    a = np.asarray(a)
    if jax.process_count() == 1:
        return jax.device_put(a, sharding)
    # Several hosts: each one hands in the rows of its own devices.
    return jax.make_array_from_callback(a.shape, sharding, lambda index: a[index])


def shard_batch(tree, mesh: Mesh):
    """Place a batch pytree (every leaf with the same leading axis, a multiple of the mesh
    size) on the mesh, split along the leading axis."""
    k = mesh.devices.size
    sizes = {np.shape(a)[0] for a in jax.tree_util.tree_leaves(tree)}
    if len(sizes) != 1 or next(iter(sizes)) % k:
        raise ValueError(f"every leaf needs one leading batch size divisible by the {k} devices, got {sorted(sizes)}")
    sharding = batch_sharding(mesh)
    return jax.tree_util.tree_map(lambda a: _put(a, sharding), tree)


def replicate(tree, mesh: Mesh):
    """Place a pytree whole on every device of the mesh."""
    sharding = replicated(mesh)
    return jax.tree_util.tree_map(lambda a: _put(a, sharding), tree)


def gather(tree):
    """Every leaf as a NumPy array on this host (all hosts' rows when there are several)."""
    if jax.process_count() == 1:
        return jax.tree_util.tree_map(np.asarray, tree)
    from jax.experimental import multihost_utils

    return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def describe(mesh: Mesh) -> str:
    """e.g. '2 devices (cpu) on 1 host'."""
    devs = mesh.devices.reshape(-1)
    kinds = sorted({f"{d.platform}: {d.device_kind}" for d in devs})
    hosts = len({d.process_index for d in devs})
    return f"{devs.size} device{'s' * (devs.size > 1)} ({', '.join(kinds)}) on {hosts} host{'s' * (hosts > 1)}"


def machine_description() -> str:
    """One line naming the CPU and the JAX device the numbers come from."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    dev = jax.devices()[0]
    return f"{cpu}, {os.cpu_count()} cores; JAX {jax.__version__} on {dev.platform} ({dev.device_kind})"
