"""The tuning objective on the held-out people: each tuned set's loss where neither tuner looked.

A run's validation loss is measured on its 16 validation people, the ones that picked its
best step; the held-out loss is the same objective (the run's own config.json: its weights,
CVaR and horizon of validation) on the 64 people of seed 77 that its held-out report ran
(`coopjax montecarlo --n 64 --seed 77`), with the adaptive laws on.  The tuned gains are θ = 0
of a gain space around them, so the objective's program is the tuner's own.

    python studies/robust/heldout_loss.py [--seed S] [--n N] RUN[:GAINS] ... > studies/robust/heldout_loss.md
      RUN: a tuning run's folder (its config.json); GAINS: a gains file of it (default gains.json);
      S: another population in the training ranges (default 77, the held-out report's); N: its size (64)
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from coopjax import batch, devices, experiments, montecarlo, outputs, rollout
from coopjax.tuning.config import TuneConfig, _ticks, initial_controller
from coopjax.tuning.engine import Engine
from coopjax.tuning.run import gain_space, validate

SEED, N = 77, 64


def heldout_engine(run: Path, gains_file: Path, seed: int = SEED, n: int = N):
    """(engine, space, people, horizon ticks): `run`'s objective program around the gains of
    `gains_file` (its gain space with the file as the initial set, so θ = 0 is the set itself)
    and the n people of `seed` in the training ranges, as `coopjax montecarlo` samples them."""
    config = dataclasses.replace(TuneConfig.from_json(outputs.read_json(run / "config.json")),
                                 init=str(gains_file), schedule=0,  # 0: the file's own schedule
                                 dtype="float64", backend="jax")  # every set scored alike, whatever it ran on
    dtype = batch.float_dtype(config.dtype)
    controller = initial_controller(config, dtype)
    setup = experiments.paper_setup(experiments.DURATION, dtype, controller,
                                    loop=rollout.LoopConfig(delay_ticks=config.delay_ticks), backend=config.backend)
    dt = setup.config.controller.dt
    space = gain_space(config, dt, dtype, controller)
    engine = Engine(setup, space, config.objective, _ticks(config.chunk, dt), config.search.mode, config.group)
    people = montecarlo.sample_scenarios(seed, n, montecarlo.SamplerRanges(), dtype=dtype)
    return engine, space, people, _ticks(config.validation.horizon, dt)


def heldout_loss(run: Path, gains_file: Path, seed: int = SEED, n: int = N) -> dict:
    """validate()'s fields for the gains of `gains_file` on the held-out people, scored by `run`'s objective."""
    engine, space, people, horizon = heldout_engine(run, gains_file, seed, n)
    return validate(engine, space.initial(), people, horizon)


def main(args: list[str]) -> str:
    given = {"--seed": SEED, "--n": N}
    while args[:1] and args[0] in given:
        if len(args) < 2 or not args[1].isdigit():
            raise SystemExit(f"{args[0]} must be followed by a non-negative integer")
        given[args[0]], args = int(args[1]), args[2:]
    seed, n = given["--seed"], given["--n"]
    devices.configure("float64")
    lines = [f"The tuning objective on the {n} held-out people of seed {seed} (training ranges, 20 s, float64, "
             "the adaptive laws on), each set scored by its run's own objective", "",
             "| run | gains | held-out loss | attitude median / CVaR10 (mrad) | position median / CVaR10 (mm) |",
             "|" + " --- |" * 5]
    for arg in args:
        run, _, name = arg.partition(":")
        run, name = Path(run), name or "gains.json"
        v = heldout_loss(run, run / name, seed, n)
        lines.append(f"| {run.name} | {name} | {v['val_loss']:.4f} "
                     f"| {1e3 * v['val_att_p50']:.1f} / {1e3 * v['val_att_cvar10']:.1f} "
                     f"| {1e3 * v['val_pos_p50']:.2f} / {1e3 * v['val_pos_cvar10']:.2f} |")
        print(lines[-1], file=sys.stderr, flush=True)
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(main(sys.argv[1:]), end="")
