"""The tuned variable θ and its smooth map to `Gains` (`GainSpace`).

θ is a dict of arrays, one per tuned gain field; θ = 0 is the initial gain set.  Γ1, Γ2, Γ3
and σ are log-scaled (positive under any step); the adaptation gains are parametrised
through their Euler factors ρ = Γ σ dt, bounded by a logistic map.  With ``tie`` one scalar
scales each block and axis group (position, attitude, the arms' points; Γ_d; Γ_K; σ: 12
numbers for two arms), otherwise every entry has its own (51 for two arms); the fields named
in ``fixed`` keep their initial values.  When the base has a gain schedule (`Gains.schedule`, B knots),
θ also shifts its offsets: one number per gain (σ, Γ_d, Γ_K) and knot when tied (3B), one
per row and knot otherwise (15B; with the 51, 126 numbers at B = 5).

The Euler bound.  The adaptive laws (10) advance by forward Euler over dt; their leakage
part d̂ ← d̂ - dt Γ_d σ (d̂ - d̂_0) is stable for 0 < Γ_d σ dt < 2 and does not overshoot for
< 1 (Γσ dt >= 3 was seen to diverge).  The space keeps every factor ρ_j = Γ_j σ dt (Γ_d and
Γ_K, each joint) inside (0, `EULER_BOUND` = 1) by construction: ρ = EULER_BOUND · sigmoid(u)
and Γ = ρ / (σ dt), with u the tuned coordinate.  A fixed Γ_d or Γ_K therefore keeps its ρ
(Γ σ fixed) when σ is tuned.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import coopjax.gains
from coopjax import laws

#: Every adaptation Euler factor Γ_j σ dt stays in (0, EULER_BOUND) (`gains.EULER_BOUND`).
EULER_BOUND = coopjax.gains.EULER_BOUND
ADAPTIVE_FIELDS = ("gamma_d", "gamma_k")



def _axis_groups(n_axes: int) -> np.ndarray:
    """The tie groups of an x-axis block: 0 position (s), 1 attitude (Θ), 2 the arms' p_i."""
    return np.concatenate([np.zeros(3, int), np.ones(3, int), np.full(n_axes - 6, 2)])


def _groups(tie: bool, field: str, shape: tuple[int, ...]) -> np.ndarray:
    """The θ entry of each entry of `field` (an array of the field's shape)."""
    if field == "schedule":  # (rows, knots): tied, one offset per gain (σ, Γ_d, Γ_K) and knot
        rows, n_knots = shape
        order = {"sigma": 0, "gamma_d": 1, "gamma_k": 2}
        row_group = np.array([order[f] for f in coopjax.gains.SCHEDULE_ROW_FIELDS]) if tie else np.arange(rows)
        return row_group[:, None] * n_knots + np.arange(n_knots)[None, :]
    if field == "sigma" or field not in coopjax.gains.FIELDS:  # σ and the laws' numbers: one number each
        return np.zeros((), int)
    size = int(np.prod(shape))
    if not tie:
        return np.arange(size)
    return _axis_groups(size) if field in ("gamma1", "gamma2", "gamma3") else np.zeros(size, int)


@dataclasses.dataclass(frozen=True)
class SpaceSpec:
    """The static settings of a `GainSpace`: dt (s), tie, fixed."""

    dt: float
    tie: bool
    fixed: tuple[str, ...]


def _value(base: coopjax.gains.Gains, field: str) -> jax.Array:
    """A field of `base` by name: a `Gains` field, or one of its law's numbers."""
    return getattr(base, field) if field in coopjax.gains.FIELDS else base.law[field]


