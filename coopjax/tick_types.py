"""The data one control tick passes between its stages, apart from the stages themselves.

The tick (`coopjax.controller.controller_tick`) reads `Measurements` and `References`, keeps
a `ControllerState`, evaluates the `ModelTerms` of spec §10 step 2, asks its allocation
(`coopjax.allocations`) for `AllocationMaps` (12), hands its law (`coopjax.laws`)
`LawInputs`, and reports `Diagnostics`; `ControllerConfig` fixes which allocation and law, and
`ControllerModel` is what the controller knows of the load and the person.  They live here,
as MJX keeps its types apart from its functions, so that the allocations and the laws read
them without importing the tick that calls them.  `coopjax.controller` re-exports every one.

Sizes: n arms, N joints in all, S = 6 + 3n entries of x.  World frame {I} unless marked ^B.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from coopjax._pytree import pytree_dataclass
from coopjax._registry import ALLOCATIONS, LAWS
from coopjax.gains import Gains


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Static settings of the tick (they fix the program, so they are not traced).

    dt: control period (s); the paper runs at 100 Hz.
    min_cos_pitch: |cos θ| below which the RPY rates (T_L^-1) are called singular, for the
      measured and the reference attitude.  1e-3 is 89.94°.
    min_singular_value: smallest singular value of each arm's J_i^p (m/rad) and of J_H
      below which a Jacobian is called singular.

    allocation: a registered allocation (`coopjax.allocations`): "pinv" (the paper's
      f = G^+ u_L, (12)), "torque_weighted" (the wrenches of least torque relative to the
      effort limits, same load wrench), or one of the user's.
    law: a registered adaptive law (`coopjax.laws`): "sigma" (the paper's (10) with
      σ-modification), the windup remedies "freeze", "projection", "augmented", or one of
      the user's.
    """

    dt: float = 0.01
    min_cos_pitch: float = 1e-3
    min_singular_value: float = 1e-4
    allocation: str = "pinv"
    law: str = "sigma"

    def __post_init__(self):
        for name in ("dt", "min_cos_pitch", "min_singular_value"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and np.isfinite(value)):
                raise ValueError(f"ControllerConfig.{name} must be a positive finite number, got {value!r}")
        ALLOCATIONS.get(self.allocation), LAWS.get(self.law)  # refuse unknown names, listing the registered ones

    @property
    def needs_torque_limit(self) -> bool:
        """Whether the tick reads the effort limits τ_max."""
        return ALLOCATIONS.get(self.allocation).reads_torque_limit or LAWS.get(self.law).reads_torque_limit


@pytree_dataclass
class ControllerModel:
    """What the controller knows (or assumes) about the load and the person.

    mass: () m (kg).  inertia: (3,) principal moments of I_L^B (kg m^2), load body frame.
    grasp_points: (n, 3) r_i^B, robot grasp points in the load body frame (m).
    human_grasp_point: (3,) r_H^B (m).
    disturbance_prior: (7,) d_0, the leakage target of d̂ (and its initial value).
    stiffness_prior: (7, 7) K_0, or (7,) diag(K_0) for the diagonal-K̂ variant: the leakage
      target of K̂ and its initial value (spec §7 lets a nominal K_0 replace 0).
    """

    mass: jax.Array
    inertia: jax.Array
    grasp_points: jax.Array
    human_grasp_point: jax.Array
    disturbance_prior: jax.Array
    stiffness_prior: jax.Array

    @property
    def n_arms(self) -> int:
        return self.grasp_points.shape[-2]

    @property
    def diagonal_stiffness(self) -> bool:
        return self.stiffness_prior.ndim == 1


@pytree_dataclass
class Measurements:
    """What the controller reads at a tick (spec §10), world frame.

    gamma_dot: (N,) joint rates γ̇.
    robot_inertia: (N, N) B_R.  robot_bias: (N,) b_R = C_R γ̇ + g_R.
    ee_pos: (n, 3) grasp points p_i.
    robot_jacobian: (6n, N) J_R = blockdiag(J_i), rows of arm i [velocity of p_i; ω_i].
    robot_bias_acceleration: (6n,) J̇_R γ̇ (linear rows: the bias acceleration of p_i).
    load_pos: (3,) s.  load_rpy: (3,) Θ.  load_vel: (3,) ṡ.  load_ang_vel: (3,) ω.
    human_delta: (7,) δ = η - μ.  human_jacobian: (6, 7) J_H at q.
    """

    gamma_dot: jax.Array
    robot_inertia: jax.Array
    robot_bias: jax.Array
    ee_pos: jax.Array
    robot_jacobian: jax.Array
    robot_bias_acceleration: jax.Array
    load_pos: jax.Array
    load_rpy: jax.Array
    load_vel: jax.Array
    load_ang_vel: jax.Array
    human_delta: jax.Array
    human_jacobian: jax.Array


@pytree_dataclass
class References:
    """x_r and its first two derivatives, each (S,) (spec §10).  The attitude entries
    [3:6] hold Θ_r, Θ̇_r, Θ̈_r (RPY rates, not ω_r)."""

    x: jax.Array
    x_dot: jax.Array
    x_ddot: jax.Array


