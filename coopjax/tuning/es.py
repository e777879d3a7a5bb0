"""The evolution-strategy baseline of the tuner: CMA-ES (pycma) on the tuner's θ.

CMA-ES (Hansen's covariance-matrix adaptation; the `cma` package) searches the same
variable as the gradient tuner (`coopjax.tuning.GainSpace`: θ = 0 is the initial gain set,
the Euler factors bounded by construction) and scores a candidate by the same objective
(`coopjax.objective`) over the same training people.  A generation asks λ candidates and
scores every one of them on the step's people (common random numbers: the ranking
compares gain sets, not people), all λ x n rows in one batched program (`tuning.Engine` with
one θ row per scenario), then tells pycma the scores.  Its mean is the run's current θ
(validated like the gradient tuner's).

This module is the thin adapter: a picklable normal sampler reseeded per generation, so a
run killed and resumed draws the same candidates, and the flat-vector <-> θ map.  The loop
is `coopjax.tuning.tune` (``TuneConfig.method = "cmaes"``).
"""

from __future__ import annotations

import pickle

import cma
import numpy as np

#: Initial step size in θ coordinates (log-scales and logistic coordinates): 0.3 is about
#: ±35% on a gain.
SIGMA0 = 0.3


class _Normal:
    """N(0, 1) draws for pycma from a generator this run owns (pycma's default is NumPy's
    global state, which a resumed process does not restore)."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def __call__(self, *shape):
        return self.rng.standard_normal(shape)


def check_settings(sigma0: float, popsize: int | None) -> None:
    """Refuse an initial step size that is not a positive number or a population below 2."""
    if not (np.isfinite(sigma0) and sigma0 > 0):
        raise ValueError(f"es_sigma (--es-sigma) must be a positive number, got {sigma0}")
    if popsize is not None and not (isinstance(popsize, (int, np.integer)) and popsize >= 2):
        raise ValueError(f"popsize (--popsize) must be an integer >= 2, got {popsize!r}")


class CMAES:
    """CMA-ES over the flat θ of `theta0` (a dict of arrays; the search starts at θ0).

    sigma0: the initial step size.  popsize: λ (None: pycma's 4 + ⌊3 ln P⌋).  seed: the
    run's seed; generation k draws from the stream (seed, k)."""

    def __init__(self, theta0: dict, sigma0: float = SIGMA0, popsize: int | None = None, seed: int = 0):
        check_settings(sigma0, popsize)
        self._layout = [(k, np.shape(v), np.asarray(v).dtype) for k, v in sorted(theta0.items())]
        flat = np.concatenate([np.ravel(np.asarray(theta0[k], np.float64)) for k, _, _ in self._layout])
        self.seed = seed
        self._normal = _Normal(seed)
        opts = {"randn": self._normal, "verbose": -9, "seed": np.nan}
        if popsize is not None:
            opts["popsize"] = int(popsize)
        self.es = cma.CMAEvolutionStrategy(flat, sigma0, opts)

    @property
    def popsize(self) -> int:
        return int(self.es.popsize)

    def ask(self, generation: int) -> np.ndarray:
        """(λ, P) candidates of this generation."""
        self._normal.rng = np.random.default_rng([self.seed, generation])
        return np.asarray(self.es.ask())

    def tell(self, candidates: np.ndarray, scores: np.ndarray) -> None:
        """Update the distribution from the candidates' scores (lower is better).  A
        non-finite score (cannot happen with the objective's bound score) is refused."""
        scores = np.asarray(scores, np.float64)
        if not np.all(np.isfinite(scores)):
            raise ValueError(f"CMA-ES got non-finite scores {scores.tolist()}")
        self.es.tell(list(candidates), scores.tolist())

    def theta(self, x: np.ndarray) -> dict:
        """θ of a flat vector (its fields in sorted order, each raveled)."""
        out, i = {}, 0
        for k, shape, dtype in self._layout:
            n = int(np.prod(shape))
            out[k] = np.asarray(x[i:i + n], dtype).reshape(shape)
            i += n
        return out

    def mean(self) -> np.ndarray:
        """The distribution's mean (P,): the run's current estimate."""
        return np.asarray(self.es.mean)

    @property
    def step_size(self) -> float:
        return float(self.es.sigma)

    def to_bytes(self) -> bytes:
        return pickle.dumps(self)

    @staticmethod
    def from_bytes(data: bytes) -> CMAES:
        es = pickle.loads(data)
        if not isinstance(es, CMAES):
            raise ValueError("the checkpoint's CMA-ES state is not a CMAES")
        return es
