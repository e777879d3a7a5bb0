"""Shared simulation helpers of the tests: a joint-space PD hold around the plant, run in
MJX and, step for step, in MuJoCo C.  (The paper's controller comes in its own module;
these loops only exercise the plant.)"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from coopjax import plant

G0 = 9.81


def pd_rollout(mjx_plant, state0, tau_ff, gamma_ref, kp, kd, human_command, human_holds, n_steps):
    """MJX: tau = tau_ff + kp (gamma_ref - gamma) - kd gamma_dot, held for one physics step
    each.  Returns the final state and the (n_steps, nq), (n_steps, nv) trajectories."""

    def body(s, _):
        tau = tau_ff + kp * (gamma_ref - s.qpos[mjx_plant.robot_qpos]) - kd * s.qvel[mjx_plant.robot_dofs]
        s = plant.step(mjx_plant, s, tau, human_command, human_holds)
        return s, (s.qpos, s.qvel)

    return jax.lax.scan(body, state0, None, length=n_steps)


def converged_c_model(model: mujoco.MjModel, timestep: float) -> mujoco.MjModel:
    """The same scene for MuJoCo C with its solver run to convergence."""
    model = copy.deepcopy(model)
    model.opt.timestep = timestep
    model.opt.iterations = 100
    model.opt.ls_iterations = 50
    model.opt.tolerance = 1e-14
    return model


def pd_torque(tau_ff, gamma_ref, kp, kd, gamma, gamma_dot):
    return tau_ff + kp * (gamma_ref - gamma) - kd * gamma_dot


def pd_rollout_c(model, idx, qpos0, tau_ff, gamma_ref, kp, kd, human_command, human_holds, n_steps):
    """MuJoCo C twin of `pd_rollout` (same inputs as numpy arrays)."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos0
    data.eq_active[idx.human_weld] = bool(human_holds)
    qadr = np.concatenate([np.asarray(q) for q in idx.arm_qpos])
    dofs = np.concatenate([np.asarray(q) for q in idx.arm_dofs])
    acts = np.concatenate([np.asarray(q) for q in idx.arm_actuators])
    qpos, qvel = np.zeros((n_steps, model.nq)), np.zeros((n_steps, model.nv))
    data.ctrl[list(idx.human_actuators)] = human_command
    for k in range(n_steps):
        data.ctrl[acts] = tau_ff + kp * (gamma_ref - data.qpos[qadr]) - kd * data.qvel[dofs]
        mujoco.mj_step(model, data)
        qpos[k], qvel[k] = data.qpos, data.qvel
    return qpos, qvel


def hat(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def gravity_hold_torque(model, idx, qpos):
    """Robot torques that hold the load still against gravity (human not holding):
    tau = g_R + J_R^T f with f = G^+ [0, 0, m g0, 0, 0, 0] the minimum-norm split of the
    load weight over the grasps (spec sections 2 and 6)."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    s = data.xipos[idx.load_body]
    mass = model.body_mass[idx.load_body]
    G = np.hstack([np.block([[np.eye(3), np.zeros((3, 3))], [hat(data.site_xpos[site] - s), np.eye(3)]])
                   for site in idx.ee_sites])
    f = np.linalg.pinv(G) @ np.array([0, 0, mass * G0, 0, 0, 0])
    dofs = np.concatenate([np.asarray(q) for q in idx.arm_dofs])
    tau = data.qfrc_bias[dofs].copy()
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    for i, site in enumerate(idx.ee_sites):
        mujoco.mj_jacSite(model, data, jacp, jacr, site)
        tau += np.vstack([jacp, jacr])[:, dofs].T @ f[6 * i:6 * i + 6]
    return tau


def weld_violation(model, idx, qpos):
    """Largest position (m) and orientation (rad) error over the welds at `qpos`."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_fwdPosition(model, data)
    pos, rot = 0.0, 0.0
    for e in (*idx.arm_welds, idx.human_weld):
        rows = (data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & (data.efc_id == e)
        r = data.efc_pos[rows]
        if r.size:
            pos, rot = max(pos, np.linalg.norm(r[:3])), max(rot, np.linalg.norm(r[3:]))
    return pos, rot


def human_wrench_on_load(model, idx, qpos, qvel, ctrl):
    """f_H = [force; moment about q] applied by the hand on the load (world frame), read
    from the constraint force of the hand-to-load weld in MuJoCo C at the given state and
    controls (the constraint force depends on every applied force)."""
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:], data.ctrl[:] = qpos, qvel, ctrl
    data.eq_active[idx.human_weld] = True
    mujoco.mj_forward(model, data)
    rows = (data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & (data.efc_id == idx.human_weld)
    assert not mujoco.mj_isSparse(model)
    efc_J = data.efc_J.reshape(data.nefc, model.nv)
    qfrc = efc_J[rows].T @ data.efc_force[rows]
    dadr = np.asarray(idx.load_dofs)
    R = data.xmat[idx.load_body].reshape(3, 3)
    force, moment_cog = qfrc[dadr[:3]], R @ qfrc[dadr[3:6]]
    r_h = data.site_xpos[idx.hand_site] - data.xipos[idx.load_body]
    return np.concatenate([force, moment_cog - np.cross(r_h, force)])
