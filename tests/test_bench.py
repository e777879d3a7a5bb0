"""`coopjax bench`: the MuJoCo C + NumPy reference rate (CI) and the whole benchmark on
small sizes (slow: it compiles the chunk program in both precisions and the gradient)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from coopjax import bench, cli


def test_reference_loop_rate_runs_on_one_core():
    ref = bench.reference_rate(scenarios=2, ticks=20)
    assert ref["physics_steps"] == 2 * 20 * 10
    assert ref["physics_steps_per_s"] > 0 and ref["seconds"] > 0
    assert ref["one_core"]


def test_bench_refuses_bad_settings():
    with pytest.raises(ValueError, match="dtypes must be float32 and/or float64"):
        bench.run(dtypes=("float16",))
    with pytest.raises(ValueError, match="batch sizes must be >= 1"):
        bench.run(sizes=(0,))


@pytest.mark.slow
def test_bench_prints_and_writes_every_number(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert cli.main(["bench", "--batch", "1,3", "--ticks", "5", "--grad-batch", "3", "--grad-ticks", "20",
                     "--reference-scenarios", "1", "--reference-ticks", "20", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "device:" in printed and "| float32 | 3 |" in printed and "| float64 | 1 |" in printed
    report = json.loads(out.read_text())
    assert len(report["throughput"]) == 4
    for row in report["throughput"]:
        assert row["physics_steps_per_s"] > 0 and row["compile_s"] > 0 and row["ratio_to_reference"] > 0
        assert row["scenarios_per_s"] == pytest.approx(row["physics_steps_per_s"] / 20000)
    g = report["gradient"]
    assert g["gradient_finite"] and np.isfinite(g["loss"]) and g["ratio"] > 1.0
