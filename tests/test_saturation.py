"""Actuator saturation: the torque-weighted allocation (`coopjax.allocations`) and the
windup remedies of the adaptive laws (`coopjax.laws`), at the level of one tick.  Pure JAX, float64; one
jitted tick per controller configuration."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import _virtual
from coopjax import allocations
from coopjax import baseline
from coopjax import controller
from coopjax import gains
from coopjax import laws
from coopjax._pytree import split_floats
from coopjax.laws import augmented
from coopjax.laws import freeze
from coopjax.laws import projection
from coopjax.laws import schedule
from coopjax.laws import yielding

ROUND_OFF = 1e-12        # the same float64 expression evaluated two ways, relative to its size
SAME_TICK = 1e-12        # a remedy that is inactive gives the "sigma" tick (issue's bound)
FD_EPS, FD_TOL = 1e-6, 1e-6
# The variants' scores reach 1e4 (|ε|² weighted 1e3): central differences of 1e-6 carry
# round-off of 1e-16 x 1e4 / 1e-6 = 1e-6 relative, 1e-4 keeps truncation and round-off
# below 1e-7 (measured: 66.1779293 at 1e-4 against the gradient's 66.1779273).
FD_EPS_VARIANTS = 1e-4
# The torque-weighted allocation's two forms (the closed form here, the KKT solve of the
# NumPy baseline, the closed form (14) with its Λ) differ by round-off amplified by the
# condition number of A_i = J_i D^-2 J_i^T (3e3 to 8e6 on these random arms: D^-2 weighs
# 2.5 N m wrists against 38 N m shoulders): a relative 1e-14 per unit of condition number.
ROUND_OFF_PER_CONDITION = 1e-14
# ε of the zero-order-hold map against an adaptive RK45 integration (rtol 1e-11, atol 1e-13)
# of the same piecewise-constant input over 50 ticks.
EPS_INTEGRATION_TOL = 1e-8
HEBI_LIMITS = np.array([20.0, 38.0, 20.0, 2.5, 2.5, 2.5] * 2)   # N m, the scene's arms
UNLIMITED = np.full(12, 1e9)                                      # nothing saturates

LAWS = tuple(laws.names())
ALLOCATIONS = tuple(allocations.names())


def _cfg(allocation="pinv", law="sigma"):
    return controller.ControllerConfig(allocation=allocation, law=law)


def _with(gain_set, **numbers):
    """`gains` with these numbers of the laws (`Gains.law`) set."""
    return dataclasses.replace(gain_set, law={**gain_set.law, **{k: jnp.asarray(v) for k, v in numbers.items()}})


@pytest.fixture(scope="module")
def tick():
    return jax.jit(controller.controller_tick, static_argnums=0)


def _case(seed=0, joints_per_arm=(6, 6), diagonal=False, torque_scale=1.0):
    """A random tick of the virtual two-arm model with estimates inside the projection
    balls.  torque_scale multiplies the references' accelerations (to saturate)."""
    rng = np.random.default_rng(seed)
    n = len(joints_per_arm)
    s = 6 + 3 * n
    meas = _virtual.random_measurements(rng, joints_per_arm)
    model = controller.paper_model(grasp_points=rng.normal(scale=0.15, size=(n, 3)), diagonal_stiffness=diagonal)
    gain_set = gains.from_log(jax.tree_util.tree_map(lambda a: a + jnp.asarray(rng.normal(scale=0.2, size=a.shape)),
                                                     gains.to_log(gains.table_i(n))))
    gain_set = _with(gain_set, **{k: n.default for k, n in laws.all_numbers().items()})  # each law reads its own
    state = _virtual.random_state(rng, s, diagonal)
    ref = _virtual.random_references(rng, s)
    ref = dataclasses.replace(ref, x_ddot=ref.x_ddot * torque_scale)
    return meas, model, gain_set, state, ref


