"""The tuning objective over a batch of people: tracking, saturation and a divergence barrier.

Per scenario i (one person, adaptive laws on), over a horizon of T ticks:

    ℓ_i = w_s RMSE_ss(|e_s|) + w_Θ RMSE_ss(|e_Θ|) + w_τ mean_t sat_t + w_b B_i

with RMSE_ss over the steady window (t >= the split), sat_t the largest excess of |τ| over
the effort limits (N m), and the barrier

    B_i = (mean_t φ(r_t)^p)^(1/p),   φ(r) = (max(r - r0, 0) / (1 - r0))^2,
    r_t = max_j |e_{t,j}| / e_max,

a smooth maximum over the ticks of a barrier on the tracking error that is 0 below r0 of
the divergence bound e_max (`LoopConfig.max_error`: the rollout flags a scenario diverged
when its error exceeds e_max) and 1 at the bound.  Why this signal: a diverged scenario is
frozen and its records are zeros from the tick it diverged on, so neither its RMSE nor any
quantity of the run gives it a gradient, and a mean over the non-diverged would reward
diverging more people.  Every scenario is therefore counted, and a diverged one is scored
at the barrier's value at the bound with its errors at the bound,
ℓ_bound = w_s e_max + w_Θ e_max + w_b, a constant (zero gradient) that no bounded scenario
exceeds unless its errors sit at the bound; a bounded scenario that drifts towards the
bound pays the barrier before it diverges, and that is where the gradient points away from
divergence.  The growth of V_A was the other candidate; it rises for a transient that then
decays too, while the error barrier measures exactly the quantity the divergence test uses.

That constant is also the gradient's blind spot: where most people diverge, most of the
batch adds nothing to the gradient.  ``diverged="approach"`` scores a diverged scenario
ℓ_bound + w_b B_i instead, with B_i its barrier over the ticks it stayed bounded (its
records are zeros from the tick it diverged on): a diverged person still scores at least
ℓ_bound, and now its gradient is that of its approach to the bound, the last bounded
stretch of its run, where the barrier is not zero.

A smooth precursor of divergence can be added: w_f RMS_t |f̂_H - f_H|, the error of the
human-wrench estimate (5) over the run (N and N m alike).  Under saturation the laws (10)
wind up: d̂ and K̂ integrate an error the torque cannot remove and f̂_H drifts away from the
person's wrench long before the tracking error reaches the bound, so this term grows, and
has a gradient, in the people who are still bounded but on their way out.  Off by default
(w_f = 0).

The batch loss is the mean of ℓ_i or its CVaR_α (the mean of the worst ⌈αB⌉).

Everything is a sum over ticks, so a run is scored chunk by chunk: `chunk_terms` gives
per-scenario sums over one chunk of records, and `finish` turns the summed terms into ℓ
and the batch loss.  Pure jnp; differentiable.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from coopjax import metrics
from coopjax import rollout

AGGREGATES = ("mean", "cvar")
#: How a diverged scenario is scored (module docstring): the constant ℓ_bound, or ℓ_bound
#: plus its barrier over the ticks it stayed bounded.
DIVERGED_SCORES = ("constant", "approach")
#: The per-scenario sums `chunk_terms` returns.
TERMS = ("pos_sq", "att_sq", "saturation", "barrier_p", "wrench_error_sq")


@dataclasses.dataclass(frozen=True)
class Objective:
    """The weights and the aggregate of the tuning loss (module docstring).

    position (1/m), attitude (1/rad): weights of the steady error-norm RMSEs; the defaults
      count 1 cm like 0.1 rad.  saturation (1/(N m)): weight of the mean torque excess.
    divergence: weight of the barrier B (dimensionless).  aggregate: "mean" or "cvar";
    alpha: the CVaR share in (0, 1].  barrier_onset r0 in [0, 1), barrier_power p >= 1.
    margin: weight of the optional stability-margin penalty max(ρ - (1 - margin_epsilon), 0)^2
      (`coopjax.margin`; 0: off).  diverged: `DIVERGED_SCORES`, how a diverged scenario is
      scored ("constant": ℓ_bound, no gradient; "approach": ℓ_bound + w_b B over its bounded
      ticks).  windup (1/N): weight w_f of the RMS error of the human-wrench estimate, the
      precursor of divergence (module docstring; 0: off).
    """

    position: float = 100.0
    attitude: float = 10.0
    saturation: float = 1.0
    divergence: float = 10.0
    aggregate: str = "mean"
    alpha: float = 0.1
    barrier_onset: float = 0.25
    barrier_power: float = 4.0
    margin: float = 0.0
    margin_epsilon: float = 0.002
    diverged: str = "constant"
    windup: float = 0.0

    def __post_init__(self):
        if self.diverged not in DIVERGED_SCORES:
            raise ValueError(f"diverged_score (--diverged-score) must be one of {list(DIVERGED_SCORES)}, "
                             f"got {self.diverged!r}")
        if self.aggregate not in AGGREGATES:
            raise ValueError(f"objective (--objective) must be one of {AGGREGATES}, got {self.aggregate!r}")
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha (--alpha) must be in (0, 1], got {self.alpha}")
        for name in ("position", "attitude", "saturation", "divergence", "margin", "windup"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"Objective.{name} weight must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.barrier_onset < 1.0:
            raise ValueError(f"Objective.barrier_onset must be in [0, 1), got {self.barrier_onset}")
        if not self.barrier_power >= 1.0:
            raise ValueError(f"Objective.barrier_power must be >= 1, got {self.barrier_power}")
        if not 0.0 < self.margin_epsilon < 1.0:
            raise ValueError(f"Objective.margin_epsilon must be in (0, 1), got {self.margin_epsilon}")

    def barrier(self, r: jax.Array) -> jax.Array:
        """φ(r): 0 for r <= r0, 1 at the bound r = 1, C¹."""
        return (jnp.maximum(r - self.barrier_onset, 0.0) / (1.0 - self.barrier_onset)) ** 2

    def chunk_terms(self, records: rollout.TickRecord, t: jax.Array, transient_end, max_error: float) -> dict:
        """Per-scenario sums over one chunk.  records: (B, T, ...) `TickRecord`; t: (T,) s.
        Returns {name: (B,)} for `TERMS`: the steady squared error norms (m², rad²), the
        torque excess (N m), the barrier's p-th powers and the squared error of the
        human-wrench estimate (N², N² m²), each summed over the chunk's ticks."""
        e = metrics.tracking_error(records.x, records.x_ref)                      # (B, T, S)
        steady = (t >= transient_end).astype(e.dtype)[None, :]
        r = jnp.max(jnp.abs(e), axis=-1) / max_error                         # (B, T)
        return {"pos_sq": jnp.sum(steady * jnp.sum(e[..., :3] ** 2, -1), 1),
                "att_sq": jnp.sum(steady * jnp.sum(e[..., 3:6] ** 2, -1), 1),
                "saturation": jnp.sum(records.saturation, 1),
                "barrier_p": jnp.sum(self.barrier(r) ** self.barrier_power, 1),
                "wrench_error_sq": jnp.sum((records.f_hat_h - records.f_h) ** 2, (1, 2))}

    def bound_score(self, max_error: float) -> float:
        """ℓ_bound, the score of a diverged scenario."""
        return self.position * max_error + self.attitude * max_error + self.divergence

    def per_scenario(self, terms: dict, diverged: jax.Array, n_ticks: int, n_steady: int,
                     max_error: float) -> jax.Array:
        """(B,) ℓ_i from the terms summed over the run (a diverged scenario's terms over the
        ticks before it diverged)."""
        tiny = 1e-12  # keeps the square roots differentiable at a zero error
        pos = jnp.sqrt(terms["pos_sq"] / n_steady + tiny)
        att = jnp.sqrt(terms["att_sq"] / n_steady + tiny)
        bar = (terms["barrier_p"] / n_ticks + tiny) ** (1.0 / self.barrier_power) - tiny ** (1.0 / self.barrier_power)
        loss = (self.position * pos + self.attitude * att + self.saturation * terms["saturation"] / n_ticks
                + self.divergence * bar)
        if self.windup:
            loss = loss + self.windup * jnp.sqrt(terms["wrench_error_sq"] / n_ticks + tiny)
        bound = self.bound_score(max_error)
        return jnp.where(diverged, bound + self.divergence * bar if self.diverged == "approach" else bound, loss)

    def aggregate_loss(self, losses: jax.Array) -> jax.Array:
        """The batch loss from (B,) ℓ_i: their mean, or CVaR_α, the mean of the worst ⌈αB⌉."""
        if self.aggregate == "mean":
            return jnp.mean(losses)
        k = max(1, math.ceil(self.alpha * losses.shape[0]))
        return jnp.mean(jax.lax.top_k(losses, k)[0])

    def finish(self, terms: dict, diverged: jax.Array, n_ticks: int, n_steady: int,
               max_error: float) -> tuple[jax.Array, jax.Array]:
        """(batch loss, (B,) ℓ_i) from the terms summed over a run."""
        losses = self.per_scenario(terms, diverged, n_ticks, n_steady, max_error)
        return self.aggregate_loss(losses), losses

    def margin_penalty(self, radius: jax.Array) -> jax.Array:
        """max(ρ - (1 - ε), 0)^2 per person (0 while the margin holds)."""
        return jnp.maximum(radius - (1.0 - self.margin_epsilon), 0.0) ** 2
