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

import jax.numpy as jnp
import numpy as np

from coopjax import backends
from coopjax import batch
import coopjax.controller
import coopjax.gains
from coopjax import human
from coopjax import laws
from coopjax import metrics
from coopjax import outputs
from coopjax.plant import make_plant
from coopjax import plots
from coopjax import precision
from coopjax import references
from coopjax import rollout
from coopjax.gains import Gains, load_gains, table_i
from coopjax.scene import DEFAULT_LOAD_POS, check_effort_scale, load_scene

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


#: The tuned controllers the package ships, each one gains file with the allocation and the
#: law it is for (`coopjax.gains.save_gains`): "robust", the torque-weighted allocation with
#: the yielding law (the freeze law, and translation gains that yield to sustained
#: saturation), tuned to hold inside and past the training ranges (docs/saturation.md).
SHIPPED_GAINS = {"robust": Path(__file__).parent / "gainsets" / "robust.json"}


#: The names of `gain_sets` (so that a name is checked without building the gains).
PAPER_GAIN_SETS = ("sigma_500", "table_i")


def gain_names() -> list[str]:
    """Every name `--gains` takes besides a file: the paper's sets and the shipped ones."""
    return list(PAPER_GAIN_SETS) + sorted(SHIPPED_GAINS)


def _gains_file(value: str) -> Path:
    """The gains file of a shipped set's name or of a .json path, or the error naming the
    names --gains takes."""
    if value in SHIPPED_GAINS:
        return SHIPPED_GAINS[value]
    if Path(value).suffix == ".json":
        return Path(value)
    raise ValueError(f"--gains must be one of {gain_names()} or a gains .json file, got {value!r}")


def named_gains(value: str, dtype=None) -> Gains:
    """A gain set by name (`gain_sets`, `SHIPPED_GAINS`), or a gains JSON file
    (`coopjax.gains.load_gains`)."""
    if value in PAPER_GAIN_SETS:
        return gain_sets(dtype)[value]
    return load_gains(_gains_file(value), n_arms=2, dtype=dtype)


def recorded_controller(value: str) -> dict[str, str]:
    """The allocation and law a gain set is for: {} for the paper's sets, what a gains file
    records (`coopjax.gains.load_controller`) otherwise."""
    if value in PAPER_GAIN_SETS:
        return {}
    path = _gains_file(value)
    record = coopjax.gains.load_controller(path)
    try:
        Variant.from_json(record)
    except ValueError as err:
        raise ValueError(f"gains file {path}: {coopjax.gains.CONTROLLER_KEY}: {err}") from None
    return record


def controller_for(value: str, **given) -> Variant:
    """The controller that runs gain set `value`: the allocation and law its file records,
    unless `given` (the flags a user passed, None where not passed) sets them; the rest of
    `given` (effort scale, the remedies' numbers) as given."""
    given = {k: v for k, v in given.items() if v is not None}
    return Variant.from_json(recorded_controller(value) | given)


