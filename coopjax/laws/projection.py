"""The projection operator (``--law projection``), a windup remedy of (10): bounded estimates.

Lavretsky and Gibson, "Projection operator in adaptive systems", 2011: θ̇ = Γy - f Γ∇f ∇f^T Γy
/ (∇f^T Γ ∇f) where f(θ) > 0 and ∇f^T Γy > 0, with f(θ) = ((1 + ε)|θ|² - θ_max²) / (ε θ_max²);
after each forward-Euler step θ is scaled back onto the ball |θ| <= θ_max.  For d̂ (7,) with
bound d_max and for vec(K̂) with bound k_max (Frobenius norm).  Equal to (10) while the
estimates stay inside their balls.

The bounds come from the people the toolkit samples (`coopjax.montecarlo`): d̂ estimates
d_H, the joint torques the person's muscles command; the largest intended hand force is
30 N, the arm reaches 0.66 m from the shoulder, so no joint commands more than 30 x 0.66 =
19.8 N m and |d_H| <= sqrt(7) x 19.8 = 52 N m: d_max = 50 N m.  K̂ estimates the joint
stiffness, at most diag(60, 60, 60, 60, 10, 10, 10) N m/rad in the training ranges
(Frobenius norm 121 N m/rad); with a margin of 2, k_max = 250 N m/rad.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from coopjax.laws.base import AdaptiveLaw, LawInputs, Number, register

D_MAX = Number("d_max", 50.0, 0.0, doc="bound of |d̂| in N m")
K_MAX = Number("k_max", 250.0, 0.0, doc="bound of |K̂|_F in N m/rad")
PROJ_TOL = Number("proj_tol", 0.1, 0.0, 1.0, tuner="logit", doc="tolerance ε of the projection, in (0, 1)")


def _safe_norm(v: jax.Array) -> jax.Array:
    """|v| with a finite gradient at v = 0."""
    sq = v @ v
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def project_rate(theta: jax.Array, rate: jax.Array, gamma: jax.Array, theta_max: jax.Array,
                 tol: jax.Array) -> jax.Array:
    """The projection operator on the rate Γy of an estimate θ.

    theta: (P,) θ.  rate: (P,) Γy, the unprojected rate of section 7 (d̂̇ or vec(K̂̇)).
    gamma: (P,) the diagonal of Γ.  theta_max: () the bound.  tol: () ε in (0, 1).
    Returns Γy - f Γ∇f ∇f^T Γy / (∇f^T Γ ∇f) where f(θ) > 0 and ∇f^T Γy > 0, else Γy, with
    f = ((1 + ε)|θ|² - θ_max²) / (ε θ_max²) and ∇f = 2(1 + ε) θ / (ε θ_max²).
    """
    scale = tol * theta_max ** 2
    f = ((1.0 + tol) * (theta @ theta) - theta_max ** 2) / scale
    grad_f = 2.0 * (1.0 + tol) * theta / scale
    push = grad_f @ rate
    g_grad = gamma * grad_f
    denom = grad_f @ g_grad
    active = (f > 0) & (push > 0) & (denom > 0)
    correction = f * g_grad * push / jnp.where(active, denom, 1.0)
    return jnp.where(active, rate - correction, rate)


def onto_ball(theta: jax.Array, theta_max: jax.Array) -> jax.Array:
    """θ scaled back onto |θ| <= θ_max if a forward-Euler step left the ball."""
    norm = _safe_norm(theta.reshape(-1))
    return theta * jnp.where(norm > theta_max, theta_max / jnp.where(norm > 0, norm, 1.0), 1.0)


@dataclasses.dataclass(frozen=True)
class Projection(AdaptiveLaw):
    """(10) with the rates of d̂ and vec(K̂) projected and the estimates kept on their balls."""

    name = "projection"
    numbers = (D_MAX, K_MAX, PROJ_TOL)
    summary = "bounded estimates"

    def rates(self, inputs: LawInputs, h: jax.Array) -> tuple[jax.Array, jax.Array]:
        d_dot, k_dot = super().rates(inputs, h)
        n, g, k_hat = inputs.numbers, inputs.adapt_gains, inputs.state.k_hat
        d_dot = project_rate(inputs.state.d_hat, d_dot, g.gamma_d, n["d_max"], n["proj_tol"])
        k_rows = jnp.broadcast_to(g.gamma_k.reshape((-1,) + (1,) * (k_hat.ndim - 1)), k_hat.shape)
        k_dot = project_rate(k_hat.reshape(-1), k_dot.reshape(-1), k_rows.reshape(-1), n["k_max"],
                             n["proj_tol"]).reshape(k_hat.shape)
        return d_dot, k_dot

    def constrain(self, inputs: LawInputs, d_hat: jax.Array, k_hat: jax.Array) -> tuple[jax.Array, jax.Array]:
        return onto_ball(d_hat, inputs.numbers["d_max"]), onto_ball(k_hat, inputs.numbers["k_max"])


PROJECTION = register(Projection())
