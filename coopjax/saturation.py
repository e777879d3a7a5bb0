"""Adaptive laws that survive actuator saturation (the windup remedies of the laws (10)).

The plant applies τ = clip(τ_c, -τ_max, τ_max) per joint, τ_c the commanded torque (14) and
τ_max the actuators' effort limits.  When τ_c saturates, the integrator e_I and the
estimates d̂, K̂ of (10) keep integrating an error the applied torque cannot remove:
windup.  Three standard remedies, each equal to the paper's law while no actuator saturates
(and, for the projection, while the estimate stays inside its bound):

* ``"freeze"``, conditional adaptation and integration: χ = 1 - S((r - r_on) / (1 - r_on)),
  with r = max_j |τ_c,j| / τ_max,j and the smooth step S(x) = 3x² - 2x³ on [0, 1], scales
  the regressor h of both laws and the integrator's input e_P.  The leakage stays on, so
  frozen estimates relax towards their priors.  Smooth in τ_c (gradients pass).
* ``"projection"``, the projection operator (Lavretsky and Gibson, "Projection operator in
  adaptive systems", 2011): θ̇ = Γy - f Γ∇f ∇f^T Γy / (∇f^T Γ ∇f) where f(θ) > 0 and
  ∇f^T Γy > 0, with f(θ) = ((1 + ε)|θ|² - θ_max²) / (ε θ_max²); after each forward-Euler
  step θ is scaled back onto the ball |θ| <= θ_max.  For d̂ (7,) with bound d_max and for
  vec(K̂) with bound k_max (Frobenius norm).
* ``"augmented"``, the augmented error (Karason and Annaswamy, "Adaptive control in the
  presence of input constraints", IEEE TAC 1994): the part of the tracking error the torque
  deficit Δτ = τ - τ_c caused is simulated by ε = [ε_I; ε_P; ε_D] following the nominal
  error dynamics driven by Δy = Λ^+ Δτ (the task acceleration the deficit took away),
      ε̇_I = ε_P,  ε̇_P = ε_D,  ε̇_D = -Γ_I ε_I - Γ_P ε_P - Γ_D ε_D - Δy,
  and the laws adapt on ẽ = e - ε (z̃2 = Γ_h ẽ, h̃ = Λ_h z̃2).  ε advances by the exact
  zero-order-hold map of this linear system over one tick (stable for any stable gains).

A gain schedule (`Gains.schedule`, any law) changes the adaptation gains with r through
offsets on log σ and on the log-odds of the Euler factors ρ_j = Γ_j σ dt (Γ_d, Γ_K, each
joint), so any offsets keep every ρ_j inside (0, `EULER_BOUND`):

    log σ(r) = log σ + w_σ(r),  logit ρ_j(r) = logit ρ_j + w_j(r),  Γ_j(r) = ρ_j(r) / (σ(r) dt),    (S1)
    w(r) = w_b + (w_{b+1} - w_b) S((r - r_b) / Δ)  on [r_b, r_{b+1}],  held beyond the last knot,    (S2)

with the offsets w_b at B knots r_b spread evenly over [0, `SCHEDULE_R_MAX`] (spacing Δ) and
the smooth step S below: C¹ in r, equal offsets at every knot shift the gain by a constant,
and zero offsets are the unscheduled gains.

``"sigma"`` is the paper's law (10) with σ-modification.  Where the laws are applied and
how they enter the tick: `coopjax.controller.controller_tick`.  Every function here is pure
and works on arrays of any float dtype; callers jit and vmap.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.scipy.linalg import expm

from coopjax.gains import N_HUMAN_JOINTS, SCHEDULE_R_MAX, Gains, compositions, shift_euler_factor

#: The adaptive laws of `ControllerConfig.adaptive_law`.
ADAPTIVE_LAWS = ("sigma", "freeze", "projection", "augmented")
#: The numbers of `Gains` each law reads (tuned by `coopjax tune` where the law runs).
LAW_GAINS = {"sigma": (), "freeze": ("r_on",), "projection": ("d_max", "k_max", "proj_tol"), "augmented": ()}
#: The laws that read the commanded torque against the effort limits.
LAWS_NEEDING_LIMITS = ("freeze", "augmented")


def saturation_ratio(tau: jax.Array, limit: jax.Array) -> jax.Array:
    """() r = max_j |τ_c,j| / τ_max,j, the worst joint's share of its limit (r > 1 saturates).
    tau, limit: (N,) N m."""
    return jnp.max(jnp.abs(tau) / limit)


def smooth_step(x: jax.Array) -> jax.Array:
    """S(x) = 3x² - 2x³ on [0, 1], 0 below and 1 above (C¹)."""
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def freeze_factor(ratio: jax.Array, r_on: jax.Array) -> jax.Array:
    """() χ = 1 - S((r - r_on) / (1 - r_on)): 1 while r <= r_on, 0 once r >= 1 (remedy A)."""
    return 1.0 - smooth_step((ratio - r_on) / (1.0 - r_on))


def schedule_offsets(schedule: jax.Array, ratio: jax.Array) -> jax.Array:
    """(SCHEDULE_ROWS,) the offsets w(r) of (S2).  schedule: (SCHEDULE_ROWS, B), B >= 2.
    ratio: () the saturation ratio r."""
    n_knots = schedule.shape[-1]
    u = jnp.clip(ratio, 0.0, SCHEDULE_R_MAX) * ((n_knots - 1) / SCHEDULE_R_MAX)
    b = jnp.clip(jnp.floor(u), 0, n_knots - 2).astype(jnp.int32)
    low, high = jnp.take(schedule, b, axis=-1), jnp.take(schedule, b + 1, axis=-1)
    return low + (high - low) * smooth_step(u - b)


def scheduled_gains(gains: Gains, ratio: jax.Array, dt: float) -> Gains:
    """The gains the adaptive laws use at saturation ratio r (S1): σ, Γ_d and Γ_K offset by
    the schedule, the other fields kept.  dt: the control period (s).  Gains without a
    schedule (B = 0) come back as they are."""
    if gains.schedule.shape[-1] == 0:
        return gains
    w, j = schedule_offsets(gains.schedule, ratio), N_HUMAN_JOINTS
    sigma = gains.sigma * jnp.exp(w[0])
    return dataclasses.replace(gains, sigma=sigma,
                               gamma_d=shift_euler_factor(gains.gamma_d, gains.sigma, sigma, dt, w[1:1 + j]),
                               gamma_k=shift_euler_factor(gains.gamma_k, gains.sigma, sigma, dt, w[1 + j:]))


def _safe_norm(v: jax.Array) -> jax.Array:
    """|v| with a finite gradient at v = 0."""
    sq = v @ v
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def project_rate(theta: jax.Array, rate: jax.Array, gamma: jax.Array, theta_max: jax.Array,
                 tol: jax.Array) -> jax.Array:
    """The projection operator on the rate Γy of an estimate θ (remedy B).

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
    """θ scaled back onto |θ| <= θ_max if a forward-Euler step left the ball (remedy B)."""
    norm = _safe_norm(theta.reshape(-1))
    return theta * jnp.where(norm > theta_max, theta_max / jnp.where(norm > 0, norm, 1.0), 1.0)


