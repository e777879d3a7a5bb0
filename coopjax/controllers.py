"""The controller that runs, described once: `Controller` (the tick's configuration, the
complete gains, the effort scale and the name of the gain set it came from), made by one
function, `resolve`, from a gain set's name or file (or a `Gains`) and the flags of every
command that runs the closed loop (``--allocation``, ``--law``, ``--effort-scale`` and the
laws' numbers, e.g. ``--r-on``).  Resolved once, where a command or a library entry point
starts; after that only the `Controller` travels (`experiments.paper_setup`, the Monte
Carlo, the bench, the tuner, the export, the renderer).

The gain sets by name live here too: the paper's (`gain_sets`: Table I, and Table I with
σ = 500) and the tuned ones the package ships (`SHIPPED_GAINS`), each gains file recording
the allocation and the law it is for.  `Choice` is the flags' choice before it is resolved
(allocation, law, effort scale and the numbers the flags set): what a tuning run's
config.json keeps as its "variant" record.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import coopjax.gains
from coopjax import laws
from coopjax import rollout
from coopjax.gains import Gains, load_gains, table_i
from coopjax.scene import check_effort_scale
from coopjax.tick_types import ControllerConfig


def gain_sets(dtype=None) -> dict[str, Gains]:
    """The gains the main job runs: Table I as printed, and Table I with σ = 500.

    With σ = 200 the quasi-static estimate d̂ ≈ -h/σ turns the adaptive law into extra
    feedback on z2 through (J_H J_H^T)^-1 G_H^T M^-1 (up to 35 s^-1 at the grasp posture);
    in the simulated plant this loses stability under the disturbing person (README).
    σ = 500 lowers that gain 2.5x and keeps forward Euler of the leakage stable
    (Γσ dt = 0.75 < 2), like the paper's "empirical trade-off value for the adaptive
    parameters"."""
    base = table_i(2, dtype=dtype)
    return {"table_i": base,
            "sigma_500": dataclasses.replace(base, sigma=jnp.asarray(500.0, dtype=base.sigma.dtype))}


#: The tuned controllers the package ships, each one gains file with the allocation and the
#: law it is for (`coopjax.gains.save_gains`): "robust", the torque-weighted allocation with
#: the yielding law (the freeze law, and translation gains that yield to sustained
#: saturation), tuned to hold inside and past the training ranges (docs/saturation.md).
SHIPPED_GAINS = {"robust": Path(__file__).parent / "gainsets" / "robust.json"}


#: The names of `gain_sets` (so that a name is checked without building the gains).
PAPER_GAIN_SETS = ("sigma_500", "table_i")


def gain_names() -> list[str]:
    """Every name `--gains` takes besides a file: the paper's sets and the shipped ones."""
    return list(PAPER_GAIN_SETS) + sorted(SHIPPED_GAINS)


def gains_file(value: str) -> Path:
    """The gains file of a shipped set's name or of a .json path, or the error naming the
    names --gains takes."""
    if value in SHIPPED_GAINS:
        return SHIPPED_GAINS[value]
    if Path(value).suffix == ".json":
        return Path(value)
    raise ValueError(f"--gains must be one of {gain_names()} or a gains .json file, got {value!r}")


def named_gains(value: str, dtype=None) -> Gains:
    """A gain set by name (`gain_sets`, `SHIPPED_GAINS`), or a gains JSON file
    (`coopjax.gains.load_gains`), as it is written (the law's numbers it carries, if any)."""
    if value in PAPER_GAIN_SETS:
        return gain_sets(dtype)[value]
    return load_gains(gains_file(value), n_arms=2, dtype=dtype)


def recorded_controller(value: str) -> dict[str, str]:
    """The allocation and law a gain set is for: {} for the paper's sets, what a gains file
    records (`coopjax.gains.load_controller`) otherwise."""
    if value in PAPER_GAIN_SETS:
        return {}
    path = gains_file(value)
    record = coopjax.gains.load_controller(path)
    try:
        Choice.from_json(record)
    except ValueError as err:
        raise ValueError(f"gains file {path}: {coopjax.gains.CONTROLLER_KEY}: {err}") from None
    return record


#: The settings of `ControllerConfig` besides the two choices (the period and the guards).
CONFIG_FIELDS = tuple(f.name for f in dataclasses.fields(ControllerConfig) if f.name not in ("allocation", "law"))


