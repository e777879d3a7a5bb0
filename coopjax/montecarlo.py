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

import jax
import jax.numpy as jnp
import numpy as np

from coopjax import controller as C
from coopjax import human as H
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
                if not 0.0 <= v <= 1.0:
                    raise ValueError(f"SamplerRanges.{f.name} must be in [0, 1], got {v}")
            elif not (len(v) == 2 and np.isfinite(v).all() and v[0] <= v[1]):
                raise ValueError(f"SamplerRanges.{f.name} must be a finite (low, high) with low <= high, got {v}")


#: Standard deviations at noise_scale 1: motion capture 1 mm / 2 mrad, velocities from it,
#: encoder rates and the deflection estimate.
NOMINAL_NOISE = dict(load_pos=1e-3, load_rpy=2e-3, load_vel=5e-3, load_ang_vel=1e-2, joint_rate=1e-3,
                     deflection=1e-3)


def _unit(key, shape):
    v = jax.random.normal(key, shape + (3,))
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def sample_scenarios(seed: int, n: int, ranges: SamplerRanges = SamplerRanges(), adaptive: bool = True,
                     base_model: C.ControllerModel | None = None, dtype=None) -> Scenario:
    """n scenarios as one stacked `Scenario` (every leaf has leading axis n), from `seed`."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    dtype = jax.dtypes.canonicalize_dtype(np.float64) if dtype is None else dtype
    keys = iter(jax.random.split(jax.random.PRNGKey(seed), 24))
    r = ranges

    def u(rng, shape=()):
        return jax.random.uniform(next(keys), (n,) + shape, dtype, rng[0], rng[1])

    holds = jax.random.uniform(next(keys), (n,)) >= r.no_interaction_share
    assists = jax.random.uniform(next(keys), (n,)) < r.assist_share
    stiffness = jnp.concatenate([u(r.stiffness_shoulder_elbow, (4,)), u(r.stiffness_wrist, (3,))], axis=1)
    pulse_times = jnp.sort(u(r.pulse_time, (2,)), axis=1)
    human = H.HumanParams(
        holds=holds, stiffness=stiffness, damping_ratio=u(r.damping_ratio), follow_time=u(r.follow_time),
        assist_gain=jnp.where(assists, u(r.assist_gain), 0.0), assist_lead=u(r.assist_lead),
        max_force=u(r.max_force), pulse_times=pulse_times,
        pulse_forces=jnp.where(assists[:, None], 0.0, u(r.pulse_force, (2,))),
        pulse_directions=_unit(next(keys), (n, 2)).astype(dtype), pulse_width=u(r.pulse_width),
        shake_force=jnp.where(assists, 0.0, u(r.shake_force)), shake_frequency=u(r.shake_frequency),
        shake_direction=_unit(next(keys), (n,)).astype(dtype), force_noise=jnp.zeros(n, dtype),
    )
    model = C.paper_model(dtype=dtype) if base_model is None else base_model
    mass = model.mass * (1.0 + u(r.mass_error))
    inertia = model.inertia * (1.0 + u(r.inertia_error, (3,)))
    tile = lambda a: jnp.broadcast_to(a, (n,) + a.shape)  # noqa: E731
    models = C.ControllerModel(mass=mass, inertia=inertia, grasp_points=tile(model.grasp_points),
                               human_grasp_point=tile(model.human_grasp_point),
                               disturbance_prior=tile(model.disturbance_prior),
                               stiffness_prior=tile(model.stiffness_prior))
    scale = u(r.noise_scale)
    noise = SensorNoise(**{k: scale * v for k, v in NOMINAL_NOISE.items()})
    scenario_keys = jax.vmap(jax.random.key_data)(jax.random.split(next(keys), n))
    return Scenario(human=H.validate(human), noise=noise, model=models, key=scenario_keys,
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
