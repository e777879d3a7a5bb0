"""The freeze law with translation gains that yield to sustained saturation
(``--law yielding``).

A person past the training ranges who lags the load and holds it back saturates the arms
on a third of the ticks; gains stiff enough for everyone else then fight the person with
torque the arms do not have, and the attitude pays.  This law is the freeze law (χ on the
regressor and on e_P, `laws.freeze`) and, in addition, lowers the feedback gains of the
load's translation while the arms have been saturating:

    s̄_{k+1} = s̄_k + a (1 - χ_k - s̄_k),   a = min(dt / T_y, 1),  s̄_0 = 0,                  (Y1)
    Γ_i,p(s̄) = (1 - (1 - κ) s̄) Γ_i,p,   i = 1, 2, 3,  p = x, y, z of the load,              (Y2)

with 1 - χ the freeze law's share of saturation (0 while r <= r_on, 1 once r >= 1), T_y
the time constant of the yield (``yield_time``, s) and κ its floor (``yield_floor``).  The
virtual control (7) and the backstepping errors z1, z2 of the tick read the gains of (Y2)
at the filter's value from the last tick; every other gain and the moments' gains stay.

s̄ stays in [0, 1] (a convex combination each tick), so the gains stay between κ Γ and Γ.
While nothing saturates, χ = 1, s̄ decays as (1 - a)^k and the gains return to the paper's:
the loop is the freeze law's (the paper's while r <= r_on) with a perturbation of its gains
that vanishes exponentially, so the paper's stability argument holds once the saturation
has ended; while the arms saturate, the applied torque is not the commanded one and no law
has that argument; the yield sets how much the feedback asks for there.  Equal to the
freeze law while s̄ = 0 (no tick has saturated).  Smooth in τ_c, r_on, T_y and κ.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from coopjax.gains import Gains
from coopjax.laws.base import LawInputs, Number, register
from coopjax.laws.freeze import R_ON, Freeze

YIELD_TIME = Number("yield_time", 0.25, 0.0, doc="time constant T_y of the saturation the gains yield to (s)")
YIELD_FLOOR = Number("yield_floor", 0.3, 0.0, 1.0, tuner="logit",
                     doc="share κ of the load's translation gains kept under sustained saturation, in (0, 1)")
N_TRANSLATION = 3  # x, y, z: the first components of the load's errors (spec §3)


def yield_step(share: jax.Array, chi: jax.Array, yield_time: jax.Array, dt: float) -> jax.Array:
    """s̄_{k+1} of (Y1).  share: the law's state s̄_k (any shape).  chi: () χ_k, the freeze factor."""
    a = jnp.minimum(dt / yield_time, 1.0)
    return share + a * ((1.0 - chi) - share)


def yielded_gains(gains: Gains, share: jax.Array, floor: jax.Array) -> Gains:
    """The gains of (Y2): Γ1, Γ2, Γ3 of the load's translation scaled by 1 - (1 - κ) s̄.
    share: () s̄.  floor: () κ."""
    s = gains.gamma1.shape[-1]
    factor = jnp.where(jnp.arange(s) < N_TRANSLATION, 1.0 - (1.0 - floor) * share, 1.0)
    return dataclasses.replace(gains, gamma1=gains.gamma1 * factor, gamma2=gains.gamma2 * factor,
                               gamma3=gains.gamma3 * factor)


@dataclasses.dataclass(frozen=True)
class Yielding(Freeze):
    """The freeze law with the load's translation gains yielding to saturation ((Y1), (Y2))."""

    name = "yielding"
    numbers = (R_ON, YIELD_TIME, YIELD_FLOOR)
    summary = "conditional adaptation and integration, and translation gains that yield to sustained saturation"

    def state_shape(self, n_axes: int) -> tuple[int, ...]:
        return (1,)  # s̄

    def feedback_gains(self, gains: Gains, law_state: jax.Array) -> Gains:
        return yielded_gains(gains, law_state[0], self.numbers_of(gains)["yield_floor"])

    def next_state(self, inputs: LawInputs) -> jax.Array:
        return yield_step(inputs.state.law_state, self.weight(inputs), inputs.numbers["yield_time"], inputs.dt)


YIELDING = register(Yielding())
