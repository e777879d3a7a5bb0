"""The adaptive integral backstepping controller (spec sections 3-7 and 10).

One control tick maps (measurements, references, controller state, gains) to joint torques,
the next controller state and diagnostics.  The stages, in the order of spec §10:

1. `state_vector`, `tracking_errors`        x = [s; Θ; p_1..p_n], e_P, e_D       (§1, §3)
2. `model_terms`                            W, W^+, Ẇv, M, b_L, G, G_H, flags    (§1, §2, §5)
3. `human_wrench_estimate`                  f̂_H                                   (5)
4. `virtual_control`                        y                                     (9)
5. `virtual_input`, `allocation_maps`,    u, f = Q u_L + R u_R, τ = J_R^T f + u_R  (9), (12)-(13)
   `allocate`                               (Q, R of `ControllerConfig.allocation`,
                                            `coopjax.allocations`; the paper's Q = G^+, R = 0)
   (`joint_torque_closed_form` is the same τ as (14), `task_inertia` its Λ)
6. `backstepping_errors`, `regressor`,      z1, z2, h, then forward Euler of
   the adaptive law                         e_I, d̂, K̂                             (10)
   (`ControllerConfig.law`, `coopjax.laws`: the paper's or a windup remedy)

Two options of `ControllerConfig` handle the actuators' effort limits τ_max, which the
paper does not model.  ``allocation="torque_weighted"`` chooses, among the robot wrenches
that produce the same load wrench (G f = u_L), the one whose joint torques are smallest
relative to their limits: f minimises ½ τ^T D^-2 τ with τ = J_R^T f + u_R, D = diag(τ_max),
so the internal forces spare the weak joints (`coopjax.allocations`).  ``law`` picks the
law (10) or one of its windup remedies (`coopjax.laws`).  Both read τ_max from the plant
(`controller_tick`'s ``torque_limit``).  The tick looks its allocation and its law up once
in their registries; users add their own (docs/extending.md).

Sizes: n arms, N joints in all, S = 6 + 3n entries of x, 6 + N entries of v = [ṡ; ω; γ̇].
Every vector is in the world frame {I} unless marked ^B.  All functions are pure and work
on arrays of any float dtype; callers jit and vmap.  The printed paper's slips are fixed as
the spec lists them (slip numbers in the docstrings).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from coopjax import allocations
from coopjax import laws
from coopjax import load_model
from coopjax.allocations.base import task_inertia
# the paper's (10), as controller.adaptation_rates:
from coopjax.laws.base import adaptation_rates, backstepping_errors  # noqa: F401
from coopjax.laws.schedule import saturation_ratio, scheduled_gains
from coopjax.gains import N_HUMAN_JOINTS, Gains, compositions
from coopjax.tick_types import (AllocationMaps, ControllerConfig, ControllerModel, ControllerState,  # noqa: F401
                                Diagnostics, Measurements, ModelTerms, References)
from coopjax.scene import HUMAN_GRASP_POINT as PAPER_HUMAN_GRASP_POINT
from coopjax.scene import PAPER_GRASP_POINTS

#: The paper's load (spec §2).  Its grasp points (spec §1) are the scene's.
PAPER_LOAD_MASS = 2.117
PAPER_LOAD_INERTIA = (0.0297, 0.0316, 0.0440)


def paper_model(grasp_points=PAPER_GRASP_POINTS, diagonal_stiffness: bool = False, stiffness_prior=None,
                dtype=None) -> ControllerModel:
    """The paper's load and grasp (spec §1-2), d_0 = 0 and K_0 = 0 unless given."""
    grasp_points = jnp.asarray(grasp_points, dtype=dtype)
    if grasp_points.ndim != 2 or grasp_points.shape[0] < 2 or grasp_points.shape[1] != 3:
        raise ValueError(f"grasp_points must have shape (n, 3) with n >= 2 arms, got {grasp_points.shape}")
    shape = (N_HUMAN_JOINTS,) if diagonal_stiffness else (N_HUMAN_JOINTS, N_HUMAN_JOINTS)
    k0 = jnp.zeros(shape, grasp_points.dtype) if stiffness_prior is None else jnp.asarray(stiffness_prior,
                                                                                         grasp_points.dtype)
    if k0.shape != shape:
        raise ValueError(f"stiffness_prior must have shape {shape}, got {k0.shape}")
    return ControllerModel(
        mass=jnp.asarray(PAPER_LOAD_MASS, grasp_points.dtype),
        inertia=jnp.asarray(PAPER_LOAD_INERTIA, grasp_points.dtype),
        grasp_points=grasp_points,
        human_grasp_point=jnp.asarray(PAPER_HUMAN_GRASP_POINT, grasp_points.dtype),
        disturbance_prior=jnp.zeros(N_HUMAN_JOINTS, grasp_points.dtype),
        stiffness_prior=k0,
    )


