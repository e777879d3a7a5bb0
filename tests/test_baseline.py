"""The baseline (`coopjax.baseline`): the NumPy controller against the JAX
controller on the same inputs (an independent check of both), and its singular cases.
The C closed loop against the MJX closed loop is in test_experiments (it shares that
module's compiled program)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import _virtual
from coopjax import controller
from coopjax import gains
from coopjax import baseline

# The same float64 control law written two ways (closed-form vs numerical inverses, (14)
# vs allocation): agreement to round-off, relative to the size of the torque.
TORQUE_RTOL = 1e-9
CFG = controller.ControllerConfig()


def _case(rng, joints_per_arm, diagonal):
    n = len(joints_per_arm)
    s = 6 + 3 * n
    meas = _virtual.random_measurements(rng, joints_per_arm)
    model = controller.paper_model(grasp_points=rng.normal(scale=0.15, size=(n, 3)), diagonal_stiffness=diagonal)
    model = dataclasses.replace(model, disturbance_prior=jnp.asarray(rng.normal(size=7)),
                                stiffness_prior=jnp.asarray(rng.normal(size=model.stiffness_prior.shape)))
    gain_set = gains.from_log(jax.tree_util.tree_map(lambda a: a + jnp.asarray(rng.normal(scale=0.3, size=a.shape)),
                                                     gains.to_log(gains.table_i(n))))
    return meas, model, gain_set, _virtual.random_state(rng, s, diagonal), _virtual.random_references(rng, s)


@pytest.fixture(scope="module")
def tick():
    return jax.jit(controller.controller_tick, static_argnums=0)


@pytest.mark.parametrize("joints_per_arm,diagonal", [((6, 6), False), ((6, 6), True), ((3, 6, 4), False)])
@pytest.mark.parametrize("adaptive", [True, False])
def test_numpy_controller_gives_the_jax_torques_and_state(tick, joints_per_arm, diagonal, adaptive):
    rng = np.random.default_rng(3)
    for _ in range(5):
        meas, model, gain_set, state, ref = _case(rng, joints_per_arm, diagonal)
        tau, new, diag = tick(CFG, model, gain_set, state, meas, ref, adaptive)
        tau_np, new_np, diag_np = baseline.controller_tick(CFG, model, gain_set, state, meas, ref, adaptive)
        assert bool(diag.ok) and diag_np["ok"]
        scale = np.abs(np.asarray(tau)).max()
        np.testing.assert_allclose(tau_np, np.asarray(tau), rtol=0, atol=TORQUE_RTOL * scale)
        for a, b in zip(new_np, (new.e_int, new.d_hat, new.k_hat)):
            np.testing.assert_allclose(a, np.asarray(b), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(diag_np["f_hat_h"], np.asarray(diag.f_hat_h), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(diag_np["h"], np.asarray(diag.h), rtol=1e-9, atol=1e-9)
        if not adaptive:
            np.testing.assert_array_equal(new_np[1], np.asarray(state.d_hat))


def test_numpy_controller_holds_statically_at_pitch_90_like_the_jax_tick(tick):
    rng = np.random.default_rng(5)
    meas, model, gain_set, state, ref = _case(rng, (6, 6), False)
    meas = dataclasses.replace(meas, load_rpy=meas.load_rpy.at[1].set(np.pi / 2))
    tau, _, diag = tick(CFG, model, gain_set, state, meas, ref, True)
    tau_np, new_np, diag_np = baseline.controller_tick(CFG, model, gain_set, state, meas, ref, True)
    assert not bool(diag.ok) and not diag_np["ok"]
    np.testing.assert_allclose(tau_np, np.asarray(tau), rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(new_np[0], np.asarray(state.e_int))


def test_hand_derived_rate_derivative_matches_the_jvp():
    from coopjax import load_model

    rng = np.random.default_rng(0)
    for _ in range(10):
        th, thd = rng.normal(size=3), rng.normal(size=3)
        rate_dot = load_model.rate_matrix_dot(jnp.asarray(th), jnp.asarray(thd))
        np.testing.assert_allclose(baseline.rate_matrix_dot(th, thd), np.asarray(rate_dot), atol=1e-12)
        np.testing.assert_allclose(baseline.rpy_rotation(th), np.asarray(load_model.rpy_rotation(jnp.asarray(th))),
                                   atol=1e-12)
