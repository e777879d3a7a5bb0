"""The tuning loss over a batch of people and its first-order gradient w.r.t. θ (`Engine`).

The loss (`coopjax.objective`) is run chunk by chunk, so that one compiled chunk program
(`coopjax.tuning.programs`) serves every horizon: reverse mode chains the vector-Jacobian
products of the chunks backwards from the stored chunk-start states (nested
checkpointing: the ticks inside a chunk are checkpointed too); forward mode carries the
tangents of every θ entry through the chunks (`jax.jvp`, memory independent of the
horizon).  A window of W ticks truncates the gradient: the state's cotangent (or tangent)
is cut at every window start, so each window is differentiated from the states of the
forward run.  Each person's share of the gradient is kept (`Result.shares`): the
estimators (`coopjax.tuning.estimators`) take its variance from them.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.flatten_util import ravel_pytree
from jax.sharding import NamedSharding, PartitionSpec

from coopjax import batch
from coopjax import devices
from coopjax import metrics
from coopjax import rollout
from coopjax._pytree import split_floats
from coopjax.objective import TERMS, Objective
from coopjax.tuning.programs import chunk_forward, chunk_jvp, chunk_vjp, initial_loops
from coopjax.tuning.space import GainSpace

#: Gradient rows per CPU program: jaxlib 0.10.2's CPU runtime hangs (every thread idle, the
#: result never ready) on the chunk VJP at 8 scenarios and runs it at 2 (the tests); like
#: `batch.CPU_GROUP` for the forward, larger CPU batches go through it in groups.
CPU_GRAD_GROUP = 2
#: Forward-mode rows per CPU program.  With every θ direction's tangent folded into their
#: right-hand sides, the JVP's batched triangular solves of 2 people are large enough for
#: jaxlib 0.10.2 to split them over the CPU's thread pool and wait for the parts
#: (`ParallelBatchMap`); two such solves at once on a 2-thread pool wait for each other
#: forever (seen in the test suite).  One person per program keeps every solve whole.
CPU_JVP_GROUP = 1
MODES = ("reverse", "forward")

@dataclasses.dataclass
class Result:
    """What `Engine.value_and_grad` returns: the batch loss, its gradient (θ-shaped; None
    for a value alone), the per-scenario ℓ_i and diverged flags, the summed objective terms,
    and with a gradient, per person: the norm of that person's share of it (after the
    exclusions, before `person_clip`), whether it was excluded as non-finite, and the
    shares themselves as summed into the gradient ((n, P) in the flat θ order of
    `jax.flatten_util.ravel_pytree`; the estimators take the gradient's variance from them)."""

    loss: float
    grad: dict | None
    losses: np.ndarray
    diverged: np.ndarray
    terms: dict
    person_norms: np.ndarray | None = None
    nonfinite: np.ndarray | None = None
    shares: np.ndarray | None = None

    @property
    def grad_norm(self) -> float:
        return float(optax.tree.norm(self.grad)) if self.grad is not None else float("nan")


def check_person_clip(person_clip: float | None) -> None:
    """Refuse a `combine_person_gradients` κ that is neither None nor a positive number."""
    if person_clip is not None and not (math.isfinite(person_clip) and person_clip > 0):
        raise ValueError(f"person_clip (--person-clip) must be a positive number, got {person_clip}")


def combine_person_gradients(shares: np.ndarray, diverged: np.ndarray, person_clip: float | None = None,
                             keep_diverged: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The batch gradient from each person's share of it: (its sum (P,), the shares' norms
    (n,), the non-finite mask (n,)); `person_shares` says how the shares are kept."""
    kept, norms, nonfinite = person_shares(shares, diverged, person_clip, keep_diverged)
    return kept.sum(0), norms, nonfinite


def person_shares(shares: np.ndarray, diverged: np.ndarray, person_clip: float | None = None,
                  keep_diverged: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each person's share of the batch gradient as it is summed: (the kept shares (n, P),
    their norms before clipping (n,), the non-finite mask (n,)).

    shares: (n, P) person i's term of the batch-loss gradient (the aggregate's weight
    included).  A diverged person is scored at the constant ℓ_bound, so its share is 0 by
    the objective; it is set to 0 here rather than computed, because the derivative of a
    step from a state at the divergence bound can overflow (0 · inf = NaN) and would poison
    the sum.  A person not flagged diverged whose share is still non-finite is excluded and
    counted (never a silent NaN).  keep_diverged (the objective's ``diverged="approach"``):
    a diverged person's share is its barrier's gradient over the ticks it stayed bounded,
    kept where it is finite (and excluded and counted like any other where it is not).
    person_clip κ (None: off): every share is scaled down to
    at most κ times the median norm of the non-zero shares, so that one person near the
    divergence bound, whose sensitivity grows without limit over a long horizon, cannot set
    the step's direction alone."""
    if not keep_diverged:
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
    return shares, norms, nonfinite


class Engine:
    """The tuning loss over a batch of people on a `Setup`, and its gradient w.r.t. θ.

    setup: the paper's setup (its full reference; the horizon picks how many ticks run).
    space: `GainSpace`.  objective: `Objective`.  chunk_ticks: ticks per compiled chunk.
    mode: "reverse" or "forward".  group: scenarios per program (default: the whole batch
    on a GPU; per CPU device `CPU_GRAD_GROUP` in reverse mode, `CPU_JVP_GROUP` in forward).
    person_clip: `combine_person_gradients`'s κ (None: off).  The programs compile on first
    use and serve every batch of the same group size, every horizon and every window.
    """

    def __init__(self, setup: batch.Setup, space: GainSpace, objective: Objective, chunk_ticks: int = batch.CHUNK_TICKS,
                 mode: str = "reverse", group: int | None = None, mesh=None, person_clip: float | None = None):
        if mode not in MODES:
            raise ValueError(f"mode (--mode) must be one of {MODES}, got {mode!r}")
        check_person_clip(person_clip)
        self.person_clip = person_clip
        if chunk_ticks < 1:
            raise ValueError(f"chunk_ticks must be >= 1, got {chunk_ticks}")
        self.setup, self.space, self.objective, self.mode = setup, space, objective, mode
        self.chunk_ticks = chunk_ticks
        self.mesh = devices.batch_mesh() if mesh is None else mesh
        cpu = self.mesh.devices.reshape(-1)[0].platform == "cpu"
        per_device = CPU_JVP_GROUP if mode == "forward" else CPU_GRAD_GROUP
        self.group = group if group is not None else (per_device * self.mesh.devices.size if cpu else None)
        # The programs are module-level jits keyed by the static settings, so every engine
        # of the same settings and shapes shares them.  The inputs arrive placed (scenarios
        # and states split over the mesh, θ and the reference replicated).
        # The chunk programs read only the objective's per-tick terms, not how a diverged
        # person is scored nor the precursor's weight, so every such setting shares them.
        shared = dataclasses.replace(objective, diverged="constant", windup=0.0)
        self._static = dict(config=setup.config, objective=shared, spec=space.spec)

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
        transient_end = metrics.transient_end_for(horizon_ticks * self.setup.config.controller.dt)
        t = np.asarray(self.setup.reference.t)[:horizon_ticks]
        return transient_end, max(int(np.sum(t >= transient_end)), 1)

    # --- a whole batch
    def _groups(self, size):
        return batch.batch_groups(size, self.mesh, cpu_group=self.group) if self.group else \
            ([range(size)], devices.padded_size(size, self.mesh))

    def value_and_grad(self, theta: dict, scenarios: rollout.Scenario, horizon_ticks: int,
                       window_ticks: int | None = None, grad: bool = True, per_person: bool = False) -> Result:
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
        study = batch.Study.of(setup, scenarios, range(size))
        loops_all = jax.tree_util.tree_map(np.asarray, initial_loops(setup.config, n_all, setup.plant, scenarios))
        groups, per = self._groups(size)
        whole = lambda tree: devices.replicate(tree, self.mesh)  # noqa: E731
        ref_d, te = whole(ref), whole(np.asarray(transient_end, t_all.dtype))
        fixed = (whole(setup.plant), whole(self.space.base))
        spans = batch.chunks(horizon_ticks, self.chunk_ticks)
        spans_d = [(a, b, whole(np.arange(a, b, dtype=np.int32)), whole(t_all[a:b])) for a, b in spans]
        cut = (lambda a: a > 0 and a % window_ticks == 0) if window_ticks else (lambda a: False)
        common = dict(**self._static, plant=fixed[0], base=fixed[1], reference=ref_d, transient_end=te)

        forward_mode = grad and self.mode == "forward"
        flat, unravel = ravel_pytree(jax.tree_util.tree_map(lambda a: a[0], thetas))
        if forward_mode:
            basis = whole(jax.vmap(unravel)(jnp.eye(flat.size, dtype=flat.dtype)))
            tangents = NamedSharding(self.mesh, PartitionSpec(None, devices.BATCH_AXIS))  # (P, batch, ...)
        runs = []  # per group: (rows, θ rows, scenarios, chunk-start states, terms, tangents of the terms, final)
        for rows in groups:
            sc, lp = batch.placed_batch(study, self.mesh, rows, per, loops_all)
            th = devices.shard_batch(devices.pad(batch.take(thetas, rows), per), self.mesh)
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
            return devices.unpad(devices.gather(tree), n)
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
            g_group = {k: devices.pad(np.asarray(g_terms[k])[offset:offset + n], per) for k in TERMS}
            g_group = {k: np.where(np.arange(per) < n, v, 0.0).astype(v.dtype) for k, v in g_group.items()}
            offset += n
            if forward_mode:  # (P, per) tangents of the terms, weighted per person
                share = sum(np.asarray(devices.gather(d_terms[k])).T * g_group[k][:, None] for k in TERMS)
                shares.append(share[:n])
                continue
            g_terms_d = devices.shard_batch(g_group, self.mesh)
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
        kept, norms, nonfinite = person_shares(np.concatenate(shares), diverged, self.person_clip,
                                               keep_diverged=self.objective.diverged == "approach")
        summed = kept.sum(0)
        result.grad = jax.tree_util.tree_map(np.asarray, unravel(jnp.asarray(summed, flat.dtype)))
        result.person_norms, result.nonfinite, result.shares = norms, nonfinite, kept
        return result
