"""The physical plant: the cooperative scene stepped by MJX, and what the controller measures.

Inputs of a physics step: the robot joint torques tau (N,) (N = sum of N_i, arms in
order, joints proximal to distal), the human motor command mu_c (7,) (equilibrium angles
of the motor hinges, the person's neural input) and whether the human holds the load
(the ``weld_human`` row of ``eq_active``).  Torques beyond an actuator's effort limit are
clipped by MuJoCo (``ctrlrange``); `torque_saturation` reports by how much.

The state carried between steps is `PlantState` (qpos, qvel, the solver warm start), not
the whole ``mjx.Data``: that keeps a ``lax.scan`` carry small enough for reverse-mode
gradients.  Every function here is pure; callers jit and vmap.

Frames: everything is in the world frame {I} (z up, gravity -9.81 e_z) unless marked.
"""

from __future__ import annotations

import copy
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from coopjax import backends
from coopjax._pytree import pytree_dataclass, static_field
from coopjax._quaternions import compact_quaternions
from coopjax._xla import import_mjx
from coopjax.scene import DEFAULT_TIMESTEP, SceneIndex, load_scene, scale_effort_limits

mjx = import_mjx()


@pytree_dataclass
class PlantState:
    """What one physics step needs from the previous one.

    qpos: (nq,) generalized positions (load orientation as a unit quaternion, w first).
    qvel: (nv,) generalized velocities (load: world linear velocity, body-frame angular).
    qacc_warmstart: (nv,) last accelerations, the constraint solver's warm start.
    """

    qpos: jax.Array
    qvel: jax.Array
    qacc_warmstart: jax.Array


def _concat(per_arm) -> np.ndarray:
    """Join per-arm tuples of the index in arm order (the stacking of gamma, tau, J_R)."""
    return np.concatenate([np.asarray(q) for q in per_arm])


@pytree_dataclass
class Plant:
    """The MJX model of a cooperative scene with its index.

    model: mjx.Model of MJX's JAX implementation (a pytree: its array fields, e.g.
    ``dof_damping`` or ``body_mass``, can be replaced, batched or differentiated); the
    measurements are computed with it.  data: an ``mjx.Data`` template holding the shapes;
    each step fills in the state.  index: static addresses (`SceneIndex`).  warp: the same
    scene for MJX-Warp (`coopjax.backends.WarpPhysics`) when Warp steps the physics, None
    when the JAX implementation does (`backend`).
    """

    model: mjx.Model
    data: mjx.Data
    index: SceneIndex = static_field()
    warp: backends.WarpPhysics | None = None

    @property
    def backend(self) -> str:
        """The physics step's backend: "jax" or "warp" (`coopjax.backends`)."""
        return "jax" if self.warp is None else "warp"

    @property
    def robot_qpos(self) -> np.ndarray:
        """(N,) qpos addresses of all robot joints, arm 1 first."""
        return _concat(self.index.arm_qpos)

    @property
    def robot_dofs(self) -> np.ndarray:
        """(N,) dof addresses of all robot joints, arm 1 first."""
        return _concat(self.index.arm_dofs)

    @property
    def robot_actuators(self) -> np.ndarray:
        return _concat(self.index.arm_actuators)

    @property
    def torque_limit(self) -> np.ndarray:
        """(N,) effort limits of the robot actuators (N m)."""
        return self.index.robot_torque_limit

    @property
    def velocity_limit(self) -> np.ndarray:
        """(N,) speed limits of the robot joints (rad/s), as the scene declares them."""
        return _concat(self.index.velocity_limit)