def validate_model(model: ControllerModel) -> ControllerModel:
    """Refuse a controller model with a non-positive mass or inertia, or inconsistent shapes,
    naming the field.  Call it where a model enters (not inside jit)."""
    mass, inertia = np.asarray(model.mass, float), np.asarray(model.inertia, float)
    if mass.shape != () or not (np.isfinite(mass) and mass > 0):
        raise ValueError(f"model.mass must be one positive number (kg), got {mass.tolist()}")
    if inertia.shape != (3,) or not np.all(np.isfinite(inertia) & (inertia > 0)):
        raise ValueError(f"model.inertia must be 3 positive principal moments (kg m^2), got {inertia.tolist()}")
    for name, shape in (("grasp_points", (model.n_arms, 3)), ("human_grasp_point", (3,)),
                        ("disturbance_prior", (N_HUMAN_JOINTS,))):
        value = np.asarray(getattr(model, name), float)
        if value.shape != shape or not np.all(np.isfinite(value)):
            raise ValueError(f"model.{name} must be finite with shape {shape}, got shape {value.shape}")
    if model.n_arms < 2:
        raise ValueError(f"model.grasp_points must hold n >= 2 arms, got {model.n_arms}")
    k0 = np.asarray(model.stiffness_prior, float)
    if k0.shape not in ((N_HUMAN_JOINTS,), (N_HUMAN_JOINTS, N_HUMAN_JOINTS)):
        raise ValueError(f"model.stiffness_prior must have shape (7,) or (7, 7), got {k0.shape}")
    return model


# ----------------------------------------------------------------------------- helpers


