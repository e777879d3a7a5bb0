"""The tuner: the tuned variable, the objective, the gradients, the stability
margin, resuming and bad input.  float64 on the CPU; every engine here runs programs of
GROUP people and chunks of CHUNK ticks, so the compiled chunk programs are shared."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coopjax import controllers
from coopjax import experiments
from coopjax import gains
from coopjax import montecarlo
from coopjax import tuning
from coopjax.objective import Objective

GROUP = 2         # people per compiled program (reverse mode; forward mode: `tuning.CPU_JVP_GROUP`)
CHUNK = 10        # ticks per compiled chunk
HORIZON = 20      # ticks (0.2 s) of the gradient tests
FD_EPS = 1e-5     # central differences in θ
FD_RTOL = 1e-4    # the loss is smooth at these θ; measured agreement ~1e-7


@pytest.fixture(scope="module")
def setup():
    return experiments.paper_setup()


@pytest.fixture(scope="module")
def space():
    return tuning.GainSpace(controllers.gain_sets()["sigma_500"], 0.01, tie=True)


@pytest.fixture(scope="module")
def people():
    """Two sampled people who hold the load, one assisting and one disturbing; a shake makes
    the short horizon informative."""
    p = montecarlo.sample_scenarios(5, GROUP)
    h = dataclasses.replace(p.human, holds=jnp.ones(GROUP, bool), shake_force=jnp.full(GROUP, 20.0),
                            shake_frequency=jnp.full(GROUP, 5.0))
    return dataclasses.replace(p, human=h)


@pytest.fixture(scope="module")
def engines(setup, space):
    return {m: tuning.Engine(setup, space, Objective(), chunk_ticks=CHUNK, mode=m,
                             group=GROUP if m == "reverse" else None)
            for m in tuning.MODES}


def _bump(theta, field, i, eps):
    return {k: v.at[i].add(eps) if k == field else v for k, v in theta.items()}


# ------------------------------------------------------------------ the tuned variable


def test_gain_space_starts_at_the_initial_gains_and_keeps_every_euler_factor_bounded(space):
    base = controllers.gain_sets()["sigma_500"]
    g0 = space.gains(space.initial())
    for f in gains.FIELDS:
        np.testing.assert_allclose(getattr(g0, f), getattr(base, f), rtol=1e-12)
    assert space.size == 12 and tuning.GainSpace(base, 0.01).size == 51
    fixed = tuning.GainSpace(base, 0.01, fixed=("gamma1", "sigma"))
    assert set(fixed.initial()) == {"gamma2", "gamma3", "gamma_d", "gamma_k"} and fixed.size == 51 - 13
    rng = np.random.default_rng(0)
    for scale in (1.0, 10.0, 60.0):  # any θ, however far: positive gains, factors inside the bound
        theta = {k: jnp.asarray(rng.normal(scale=scale, size=v.shape)) for k, v in space.initial().items()}
        g = space.gains(theta)
        assert all(np.all(np.asarray(getattr(g, f)) > 0) for f in gains.FIELDS)
        for f in tuning.ADAPTIVE_FIELDS:
            rho = np.asarray(getattr(g, f)) * float(g.sigma) * 0.01
            assert np.all(rho < tuning.EULER_BOUND), (scale, f, rho)
    with pytest.raises(ValueError, match=r"gains.gamma_d x sigma x dt = 3 must be < 1"):
        tuning.GainSpace(dataclasses.replace(base, gamma_d=jnp.full(7, 0.6)), 0.01)
    with pytest.raises(ValueError, match=r"fixed \(--fixed\) names unknown field"):
        tuning.GainSpace(base, 0.01, fixed=("gamma9",))


# ------------------------------------------------------------------ the objective


def test_the_objective_rises_as_a_person_pushes_the_loop_towards_divergence(setup, space, engines):
    """The same person pushing ever harder at 0.05 s: every scenario is counted, the loss
    rises with the push while the run stays bounded (the barrier and the errors), and the
    pushes that diverge the run score exactly the bound, which no bounded run exceeds."""
    forces = np.array([0.0, 60.0, 120.0, 5000.0])  # 150 N already diverges within the 0.2 s
    p = montecarlo.sample_scenarios(2, len(forces))
    one = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a[0], a.shape), p)
    h = dataclasses.replace(one.human, holds=jnp.ones(len(forces), bool), pulse_times=jnp.full((len(forces), 2), 0.05),
                            pulse_width=jnp.full(len(forces), 0.3), pulse_forces=jnp.stack([forces, forces], 1),
                            assist_gain=jnp.zeros(len(forces)), shake_force=jnp.zeros(len(forces)))
    pushed = dataclasses.replace(one, human=h)
    res = engines["reverse"].value_and_grad(space.initial(), pushed, HORIZON, grad=False)
    bound = Objective().bound_score(setup.config.max_error)
    print(f"\nloss per push {forces.tolist()} N: {res.losses.round(4).tolist()}, diverged {res.diverged.tolist()}")
    assert res.diverged.tolist() == [False, False, False, True]
    assert np.all(np.diff(res.losses) > 0)
    assert res.terms["barrier_p"][1] == 0.0 < res.terms["barrier_p"][2]  # the barrier acts before the bound
    assert res.losses[-1] == pytest.approx(bound) and np.all(res.losses[:-1] < bound)
    assert res.loss == pytest.approx(res.losses.mean())
    cvar = dataclasses.replace(Objective(), aggregate="cvar", alpha=0.5).aggregate_loss(jnp.asarray(res.losses))
    assert float(cvar) == pytest.approx(res.losses[2:].mean())


def test_the_barrier_is_zero_below_its_onset_and_one_at_the_bound():
    o = Objective()
    r = jnp.asarray([0.0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(o.barrier(r), [0.0, 0.0, (0.25 / 0.75) ** 2, 1.0], rtol=1e-12)
    with pytest.raises(ValueError, match=r"objective \(--objective\) must be one of"):
        Objective(aggregate="median")
    with pytest.raises(ValueError, match=r"alpha \(--alpha\) must be in \(0, 1\]"):
        Objective(alpha=1.5)


# ------------------------------------------------------------------ gradients


@pytest.fixture(scope="module")
def reverse(engines, space, people):
    return engines["reverse"].value_and_grad(space.initial(), people, HORIZON)


def test_reverse_gradient_matches_central_differences(engines, space, people, reverse):
    theta = space.initial()
    assert not reverse.diverged.any() and np.isfinite(reverse.loss)
    for field, i in (("gamma1", 1), ("gamma2", 0), ("gamma3", 2), ("gamma_d", 0), ("gamma_k", 0), ("sigma", 0)):
        plus = engines["reverse"].value_and_grad(_bump(theta, field, i, FD_EPS), people, HORIZON, grad=False).loss
        minus = engines["reverse"].value_and_grad(_bump(theta, field, i, -FD_EPS), people, HORIZON, grad=False).loss
        fd = (plus - minus) / (2 * FD_EPS)
        g = float(reverse.grad[field][i])
        print(f"\nd loss / d θ[{field}][{i}]: reverse {g:+.8e}, central difference {fd:+.8e}")
        assert abs(g - fd) <= FD_RTOL * max(abs(fd), 1e-6 * reverse.loss)


def test_forward_mode_equals_reverse_mode_and_windows_truncate_both_alike(engines, space, people, reverse):
    theta = space.initial()
    assert engines["forward"].group == tuning.CPU_JVP_GROUP == 1  # one person per JVP program on the CPU
    fwd = engines["forward"].value_and_grad(theta, people, HORIZON)
    assert fwd.loss == pytest.approx(reverse.loss, rel=1e-12)  # another program: round-off apart
    for k in theta:
        np.testing.assert_allclose(fwd.grad[k], reverse.grad[k], rtol=1e-8, atol=1e-12 * reverse.grad_norm)
    w_rev = engines["reverse"].value_and_grad(theta, people, HORIZON, window_ticks=CHUNK)
    w_fwd = engines["forward"].value_and_grad(theta, people, HORIZON, window_ticks=CHUNK)
    assert w_rev.loss == reverse.loss  # the windows change the gradient, not the value
    for k in theta:
        np.testing.assert_allclose(w_fwd.grad[k], w_rev.grad[k], rtol=1e-8, atol=1e-12 * w_rev.grad_norm)
    assert any(not np.allclose(w_rev.grad[k], reverse.grad[k]) for k in theta)
    with pytest.raises(ValueError, match=r"window \(--window\) must be a positive multiple"):
        engines["reverse"].value_and_grad(theta, people, HORIZON, window_ticks=7)
    with pytest.raises(ValueError, match=r"horizon \(--horizon\) must be within"):
        engines["reverse"].value_and_grad(theta, people, 10**6)


def test_a_person_who_diverges_adds_nothing_to_the_gradient_and_no_nan(engines, space, people):
    """A diverged person is scored at the constant bound, so the batch gradient of
    [p, that person] is exactly half that of [p, p], in both modes, and finite, even where
    that person's own derivative is not.  Here the person's push turns NaN at 0.02 s (in
    float64 the stand-in for a float32 step from the divergence bound overflowing, as on the
    GPU): its raw share of the gradient is NaN (0 · NaN), which a shared θ cotangent summed
    into every entry before the per-person rows."""
    theta = space.initial()
    p0 = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a[0], a.shape), people)
    h = p0.human
    burst = jnp.array([0.0, jnp.nan])
    wild = dataclasses.replace(p0, human=dataclasses.replace(
        h, pulse_times=jnp.full((GROUP, 2), 0.02), pulse_width=jnp.full(GROUP, 0.3),
        pulse_forces=jnp.stack([burst, burst], 1)))
    calm = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a[0], a.shape), wild)
    for mode, engine in engines.items():
        pair = engine.value_and_grad(theta, calm, HORIZON)
        mixed = engine.value_and_grad(theta, wild, HORIZON)
        print(f"\n{mode}: diverged {mixed.diverged.tolist()}, share norms {mixed.person_norms.tolist()}")
        assert mixed.diverged.tolist() == [False, True] and not pair.diverged.any()
        assert not mixed.nonfinite.any() and mixed.person_norms[1] == 0.0
        for k in theta:
            assert np.all(np.isfinite(mixed.grad[k]))
            np.testing.assert_allclose(mixed.grad[k], 0.5 * pair.grad[k], rtol=1e-9, atol=1e-14 * pair.grad_norm)


def test_a_diverged_person_scored_by_its_approach_adds_the_gradient_of_its_bounded_ticks(setup, space, engines):
    """Objective(diverged="approach"): a person pushed until the loop diverges (5000 N at
    0.05 s) scores ℓ_bound plus its barrier over the ticks before it diverged, and its share
    of the gradient is that score's gradient (central differences), where the constant score
    gives it none; a bounded person (120 N) scores and shares exactly as before."""
    forces = np.array([120.0, 5000.0])
    one = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a[0], a.shape), montecarlo.sample_scenarios(2, GROUP))
    h = dataclasses.replace(one.human, holds=jnp.ones(GROUP, bool), pulse_times=jnp.full((GROUP, 2), 0.05),
                            pulse_width=jnp.full(GROUP, 0.3), pulse_forces=jnp.stack([forces, forces], 1),
                            assist_gain=jnp.zeros(GROUP), shake_force=jnp.zeros(GROUP))
    pushed = dataclasses.replace(one, human=h)
    approach = tuning.Engine(setup, space, Objective(diverged="approach"), chunk_ticks=CHUNK, group=GROUP)
    theta = space.initial()
    old = engines["reverse"].value_and_grad(theta, pushed, HORIZON)
    new = approach.value_and_grad(theta, pushed, HORIZON)
    bound = Objective().bound_score(setup.config.max_error)
    print(f"\nlosses constant {old.losses.tolist()}, approach {new.losses.tolist()}; "
          f"share norms constant {old.person_norms.tolist()}, approach {new.person_norms.tolist()}")
    assert old.diverged.tolist() == new.diverged.tolist() == [False, True]
    assert new.losses[0] == old.losses[0] and old.losses[1] == pytest.approx(bound)
    assert bound < new.losses[1] <= bound + Objective().divergence
    np.testing.assert_array_equal(new.shares[0], old.shares[0])
    assert old.person_norms[1] == 0.0 < new.person_norms[1] and not new.nonfinite.any()
    # the diverged person's share against central differences of its score (a batch of it twice)
    twice = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a[1], a.shape), pushed)
    both = approach.value_and_grad(theta, twice, HORIZON)
    for field, i in (("gamma2", 0), ("gamma_d", 0)):
        plus = approach.value_and_grad(_bump(theta, field, i, FD_EPS), twice, HORIZON, grad=False)
        minus = approach.value_and_grad(_bump(theta, field, i, -FD_EPS), twice, HORIZON, grad=False)
        assert plus.diverged.all() and minus.diverged.all()
        fd = (plus.loss - minus.loss) / (2 * FD_EPS)
        g = float(both.grad[field][i])
        print(f"d ℓ_diverged / d θ[{field}][{i}]: reverse {g:+.6e}, central difference {fd:+.6e}")
        assert abs(g - fd) <= FD_RTOL * max(abs(fd), 1e-6 * both.loss)
    with pytest.raises(ValueError, match=r"diverged_score \(--diverged-score\) must be one of"):
        Objective(diverged="zero")


def test_the_windup_precursor_adds_the_wrench_estimates_rms_error_and_its_gradient(setup, space, engines, people,
                                                                                    reverse):
    """Objective(windup=w): the chunk's term is Σ_t |f̂_H - f_H|² of its records; each
    person's ℓ_i gains w RMS_t |f̂_H - f_H|, on the programs of the plain objective; the
    reverse-mode gradient of the new loss matches central differences."""
    from coopjax import rollout

    rng = np.random.default_rng(0)
    f_hat, f = rng.normal(size=(2, 3, 4, 6))
    zeros = np.zeros((3, 4, 12))
    records = rollout.TickRecord(x=zeros, x_ref=zeros, tau=zeros, saturation=np.zeros((3, 4)), f_hat_h=f_hat, f_h=f,
                                 weld=np.zeros((3, 4, 3, 2)), lyapunov=np.zeros((3, 4, 3)), ok=np.ones((3, 4), bool),
                                 fallback=np.zeros((3, 4), bool))
    terms = Objective().chunk_terms(records, jnp.arange(4) * 0.01, 0.0, 1.0)
    np.testing.assert_allclose(terms["wrench_error_sq"], np.sum((f_hat - f) ** 2, (1, 2)), rtol=1e-14)
    w = 0.05
    engine = tuning.Engine(setup, space, Objective(windup=w), chunk_ticks=CHUNK, group=GROUP)
    theta = space.initial()
    res = engine.value_and_grad(theta, people, HORIZON)
    rms = np.sqrt(res.terms["wrench_error_sq"] / HORIZON)
    assert np.all(rms > 1.0)  # the estimate starts at its prior, far from the shaking person's wrench
    np.testing.assert_allclose(res.losses - reverse.losses, w * rms, rtol=1e-9)
    for field, i in (("gamma_d", 0), ("sigma", 0)):
        plus = engine.value_and_grad(_bump(theta, field, i, FD_EPS), people, HORIZON, grad=False).loss
        minus = engine.value_and_grad(_bump(theta, field, i, -FD_EPS), people, HORIZON, grad=False).loss
        fd = (plus - minus) / (2 * FD_EPS)
        assert abs(float(res.grad[field][i]) - fd) <= FD_RTOL * max(abs(fd), 1e-6 * res.loss)
    assert abs(float(res.grad["gamma_d"][0]) - float(reverse.grad["gamma_d"][0])) > 1e-8  # the term acts
    with pytest.raises(ValueError, match="Objective.windup weight must be >= 0"):
        Objective(windup=-1.0)


def test_person_shares_are_masked_excluded_and_clipped():
    shares = np.array([[1.0, 0.0], [0.0, 2.0], [np.nan, 1.0], [3.0, 4.0], [np.inf, 0.0], [300.0, 400.0]])
    diverged = np.array([False, False, False, False, True, False])
    total, norms, nonfinite = tuning.combine_person_gradients(shares, diverged)
    assert nonfinite.tolist() == [False, False, True, False, False, False]  # the diverged one is not counted
    np.testing.assert_allclose(norms, [1.0, 2.0, 0.0, 5.0, 0.0, 500.0])
    np.testing.assert_allclose(total, [304.0, 406.0])
    clipped, _, _ = tuning.combine_person_gradients(shares, diverged, person_clip=2.0)  # bound 2 x median(1, 2, 5, 500)
    np.testing.assert_allclose(clipped, [1.0 + 3.0 + 4.2, 2.0 + 4.0 + 5.6])
    with pytest.raises(ValueError, match=r"person_clip \(--person-clip\) must be a positive number"):
        tuning.Search(person_clip=0.0)


def test_per_person_theta_rows_score_each_row_with_its_own_gains(engines, space, people):
    """A population in one program: row i runs with its own θ_i, as θ_i alone would."""
    theta = space.initial()
    other = {k: v + 0.3 for k, v in theta.items()}
    rows = {k: jnp.stack([theta[k], other[k]]) for k in theta}
    p0 = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a[0], a.shape), people)
    engine = engines["reverse"]
    both = engine.value_and_grad(rows, p0, HORIZON, grad=False, per_person=True)
    for i, th in enumerate((theta, other)):
        assert both.losses[i] == pytest.approx(engine.value_and_grad(th, p0, HORIZON, grad=False).losses[0], rel=1e-12)
    assert both.losses[0] != both.losses[1]
    with pytest.raises(ValueError, match="values only"):
        engine.value_and_grad(rows, p0, HORIZON, per_person=True)


# ------------------------------------------------------------------ the estimators


def test_the_zeroth_order_estimate_of_a_smooth_function_matches_its_gradient_within_its_standard_error():
    """f(x) = Σ a_j log cosh(x_j) + x'Ax/2 at a point: the antithetic estimate with a small
    scale is within 4 standard errors of ∇f in every coordinate, and V0 is the sum of the
    coordinates' squared standard errors."""
    rng = np.random.default_rng(3)
    a, m = rng.uniform(0.5, 2.0, 5), rng.normal(size=(5, 5))
    quad = m @ m.T
    f = lambda x: np.sum(a * np.log(np.cosh(x)), -1) + 0.5 * np.einsum("...i,ij,...j->...", x, quad, x)  # noqa: E731
    x0 = rng.normal(size=5)
    true = a * np.tanh(x0) + quad @ x0
    scale, pairs = 1e-3, 4000
    u = tuning.estimators.directions(11, pairs, 5)
    g0, v0 = tuning.estimators.zeroth_order(f(x0 + scale * u), f(x0 - scale * u), u, scale)
    samples = ((f(x0 + scale * u) - f(x0 - scale * u)) / (2 * scale))[:, None] * u
    se = samples.std(0, ddof=1) / np.sqrt(pairs)
    print(f"\nzeroth-order {np.round(g0, 3)}, true {np.round(true, 3)}, standard error {np.round(se, 3)}")
    assert np.all(np.abs(g0 - true) <= 4 * se)
    assert v0 == pytest.approx(np.sum(se ** 2), rel=1e-12)


