"""The closed loop: controller ticks at 100 Hz over a 1 kHz MJX plant, as one `lax.scan`.

Each tick (spec §9-10):
1. measure what the controller needs from the plant (encoders, motion capture of the load
   and of the human arm), optionally with sensor noise;
2. `controller_tick` gives τ; with `delay_ticks` > 0 the torque reaches the motors that
   many ticks later;
3. the person (`coopjax.human`) sets the equilibrium command μ_c;
4. `substeps` physics steps hold τ and μ_c (zero-order hold); the last one reports the
   true human wrench from the hand weld's constraint force.

The scan carry is small (plant qpos/qvel/warm start, controller state, the person's
follow angles, the delay line, the divergence flag) and the tick is `jax.checkpoint`ed,
so reverse-mode gradients of a 20 s rollout store one carry per tick.  A scenario whose
state stops being finite, whose controller reports a singularity, or whose tracking error
exceeds `max_error` is flagged `diverged` and frozen from that tick on, so that it never
puts a NaN into a batch.  Pure functions; callers jit and vmap (over `Scenario`).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

import coopjax.controller
import coopjax.human
from coopjax import load_model
import coopjax.plant
from coopjax._checks import is_integer, is_real
from coopjax._pytree import pytree_dataclass
from coopjax.gains import Gains
from coopjax.references import ReferenceTrajectory


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Static settings of the closed loop.

    substeps: physics steps per control tick (1 kHz plant / 100 Hz controller = 10); the
      plant's timestep times substeps must equal controller.dt.
    delay_ticks: whole ticks between a measurement and the torque it produces reaching the
      motors (0: the torque acts during the tick it was computed for).
    max_error: position (m) or attitude (rad) tracking error beyond which a scenario is
      called diverged.
    checkpoint: rematerialise each tick in the backward pass (memory O(ticks x carry)).
    checkpoint_policy: what the per-tick checkpoint may keep from the forward pass instead
      of recomputing it, by the name of a `jax.checkpoint_policies` member (one of
      `CHECKPOINT_POLICIES`); "" keeps only the tick's inputs.  The gradient is the same;
      memory and time are not.
    fuse_substeps: unroll the tick's `substeps` physics steps into one straight-line body
      (the compiler may fuse across steps; the program holds `substeps` copies of the MJX
      step and compiles longer) instead of a loop over one copy.  Same arithmetic.
    """

    substeps: int = 10
    controller: coopjax.controller.ControllerConfig = coopjax.controller.ControllerConfig()
    delay_ticks: int = 0
    max_error: float = 1.0
    checkpoint: bool = True
    checkpoint_policy: str = ""
    fuse_substeps: bool = False

    def __post_init__(self):
        for name, low in (("substeps", 1), ("delay_ticks", 0)):
            v = getattr(self, name)
            if not (is_integer(v) and v >= low):
                raise ValueError(f"LoopConfig.{name} must be an integer >= {low}, got {v!r}")
            object.__setattr__(self, name, int(v))  # NumPy integers too; the field is static
        m = self.max_error
        if not (is_real(m) and math.isfinite(m) and m > 0):
            raise ValueError(f"LoopConfig.max_error must be a finite number > 0 (m or rad), got {m!r}")
        if self.checkpoint_policy not in ("",) + CHECKPOINT_POLICIES:
            raise ValueError(f"LoopConfig.checkpoint_policy must be '' or one of {CHECKPOINT_POLICIES}, "
                             f"got {self.checkpoint_policy!r}")


#: The `jax.checkpoint_policies` a `LoopConfig` may name for its per-tick checkpoint.
CHECKPOINT_POLICIES = ("dots_saveable", "dots_with_no_batch_dims_saveable", "everything_saveable")


def checkpointed(tick, config: LoopConfig):
    """`tick` as `advance` scans it: under `jax.checkpoint` with the config's policy, or as
    it is when `config.checkpoint` is off."""
    if not config.checkpoint:
        return tick
    policy = getattr(jax.checkpoint_policies, config.checkpoint_policy) if config.checkpoint_policy else None
    return jax.checkpoint(tick, policy=policy)


