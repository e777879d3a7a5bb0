"""The two searches of a tuning run behind one interface, as optax's init/update: the
gradient (an optax optimizer on the estimated gradient of the objective) and CMA-ES
(pycma's ask/tell on the objective's values).  `tune` drives either through `Searcher`:

    state = searcher.init(theta0)
    theta, state, fields = searcher.step(state, theta, people, horizon_ticks, k)

and the checkpoint stores and restores the state through `state_arrays` / `restore`, so
neither branches on the method."""

from __future__ import annotations

import dataclasses
from typing import Protocol

import jax
import jax.numpy as jnp
import numpy as np
import optax

from coopjax import rollout
from coopjax.tuning import es, estimators
from coopjax.tuning.config import TuneConfig, _ticks, default_optimizer, directions_seed
from coopjax.tuning.engine import Engine


class Searcher(Protocol):
    """A search over θ (the free coordinates of `GainSpace`)."""

    def init(self, theta0: dict):
        """The search's state at θ0."""

    def step(self, state, theta: dict, people: rollout.Scenario, horizon_ticks: int, k: int
             ) -> tuple[dict, object, dict]:
        """Step k on `people` over `horizon_ticks`: the next θ, the next state and the
        history's fields of the step (its "scenarios": the rollouts it simulated)."""

    def state_arrays(self, state) -> dict[str, np.ndarray]:
        """The state as named arrays of the checkpoint."""

    def restore(self, arrays: dict[str, np.ndarray], state0):
        """The state `state_arrays` stored, checked against this run's `state0`; raises
        ValueError saying what the arrays hold instead ("holds ...")."""

    def describe(self, config: TuneConfig, state) -> str:
        """The search in a phrase of the run's summary."""


@dataclasses.dataclass(frozen=True)
class GradientSearch:
    """optax steps on the gradient estimate of `estimators.estimate` (first order, zeroth
    order or their blend; truncation windows of `window_ticks`), plus the stability margin's
    penalty where the objective has one (`margin_term`: θ, people -> value, gradient)."""

    engine: Engine
    config: TuneConfig
    optimizer: optax.GradientTransformation
    window_ticks: int | None = None
    margin_term: object = None

    def init(self, theta0: dict):
        return self.optimizer.init(theta0)

    def step(self, state, theta, people, horizon_ticks, k):
        search = self.config.search
        est = estimators.estimate(self.engine, theta, people, horizon_ticks, search.estimator, search.zo_pairs,
                                  search.zo_scale, seed=directions_seed(self.config.seed, k),
                                  window_ticks=self.window_ticks)
        res = dataclasses.replace(est.first, grad=est.grad, loss=est.loss)
        if self.margin_term is not None:
            value, g = self.margin_term(theta, people)
            res.loss += float(value)
            res.grad = jax.tree_util.tree_map(lambda a, b: a + np.asarray(b), res.grad, g)
        updates, state = self.optimizer.update(res.grad, state, theta)
        theta = optax.apply_updates(theta, updates)
        live = res.person_norms[~res.diverged] if res.person_norms is not None else np.zeros(0)
        return theta, state, {
            "loss": res.loss, "grad_norm": res.grad_norm, "train_diverged_share": float(res.diverged.mean()),
            "grad_nonfinite": int(res.nonfinite.sum()) if res.nonfinite is not None else None,
            "person_grad_p50": float(np.median(live)) if live.size else None,
            "person_grad_max": float(np.max(live)) if live.size else None,
            "alpha": est.alpha, "first_var": est.first_var, "zeroth_var": est.zeroth_var,
            "estimator_gap": est.gap, "scenarios": est.rows}

    def state_arrays(self, state):
        return {f"opt.{i}": np.asarray(v) for i, v in enumerate(jax.tree_util.tree_leaves(state))}

    def restore(self, arrays, state0):
        leaves0, treedef = jax.tree_util.tree_flatten(state0)
        opt = [arrays.get(f"opt.{i}") for i in range(len(leaves0))]
        if any(o is None or np.shape(o) != np.shape(l0) for o, l0 in zip(opt, leaves0)) or \
                any(k.startswith("opt.") and int(k[4:]) >= len(leaves0) for k in arrays):
            raise ValueError("holds an optimizer state that does not match this run's")
        return jax.tree_util.tree_unflatten(treedef, [jnp.asarray(o, l0.dtype) for o, l0 in zip(opt, leaves0)])

    def describe(self, config, state):
        s = config.search
        estimate = {"first": f"{s.mode} mode", "zeroth": f"zeroth-order, {s.zo_pairs} antithetic pairs of "
                    f"scale {s.zo_scale:g}", "blend": f"{s.mode} mode blended with zeroth-order, "
                    f"{s.zo_pairs} pairs of scale {s.zo_scale:g}"}[s.estimator]
        return (f"{config.batch} people per step over {config.horizon:g} s ({estimate}"
                f"{f', windows of {s.window:g} s' if s.window else ''}"
                f"{f', person clip {s.person_clip:g}' if s.person_clip else ''}), lr {s.lr:g}")


@dataclasses.dataclass(frozen=True)
class EvolutionSearch:
    """CMA-ES generations (`es.CMAES`, pycma): each generation's λ candidates scored by the
    objective's aggregate over the same people (λ x n rows of one batched run), told to
    the strategy; θ is the strategy's mean."""

    engine: Engine
    config: TuneConfig

    def init(self, theta0: dict):
        search = self.config.search
        return es.CMAES(theta0, search.es_sigma, search.popsize, self.config.seed)

    def step(self, state, theta, people, horizon_ticks, k):
        candidates = state.ask(k)
        scores, res = estimators.candidate_scores(self.engine, [state.theta(x) for x in candidates], people,
                                                  horizon_ticks)
        state.tell(candidates, scores)
        theta = jax.tree_util.tree_map(jnp.asarray, state.theta(state.mean()))
        return theta, state, {
            "loss": float(scores.mean()), "es_best": float(scores.min()),
            "train_diverged_share": float(res.diverged.mean()), "es_step_size": state.step_size,
            "scenarios": state.popsize * self.config.batch}

    def state_arrays(self, state):
        return {"cmaes": np.frombuffer(state.to_bytes(), dtype=np.uint8)}

    def restore(self, arrays, state0):
        if "cmaes" not in arrays:
            raise ValueError("holds no CMA-ES state")
        return es.CMAES.from_bytes(bytes(arrays["cmaes"]))

    def describe(self, config, state):
        return (f"CMA-ES (pycma, λ = {state.popsize}, initial step {config.search.es_sigma:g} in θ), every "
                f"candidate scored on the step's {config.batch} people over {config.horizon:g} s")


def _gradient(config, engine, dt, optimizer, margin_term) -> GradientSearch:
    window = _ticks(config.search.window, dt) if config.search.window else None
    return GradientSearch(engine, config, optimizer or default_optimizer(config), window, margin_term)


#: The searches by `Search.method`: (config, engine, dt, optimizer, margin_term) -> Searcher.
SEARCHERS = {"gradient": _gradient,
             "cmaes": lambda config, engine, dt, optimizer, margin_term: EvolutionSearch(engine, config)}


def searcher(config: TuneConfig, engine: Engine, dt: float, optimizer: optax.GradientTransformation | None = None,
             margin_term=None) -> Searcher:
    """The search `config.search.method` names: the gradient with `optimizer` (default
    `default_optimizer(config)`) and the margin's penalty `margin_term`, or CMA-ES."""
    return SEARCHERS[config.search.method](config, engine, dt, optimizer, margin_term)