def make_plant(source=None, timestep: float = DEFAULT_TIMESTEP, effort_scale: float = 1.0,
               backend: str = "jax") -> Plant:
    """Load a cooperative scene (see `coopjax.scene.load_scene`) into MJX.

    effort_scale: the robot actuators' effort limits times this (`scene.scale_effort_limits`;
    10 makes the unsaturated reference of the saturation study).
    backend: what steps the physics, "jax" (MJX's JAX implementation) or "warp" (MJX-Warp,
    float32, no derivatives; `coopjax.backends`).

    timestep: physics step in seconds (default 1e-3, i.e. 1 kHz).  It must resolve the
    weld time constant (``solref[0]`` >= 2 timestep), or MuJoCo's welds go unstable.
    The solver keeps ``iterations == 1``: reverse-mode gradients cannot pass MJX's solver
    while-loop otherwise, and with welds alone one Newton iteration solves the problem.
    """
    backends.check_backend(backend, "backend")
    model, index = load_scene(source)
    model = copy.deepcopy(model)  # the caller's MjModel keeps its own timestep
    model, index = scale_effort_limits(model, index, effort_scale)
    if not timestep > 0:
        raise ValueError(f"timestep must be > 0 s, got {timestep}")
    weld_tc = min(float(model.eq_solref[e, 0]) for e in (*index.arm_welds, index.human_weld))
    if weld_tc < 2 * timestep:
        raise ValueError(
            f"timestep {timestep} s is too coarse for the weld time constant {weld_tc} s "
            f"(solref[0]); allowed: timestep <= {weld_tc / 2} s"
        )
    model.opt.timestep = timestep
    if model.opt.iterations != 1:
        raise ValueError(f"option iterations must be 1 for differentiable steps, scene has {model.opt.iterations}")
    device = jax.local_devices()[0]  # on one of several hosts, device 0 is another host's
    mx = mjx.put_model(model, device=device)
    warp = backends.put_warp(model, device) if backend == "warp" else None
    return Plant(model=mx, data=mjx.make_data(mx, device=device), index=index, warp=warp)


def initial_state(plant: Plant, key: int | None = None) -> PlantState:
    """The state of keyframe `key` (default: the ``grasp`` keyframe), at rest."""
    key = plant.index.grasp_key if key is None else key
    qpos = jnp.asarray(plant.model.key_qpos[key], dtype=plant.data.qpos.dtype)
    zeros = jnp.zeros_like(plant.data.qvel)
    return PlantState(qpos=qpos, qvel=zeros, qacc_warmstart=zeros)


def initial_human_command(plant: Plant, key: int | None = None) -> jax.Array:
    """(7,) motor command that holds the human arm where keyframe `key` puts it."""
    key = plant.index.grasp_key if key is None else key
    return jnp.asarray(plant.model.key_ctrl[key][np.asarray(plant.index.human_actuators)], dtype=plant.data.qpos.dtype)


def _data(plant: Plant, state: PlantState) -> mjx.Data:
    return plant.data.replace(qpos=state.qpos, qvel=state.qvel, qacc_warmstart=state.qacc_warmstart)


def step_input(plant: Plant, state: PlantState, tau, human_command, human_holds) -> mjx.Data:
    """The mjx.Data one physics step starts from: `state` with the robot torques, the
    person's motor command and the hand weld on or off (arguments as in `step`)."""
    idx = plant.index
    ctrl = plant.data.ctrl
    ctrl = ctrl.at[plant.robot_actuators].set(tau).at[np.asarray(idx.human_actuators)].set(human_command)
    eq_active = plant.data.eq_active.at[idx.human_weld].set(jnp.asarray(human_holds, dtype=bool))
    return _data(plant, state).replace(ctrl=ctrl, eq_active=eq_active)


@compact_quaternions
def _step_data(plant: Plant, state: PlantState, tau, human_command, human_holds) -> mjx.Data:
    d = step_input(plant, state, tau, human_command, human_holds)
    if plant.warp is None:
        return mjx.step(plant.model, d)
    return backends.step_data(plant.warp, d.qpos, d.qvel, d.qacc_warmstart, d.ctrl, d.eq_active)


def _state(d: mjx.Data, dtype) -> PlantState:
    # Warp steps in float32; the state keeps the run's precision.
    return PlantState(qpos=d.qpos.astype(dtype), qvel=d.qvel.astype(dtype), qacc_warmstart=d.qacc_warmstart.astype(dtype))


def step(plant: Plant, state: PlantState, tau: jax.Array, human_command: jax.Array, human_holds) -> PlantState:
    """One physics step (Euler, implicit joint damping) of length ``model.opt.timestep``.

    tau: (N,) robot joint torques (N m), clipped to the effort limits.
    human_command: (7,) motor-hinge equilibrium angles mu_c (rad).
    human_holds: bool scalar; False switches the hand-to-load weld off.
    """
    return _state(_step_data(plant, state, tau, human_command, human_holds), state.qpos.dtype)


def _weld_rows(plant: Plant, eq_id: int) -> np.ndarray:
    """Rows of the constraint arrays that MJX gives equality `eq_id` (connects first, 3
    rows each, then welds, 6 rows each, in eq order)."""
    types = np.asarray(plant.model.eq_type)
    weld = int(mujoco.mjtEq.mjEQ_WELD)
    start = 3 * int(np.sum(types == int(mujoco.mjtEq.mjEQ_CONNECT))) + 6 * int(np.sum(types[:eq_id] == weld))
    return np.arange(start, start + 6)


