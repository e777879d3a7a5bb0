"""The load model inside the controller: attitude, rates, Newton-Euler terms and grasp maps.

Spec sections 1-2 (``docs/controller.md``).  Every vector is in the world frame {I}
unless marked ^B; Θ = [φ, θ, ψ] is roll-pitch-yaw with R(Θ) = Rz(ψ) Ry(θ) Rx(φ), body to
world; ω is the world-frame angular velocity; hat(a) b = a × b.  Pure functions of arrays.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

G0 = 9.81  # gravity (m/s^2), along -z of {I}


def hat(a: jax.Array) -> jax.Array:
    """(3, 3) skew matrix with hat(a) b = a × b."""
    return jnp.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]], dtype=a.dtype)


def rpy_rotation(theta: jax.Array) -> jax.Array:
    """(3, 3) R(Θ) = Rz(ψ) Ry(θ) Rx(φ), body {B} to world {I}; Θ = [φ, θ, ψ] (spec §1)."""
    phi, th, psi = theta
    cf, sf, ct, st, cp, sp = jnp.cos(phi), jnp.sin(phi), jnp.cos(th), jnp.sin(th), jnp.cos(psi), jnp.sin(psi)
    return jnp.array([
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ])


def rotation_to_rpy(rot: jax.Array) -> jax.Array:
    """(3,) Θ = [φ, θ, ψ] of a rotation matrix, θ in [-π/2, π/2] (inverse of `rpy_rotation`)."""
    phi = jnp.arctan2(rot[2, 1], rot[2, 2])
    th = jnp.arcsin(jnp.clip(-rot[2, 0], -1.0, 1.0))
    psi = jnp.arctan2(rot[1, 0], rot[0, 0])
    return jnp.array([phi, th, psi])


def rate_matrix(theta: jax.Array) -> jax.Array:
    """(3, 3) T_L(Θ) with ω = T_L Θ̇ (spec §1; the printed ω_L := T_L θ is slip 1).

    T_L = [[cψ cθ, -sψ, 0], [sψ cθ, cψ, 0], [-sθ, 0, 1]], det T_L = cos θ.
    """
    _, th, psi = theta
    ct, st, cp, sp = jnp.cos(th), jnp.sin(th), jnp.cos(psi), jnp.sin(psi)
    zero, one = jnp.zeros_like(th), jnp.ones_like(th)
    return jnp.array([[cp * ct, -sp, zero], [sp * ct, cp, zero], [-st, zero, one]])


def rate_matrix_inverse(theta: jax.Array, cos_pitch: jax.Array | None = None) -> jax.Array:
    """(3, 3) T_L^-1(Θ) with Θ̇ = T_L^-1 ω (spec §1), in closed form:

    T_L^-1 = [[cψ/cθ, sψ/cθ, 0], [-sψ, cψ, 0], [cψ tθ, sψ tθ, 1]].

    Singular at θ = ±π/2.  `cos_pitch` overrides cos θ (the controller passes a value kept
    away from zero so that a flagged singular attitude stays finite).
    """
    _, th, psi = theta
    ct = jnp.cos(th) if cos_pitch is None else cos_pitch
    st, cp, sp = jnp.sin(th), jnp.cos(psi), jnp.sin(psi)
    zero, one = jnp.zeros_like(th), jnp.ones_like(th)
    return jnp.array([[cp / ct, sp / ct, zero], [-sp, cp, zero], [cp * st / ct, sp * st / ct, one]])


def rate_matrix_dot(theta: jax.Array, theta_dot: jax.Array) -> jax.Array:
    """(3, 3) Ṫ_L = d/dt T_L(Θ(t)) at Θ̇ (spec §5), as a directional derivative."""
    return jax.jvp(rate_matrix, (theta,), (theta_dot,))[1]


def world_inertia(rot: jax.Array, inertia_body: jax.Array) -> jax.Array:
    """(3, 3) I_w = R I_L^B R^T, the load inertia about its CoG in {I} (spec §2, slip 2).

    inertia_body: (3,) principal moments diag(I_L^B) or a (3, 3) matrix, in {B}.
    """
    inertia_body = jnp.diag(inertia_body) if inertia_body.ndim == 1 else inertia_body
    return rot @ inertia_body @ rot.T


def load_mass_matrix(mass: jax.Array, rot: jax.Array, inertia_body: jax.Array) -> jax.Array:
    """(6, 6) M = blockdiag(m I3, R I_L^B R^T) of (2a), acting on v̇_L = [s̈; ω̇]."""
    top = jnp.concatenate([mass * jnp.eye(3, dtype=rot.dtype), jnp.zeros((3, 3), rot.dtype)], axis=1)
    bottom = jnp.concatenate([jnp.zeros((3, 3), rot.dtype), world_inertia(rot, inertia_body)], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def load_bias(mass: jax.Array, rot: jax.Array, inertia_body: jax.Array, omega: jax.Array) -> jax.Array:
    """(6,) b_L = [0, 0, m g0; ω × (I_w ω)] of (2a), so that M v̇_L + b_L = G f + G_H f_H
    (spec §2, slip 3)."""
    iw = world_inertia(rot, inertia_body)
    return jnp.concatenate([jnp.array([0.0, 0.0, 1.0], rot.dtype) * mass * G0, jnp.cross(omega, iw @ omega)])


def grasp_block(r: jax.Array) -> jax.Array:
    """(6, 6) G_i = [[I3, 0], [hat(r_i), I3]] with r_i = p_i - s (spec §2, slip 4).

    Maps a wrench [force; moment about p_i] to the wrench about the CoG s.
    """
    eye, zero = jnp.eye(3, dtype=r.dtype), jnp.zeros((3, 3), r.dtype)
    return jnp.concatenate([jnp.concatenate([eye, zero], 1), jnp.concatenate([hat(r), eye], 1)], 0)


def grasp_matrix(grasp_offsets: jax.Array) -> jax.Array:
    """(6, 6n) G = [G_1 ... G_n] (2a) for world offsets r_i = p_i - s, grasp_offsets (n, 3).

    G f is the net wrench about the CoG of the robot wrenches f = [f_1; ...; f_n], each
    [force; moment about p_i] applied by robot i on the load; G^T v_L gives the grasp-point
    twists [ṗ_i; ω].
    """
    return jnp.concatenate([grasp_block(r) for r in grasp_offsets], axis=1)


def grasp_offsets(rot: jax.Array, grasp_points_body: jax.Array) -> jax.Array:
    """(n, 3) r_i = R r_i^B for body-frame grasp points (n, 3) (spec §1)."""
    return grasp_points_body @ rot.T
