"""The paper's experimental study in simulation (Section IV): three human behaviours
(assist, no interaction, disturb), each with and without the adaptive laws, on the same
load reference; Table II and a figure like Fig. 4.

The reference: from the grasp pose the load rises 0.15 m (1-4 s), moves 0.15 m sideways
(4-7 s), 0.34 m across and down (7-13 s) and back to the start (13-16 s): 0.83 m of path at
peak speeds of 0.08-0.11 m/s (minimum-jerk segments), while its attitude swings by up to
0.2 rad in roll and pitch and 0.3 rad in yaw; it holds still from 16 s to 20 s.  Every point
stays inside 95% of the measured reach of both arms and of the person
(`coopjax.references.workspace_of_scene`).  The disturbing person pushes 10 N pulses at
14 s (+y) and 17 s (-z) on top of a 3 N, 0.5 Hz vertical shake; the assisting person leads
the hand 0.5 s ahead along the reference with up to 25 N; both follow the load with their
equilibrium 50 ms behind their arm (`coopjax.human`).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from coopjax import controller as C
from coopjax import devices as D
from coopjax import human as H
from coopjax import metrics as Mt
from coopjax import plant as P
from coopjax import references as R
from coopjax import rollout as RO
from coopjax.gains import Gains, table_i
from coopjax.scene import DEFAULT_LOAD_POS, load_scene

DURATION = 20.0  # s
CHUNK_TICKS = 100  # ticks per compiled chunk (1 s): progress is reported per chunk

_S0 = np.asarray(DEFAULT_LOAD_POS)
PAPER_WAYPOINTS = R.Waypoints(
    times=(0.0, 1.0, 4.0, 7.0, 13.0, 16.0),
    positions=tuple(tuple(float(v) for v in _S0 + np.asarray(d)) for d in (
        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.04, 0.0, 0.15), (0.02, 0.15, 0.15), (0.05, -0.17, 0.05), (0.0, 0.0, 0.0))),
    rpy=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.15, -0.2, 0.0), (0.15, -0.2, 0.3), (-0.15, 0.2, -0.2),
         (0.0, 0.0, 0.0)),
)

BEHAVIOURS = ("assist", "no interaction", "disturb")


def paper_behaviours(dtype=None) -> dict[str, H.HumanParams]:
    return {"assist": H.assist(dtype=dtype), "no interaction": H.no_interaction(dtype=dtype),
            "disturb": H.disturb(dtype=dtype)}


@dataclasses.dataclass(frozen=True)
class Study:
    """Everything the main job needs, built once: plant, loop settings, reference, gains,
    the batch of scenarios (behaviour x adaptive) and their labels."""

    plant: P.Plant
    config: RO.LoopConfig
    reference: R.ReferenceTrajectory
    gains: Gains
    scenarios: RO.Scenario
    labels: tuple


def paper_study(duration: float = DURATION, gains: Gains | None = None, behaviours=BEHAVIOURS,
                config: RO.LoopConfig | None = None) -> Study:
    """The paper's three scenarios x {without, with} adaptive laws as one batch."""
    plant = P.make_plant()
    dtype = plant.data.qpos.dtype
    config = config or RO.LoopConfig()
    mj_model, index = load_scene()
    reference = R.sample(PAPER_WAYPOINTS, C.PAPER_GRASP_POINTS, C.PAPER_HUMAN_GRASP_POINT, duration,
                         config.controller.dt, workspace=R.workspace_of_scene(mj_model, index), dtype=dtype)
    people = paper_behaviours(dtype)
    unknown = [b for b in behaviours if b not in people]
    if unknown:
        raise ValueError(f"unknown behaviour(s) {unknown}; allowed: {list(people)}")
    scenarios, labels = [], []
    for b in behaviours:
        for adaptive in (False, True):
            scenarios.append(RO.make_scenario(people[b], adaptive=adaptive, model=C.paper_model(dtype=dtype)))
            labels.append((b, adaptive))
    stacked = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *scenarios)
    gains = table_i(2, dtype=dtype) if gains is None else gains
    return Study(plant=plant, config=config, reference=reference, gains=gains, scenarios=stacked,
                 labels=tuple(labels))


