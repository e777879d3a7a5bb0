"""The tuner's compiled programs: one chunk of the closed loop over a batch of people,
forward, with its vector-Jacobian product (reverse mode) and with the tangents of every θ
direction (forward mode); the batch's initial loop states; one person's stability margin
and the optional margin penalty.

Each is a module-level jit keyed by its static settings (the loop config, the objective,
the space's `SpaceSpec`): the plant, the base gains, θ, the people and the reference are
arguments, so every engine of the same settings and shapes shares one compiled program.
θ comes in one row per scenario (leaves (B, ...)), so that the people of a batch never share
a derivative: the θ cotangent comes out per person, and a population of gain sets (one
candidate per group of rows) runs in the same program.

Each program takes XLA options of its own from ``COOPJAX_XLA_OPTIONS_<NAME>``, read at
import (NAME: CHUNK_FORWARD, CHUNK_VJP, CHUNK_JVP, MARGIN_PROGRAM, MARGIN_PENALTY):
``name=value`` pairs of XLA's debug options separated by commas or spaces, over
``XLA_FLAGS`` for that program alone.  ``xla_backend_optimization_level=0`` compiles a
program faster and runs it slower, which pays where a run calls a program few times (the
test suite sets it for the forward-mode chunk and the margin, docs/testing.md).  An unknown
name fails the program's first compile, naming it.
"""

from __future__ import annotations

import os
import re

import jax
import jax.numpy as jnp
import numpy as np

from coopjax import batch
import coopjax.gains
from coopjax import margin
from coopjax import precision
from coopjax import rollout
from coopjax._pytree import split_floats
from coopjax.objective import Objective
from coopjax.tuning.space import GainSpace, gains_of

OPTIONS_ENV = "COOPJAX_XLA_OPTIONS_"


def parse_compiler_options(text: str, source: str) -> dict[str, str]:
    """{name: value} of ``"name=value name=value"`` (commas or spaces between pairs, a
    leading ``--`` allowed, as in ``XLA_FLAGS``); a value may be a comma-separated list
    (``xla_disable_hlo_passes=a,b``): a comma separates pairs only before the next
    ``name=``.  `source` names the setting in the error."""
    options = {}
    for pair in re.split(r"[\s,]+(?=[^\s,=]+=)|\s+", text.strip()):
        if not pair:
            continue
        pair = pair.rstrip(",")
        name, sep, value = pair.removeprefix("--").partition("=")
        if not sep or not name or not value:
            raise ValueError(f"{source}: {pair!r} is not name=value (e.g. xla_backend_optimization_level=0)")
        options[name] = value
    return options


def compiler_options(program: str) -> dict[str, str] | None:
    """The XLA options of one program from ``COOPJAX_XLA_OPTIONS_<PROGRAM>`` (None: none set)."""
    variable = OPTIONS_ENV + program.upper()
    return parse_compiler_options(os.environ.get(variable, ""), variable) or None


def _chunk(config, objective, spec, plant, base, theta, loops, scenarios, reference, ticks, t, transient_end):
    """One chunk of the batch: (the next `LoopState`s, the objective's per-scenario terms).
    theta: one row per scenario (leaves (B, ...)), so that the people of a batch never share
    a derivative: the θ cotangent comes out per person, and a population of gain sets (one
    candidate per group of rows) runs in the same program."""
    def one(th, sc, lp):
        return rollout.advance(plant, config, gains_of(spec, base, th), sc, reference, lp, ticks)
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


@precision.jit(static_argnames=_STATIC, compiler_options=compiler_options("chunk_forward"))
def chunk_forward(config, objective, spec, plant, base, theta, loops, scenarios, reference, ticks, t, transient_end):
    """jit: (next loops, terms) of one chunk."""
    return _chunk(config, objective, spec, plant, base, theta, loops, scenarios, reference, ticks, t, transient_end)


@precision.jit(static_argnames=_STATIC, compiler_options=compiler_options("chunk_vjp"))
def chunk_vjp(config, objective, spec, plant, base, theta, loops, scenarios, reference, ticks, t, transient_end,
              g_floats, g_terms):
    """jit: the chunk's vector-Jacobian product, (cotangents of the next floats and of the
    terms) -> (cotangent of the θ rows (per person), cotangent of this chunk's floats)."""
    floats, others, rebuild = split_floats(loops)
    f = _in_floats(config, objective, spec, plant, base, scenarios, reference, ticks, t, transient_end, others, rebuild)
    _, pull, _ = jax.vjp(f, theta, floats, has_aux=True)
    return pull((g_floats, g_terms))


@precision.jit(static_argnames=_STATIC, compiler_options=compiler_options("chunk_jvp"))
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


@precision.jit(static_argnames=("config", "n_ticks"))
def initial_loops(config, n_ticks, plant, scenarios):
    """jit: the batch's initial `LoopState`s."""
    return jax.vmap(lambda sc: rollout.initial_loop_state(plant, config, sc, n_ticks))(scenarios)


@precision.jit(static_argnames=("config", "settle_ticks"),
                   compiler_options=compiler_options("margin_program"))
def margin_program(config, settle_ticks, plant, gains, scenario, held):
    """jit: one person's stability margin (`coopjax.margin.stability_margin`) on the held
    reference `held` (one tick).  The plant, gains and reference are arguments, so every
    setup of the same loop settings and settle ticks shares one compiled program."""
    return margin.stability_margin(plant, config, gains, scenario, held, settle_ticks)


def margins(setup: batch.Setup, gains: coopjax.gains.Gains, people: rollout.Scenario,
            settle_ticks: int = margin.SETTLE_TICKS) -> np.ndarray:
    """(B,) stability margins (`coopjax.margin`) of the people at these gains, one person
    per call of one compiled program (`margin_program`; a vmapped batch of Jacobians hangs
    jaxlib 0.10.2's CPU runtime at 32 people)."""
    held = margin.held_reference(setup.reference)
    n = int(np.shape(people.adaptive)[0])
    # Host arrays in: a weakly typed leaf (a gain of jnp.full(7, 0.6)) would compile the program again.
    gains, people = (jax.tree_util.tree_map(np.asarray, tree) for tree in (gains, people))
    return np.array([float(margin_program(setup.config, settle_ticks, setup.plant, gains,
                                          jax.tree_util.tree_map(lambda a, i=i: a[i], people), held))
                     for i in range(n)])


def margin_penalty_program(setup: batch.Setup, space: GainSpace, objective: Objective,
                           settle_ticks: int = margin.SETTLE_TICKS):
    """jit(θ, people) -> (w_margin · mean_i penalty(ρ_i), its gradient w.r.t. θ): the
    optional stability-margin term of the tuning loss (`Objective.margin`), per person at
    the grasp equilibrium (`coopjax.margin`)."""
    def penalty(theta, people):
        gains = space.gains(theta)
        radius = jax.vmap(lambda sc: margin.stability_margin(setup.plant, setup.config, gains, sc, setup.reference,
                                                          settle_ticks))(people)
        return objective.margin * jnp.mean(objective.margin_penalty(jnp.where(jnp.isfinite(radius), radius, 2.0)))
    return precision.jit(jax.value_and_grad(penalty), compiler_options=compiler_options("margin_penalty"))
