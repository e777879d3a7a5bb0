"""Gain tuning by gradients through the closed loop (`coopjax tune`).

The pieces, in the order a step uses them:

* `GainSpace`: the tuned variable θ (a dict of arrays, one per gain field) and the smooth
  map θ -> `Gains`.  θ = 0 is the initial gain set.  Γ1, Γ2, Γ3 and σ are log-scaled
  (positive under any step); the adaptation gains are parametrised through their Euler
  factors ρ = Γ σ dt, bounded by a logistic map (below).  With ``tie`` one scalar scales
  each block and axis group (position, attitude, the arms' points; Γ_d; Γ_K; σ: 12 numbers
  for two arms), otherwise every entry has its own (51 for two arms); frozen fields keep
  their initial values.
* `Engine`: the loss over a batch of people (`coopjax.objective`) and its gradient, run
  chunk by chunk so that one compiled chunk program serves every horizon: reverse mode
  chains the vector-Jacobian products of the chunks backwards from the stored chunk-start
  states (nested checkpointing: the ticks inside a chunk are checkpointed too); forward
  mode carries the tangents of every θ entry through the chunks (`jax.jvp`, memory
  independent of the horizon).  A window of W ticks truncates the gradient: the state's
  cotangent (or tangent) is cut at every window start, so each window is differentiated
  from the states of the forward run.
* `tune`: optax steps on fresh people from a training seed stream, validation on a fixed
  held-out population every k steps, the best gains on validation kept, and everything
  needed to continue saved atomically after every step (`resume`).

The Euler bound.  The adaptive laws (10) advance by forward Euler over dt; their leakage
part d̂ ← d̂ - dt Γ_d σ (d̂ - d̂_0) is stable for 0 < Γ_d σ dt < 2 and does not overshoot for
< 1 (the README found Γσ dt >= 3 diverging).  The space keeps every factor
ρ_j = Γ_j σ dt (Γ_d and Γ_K, each joint) inside (0, `EULER_BOUND` = 1) by construction:
ρ = EULER_BOUND · sigmoid(u) and Γ = ρ / (σ dt), with u the tuned coordinate.  A frozen
Γ_d or Γ_K therefore keeps its ρ (Γ σ fixed) when σ is tuned.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree
from jax.sharding import NamedSharding, PartitionSpec

from coopjax import batch as B
from coopjax import devices as D
from coopjax import es as ES
from coopjax import experiments as E
from coopjax import gains as Gn
from coopjax import margin as Mg
from coopjax import metrics as Mt
from coopjax import montecarlo as MC
from coopjax import outputs, plots
from coopjax import rollout as RO
from coopjax import saturation as Sat
from coopjax._checks import is_integer, is_real
from coopjax._pytree import split_floats
from coopjax._xla import compile_seconds
from coopjax.objective import TERMS, Objective

#: Every adaptation Euler factor Γ_j σ dt stays in (0, EULER_BOUND) (`gains.EULER_BOUND`).
EULER_BOUND = Gn.EULER_BOUND
#: Gradient rows per CPU program: jaxlib 0.10.2's CPU runtime hangs (every thread idle, the
#: result never ready) on the chunk VJP at 8 scenarios and runs it at 2 (the tests); like
#: `batch.CPU_GROUP` for the forward, larger CPU batches go through it in groups.
CPU_GRAD_GROUP = 2
MODES = ("reverse", "forward")
#: How a run searches: Adam on the gradient, or CMA-ES (`coopjax.es`) on the values alone.
METHODS = ("gradient", "cmaes")
ADAPTIVE_FIELDS = ("gamma_d", "gamma_k")


# ----------------------------------------------------------------------------- the tuned variable


def _axis_groups(n_axes: int) -> np.ndarray:
    """The tie groups of an x-axis block: 0 position (s), 1 attitude (Θ), 2 the arms' p_i."""
    return np.concatenate([np.zeros(3, int), np.ones(3, int), np.full(n_axes - 6, 2)])


def _groups(tie: bool, field: str, size: int) -> np.ndarray:
    if field == "sigma" or field in Gn.LAW_FIELDS:
        return np.zeros((), int)
    if not tie:
        return np.arange(size)
    return _axis_groups(size) if field in ("gamma1", "gamma2", "gamma3") else np.zeros(size, int)


@dataclasses.dataclass(frozen=True)
class SpaceSpec:
    """The static settings of a `GainSpace`: dt (s), tie, freeze."""

    dt: float
    tie: bool
    freeze: tuple[str, ...]


def gains_of(spec: SpaceSpec, base: Gn.Gains, theta: dict) -> Gn.Gains:
    """θ -> Gains around `base` (`GainSpace`); pure, traceable in θ and base."""
    def expand(field):
        if field not in theta:
            return jnp.zeros(jnp.shape(getattr(base, field)), base.sigma.dtype)
        return theta[field][_groups(spec.tie, field, int(np.size(getattr(base, field))))]

    sigma = base.sigma * jnp.exp(expand("sigma"))
    out = {f: getattr(base, f) * jnp.exp(expand(f)) for f in ("gamma1", "gamma2", "gamma3")}
    for f in ADAPTIVE_FIELDS:
        rho0 = getattr(base, f) * base.sigma * spec.dt / EULER_BOUND
        u = jnp.log(rho0) - jnp.log1p(-rho0) + expand(f)
        out[f] = EULER_BOUND * jax.nn.sigmoid(u) / (sigma * spec.dt)
    for f in Gn.LAW_FIELDS:  # the windup remedies' numbers: logistic in (0, 1), else log-scaled
        v0 = getattr(base, f)
        if f not in theta:
            out[f] = v0
        elif f in Gn.UNIT_FIELDS:
            out[f] = jax.nn.sigmoid(jnp.log(v0) - jnp.log1p(-v0) + expand(f))
        else:
            out[f] = v0 * jnp.exp(expand(f))
    return Gn.Gains(**out, sigma=sigma)


