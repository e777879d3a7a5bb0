"""The baseline: the controller in NumPy and the closed loop on MuJoCo C (`mj_step`).

Two uses:

* the baseline of `coopjax bench`: one scenario at a time on one CPU core, the way such a
  controller is usually simulated, against which the batched MJX loop is measured;
* an independent check of `coopjax.controller` and `coopjax.rollout`.  The NumPy tick is
  written from the spec again, in other forms where the spec allows them: T_L^-1 and M^-1
  by numerical inversion, Ṫ_L by hand, pseudo-inverses by SVD (`np.linalg.pinv`), the
  torque by the closed form (14) with Λ, the gain compositions as matrix products.  The
  C loop measures the plant with MuJoCo's own Jacobians (`mj_jacSite`, `mj_jacDot`),
  inertia (`mj_fullM`) and bias (`qfrc_bias`).

Shapes and frames as in `coopjax.controller` (world frame, S = 6 + 3n, N joints).  Inputs
are the same pytrees (`Gains`, `ControllerModel`, `Measurements`, ...), read as NumPy
arrays; nothing here is traced.
"""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np

import coopjax.gains
from coopjax.controller import ControllerState, Measurements, References, initial_state
from coopjax.load_model import G0
from coopjax.rollout import LoopConfig
from coopjax.scene import DEFAULT_TIMESTEP, load_scene, scale_effort_limits


def _np(tree) -> dict:
    """The fields of a pytree dataclass as float64 NumPy arrays (bool fields kept)."""
    return {k: np.asarray(getattr(tree, k)) for k in tree.__dataclass_fields__}


