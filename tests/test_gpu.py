"""On a GPU: float32 at full matrix precision gives float64's Monte Carlo statistics.

JAX's default float32 product on an NVIDIA GPU is TF32; the package traces every program at
full float32 precision (`coopjax.precision`), so a float32 Monte Carlo must agree with the
float64 one.  Marked `gpu` (the CPU computes full float32 anyway): run on the device machine
with ``python -m pytest -m gpu tests/test_gpu.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.gpu

#: People of the comparison and the largest relative difference of a median the issue allows.
N_PEOPLE = 256
MEDIAN_RTOL = 0.02


def _gpu_present() -> bool:
    import jax

    return any(d.platform == "gpu" for d in jax.devices())


def _montecarlo(tmp_path, name: str, *flags: str) -> dict:
    out = tmp_path / name
    cmd = [sys.executable, "-m", "coopjax.cli", "montecarlo", "--n", str(N_PEOPLE), "--seed", "31", "--gains", "robust",
           "--backend", "jax", "--quiet", "--out", str(out), *flags]
    subprocess.run(cmd, check=True, env=os.environ.copy())
    return json.loads((out / "montecarlo.json").read_text())


def test_float32_medians_are_float64s_within_two_percent(tmp_path):
    if not _gpu_present():
        pytest.skip("no GPU: the CPU computes float32 products at full precision anyway")
    f32, f64 = _montecarlo(tmp_path, "f32", "--f32"), _montecarlo(tmp_path, "f64")
    assert f32["matmul_precision"] == "highest" and f32["dtype"] == "float32" and f64["dtype"] == "float64"
    for case in ("without", "with"):
        for stat in ("steady_attitude_rad", "steady_position_m"):
            a, b = f32["cases"][case][stat]["p50"], f64["cases"][case][stat]["p50"]
            assert abs(a - b) <= MEDIAN_RTOL * abs(b), f"{case} {stat}: float32 {a:.6g} against float64 {b:.6g}"