@pytree_dataclass
class SensorNoise:
    """Standard deviations of white measurement noise per tick (0: exact measurements).

    load_pos (m), load_rpy (rad), load_vel (m/s), load_ang_vel (rad/s): motion capture of
    the load.  joint_rate (rad/s): encoder rates γ̇.  deflection (rad): δ from the human
    arm's motion capture and model.
    """

    load_pos: jax.Array
    load_rpy: jax.Array
    load_vel: jax.Array
    load_ang_vel: jax.Array
    joint_rate: jax.Array
    deflection: jax.Array


def no_noise(dtype=None) -> SensorNoise:
    z = jnp.zeros((), dtype=dtype)
    return SensorNoise(load_pos=z, load_rpy=z, load_vel=z, load_ang_vel=z, joint_rate=z, deflection=z)


@pytree_dataclass
class Scenario:
    """One closed-loop case: the person, the sensors, what the controller believes, the
    random key and whether the adaptive laws run.

    human: `HumanParams`.  noise: `SensorNoise`.  model: `ControllerModel` (its mass and
    inertia may differ from the plant's: model uncertainty).  key: (2,) uint32 PRNG key.
    adaptive: () bool, the adaptive laws (10) on or off (fixed estimates).
    """

    human: coopjax.human.HumanParams
    noise: SensorNoise
    model: coopjax.controller.ControllerModel
    key: jax.Array
    adaptive: jax.Array


def make_scenario(human: coopjax.human.HumanParams, adaptive: bool = True,
                  model: coopjax.controller.ControllerModel | None = None, noise: SensorNoise | None = None,
                  seed: int = 0) -> Scenario:
    """A validated scenario; the defaults are the paper's controller model and no noise."""
    coopjax.human.validate(human)
    model = coopjax.controller.validate_model(coopjax.controller.paper_model() if model is None else model)
    return Scenario(human=human, noise=no_noise(model.mass.dtype) if noise is None else noise, model=model,
                    key=jax.random.key_data(jax.random.PRNGKey(seed)), adaptive=jnp.asarray(adaptive))


@pytree_dataclass
class TickRecord:
    """What `advance` records at every tick of a chunk (T ticks), world frame.

    x, x_ref: (T, S) the true x (without sensor noise) and x_r at the tick, before its
      torque acts.
    tau: (T, N) commanded torque (before the actuators clip it).
    saturation: (T,) largest excess of |τ| over the effort limits (N m; 0 when within).
    f_hat_h: (T, 6) the estimate (5).  f_h: (T, 6) the true human wrench over the tick.
    weld: (T, n + 1, 2) weld violation [m, rad], arms then hand.
    lyapunov: (T, 3) the error part of V_A.  ok: (T,) controller diagnostics ok.
    fallback: (T,) bool, the torque-weighted allocation fell back to the paper's G^+ at the
      tick (an arm near a singularity; always False with the paper's allocation).

    A diverged scenario records zeros from the tick it is flagged on, never NaN.
    """

    x: jax.Array
    x_ref: jax.Array
    tau: jax.Array
    saturation: jax.Array
    f_hat_h: jax.Array
    f_h: jax.Array
    weld: jax.Array
    lyapunov: jax.Array
    ok: jax.Array
    fallback: jax.Array


@pytree_dataclass
class Trajectory(TickRecord):
    """A whole run: the `TickRecord` fields over all T ticks (leaves (T, ...)), their
    times and the outcome.

    t: (T,) s.  diverged: () bool.  diverged_tick: () first tick flagged (T where never).
    """

    t: jax.Array
    diverged: jax.Array
    diverged_tick: jax.Array


@pytree_dataclass
class LoopState:
    """The scan carry: what one tick hands the next.

    plant: `PlantState`.  controller: `ControllerState`.  follow: (7,) the person's μ_f.
    queue: (delay_ticks, N) torques on their way to the motors.
    diverged: () bool.  diverged_tick: () first tick flagged (n_ticks where never).
    """

    plant: coopjax.plant.PlantState
    controller: coopjax.controller.ControllerState
    follow: jax.Array
    queue: jax.Array
    diverged: jax.Array
    diverged_tick: jax.Array


