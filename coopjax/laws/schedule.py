"""The saturation ratio and the gain schedule of the adaptive laws over it ((S1), (S2)).

A gain schedule (`Gains.schedule`, any law) changes the adaptation gains with the
saturation ratio r = max_j |τ_c,j| / τ_max,j through offsets on log σ and on the log-odds
of the Euler factors ρ_j = Γ_j σ dt (Γ_d, Γ_K, each joint), so any offsets keep every ρ_j
inside (0, `EULER_BOUND`):

    log σ(r) = log σ + w_σ(r),  logit ρ_j(r) = logit ρ_j + w_j(r),  Γ_j(r) = ρ_j(r) / (σ(r) dt),    (S1)
    w(r) = w_b + (w_{b+1} - w_b) S((r - r_b) / Δ)  on [r_b, r_{b+1}],  held beyond the last knot,    (S2)

with the offsets w_b at B knots r_b spread evenly over [0, `SCHEDULE_R_MAX`] (spacing Δ) and
the smooth step S below: C¹ in r, equal offsets at every knot shift the gain by a constant,
and zero offsets are the unscheduled gains.  Pure; any float dtype.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from coopjax.gains import EULER_BOUND, N_HUMAN_JOINTS, SCHEDULE_R_MAX, Gains, shift_euler_factor

__all__ = ["EULER_BOUND", "saturation_ratio", "schedule_offsets", "scheduled_gains", "smooth_step"]


def saturation_ratio(tau: jax.Array, limit: jax.Array) -> jax.Array:
    """() r = max_j |τ_c,j| / τ_max,j, the worst joint's share of its limit (r > 1 saturates).
    tau, limit: (N,) N m."""
    return jnp.max(jnp.abs(tau) / limit)


def smooth_step(x: jax.Array) -> jax.Array:
    """S(x) = 3x² - 2x³ on [0, 1], 0 below and 1 above (C¹)."""
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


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