@dataclasses.dataclass(frozen=True)
class ChunkProgram:
    """A jitted chunk step and the device mesh its batch is split over."""

    step: Callable
    mesh: Mesh

    def __call__(self, gains, scenarios, reference, loops, ticks):
        return self.step(gains, scenarios, reference, loops, ticks)

    def compiled_count(self) -> int:
        """How many programs the step has compiled (new shapes or settings add one)."""
        return self.step._cache_size()


def chunk_program(study: Study, mesh: Mesh | None = None) -> ChunkProgram:
    """The jitted batch step over one chunk of ticks: (gains, scenarios, reference, loops,
    ticks) -> (loops, records).  Every argument is traced, so new gains, scenario values or
    references of the same shapes reuse the compiled program.  The scenarios, loop states
    and records are split over `mesh` (default: all devices, `coopjax.devices`), the
    gains, reference and ticks replicated."""
    mesh = D.batch_mesh() if mesh is None else mesh
    batch, whole = D.batch_sharding(mesh), D.replicated(mesh)

    def run(gains, scenarios, reference, loops, ticks):
        return jax.vmap(lambda sc, lp: RO.advance(study.plant, study.config, gains, sc, reference, lp, ticks))(
            scenarios, loops)
    return ChunkProgram(jax.jit(run, in_shardings=(whole, batch, whole, batch, whole), out_shardings=batch), mesh)


def initial_loops(study: Study, scenarios=None):
    """(B, ...) `LoopState`s of a batch of scenarios (NumPy, on the host)."""
    scenarios = study.scenarios if scenarios is None else scenarios
    init = jax.jit(jax.vmap(lambda sc: RO.initial_loop_state(study.plant, study.config, sc, study.reference.n_ticks)))
    return jax.tree_util.tree_map(np.asarray, init(scenarios))


def chunks(n_ticks: int, chunk: int = CHUNK_TICKS) -> list[tuple[int, int]]:
    """[(first, end), ...] tick ranges of at most `chunk` ticks."""
    chunk = min(chunk, n_ticks)
    return [(a, min(a + chunk, n_ticks)) for a in range(0, n_ticks, chunk)]


#: Scenarios per CPU device run together.  With jaxlib 0.10.2 the chunk program hangs on
#: the CPU (every thread idle, the first result never ready) at 32 or more scenarios per
#: program, and runs at 16; larger CPU batches therefore go in groups of this size through
#: the same compiled program.  GPUs take the whole batch at once.
CPU_GROUP = 16


def batch_groups(size: int, mesh: Mesh) -> tuple[list[range], int]:
    """The rows of a batch of `size` scenarios that run together, and the (padded) number
    of scenarios of each group's program: the whole batch, or `CPU_GROUP` per CPU device."""
    per = D.padded_size(size, mesh)
    if mesh.devices.reshape(-1)[0].platform == "cpu":
        per = min(per, CPU_GROUP * mesh.devices.size)
    return [range(a, min(a + per, size)) for a in range(0, size, per)], per


def placed_batch(study: Study, mesh: Mesh, rows: range | None = None, per: int | None = None, loops=None):
    """The scenarios and initial `LoopState`s of `rows` (default: all) of a study, padded to
    `per` (default: the next multiple of the device count) and split over `mesh`.
    `loops`: the study's `initial_loops`, if already computed."""
    rows = range(len(study.labels)) if rows is None else rows
    per = D.padded_size(len(rows), mesh) if per is None else per
    loops = initial_loops(study) if loops is None else loops
    return (D.shard_batch(D.pad(_take(study.scenarios, rows), per), mesh),
            D.shard_batch(D.pad(_take(loops, rows), per), mesh))


