"""The control allocations of the tick (12)-(13), as plug-ins.

* ``"pinv"`` (`allocations.pinv`): the paper's f = G^+ u_L.
* ``"torque_weighted"`` (`allocations.torque_weighted`): the wrenches of least torque
  relative to the effort limits, with the same load wrench.

`allocations.base` says what an allocation is (`Allocation`, `AllocationMaps`) and keeps the
registry (`register`, `get`, `names`); an allocation from user code is one subclass and one
`register` call (docs/extending.md).  Where they enter the tick:
`coopjax.controller.allocation_maps`.
"""

from coopjax.allocations.base import Allocation, AllocationMaps, get, names, register
from coopjax.allocations import pinv, torque_weighted  # noqa: F401, I001  (registers them in this order)

__all__ = ["Allocation", "AllocationMaps", "get", "names", "pinv", "register", "torque_weighted"]