def human_wrench(plant: Plant, d: mjx.Data) -> jax.Array:
    """(6,) f_H = [force; moment about q]: the wrench the hand applies on the load through
    the hand weld in the step that produced `d` (world frame; 0 while the weld is off)."""
    idx = plant.index
    dadr = np.asarray(idx.load_dofs)
    if plant.warp is None:
        rows = _weld_rows(plant, idx.human_weld)
        qfrc = d._impl.efc_J[rows].T @ d._impl.efc_force[rows]
    else:
        qfrc = backends.equality_generalized_force(d, idx.human_weld)
    rot = d.xmat[idx.load_body]
    force, moment_cog = qfrc[dadr[:3]], rot @ qfrc[dadr[3:6]]
    r_h = d.site_xpos[idx.hand_site] - d.xipos[idx.load_body]
    return jnp.concatenate([force, moment_cog - jnp.cross(r_h, force)])


def step_with_human_wrench(plant: Plant, state: PlantState, tau, human_command, human_holds):
    """`step`, and the human wrench f_H (6,) the step's constraint solver applied (see
    `human_wrench`): the true interaction wrench, for comparison with the estimate (5)."""
    d = _step_data(plant, state, tau, human_command, human_holds)
    return _state(d, state.qpos.dtype), human_wrench(plant, d).astype(state.qpos.dtype)


def weld_residuals(plant: Plant, state: PlantState, kin: mjx.Data | None = None) -> jax.Array:
    """(n + 1, 2) [position (m), angle (rad)] by which each weld (the arms', then the
    hand's) is violated: distance and rotation angle between its two sites.  `kin`: the
    `kinematics` of state.qpos, if already computed."""
    idx = plant.index
    d = kinematics(plant, state.qpos) if kin is None else kin
    pairs = list(zip(idx.ee_sites, idx.grasp_sites)) + [(idx.hand_site, idx.human_grasp_site)]
    out = []
    for a, b in pairs:
        rel = d.site_xmat[a].T @ d.site_xmat[b]
        cos = jnp.clip((jnp.trace(rel) - 1.0) / 2.0, -1.0, 1.0)
        # arccos is not differentiable at 1; the norm of the skew part gives the same angle.
        sin = 0.5 * jnp.linalg.norm(jnp.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]]))
        out.append(jnp.stack([jnp.linalg.norm(d.site_xpos[a] - d.site_xpos[b]), jnp.arctan2(sin, cos)]))
    return jnp.stack(out)


def with_human_stiffness(plant: Plant, stiffness: jax.Array, damping_ratio: jax.Array | float = 0.1) -> Plant:
    """The plant with the human joint stiffness K (7,) (N m/rad) and deflection damping
    damping_ratio * K (N m s/rad): one person's arm.  Traceable, so a batch of people
    is a vmap over `stiffness`."""
    dofs = np.asarray(plant.index.human_delta_dofs)
    joints = np.asarray(plant.model.dof_jntid)[dofs]

    def person(m: mjx.Model) -> mjx.Model:  # the JAX model, and Warp's (float32) where it steps
        return m.replace(jnt_stiffness=m.jnt_stiffness.at[joints].set(jnp.asarray(stiffness, m.jnt_stiffness.dtype)),
                         dof_damping=m.dof_damping.at[dofs].set(jnp.asarray(damping_ratio * stiffness,
                                                                            m.dof_damping.dtype)))

    warp = None if plant.warp is None else dataclasses.replace(plant.warp, model=person(plant.warp.model))
    return dataclasses.replace(plant, model=person(plant.model), warp=warp)


def human_stiffness(plant: Plant) -> np.ndarray:
    """(7,) the scene's human joint stiffness K (N m/rad)."""
    m = plant.model
    return np.asarray(m.jnt_stiffness)[np.asarray(m.dof_jntid)[np.asarray(plant.index.human_delta_dofs)]]


def simulate(plant: Plant, state: PlantState, tau, human_command, human_holds, n_steps: int) -> PlantState:
    """`n_steps` physics steps holding the inputs constant (a zero-order hold)."""

    def body(_, s):
        return step(plant, s, tau, human_command, human_holds)

    return jax.lax.fori_loop(0, n_steps, body, state)


