"""The person: an equilibrium-point (λ-model) arm and its behaviours (design notes).

The human arm of the scene has, at each of its 7 joints, a motor hinge driven by the
person's command μ_c and a deflection hinge of stiffness K in series.  The person's
neural input is the equilibrium μ_c; the wrench on the load arises from the deflections.
Quasi-statically K δ = -J_H^T f_H (spec §2 with d_H = 0: the arm is gravity-compensated),
so shifting the equilibrium by Δ = K^-1 J_H^T f_d with the link held applies f_d:

    μ_c = μ_f + K^-1 J_H(η)^T f_d(t),

where μ_f follows the link angles η with a lag τ_f (the person moves along with the load
and resists fast motion a little) and f_d(t) is what the person means to apply:

* assist: f_d = k_a (q_r(t + t_lead) - q), capped at `max_force`: the hand leads the load
  towards where its reference will be;
* disturb: force pulses a_k d_k b((t - t_k)/w) (smooth bumps, e.g. at 14 s and 17 s) and a
  shake a_s d_s sin(2π f_s t);
* no interaction: the hand does not hold the load (the weld is off).

Every behaviour is one `HumanParams` of arrays, so a batch of people is one stacked
pytree; the components add, so mixed behaviours are allowed.  Frames: world.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from coopjax._pytree import pytree_dataclass

#: Documented ranges (design notes): relaxed stiffness about 15 N m/rad at shoulder and
#: elbow, rising 3-5x with co-contraction; wrist 0.5-10 N m/rad; damping 0.05-0.15 K;
#: intentional forces of a person on such a load a few N to about 30 N.
STIFFNESS_RANGE = {"shoulder_elbow": (5.0, 75.0), "wrist": (0.5, 10.0)}
DAMPING_RATIO_RANGE = (0.05, 0.15)
MAX_FORCE = 60.0  # N, the largest intentional force a behaviour may ask for


@pytree_dataclass
class HumanParams:
    """One person and behaviour.

    holds: () bool, the hand holds the load (False: no interaction).
    stiffness: (7,) K (N m/rad), joint order of `coopjax.scene.HUMAN_JOINTS`.
    damping_ratio: () deflection damping / K (s).
    follow_time: () τ_f (s), lag of μ_f behind η.
    assist_gain: () k_a (N/m); assist_lead: () t_lead (s); max_force: () cap of |f_assist| (N).
    pulse_times: (P,) t_k (s); pulse_forces: (P,) a_k (N); pulse_directions: (P, 3) d_k;
      pulse_width: () w (s), the bump lasts 2w.
    shake_force: () a_s (N); shake_frequency: () f_s (Hz); shake_direction: (3,) d_s.
    force_noise: () standard deviation of white noise on f_d per control tick (N).
    """

    holds: jax.Array
    stiffness: jax.Array
    damping_ratio: jax.Array
    follow_time: jax.Array
    assist_gain: jax.Array
    assist_lead: jax.Array
    max_force: jax.Array
    pulse_times: jax.Array
    pulse_forces: jax.Array
    pulse_directions: jax.Array
    pulse_width: jax.Array
    shake_force: jax.Array
    shake_frequency: jax.Array
    shake_direction: jax.Array
    force_noise: jax.Array


def _params(holds=True, stiffness=None, damping_ratio=0.1, follow_time=0.05, assist_gain=0.0, assist_lead=0.5,
            max_force=25.0, pulse_times=(14.0, 17.0), pulse_forces=(0.0, 0.0),
            pulse_directions=((0.0, 1.0, 0.0), (0.0, 0.0, -1.0)), pulse_width=0.4, shake_force=0.0,
            shake_frequency=0.5, shake_direction=(0.0, 0.0, 1.0), force_noise=0.0, dtype=None) -> HumanParams:
    stiffness = np.array([15.0, 15.0, 15.0, 15.0, 5.0, 5.0, 5.0]) if stiffness is None else stiffness
    a = lambda v: jnp.asarray(v, dtype=dtype)  # noqa: E731
    return HumanParams(
        holds=jnp.asarray(holds, dtype=bool), stiffness=a(stiffness), damping_ratio=a(damping_ratio),
        follow_time=a(follow_time), assist_gain=a(assist_gain), assist_lead=a(assist_lead), max_force=a(max_force),
        pulse_times=a(pulse_times), pulse_forces=a(pulse_forces), pulse_directions=a(pulse_directions),
        pulse_width=a(pulse_width), shake_force=a(shake_force), shake_frequency=a(shake_frequency),
        shake_direction=a(shake_direction), force_noise=a(force_noise),
    )


def no_interaction(**kw) -> HumanParams:
    """The person does not hold the load (the hand weld is off)."""
    return _params(holds=False, **kw)


def assist(gain: float = 60.0, lead: float = 0.5, max_force: float = 25.0, **kw) -> HumanParams:
    """The person leads the load towards its reference: f_d = k_a (q_r(t + lead) - q)."""
    return _params(assist_gain=gain, assist_lead=lead, max_force=max_force, **kw)


def disturb(pulse_times=(14.0, 17.0), pulse_forces=(10.0, 10.0),
            pulse_directions=((0.0, 1.0, 0.0), (0.0, 0.0, -1.0)), pulse_width=0.4, shake_force=3.0,
            shake_frequency=0.5, **kw) -> HumanParams:
    """The person pushes the load away: force pulses at `pulse_times` and a slow shake."""
    return _params(pulse_times=pulse_times, pulse_forces=pulse_forces, pulse_directions=pulse_directions,
                   pulse_width=pulse_width, shake_force=shake_force, shake_frequency=shake_frequency, **kw)


def validate(params: HumanParams) -> HumanParams:
    """Refuse behaviour parameters outside what the model allows, naming the field.  Works
    on one behaviour or a stacked batch.  Call it where behaviours enter (not inside jit)."""
    f = {k: np.asarray(getattr(params, k)) for k in HumanParams.__dataclass_fields__}
    batch = f["holds"].shape

    def need(name, ok, allowed):
        if not np.all(ok):
            bad = np.asarray(f[name]).reshape(-1)[:8]
            raise ValueError(f"human.{name} must be {allowed}, got {bad.tolist()}")

    pulses = f["pulse_times"].shape[len(batch):]
    if len(pulses) != 1:
        raise ValueError(f"human.pulse_times must have shape {batch + ('P',)}, got {f['pulse_times'].shape}")
    shapes = {"stiffness": (7,), "pulse_times": pulses, "pulse_forces": pulses, "pulse_directions": pulses + (3,),
              "shake_direction": (3,)}
    for name, value in f.items():
        want = batch + shapes.get(name, ())
        if value.shape != want:
            raise ValueError(f"human.{name} must have shape {want}, got {value.shape}")
        if name != "holds":
            need(name, np.isfinite(value), "finite")
    hi = STIFFNESS_RANGE["shoulder_elbow"][1] * 2
    if f["holds"].dtype != bool:
        raise ValueError(f"human.holds must be booleans (True: the person holds the load), got dtype "
                         f"{f['holds'].dtype} {np.asarray(f['holds']).reshape(-1)[:8].tolist()}")
    need("stiffness", (f["stiffness"] > 0) & (f["stiffness"] <= hi),
         f"in (0, {hi}] N m/rad (documented ranges: shoulder/elbow {STIFFNESS_RANGE['shoulder_elbow']}, "
         f"wrist {STIFFNESS_RANGE['wrist']})")
    need("damping_ratio", (f["damping_ratio"] >= 0) & (f["damping_ratio"] <= 1.0), "in [0, 1] s")
    need("follow_time", f["follow_time"] > 0, "> 0 s")
    need("assist_lead", f["assist_lead"] >= 0, ">= 0 s")
    need("max_force", (f["max_force"] >= 0) & (f["max_force"] <= MAX_FORCE), f"in [0, {MAX_FORCE}] N")
    need("pulse_forces", np.abs(f["pulse_forces"]) <= MAX_FORCE, f"within ±{MAX_FORCE} N")
    need("shake_force", np.abs(f["shake_force"]) <= MAX_FORCE, f"within ±{MAX_FORCE} N")
    need("pulse_width", f["pulse_width"] > 0, "> 0 s")
    need("shake_frequency", f["shake_frequency"] >= 0, ">= 0 Hz")
    need("force_noise", f["force_noise"] >= 0, ">= 0 N")
    need("pulse_directions", np.abs(np.linalg.norm(f["pulse_directions"], axis=-1) - 1) < 1e-6, "unit vectors")
    need("shake_direction", np.abs(np.linalg.norm(f["shake_direction"], axis=-1) - 1) < 1e-6, "a unit vector")
    return params


def _bump(x):
    """Smooth bump on [-1, 1]: (1 - x²)² (C¹), 0 outside."""
    return jnp.where(jnp.abs(x) < 1.0, (1.0 - x * x) ** 2, 0.0)


def intended_force(params: HumanParams, t, hand_pos, hand_ref_ahead, noise):
    """(3,) f_d(t), the force the person means to apply at the hand (N, world frame).

    hand_pos: (3,) q.  hand_ref_ahead: (3,) q_r(t + t_lead).  noise: (3,) standard normal.
    """
    assist = params.assist_gain * (hand_ref_ahead - hand_pos)
    norm = jnp.sqrt(jnp.sum(assist**2) + 1e-12)
    assist = assist * jnp.minimum(1.0, params.max_force / norm)
    pulses = jnp.sum((params.pulse_forces * _bump((t - params.pulse_times) / params.pulse_width))[:, None]
                     * params.pulse_directions, axis=0)
    shake = params.shake_force * jnp.sin(2 * jnp.pi * params.shake_frequency * t) * params.shake_direction
    return assist + pulses + shake + params.force_noise * noise


def motor_command(params: HumanParams, follow: jax.Array, human_jacobian: jax.Array, force: jax.Array) -> jax.Array:
    """(7,) μ_c = μ_f + K^-1 J_H^T [f_d; 0]: the equilibrium that applies f_d with the link held."""
    return follow + (human_jacobian[:3].T @ force) / params.stiffness


def follow_update(params: HumanParams, follow: jax.Array, eta: jax.Array, dt: float) -> jax.Array:
    """μ_f ← μ_f + dt/τ_f (η - μ_f), exact for a first-order lag over dt."""
    return follow + (1.0 - jnp.exp(-dt / params.follow_time)) * (eta - follow)
