"""The load model (spec sections 1-2): RPY, T_L, the Newton-Euler terms and grasp matrices."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coopjax import load_model

ROUND_OFF = 1e-12  # closed forms evaluated in float64
FD_TOL = 1e-7      # central differences, step 1e-5, of smooth trig functions
M, I_B = 2.117, jnp.array([0.0297, 0.0316, 0.0440])
R_B = jnp.array([[0.0, -0.145, 0.0], [0.0, 0.145, 0.0]])
R_H_B = jnp.array([0.153, 0.145, -0.085])


def _rot(axis, a):
    c, s = np.cos(a), np.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def _vee(S):
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


@pytest.fixture
def rng():
    return np.random.default_rng(3)


def test_rpy_is_zyx_and_inverts(rng):
    for _ in range(20):
        th = rng.uniform([-np.pi, -1.4, -np.pi], [np.pi, 1.4, np.pi])
        expected = _rot("z", th[2]) @ _rot("y", th[1]) @ _rot("x", th[0])
        R = load_model.rpy_rotation(jnp.asarray(th))
        np.testing.assert_allclose(R, expected, atol=ROUND_OFF)
        np.testing.assert_allclose(load_model.rotation_to_rpy(R), th, atol=1e-10)


def test_rate_matrix_maps_rpy_rates_to_world_angular_velocity(rng):
    """ω = vee(Ṙ R^T) along a trajectory Θ(t) equals T_L(Θ) Θ̇ (slip 1)."""
    for _ in range(10):
        th0, thd = rng.uniform(-1.2, 1.2, 3), rng.normal(size=3)
        R_of_t = lambda t: load_model.rpy_rotation(jnp.asarray(th0) + t * jnp.asarray(thd))  # noqa: E731
        Rdot = jax.jacfwd(R_of_t)(0.0)
        omega = _vee(np.asarray(Rdot @ R_of_t(0.0).T))
        np.testing.assert_allclose(load_model.rate_matrix(jnp.asarray(th0)) @ thd, omega, atol=ROUND_OFF)
        assert np.linalg.det(load_model.rate_matrix(jnp.asarray(th0))) == pytest.approx(np.cos(th0[1]))
        h = 1e-5
        fd = (load_model.rate_matrix(jnp.asarray(th0 + h * thd))
              - load_model.rate_matrix(jnp.asarray(th0 - h * thd))) / (2 * h)
        np.testing.assert_allclose(load_model.rate_matrix_dot(jnp.asarray(th0), jnp.asarray(thd)), fd, atol=FD_TOL)


def test_world_frame_euler_equation(rng):
    """M v̇ + b_L with world inertia is dL/dt of the angular momentum (slip 2)."""
    R0, omega, alpha = load_model.rpy_rotation(jnp.asarray(rng.normal(size=3))), jnp.asarray(rng.normal(size=3)), \
        jnp.asarray(rng.normal(size=3))

    def momentum(t):
        # R(t) = exp(hat(ω t + α t²/2)) R0 to second order: ω(t) = ω + α t.
        w = omega + alpha * t
        R = jax.scipy.linalg.expm(load_model.hat(omega * t + 0.5 * alpha * t**2)) @ R0
        return load_model.world_inertia(R, I_B) @ w

    dL = jax.jacfwd(momentum)(0.0)
    Mmat = load_model.load_mass_matrix(M, R0, I_B)
    b = load_model.load_bias(M, R0, I_B, omega)
    np.testing.assert_allclose((Mmat @ jnp.concatenate([jnp.zeros(3), alpha]) + b)[3:], dL, atol=1e-10)
    np.testing.assert_allclose(b[:3], [0, 0, M * load_model.G0])


def test_grasp_matrix_gives_net_wrench_and_grasp_twists(rng):
    """G f = net wrench about the CoG from forces and points; G^T v_L = grasp-point twists
    (slip 4: r_i = p_i - s)."""
    R = load_model.rpy_rotation(jnp.asarray(rng.normal(size=3)))
    r = load_model.grasp_offsets(R, R_B)
    G = load_model.grasp_matrix(r)
    f = jnp.asarray(rng.normal(size=12))
    force = f[0:3] + f[6:9]
    moment = f[3:6] + f[9:12] + jnp.cross(r[0], f[0:3]) + jnp.cross(r[1], f[6:9])
    np.testing.assert_allclose(G @ f, jnp.concatenate([force, moment]), atol=ROUND_OFF)
    v = jnp.asarray(rng.normal(size=6))
    twists = G.T @ v
    for i in range(2):
        np.testing.assert_allclose(twists[6 * i:6 * i + 3], v[:3] + jnp.cross(v[3:], r[i]), atol=ROUND_OFF)
        np.testing.assert_allclose(twists[6 * i + 3:6 * i + 6], v[3:], atol=ROUND_OFF)
    # The human moment about the CoG for f_H = [0, 0, -5, 0, 0, 0] at r_H (level load).
    GH = load_model.grasp_block(load_model.grasp_offsets(jnp.eye(3), R_H_B[None])[0])
    np.testing.assert_allclose((GH @ jnp.array([0, 0, -5.0, 0, 0, 0]))[3:], [-0.725, 0.765, 0], atol=ROUND_OFF)
