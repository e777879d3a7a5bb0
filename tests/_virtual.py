"""Test fixtures for the controller that need no MJX: analytic arms, random measurements and
the virtual-input model of spec section 8 (the error dynamics with f as a free input)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import block_diag

from coopjax import controller
from coopjax import load_model
from coopjax.gains import Gains

# An analytic 6-joint arm (not the HEBI arm: any smooth chain serves the identities).
AXES = np.array([[0, 0, 1], [0, 1, 0], [0, 1, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0]], float)
OFFSETS = np.array([[0, 0, 0.10], [0, 0, 0.15], [0.30, 0, 0], [0.30, 0, 0], [0.05, 0, 0], [0.05, 0, 0]])
TOOL = np.array([0.06, 0.0, 0.0])


def _axis_rotation(axis, angle):
    k = load_model.hat(jnp.asarray(axis, dtype=angle.dtype))
    return jnp.eye(3, dtype=angle.dtype) + jnp.sin(angle) * k + (1 - jnp.cos(angle)) * k @ k


def arm_kinematics(gamma, base):
    """Tool point p (3,) and world joint axes (N_i, 3) of the analytic arm."""
    rot, p, axes = jnp.eye(3, dtype=gamma.dtype), jnp.asarray(base, dtype=gamma.dtype), []
    for k in range(gamma.shape[0]):
        p = p + rot @ OFFSETS[k]
        axes.append(rot @ AXES[k])
        rot = rot @ _axis_rotation(AXES[k], gamma[k])
    return p + rot @ TOOL, jnp.stack(axes)


def arm_jacobian(gamma, base):
    """(6, N_i) geometric Jacobian [velocity of p; ω] of the analytic arm."""
    jac_p = jax.jacfwd(lambda g: arm_kinematics(g, base)[0])(gamma)
    return jnp.concatenate([jac_p, arm_kinematics(gamma, base)[1].T], axis=0)


def robot_measurements(gamma, gamma_dot, bases):
    """Robot part of `Measurements` for analytic arms (N_i = 6 each), stacked in arm order."""
    n = len(bases)
    gs, gds = gamma.reshape(n, -1), gamma_dot.reshape(n, -1)
    jacs = [arm_jacobian(g, b) for g, b in zip(gs, bases)]

    def jac_times_rate(g_all):
        return jnp.concatenate([arm_jacobian(g, b) @ gd for g, b, gd in zip(g_all.reshape(n, -1), bases, gds)])

    _, bias_acc = jax.jvp(jac_times_rate, (gamma,), (gamma_dot,))
    ee = jnp.stack([arm_kinematics(g, b)[0] for g, b in zip(gs, bases)])
    # Any SPD inertia and any bias serve: both cancel in the virtual model.
    inertia = jnp.diag(1.0 + 0.2 * jnp.cos(gamma) ** 2) + 0.05
    bias = 0.3 * jnp.sin(gamma) + 0.1 * gamma_dot
    return dict(gamma_dot=gamma_dot, robot_inertia=inertia, robot_bias=bias, ee_pos=ee,
                robot_jacobian=block_diag(*jacs), robot_bias_acceleration=bias_acc)


def random_measurements(rng, joints_per_arm=(6, 6), pitch_max=1.2) -> controller.Measurements:
    """Measurements with random, well-conditioned blocks; arm i has N_i = joints_per_arm[i]."""
    n = len(joints_per_arm)
    jac = block_diag(*[jnp.asarray(rng.normal(size=(6, k))) for k in joints_per_arm])
    nj = sum(joints_per_arm)
    a = rng.normal(size=(nj, nj))
    return controller.Measurements(
        gamma_dot=jnp.asarray(rng.normal(size=nj)),
        robot_inertia=jnp.asarray(a @ a.T / nj + np.eye(nj)),
        robot_bias=jnp.asarray(rng.normal(size=nj)),
        ee_pos=jnp.asarray(rng.normal(scale=0.3, size=(n, 3))),
        robot_jacobian=jac,
        robot_bias_acceleration=jnp.asarray(rng.normal(size=6 * n)),
        load_pos=jnp.asarray(rng.normal(scale=0.3, size=3)),
        load_rpy=jnp.asarray(rng.uniform([-np.pi, -pitch_max, -np.pi], [np.pi, pitch_max, np.pi])),
        load_vel=jnp.asarray(rng.normal(size=3)),
        load_ang_vel=jnp.asarray(rng.normal(size=3)),
        human_delta=jnp.asarray(rng.normal(scale=0.1, size=7)),
        human_jacobian=jnp.asarray(rng.normal(size=(6, 7))),
    )


def random_references(rng, s) -> controller.References:
    x = rng.normal(size=s)
    x[3:6] = rng.uniform(-1.0, 1.0, 3)
    return controller.References(x=jnp.asarray(x), x_dot=jnp.asarray(rng.normal(size=s)),
                                 x_ddot=jnp.asarray(rng.normal(size=s)))


def random_state(rng, s, diagonal=False) -> controller.ControllerState:
    k = rng.normal(size=7) if diagonal else rng.normal(size=(7, 7))
    return controller.ControllerState(e_int=jnp.asarray(rng.normal(scale=0.1, size=s)),
                                      d_hat=jnp.asarray(rng.normal(size=7)), k_hat=jnp.asarray(k),
                                      law_state=jnp.zeros((3, s)))


# ------------------------------------------------------------------- virtual model (spec §8)

CFG = controller.ControllerConfig()
BASES = (np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.987, 0.0]))


def human_signals(t, human):
    """Smooth, full-rank J_H(t) (6, 7) and deflections δ(t) (7,): any signals serve (spec §8)."""
    jac = human["J0"] + 0.3 * jnp.sin(2.0 * t) * human["J1"]
    delta = human["delta0"] + 0.1 * jnp.sin(3.0 * t + human["phase"])
    return jac, delta


def reference(t, x0):
    """A smooth x_r(t) away from x(0), with exact derivatives."""
    s = x0.shape[0]
    k = jnp.arange(s, dtype=x0.dtype)
    amp, w = 0.02 + 0.002 * k, 0.5 + 0.1 * k
    return controller.References(x=x0 + 0.03 + amp * jnp.sin(w * t), x_dot=amp * w * jnp.cos(w * t),
                                 x_ddot=-amp * w * w * jnp.sin(w * t))


def _errors(t, X, p):
    """Measurements, references, model terms and e_P, e_D of the virtual state X at t."""
    v = X["v"]
    jac_h, delta = human_signals(t, p["human"])
    meas = controller.Measurements(load_pos=X["s"], load_rpy=X["theta"], load_vel=v[:3], load_ang_vel=v[3:6],
                                   human_delta=delta, human_jacobian=jac_h,
                                   **robot_measurements(X["gamma"], v[6:], BASES))
    ref = reference(t, p["x0"])
    terms = controller.model_terms(CFG, p["model"], meas, ref.x[3:6])
    return (meas, ref, terms) + controller.tracking_errors(ref, terms.x, terms.x_dot)


def virtual_rates(t, X, p):
    """Time derivative of the virtual-model state X under the continuous-time controller.

    X: dict s, theta, gamma, v, e_int, d_hat, k_hat, claimed (∫ of the claimed V̇_A).
    p: dict model, gains, human (true K, d_H and signals), x0, law_weights (a, b):
       K̂̇ = a Γ_K h δ^T (the spec's law) + b (-Γ_K δ h^T) (the printed (10b)).
    """
    model, gains = p["model"], p["gains"]
    v = X["v"]
    meas, ref, terms, e_p, e_d = _errors(t, X, p)
    jac_h, delta = meas.human_jacobian, meas.human_delta
    f_hat = controller.human_wrench_estimate(jac_h, delta, X["d_hat"], X["k_hat"])
    y = controller.virtual_control(gains, ref, terms.w_dot_v, X["e_int"], e_p, e_d)
    u = controller.virtual_input(terms, meas, y, f_hat)
    # The true human wrench, consistent with K δ = d_H - J_H^T f_H (spec §8 assumptions).
    f_h = controller.human_wrench_estimate(jac_h, delta, p["human"]["d_H"], p["human"]["K"])
    u_h = jnp.concatenate([terms.human_grasp @ f_h, jnp.zeros_like(v[6:])])
    b = jnp.concatenate([terms.load_bias, meas.robot_bias])
    big_b = block_diag(terms.load_inertia, meas.robot_inertia)
    v_dot = jnp.linalg.solve(big_b, u + u_h - b)

    z1, z2 = controller.backstepping_errors(gains, X["e_int"], e_p, e_d)
    h = controller.regressor(terms, model, jac_h, z2)
    d_dot, k_dot = controller.adaptation_rates(gains, model, h, delta, X["d_hat"], X["k_hat"])
    a, bw = p["law_weights"]
    if X["k_hat"].ndim == 2:
        k_dot = a * k_dot + bw * (-gains.gamma_k[:, None] * jnp.outer(delta, h))
    claimed = -(X["e_int"] @ (gains.gamma1 * X["e_int"]) + z1 @ (gains.gamma2 * z1) + z2 @ (gains.gamma3 * z2))
    return dict(s=v[:3], theta=terms.rate_inverse @ v[3:6], gamma=v[6:], v=v_dot, e_int=e_p, d_hat=d_dot,
                k_hat=k_dot, claimed=claimed)


def lyapunov(t, X, p):
    """V_A of spec §8 with d̃ = d_H - d̂ and K̃ = K - K̂ (slip 11)."""
    gains = p["gains"]
    _, _, _, e_p, e_d = _errors(t, X, p)
    z1, z2 = controller.backstepping_errors(gains, X["e_int"], e_p, e_d)
    d_t = p["human"]["d_H"] - X["d_hat"]
    k_t = p["human"]["K"] - X["k_hat"]
    k_term = jnp.sum(k_t ** 2 / (gains.gamma_k if k_t.ndim == 1 else gains.gamma_k[:, None]))
    return 0.5 * (X["e_int"] @ X["e_int"] + z1 @ z1 + z2 @ z2 + d_t @ (d_t / gains.gamma_d) + k_term)


def integrate_virtual_model(X0, p, dt, n_steps):
    """RK4 over n_steps; returns the V_A balance: V_A(t), ∫ claimed V̇_A (each (n_steps + 1,))."""
    def rk4(carry, k):
        t, X = k * dt, carry
        add = lambda a, b, c: jax.tree_util.tree_map(lambda x, y: x + c * y, a, b)  # noqa: E731
        k1 = virtual_rates(t, X, p)
        k2 = virtual_rates(t + dt / 2, add(X, k1, dt / 2), p)
        k3 = virtual_rates(t + dt / 2, add(X, k2, dt / 2), p)
        k4 = virtual_rates(t + dt, add(X, k3, dt), p)
        inc = jax.tree_util.tree_map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) / 6, k1, k2, k3, k4)
        X = add(X, inc, dt)
        return X, (lyapunov(t + dt, X, p), X["claimed"])

    _, (v, claimed) = jax.lax.scan(rk4, X0, jnp.arange(n_steps, dtype=X0["v"].dtype))
    return jnp.concatenate([lyapunov(0.0, X0, p)[None], v]), jnp.concatenate([jnp.zeros(1, v.dtype), claimed])


def virtual_setup(rng, diagonal=False, sigma=0.0):
    """Initial state and parameters of the virtual model: Table I gains with σ = 0, a true
    K (diagonal for the diagonal variant), d_H, and K̂(0) asymmetric (where the printed law
    fails most, spec slip 12)."""
    from coopjax.gains import no_schedule, table_i

    g = table_i(2)
    gains = Gains(gamma1=g.gamma1, gamma2=g.gamma2, gamma3=g.gamma3, gamma_d=jnp.full(7, 0.15),
                  gamma_k=jnp.full(7, 0.15), sigma=jnp.asarray(sigma), law={}, schedule=no_schedule())
    a = rng.normal(size=(7, 7))
    k_true = np.diag(rng.uniform(5.0, 15.0, 7)) if diagonal else a @ a.T / 7 + 5.0 * np.eye(7)
    k_hat0 = rng.uniform(0.0, 3.0, 7) if diagonal else rng.normal(size=(7, 7))
    model = controller.paper_model(diagonal_stiffness=diagonal)
    human = dict(K=jnp.asarray(np.diag(k_true) if diagonal else k_true), d_H=jnp.asarray(rng.normal(size=7)),
                 J0=jnp.asarray(rng.normal(size=(6, 7))), J1=jnp.asarray(rng.normal(size=(6, 7))),
                 delta0=jnp.asarray(rng.normal(scale=0.2, size=7)), phase=jnp.asarray(rng.uniform(0, 6, 7)))
    gamma0 = jnp.asarray(np.tile([0.2, 0.8, -1.6, 0.5, 1.0, 0.3], 2) + rng.normal(scale=0.05, size=12))
    X0 = dict(s=jnp.asarray([0.4, 0.49, 0.2]), theta=jnp.asarray([0.1, -0.2, 0.3]), gamma=gamma0,
              v=jnp.asarray(rng.normal(scale=0.1, size=18)), e_int=jnp.zeros(12), d_hat=jnp.zeros(7),
              k_hat=jnp.asarray(k_hat0), claimed=jnp.zeros(()))
    meas = controller.Measurements(load_pos=X0["s"], load_rpy=X0["theta"], load_vel=X0["v"][:3],
                                   load_ang_vel=X0["v"][3:6], human_delta=jnp.zeros(7), human_jacobian=human["J0"],
                                   **robot_measurements(gamma0, X0["v"][6:], BASES))
    return X0, dict(model=model, gains=gains, human=human, x0=controller.state_vector(meas))