def gains_of(spec: SpaceSpec, base: coopjax.gains.Gains, theta: dict) -> coopjax.gains.Gains:
    """θ -> Gains around `base` (`GainSpace`); pure, traceable in θ and base."""
    def expand(field):
        if field not in theta:
            return jnp.zeros(jnp.shape(_value(base, field)), base.sigma.dtype)
        return theta[field][_groups(spec.tie, field, np.shape(_value(base, field)))]

    sigma = base.sigma * jnp.exp(expand("sigma"))
    out = {f: getattr(base, f) * jnp.exp(expand(f)) for f in ("gamma1", "gamma2", "gamma3")}
    for f in ADAPTIVE_FIELDS:
        out[f] = coopjax.gains.shift_euler_factor(getattr(base, f), base.sigma, sigma, spec.dt, expand(f))
    law = {}
    for f, v0 in base.law.items():  # the law's numbers, each in its declared coordinate (log, logit)
        number = laws.number(f)
        law[f] = v0 if f not in theta else number.from_free(number.to_free(v0) + expand(f))
    out["schedule"] = base.schedule + expand("schedule")
    return coopjax.gains.Gains(**out, sigma=sigma, law=law)


@dataclasses.dataclass(frozen=True)
class GainSpace:
    """θ -> `Gains` around an initial gain set (module docstring).

    base: the initial `Gains` (θ = 0); it is given every number of `law`
    (`laws.AdaptiveLaw.complete`: its own or the law's defaults).  dt: the control period
    (s).  tie: one scalar per block and axis group.  fixed: fields (or law numbers) kept at
    their initial values.  law: the controller's adaptive law (`coopjax.laws`); its numbers
    are tuned with the paper's fields (unless fixed).
    """

    base: coopjax.gains.Gains
    dt: float
    tie: bool = False
    fixed: tuple[str, ...] = ()
    law: str = "sigma"

    def __post_init__(self):
        coopjax.gains.validate(self.base)
        object.__setattr__(self, "base", laws.get(self.law).complete(self.base))  # refuses an unknown law
        allowed = list(coopjax.gains.FIELDS) + list(self.base.law)
        unknown = [f for f in self.fixed if f not in allowed]
        if unknown:
            raise ValueError(f"fixed (--fixed) names unknown field(s) {unknown}; allowed: {allowed}")
        if not self.fields:
            raise ValueError("fixed (--fixed) leaves nothing to tune")
        sigma = float(self.base.sigma)
        if sigma <= 0:
            raise ValueError("gains.sigma must be > 0 to tune (the Euler factors Γ σ dt are the tuned coordinates)")
        coopjax.gains.check_euler_factors(self.base, self.dt)

    def groups(self, field: str) -> np.ndarray:
        """Index of the θ entry that each entry of `field` uses."""
        return _groups(self.tie, field, np.shape(_value(self.base, field)))

    @property
    def fields(self) -> tuple[str, ...]:
        """The tuned fields, in this order: the paper's, the law's numbers, the schedule where
        there is one."""
        order = coopjax.gains.PAPER_FIELDS + tuple(n.name for n in laws.get(self.law).numbers) + ("schedule",)
        has = lambda f: f != "schedule" or self.base.schedule.shape[-1]  # noqa: E731
        return tuple(f for f in order if has(f) and f not in self.fixed)

    def initial(self) -> dict[str, jax.Array]:
        """θ = 0: the initial gains."""
        dtype = self.base.sigma.dtype
        return {f: jnp.zeros(int(self.groups(f).max()) + 1, dtype) for f in self.fields}

    @property
    def size(self) -> int:
        return sum(int(self.groups(f).max()) + 1 for f in self.fields)

    @property
    def spec(self) -> SpaceSpec:
        """The static part of the map (hashable): what a compiled program fixes."""
        return SpaceSpec(dt=self.dt, tie=self.tie, fixed=self.fixed)

    def gains(self, theta: dict) -> coopjax.gains.Gains:
        """The gains of θ (smooth in θ; every Euler factor inside the bound)."""
        return gains_of(self.spec, self.base, theta)

    def describe(self) -> str:
        mode = "tied (one scalar per block and axis group)" if self.tie else "every entry"
        fixed = f", fixed: {', '.join(self.fixed)}" if self.fixed else ""
        knots = self.base.schedule.shape[-1]
        schedule = f", a gain schedule of {knots} knots" if knots and "schedule" not in self.fixed else ""
        return f"{self.size} tuned numbers, {mode}{schedule}{fixed}"
