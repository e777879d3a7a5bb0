"""What a control allocation is to the tick, and the registry that names them (`register`,
`get`).

An allocation chooses the wrenches f (6n,) the robots apply on the load so that G f = u_L,
as a linear map of the virtual input u = [u_L; u_R] (9):

    f = Q u_L + R u_R  (12),   τ = J_R^T f + u_R  (13),

and says where it is not defined (``ok`` False), where the tick falls back to the paper's
f = G^+ u_L (`Allocation.fallback`).  An `Allocation` is a frozen dataclass (the tick's
static configuration holds it by name) with a name, whether it reads the actuators'
effort limits, and one step, `maps`.  Pure and traceable; the tick jits and vmaps it.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from coopjax import _registry
from coopjax.tick_types import AllocationMaps, ControllerConfig, Measurements, ModelTerms


@dataclasses.dataclass(frozen=True)
class Allocation:
    """A control allocation of the tick (module docstring).  Subclass it, set the class
    attributes, write `maps`, then `register` an instance.

    name: what ``--allocation`` and a gains file call it.  reads_torque_limit: whether
    `maps` reads the effort limits (the tick then refuses to run without them).  summary:
    one line for ``--allocation``'s help.
    """

    name: ClassVar[str] = ""
    reads_torque_limit: ClassVar[bool] = False
    summary: ClassVar[str] = ""

    def maps(self, config: ControllerConfig, terms: ModelTerms, meas: Measurements,
             torque_limit: jax.Array | None) -> AllocationMaps:
        """Q, R of (12) at this tick (G f = u_L must hold for any u); ok False where they are
        not defined.  torque_limit: (N,) τ_max (N m), or None where the tick got none."""
        raise NotImplementedError

    @staticmethod
    def paper(terms: ModelTerms, meas: Measurements, ok: jax.Array | bool = True) -> AllocationMaps:
        """The paper's allocation (12): Q = G^+, R = 0 (the fallback of every allocation)."""
        n_wrench, n_joints = meas.robot_jacobian.shape
        return AllocationMaps(load=terms.grasp_pinv, robot=jnp.zeros((n_wrench, n_joints), meas.robot_jacobian.dtype),
                              ok=jnp.asarray(ok))

    @classmethod
    def fallback(cls, maps: AllocationMaps, terms: ModelTerms, meas: Measurements) -> AllocationMaps:
        """`maps` where `maps.ok`, the paper's G^+ (ok False) elsewhere."""
        paper = cls.paper(terms, meas)
        return AllocationMaps(load=jnp.where(maps.ok, maps.load, paper.load),
                              robot=jnp.where(maps.ok, maps.robot, paper.robot), ok=maps.ok)


def task_inertia(terms: ModelTerms, meas: Measurements, maps: AllocationMaps | None = None) -> jax.Array:
    """(N, S) Λ = ∂τ/∂y = [J_R^T Q M 𝕋_L, (J_R^T R + I) B_R (J_R^p)^+] of (14) (spec §6);
    with the paper's allocation (Q = G^+, R = 0) the Λ of (14)."""
    n_load = 6
    lifted_rate = jnp.eye(n_load, dtype=terms.rate.dtype).at[3:, 3:].set(terms.rate)
    jac = meas.robot_jacobian
    q = terms.grasp_pinv if maps is None else maps.load
    robot = meas.robot_inertia @ terms.jacobian_p_pinv
    if maps is not None:
        robot = robot + jac.T @ (maps.robot @ robot)
    return jnp.concatenate([jac.T @ q @ terms.load_inertia @ lifted_rate, robot], axis=1)


_ALLOCATIONS = _registry.ALLOCATIONS
_ALLOCATIONS.bind(Allocation)


def register(allocation: Allocation, replace: bool = False) -> Allocation:
    """Add `allocation` to those ``--allocation`` and gains files know, under its name, and
    return it.  A name taken by another allocation is refused unless `replace`."""
    return _ALLOCATIONS.add(allocation, replace)


def get(name: str) -> Allocation:
    """The registered allocation `name`, or an error naming the flag and the allocations there are."""
    return _ALLOCATIONS.get(name)


def names() -> list[str]:
    """The registered allocations' names, in the order they were registered."""
    return _ALLOCATIONS.names()
