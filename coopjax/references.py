"""Load references and the consistent grasp-point references (spec section 10).

A load reference is a chain of waypoints (s_k, Θ_k) at times t_k, joined by minimum-jerk
quintic segments: position, velocity and acceleration are continuous (C²), and zero
velocity and acceleration at each waypoint.  The grasp-point references follow from the
load reference and the grasp offsets r_i^B:

    p_r,i = s_r + R(Θ_r) r_i^B,  ṗ_r,i = ṡ_r + ω_r × ρ_i,
    p̈_r,i = s̈_r + ω̇_r × ρ_i + ω_r × (ω_r × ρ_i),   ρ_i = R(Θ_r) r_i^B,
    ω_r = T_L(Θ_r) Θ̇_r,  ω̇_r = T_L Θ̈_r + Ṫ_L Θ̇_r.

The attitude block of x_r holds Θ_r and its RPY rates, not ω_r.  World frame throughout.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from coopjax import load_model
from coopjax import precision
from coopjax.controller import References, validate_references


@dataclasses.dataclass(frozen=True)
class Waypoints:
    """times: (K,) strictly increasing (s), from 0.  positions: (K, 3) s_k (m), world.
    rpy: (K, 3) Θ_k (rad).  The reference holds the last waypoint after times[-1]."""

    times: tuple
    positions: tuple
    rpy: tuple

    def __post_init__(self):
        t, p, a = (np.asarray(v, dtype=float) for v in (self.times, self.positions, self.rpy))
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"waypoints.times must hold at least 2 times, got shape {t.shape}")
        if t[0] != 0.0 or np.any(np.diff(t) <= 0):
            raise ValueError(f"waypoints.times must start at 0 and increase strictly, got {t.tolist()}")
        for name, v in (("positions", p), ("rpy", a)):
            if v.shape != (t.size, 3) or not np.all(np.isfinite(v)):
                raise ValueError(f"waypoints.{name} must be finite with shape ({t.size}, 3), got shape {v.shape}")
        # Each minimum-jerk segment moves monotonically from one waypoint to the next, so
        # pitch stays inside (-90°, 90°) everywhere exactly when it does at every waypoint;
        # a waypoint beyond ±90° would make the segment to it cross the singularity between
        # two samples.
        bad = np.flatnonzero(np.abs(a[:, 1]) >= np.pi / 2 - 1e-3)
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"waypoints.rpy pitch (column 1) must lie inside (-90°, 90°) at every waypoint (the "
                             f"segments between waypoints then stay inside); waypoint {k} has "
                             f"{np.degrees(a[k, 1]):.1f}°")


def _min_jerk(tau):
    """Quintic 10τ³ - 15τ⁴ + 6τ⁵ and its first two derivatives in τ."""
    return (10 * tau**3 - 15 * tau**4 + 6 * tau**5, 30 * tau**2 - 60 * tau**3 + 30 * tau**4,
            60 * tau - 180 * tau**2 + 120 * tau**3)


def load_reference(waypoints: Waypoints, t: jax.Array):
    """(s_r, ṡ_r, s̈_r, Θ_r, Θ̇_r, Θ̈_r) at time t, each (3,): minimum-jerk segments."""
    times = jnp.asarray(waypoints.times, dtype=jnp.result_type(t, float))
    pos = jnp.asarray(waypoints.positions, dtype=times.dtype)
    rpy = jnp.asarray(waypoints.rpy, dtype=times.dtype)
    k = jnp.clip(jnp.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
    dur = times[k + 1] - times[k]
    tau = jnp.clip((t - times[k]) / dur, 0.0, 1.0)
    inside = (t >= times[k]) & (t <= times[k + 1])
    f, fd, fdd = _min_jerk(tau)
    fd, fdd = jnp.where(inside, fd / dur, 0.0), jnp.where(inside, fdd / dur**2, 0.0)

    def seg(v):
        dv = v[k + 1] - v[k]
        return v[k] + f * dv, fd * dv, fdd * dv

    return seg(pos) + seg(rpy)


def consistent_references(s_r, s_dot, s_ddot, theta_r, theta_dot, theta_ddot, grasp_points: jax.Array) -> References:
    """x_r = [s_r; Θ_r; p_r,1; ...; p_r,n] and its two derivatives (spec §10).

    grasp_points: (n, 3) r_i^B.  Returns `References` with (S,) fields.
    """
    rot = load_model.rpy_rotation(theta_r)
    rate = load_model.rate_matrix(theta_r)
    omega = rate @ theta_dot
    omega_dot = rate @ theta_ddot + load_model.rate_matrix_dot(theta_r, theta_dot) @ theta_dot
    rho = grasp_points @ rot.T
    p = s_r + rho
    p_dot = s_dot + jnp.cross(omega, rho)
    p_ddot = s_ddot + jnp.cross(omega_dot, rho) + jnp.cross(omega, jnp.cross(omega, rho))
    return References(
        x=jnp.concatenate([s_r, theta_r, p.reshape(-1)]),
        x_dot=jnp.concatenate([s_dot, theta_dot, p_dot.reshape(-1)]),
        x_ddot=jnp.concatenate([s_ddot, theta_ddot, p_ddot.reshape(-1)]),
    )


def human_point_reference(s_r, theta_r, human_grasp_point):
    """(3,) q_r = s_r + R(Θ_r) r_H^B, where the hand is when the load is on its reference."""
    return s_r + load_model.rpy_rotation(theta_r) @ human_grasp_point


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ReferenceTrajectory:
    """References sampled at the control ticks.

    t: (T,) tick times (s).  refs: `References` with (T, S) fields.
    hand: (T, 3) q_r, the hand's point on the reference load (used by assisting people).
    """

    t: jax.Array
    refs: References
    hand: jax.Array

    @property
    def n_ticks(self) -> int:
        return self.t.shape[0]


def held(reference: ReferenceTrajectory, n_ticks: int) -> ReferenceTrajectory:
    """The reference over n_ticks (>= its own) ticks, every field held at its last sample
    beyond its end.

    A closed loop run over the first ticks of the held reference is the run over the
    original: it reads the ticks it runs, and an assisting person's look-ahead, clipped to
    the last tick, finds the same last sample.  Programs handed references held to one
    length compile once for runs of any duration up to it (`coopjax.batch.stream`)."""
    n = reference.n_ticks
    if not (isinstance(n_ticks, int) and n_ticks >= n):
        raise ValueError(f"n_ticks must be an integer >= the reference's {n} ticks, got {n_ticks!r}")
    return jax.tree_util.tree_map(
        lambda a: np.concatenate([a, np.repeat(np.asarray(a)[-1:], n_ticks - n, axis=0)]), reference)


def sample(waypoints: Waypoints, grasp_points, human_grasp_point, duration: float, dt: float,
           workspace=None, dtype=None) -> ReferenceTrajectory:
    """Sample the consistent references at t = 0, dt, ..., < duration, and refuse them if they
    reach pitch ±90° or (given a `Workspace`) leave the reach of an arm or of the person."""
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number of seconds > 0, got {dt}")
    if not (np.isfinite(duration) and duration >= dt):
        raise ValueError(f"duration (--duration) must be a finite number of seconds, at least one control tick "
                         f"({dt:g} s), got {duration}")
    n = int(round(duration / dt))
    t = jnp.arange(n, dtype=dtype or jnp.result_type(float)) * dt
    gp = jnp.asarray(grasp_points, dtype=t.dtype)
    hp = jnp.asarray(human_grasp_point, dtype=t.dtype)

    def one(ti):
        s, sd, sdd, th, thd, thdd = load_reference(waypoints, ti)
        return consistent_references(s, sd, sdd, th, thd, thdd, gp), human_point_reference(s, th, hp)

    refs, hand = precision.jit(jax.vmap(one))(t)
    validate_references(refs)
    traj = ReferenceTrajectory(t=t, refs=refs, hand=hand)
    if workspace is not None:
        workspace.check(traj)
    return traj


@dataclasses.dataclass(frozen=True)
class Workspace:
    """Where the grasp points can go.

    Reach: arm i reaches points within `arm_reach[i]` of its shoulder `arm_shoulders[i]`
    (the point of the J1 axis at the height of the J2 axis), the person within `human_reach`
    of their shoulder.  `margin` (< 1) keeps references off the fully stretched arm;
    `human_margin` is tighter because the estimate (5) and the regressor of (10) go through
    (J_H J_H^T)^-1, whose size grows without bound as the person's arm straightens.

    Pose (given `mj_model` and `index`): an arm welded to the load must hold the grasp
    pose, position and orientation, that the load's reference pose gives its end effector.
    Reach alone does not say that it can (the orientation is fixed by the weld), so the
    check solves that inverse kinematics along the reference, every `every` ticks from the
    ``grasp`` keyframe on, and refuses a reference on which an arm cannot hold its grasp
    or comes closer to a singular configuration than `min_arm_singular_value`: the
    smallest singular value of the arm's 6 x N_i Jacobian J_i (world frame, m and rad
    mixed as in (12)-(14)).  Near zero J_R^+ of the allocation (12)-(13) grows without
    bound and the joint torques with it.
    """

    arm_shoulders: tuple
    arm_reach: tuple
    human_shoulder: tuple
    human_reach: float
    margin: float = 0.95
    human_margin: float = 0.85
    mj_model: object = None
    index: object = None
    min_arm_singular_value: float = 0.05
    every: int = 5

    def check(self, traj: ReferenceTrajectory) -> None:
        x = np.asarray(traj.refs.x)
        n = len(self.arm_shoulders)
        for i in range(n):
            p = x[:, 6 + 3 * i: 9 + 3 * i]
            dist = np.linalg.norm(p - np.asarray(self.arm_shoulders[i]), axis=1)
            self._refuse(dist, self.arm_reach[i], f"references.x p_r,{i + 1} (entries {6 + 3 * i}-{8 + 3 * i})",
                         f"arm {i + 1}", np.asarray(traj.t))
        dist = np.linalg.norm(np.asarray(traj.hand) - np.asarray(self.human_shoulder), axis=1)
        self._refuse(dist, self.human_reach, "the hand point q_r = s_r + R(Θ_r) r_H^B", "the person",
                     np.asarray(traj.t), self.human_margin)
        if self.mj_model is not None:
            t = np.asarray(traj.t)
            sv = arm_conditioning(self.mj_model, self.index, x[:, :6], every=self.every)
            low = np.argwhere(~(sv >= self.min_arm_singular_value))  # NaN: the pose cannot be held
            if low.size:
                k, i = (int(v) for v in low[0])
                what = ("cannot hold its grasp pose" if not np.isfinite(sv[k, i]) else
                        f"comes within {sv[k, i]:.3g} of a singular configuration (smallest singular value of J_{i + 1})")
                raise ValueError(f"references.x (the load pose s_r, Θ_r) at t = {t[k * self.every]:.2f} s: arm {i + 1} "
                                 f"{what}; allowed: >= {self.min_arm_singular_value:g}")

    def _refuse(self, dist, reach, what, who, t, margin=None):
        margin = self.margin if margin is None else margin
        far = np.flatnonzero(dist > margin * reach)
        if far.size:
            k = int(far[0])
            raise ValueError(f"{what} leaves the reachable workspace of {who} at t = {t[k]:.2f} s: "
                             f"{dist[k]:.3f} m from the shoulder; allowed: <= {margin:.2f} x reach "
                             f"{reach:.3f} m")


#: Inverse kinematics of a welded grasp along a reference: residual that counts as held
#: (m and rad), Newton iterations per sample, damping of the least squares.
GRASP_IK_TOL, GRASP_IK_ITERATIONS, GRASP_IK_DAMPING = 1e-8, 60, 1e-8


def arm_conditioning(mj_model, index, load_pose, every: int = 1) -> np.ndarray:
    """Smallest singular value of each arm's Jacobian J_i (6 x N_i, world frame) at the
    joint angles that hold its welded grasp pose while the load is at `load_pose`.

    load_pose: (T, 6) rows [s; Θ] (m, rad; RPY with R = Rz Ry Rx).  Every `every`-th row is
    solved by damped Newton on the 6-D pose error, from the ``grasp`` keyframe and then from
    the previous row's solution (so the arm stays on one branch, as the closed loop does).
    Returns (ceil(T / every), n_arms); NaN where the pose cannot be held
    (residual > `GRASP_IK_TOL`)."""
    m, d = mj_model, mujoco.MjData(mj_model)
    d.qpos[:] = m.key_qpos[index.grasp_key]
    load_q = np.asarray(index.load_qpos)
    rows = np.asarray(load_pose, dtype=float)[::every]
    out = np.zeros((len(rows), index.n_arms))
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    quat, err_quat = np.zeros(4), np.zeros(4)
    for k, (s, theta) in enumerate(zip(rows[:, :3], rows[:, 3:6])):
        d.qpos[load_q[:3]] = s
        mujoco.mju_mat2Quat(quat, np.asarray(load_model.rpy_rotation(jnp.asarray(theta))).reshape(-1))
        d.qpos[load_q[3:7]] = quat
        for i in range(index.n_arms):
            qadr, dofs = list(index.arm_qpos[i]), list(index.arm_dofs[i])
            ee, target = index.ee_sites[i], index.grasp_sites[i]
            for _ in range(GRASP_IK_ITERATIONS):
                mujoco.mj_kinematics(m, d)
                mujoco.mj_comPos(m, d)
                rot_err = d.site_xmat[target].reshape(3, 3) @ d.site_xmat[ee].reshape(3, 3).T
                mujoco.mju_mat2Quat(err_quat, rot_err.reshape(-1))
                w = np.zeros(3)
                mujoco.mju_quat2Vel(w, err_quat, 1.0)
                err = np.concatenate([d.site_xpos[target] - d.site_xpos[ee], w])
                mujoco.mj_jacSite(m, d, jacp, jacr, ee)
                jac = np.vstack([jacp, jacr])[:, dofs]
                if np.linalg.norm(err) < GRASP_IK_TOL:
                    break
                step = jac.T @ np.linalg.solve(jac @ jac.T + GRASP_IK_DAMPING * np.eye(6), err)
                d.qpos[qadr] += np.clip(step, -0.2, 0.2)
            out[k, i] = np.linalg.svd(jac, compute_uv=False)[-1] if np.linalg.norm(err) < GRASP_IK_TOL else np.nan
    return out


def workspace_of_scene(mj_model, index, samples: int = 4000, seed: int = 0) -> Workspace:
    """Shoulders and reach measured on the MuJoCo model: an arm's shoulder is its J2 anchor
    projected onto the J1 axis (on the HEBI arm the J2 anchor sits 0.0825 m off that axis and
    turns with J1; the point on the axis does not, so the reach is a sphere about it), the
    person's the anchor of their first joint; the reach is the largest shoulder-to-grasp-point
    distance over `samples` random joint configurations within the joint ranges."""
    data = mujoco.MjData(mj_model)
    data.qpos[:] = mj_model.key_qpos[index.grasp_key]
    mujoco.mj_forward(mj_model, data)
    rng = np.random.default_rng(seed)

    def joint_of(qadr):
        return int(np.flatnonzero(mj_model.jnt_qposadr == qadr)[0])

    def on_axis(base_joint, shoulder_joint):
        a1, u1 = data.xanchor[base_joint], data.xaxis[base_joint]
        return a1 + np.dot(data.xanchor[shoulder_joint] - a1, u1) * u1

    def reach(qadrs, anchor, site):
        lo, hi = mj_model.jnt_range[[joint_of(q) for q in qadrs]].T
        limited = mj_model.jnt_limited[[joint_of(q) for q in qadrs]].astype(bool)
        lo, hi = np.where(limited, lo, -np.pi), np.where(limited, hi, np.pi)
        probe = mujoco.MjData(mj_model)
        best = 0.0
        for _ in range(samples):
            probe.qpos[:] = data.qpos
            probe.qpos[list(qadrs)] = rng.uniform(lo, hi)
            mujoco.mj_kinematics(mj_model, probe)
            best = max(best, float(np.linalg.norm(probe.site_xpos[site] - anchor)))
        return tuple(anchor.tolist()), best

    arms = [reach(q, on_axis(joint_of(q[0]), joint_of(q[1])), s) for q, s in zip(index.arm_qpos, index.ee_sites)]
    human_q = tuple(index.human_mu_qpos) + tuple(index.human_delta_qpos)
    h_anchor, h_reach = reach(human_q, data.xanchor[joint_of(index.human_mu_qpos[0])].copy(), index.hand_site)
    return Workspace(arm_shoulders=tuple(a for a, _ in arms), arm_reach=tuple(r for _, r in arms),
                     human_shoulder=h_anchor, human_reach=h_reach, mj_model=mj_model, index=index)