def test_the_blend_weight_trusts_agreeing_estimates_by_their_variances_and_cuts_a_disagreeing_one():
    g0 = np.array([1.0, 0.0])
    near = np.array([1.1, 0.0])  # |ĝ1 - ĝ0| = 0.1 < 3 σ0
    assert tuning.estimators.blend_weight(near, 0.04, g0, 0.01) == pytest.approx(0.01 / 0.05)
    far = np.array([21.0, 0.0])  # 20 apart: α = 3 · 0.1 / 20
    assert tuning.estimators.blend_weight(far, 0.04, g0, 0.01) == pytest.approx(3 * 0.1 / 20)
    np.testing.assert_allclose(tuning.estimators.blend(far, g0, 0.25), 0.25 * far + 0.75 * g0)
    with pytest.raises(ValueError, match=r"estimator \(--estimator\) must be one of"):
        tuning.estimators.check_settings("second", 8, 0.05)
    with pytest.raises(ValueError, match=r"zo_pairs \(--zo-pairs\) must be an integer >= 2"):
        tuning.estimators.check_settings("zeroth", 1, 0.05)
    with pytest.raises(ValueError, match=r"zo_scale \(--zo-scale\) must be a positive number"):
        tuning.estimators.check_settings("blend", 8, 0.0)