def measure(plant: coopjax.plant.Plant, state: coopjax.plant.PlantState, noise: SensorNoise, key: jax.Array,
            kin: coopjax.plant.mjx.Data | None = None
            ) -> tuple[coopjax.controller.Measurements, coopjax.plant.HumanTerms, jax.Array]:
    """The controller's measurements (spec §10) from the plant state, with sensor noise.
    Returns (Measurements, HumanTerms, the noise-free x (S,)).  `kin`: the plant's
    `kinematics` at state.qpos, if already computed (one pass serves every term).

    δ is the true deflection η - μ (plus noise): the person's motor angles are taken as
    known (the spec's A4.1 approximation δ ≈ η - η(0) fails once the arm follows the load).
    """
    kin = coopjax.plant.kinematics(plant, state.qpos) if kin is None else kin
    robot = coopjax.plant.robot_terms(plant, state, kin)
    load = coopjax.plant.load_terms(plant, state)
    human = coopjax.plant.human_terms(plant, state, kin)
    k = jax.random.split(key, 6)
    nrm = lambda i, shape: jax.random.normal(k[i], shape, state.qpos.dtype)  # noqa: E731
    meas = coopjax.controller.Measurements(
        gamma_dot=robot.gamma_dot + noise.joint_rate * nrm(0, robot.gamma_dot.shape),
        robot_inertia=robot.inertia, robot_bias=robot.bias, ee_pos=robot.ee_pos,
        robot_jacobian=robot.jacobian, robot_bias_acceleration=robot.jacobian_dot_qdot,
        load_pos=load.pos + noise.load_pos * nrm(1, (3,)),
        load_rpy=load_model.rotation_to_rpy(load.rotation) + noise.load_rpy * nrm(2, (3,)),
        load_vel=load.vel + noise.load_vel * nrm(3, (3,)),
        load_ang_vel=load.ang_vel + noise.load_ang_vel * nrm(4, (3,)),
        human_delta=human.delta + noise.deflection * nrm(5, (7,)),
        human_jacobian=human.jacobian,
    )
    x = jnp.concatenate([load.pos, load_model.rotation_to_rpy(load.rotation), robot.ee_pos.reshape(-1)])
    return meas, human, x


def _select(flag, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(flag, x, y), a, b)


def _person_plant(plant: coopjax.plant.Plant, scenario: Scenario) -> coopjax.plant.Plant:
    return coopjax.plant.with_human_stiffness(plant, scenario.human.stiffness, scenario.human.damping_ratio)


def initial_loop_state(plant: coopjax.plant.Plant, config: LoopConfig, scenario: Scenario, n_ticks: int) -> LoopState:
    """The grasp keyframe at rest, zero controller errors and estimates at their priors, the
    person's μ_f at the link angles η = μ + δ, the delay line (if any) full of the static
    hold torque J_R^T G^+ b_L + b_R."""
    plant = _person_plant(plant, scenario)
    state0 = coopjax.plant.initial_state(plant)
    idx = plant.index
    eta0 = state0.qpos[np.asarray(idx.human_mu_qpos)] + state0.qpos[np.asarray(idx.human_delta_qpos)]
    n_joints = plant.robot_dofs.shape[0]
    if config.delay_ticks:
        meas0, _, _ = measure(plant, state0, no_noise(state0.qpos.dtype), jax.random.PRNGKey(0))
        hold0 = coopjax.controller.static_hold_torque(
            coopjax.controller.model_terms(config.controller, scenario.model, meas0), meas0)
        queue = jnp.tile(hold0, (config.delay_ticks, 1))
    else:
        queue = jnp.zeros((0, n_joints), state0.qpos.dtype)
    return LoopState(plant=state0, controller=coopjax.controller.initial_state(scenario.model, config.controller.law),
                     follow=eta0, queue=queue, diverged=jnp.asarray(False),
                     diverged_tick=jnp.asarray(n_ticks, dtype=jnp.int32))