@dataclasses.dataclass(frozen=True)
class Choice:
    """The controller the flags choose, before it is resolved against a gain set: the
    allocation, the adaptive law, the effort scale (the effort limits times this; 10: the
    unsaturated reference) and the law's numbers the flags set ({name: value}, kept as
    sorted (name, value) pairs; the gains' own, or the law's defaults, otherwise).  What a
    tuning run keeps as its "variant" record (`to_json` and its numbers).  Checked when
    built, naming the flag: an unknown allocation or law, an effort scale out of range, a
    number the law does not read."""

    allocation: str = "pinv"
    law: str = "sigma"
    effort_scale: float = 1.0
    numbers: tuple[tuple[str, float], ...] = ()

    def __post_init__(self):
        ControllerConfig(allocation=self.allocation, law=self.law)  # refuse unknown names, listing the registered ones
        object.__setattr__(self, "effort_scale", check_effort_scale(self.effort_scale))
        checked = laws.get(self.law).check_numbers(dict(self.numbers))  # a dict or (name, value) pairs
        object.__setattr__(self, "numbers", tuple(sorted(checked.items())))

    @property
    def overrides(self) -> dict[str, float]:
        """{name: value} the law's numbers this choice sets."""
        return dict(self.numbers)

    def to_json(self) -> dict:
        """allocation, law, effort_scale (as `Controller.to_json` writes them)."""
        return {"allocation": self.allocation, "law": self.law, "effort_scale": self.effort_scale}

    @classmethod
    def from_json(cls, record: dict) -> Choice:
        """The choice a record names ({allocation, law, effort_scale, numbers}, any left out
        at its default; other keys are not read)."""
        return cls(**{k: record[k] for k in ("allocation", "law", "effort_scale", "numbers") if k in record})

    def resolve(self, gains: str | Gains = "sigma_500", dtype=None, **config_fields) -> Controller:
        """The controller of this choice running `gains` (`resolve`, with this choice's
        allocation and law over what a gains file records)."""
        return resolve(gains, allocation=self.allocation, law=self.law, effort_scale=self.effort_scale,
                       numbers=self.overrides, dtype=dtype, **config_fields)


def choice_for(gains: str, **given) -> Choice:
    """The choice that runs gain set `gains`: the allocation and law its file records, unless
    `given` (the flags a user passed, None where not passed) sets them; the rest of `given`
    (effort scale, the laws' numbers) as given.  Checked without building any array (a
    command refuses a bad flag before it starts JAX)."""
    given = {k: v for k, v in given.items() if v is not None}
    return Choice.from_json(recorded_controller(gains) | given)


@dataclasses.dataclass(frozen=True, eq=False)
class Controller:
    """The controller that runs (made by `resolve`).

    config: the tick's configuration (`ControllerConfig`: the allocation, the adaptive law,
    the period dt and the singularity guards).  gains: complete (`laws.AdaptiveLaw.complete`):
    ``gains.law`` holds the law's numbers, every one and only those, the only copy of them.
    effort_scale: the robot actuators' effort limits times this (10: the unsaturated
    reference).  source: the gain set's name or file the gains came from (what outputs
    record as "gains")."""

    config: ControllerConfig
    gains: Gains
    effort_scale: float = 1.0
    source: str = "given"

    def __post_init__(self):
        if not isinstance(self.config, ControllerConfig):
            raise ValueError(f"Controller.config must be a ControllerConfig, got {type(self.config).__name__}")
        if not isinstance(self.gains, Gains):
            raise ValueError(f"Controller.gains must be a Gains, got {type(self.gains).__name__}")
        object.__setattr__(self, "effort_scale", check_effort_scale(self.effort_scale))
        reads = sorted(n.name for n in laws.get(self.law).numbers)
        if sorted(self.gains.law) != reads:
            raise ValueError(f"Controller.gains must carry the {self.law} law's numbers {reads}, got "
                             f"{sorted(self.gains.law)} (controllers.resolve completes them)")

    @property
    def allocation(self) -> str:
        return self.config.allocation

    @property
    def law(self) -> str:
        return self.config.law

    @property
    def numbers(self) -> dict[str, float]:
        """{name: value} the law's numbers, read from ``gains.law``."""
        return {k: float(np.asarray(v)) for k, v in sorted(self.gains.law.items())}

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(self.gains.sigma.dtype)

    def astype(self, dtype) -> Controller:
        """This controller with its gains in precision `dtype` (itself where they are)."""
        if np.dtype(dtype) == self.dtype:
            return self
        return dataclasses.replace(self, gains=_cast(self.gains, dtype))

    def loop_config(self, loop: rollout.LoopConfig | None = None) -> rollout.LoopConfig:
        """`loop` (default `LoopConfig()`) running this controller's configuration."""
        return dataclasses.replace(loop or rollout.LoopConfig(), controller=self.config)

    def to_json(self) -> dict:
        """What every output records: allocation, law, effort_scale, and the configuration's
        other settings where they are not the defaults (the numbers are in the gains each
        output records)."""
        default = ControllerConfig()
        other = {name: getattr(self.config, name) for name in CONFIG_FIELDS
                 if getattr(self.config, name) != getattr(default, name)}
        return {"allocation": self.allocation, "law": self.law, "effort_scale": self.effort_scale} | other

    @property
    def label(self) -> str:
        """"paper", or the allocation, law and effort scale where they are not the paper's."""
        return label_of(self.to_json())

    def portable(self) -> dict:
        """A JSON record that `from_portable` rebuilds this controller from in another process
        (in any precision): `to_json`, the gains' values and the source."""
        return self.to_json() | {"gains": coopjax.gains.gains_to_dict(self.gains), "source": self.source}


