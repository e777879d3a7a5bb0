"""Gradient estimators of the tuning loss: first-order, zeroth-order, and their blend.

The first-order estimate ĝ1 is the `Engine`'s gradient through the rollouts, the sum of
the people's shares s_i (n people, P tuned numbers).  It is blind to divergence: a
diverged person scores the constant bound, so its share is 0, and a person about to
diverge has a derivative that grows without limit.  Its variance over people is estimated
from the shares,

    V1 = n · Σ_j var_i(s_ij)                                             (trace of Cov ĝ1)

The zeroth-order estimate ĝ0 (Gaussian smoothing, antithetic pairs) needs values only, so
it runs through the forward program and sees every person's score, the diverged ones' too:
for K directions u_k ~ N(0, I_P) and a scale s (in θ units),

    g_k = (L(θ + s u_k) - L(θ - s u_k)) / (2 s) · u_k,    ĝ0 = mean_k g_k,
    V0 = Σ_j var_k(g_kj) / K                                             (trace of Cov ĝ0)

with every candidate scored on the same people (common random numbers), so the people's
spread cancels in each difference.  E[g_k] is the gradient of the smoothed loss
E_u L(θ + s u), which is the gradient itself where L is quadratic over the scale s.

The blend (the α-order estimator of Suh et al., "Do differentiable simulators give better
policy gradients?", ICML 2022) is ĝ = α ĝ1 + (1 - α) ĝ0 with α chosen per step from the
estimators' variances and their disagreement D = |ĝ1 - ĝ0|:

    α = min(V0 / (V0 + V1), z √V0 / D)

the first term the inverse-variance weight (the least-variance unbiased blend when both
estimate the same gradient), the second the bound that keeps the blend inside the
zeroth-order estimate's z-sigma ball, |ĝ - ĝ0| = α D <= z √V0: where the first-order
estimate disagrees with the values by more than their noise explains (divergence, a
discontinuity), its weight falls.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from coopjax import rollout
from coopjax.tuning.engine import Engine, Result

ESTIMATORS = ("first", "zeroth", "blend")
#: The blend's bound: the blended gradient stays within BLEND_Z standard deviations of the
#: zeroth-order estimate.
BLEND_Z = 3.0


def check_settings(estimator: str, pairs: int, scale: float) -> None:
    """Refuse an unknown estimator, a number of pairs below 2 or a non-positive scale."""
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator (--estimator) must be one of {list(ESTIMATORS)}, got {estimator!r}")
    if not (isinstance(pairs, (int, np.integer)) and not isinstance(pairs, bool) and pairs >= 2):
        raise ValueError(f"zo_pairs (--zo-pairs) must be an integer >= 2, got {pairs!r}")
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"zo_scale (--zo-scale) must be a positive number, got {scale!r}")


def directions(seed: int, pairs: int, size: int) -> np.ndarray:
    """(K, P) standard normal directions u_k of the antithetic pairs, from `seed`."""
    return np.random.default_rng(seed).standard_normal((pairs, size))


def zeroth_order(plus: np.ndarray, minus: np.ndarray, u: np.ndarray, scale: float) -> tuple[np.ndarray, float]:
    """(ĝ0 (P,), V0 the trace of its covariance) from the losses L(θ ± s u_k) (K,) each
    (module docstring)."""
    samples = ((np.asarray(plus) - np.asarray(minus)) / (2.0 * scale))[:, None] * u
    k = samples.shape[0]
    return samples.mean(0), float(samples.var(0, ddof=1).sum() / k)


def first_order_variance(shares: np.ndarray) -> float:
    """V1, the trace of the covariance of the first-order estimate Σ_i s_i, from the
    people's shares (n, P) (module docstring)."""
    n = shares.shape[0]
    return float(n * shares.var(0, ddof=1).sum()) if n > 1 else 0.0


def blend_weight(g1: np.ndarray, v1: float, g0: np.ndarray, v0: float, z: float = BLEND_Z) -> float:
    """α, the first-order estimate's weight in the blend (module docstring)."""
    if v0 + v1 == 0.0:
        return 1.0
    alpha = v0 / (v0 + v1)
    gap = float(np.linalg.norm(np.asarray(g1) - np.asarray(g0)))
    if gap > 0.0:
        alpha = min(alpha, z * math.sqrt(v0) / gap)
    return float(alpha)


def blend(g1: np.ndarray, g0: np.ndarray, alpha: float) -> np.ndarray:
    """α ĝ1 + (1 - α) ĝ0."""
    return alpha * np.asarray(g1) + (1.0 - alpha) * np.asarray(g0)


