"""The tuning run (`tune`): optax steps (or CMA-ES generations) on fresh people from a
training seed stream, validation on a fixed held-out population every k steps, the best
gains on validation kept, the checkpoint saved after every step, and the run's outputs."""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import jax
import numpy as np
import optax

from coopjax import batch
from coopjax import controllers
from coopjax import experiments
import coopjax.gains
from coopjax import montecarlo
from coopjax import outputs, plots, precision
from coopjax import rollout
from coopjax._checks import is_real
from coopjax._xla import compile_seconds
from coopjax.tuning import searchers
from coopjax.tuning.checkpoint import CHECKPOINT, RunState, load_checkpoint, save_checkpoint
from coopjax.tuning.config import (TuneConfig, _ticks, beyond_seed,
                                   initial_controller, training_seed)
from coopjax.tuning.engine import Engine
from coopjax.tuning.programs import margin_penalty_program, margins
from coopjax.tuning.space import GainSpace



def validate(engine: Engine, theta: dict, people: rollout.Scenario, horizon_ticks: int) -> dict:
    """The held-out people's objective and Monte Carlo statistics at θ (forward only)."""
    res = engine.value_and_grad(theta, people, horizon_ticks, grad=False)
    _, n_steady = engine.steady_window(horizon_ticks)
    pos = np.sqrt(res.terms["pos_sq"] / n_steady)
    att = np.sqrt(res.terms["att_sq"] / n_steady)
    out = {"val_loss": res.loss, "val_diverged_share": float(res.diverged.mean())}
    for name, v in (("att", att), ("pos", pos)):
        st = montecarlo.batch_statistics(v, res.diverged)
        out |= {f"val_{name}_p50": float(st["p50"]), f"val_{name}_p95": float(st["p95"]),
                f"val_{name}_cvar10": float(st["cvar"])}
    return out


HISTORY_KEYS = ("step", "loss", "grad_norm", "train_diverged_share", "grad_nonfinite", "person_grad_p50",
                "person_grad_max", "es_best", "es_step_size", "scenario_seconds", "wall_s", "compile_s", "val_loss",
                "val_diverged_share", "val_att_p50", "val_att_p95", "val_att_cvar10", "val_pos_p50", "val_pos_p95",
                "val_pos_cvar10", "val_margin_p50", "val_margin_max", "alpha", "first_var", "zeroth_var",
                "estimator_gap")


def realisable(gains: coopjax.gains.Gains, dt: float) -> bool:
    """Whether every command of the toolkit accepts `gains` (`gains.validate` at the loop's
    period): the best set a run keeps must be one (a search may wander past the bounds)."""
    try:
        coopjax.gains.validate(jax.tree_util.tree_map(np.asarray, gains), dt=dt)
    except ValueError:
        return False
    return True


