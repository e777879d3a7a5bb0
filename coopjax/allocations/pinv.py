"""The paper's allocation (12) (``--allocation pinv``): f = G^+ u_L, R = 0."""

from __future__ import annotations

import dataclasses

from coopjax.allocations.base import Allocation, AllocationMaps, register


@dataclasses.dataclass(frozen=True)
class PseudoInverse(Allocation):
    """f = G^+ u_L: the least-norm wrenches that give the load u_L (12); always defined."""

    name = "pinv"
    summary = "the paper's f = G^+ u_L (default)"

    def maps(self, config, terms, meas, torque_limit) -> AllocationMaps:
        return self.paper(terms, meas)


PINV = register(PseudoInverse())