@dataclasses.dataclass(frozen=True)
class Variant:
    """The controller that runs: its configuration (`controller.ControllerConfig`: the
    allocation, the adaptive law, the period and the singularity guards), the robot
    actuators' effort limits and the law's numbers (the ``--allocation``, ``--law``,
    ``--effort-scale`` flags and the flags of the laws' numbers, e.g. ``--r-on``, of every
    command that runs the closed loop).

    controller: the tick's configuration (default `ControllerConfig()`: the paper's
    f = G^+ u_L and (10), at 100 Hz).  effort_scale: the effort limits times this (10: the
    unsaturated reference).  numbers: {name: value} the law's numbers this run sets (the
    gains' own, or the law's defaults, otherwise); kept as sorted (name, value) pairs.  The
    paper's controller on the HEBI arms is `Variant()`; `Variant.of(allocation=...,
    law=...)` names the two choices most runs make.  Checked when built, naming the flag: a
    number the law does not read is refused.
    """

    controller: coopjax.controller.ControllerConfig = coopjax.controller.ControllerConfig()
    effort_scale: float = 1.0
    numbers: tuple[tuple[str, float], ...] = ()

    def __post_init__(self):
        if not isinstance(self.controller, coopjax.controller.ControllerConfig):
            raise ValueError(f"Variant.controller must be a ControllerConfig, got {type(self.controller).__name__}")
        object.__setattr__(self, "effort_scale", check_effort_scale(self.effort_scale))
        checked = laws.get(self.law).check_numbers(dict(self.numbers))  # a dict or (name, value) pairs
        object.__setattr__(self, "numbers", tuple(sorted(checked.items())))

    @classmethod
    def of(cls, allocation: str = "pinv", law: str = "sigma", effort_scale: float = 1.0, numbers=(),
           **controller) -> Variant:
        """The variant of this allocation and law (the rest of `ControllerConfig` from
        `controller`, else its defaults)."""
        return cls(coopjax.controller.ControllerConfig(allocation=allocation, law=law, **controller), effort_scale,
                   numbers)

    @property
    def allocation(self) -> str:
        return self.controller.allocation

    @property
    def law(self) -> str:
        return self.controller.law

    @property
    def overrides(self) -> dict[str, float]:
        return dict(self.numbers)

    def loop_config(self, config: rollout.LoopConfig | None = None) -> rollout.LoopConfig:
        """`config` (default `LoopConfig()`) running this variant's controller."""
        return dataclasses.replace(config or rollout.LoopConfig(), controller=self.controller)

    def apply(self, gains: Gains) -> Gains:
        """`gains` with the numbers of this variant's law (`laws.AdaptiveLaw.complete`): this
        variant's, else the gains' own, else the law's defaults."""
        return laws.get(self.law).complete(gains, self.overrides)

    def to_json(self) -> dict:
        """What every output records: allocation, law, effort_scale, and the controller's
        other settings where they are not the defaults (the numbers are in the gains each
        output records)."""
        default = coopjax.controller.ControllerConfig()
        other = {f.name: getattr(self.controller, f.name) for f in dataclasses.fields(default)
                 if f.name not in ("allocation", "law") and getattr(self.controller, f.name) != getattr(default, f.name)}
        return {"allocation": self.allocation, "law": self.law, "effort_scale": self.effort_scale} | other

    @property
    def label(self) -> str:
        parts = [p for p in (self.allocation if self.allocation != "pinv" else "",
                             self.law if self.law != "sigma" else "",
                             f"effort_x{self.effort_scale:g}" if self.effort_scale != 1.0 else "") if p]
        return "_".join(parts) or "paper"

    @classmethod
    def from_json(cls, record: dict) -> Variant:
        """The variant a record names (`to_json`, or the flags' {allocation, law,
        effort_scale, numbers}); an output without the record ran `Variant()`."""
        known = {f.name for f in dataclasses.fields(coopjax.controller.ControllerConfig)} | {"effort_scale", "numbers"}
        return cls.of(**{k: record[k] for k in known if k in record})


def paper_setup(duration: float = DURATION, dtype=None, gains: Gains | None = None,
                config: rollout.LoopConfig | None = None, variant: Variant | None = None,
                backend: str = "jax") -> batch.Setup:
    """The paper's setup (Section IV): the two-arm scene as the MJX plant, the loop
    settings (default `LoopConfig()`), the reference of `PAPER_WAYPOINTS` over `duration`
    seconds (checked against the scene's workspace) and the gains (default Table I), in
    precision `dtype` (`batch.float_dtype`), for the controller `variant` (default: the
    paper's, `Variant()`, or the one of `config.controller`; it sets the loop's controller,
    the plant's effort limits and the laws' numbers of the gains), the physics stepped by
    `backend` ("jax" or "warp", `coopjax.backends`).  The paper's study, the Monte Carlo, the
    bench and the tuner run their scenarios on it."""
    dtype = batch.float_dtype(dtype)
    if variant is None:
        variant = Variant(config.controller) if config else Variant()
    elif config and config.controller not in (coopjax.controller.ControllerConfig(), variant.controller):
        raise ValueError("paper_setup: config.controller and variant.controller differ; give the controller once, "
                         "as variant.controller")
    config = variant.loop_config(config)
    plant = make_plant(effort_scale=variant.effort_scale, backend=backend)
    mj_model, index = load_scene()
    reference = references.sample(PAPER_WAYPOINTS, coopjax.controller.PAPER_GRASP_POINTS,
                                  coopjax.controller.PAPER_HUMAN_GRASP_POINT, duration,
                                  config.controller.dt, workspace=references.workspace_of_scene(mj_model, index),
                                  dtype=dtype)
    gains = variant.apply(table_i(2, dtype=dtype) if gains is None else gains)
    return batch.Setup(plant=plant, config=config, reference=reference, gains=gains, dtype=dtype)


