"""The HEBI A-2085-06 arm of ``scenes/hebi_a2085_06.xml`` against HEBI's own description.

The constants below are HEBI's numbers, as published in HebiRobotics/hebi_description
(``hrdf/A-2085-06.hrdf`` for the kit, ``urdf/components/{actuator,bracket,output,link,
end_effector}.xacro`` for the parts, ``models/A-2085-06/A-2085-06.sdf`` of its history for the
zero pose).  The test rebuilds the arm from them with its own forward kinematics and
composite-inertia sums in NumPy and checks the MJCF (compiled by MuJoCo) against that:
the joint anchors and axes at q = 0, the end-effector pose, the segment masses, the
joint-space mass matrix and the gravity torques.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from coopjax import scene

PI = math.pi
# What the MJCF must reproduce: end-effector within 1 mm and 0.1 degree, masses within 1%.
EE_POSITION_TOL = 1e-3  # m
EE_ANGLE_TOL = math.radians(0.1)  # rad
MASS_RTOL = 0.01
# The MJCF is written from the same numbers, so the dynamics agree to float rounding of
# the MJCF's printed values (7 significant digits at worst).
DYNAMICS_RTOL = 1e-5

# --- HEBI's part data (actuator.xacro, bracket.xacro, link.xacro, end_effector.xacro) ---
# X8 and X5 housings: mass (kg), centre of mass and inertia (ixx, iyy, izz, ixy, ixz, iyz)
# in the actuator's input frame, and the output offset along its z (m).
X8_COM, X8_INERTIA, X8_OUTPUT = (-0.0145, -0.0031, 0.0242), (0.000246, 0.000380, 0.000463, 0.0000444, 0.0000266, 0.00000422), 0.045
X5_COM, X5_INERTIA, X5_OUTPUT = (-0.0142, -0.0031, 0.0165), (0.00015, 0.000255, 0.000350, 0.0000341, 0.0000118, 0.00000229), 0.031
MASS = {"X8-9": 0.480, "X8-16": 0.500, "X5-1": 0.315, "heavy bracket": 0.215, "light bracket": 0.100,
        "link": 0.4 * (0.325 + 0.03) + 0.26, "end effector": 0.001}
EFFORT = {"X8-9": 20.0, "X8-16": 38.0, "X5-1": 2.5}
SPEED = {"X8-9": 3.142, "X8-16": 1.571, "X5-1": 9.425}
DAMPING = {"X8-9": 0.5, "X8-16": 0.5, "X5-1": 0.1}
HEAVY_BRACKET_COM, HEAVY_BRACKET_OUTPUT = (0.0, 0.5 * -0.0375, 0.0275), ((0.0, -0.0375, 0.055), (PI / 2, 0, 0))
LIGHT_BRACKET_COM, LIGHT_BRACKET_OUTPUT = (0.0, -0.0215, 0.02), ((0.0, -0.043, 0.04), (PI / 2, 0, 0))
LINK_EXTENSION, LINK_TWIST, LINK_EDGE = 0.325, PI, 0.02
LINK_OUTPUT = ((LINK_EXTENSION, -math.sin(LINK_TWIST) * LINK_EDGE, LINK_EDGE * (1 + math.cos(LINK_TWIST))),
               (LINK_TWIST, 0, 0))
LINK_COM = (LINK_EXTENSION / 2, 0.0, LINK_EDGE)


def _sphere(mass):  # HEBI's bracket inertia: 0.4 m (0.06 m)^2 about each axis
    return (0.4 * mass * 0.06**2,) * 3 + (0.0,) * 3


def _rod(mass):  # HEBI's link inertia (link.xacro)
    i_yy = mass * (LINK_EXTENSION**2 + 6 * LINK_EDGE**2) / 12
    return (mass * LINK_EDGE**2 / 2, i_yy, i_yy, 0.0, 0.0, 0.0)


# The kit (A-2085-06.hrdf): each joint's actuator, then the parts riding on its output, as
# (name, transform from the output frame to the part frame, com, inertia; the mass is
# MASS[name]), and the transform on to the next actuator's input frame.  The part
# a joint's actuator housing belongs to is the previous output (it is bolted to it).
IDENTITY = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
# J4 and J5 are the same stage: an X5-1 driving an X5LightRight bracket that carries the
# next X5-1.
WRIST_STAGE = ("X5-1", X5_OUTPUT, [
    ("light bracket", IDENTITY, LIGHT_BRACKET_COM, _sphere(MASS["light bracket"])),
    ("X5-1", LIGHT_BRACKET_OUTPUT, X5_COM, X5_INERTIA)], LIGHT_BRACKET_OUTPUT)
KIT = [
    ("X8-9", X8_OUTPUT, [
        ("heavy bracket", IDENTITY, HEAVY_BRACKET_COM, _sphere(MASS["heavy bracket"])),
        ("X8-16", HEAVY_BRACKET_OUTPUT, X8_COM, X8_INERTIA)], HEAVY_BRACKET_OUTPUT),
    ("X8-16", X8_OUTPUT, [
        ("link", IDENTITY, LINK_COM, _rod(MASS["link"])),
        ("X8-9", LINK_OUTPUT, X8_COM, X8_INERTIA)], LINK_OUTPUT),
    ("X8-9", X8_OUTPUT, [
        ("link", IDENTITY, LINK_COM, _rod(MASS["link"])),
        ("X5-1", LINK_OUTPUT, X5_COM, X5_INERTIA)], LINK_OUTPUT),
    WRIST_STAGE,  # J4
    WRIST_STAGE,  # J5
    ("X5-1", X5_OUTPUT, [
        ("end effector", IDENTITY, (0.0, 0.0, 0.0), (0.4 * MASS["end effector"] * 0.1**2,) * 3 + (0.0,) * 3)],
     IDENTITY),
]

# Zero pose in HEBI's SDF (models/A-2085-06/A-2085-06.sdf): world positions of the joints
# (the output frames) and the axes, arm base at the origin.
SDF_ANCHORS = np.array([(0, 0, 0.045), (0, -0.0825, 0.1), (0.325, -0.0375, 0.1), (0.65, -0.0685, 0.1),
                        (0.65, -0.1085, 0.026), (0.65, -0.0655 + X5_OUTPUT, -0.014)])
SDF_AXES = np.array([(0, 0, 1), (0, -1, 0), (0, 1, 0), (0, -1, 0), (0, 0, -1), (0, 1, 0)])


def _rot(rpy):
    """URDF rpy: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _transform(xyz_rpy):
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = _rot(xyz_rpy[1]), xyz_rpy[0]
    return t