@dataclasses.dataclass(frozen=True)
class GainSpace:
    """θ -> `Gains` around an initial gain set (module docstring).

    base: the initial `Gains` (θ = 0).  dt: the control period (s).  tie: one scalar per
    block and axis group.  freeze: fields kept at their initial values.  law: the
    controller's adaptive law; the numbers of the windup remedies are tuned only where the
    law reads them (`saturation.LAW_GAINS`: r_on for "freeze", d_max, k_max and proj_tol for
    "projection"), the paper's fields always (unless frozen).
    """

    base: Gn.Gains
    dt: float
    tie: bool = False
    freeze: tuple[str, ...] = ()
    law: str = "sigma"

    def __post_init__(self):
        Gn.validate(self.base)
        unknown = [f for f in self.freeze if f not in Gn.FIELDS]
        if unknown:
            raise ValueError(f"freeze (--freeze) names unknown field(s) {unknown}; allowed: {list(Gn.FIELDS)}")
        if self.law not in Sat.LAW_GAINS:
            raise ValueError(f"law (--law) must be one of {list(Sat.LAW_GAINS)}, got {self.law!r}")
        if not self.fields:
            raise ValueError("freeze (--freeze) leaves nothing to tune")
        sigma = float(self.base.sigma)
        if sigma <= 0:
            raise ValueError("gains.sigma must be > 0 to tune (the Euler factors Γ σ dt are the tuned coordinates)")
        Gn.check_euler_factors(self.base, self.dt)

    def groups(self, field: str) -> np.ndarray:
        """Index of the θ entry that each entry of `field` uses."""
        return _groups(self.tie, field, int(np.size(getattr(self.base, field))))

    @property
    def fields(self) -> tuple[str, ...]:
        read = Gn.PAPER_FIELDS + Sat.LAW_GAINS[self.law]
        return tuple(f for f in Gn.FIELDS if f in read and f not in self.freeze)

    def initial(self) -> dict[str, jax.Array]:
        """θ = 0: the initial gains."""
        dtype = self.base.sigma.dtype
        return {f: jnp.zeros(int(self.groups(f).max()) + 1, dtype) for f in self.fields}

    @property
    def size(self) -> int:
        return sum(int(self.groups(f).max()) + 1 for f in self.fields)

    @property
    def spec(self) -> SpaceSpec:
        """The static part of the map (hashable): what a compiled program fixes."""
        return SpaceSpec(dt=self.dt, tie=self.tie, freeze=self.freeze)

    def gains(self, theta: dict) -> Gn.Gains:
        """The gains of θ (smooth in θ; every Euler factor inside the bound)."""
        return gains_of(self.spec, self.base, theta)

    def describe(self) -> str:
        mode = "tied (one scalar per block and axis group)" if self.tie else "every entry"
        frozen = f", frozen: {', '.join(self.freeze)}" if self.freeze else ""
        return f"{self.size} tuned numbers, {mode}{frozen}"


# ----------------------------------------------------------------------------- loss and gradient


@dataclasses.dataclass
class Result:
    """What `Engine.value_and_grad` returns: the batch loss, its gradient (θ-shaped; None
    for a value alone), the per-scenario ℓ_i and diverged flags, the summed objective terms,
    and with a gradient, per person: the norm of that person's share of it (after the
    exclusions, before `person_clip`) and whether it was excluded as non-finite."""

    loss: float
    grad: dict | None
    losses: np.ndarray
    diverged: np.ndarray
    terms: dict
    person_norms: np.ndarray | None = None
    nonfinite: np.ndarray | None = None

    @property
    def grad_norm(self) -> float:
        return float(optax.global_norm(self.grad)) if self.grad is not None else float("nan")


def check_person_clip(person_clip: float | None) -> None:
    """Refuse a `combine_person_gradients` κ that is neither None nor a positive number."""
    if person_clip is not None and not (math.isfinite(person_clip) and person_clip > 0):
        raise ValueError(f"person_clip (--person-clip) must be a positive number, got {person_clip}")


def combine_person_gradients(shares: np.ndarray, diverged: np.ndarray, person_clip: float | None = None
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The batch gradient from each person's share of it: (its sum (P,), the shares' norms
    (n,), the non-finite mask (n,)).

    shares: (n, P) person i's term of the batch-loss gradient (the aggregate's weight
    included).  A diverged person is scored at the constant ℓ_bound, so its share is 0 by
    the objective; it is set to 0 here rather than computed, because the derivative of a
    step from a state at the divergence bound can overflow (0 · inf = NaN) and would poison
    the sum.  A person not flagged diverged whose share is still non-finite is excluded and
    counted (never a silent NaN).  person_clip κ (None: off): every share is scaled down to
    at most κ times the median norm of the non-zero shares, so that one person near the
    divergence bound, whose sensitivity grows without limit over a long horizon, cannot set
    the step's direction alone."""
    shares = np.where(np.asarray(diverged)[:, None], 0.0, shares)
    nonfinite = ~np.all(np.isfinite(shares), axis=1)
    shares = np.where(nonfinite[:, None], 0.0, shares)
    norms = np.linalg.norm(shares, axis=1)
    if person_clip is not None and np.any(norms > 0):
        bound = person_clip * np.median(norms[norms > 0])
        scale = np.ones_like(norms)
        big = norms > bound  # only these are scaled (a zero share stays zero, with no division by it)
        scale[big] = bound / norms[big]
        shares = shares * scale[:, None]
    return shares.sum(0), norms, nonfinite


def _chunk(config, objective, spec, plant, base, theta, loops, scenarios, reference, ticks, t, transient_end):
    """One chunk of the batch: (the next `LoopState`s, the objective's per-scenario terms).
    theta: one row per scenario (leaves (B, ...)), so that the people of a batch never share
    a derivative: the θ cotangent comes out per person, and a population of gain sets (one
    candidate per group of rows) runs in the same program."""
    def one(th, sc, lp):
        return RO.advance(plant, config, gains_of(spec, base, th), sc, reference, lp, ticks)
    new, rec = jax.vmap(one)(theta, scenarios, loops)
    return new, objective.chunk_terms(rec, t, transient_end, config.max_error)


def _in_floats(config, objective, spec, plant, base, scenarios, reference, ticks, t, transient_end, others, rebuild):
    """The chunk as a function of (θ, the loop states' floating leaves)."""
    def f(theta, floats):
        new, terms = _chunk(config, objective, spec, plant, base, theta, rebuild(floats, others), scenarios, reference,
                            ticks, t, transient_end)
        new_floats, new_others, _ = split_floats(new)
        return (new_floats, terms), new_others
    return f


_STATIC = ("config", "objective", "spec")


@functools.partial(jax.jit, static_argnames=_STATIC)
def chunk_forward(config, objective, spec, plant, base, theta, loops, scenarios, reference, ticks, t, transient_end):
    """jit: (next loops, terms) of one chunk."""
    return _chunk(config, objective, spec, plant, base, theta, loops, scenarios, reference, ticks, t, transient_end)