def test_the_blend_is_the_first_order_gradient_at_alpha_1_and_the_zeroth_order_one_at_alpha_0(engines, space,
                                                                                              people, reverse):
    theta = space.initial()
    engine = engines["reverse"]
    one = tuning.estimate(engine, theta, people, HORIZON, "blend", pairs=2, scale=0.05, seed=4, alpha=1.0)
    zero = tuning.estimate(engine, theta, people, HORIZON, "blend", pairs=2, scale=0.05, seed=4, alpha=0.0)
    zeroth = tuning.estimate(engine, theta, people, HORIZON, "zeroth", pairs=2, scale=0.05, seed=4)
    first = tuning.estimate(engine, theta, people, HORIZON, "first")
    free = tuning.estimate(engine, theta, people, HORIZON, "blend", pairs=2, scale=0.05, seed=4)
    print(f"\nblend α {free.alpha:.3f} (V1 {free.first_var:.3g}, V0 {free.zeroth_var:.3g}, gap {free.gap:.3g})")
    for k in theta:
        np.testing.assert_allclose(one.grad[k], reverse.grad[k], rtol=1e-12, atol=0)
        np.testing.assert_allclose(first.grad[k], reverse.grad[k], rtol=1e-12, atol=0)
        np.testing.assert_allclose(zero.grad[k], zeroth.grad[k], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(free.grad[k], free.alpha * reverse.grad[k] + (1 - free.alpha) * zeroth.grad[k],
                                   rtol=1e-9, atol=1e-12)
    assert zeroth.loss == pytest.approx(reverse.loss, rel=1e-12) and zeroth.alpha == 0.0 and first.alpha == 1.0
    assert 0.0 <= free.alpha <= 1.0 and zeroth.rows == (2 * 2 + 1) * GROUP and free.rows == (2 * 2 + 1) * GROUP
    assert any(np.any(zeroth.grad[k] != 0) for k in theta)


# ------------------------------------------------------------------ the stability margin


def test_a_programs_xla_options_are_read_from_its_variable_and_bad_ones_refused(monkeypatch):
    """`COOPJAX_XLA_OPTIONS_<PROGRAM>`: XLA_FLAGS' form (a leading --, commas or spaces) into
    the dict `jax.jit(compiler_options=...)` takes, a list value (the HLO passes to leave
    out) whole; none set gives None (XLA_FLAGS alone); a pair without its value is refused
    naming the variable."""
    from coopjax.tuning import programs

    monkeypatch.setenv("COOPJAX_XLA_OPTIONS_CHUNK_VJP",
                       "--xla_backend_optimization_level=0, xla_llvm_disable_expensive_passes=true")
    assert programs.compiler_options("chunk_vjp") == {"xla_backend_optimization_level": "0",
                                                      "xla_llvm_disable_expensive_passes": "true"}
    monkeypatch.setenv("COOPJAX_XLA_OPTIONS_CHUNK_VJP",
                       "xla_disable_hlo_passes=simplify-while-loops,while-loop-constant-sinking,"
                       "xla_backend_optimization_level=0")  # a list value keeps its commas
    assert programs.compiler_options("chunk_vjp") == {
        "xla_disable_hlo_passes": "simplify-while-loops,while-loop-constant-sinking",
        "xla_backend_optimization_level": "0"}
    monkeypatch.delenv("COOPJAX_XLA_OPTIONS_CHUNK_VJP")
    assert programs.compiler_options("chunk_vjp") is None
    monkeypatch.setenv("COOPJAX_XLA_OPTIONS_CHUNK_VJP", "xla_backend_optimization_level")
    with pytest.raises(ValueError, match="COOPJAX_XLA_OPTIONS_CHUNK_VJP: 'xla_backend_optimization_level' is not"):
        programs.compiler_options("chunk_vjp")


def test_stability_margin_of_a_stable_and_an_unstable_gain_set(setup):
    """σ = 500 (Euler factors Γσ dt = 0.75) is locally stable at the grasp equilibrium;
    Γ_d σ dt = 3 makes the Euler step of the d̂ leakage unstable (factor 1 - 3 = -2)."""
    person = montecarlo.sample_scenarios(5, 1)
    stable = controllers.gain_sets()["sigma_500"]
    unstable = dataclasses.replace(stable, gamma_d=jnp.full(7, 0.6))
    (rho_stable,), (rho_unstable,) = (tuning.margins(setup, g, person) for g in (stable, unstable))
    print(f"\nstability margin: sigma_500 {rho_stable:.5f}, Γ_d σ dt = 3: {rho_unstable:.5f}")
    assert rho_stable < 1.0 < rho_unstable
    assert Objective(margin=1.0).margin_penalty(jnp.asarray(rho_stable)) == 0.0


# ------------------------------------------------------------------ the run: resume, outputs, bad input


def _config(**kw):
    base = dict(init="sigma_500", batch=GROUP, steps=4, horizon=HORIZON * 0.01, chunk=CHUNK * 0.01, val_every=2,
                val_n=GROUP, val_horizon=HORIZON * 0.01, lr=0.05, warmup=1, group=GROUP)
    return tuning.TuneConfig.from_flat(**(base | kw))


def test_a_killed_and_resumed_run_equals_the_uninterrupted_run(tmp_path):
    config = _config()
    whole = tuning.tune(config, tmp_path / "whole", progress=False)
    tuning.tune(config, tmp_path / "split", progress=False, stop_after=2)  # as if killed after two steps
    half = json.loads(bytes(np.load(tmp_path / "split" / tuning.CHECKPOINT)["meta"]).decode())
    assert half["step"] == 2 and not (tmp_path / "split" / "gains.json").exists()
    resumed = tuning.tune(config, tmp_path / "split", resume=True, progress=False)
    assert resumed.step == whole.step == config.steps + 1
    for k in whole.theta:
        np.testing.assert_array_equal(resumed.theta[k], whole.theta[k])
        np.testing.assert_array_equal(resumed.best_theta[k], whole.best_theta[k])
    drop = lambda h: [{k: v for k, v in r.items() if k not in ("wall_s", "compile_s")} for r in h]  # noqa: E731
    assert drop(resumed.history) == drop(whole.history)
    for name in ("gains.json", "history.csv", "learning_curve.png", "summary.md", "config.json"):
        assert (tmp_path / "whole" / name).stat().st_size > 0, name
    assert (tmp_path / "whole" / "gains.json").read_text() == (tmp_path / "split" / "gains.json").read_text()
    best = gains.load_gains(tmp_path / "whole" / "gains.json", n_arms=2)
    # a tuned controller is one file: the gains record the allocation and the law they were tuned for
    assert gains.load_controller(tmp_path / "whole" / "gains.json") == {"allocation": "pinv", "law": "sigma"}
    assert all(np.all(np.isfinite(np.asarray(getattr(best, f)))) for f in gains.FIELDS)
    losses = [r["loss"] for r in whole.history if r["loss"] is not None]
    assert len(losses) == config.steps and all(np.isfinite(losses))
    # the losses committed before the controller's stages became plug-ins (`tests/reference/make.py`)
    committed = json.loads((Path(__file__).parent / "reference" / "tune_losses.json").read_text())
    np.testing.assert_allclose(losses, committed, rtol=1e-9, atol=0)
    with pytest.raises(ValueError, match="holds a tuning run already"):
        tuning.tune(config, tmp_path / "whole", progress=False)


def test_a_run_out_of_time_budget_validates_where_it_stops_and_resumes(tmp_path):
    """A spent --time-budget stops after the call's first step, with the θ it reached
    validated (it can be the best: a run stopped between validations does not lose its
    last steps) and the outputs written; a resume without a budget makes the step the stop
    left and ends as an uninterrupted run ends, history included.  The validation reports
    the stability margin of one held-out person (below 1 at σ = 500)."""
    config = _config(steps=3, val_every=3, val_margin=1)
    stopped = tuning.tune(config, tmp_path / "run", progress=False, time_budget_s=0.0)
    assert stopped.step == 1
    last = stopped.history[-1]
    assert [r["step"] for r in stopped.history] == [0, 1]
    assert last["val_loss"] is not None and last["loss"] is None  # validated, not trained
    assert stopped.best_score == min(r["val_loss"] for r in stopped.history)
    assert (tmp_path / "run" / "gains.json").exists()
    assert "# Tuning run (gradient): 1 of 3 steps" in (tmp_path / "run" / "summary.md").read_text()
    assert 0.9 < stopped.history[0]["val_margin_max"] < 1.0
    assert "val_margin_max" in (tmp_path / "run" / "summary.md").read_text()
    resumed = tuning.tune(config, tmp_path / "run", resume=True, progress=False)
    whole = tuning.tune(config, tmp_path / "whole", progress=False)
    assert resumed.step == whole.step == 4
    for k in whole.theta:
        np.testing.assert_array_equal(resumed.theta[k], whole.theta[k])
    skip = ("wall_s", "compile_s", "scenario_seconds", "val_margin_p50", "val_margin_max")
    drop = lambda h: [{k: v for k, v in r.items() if k not in skip} for r in h]
    at_1 = {k: v for k, v in whole.history[1].items() if not k.startswith("val_")}
    assert drop(resumed.history)[1] == drop([{**stopped.history[1], **at_1}])[0]  # the stop's validation kept
    assert [r["step"] for r in resumed.history] == [0, 1, 2, 3]
    assert drop(resumed.history)[2:] == drop(whole.history)[2:]


def test_a_share_of_the_people_is_drawn_past_the_training_ranges():
    """beyond_share: round(share n) of a step's n people come from the ranges past the
    training ones (after the others, from their own seed); share 0 is the plain sampler."""
    from coopjax import montecarlo
    from coopjax.tuning.config import beyond_seed
    from coopjax.tuning.run import population

    ranges = montecarlo.SamplerRanges()
    plain = population(_config(), 11, 8, ranges, np.float64)
    want = montecarlo.sample_scenarios(11, 8, ranges, dtype=np.float64)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(want)))
    mixed = population(_config(beyond_share=0.4), 11, 8, ranges, np.float64)  # 3 of 8
    inside = montecarlo.sample_scenarios(11, 5, ranges, dtype=np.float64)
    past = montecarlo.sample_scenarios(beyond_seed(11), 3, montecarlo.RANGE_PRESETS["beyond"], dtype=np.float64)
    np.testing.assert_array_equal(mixed.human.follow_time, np.concatenate([inside.human.follow_time,
                                                                           past.human.follow_time]))
    assert np.asarray(mixed.human.follow_time).shape == (8,) and float(np.max(past.human.follow_time)) > 0.08