def _inertia_matrix(i):
    ixx, iyy, izz, ixy, ixz, iyz = i
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def hebi_arm(q):
    """HEBI's chain at joint angles q: joint anchors and axes (6, 3), the end-effector pose
    (4, 4), and every moving part as (joint index, mass, world com, world inertia)."""
    frame = np.eye(4)  # the base frame = J1's input frame
    anchors, axes, parts = [], [], []
    for k, (actuator, output, riding, to_next_input) in enumerate(KIT):
        frame = frame @ _transform(((0, 0, output), (0, 0, 0)))
        anchors.append(frame[:3, 3].copy())
        axes.append(frame[:3, 2].copy())
        frame = frame @ _transform(((0, 0, 0), (0, 0, q[k])))
        for name, pose, com, inertia in riding:
            part = frame @ _transform(pose)
            rot = part[:3, :3]
            parts.append((k, MASS[name], part[:3, :3] @ np.asarray(com) + part[:3, 3],
                          rot @ _inertia_matrix(inertia) @ rot.T))
        frame = frame @ _transform(to_next_input)
    return np.array(anchors), np.array(axes), frame, parts


def hebi_dynamics(q, gravity=9.81):
    """Joint-space mass matrix and gravity torques of HEBI's parts (composite sums)."""
    anchors, axes, _, parts = hebi_arm(q)
    m_q, g_q = np.zeros((6, 6)), np.zeros(6)
    for k, mass, com, inertia in parts:
        jv, jw = np.zeros((3, 6)), np.zeros((3, 6))
        for i in range(k + 1):
            jv[:, i] = np.cross(axes[i], com - anchors[i])
            jw[:, i] = axes[i]
        m_q += mass * jv.T @ jv + jw.T @ inertia @ jw
        g_q += jv.T @ np.array([0.0, 0.0, mass * gravity])
    return m_q, g_q


@pytest.fixture(scope="module")
def arm():
    model = mujoco.MjModel.from_xml_path(str(scene.SCENES_DIR / scene.ARM_FILE))
    return model, mujoco.MjData(model)


CONFIGS = [np.zeros(6), np.array([0.0, 0.6, 1.4, 0.8, PI / 2, 0.0]),
           *np.random.default_rng(11).uniform(-PI, PI, (4, 6))]