@functools.partial(jax.jit, static_argnames=_STATIC)
def chunk_vjp(config, objective, spec, plant, base, theta, loops, scenarios, reference, ticks, t, transient_end,
              g_floats, g_terms):
    """jit: the chunk's vector-Jacobian product, (cotangents of the next floats and of the
    terms) -> (cotangent of the θ rows (per person), cotangent of this chunk's floats)."""
    floats, others, rebuild = split_floats(loops)
    f = _in_floats(config, objective, spec, plant, base, scenarios, reference, ticks, t, transient_end, others, rebuild)
    _, pull, _ = jax.vjp(f, theta, floats, has_aux=True)
    return pull((g_floats, g_terms))


@functools.partial(jax.jit, static_argnames=_STATIC)
def chunk_jvp(config, objective, spec, plant, base, theta, loops, scenarios, reference, ticks, t, transient_end,
              d_theta, d_floats):
    """jit: the chunk with the tangents of every θ direction (leading axis P of d_theta, the
    same direction for every row, and of d_floats): (next loops, terms, next tangents of the
    floats, tangents of the terms, (P, B) per person)."""
    floats, others, rebuild = split_floats(loops)
    f = _in_floats(config, objective, spec, plant, base, scenarios, reference, ticks, t, transient_end, others, rebuild)
    rows = jax.tree_util.tree_leaves(theta)[0].shape[0]

    def one(dth, dfl):
        dth = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (rows,) + a.shape), dth)
        return jax.jvp(f, (theta, floats), (dth, dfl), has_aux=True)
    (new_floats, terms), (d_new, d_terms), new_others = jax.vmap(one, out_axes=(None, 0, None))(d_theta, d_floats)
    return rebuild(new_floats, new_others), terms, d_new, d_terms


@functools.partial(jax.jit, static_argnames=("config", "n_ticks"))
def initial_loops(config, n_ticks, plant, scenarios):
    """jit: the batch's initial `LoopState`s."""
    return jax.vmap(lambda sc: RO.initial_loop_state(plant, config, sc, n_ticks))(scenarios)


