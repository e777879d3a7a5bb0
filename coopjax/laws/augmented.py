"""The augmented error (``--law augmented``), a windup remedy of (10).

Karason and Annaswamy, "Adaptive control in the presence of input constraints", IEEE TAC
1994: the part of the tracking error the torque deficit Δτ = τ - τ_c caused is simulated by
ε = [ε_I; ε_P; ε_D] (the law's state, (3, S)) following the nominal error dynamics driven by
Δy = Λ^+ Δτ, the task acceleration the deficit took away (`deficit_acceleration`),

    ε̇_I = ε_P,  ε̇_P = ε_D,  ε̇_D = -Γ_I ε_I - Γ_P ε_P - Γ_D ε_D - Δy,

and the laws adapt on ẽ = e - ε (z̃2 = Γ_h ẽ, h̃ = Λ_h z̃2).  ε advances by the exact
zero-order-hold map of this linear system over one tick (stable for any stable gains).
Equal to (10) while nothing saturates and ε = 0.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.scipy.linalg import expm

from coopjax.allocations.base import task_inertia
from coopjax.gains import Gains, compositions
from coopjax.laws.base import AdaptiveLaw, LawInputs, backstepping_errors, register
from coopjax.tick_types import Measurements, ModelTerms

#: Singular values of Λ at or below this times the largest are zero in Δy = Λ^+ Δτ in float64
#: (the default of `jnp.linalg.pinv` for a 12 x 12 matrix is 2.7e-14; this leaves room for the
#: round-off of a structurally rank-deficient Λ and is far below 1 / cond of any Λ met).
DEFICIT_RTOL = 1e-12
#: In a lower precision the cut is this many machine epsilons (float32: 1.2e-4, about
#: `jnp.linalg.pinv`'s own): the structurally zero singular values of a Λ computed in float32
#: reach 3e-5 of the largest, and a true one below the cut is lost to round-off anyway.
DEFICIT_RTOL_EPS = 1000.0


def deficit_rtol(dtype) -> float:
    """The relative cut of Λ's singular values for arrays of `dtype` (float64: `DEFICIT_RTOL`)."""
    return max(DEFICIT_RTOL, DEFICIT_RTOL_EPS * float(jnp.finfo(dtype).eps))


def least_norm_solve(a: jax.Array, b: jax.Array, rtol: float | None = None) -> jax.Array:
    """(S,) a^+ b, the least-squares solution of least norm of a x = b; a: (N, S), b: (N,);
    rtol: the relative cut of a's singular values (None: `deficit_rtol` of a's dtype).

    The rank r and a basis of the row space come from an SVD of a held constant
    (`stop_gradient`, whose own derivative is undefined where singular values repeat, as
    they do at 0 for a rank-deficient a): with V_r the right singular vectors of the
    singular values above rtol · s_max and U = a V_r diag(1/s_r), a = U (U^+ a) is a
    full-rank factorisation, so a^+ = V^+ U^+ with V = U^+ a.  At a itself this is the SVD's
    pseudo-inverse; its derivative is the pseudo-inverse's along every a of the same rank
    (the rank of Λ is fixed by the allocation, not by the state)."""
    rtol = deficit_rtol(a.dtype) if rtol is None else rtol
    _, s, vt = jnp.linalg.svd(jax.lax.stop_gradient(a), full_matrices=False)
    keep = s > rtol * s[0]
    basis = vt.T * jnp.where(keep, 1.0 / jnp.where(keep, s, 1.0), 0.0)   # V_r diag(1/s_r), zero columns beyond r
    u = a @ basis                                                          # (N, k), orthonormal columns at a
    fill = jnp.diag(jnp.where(keep, 0.0, 1.0)).astype(a.dtype)             # keeps the dropped coordinates at 0
    gram = u.T @ u + fill
    v = jnp.linalg.solve(gram, u.T @ a)                                    # U^+ a (k, S)
    c = jnp.linalg.solve(gram, u.T @ b)                                    # U^+ b (k,)
    return v.T @ jnp.linalg.solve(v @ v.T + fill, c)


def deficit_acceleration(terms: ModelTerms, meas: Measurements, maps,
                         deficit: jax.Array) -> jax.Array:
    """(S,) Δy = Λ^+ Δτ, the task acceleration the torque deficit Δτ = τ - τ_c (N,) took
    away, with Λ = `task_inertia` of the allocation in use (`maps`, its
    fallback's where it fell back): the least-squares Δy of least norm (`least_norm_solve`).
    With the paper's allocation and N = S, Λ is square and Δy solves Λ Δy = Δτ; with N > S
    (three arms, arms of seven joints) Λ is tall; the torque-weighted allocation re-chooses
    the internal forces, so Λ has rank 6 + N - 6n and the part of Δτ that only moves
    internal forces takes no acceleration away.  0 where the tick's singularity guard trips
    (T_L or J_R^p singular)."""
    lam = task_inertia(terms, meas, maps)
    guard = terms.attitude_ok & terms.arm_ok
    dy = least_norm_solve(jnp.where(guard, lam, jnp.eye(*lam.shape, dtype=lam.dtype)), deficit)
    return jnp.where(guard, dy, 0.0)


def augmented_error_maps(gains: Gains, dt: float) -> tuple[jax.Array, jax.Array]:
    """The exact zero-order-hold map of the ε system over one tick.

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
    """(3, S) ε after one tick with Δy (S,) held over it; eps rows [ε_I; ε_P; ε_D]."""
    phi, gam = augmented_error_maps(gains, dt)
    return (jnp.einsum("sij,js->is", phi, eps) + gam.T * delta_y)


@dataclasses.dataclass(frozen=True)
class Augmented(AdaptiveLaw):
    """(10) adapting on ẽ = e - ε, with ε driven by the torque deficit (module docstring)."""

    name = "augmented"
    reads_torque_limit = True
    summary = "the augmented error"

    def state_shape(self, n_axes: int) -> tuple[int, ...]:
        return (3, n_axes)

    def adaptation_error(self, inputs: LawInputs) -> jax.Array:
        eps, s = inputs.state.law_state, inputs.state
        _, z2 = backstepping_errors(inputs.gains, s.e_int - eps[0], inputs.e_p - eps[1], inputs.e_d - eps[2])
        return z2

    def next_state(self, inputs: LawInputs) -> jax.Array:
        limit = inputs.torque_limit
        delta_y = deficit_acceleration(inputs.terms, inputs.meas, inputs.maps,
                                       jnp.clip(inputs.tau, -limit, limit) - inputs.tau)
        return augmented_error_step(inputs.gains, inputs.state.law_state, delta_y, inputs.dt)


AUGMENTED = register(Augmented())
