"""Test configuration: float64, the XLA CPU flags, a persistent compile cache, shared plants,
and the xdist groups of tests that share compiled programs.

A closed-loop MJX program takes about a minute to compile on a 2-core CPU and a gradient
program several minutes, so the expensive objects (the plant, jitted rollouts) are session-
or module-scoped fixtures shared by the tests (docs/testing.md).
"""

from __future__ import annotations

import os
from pathlib import Path

# Compiles dominate the suite's time, so XLA's options trade run speed for compile speed
# where a program runs few times (docs/testing.md has the measurements).  Every test program:
# XLA's backend at level 2, LLVM's expensive passes off, no source locations in the lowered
# programs (a cache load then skips parsing them).  The forward-mode chunk and the margin
# program: backend level 0.  The reverse-mode chunk: three while-loop passes off.  Set before
# JAX starts (CLI subprocesses and notebook kernels inherit them); COOPJAX_TEST_XLA_DEFAULTS=1
# keeps XLA's and JAX's defaults.
VJP_PASSES_OFF = ("simplify-while-loops", "while-loop-constant-sinking", "post_scatter_expansion_simplification")
TEST_JAX_ENV = {"JAX_INCLUDE_FULL_TRACEBACKS_IN_LOCATIONS": "0", "JAX_TRACEBACK_IN_LOCATIONS_LIMIT": "0",
                "COOPJAX_XLA_OPTIONS_CHUNK_JVP": "xla_backend_optimization_level=0",
                "COOPJAX_XLA_OPTIONS_MARGIN_PROGRAM": "xla_backend_optimization_level=0",
                "COOPJAX_XLA_OPTIONS_CHUNK_VJP": "xla_disable_hlo_passes=" + ",".join(VJP_PASSES_OFF)}
TEST_DEFAULTS = os.environ.get("COOPJAX_TEST_XLA_DEFAULTS") == "1"
if not TEST_DEFAULTS:
    for name, value in TEST_JAX_ENV.items():
        os.environ.setdefault(name, value)

import jax  # noqa: E402
import pytest  # noqa: E402

# importing coopjax sets the CPU fusion flag
from coopjax._xla import CPU_FAST_COMPILE_FLAG, add_xla_flags  # noqa: E402

TEST_XLA_FLAGS = ("--xla_backend_optimization_level=2", CPU_FAST_COMPILE_FLAG)
if not TEST_DEFAULTS:
    add_xla_flags(*TEST_XLA_FLAGS)

CACHE_DIR = Path(os.environ.get("COOPJAX_JAX_CACHE", Path(__file__).resolve().parent.parent / ".jax_cache"))


def pytest_configure(config):
    jax.config.update("jax_enable_x64", True)
    if not TEST_DEFAULTS:  # in case JAX was imported before this file
        jax.config.update("jax_include_full_tracebacks_in_locations", False)
        jax.config.update("jax_traceback_in_locations_limit", 0)
    jax.config.update("jax_compilation_cache_dir", str(CACHE_DIR))
    os.environ["COOPJAX_JAX_CACHE"] = str(CACHE_DIR)  # subprocesses (notebook kernels, the CLI) share it
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


#: XLA options for a program a test compiles and runs only a few times: its compile is what counts.
FEW_RUNS_OPTIONS = {"xla_backend_optimization_level": "0"}


@pytest.fixture(scope="session")
def few_runs_options():
    """`FEW_RUNS_OPTIONS` as `jax.jit`'s compiler_options (None with COOPJAX_TEST_XLA_DEFAULTS=1)."""
    return None if TEST_DEFAULTS else dict(FEW_RUNS_OPTIONS)


@pytest.fixture(scope="session")
def plant():
    from coopjax.plant import make_plant

    return make_plant()


@pytest.fixture(scope="session")
def mj_scene():
    """The MuJoCo C model and index of the committed two-arm scene."""
    from coopjax import scene

    return scene.load_scene()


