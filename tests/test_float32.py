"""A float32 guard on the CPU: every adaptive law with every allocation, closed loop, in
float32 as a GPU runs it (x64 off), must not diverge where float64 does not.

The augmented law's deficit solve once divided by round-off singular values in float32 and
diverged for every person within 40 ticks, which only a GPU run showed; with that cut undone
this test sees all four scenarios diverge within 8 ticks.  Half a second of two held-out
people with and without the laws, each pair's programs compiled at XLA's backend level 0 (they
run once), in a process of their own (tests/_float32_guard.py); float64 runs only the pairs
whose float32 run diverged.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path


GUARD = Path(__file__).with_name("_float32_guard.py")
#: People and seconds of each pair's run: the float32 defect above shows within 8 ticks.
PEOPLE, SECONDS = 2, 0.5


def _guard(dtype: str, pairs=()) -> dict:
    env = os.environ.copy()
    flags = re.sub(r"--xla_backend_optimization_level=\d+", "", env.get("XLA_FLAGS", ""))
    env["XLA_FLAGS"] = f"{flags} --xla_backend_optimization_level=0".strip()
    out = subprocess.run([sys.executable, str(GUARD), dtype, str(PEOPLE), str(SECONDS), *pairs], env=env,
                         capture_output=True, text=True, timeout=1800)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_every_law_with_every_allocation_in_float32_diverges_only_where_float64_does():
    run = _guard("float32")
    f32 = run["diverged_ticks"]
    assert {"pinv", "torque_weighted"} <= set(run["allocations"])
    assert {"sigma", "freeze", "projection", "augmented", "yielding"} <= set(run["laws"])
    assert set(f32) == {f"{a},{law}" for a in run["allocations"] for law in run["laws"]}
    assert all(len(ticks) == 2 * PEOPLE for ticks in f32.values())
    diverging = [pair for pair, ticks in f32.items() if max(ticks) >= 0]
    f64 = _guard("float64", diverging)["diverged_ticks"] if diverging else {}
    for pair in diverging:
        extra = [i for i, (a, b) in enumerate(zip(f32[pair], f64[pair])) if a >= 0 and b < 0]
        assert not extra, (f"{pair}: scenarios {extra} diverge in float32 (at ticks "
                           f"{[f32[pair][i] for i in extra]}) and not in float64")


def test_profile_times_every_stage_of_a_tick_on_both_backends(tmp_path):
    """`coopjax profile` (two people, float32, both backends where warp-lang is installed): a
    row per backend whose stages are each positive but the bookkeeping (the rest of the tick,
    which may be within timing noise of zero on a CPU), sum to the tick, and name their
    precision; Warp's side reports no Warp-alone rows without an NVIDIA GPU."""
    import importlib.util

    names = "jax,warp" if importlib.util.find_spec("warp") else "jax"
    env = os.environ.copy()
    flags = re.sub(r"--xla_backend_optimization_level=\d+", "", env.get("XLA_FLAGS", ""))
    env["XLA_FLAGS"] = f"{flags} --xla_backend_optimization_level=0".strip()
    out = tmp_path / "profile.json"
    run = subprocess.run([sys.executable, "-m", "coopjax.cli", "profile", "--f32", "--batch", "2", "--repeats", "3",
                          "--backends", names, "--out", str(out)], env=env, capture_output=True, text=True, timeout=1800)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "| measurements | controller | physics | bookkeeping |" in run.stdout
    report = json.loads(out.read_text())
    assert [r["backend"] for r in report["rows"]] == names.split(",")
    for row in report["rows"]:
        stages = row["stages"]
        assert all(stages[s] > 0 for s in ("measurements", "controller", "physics")), stages
        assert abs(sum(stages.values()) - row["tick_s"]) < 1e-9 * max(1.0, row["tick_s"])
        assert row["dtype"] == "float32" and row["matmul_precision"] == "highest"
        if row["backend"] == "warp":
            assert row["warp"] == {} and "crossing_s" not in row
