"""The CPU runtime hang of jaxlib 0.10.2 (README, "Known issues"): run from the repository
root, `python docs/known_issues/cpu_hang_repro.py [N]` (default 32).

One chunk (1 s) of the forward closed loop of N sampled people in one program on one CPU
device.  On the 2-core CI machine it compiles (about 60 s), then every thread sleeps and the
result never comes: both of XLA's intra-op threads run a batched Cholesky (LAPACK ``dpotrf``
through jaxlib's FFI) whose kernel splits its batch into tasks on that same pool and waits
for them (``jax::ParallelBatchMap``), so no thread is left to run the tasks.  With
``PJRT_NPROC=8`` (a larger pool) the same program finishes.  The drivers avoid it with
groups (`batch.CPU_GROUP`, `tuning.CPU_GRAD_GROUP`).
"""

import sys
import time

from coopjax import devices, montecarlo

n = int(sys.argv[1]) if len(sys.argv) > 1 else 32
devices.configure("float64", cache=False)
study = montecarlo.montecarlo_study(n, seed=1, duration=1.0)
t0 = time.perf_counter()
result = montecarlo.run_montecarlo(study, progress=False, cpu_group=n)  # the whole batch in one program
print(f"finished: {n} people in {time.perf_counter() - t0:.1f} s, {int(result['diverged'].sum())} diverged")