def augmented_error_maps(gains: Gains, dt: float) -> tuple[jax.Array, jax.Array]:
    """The exact zero-order-hold map of the ε system over one tick (remedy C).

    Per axis j of x (the gains are diagonal, so S independent 3×3 systems):
    ε_j(k+1) = Φ_j ε_j(k) + Γ_j Δy_j(k) with [Φ_j, Γ_j; 0, 1] = expm(dt [A_j, b; 0, 0]),
    A_j = [[0, 1, 0], [0, 0, 1], [-Γ_I,j, -Γ_P,j, -Γ_D,j]] and b = [0, 0, -1].
    Returns Φ: (S, 3, 3) and Γ: (S, 3).
    """
    g_i, g_p, g_d = compositions(gains)
    s = g_i.shape[0]
    z, one = jnp.zeros(s, g_i.dtype), jnp.ones(s, g_i.dtype)
    rows = [jnp.stack([z, one, z, z], -1), jnp.stack([z, z, one, z], -1), jnp.stack([-g_i, -g_p, -g_d, -one], -1),
            jnp.stack([z, z, z, z], -1)]
    block = jnp.stack(rows, axis=-2) * dt  # (S, 4, 4)
    full = jax.vmap(expm)(block)
    return full[:, :3, :3], full[:, :3, 3]


def augmented_error_step(gains: Gains, eps: jax.Array, delta_y: jax.Array, dt: float) -> jax.Array:
    """(3, S) ε after one tick with Δy (S,) held over it; eps rows [ε_I; ε_P; ε_D] (remedy C)."""
    phi, gam = augmented_error_maps(gains, dt)
    return (jnp.einsum("sij,js->is", phi, eps) + gam.T * delta_y)
