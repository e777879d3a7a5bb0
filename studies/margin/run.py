"""Does the stability margin predict divergence?

For n sampled people (adaptive laws on): the spectral radius of the linearised 100 Hz tick
map at the grasp equilibrium (`coopjax.margin`) against whether their 20 s closed loop on
the paper's reference diverges (`coopjax.montecarlo`), as a confusion table, for a gain set.

    python studies/margin/run.py --n 32 --seed 7 --gains sigma_500   # CPU, ~6 min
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
    p.add_argument("--n", type=int, default=32)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--gains", default="sigma_500")
    p.add_argument("--out", default="studies/margin")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_compilation_cache_dir",
                      os.environ.get("COOPJAX_JAX_CACHE", str(Path.home() / ".cache" / "coopjax" / "jax")))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    from coopjax import controllers, devices, montecarlo, tuning

    t0 = time.perf_counter()
    paper = controllers.Choice()  # the paper's controller, whatever a gains file records
    study = montecarlo.montecarlo_study(args.n, args.seed, controller=paper.resolve(args.gains), cases=("with",))
    metrics = montecarlo.run_montecarlo(study, progress=False)
    diverged = np.asarray(metrics["diverged"])
    radius = tuning.margins(study, study.gains, study.scenarios, settle_ticks=50)
    holds = np.asarray(study.scenarios.human.holds)
    unstable = radius > 1.0
    table = {"unstable_diverged": int(np.sum(unstable & diverged)), "unstable_bounded": int(np.sum(unstable & ~diverged)),
             "stable_diverged": int(np.sum(~unstable & diverged)), "stable_bounded": int(np.sum(~unstable & ~diverged))}
    order = np.argsort(radius)
    corr = float(np.corrcoef(radius, diverged.astype(float))[0, 1]) if radius.std() > 0 else float("nan")
    report = {"machine": devices.machine_description(), "n": args.n, "seed": args.seed, "gains": args.gains,
              "confusion": table, "radius": radius.tolist(), "diverged": diverged.tolist(), "holds": holds.tolist(),
              "radius_min": float(radius.min()), "radius_max": float(radius.max()),
              "radius_median_diverged": float(np.median(radius[diverged])) if diverged.any() else None,
              "radius_median_bounded": float(np.median(radius[~diverged])) if (~diverged).any() else None,
              "correlation_radius_diverged": corr, "seconds": time.perf_counter() - t0,
              "lowest_radius_people": order[:3].tolist()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"margin_{args.gains}.json").write_text(json.dumps(report, indent=2) + "\n")
    md = [f"Stability margin at the grasp equilibrium against divergence over 20 s, {args.n} people (seed {args.seed}), "
          f"gains {args.gains}, adaptive laws on, float64, {report['machine']}:", "",
          "| | diverged | bounded |", "| --- | --- | --- |",
          f"| radius > 1 | {table['unstable_diverged']} | {table['unstable_bounded']} |",
          f"| radius < 1 | {table['stable_diverged']} | {table['stable_bounded']} |", "",
          f"Radius {radius.min():.5f} - {radius.max():.5f}; median {report['radius_median_diverged']} for the people "
          f"who diverge, {report['radius_median_bounded']} for those who stay bounded; correlation of the radius "
          f"with divergence {corr:.2f}."]
    (out / f"margin_{args.gains}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
