"""What an adaptive law is to the tick: its numbers, its state and its step (10), and the
registry that names the laws (`register`, `get`).

A law is an `AdaptiveLaw` (a frozen dataclass, so the tick's static configuration can hold
it): a name, the numbers it reads beyond the paper's gains (`Number`: a default, the
interval it lives in and how the tuner maps it), whether it reads the actuators' effort
limits, the shape of its own state, and five steps the tick calls in order, each given the
tick's `LawInputs`:

    χ = weight(inputs)                         () scales h and the integrator's input e_P
    z̃2 = adaptation_error(inputs)             (S,) the error the laws adapt on (z2 by default)
    h = χ Λ_h z̃2                               (7,) the regressor (10) (the tick computes Λ_h z̃2)
    d̂̇, K̂̇ = rates(inputs, h)                    (10) with σ-modification by default
    d̂', K̂' = constrain(inputs, d̂ + dt d̂̇, K̂ + dt K̂̇)   (identity by default)
    next_state(inputs)                         the law's own state after the tick

The defaults are the paper's law (10): a new law overrides the steps it changes.  Every
step is pure and traceable; the tick jits and vmaps them.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax
import jax.numpy as jnp

from coopjax import _registry
from coopjax._checks import in_interval
from coopjax.gains import PAPER_FIELDS, Gains
from coopjax.tick_types import LawInputs

#: How the tuner maps a number: "log" (positive: θ = log v), "logit" (in (0, 1): θ = log-odds).
MAPS = ("log", "logit")


@dataclasses.dataclass(frozen=True)
class Number:
    """One number of an adaptive law (beyond the paper's gains), as gains files, flags and the
    tuner see it.

    name: its key in `Gains.law` and in a gains file ("r_on"); its flag is ``--r-on``.
    default: its value where the gains carry none.  low, high: the interval it lives in;
    low_open, high_open: whether the ends are excluded.  tuner: "log" or "logit" (`MAPS`),
    the coordinate the tuner moves.  doc: one line for the flag's help, with the unit.
    """

    name: str
    default: float
    low: float
    high: float = math.inf
    low_open: bool = True
    high_open: bool = True
    tuner: str = "log"
    doc: str = ""

    def __post_init__(self):
        if not self.name.isidentifier():
            raise ValueError(f"a law's number needs a Python identifier as its name, got {self.name!r}")
        if self.tuner not in MAPS:
            raise ValueError(f"Number {self.name}: tuner must be one of {list(MAPS)}, got {self.tuner!r}")
        if self.tuner == "log" and self.low < 0:
            raise ValueError(f"Number {self.name}: a log-mapped number must be positive (low >= 0)")
        if self.tuner == "logit" and (self.low < 0 or self.high > 1):
            raise ValueError(f"Number {self.name}: a logit-mapped number must live in [0, 1]")
        self.check(self.default)

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    @property
    def interval(self) -> str:
        return f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"

    def check(self, value, where: str = "gains") -> float:
        """The value as a float, or an error naming the field, its flag and the interval."""
        if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__float__"):
            raise ValueError(f"{where}.{self.name} ({self.flag}) must be a number, got {value!r}")
        try:
            v = float(value)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"{where}.{self.name} ({self.flag}) must be a number, got {value!r}") from None
        if not in_interval(v, self.low, self.high, self.low_open, self.high_open):
            raise ValueError(f"{where}.{self.name} ({self.flag}) must be in {self.interval}, got {v:g}")
        return v

    def to_free(self, value: jax.Array) -> jax.Array:
        """The tuner's coordinate of a value (`tuner`)."""
        return jnp.log(value) - jnp.log1p(-value) if self.tuner == "logit" else jnp.log(value)

    def from_free(self, u: jax.Array) -> jax.Array:
        return jax.nn.sigmoid(u) if self.tuner == "logit" else jnp.exp(u)


def adaptation_rates(gains, model, h: jax.Array, delta: jax.Array, d_hat: jax.Array,
                     k_hat: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(10) with σ-modification in the Ioannou form (spec §7, slips 12, 18):

    d̂̇ = -Γ_d (h + σ (d̂ - d_0)),   K̂̇ = Γ_K (h δ^T - σ (K̂ - K_0))   (full K̂, (7, 7)),
    k̂̇ = Γ_K (h ⊙ δ - σ (k̂ - k_0))   (diagonal variant, k_hat (7,)).

    gains: `Gains` (Γ_d, Γ_K (7,), σ ()).  model: `ControllerModel` (its priors d_0, K_0, 0 by
    default, the spec's law).  h: (7,) the regressor.  delta: (7,) δ, the person's joint
    displacement.  Returns (d̂̇, K̂̇).
    """
    sigma = gains.sigma
    d_dot = -gains.gamma_d * (h + sigma * (d_hat - model.disturbance_prior))
    if k_hat.ndim == 1:
        k_dot = gains.gamma_k * (h * delta - sigma * (k_hat - model.stiffness_prior))
    else:
        k_dot = gains.gamma_k[:, None] * (jnp.outer(h, delta) - sigma * (k_hat - model.stiffness_prior))
    return d_dot, k_dot


def backstepping_errors(gains: Gains, e_int: jax.Array, e_p: jax.Array, e_d: jax.Array):
    """z1 = -Γ1 e_I - e_P and z2 = -Γ2 z1 + e_I + Γ1 e_P + e_D = Γ_h e (spec §3).  Each (S,)."""
    z1 = -gains.gamma1 * e_int - e_p
    return z1, -gains.gamma2 * z1 + e_int + gains.gamma1 * e_p + e_d


@dataclasses.dataclass(frozen=True)
class AdaptiveLaw:
    """An adaptive law of the tick (module docstring).  Subclass it, set the class
    attributes, override the steps that differ from the paper's law (10), then `register`
    an instance.

    name: what ``--law`` and a gains file call it.  numbers: the `Number`s it reads from
    `Gains.law`.  reads_torque_limit: whether its steps read ``inputs.torque_limit`` (the
    tick then refuses to run without one).  summary: one line for ``--law``'s help.
    """

    name: ClassVar[str] = ""
    numbers: ClassVar[tuple[Number, ...]] = ()
    reads_torque_limit: ClassVar[bool] = False
    summary: ClassVar[str] = ""

    def state_shape(self, n_axes: int) -> tuple[int, ...]:
        """The shape of the law's own state (`ControllerState.law_state`, zero at the start)
        for S = n_axes; (0,): none."""
        return (0,)

    def numbers_of(self, gains: Gains) -> dict[str, jax.Array]:
        """{name: ()} this law's numbers from `gains.law`, each default where the gains carry
        none."""
        dtype = gains.sigma.dtype
        return {n.name: jnp.asarray(gains.law[n.name], dtype) if n.name in gains.law else jnp.asarray(n.default, dtype)
                for n in self.numbers}

    def complete(self, gains: Gains, overrides: dict[str, float] | None = None) -> Gains:
        """`gains` carrying every number of this law, and only those, as arrays of their
        dtype: the gains' own, the defaults where they carry none, and `overrides` ({name:
        value}, checked) over both.  What a run tunes and records: its gains file names every
        number the law read, and runs of one law share their programs whatever file their
        gains came from.  A number of another law in `overrides` is refused, naming both."""
        overrides = self.check_numbers(overrides or {})
        dtype = gains.sigma.dtype
        values = self.numbers_of(gains) | {k: jnp.asarray(v, dtype) for k, v in overrides.items()}
        return dataclasses.replace(gains, law=values)

    def check_numbers(self, values: dict) -> dict[str, float]:
        """{name: float} of `values` ({name: value}), refusing a number this law does not read
        (naming the law that does) or one outside its interval (naming its flag)."""
        mine = {n.name: n for n in self.numbers}
        extra = sorted(set(values) - set(mine))
        if extra:
            read = f"reads {sorted(mine)}" if mine else "reads no number of its own"
            owners = ", ".join(f"{k} is a number of the {_owners(k)}" for k in extra)
            raise ValueError(f"{', '.join(number(k).flag for k in extra)}: the {self.name} law {read}; {owners}")
        return {k: mine[k].check(v, "law") for k, v in values.items()}

    def feedback_gains(self, gains: Gains, law_state: jax.Array) -> Gains:
        """The gains of the tick's feedback (the virtual control (7) and the backstepping
        errors z1, z2), from the law's own state at the start of the tick (the gains as they
        are; `laws.yielding` lowers some)."""
        return gains

    def weight(self, inputs: LawInputs) -> jax.Array:
        """() χ, the factor on the regressor h and on the integrator's input e_P (1)."""
        return jnp.ones((), inputs.tau.dtype)

    def adaptation_error(self, inputs: LawInputs) -> jax.Array:
        """(S,) the backstepping error the laws adapt on (z2)."""
        return inputs.z2

    def rates(self, inputs: LawInputs, h: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(d̂̇ (7,), K̂̇ (7, 7) or (7,)) from the regressor h (7,): (10) with σ-modification."""
        s = inputs.state
        return adaptation_rates(inputs.adapt_gains, inputs.model, h, inputs.meas.human_delta, s.d_hat, s.k_hat)

    def constrain(self, inputs: LawInputs, d_hat: jax.Array, k_hat: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The estimates after the forward-Euler step, as the law keeps them (as they are)."""
        return d_hat, k_hat

    def next_state(self, inputs: LawInputs) -> jax.Array:
        """The law's own state after the tick (as it was)."""
        return inputs.state.law_state


_LAWS = _registry.LAWS
_LAWS.bind(AdaptiveLaw)


def register(law: AdaptiveLaw, replace: bool = False) -> AdaptiveLaw:
    """Add `law` to the laws ``--law``, gains files and the tuner know, under `law.name`, and
    return it.  A name taken by another law is refused unless `replace`; a number whose name
    another law declares differently is refused (one name, one meaning in a gains file)."""
    return _LAWS.add(law, replace, check=_check_numbers)


def _check_numbers(law: AdaptiveLaw) -> None:
    for n in law.numbers:
        if n.name in PAPER_FIELDS or n.name in ("schedule", "controller", "law"):
            raise ValueError(f"law {law.name!r}: its number {n.name!r} has the name of a field of every gain set")
        other = _declared().get(n.name)
        if other is not None and other[1] != n and other[0] != law.name:
            raise ValueError(f"law {law.name!r}: the number {n.name!r} is declared differently by law {other[0]!r}")


def _declared() -> dict[str, tuple[str, Number]]:
    """{number: (the law that declared it first, its declaration)}."""
    return _registry.declared_numbers()


def get(name: str) -> AdaptiveLaw:
    """The registered law `name`, or an error naming the flag and the laws there are."""
    return _LAWS.get(name)


def names() -> list[str]:
    """The registered laws' names, in the order they were registered."""
    return _LAWS.names()


def number(name: str) -> Number:
    """The declaration of a law's number by its name, or an error listing the numbers there are."""
    return _registry.law_number(name)


def all_numbers() -> dict[str, Number]:
    """{name: Number} of every registered law's numbers."""
    return _registry.law_numbers()


def _readers(name: str) -> list[str]:
    """The laws that read number `name`, in the order they were registered."""
    number(name)
    return [law for law, item in _LAWS.items() if any(n.name == name for n in item.numbers)]


def _owners(name: str) -> str:
    """"freeze law", or "freeze and yielding laws" where laws share the number."""
    readers = _readers(name)
    return f"{' and '.join(readers)} law{'s' if len(readers) > 1 else ''}"


def law_of_number(name: str) -> str:
    """The laws that read number `name`, in the order they were registered ("freeze and
    yielding", where laws share it)."""
    return " and ".join(_readers(name))

