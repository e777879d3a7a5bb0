"""Write the references the refactoring tests compare against (run at a version known good).

    python tests/reference/make.py [DIR]      (default: this folder)

paper_cases.npz: the paper's six cases (three behaviours, with and without the adaptive
laws) over 20 s, float64, for Table I and σ = 500: the load pose x and the commanded
torque τ every `EVERY` ticks, and the final pose.  tune_losses.json: the losses of the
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
from coopjax import experiments
from coopjax import tuning

HERE = Path(__file__).parent
EVERY = 50


def paper_cases() -> dict[str, np.ndarray]:
    study = experiments.paper_study()
    program = batch.chunk_program(study)
    out = {}
    for name, gains in experiments.gain_sets().items():
        traj = batch.run_study(dataclasses.replace(study, gains=gains), progress=False, program=program)
        out[f"{name}_x"] = np.asarray(traj.x)[:, ::EVERY]
        out[f"{name}_tau"] = np.asarray(traj.tau)[:, ::EVERY]
        out[f"{name}_x_final"] = np.asarray(traj.x)[:, -1]
    return out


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
    (out / "tune_losses.json").write_text(json.dumps(tune_losses()) + "\n")