class Engine:
    """The tuning loss over a batch of people on a `Setup`, and its gradient w.r.t. θ.

    setup: the paper's setup (its full reference; the horizon picks how many ticks run).
    space: `GainSpace`.  objective: `Objective`.  chunk_ticks: ticks per compiled chunk.
    mode: "reverse" or "forward".  group: scenarios per program (default: the whole batch
    on a GPU, `CPU_GRAD_GROUP` per CPU device).  person_clip: `combine_person_gradients`'s
    κ (None: off).  The programs compile on first use and serve every batch of the same
    group size, every horizon and every window.
    """

    def __init__(self, setup: B.Setup, space: GainSpace, objective: Objective, chunk_ticks: int = B.CHUNK_TICKS,
                 mode: str = "reverse", group: int | None = None, mesh=None, person_clip: float | None = None):
        if mode not in MODES:
            raise ValueError(f"mode (--mode) must be one of {MODES}, got {mode!r}")
        check_person_clip(person_clip)
        self.person_clip = person_clip
        if chunk_ticks < 1:
            raise ValueError(f"chunk_ticks must be >= 1, got {chunk_ticks}")
        self.setup, self.space, self.objective, self.mode = setup, space, objective, mode
        self.chunk_ticks = chunk_ticks
        self.mesh = D.batch_mesh() if mesh is None else mesh
        cpu = self.mesh.devices.reshape(-1)[0].platform == "cpu"
        self.group = group if group is not None else (CPU_GRAD_GROUP * self.mesh.devices.size if cpu else None)
        # The programs are module-level jits keyed by the static settings, so every engine
        # of the same settings and shapes shares them.  The inputs arrive placed (scenarios
        # and states split over the mesh, θ and the reference replicated).
        self._static = dict(config=setup.config, objective=objective, spec=space.spec)

    def check(self, horizon_ticks: int, window_ticks: int | None = None) -> None:
        """Refuse a horizon outside the reference or a window that is not a multiple of the
        chunk (called by `value_and_grad`, and by `tune` before any work)."""
        n_all = self.setup.reference.n_ticks
        if not 1 <= horizon_ticks <= n_all:
            raise ValueError(f"horizon (--horizon) must be within the reference's "
                             f"{n_all * self.setup.config.controller.dt:g} s and at least one tick, "
                             f"got {horizon_ticks} ticks")
        if window_ticks is not None and (window_ticks < 1 or window_ticks % min(self.chunk_ticks, horizon_ticks)):
            raise ValueError(f"window (--window) must be a positive multiple of the {self.chunk_ticks}-tick chunk, "
                             f"got {window_ticks} ticks")

    def steady_window(self, horizon_ticks: int) -> tuple[float, int]:
        """(the transient/steady split (s), the number of steady ticks) of a horizon."""
        transient_end = Mt.transient_end_for(horizon_ticks * self.setup.config.controller.dt)
        t = np.asarray(self.setup.reference.t)[:horizon_ticks]
        return transient_end, max(int(np.sum(t >= transient_end)), 1)

    # --- a whole batch
    def _groups(self, size):
        return B.batch_groups(size, self.mesh, cpu_group=self.group) if self.group else \
            ([range(size)], D.padded_size(size, self.mesh))

    def value_and_grad(self, theta: dict, scenarios: RO.Scenario, horizon_ticks: int, window_ticks: int | None = None,
                       grad: bool = True, per_person: bool = False) -> Result:
        """The batch loss of `scenarios` over the first `horizon_ticks` ticks and (with
        `grad`) its gradient w.r.t. θ, in this engine's mode, truncated to windows of
        `window_ticks` (a multiple of the chunk) if given; the people's shares of it are
        combined by `combine_person_gradients` (this engine's `person_clip`).
        per_person: θ holds one row per scenario (leaves (n, ...)), e.g. a population of
        candidates each repeated over its people; values only (grad=False)."""
        self.check(horizon_ticks, window_ticks)
        if per_person and grad:
            raise ValueError("per-person θ rows give values only: pass grad=False")
        setup, ref = self.setup, self.setup.reference
        n_all = ref.n_ticks
        transient_end, n_steady = self.steady_window(horizon_ticks)
        t_all = np.asarray(ref.t)
        max_error = setup.config.max_error
        size = int(np.shape(scenarios.adaptive)[0])
        thetas = theta if per_person else jax.tree_util.tree_map(
            lambda a: np.broadcast_to(np.asarray(a), (size,) + np.shape(a)), theta)
        study = B.Study.of(setup, scenarios, range(size))
        loops_all = jax.tree_util.tree_map(np.asarray, initial_loops(setup.config, n_all, setup.plant, scenarios))
        groups, per = self._groups(size)
        whole = lambda tree: D.replicate(tree, self.mesh)  # noqa: E731
        ref_d, te = whole(ref), whole(np.asarray(transient_end, t_all.dtype))
        fixed = (whole(setup.plant), whole(self.space.base))
        spans = B.chunks(horizon_ticks, self.chunk_ticks)
        spans_d = [(a, b, whole(np.arange(a, b, dtype=np.int32)), whole(t_all[a:b])) for a, b in spans]
        cut = (lambda a: a > 0 and a % window_ticks == 0) if window_ticks else (lambda a: False)
        common = dict(**self._static, plant=fixed[0], base=fixed[1], reference=ref_d, transient_end=te)

        forward_mode = grad and self.mode == "forward"
        flat, unravel = ravel_pytree(jax.tree_util.tree_map(lambda a: a[0], thetas))
        if forward_mode:
            basis = whole(jax.vmap(unravel)(jnp.eye(flat.size, dtype=flat.dtype)))
            tangents = NamedSharding(self.mesh, PartitionSpec(None, D.BATCH_AXIS))  # (P, batch, ...)
        runs = []  # per group: (rows, θ rows, scenarios, chunk-start states, terms, tangents of the terms, final)
        for rows in groups:
            sc, lp = B.placed_batch(study, self.mesh, rows, per, loops_all)
            th = D.shard_batch(D.pad(B.take(thetas, rows), per), self.mesh)
            starts, terms, d_terms = [], None, None
            if forward_mode:  # (P, per, ...) placed as chunk_jvp returns them, so one program serves every chunk
                d_floats = jax.tree_util.tree_map(
                    lambda a: jax.device_put(jnp.zeros((flat.size,) + a.shape, a.dtype), tangents),
                    split_floats(lp)[0])
            for a, _b, ticks, t in spans_d:
                starts.append(lp)
                if forward_mode:
                    if cut(a):
                        d_floats = jax.tree_util.tree_map(jnp.zeros_like, d_floats)
                    lp, part, d_floats, d_part = chunk_jvp(**common, theta=th, loops=lp, scenarios=sc, ticks=ticks,
                                                           t=t, d_theta=basis, d_floats=d_floats)
                    d_terms = d_part if d_terms is None else jax.tree_util.tree_map(jnp.add, d_terms, d_part)
                else:
                    lp, part = chunk_forward(**common, theta=th, loops=lp, scenarios=sc, ticks=ticks, t=t)
                terms = part if terms is None else jax.tree_util.tree_map(jnp.add, terms, part)
            runs.append((rows, th, sc, starts, terms, d_terms, lp))

        def host(tree, n):
            return D.unpad(D.gather(tree), n)
        all_terms = {k: np.concatenate([host(r[4][k], len(r[0])) for r in runs]) for k in TERMS}
        diverged = np.concatenate([host(r[6].diverged, len(r[0])) for r in runs])

        def loss_of(terms):
            return self.objective.finish(terms, diverged, horizon_ticks, n_steady, max_error)
        (loss, losses), g_terms = jax.value_and_grad(loss_of, has_aux=True)(all_terms)
        result = Result(loss=float(loss), grad=None, losses=np.asarray(losses), diverged=diverged,
                        terms=all_terms)
        if not grad:
            return result

        shares, offset = [], 0  # per group: (rows, P) each person's share of the gradient
        for rows, th, sc, starts, terms, d_terms, final in runs:
            n = len(rows)
            g_group = {k: D.pad(np.asarray(g_terms[k])[offset:offset + n], per) for k in TERMS}
            g_group = {k: np.where(np.arange(per) < n, v, 0.0).astype(v.dtype) for k, v in g_group.items()}
            offset += n
            if forward_mode:  # (P, per) tangents of the terms, weighted per person
                share = sum(np.asarray(D.gather(d_terms[k])).T * g_group[k][:, None] for k in TERMS)
                shares.append(share[:n])
                continue
            g_terms_d = D.shard_batch(g_group, self.mesh)
            g_floats = jax.tree_util.tree_map(jnp.zeros_like, split_floats(final)[0])
            total = jax.tree_util.tree_map(jnp.zeros_like, th)
            for (a, _b, ticks, t), lp in zip(reversed(spans_d), reversed(starts)):
                g_theta, g_floats = chunk_vjp(**common, theta=th, loops=lp, scenarios=sc, ticks=ticks, t=t,
                                              g_floats=g_floats, g_terms=g_terms_d)
                total = jax.tree_util.tree_map(jnp.add, total, g_theta)
                if cut(a):
                    g_floats = jax.tree_util.tree_map(jnp.zeros_like, g_floats)
            rows_flat = jax.vmap(lambda row: ravel_pytree(row)[0])(total)
            shares.append(host(rows_flat, n))
        summed, norms, nonfinite = combine_person_gradients(np.concatenate(shares), diverged, self.person_clip)
        result.grad = jax.tree_util.tree_map(np.asarray, unravel(jnp.asarray(summed, flat.dtype)))
        result.person_norms, result.nonfinite = norms, nonfinite
        return result


def margin_penalty_program(setup: B.Setup, space: GainSpace, objective: Objective, settle_ticks: int = Mg.SETTLE_TICKS):
    """jit(θ, people) -> (w_margin · mean_i penalty(ρ_i), its gradient w.r.t. θ): the
    optional stability-margin term of the tuning loss (`Objective.margin`), per person at
    the grasp equilibrium (`coopjax.margin`)."""
    def penalty(theta, people):
        gains = space.gains(theta)
        radius = jax.vmap(lambda sc: Mg.stability_margin(setup.plant, setup.config, gains, sc, setup.reference,
                                                          settle_ticks))(people)
        return objective.margin * jnp.mean(objective.margin_penalty(jnp.where(jnp.isfinite(radius), radius, 2.0)))
    return jax.jit(jax.value_and_grad(penalty))


