"""Conditional adaptation and integration (``--law freeze``), a windup remedy of (10).

χ = 1 - S((r - r_on) / (1 - r_on)), with r the saturation ratio and S the smooth step
(`laws.schedule`), scales the regressor h of both laws and the integrator's input e_P: the
estimates and e_I stop integrating an error the saturated torque cannot remove.  The
leakage stays on, so frozen estimates relax towards their priors.  Smooth in τ_c (gradients
pass).  Equal to (10) while r <= r_on.
"""

from __future__ import annotations

import dataclasses

import jax

from coopjax.laws.base import AdaptiveLaw, LawInputs, Number, register
from coopjax.laws.schedule import smooth_step

R_ON = Number("r_on", 0.9, 0.0, 1.0, low_open=False, tuner="logit",
              doc="|τ|/limit where freezing starts, in [0, 1)")


def freeze_factor(ratio: jax.Array, r_on: jax.Array) -> jax.Array:
    """() χ = 1 - S((r - r_on) / (1 - r_on)): 1 while r <= r_on, 0 once r >= 1."""
    return 1.0 - smooth_step((ratio - r_on) / (1.0 - r_on))


@dataclasses.dataclass(frozen=True)
class Freeze(AdaptiveLaw):
    """(10) with h and e_P scaled by χ(τ_c) (module docstring)."""

    name = "freeze"
    numbers = (R_ON,)
    reads_torque_limit = True
    summary = "conditional adaptation and integration"

    def weight(self, inputs: LawInputs) -> jax.Array:
        return freeze_factor(inputs.ratio, inputs.numbers["r_on"])


FREEZE = register(Freeze())