@pytree_dataclass
class ControllerState:
    """e_int: (S,) e_I = ∫ e_P.  d_hat: (7,) d̂.  k_hat: (7, 7) K̂, or (7,) diag(K̂).
    law_state: the adaptive law's own state, of its `AdaptiveLaw.state_shape` ((3, S)
    [ε_I; ε_P; ε_D] for the "augmented" law, (0,) for a law without one)."""

    e_int: jax.Array
    d_hat: jax.Array
    k_hat: jax.Array
    law_state: jax.Array


@pytree_dataclass
class ModelTerms:
    """Everything of spec §10 step 2, evaluated at the measured state.

    x: (S,) x.  x_dot: (S,) W v.  w_dot_v: (S,) Ẇv.  rotation: (3, 3) R(Θ).
    rate_inverse: (3, 3) T_L^-1.  rate: (3, 3) T_L.
    jacobian_p: (3n, N) J_R^p.  jacobian_p_pinv: (N, 3n) (J_R^p)^+.
    load_inertia: (6, 6) M.  load_bias: (6,) b_L.  grasp: (6, 6n) G.  grasp_pinv: (6n, 6) G^+.
    human_grasp: (6, 6) G_H.
    attitude_ok, arm_ok, human_ok: () bool, False where T_L, J_R^p or J_H is singular.
    """

    x: jax.Array
    x_dot: jax.Array
    w_dot_v: jax.Array
    rotation: jax.Array
    rate: jax.Array
    rate_inverse: jax.Array
    jacobian_p: jax.Array
    jacobian_p_pinv: jax.Array
    load_inertia: jax.Array
    load_bias: jax.Array
    grasp: jax.Array
    grasp_pinv: jax.Array
    human_grasp: jax.Array
    attitude_ok: jax.Array
    arm_ok: jax.Array
    human_ok: jax.Array


@pytree_dataclass
class Diagnostics:
    """What a tick reports besides τ.

    e_p, e_d, z1, z2, virtual_control: (S,) e_P, e_D, z1, z2, y.
    f_hat_h: (6,) f̂_H (5).  h: (7,) the regressor that drove the laws (10): h, or χ h ("freeze"),
      or h̃ of the augmented error ("augmented").
    wrench: (6n,) f, the wrenches asked of the robots (12) (G f = u_L for either allocation).
    adaptation_weight: () χ of the "freeze" law (1 for the others).
    allocation_ok: () bool, False where the torque-weighted allocation fell back to G^+
      (an arm's J_i with a singular value at or below config.min_singular_value).  The
      fallback is a valid torque (the paper's allocation), so ``ok`` does not include it.
    lyapunov: (3,) [½|e_I|², ½|z1|², ½|z2|²], the error part of V_A (spec §8).
    attitude_ok, arm_ok, human_ok: () bool, see `ModelTerms`; reference pitch counts too.
    finite: () bool, the torque and the new state are finite.
    ok: () bool, the tick's torque is the control law's.  Where it is False the tick
      returns the static hold J_R^T G^+ b_L + b_R (0 where that is not finite either) and
      keeps the controller state.  Where only human_ok is False, f̂_H = 0 and h = 0.
    """

    e_p: jax.Array
    e_d: jax.Array
    z1: jax.Array
    z2: jax.Array
    virtual_control: jax.Array
    f_hat_h: jax.Array
    h: jax.Array
    wrench: jax.Array
    adaptation_weight: jax.Array
    allocation_ok: jax.Array
    lyapunov: jax.Array
    attitude_ok: jax.Array
    arm_ok: jax.Array
    human_ok: jax.Array
    finite: jax.Array
    ok: jax.Array


@pytree_dataclass
class AllocationMaps:
    """The allocation as a linear map, f = Q u_L + R u_R (12), world frame.

    load: (6n, 6) Q.  robot: (6n, N) R.  ok: () bool, False where the allocation was not
    defined and the fallback G^+ stands in.  The paper's allocation is Q = G^+, R = 0.
    """

    load: jax.Array
    robot: jax.Array
    ok: jax.Array


@dataclasses.dataclass(frozen=True)
class LawInputs:
    """What the tick gives its law at one tick (one person; world frame; S = 6 + 3n axes,
    N joints).

    gains: the gains the tick's feedback ran on (`AdaptiveLaw.feedback_gains` of the tick's
    `Gains`, so that a law recomputing z2 gets the tick's z2).  adapt_gains: the gains the
    laws adapt with (the schedule applied at this tick's saturation ratio,
    `laws.schedule.scheduled_gains`; the tick's `Gains` without one).  numbers: {name: ()}
    the law's numbers (`AdaptiveLaw.numbers_of`).
    model: `ControllerModel`.  state: `ControllerState` before the tick.  terms:
    `ModelTerms`.  meas: `Measurements`.  maps: the allocation in use (`AllocationMaps`).
    e_p, e_d: (S,) the tracking errors.  z2: (S,) the backstepping error z2 = Γ_h e.
    tau: (N,) the commanded torque τ_c of this tick.  torque_limit: (N,) τ_max (N m), or
    None where the tick got none.  ratio: () r = max_j |τ_c,j| / τ_max,j, or None.  dt: the
    control period (s).
    """

    gains: Gains
    adapt_gains: Gains
    numbers: dict[str, jax.Array]
    model: ControllerModel
    state: ControllerState
    terms: ModelTerms
    meas: Measurements
    maps: AllocationMaps
    e_p: jax.Array
    e_d: jax.Array
    z2: jax.Array
    tau: jax.Array
    torque_limit: jax.Array | None
    ratio: jax.Array | None
    dt: float
