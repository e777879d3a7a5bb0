"""The settings of a tuning run (`TuneConfig`), its optimizer and its people's seeds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import optax

from coopjax import experiments as E
from coopjax import gains as Gn
from coopjax._checks import is_integer, is_real
from coopjax.objective import Objective
from coopjax.tuning import es as ES
from coopjax.tuning import estimators as Est
from coopjax.tuning.engine import MODES, check_person_clip

#: How a run searches: Adam on the gradient, or CMA-ES (`coopjax.tuning.es`) on the values alone.
METHODS = ("gradient", "cmaes")

@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """The settings of a tuning run (saved with it; a resumed run must match them).

    init: "table_i", "sigma_500" or a gains JSON file.  tie, freeze: `GainSpace`.
    batch: people per step.  steps: optimizer steps.  horizon, window, chunk (s): the
    rollout of a step, the truncation window (None: the whole horizon) and the compiled
    chunk.  mode: "reverse" | "forward".  objective, alpha, weights (position, attitude,
    saturation, divergence), margin_weight: `Objective`.
    lr, warmup, clip: Adam with a linear warmup over `warmup` steps, cosine decay to lr/10,
    and `clip_by_global_norm(clip)`.  val_every, val_n, val_horizon (s), val_seed: the
    held-out validation.  seed: the training people's seed stream.  dtype: "float64" or
    "float32".  group: scenarios per program (None: the engine's default).  val_margin: how
    many of the validation people get their stability margin (`coopjax.margin`) at each
    validation (0: none; one Jacobian of the tick per person).  person_clip: each person's
    share of a step's gradient is clipped to this many times the median share's norm
    (`combine_person_gradients`; None: off).  method: "gradient" (Adam on the gradient) or
    "cmaes" (`coopjax.tuning.es`: every generation scores `popsize` candidates, None: pycma's
    default, on the step's `batch` people; es_sigma: its initial step size in θ).
    estimator: the gradient method's estimate (`coopjax.tuning.estimators`): "first"
    (through the rollouts), "zeroth" (zo_pairs antithetic θ perturbations of scale
    zo_scale through the forward program) or "blend" (both, weighted per step).
    windup_weight: the weight (1/N) of the divergence precursor, the RMS error of the
    human-wrench estimate (`Objective.windup`; 0: off).
    diverged_score: how a diverged person is scored (`Objective.diverged`): "constant"
    (ℓ_bound, no share of the gradient) or "approach" (ℓ_bound plus its barrier over the
    ticks it stayed bounded, whose gradient it then adds).
    allocation, law, effort_scale, numbers: the controller variant (`experiments.Variant`;
    numbers {name: value} sets the law's numbers to start from); the law's numbers are tuned
    with the paper's gains (`GainSpace`).  schedule: the knots of a gain schedule of σ, Γ_d and Γ_K over the
    saturation ratio (`laws.schedule.scheduled_gains`), tuned with the gains from zero offsets
    (0: none, or the initial gains' own schedule if they have one).
    beyond_share: the share of every step's people (and of the validation people) drawn past
    the training ranges (`montecarlo.RANGE_PRESETS["beyond"]`), the rest inside them, so that
    the tuned gains must hold on both.  delay_ticks: control ticks between a measurement and
    its torque for every person of the run (`LoopConfig.delay_ticks`).
    """

    init: str = "sigma_500"
    tie: bool = True
    freeze: tuple[str, ...] = ()
    batch: int = 256
    steps: int = 100
    horizon: float = 5.0
    window: float | None = None
    chunk: float = 1.0
    mode: str = "reverse"
    objective: str = "mean"
    alpha: float = 0.1
    weights: tuple[float, float, float, float] = (100.0, 10.0, 1.0, 10.0)
    margin_weight: float = 0.0
    lr: float = 0.05
    warmup: int = 5
    clip: float = 1.0
    val_every: int = 10
    val_n: int = 512
    val_horizon: float = E.DURATION
    val_seed: int = 1_000_003
    seed: int = 0
    dtype: str = "float64"
    group: int | None = None
    val_margin: int = 0
    person_clip: float | None = None
    method: str = "gradient"
    estimator: str = "first"
    diverged_score: str = "constant"
    windup_weight: float = 0.0
    zo_pairs: int = 8
    zo_scale: float = 0.05
    popsize: int | None = None
    es_sigma: float = ES.SIGMA0
    allocation: str = "pinv"
    law: str = "sigma"
    effort_scale: float = 1.0
    numbers: tuple[tuple[str, float], ...] = ()
    schedule: int = 0
    beyond_share: float = 0.0
    delay_ticks: int = 0

    @property
    def variant(self) -> E.Variant:
        """The controller variant of the run (its fields are flat here, so that config.json and a
        refused resume name each one)."""
        return E.Variant(**{f.name: getattr(self, f.name) for f in dataclasses.fields(E.Variant)})

    def __post_init__(self):
        object.__setattr__(self, "numbers", self.variant.numbers)  # refuses unknown names and bad numbers
        checks = [("batch (--batch)", self.batch, 1), ("steps (--steps)", self.steps, 1),
                  ("val_every (--val-every)", self.val_every, 1), ("val_n (--val-n)", self.val_n, 1)]
        if self.group is not None:
            checks.append(("group (--group)", self.group, 1))
        if not (is_integer(self.schedule) and (self.schedule == 0 or self.schedule >= 2)):
            raise ValueError(f"schedule (--schedule) must be 0 (no schedule) or an integer >= 2 (its knots), "
                             f"got {self.schedule!r}")
        if not (is_real(self.beyond_share) and 0.0 <= self.beyond_share <= 1.0):
            raise ValueError(f"beyond_share (--beyond-share) must be a number in [0, 1], got {self.beyond_share!r}")
        checks.append(("delay_ticks (--delay-ticks)", self.delay_ticks, 0))
        for name, value, low in checks:
            if not (is_integer(value) and value >= low):
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        for name in ("horizon", "chunk", "val_horizon"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} (--{name.replace('_', '-')}) must be a positive number of seconds, got {v}")
        if self.window is not None and not (math.isfinite(self.window) and self.window > 0):
            raise ValueError(f"window (--window) must be a positive number of seconds, got {self.window}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr (--lr) must be > 0, got {self.lr}")
        if not self.clip > 0:
            raise ValueError(f"clip (--clip) must be > 0, got {self.clip}")
        check_person_clip(self.person_clip)
        if self.warmup < 0:
            raise ValueError(f"warmup (--warmup) must be >= 0, got {self.warmup}")
        if self.mode not in MODES:
            raise ValueError(f"mode (--mode) must be one of {MODES}, got {self.mode!r}")
        if self.method not in METHODS:
            raise ValueError(f"method (--method) must be one of {METHODS}, got {self.method!r}")
        if self.method == "cmaes" and self.margin_weight:
            raise ValueError("margin_weight (--margin-weight) is a term of the gradient method; "
                             "it is not offered with --method cmaes")
        ES.check_settings(self.es_sigma, self.popsize)
        Est.check_settings(self.estimator, self.zo_pairs, self.zo_scale)
        if self.method == "cmaes" and self.estimator != "first":
            raise ValueError(f"estimator (--estimator) {self.estimator!r} is a setting of the gradient method; "
                             "it is not offered with --method cmaes")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype!r}")
        if not (isinstance(self.val_margin, (int, np.integer)) and 0 <= self.val_margin <= self.val_n):
            raise ValueError(f"val_margin (--val-margin) must be an integer in [0, val_n = {self.val_n}], "
                             f"got {self.val_margin!r}")
        for name in ("seed", "val_seed"):
            if not 0 <= getattr(self, name) < 2**32:
                raise ValueError(f"{name} (--{name.replace('_', '-')}) must be in [0, 2^32), got {getattr(self, name)}")
        self.make_objective()  # validates objective and alpha

    def make_objective(self) -> Objective:
        p, a, s, d = self.weights
        return Objective(position=p, attitude=a, saturation=s, divergence=d, aggregate=self.objective, alpha=self.alpha,
                         margin=self.margin_weight, diverged=self.diverged_score, windup=self.windup_weight)

    def to_json(self) -> dict:
        out = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}
        return out | {"numbers": dict(self.numbers)}

    @staticmethod
    def migrate_json(saved: dict) -> dict:
        """A run's saved settings in today's form: the laws' numbers of runs written before
        they moved under "numbers" (flat keys r_on, d_max, k_max, proj_tol, None where unset)."""
        saved = dict(saved)
        numbers = dict(saved.pop("numbers", {}) or {})
        for key in OLD_NUMBER_KEYS:
            value = saved.pop(key, None)
            if value is not None:
                numbers[key] = value
        return saved | {"numbers": numbers}


#: The laws' numbers that runs written before `TuneConfig.numbers` kept as flat settings.
OLD_NUMBER_KEYS = ("r_on", "d_max", "k_max", "proj_tol")


def default_optimizer(config: TuneConfig) -> optax.GradientTransformation:
    """Adam with warmup and cosine decay, after clipping the gradient's global norm."""
    warmup = min(max(config.warmup, 1), config.steps)
    schedule = optax.warmup_cosine_decay_schedule(0.0, config.lr, warmup, max(config.steps, warmup + 1),
                                                  end_value=config.lr / 10)
    return optax.chain(optax.clip_by_global_norm(config.clip), optax.adam(schedule))


def training_seed(seed: int, step: int) -> int:
    """The seed of the people of training step `step` (a stream independent of `val_seed`)."""
    return int(np.random.SeedSequence([seed, step, 0x7475]).generate_state(1, np.uint32)[0])


def beyond_seed(seed: int) -> int:
    """The seed of the people past the training ranges drawn beside those of `seed`."""
    return int(np.random.SeedSequence([seed, 0x6279]).generate_state(1, np.uint32)[0])


def directions_seed(seed: int, step: int) -> int:
    """The seed of the zeroth-order directions of training step `step`."""
    return int(np.random.SeedSequence([seed, step, 0x7a6f]).generate_state(1, np.uint32)[0])


def _ticks(seconds: float, dt: float) -> int:
    return max(1, round(seconds / dt))


def initial_gains(init: str, dtype) -> Gn.Gains:
    """--init: a gain set by name (`experiments.gain_names`) or a gains JSON file (two arms)."""
    try:
        return E.named_gains(init, dtype)
    except ValueError as err:
        if "--gains must be one of" in str(err):
            raise ValueError(f"--init must be one of {E.gain_names()} or a gains .json file, "
                             f"got {init!r}") from None
        raise