def test_zero_pose_matches_hebi_sdf(arm):
    model, data = arm
    data.qpos[:] = 0
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(data.xanchor, SDF_ANCHORS, atol=1e-12)
    np.testing.assert_allclose(data.xaxis, SDF_AXES, atol=1e-12)
    anchors, axes, _, _ = hebi_arm(np.zeros(6))
    np.testing.assert_allclose(anchors, SDF_ANCHORS, atol=1e-12)  # HEBI's URDF and SDF agree
    # The facts the previous model had wrong: J4 and J5 intersect, J5 and J6 meet 0.114 m
    # lower, the wrist sits 0.1085 m beside the J1 axis, J2 is 0.100 m above the base.
    assert data.xanchor[1, 2] == pytest.approx(0.1)
    assert data.xanchor[4, 1] == pytest.approx(-0.1085)
    assert data.xanchor[3, 2] - data.xanchor[5, 2] == pytest.approx(0.114)


@pytest.mark.parametrize("q", CONFIGS, ids=[f"q{i}" for i in range(len(CONFIGS))])
def test_end_effector_pose_matches_hebi(arm, q):
    model, data = arm
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    ee = model.site("ee").id
    _, _, pose, _ = hebi_arm(q)
    assert np.linalg.norm(data.site_xpos[ee] - pose[:3, 3]) < EE_POSITION_TOL
    rel = data.site_xmat[ee].reshape(3, 3).T @ pose[:3, :3]
    angle = math.acos(np.clip((np.trace(rel) - 1) / 2, -1, 1))
    assert angle < EE_ANGLE_TOL


def test_segment_masses_match_hebi(arm):
    model, _ = arm
    hebi = np.zeros(6)
    for k, (_, _, riding, _) in enumerate(KIT):
        hebi[k] = sum(MASS[name] for name, *_ in riding)
    moving = [model.body(model.jnt_bodyid[model.joint(f"j{k}").id]).id for k in range(1, 7)]
    np.testing.assert_allclose(model.body_mass[moving], hebi, rtol=MASS_RTOL)
    # The whole moving arm: 3.145 kg (3.625 kg with the base actuator fixed to the world).
    assert model.body_subtreemass[moving[0]] == pytest.approx(hebi.sum(), rel=MASS_RTOL)


@pytest.mark.parametrize("q", CONFIGS, ids=[f"q{i}" for i in range(len(CONFIGS))])
def test_mass_matrix_and_gravity_match_hebi_parts(arm, q):
    model, data = arm
    data.qpos[:], data.qvel[:] = q, 0
    mujoco.mj_forward(model, data)
    m_mj = np.zeros((6, 6))
    mujoco.mj_fullM(model, data, m_mj)
    m_hebi, g_hebi = hebi_dynamics(q)
    np.testing.assert_allclose(m_mj - np.diag(model.dof_armature), m_hebi, rtol=DYNAMICS_RTOL, atol=1e-9)
    np.testing.assert_allclose(data.qfrc_bias, g_hebi, rtol=DYNAMICS_RTOL, atol=1e-9)


def test_actuator_model_uses_hebi_limits(arm):
    model, _ = arm
    kinds = [kind for kind, *_ in KIT]
    np.testing.assert_allclose(model.actuator_ctrlrange[:, 1], [EFFORT[k] for k in kinds])
    np.testing.assert_allclose(model.actuator_forcerange[:, 1], [EFFORT[k] for k in kinds])
    np.testing.assert_allclose(model.dof_damping, [DAMPING[k] for k in kinds])
    adr = model.numeric("velocity_limit").adr[0]
    np.testing.assert_allclose(model.numeric_data[adr:adr + 6], [SPEED[k] for k in kinds])
    assert (model.dof_armature > 0).all()  # an estimate, see the MJCF's header
    assert (model.geom_contype == 0).all() and (model.geom_conaffinity == 0).all()


def test_cooperative_scene_arms_are_hebi_arms():
    model, idx = scene.load_scene()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    for i, placement in enumerate(scene.PAPER_PLACEMENTS):
        q = rng.uniform(-PI, PI, 6)
        data.qpos[list(idx.arm_qpos[i])] = q
        mujoco.mj_kinematics(model, data)
        _, _, pose, _ = hebi_arm(q)
        c, s = math.cos(placement.base_yaw), math.sin(placement.base_yaw)
        base = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        expected = base @ pose[:3, 3] + np.asarray(placement.base_pos)
        np.testing.assert_allclose(data.site_xpos[idx.ee_sites[i]], expected, atol=1e-12)
