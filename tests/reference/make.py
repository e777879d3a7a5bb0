"""Write the references the refactoring tests compare against (run at a version known good).

    python tests/reference/make.py [DIR]      (default: this folder)

paper_cases.npz: the paper's six cases (three behaviours, with and without the adaptive
laws) over 20 s, float64, for Table I and σ = 500: the load pose x and the commanded
torque τ every `EVERY` ticks, and the final pose.  backend_reference.npz: `backend_study`
(the six cases and eight sampled people, σ = 500 with the torque-weighted allocation, 6 s,
float64) on the JAX backend: x every `EVERY` ticks, each scenario's steady error-norm RMSEs
and whether it diverged (tests/test_warp.py runs the same study on the Warp backend).  tune_losses.json: the losses of the
four-step tuning run of `tests/test_tune.py` (`_config()`).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

import coopjax  # noqa: F401  (sets the XLA CPU flag before JAX starts)
from coopjax import batch
from coopjax import controllers
from coopjax import experiments
from coopjax import tuning

HERE = Path(__file__).parent
EVERY = 50


def paper_cases() -> dict[str, np.ndarray]:
    study = experiments.paper_study()
    program = batch.chunk_program(study)
    out = {}
    for name, gains in controllers.gain_sets().items():
        traj = batch.run_study(dataclasses.replace(study, gains=gains), progress=False, program=program)
        out[f"{name}_x"] = np.asarray(traj.x)[:, ::EVERY]
        out[f"{name}_tau"] = np.asarray(traj.tau)[:, ::EVERY]
        out[f"{name}_x_final"] = np.asarray(traj.x)[:, -1]
    return out


BACKEND_PEOPLE = 8
#: s: the backends' study runs a second past the paper's transient (a Warp step on the CPU is
#: a foreign call of about 13 ms, so every second of it costs CI 13 s).
BACKEND_DURATION = 6.0
#: The controller of the backends' reference: σ = 500 with the torque-weighted allocation (the
#: main job's run of that name), which the MuJoCo C + NumPy loop also implements.
BACKEND_ALLOCATION = "torque_weighted"


def backend_study(backend: str = "jax") -> batch.Study:
    """The paper's six cases and `BACKEND_PEOPLE` people of the sampler's seed 0 with the
    adaptive laws, σ = 500 with the torque-weighted allocation, `BACKEND_DURATION` s, the
    physics on `backend` (the reference: the JAX backend)."""
    from coopjax import montecarlo

    chosen = controllers.resolve("sigma_500", allocation=BACKEND_ALLOCATION, dtype=batch.float_dtype(None))
    setup = experiments.paper_setup(BACKEND_DURATION, controller=chosen, backend=backend)
    paper = experiments.paper_study(setup=setup)
    people = montecarlo.sample_scenarios(0, BACKEND_PEOPLE, dtype=setup.dtype)
    return batch.Study.of(setup, batch.concatenate([paper.scenarios, people]),
                          [*paper.labels, *((i, True) for i in range(BACKEND_PEOPLE))])


def backend_reference() -> dict[str, np.ndarray]:
    from coopjax import metrics

    traj = batch.run_study(backend_study(), progress=False)
    return {"x": np.asarray(traj.x)[:, ::EVERY], "norm_rmse": np.asarray(metrics.norm_rmse(traj)),
            "diverged": np.asarray(traj.diverged)}


def tune_losses() -> list[float]:
    sys.path.insert(0, str(HERE.parent))
    from test_tune import _config

    with tempfile.TemporaryDirectory() as tmp:
        state = tuning.tune(_config(), Path(tmp) / "run", progress=False)
    return [r["loss"] for r in state.history if r["loss"] is not None]


if __name__ == "__main__":
    from coopjax import devices

    devices.configure("float64")
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / "paper_cases.npz", **paper_cases())
    np.savez_compressed(out / "backend_reference.npz", **backend_reference())
    (out / "tune_losses.json").write_text(json.dumps(tune_losses()) + "\n")
