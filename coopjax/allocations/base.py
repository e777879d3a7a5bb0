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
from typing import TYPE_CHECKING, ClassVar

import jax
import jax.numpy as jnp

from coopjax._pytree import pytree_dataclass
from coopjax._registry import Registry

if TYPE_CHECKING:  # the tick's types, for the annotations only (no import cycle)
    from coopjax.controller import ControllerConfig, Measurements, ModelTerms


@pytree_dataclass
class AllocationMaps:
    """The allocation as a linear map, f = Q u_L + R u_R (12), world frame.

    load: (6n, 6) Q.  robot: (6n, N) R.  ok: () bool, False where the allocation was not
    defined and the fallback G^+ stands in.  The paper's allocation is Q = G^+, R = 0.
    """

    load: jax.Array
    robot: jax.Array
    ok: jax.Array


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


_ALLOCATIONS: Registry[Allocation] = Registry(Allocation, "allocation", "allocation")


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