def test_bad_runs_and_checkpoints_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"lr \(--lr\) must be > 0"):
        _config(lr=0.0)
    with pytest.raises(ValueError, match=r"beyond_share \(--beyond-share\) must be a number in \[0, 1\]"):
        _config(beyond_share=1.5)
    with pytest.raises(ValueError, match=r"delay_ticks \(--delay-ticks\) must be an integer >= 0"):
        _config(delay_ticks=-1)
    with pytest.raises(ValueError, match=r"batch \(--batch\) must be an integer >= 1"):
        _config(batch=0)
    with pytest.raises(ValueError, match=r"objective \(--objective\) must be one of"):
        _config(objective="median")
    with pytest.raises(ValueError, match=r"alpha \(--alpha\) must be in \(0, 1\]"):
        _config(alpha=0.0)
    with pytest.raises(ValueError, match=r"--init must be one of"):
        tuning.initial_gains("fastest", np.float64)
    with pytest.raises(ValueError, match=r"window \(--window\) must be a positive multiple"):
        tuning.tune(_config(window=0.07), tmp_path / "window", progress=False)  # 7 ticks, chunks of 10
    assert not (tmp_path / "window" / tuning.CHECKPOINT).exists()  # refused before any work
    run = tmp_path / "run"
    run.mkdir()
    (run / tuning.CHECKPOINT).write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="is corrupt or incomplete"):
        tuning.tune(_config(), run, resume=True, progress=False)
    with pytest.raises(ValueError, match=r"no checkpoint.npz there"):
        tuning.tune(_config(), tmp_path / "nothing", resume=True, progress=False)
    three = tmp_path / "three_arms.json"
    gains.save_gains(gains.table_i(3), three)
    with pytest.raises(ValueError, match=r"gains.gamma1 must have shape \(12,\)"):
        tuning.initial_gains(str(three), np.float64)
    fast = tmp_path / "fast.json"
    gains.save_gains(dataclasses.replace(gains.table_i(2), gamma_d=jnp.full(7, 0.6)), fast)
    with pytest.raises(ValueError, match=r"gains.gamma_d x sigma x dt = 1.2 must be < 1"):
        tuning.tune(_config(init=str(fast)), tmp_path / "fast", progress=False)