def simulate_with_human_wrench(plant: Plant, state: PlantState, tau, human_command, human_holds, n_steps: int,
                               fuse: bool = False):
    """`simulate`, and the human wrench f_H (6,) of the last step (`human_wrench`).  One
    step body in the loop, so the compiled program holds one copy of the MJX step; with
    `fuse` the loop is unrolled into `n_steps` copies (one straight-line body)."""
    def body(_, carry):
        return step_with_human_wrench(plant, carry[0], tau, human_command, human_holds)

    return jax.lax.fori_loop(0, n_steps, body, (state, jnp.zeros(6, dtype=state.qpos.dtype)),
                             unroll=n_steps if fuse else 1)


def torque_saturation(plant: Plant, tau: jax.Array) -> jax.Array:
    """(N,) amount by which |tau| exceeds each effort limit (0 where within)."""
    return jnp.maximum(jnp.abs(tau) - plant.torque_limit, 0.0)


# ------------------------------------------------------------------ measured quantities


@pytree_dataclass
class RobotTerms:
    """Joint-space dynamics and grasp-point kinematics of all arms (world frame).

    gamma, gamma_dot: (N,) joint angles and rates.
    inertia: (N, N) B_R = blockdiag(B_1 .. B_n), joint-space inertia incl. armature.
    bias: (N,) b_R = C_R gamma_dot + g_R (Coriolis, centrifugal and gravity torques).
    ee_pos: (n, 3) grasp points p_i.
    jacobian: (6n, N) J_R = blockdiag(J_1 .. J_n); rows of arm i are [velocity of p_i;
      angular velocity of its flange], the geometric Jacobian in {I}.
    jacobian_dot_qdot: (6n,) J_R_dot gamma_dot, the bias acceleration of each grasp frame
      (linear rows: of the point p_i).
    """

    gamma: jax.Array
    gamma_dot: jax.Array
    inertia: jax.Array
    bias: jax.Array
    ee_pos: jax.Array
    jacobian: jax.Array
    jacobian_dot_qdot: jax.Array


@pytree_dataclass
class HumanTerms:
    """Kinematics of the human arm at its grasp point q (world frame).

    eta: (7,) link angles (motor + deflection).  mu: (7,) motor angles.
    delta: (7,) joint deflections.  hand_pos: (3,) q.
    jacobian: (6, 7) J_H, geometric Jacobian at q w.r.t. the link angles eta, rows
      [velocity of q; angular velocity of the hand].
    """

    eta: jax.Array
    mu: jax.Array
    delta: jax.Array
    hand_pos: jax.Array
    jacobian: jax.Array


@pytree_dataclass
class LoadTerms:
    """Pose and twist of the load at its centre of gravity (world frame).

    pos: (3,) s.  rotation: (3, 3) R, body to world.  vel: (3,) s_dot.
    ang_vel: (3,) omega in {I}.
    """

    pos: jax.Array
    rotation: jax.Array
    vel: jax.Array
    ang_vel: jax.Array


def _site_jacobian(plant: Plant, d: mjx.Data, site: int) -> jax.Array:
    """(6, nv) geometric Jacobian of a site: rows [linear; angular] in {I}."""
    jacp, jacr = mjx.jac(plant.model, d, d.site_xpos[site], plant.model.site_bodyid[site])
    return jnp.concatenate([jacp.T, jacr.T], axis=0)


@compact_quaternions
def kinematics(plant: Plant, qpos: jax.Array) -> mjx.Data:
    """Positions of every body, site and centre of mass at qpos (mjx.kinematics and
    com_pos): what `robot_terms`, `human_terms` and `weld_residuals` share."""
    d = mjx.kinematics(plant.model, plant.data.replace(qpos=qpos))
    return mjx.com_pos(plant.model, d)


