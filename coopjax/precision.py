"""The arithmetic of every program coopjax compiles: float32 matrix products at full float32
precision, whatever JAX's own configuration says.

On NVIDIA GPUs JAX computes a float32 matrix product in TF32 (a 10-bit mantissa) unless told
otherwise; in the closed loop that error is not small (docs/speed.md: the median attitude
error of a float32 Monte Carlo 30% high, the welds 23 times looser) and full precision costs
no measurable speed.  So every program of the package is traced under
``jax.default_matmul_precision(MATMUL_PRECISION)``: each ``dot_general`` of the lowered
program then carries ``precision = [HIGHEST, HIGHEST]``, which every backend honours, and a
program exported with `jax.export` carries it in its serialised StableHLO.  On a CPU, and in
float64, full precision is what JAX computes anyway, so the results there do not change.

`jit` is `jax.jit` of a function traced at that precision; `full_precision` wraps a function
for a transform the caller applies itself (`jax.export`, a user's own `jax.jit`);
`dot_precisions` reads the setting back from a lowered program (the tests, `coopjax bench`).
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable

import jax

#: What every program of the package computes float32 matrix products at (JAX's name).
MATMUL_PRECISION = "highest"


def full_precision(fn: Callable) -> Callable:
    """`fn`, traced with float32 matrix products at `MATMUL_PRECISION` (a jit, vmap, grad or
    export of the result keeps the setting; the caller's configuration is restored after)."""
    @functools.wraps(fn)
    def traced(*args, **kwargs):
        with jax.default_matmul_precision(MATMUL_PRECISION):
            return fn(*args, **kwargs)
    return traced


def jit(fn: Callable | None = None, **jit_kwargs) -> Callable:
    """``jax.jit(full_precision(fn), **jit_kwargs)``; as a decorator with or without
    arguments (``@precision.jit`` or ``@precision.jit(static_argnames=...)``)."""
    if fn is None:
        return functools.partial(jit, **jit_kwargs)
    return jax.jit(full_precision(fn), **jit_kwargs)


_DOT = re.compile(r"stablehlo\.dot_general\b[^\n]*")
_PRECISION = re.compile(r"precision\s*=\s*\[([A-Z]+)\s*,\s*([A-Z]+)\]")
_ALGORITHM = re.compile(r"algorithm\s*=\s*<([^>]*)>")


def dot_precisions(stablehlo: str) -> list[str]:
    """The precision of each ``dot_general`` of a lowered program's StableHLO text (from
    ``jax.jit(f).lower(...).as_text()`` or an `jax.export.Exported`'s ``mlir_module()``), one
    entry per product: "HIGHEST", "DEFAULT", "HIGH", "A,B" where the operands differ, or
    "algorithm <...>" where a dot algorithm is named instead."""
    out = []
    for line in _DOT.findall(stablehlo):
        algorithm = _ALGORITHM.search(line)
        if algorithm:
            out.append(f"algorithm <{algorithm.group(1)}>")
            continue
        found = _PRECISION.search(line)
        if not found:
            out.append("DEFAULT")  # no attribute: the backend's default
            continue
        a, b = found.groups()
        out.append(a if a == b else f"{a},{b}")
    return out


def module_precision(stablehlo: str) -> str:
    """The one precision of every matrix product of a program's StableHLO text: "HIGHEST" when
    they all carry it, else the distinct ones found, comma-separated ("none" for a program
    without products)."""
    return ",".join(sorted(set(dot_precisions(stablehlo)))) or "none"


def lowered_precision(lowered) -> str:
    """`module_precision` of a lowered program (``jax.jit(f).lower(...)``)."""
    return module_precision(lowered.as_text())


def record(dtype) -> dict:
    """What a report records of the arithmetic it ran at: the float dtype and the matrix
    product precision of its programs."""
    import numpy as np

    return {"dtype": np.dtype(dtype).name, "matmul_precision": MATMUL_PRECISION}