def _cast(gains: Gains, dtype) -> Gains:
    """`gains` with every array in precision `dtype`."""
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a, np.dtype(dtype)), gains)


def label_of(record: dict) -> str:
    """`Controller.label` of a record of `Controller.to_json` (an output's)."""
    allocation, law = record.get("allocation", "pinv"), record.get("law", "sigma")
    effort_scale = record.get("effort_scale", 1.0)
    parts = [p for p in (allocation if allocation != "pinv" else "", law if law != "sigma" else "",
                         f"effort_x{effort_scale:g}" if effort_scale != 1.0 else "") if p]
    return "_".join(parts) or "paper"


def is_paper(record: dict) -> bool:
    """Whether a record of `Controller.to_json` (an output's; one without it ran the paper's
    controller) names the paper's controller: f = G^+ u_L, the law (10), the arms' own effort
    limits and the default configuration."""
    default = ControllerConfig()
    return (Choice.from_json({k: v for k, v in record.items() if k != "numbers"}) == Choice()
            and all(record.get(name, getattr(default, name)) == getattr(default, name) for name in CONFIG_FIELDS))


def resolve(gains: str | Gains = "sigma_500", *, allocation: str | None = None, law: str | None = None,
            effort_scale: float | None = None, numbers: dict | None = None, dtype=None, source: str | None = None,
            **config_fields) -> Controller:
    """The controller that runs `gains`: a gain set by name or file (`named_gains`, in
    precision `dtype`; a file's recorded allocation and law, unless `allocation` / `law`
    give them, `recorded_controller`), or a `Gains` (in `dtype` where given; `source` names
    it, default "given").  The law's numbers are applied once into the gains
    (`laws.AdaptiveLaw.complete`): `numbers`' ({name: value}), else the gains' own, else the
    law's defaults.  config_fields: the rest of `ControllerConfig` (dt, min_cos_pitch,
    min_singular_value).  Checked as the flags are, naming the flag."""
    if isinstance(gains, Gains):
        record, base, name = {}, gains, source or "given"
        if dtype is not None:
            base = _cast(base, dtype)
    else:
        record, name = recorded_controller(gains), source or gains
        base = None
    given = {k: v for k, v in (("allocation", allocation), ("law", law), ("effort_scale", effort_scale),
                               ("numbers", numbers)) if v is not None}
    merged = record | given
    config = ControllerConfig(allocation=merged.get("allocation", "pinv"), law=merged.get("law", "sigma"),
                              **config_fields)
    choice = Choice.from_json(merged)
    if base is None:
        base = named_gains(gains, dtype)
    complete = laws.get(choice.law).complete(base, choice.overrides)
    return Controller(config, complete, choice.effort_scale, name)


def from_record(gains: str | Gains, record: dict, dtype=None, source: str | None = None) -> Controller:
    """The controller a record names (`Controller.to_json`, an output's: allocation, law,
    effort_scale and the configuration's other settings; "numbers" too, where given) running
    `gains` (`resolve`, the record's allocation and law over a file's)."""
    keys = ("allocation", "law", "effort_scale", "numbers") + CONFIG_FIELDS
    picked = {k: record[k] for k in keys if k in record}
    if not isinstance(gains, Gains):
        picked = {"allocation": "pinv", "law": "sigma"} | picked  # the record's own, not a file's
    return resolve(gains, dtype=dtype, source=source, **picked)


def from_portable(record: dict, dtype=None) -> Controller:
    """The controller of a `Controller.portable` record, its gains in precision `dtype`."""
    gains = coopjax.gains.gains_from_dict(record["gains"], n_arms=2, dtype=dtype)
    rest = {k: v for k, v in record.items() if k not in ("gains", "source")}
    return from_record(gains, rest, dtype, source=record.get("source"))
