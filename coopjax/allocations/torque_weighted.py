"""The torque-weighted allocation (``--allocation torque_weighted``): the wrenches of least
torque relative to the effort limits, with the same load wrench.

Among the robot wrenches f with G f = u_L, it chooses the one that minimises ½ τ^T D^-2 τ,
τ = J_R^T f + u_R (13), D = diag(τ_max): the internal forces spare the weak joints (the
HEBI arms' 2.5 N m wrists against their 38 N m shoulders), which the paper's G^+ does not
model.  With A = J_R D^-2 J_R^T and c = J_R D^-2 u_R,

    f = A^-1 G^T (G A^-1 G^T)^-1 (u_L + G A^-1 c) - A^-1 c,
    Q = A^-1 G^T (G A^-1 G^T)^-1,   R = (Q G - I) A^-1 J_R D^-2.

A is block diagonal (J_R is), one 6×6 block A_i = J_i D_i^-2 J_i^T per arm, positive
definite where J_i has full row rank: where an arm's J_i (6 × N_i, all six rows, so a wrist
singularity counts) has a singular value at or below ``config.min_singular_value``, the
allocation falls back to Q = G^+, R = 0 (``ok`` False).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from coopjax.allocations.base import Allocation, AllocationMaps, register


@dataclasses.dataclass(frozen=True)
class TorqueWeighted(Allocation):
    """The wrenches of least D^-1-weighted torque with G f = u_L (module docstring)."""

    name = "torque_weighted"
    reads_torque_limit = True
    summary = "the robot wrenches of least torque relative to the effort limits, same load wrench"

    def maps(self, config, terms, meas, torque_limit) -> AllocationMaps:
        n = terms.grasp.shape[1] // 6
        jac = meas.robot_jacobian
        n_joints = jac.shape[1]
        weight = 1.0 / jnp.asarray(torque_limit, jac.dtype) ** 2               # D^-2
        rows = jac.reshape(n, 6, n_joints)                                        # J_i, zero off arm i
        blocks = jnp.einsum("aij,j,akj->aik", rows, weight, rows)                 # A_i
        # σ_min(J_i)² = λ_min(J_i J_i^T), per arm: the documented test, independent of τ_max.
        grams = jnp.einsum("aij,akj->aik", rows, rows)
        ok = jnp.all(jax.lax.stop_gradient(jnp.linalg.eigvalsh(grams)[:, 0]) > config.min_singular_value ** 2)
        blocks = jnp.where(ok, blocks, jnp.eye(6, dtype=jac.dtype))
        a_inv_gt = jnp.linalg.solve(blocks, terms.grasp.T.reshape(n, 6, 6)).reshape(6 * n, 6)
        a_inv_jw = jnp.linalg.solve(blocks, (rows * weight)).reshape(6 * n, n_joints)
        schur = terms.grasp @ a_inv_gt                                            # G A^-1 G^T
        q = a_inv_gt @ jnp.linalg.solve(schur, jnp.eye(6, dtype=jac.dtype))
        r = (q @ terms.grasp - jnp.eye(6 * n, dtype=jac.dtype)) @ a_inv_jw
        return self.fallback(AllocationMaps(load=q, robot=r, ok=ok), terms, meas)


TORQUE_WEIGHTED = register(TorqueWeighted())