def stream(study: Study, program: ChunkProgram, n_ticks: int, progress: bool = True, desc: str = "closed loop"):
    """Run the batch over its first `n_ticks` ticks, group by group (`batch_groups`) and
    chunk by chunk; yields (rows, first tick, end tick, records, loops) after each chunk,
    records and loops as device arrays of the padded group (rows beyond len(rows) are
    padding copies)."""
    from tqdm.auto import tqdm

    mesh = program.mesh
    size = len(study.labels)
    groups, per = batch_groups(size, mesh)
    loops_all = initial_loops(study)
    gains, reference = D.replicate(study.gains, mesh), D.replicate(study.reference, mesh)
    bar = tqdm(total=n_ticks * len(groups), unit="tick", desc=f"{desc} (the first chunk compiles)",
               disable=not progress)
    for rows in groups:
        scenarios, loops = placed_batch(study, mesh, rows, per, loops_all)
        for a, b in chunks(n_ticks):  # a shorter last chunk compiles once more
            ticks = D.replicate(np.arange(a, b, dtype=np.int32), mesh)
            loops, out = program(gains, scenarios, reference, loops, ticks)
            yield rows, a, b, out, loops
            bar.set_description(f"{desc}, {size} scenarios on {D.describe(mesh)}"
                                + (f", {len(groups)} groups of {per}" if len(groups) > 1 else ""))
            bar.update(b - a)
    bar.close()


def run_study(study: Study, progress: bool = True, max_ticks: int | None = None, program=None) -> RO.Trajectory:
    """Roll the batch out in chunks of `CHUNK_TICKS` (one compiled program, `chunk_program`)
    with a progress bar, spread over the program's device mesh; returns the batched
    `Trajectory` (NumPy arrays) of the first `max_ticks` ticks (default: all)."""
    n_all = study.reference.n_ticks
    n = n_all if max_ticks is None else min(max_ticks, n_all)
    program = program or chunk_program(study)
    size = len(study.labels)
    groups, finals = [], []  # per group: its chunks' records (ticks axis), and its final loop state
    for rows, a, b, out, loops in stream(study, program, n, progress):
        if a == 0:
            groups.append([])
        groups[-1].append(D.unpad(D.gather(out), len(rows)))
        if b == n:
            finals.append(D.unpad(D.gather(loops), len(rows)))
    out = {k: np.concatenate([np.concatenate([r[k] for r in g], axis=1) for g in groups], axis=0) for k in groups[0][0]}
    final = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *finals)
    t = np.broadcast_to(np.asarray(study.reference.t)[:n], (size, n))
    return RO.Trajectory(t=t, diverged=final.diverged, diverged_tick=final.diverged_tick, **out)


def _take(tree, rows):
    """The rows `rows` (a range or list) of every leaf of a batched pytree, as NumPy."""
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[list(rows)], tree)


def summarize(study: Study, traj: RO.Trajectory) -> dict:
    """Table II pooled over the behaviours, a Table II per behaviour, and safety numbers."""
    without = [i for i, (_, a) in enumerate(study.labels) if not a]
    with_ = [i for i, (_, a) in enumerate(study.labels) if a]
    result = {"table_ii": Mt.table_ii(_take(traj, without), _take(traj, with_)), "per_behaviour": {}, "cases": []}
    for b in dict.fromkeys(lbl[0] for lbl in study.labels):
        rows = [i for i, (bb, _) in enumerate(study.labels) if bb == b]
        off, on = [i for i in rows if not study.labels[i][1]], [i for i in rows if study.labels[i][1]]
        result["per_behaviour"][b] = Mt.table_ii(_take(traj, off), _take(traj, on))
    limit = np.asarray(study.plant.torque_limit)
    for i, (b, a) in enumerate(study.labels):
        result["cases"].append({
            "behaviour": b, "adaptive": bool(a), "diverged": bool(traj.diverged[i]),
            "max_saturation_Nm": float(traj.saturation[i].max()),
            "saturated_share": float((traj.saturation[i] > 0).mean()),
            "max_torque_over_limit": float((np.abs(traj.tau[i]) / limit).max()),
            "max_arm_weld_m": float(traj.weld[i][:, :-1, 0].max()),
            "max_arm_weld_rad": float(traj.weld[i][:, :-1, 1].max()),
            "max_hand_weld_m": float(traj.weld[i][:, -1, 0].max()),
            "max_f_h_N": float(np.linalg.norm(traj.f_h[i][:, :3], axis=1).max()),
            "max_f_hat_h_N": float(np.linalg.norm(traj.f_hat_h[i][:, :3], axis=1).max()),
        })
    return result


