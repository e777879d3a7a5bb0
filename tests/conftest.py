"""Test configuration: float64, the XLA CPU flag, a persistent compile cache, shared plants.

Each distinct MJX program takes 15-40 s to compile on a 2-core CPU, so the expensive
objects (the plant, jitted rollouts) are session-scoped fixtures shared by the tests.
"""

from __future__ import annotations

import os
from pathlib import Path

import coopjax  # noqa: F401  (sets XLA_FLAGS before JAX initialises)
import jax
import pytest

CACHE_DIR = Path(os.environ.get("COOPJAX_JAX_CACHE", Path(__file__).resolve().parent.parent / ".jax_cache"))


def pytest_configure(config):
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_compilation_cache_dir", str(CACHE_DIR))
    os.environ["COOPJAX_JAX_CACHE"] = str(CACHE_DIR)  # subprocesses (notebook kernels, the CLI) share it
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


@pytest.fixture(scope="session")
def plant():
    from coopjax import plant as P

    return P.make_plant()


@pytest.fixture(scope="session")
def mj_scene():
    """The MuJoCo C model and index of the committed two-arm scene."""
    from coopjax import scene

    return scene.load_scene()