OLD_CONFIGS = json.loads((Path(__file__).parent / "reference" / "old_tune_configs.json").read_text())


def test_settings_of_the_earlier_flat_forms_read_as_todays():
    """A run's config of the flat forms (committed, written by those versions): the laws'
    numbers r_on, d_max, k_max, proj_tol beside the other settings (null where unset), and
    the laws' numbers under "numbers" beside 38 flat settings, read as today's nested
    settings; today's round-trips through config.json."""
    freeze = {"law": "freeze", "numbers": {"r_on": 0.85}}
    for name, kw in (("sigma", {}), ("freeze", freeze), ("numbers", freeze)):
        old = OLD_CONFIGS[name]
        assert ("r_on" in old) == (name != "numbers") and "search" not in old and "lr" in old
        today = _config(steps=2, val_every=2, **kw)
        assert tuning.TuneConfig.migrate_json(old) == today.to_json()
        assert tuning.TuneConfig.from_json(old) == today
    config = _config(method="cmaes", popsize=3, val_margin=1, objective="cvar", alpha=0.25, weights=(1, 2, 3, 4),
                     law="freeze", allocation="torque_weighted", numbers={"r_on": 0.7}, beyond_share=0.5)
    saved = json.loads(json.dumps(config.to_json()))
    assert tuning.TuneConfig.from_json(saved) == config
    assert saved["search"]["popsize"] == 3 and saved["validation"]["margin"] == 1
    assert saved["objective"]["aggregate"] == "cvar" and saved["objective"]["attitude"] == 2
    assert saved["variant"] == {"allocation": "torque_weighted", "law": "freeze", "effort_scale": 1.0,
                                "numbers": {"r_on": 0.7}}
    fixed = _config(fixed=("gamma1", "sigma"))
    earlier = json.loads(json.dumps(fixed.to_json()))
    earlier["freeze"] = earlier.pop("fixed")  # the setting's name in an earlier version's config.json
    assert tuning.TuneConfig.from_json(earlier) == fixed
    assert tuning.TuneConfig.migrate_json(earlier) == fixed.to_json()  # what --resume compares