def wrap_angle(a: jax.Array) -> jax.Array:
    """Angles wrapped to (-π, π]."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2.0 * jnp.pi)


def _linear_rows(n_arms: int) -> np.ndarray:
    """Rows of J_R (6n rows) that hold the velocities of the points p_i."""
    return np.concatenate([6 * i + np.arange(3) for i in range(n_arms)])


def _smallest_eigenvalue(sym: jax.Array) -> jax.Array:
    return jax.lax.stop_gradient(jnp.linalg.eigvalsh(sym)[0])


def _gram_solve(a: jax.Array, ok: jax.Array, rhs: jax.Array) -> jax.Array:
    """(A A^T)^-1 rhs, with A A^T replaced by I where `ok` is False (finite values and
    gradients at a flagged singularity)."""
    gram = a @ a.T
    return jnp.linalg.solve(jnp.where(ok, gram, jnp.eye(gram.shape[0], dtype=gram.dtype)), rhs)


def right_pinv(a: jax.Array, ok: jax.Array | bool = True) -> jax.Array:
    """A^+ = A^T (A A^T)^-1 for A of full row rank (spec conventions)."""
    return a.T @ _gram_solve(a, ok, jnp.eye(a.shape[0], dtype=a.dtype))


# ----------------------------------------------------------------------------- stage 1


def state_vector(meas: Measurements) -> jax.Array:
    """(S,) x = [s; Θ; p_1; ...; p_n] (spec §1)."""
    return jnp.concatenate([meas.load_pos, meas.load_rpy, meas.ee_pos.reshape(-1)])


def tracking_errors(ref: References, x: jax.Array, x_dot: jax.Array) -> tuple[jax.Array, jax.Array]:
    """e_P = x_r - x with the attitude entries wrapped to (-π, π], and e_D = ẋ_r - W v
    (spec §3).  Each (S,)."""
    e_p = ref.x - x
    e_p = e_p.at[3:6].set(wrap_angle(e_p[3:6]))
    return e_p, ref.x_dot - x_dot


# ----------------------------------------------------------------------------- stage 2


def model_terms(config: ControllerConfig, model: ControllerModel, meas: Measurements,
                reference_rpy: jax.Array | None = None) -> ModelTerms:
    """W v, Ẇv, M, b_L, G, G^+, G_H, J_R^p and its pseudo-inverse at the measured state.

    ẋ = W v with W = blockdiag(𝕋_L^-1, J_R^p) (spec §1), and the drift of (9)
    Ẇv = [0_3; (d/dt T_L^-1) ω; J̇_R^p γ̇] with d/dt T_L^-1 = -T_L^-1 Ṫ_L T_L^-1 and Ṫ_L
    taken at Θ̇ = T_L^-1 ω (spec §5).  Grasp offsets r_i = p_i - s from the measured
    points, and r_H = R r_H^B (the spec takes q = s + R r_H^B) (slip 4).
    M = blockdiag(m I3, R I_L^B R^T), b_L = [0, 0, m g0; ω × I_w ω] (slips 2, 3).
    The singularity flags use the measured Θ and, if given, the reference Θ_r.
    """
    n = model.n_arms
    theta = meas.load_rpy
    rot = load_model.rpy_rotation(theta)
    cos_pitch = jnp.cos(theta[1])
    attitude_ok = jnp.abs(cos_pitch) > config.min_cos_pitch
    if reference_rpy is not None:
        attitude_ok &= jnp.abs(jnp.cos(reference_rpy[1])) > config.min_cos_pitch
    safe_cos = jnp.where(attitude_ok, cos_pitch, 1.0)
    t_inv = load_model.rate_matrix_inverse(theta, safe_cos)
    rate = load_model.rate_matrix(theta)

    rows = _linear_rows(n)
    jac_p = meas.robot_jacobian[rows]
    min_sv2 = config.min_singular_value ** 2
    # J_R^p is block diagonal, so the eigenvalues of J^p J^pT are those of every arm's block.
    arm_ok = _smallest_eigenvalue(jac_p @ jac_p.T) > min_sv2
    jac_h = meas.human_jacobian
    human_ok = _smallest_eigenvalue(jac_h @ jac_h.T) > min_sv2

    theta_dot = t_inv @ meas.load_ang_vel
    rate_dot = load_model.rate_matrix_dot(theta, theta_dot)
    x_dot = jnp.concatenate([meas.load_vel, theta_dot, jac_p @ meas.gamma_dot])
    w_dot_v = jnp.concatenate([jnp.zeros(3, theta.dtype), -t_inv @ (rate_dot @ theta_dot),
                               meas.robot_bias_acceleration[rows]])

    r = meas.ee_pos - meas.load_pos
    grasp = load_model.grasp_matrix(r)
    return ModelTerms(
        x=state_vector(meas), x_dot=x_dot, w_dot_v=w_dot_v, rotation=rot, rate=rate, rate_inverse=t_inv,
        jacobian_p=jac_p, jacobian_p_pinv=right_pinv(jac_p, arm_ok),
        load_inertia=load_model.load_mass_matrix(model.mass, rot, model.inertia),
        load_bias=load_model.load_bias(model.mass, rot, model.inertia, meas.load_ang_vel),
        grasp=grasp, grasp_pinv=right_pinv(grasp),
        human_grasp=load_model.grasp_block(rot @ model.human_grasp_point),
        attitude_ok=attitude_ok, arm_ok=arm_ok, human_ok=human_ok,
    )


# ----------------------------------------------------------------------------- stage 3


def stiffness_matrix(k_hat: jax.Array) -> jax.Array:
    """(7, 7) K̂ from the full (7, 7) or the diagonal (7,) representation."""
    return jnp.diag(k_hat) if k_hat.ndim == 1 else k_hat


def human_wrench_estimate(human_jacobian: jax.Array, delta: jax.Array, d_hat: jax.Array, k_hat: jax.Array,
                          human_ok: jax.Array | bool = True) -> jax.Array:
    """(6,) f̂_H = (J_H^T)^† (d̂ - K̂ δ) = (J_H J_H^T)^-1 J_H (d̂ - K̂ δ)  (5).

    The wrench [force; moment about q] the person applies on the load, world frame, from
    the human model K δ = d_H - J_H^T f_H (spec §2, §4).  human_jacobian: (6, 7) J_H;
    delta: (7,); d_hat: (7,); k_hat: (7, 7) or (7,).  Zero where `human_ok` is False.
    """
    rhs = human_jacobian @ (d_hat - stiffness_matrix(k_hat) @ delta)
    return jnp.where(human_ok, _gram_solve(human_jacobian, human_ok, rhs), 0.0)


# ----------------------------------------------------------------------------- stage 4


def virtual_control(gains: Gains, ref: References, w_dot_v: jax.Array, e_int: jax.Array, e_p: jax.Array,
                    e_d: jax.Array) -> jax.Array:
    """(S,) y = ẍ_r - Ẇv + Γ_I e_I + Γ_P e_P + Γ_D e_D, the exact form of (9) (spec §5).

    Γ_I = Γ1 + Γ3Γ2Γ1 + Γ3, Γ_P = Γ2Γ1 + Γ3Γ1 + Γ3Γ2 + 2I, Γ_D = Γ1 + Γ2 + Γ3 (spec §3).
    The printed form with ẆW^+ẋ equals it only for v in range(W^T) (slips 6, 7).
    """
    g_i, g_p, g_d = compositions(gains)
    return ref.x_ddot - w_dot_v + g_i * e_int + g_p * e_p + g_d * e_d


# ----------------------------------------------------------------------------- stage 5


def virtual_input(terms: ModelTerms, meas: Measurements, y: jax.Array, f_hat_h: jax.Array) -> jax.Array:
    """(6 + N,) u = B W^+ y + b - û_H  (9), with û_H = [G_H f̂_H; 0_N] (slip 5),
    B = blockdiag(M, B_R), b = [b_L; b_R] and W^+ = blockdiag(𝕋_L, (J_R^p)^+)."""
    y_load, y_robot = y[:6], y[6:]
    load = terms.load_inertia @ jnp.concatenate([y_load[:3], terms.rate @ y_load[3:]]) + terms.load_bias \
        - terms.human_grasp @ f_hat_h
    robot = meas.robot_inertia @ (terms.jacobian_p_pinv @ y_robot) + meas.robot_bias
    return jnp.concatenate([load, robot])


def allocation_maps(config: ControllerConfig, terms: ModelTerms, meas: Measurements,
                    torque_limit: jax.Array | None = None) -> AllocationMaps:
    """Q, R of f = Q u_L + R u_R (12) for `config.allocation` (`coopjax.allocations`), with
    its fallback to the paper's G^+ (``ok`` False) where it is not defined.
    torque_limit: (N,) τ_max (N m), needed by an allocation that reads it."""
    allocation = allocations.get(config.allocation)
    if allocation.reads_torque_limit and torque_limit is None:
        raise ValueError(f"the {config.allocation} allocation needs torque_limit, the effort limits τ_max (N,)")
    try:
        maps = allocation.maps(config, terms, meas, torque_limit)
    except USER_CODE_ERRORS as err:
        raise _user_error(allocation, "allocation", "maps", f"raised {type(err).__name__}: {err}") from err
    if not isinstance(maps, AllocationMaps):
        raise _user_error(allocation, "allocation", "maps", f"returned {type(maps).__name__}, not AllocationMaps")
    n_wrench, n_joints = meas.robot_jacobian.shape
    want = {"load": (n_wrench, 6), "robot": (n_wrench, n_joints), "ok": ()}
    got = {k: tuple(jnp.shape(getattr(maps, k))) for k in want}
    if got != want:
        raise _user_error(allocation, "allocation", "maps", f"returned shapes {got}; the tick needs {want}")
    return maps


def allocate(terms: ModelTerms, meas: Measurements, u: jax.Array,
             maps: AllocationMaps | None = None) -> tuple[jax.Array, jax.Array]:
    """Control allocation (12)-(13): f = Q u_L + R u_R (6n,), then τ = J_R^T f + u_R (N,).

    f_i is the wrench [force; moment about p_i] robot i is to apply on the load (world frame).
    maps: `allocation_maps` (default: the paper's Q = G^+, R = 0, f = G^+ u_L).  With maps, f
    is refined once onto G f = u_L, f += G^+ (u_L - G f): the closed form of Q, R carries
    the round-off of A^-1 (J_R D^-2 weighs 2.5 N m wrists against 38 N m shoulders), and
    the load must get its wrench to round-off whatever the internal forces.
    """
    u_load, u_robot = u[:6], u[6:]
    if maps is None:
        wrench = terms.grasp_pinv @ u_load
    else:
        wrench = maps.load @ u_load + maps.robot @ u_robot
        wrench = wrench + terms.grasp_pinv @ (u_load - terms.grasp @ wrench)
    return wrench, meas.robot_jacobian.T @ wrench + u_robot


def joint_torque_closed_form(terms: ModelTerms, meas: Measurements, y: jax.Array, f_hat_h: jax.Array,
                             maps: AllocationMaps | None = None) -> jax.Array:
    """(N,) τ = Λ y + J_R^T Q (b_L - G_H f̂_H) + (J_R^T R + I) b_R  (14),
    with Λ = `task_inertia` (spec §6); the paper's allocation is Q = G^+, R = 0.  Equal to
    `allocate` of `virtual_input`; kept as the paper's one-line form and an independent check."""
    q = terms.grasp_pinv if maps is None else maps.load
    jt = meas.robot_jacobian.T
    bias = meas.robot_bias if maps is None else meas.robot_bias + jt @ (maps.robot @ meas.robot_bias)
    return task_inertia(terms, meas, maps) @ y + jt @ (q @ (terms.load_bias - terms.human_grasp @ f_hat_h)) + bias


def static_hold_torque(terms: ModelTerms, meas: Measurements) -> jax.Array:
    """(N,) τ = J_R^T G^+ b_L + b_R: the robots carry the load's weight and gyroscopic
    wrench and their own bias, with y = 0 and f̂_H = 0 in (14).  Needs no inverse of T_L or
    J_R^p, so it stays finite where the tick's control law is singular."""
    return meas.robot_jacobian.T @ (terms.grasp_pinv @ terms.load_bias) + meas.robot_bias


# ----------------------------------------------------------------------------- stage 6


def regressor(terms: ModelTerms, model: ControllerModel, human_jacobian: jax.Array, z2: jax.Array,
              human_ok: jax.Array | bool = True) -> jax.Array:
    """(7,) h = Λ_h z2 = J_H^+ G_H^T M^-1 𝕋_L^-T z2[0:6]  (10), J_H^+ = pinv(J_H) (slip 14).

    M^-1 is applied in closed form: [a / m; R diag(I_L^B)^-1 R^T b].  Zero where
    `human_ok` is False.
    """
    z_load = z2[:6]
    a = jnp.concatenate([z_load[:3], terms.rate_inverse.T @ z_load[3:]])
    rot = terms.rotation
    m_inv_a = jnp.concatenate([a[:3] / model.mass, rot @ ((rot.T @ a[3:]) / model.inertia)])
    g = terms.human_grasp.T @ m_inv_a
    h = human_jacobian.T @ _gram_solve(human_jacobian, human_ok, g)
    return jnp.where(human_ok, h, 0.0)


# ----------------------------------------------------------------------------- the tick


def initial_state(model: ControllerModel, law: str = "sigma") -> ControllerState:
    """e_I(0) = 0, d̂(0) = d_0, K̂(0) = K_0 (spec §7: 0 unless a prior is given), and the
    state of adaptive law `law` (`ControllerConfig.law`) at 0."""
    s = 6 + 3 * model.n_arms
    dtype = model.mass.dtype
    return ControllerState(e_int=jnp.zeros(s, dtype), d_hat=model.disturbance_prior, k_hat=model.stiffness_prior,
                           law_state=jnp.zeros(laws.get(law).state_shape(s), dtype))


def controller_tick(config: ControllerConfig, model: ControllerModel, gains: Gains, state: ControllerState,
                    meas: Measurements, ref: References, adaptive: jax.Array | bool = True,
                    torque_limit: jax.Array | None = None) -> tuple[jax.Array, ControllerState, Diagnostics]:
    """One control tick in the order of spec §10.  Returns (τ (N,), next state, Diagnostics).

    `adaptive` False (a bool, or a traced bool for a batch mixing both cases) keeps d̂ and K̂
    at their values: the paper's "without adaptive" case.  e_I, d̂ and K̂ advance by forward
    Euler over config.dt with the h of this tick.  torque_limit: (N,) the actuators' effort
    limits τ_max (N m), read by the allocation or the law that reads them
    (`ControllerConfig.needs_torque_limit`) and by a gain schedule.

    The allocation (config.allocation, `coopjax.allocations`) gives Q, R of (12); the law
    (config.law, `coopjax.laws`) is given this tick's commanded τ_c and saturation ratio
    and runs its steps (`laws.base`): χ = weight, z̃2 = adaptation_error, h = χ Λ_h z̃2,
    the rates (10), the estimates after forward Euler as the law constrains them, e_I
    advanced by dt χ e_P, and the law's own state.  The feedback (the virtual control and
    z1, z2) runs on the law's `feedback_gains` (the gains as they are for every law but
    `laws.yielding`).  Gains with a schedule (`Gains.schedule`,
    any law) adapt with σ, Γ_d and Γ_K at this tick's saturation ratio ((S1),
    `laws.schedule.scheduled_gains`).
    """
    law = laws.get(config.law)
    scheduled = gains.schedule.shape[-1] > 0
    if config.needs_torque_limit and torque_limit is None:
        raise ValueError(f"allocation {config.allocation!r} with law {config.law!r} needs torque_limit, the effort "
                         "limits τ_max (N,)")
    if scheduled and torque_limit is None:
        raise ValueError("gains with a schedule need torque_limit, the effort limits τ_max (N,) of the saturation "
                         "ratio the schedule reads")
    terms = model_terms(config, model, meas, reference_rpy=ref.x[3:6])
    e_p, e_d = tracking_errors(ref, terms.x, terms.x_dot)
    f_hat_h = human_wrench_estimate(meas.human_jacobian, meas.human_delta, state.d_hat, state.k_hat, terms.human_ok)
    feedback = _law_step(law, "feedback_gains", None, law.feedback_gains, gains, state.law_state)
    if not isinstance(feedback, Gains):
        raise _user_error(law, "adaptive law", "feedback_gains", f"returned {type(feedback).__name__}, not Gains")
    y = virtual_control(feedback, ref, terms.w_dot_v, state.e_int, e_p, e_d)
    maps = allocation_maps(config, terms, meas, torque_limit)
    wrench, tau = allocate(terms, meas, virtual_input(terms, meas, y, f_hat_h), maps)

    z1, z2 = backstepping_errors(feedback, state.e_int, e_p, e_d)
    limit = None if torque_limit is None else jnp.asarray(torque_limit, tau.dtype)
    ratio = None if limit is None else saturation_ratio(tau, limit)
    inputs = laws.LawInputs(gains=feedback,
                            adapt_gains=scheduled_gains(gains, ratio, config.dt) if scheduled else gains,
                            numbers=law.numbers_of(gains), model=model, state=state, terms=terms, meas=meas, maps=maps,
                            e_p=e_p, e_d=e_d, z2=z2, tau=tau, torque_limit=limit, ratio=ratio, dt=config.dt)
    step = functools.partial(_law_step, law)
    chi = step("weight", (), law.weight, inputs)
    h = chi * regressor(terms, model, meas.human_jacobian, step("adaptation_error", e_p.shape, law.adaptation_error,
                                                                 inputs), terms.human_ok)
    d_dot, k_dot = step("rates", [state.d_hat.shape, state.k_hat.shape], law.rates, inputs, h)
    dt, adapt = config.dt, jnp.asarray(adaptive)
    d_next, k_next = step("constrain", [state.d_hat.shape, state.k_hat.shape], law.constrain, inputs,
                          state.d_hat + dt * d_dot, state.k_hat + dt * k_dot)
    new = ControllerState(
        e_int=state.e_int + dt * (chi * e_p),
        d_hat=jnp.where(adapt, d_next, state.d_hat),
        k_hat=jnp.where(adapt, k_next, state.k_hat),
        law_state=step("next_state", state.law_state.shape, law.next_state, inputs),
    )

    finite = jnp.all(jnp.isfinite(tau)) & jnp.all(jnp.array([jnp.all(jnp.isfinite(a)) for a in
                                                             jax.tree_util.tree_leaves(new)]))
    ok = terms.attitude_ok & terms.arm_ok & finite
    hold = static_hold_torque(terms, meas)
    hold = jnp.where(jnp.all(jnp.isfinite(hold)), hold, 0.0)
    tau = jnp.where(ok, tau, hold)
    new = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, state)
    diag = Diagnostics(
        e_p=e_p, e_d=e_d, z1=z1, z2=z2, virtual_control=y, f_hat_h=f_hat_h, h=h, wrench=wrench,
        adaptation_weight=chi, allocation_ok=maps.ok,
        lyapunov=0.5 * jnp.stack([state.e_int @ state.e_int, z1 @ z1, z2 @ z2]),
        attitude_ok=terms.attitude_ok, arm_ok=terms.arm_ok, human_ok=terms.human_ok, finite=finite, ok=ok,
    )
    return tau, new, diag


