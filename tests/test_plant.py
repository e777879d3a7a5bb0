"""The MJX plant against MuJoCo C, the welds, the human springs and gradients (float64)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import _sim
from coopjax import controller
import coopjax.plant
from coopjax import _quaternions

# Kinematics and dynamics are the same computations in MJX and C: round-off only.
DYNAMICS_TOL = 1e-9
# MJX and MuJoCo C agree to round-off without welds (measured 2e-16 over 0.2 s) ...
NO_WELD_TOL = 1e-10
# ... and with welds they differ: the constraint rows of MJX's site weld do not reproduce
# C's to round-off (the first step agrees to 2e-18, step 10 to 4e-7; a converged MJX
# solver gives the same difference, so it is not the single Newton iteration).  Over the
# 2 s unpowered welded fall (the load drops 0.28 m) the largest joint-angle difference
# was 4.6e-3 rad and the load position 0.7 mm against C converged (100 iterations, tol
# 1e-14; C with a single iteration gives the identical trajectory).  Bounds: about 2-3x.
PASSIVE_QPOS_TOL = 1e-2
PASSIVE_LOAD_TOL = 2e-3
# Welds under gravity compensation: static sag of the soft weld (solref 10 ms,
# solimp 0.95-0.99) measured 8e-5 m and 1.7e-4 rad; load drift 8e-5 m in 2 s.
WELD_POS_TOL = 2e-4
WELD_ROT_TOL = 1e-3
HOLD_DRIFT_TOL = 3e-4
# At rest K delta = -J_H^T f_H holds to how still the arm is after 2 s (measured 5e-8).
SPRING_REL_TOL = 1e-5
AT_REST_QVEL = 1e-5
# The same float64 arithmetic compiled as a loop or unrolled: round-off relative to the state.
STATE_ROUND_OFF = 1e-12
# Central differences with eps 1e-6 in float64 on a 30-step rollout.
GRAD_REL_TOL = 1e-5

ROLLOUT_STEPS = 2000  # 2 s at 1 kHz
N_RANDOM = 4


@pytest.fixture(scope="session")
def rollout():
    """The 2 s PD-hold rollout, compiled once and shared (plant is an argument)."""
    return jax.jit(lambda pl, s0, tff, gr, kp, kd, cmd, h: _sim.pd_rollout(pl, s0, tff, gr, kp, kd, cmd, h,
                                                                          ROLLOUT_STEPS))


@pytest.fixture(scope="session")
def grasp(plant, mj_scene):
    model, idx = mj_scene
    q0 = model.key_qpos[idx.grasp_key].copy()
    return dict(
        q0=q0,
        gamma0=q0[plant.robot_qpos],
        cmd0=model.key_ctrl[idx.grasp_key][list(idx.human_actuators)].copy(),
        tau_hold=_sim.gravity_hold_torque(model, idx, q0),
        zeros=np.zeros(len(plant.robot_dofs)),
        s0=coopjax.plant.initial_state(plant),
    )


def _stiff_pd(n_arms):
    kp = np.array([200.0, 200.0, 200.0, 10.0, 10.0, 10.0] * n_arms)
    return kp, 0.1 * kp


# ------------------------------------------------------------------ dynamics vs C


def test_terms_match_mujoco_c(plant, mj_scene):
    model, idx = mj_scene
    terms = jax.jit(lambda pl, s: (coopjax.plant.robot_terms(pl, s), coopjax.plant.human_terms(pl, s),
                                   coopjax.plant.load_terms(pl, s)))
    rng = np.random.default_rng(0)
    data = mujoco.MjData(model)
    dofs, qadr = plant.robot_dofs, plant.robot_qpos
    for _ in range(N_RANDOM):
        qpos = model.key_qpos[idx.grasp_key] + rng.normal(0, 0.5, model.nq)
        qpos[list(idx.load_qpos[3:])] /= np.linalg.norm(qpos[list(idx.load_qpos[3:])])
        qvel = rng.normal(0, 1.0, model.nv)
        data.qpos[:], data.qvel[:] = qpos, qvel
        mujoco.mj_forward(model, data)
        r, h, ld = terms(plant, coopjax.plant.PlantState(jnp.asarray(qpos), jnp.asarray(qvel), jnp.zeros(model.nv)))

        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full)
        np.testing.assert_allclose(r.inertia, full[np.ix_(dofs, dofs)], atol=DYNAMICS_TOL)
        np.testing.assert_allclose(r.bias, data.qfrc_bias[dofs], atol=DYNAMICS_TOL)
        np.testing.assert_allclose(r.gamma, qpos[qadr], atol=0)
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        jdp, jdr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        for i, site in enumerate(idx.ee_sites):
            rows = slice(6 * i, 6 * i + 6)
            np.testing.assert_allclose(r.ee_pos[i], data.site_xpos[site], atol=DYNAMICS_TOL)
            mujoco.mj_jacSite(model, data, jacp, jacr, site)
            np.testing.assert_allclose(r.jacobian[rows], np.vstack([jacp, jacr])[:, dofs], atol=DYNAMICS_TOL)
            mujoco.mj_jacDot(model, data, jdp, jdr, data.site_xpos[site], model.site_bodyid[site])
            np.testing.assert_allclose(r.jacobian_dot_qdot[rows], np.vstack([jdp, jdr])[:, dofs] @ qvel[dofs],
                                       atol=DYNAMICS_TOL)
        # Block-diagonal structure: no arm's inertia or Jacobian couples to another arm.
        n1 = len(idx.arm_dofs[0])
        assert np.abs(np.asarray(r.inertia)[:n1, n1:]).max() == 0
        assert np.abs(np.asarray(r.jacobian)[:6, n1:]).max() == 0

        mujoco.mj_jacSite(model, data, jacp, jacr, idx.hand_site)
        J_H = np.vstack([jacp, jacr])
        np.testing.assert_allclose(h.jacobian, J_H[:, list(idx.human_delta_dofs)], atol=DYNAMICS_TOL)
        # Coaxial hinges: the motor columns are the same as the deflection columns.
        np.testing.assert_allclose(J_H[:, list(idx.human_mu_dofs)], J_H[:, list(idx.human_delta_dofs)], atol=1e-12)
        np.testing.assert_allclose(h.delta, qpos[list(idx.human_delta_qpos)], atol=0)
        np.testing.assert_allclose(h.eta, qpos[list(idx.human_delta_qpos)] + qpos[list(idx.human_mu_qpos)])
        np.testing.assert_allclose(h.hand_pos, data.site_xpos[idx.hand_site], atol=DYNAMICS_TOL)

        np.testing.assert_allclose(ld.pos, data.xipos[idx.load_body], atol=DYNAMICS_TOL)
        np.testing.assert_allclose(ld.rotation, data.xmat[idx.load_body].reshape(3, 3), atol=DYNAMICS_TOL)
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, idx.load_body, vel, 0)
        np.testing.assert_allclose(ld.ang_vel, vel[:3], atol=DYNAMICS_TOL)
        np.testing.assert_allclose(ld.vel, vel[3:], atol=DYNAMICS_TOL)


# ------------------------------------------------------------------ rollouts vs C


def test_passive_rollout_matches_mujoco_c(plant, mj_scene, rollout, grasp):
    model, idx = mj_scene
    z = grasp["zeros"]
    _, (qpos, _) = rollout(plant, grasp["s0"], z, grasp["gamma0"], z, z, grasp["cmd0"], True)
    qpos = np.asarray(qpos)
    ref, _ = _sim.pd_rollout_c(_sim.converged_c_model(model, plant.model.opt.timestep), idx, grasp["q0"], z,
                               grasp["gamma0"], z, z, grasp["cmd0"], True, ROLLOUT_STEPS)
    load = list(idx.load_qpos[:3])
    qdiff = np.abs(qpos - ref).max()
    ldiff = np.abs(qpos[:, load] - ref[:, load]).max()
    drop = ref[-1, load[2]] - ref[0, load[2]]
    print(f"\nMJX vs MuJoCo C (converged), 2 s unpowered welded fall (load z change {drop:+.3f} m): "
          f"max |dqpos| {qdiff:.2e}, max |ds| {ldiff:.2e} m")
    assert drop < -0.05  # it really moved: the comparison is not of two resting states
    assert qdiff < PASSIVE_QPOS_TOL
    assert ldiff < PASSIVE_LOAD_TOL


def test_without_welds_mjx_equals_mujoco_c(plant, mj_scene, rollout, grasp):
    model, idx = mj_scene
    z = grasp["zeros"]
    free = plant.__class__(model=plant.model, data=plant.data.replace(eq_active=jnp.zeros_like(plant.data.eq_active)),
                           index=plant.index)
    _, (qpos, _) = rollout(free, grasp["s0"], z, grasp["gamma0"], z, z, grasp["cmd0"], False)
    c_model = _sim.converged_c_model(model, plant.model.opt.timestep)
    c_model.eq_active0[:] = 0
    ref, _ = _sim.pd_rollout_c(c_model, idx, grasp["q0"], z, grasp["gamma0"], z, z, grasp["cmd0"], False,
                               ROLLOUT_STEPS)
    assert np.abs(np.asarray(qpos) - ref).max() < NO_WELD_TOL


def test_welds_hold_load_under_gravity_compensation(plant, mj_scene, rollout, grasp):
    model, idx = mj_scene
    kp = np.array([5.0, 5.0, 5.0, 0.5, 0.5, 0.5] * idx.n_arms)  # mild hold against drift
    _, (qpos, _) = rollout(plant, grasp["s0"], grasp["tau_hold"], grasp["gamma0"], kp, 0.2 * kp, grasp["cmd0"], False)
    qpos = np.asarray(qpos)
    viol = np.array([_sim.weld_violation(model, idx, q) for q in qpos[::50]])
    load = list(idx.load_qpos[:3])
    drift = np.abs(qpos[:, load] - grasp["q0"][load]).max()
    print(f"\nweld violation under gravity compensation: {viol[:, 0].max():.2e} m, {viol[:, 1].max():.2e} rad; "
          f"load drift {drift:.2e} m")
    assert viol[:, 0].max() < WELD_POS_TOL and viol[:, 1].max() < WELD_ROT_TOL
    assert drift < HOLD_DRIFT_TOL
    assert np.abs(grasp["tau_hold"]).max() > 1.0  # the hold torque is doing real work


def test_human_springs_transmit_the_predicted_wrench(plant, mj_scene, rollout, grasp):
    """K delta = d_H - J_H^T f_H with d_H = 0 (spec section 2), at rest after 2 s, and the
    estimate (5) recovers f_H from delta and J_H."""
    model, idx = mj_scene
    cmd = grasp["cmd0"].copy()
    cmd[0] += 0.15  # shoulder flexion
    cmd[3] -= 0.15  # elbow
    kp, kd = _stiff_pd(idx.n_arms)
    final, (qpos, qvel) = rollout(plant, grasp["s0"], grasp["tau_hold"], grasp["gamma0"], kp, kd, cmd, True)
    q, v = np.asarray(qpos[-1]), np.asarray(qvel[-1])
    assert np.abs(v).max() < AT_REST_QVEL
    ctrl = np.zeros(model.nu)
    ctrl[plant.robot_actuators] = _sim.pd_torque(grasp["tau_hold"], grasp["gamma0"], kp, kd, q[plant.robot_qpos],
                                                 v[plant.robot_dofs])
    ctrl[list(idx.human_actuators)] = cmd
    f_H = _sim.human_wrench_on_load(model, idx, q, v, ctrl)
    human = coopjax.plant.human_terms(plant, final)
    K = model.jnt_stiffness[model.dof_jntid[list(idx.human_delta_dofs)]]
    lhs = K * np.asarray(human.delta)
    rhs = -np.asarray(human.jacobian).T @ f_H
    assert np.linalg.norm(f_H[:3]) > 2.0  # the person really pushes (N)
    np.testing.assert_allclose(lhs, rhs, atol=SPRING_REL_TOL * np.abs(lhs).max())
    # The controller's estimate (5) with the true K and d_H = 0 recovers the same wrench.
    f_hat = controller.human_wrench_estimate(human.jacobian, human.delta, jnp.zeros(7), jnp.asarray(K))
    np.testing.assert_allclose(f_hat, f_H, atol=SPRING_REL_TOL * np.abs(f_H).max())


def test_human_weld_switches_per_scenario(plant, mj_scene, rollout, grasp):
    model, idx = mj_scene
    cmd = grasp["cmd0"].copy()
    cmd[3] -= 0.3  # the person pulls the elbow in
    kp, kd = _stiff_pd(idx.n_arms)
    gaps = {}
    for holds in (True, False):
        _, (qpos, _) = rollout(plant, grasp["s0"], grasp["tau_hold"], grasp["gamma0"], kp, kd, cmd, holds)
        data = mujoco.MjData(model)
        data.qpos[:] = np.asarray(qpos[-1])
        mujoco.mj_kinematics(model, data)
        gaps[holds] = np.linalg.norm(data.site_xpos[idx.hand_site] - data.site_xpos[idx.human_grasp_site])
    assert gaps[True] < WELD_POS_TOL
    assert gaps[False] > 0.02  # the free hand follows its command away from the handle


def test_torques_beyond_effort_limits_are_clipped(plant, mj_scene, rollout, grasp):
    limit = plant.torque_limit
    z = grasp["zeros"]
    over = 10.0 * limit
    _, (q_over, _) = rollout(plant, grasp["s0"], over, grasp["gamma0"], z, z, grasp["cmd0"], False)
    _, (q_lim, _) = rollout(plant, grasp["s0"], limit, grasp["gamma0"], z, z, grasp["cmd0"], False)
    np.testing.assert_array_equal(np.asarray(q_over), np.asarray(q_lim))
    np.testing.assert_allclose(coopjax.plant.torque_saturation(plant, over), 9.0 * limit)
    assert float(jnp.abs(coopjax.plant.torque_saturation(plant, 0.5 * limit)).max()) == 0.0


def test_physics_rate_is_configurable_and_checked():
    fast = coopjax.plant.make_plant(timestep=5e-4)
    assert float(fast.model.opt.timestep) == 5e-4
    with pytest.raises(ValueError, match="too coarse for the weld time constant"):
        coopjax.plant.make_plant(timestep=0.008)
    with pytest.raises(ValueError, match="timestep must be > 0"):
        coopjax.plant.make_plant(timestep=0.0)


FUSED_STEPS = 2   # the fewest steps that have a loop to unroll (each copy adds a step's compile)


def test_fused_physics_steps_equal_the_loop(plant, grasp):
    """`simulate_with_human_wrench(fuse=True)` (`LoopConfig.fuse_substeps`): the steps are
    one straight-line body, with one loop fewer in the lowered program, and give the loop's
    states and human wrench to round-off."""
    s0 = grasp["s0"]
    tau = jnp.asarray(grasp["tau_hold"]) + 0.5  # off the hold: the state moves
    cmd = jnp.asarray(grasp["cmd0"]) + 0.05

    def program(fuse):
        return jax.jit(lambda pl, s, t, c: coopjax.plant.simulate_with_human_wrench(pl, s, t, c, True, FUSED_STEPS,
                                                                                    fuse=fuse))

    loops = {fuse: program(fuse).lower(plant, s0, tau, cmd).as_text().count("stablehlo.while")
             for fuse in (False, True)}
    assert loops[True] == loops[False] - 1, loops
    (looped, f_loop), (fused, f_fused) = program(False)(plant, s0, tau, cmd), program(True)(plant, s0, tau, cmd)
    assert np.abs(np.asarray(looped.qvel - s0.qvel)).max() > 1e-6
    for a, b in ((looped.qpos, fused.qpos), (looped.qvel, fused.qvel), (f_loop, f_fused)):
        scale = 1 + np.abs(np.asarray(a)).max()
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=0, atol=STATE_ROUND_OFF * scale)


@pytest.mark.parametrize("dtype, tol", [(np.float64, 1e-13), (np.float32, 1e-5)])
def test_compact_quaternion_helpers_equal_mjxs_own(dtype, tol):
    """The compact helpers are MJX's polynomials: equal to MJX's own on random (unit and
    not) quaternions, in the input's dtype."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        u, v, x, angle = (jnp.asarray(rng.normal(size=n), dtype) for n in (4, 4, 3, ()))
        cases = {"quat_mul": (u, v), "quat_to_mat": (u / jnp.linalg.norm(u),), "rotate": (x, u),
                 "axis_angle_to_quat": (x / jnp.linalg.norm(x), angle)}
        for name, args in cases.items():
            ours, theirs = _quaternions.COMPACT[name](*args), _quaternions.MJX_OWN[name](*args)
            assert ours.dtype == theirs.dtype == dtype and ours.shape == theirs.shape, name
            np.testing.assert_allclose(np.asarray(ours), np.asarray(theirs), rtol=0, atol=tol * 10, err_msg=name)