def test_the_tuning_page_builds_the_parts_as_the_flags_name_them():
    """docs/tuning.md's Python block (run as written) builds the same settings as the flags'
    names do (`TuneConfig.from_flat`); a name that is no setting is refused, listing them."""
    page = (Path(__file__).parent.parent / "docs" / "tuning.md").read_text()
    (block,) = [b for b in page.split("```python\n")[1:] if "tuning.TuneConfig(" in b]
    scope = {}
    exec(block.split("```")[0], scope)
    assert scope["config"] == tuning.TuneConfig.from_flat(init="table_i", steps=20, batch=8, horizon=5.0,
                                                          allocation="torque_weighted", law="freeze", lr=0.05, warmup=1,
                                                          val_every=5, val_n=16)
    with pytest.raises(ValueError, match=r"unknown tuning setting\(s\) \['learning_rate'\]; the settings are"):
        tuning.TuneConfig.from_flat(learning_rate=0.1)


def test_a_run_written_before_the_laws_numbers_moved_resumes(tmp_path):
    """A checkpoint whose settings are of the flat form resumes as if written today."""
    config = _config(steps=2, val_every=2)
    tuning.tune(config, tmp_path / "run", progress=False, stop_after=1)
    path = tmp_path / "run" / tuning.CHECKPOINT
    data = dict(np.load(path))
    meta = json.loads(bytes(data["meta"]).decode())
    meta["config"] = OLD_CONFIGS["sigma"]
    data["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(path, **data)
    resumed = tuning.tune(config, tmp_path / "run", resume=True, progress=False)
    assert resumed.step == 3
    with pytest.raises(ValueError, match=r"the checkpoint is of another run: variant.law \(--law\) is 'sigma' there, "
                                         r"'freeze' now \(and 1 more setting"):
        tuning.tune(_config(steps=2, val_every=2, law="freeze", numbers={"r_on": 0.5}), tmp_path / "run", resume=True,
                    progress=False)


def test_a_finished_run_is_extended_by_a_resume_with_more_steps(tmp_path):
    """`--resume DIR --steps N` with a larger N goes on from a finished run: the step its end
    only validated is made, the run ends validated at the new last step and its outputs are
    rewritten; fewer steps are refused naming the setting."""
    config = _config(steps=2, val_every=2, lr=0.05)
    first = tuning.tune(config, tmp_path / "run", progress=False)
    assert first.step == 3 and first.history[-1]["loss"] is None  # step 2 validated, not trained
    longer = dataclasses.replace(config, steps=4)
    extended = tuning.tune(longer, tmp_path / "run", resume=True, progress=False)
    assert [r["step"] for r in extended.history] == [0, 1, 2, 3, 4]
    assert all(r["loss"] is not None for r in extended.history[:4]) and extended.history[4]["loss"] is None
    assert extended.history[2]["val_loss"] == first.history[2]["val_loss"]  # the end's validation is kept
    assert extended.history[4]["val_loss"] is not None and extended.step == 5
    assert "# Tuning run (gradient): 4 steps" in (tmp_path / "run" / "summary.md").read_text()
    with pytest.raises(ValueError, match=r"the run has steps 4; a resume may keep or extend it "
                                         r"\(--steps >= 4\), got 3"):
        tuning.tune(dataclasses.replace(config, steps=3), tmp_path / "run", resume=True, progress=False)


def test_a_blended_run_records_its_estimates_its_cost_and_its_size(tmp_path):
    """`estimator="blend"`: every step records the weight α in [0, 1] and both variances,
    counts the zeroth-order candidates' scenario-seconds, and config.json names the number
    of tuned numbers and the method; the baseline refuses the setting."""
    config = _config(steps=2, val_every=2, estimator="blend", zo_pairs=2)
    state = tuning.tune(config, tmp_path / "run", progress=False)
    steps = [r for r in state.history if r["loss"] is not None]
    assert len(steps) == 2 and all(0.0 <= r["alpha"] <= 1.0 and r["zeroth_var"] >= 0 for r in steps)
    per_step = (1 + 2 * 2) * GROUP * HORIZON * 0.01
    assert steps[1]["scenario_seconds"] - steps[0]["scenario_seconds"] == pytest.approx(per_step)
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["n_params"] == 12 and saved["search"]["method"] == "gradient" and saved["search"]["estimator"] == "blend"
    assert "blended with zeroth-order, 2 pairs" in (tmp_path / "run" / "summary.md").read_text()
    with pytest.raises(ValueError, match=r"estimator \(--estimator\) 'zeroth' is a setting of the gradient method"):
        _config(method="cmaes", estimator="zeroth")


def test_a_checkpoint_of_another_run_is_refused(tmp_path):
    config = _config(steps=1, val_every=1)
    tuning.tune(config, tmp_path / "a", progress=False, stop_after=1)
    with pytest.raises(ValueError, match=r"the checkpoint is of another run: search.lr \(--lr\) is 0.05 there, 0.1 now"):
        tuning.tune(dataclasses.replace(config, search=dataclasses.replace(config.search, lr=0.1)), tmp_path / "a",
                    resume=True, progress=False)


@pytest.mark.slow
def test_the_margin_penalty_adds_its_value_and_gradient(setup, space, people):
    """`Objective.margin` > 0: the penalty program's value is zero for σ = 500 (margin held)
    and positive with a Γ_d σ dt = 3 start, with a finite gradient (a Jacobian per person and
    its eigenvalues, differentiated: slow to compile)."""
    objective = Objective(margin=1.0)
    term = tuning.margin_penalty_program(setup, space, objective, settle_ticks=20)
    value, grad = term(space.initial(), people)
    assert float(value) == 0.0
    rough = tuning.GainSpace(dataclasses.replace(controllers.gain_sets()["sigma_500"], gamma_d=jnp.full(7, 0.19)),
                             0.01, tie=True)
    theta = rough.initial() | {"gamma_d": jnp.asarray([30.0])}  # Γ_d σ dt -> the bound 1 (Euler factor -> 0)
    value, grad = tuning.margin_penalty_program(setup, rough, objective, settle_ticks=20)(theta, people)
    assert np.isfinite(float(value)) and all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree_util.tree_leaves(grad))