# ----------------------------------------------------------------------------- the run


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """The settings of a tuning run (saved with it; a resumed run must match them).

    init: "table_i", "sigma_500" or a gains JSON file.  tie, freeze: `GainSpace`.
    batch: people per step.  steps: optimizer steps.  horizon, window, chunk (s): the
    rollout of a step, the truncation window (None: the whole horizon) and the compiled
    chunk.  mode: "reverse" | "forward".  objective, alpha, weights (position, attitude,
    saturation, divergence), margin_weight: `Objective`.
    lr, warmup, clip: Adam with a linear warmup over `warmup` steps, cosine decay to lr/10,
    and `clip_by_global_norm(clip)`.  val_every, val_n, val_horizon (s), val_seed: the
    held-out validation.  seed: the training people's seed stream.  dtype: "float64" or
    "float32".  group: scenarios per program (None: the engine's default).  val_margin: how
    many of the validation people get their stability margin (`coopjax.margin`) at each
    validation (0: none; one Jacobian of the tick per person).  person_clip: each person's
    share of a step's gradient is clipped to this many times the median share's norm
    (`combine_person_gradients`; None: off).  method: "gradient" (Adam on the gradient) or
    "cmaes" (`coopjax.es`: every generation scores `popsize` candidates, None: pycma's
    default, on the step's `batch` people; es_sigma: its initial step size in θ).
    allocation, law, effort_scale, r_on, d_max, k_max, proj_tol: the controller variant
    (`experiments.Variant`); the law's numbers are tuned with the paper's gains
    (`GainSpace`).
    """

    init: str = "sigma_500"
    tie: bool = True
    freeze: tuple[str, ...] = ()
    batch: int = 256
    steps: int = 100
    horizon: float = 5.0
    window: float | None = None
    chunk: float = 1.0
    mode: str = "reverse"
    objective: str = "mean"
    alpha: float = 0.1
    weights: tuple[float, float, float, float] = (100.0, 10.0, 1.0, 10.0)
    margin_weight: float = 0.0
    lr: float = 0.05
    warmup: int = 5
    clip: float = 1.0
    val_every: int = 10
    val_n: int = 512
    val_horizon: float = E.DURATION
    val_seed: int = 1_000_003
    seed: int = 0
    dtype: str = "float64"
    group: int | None = None
    val_margin: int = 0
    person_clip: float | None = None
    method: str = "gradient"
    popsize: int | None = None
    es_sigma: float = ES.SIGMA0
    allocation: str = "pinv"
    law: str = "sigma"
    effort_scale: float = 1.0
    r_on: float | None = None
    d_max: float | None = None
    k_max: float | None = None
    proj_tol: float | None = None

    @property
    def variant(self) -> E.Variant:
        """The controller variant of the run (its fields are flat here, so that config.json and a
        refused resume name each one)."""
        return E.Variant(**{f.name: getattr(self, f.name) for f in dataclasses.fields(E.Variant)})

    def __post_init__(self):
        self.variant  # noqa: B018 (refuses unknown names and bad numbers, naming the flag)
        checks = [("batch (--batch)", self.batch, 1), ("steps (--steps)", self.steps, 1),
                  ("val_every (--val-every)", self.val_every, 1), ("val_n (--val-n)", self.val_n, 1)]
        if self.group is not None:
            checks.append(("group (--group)", self.group, 1))
        for name, value, low in checks:
            if not (is_integer(value) and value >= low):
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        for name in ("horizon", "chunk", "val_horizon"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} (--{name.replace('_', '-')}) must be a positive number of seconds, got {v}")
        if self.window is not None and not (math.isfinite(self.window) and self.window > 0):
            raise ValueError(f"window (--window) must be a positive number of seconds, got {self.window}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr (--lr) must be > 0, got {self.lr}")
        if not self.clip > 0:
            raise ValueError(f"clip (--clip) must be > 0, got {self.clip}")
        check_person_clip(self.person_clip)
        if self.warmup < 0:
            raise ValueError(f"warmup (--warmup) must be >= 0, got {self.warmup}")
        if self.mode not in MODES:
            raise ValueError(f"mode (--mode) must be one of {MODES}, got {self.mode!r}")
        if self.method not in METHODS:
            raise ValueError(f"method (--method) must be one of {METHODS}, got {self.method!r}")
        if self.method == "cmaes" and self.margin_weight:
            raise ValueError("margin_weight (--margin-weight) is a term of the gradient method; "
                             "it is not offered with --method cmaes")
        ES.check_settings(self.es_sigma, self.popsize)
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype!r}")
        if not (isinstance(self.val_margin, (int, np.integer)) and 0 <= self.val_margin <= self.val_n):
            raise ValueError(f"val_margin (--val-margin) must be an integer in [0, val_n = {self.val_n}], "
                             f"got {self.val_margin!r}")
        for name in ("seed", "val_seed"):
            if not 0 <= getattr(self, name) < 2**32:
                raise ValueError(f"{name} (--{name.replace('_', '-')}) must be in [0, 2^32), got {getattr(self, name)}")
        self.make_objective()  # validates objective and alpha

    def make_objective(self) -> Objective:
        p, a, s, d = self.weights
        return Objective(position=p, attitude=a, saturation=s, divergence=d, aggregate=self.objective, alpha=self.alpha,
                         margin=self.margin_weight)

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}


def default_optimizer(config: TuneConfig) -> optax.GradientTransformation:
    """Adam with warmup and cosine decay, after clipping the gradient's global norm."""
    warmup = min(max(config.warmup, 1), config.steps)
    schedule = optax.warmup_cosine_decay_schedule(0.0, config.lr, warmup, max(config.steps, warmup + 1),
                                                  end_value=config.lr / 10)
    return optax.chain(optax.clip_by_global_norm(config.clip), optax.adam(schedule))


def training_seed(seed: int, step: int) -> int:
    """The seed of the people of training step `step` (a stream independent of `val_seed`)."""
    return int(np.random.SeedSequence([seed, step, 0x7475]).generate_state(1, np.uint32)[0])


def _ticks(seconds: float, dt: float) -> int:
    return max(1, round(seconds / dt))


# --- checkpoint


CHECKPOINT = "checkpoint.npz"


@dataclasses.dataclass
class RunState:
    """Everything a run needs to continue: θ, the optimizer state, the next step, the best θ
    on validation (and its score and step) and the history so far."""

    theta: dict
    opt_state: object
    step: int
    best_theta: dict
    best_score: float
    best_step: int
    history: list


