"""The controller (spec sections 3-8): closed form (14), the Lyapunov identity on the virtual
model, the human wrench estimate, jit/vmap/grad and singularities.  Pure JAX, float64."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import _virtual
from coopjax import controller
from coopjax import gains

ROUND_OFF = 1e-10       # the same float64 linear algebra evaluated two ways
# V_A balance |V_A(T) - V_A(0) - ∫ claimed V̇_A| after RK4 with dt 0.5 ms over 2 s: the
# spec measured 7e-11 to 7e-10; here 1.6e-9 (full K̂) and 6.5e-9 (diagonal) against
# |∫ claimed| of 28 and 120 (1e-10 with dt 0.25 ms: it is RK4's error).  A bound of
# 1e-6 is the integration error with margin, 4 orders of magnitude under the claimed
# integral; the printed (10b) misses it by about 10^2 (the spec reports 0.9-6).
BALANCE_TOL = 1e-6
PRINTED_LAW_MIN_ERROR = 1.0
# V_A is strictly decreasing on the virtual model (its rate is <= -e'Γe); a rounding
# allowance per step relative to V_A(0) ~ 1e3.
MONOTONE_TOL = 1e-9
VIRTUAL_DT, VIRTUAL_STEPS = 5e-4, 4000
# Central differences, eps 1e-6, of a smooth function in float64.
FD_EPS, FD_TOL = 1e-6, 1e-6

CFG = controller.ControllerConfig()


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def _case(rng, joints_per_arm=(6, 6), diagonal=False):
    n = len(joints_per_arm)
    s = 6 + 3 * n
    meas = _virtual.random_measurements(rng, joints_per_arm)
    model = controller.paper_model(grasp_points=rng.normal(scale=0.15, size=(n, 3)), diagonal_stiffness=diagonal)
    base = gains.table_i(n)
    gain_set = gains.from_log(jax.tree_util.tree_map(lambda a: a + jnp.asarray(rng.normal(scale=0.3, size=a.shape)),
                                                     gains.to_log(base)))
    return meas, model, gain_set, _virtual.random_state(rng, s, diagonal), _virtual.random_references(rng, s)


@pytest.fixture(scope="module")
def tick():
    return jax.jit(controller.controller_tick, static_argnums=0)


# ------------------------------------------------------------------ (12)-(14)

@pytest.mark.parametrize("joints_per_arm", [(6, 6), (3, 6, 4)])
def test_allocation_equals_closed_form_14(rng, joints_per_arm):
    """f = G^+ u_L, τ = J_R^T f + u_R (12)-(13) equals τ = Λ y + J_R^T G^+ (b_L - G_H f̂_H) + b_R (14),
    for n = 2 and n = 3 arms with N_i = 3, 6, 4 joints."""
    for _ in range(5):
        meas, model, gain_set, state, ref = _case(rng, joints_per_arm)
        terms = controller.model_terms(CFG, model, meas, ref.x[3:6])
        e_p, e_d = controller.tracking_errors(ref, terms.x, terms.x_dot)
        f_hat = controller.human_wrench_estimate(meas.human_jacobian, meas.human_delta, state.d_hat, state.k_hat)
        y = controller.virtual_control(gain_set, ref, terms.w_dot_v, state.e_int, e_p, e_d)
        wrench, tau = controller.allocate(terms, meas, controller.virtual_input(terms, meas, y, f_hat))
        np.testing.assert_allclose(tau, controller.joint_torque_closed_form(terms, meas, y, f_hat),
                                   atol=ROUND_OFF * np.abs(tau).max())
        # The allocated wrenches deliver u_L on the load: G f = u_L (G has full row rank).
        u = controller.virtual_input(terms, meas, y, f_hat)
        np.testing.assert_allclose(terms.grasp @ wrench, u[:6], atol=ROUND_OFF * np.abs(u).max())
        tau_tick, _, diag = controller.controller_tick(CFG, model, gain_set, state, meas, ref)
        assert bool(diag.ok)
        np.testing.assert_allclose(tau_tick, tau, atol=ROUND_OFF * np.abs(tau).max())


def test_model_terms_match_their_definitions(rng):
    """W v = [ṡ; T_L^-1 ω; J^p γ̇], Ẇv = d/dt(W) v along the motion, W W^+ = I (spec §1, §5)."""
    meas, model, *_ = _case(rng)
    terms = controller.model_terms(CFG, model, meas)
    np.testing.assert_allclose(terms.rate @ terms.rate_inverse, np.eye(3), atol=ROUND_OFF)
    np.testing.assert_allclose(terms.jacobian_p @ terms.jacobian_p_pinv, np.eye(6), atol=ROUND_OFF)
    np.testing.assert_allclose(terms.grasp @ terms.grasp_pinv, np.eye(6), atol=ROUND_OFF)
    # The attitude part of Ẇv: d/dt [T_L^-1(Θ(t)) ω] at fixed ω, with Θ̇ = T_L^-1 ω.
    theta, omega = meas.load_rpy, meas.load_ang_vel
    theta_dot = terms.rate_inverse @ omega
    from coopjax import load_model
    d = jax.jvp(lambda th: load_model.rate_matrix_inverse(th) @ omega, (theta,), (theta_dot,))[1]
    np.testing.assert_allclose(terms.w_dot_v[3:6], d, atol=ROUND_OFF)
    np.testing.assert_allclose(terms.w_dot_v[6:], meas.robot_bias_acceleration[np.r_[0:3, 6:9]], atol=0)


def test_attitude_error_is_wrapped():
    ref = controller.References(x=jnp.zeros(12).at[5].set(3.1), x_dot=jnp.zeros(12), x_ddot=jnp.zeros(12))
    e_p, _ = controller.tracking_errors(ref, jnp.zeros(12).at[5].set(-3.1), jnp.zeros(12))
    assert float(e_p[5]) == pytest.approx(6.2 - 2 * np.pi)
    np.testing.assert_allclose(controller.wrap_angle(jnp.array([np.pi, -np.pi, 3 * np.pi])), [np.pi, np.pi, np.pi])


# ------------------------------------------------------------------ (5)

@pytest.mark.parametrize("diagonal", [False, True])
def test_human_wrench_estimate_recovers_the_human_wrench(rng, diagonal):
    """With the human model K δ = d_H - J_H^T f_H (spec §2) generating δ for a known f_H, K
    and d_H, the estimate (5) with K̂ = K, d̂ = d_H returns f_H; with K̂ = 0, d̂ = 0 it is 0."""
    for _ in range(5):
        a = rng.normal(size=(7, 7))
        k = np.diag(rng.uniform(5, 50, 7)) if diagonal else a @ a.T + 5 * np.eye(7)
        d_h, f_h, jac = rng.normal(size=7), rng.normal(scale=10, size=6), rng.normal(size=(6, 7))
        delta = np.linalg.solve(k, d_h - jac.T @ f_h)
        k_hat = np.diag(k) if diagonal else k
        f_hat = controller.human_wrench_estimate(jnp.asarray(jac), jnp.asarray(delta), jnp.asarray(d_h),
                                                 jnp.asarray(k_hat))
        np.testing.assert_allclose(f_hat, f_h, atol=ROUND_OFF * np.abs(f_h).max())
        zero = controller.human_wrench_estimate(jnp.asarray(jac), jnp.asarray(delta), jnp.zeros(7),
                                                jnp.zeros_like(k_hat))
        np.testing.assert_allclose(zero, 0.0, atol=0)


# ------------------------------------------------------------------ spec §8

@pytest.fixture(scope="module")
def virtual_run():
    return jax.jit(lambda X, p: _virtual.integrate_virtual_model(X, p, VIRTUAL_DT, VIRTUAL_STEPS))


@pytest.fixture(scope="module")
def virtual_full():
    return _virtual.virtual_setup(np.random.default_rng(0))


def _balance(v, claimed):
    v, claimed = np.asarray(v), np.asarray(claimed)
    return np.abs(v - v[0] - claimed).max(), v, claimed


def test_lyapunov_identity_holds_on_the_virtual_model(virtual_run, virtual_full):
    """dV_A/dt = -e_I'Γ1 e_I - z1'Γ2 z1 - z2'Γ3 z2 (spec §8) with the corrected (10b)
    K̂̇ = Γ_K h δ^T and d̂̇ = -Γ_d h, σ = 0, exact Ẇv; and V_A never increases."""
    X0, p = virtual_full
    err, v, claimed = _balance(*virtual_run(X0, dict(p, law_weights=jnp.array([1.0, 0.0]))))
    print(f"\nV_A(0) {v[0]:.2f}, V_A(2 s) {v[-1]:.2f}, ∫ claimed {claimed[-1]:.3f}, balance error {err:.2e}")
    assert abs(claimed[-1]) > 10.0  # the errors and estimates really move
    assert err < BALANCE_TOL
    assert np.diff(v).max() <= MONOTONE_TOL * v[0]


def test_printed_10b_breaks_the_lyapunov_identity(virtual_run, virtual_full):
    """The printed K̃̇ = Γ_K δ h^T (i.e. K̂̇ = -Γ_K δ h^T) on the same run: the balance fails
    and V_A rises (spec slip 12)."""
    X0, p = virtual_full
    err, v, claimed = _balance(*virtual_run(X0, dict(p, law_weights=jnp.array([0.0, 1.0]))))
    print(f"\nprinted (10b): balance error {err:.2f} against ∫ claimed {claimed[-1]:.2f}; "
          f"largest rise of V_A per step {np.diff(v).max():.3f}")
    assert err > PRINTED_LAW_MIN_ERROR
    assert np.diff(v).max() > 0.0


def test_lyapunov_identity_with_diagonal_stiffness_estimate(virtual_run):
    """The diagonal-K̂ law k̂̇ = Γ_K (h ⊙ δ) is exact when the true K is diagonal (spec §7)."""
    X0, p = _virtual.virtual_setup(np.random.default_rng(1), diagonal=True)
    err, v, claimed = _balance(*virtual_run(X0, dict(p, law_weights=jnp.array([1.0, 0.0]))))
    print(f"\ndiagonal K̂: balance error {err:.2e} against ∫ claimed {claimed[-1]:.3f}")
    assert abs(claimed[-1]) > 10.0
    assert err < BALANCE_TOL
    assert np.diff(v).max() <= MONOTONE_TOL * v[0]


# ------------------------------------------------------------------ (10)

def test_adaptation_rates_and_switch(rng, tick):
    """σ-modification in the Ioannou form, the diagonal variant is the diagonal of the full
    law, and `adaptive=False` keeps d̂, K̂ (the paper's "without adaptive")."""
    meas, model, gain_set, state, ref = _case(rng)
    h, delta = jnp.asarray(rng.normal(size=7)), meas.human_delta
    d_dot, k_dot = controller.adaptation_rates(gain_set, model, h, delta, state.d_hat, state.k_hat)
    np.testing.assert_allclose(d_dot, -gain_set.gamma_d * (h + gain_set.sigma * state.d_hat), atol=ROUND_OFF)
    np.testing.assert_allclose(k_dot, np.diag(gain_set.gamma_k) @ (np.outer(h, delta) - gain_set.sigma * state.k_hat),
                               atol=ROUND_OFF * 1e3)
    diag_model = controller.paper_model(grasp_points=model.grasp_points, diagonal_stiffness=True)
    _, k_dot_diag = controller.adaptation_rates(gain_set, diag_model, h, delta, state.d_hat, jnp.diag(state.k_hat))
    diag_of_full = controller.adaptation_rates(gain_set, model, h, delta, state.d_hat,
                                               jnp.diag(jnp.diag(state.k_hat)))[1]
    np.testing.assert_allclose(k_dot_diag, jnp.diag(diag_of_full), atol=ROUND_OFF * 1e3)

    _, on, diag = tick(CFG, model, gain_set, state, meas, ref, True)
    np.testing.assert_allclose(on.e_int, state.e_int + CFG.dt * diag.e_p, atol=ROUND_OFF)
    d_dot, k_dot = controller.adaptation_rates(gain_set, model, diag.h, meas.human_delta, state.d_hat, state.k_hat)
    np.testing.assert_allclose(on.d_hat, state.d_hat + CFG.dt * d_dot, atol=ROUND_OFF)
    np.testing.assert_allclose(on.k_hat, state.k_hat + CFG.dt * k_dot, atol=ROUND_OFF)
    _, off, _ = tick(CFG, model, gain_set, state, meas, ref, False)
    np.testing.assert_array_equal(off.d_hat, state.d_hat)
    np.testing.assert_array_equal(off.k_hat, state.k_hat)
    np.testing.assert_allclose(off.e_int, on.e_int, atol=0)


def test_regressor_is_the_gradient_of_the_human_term(rng):
    """h is defined so that z2^T W B^-1 [G_H f̃_H; 0] = h^T (d̃ - K̃ δ) (spec §8): check the
    identity on random inputs, which pins h = J_H^+ G_H^T M^-1 𝕋_L^-T z2[0:6] (slip 14)."""
    meas, model, gain_set, state, ref = _case(rng)
    terms = controller.model_terms(CFG, model, meas)
    z2 = jnp.asarray(rng.normal(size=12))
    h = controller.regressor(terms, model, meas.human_jacobian, z2)
    d_t, k_t = jnp.asarray(rng.normal(size=7)), jnp.asarray(rng.normal(size=(7, 7)))
    f_t = controller.human_wrench_estimate(meas.human_jacobian, meas.human_delta, d_t, k_t)
    w_binv = jnp.linalg.solve(terms.load_inertia, terms.human_grasp @ f_t)
    lhs = z2[:6] @ jnp.concatenate([w_binv[:3], terms.rate_inverse @ w_binv[3:]])
    np.testing.assert_allclose(lhs, h @ (d_t - k_t @ meas.human_delta), rtol=1e-9)


# ------------------------------------------------------------------ jit, vmap, grad

def test_tick_vmaps_over_a_batch(rng, tick):
    cases = [_case(rng) for _ in range(4)]
    model, gain_set = cases[0][1], cases[0][2]
    stack = lambda items: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *items)  # noqa: E731
    states, meas, refs = (stack([c[i] for c in cases]) for i in (3, 0, 4))
    batched = jax.jit(jax.vmap(controller.controller_tick, in_axes=(None, None, None, 0, 0, 0)), static_argnums=0)
    tau_b, state_b, diag_b = batched(CFG, model, gain_set, states, meas, refs)
    for k, c in enumerate(cases):
        tau, state, _ = tick(CFG, model, gain_set, c[3], c[0], c[4])
        np.testing.assert_allclose(tau_b[k], tau, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(state_b.k_hat[k], state.k_hat, rtol=1e-12, atol=1e-12)
    assert bool(jnp.all(diag_b.ok))


def test_gradient_of_torque_wrt_gains_matches_finite_differences(rng):
    """d τ_j / d log Γ for every gain field, against central differences."""
    meas, model, gain_set, state, ref = _case(rng)
    log_gains = gains.to_log(gain_set)

    def torque(lg, j):
        tau, new, _ = controller.controller_tick(CFG, model, gains.from_log(lg), state, meas, ref)
        return tau[j] + new.d_hat @ new.d_hat  # the state update depends on Γ_d, Γ_K, σ too

    grad = jax.jit(jax.grad(torque), static_argnums=1)
    f = jax.jit(torque, static_argnums=1)
    for j in (0, 7):
        g = grad(log_gains, j)
        for field in gains.FIELDS:
            value = getattr(log_gains, field)
            for k in ([()] if value.ndim == 0 else (0, value.shape[0] - 1)):
                bump = lambda e: dataclasses.replace(log_gains, **{field: value.at[k].add(e)})  # noqa: E731
                fd = (f(bump(FD_EPS), j) - f(bump(-FD_EPS), j)) / (2 * FD_EPS)
                np.testing.assert_allclose(getattr(g, field)[k], fd, rtol=FD_TOL, atol=FD_TOL,
                                           err_msg=f"d tau[{j}] / d log {field}[{k}]")


# ------------------------------------------------------------------ singularities

def test_singular_attitude_and_jacobians_are_flagged_not_nan(rng, tick):
    meas, model, gain_set, state, ref = _case(rng)
    cases = {
        "measured pitch 90°": (dataclasses.replace(meas, load_rpy=meas.load_rpy.at[1].set(np.pi / 2)), ref,
                               "attitude_ok"),
        "reference pitch -90°": (meas, dataclasses.replace(ref, x=ref.x.at[4].set(-np.pi / 2)), "attitude_ok"),
        "arm 2 out of reach": (dataclasses.replace(meas, robot_jacobian=meas.robot_jacobian.at[6:9, 6:].multiply(
            jnp.array([[1.0], [1.0], [0.0]]))), ref, "arm_ok"),
        "human arm singular": (dataclasses.replace(meas, human_jacobian=meas.human_jacobian.at[2].set(0.0)), ref,
                               "human_ok"),
    }
    grad = jax.jit(jax.grad(lambda g, m, r: controller.controller_tick(CFG, model, g, state, m, r)[0].sum()))
    for name, (m, r, flag) in cases.items():
        tau, new, diag = tick(CFG, model, gain_set, state, m, r)
        assert not bool(getattr(diag, flag)), name
        assert np.all(np.isfinite(tau)), name
        assert all(np.all(np.isfinite(a)) for a in jax.tree_util.tree_leaves((new, diag))), name
        assert all(np.all(np.isfinite(a)) for a in jax.tree_util.tree_leaves(grad(gain_set, m, r))), name
        if flag == "human_ok":  # the robots keep tracking, without the human estimate
            assert bool(diag.ok)
            np.testing.assert_array_equal(diag.f_hat_h, 0.0)
            np.testing.assert_array_equal(diag.h, 0.0)
        else:  # the static hold J_R^T G^+ b_L + b_R, state kept
            assert not bool(diag.ok)
            terms = controller.model_terms(CFG, model, m)
            hold = m.robot_jacobian.T @ (terms.grasp_pinv @ terms.load_bias) + m.robot_bias
            np.testing.assert_allclose(tau, hold, atol=ROUND_OFF)
            np.testing.assert_array_equal(new.k_hat, state.k_hat)


def test_non_finite_measurements_give_a_flag_and_zero_torque(rng, tick):
    meas, model, gain_set, state, ref = _case(rng)
    bad = dataclasses.replace(meas, gamma_dot=meas.gamma_dot.at[3].set(jnp.nan),
                              robot_bias=meas.robot_bias.at[0].set(jnp.nan))
    tau, new, diag = tick(CFG, model, gain_set, state, bad, ref)
    assert not bool(diag.finite) and not bool(diag.ok)
    np.testing.assert_array_equal(tau, 0.0)
    np.testing.assert_array_equal(new.e_int, state.e_int)


def test_waypoints_past_pitch_90_are_refused_even_between_samples():
    """A waypoint at pitch 100°: the segment to it crosses 90° between samples (a sampled
    check can step over it); the waypoint check refuses it, naming the waypoint."""
    from coopjax.references import Waypoints

    with pytest.raises(ValueError, match=r"waypoints.rpy pitch \(column 1\) must lie inside \(-90°, 90°\) .* "
                                         r"waypoint 1 has 100.0°"):
        Waypoints(times=(0.0, 1.0), positions=((0, 0, 0), (0, 0, 0)), rpy=((0, 0, 0), (0, np.radians(100), 0)))
    Waypoints(times=(0.0, 1.0), positions=((0, 0, 0), (0, 0, 0)), rpy=((0, 0, 0), (0, np.radians(80), 0)))


def test_references_through_pitch_90_are_refused():
    x = np.zeros((50, 12))
    x[:, 4] = np.linspace(0.0, np.pi / 2, 50)
    ref = controller.References(x=jnp.asarray(x), x_dot=jnp.zeros((50, 12)), x_ddot=jnp.zeros((50, 12)))
    with pytest.raises(ValueError, match=r"references.x pitch \(entry 4\) reaches ±90° at sample 49"):
        controller.validate_references(ref)
    with pytest.raises(ValueError, match="references.x_dot must be finite"):
        controller.validate_references(dataclasses.replace(ref, x=ref.x[:10], x_dot=ref.x_dot.at[2, 3].set(np.inf)))
    assert controller.validate_references(dataclasses.replace(ref, x=ref.x[:40])) is not None


def test_bad_configuration_and_model_are_refused():
    with pytest.raises(ValueError, match="ControllerConfig.dt must be a positive"):
        controller.ControllerConfig(dt=0.0)
    with pytest.raises(ValueError, match=r"grasp_points must have shape \(n, 3\) with n >= 2"):
        controller.paper_model(grasp_points=[[0.0, 0.1, 0.0]])
    with pytest.raises(ValueError, match=r"stiffness_prior must have shape \(7,\)"):
        controller.paper_model(diagonal_stiffness=True, stiffness_prior=np.eye(7))
    model = controller.paper_model()
    assert controller.validate_model(model) is model
    with pytest.raises(ValueError, match="model.mass must be one positive number"):
        controller.validate_model(dataclasses.replace(model, mass=jnp.asarray(-1.0)))
    with pytest.raises(ValueError, match="model.inertia must be 3 positive"):
        controller.validate_model(dataclasses.replace(model, inertia=jnp.asarray([0.1, 0.0, 0.1])))