def _site_jacobian_dot(plant: Plant, d: mjx.Data, site: int) -> jax.Array:
    """(6, nv) time derivative of a site's geometric Jacobian, rows [linear; angular], as
    MuJoCo's mj_jacDot: with the offset o = p - c (c the subtree CoM of the site's root
    body) and the point velocity v_p = v_c + ω × o from the body's cvel,
    J̇p_i = ċdof_lin + ċdof_ang × o + cdof_ang × v_p and J̇r_i = ċdof_ang for the dofs on
    the site's chain.  Needs `mjx.com_vel` (cvel, cdof_dot)."""
    m = plant.model
    body = int(np.asarray(m.site_bodyid)[site])
    parent = np.asarray(m.body_parentid)
    chain, b = [], body
    while b > 0:
        chain.append(b)
        b = int(parent[b])
    on_chain = jnp.asarray(np.isin(np.asarray(m.dof_bodyid), chain), d.qpos.dtype)[:, None]
    offset = d.site_xpos[site] - d.subtree_com[int(np.asarray(m.body_rootid)[body])]
    cvel = d.cvel[body]  # [ω; v] at the subtree CoM
    point_vel = cvel[3:] + jnp.cross(cvel[:3], offset)
    cdof, cdof_dot = d.cdof, d.cdof_dot  # (nv, 6) [angular; linear]
    lin = cdof_dot[:, 3:] + jnp.cross(cdof_dot[:, :3], offset) + jnp.cross(cdof[:, :3], point_vel)
    return jnp.concatenate([(on_chain * lin).T, (on_chain * cdof_dot[:, :3]).T], axis=0)


def _robot_jacobian(plant: Plant, d: mjx.Data) -> jax.Array:
    dofs = plant.robot_dofs
    return jnp.concatenate([_site_jacobian(plant, d, s)[:, dofs] for s in plant.index.ee_sites], axis=0)


def robot_terms(plant: Plant, state: PlantState, kin: mjx.Data | None = None) -> RobotTerms:
    """B_R, b_R, p_i, J_R and J_R_dot gamma_dot from the robot encoders, computed from the
    plant's own model (spec section 10).  `kin`: `kinematics` of state.qpos, if at hand."""
    m = plant.model
    qpos_adr, dofs = plant.robot_qpos, plant.robot_dofs
    gamma_dot = state.qvel[dofs]
    d = kinematics(plant, state.qpos) if kin is None else kin
    d = mjx.crb(m, d)
    inertia = mjx.full_m(m, d)[np.ix_(dofs, dofs)]
    d = mjx.com_vel(m, d.replace(qvel=state.qvel))
    d = mjx.rne(m, d)
    # Bias acceleration J̇_R γ̇ from the com-based velocities (as mj_jacDot); only robot
    # joints move the robot Jacobians, so their columns alone are kept.
    jdot_qdot = jnp.concatenate([_site_jacobian_dot(plant, d, s)[:, dofs] @ gamma_dot for s in plant.index.ee_sites])
    return RobotTerms(
        gamma=state.qpos[qpos_adr],
        gamma_dot=gamma_dot,
        inertia=inertia,
        bias=d.qfrc_bias[dofs],
        ee_pos=d.site_xpos[np.asarray(plant.index.ee_sites)],
        jacobian=_robot_jacobian(plant, d),
        jacobian_dot_qdot=jdot_qdot,
    )


def human_terms(plant: Plant, state: PlantState, kin: mjx.Data | None = None) -> HumanTerms:
    """Link angles, deflections delta = eta - mu and J_H at the hand (spec section 10).
    `kin`: `kinematics` of state.qpos, if at hand."""
    idx = plant.index
    d = kinematics(plant, state.qpos) if kin is None else kin
    mu = state.qpos[np.asarray(idx.human_mu_qpos)]
    delta = state.qpos[np.asarray(idx.human_delta_qpos)]
    # Motor and deflection hinges are coaxial: the columns of either are d q / d eta.
    jac = _site_jacobian(plant, d, idx.hand_site)[:, np.asarray(idx.human_delta_dofs)]
    return HumanTerms(eta=mu + delta, mu=mu, delta=delta, hand_pos=d.site_xpos[idx.hand_site], jacobian=jac)


def quat_to_rotation(quat: jax.Array) -> jax.Array:
    """(3, 3) rotation matrix of a unit quaternion [w, x, y, z]."""
    w, x, y, z = quat / jnp.linalg.norm(quat)
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def load_terms(plant: Plant, state: PlantState) -> LoadTerms:
    """Load pose and world-frame twist from its free joint (motion capture)."""
    qadr, dadr = np.asarray(plant.index.load_qpos), np.asarray(plant.index.load_dofs)
    rot = quat_to_rotation(state.qpos[qadr[3:7]])
    return LoadTerms(
        pos=state.qpos[qadr[:3]],
        rotation=rot,
        vel=state.qvel[dadr[:3]],
        ang_vel=rot @ state.qvel[dadr[3:6]],  # MuJoCo's free joint: angular velocity in {B}
    )