def test_the_cmaes_baseline_scores_its_candidates_on_the_step_people_and_resumes(tmp_path, engines, space):
    """CMA-ES (`--method cmaes`) on the same θ, objective and training stream: generation 0's
    best score is the best of its candidates each scored alone on step 0's people, its
    scenario-seconds count every candidate, and a killed and resumed run draws the same
    candidates as the uninterrupted one."""
    config = _config(method="cmaes", popsize=3, steps=3, val_every=1)
    whole = tuning.tune(config, tmp_path / "whole", progress=False)
    tuning.tune(config, tmp_path / "split", progress=False, stop_after=2)
    resumed = tuning.tune(config, tmp_path / "split", resume=True, progress=False)
    for k in whole.theta:
        np.testing.assert_array_equal(resumed.theta[k], whole.theta[k])
    drop = lambda h: [{k: v for k, v in r.items() if k not in ("wall_s", "compile_s")} for r in h]  # noqa: E731
    assert drop(resumed.history) == drop(whole.history)

    es = tuning.es.CMAES(space.initial(), config.search.es_sigma, config.search.popsize, config.seed)
    people = montecarlo.sample_scenarios(tuning.training_seed(config.seed, 0), config.batch)
    alone = [engines["reverse"].value_and_grad(es.theta(x), people, HORIZON, grad=False).loss for x in es.ask(0)]
    first = whole.history[0]
    assert first["es_best"] == pytest.approx(min(alone), rel=1e-12)
    assert first["loss"] == pytest.approx(np.mean(alone), rel=1e-12)
    per_generation = (config.search.popsize * config.batch * config.horizon
                      + config.validation.n * config.validation.horizon)
    assert first["scenario_seconds"] == pytest.approx(per_generation)
    assert first["grad_norm"] is None and first["es_step_size"] > 0
    assert "CMA-ES (pycma, λ = 3" in (tmp_path / "whole" / "summary.md").read_text()
    with pytest.raises(ValueError, match=r"margin_weight \(--margin-weight\) is a term of the gradient method"):
        _config(method="cmaes", margin_weight=1.0)
    with pytest.raises(ValueError, match=r"method \(--method\) must be one of"):
        _config(method="nelder-mead")


