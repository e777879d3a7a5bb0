"""Gain tuning through the closed loop (`coopjax tune`), one file per part:

* `space`: the tuned variable θ (a dict of arrays, one per gain field) and its smooth map
  to `Gains` (`GainSpace`); θ = 0 is the initial gain set, every adaptation Euler factor
  stays inside its bound.
* `programs`: the compiled programs, one chunk of the closed loop over a batch of people,
  forward, with its vector-Jacobian product and with its forward-mode tangents; the
  stability margin.
* `engine`: the loss over a batch of people and its first-order gradient (`Engine`),
  reverse or forward mode, chunk by chunk, with each person's share of the gradient.
* `estimators`: the zeroth-order gradient from antithetic θ perturbations through the
  forward program, and its inverse-variance blend with the first-order one.
* `config`: the run's settings (`TuneConfig`), its optimizer and its people's seeds.
* `checkpoint`: everything a run needs to continue, written atomically after every step.
* `run`: the run itself (`tune`): optimizer steps on fresh people, validation on held-out
  people, the best gains kept, the outputs.
* `es`: the CMA-ES baseline (pycma) on the same θ and objective.
* `searchers`: the gradient and CMA-ES behind one interface (init, step), which `run` drives.
"""

from coopjax.tuning import es
from coopjax.tuning import estimators
from coopjax.tuning import searchers
from coopjax.tuning.searchers import SEARCHERS, EvolutionSearch, GradientSearch, Searcher, searcher
from coopjax.tuning.checkpoint import CHECKPOINT, RunState, load_checkpoint, save_checkpoint
from coopjax.tuning.config import (FLAT, METHODS, PARTS, Search, TuneConfig, Validation, default_optimizer, flat_defaults,
                                   initial_controller, initial_gains, training_seed)
from coopjax.tuning.engine import (CPU_GRAD_GROUP, CPU_JVP_GROUP, MODES, Engine, Result, check_person_clip,
                                   combine_person_gradients, person_shares)
from coopjax.tuning.estimators import ESTIMATORS, Estimate, estimate
from coopjax.tuning.programs import (chunk_forward, chunk_jvp, chunk_vjp, initial_loops, margin_penalty_program,
                                     margin_program, margins)
from coopjax.tuning.run import HISTORY_KEYS, gain_space, summary_text, tune, validate, write_outputs
from coopjax.tuning.space import ADAPTIVE_FIELDS, EULER_BOUND, GainSpace, SpaceSpec, gains_of

__all__ = ["ADAPTIVE_FIELDS", "CHECKPOINT", "CPU_GRAD_GROUP", "CPU_JVP_GROUP", "ESTIMATORS", "EULER_BOUND", "Estimate",
           "FLAT", "HISTORY_KEYS", "METHODS", "MODES", "PARTS", "Search", "Validation", "flat_defaults", "Engine",
           "GainSpace", "Result", "RunState", "SpaceSpec", "TuneConfig", "check_person_clip", "chunk_forward",
           "chunk_jvp", "chunk_vjp", "combine_person_gradients", "default_optimizer", "es", "estimate",
           "estimators", "EvolutionSearch", "GradientSearch", "SEARCHERS", "Searcher", "searcher", "searchers",
           "gain_space", "gains_of", "initial_controller", "initial_gains", "initial_loops", "load_checkpoint",
           "margin_penalty_program", "margin_program", "margins", "person_shares", "save_checkpoint", "summary_text",
           "training_seed", "tune", "validate", "write_outputs"]
