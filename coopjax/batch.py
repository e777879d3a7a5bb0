"""The batched closed loop: many scenarios on one setup, chunk by chunk, over every device.

A `Setup` is what every scenario of a batch shares (plant, loop settings, reference,
gains, precision); a `Study` adds the batch itself (a stacked `Scenario` pytree and one
label per row).  The paper's study (`coopjax.experiments`), the Monte Carlo
(`coopjax.montecarlo`), the benchmark and the tuner all build a `Study` and run it here.

The driver, in the order data flows through it:

1. `chunk_program`: one jitted step, (gains, scenarios, reference, loops, ticks) ->
   (loops, `TickRecord`s), the vmapped `rollout.advance` over `CHUNK_TICKS` ticks, with
   the batch split over a device mesh (`coopjax.devices`).  Every argument is traced, so
   other gains, people or references of the same shapes reuse the compiled program; the
   reference is handed over held to whole blocks of ticks (`program_reference`), so runs
   of other durations do too.
2. `batch_groups` / `placed_batch`: the rows that run together (the whole batch on a GPU;
   `cpu_group` per CPU device), padded to the group size and placed on the mesh.
3. `stream`: the chunks of every group in order, with a progress bar.
4. `collect`: reduces each chunk on the devices (`reduce`), brings it to the host, folds
   the chunks of a group together (`combine`) and stacks the groups.  `run_study` keeps
   every record (a `Trajectory`); `coopjax.montecarlo` keeps running sums
   (`RunningSums`), so its memory stays O(batch).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Hashable, Iterator
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from coopjax import devices
from coopjax.plant import Plant
from coopjax import precision
from coopjax import references
from coopjax import rollout
from coopjax._pytree import pytree_dataclass
from coopjax.gains import Gains
from coopjax.references import ReferenceTrajectory

#: Ticks per compiled chunk (1 s at 100 Hz): progress is reported, and Monte Carlo
#: records are reduced, per chunk.
CHUNK_TICKS = 100

#: Scenarios per CPU device run together (the default `cpu_group`).  With jaxlib 0.10.2
#: the chunk program hangs on the CPU (every thread idle, the first result never ready)
#: at 32 or more scenarios per program, and runs at 16; larger CPU batches therefore go
#: in groups of this size through the same compiled program.  GPUs take the whole batch.
CPU_GROUP = 16

#: Reference ticks per block: chunk programs are handed the study's reference held to a
#: whole number of blocks (`program_reference`), so that runs of any duration up to 2048
#: ticks (20.48 s at 100 Hz: the paper's 20 s, and shorter runs) share one compiled program.
REFERENCE_BLOCK = 2048


def float_dtype(dtype=None) -> np.dtype:
    """The precision of a run: float32 or float64 (default: JAX's default float).

    MJX computes in JAX's default float, so the precision is one per process: float64
    needs ``jax_enable_x64`` on (the CLI turns it on unless ``--f32``) and float32 needs it
    off.  A precision the process cannot run is refused here, before any work."""
    default = jax.dtypes.canonicalize_dtype(float)
    dtype = default if dtype is None else np.dtype(dtype)
    if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    if dtype != default:
        raise ValueError(f"dtype {dtype} cannot run in this process, whose JAX default float is {default}: "
                         f"set jax.config.update('jax_enable_x64', {dtype == np.float64}) before any array exists")
    return dtype


@dataclasses.dataclass(frozen=True)
class Setup:
    """What every scenario of a batch shares.

    plant: `Plant`.  config: `LoopConfig`.  reference: `ReferenceTrajectory` (T ticks).
    gains: `Gains`.  dtype: the float precision of every array above (`float_dtype`).
    """

    plant: Plant
    config: rollout.LoopConfig
    reference: ReferenceTrajectory
    gains: Gains
    dtype: np.dtype


@dataclasses.dataclass(frozen=True)
class Study:
    """A batch of B scenarios on one setup.

    plant, config, reference, gains, dtype: as in `Setup`.  scenarios: one `Scenario`
    pytree, every leaf with leading axis B.  labels: (B,) hashable labels of the rows
    (e.g. (behaviour, adaptive) or (person, adaptive)).
    """

    plant: Plant
    config: rollout.LoopConfig
    reference: ReferenceTrajectory
    gains: Gains
    dtype: np.dtype
    scenarios: rollout.Scenario
    labels: tuple[Hashable, ...]

    def __post_init__(self):
        sizes = {np.shape(a)[0] for a in jax.tree_util.tree_leaves(self.scenarios)}
        if sizes != {len(self.labels)}:
            raise ValueError(f"Study.scenarios must have one leading batch axis of len(labels) = {len(self.labels)}, "
                             f"got {sorted(sizes)}")

    @classmethod
    def of(cls, setup: Setup, scenarios: rollout.Scenario, labels) -> Study:
        return cls(**{f.name: getattr(setup, f.name) for f in dataclasses.fields(Setup)}, scenarios=scenarios,
                   labels=tuple(labels))

    @property
    def size(self) -> int:
        return len(self.labels)


def stack(scenarios) -> rollout.Scenario:
    """Stack single scenarios into one batched `Scenario` (leading axis = batch)."""
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *scenarios)


def concatenate(batches) -> rollout.Scenario:
    """Concatenate batched scenarios along the batch axis."""
    return jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *batches)


def take(tree, rows):
    """The rows `rows` (a range or list) of every leaf of a batched pytree, as NumPy."""
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[list(rows)], tree)


# ----------------------------------------------------------------------------- program


@dataclasses.dataclass(frozen=True)
class ChunkProgram:
    """A jitted chunk step, the plant it runs (placed on the mesh) and the device mesh its
    batch is split over."""

    step: Callable
    plant: Plant
    mesh: Mesh

    def __call__(self, gains, scenarios, reference, loops, ticks) -> tuple[rollout.LoopState, rollout.TickRecord]:
        return self.step(self.plant, gains, scenarios, reference, loops, ticks)

    def lower(self, gains, scenarios, reference, loops, ticks):
        """The step lowered for these arguments (`.compile()` gives the executable, called
        as ``compiled(program.plant, gains, scenarios, reference, loops, ticks)``)."""
        return self.step.lower(self.plant, gains, scenarios, reference, loops, ticks)

    def compiled_count(self) -> int:
        """How many programs the step has compiled (new shapes or settings add one)."""
        return self.step._cache_size()


@functools.lru_cache(maxsize=None)
def _chunk_step(config: rollout.LoopConfig, mesh: Mesh, donate: bool) -> Callable:
    """The jitted step of one loop config and mesh, shared by every `chunk_program` of those
    settings: the plant, gains, scenarios, reference, loops and ticks are its arguments, so a
    second study of the same shapes reuses the program without tracing it again."""
    batch, whole = devices.batch_sharding(mesh), devices.replicated(mesh)

    def run(plant, gains, scenarios, reference, loops, ticks):
        return jax.vmap(lambda sc, lp: rollout.advance(plant, config, gains, sc, reference, lp, ticks))(scenarios,
                                                                                                         loops)
    return precision.jit(run, in_shardings=(whole, whole, batch, whole, batch, whole), out_shardings=batch,
                   donate_argnums=(4,) if donate else ())


def chunk_program(setup: Setup | Study, mesh: Mesh | None = None, donate: bool = False) -> ChunkProgram:
    """The batch step over one chunk of ticks: (gains, scenarios, reference, loops, ticks) ->
    (loops, records), on the plant and loop settings of `setup`.  The scenarios, loop states
    and records are split over `mesh` (default: all devices), the plant, gains, reference and
    ticks replicated.  Every program of one loop config and mesh shares one jitted function
    (the plant is an argument, not a constant), so studies of the same shapes trace and
    compile once per process.  With `donate` the loop states' buffers passed in are given to
    the program for its output (the caller must not read them again)."""
    mesh = devices.batch_mesh() if mesh is None else mesh
    return ChunkProgram(_chunk_step(setup.config, mesh, donate), devices.replicate(setup.plant, mesh), mesh)


def program_reference(reference: ReferenceTrajectory) -> ReferenceTrajectory:
    """The reference as chunk programs take it: held at its last sample to a whole number
    of `REFERENCE_BLOCK` ticks (`coopjax.references.held`; the same closed loop)."""
    return references.held(reference, -(-reference.n_ticks // REFERENCE_BLOCK) * REFERENCE_BLOCK)


def initial_loops(study: Study) -> rollout.LoopState:
    """(B, ...) `LoopState`s of the study's scenarios (NumPy, on the host)."""
    init = precision.jit(jax.vmap(lambda sc: rollout.initial_loop_state(study.plant, study.config, sc,
                                                                        study.reference.n_ticks)))
    return jax.tree_util.tree_map(np.asarray, init(study.scenarios))


def chunks(n_ticks: int, chunk: int = CHUNK_TICKS) -> list[tuple[int, int]]:
    """[(first, end), ...] tick ranges of at most `chunk` ticks."""
    if n_ticks < 1 or chunk < 1:
        raise ValueError(f"n_ticks and chunk must be >= 1, got {n_ticks} and {chunk}")
    chunk = min(chunk, n_ticks)
    return [(a, min(a + chunk, n_ticks)) for a in range(0, n_ticks, chunk)]


def batch_groups(size: int, mesh: Mesh, cpu_group: int = CPU_GROUP) -> tuple[list[range], int]:
    """The rows of a batch of `size` scenarios that run together, and the (padded) number
    of scenarios of each group's program: the whole batch, or `cpu_group` per CPU device."""
    if cpu_group < 1:
        raise ValueError(f"cpu_group must be >= 1, got {cpu_group}")
    per = devices.padded_size(size, mesh)
    if mesh.devices.reshape(-1)[0].platform == "cpu":
        per = min(per, cpu_group * mesh.devices.size)
    return [range(a, min(a + per, size)) for a in range(0, size, per)], per


def placed_batch(study: Study, mesh: Mesh, rows: range | None = None, per: int | None = None,
                 loops: rollout.LoopState | None = None) -> tuple[rollout.Scenario, rollout.LoopState]:
    """The scenarios and initial `LoopState`s of `rows` (default: all) of a study, padded to
    `per` (default: the next multiple of the device count) and split over `mesh`.
    `loops`: the study's `initial_loops`, if already computed."""
    rows = range(study.size) if rows is None else rows
    per = devices.padded_size(len(rows), mesh) if per is None else per
    loops = initial_loops(study) if loops is None else loops
    return (devices.shard_batch(devices.pad(take(study.scenarios, rows), per), mesh),
            devices.shard_batch(devices.pad(take(loops, rows), per), mesh))


@dataclasses.dataclass(frozen=True)
class Chunk:
    """One chunk of one group, as `stream` yields it.

    rows: the study rows of the group.  first, end: its tick range.  records: the
    `TickRecord` of the padded group (device arrays; rows beyond len(rows) are padding
    copies).  loops: the group's `LoopState` after the chunk (likewise padded).
    """

    rows: range
    first: int
    end: int
    records: rollout.TickRecord
    loops: rollout.LoopState


def stream(study: Study, program: ChunkProgram, n_ticks: int, progress: bool = True, desc: str = "closed loop",
           cpu_group: int = CPU_GROUP, start: Progress | None = None) -> Iterator[Chunk]:
    """Run the study over its first `n_ticks` ticks, group by group (`batch_groups`) and
    chunk by chunk (`chunks`), yielding a `Chunk` after each; from `start` (a `Progress`)
    if given: its group, from its next chunk with its loop states."""
    from tqdm.auto import tqdm

    mesh = program.mesh
    groups, per = batch_groups(study.size, mesh, cpu_group)
    loops_all = initial_loops(study)
    gains, reference = devices.replicate(study.gains, mesh), devices.replicate(program_reference(study.reference), mesh)
    done = 0 if start is None else start.group * n_ticks + start.first
    bar = tqdm(total=n_ticks * len(groups), initial=done, unit="tick", desc=f"{desc} (the first chunk compiles)",
               disable=not progress)
    for g, rows in enumerate(groups):
        if start is not None and g < start.group:
            continue
        scenarios, loops = placed_batch(study, mesh, rows, per, loops_all)
        first = 0
        if start is not None and g == start.group and start.loops is not None:
            loops, first = devices.shard_batch(start.loops, mesh), start.first
        for a, b in chunks(n_ticks):  # a shorter last chunk compiles once more
            if a < first:
                continue
            ticks = devices.replicate(np.arange(a, b, dtype=np.int32), mesh)
            loops, records = program(gains, scenarios, reference, loops, ticks)
            yield Chunk(rows, a, b, records, loops)
            bar.set_description(f"{desc}, {study.size} scenarios on {devices.describe(mesh)}"
                                + (f", {len(groups)} groups of {per}" if len(groups) > 1 else ""))
            bar.update(b - a)
    bar.close()


@dataclasses.dataclass
class Progress:
    """Where a `collect` run stands after a chunk, enough to continue it (host arrays).

    group: the group in progress.  first: the first tick of its next chunk.  parts,
    finals: the folded parts and final `LoopState`s of the groups before it.  acc: the
    group's folded part so far.  loops: its padded `LoopState` after the chunk (None at the
    start of a group).
    """

    group: int = 0
    first: int = 0
    parts: list = dataclasses.field(default_factory=list)
    finals: list = dataclasses.field(default_factory=list)
    acc: Any = None
    loops: Any = None


# ----------------------------------------------------------------------------- collecting


def concat_ticks(acc, part):
    """`combine` of records: the chunks of a group one after the other (axis 1 = ticks)."""
    return part if acc is None else jax.tree_util.tree_map(lambda x, y: np.concatenate([x, y], axis=1), acc, part)


@pytree_dataclass
class RunningSums:
    """Per-scenario quantities that chunks fold together: `sums` add, `maxima` take the
    larger (dicts of (B, ...) arrays)."""

    sums: dict
    maxima: dict

    @staticmethod
    def combine(acc: RunningSums | None, part: RunningSums) -> RunningSums:
        if acc is None:
            return part
        return RunningSums(sums=jax.tree_util.tree_map(np.add, acc.sums, part.sums),
                           maxima=jax.tree_util.tree_map(np.maximum, acc.maxima, part.maxima))


def collect(study: Study, program: ChunkProgram | None = None, reduce: Callable | None = None,
            combine: Callable = concat_ticks, n_ticks: int | None = None, progress: bool = True,
            desc: str = "closed loop", cpu_group: int = CPU_GROUP, start: Progress | None = None,
            on_chunk: Callable[[Progress], None] | None = None) -> tuple[Any, rollout.LoopState]:
    """Run the study chunk by chunk and fold what each chunk leaves.

    reduce(records, t) -> part: applied to each chunk on the devices (records: the padded
      group's `TickRecord`, (B, T, ...); t: (T,) the chunk's times); default: the records.
    combine(acc, part) -> acc: folds a group's chunks in order on the host (acc is None at
      the first chunk); default `concat_ticks`.
    start: a `Progress` to continue from (what `on_chunk` was last handed).
    on_chunk(progress): called after every chunk with where the run stands (to save it:
      a run continued from it gives the same result as one never stopped).
    Returns (the groups' folded parts stacked along the batch axis, the final `LoopState`s),
    NumPy, over the study's B rows; n_ticks: the first ticks only (default: all).
    """
    n_all = study.reference.n_ticks
    n = n_all if n_ticks is None else min(n_ticks, n_all)
    program = program or chunk_program(study)
    t_all = np.asarray(study.reference.t)
    state = dataclasses.replace(start) if start is not None else Progress()
    state.parts, state.finals = list(state.parts), list(state.finals)
    for c in stream(study, program, n, progress, desc, cpu_group, start):
        part = c.records if reduce is None else reduce(c.records, jnp.asarray(t_all[c.first:c.end]))
        state.acc = combine(None if c.first == 0 else state.acc, devices.unpad(devices.gather(part), len(c.rows)))
        if c.end == n:
            state.parts.append(state.acc)
            state.finals.append(devices.unpad(devices.gather(c.loops), len(c.rows)))
            state.group, state.first, state.acc, state.loops = state.group + 1, 0, None, None
        else:
            state.first = c.end
            if on_chunk is not None:
                state.loops = devices.gather(c.loops)
        if on_chunk is not None:
            on_chunk(state)
    stacked = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *state.parts)
    final = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *state.finals)
    return stacked, final


def run_study(study: Study, progress: bool = True, max_ticks: int | None = None, program: ChunkProgram | None = None,
              cpu_group: int = CPU_GROUP) -> rollout.Trajectory:
    """Every record of the study's first `max_ticks` ticks (default: all), as one batched
    `Trajectory` of NumPy arrays, leaves (B, T, ...)."""
    records, final = collect(study, program, n_ticks=max_ticks, progress=progress, cpu_group=cpu_group)
    n = records.x.shape[1]
    t = np.broadcast_to(np.asarray(study.reference.t)[:n], (study.size, n))
    return rollout.trajectory(t, final, records)