def tune(config: TuneConfig, out_dir, resume: bool = False, optimizer: optax.GradientTransformation | None = None,
         progress: bool = True, setup: batch.Setup | None = None, ranges: montecarlo.SamplerRanges | None = None,
         stop_after: int | None = None, time_budget_s: float | None = None) -> RunState:
    """Run (or, with `resume`, continue) a tuning run into `out_dir` (see the module
    docstring): after every step the checkpoint is saved; at the end `write_outputs`.
    optimizer: any optax `GradientTransformation` (default `default_optimizer`).
    ranges: the sampler's ranges for training and validation (default `SamplerRanges()`).
    stop_after: stop after this many steps of this call (as a kill would; for tests).
    time_budget_s: stop, with the outputs written, once the run's time after compilation
    (its wall time less the time spent compiling, summed over every resumed call: the
    history's ``wall_s - compile_s``) reaches this many seconds, so that tuners whose
    programs compile for different lengths get the same time to search.  The θ reached
    is validated before the stop (so that the last steps can give the best gains), every
    call makes at least one step, and a later ``resume`` with a larger budget goes on."""
    from tqdm.auto import tqdm

    if time_budget_s is not None and not (is_real(time_budget_s) and math.isfinite(time_budget_s)
                                          and time_budget_s >= 0):  # 0: stop after this call's first step
        raise ValueError(f"time budget (--time-budget) must be a finite number of seconds >= 0, "
                         f"got {time_budget_s!r}")
    out = Path(out_dir)
    ranges = montecarlo.SamplerRanges() if ranges is None else ranges
    dtype = batch.float_dtype(config.dtype)
    controller = initial_controller(config, dtype)  # the run's controller, resolved once
    setup = setup or experiments.paper_setup(experiments.DURATION, dtype, controller,
                                             loop=rollout.LoopConfig(delay_ticks=config.delay_ticks),
                                             backend=config.backend)
    dt = setup.config.controller.dt
    space = gain_space(config, dt, dtype, controller)
    objective = config.objective
    engine = Engine(setup, space, objective, _ticks(config.chunk, dt), config.search.mode, config.group,
                    person_clip=config.search.person_clip)
    margin_term = margin_penalty_program(setup, space, objective) if objective.margin > 0 else None
    horizon, val_horizon = _ticks(config.horizon, dt), _ticks(config.validation.horizon, dt)
    search, val = config.search, config.validation
    window = _ticks(search.window, dt) if search.window else None
    engine.check(horizon, window)  # bad settings are refused before any work
    engine.check(val_horizon)
    theta0 = space.initial()
    searcher = searchers.searcher(config, engine, dt, optimizer, margin_term)
    opt0 = searcher.init(theta0)
    if resume:
        if out.is_dir():  # a missing --resume folder is refused by load_checkpoint, and not created
            outputs.output_dir(out, "--resume")
            outputs.remove_temporaries(out)
        state = load_checkpoint(out, config, theta0, opt0, searcher)
    else:
        if (out / CHECKPOINT).exists():
            raise ValueError(f"--out {out} holds a tuning run already: pass --resume {out} to continue it, "
                             "or name another folder")
        outputs.claim_folder(out, "coopjax tune")  # another command's run, or other files, are refused
        state = RunState(theta0, opt0, 0, theta0, float("inf"), -1, [])
    outputs.write_manifest(out, "coopjax tune", config.to_json(), complete=False)
    outputs.write_json(out / "config.json", config.to_json() | {"n_params": space.size})
    val_people = population(config, val.seed, val.n, ranges, dtype)
    scenario_s = state.history[-1]["scenario_seconds"] if state.history else 0.0
    wall0 = time.perf_counter() - (state.history[-1]["wall_s"] if state.history else 0.0)
    compile0 = compile_seconds() - ((state.history[-1].get("compile_s") or 0.0) if state.history else 0.0)

    bar = tqdm(total=config.steps, initial=state.step, unit="step", desc="tune", disable=not progress)
    done_here = 0
    def out_of_time():  # checked before a step, once this call has made one
        spent = (time.perf_counter() - wall0) - (compile_seconds() - compile0)
        return time_budget_s is not None and done_here > 0 and spent >= time_budget_s

    while state.step <= config.steps:
        k = state.step
        stopping = out_of_time()
        if state.history and state.history[-1]["step"] == k:
            row = state.history.pop()  # θ_k was validated by a run stopped for time: go on from there
        else:
            row = {key: None for key in HISTORY_KEYS} | {"step": k}
        if (k % val.every == 0 or k == config.steps or stopping) and row.get("val_loss") is None:
            v = validate(engine, state.theta, val_people, val_horizon)
            if val.margin:
                radius = margins(setup, space.gains(state.theta), batch.take(val_people, range(val.margin)))
                v |= {"val_margin_p50": float(np.median(radius)), "val_margin_max": float(np.max(radius))}
            scenario_s += val.n * val_horizon * dt
            row |= v
            if v["val_loss"] < state.best_score and realisable(space.gains(state.theta), dt):
                state.best_theta, state.best_score, state.best_step = state.theta, v["val_loss"], k
        if k < config.steps and not stopping:
            people = population(config, training_seed(config.seed, k), config.batch, ranges, dtype)
            state.theta, state.opt_state, fields = searcher.step(state.opt_state, state.theta, people, horizon, k)
            scenario_s += fields.pop("scenarios") * horizon * dt
            row |= fields
        row |= {"scenario_seconds": scenario_s, "wall_s": time.perf_counter() - wall0,
                "compile_s": compile_seconds() - compile0}
        state.history.append(row)
        if not stopping:  # a stop for time validated θ_k and leaves its step to a resume
            state.step = k + 1
        save_checkpoint(out, state, config, searcher)
        if stopping:
            break
        bar.update(1 if k < config.steps else 0)
        bar.set_postfix(loss=row["loss"], val_div=row["val_diverged_share"], grad=row["grad_norm"])
        done_here += 1
        if stop_after is not None and done_here >= stop_after:
            bar.close()
            return state
    bar.close()
    files = write_outputs(out, state, config, space, searcher)
    outputs.write_manifest(out, "coopjax tune", config.to_json(), complete=True,
                           files=[out / CHECKPOINT, out / "config.json", *files])
    return state