def test_both_searches_store_and_restore_their_state_through_one_interface(engines, space):
    """`tune` drives the gradient and CMA-ES through `Searcher` alone (one per method): each
    search's state goes into the checkpoint's arrays and comes back equal, and a state of the
    other search is refused saying what the checkpoint holds."""
    assert tuple(tuning.SEARCHERS) == tuning.METHODS
    theta0 = space.initial()
    found = {}
    for method in tuning.METHODS:
        config = _config(method=method, popsize=3)
        search = tuning.searcher(config, engines["reverse"], 0.01)
        state = search.init(theta0)
        back = search.restore(search.state_arrays(state), state)
        found[method] = (search, state)
        if method == "cmaes":
            assert back.step_size == state.step_size and back.mean().tolist() == state.mean().tolist()
            assert back.ask(0).tolist() == state.ask(0).tolist()
        else:
            for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(state)):
                np.testing.assert_array_equal(a, b)
        assert search.describe(config, state)
    (gradient, g_state), (evolution, e_state) = found["gradient"], found["cmaes"]
    with pytest.raises(ValueError, match="holds no CMA-ES state"):
        evolution.restore(gradient.state_arrays(g_state), e_state)
    with pytest.raises(ValueError, match="holds an optimizer state that does not match this run's"):
        gradient.restore(evolution.state_arrays(e_state), g_state)


def test_compile_seconds_counts_a_new_program_and_the_budget_leaves_it_out(tmp_path, monkeypatch):
    """The compile clock grows when a program compiles and not when it runs again; a
    budget counts only the time after compilation: with every second booked as compiling,
    a budget far below one step's time does not stop the run."""
    from coopjax._xla import compile_seconds

    f = jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.25)
    before = compile_seconds()
    f(jnp.ones(7)).block_until_ready()
    compiled = compile_seconds()
    assert compiled > before
    f(jnp.ones(7)).block_until_ready()
    assert compile_seconds() == compiled

    import time
    from coopjax.tuning import run
    monkeypatch.setattr(run, "compile_seconds", time.perf_counter)
    state = tuning.tune(_config(steps=3, val_every=3), tmp_path / "run", progress=False, time_budget_s=1e-3,
                        stop_after=2)
    assert state.step == 2
    assert all(r["wall_s"] - r["compile_s"] < 0.1 for r in state.history)


def test_a_run_keeps_as_best_only_gains_every_command_accepts():
    """A search may step past the bounds `gains.validate` applies (an error pole at the loop's
    sampling rate, say); the best set a run keeps, and writes, must load elsewhere."""
    from coopjax.tuning.run import realisable

    table_i = gains.table_i(2)
    assert realisable(table_i, 0.01)
    fast = dataclasses.replace(table_i, gamma2=table_i.gamma2.at[5].set(2 * np.pi / 0.01 + 1.0))
    assert not realisable(fast, 0.01)
    with pytest.raises(ValueError, match="not below the control loop's sampling rate 2pi/dt = 628.3"):
        gains.validate(fast, dt=0.01)
    assert realisable(dataclasses.replace(table_i, gamma2=table_i.gamma2.at[5].set(406.0)), 0.01)
