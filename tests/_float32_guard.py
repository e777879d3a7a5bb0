"""Every adaptive law with every allocation, closed loop, in float32 with x64 off (as on a GPU)
or in float64: which scenarios diverge.  Run as a program (tests/test_float32.py starts it in
a process of its own, since the test process runs in float64):

    python tests/_float32_guard.py float32 N SECONDS [ALLOCATION,LAW ...]

prints {"allocations": [...], "laws": [...], "diverged_ticks": {"ALLOCATION,LAW": [diverged tick per
scenario, or -1], ...}} as the last line (the registries of a fresh process: the built-in ones).
"""

from __future__ import annotations

import json
import sys


def run(dtype: str, n: int, duration: float, pairs=None) -> dict:
    import numpy as np

    from coopjax import allocations, batch, controllers, devices, experiments, laws, montecarlo

    dtype = devices.configure(dtype, cache=True)
    pairs = pairs or [(a, law) for a in allocations.names() for law in laws.names()]
    out = {}
    for allocation, law in pairs:
        chosen = controllers.resolve("sigma_500", allocation=allocation, law=law, dtype=dtype)
        setup = experiments.paper_setup(duration, dtype, chosen)
        study = montecarlo.montecarlo_study(n, seed=77, setup=setup)
        traj = batch.run_study(study, progress=False)
        ticks = np.where(np.asarray(traj.diverged), np.asarray(traj.diverged_tick), -1)
        out[f"{allocation},{law}"] = [int(t) for t in ticks]
    return {"allocations": allocations.names(), "laws": laws.names(), "diverged_ticks": out}


if __name__ == "__main__":
    dtype, n, seconds, *named = sys.argv[1:]
    print(json.dumps(run(dtype, int(n), float(seconds), [tuple(p.split(",")) for p in named] or None)))