def save_checkpoint(folder: Path, state: RunState, config: TuneConfig) -> None:
    """checkpoint.npz (arrays and the history as JSON, one file, written atomically)."""
    arrays = {f"theta.{k}": np.asarray(v) for k, v in state.theta.items()}
    arrays |= {f"best.{k}": np.asarray(v) for k, v in state.best_theta.items()}
    if isinstance(state.opt_state, ES.CMAES):
        arrays["cmaes"] = np.frombuffer(state.opt_state.to_bytes(), dtype=np.uint8)
    else:
        arrays |= {f"opt.{i}": np.asarray(v) for i, v in enumerate(jax.tree_util.tree_leaves(state.opt_state))}
    meta = {"step": state.step, "best_score": state.best_score if math.isfinite(state.best_score) else None, "best_step": state.best_step,
            "config": config.to_json(), "history": state.history}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    outputs.write_npz(folder / CHECKPOINT, **arrays)


def load_checkpoint(folder: Path, config: TuneConfig, theta0: dict, opt_state0) -> RunState:
    """The run state saved in folder; refuses a corrupt file or one of another run.

    A larger ``steps`` than the checkpoint's extends the run (the usual way to go on with a
    finished run: the step its end only validated is then made; Adam's cosine schedule
    stretches over the new length from the step reached); every other changed setting, and
    fewer steps, are refused naming the setting."""
    path = folder / CHECKPOINT
    if not path.is_file():
        raise ValueError(f"--resume {folder}: no {CHECKPOINT} there")
    data = outputs.load_npz(path)
    try:
        meta = json.loads(bytes(data.pop("meta")).decode())
    except (KeyError, ValueError) as err:
        raise ValueError(f"--resume: {path} is corrupt or incomplete ({type(err).__name__}: {err})") from err
    saved = meta.get("config", {})
    now = config.to_json()
    defaults = TuneConfig().to_json()  # a setting added since the checkpoint was written ran at its default
    saved_steps = int(saved.get("steps", defaults["steps"]))
    if now["steps"] < saved_steps:
        raise ValueError(f"--resume {folder}: the run has steps {saved_steps}; a resume may keep or extend it "
                         f"(--steps >= {saved_steps}), got {now['steps']}")
    diff = [k for k in now if k != "steps" and saved.get(k, defaults[k]) != now[k]]
    if diff:
        k = diff[0]
        raise ValueError(f"--resume {folder}: the checkpoint is of another run: {k} is {saved.get(k)!r} there, "
                         f"{now[k]!r} now" + (f" (and {len(diff) - 1} more setting(s))" if len(diff) > 1 else ""))
    if isinstance(opt_state0, ES.CMAES):
        if "cmaes" not in data:
            raise ValueError(f"--resume {folder}: {CHECKPOINT} holds no CMA-ES state")
        opt_state = ES.CMAES.from_bytes(bytes(data.pop("cmaes")))
    else:
        leaves0, treedef = jax.tree_util.tree_flatten(opt_state0)
        opt = [data.get(f"opt.{i}") for i in range(len(leaves0))]
        if any(o is None or np.shape(o) != np.shape(l0) for o, l0 in zip(opt, leaves0)) or \
                any(k.startswith("opt.") and int(k[4:]) >= len(leaves0) for k in data):
            raise ValueError(f"--resume {folder}: the optimizer state in {CHECKPOINT} does not match this run's")
        opt_state = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(o, l0.dtype) for o, l0 in zip(opt, leaves0)])
    theta, best = {}, {}
    for k, v in theta0.items():
        if np.shape(data.get(f"theta.{k}")) != np.shape(v) or np.shape(data.get(f"best.{k}")) != np.shape(v):
            raise ValueError(f"--resume {folder}: θ[{k}] in {CHECKPOINT} does not have the shape {np.shape(v)}")
        theta[k] = jnp.asarray(data[f"theta.{k}"], v.dtype)
        best[k] = jnp.asarray(data[f"best.{k}"], v.dtype)
    step = int(meta["step"])
    if now["steps"] > saved_steps and step == saved_steps + 1:  # finished: its last step was only validated
        step = saved_steps
    return RunState(theta=theta, opt_state=opt_state, step=step, best_theta=best,
                    best_score=float("inf") if meta["best_score"] is None else float(meta["best_score"]),
                    best_step=int(meta["best_step"]), history=meta["history"])


# --- validation


def validate(engine: Engine, theta: dict, people: RO.Scenario, horizon_ticks: int) -> dict:
    """The held-out people's objective and Monte Carlo statistics at θ (forward only)."""
    res = engine.value_and_grad(theta, people, horizon_ticks, grad=False)
    _, n_steady = engine.steady_window(horizon_ticks)
    pos = np.sqrt(res.terms["pos_sq"] / n_steady)
    att = np.sqrt(res.terms["att_sq"] / n_steady)
    out = {"val_loss": res.loss, "val_diverged_share": float(res.diverged.mean())}
    for name, v in (("att", att), ("pos", pos)):
        st = MC.batch_statistics(v, res.diverged)
        out |= {f"val_{name}_p50": float(st["p50"]), f"val_{name}_p95": float(st["p95"]),
                f"val_{name}_cvar10": float(st["cvar"])}
    return out


@functools.partial(jax.jit, static_argnames=("config", "settle_ticks"))
def margin_program(config, settle_ticks, plant, gains, scenario, held):
    """jit: one person's stability margin (`coopjax.margin.stability_margin`) on the held
    reference `held` (one tick).  The plant, gains and reference are arguments, so every
    setup of the same loop settings and settle ticks shares one compiled program."""
    return Mg.stability_margin(plant, config, gains, scenario, held, settle_ticks)


def margins(setup: B.Setup, gains: Gn.Gains, people: RO.Scenario, settle_ticks: int = Mg.SETTLE_TICKS) -> np.ndarray:
    """(B,) stability margins (`coopjax.margin`) of the people at these gains, one person
    per call of one compiled program (`margin_program`; a vmapped batch of Jacobians hangs
    jaxlib 0.10.2's CPU runtime at 32 people)."""
    held = Mg.held_reference(setup.reference)
    n = int(np.shape(people.adaptive)[0])
    # Host arrays in: a weakly typed leaf (a gain of jnp.full(7, 0.6)) would compile the program again.
    gains, people = (jax.tree_util.tree_map(np.asarray, tree) for tree in (gains, people))
    return np.array([float(margin_program(setup.config, settle_ticks, setup.plant, gains,
                                          jax.tree_util.tree_map(lambda a, i=i: a[i], people), held))
                     for i in range(n)])


