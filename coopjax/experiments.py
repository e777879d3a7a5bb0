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
from pathlib import Path
from typing import NamedTuple

import numpy as np

from coopjax import backends
from coopjax import batch
import coopjax.controller
import coopjax.gains
from coopjax import human
from coopjax import controllers
from coopjax import metrics
from coopjax import outputs
from coopjax.plant import make_plant
from coopjax import plots
from coopjax import precision
from coopjax import references
from coopjax import rollout
from coopjax.scene import DEFAULT_LOAD_POS, load_scene

#: Length of the paper's runs (s): the reference ends holding still from 16 s to 20 s.
DURATION = 20.0
#: Control ticks of a run of DURATION at the controller's period.
DURATION_TICKS = round(DURATION / coopjax.controller.ControllerConfig.dt)

_S0 = np.asarray(DEFAULT_LOAD_POS)
PAPER_WAYPOINTS = references.Waypoints(
    times=(0.0, 1.0, 4.0, 7.0, 13.0, 16.0),
    positions=tuple(tuple(float(v) for v in _S0 + np.asarray(d)) for d in (
        (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.04, 0.0, 0.15), (0.02, 0.15, 0.15), (0.05, -0.17, 0.05), (0.0, 0.0, 0.0))),
    rpy=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.15, -0.2, 0.0), (0.15, -0.2, 0.3), (-0.15, 0.2, -0.2),
         (0.0, 0.0, 0.0)),
)

BEHAVIOURS = ("assist", "no interaction", "disturb")


def paper_behaviours(dtype=None) -> dict[str, human.HumanParams]:
    return {"assist": human.assist(dtype=dtype), "no interaction": human.no_interaction(dtype=dtype),
            "disturb": human.disturb(dtype=dtype)}


def paper_setup(duration: float = DURATION, dtype=None, controller: controllers.Controller | None = None,
                loop: rollout.LoopConfig | None = None, backend: str = "jax") -> batch.Setup:
    """The paper's setup (Section IV): the two-arm scene as the MJX plant, the reference of
    `PAPER_WAYPOINTS` over `duration` seconds (checked against the scene's workspace), in
    precision `dtype` (`batch.float_dtype`), for `controller` (`controllers.Controller`;
    default: the paper's with Table I, `controllers.resolve("table_i")`): it sets the loop's
    controller, the plant's effort limits and the gains.  loop: the other loop settings
    (`LoopConfig`: delay_ticks, substeps, ...; default `LoopConfig()`), its controller field
    set from `controller`.  The physics stepped by `backend` ("jax" or "warp",
    `coopjax.backends`).  The paper's study, the Monte Carlo, the bench and the tuner run
    their scenarios on it."""
    dtype = batch.float_dtype(dtype)
    if loop is not None and loop.controller != coopjax.controller.ControllerConfig():
        raise ValueError("paper_setup: the controller is given twice, as loop.controller and as controller; give it "
                         "once, as controller (controllers.resolve)")
    controller = (controllers.resolve("table_i", dtype=dtype) if controller is None else controller).astype(dtype)
    config = controller.loop_config(loop)
    plant = make_plant(effort_scale=controller.effort_scale, backend=backend)
    mj_model, index = load_scene()
    reference = references.sample(PAPER_WAYPOINTS, coopjax.controller.PAPER_GRASP_POINTS,
                                  coopjax.controller.PAPER_HUMAN_GRASP_POINT, duration,
                                  config.controller.dt, workspace=references.workspace_of_scene(mj_model, index),
                                  dtype=dtype)
    return batch.Setup(plant=plant, config=config, reference=reference, gains=controller.gains, dtype=dtype)


def paper_study(duration: float = DURATION, controller: controllers.Controller | None = None, behaviours=BEHAVIOURS,
                loop: rollout.LoopConfig | None = None, dtype=None, setup: batch.Setup | None = None) -> batch.Study:
    """The paper's behaviours x {without, with} adaptive laws as one batch on the paper's
    setup (`paper_setup(duration, dtype, controller, loop)`, or `setup`); labels are
    (behaviour, adaptive)."""
    setup = setup or paper_setup(duration, dtype, controller, loop)
    people = paper_behaviours(setup.dtype)
    unknown = [b for b in behaviours if b not in people]
    if unknown:
        raise ValueError(f"unknown behaviour(s) {unknown}; allowed: {list(people)}")
    model = coopjax.controller.paper_model(dtype=setup.dtype)
    labels = [(b, adaptive) for b in behaviours for adaptive in (False, True)]
    scenarios = batch.stack([rollout.make_scenario(people[b], adaptive=a, model=model) for b, a in labels])
    return batch.Study.of(setup, scenarios, labels)