def _hat(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _block_diag(*blocks):
    rows, cols = sum(b.shape[0] for b in blocks), sum(b.shape[1] for b in blocks)
    out, i, j = np.zeros((rows, cols)), 0, 0
    for b in blocks:
        out[i:i + b.shape[0], j:j + b.shape[1]] = b
        i, j = i + b.shape[0], j + b.shape[1]
    return out


def rpy_rotation(theta):
    """R(Θ) = Rz(ψ) Ry(θ) Rx(φ) (spec §1), as a product of the three elementary rotations."""
    phi, th, psi = theta
    rx = np.array([[1, 0, 0], [0, np.cos(phi), -np.sin(phi)], [0, np.sin(phi), np.cos(phi)]])
    ry = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
    rz = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    return rz @ ry @ rx


def rate_matrix(theta):
    """T_L(Θ), ω = T_L Θ̇ (spec §1)."""
    _, th, psi = theta
    return np.array([[np.cos(psi) * np.cos(th), -np.sin(psi), 0.0],
                     [np.sin(psi) * np.cos(th), np.cos(psi), 0.0],
                     [-np.sin(th), 0.0, 1.0]])


def rate_matrix_dot(theta, theta_dot):
    """Ṫ_L, differentiated by hand."""
    _, th, psi = theta
    _, thd, psd = theta_dot
    ct, st, cp, sp = np.cos(th), np.sin(th), np.cos(psi), np.sin(psi)
    return np.array([[-sp * psd * ct - cp * st * thd, -cp * psd, 0.0],
                     [cp * psd * ct - sp * st * thd, -sp * psd, 0.0],
                     [-ct * thd, 0.0, 0.0]])


def torque_weighted_wrench(jac, grasp, u_load, u_robot, torque_limit):
    """(6n,) f of least ½ τ^T D^-2 τ, τ = J_R^T f + u_R, D = diag(τ_max), subject to
    G f = u_L: the KKT system [[A, G^T], [G, 0]] [f; λ] = [-c; u_L] with A = J_R D^-2 J_R^T
    and c = J_R D^-2 u_R, solved as one linear system (the JAX tick uses the closed form)."""
    w = 1.0 / np.asarray(torque_limit, float) ** 2
    a = (jac * w) @ jac.T
    n_f, n_l = a.shape[0], grasp.shape[0]
    kkt = np.block([[a, grasp.T], [grasp, np.zeros((n_l, n_l))]])
    return np.linalg.solve(kkt, np.concatenate([-(jac * w) @ u_robot, u_load]))[:n_f]


def scheduled_gains(g: dict, ratio: float, dt: float) -> dict:
    """`coopjax.laws.schedule.scheduled_gains` (S1, S2) in NumPy on the dict of `_np(gains)`."""
    sched, j = g["schedule"], coopjax.gains.N_HUMAN_JOINTS
    n = sched.shape[-1]
    u = min(max(ratio, 0.0), coopjax.gains.SCHEDULE_R_MAX) * (n - 1) / coopjax.gains.SCHEDULE_R_MAX
    b = min(int(np.floor(u)), n - 2)
    t = min(max(u - b, 0.0), 1.0)
    w = sched[:, b] + (sched[:, b + 1] - sched[:, b]) * t * t * (3.0 - 2.0 * t)
    sigma = float(g["sigma"]) * np.exp(w[0])

    def rate(gamma, offset):
        rho0 = gamma * float(g["sigma"]) * dt / coopjax.gains.EULER_BOUND
        return coopjax.gains.EULER_BOUND / (1.0 + np.exp(-(np.log(rho0 / (1.0 - rho0)) + offset))) / (sigma * dt)

    return {**g, "sigma": sigma, "gamma_d": rate(g["gamma_d"], w[1:1 + j]), "gamma_k": rate(g["gamma_k"], w[1 + j:])}


#: The allocations the NumPy tick implements (`coopjax.allocations` of the same names).
NUMPY_ALLOCATIONS = ("pinv", "torque_weighted")


def controller_tick(config, model, gains, state, meas, ref, adaptive=True, torque_limit=None):
    """The tick of `coopjax.controller.controller_tick` in NumPy: returns (τ (N,),
    (e_I, d̂, K̂) of the next tick, dict of e_p, f_hat_h, h, wrench, ok).

    x_dot = W v, Ẇv, y of (9), f̂_H of (5), τ by the closed form (14) (or, with
    config.allocation "torque_weighted", f from the KKT system of `torque_weighted_wrench`
    and τ = J_R^T f + u_R, falling back to the paper's G^+ where an arm's J_i has a singular
    value at or below config.min_singular_value, as the JAX tick), h of (10) and the
    forward-Euler step of e_I, d̂, K̂
    (σ-modification, spec §7, with the gain schedule (S1) where the gains have one; the
    windup remedies of `coopjax.laws` and the allocations users register are JAX only:
    refused, naming them).
    Where T_L or J_R^p is singular the tick returns the static hold J_R^T G^+ b_L + b_R and
    keeps the state; where J_H is singular f̂_H = h = 0 (as the JAX tick).
    """
    if config.law != "sigma":
        raise ValueError(f"the NumPy baseline implements the adaptive law 'sigma' (10), got {config.law!r}")
    if config.allocation not in NUMPY_ALLOCATIONS:
        raise ValueError(f"the NumPy baseline implements the allocations {list(NUMPY_ALLOCATIONS)}, "
                         f"got {config.allocation!r}")
    weighted = config.allocation == "torque_weighted"
    if weighted and torque_limit is None:
        raise ValueError("the torque-weighted allocation needs torque_limit, the effort limits τ_max (N,)")
    md, g, st, m, r = _np(model), _np(gains), _np(state), _np(meas), _np(ref)
    n = md["grasp_points"].shape[0]
    lin = np.concatenate([6 * i + np.arange(3) for i in range(n)])
    theta, omega = m["load_rpy"], m["load_ang_vel"]
    rot = rpy_rotation(theta)
    attitude_ok = abs(np.cos(theta[1])) > config.min_cos_pitch and abs(np.cos(r["x"][4])) > config.min_cos_pitch
    t_l = rate_matrix(theta)
    jac_p = m["robot_jacobian"][lin]
    arm_ok = np.linalg.svd(jac_p, compute_uv=False).min() > config.min_singular_value
    jac_h = m["human_jacobian"]
    human_ok = np.linalg.svd(jac_h, compute_uv=False).min() > config.min_singular_value

    inertia_w = rot @ np.diag(md["inertia"]) @ rot.T
    big_m = _block_diag(md["mass"] * np.eye(3), inertia_w)
    b_l = np.concatenate([[0.0, 0.0, md["mass"] * G0], np.cross(omega, inertia_w @ omega)])
    grasp = np.hstack([np.block([[np.eye(3), np.zeros((3, 3))], [_hat(p - m["load_pos"]), np.eye(3)]])
                       for p in m["ee_pos"]])
    grasp_pinv = np.linalg.pinv(grasp)
    hold = m["robot_jacobian"].T @ (grasp_pinv @ b_l) + m["robot_bias"]
    keep = (st["e_int"], st["d_hat"], st["k_hat"])
    if not (attitude_ok and arm_ok):
        return hold, keep, {"e_p": r["x"] - _x(m), "f_hat_h": np.zeros(6), "h": np.zeros(7), "ok": False}

    t_inv = np.linalg.inv(t_l)
    theta_dot = t_inv @ omega
    x = _x(m)
    x_dot = np.concatenate([m["load_vel"], theta_dot, jac_p @ m["gamma_dot"]])
    w_dot_v = np.concatenate([np.zeros(3), -t_inv @ rate_matrix_dot(theta, theta_dot) @ t_inv @ omega,
                              m["robot_bias_acceleration"][lin]])
    e_p = r["x"] - x
    e_p[3:6] = np.mod(e_p[3:6] + np.pi, 2 * np.pi) - np.pi
    e_d = r["x_dot"] - x_dot

    g1, g2, g3 = np.diag(g["gamma1"]), np.diag(g["gamma2"]), np.diag(g["gamma3"])
    eye = np.eye(len(x))
    gam_i, gam_p, gam_d = g1 + g3 @ g2 @ g1 + g3, g2 @ g1 + g3 @ g1 + g3 @ g2 + 2 * eye, g1 + g2 + g3
    y = r["x_ddot"] - w_dot_v + gam_i @ st["e_int"] + gam_p @ e_p + gam_d @ e_d

    k_hat = np.diag(st["k_hat"]) if st["k_hat"].ndim == 1 else st["k_hat"]
    human_grasp = np.block([[np.eye(3), np.zeros((3, 3))], [_hat(rot @ md["human_grasp_point"]), np.eye(3)]])
    f_hat_h = np.linalg.pinv(jac_h.T) @ (st["d_hat"] - k_hat @ m["human_delta"]) if human_ok else np.zeros(6)

    lifted_t = _block_diag(np.eye(3), t_l)
    jt_gp = m["robot_jacobian"].T @ grasp_pinv
    # the tick's fallback: an arm's J_i with a singular value at or below the threshold takes G^+
    allocation_ok = not weighted or all(np.linalg.svd(j, compute_uv=False).min() > config.min_singular_value
                                        for j in m["robot_jacobian"].reshape(n, 6, -1))
    if weighted and allocation_ok:
        u_load = big_m @ lifted_t @ y[:6] + b_l - human_grasp @ f_hat_h
        u_robot = m["robot_inertia"] @ np.linalg.pinv(jac_p) @ y[6:] + m["robot_bias"]
        wrench = torque_weighted_wrench(m["robot_jacobian"], grasp, u_load, u_robot, torque_limit)
        tau = m["robot_jacobian"].T @ wrench + u_robot
    else:
        lam = np.hstack([jt_gp @ big_m @ lifted_t, m["robot_inertia"] @ np.linalg.pinv(jac_p)])
        tau = lam @ y + jt_gp @ (b_l - human_grasp @ f_hat_h) + m["robot_bias"]
        wrench = grasp_pinv @ (big_m @ lifted_t @ y[:6] + b_l - human_grasp @ f_hat_h)

    z1 = -g1 @ st["e_int"] - e_p
    z2 = -g2 @ z1 + st["e_int"] + g1 @ e_p + e_d
    lifted_t_inv_t = _block_diag(np.eye(3), t_inv.T)
    h = (np.linalg.pinv(jac_h) @ human_grasp.T @ np.linalg.inv(big_m) @ lifted_t_inv_t @ z2[:6]
         if human_ok else np.zeros(7))
    dt = config.dt
    if g["schedule"].shape[-1]:
        if torque_limit is None:
            raise ValueError("gains with a schedule need torque_limit, the effort limits τ_max (N,)")
        g = scheduled_gains(g, np.max(np.abs(tau) / np.asarray(torque_limit, float)), dt)
    sigma = float(g["sigma"])
    e_int = st["e_int"] + dt * e_p
    d_hat, k_next = st["d_hat"], st["k_hat"]
    if bool(adaptive):
        d_hat = d_hat - dt * g["gamma_d"] * (h + sigma * (d_hat - md["disturbance_prior"]))
        if k_next.ndim == 1:
            k_next = k_next + dt * g["gamma_k"] * (h * m["human_delta"] - sigma * (k_next - md["stiffness_prior"]))
        else:
            k_next = k_next + dt * np.diag(g["gamma_k"]) @ (np.outer(h, m["human_delta"])
                                                             - sigma * (k_next - md["stiffness_prior"]))
    new = (e_int, d_hat, k_next)
    if not (np.all(np.isfinite(tau)) and all(np.all(np.isfinite(a)) for a in new)):
        return np.where(np.isfinite(hold), hold, 0.0), keep, {"e_p": e_p, "f_hat_h": f_hat_h, "h": h, "ok": False}
    return tau, new, {"e_p": e_p, "f_hat_h": f_hat_h, "h": h, "wrench": wrench, "ok": True,
                      "allocation_ok": allocation_ok}


def _x(m):
    return np.concatenate([m["load_pos"], m["load_rpy"], m["ee_pos"].reshape(-1)])


def _bump(x):
    return np.where(np.abs(x) < 1.0, (1.0 - x * x) ** 2, 0.0)


class CLoop:
    """The closed loop of `coopjax.rollout` on MuJoCo C, one scenario at a time.

    Each tick: `mj_fwdPosition` + `mj_fwdVelocity` at the current state give the
    measurements, the NumPy `controller_tick` the torque, the person's command follows
    `coopjax.human`, and `substeps` calls of `mj_step` hold both (zero-order hold).  Sensor
    and force noise, when a scenario has any, are drawn from NumPy's generator seeded with
    `seed` (the same distribution as the JAX loop, other draws).  No measurement delay.
    """

    def __init__(self, config=None, source=None, timestep: float = DEFAULT_TIMESTEP, effort_scale: float = 1.0):
        self.config = config or LoopConfig()
        if self.config.delay_ticks:
            raise ValueError("CLoop supports LoopConfig.delay_ticks = 0 only")
        model, idx = load_scene(source)
        model, idx = scale_effort_limits(copy.deepcopy(model), idx, effort_scale)
        self.model = model
        self.model.opt.timestep = timestep
        self.idx = idx
        cat = lambda per_arm: np.concatenate([np.asarray(q) for q in per_arm])  # noqa: E731
        self.robot_qpos, self.robot_dofs = cat(idx.arm_qpos), cat(idx.arm_dofs)
        self.robot_actuators = cat(idx.arm_actuators)
        self.human_actuators = np.asarray(idx.human_actuators)
        self.mu_qpos, self.delta_qpos = np.asarray(idx.human_mu_qpos), np.asarray(idx.human_delta_qpos)
        self.delta_dofs = np.asarray(idx.human_delta_dofs)
        self.human_joints = self.model.dof_jntid[self.delta_dofs]
        self.load_qpos, self.load_dofs = np.asarray(idx.load_qpos), np.asarray(idx.load_dofs)
        self.limit = idx.robot_torque_limit

    def _measure(self, m, d):
        nv, dofs = m.nv, self.robot_dofs
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)
        full = np.zeros((nv, nv))
        mujoco.mj_fullM(m, d, full)
        jacp, jacr, dp, dr = (np.zeros((3, nv)) for _ in range(4))
        jac, bias_acc = [], []
        gamma_dot = d.qvel[dofs].copy()
        for site in self.idx.ee_sites:
            mujoco.mj_jacSite(m, d, jacp, jacr, site)
            jac.append(np.vstack([jacp, jacr])[:, dofs])
            mujoco.mj_jacDot(m, d, dp, dr, d.site_xpos[site], m.site_bodyid[site])
            bias_acc.append(np.vstack([dp, dr])[:, dofs] @ gamma_dot)
        mujoco.mj_jacSite(m, d, jacp, jacr, self.idx.hand_site)
        quat = d.qpos[self.load_qpos[3:7]]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat / np.linalg.norm(quat))
        rot = rot.reshape(3, 3)
        rpy = np.array([np.arctan2(rot[2, 1], rot[2, 2]), np.arcsin(np.clip(-rot[2, 0], -1, 1)),
                        np.arctan2(rot[1, 0], rot[0, 0])])
        mu, delta = d.qpos[self.mu_qpos].copy(), d.qpos[self.delta_qpos].copy()
        meas = Measurements(gamma_dot=gamma_dot, robot_inertia=full[np.ix_(dofs, dofs)], robot_bias=d.qfrc_bias[dofs].copy(),
                     ee_pos=d.site_xpos[list(self.idx.ee_sites)].copy(), robot_jacobian=np.vstack(jac),
                     robot_bias_acceleration=np.concatenate(bias_acc), load_pos=d.qpos[self.load_qpos[:3]].copy(),
                     load_rpy=rpy, load_vel=d.qvel[self.load_dofs[:3]].copy(),
                     load_ang_vel=rot @ d.qvel[self.load_dofs[3:6]], human_delta=delta,
                     human_jacobian=np.vstack([jacp, jacr])[:, self.delta_dofs])
        return meas, mu + delta, d.site_xpos[self.idx.hand_site].copy()

    def rollout(self, gains, scenario, reference, n_ticks: int | None = None, seed: int = 0,
                controller=None) -> dict:
        """Run one scenario (an unbatched `Scenario`) for `n_ticks` (default: all of the
        reference).  Returns NumPy records: x (T, S) true state, x_ref (T, S), tau (T, N)
        commanded torques, ok (T,), and diverged, diverged_tick, physics_steps.

        controller: None runs the NumPy tick with `gains` and the scenario's model; or a
        tick of another make (the exported one of `coopjax.sil`): an object with
        ``initial_state()`` and ``__call__(meas, ref, state) -> (τ (N,), next state,
        diagnostics with "ok" and "e_p")``, `Measurements` and `References` of NumPy arrays."""

        cfg, ccfg = self.config, self.config.controller
        person, noise = _np(scenario.human), _np(scenario.noise)
        refs = {k: np.asarray(getattr(reference.refs, k)) for k in ("x", "x_dot", "x_ddot")}
        t_all, hand_ref = np.asarray(reference.t), np.asarray(reference.hand)
        total = len(t_all)
        n_ticks = total if n_ticks is None else min(n_ticks, total)
        m = copy.deepcopy(self.model)
        k = person["stiffness"]
        m.jnt_stiffness[self.human_joints] = k
        m.dof_damping[self.delta_dofs] = person["damping_ratio"] * k
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, self.idx.grasp_key)
        d.qvel[:] = 0.0
        d.ctrl[:] = 0.0
        d.eq_active[self.idx.human_weld] = bool(person["holds"])
        if controller is None:
            s0 = initial_state(scenario.model)
            state = ControllerState(*(np.asarray(a) for a in (s0.e_int, s0.d_hat, s0.k_hat, s0.law_state)))
        else:
            state = controller.initial_state()
        follow = d.qpos[self.mu_qpos] + d.qpos[self.delta_qpos]
        rng = np.random.default_rng(seed)
        lead = int(np.round(float(person["assist_lead"]) / ccfg.dt))
        s_dim = refs["x"].shape[1]
        out = {"x": np.zeros((n_ticks, s_dim)), "x_ref": refs["x"][:n_ticks].copy(),
               "tau": np.zeros((n_ticks, len(self.robot_dofs))), "ok": np.zeros(n_ticks, bool)}
        diverged, diverged_tick = False, total
        sd = {k: float(v) for k, v in noise.items()}
        adaptive = bool(np.asarray(scenario.adaptive))
        for tick in range(n_ticks):
            meas, eta, hand = self._measure(m, d)
            x_true = _x(_np(meas))
            if any(sd.values()):
                noisy = {"gamma_dot": meas.gamma_dot + sd["joint_rate"] * rng.standard_normal(meas.gamma_dot.shape)}
                for f in ("load_pos", "load_rpy", "load_vel", "load_ang_vel"):
                    noisy[f] = getattr(meas, f) + sd[f] * rng.standard_normal(3)
                noisy["human_delta"] = meas.human_delta + sd["deflection"] * rng.standard_normal(7)
                meas = dataclasses.replace(meas, **noisy)
            ref = References(refs["x"][tick], refs["x_dot"][tick], refs["x_ddot"][tick])
            if controller is None:
                tau, new, diag = controller_tick(ccfg, scenario.model, gains, state, meas, ref, adaptive, self.limit)
                state = ControllerState(*new, law_state=state.law_state)
            else:
                tau, state, diag = controller(meas, ref, state)

            t = t_all[tick]
            ahead = hand_ref[min(max(tick + lead, 0), total - 1)]
            assist = person["assist_gain"] * (ahead - hand)
            assist = assist * min(1.0, float(person["max_force"]) / np.sqrt(assist @ assist + 1e-12))
            pulses = np.sum((person["pulse_forces"] * _bump((t - person["pulse_times"]) / person["pulse_width"]))[:, None]
                            * person["pulse_directions"], axis=0)
            shake = person["shake_force"] * np.sin(2 * np.pi * person["shake_frequency"] * t) * person["shake_direction"]
            force = assist + pulses + shake + person["force_noise"] * rng.standard_normal(3)
            command = follow + (meas.human_jacobian[:3].T @ force) / k
            follow = follow + (1.0 - np.exp(-ccfg.dt / person["follow_time"])) * (eta - follow)

            d.ctrl[self.robot_actuators] = tau
            d.ctrl[self.human_actuators] = command
            mujoco.mj_step(m, d, cfg.substeps)
            out["x"][tick], out["tau"][tick], out["ok"][tick] = x_true, tau, diag["ok"]
            finite = np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
            if not finite or not diag["ok"] or np.max(np.abs(diag["e_p"])) > cfg.max_error:
                diverged, diverged_tick = True, tick
                out = {key: v[:tick + 1] for key, v in out.items()}
                break
        out.update(diverged=diverged, diverged_tick=diverged_tick, physics_steps=len(out["x"]) * cfg.substeps)
        return out