def population(config: TuneConfig, seed: int, n: int, ranges: montecarlo.SamplerRanges, dtype) -> rollout.Scenario:
    """n people of `seed`: round(config.beyond_share n) of them past the training ranges
    (`montecarlo.RANGE_PRESETS["beyond"]`, from `beyond_seed(seed)`), after the others (in
    `ranges`).  With no share, the people of `montecarlo.sample_scenarios(seed, n, ranges)`."""
    n_beyond = int(round(config.beyond_share * n))
    parts = [montecarlo.sample_scenarios(seed, n - n_beyond, ranges, dtype=dtype)] if n > n_beyond else []
    if n_beyond:
        parts.append(montecarlo.sample_scenarios(beyond_seed(seed), n_beyond, montecarlo.RANGE_PRESETS["beyond"],
                                                 dtype=dtype))
    return parts[0] if len(parts) == 1 else batch.concatenate(parts)


def gain_space(config: TuneConfig, dt: float, dtype, controller: controllers.Controller | None = None) -> GainSpace:
    """The tuned variable of a run: the gains of its controller (`controller`, else
    `initial_controller(config, dtype)`: its initial gains with the law's numbers) with,
    with config.schedule, a schedule of zero offsets, and how θ maps to them."""
    controller = controller or initial_controller(config, dtype)
    base = controller.gains
    if config.schedule:
        base = coopjax.gains.with_schedule(base, config.schedule)
    return GainSpace(base, dt, tie=config.tie, fixed=config.fixed, law=controller.law)


def write_outputs(out: Path, state: RunState, config: TuneConfig, space: GainSpace,
                  searcher: searchers.Searcher) -> list[Path]:
    """gains.json (best on validation), history.csv, learning_curve.png, summary.md."""
    best = space.gains(state.best_theta)
    coopjax.gains.save_gains(best, out / "gains.json",
                             controller={"allocation": config.variant.allocation, "law": config.variant.law})

    def write_csv(f):
        w = csv.DictWriter(f, fieldnames=HISTORY_KEYS)
        w.writeheader()
        for row in state.history:
            w.writerow({k: ("" if row.get(k) is None else row[k]) for k in HISTORY_KEYS})
    outputs.atomic_write(out / "history.csv", write_csv, binary=False)
    fig = plots.learning_curve(state.history, out / "learning_curve.png")
    outputs.write_text(out / "summary.md", summary_text(state, config, space, searcher) + "\n")
    return [out / "gains.json", out / "history.csv", fig, out / "summary.md"]


def summary_text(state: RunState, config: TuneConfig, space: GainSpace, searcher: searchers.Searcher) -> str:
    """What the run did and what its best gains give on the held-out people."""
    vals = [r for r in state.history if r.get("val_loss") is not None]
    first, best = vals[0], next(r for r in vals if r["step"] == state.best_step)
    s, val, obj = config.search, config.validation, config.objective
    cols = ("val_loss", "val_diverged_share", "val_att_p50", "val_att_p95", "val_att_cvar10", "val_pos_p50",
            "val_pos_p95", "val_pos_cvar10") + (("val_margin_p50", "val_margin_max") if val.margin else ())
    done, last = min(state.step, config.steps), state.history[-1]
    search = searcher.describe(config, state.opt_state)
    lines = [f"# Tuning run ({s.method}): {done} {'' if done == config.steps else f'of {config.steps} '}steps "
             f"from {config.init}", "",
             f"{space.describe()}; {search}, objective "
             f"{obj.aggregate}{f' (alpha {obj.alpha:g})' if obj.aggregate == 'cvar' else ''}, "
             f"{config.dtype} (matrix products at {precision.MATMUL_PRECISION} precision); validation: {val.n} held-out people (seed {val.seed}) over "
             f"{val.horizon:g} s every {val.every} steps.", "",
             "| gains | " + " | ".join(cols) + " |", "|" + " --- |" * (len(cols) + 1),
             "| initial (step 0) | " + " | ".join(f"{first[c]:.4g}" for c in cols) + " |",
             f"| best (step {state.best_step}) | " + " | ".join(f"{best[c]:.4g}" for c in cols) + " |", "",
             f"Simulated scenario-seconds: {last['scenario_seconds']:,.0f}; wall time {last['wall_s']:.0f} s, "
             f"of which {last.get('compile_s') or 0.0:.0f} s compiling.", "", "Best gains (gains.json):", "", "```",
             json.dumps(coopjax.gains.gains_to_dict(space.gains(state.best_theta))), "```"]
    return "\n".join(lines)
