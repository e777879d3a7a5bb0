"""The arm-load welds on the Warp backend against the JAX backend, on this machine.

Runs the robust controller on a few Monte Carlo people (seed 11, the laws on) in float32 (x64
off, as on a GPU) on the JAX backend and on Warp with one and with four Newton iterations,
and prints each person's largest arm-load weld error and the median over time of the largest
weld error (mm).  The weld error is read from the state by MJX's JAX kinematics on either
backend (`plant.weld_residuals`), so it is computed at the package's matrix precision:

    python studies/physics/warp_welds.py [PEOPLE] [SECONDS]

docs/backends.md has the table and what it shows.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import numpy as np

from coopjax import backends, batch, controllers, devices, experiments, montecarlo
from coopjax.scene import load_scene


def welds(people: int = 3, seconds: float = 2.0) -> dict:
    dtype = devices.configure("float32")
    out = {"machine": devices.machine_description(), "people": people, "seconds": seconds, "runs": {}}
    for name, backend, iterations in (("jax", "jax", 1), ("warp, 1 iteration", "warp", 1),
                                      ("warp, 4 iterations", "warp", 4)):
        setup = experiments.paper_setup(seconds, dtype, controllers.resolve("robust", dtype=dtype), backend=backend)
        if backend == "warp":
            model, _ = load_scene()
            model.opt.timestep = float(setup.plant.model.opt.timestep)
            warp = backends.put_warp(model, iterations=iterations)
            setup = dataclasses.replace(setup, plant=dataclasses.replace(setup.plant, warp=warp))
        study = montecarlo.montecarlo_study(people, seed=11, setup=setup, cases=("with",))
        t0 = time.perf_counter()
        traj = batch.run_study(study, progress=False)
        arm = 1e3 * np.asarray(traj.weld)[:, :, :-1, 0].max(axis=2)  # (B, T) mm, the arms' welds
        out["runs"][name] = {"largest_mm": arm.max(axis=1).tolist(), "median_over_time_mm": np.median(arm, 1).tolist(),
                             "diverged": np.asarray(traj.diverged).tolist(), "wall_s": time.perf_counter() - t0}
    return out


if __name__ == "__main__":
    report = welds(*(int(sys.argv[1]),) if len(sys.argv) > 1 else (), *(float(a) for a in sys.argv[2:3]))
    print(report["machine"])
    for name, r in report["runs"].items():
        print(f"{name:>20}: largest {np.round(r['largest_mm'], 4).tolist()} mm, median over time "
              f"{np.round(r['median_over_time_mm'], 4).tolist()} mm, diverged {r['diverged']}")
    print(json.dumps(report))