def test_the_plant_steps_with_compact_quaternions_as_mjx_does_with_its_own(plant, grasp, monkeypatch):
    """`coopjax.plant.step` (the compact helpers in MJX's place) against `mjx.step` with MJX's own: the
    same state to round-off, from a trace of at most 70% of the operations; MJX's helpers
    are back after the call, and the choice is checked."""
    from jax.extend.core import jaxprs_in_params
    from mujoco.mjx._src import math as mjx_math

    s0 = grasp["s0"]
    tau, cmd = jnp.asarray(grasp["tau_hold"]) + 0.5, jnp.asarray(grasp["cmd0"]) + 0.05
    ours = jax.jit(lambda pl, s: coopjax.plant.step(pl, s, tau, cmd, True))
    theirs = jax.jit(lambda pl, s: coopjax.plant._state(
        coopjax.plant.mjx.step(pl.model, coopjax.plant.step_input(pl, s, tau, cmd, True)), s.qpos.dtype))
    a, b = ours(plant, s0), theirs(plant, s0)
    assert np.abs(np.asarray(a.qvel - s0.qvel)).max() > 1e-6
    for x, y in ((a.qpos, b.qpos), (a.qvel, b.qvel)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=STATE_ROUND_OFF * (1 + np.abs(y).max()))

    def n_ops(fn):
        def count(jaxpr):
            return sum(1 + sum(count(j) for j in jaxprs_in_params(e.params)) for e in jaxpr.eqns)
        return count(jax.make_jaxpr(fn)(plant, s0).jaxpr)
    compact, own = n_ops(lambda pl, s: coopjax.plant.step(pl, s, tau, cmd, True)), n_ops(theirs)
    print(f"\none physics step traces to {compact} operations with the compact helpers, {own} with MJX's own")
    assert compact <= 0.7 * own
    assert all(getattr(mjx_math, name) is fn for name, fn in _quaternions.MJX_OWN.items())
    with _quaternions.compact_quaternions():
        with _quaternions.compact_quaternions():
            assert mjx_math.quat_mul is _quaternions.quat_mul
        assert mjx_math.quat_mul is _quaternions.quat_mul  # until the outermost use ends
    assert mjx_math.quat_mul is _quaternions.MJX_OWN["quat_mul"]
    monkeypatch.setenv("COOPJAX_MJX_QUATERNIONS", "mjx")  # MJX's own, for a side-by-side measurement
    assert n_ops(lambda pl, s: coopjax.plant.step(pl, s, tau, cmd, True)) > compact / 0.7
    monkeypatch.setenv("COOPJAX_MJX_QUATERNIONS", "fast")
    with pytest.raises(ValueError, match="COOPJAX_MJX_QUATERNIONS must be 'compact' or 'mjx', got 'fast'"):
        coopjax.plant.step(plant, s0, tau, cmd, True)