# ---------------------------------------------------------------- parallel workers (xdist)
# `python -m pytest` runs on one xdist worker per core (`-n auto --dist loadgroup`, pyproject).
# Tests that share compiled programs go to one worker as one group, one after the other, so
# each program compiles once and the later tests read it from the in-memory or persistent
# cache; every other test runs with the rest of its module (its module fixtures built once).
# The groups and modules start in the order of `SCHEDULE` (the largest first, so that the
# two largest start at once on two cores), then the rest in file order.
PROGRAM_FAMILIES = {
    # the paper study's 6-scenario chunk programs (the paper's and the torque-weighted
    # allocation; runs up to 20.48 s share one) and what runs them: the main job, the Monte
    # Carlo, the notebooks' studies
    "paper_study": ("test_experiments.py", "test_montecarlo.py",
                    "test_cli.py::test_experiments_", "test_cli.py::test_montecarlo_", "test_cli.py::test_every_",
                    "test_cli.py::test_a_short_experiments_",
                    "test_outputs.py::test_a_killed_main_job_", "test_outputs.py::test_a_killed_monte_carlo_",
                    "test_precision.py::test_montecarlo_", "test_outputs.py::test_a_full_device_at_a_monte_carlo",
                    "test_notebooks.py::test_notebook_runs_top_to_bottom_and_draws[01",
                    "test_notebooks.py::test_notebook_runs_top_to_bottom_and_draws[02"),
    # the tuner's 2-person, 10-tick forward, VJP and JVP chunk programs and the margin program
    "tuner": ("test_tune.py", "test_cli.py::test_tune_", "test_compare.py", "test_precision.py::test_tune_",
              "test_notebooks.py::test_notebook_runs_top_to_bottom_and_draws[03",
              # not a program of the tuner's: the Warp module (one 6 s Warp study) rides with the
              # tuner so that it never lands beside the paper study, the other long group
              "test_warp.py"),
}


#: The largest groups first (their cold-cache times on two cores: docs/testing.md).
SCHEDULE = ("tuner", "paper_study", "test_extending.py", "test_outputs.py", "test_render.py", "test_plant.py", "test_controller.py",
            "test_saturation.py")


#: Tests that run first in their group: the tuner's margin test compiles the one-person margin
#: program early, so that notebook 02 (last in the paper study's group, on the other core)
#: reads it from the persistent cache instead of compiling it again.
FIRST_IN_GROUP = ("test_tune.py::test_stability_margin_of_a_stable_and_an_unstable_gain_set",)
#: Tests that run last in their group: the notebooks that run in the worker's process
#: (tests/test_notebooks.py) find the programs of their group's tests in its memory.
LAST_IN_GROUP = ("test_notebooks.py::test_notebook_runs_top_to_bottom_and_draws[",)


def _name(nodeid: str) -> str:
    """A node id from its file's name on (a parameter id may itself hold a "/")."""
    path, sep, rest = nodeid.partition("::")
    return path.rsplit("/", 1)[-1] + sep + rest


def _family(nodeid: str) -> str:
    name = _name(nodeid)
    for family, prefixes in PROGRAM_FAMILIES.items():
        if any(name.startswith(p) for p in prefixes):
            return family
    return name.split("::")[0]  # its module


def pytest_collection_modifyitems(config, items):
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_family(item.nodeid)))
    def key(item):
        family = _family(item.nodeid)
        name = _name(item.nodeid)
        rank = 0 if any(name.startswith(p) for p in FIRST_IN_GROUP) else \
            2 if any(name.startswith(p) for p in LAST_IN_GROUP) else 1
        return (SCHEDULE.index(family) if family in SCHEDULE else len(SCHEDULE), rank)

    items.sort(key=key)


def pytest_terminal_summary(terminalreporter):
    """Where the time went: each worker's busy seconds and each program family's (setup, call
    and teardown of its tests), so that a CI log shows the critical path and the balance."""
    workers, spans, groups = {}, {}, {}
    for reports in terminalreporter.stats.values():
        for rep in reports:
            duration, nodeid = getattr(rep, "duration", None), getattr(rep, "nodeid", "")
            if duration is None or not nodeid or not hasattr(rep, "when"):
                continue
            node = getattr(rep, "node", None)
            worker = getattr(getattr(node, "gateway", None), "id", "main")
            workers[worker] = workers.get(worker, 0.0) + duration
            start, stop = getattr(rep, "start", None), getattr(rep, "stop", None)
            if start is not None and stop is not None:
                first, last = spans.get(worker, (start, stop))
                spans[worker] = (min(first, start), max(last, stop))
            family = _family(nodeid)
            groups[family] = groups.get(family, 0.0) + duration
    if not workers:
        return
    terminalreporter.section("time by worker and by group")
    origin = min((first for first, _ in spans.values()), default=0.0)
    for worker, seconds in sorted(workers.items()):
        ended = (f", its last test ended {spans[worker][1] - origin:.0f} s after the first began"
                 if worker in spans else "")
        terminalreporter.write_line(f"worker {worker}: {seconds:.0f} s busy{ended}")
    for family, seconds in sorted(groups.items(), key=lambda kv: -kv[1]):
        terminalreporter.write_line(f"  {family}: {seconds:.0f} s")
