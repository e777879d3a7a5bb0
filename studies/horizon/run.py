"""How the closed-loop gradient behaves with the horizon.

For horizons of 1, 2, 5, 10 and 20 s: the reverse-mode gradient of the tuning objective
w.r.t. the tied θ at the σ = 500 gains, over 5 batches of fresh sampled people (adaptive
laws on), and its global norm: median, spread (min-max, and the coefficient of variation)
and how far the 5 gradients point alike (mean cosine to their mean).  With --window the
gradient is truncated to windows of that many seconds.

    python studies/horizon/run.py --batch 2 --out studies/horizon   # CPU, ~35 min

Rows of other horizons already in OUT/horizon_table.json from a run of the same settings
(batch, batches, seed, precision, window) are kept, so the table can be filled one
horizon at a time (``--horizons 20``).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax
import numpy as np

import coopjax  # noqa: F401  (XLA flags before JAX starts)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--batches", type=int, default=5)
    p.add_argument("--horizons", default="1,2,5,10,20")
    p.add_argument("--window", type=float, default=None)
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--out", default="studies/horizon")
    p.add_argument("--f32", action="store_true")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", not args.f32)
    jax.config.update("jax_compilation_cache_dir",
                      os.environ.get("COOPJAX_JAX_CACHE", str(Path.home() / ".cache" / "coopjax" / "jax")))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    from coopjax import controllers, devices, experiments, montecarlo, tuning
    from coopjax.objective import Objective

    setup = experiments.paper_setup()
    space = tuning.GainSpace(controllers.gain_sets(setup.dtype)["sigma_500"], setup.config.controller.dt, tie=True)
    engine = tuning.Engine(setup, space, Objective(), mode="reverse", group=args.batch)
    theta = space.initial()
    rows = []
    for h in (float(v) for v in args.horizons.split(",")):
        ticks = round(h / setup.config.controller.dt)
        window = round(args.window / setup.config.controller.dt) if args.window else None
        grads, norms, losses, div, t0 = [], [], [], [], time.perf_counter()
        for b in range(args.batches):
            people = montecarlo.sample_scenarios(args.seed + b, args.batch, dtype=setup.dtype)
            r = engine.value_and_grad(theta, people, ticks, window)
            flat = np.concatenate([np.ravel(r.grad[k]) for k in sorted(r.grad)])
            grads.append(flat)
            norms.append(float(np.linalg.norm(flat)))
            losses.append(r.loss)
            div.append(float(r.diverged.mean()))
        g = np.array(grads)
        mean = g.mean(0)
        cos = [float(v @ mean / (np.linalg.norm(v) * np.linalg.norm(mean) + 1e-300)) for v in g]
        rows.append({"horizon_s": h, "window_s": args.window, "grad_norm_median": float(np.median(norms)),
                     "grad_norm_min": min(norms), "grad_norm_max": max(norms),
                     "grad_norm_cv": float(np.std(norms) / np.mean(norms)), "cosine_to_mean": float(np.mean(cos)),
                     "loss_median": float(np.median(losses)), "diverged_share": float(np.mean(div)),
                     "norms": norms, "seconds": time.perf_counter() - t0})
        print(json.dumps(rows[-1]), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"machine": devices.machine_description(), "batch": args.batch, "batches": args.batches, "seed": args.seed,
              "dtype": setup.dtype.name, "gains": "sigma_500", "tie": True, "rows": rows}
    same = ("batch", "batches", "seed", "dtype", "gains", "tie")
    if (out / "horizon_table.json").exists():
        old = json.loads((out / "horizon_table.json").read_text())
        if all(old.get(k) == report[k] for k in same):
            mine = {(r["horizon_s"], r["window_s"]) for r in rows}
            kept = [r for r in old["rows"] if (r["horizon_s"], r["window_s"]) not in mine]
            rows = report["rows"] = sorted(kept + rows, key=lambda r: (r["window_s"] or 0.0, r["horizon_s"]))
            if old["machine"] != report["machine"]:
                report["machine"] = f"{old['machine']} (earlier rows); {report['machine']}"
    (out / "horizon_table.json").write_text(json.dumps(report, indent=2) + "\n")
    lines = [f"Reverse-mode gradient of the tuning objective w.r.t. the 12 tied log-gain coordinates at σ = 500, "
             f"{args.batches} batches of {args.batch} fresh people each, {setup.dtype.name}, {report['machine']}"
             + (f", windows of {args.window:g} s" if args.window else "") + ":", "",
             "| horizon (s) | |∇| median | |∇| min - max | CV of |∇| | mean cosine to the mean ∇ | loss median | "
             "diverged share | s per gradient |", "|" + " --- |" * 8]
    for r in rows:
        lines.append(f"| {r['horizon_s']:g} | {r['grad_norm_median']:.3g} | {r['grad_norm_min']:.3g} - "
                     f"{r['grad_norm_max']:.3g} | {r['grad_norm_cv']:.2f} | {r['cosine_to_mean']:.2f} | "
                     f"{r['loss_median']:.3g} | {100 * r['diverged_share']:.0f}% | {r['seconds'] / args.batches:.0f} |")
    (out / "horizon_table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
