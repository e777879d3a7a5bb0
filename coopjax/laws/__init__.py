"""The adaptive laws of the tick (10) and their windup remedies, as plug-ins.

The plant applies τ = clip(τ_c, -τ_max, τ_max) per joint, τ_c the commanded torque (14) and
τ_max the actuators' effort limits.  When τ_c saturates, the integrator e_I and the
estimates d̂, K̂ of (10) keep integrating an error the applied torque cannot remove:
windup.  The laws here, each equal to the paper's while no actuator saturates (and, for the
projection, while the estimates stay inside their bounds), one module each:

* ``"sigma"`` (`laws.sigma`): the paper's law (10) with σ-modification.
* ``"freeze"`` (`laws.freeze`): conditional adaptation and integration.
* ``"projection"`` (`laws.projection`): the projection operator, bounded estimates.
* ``"augmented"`` (`laws.augmented`): the augmented error.
* ``"yielding"`` (`laws.yielding`): the freeze law, and the load's translation gains yield
  to sustained saturation.

`laws.base` says what a law is (`AdaptiveLaw`, its `Number`s) and keeps the registry
(`register`, `get`, `names`); a law from user code is one subclass and one `register` call
(docs/extending.md).  `laws.schedule` is the gain schedule of any law over the saturation
ratio ((S1), (S2)).  Where the laws enter the tick: `coopjax.controller.controller_tick`.
"""

from coopjax.laws.base import AdaptiveLaw, LawInputs, Number, all_numbers, get, law_of_number, names, number, register
# registers the built-in laws, in this order
from coopjax.laws import sigma, freeze, projection, augmented, yielding, schedule  # noqa: F401, I001

__all__ = ["AdaptiveLaw", "LawInputs", "Number", "all_numbers", "augmented", "freeze", "get", "law_of_number", "names",
           "number", "projection", "register", "schedule", "sigma", "yielding"]