def _source(plugin) -> str:
    """The file that defines a law's or an allocation's class (a user's plug-in, or ours)."""
    import inspect

    try:
        return inspect.getsourcefile(type(plugin)) or type(plugin).__module__
    except TypeError:
        return type(plugin).__module__


def _user_error(plugin, kind: str, step: str, what: str) -> ValueError:
    return ValueError(f"{kind} {plugin.name!r} ({_source(plugin)}): its {step} {what}")


#: What a user's law or allocation may raise while the tick is traced, reported as its own.
USER_CODE_ERRORS = (ValueError, TypeError, IndexError, KeyError, AttributeError, NotImplementedError, ArithmeticError)


def _law_step(law, step: str, shapes, fn, *args):
    """``fn(*args)``, one step of the law's code, with its failure reported as the law's own
    (naming the law, its file and the step) and its result's shapes checked while the tick is
    traced.  shapes: the result's shape, a list of shapes for a tuple of results, or None."""
    try:
        out = fn(*args)
    except USER_CODE_ERRORS as err:
        raise _user_error(law, "adaptive law", step, f"raised {type(err).__name__}: {err}") from err
    if shapes is None:
        return out
    if isinstance(shapes, list):
        want = tuple(tuple(s) for s in shapes)
        got = tuple(jnp.shape(o) for o in out) if isinstance(out, (tuple, list)) else type(out).__name__
        need = " and ".join(map(str, want))
    else:
        want, got = tuple(shapes), jnp.shape(out)
        need = str(want)
    if got != want:
        raise _user_error(law, "adaptive law", step, f"returned shape(s) {got}; the tick needs {need}")
    return out


def validate_references(ref: References, min_cos_pitch: float = ControllerConfig.min_cos_pitch) -> References:
    """Refuse references (one sample (S,) or a trajectory (T, S)) that are not finite or
    reach pitch ±90° (where T_L is singular, spec §1), naming the field and the sample.
    Call it where references enter (not inside jit)."""
    for name in ("x", "x_dot", "x_ddot"):
        value = np.asarray(getattr(ref, name), dtype=float)
        bad = np.argwhere(~np.isfinite(value))
        if bad.size:
            raise ValueError(f"references.{name} must be finite; first bad entry at index {bad[0].tolist()}")
    pitch = np.asarray(ref.x, dtype=float)[..., 4]
    near = np.flatnonzero(np.abs(np.cos(pitch)).reshape(-1) <= min_cos_pitch)
    if near.size:
        k = int(near[0])
        raise ValueError(f"references.x pitch (entry 4) reaches ±90° at sample {k} "
                         f"(θ_r = {np.degrees(pitch.reshape(-1)[k]):.3f}°, |cos θ_r| <= {min_cos_pitch}); "
                         "allowed: |θ_r| < 90° where T_L is invertible")
    return ref
