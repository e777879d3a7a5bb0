"""Software in the loop: the exported tick (`coopjax.deploy`) against MuJoCo C.

`run` drives the closed loop of one of the paper's cases on MuJoCo C (`mj_step` at the
scene's 1 kHz, the tick's torque held over the ten steps of a 10 ms period, the person of
`coopjax.human`: the loop of `coopjax.baseline.CLoop`) with the tick loaded from an export
folder, called once per period of simulated time, and times every call: the latency a real
loop pays between reading the measurements and commanding the torques (the checks of the
inputs, the packing, the program, the unpacking).  The report gives the latency
distribution, every tick over its budget (the period), the tracking and whether the loop
diverged, on the machine it names.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import jax
import numpy as np

from coopjax import baseline
from coopjax import batch
from coopjax import controllers
from coopjax import deploy
from coopjax import devices
from coopjax import experiments
from coopjax import metrics

#: The latency percentiles a report gives.
PERCENTILES = (50, 90, 99, 99.9)


def _fields(tree) -> dict[str, np.ndarray]:
    return {f.name: getattr(tree, f.name) for f in dataclasses.fields(tree)}


class TimedTick:
    """A loaded `deploy.Controller` in the interface of `baseline.CLoop.rollout`, timing
    each call (perf_counter_ns around the controller's call, the inputs already dicts).

    record_every: keep every k-th tick's (measurements, references, state, outputs) in
    `records` (0: none), to check the tick against the library's afterwards."""

    def __init__(self, controller: deploy.Controller, record_every: int = 0):
        self.controller = controller
        self.record_every = record_every
        self.latency_ns: list[int] = []
        self.records: list[tuple[dict, dict, dict, deploy.Tick]] = []

    def initial_state(self) -> dict:
        return self.controller.initial_state()

    def __call__(self, meas, ref, state):
        m, r = _fields(meas), _fields(ref)
        start = time.perf_counter_ns()
        out = self.controller(m, r, state)
        self.latency_ns.append(time.perf_counter_ns() - start)
        if self.record_every and (len(self.latency_ns) - 1) % self.record_every == 0:
            self.records.append((m, r, dict(state), out))
        # the tick's own command, as the MJX loop records it; the actuators' ctrlrange clips it to
        # the same ±τ_max that out.torque is clipped to, so the plant gets the same torque
        return out.diagnostics["commanded_torque"], out.state, out.diagnostics


@dataclasses.dataclass(frozen=True)
class Report:
    """What `run` measured.

    latency_us: (T,) every tick's latency (µs).  budget_s: the period.  over_budget: the
    ticks whose latency exceeded it.  loop_collections, loop_compiles: what ran inside the loop
    besides it (`deploy.realtime`; both 0 in a loop that keeps its deadlines).  steady_norm_rmse: (2,) RMSE of |e_s| (m) and |e_Θ|
    (rad) from the paper's transient split on.  trajectory: the loop's records (x, x_ref,
    tau, ok: `CLoop.rollout`).  load_s: seconds to load and compile the export.  cores: the
    CPU cores the process ran on (`deploy.pin_to_core`)."""

    case: str
    duration_s: float
    machine: str
    export: str
    settings: dict
    latency_us: np.ndarray
    budget_s: float
    over_budget: tuple[int, ...]
    load_s: float
    cores: tuple[int, ...]
    diverged: bool
    diverged_tick: int
    steady_norm_rmse: tuple[float, float]
    trajectory: dict
    loop_collections: int = 0
    loop_compiles: int = 0
    signed: bool = False

    def percentiles(self) -> dict[str, float]:
        return {f"p{p:g}": float(np.percentile(self.latency_us, p)) for p in PERCENTILES}

    def to_json(self) -> dict:
        lat = self.latency_us
        return {"case": self.case, "duration_s": self.duration_s, "machine": self.machine, "export": self.export,
                "settings": self.settings, "ticks": int(lat.size), "budget_s": self.budget_s,
                "latency_us": {**self.percentiles(), "max": float(lat.max()), "mean": float(lat.mean())},
                "over_budget_ticks": list(self.over_budget), "load_s": self.load_s, "cores": list(self.cores),
                "loop_collections": self.loop_collections, "loop_compiles": self.loop_compiles,
                "signed": self.signed,
                "diverged": self.diverged,
                "diverged_tick": self.diverged_tick,
                "steady_norm_rmse": {"position_m": self.steady_norm_rmse[0], "attitude_rad": self.steady_norm_rmse[1]}}


def case_name(text: str) -> str:
    """A case of `experiments.BEHAVIOURS`, also written with - or _ for the space."""
    name = text.replace("_", " ").replace("-", " ")
    if name not in experiments.BEHAVIOURS:
        raise ValueError(f"--case must be one of {list(experiments.BEHAVIOURS)}, got {text!r}")
    return name


def setup_for(manifest: dict, duration: float) -> batch.Setup:
    """The paper's setup (float64) for the controller an export was made with: its allocation,
    law and effort scale, so that the MuJoCo C plant has the limits the tick assumes."""
    s = manifest["settings"]
    controller = controllers.resolve("table_i", allocation=s["allocation"], law=s["law"],
                                     effort_scale=s.get("effort_scale", 1.0), dtype=np.float64,
                                     min_cos_pitch=s["min_cos_pitch"], min_singular_value=s["min_singular_value"])
    setup = experiments.paper_setup(duration, np.float64, controller)
    if abs(setup.config.controller.dt - float(manifest["period_s"])) > 1e-12:
        raise ValueError(f"the export's period is {manifest['period_s']} s; the loop runs at "
                         f"{setup.config.controller.dt} s")
    return setup


def run(export_dir, case: str = "disturb", duration: float = experiments.DURATION, record_every: int = 0,
        controller: deploy.Controller | None = None, key=None) -> tuple[Report, TimedTick]:
    """The exported tick in `export_dir` (or an already loaded `controller`) driving `case`
    on MuJoCo C for `duration` seconds; `key`: the signing key `deploy.load` checks (its
    bytes or its file).  Returns the `Report` and the `TimedTick` (its records, where
    `record_every` > 0)."""
    case = case_name(case)
    if not duration > 0:
        raise ValueError(f"--duration must be > 0 s, got {duration}")
    start = time.perf_counter()
    controller = controller or deploy.load(export_dir, key=key)
    load_s = time.perf_counter() - start
    setup = setup_for(controller.manifest, duration)
    adaptive = bool(controller.settings["adaptive"])
    study = experiments.paper_study(setup=setup, behaviours=(case,))
    row = study.labels.index((case, adaptive))
    scenario = jax.tree_util.tree_map(lambda a: np.asarray(a[row]), study.scenarios)
    loop = baseline.CLoop(setup.config, effort_scale=float(controller.settings.get("effort_scale", 1.0)))
    timed = TimedTick(controller, record_every)
    with deploy.realtime() as quiet:  # no collection and no compile inside the loop
        out = loop.rollout(setup.gains, scenario, setup.reference, controller=timed)
    lat = np.asarray(timed.latency_ns, dtype=float) / 1e3
    budget = controller.period
    n = len(out["x"])
    t = np.asarray(setup.reference.t)[:n]
    traj = metrics.norm_rmse(_Track(t=t, x=out["x"], x_ref=out["x_ref"]), "steady", metrics.transient_end_for(duration))
    report = Report(case=case, duration_s=float(duration), machine=devices.machine_description(),
                    export=str(export_dir or controller.folder), settings=dict(controller.settings), latency_us=lat,
                    budget_s=budget, over_budget=tuple(int(i) for i in np.flatnonzero(lat > budget * 1e6)),
                    load_s=load_s, cores=tuple(sorted(os.sched_getaffinity(0))), diverged=bool(out["diverged"]), diverged_tick=int(out["diverged_tick"]),
                    steady_norm_rmse=tuple(float(v) for v in np.asarray(traj)), trajectory=out,
                    loop_collections=quiet.collections, loop_compiles=quiet.compiles,
                    signed=bool(getattr(controller, "signed", False)))
    return report, timed


@dataclasses.dataclass(frozen=True)
class _Track:
    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray


def format_report(report: Report) -> str:
    p = report.percentiles()
    lat = report.latency_us
    lines = [
        (f"software in the loop: {report.case}, {report.duration_s:g} s ({lat.size} ticks at "
         f"{1 / report.budget_s:g} Hz) on MuJoCo C, export {report.export}"),
        f"  machine: {report.machine}; running on core(s) {list(report.cores)}",
        f"  settings: {report.settings}",
        f"  signature: {'verified with the key given' if report.signed else 'not checked (no key given)'}",
        (f"  tick latency (µs): p50 {p['p50']:.1f}, p90 {p['p90']:.1f}, p99 {p['p99']:.1f}, "
         f"p99.9 {p['p99.9']:.1f}, max {lat.max():.1f}, mean {lat.mean():.1f}"),
        (f"  over the {report.budget_s * 1e3:g} ms budget: {len(report.over_budget)} tick(s)"
         + (f" (first: {list(report.over_budget[:10])})" if report.over_budget else "")),
        f"  load and compile: {report.load_s:.2f} s; inside the loop: {report.loop_collections} garbage "
        f"collection(s), {report.loop_compiles} compile(s)",
        f"  diverged: {report.diverged}" + (f" at tick {report.diverged_tick}" if report.diverged else ""),
        f"  steady RMSE of |e_s| {report.steady_norm_rmse[0]:.4f} m, of |e_Θ| {report.steady_norm_rmse[1]:.4f} rad",
    ]
    return "\n".join(lines)


def write_report(report: Report, path) -> Path:
    from coopjax import outputs

    return outputs.write_json(path, report.to_json())
