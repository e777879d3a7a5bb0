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
import numpy as np

from coopjax import load as L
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
        if np.any(np.abs(np.cos(a[:, 1])) <= 1e-3):
            raise ValueError("waypoints.rpy pitch (column 1) must stay inside (-90°, 90°)")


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
    rot = L.rpy_rotation(theta_r)
    rate = L.rate_matrix(theta_r)
    omega = rate @ theta_dot
    omega_dot = rate @ theta_ddot + L.rate_matrix_dot(theta_r, theta_dot) @ theta_dot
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
    return s_r + L.rpy_rotation(theta_r) @ human_grasp_point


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


def sample(waypoints: Waypoints, grasp_points, human_grasp_point, duration: float, dt: float,
           workspace=None, dtype=None) -> ReferenceTrajectory:
    """Sample the consistent references at t = 0, dt, ..., < duration, and refuse them if they
    reach pitch ±90° or (given a `Workspace`) leave the reach of an arm or of the person."""
    if not (duration > 0 and dt > 0):
        raise ValueError(f"duration and dt must be > 0 s, got {duration}, {dt}")
    n = int(round(duration / dt))
    t = jnp.arange(n, dtype=dtype or jnp.result_type(float)) * dt
    gp = jnp.asarray(grasp_points, dtype=t.dtype)
    hp = jnp.asarray(human_grasp_point, dtype=t.dtype)

    def one(ti):
        s, sd, sdd, th, thd, thdd = load_reference(waypoints, ti)
        return consistent_references(s, sd, sdd, th, thd, thdd, gp), human_point_reference(s, th, hp)

    refs, hand = jax.jit(jax.vmap(one))(t)
    validate_references(refs)
    traj = ReferenceTrajectory(t=t, refs=refs, hand=hand)
    if workspace is not None:
        workspace.check(traj)
    return traj


@dataclasses.dataclass(frozen=True)
class Workspace:
    """Where the grasp points can go: arm i reaches points within `arm_reach[i]` of its
    shoulder `arm_shoulders[i]` (the J2 axis), the person within `human_reach` of their
    shoulder.  `margin` (< 1) keeps references off the fully stretched, singular arm;
    `human_margin` is tighter because the estimate (5) and the regressor of (10) go through
    (J_H J_H^T)^-1, whose size grows without bound as the person's arm straightens."""

    arm_shoulders: tuple
    arm_reach: tuple
    human_shoulder: tuple
    human_reach: float
    margin: float = 0.95
    human_margin: float = 0.85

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

    def _refuse(self, dist, reach, what, who, t, margin=None):
        margin = self.margin if margin is None else margin
        far = np.flatnonzero(dist > margin * reach)
        if far.size:
            k = int(far[0])
            raise ValueError(f"{what} leaves the reachable workspace of {who} at t = {t[k]:.2f} s: "
                             f"{dist[k]:.3f} m from the shoulder; allowed: <= {margin:.2f} x reach "
                             f"{reach:.3f} m")


def workspace_of_scene(mj_model, index, samples: int = 4000, seed: int = 0) -> Workspace:
    """Shoulders and reach measured on the MuJoCo model: the shoulder is each arm's second
    joint anchor (the human's first), the reach the largest shoulder-to-grasp-point distance
    over `samples` random joint configurations within the joint ranges."""
    import mujoco

    data = mujoco.MjData(mj_model)
    data.qpos[:] = mj_model.key_qpos[index.grasp_key]
    mujoco.mj_forward(mj_model, data)
    rng = np.random.default_rng(seed)

    def joint_of(qadr):
        return int(np.flatnonzero(mj_model.jnt_qposadr == qadr)[0])

    def reach(qadrs, shoulder_joint, site):
        anchor = data.xanchor[shoulder_joint].copy()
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

    arms = [reach(q, joint_of(q[1]), s) for q, s in zip(index.arm_qpos, index.ee_sites)]
    human_q = tuple(index.human_mu_qpos) + tuple(index.human_delta_qpos)
    h_anchor, h_reach = reach(human_q, joint_of(index.human_mu_qpos[0]), index.hand_site)
    return Workspace(arm_shoulders=tuple(a for a, _ in arms), arm_reach=tuple(r for _, r in arms),
                     human_shoulder=h_anchor, human_reach=h_reach)