# ------------------------------------------------------------------ gradients

GRAD_STEPS = 30


def test_gradient_through_rollout_matches_finite_differences(plant, grasp, few_runs_options):
    """d/d(theta) of the final load height after 30 steps, theta = (a torque gain scale,
    the damping of arm 1's shoulder joint)."""
    kp0, kd0 = _stiff_pd(plant.index.n_arms)
    j2 = plant.index.arm_dofs[0][1]
    cmd = jnp.asarray(grasp["cmd0"])
    gamma_ref = jnp.asarray(grasp["gamma0"]) + 0.05  # a step in the reference: the arms move

    def loss(theta):
        gain, damping = theta
        pl = plant.__class__(model=plant.model.replace(dof_damping=plant.model.dof_damping.at[j2].set(damping)),
                             data=plant.data, index=plant.index)
        final, _ = _sim.pd_rollout(pl, grasp["s0"], jnp.asarray(grasp["tau_hold"]), gamma_ref, gain * kp0, gain * kd0,
                                   cmd, True, GRAD_STEPS)
        load = coopjax.plant.load_terms(pl, final)
        return 1e3 * load.pos[2] + jnp.sum(final.qvel[plant.robot_dofs] ** 2)

    theta = jnp.array([1.0, 0.5])
    value_and_grad = jax.jit(jax.value_and_grad(loss), compiler_options=few_runs_options)  # it runs 5 times
    value, grad = value_and_grad(theta)
    f = lambda t: value_and_grad(t)[0]  # noqa: E731  the same program: no second compile
    eps = 1e-6
    fd = np.array([(f(theta.at[k].add(eps)) - f(theta.at[k].add(-eps))) / (2 * eps) for k in range(2)])
    assert np.all(np.isfinite(np.asarray(grad)))
    assert np.abs(fd).min() > 1e-3  # both parameters matter to the loss
    np.testing.assert_allclose(np.asarray(grad), fd, rtol=GRAD_REL_TOL)
