"""The paper's adaptive law (10) with σ-modification (``--law sigma``)."""

from __future__ import annotations

import dataclasses

from coopjax.laws.base import AdaptiveLaw, adaptation_rates, register  # noqa: F401  (the paper's (10), here by name)


@dataclasses.dataclass(frozen=True)
class Sigma(AdaptiveLaw):
    """(10): d̂ and K̂ adapt on the regressor h with σ-leakage; every step is the base's."""

    name = "sigma"
    summary = "the paper's (10) with σ-modification (default)"


SIGMA = register(Sigma())