def advance(plant: coopjax.plant.Plant, config: LoopConfig, gains: Gains, scenario: Scenario,
            reference: ReferenceTrajectory, loop: LoopState, ticks: jax.Array) -> tuple[LoopState, TickRecord]:
    """Run the closed loop over the control ticks `ticks` (consecutive indices into the
    reference), from `loop`.  Returns (the `LoopState` after the last tick, the
    `TickRecord` of every tick, leaves (len(ticks), ...)).
    Chunks of equal length compile once; `rollout` is one chunk over every tick."""
    ccfg = config.controller
    dt = ccfg.dt
    timestep = plant.model.opt.timestep  # checked where the plant is concrete (not a jit argument)
    if not isinstance(timestep, jax.core.Tracer) and abs(float(timestep) * config.substeps - dt) > 1e-9:
        raise ValueError(f"LoopConfig.substeps x plant timestep = {config.substeps} x {plant.model.opt.timestep} s "
                         f"must equal the control period controller.dt = {dt} s")
    person = scenario.human
    plant = _person_plant(plant, scenario)
    n_ticks = reference.n_ticks
    key = jax.random.wrap_key_data(scenario.key)
    lead = jnp.round(person.assist_lead / dt).astype(jnp.int32)
    limit = jnp.asarray(plant.torque_limit, loop.plant.qpos.dtype)

    def tick(carry: LoopState, k):
        t = reference.t[k]
        k_meas, k_force = jax.random.split(jax.random.fold_in(key, k))
        kin = coopjax.plant.kinematics(plant, carry.plant.qpos)
        meas, human, x_true = measure(plant, carry.plant, scenario.noise, k_meas, kin)
        ref = jax.tree_util.tree_map(lambda a: a[k], reference.refs)
        tau, ctrl, diag = coopjax.controller.controller_tick(ccfg, scenario.model, gains, carry.controller, meas, ref,
                                                             scenario.adaptive, torque_limit=limit)
        if config.delay_ticks:
            applied, queue = carry.queue[0], jnp.concatenate([carry.queue[1:], tau[None]], axis=0)
        else:
            applied, queue = tau, carry.queue

        ahead = reference.hand[jnp.clip(k + lead, 0, n_ticks - 1)]
        force = coopjax.human.intended_force(person, t, human.hand_pos, ahead,
                                             jax.random.normal(k_force, (3,), t.dtype))
        command = coopjax.human.motor_command(person, carry.follow, human.jacobian, force)
        follow = coopjax.human.follow_update(person, carry.follow, human.eta, dt)

        state, f_h = coopjax.plant.simulate_with_human_wrench(plant, carry.plant, applied, command, person.holds,
                                                              config.substeps, fuse=config.fuse_substeps)

        finite = jnp.all(jnp.isfinite(state.qpos)) & jnp.all(jnp.isfinite(state.qvel))
        bad = ~finite | ~diag.ok | (jnp.max(jnp.abs(diag.e_p)) > config.max_error)
        stop = carry.diverged | bad
        flagged = dataclasses.replace(carry, diverged=stop,
                                      diverged_tick=jnp.where(bad & ~carry.diverged, k.astype(jnp.int32), carry.diverged_tick))
        new = LoopState(plant=state, controller=ctrl, follow=follow, queue=queue, diverged=stop,
                        diverged_tick=flagged.diverged_tick)
        new = _select(stop, flagged, new)
        weld = coopjax.plant.weld_residuals(plant, carry.plant, kin)
        weld = weld.at[-1].multiply(person.holds)  # the hand weld counts only while it is on
        out = TickRecord(x=x_true, x_ref=ref.x, tau=tau, saturation=jnp.max(jnp.maximum(jnp.abs(tau) - limit, 0.0)),
                         f_hat_h=diag.f_hat_h, f_h=f_h, weld=weld, lyapunov=diag.lyapunov, ok=diag.ok,
                         fallback=~diag.allocation_ok)
        # A diverged scenario records zeros from the tick it is flagged, never NaN.
        out = jax.tree_util.tree_map(lambda a: jnp.where(stop, jnp.zeros_like(a), a), out)
        return new, out

    return jax.lax.scan(checkpointed(tick, config), loop, ticks)


def rollout(plant: coopjax.plant.Plant, config: LoopConfig, gains: Gains, scenario: Scenario,
            reference: ReferenceTrajectory) -> Trajectory:
    """Run the closed loop over all the reference's ticks from the grasp keyframe at rest.

    plant: the scene (its human stiffness is replaced by the scenario's).  gains: `Gains`.
    reference: references sampled at the control ticks (`coopjax.references.sample`).
    """
    loop = initial_loop_state(plant, config, scenario, reference.n_ticks)
    final, out = advance(plant, config, gains, scenario, reference, loop,
                         jnp.arange(reference.n_ticks, dtype=jnp.int32))
    return trajectory(reference.t, final, out)


def trajectory(t: jax.Array, final: LoopState, records: TickRecord) -> Trajectory:
    """Assemble a `Trajectory` from the times t, the final `LoopState` and the
    `TickRecord` of `advance` (concatenated over chunks)."""
    fields = {f.name: getattr(records, f.name) for f in dataclasses.fields(TickRecord)}
    return Trajectory(t=t, diverged=final.diverged, diverged_tick=final.diverged_tick, **fields)
