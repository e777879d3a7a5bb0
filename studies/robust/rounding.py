"""How much a held-out person's error depends on the program that ran it (rounding alone).

The same person, gains and controller run in batches of different sizes (each size is its
own compiled program, so its floating-point sums round differently) and through the tuner's
objective program.  A person whose arms saturate can end far apart: the steady attitude
RMS (t >= 5 s, the reports' steady window) per program, and per 2.5 s window in the Monte Carlo's programs.

    python studies/robust/rounding.py GAINS RUN PERSON [SEED N]   (> studies/robust/rounding.md)
      GAINS: a gains file; RUN: the tuning run whose objective program scores it; PERSON: an
      index into the N people of SEED (default 77, 64)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from coopjax import batch, controllers, devices, experiments, metrics, montecarlo
from heldout_loss import heldout_engine  # the tuner's program, as heldout_loss.py scores it (this folder is on sys.path)

WINDOW = 2.5  # s


def main(gains: str, run: str, person: int, seed: int = 77, n: int = 64) -> str:
    devices.configure("float64")
    steady = metrics.transient_end_for(experiments.DURATION)
    setup = experiments.paper_setup(controller=controllers.resolve(gains))
    study = montecarlo.montecarlo_study(n, seed, setup=setup, cases=("with",))
    lines = [f"Person {person} of seed {seed} ({n} people, training ranges, 20 s, float64, the adaptive laws on), "
             f"{gains}", "", "| program | steady attitude RMS (mrad) | per 2.5 s window (mrad) |", "| --- | --- | --- |"]
    other = (person + 1) % n
    for rows in ([person], sorted({person, other}), list(range(n))):
        part = batch.Study.of(setup, batch.take(study.scenarios, rows), [study.labels[i] for i in rows])
        traj = batch.run_study(part, progress=False)
        t = np.asarray(traj.t[0])
        att = np.linalg.norm(np.asarray(metrics.tracking_error(traj.x, traj.x_ref))[rows.index(person), :, 3:6],
                             axis=-1)
        windows = [np.sqrt(np.mean(att[(t >= lo) & (t < lo + WINDOW)] ** 2)) for lo in np.arange(0.0, t[-1], WINDOW)]
        lines.append(f"| Monte Carlo, a batch of {len(rows)} | {1e3 * np.sqrt(np.mean(att[t >= steady] ** 2)):.2f} | "
                     + ", ".join(f"{1e3 * w:.1f}" for w in windows) + " |")
    engine, space, people, horizon = heldout_engine(Path(run), Path(gains), seed, n)
    res = engine.value_and_grad(space.initial(), people, horizon, grad=False)
    _, n_steady = engine.steady_window(horizon)
    att = np.sqrt(np.asarray(res.terms["att_sq"])[person] / n_steady)
    lines.append(f"| the tuner's objective, a batch of {n} | {1e3 * att:.2f} | - |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    a = sys.argv[1:]
    print(main(a[0], a[1], int(a[2]), *(int(x) for x in a[3:5])), end="")