def summarize(study: batch.Study, traj: rollout.Trajectory) -> dict:
    """Table II pooled over the behaviours, a Table II per behaviour, and safety numbers."""
    without = [i for i, (_, a) in enumerate(study.labels) if not a]
    with_ = [i for i, (_, a) in enumerate(study.labels) if a]
    result = {"table_ii": metrics.table_ii(batch.take(traj, without), batch.take(traj, with_)), "per_behaviour": {},
              "cases": []}
    for b in dict.fromkeys(lbl[0] for lbl in study.labels):
        rows = [i for i, (bb, _) in enumerate(study.labels) if bb == b]
        off, on = [i for i in rows if not study.labels[i][1]], [i for i in rows if study.labels[i][1]]
        result["per_behaviour"][b] = metrics.table_ii(batch.take(traj, off), batch.take(traj, on))
    limit = np.asarray(study.plant.torque_limit)
    for i, (b, a) in enumerate(study.labels):
        result["cases"].append({
            "behaviour": b, "adaptive": bool(a), "diverged": bool(traj.diverged[i]),
            "max_saturation_Nm": float(traj.saturation[i].max()),
            "saturated_share": float((traj.saturation[i] > 0).mean()),
            "fallback_share": float(np.asarray(traj.fallback[i]).mean()),
            "max_torque_over_limit": float((np.abs(traj.tau[i]) / limit).max()),
            "max_arm_weld_m": float(traj.weld[i][:, :-1, 0].max()),
            "max_arm_weld_rad": float(traj.weld[i][:, :-1, 1].max()),
            "max_hand_weld_m": float(traj.weld[i][:, -1, 0].max()),
            "max_f_h_N": float(np.linalg.norm(traj.f_h[i][:, :3], axis=1).max()),
            "max_f_hat_h_N": float(np.linalg.norm(traj.f_hat_h[i][:, :3], axis=1).max()),
        })
    return result


#: What `write_outputs` writes into a gain set's folder.
OUTPUT_FILES = ("table_ii.md", "results.json", "table_ii.csv", "trajectories.npz", "fig4.png")


def write_outputs(study: batch.Study, traj: rollout.Trajectory, summary: dict, out_dir: Path) -> list[Path]:
    """table_ii.md, results.json, table_ii.csv, trajectories.npz and fig4.png in out_dir."""
    out_dir = outputs.output_dir(out_dir)
    paths = []
    md = metrics.format_table_ii(summary["table_ii"])
    outputs.write_text(out_dir / "table_ii.md", md + "\n")
    outputs.write_json(out_dir / "results.json", summary)
    t2 = summary["table_ii"]
    rows = ["regime,case," + ",".join(t2["components"] + ["norm_pos", "norm_att"])]
    for regime in ("transient", "steady"):
        for case in ("without", "with", "variation_pct"):
            vals = t2[f"{regime}_{case}"] + t2[f"{regime}_norm_{case}"]
            rows.append(f"{regime},{case}," + ",".join(f"{v:.6g}" for v in vals))
    outputs.write_text(out_dir / "table_ii.csv", "\n".join(rows) + "\n")
    outputs.write_npz(out_dir / "trajectories.npz", compressed=True, labels=np.array([f"{b}|{a}" for b, a in study.labels]),
                      **{k: np.asarray(getattr(traj, k)) for k in traj.__dataclass_fields__})
    paths += [out_dir / n for n in OUTPUT_FILES[:-1]]
    paths.append(plots.figure_4(study.labels, traj, out_dir / OUTPUT_FILES[-1]))
    return paths


def format_summary(name: str, summary: dict) -> str:
    """One gain set's results as the CLI prints them: the Table II analogue, a line per
    case (diverged, saturation, welds, forces) and the steady attitude change per behaviour."""
    choice = controllers.Choice.from_json(summary)
    controller = "" if controllers.is_paper(summary) else (f", allocation {choice.allocation}, law {choice.law}, "
                                                           f"effort limits x{choice.effort_scale:g}")
    lines = [(f"gains {name} (σ = {summary['sigma']:g}{controller}); Table II analogue, RMSE [m, rad], pooled over "
              "the non-diverged cases of the three behaviours:"), metrics.format_table_ii(summary["table_ii"])]
    num = metrics.format_number  # "n/a" where a statistic has no value (NaN, or null read back from results.json)

    def scaled(v, k):
        return None if v is None else k * v
    for case in summary["cases"]:
        flag = "DIVERGED" if case["diverged"] else "ok"
        lines.append(f"  {case['behaviour']:15s} {'with' if case['adaptive'] else 'without':7s} adaptive: {flag:8s} "
                     f"saturated {num(scaled(case['saturated_share'], 100), '5.1f')}% of ticks, max |τ|/limit "
                     f"{num(case['max_torque_over_limit'], '.2f')}, "
                     f"arm welds <= {num(scaled(case['max_arm_weld_m'], 1e3), '.2f')} mm, "
                     f"max |f_H| {num(case['max_f_h_N'], '.1f')} N, max |f̂_H| {num(case['max_f_hat_h_N'], '.1f')} N")
    for b, tab in summary["per_behaviour"].items():
        lines.append(f"  {b:15s} steady-state attitude-norm RMSE {num(tab['steady_norm_without'][1])} -> "
                     f"{num(tab['steady_norm_with'][1])} rad with adaptive "
                     f"({num(tab['steady_norm_variation_pct'][1], '+.1f')}%)"
                     + ("" if tab["diverged_with"] == 0 else " [the adaptive run diverged; excluded]"))
    lines.append(f"  wrote {', '.join(summary['files'])}")
    return "\n".join(lines)


