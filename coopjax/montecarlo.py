"""Monte Carlo of human behaviours: a seeded sampler of scenarios and batch statistics.

`sample_scenarios` draws one stacked `Scenario` pytree (leading axis = batch) of people and
uncertainties from documented ranges (`SamplerRanges`): joint stiffness K (relaxed to
co-contracted, design notes), damping ratio, how closely the person follows the load, the
behaviour (no interaction with a given share, else an assisting lead and/or a disturbing
pulse pair and shake, with random amplitudes, times and directions), the controller's load
mass and inertia error, and sensor noise.  The same seed gives the same batch.

`batch_statistics` summarises a metric over the non-diverged scenarios of a batch: mean,
percentiles, CVaR of the worst 10% and the share of diverged scenarios.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from coopjax import backends
from coopjax import batch
from coopjax import controller
from coopjax import controllers
from coopjax import devices
from coopjax import experiments
import coopjax.gains
from coopjax import human
import coopjax.metrics
from coopjax import outputs
from coopjax import plots
from coopjax import precision
from coopjax import rollout
from coopjax._checks import is_real
from coopjax.rollout import Scenario, SensorNoise


@dataclasses.dataclass(frozen=True)
class SamplerRanges:
    """Uniform ranges (low, high) of the sampled quantities; shares in [0, 1].

    stiffness_shoulder_elbow, stiffness_wrist: K (N m/rad), relaxed to co-contracted
      (design notes: about 15 N m/rad rising 3-5x; wrist 0.5-10).
    damping_ratio: deflection damping / K (s), 0.05-0.15.
    follow_time: lag of the person's equilibrium behind the arm (s).
    no_interaction_share: share of people who do not hold the load.
    assist_share: share of holding people who assist (the others disturb).
    assist_gain (N/m), assist_lead (s), max_force (N): the assisting lead.
    pulse_force (N), pulse_time (s), pulse_width (s): the disturbing pulses (2 per person).
    shake_force (N), shake_frequency (Hz): the disturbing shake.
    mass_error, inertia_error: relative error of the controller's load mass and inertia.
    noise_scale: sensor noise as a multiple of `NOMINAL_NOISE`.
    """

    stiffness_shoulder_elbow: tuple = (10.0, 60.0)
    stiffness_wrist: tuple = (2.0, 10.0)
    damping_ratio: tuple = (0.05, 0.15)
    follow_time: tuple = (0.03, 0.08)
    no_interaction_share: float = 0.2
    assist_share: float = 0.5
    assist_gain: tuple = (20.0, 80.0)
    assist_lead: tuple = (0.2, 0.8)
    max_force: tuple = (10.0, 30.0)
    pulse_force: tuple = (0.0, 15.0)
    pulse_time: tuple = (6.0, 18.0)
    pulse_width: tuple = (0.2, 0.6)
    shake_force: tuple = (0.0, 5.0)
    shake_frequency: tuple = (0.2, 1.0)
    mass_error: tuple = (-0.1, 0.1)
    inertia_error: tuple = (-0.2, 0.2)
    noise_scale: tuple = (0.0, 1.0)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_share"):
                if not (is_real(v) and 0.0 <= v <= 1.0):
                    raise ValueError(f"SamplerRanges.{f.name} must be a number in [0, 1], got {v!r}")
            elif not (isinstance(v, (tuple, list)) and len(v) == 2 and all(is_real(x) for x in v)):
                raise ValueError(f"SamplerRanges.{f.name} must be a pair of numbers (low, high), got {v!r}")
            elif not (np.isfinite(v).all() and v[0] <= v[1]):
                raise ValueError(f"SamplerRanges.{f.name} must be a finite (low, high) with low <= high, got {v}")
            elif f.name in _LOWER_BOUNDS:
                bound, strict = _LOWER_BOUNDS[f.name]
                if v[0] < bound or (strict and v[0] == bound):
                    raise ValueError(f"SamplerRanges.{f.name} must have low {'>' if strict else '>='} {bound:g} "
                                     f"(a physical person, load and sensor), got {v}")


#: Physical lower bounds of the sampled ranges, (bound, strict): positive stiffness, lag and
#: pulse width, a load model whose mass and inertia stay positive (relative error > -1),
#: non-negative forces, gains, times, damping and noise.
_LOWER_BOUNDS = {"stiffness_shoulder_elbow": (0.0, True), "stiffness_wrist": (0.0, True), "damping_ratio": (0.0, False),
                 "follow_time": (0.0, True), "assist_gain": (0.0, False), "assist_lead": (0.0, False),
                 "max_force": (0.0, False), "pulse_force": (0.0, False), "pulse_time": (0.0, False),
                 "pulse_width": (0.0, True), "shake_force": (0.0, False), "shake_frequency": (0.0, False),
                 "mass_error": (-1.0, True), "inertia_error": (-1.0, True), "noise_scale": (0.0, False)}

#: Named sampler ranges (`coopjax montecarlo --ranges`): "training", the defaults the tuner
#: trains and validates on; "beyond", past them where the tuning study checks robustness
#: (shoulder and elbow stiffness up to 100 N m/rad, the person's lag up to 0.3 s, the
#: controller's load mass off by up to ±25%).
RANGE_PRESETS = {"training": SamplerRanges(),
                 "beyond": SamplerRanges(stiffness_shoulder_elbow=(10.0, 100.0), follow_time=(0.03, 0.3),
                                         mass_error=(-0.25, 0.25))}


def named_ranges(name: str) -> SamplerRanges:
    """A `RANGE_PRESETS` entry (--ranges)."""
    if name not in RANGE_PRESETS:
        raise ValueError(f"--ranges must be one of {sorted(RANGE_PRESETS)}, got {name!r}")
    return RANGE_PRESETS[name]


#: Standard deviations at noise_scale 1: motion capture 1 mm / 2 mrad, velocities from it,
#: encoder rates and the deflection estimate.
NOMINAL_NOISE = dict(load_pos=1e-3, load_rpy=2e-3, load_vel=5e-3, load_ang_vel=1e-2, joint_rate=1e-3,
                     deflection=1e-3)


def _unit(key, shape):
    v = jax.random.normal(key, shape + (3,))
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def sample_scenarios(seed: int, n: int, ranges: SamplerRanges = SamplerRanges(), adaptive: bool = True,
                     base_model: controller.ControllerModel | None = None, dtype=None) -> Scenario:
    """n scenarios as one stacked `Scenario` (every leaf has leading axis n), from `seed`."""
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n (--n) must be an integer >= 1, got {n!r}")
    if not (isinstance(seed, (int, np.integer)) and 0 <= seed < 2**32):
        raise ValueError(f"seed (--seed) must be an integer in [0, 2^32), got {seed!r}")
    dtype = jax.dtypes.canonicalize_dtype(np.float64) if dtype is None else dtype
    keys = iter(jax.random.split(jax.random.PRNGKey(seed), 24))
    r = ranges

    def u(rng, shape=()):
        return jax.random.uniform(next(keys), (n,) + shape, dtype, rng[0], rng[1])

    holds = jax.random.uniform(next(keys), (n,)) >= r.no_interaction_share
    assists = jax.random.uniform(next(keys), (n,)) < r.assist_share
    stiffness = jnp.concatenate([u(r.stiffness_shoulder_elbow, (4,)), u(r.stiffness_wrist, (3,))], axis=1)
    pulse_times = jnp.sort(u(r.pulse_time, (2,)), axis=1)
    human_params = human.HumanParams(
        holds=holds, stiffness=stiffness, damping_ratio=u(r.damping_ratio), follow_time=u(r.follow_time),
        assist_gain=jnp.where(assists, u(r.assist_gain), 0.0), assist_lead=u(r.assist_lead),
        max_force=u(r.max_force), pulse_times=pulse_times,
        pulse_forces=jnp.where(assists[:, None], 0.0, u(r.pulse_force, (2,))),
        pulse_directions=_unit(next(keys), (n, 2)).astype(dtype), pulse_width=u(r.pulse_width),
        shake_force=jnp.where(assists, 0.0, u(r.shake_force)), shake_frequency=u(r.shake_frequency),
        shake_direction=_unit(next(keys), (n,)).astype(dtype), force_noise=jnp.zeros(n, dtype),
    )
    model = controller.paper_model(dtype=dtype) if base_model is None else base_model
    mass = model.mass * (1.0 + u(r.mass_error))
    inertia = model.inertia * (1.0 + u(r.inertia_error, (3,)))
    tile = lambda a: jnp.broadcast_to(a, (n,) + a.shape)  # noqa: E731
    models = controller.ControllerModel(mass=mass, inertia=inertia, grasp_points=tile(model.grasp_points),
                                        human_grasp_point=tile(model.human_grasp_point),
                                        disturbance_prior=tile(model.disturbance_prior),
                                        stiffness_prior=tile(model.stiffness_prior))
    scale = u(r.noise_scale)
    noise = SensorNoise(**{k: scale * v for k, v in NOMINAL_NOISE.items()})
    scenario_keys = jax.vmap(jax.random.key_data)(jax.random.split(next(keys), n))
    return Scenario(human=human.validate(human_params), noise=noise, model=models, key=scenario_keys,
                    adaptive=jnp.full(n, adaptive))


def batch_statistics(values, diverged, worst_share: float = 0.1) -> dict:
    """Statistics of a per-scenario metric (larger = worse) over the non-diverged scenarios.

    values: (B,) or (B, K).  diverged: (B,) bool.  Returns mean, p5, p50, p95, max,
    cvar (the mean of the worst `worst_share` of the scenarios, at least one), count and
    diverged_share; NaN statistics where every scenario diverged.
    """
    values = np.asarray(values, dtype=float)
    diverged = np.asarray(diverged, dtype=bool).reshape(-1)
    if values.shape[0] != diverged.shape[0]:
        raise ValueError(f"values ({values.shape[0]}) and diverged ({diverged.shape[0]}) must have one batch size")
    if not 0.0 < worst_share <= 1.0:
        raise ValueError(f"worst_share must be in (0, 1], got {worst_share}")
    ok = values[~diverged]
    out = {"count": int(ok.shape[0]), "diverged_share": float(diverged.mean())}
    if ok.shape[0] == 0:
        nan = np.full(values.shape[1:], np.nan)
        return out | {k: nan for k in ("mean", "p5", "p50", "p95", "max", "cvar")}
    k = max(1, int(np.ceil(worst_share * ok.shape[0])))
    worst = np.sort(ok, axis=0)[-k:]
    return out | {"mean": ok.mean(0), "p5": np.percentile(ok, 5, axis=0), "p50": np.percentile(ok, 50, axis=0),
                  "p95": np.percentile(ok, 95, axis=0), "max": ok.max(0), "cvar": worst.mean(0)}


# ----------------------------------------------------------------------------- the run

CASES = ("without", "with")
#: The Monte Carlo's progress file in its run folder (removed once the run is complete).
PROGRESS = "progress.npz"


def montecarlo_study(n: int, seed: int = 0, ranges: SamplerRanges = SamplerRanges(),
                     duration: float = experiments.DURATION, controller=None, cases=CASES, dtype=None,
                     setup: batch.Setup | None = None) -> batch.Study:
    """A `Study` of n sampled people on the paper's setup (`experiments.paper_setup` with
    `controller`, a `controllers.Controller`, default the paper's with Table I; or
    `setup`), each run once per case of `cases` ("without" / "with" the adaptive laws): 2n
    scenarios for both, people first without then with.  Labels are (person index,
    adaptive)."""
    unknown = [c for c in cases if c not in CASES]
    if unknown or not cases:
        raise ValueError(f"cases must be a non-empty subset of {CASES}, got {cases}")
    setup = setup or experiments.paper_setup(duration, dtype, controller)
    people = sample_scenarios(seed, n, ranges, dtype=setup.dtype)
    parts, labels = [], []
    for case in cases:
        on = case == "with"
        parts.append(dataclasses.replace(people, adaptive=jnp.full(n, on)))
        labels += [(i, on) for i in range(n)]
    return batch.Study.of(setup, batch.concatenate(parts), labels)


@precision.jit
def _chunk_sums(records: rollout.TickRecord, t: jax.Array, transient_end) -> batch.RunningSums:
    """Per-scenario sums over one chunk of ticks: squared errors per component and of the
    norms in each regime, counts, and running maxima.  records: (B, T, ...); t: (T,)."""
    e = coopjax.metrics.tracking_error(records.x, records.x_ref)
    sq = e**2
    norms = jnp.stack([jnp.sum(sq[..., :3], -1), jnp.sum(sq[..., 3:6], -1)], -1)
    steady = (t >= transient_end).astype(e.dtype)[None, :, None]
    sums = {"steady_sq": jnp.sum(steady * sq, 1), "transient_sq": jnp.sum((1 - steady) * sq, 1),
            "steady_norm_sq": jnp.sum(steady * norms, 1), "transient_norm_sq": jnp.sum((1 - steady) * norms, 1),
            "saturated_ticks": jnp.sum(records.saturation > 0, 1),
            "fallback_ticks": jnp.sum(records.fallback, 1)}
    maxima = {"max_saturation": jnp.max(records.saturation, 1),
              "max_abs_torque": jnp.max(jnp.abs(records.tau), (1, 2)),
              "max_arm_weld": jnp.max(records.weld[:, :, :-1, 0], (1, 2)),
              "max_f_h": jnp.max(jnp.linalg.norm(records.f_h[..., :3], axis=-1), 1)}
    return batch.RunningSums(sums=sums, maxima=maxima)


def run_montecarlo(study: batch.Study, progress: bool = True, program: batch.ChunkProgram | None = None,
                   transient_end: float | None = None, cpu_group: int = batch.CPU_GROUP,
                   checkpoint: Path | None = None) -> dict:
    """Roll a Monte Carlo study out chunk by chunk (`batch.collect`, spread over all
    devices) and reduce every chunk on the devices to per-scenario running sums, so that
    memory stays O(batch).  Returns NumPy arrays over the B scenarios: steady and
    transient RMSE per component (B, S) and of |e_s|, |e_Θ| (B, 2), the largest torque
    saturation, saturated share of ticks, share of ticks the allocation fell back to G^+,
    largest arm-weld violation and |f_H|, and the diverged flags and ticks.

    checkpoint: a file (``.npz``) where the progress is saved after every chunk, and from
    which a run continues if it exists (the same result as a run never stopped)."""
    t_all = np.asarray(study.reference.t)
    if transient_end is None:
        transient_end = coopjax.metrics.transient_end_for(len(t_all) * study.config.controller.dt)
    n = study.reference.n_ticks
    start = save = None
    if checkpoint is not None:
        start = load_progress(checkpoint, batch.initial_loops(study)) if Path(checkpoint).exists() else None
        save = functools.partial(save_progress, checkpoint)
    acc, final = batch.collect(study, program, reduce=lambda rec, t: _chunk_sums(rec, t, transient_end),
                               combine=batch.RunningSums.combine, progress=progress, desc="Monte Carlo",
                               cpu_group=cpu_group, start=start, on_chunk=save)
    sums, maxima = acc.sums, acc.maxima
    n_steady = max(int(np.sum(t_all >= transient_end)), 1)
    n_transient = max(int(np.sum(t_all < transient_end)), 1)
    return {
        "steady_rmse": np.sqrt(sums["steady_sq"] / n_steady), "transient_rmse": np.sqrt(sums["transient_sq"] / n_transient),
        "steady_norm_rmse": np.sqrt(sums["steady_norm_sq"] / n_steady),
        "transient_norm_rmse": np.sqrt(sums["transient_norm_sq"] / n_transient),
        "max_saturation": maxima["max_saturation"], "saturated_share": sums["saturated_ticks"] / n,
        "fallback_share": sums["fallback_ticks"] / n,
        "max_abs_torque": maxima["max_abs_torque"], "max_arm_weld": maxima["max_arm_weld"],
        "max_f_h": maxima["max_f_h"],
        "diverged": np.asarray(final.diverged), "diverged_tick": np.asarray(final.diverged_tick),
        "adaptive": np.array([a for _, a in study.labels]), "person": np.array([i for i, _ in study.labels]),
        "transient_end": np.asarray(transient_end),
    }


def save_progress(path: Path, progress: batch.Progress) -> None:
    """A `batch.Progress` of `run_montecarlo` (running sums and loop states) as one npz,
    written atomically."""
    arrays = {"group": np.asarray(progress.group), "first": np.asarray(progress.first),
              "n_parts": np.asarray(len(progress.parts))}

    def put(prefix, sums):
        arrays.update({f"{prefix}/sums/{k}": v for k, v in sums.sums.items()})
        arrays.update({f"{prefix}/maxima/{k}": v for k, v in sums.maxima.items()})
    for g, (part, final) in enumerate(zip(progress.parts, progress.finals)):
        put(f"part{g}", part)
        arrays.update({f"final{g}/{i}": leaf for i, leaf in enumerate(jax.tree_util.tree_leaves(final))})
    if progress.acc is not None:
        put("acc", progress.acc)
        arrays.update({f"loops/{i}": leaf for i, leaf in enumerate(jax.tree_util.tree_leaves(progress.loops))})
    outputs.write_npz(path, **arrays)


def load_progress(path: Path, loops_template: rollout.LoopState) -> batch.Progress:
    """The `batch.Progress` saved by `save_progress`; `loops_template` gives the LoopState
    structure (any batch size)."""
    data = outputs.load_npz(path)
    treedef = jax.tree_util.tree_structure(loops_template)

    def sums(prefix):
        pick = lambda kind: {k.split("/", 2)[2]: v for k, v in data.items()  # noqa: E731
                             if k.startswith(f"{prefix}/{kind}/")}
        return batch.RunningSums(sums=pick("sums"), maxima=pick("maxima"))

    def loops(prefix):
        leaves = [data[f"{prefix}/{i}"] for i in range(treedef.num_leaves)]
        return jax.tree_util.tree_unflatten(treedef, leaves)
    n_parts = int(data["n_parts"])
    has_acc = any(k.startswith("acc/") for k in data)
    return batch.Progress(group=int(data["group"]), first=int(data["first"]),
                          parts=[sums(f"part{g}") for g in range(n_parts)],
                          finals=[loops(f"final{g}") for g in range(n_parts)],
                          acc=sums("acc") if has_acc else None, loops=loops("loops") if has_acc else None)


def summarize(metrics: dict, worst_share: float = 0.1, holds=None) -> dict:
    """Statistics per case (without/with adaptive, `batch_statistics`) of the steady and
    transient error-norm RMSEs, the saturated share, the allocation's fallback share (ticks
    where the torque-weighted allocation fell back to G^+) and the largest arm-weld violation,
    and the paired comparison per person: the share of people whose steady attitude-norm
    RMSE the adaptive laws lowered, and the median relative change.

    holds: (B,) bool per scenario, whether its person holds the load (`HumanParams.holds`);
    given, ``by_interaction`` repeats the steady statistics and the paired comparison for the
    people who hold the load and for those who do not (no interaction), whose errors come
    from the load model alone."""
    n = len(metrics["diverged"])
    keys = [k for k in ("steady_rmse", "transient_rmse", "steady_norm_rmse", "transient_norm_rmse", "max_saturation",
                        "saturated_share", "fallback_share", "max_abs_torque", "max_arm_weld", "max_f_h")
            if k in metrics]
    values = np.concatenate([np.reshape(np.asarray(metrics[k], float), (n, -1)) for k in keys] or [np.zeros((n, 0))],
                            axis=1)
    finite = np.all(np.isfinite(values), axis=1)  # a diverged scenario is frozen: its metrics stay finite
    out = {"cases": {}, "transient_end_s": float(metrics["transient_end"]),
           "scenarios": n, "diverged_scenarios": int(np.sum(metrics["diverged"])),
           "nonfinite_scenarios": int(np.sum(~finite))}
    adaptive, diverged = metrics["adaptive"], metrics["diverged"]
    for case, on in (("without", False), ("with", True)):
        rows = adaptive == on
        if not rows.any():
            continue
        div = diverged[rows]
        stats = _error_statistics(metrics, rows, worst_share, ("steady", "transient"))
        stats["saturated_share"] = batch_statistics(metrics["saturated_share"][rows], div, worst_share)
        if "fallback_share" in metrics:
            share = np.asarray(metrics["fallback_share"])[rows]
            stats["fallback_share"] = batch_statistics(share, div, worst_share)
            out.setdefault("people_in_fallback", {})[case] = {"people": int(np.sum(share > 0)), "of": int(rows.sum())}
        stats["max_arm_weld_m"] = batch_statistics(metrics["max_arm_weld"][rows], div, worst_share)
        out["cases"][case] = stats
    if len(out["cases"]) == 2:
        out["paired"] = _paired(metrics)
        out["diverged_by_saturation_quarter"] = saturation_quarters(metrics["saturated_share"][~adaptive],
                                                                    diverged[adaptive])
    if holds is not None:
        holds = np.asarray(holds, bool).reshape(-1)
        if holds.shape != (n,):
            raise ValueError(f"holds must have one entry per scenario ({n}), got shape {holds.shape}")
        out["by_interaction"] = {}
        one_case = adaptive == adaptive[0]  # each person once
        for group, member in (("holds", holds), ("no_interaction", ~holds)):
            entry = {"people": int(member[one_case].sum())}
            for case in out["cases"]:
                entry[case] = _error_statistics(metrics, (adaptive == (case == "with")) & member, worst_share)
            if len(out["cases"]) == 2:
                entry["paired"] = _paired(metrics, member[~adaptive])
            out["by_interaction"][group] = entry
    return outputs.strict_json(out)


def _error_statistics(metrics: dict, rows, worst_share: float, regimes=("steady",)) -> dict:
    """`batch_statistics` of the position and attitude error-norm RMSEs of each regime over
    the scenarios `rows` ((B,) bool): {"steady_position_m": ..., "steady_attitude_rad": ...}."""
    return {f"{regime}_{part}": batch_statistics(metrics[f"{regime}_norm_rmse"][rows, j], metrics["diverged"][rows],
                                                 worst_share)
            for regime in regimes for j, part in enumerate(("position_m", "attitude_rad"))}


def _paired(metrics: dict, people=None) -> dict:
    """The paired comparison of the steady attitude-norm RMSE without and with the laws over
    `people` ((P,) bool over the people, who are in the same order in both halves; default
    all), those bounded in both runs."""
    adaptive, diverged = metrics["adaptive"], metrics["diverged"]
    off, on = ~adaptive, adaptive
    both = ~diverged[off] & ~diverged[on]
    if people is not None:
        both &= people
    a = metrics["steady_norm_rmse"][off][both, 1]
    b = metrics["steady_norm_rmse"][on][both, 1]
    change = (b - a) / np.maximum(a, np.finfo(float).tiny)
    pct = (lambda q: float(100 * np.percentile(change, q))) if both.any() else (lambda q: float("nan"))
    return {"people": int(both.sum()), "attitude_improved_share": float(np.mean(b < a)) if both.any() else float("nan"),
            "attitude_change_median_pct": pct(50), "attitude_change_p5_pct": pct(5), "attitude_change_p95_pct": pct(95)}


def saturation_quarters(saturated_without: np.ndarray, diverged_with: np.ndarray) -> dict:
    """The diverged share with the adaptive laws per quarter of the people ranked by their
    saturated share of ticks without them (ties split by rank): the windup signature.
    Returns {"edges": the saturated shares at the quarters' bounds (5,), "diverged_share":
    (4,), "people": (4,)}; empty lists for fewer than 4 people."""
    s, d = np.asarray(saturated_without, float), np.asarray(diverged_with, bool)
    if len(s) < 4:
        return {"edges": [], "diverged_share": [], "people": []}
    quarter = (4 * np.argsort(np.argsort(s, kind="stable"), kind="stable")) // len(s)
    return {"edges": [float(v) for v in np.quantile(s, [0.0, 0.25, 0.5, 0.75, 1.0])],
            "diverged_share": [float(d[quarter == q].mean()) for q in range(4)],
            "people": [int(np.sum(quarter == q)) for q in range(4)]}


def format_summary(summary: dict) -> str:
    """Markdown table of the statistics per case."""
    lines = ["| case | metric | mean | p5 | p50 | p95 | CVaR 10% | max | diverged |", "|" + " --- |" * 9]
    for case, stats in summary["cases"].items():
        for name, s in stats.items():
            if s["count"] == 0:
                lines.append(f"| {case} adaptive | {name} | no statistic: every scenario diverged | | | | | | "
                             f"{100 * s['diverged_share']:.1f}% |")
                continue
            lines.append(f"| {case} adaptive | {name} | " + " | ".join(f"{s[k]:.4g}" for k in
                         ("mean", "p5", "p50", "p95", "cvar", "max")) + f" | {100 * s['diverged_share']:.1f}% |")
    lines += ["", f"Steady state: t >= {summary['transient_end_s']:g} s; transient before."]
    if "nonfinite_scenarios" in summary:
        lines.append(f"Of {summary['scenarios']} scenarios, {summary['diverged_scenarios']} diverged (flagged and frozen) "
                     f"and {summary['nonfinite_scenarios']} have a non-finite metric.")
    p = summary.get("paired")
    if p and p["people"] == 0:
        lines.append("Paired: no person stayed bounded in both runs, so there is no paired statistic.")
    elif p:
        lines.append(f"Paired over {p['people']} people (neither run diverged): the adaptive laws lower the steady "
                     f"attitude-norm RMSE for {100 * p['attitude_improved_share']:.1f}% of them; median change "
                     f"{p['attitude_change_median_pct']:+.1f}% (p5 {p['attitude_change_p5_pct']:+.1f}%, "
                     f"p95 {p['attitude_change_p95_pct']:+.1f}%).")
    fallback = summary.get("people_in_fallback")
    if fallback:
        lines.append("People whose allocation fell back to G^+ (an arm near a singular Jacobian) on at least one "
                     "tick: " + ", ".join(f"{case} adaptive {v['people']} of {v['of']}" for case, v in fallback.items())
                     + ".")
    groups = summary.get("by_interaction")
    if groups:
        lines += ["", "| people | case | steady attitude p50 / CVaR 10% (rad) | steady position p50 / CVaR 10% (m) "
                  "| attitude lowered by the laws |", "|" + " --- |" * 5]
        names = {"holds": "hold the load", "no_interaction": "no interaction"}
        stat = (lambda s: "-" if s["count"] == 0 else f"{s['p50']:.4g} / {s['cvar']:.4g}")  # noqa: E731
        for group, entry in groups.items():
            p = entry.get("paired")
            for case in (c for c in CASES if c in entry):
                att, pos = entry[case]["steady_attitude_rad"], entry[case]["steady_position_m"]
                improved = (f"{100 * p['attitude_improved_share']:.1f}% of {p['people']}"
                            if case == "with" and p and p["people"] else "")
                lines.append(f"| {names[group]} ({entry['people']}) | {case} adaptive | {stat(att)} | {stat(pos)} "
                             f"| {improved} |")
        lines.append("")
    q = summary.get("diverged_by_saturation_quarter")
    if q and q["people"]:
        lines.append("Diverged with the adaptive laws per quarter of saturated share without them: " + ", ".join(
            f"{100 * lo:.1f}-{100 * hi:.1f}%: {100 * d:.1f}%"
            for lo, hi, d in zip(q["edges"][:-1], q["edges"][1:], q["diverged_share"])) + ".")
    if "allocation" in summary:
        lines.append(f"Controller: allocation {summary['allocation']}, adaptive law {summary['law']}, "
                     f"effort limits x{summary['effort_scale']:g}.")
    return "\n".join(lines)


def write_outputs(study: batch.Study, metrics: dict, summary: dict, out_dir) -> list[Path]:
    """montecarlo.json (statistics), montecarlo.md (table), per_scenario.npz (the sampled
    people and their metrics) and distribution.png in out_dir."""
    out_dir = outputs.output_dir(out_dir)
    outputs.write_json(out_dir / "montecarlo.json", summary)
    outputs.write_text(out_dir / "montecarlo.md", format_summary(summary) + "\n")
    people = {f"human_{k}": np.asarray(getattr(study.scenarios.human, k))
              for k in human.HumanParams.__dataclass_fields__}
    people |= {"model_mass": np.asarray(study.scenarios.model.mass),
               "model_inertia": np.asarray(study.scenarios.model.inertia),
               "noise_load_pos": np.asarray(study.scenarios.noise.load_pos)}
    outputs.write_npz(out_dir / "per_scenario.npz", compressed=True, **metrics, **people)
    fig = plots.montecarlo_distribution(metrics, out_dir / "distribution.png")
    return [out_dir / n for n in ("montecarlo.json", "montecarlo.md", "per_scenario.npz")] + [fig]


def main_job(n: int = 4096, seed: int = 0, duration: float = experiments.DURATION,
             controller: controllers.Controller | str = "sigma_500", cases=CASES, dtype=None, out_dir="montecarlo_out",
             progress: bool = True, resume: bool = False, ranges: str = "training", delay_ticks: int = 0,
             backend: str = "jax") -> dict:
    """`coopjax montecarlo`: n sampled people (seed, from the `RANGE_PRESETS` entry
    `ranges`) x `cases` on the paper's setup with `controller` (`controllers.Controller`,
    or a gain set's name or file for `controllers.resolve` with its recorded controller:
    allocation, adaptive law, effort scale, gains) and `delay_ticks` control ticks of
    measurement-to-torque delay (`LoopConfig.delay_ticks`), the physics stepped by `backend`
    (`coopjax.backends`), over every device; writes
    `write_outputs` to out_dir (on the first host) and returns the summary with the run's
    settings, machine, wall time and files.

    The run folder is claimed first (`outputs.claim_run_folder`: another run's files are
    refused); the progress is saved after every chunk (``progress.npz``), and ``resume``
    continues a killed run to the same result.  The manifest, written last, says the run
    is complete."""
    if n < 1:
        raise ValueError(f"--n must be >= 1, got {n}")
    if not (isinstance(delay_ticks, (int, np.integer)) and delay_ticks >= 0):
        raise ValueError(f"--delay-ticks must be an integer >= 0, got {delay_ticks!r}")
    t0 = time.perf_counter()
    dtype = batch.float_dtype(dtype)
    if not isinstance(controller, controllers.Controller):
        controller = controllers.resolve(controller, dtype=dtype)
    gains = controller.source
    settings = {"n": n, "seed": seed, "duration": duration, "gains": gains, "cases": list(cases), "dtype": dtype.name,
                "ranges": ranges, "delay_ticks": delay_ticks} | controller.to_json() | controller.numbers
    settings |= backends.run_settings(backend)
    first_host = jax.process_index() == 0
    out_dir = Path(out_dir)
    # Every input is checked in building the study (no compile yet), then the folder is claimed.
    setup = experiments.paper_setup(duration, dtype, controller, loop=rollout.LoopConfig(delay_ticks=delay_ticks),
                                    backend=backend)
    study = montecarlo_study(n, seed, named_ranges(ranges), cases=cases, setup=setup)
    if first_host:  # refused now, not after the run
        outputs.claim_run_folder(out_dir, "coopjax montecarlo", settings, resume)
    mesh = devices.batch_mesh()
    checkpoint = out_dir / PROGRESS if first_host and jax.process_count() == 1 else None
    metrics = run_montecarlo(study, progress=progress, checkpoint=checkpoint)
    wall = time.perf_counter() - t0
    summary = summarize(metrics, holds=study.scenarios.human.holds)
    steps = study.size * study.reference.n_ticks * study.config.substeps
    summary |= {"n_people": n, "seed": seed, "duration_s": duration, "gains": gains,
                "gain_values": coopjax.gains.gains_to_dict(setup.gains), **precision.record(dtype),
                "ranges": ranges, "delay_ticks": delay_ticks, "backend": backend, **controller.to_json(),
                "machine": devices.machine_description(), "devices": devices.describe(mesh), "wall_time_s": wall,
                "physics_steps_per_s_incl_compile": steps / wall, "scenarios": study.size}
    if first_host:  # several hosts: each holds every row after the gather; one writes
        files = write_outputs(study, metrics, summary, out_dir)
        summary["files"] = [str(f) for f in files]
        outputs.write_manifest(out_dir, "coopjax montecarlo", settings, complete=True, files=files)
        if checkpoint is not None:
            checkpoint.unlink(missing_ok=True)
    return summary