# --- the loop


HISTORY_KEYS = ("step", "loss", "grad_norm", "train_diverged_share", "grad_nonfinite", "person_grad_p50",
                "person_grad_max", "es_best", "es_step_size", "scenario_seconds", "wall_s", "compile_s", "val_loss",
                "val_diverged_share", "val_att_p50", "val_att_p95", "val_att_cvar10", "val_pos_p50", "val_pos_p95",
                "val_pos_cvar10", "val_margin_p50", "val_margin_max")


def es_generation(engine: Engine, es: ES.CMAES, generation: int, people: RO.Scenario, horizon_ticks: int) -> dict:
    """One CMA-ES generation: its λ candidates, each scored by the objective's aggregate
    over the same `people` (λ x n rows of one batched run, one θ row per scenario), told
    to `es`.  Returns the history's fields: the candidates' mean score ("loss"), the best
    score, the diverged share over every row and pycma's step size."""
    candidates = es.ask(generation)
    lam, n = len(candidates), int(np.shape(people.adaptive)[0])
    thetas = [es.theta(x) for x in candidates]
    rows = {f: np.repeat(np.stack([th[f] for th in thetas]), n, axis=0) for f in thetas[0]}
    tiled = jax.tree_util.tree_map(lambda a: np.concatenate([np.asarray(a)] * lam), people)
    res = engine.value_and_grad(rows, tiled, horizon_ticks, grad=False, per_person=True)
    scores = np.array([float(engine.objective.aggregate_loss(jnp.asarray(ls))) for ls in res.losses.reshape(lam, n)])
    es.tell(candidates, scores)
    return {"loss": float(scores.mean()), "es_best": float(scores.min()),
            "train_diverged_share": float(res.diverged.mean()), "es_step_size": es.step_size}


def initial_gains(init: str, dtype) -> Gn.Gains:
    """--init: a gain set of `experiments.gain_sets` or a gains JSON file (two arms)."""
    try:
        return E.named_gains(init, dtype)
    except ValueError as err:
        if "--gains must be one of" in str(err):
            raise ValueError(f"--init must be one of {sorted(E.gain_sets(dtype))} or a gains .json file, "
                             f"got {init!r}") from None
        raise


def tune(config: TuneConfig, out_dir, resume: bool = False, optimizer: optax.GradientTransformation | None = None,
         progress: bool = True, setup: B.Setup | None = None, ranges: MC.SamplerRanges | None = None,
         stop_after: int | None = None, time_budget_s: float | None = None) -> RunState:
    """Run (or, with `resume`, continue) a tuning run into `out_dir` (see the module
    docstring): after every step the checkpoint is saved; at the end `write_outputs`.
    optimizer: any optax `GradientTransformation` (default `default_optimizer`).
    ranges: the sampler's ranges for training and validation (default `SamplerRanges()`).
    stop_after: stop after this many steps of this call (as a kill would; for tests).
    time_budget_s: stop, with the outputs written, once the run's time after compilation
    (its wall time less the time spent compiling, summed over every resumed call: the
    history's ``wall_s - compile_s``) reaches this many seconds, so that tuners whose
    programs compile for different lengths get the same time to search.  The θ reached
    is validated before the stop (so that the last steps can give the best gains), every
    call makes at least one step, and a later ``resume`` with a larger budget goes on."""
    from tqdm.auto import tqdm

    if time_budget_s is not None and not (is_real(time_budget_s) and math.isfinite(time_budget_s)
                                          and time_budget_s >= 0):  # 0: stop after this call's first step
        raise ValueError(f"time budget (--time-budget) must be a finite number of seconds >= 0, "
                         f"got {time_budget_s!r}")
    out = Path(out_dir)
    ranges = MC.SamplerRanges() if ranges is None else ranges
    dtype = B.float_dtype(config.dtype)
    variant = config.variant
    setup = setup or E.paper_setup(E.DURATION, dtype, variant=variant)
    dt = setup.config.controller.dt
    space = GainSpace(variant.apply(initial_gains(config.init, dtype)), dt, tie=config.tie, freeze=config.freeze,
                      law=variant.law)
    objective = config.make_objective()
    engine = Engine(setup, space, objective, _ticks(config.chunk, dt), config.mode, config.group,
                    person_clip=config.person_clip)
    margin_term = margin_penalty_program(setup, space, objective) if objective.margin > 0 else None
    horizon, val_horizon = _ticks(config.horizon, dt), _ticks(config.val_horizon, dt)
    window = _ticks(config.window, dt) if config.window else None
    engine.check(horizon, window)  # bad settings are refused before any work
    engine.check(val_horizon)
    theta0 = space.initial()
    if config.method == "cmaes":
        opt0 = ES.CMAES(theta0, config.es_sigma, config.popsize, config.seed)
    else:
        optimizer = optimizer or default_optimizer(config)
        opt0 = optimizer.init(theta0)
    if resume:
        if out.is_dir():  # a missing --resume folder is refused by load_checkpoint, and not created
            outputs.output_dir(out, "--resume")
        state = load_checkpoint(out, config, theta0, opt0)
    else:
        if (out / CHECKPOINT).exists():
            raise ValueError(f"--out {out} holds a tuning run already: pass --resume {out} to continue it, "
                             "or name another folder")
        outputs.claim_folder(out, "coopjax tune")  # another command's run, or other files, are refused
        state = RunState(theta0, opt0, 0, theta0, float("inf"), -1, [])
    outputs.write_manifest(out, "coopjax tune", config.to_json(), complete=False)
    outputs.write_json(out / "config.json", config.to_json())
    val_people = MC.sample_scenarios(config.val_seed, config.val_n, ranges, dtype=dtype)
    scenario_s = state.history[-1]["scenario_seconds"] if state.history else 0.0
    wall0 = time.perf_counter() - (state.history[-1]["wall_s"] if state.history else 0.0)
    compile0 = compile_seconds() - ((state.history[-1].get("compile_s") or 0.0) if state.history else 0.0)

    bar = tqdm(total=config.steps, initial=state.step, unit="step", desc="tune", disable=not progress)
    done_here = 0
    def out_of_time():  # checked before a step, once this call has made one
        spent = (time.perf_counter() - wall0) - (compile_seconds() - compile0)
        return time_budget_s is not None and done_here > 0 and spent >= time_budget_s

    while state.step <= config.steps:
        k = state.step
        stopping = out_of_time()
        if state.history and state.history[-1]["step"] == k:
            row = state.history.pop()  # θ_k was validated by a run stopped for time: go on from there
        else:
            row = {key: None for key in HISTORY_KEYS} | {"step": k}
        if (k % config.val_every == 0 or k == config.steps or stopping) and row.get("val_loss") is None:
            v = validate(engine, state.theta, val_people, val_horizon)
            if config.val_margin:
                radius = margins(setup, space.gains(state.theta), B.take(val_people, range(config.val_margin)))
                v |= {"val_margin_p50": float(np.median(radius)), "val_margin_max": float(np.max(radius))}
            scenario_s += config.val_n * val_horizon * dt
            row |= v
            if v["val_loss"] < state.best_score:
                state.best_theta, state.best_score, state.best_step = state.theta, v["val_loss"], k
        if k < config.steps and not stopping:
            people = MC.sample_scenarios(training_seed(config.seed, k), config.batch, ranges, dtype=dtype)
            if config.method == "cmaes":
                es = state.opt_state
                row |= es_generation(engine, es, k, people, horizon)
                state.theta = jax.tree_util.tree_map(jnp.asarray, es.theta(es.mean()))
                scenario_s += es.popsize * config.batch * horizon * dt
            else:
                res = engine.value_and_grad(state.theta, people, horizon, window)
                if margin_term is not None:
                    value, g = margin_term(state.theta, people)
                    res.loss += float(value)
                    res.grad = jax.tree_util.tree_map(lambda a, b: a + np.asarray(b), res.grad, g)
                updates, state.opt_state = optimizer.update(res.grad, state.opt_state, state.theta)
                state.theta = optax.apply_updates(state.theta, updates)
                scenario_s += config.batch * horizon * dt
                live = res.person_norms[~res.diverged]
                row |= {"loss": res.loss, "grad_norm": res.grad_norm,
                        "train_diverged_share": float(res.diverged.mean()), "grad_nonfinite": int(res.nonfinite.sum()),
                        "person_grad_p50": float(np.median(live)) if live.size else None,
                        "person_grad_max": float(np.max(live)) if live.size else None}
        row |= {"scenario_seconds": scenario_s, "wall_s": time.perf_counter() - wall0,
                "compile_s": compile_seconds() - compile0}
        state.history.append(row)
        if not stopping:  # a stop for time validated θ_k and leaves its step to a resume
            state.step = k + 1
        save_checkpoint(out, state, config)
        if stopping:
            break
        bar.update(1 if k < config.steps else 0)
        bar.set_postfix(loss=row["loss"], val_div=row["val_diverged_share"], grad=row["grad_norm"])
        done_here += 1
        if stop_after is not None and done_here >= stop_after:
            bar.close()
            return state
    bar.close()
    files = write_outputs(out, state, config, space)
    outputs.write_manifest(out, "coopjax tune", config.to_json(), complete=True,
                           files=[out / CHECKPOINT, out / "config.json", *files])
    return state