def _allocation_round_off(meas, limits=HEBI_LIMITS):
    """Relative round-off bound of the torque-weighted forms at these arms (see above)."""
    jac = np.asarray(meas.robot_jacobian)
    a = (jac / np.asarray(limits) ** 2) @ jac.T
    cond = max(np.linalg.cond(a[6 * i:6 * i + 6, 6 * i:6 * i + 6]) for i in range(jac.shape[0] // 6))
    return ROUND_OFF_PER_CONDITION * cond


def _maps_and_u(case, allocation, limits):
    meas, model, gain_set, state, ref = case
    cfg = _cfg(allocation)
    terms = controller.model_terms(cfg, model, meas)
    e_p, e_d = controller.tracking_errors(ref, terms.x, terms.x_dot)
    f_hat = controller.human_wrench_estimate(meas.human_jacobian, meas.human_delta, state.d_hat, state.k_hat)
    y = controller.virtual_control(gain_set, ref, terms.w_dot_v, state.e_int, e_p, e_d)
    u = controller.virtual_input(terms, meas, y, f_hat)
    return terms, controller.allocation_maps(cfg, terms, meas, jnp.asarray(limits)), u, y, f_hat


# ------------------------------------------------------------------ the torque-weighted allocation


@pytest.mark.parametrize("seed", range(4))
def test_torque_weighted_allocation_keeps_the_load_wrench_and_minimises_the_weighted_torque(seed):
    """G f = u_L exactly, ½ τ^T D^-2 τ is never above that of the paper's f = G^+ u_L (it is
    the minimum over all f with G f = u_L: no random null-space move lowers it), and the
    closed form (14) with its Λ gives the same τ."""
    case = _case(seed)
    meas = case[0]
    terms, maps, u, y, f_hat = _maps_and_u(case, "torque_weighted", HEBI_LIMITS)
    assert bool(maps.ok)
    wrench, tau = controller.allocate(terms, meas, u, maps)
    scale = np.abs(np.asarray(u[:6])).max()
    np.testing.assert_allclose(terms.grasp @ wrench, u[:6], rtol=0, atol=ROUND_OFF * scale * 10)
    _, tau_pinv = controller.allocate(terms, meas, u)
    cost = lambda t: 0.5 * np.sum((np.asarray(t) / HEBI_LIMITS) ** 2)  # noqa: E731
    assert cost(tau) <= cost(tau_pinv) * (1 + 1e-12)
    null = np.eye(12) - np.asarray(terms.grasp_pinv @ terms.grasp)
    rng = np.random.default_rng(seed)
    for _ in range(20):
        moved = np.asarray(wrench) + null @ rng.normal(scale=1.0, size=12)
        assert cost(np.asarray(meas.robot_jacobian).T @ moved + np.asarray(u[6:])) >= cost(tau) * (1 - 1e-12)
    closed = controller.joint_torque_closed_form(terms, meas, y, f_hat, maps)
    np.testing.assert_allclose(closed, tau, rtol=0, atol=_allocation_round_off(meas) * np.abs(np.asarray(tau)).max())
    np.testing.assert_allclose(controller.task_inertia(terms, meas, maps),
                               jax.jacfwd(lambda yy: controller.joint_torque_closed_form(
                                   terms, meas, yy, f_hat, maps))(y),
                               atol=1e-9)


def test_torque_weighted_with_unit_limits_and_no_robot_input_is_the_jacobian_weighted_pinv():
    """D = I, u_R = 0: f = A^-1 G^T (G A^-1 G^T)^-1 u_L with A = J_R J_R^T (spec D's check)."""
    case = _case(5)
    meas = case[0]
    terms, maps, u, _, _ = _maps_and_u(case, "torque_weighted", np.ones(12))
    u = u.at[6:].set(0.0)
    wrench, _ = controller.allocate(terms, meas, u, maps)
    jac, g = np.asarray(meas.robot_jacobian), np.asarray(terms.grasp)
    a_inv = np.linalg.inv(jac @ jac.T)
    want = a_inv @ g.T @ np.linalg.solve(g @ a_inv @ g.T, np.asarray(u[:6]))
    np.testing.assert_allclose(wrench, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())


def test_torque_weighted_allocation_falls_back_to_the_pseudo_inverse_for_an_arm_of_few_joints():
    """An arm of 3 or 4 joints has no full-rank J_i: the allocation is flagged and is G^+."""
    case = _case(1, joints_per_arm=(3, 6, 4))
    terms, maps, u, _, _ = _maps_and_u(case, "torque_weighted", np.ones(13))
    assert not bool(maps.ok)
    fallback, paper = controller.allocate(terms, case[0], u, maps)[0], controller.allocate(terms, case[0], u)[0]
    np.testing.assert_allclose(fallback, paper, rtol=0, atol=ROUND_OFF * np.abs(np.asarray(paper)).max())


def _with_arm_jacobian(case, jac_0):
    """The case with arm 0's J_0 (6, 6) replaced (arm 1 kept)."""
    meas = case[0]
    jac = np.asarray(meas.robot_jacobian).copy()
    jac[:6, :6] = jac_0
    return (dataclasses.replace(meas, robot_jacobian=jnp.asarray(jac)),) + tuple(case[1:])


def test_torque_weighted_allocation_falls_back_at_a_wrist_singularity_and_the_tick_records_it(tick):
    """The analytic arm with its wrist's fifth joint at 0 has its fourth and sixth axes on
    one line: rank J_0 = 5 while J_0^p keeps full rank, so the tick's arm check passes and
    only the allocation sees the singularity.  It falls back to G^+ (the paper's torque, to
    round-off), the tick stays ok and reports allocation_ok False, as the NumPy tick does."""
    gamma = jnp.array([0.3, -0.6, 1.1, 0.4, 0.0, -0.7])
    jac_0 = np.asarray(_virtual.arm_jacobian(gamma, np.zeros(3)))
    sv = np.linalg.svd(jac_0, compute_uv=False)
    assert sv[-1] < 1e-12 and np.linalg.svd(jac_0[:3], compute_uv=False)[-1] > 1e-2
    meas, model, gain_set, state, ref = _with_arm_jacobian(_case(3), jac_0)
    limits = jnp.asarray(HEBI_LIMITS)
    tau, _, diag = tick(_cfg("torque_weighted"), model, gain_set, state, meas, ref, True, limits)
    assert bool(diag.arm_ok) and bool(diag.ok) and not bool(diag.allocation_ok)
    tau_paper, _, diag_paper = tick(_cfg("pinv"), model, gain_set, state, meas, ref, True, limits)
    assert bool(diag_paper.allocation_ok)
    np.testing.assert_allclose(tau, tau_paper, rtol=0, atol=ROUND_OFF * np.abs(np.asarray(tau_paper)).max())
    tau_np, _, diag_np = baseline.controller_tick(_cfg("torque_weighted"), model, gain_set, state, meas, ref, True,
                                                  HEBI_LIMITS)
    assert diag_np["ok"] and not diag_np["allocation_ok"]
    np.testing.assert_allclose(tau_np, np.asarray(tau), rtol=0, atol=1e-9 * np.abs(tau_np).max())


@pytest.mark.parametrize("factor", [0.9, 1.1])
def test_torque_weighted_allocation_tests_the_smallest_singular_value_of_each_arm(tick, factor):
    """An arm whose J_0 has σ_min = factor × min_singular_value: below the threshold the
    allocation falls back (ok False), above it it is the torque-weighted one (ok True, the
    KKT solve's torque); the threshold does not depend on τ_max (the JAX and NumPy ticks
    agree on the flag)."""
    rng = np.random.default_rng(40)
    u, _, vt = np.linalg.svd(rng.normal(size=(6, 6)))
    threshold = controller.ControllerConfig().min_singular_value
    jac_0 = u @ np.diag([1.2, 0.9, 0.7, 0.5, 0.3, factor * threshold]) @ vt
    meas, model, gain_set, state, ref = _with_arm_jacobian(_case(4), jac_0)
    assert np.linalg.svd(jac_0[:3], compute_uv=False)[-1] > 10 * threshold  # the arm check passes
    cfg = _cfg("torque_weighted")
    terms = controller.model_terms(cfg, model, meas)
    for limits in (HEBI_LIMITS, 100 * HEBI_LIMITS):
        maps = controller.allocation_maps(cfg, terms, meas, jnp.asarray(limits))
        assert bool(maps.ok) == (factor > 1)
        _, _, diag = tick(cfg, model, gain_set, state, meas, ref, True, jnp.asarray(limits))
        _, _, diag_np = baseline.controller_tick(cfg, model, gain_set, state, meas, ref, True, limits)
        assert bool(diag.allocation_ok) == diag_np["allocation_ok"] == (factor > 1) and bool(diag.ok)


@pytest.mark.parametrize("adaptive", [True, False])
def test_numpy_baseline_gives_the_torque_weighted_tick(tick, adaptive):
    """The NumPy tick solves the KKT system of the same minimisation; the JAX tick uses the
    closed form: the same τ, state and wrench."""
    cfg = _cfg("torque_weighted")
    for seed in range(3):
        meas, model, gain_set, state, ref = _case(10 + seed)
        tau, new, diag = tick(cfg, model, gain_set, state, meas, ref, adaptive, jnp.asarray(HEBI_LIMITS))
        tau_np, new_np, diag_np = baseline.controller_tick(cfg, model, gain_set, state, meas, ref, adaptive,
                                                           HEBI_LIMITS)
        assert bool(diag.ok) and diag_np["ok"]
        scale, tol = np.abs(np.asarray(tau)).max(), _allocation_round_off(meas)
        np.testing.assert_allclose(tau_np, np.asarray(tau), rtol=0, atol=tol * scale)
        np.testing.assert_allclose(diag_np["wrench"], np.asarray(diag.wrench), rtol=0,
                                   atol=tol * np.abs(np.asarray(diag.wrench)).max())
        for a, b in zip(new_np, (new.e_int, new.d_hat, new.k_hat)):
            np.testing.assert_allclose(a, np.asarray(b), rtol=1e-9, atol=1e-12)


# ------------------------------------------------------------------ the laws without saturation


@pytest.mark.parametrize("allocation", ALLOCATIONS)
@pytest.mark.parametrize("diagonal", [False, True])
def test_every_remedy_is_the_sigma_tick_while_nothing_saturates(tick, allocation, diagonal):
    """Limits far above the torque (r << r_on, Δτ = 0) and estimates inside their balls:
    every other law (freeze, projection, augmented, yielding) gives the "sigma" tick to 1e-12."""
    limits = jnp.asarray(UNLIMITED)
    for seed in range(3):
        meas, model, gain_set, state, ref = _case(20 + seed, diagonal=diagonal)
        # random errors make h large: bounds that the "sigma" step stays well inside of
        gain_set = _with(gain_set, d_max=1e4, k_max=1e4)
        want_tau, want, _ = tick(_cfg(allocation, "sigma"), model, gain_set, state, meas, ref, True, limits)
        for law in LAWS[1:]:
            tau, new, diag = tick(_cfg(allocation, law), model, gain_set, state, meas, ref, True, limits)
            assert bool(diag.ok)
            np.testing.assert_allclose(tau, want_tau, rtol=0, atol=SAME_TICK * np.abs(np.asarray(want_tau)).max())
            for f in ("e_int", "d_hat", "k_hat"):
                a, b = np.asarray(getattr(new, f)), np.asarray(getattr(want, f))
                np.testing.assert_allclose(a, b, rtol=0, atol=SAME_TICK * max(1.0, np.abs(b).max()), err_msg=law)
            np.testing.assert_array_equal(new.law_state, 0.0)
        for est, bound in ((want.d_hat, gain_set.law["d_max"]), (want.k_hat, gain_set.law["k_max"])):
            assert float(jnp.sum(est ** 2)) < float(bound) ** 2 / (1 + float(gain_set.law["proj_tol"]))


# ------------------------------------------------------------------ A: the smooth freeze


def test_freeze_factor_is_a_smooth_step_from_r_on_to_the_limit():
    r_on = jnp.asarray(0.8)
    chi = jax.vmap(lambda r: freeze.freeze_factor(r, r_on))(jnp.array([0.0, 0.8, 0.9, 1.0, 1.5]))
    np.testing.assert_allclose(chi, [1.0, 1.0, 0.5, 0.0, 0.0], atol=1e-15)
    slope = jax.grad(freeze.freeze_factor)(jnp.asarray(0.9), r_on)
    np.testing.assert_allclose(slope, -1.5 / 0.2, rtol=1e-12)  # S'(1/2) = 3/2, over 1 - r_on


def test_freeze_stops_integration_and_adaptation_once_a_joint_saturates(tick):
    """With a joint past its limit χ = 0: e_I keeps its value, d̂ and K̂ only leak
    (d̂̇ = -Γ_d σ (d̂ - d_0)), and the torque is the "sigma" tick's."""
    meas, model, gain_set, state, ref = _case(30, torque_scale=50.0)
    limits = jnp.asarray(HEBI_LIMITS)
    tau, new, diag = tick(_cfg("pinv", "freeze"), model, gain_set, state, meas, ref, True, limits)
    assert float(schedule.saturation_ratio(tau, limits)) > 1.0
    assert float(diag.adaptation_weight) == 0.0
    np.testing.assert_array_equal(new.e_int, state.e_int)
    np.testing.assert_allclose(new.d_hat, state.d_hat - CFG_DT * gain_set.gamma_d * gain_set.sigma * state.d_hat,
                               rtol=1e-13, atol=1e-15)
    want_tau, _, _ = tick(_cfg("pinv", "sigma"), model, gain_set, state, meas, ref, True, limits)
    np.testing.assert_allclose(tau, want_tau, rtol=1e-14, atol=1e-12)


CFG_DT = controller.ControllerConfig().dt


# ------------------------------------------------------------------ the yield of the translation gains


def test_yield_share_is_a_first_order_filter_of_the_saturation_and_scales_the_translation_gains_alone():
    """(Y1): from s̄ = 0 under constant saturation (χ = 0) s̄_k = 1 - (1 - dt/T)^k, and s̄
    stays in [0, 1] for any χ in [0, 1]; (Y2): Γ1, Γ2, Γ3 of x, y, z times 1 - (1 - κ) s̄,
    every other entry and field bitwise the same."""
    dt, t_y = CFG_DT, jnp.asarray(0.05)
    share, chi0 = jnp.zeros(1), jnp.asarray(0.0)
    for k in range(1, 8):
        share = yielding.yield_step(share, chi0, t_y, dt)
        np.testing.assert_allclose(share, 1.0 - (1.0 - dt / 0.05) ** k, rtol=1e-14)
    rng = np.random.default_rng(5)
    for chi in rng.uniform(0.0, 1.0, 50):
        share = yielding.yield_step(share, jnp.asarray(chi), jnp.asarray(1e-3), dt)  # dt / T > 1: a = 1, no overshoot
        assert 0.0 <= float(share[0]) <= 1.0
    np.testing.assert_allclose(share, 1.0 - chi, rtol=1e-14)
    g = gains.table_i(2)
    y = yielding.yielded_gains(g, jnp.asarray(0.5), jnp.asarray(0.2))
    for f in ("gamma1", "gamma2", "gamma3"):
        np.testing.assert_allclose(getattr(y, f)[:3], 0.6 * getattr(g, f)[:3], rtol=1e-15)
        np.testing.assert_array_equal(getattr(y, f)[3:], getattr(g, f)[3:])
    for f in ("gamma_d", "gamma_k", "sigma"):
        np.testing.assert_array_equal(getattr(y, f), getattr(g, f))


def test_the_yielding_tick_is_the_freeze_tick_on_the_yielded_gains(tick):
    """A saturated tick (χ = 0): with s̄ = 0 the torque and estimates are the freeze law's and
    s̄ advances by dt / T_y; with s̄ = 0.6 they are the freeze law's on the gains of (Y2), and
    differ from those on the unyielded gains."""
    meas, model, gain_set, state, ref = _case(30, torque_scale=50.0)
    limits = jnp.asarray(HEBI_LIMITS)
    gain_set = _with(gain_set, yield_time=0.25, yield_floor=0.2)
    for share in (0.0, 0.6):
        st = dataclasses.replace(state, law_state=jnp.full(1, share))
        tau, new, diag = tick(_cfg("torque_weighted", "yielding"), model, gain_set, st, meas, ref, True, limits)
        assert float(diag.adaptation_weight) == 0.0
        np.testing.assert_allclose(new.law_state, share + CFG_DT / 0.25 * (1.0 - share), rtol=1e-14)
        yielded = yielding.yielded_gains(gain_set, jnp.asarray(share), jnp.asarray(0.2))
        want_tau, want, _ = tick(_cfg("torque_weighted", "freeze"), model, yielded, state, meas, ref, True, limits)
        np.testing.assert_allclose(tau, want_tau, rtol=0, atol=SAME_TICK * np.abs(np.asarray(want_tau)).max())
        for f in ("e_int", "d_hat", "k_hat"):
            np.testing.assert_allclose(getattr(new, f), getattr(want, f), rtol=0, atol=1e-12)
    stiff_tau, _, _ = tick(_cfg("torque_weighted", "freeze"), model, gain_set, state, meas, ref, True, limits)
    assert np.abs(np.asarray(tau - stiff_tau)).max() > 1e-3 * np.abs(np.asarray(stiff_tau)).max()


# ------------------------------------------------------------------ B: projection


def test_projection_keeps_both_estimates_in_their_balls_at_every_tick(tick):
    """300 ticks of large tracking errors (huge h) from estimates on the inner ball: |d̂| <=
    d_max and |K̂|_F <= k_max after every tick, while the "sigma" law leaves them."""
    meas, model, gain_set, state, ref = _case(40, torque_scale=30.0)
    gain_set = _with(dataclasses.replace(gain_set, gamma_d=gain_set.gamma_d * 50, gamma_k=gain_set.gamma_k * 50,
                                         sigma=jnp.asarray(0.0)), d_max=2.0, k_max=3.0)
    state = dataclasses.replace(state, d_hat=state.d_hat / jnp.linalg.norm(state.d_hat) * 1.9,
                                k_hat=state.k_hat / jnp.linalg.norm(state.k_hat) * 2.9)
    limits = jnp.asarray(UNLIMITED)
    proj, free = state, state
    reached = 0.0
    for _ in range(300):
        _, proj, _ = tick(_cfg("pinv", "projection"), model, gain_set, proj, meas, ref, True, limits)
        _, free, _ = tick(_cfg("pinv", "sigma"), model, gain_set, free, meas, ref, True, limits)
        d, k = float(jnp.linalg.norm(proj.d_hat)), float(jnp.linalg.norm(proj.k_hat))
        assert d <= float(gain_set.law["d_max"]) * (1 + 1e-12) and k <= float(gain_set.law["k_max"]) * (1 + 1e-12)
        reached = max(reached, d / float(gain_set.law["d_max"]))
    assert reached > 0.999  # the bound was met, not avoided
    assert float(jnp.linalg.norm(free.d_hat)) > 3 * float(gain_set.law["d_max"])


def test_projection_operator_is_the_lavretsky_gibson_formula():
    """Inside the inner ball it is the identity; on the band with an outward rate it removes
    f times the Γ-scaled outward part, so ∇f^T θ̇ = (1 - f) ∇f^T Γy; inward rates pass."""
    rng = np.random.default_rng(0)
    gamma, tol, tmax = jnp.asarray(rng.uniform(0.5, 2.0, 7)), jnp.asarray(0.2), jnp.asarray(1.0)
    inner = jnp.asarray(rng.normal(size=7))
    inner = inner / jnp.linalg.norm(inner) * 0.8 / np.sqrt(1.2)
    rate = jnp.asarray(rng.normal(size=7))
    np.testing.assert_array_equal(projection.project_rate(inner, rate, gamma, tmax, tol), rate)
    band = inner / jnp.linalg.norm(inner) * 0.97
    grad_f = 2 * 1.2 * band / (0.2 * 1.0)
    f = (1.2 * band @ band - 1.0) / 0.2
    assert 0 < float(f) < 1
    outward = rate + grad_f * (2.0 - (grad_f @ rate) / (grad_f @ grad_f))
    assert float(grad_f @ outward) > 0
    projected = projection.project_rate(band, outward, gamma, tmax, tol)
    np.testing.assert_allclose(grad_f @ projected, (1 - f) * (grad_f @ outward), rtol=1e-12)
    inward = -outward
    np.testing.assert_array_equal(projection.project_rate(band, inward, gamma, tmax, tol), inward)


# ------------------------------------------------------------------ C: the augmented error


def _integrate_eps(gain_set, dys, dt, sign=-1.0):
    """ε of ε̇_I = ε_P, ε̇_P = ε_D, ε̇_D = -Γ_I ε_I - Γ_P ε_P - Γ_D ε_D + sign Δy, with Δy held
    over each tick, integrated by RK45 (scipy): the independent check of the ZOH map."""
    g_i, g_p, g_d = (np.asarray(a) for a in gains.compositions(gain_set))
    s = g_i.shape[0]
    eps = np.zeros(3 * s)
    out = []
    for dy in dys:
        def rhs(_, e, dy=dy):
            ei, ep, ed = e[:s], e[s:2 * s], e[2 * s:]
            return np.concatenate([ep, ed, -g_i * ei - g_p * ep - g_d * ed + sign * dy])
        eps = solve_ivp(rhs, (0.0, dt), eps, method="RK45", rtol=1e-11, atol=1e-13).y[:, -1]
        out.append(eps.reshape(3, s))
    return np.array(out)


def test_augmented_error_follows_an_independent_integration_and_a_wrong_sign_does_not():
    """The zero-order-hold map of ε over 50 ticks of a recorded Δy sequence against RK45; the
    mutant with +Δy (the wrong sign of the deficit) misses by orders of magnitude."""
    rng = np.random.default_rng(1)
    gain_set = gains.table_i(2)
    dys = rng.normal(scale=2.0, size=(50, 12))
    eps = jnp.zeros((3, 12))
    step = jax.jit(augmented.augmented_error_step, static_argnums=3)
    ours = []
    for dy in dys:
        eps = step(gain_set, eps, jnp.asarray(dy), CFG_DT)
        ours.append(np.asarray(eps))
    ours = np.array(ours)
    scale = np.abs(ours).max()
    np.testing.assert_allclose(ours, _integrate_eps(gain_set, dys, CFG_DT), rtol=0, atol=EPS_INTEGRATION_TOL * scale)
    mutant = _integrate_eps(gain_set, dys, CFG_DT, sign=+1.0)
    assert np.abs(ours - mutant).max() > 1e3 * EPS_INTEGRATION_TOL * scale


def test_augmented_deficit_is_the_task_acceleration_the_clip_took_away(tick):
    """Under saturation, Λ Δy = Δτ = clip(τ_c) - τ_c (Λ of the allocation in use), ε after the
    tick is the ZOH step of that Δy, and the laws adapt on ẽ = e - ε."""
    limits = jnp.asarray(HEBI_LIMITS)
    for allocation in ALLOCATIONS:
        meas, model, gain_set, state, ref = _case(50, torque_scale=50.0)
        cfg = _cfg(allocation, "augmented")
        eps0 = jnp.asarray(np.random.default_rng(2).normal(scale=1e-3, size=(3, 12)))
        state = dataclasses.replace(state, law_state=eps0)
        tau, new, diag = tick(cfg, model, gain_set, state, meas, ref, True, limits)
        deficit = jnp.clip(tau, -limits, limits) - tau
        assert float(jnp.abs(deficit).max()) > 1.0
        terms, maps, _, _, _ = _maps_and_u((meas, model, gain_set, state, ref), allocation, HEBI_LIMITS)
        dy = augmented.deficit_acceleration(terms, meas, maps, deficit)
        lam = controller.task_inertia(terms, meas, maps)
        if allocation == "pinv":  # square and invertible: Λ Δy = Δτ
            np.testing.assert_allclose(lam @ dy, deficit, rtol=0, atol=1e-9 * float(jnp.abs(deficit).max()))
        else:  # rank 6: Δy is the least-squares solution (normal equations, relative to their size)
            residual = lam.T @ (lam @ dy - deficit)
            assert float(jnp.abs(residual).max()) < 1e-6 * float(jnp.abs(lam.T @ deficit).max())
            assert np.linalg.matrix_rank(np.asarray(lam), tol=1e-9 * float(jnp.abs(lam).max())) == 6
        want = augmented.augmented_error_step(gain_set, eps0, dy, CFG_DT)
        np.testing.assert_allclose(new.law_state, want, rtol=0, atol=1e-12 * float(jnp.abs(want).max()))
        if allocation == "torque_weighted":  # the least-norm solution: Δy lies in the row space of Λ
            np.testing.assert_allclose(dy, np.linalg.pinv(np.asarray(lam), rcond=1e-10) @ np.asarray(deficit),
                                       rtol=0, atol=1e-9 * float(jnp.abs(dy).max()))
        e_p, e_d = diag.e_p, diag.e_d
        _, z2t = controller.backstepping_errors(gain_set, state.e_int - eps0[0], e_p - eps0[1], e_d - eps0[2])
        np.testing.assert_allclose(diag.h, controller.regressor(terms, model, meas.human_jacobian, z2t), atol=1e-12)


# Δy against NumPy's SVD pseudo-inverse of the same Λ, relative to |Δy| (the bound).
DEFICIT_TOL = 1e-10


def _singular_wrist(case):
    """The case with arm 0's sixth row of J_0 set to its fourth: rank J_0 = 5, J_0^p kept."""
    jac = np.asarray(case[0].robot_jacobian).copy()
    jac[5] = jac[3]
    return (dataclasses.replace(case[0], robot_jacobian=jnp.asarray(jac)),) + tuple(case[1:])


def _deficit_case(allocation, joints_per_arm, seed, singular_wrist=False):
    """(terms, meas, maps, Λ of the allocation in use, a random Δτ (N,)) of a random tick;
    singular_wrist: `_singular_wrist`, so the torque-weighted allocation falls back to G^+."""
    case = _case(seed, joints_per_arm)
    if singular_wrist:
        case = _singular_wrist(case)
    n_joints = sum(joints_per_arm)
    limits = np.random.default_rng(seed).uniform(2.0, 40.0, n_joints)
    terms, maps, _, _, _ = _maps_and_u(case, allocation, limits)
    assert bool(terms.arm_ok) and bool(terms.attitude_ok)
    lam = controller.task_inertia(terms, case[0], maps)
    deficit = jnp.asarray(np.random.default_rng(seed + 100).normal(scale=5.0, size=n_joints))
    return terms, case[0], maps, lam, deficit


@pytest.mark.parametrize("allocation, joints_per_arm, rank", [
    ("pinv", (6, 6, 6), 15),               # three arms: Λ is 18 x 15
    ("pinv", (7, 7), 12),                  # two 7-joint arms: 14 x 12
    ("torque_weighted", (7, 7), 8),        # rank 6 + N - 6n
    ("torque_weighted", (6, 6), 6),
    ("torque_weighted", (6, 6, 6), 6),
])
def test_augmented_deficit_is_the_least_norm_least_squares_solution(allocation, joints_per_arm, rank):
    """Δy = Λ^+ Δτ (least squares, least norm) to 1e-10 against an SVD pseudo-inverse,
    where Λ is square, tall or rank-deficient."""
    for seed in (60, 61, 62):
        terms, meas, maps, lam, deficit = _deficit_case(allocation, joints_per_arm, seed)
        lam_np = np.asarray(lam)
        sv = np.linalg.svd(lam_np, compute_uv=False)
        assert int(np.sum(sv > 1e-9 * sv[0])) == rank
        want = np.linalg.pinv(lam_np, rcond=1e-9) @ np.asarray(deficit)
        dy = np.asarray(augmented.deficit_acceleration(terms, meas, maps, deficit))
        np.testing.assert_allclose(dy, want, rtol=0, atol=DEFICIT_TOL * np.abs(want).max())


@pytest.mark.parametrize("allocation, joints_per_arm", [
    ("pinv", (6, 6)), ("pinv", (6, 6, 6)), ("torque_weighted", (6, 6)), ("torque_weighted", (7, 7)),
    ("torque_weighted", (6, 6, 6))])
def test_augmented_deficit_in_float32_cuts_the_round_off_singular_values(allocation, joints_per_arm):
    """A tick computed in float32: the structurally zero singular values of the torque-weighted
    Λ are round-off (up to 3e-5 of the largest), not zero, so the cut scales with the dtype and
    Δy is the pseudo-inverse with that cut of the Λ the tick computed, to float32 accuracy (a
    float64 cut keeps them and divides by them: Δy off by 1e2 to 1e7).  float64 keeps its cut."""
    cut = augmented.deficit_rtol(jnp.float32)

    def to32(tree):
        floats, others, rebuild = split_floats(tree)
        return rebuild([jnp.asarray(a, jnp.float32) for a in floats], others)

    for seed in (60, 61, 62):
        case = to32(_case(seed, joints_per_arm))
        limits = np.random.default_rng(seed).uniform(2.0, 40.0, sum(joints_per_arm)).astype(np.float32)
        terms, maps, _, _, _ = _maps_and_u(case, allocation, limits)
        deficit = np.random.default_rng(seed + 100).normal(scale=5.0, size=sum(joints_per_arm)).astype(np.float32)
        lam = np.asarray(controller.task_inertia(terms, case[0], maps), dtype=np.float64)
        want = np.linalg.pinv(lam, rcond=cut) @ deficit.astype(np.float64)
        dy = np.asarray(augmented.deficit_acceleration(terms, case[0], maps, jnp.asarray(deficit)))
        assert dy.dtype == np.float32
        np.testing.assert_allclose(dy, want, rtol=0, atol=1e-3 * np.abs(want).max())
    assert augmented.deficit_rtol(jnp.float64) == augmented.DEFICIT_RTOL


def test_augmented_deficit_in_the_allocations_fallback_uses_the_fallbacks_task_inertia(tick):
    """An arm at a wrist singularity: the torque-weighted allocation falls back to G^+, so its
    Λ is the paper's (square, invertible): Λ Δy = Δτ to round-off, and the tick's ε is the
    paper-allocation tick's, whose torque is the same."""
    terms, meas, maps, lam, deficit = _deficit_case("torque_weighted", (6, 6), 63, singular_wrist=True)
    assert not bool(maps.ok)
    dy = augmented.deficit_acceleration(terms, meas, maps, deficit)
    assert float(jnp.linalg.norm(lam @ dy - deficit)) < 1e-12 * float(jnp.linalg.norm(deficit))
    meas, model, gain_set, state, ref = _singular_wrist(_case(63, (6, 6), torque_scale=50.0))
    limits = jnp.asarray(HEBI_LIMITS)
    tau_w, new_w, diag_w = tick(_cfg("torque_weighted", "augmented"), model, gain_set, state, meas, ref, True, limits)
    tau_p, new_p, _ = tick(_cfg("pinv", "augmented"), model, gain_set, state, meas, ref, True, limits)
    assert not bool(diag_w.allocation_ok) and bool(diag_w.ok)
    assert float(jnp.abs(jnp.clip(tau_p, -limits, limits) - tau_p).max()) > 1.0
    np.testing.assert_allclose(tau_w, tau_p, rtol=0, atol=ROUND_OFF * float(jnp.abs(tau_p).max()))
    np.testing.assert_allclose(new_w.law_state, new_p.law_state, rtol=0,
                               atol=1e-10 * float(jnp.abs(new_p.law_state).max()))


def test_augmented_deficit_derivative_matches_finite_differences():
    """The derivative of Δy along a change of the robots' inertia (Λ keeps its rank, 6, under
    the torque-weighted allocation) against central differences: the SVD held constant in
    `least_norm_solve` does not cut it."""
    terms, meas, maps, lam, deficit = _deficit_case("torque_weighted", (6, 6), 64)
    a = np.random.default_rng(65).normal(size=(12, 12))
    direction = jnp.asarray(0.1 * (a + a.T))

    def dy_of(t):
        m = dataclasses.replace(meas, robot_inertia=meas.robot_inertia + t * direction)
        return augmented.deficit_acceleration(terms, m, maps, deficit)

    _, tangent = jax.jvp(dy_of, (0.0,), (1.0,))
    h = 1e-6
    fd = (dy_of(h) - dy_of(-h)) / (2 * h)
    assert float(jnp.abs(fd).max()) > 1e-3
    np.testing.assert_allclose(tangent, fd, rtol=0, atol=1e-6 * float(jnp.abs(fd).max()))


# ------------------------------------------------------------------ D: the gain schedule


def _scheduled_case(seed, ratio, n_knots=5, scale=0.5):
    """A tick, the limits that put its saturation ratio at `ratio` (pinv allocation), and its
    gains with random offsets at `n_knots` knots."""
    meas, model, gain_set, state, ref = _case(seed, torque_scale=4.0)
    tau0, _, _ = controller.controller_tick(_cfg(), model, gain_set, state, meas, ref, True, jnp.asarray(HEBI_LIMITS))
    limits = HEBI_LIMITS * float(schedule.saturation_ratio(tau0, jnp.asarray(HEBI_LIMITS))) / ratio
    offsets = np.random.default_rng(seed + 1).normal(scale=scale, size=(gains.SCHEDULE_ROWS, n_knots))
    return (meas, model, dataclasses.replace(gain_set, schedule=jnp.asarray(offsets)), state, ref), limits


def test_schedule_offsets_take_the_knots_values_and_join_them_by_the_smooth_step():
    """(S2): w(r_b) = w_b at every knot, the smooth step between two knots, the last value
    beyond R_MAX, zero slope at the knots (C¹)."""
    sched = jnp.asarray(np.random.default_rng(3).normal(size=(gains.SCHEDULE_ROWS, 5)))
    at = gains.schedule_knots(5)
    for b, r in enumerate(at):
        np.testing.assert_allclose(schedule.schedule_offsets(sched, jnp.asarray(r)), sched[:, b], rtol=0, atol=1e-15)
    r, t = 0.85, 0.7  # 70% of the way from the knot r = 0.5 to r = 1.0
    want = sched[:, 1] + (sched[:, 2] - sched[:, 1]) * (3 * t**2 - 2 * t**3)
    np.testing.assert_allclose(schedule.schedule_offsets(sched, jnp.asarray(r)), want, rtol=1e-14)
    np.testing.assert_allclose(schedule.schedule_offsets(sched, jnp.asarray(7.0)), sched[:, -1], rtol=0, atol=1e-15)
    slope = jax.jacfwd(schedule.schedule_offsets, argnums=1)
    for r in at[1:-1]:
        assert np.abs(np.asarray(slope(sched, jnp.asarray(r)))).max() < 1e-12


def test_a_schedule_keeps_every_euler_factor_inside_its_bound_and_zero_offsets_are_the_gains():
    """(S1) under offsets of ±30 (far past any tuner's step): every Γ_j σ dt in (0, 1); zero
    offsets give the unscheduled gains; equal offsets at every knot are a constant shift:
    σ e^c and Γ_j with logit(Γ_j σ dt) + c_j."""
    gain_set = gains.table_i(2)
    dt = CFG_DT
    for offset in (-30.0, 30.0):
        g = dataclasses.replace(gain_set, schedule=jnp.full((gains.SCHEDULE_ROWS, 4), offset))
        for r in (0.0, 0.8, 1.7, 5.0):
            s = schedule.scheduled_gains(g, jnp.asarray(r), dt)
            for f in ("gamma_d", "gamma_k"):
                rho = np.asarray(getattr(s, f)) * float(s.sigma) * dt
                assert np.all((rho > 0) & (rho < gains.EULER_BOUND)), (offset, r, f)
    zero = schedule.scheduled_gains(dataclasses.replace(gain_set, schedule=jnp.zeros((gains.SCHEDULE_ROWS, 3))), 1.2,
                                    dt)
    for f in ("sigma", "gamma_d", "gamma_k"):
        np.testing.assert_allclose(getattr(zero, f), getattr(gain_set, f), rtol=1e-13)
    c = np.random.default_rng(4).normal(size=gains.SCHEDULE_ROWS)
    shifted = schedule.scheduled_gains(dataclasses.replace(gain_set, schedule=jnp.asarray(np.tile(c[:, None], 3))),
                                       0.7, dt)
    sigma = float(gain_set.sigma) * np.exp(c[0])
    rho0 = np.asarray(gain_set.gamma_d) * float(gain_set.sigma) * dt
    rho = 1.0 / (1.0 + np.exp(-(np.log(rho0 / (1 - rho0)) + c[1:8])))
    np.testing.assert_allclose(shifted.sigma, sigma, rtol=1e-14)
    np.testing.assert_allclose(shifted.gamma_d, rho / (sigma * dt), rtol=1e-12)
    assert schedule.scheduled_gains(gain_set, 1.0, dt) is gain_set  # no schedule: the gains as they are


@pytest.mark.parametrize("ratio", [0.6, 1.3, 2.4])
def test_a_scheduled_tick_adapts_with_the_gains_at_its_saturation_ratio(tick, ratio):
    """The tick with a schedule equals the tick without one run with the gains
    `scheduled_gains` gives at the tick's own saturation ratio, and the NumPy baseline's tick
    with the same schedule (an independent evaluation of (S1, S2)); zero offsets are the
    unscheduled tick."""
    case, limits = _scheduled_case(70, ratio)
    meas, model, gain_set, state, ref = case
    lim = jnp.asarray(limits)
    tau, new, _ = tick(_cfg(), model, gain_set, state, meas, ref, True, lim)
    assert float(schedule.saturation_ratio(tau, lim)) == pytest.approx(ratio, rel=1e-12)
    at_ratio = dataclasses.replace(schedule.scheduled_gains(gain_set, jnp.asarray(ratio), CFG_DT),
                                   schedule=gains.no_schedule())
    tau_w, want, _ = tick(_cfg(), model, at_ratio, state, meas, ref, True, lim)
    np.testing.assert_array_equal(tau, tau_w)
    for f in ("e_int", "d_hat", "k_hat"):
        np.testing.assert_allclose(getattr(new, f), getattr(want, f), rtol=1e-12, atol=1e-14)
    _, unscheduled, _ = tick(_cfg(), model, dataclasses.replace(gain_set, schedule=gains.no_schedule()), state, meas,
                             ref, True, lim)
    assert np.abs(np.asarray(new.d_hat - unscheduled.d_hat)).max() > 1e-9  # the schedule acts
    _, new_np, _ = baseline.controller_tick(_cfg(), model, gain_set, state, meas, ref, True, limits)
    for a, b in zip(new_np, (new.e_int, new.d_hat, new.k_hat)):
        np.testing.assert_allclose(a, np.asarray(b), rtol=1e-9, atol=1e-12)
    flat = dataclasses.replace(gain_set, schedule=jnp.zeros_like(gain_set.schedule))
    _, same, _ = tick(_cfg(), model, flat, state, meas, ref, True, lim)
    for f in ("d_hat", "k_hat"):
        np.testing.assert_allclose(getattr(same, f), getattr(unscheduled, f), rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="gains with a schedule need torque_limit"):
        controller.controller_tick(_cfg(), model, gain_set, state, meas, ref, True)


def test_a_scheduled_gain_set_round_trips_through_its_json_and_bad_ones_are_refused(tmp_path):
    """The JSON form names the knots and each gain's offsets; a file without a schedule has
    none; each malformed schedule is refused naming what is wrong."""
    g = dataclasses.replace(gains.table_i(2), schedule=jnp.asarray(
        np.random.default_rng(5).normal(size=(gains.SCHEDULE_ROWS, 4))))
    path = tmp_path / "scheduled.json"
    gains.save_gains(g, path)
    form = json.loads(path.read_text())["schedule"]
    assert form["knots"] == gains.schedule_knots(4).tolist() and np.shape(form["gamma_k"]) == (7, 4)
    back = gains.load_gains(path, n_arms=2)
    np.testing.assert_array_equal(back.schedule, g.schedule)
    assert "schedule" not in gains.gains_to_dict(gains.table_i(2))
    assert gains.gains_from_dict(gains.gains_to_dict(gains.table_i(2))).schedule.shape == (gains.SCHEDULE_ROWS, 0)
    good = gains.gains_to_dict(g)
    bad = {
        r"an object with keys \['knots', 'sigma', 'gamma_d', 'gamma_k'\], got \['gamma_d', 'gamma_k', 'knots'\]": {k: v for k, v in good["schedule"].items() if k != "sigma"},
        r"knots must be B >= 2 saturation ratios evenly spread over \[0, 2\]": good["schedule"] | {"knots": [0, 1, 3, 4]},
        r"schedule.gamma_d must have shape \(7, 4\)": good["schedule"] | {"gamma_d": good["schedule"]["gamma_d"][:6]},
        r"schedule.sigma must have shape \(4,\)": good["schedule"] | {"sigma": [0.0, 1.0]},
        "schedule must be finite": good["schedule"] | {"sigma": [0.0, float("nan"), 0.0, 0.0]},
        "entries must be numbers": good["schedule"] | {"sigma": ["a", 0, 0, 0]},
        "must be an object": [[0.0]],
    }
    for message, bad_schedule in bad.items():
        with pytest.raises(ValueError, match=message):
            gains.gains_from_dict(good | {"schedule": bad_schedule})
    with pytest.raises(ValueError, match=r"gains.schedule must have shape \(15, B\) with B = 0"):
        gains.validate(dataclasses.replace(g, schedule=jnp.zeros((15, 1))))


# ------------------------------------------------------------------ gradients


@pytest.mark.parametrize("allocation,law", [("torque_weighted", "sigma"), ("pinv", "freeze"),
                                            ("pinv", "projection"), ("torque_weighted", "augmented"),
                                            ("torque_weighted", "yielding")])
def test_gradients_through_every_variant_match_central_differences(allocation, law):
    """d (τ_j + |d̂'|² + |K̂'|² + |ε'|²) / d log(gains) for every gain field and every offset
    of a gain schedule, in a saturated tick (the freeze factor strictly between 0 and 1; the
    projection active; the saturation ratio between two knots of the schedule)."""
    meas, model, gain_set, state, ref = _case(60, torque_scale=4.0)
    cfg = _cfg(allocation, law)
    if law == "yielding":  # halfway yielded, so that κ moves the torque
        state = dataclasses.replace(state, law_state=jnp.full(1, 0.5))
    limits = jnp.asarray(HEBI_LIMITS)
    tau0, _, _ = controller.controller_tick(cfg, model, gain_set, state, meas, ref, True, limits)
    ratio = 0.95 if law in ("freeze", "yielding") else 1.3  # freeze: inside the smooth step; else saturated, between knots
    limits = limits * float(schedule.saturation_ratio(tau0, limits)) / ratio
    offsets = np.random.default_rng(61).normal(scale=0.3, size=(gains.SCHEDULE_ROWS, 3))
    gain_set = dataclasses.replace(gain_set, schedule=jnp.asarray(offsets))
    gain_set = dataclasses.replace(gain_set, law={})  # the law's own numbers only, as a run gives them
    if law == "freeze":
        gain_set = _with(gain_set, r_on=0.9)
    if law == "projection":
        gain_set = _with(gain_set, d_max=jnp.linalg.norm(state.d_hat) * 1.01, k_max=jnp.linalg.norm(state.k_hat) * 1.01,
                         proj_tol=0.1)
    if law == "yielding":
        gain_set = _with(gain_set, r_on=0.9, yield_time=0.3, yield_floor=0.3)
    log_gains = gains.to_log(gain_set)

    def score(lg, j):
        tau, new, diag = controller.controller_tick(cfg, model, gains.from_log(lg), state, meas, ref, True, limits)
        return tau[j] + new.d_hat @ new.d_hat + jnp.sum(new.k_hat ** 2) + 1e3 * jnp.sum(new.law_state ** 2)

    grad = jax.jit(jax.grad(score), static_argnums=1)
    f = jax.jit(score, static_argnums=1)
    checked = 0
    for j in (0, 4):
        g = grad(log_gains, j)
        for field in gains.FIELDS + tuple(log_gains.law):  # the array fields, then the law's numbers
            value = getattr(log_gains, field) if field in gains.FIELDS else log_gains.law[field]
            for k in ([()] if value.ndim == 0 else (0, value.shape[0] - 1) if value.ndim == 1
                      else np.ndindex(value.shape)):
                bump = lambda e: _bump_log(log_gains, field, k, e)  # noqa: E731
                fd = (f(bump(FD_EPS_VARIANTS), j) - f(bump(-FD_EPS_VARIANTS), j)) / (2 * FD_EPS_VARIANTS)
                got = (getattr(g, field) if field in gains.FIELDS else g.law[field])[k]
                assert np.isfinite(got)
                np.testing.assert_allclose(got, fd, rtol=FD_TOL, atol=FD_TOL * max(1.0, abs(float(fd))),
                                           err_msg=f"{allocation}/{law}: d score[{j}] / d {field}[{k}]")
                checked += abs(float(fd)) > 1e-8
    assert checked > 10
    knot = int(ratio * (offsets.shape[1] - 1) / gains.SCHEDULE_R_MAX)  # the knots either side of r move the laws
    assert np.all(np.abs(np.asarray(grad(log_gains, 0).schedule)[:, [knot, knot + 1]]).max(axis=0) > 1e-9)
    if law in ("freeze", "projection", "yielding"):
        law_fields = [n.name for n in laws.get(law).numbers]
        assert any(abs(float(np.asarray(grad(log_gains, 0).law[f]))) > 1e-9 for f in law_fields)


def _bump_log(log_gains, field, k, e):
    """`log_gains` with entry k of `field` (an array field or a law's number) moved by e."""
    if field in gains.FIELDS:
        return dataclasses.replace(log_gains, **{field: getattr(log_gains, field).at[k].add(e)})
    return dataclasses.replace(log_gains, law={**log_gains.law, field: log_gains.law[field] + e})


# ------------------------------------------------------------------ settings


def test_unknown_variants_and_missing_limits_are_refused():
    with pytest.raises(ValueError, match=r"allocation \(--allocation\) must be one of \['pinv', 'torque_weighted'\]"):
        controller.ControllerConfig(allocation="weighted")
    with pytest.raises(ValueError, match=r"law \(--law\) must be one of"):
        controller.ControllerConfig(law="clamp")
    meas, model, gain_set, state, ref = _case(0)
    for cfg in (_cfg("torque_weighted"), _cfg("pinv", "freeze"), _cfg("pinv", "augmented")):
        with pytest.raises(ValueError, match="needs torque_limit"):
            controller.controller_tick(cfg, model, gain_set, state, meas, ref)
    controller.controller_tick(_cfg("pinv", "projection"), model, gain_set, state, meas, ref)  # reads no limit


@pytest.mark.parametrize("field,value,message", [
    ("r_on", 1.0, r"r_on \(--r-on\) must be in \[0, 1\)"), ("r_on", -0.1, r"r_on \(--r-on\) must be in \[0, 1\)"),
    ("proj_tol", 0.0, r"proj_tol \(--proj-tol\) must be in \(0, 1\)"),
    ("proj_tol", 1.0, r"proj_tol \(--proj-tol\) must be in \(0, 1\)"),
    ("d_max", 0.0, r"d_max \(--d-max\) must be in \(0, inf\)"),
    ("k_max", -1.0, r"k_max \(--k-max\) must be in \(0, inf\)")])
def test_bad_remedy_numbers_are_refused_naming_the_field(field, value, message):
    values = gains.gains_to_dict(gains.table_i(2)) | {field: value}
    with pytest.raises(ValueError, match=message):
        gains.gains_from_dict(values)


def test_a_gains_file_of_the_paper_fields_alone_gets_the_remedies_defaults():
    values = {f: v for f, v in gains.gains_to_dict(gains.table_i(2)).items() if f in gains.PAPER_FIELDS}
    g = gains.gains_from_dict(values)
    assert g.law == {}
    for name in laws.names():  # each law then runs with its defaults
        law = laws.get(name)
        assert {k: float(v) for k, v in law.complete(g).law.items()} == {n.name: n.default for n in law.numbers}
    back = gains.from_log(gains.to_log(g))
    for f in gains.FIELDS:
        np.testing.assert_allclose(getattr(back, f), getattr(g, f), rtol=1e-14)


# ------------------------------------------------------------------ the unsaturated reference, the tuner's space


def test_effort_scale_raises_the_limits_the_plant_clips_to():
    """`scene.scale_effort_limits`: MuJoCo clips a 5 N m wrist command to 2.5 N m on the HEBI
    arm and passes it with the limits x10; the index's limits (what the controller reads)
    follow, and the caller's model is left alone."""
    import mujoco

    from coopjax import scene

    model, index = scene.load_scene()
    wrist = index.arm_actuators[0][3]

    def applied(m):
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, index.grasp_key)
        d.ctrl[wrist] = 5.0
        mujoco.mj_forward(m, d)
        return float(d.actuator_force[wrist])

    scaled, scaled_index = scene.scale_effort_limits(model, index, 10.0)
    assert applied(model) == pytest.approx(2.5) and applied(scaled) == pytest.approx(5.0)
    np.testing.assert_allclose(np.concatenate(scaled_index.torque_limit), 10 * np.concatenate(index.torque_limit))
    assert float(model.actuator_ctrlrange[wrist, 1]) == 2.5
    assert scene.scale_effort_limits(model, index, 1.0) == (model, index)
    assert scene.check_effort_scale(scene.MAX_EFFORT_SCALE) == 100.0
    for bad in (0.0, -1.0, float("inf"), float("nan"), True, 100.5, 1e308):
        with pytest.raises(ValueError, match=r"effort_scale \(--effort-scale\) must be a number in \(0, 100\]"):
            scene.check_effort_scale(bad)


def test_the_tuner_tunes_the_numbers_of_the_law_in_use():
    """`GainSpace(law=...)`: the remedies' numbers are coordinates only where the law reads
    them; r_on and ε stay in (0, 1) and the bounds positive under any step."""
    from coopjax import tuning

    base = gains.table_i(2)
    base = dataclasses.replace(base, sigma=jnp.asarray(500.0))
    numbers = set(laws.all_numbers())
    assert not numbers & set(tuning.GainSpace(base, CFG_DT, tie=True).fields)
    tied = tuning.GainSpace(base, CFG_DT, tie=True)
    assert tuning.GainSpace(base, CFG_DT, tie=True, law="freeze").size == tied.size + 1
    space = tuning.GainSpace(base, CFG_DT, tie=True, law="projection")
    assert {n.name for n in laws.get("projection").numbers} <= set(space.fields)
    for step in (-20.0, 20.0):  # e^20: far past any optimizer step; the logistic keeps float64's margin
        theta = {f: jnp.full_like(v, step) for f, v in space.initial().items()}
        g = space.gains(theta).law
        assert 0 < float(g["proj_tol"]) < 1 and float(g["d_max"]) > 0 and float(g["k_max"]) > 0
    g0 = space.gains(space.initial())
    for f in gains.FIELDS:
        np.testing.assert_allclose(getattr(g0, f), getattr(base, f), rtol=1e-12)
    freeze_space = tuning.GainSpace(base, CFG_DT, tie=True, law="freeze", fixed=gains.PAPER_FIELDS)
    assert freeze_space.fields == ("r_on",)
    with pytest.raises(ValueError, match=r"law \(--law\) must be one of"):
        tuning.GainSpace(base, CFG_DT, law="clamp")


def test_the_tuner_tunes_a_schedule_from_zero_offsets():
    """`coopjax tune --schedule B`: B knots of zero offsets added to the initial gains (the
    same gains at θ = 0), 3B tuned numbers tied (σ, Γ_d, Γ_K per knot), 15B untied (126 with
    the 51 at B = 5); a tied step moves every joint of a gain alike; config.json's n_params."""
    from coopjax import tuning

    space = tuning.gain_space(tuning.TuneConfig(schedule=5, tie=False), CFG_DT, jnp.float64)
    assert space.size == 126 and "a gain schedule of 5 knots" in space.describe()
    tied = tuning.gain_space(tuning.TuneConfig(schedule=5), CFG_DT, jnp.float64)
    assert tied.size == 12 + 15 and tied.initial()["schedule"].shape == (15,)
    np.testing.assert_array_equal(tied.gains(tied.initial()).schedule, np.zeros((gains.SCHEDULE_ROWS, 5)))
    theta = tied.initial() | {"schedule": jnp.arange(15.0)}
    sched = np.asarray(tied.gains(theta).schedule)
    np.testing.assert_array_equal(sched[0], np.arange(5.0))
    np.testing.assert_array_equal(sched[1:8], np.tile(np.arange(5.0, 10.0), (7, 1)))
    np.testing.assert_array_equal(sched[8:], np.tile(np.arange(10.0, 15.0), (7, 1)))
    assert tuning.gain_space(tuning.TuneConfig(schedule=5, fixed=("schedule",)), CFG_DT, jnp.float64).size == 12
    with pytest.raises(ValueError, match=r"schedule \(--schedule\) must be 0 \(no schedule\) or an integer >= 2"):
        tuning.TuneConfig(schedule=1)
    with pytest.raises(ValueError, match="the initial gains have a schedule of 5 knots; --schedule 3 asks for 3"):
        gains.with_schedule(space.base, 3)