class MainJob(NamedTuple):
    """What `main_job` returns: {gain set: summary} and the job's wall time (s)."""

    summaries: dict[str, dict]
    wall_time_s: float


#: The paper's gain sets the main job runs (`controllers.gain_sets`), in their order.
MAIN_GAIN_SETS = ("table_i", "sigma_500")
#: The run the main job adds beside the paper's: σ = 500 with the torque-weighted allocation.
TORQUE_AWARE_RUN = "sigma_500_torque_weighted"
#: The shipped controller the main job runs beside them, with the allocation and law it records.
ROBUST_RUN = "robust"


def paper_controllers(dtype=None) -> dict[str, controllers.Controller]:
    """The main job's default runs: Table I and σ = 500 (`controllers.gain_sets`) with the
    paper's controller, `TORQUE_AWARE_RUN` (σ = 500 with the torque-weighted allocation) and
    `ROBUST_RUN` (the shipped "robust" gains with the controller their file records)."""
    runs = {name: controllers.resolve(name, dtype=dtype) for name in MAIN_GAIN_SETS}
    runs[TORQUE_AWARE_RUN] = controllers.resolve("sigma_500", allocation="torque_weighted", dtype=dtype)
    runs[ROBUST_RUN] = controllers.resolve(ROBUST_RUN, dtype=dtype)
    return runs


def main_job(out_dir="experiments_out", duration: float = DURATION, dtype=None, progress: bool = True,
             runs: dict[str, controllers.Controller] | None = None, resume: bool = False,
             backend: str = "jax") -> MainJob:
    """`coopjax experiments`: for each of `runs` ({name: `controllers.Controller`},
    default `paper_controllers`), run the six cases, summarise and write the outputs to
    out_dir/<name>/.  One compiled program serves every run of one configuration and effort
    scale.  `backend` steps the physics (`coopjax.backends`).

    The run folder is claimed before the first compile (`outputs.claim_run_folder`:
    another run's files are refused); the manifest lists the gain sets done so far, so
    ``resume`` continues a killed job from the first gain set not written, and says
    complete once all are."""
    t0 = time.perf_counter()
    dtype = batch.float_dtype(dtype)
    runs = {name: c.astype(dtype) for name, c in (runs or paper_controllers(dtype)).items()}

    def kind(c):  # what fixes the program: the configuration and the plant's effort limits
        return c.config, c.effort_scale
    studies = {kind(c): paper_study(duration, setup=paper_setup(duration, dtype, c, backend=backend))
               for c in runs.values()}
    settings = {"duration": duration, "dtype": dtype.name,
                "gains": {name: coopjax.gains.gains_to_dict(c.gains) for name, c in runs.items()},
                "variants": {name: c.to_json() for name, c in runs.items()}} | backends.run_settings(backend)
    done = _done_gain_sets(Path(out_dir)) if resume else []  # before the claim rewrites the manifest
    out_dir = outputs.claim_run_folder(out_dir, "coopjax experiments", settings, resume)
    programs = {}
    summaries, files = {}, []
    for name, c in runs.items():
        folder = out_dir / name
        if name in done:
            summaries[name] = json.loads((folder / "results.json").read_text())
            summaries[name]["files"] = [str(folder / f) for f in OUTPUT_FILES]
            files += [folder / f for f in OUTPUT_FILES]
            continue
        t1 = time.perf_counter()
        study = studies[kind(c)]
        s = dataclasses.replace(study, gains=c.gains)
        program = programs.setdefault(kind(c), batch.chunk_program(study))
        traj = batch.run_study(s, progress=progress, program=program)
        summary = summarize(s, traj)
        summary |= {"gains": name, "sigma": float(c.gains.sigma), "wall_time_s": time.perf_counter() - t1,
                    "duration_s": duration, **precision.record(dtype), "backend": backend, **c.to_json()}
        written = write_outputs(s, traj, summary, folder)
        summary["files"] = [str(p) for p in written]
        summaries[name] = summary
        files += written
        done.append(name)
        outputs.write_manifest(out_dir, "coopjax experiments", settings, complete=False, files=files,
                               extra={"done": done})
    outputs.write_manifest(out_dir, "coopjax experiments", settings, complete=True, files=files, extra={"done": done})
    return MainJob(summaries, time.perf_counter() - t0)


def _done_gain_sets(out_dir: Path) -> list[str]:
    try:
        return list(json.loads((out_dir / outputs.MANIFEST).read_text()).get("done", []))
    except (OSError, ValueError):
        return []