def write_outputs(out: Path, state: RunState, config: TuneConfig, space: GainSpace) -> list[Path]:
    """gains.json (best on validation), history.csv, learning_curve.png, summary.md."""
    best = space.gains(state.best_theta)
    Gn.save_gains(best, out / "gains.json")

    def write_csv(f):
        w = csv.DictWriter(f, fieldnames=HISTORY_KEYS)
        w.writeheader()
        for row in state.history:
            w.writerow({k: ("" if row.get(k) is None else row[k]) for k in HISTORY_KEYS})
    outputs.atomic_write(out / "history.csv", write_csv, binary=False)
    fig = plots.learning_curve(state.history, out / "learning_curve.png")
    outputs.write_text(out / "summary.md", summary_text(state, config, space) + "\n")
    return [out / "gains.json", out / "history.csv", fig, out / "summary.md"]


def summary_text(state: RunState, config: TuneConfig, space: GainSpace) -> str:
    """What the run did and what its best gains give on the held-out people."""
    vals = [r for r in state.history if r.get("val_loss") is not None]
    first, best = vals[0], next(r for r in vals if r["step"] == state.best_step)
    cols = ("val_loss", "val_diverged_share", "val_att_p50", "val_att_p95", "val_att_cvar10", "val_pos_p50",
            "val_pos_p95", "val_pos_cvar10") + (("val_margin_p50", "val_margin_max") if config.val_margin else ())
    done, last = min(state.step, config.steps), state.history[-1]
    if config.method == "cmaes":
        search = (f"CMA-ES (pycma, λ = {state.opt_state.popsize}, initial step {config.es_sigma:g} in θ), every "
                  f"candidate scored on the step's {config.batch} people over {config.horizon:g} s")
    else:
        search = (f"{config.batch} people per step over {config.horizon:g} s ({config.mode} mode"
                  f"{f', windows of {config.window:g} s' if config.window else ''}"
                  f"{f', person clip {config.person_clip:g}' if config.person_clip else ''}), lr {config.lr:g}")
    lines = [f"# Tuning run ({config.method}): {done} {'' if done == config.steps else f'of {config.steps} '}steps "
             f"from {config.init}", "",
             f"{space.describe()}; {search}, objective "
             f"{config.objective}{f' (alpha {config.alpha:g})' if config.objective == 'cvar' else ''}, "
             f"{config.dtype}; validation: {config.val_n} held-out people (seed {config.val_seed}) over "
             f"{config.val_horizon:g} s every {config.val_every} steps.", "",
             "| gains | " + " | ".join(cols) + " |", "|" + " --- |" * (len(cols) + 1),
             "| initial (step 0) | " + " | ".join(f"{first[c]:.4g}" for c in cols) + " |",
             f"| best (step {state.best_step}) | " + " | ".join(f"{best[c]:.4g}" for c in cols) + " |", "",
             f"Simulated scenario-seconds: {last['scenario_seconds']:,.0f}; wall time {last['wall_s']:.0f} s, "
             f"of which {last.get('compile_s') or 0.0:.0f} s compiling.", "", "Best gains (gains.json):", "", "```",
             json.dumps(Gn.gains_to_dict(space.gains(state.best_theta))), "```"]
    return "\n".join(lines)
