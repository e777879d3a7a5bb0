"""The paper's adaptive law (10) with σ-modification (``--law sigma``)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from coopjax.laws.base import AdaptiveLaw, register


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


@dataclasses.dataclass(frozen=True)
class Sigma(AdaptiveLaw):
    """(10): d̂ and K̂ adapt on the regressor h with σ-leakage; every step is the base's."""

    name = "sigma"
    summary = "the paper's (10) with σ-modification (default)"


SIGMA = register(Sigma())