def paper_study(duration: float = DURATION, gains: Gains | None = None, behaviours=BEHAVIOURS,
                config: rollout.LoopConfig | None = None, dtype=None, setup: batch.Setup | None = None) -> batch.Study:
    """The paper's behaviours x {without, with} adaptive laws as one batch on the paper's
    setup (`paper_setup(duration, dtype, gains, config)`, or `setup`); labels are
    (behaviour, adaptive)."""
    setup = setup or paper_setup(duration, dtype, gains, config)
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
    variant = Variant.from_json(summary)
    controller = "" if variant == Variant() else (f", allocation {variant.allocation}, law {variant.law}, "
                                                  f"effort limits x{variant.effort_scale:g}")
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


#: The run the main job adds beside the paper's: σ = 500 with the torque-weighted allocation.
TORQUE_AWARE_RUN = "sigma_500_torque_weighted"
#: The shipped controller the main job runs beside them, with the allocation and law it records.
ROBUST_RUN = "robust"


def main_job(out_dir="experiments_out", duration: float = DURATION, dtype=None, progress: bool = True,
             gains: dict[str, Gains] | None = None, resume: bool = False, variant: Variant | None = None,
             controllers: dict[str, Variant] | None = None, backend: str = "jax") -> MainJob:
    """`coopjax experiments`: for each gain set of `gains` ({name: Gains}, default
    `gain_sets`), run the six cases, summarise and write the outputs to out_dir/<name>/.

    With `variant` None the gain sets run the paper's controller (`Variant()`, Table II) and,
    with the default gain sets, `TORQUE_AWARE_RUN` (σ = 500 with the torque-weighted
    allocation) and `ROBUST_RUN` (the shipped "robust" gains with the controller their file
    records) run beside them.  With a `variant` every gain set runs that controller;
    `controllers` ({name: Variant}) sets it per gain set.  One compiled program serves
    every run of one controller.  `backend` steps the physics (`coopjax.backends`).

    The run folder is claimed before the first compile (`outputs.claim_run_folder`:
    another run's files are refused); the manifest lists the gain sets done so far, so
    ``resume`` continues a killed job from the first gain set not written, and says
    complete once all are."""
    t0 = time.perf_counter()
    dtype = batch.float_dtype(dtype)
    controllers = controllers or {}
    runs = {name: (g, controllers.get(name, variant or Variant())) for name, g in (gains or gain_sets(dtype)).items()}
    if gains is None and variant is None:
        runs[TORQUE_AWARE_RUN] = (gain_sets(dtype)["sigma_500"], Variant.of(allocation="torque_weighted"))
        runs[ROBUST_RUN] = (named_gains(ROBUST_RUN, dtype), controller_for(ROBUST_RUN))
    studies = {v: paper_study(duration, setup=paper_setup(duration, dtype, variant=v, backend=backend))
               for v in dict.fromkeys(v for _, v in runs.values())}
    settings = {"duration": duration, "dtype": dtype.name,
                "gains": {name: coopjax.gains.gains_to_dict(v.apply(g)) for name, (g, v) in runs.items()},
                "variants": {name: v.to_json() for name, (_, v) in runs.items()}} | backends.run_settings(backend)
    done = _done_gain_sets(Path(out_dir)) if resume else []  # before the claim rewrites the manifest
    out_dir = outputs.claim_run_folder(out_dir, "coopjax experiments", settings, resume)
    programs = {}
    summaries, files = {}, []
    for name, (g, v) in runs.items():
        folder = out_dir / name
        if name in done:
            summaries[name] = json.loads((folder / "results.json").read_text())
            summaries[name]["files"] = [str(folder / f) for f in OUTPUT_FILES]
            files += [folder / f for f in OUTPUT_FILES]
            continue
        t1 = time.perf_counter()
        s = dataclasses.replace(studies[v], gains=v.apply(g))
        program = programs.setdefault(v, batch.chunk_program(studies[v]))
        traj = batch.run_study(s, progress=progress, program=program)
        summary = summarize(s, traj)
        summary |= {"gains": name, "sigma": float(g.sigma), "wall_time_s": time.perf_counter() - t1,
                    "duration_s": duration, **precision.record(dtype), "backend": backend, **v.to_json()}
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
