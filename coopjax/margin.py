"""A stability margin of the closed loop: the spectral radius of the linearised tick map.

The closed loop is a discrete map at 100 Hz, z_{k+1} = Φ(z_k), on the state the scan
carries (`rollout.LoopState`): the plant's qpos, qvel (and the solver's warm start), the
controller's e_I, d̂, K̂, and the person's follow state μ_f.  At the grasp equilibrium z*
(the loop settled with the reference held at its first pose and the person's pulses and
shake at their t = 0 values, i.e. off) the linearisation A = ∂Φ/∂z (z*) decides local
stability: |λ|max(A) < 1 is asymptotically stable, > 1 unstable.  A comes from one
`jax.jacfwd` of one tick (10 physics substeps), so the margin is differentiable in the
gains and the person and can serve as a penalty.

Modes with |λ - 1| below `NEUTRAL_TOL` are left out of the radius: they are directions in
which every point is an equilibrium, not instabilities.  Measured on the two-arm scene
(172 floating states): with the adaptive laws on, 7 eigenvalues lie within 1e-5 of 1 (e.g.
the person's arm can swivel about the shoulder-hand line with the hand welded, and
integrator directions that only squeeze the load); with them off, 56 more, the held
estimates d̂ (7) and K̂ (49).  Their distance from 1 is a few 1e-6, the softness of the
welds and a settled state that is not exactly still.

What it measures: the grasp equilibrium only.  An unstable Euler step of the adaptive laws
(Γσ dt > 2) shows as |λ| > 1; the divergence the Monte Carlo finds during the reference's
first moves (README "Tuning") does not show here.  Pure functions; callers jit and vmap.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from coopjax.plant import Plant
from coopjax import rollout
from coopjax._pytree import split_floats
from coopjax.gains import Gains
from coopjax.references import ReferenceTrajectory

#: Eigenvalues this close to 1 are neutral modes (see the module docstring): at 100 Hz a
#: band of 1e-4 is a continuous-time rate below 0.01 s^-1, far slower than a 20 s run.
NEUTRAL_TOL = 1e-4
#: Ticks the loop runs with the held reference before it is linearised (2 s).
SETTLE_TICKS = 200


def unforced(scenario: rollout.Scenario) -> rollout.Scenario:
    """The scenario with its exogenous inputs off: no pulses, no shake, no sensor noise
    (the person's stiffness, following and assisting feedback stay)."""
    h = scenario.human
    human = dataclasses.replace(h, pulse_forces=jnp.zeros_like(h.pulse_forces),
                                shake_force=jnp.zeros_like(h.shake_force),
                                force_noise=jnp.zeros_like(h.force_noise))
    noise = jax.tree_util.tree_map(jnp.zeros_like, scenario.noise)
    return dataclasses.replace(scenario, human=human, noise=noise)


def held_reference(reference: ReferenceTrajectory) -> ReferenceTrajectory:
    """The reference held at its first tick (one tick long)."""
    return jax.tree_util.tree_map(lambda a: a[:1], reference)


def tick_jacobian(plant: Plant, config: rollout.LoopConfig, gains: Gains, scenario: rollout.Scenario,
                  reference: ReferenceTrajectory, settle_ticks: int = SETTLE_TICKS) -> tuple[jax.Array, jax.Array]:
    """(A, diverged): A = ∂Φ/∂z (n_z, n_z) of one tick at the settled grasp equilibrium,
    z the floating leaves of `LoopState` flattened (qpos, qvel, warm start, e_I, d̂, K̂, μ_f,
    delay line), and whether the settling run diverged (then A is of a frozen state)."""
    scenario = unforced(scenario)
    ref = held_reference(reference)
    loop = rollout.initial_loop_state(plant, config, scenario, 1)
    settled, _ = rollout.advance(plant, config, gains, scenario, ref, loop, jnp.zeros(settle_ticks, jnp.int32))
    floats, others, rebuild = split_floats(settled)
    z0, unravel = ravel_pytree(floats)

    def tick(z):
        nxt, _ = rollout.advance(plant, config, gains, scenario, ref, rebuild(unravel(z), others),
                                 jnp.zeros(1, jnp.int32))
        return ravel_pytree(split_floats(nxt)[0])[0]

    return jax.jacfwd(tick)(z0), settled.diverged


def spectral_radius(a: jax.Array, neutral_tol: float = NEUTRAL_TOL) -> jax.Array:
    """max |λ(A)| over the eigenvalues not within `neutral_tol` of 1 (differentiable where
    the largest eigenvalue is simple)."""
    lam = jnp.linalg.eigvals(a)
    mag = jnp.abs(lam)
    counted = jnp.abs(lam - 1.0) > neutral_tol
    return jnp.max(jnp.where(counted, mag, 0.0))


def stability_margin(plant: Plant, config: rollout.LoopConfig, gains: Gains, scenario: rollout.Scenario,
                     reference: ReferenceTrajectory, settle_ticks: int = SETTLE_TICKS) -> jax.Array:
    """The spectral radius of the linearised tick map at the grasp equilibrium (<1: locally
    stable); +inf where the settling run diverged."""
    a, diverged = tick_jacobian(plant, config, gains, scenario, reference, settle_ticks)
    return jnp.where(diverged, jnp.inf, spectral_radius(a))