@dataclasses.dataclass
class Estimate:
    """One step's gradient estimate.

    grad: θ-shaped.  loss: the batch loss at θ.  alpha: the first-order estimate's weight
    (1: first-order alone, 0: zeroth-order alone).  first_var, zeroth_var: V1, V0 (None
    where that estimator did not run).  gap: |ĝ1 - ĝ0| (blend only).  first: the engine's
    `Result` at θ (losses, diverged, person norms; values only for "zeroth").  rows: the
    scenarios simulated for this estimate (people x candidates)."""

    grad: dict
    loss: float
    alpha: float
    first_var: float | None
    zeroth_var: float | None
    gap: float | None
    first: Result
    rows: int


def candidate_scores(engine: Engine, thetas: list[dict], people: rollout.Scenario,
                     horizon_ticks: int) -> tuple[np.ndarray, Result]:
    """The batch loss (the objective's aggregate) of each θ of `thetas`, every one scored on
    the same `people` (common random numbers), all in one batched forward run (one θ row per
    scenario); with the run's `Result`.  CMA-ES scores its generations with it too."""
    n, c = int(np.shape(people.adaptive)[0]), len(thetas)
    rows = {f: np.repeat(np.stack([np.asarray(th[f]) for th in thetas]), n, axis=0) for f in thetas[0]}
    tiled = jax.tree_util.tree_map(lambda a: np.concatenate([np.asarray(a)] * c), people)
    res = engine.value_and_grad(rows, tiled, horizon_ticks, grad=False, per_person=True)
    scores = np.array([float(engine.objective.aggregate_loss(jnp.asarray(ls))) for ls in res.losses.reshape(c, n)])
    return scores, res


def estimate(engine: Engine, theta: dict, people: rollout.Scenario, horizon_ticks: int, estimator: str = "first",
             pairs: int = 8, scale: float = 0.05, seed: int = 0, window_ticks: int | None = None,
             alpha: float | None = None) -> Estimate:
    """The gradient of the batch loss of `people` at θ by `estimator` ("first", "zeroth"
    or "blend"; module docstring).  pairs K, scale s, seed: the antithetic directions.
    window_ticks: the first-order estimate's truncation (`Engine.value_and_grad`).  alpha:
    a fixed blend weight in [0, 1] instead of the variance rule (blend only)."""
    check_settings(estimator, pairs, scale)
    if alpha is not None and not (estimator == "blend" and 0.0 <= alpha <= 1.0):
        raise ValueError(f"alpha must be in [0, 1] and only with the blend, got {alpha!r} with {estimator!r}")
    n = int(np.shape(people.adaptive)[0])
    flat, unravel = ravel_pytree(jax.tree_util.tree_map(jnp.asarray, theta))
    to_theta = lambda x: jax.tree_util.tree_map(np.asarray, unravel(jnp.asarray(x, flat.dtype)))  # noqa: E731
    first = g1 = v1 = None
    rows = 0
    if estimator in ("first", "blend"):
        first = engine.value_and_grad(theta, people, horizon_ticks, window_ticks)
        g1, v1 = np.asarray(first.shares.sum(0)), first_order_variance(first.shares)
        rows += n
        if estimator == "first":
            return Estimate(first.grad, first.loss, 1.0, v1, None, None, first, rows)
    u = directions(seed, pairs, flat.size)
    x0 = np.asarray(flat)
    candidates = [to_theta(x0 + scale * d) for d in u] + [to_theta(x0 - scale * d) for d in u]
    if first is None:  # the loss at θ itself, for the history: one more candidate
        candidates.append(to_theta(x0))
    scores, res = candidate_scores(engine, candidates, people, horizon_ticks)
    rows += len(candidates) * n
    g0, v0 = zeroth_order(scores[:pairs], scores[pairs:2 * pairs], u, scale)
    if first is None:
        centre = Result(loss=float(scores[-1]), grad=None, losses=res.losses[-n:], diverged=res.diverged[-n:],
                        terms={k: v[-n:] for k, v in res.terms.items()})
        return Estimate(to_theta(g0), centre.loss, 0.0, None, v0, None, centre, rows)
    a = blend_weight(g1, v1, g0, v0) if alpha is None else float(alpha)
    gap = float(np.linalg.norm(g1 - g0))
    return Estimate(to_theta(blend(g1, g0, a)), first.loss, a, v1, v0, gap, first, rows)
