"""Each person's share of the robust tuning run's first gradient: which people make it explode.

The people of step 0 of `studies/robust/run.sh` (8 people of seed 0, half of them past the
training ranges, one tick of delay), Table I with the torque-weighted allocation, the freeze
law and a 5-knot schedule, the mean objective (so that every person has a share), reverse
mode over HORIZON ticks truncated to 1 s windows.  Prints each person's gradient norm.

    python studies/robust/person_gradients.py [HORIZON]     (default 500 ticks = 5 s)

With ``--windows W1,W2,...`` (ticks) it instead prints, for each truncation window, the loss,
the gradient norm, the seconds it took (the first includes compiling) and every person's
share, on chunks of 10 ticks (`person_gradients_windows.txt` holds the run of
``--windows 10,20,50``).
"""

from __future__ import annotations

import sys

import numpy as np

import coopjax  # noqa: F401  (sets the XLA CPU flag before JAX starts)
from coopjax import controllers, devices, experiments, montecarlo, rollout
from coopjax.tuning.config import TuneConfig, initial_controller, training_seed
from coopjax.tuning.engine import Engine
from coopjax.tuning.run import gain_space, population


def step0(chunk_ticks: int):
    """The run's settings, its gain space, a reverse-mode engine of `chunk_ticks` and step 0's people."""
    dtype = devices.configure("float64")
    config = TuneConfig(init="table_i", variant=controllers.Choice(allocation="torque_weighted", law="freeze"),
                        beyond_share=0.5, delay_ticks=1, schedule=5, tie=False, batch=8)
    controller = initial_controller(config, dtype)
    setup = experiments.paper_setup(experiments.DURATION, dtype, controller, loop=rollout.LoopConfig(delay_ticks=1))
    space = gain_space(config, setup.config.controller.dt, dtype, controller)
    engine = Engine(setup, space, config.objective, chunk_ticks, "reverse")
    people = population(config, training_seed(config.seed, 0), config.batch, montecarlo.SamplerRanges(), dtype)
    return config, space, engine, people


def main(horizon: int) -> np.ndarray:
    config, space, engine, people = step0(100)
    res = engine.value_and_grad(space.initial(), people, horizon, window_ticks=100 if horizon > 100 else None)
    print(f"machine: {devices.machine_description()}")
    print(f"{horizon} ticks: loss {res.loss:.4g}, gradient norm {res.grad_norm:.3g}")
    inside = config.batch - int(round(config.beyond_share * config.batch))
    for i, norm in enumerate(res.person_norms):
        print(f"  person {i} ({'inside' if i < inside else 'past'} the training ranges, follow time "
              f"{float(people.human.follow_time[i]):.3f} s): |share| {norm:.3g}")
    return res.person_norms


def windows(window_ticks: list[int], horizon: int = 500, chunk: int = 10) -> None:
    """Each person's share of the same gradient at each truncation window (module docstring)."""
    import time

    _, space, engine, people = step0(chunk)
    print(f"machine: {devices.machine_description()}")
    for w in window_ticks:
        t = time.time()
        res = engine.value_and_grad(space.initial(), people, horizon, window_ticks=w)
        print(f"window {w} ticks: loss {res.loss:.4g} norm {res.grad_norm:.3g} ({time.time() - t:.0f} s) shares",
              " ".join(f"{x:.3g}" for x in res.person_norms), flush=True)


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--windows":
        windows([int(w) for w in sys.argv[2].split(",")])
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 500)