def write_outputs(study: Study, traj: RO.Trajectory, summary: dict, out_dir: Path) -> list[Path]:
    """table_ii.md, results.json, table_ii.csv, trajectories.npz and fig4.png in out_dir."""
    from coopjax import plots

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    md = Mt.format_table_ii(summary["table_ii"])
    (out_dir / "table_ii.md").write_text(md + "\n")
    (out_dir / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    t2 = summary["table_ii"]
    with open(out_dir / "table_ii.csv", "w") as f:
        f.write("regime,case," + ",".join(t2["components"] + ["norm_pos", "norm_att"]) + "\n")
        for regime in ("transient", "steady"):
            for case in ("without", "with", "variation_pct"):
                vals = t2[f"{regime}_{case}"] + t2[f"{regime}_norm_{case}"]
                f.write(f"{regime},{case}," + ",".join(f"{v:.6g}" for v in vals) + "\n")
    np.savez_compressed(out_dir / "trajectories.npz", labels=np.array([f"{b}|{a}" for b, a in study.labels]),
                        **{k: np.asarray(getattr(traj, k)) for k in traj.__dataclass_fields__})
    paths += [out_dir / n for n in ("table_ii.md", "results.json", "table_ii.csv", "trajectories.npz")]
    paths.append(plots.figure_4(study.labels, traj, out_dir / "fig4.png"))
    return paths


def gain_sets(dtype=None) -> dict[str, Gains]:
    """The gains the main job runs: Table I as printed, and Table I with σ = 500.

    With σ = 200 the quasi-static estimate d̂ ≈ -h/σ turns the adaptive law into extra
    feedback on z2 through (J_H J_H^T)^-1 G_H^T M^-1 (up to 35 s^-1 at the grasp posture);
    in the simulated plant this loses stability under the disturbing person (README).
    σ = 500 lowers that gain 2.5x and keeps forward Euler of the leakage stable
    (Γσ dt = 0.75 < 2), like the paper's "empirical trade-off value for the adaptive
    parameters"."""
    base = table_i(2, dtype=dtype)
    return {"table_i": base,
            "sigma_500": dataclasses.replace(base, sigma=jnp.asarray(500.0, dtype=base.sigma.dtype))}


def main_job(out_dir="experiments_out", duration: float = DURATION, progress: bool = True) -> dict:
    """`coopjax experiments`: for each of `gain_sets`, run the six cases, summarise and write
    the outputs to out_dir/<gain set>/; returns {gain set: summary}.  One compiled program
    serves both gain sets."""
    t0 = time.perf_counter()
    study = paper_study(duration)
    program = chunk_program(study)
    summaries = {}
    for name, gains in gain_sets(study.gains.sigma.dtype).items():
        t1 = time.perf_counter()
        s = dataclasses.replace(study, gains=gains)
        traj = run_study(s, progress=progress, program=program)
        summary = summarize(s, traj)
        summary["gains"] = name
        summary["sigma"] = float(gains.sigma)
        summary["wall_time_s"] = time.perf_counter() - t1
        summary["duration_s"] = duration
        summary["files"] = [str(p) for p in write_outputs(s, traj, summary, Path(out_dir) / name)]
        summaries[name] = summary
    summaries["total_wall_time_s"] = time.perf_counter() - t0
    return summaries
