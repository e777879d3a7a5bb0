"""The person (coopjax.human): the equilibrium command applies the intended force, the
behaviour shapes, batching, and the refusal of bad parameters."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coopjax import human

ROUND_OFF = 1e-10


def test_equilibrium_command_applies_the_intended_force():
    """With the link held at η, μ_c = η + K^-1 J_H^T [f_d; 0] deflects the springs by
    δ = η - μ_c, and the wrench on the load f_H = -(J_H^T)^† K δ (spec §2, d_H = 0) is [f_d; 0]."""
    rng = np.random.default_rng(0)
    for _ in range(5):
        p = human.assist(stiffness=rng.uniform(5, 40, 7))
        eta, jac, f_d = rng.normal(size=7), rng.normal(size=(6, 7)), rng.normal(scale=10, size=3)
        mu_c = human.motor_command(p, jnp.asarray(eta), jnp.asarray(jac), jnp.asarray(f_d))
        delta = eta - np.asarray(mu_c)
        f_h = -np.linalg.solve(jac @ jac.T, jac @ (np.asarray(p.stiffness) * delta))
        np.testing.assert_allclose(f_h, np.concatenate([f_d, np.zeros(3)]), atol=ROUND_OFF * 100)


def test_behaviour_shapes():
    d = human.disturb(pulse_times=(14.0, 17.0), pulse_forces=(20.0, 10.0), shake_force=0.0)
    zero, q = jnp.zeros(3), jnp.asarray([0.5, 0.6, 0.1])
    f = lambda p, t, ahead=q: human.intended_force(p, jnp.asarray(t), q, ahead, zero)  # noqa: E731
    np.testing.assert_allclose(f(d, 14.0), [0.0, 20.0, 0.0], atol=ROUND_OFF)
    np.testing.assert_allclose(f(d, 17.0), [0.0, 0.0, -10.0], atol=ROUND_OFF)
    np.testing.assert_allclose(f(d, 10.0), 0.0, atol=ROUND_OFF)
    np.testing.assert_allclose(f(d, 14.0 + 0.4), 0.0, atol=ROUND_OFF)  # bump of half-width 0.4 s
    a = human.assist(gain=50.0, max_force=25.0)
    np.testing.assert_allclose(f(a, 3.0, q + jnp.asarray([0.1, 0.0, 0.0])), [5.0, 0.0, 0.0], atol=1e-9)
    big = f(a, 3.0, q + jnp.asarray([0.0, 2.0, 0.0]))
    assert float(jnp.linalg.norm(big)) == pytest.approx(25.0, rel=1e-6)  # capped
    shake = human.disturb(pulse_forces=(0.0, 0.0), shake_force=5.0, shake_frequency=0.5)
    np.testing.assert_allclose(f(shake, 0.5), [0.0, 0.0, 5.0], atol=1e-9)
    assert not bool(human.no_interaction().holds) and bool(a.holds)


def test_behaviours_stack_into_one_batch():
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), human.assist(), human.no_interaction(), human.disturb())
    human.validate(batch)
    forces = jax.vmap(lambda p: human.intended_force(p, jnp.asarray(14.0), jnp.zeros(3), jnp.zeros(3), jnp.zeros(3)))(
        batch)
    assert forces.shape == (3, 3) and float(forces[2, 1]) > 0


@pytest.mark.parametrize("field, value, message", [
    ("stiffness", -np.ones(7), r"human.stiffness must be in \(0, 150.0\] N m/rad"),
    ("stiffness", np.ones(6), r"human.stiffness must have shape \(7,\)"),
    ("follow_time", 0.0, "human.follow_time must be > 0 s"),
    ("pulse_forces", np.array([100.0, 0.0]), "human.pulse_forces must be within ±60.0 N"),
    ("pulse_directions", np.array([[0.0, 2.0, 0.0], [0.0, 0.0, 1.0]]), "human.pulse_directions must be unit"),
    ("damping_ratio", np.nan, "human.damping_ratio must be finite"),
])
def test_bad_behaviour_parameters_are_refused(field, value, message):
    with pytest.raises(ValueError, match=message):
        human.validate(dataclasses.replace(human.disturb(), **{field: jnp.asarray(value)}))
