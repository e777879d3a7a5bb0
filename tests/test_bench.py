"""`coopjax bench`: the MuJoCo C + NumPy baseline rate (CI) and the whole benchmark on
small sizes (slow: it compiles the chunk program in both precisions and the gradient)."""

from __future__ import annotations

import json
import os
import sys
import threading
import time

import numpy as np
import pytest

from _processes import alive, children, sigkill, wait_for

from coopjax import bench, cli


def test_baseline_rate_runs_on_one_core():
    ref = bench.baseline_rate(scenarios=2, ticks=20)
    assert ref["physics_steps"] == 2 * 20 * 10
    assert ref["physics_steps_per_s"] > 0 and ref["seconds"] > 0
    assert ref["one_core"] and ref["backend"] == "mujoco-c"
    assert ref["scenario_seconds_per_s"] == pytest.approx(ref["physics_steps_per_s"] * 1e-3)  # 1 ms steps


def test_bench_refuses_bad_settings():
    with pytest.raises(ValueError, match="dtypes must be float32 and/or float64"):
        bench.run(dtypes=("float16",))
    with pytest.raises(ValueError, match="batch sizes must be >= 1"):
        bench.run(sizes=(0,))
    with pytest.raises(ValueError, match=r"grad_modes \(--grad-modes\) must be among"):
        bench.run(sizes=(), grad_modes=("sideways",))


def test_timed_sections_never_overlap(tmp_path):
    """Bench workers compile side by side but time one at a time: two holders of the
    timing lock never overlap (flock excludes separate opens, as in separate processes)."""
    lock, spans = str(tmp_path / "timing.lock"), []

    def timed():
        with bench._timing_lock(lock):
            t0 = time.perf_counter()
            time.sleep(0.2)
            spans.append((t0, time.perf_counter()))

    threads = [threading.Thread(target=timed) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    spans.sort()
    assert len(spans) == 3
    assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:])), spans


@pytest.mark.slow
def test_bench_prints_and_writes_every_number(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert cli.main(["bench", "--batch", "1,3", "--ticks", "5", "--grad-batch", "3", "--grad-ticks", "20",
                     "--compile-flags", "", "--compile-batch", "2",
                     "--baseline-scenarios", "1", "--baseline-ticks", "20", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "device:" in printed and "| float32 | 3 |" in printed and "| float64 | 1 |" in printed
    report = json.loads(out.read_text())
    assert len(report["throughput"]) == 4
    for row in report["throughput"]:
        assert row["physics_steps_per_s"] > 0 and row["compile_s"] > 0 and row["ratio_to_baseline"] > 0
        assert row["scenarios_per_s"] == pytest.approx(row["physics_steps_per_s"] / 20000)
        # a scenario-second is 1000 physics steps of 1 ms
        assert row["backend"] == "jax" and row["scenario_seconds_per_s"] == pytest.approx(
            row["physics_steps_per_s"] / 1000)
    assert report["baseline"]["scenario_seconds_per_s"] == pytest.approx(
        report["baseline"]["physics_steps_per_s"] / 1000)
    rows = {g["mode"]: g for g in report["gradients"]}
    assert list(rows) == ["reverse", "forward"]
    for g in rows.values():
        assert g["gradient_finite"] and np.isfinite(g["loss"]) and g["grad_norm"] > 0 and g["ratio"] > 1.0
        assert g["forward"]["seconds"] > 0 and g["gradient"]["compile_s"] >= 0 and g["ls_iterations"] == 8
    assert rows["reverse"]["loss"] == pytest.approx(rows["forward"]["loss"], rel=1e-5)
    assert rows["reverse"]["grad_norm"] == pytest.approx(rows["forward"]["grad_norm"], rel=1e-3)
    (c,) = report["compile"]
    assert c["hlo_lines"] > 1000 and c["compile_s"] > 0 and c["physics_steps_per_s"] > 0
    assert "| reverse | 8 | 3 x 20 |" in printed and "cold compile" in printed


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_sigkilled_bench_leaves_no_worker_behind(tmp_path):
    """`coopjax bench` killed with SIGKILL (its own Python never runs again) while its gradient
    worker compiles: the worker, re-parented, sees its parent gone and ends within seconds
    instead of computing on for minutes (`coopjax._workers.watch_parent`)."""
    import signal
    import subprocess

    cmd = [sys.executable, "-m", "coopjax.cli", "bench", "--batch", "", "--grad-batch", "16", "--grad-modes", "reverse",
           "--baseline-scenarios", "0", "--out", str(tmp_path / "b.json")]
    parent = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = []
    try:
        workers = wait_for(lambda: [c for c in children(parent.pid)  # the parent imports JAX, then starts it
                                    if "coopjax.bench" in open(f"/proc/{c}/cmdline").read()], timeout_s=60, every_s=0.1)
        assert workers, "the bench started no worker"
        time.sleep(1.0)
        sigkill(parent)
        assert wait_for(lambda: not any(alive(w) for w in workers), every_s=0.2), \
            f"workers {workers} outlived their parent"
    finally:
        parent.kill()
        for w in workers:
            if alive(w):
                os.kill(w, signal.SIGKILL)
