"""The settings of a tuning run (`TuneConfig`), its optimizer and its people's seeds."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import typing

import numpy as np
import optax

from coopjax import backends
from coopjax import controllers
from coopjax import experiments
from coopjax import gains
from coopjax import laws
from coopjax._checks import is_integer, is_real
from coopjax.objective import Objective
from coopjax.tuning import es
from coopjax.tuning import estimators
from coopjax.tuning.engine import CPU_GRAD_GROUP, CPU_JVP_GROUP, MODES, check_person_clip

#: How a run searches: Adam on the gradient, or CMA-ES (`coopjax.tuning.es`) on the values alone.
METHODS = ("gradient", "cmaes")


@dataclasses.dataclass(frozen=True)
class Search:
    """How a run moves θ.

    method: "gradient" (Adam on a gradient estimate) or "cmaes" (`coopjax.tuning.es`, on the
    values alone).  The gradient method: estimator (`coopjax.tuning.estimators`): "first"
    (through the rollouts, in `mode` "reverse" | "forward", truncated to windows of `window`
    s, None: the whole horizon), "zeroth" (zo_pairs antithetic θ perturbations of scale
    zo_scale through the forward program) or "blend" (both, weighted per step); lr, warmup,
    clip: Adam with a linear warmup over `warmup` steps, cosine decay to lr/10, and
    `clip_by_global_norm(clip)`; person_clip: each person's share of a step's gradient is
    clipped to this many times the median share's norm (`combine_person_gradients`; None:
    off).  CMA-ES: popsize candidates per generation (None: pycma's default), scored on the
    step's people; es_sigma: its initial step size in θ.
    """

    method: str = "gradient"
    estimator: str = "first"
    mode: str = "reverse"
    window: float | None = None
    lr: float = 0.05
    warmup: int = 5
    clip: float = 1.0
    person_clip: float | None = None
    zo_pairs: int = 8
    zo_scale: float = 0.05
    popsize: int | None = None
    es_sigma: float = es.SIGMA0

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method (--method) must be one of {METHODS}, got {self.method!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode (--mode) must be one of {MODES}, got {self.mode!r}")
        if self.window is not None and not (is_real(self.window) and math.isfinite(self.window) and self.window > 0):
            raise ValueError(f"window (--window) must be a positive number of seconds, got {self.window}")
        if not (is_real(self.lr) and math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr (--lr) must be > 0, got {self.lr}")
        if not (is_integer(self.warmup) and self.warmup >= 0):
            raise ValueError(f"warmup (--warmup) must be an integer >= 0, got {self.warmup!r}")
        if not (is_real(self.clip) and self.clip > 0):
            raise ValueError(f"clip (--clip) must be > 0, got {self.clip}")
        check_person_clip(self.person_clip)
        es.check_settings(self.es_sigma, self.popsize)
        estimators.check_settings(self.estimator, self.zo_pairs, self.zo_scale)
        if self.method == "cmaes" and self.estimator != "first":
            raise ValueError(f"estimator (--estimator) {self.estimator!r} is a setting of the gradient method; "
                             "it is not offered with --method cmaes")


@dataclasses.dataclass(frozen=True)
class Validation:
    """The held-out validation of a run: every `every` steps (and at the last), `n` people of
    `seed` (the training mix of the run) over `horizon` s; `margin` of them (the first) get
    their stability margin (`coopjax.margin`, one Jacobian of the tick per person; 0: none)."""

    every: int = 10
    n: int = 512
    horizon: float = experiments.DURATION
    seed: int = 1_000_003
    margin: int = 0

    def __post_init__(self):
        for name, low in (("every", 1), ("n", 1)):
            if not (is_integer(getattr(self, name)) and getattr(self, name) >= low):
                raise ValueError(f"val_{name} (--val-{name}) must be an integer >= {low}, got {getattr(self, name)!r}")
        if not (is_real(self.horizon) and math.isfinite(self.horizon) and self.horizon > 0):
            raise ValueError(f"val_horizon (--val-horizon) must be a positive number of seconds, got {self.horizon}")
        if not (is_integer(self.seed) and 0 <= self.seed < 2**32):
            raise ValueError(f"val_seed (--val-seed) must be in [0, 2^32), got {self.seed}")
        if not (is_integer(self.margin) and 0 <= self.margin <= self.n):
            raise ValueError(f"val_margin (--val-margin) must be an integer in [0, val_n = {self.n}], "
                             f"got {self.margin!r}")


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """The settings of a tuning run (saved with it as config.json; a resumed run must match them).

    What is tuned: init ("table_i", "sigma_500", "robust" or a gains JSON file), tie, fixed
    (`GainSpace`; the law's numbers are tuned with the paper's gains), schedule (the knots of
    a gain schedule of σ, Γ_d and Γ_K over the saturation ratio,
    `laws.schedule.scheduled_gains`, tuned from zero offsets; 0: none, or the initial gains'
    own schedule if they have one).  The training: steps; each step `batch` fresh people of
    the stream `seed` over `horizon` s, compiled in chunks of `chunk` s, `beyond_share` of
    them (and of the validation people) drawn past the training ranges
    (`montecarlo.RANGE_PRESETS["beyond"]`), every person with `delay_ticks` control ticks
    between a measurement and its torque (`LoopConfig.delay_ticks`); dtype "float64" or
    "float32"; group: scenarios per program (None: the engine's default); backend: what
    steps the physics (`coopjax.backends`; "warp" gives no derivatives, so only CMA-ES runs
    on it).
    variant: the controller's choice (`controllers.Choice`: allocation, law, effort scale and
    the law's numbers to start from; config.json's "variant" record), resolved once with
    `init` (`initial_controller`).  objective: the loss (`Objective`).  search: how θ moves (`Search`).
    validation: `Validation`.

    Built from the flags (or an earlier version's flat config.json) by `from_flat`, whose
    names are the flags' (`FLAT`).
    """

    init: str = "sigma_500"
    tie: bool = True
    fixed: tuple[str, ...] = ()
    schedule: int = 0
    steps: int = 100
    batch: int = 256
    horizon: float = 5.0
    chunk: float = 1.0
    seed: int = 0
    beyond_share: float = 0.0
    delay_ticks: int = 0
    dtype: str = "float64"
    group: int | None = None
    backend: str = "jax"
    variant: controllers.Choice = controllers.Choice()
    objective: Objective = Objective()
    search: Search = Search()
    validation: Validation = Validation()

    def __post_init__(self):
        for name, kind in zip(PARTS, (controllers.Choice, Objective, Search, Validation)):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"TuneConfig.{name} must be a {kind.__name__}, got {type(getattr(self, name)).__name__}")
        checks = [("batch (--batch)", self.batch, 1), ("steps (--steps)", self.steps, 1),
                  ("delay_ticks (--delay-ticks)", self.delay_ticks, 0)]
        if self.group is not None:
            checks.append(("group (--group)", self.group, 1))
        for name, value, low in checks:
            if not (is_integer(value) and value >= low):
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if not (is_integer(self.schedule) and (self.schedule == 0 or self.schedule >= 2)):
            raise ValueError(f"schedule (--schedule) must be 0 (no schedule) or an integer >= 2 (its knots), "
                             f"got {self.schedule!r}")
        if not (is_real(self.beyond_share) and 0.0 <= self.beyond_share <= 1.0):
            raise ValueError(f"beyond_share (--beyond-share) must be a number in [0, 1], got {self.beyond_share!r}")
        for name in ("horizon", "chunk"):
            v = getattr(self, name)
            if not (is_real(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} (--{name}) must be a positive number of seconds, got {v}")
        if not (is_integer(self.seed) and 0 <= self.seed < 2**32):
            raise ValueError(f"seed (--seed) must be in [0, 2^32), got {self.seed}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype!r}")
        backends.check_backend(self.backend)
        if self.backend != "jax" and self.search.method != "cmaes":
            raise ValueError(f"backend (--backend) {self.backend} gives no derivatives, and the {self.search.method} "
                             "method needs them: use --backend jax, or --method cmaes (values only)")
        if self.backend != "jax" and self.validation.margin:
            raise ValueError(f"val_margin (--val-margin) linearises the closed loop, which backend (--backend) "
                             f"{self.backend} cannot differentiate: use --backend jax or --val-margin 0")
        if self.search.method == "cmaes" and self.objective.margin:
            raise ValueError("margin_weight (--margin-weight) is a term of the gradient method; "
                             "it is not offered with --method cmaes")

    def to_json(self) -> dict:
        """The settings as config.json holds them: the run's own, then one object per part."""
        top = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
               if f.name not in PARTS}
        return ({k: list(v) if isinstance(v, tuple) else v for k, v in top.items()}
                | {"variant": self.variant.to_json() | {"numbers": self.variant.overrides},
                   "objective": dataclasses.asdict(self.objective), "search": dataclasses.asdict(self.search),
                   "validation": dataclasses.asdict(self.validation)})

    @classmethod
    def from_json(cls, saved: dict) -> TuneConfig:
        """The settings config.json holds (`to_json`; an earlier version's, `migrate_json`)."""
        saved = cls.migrate_json(saved)
        top = {k: (tuple(v) if k == "fixed" else v) for k, v in saved.items()
               if k not in PARTS and k != "n_params"}  # config.json adds the count of tuned numbers
        return cls(**top, variant=controllers.Choice.from_json(saved.get("variant", {})),
                   objective=Objective(**saved.get("objective", {})), search=Search(**saved.get("search", {})),
                   validation=Validation(**saved.get("validation", {})))

    @classmethod
    def from_flat(cls, **flat) -> TuneConfig:
        """The settings named as the flags name them (`FLAT`: lr, val_every, objective for the
        aggregate, margin_weight, ...; allocation, law, effort_scale and numbers for the
        variant, or variant= a `controllers.Choice`; weights= the four objective weights)."""
        top, parts = _split_flat(flat)
        unknown = sorted(set(top) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"unknown tuning setting(s) {unknown}; the settings are "
                             f"{sorted(set(flat_defaults()) - set(PARTS))}, weights and the laws' numbers")
        if "variant" not in top:
            top["variant"] = controllers.Choice.from_json(parts["variant"])
        elif parts["variant"]:
            raise ValueError(f"from_flat: give variant= or its fields {sorted(parts['variant'])}, not both")
        return cls(**top, objective=Objective(**parts["objective"]), search=Search(**parts["search"]),
                   validation=Validation(**parts["validation"]))

    @staticmethod
    def migrate_json(saved: dict) -> dict:
        """A run's saved settings in today's form (`to_json`) from an earlier version's: the
        flat form, with the laws' numbers under "numbers" or, before that, as flat keys
        (r_on, d_max, k_max, proj_tol; None where unset); `fixed` under its earlier name
        "freeze" (either form).  Every saved setting is read through here (`from_json`, and
        the checkpoint `--resume` compares)."""
        saved = {("fixed" if k == "freeze" else k): v for k, v in saved.items()}
        if any(k in saved for k in ("search", "validation")):
            return dict(saved)
        flat = dict(saved)
        numbers = dict(flat.pop("numbers", {}) or {})
        for key in OLD_NUMBER_KEYS:
            value = flat.pop(key, None)
            if value is not None:
                numbers[key] = value
        top, parts = _split_flat(flat | {"numbers": numbers})
        default = TuneConfig().to_json()
        return ({k: v for k, v in default.items() if k not in PARTS} | top
                | {part: default[part] | values for part, values in parts.items()})


#: The flat names of the settings that live in a part of `TuneConfig` (the flags' names, and
#: the keys of config.json before the settings nested): flat name -> (part, field).
FLAT = ({name: ("variant", name) for name in ("allocation", "law", "effort_scale", "numbers")}
        | {"objective": ("objective", "aggregate"), "alpha": ("objective", "alpha"),
           "margin_weight": ("objective", "margin"), "diverged_score": ("objective", "diverged"),
           "windup_weight": ("objective", "windup")}
        | {f"{name}_weight": ("objective", name) for name in ("position", "attitude", "saturation", "divergence")}
        | {f.name: ("search", f.name) for f in dataclasses.fields(Search)}
        | {f"val_{f.name}": ("validation", f.name) for f in dataclasses.fields(Validation)})

#: The parts of `TuneConfig`, each a settings object of its own.
PARTS = ("variant", "objective", "search", "validation")


def flat_defaults() -> dict:
    """Every setting's default by its flat name (`FLAT`; the flags' defaults), read from the
    fields' declarations."""
    kinds = dict(zip(PARTS, (controllers.Choice, Objective, Search, Validation)))
    fields = {part: {f.name: f.default for f in dataclasses.fields(kind)} for part, kind in kinds.items()}
    top = {f.name: f.default for f in dataclasses.fields(TuneConfig) if f.name not in PARTS}
    return top | {flat: fields[part].get(field) for flat, (part, field) in FLAT.items()}


#: What each setting that `coopjax tune` has a flag for means, by its flat name (`FLAT`; the
#: flag is --NAME with dashes): the flag's help, in one place.  The flag's type and default come
#: from the setting's field (`flag_settings`); the help shows the default where it says
#: {default}, else at its end.  A setting whose default is None says here what None does.
HELP = {
    # the run's own (`TuneConfig`)
    "init": "initial gains: table_i, sigma_500, robust or a gains .json file (a file's recorded allocation and law "
            "too, unless flags set them)",
    "tie": "one scalar per block and axis group, or every entry (--no-tie)",
    "fixed": "comma-separated gain fields kept at their start values: gamma1, ..., sigma, schedule (default "
             "{default})",
    "schedule": "knots of a gain schedule of sigma, gamma_d, gamma_k over the saturation ratio, tuned with the gains "
                "from zero offsets (default {default}; 0: none; 5 with --no-tie: 126 tuned numbers)",
    "steps": "optimizer steps",
    "batch": "people per step",
    "horizon": "seconds of closed loop per step",
    "chunk": "seconds per compiled chunk",
    "seed": "training people's seed stream",
    "beyond_share": "share of each step's (and the validation's) people drawn past the training ranges (montecarlo "
                    "--ranges beyond), in [0, 1]",
    "delay_ticks": "control ticks of measurement-to-torque delay for every person",
    "group": f"scenarios per compiled program (default: whole batch on a GPU; per CPU device {CPU_GRAD_GROUP} in "
             f"reverse mode, {CPU_JVP_GROUP} in forward mode)",
    # objective (`Objective`)
    "position_weight": "weight (1/m) of the steady position error's RMSE",
    "attitude_weight": "weight (1/rad) of the steady attitude error's RMSE (default {default}; the default weights "
                       "count 1 cm like 0.1 rad)",
    "saturation_weight": "weight (1/(N m)) of the mean torque excess over the limits",
    "divergence_weight": "weight of the divergence barrier",
    "objective": "mean or cvar of the per-person loss",
    "alpha": "CVaR share in (0, 1]",
    "margin_weight": "weight of the stability-margin penalty (default {default}; 0: off; costs a Jacobian per person "
                     "and step)",
    "diverged_score": "how a diverged person is scored: constant (the bound, no gradient) or approach (the bound plus "
                      "its barrier over the ticks it stayed bounded: its gradient counts); default {default}",
    "windup_weight": "weight (1/N) of the divergence precursor: the RMS error of the human-wrench estimate, which "
                     "grows as the adaptive laws wind up (default {default}; 0: off)",
    # search (`Search`)
    "method": "gradient (Adam on the gradient) or cmaes (CMA-ES on the values, the baseline); default {default}",
    "estimator": "the gradient method's estimate: first (through the rollouts), zeroth (antithetic θ perturbations "
                 "through the forward program; sees divergence) or blend (both, weighted per step by their variances); "
                 "default {default}",
    "mode": "reverse or forward mode of the first-order gradient",
    "window": "truncate the gradient to windows of this many seconds (default: the whole horizon)",
    "lr": "peak Adam learning rate",
    "warmup": "warmup steps",
    "clip": "gradient global-norm clip",
    "person_clip": "clip each person's share of the gradient to K times the median share's norm (default: off)",
    "zo_pairs": "antithetic pairs of the zeroth-order estimate",
    "zo_scale": "the zeroth-order perturbations' scale in θ (default {default}; log-gain units)",
    "popsize": "CMA-ES candidates per generation (default: pycma's 4 + 3 ln P)",
    "es_sigma": "CMA-ES initial step size in θ (default {default}; log-gain units: s scales a gain by e^s)",
    # validation (`Validation`)
    "val_every": "validate every k steps",
    "val_n": "held-out validation people",
    "val_horizon": "seconds of each validation run",
    "val_seed": "validation people's seed",
    "val_margin": "validation people whose stability margin is computed at each validation (default {default}; "
                  "0: none)",
}

#: The settings whose flag takes one of a few names, and the flags' placeholders that `HELP` names.
CHOICES = {"method": METHODS, "estimator": estimators.ESTIMATORS, "mode": MODES}
METAVARS = {"person_clip": "K"}

#: The run's own settings that `coopjax tune` sets through flags of other names: --f32 (dtype)
#: and --backend (backend, with its auto); the variant's part has the controller's flags.
NOT_FLAGS = ("dtype", "backend", "variant")


def flag_settings() -> dict[str, tuple[str | None, type, object]]:
    """Every setting `coopjax tune` has a flag of its own name for, by flat name (`FLAT`; the
    run's own first, then objective, search and validation in their fields' order): (its part
    or None, its type, its default), read from the field's declaration (a type ``X | None``
    as X).  An Objective field without a flat name (barrier_onset, ...) has no flag."""
    flat_of = {where: name for name, where in FLAT.items()}
    settings = {}
    for part, kind in ((None, TuneConfig), ("objective", Objective), ("search", Search), ("validation", Validation)):
        hints = typing.get_type_hints(kind)
        for f in dataclasses.fields(kind):
            name = f.name if part is None else flat_of.get((part, f.name))
            if name is None or name in NOT_FLAGS or (part is None and name in PARTS):
                continue
            hint = hints[f.name]
            if type(None) in typing.get_args(hint):
                hint = next(t for t in typing.get_args(hint) if t is not type(None))
            settings[name] = (part, hint, f.default)
    return settings


def _split_flat(flat: dict) -> tuple[dict, dict]:
    """Flat settings (`FLAT`'s names, weights= the objective's four weights) as the run's own
    and {part: {field: value}}."""
    top, parts = {}, {part: {} for part in PARTS}
    for key, value in flat.items():
        if key in FLAT:
            part, field = FLAT[key]
            parts[part][field] = value
        elif key == "weights":
            parts["objective"] |= dict(zip(("position", "attitude", "saturation", "divergence"), value))
        elif key in laws.all_numbers():
            parts["variant"]["numbers"] = dict(parts["variant"].get("numbers", {})) | {key: value}
        else:
            top[key] = value
    return top, parts


#: The laws' numbers that runs written before the "variant" record's numbers kept as flat settings.
OLD_NUMBER_KEYS = ("r_on", "d_max", "k_max", "proj_tol")


def default_optimizer(config: TuneConfig) -> optax.GradientTransformation:
    """Adam with warmup and cosine decay, after clipping the gradient's global norm."""
    search = config.search
    warmup = min(max(search.warmup, 1), config.steps)
    schedule = optax.warmup_cosine_decay_schedule(0.0, search.lr, warmup, max(config.steps, warmup + 1),
                                                  end_value=search.lr / 10)
    return optax.chain(optax.clip_by_global_norm(search.clip), optax.adam(schedule))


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


def initial_gains(init: str, dtype) -> gains.Gains:
    """--init: a gain set by name (`controllers.gain_names`) or a gains JSON file (two arms)."""
    with _init_errors(init):
        return controllers.named_gains(init, dtype)


def initial_controller(config: TuneConfig, dtype) -> controllers.Controller:
    """The run's controller: its choice (`TuneConfig.variant`) resolved once with its
    initial gains (`TuneConfig.init`), in precision `dtype` (`controllers.resolve`: the
    law's numbers in the gains)."""
    with _init_errors(config.init):
        return config.variant.resolve(config.init, dtype)


@contextlib.contextmanager
def _init_errors(init: str):
    """A gain set's name refused as --gains refuses it, refused as --init."""
    try:
        yield
    except ValueError as err:
        if "--gains must be one of" in str(err):
            raise ValueError(f"--init must be one of {controllers.gain_names()} or a gains .json file, "
                             f"got {init!r}") from None
        raise
