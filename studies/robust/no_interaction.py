"""When nobody holds the load: how a tuned set's adaptive laws move the error over time.

The people of a held-out population who do not hold the load (no interaction), with and
without the adaptive laws, over 20 s: per window of 2.5 s the median and largest attitude
error RMS and the RMS of the human-wrench estimate f̂_H's force (the true wrench is zero:
whatever the laws estimate compensates the load model's error, or adds to the error).
A training step sees 5 s (its steady window from 2.5 s); validation and the held-out
reports see 20 s (from 5 s).

    python studies/robust/no_interaction.py [GAINS] [SEED] [N]   (default robust 77 64)
"""

from __future__ import annotations

import sys

import numpy as np

from coopjax import batch, controllers, devices, experiments, metrics, montecarlo

WINDOW = 2.5  # s


def main(gains: str = "robust", seed: int = 77, n: int = 64) -> str:
    devices.configure("float64")
    setup = experiments.paper_setup(controller=controllers.resolve(gains))
    study = montecarlo.montecarlo_study(n, seed, setup=setup)
    rows = np.flatnonzero(~np.asarray(study.scenarios.human.holds))
    study = batch.Study.of(setup, batch.take(study.scenarios, rows), [study.labels[i] for i in rows])
    traj = batch.run_study(study, progress=False)
    t = np.asarray(traj.t[0])
    att = np.linalg.norm(np.asarray(metrics.tracking_error(traj.x, traj.x_ref))[..., 3:6], axis=-1)  # (B, T) rad
    force = np.linalg.norm(np.asarray(traj.f_hat_h)[..., :3], axis=-1)  # (B, T) N
    on = np.asarray(study.scenarios.adaptive)
    lines = [f"{gains}: {on.sum()} people of seed {seed} who do not hold the load, 20 s, float64; "
             f"per {WINDOW:g} s window", "",
             "| window (s) | attitude RMS without the laws, median / max (mrad) | with them, median / max (mrad) "
             "| |f̂_H| force RMS with them, median / max (N) |", "|" + " --- |" * 4]
    for lo in np.arange(0.0, t[-1], WINDOW):
        w = (t >= lo) & (t < lo + WINDOW)
        rms = np.sqrt(np.mean(att[:, w] ** 2, axis=1))
        f = np.sqrt(np.mean(force[:, w] ** 2, axis=1))
        cell = (lambda v: f"{np.median(v):.1f} / {np.max(v):.1f}")
        lines.append(f"| {lo:g}-{lo + WINDOW:g} | {cell(1e3 * rms[~on])} | {cell(1e3 * rms[on])} | {cell(f[on])} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    args = sys.argv[1:]
    print(main(args[0] if args else "robust", *(int(a) for a in args[1:3])))
