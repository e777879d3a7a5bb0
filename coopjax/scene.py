"""The cooperative scene: n >= 2 HEBI arms, the shared load and a flexible-joint human arm.

`build_scene` composes the part files of ``scenes/`` with MjSpec, solves the inverse
kinematics of a grasp configuration (every robot end-effector on its grasp point of the
load, the human hand on r_H) and welds the grasp sites there, so that the keyframe
``grasp`` starts with no weld violation.  `load_scene` reads a compiled or XML scene and
checks that it holds everything the plant and the controller need, naming what is missing.

Naming convention of a cooperative scene (what `SceneIndex` resolves):

========================  ==========================================================
``r{i}_j1`` .. ``r{i}_jN``  hinge joints of arm i (1-based), N >= 3, one motor each
``r{i}_ee``                 grasp point p_i of arm i (site on its tool flange)
``load_joint``              free joint of the load body ``load_body`` (frame at its CoG)
``load_grasp_{i}``, ``load_grasp_h``  grasp sites on the load (r_i, r_H, body frame)
``human_*_mu``/``_delta``   coaxial motor and deflection hinges of the 7 human joints
``human_hand``              the human grasp point q
``weld_r{i}``, ``weld_human``  site welds robot-EE-to-load and hand-to-load
========================  ==========================================================
"""

from __future__ import annotations

import copy
import dataclasses
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from coopjax import outputs
from coopjax._xla import import_mjx

#: Folder of the MJCF part files and the committed two-arm scene.
SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"
if not SCENES_DIR.is_dir():  # installed without the source tree: packaged copy
    SCENES_DIR = Path(__file__).resolve().parent / "scenes"

ARM_FILE = "hebi_a2085_06.xml"
LOAD_FILE = "load.xml"
HUMAN_FILE = "human_arm.xml"
COOPERATIVE_FILE = "cooperative.xml"

#: The seven human joints, proximal to distal; each is a motor and a deflection hinge.
HUMAN_JOINTS = (
    "shoulder_flexion",
    "shoulder_abduction",
    "shoulder_rotation",
    "elbow_flexion",
    "pronation",
    "wrist_flexion",
    "wrist_deviation",
)

#: Physics step (s); the controller runs at 100 Hz on top of it.
DEFAULT_TIMESTEP = 1e-3
#: Weld softness.  Time constant 10 ms (>= 2 physics steps at 1 kHz for stability),
#: critically damped; impedance 0.95-0.99 gives a static violation of tens of micrometres
#: under the load's weight.
WELD_SOLREF = (0.01, 1.0)
WELD_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
#: Reaching posture of the HEBI arm (HEBI's joint angles, rad) that the grasp inverse
#: kinematics starts from and pulls towards: shoulder raised (J2 +0.6), elbow bent (J3
#: +1.4), J4 0.8 rad past J3 - J2 (where the wrist bracket would hang as at q = 0) so that
#: the wrist leans back towards the base, and J5 at +pi/2 so that J6 is not parallel to
#: J2-J4 (at J5 = 0 the axes J2, J3, J4, J6 are parallel: a singular arm).  J1 is turned
#: towards the grasp point.  Of the wrist postures tried, this one keeps both arms
#: farthest from a singular configuration along the paper's reference (smallest singular
#: value of J_i >= 0.10, `coopjax.references.arm_conditioning`); with the wrist hanging
#: (J4 = J3 - J2) arm 2 cannot hold its grasp at the reference's far side.
HEBI_GRASP_POSTURE = (0.0, 0.6, 1.4, 1.6, math.pi / 2, 0.0)
#: Inverse kinematics of the grasp configuration must reach this (m).
IK_TOLERANCE = 1e-10


class SceneError(ValueError):
    """A scene that the plant cannot use; the message names the offending element."""


@dataclasses.dataclass(frozen=True)
class ArmPlacement:
    """Where one arm stands and where it holds the load.

    base_pos: (3,) world position of the arm base (m).  base_yaw: rotation of the base
    about world z (rad).  grasp_point: (3,) r_i^B, the grasp point in the load body frame.
    """

    base_pos: tuple[float, float, float]
    base_yaw: float
    grasp_point: tuple[float, float, float]


#: The paper's grasp points r_i^B of arms 1 and 2 in the load body frame (spec §1).
PAPER_GRASP_POINTS = ((0.0, -0.145, 0.0), (0.0, 0.145, 0.0))
#: The paper's hardware: robot 1 at the origin, robot 2 0.987 m along +y, both facing +x.
PAPER_PLACEMENTS = (
    ArmPlacement((0.0, 0.0, 0.0), 0.0, PAPER_GRASP_POINTS[0]),
    ArmPlacement((0.0, 0.987, 0.0), 0.0, PAPER_GRASP_POINTS[1]),
)
#: Initial load pose: centre of gravity between the bases, 0.2 m up, level.
DEFAULT_LOAD_POS = (0.42, 0.4935, 0.20)
#: Human grasp point r_H in the load body frame.
HUMAN_GRASP_POINT = (0.153, 0.145, -0.085)
#: Human shoulder relative to the load's centre of gravity (m): the person stands on the
#: far side of the load (+x), facing the robots, shoulder 0.25 m above the load, the hand
#: at 68% of the arm's reach (a bent elbow: J_H well conditioned, assumption A2).
DEFAULT_SHOULDER_OFFSET = (0.40, 0.20, 0.25)


def placements_on_circle(
    n: int,
    center=(DEFAULT_LOAD_POS[0], DEFAULT_LOAD_POS[1]),
    radius: float = 0.65,
    grasp_radius: float = 0.145,
    start_angle: float = -math.pi / 2,
    span: float = math.pi,
) -> tuple[ArmPlacement, ...]:
    """n arm bases spread over an arc of `span` around the load, each facing the load,
    each grasping the load rim on its own side.  For n = 2 and the defaults this is the
    paper's layout up to the bases' yaw."""
    if n < 2:
        raise SceneError(f"n_arms must be >= 2, got {n}")
    out = []
    for i in range(n):
        a = start_angle + span * i / (n - 1) if n > 1 else start_angle
        direction = np.array([math.cos(a), math.sin(a)])
        base = np.asarray(center) + radius * direction
        yaw = math.atan2(-direction[1], -direction[0])
        grasp = grasp_radius * direction
        out.append(ArmPlacement((float(base[0]), float(base[1]), 0.0), yaw, (float(grasp[0]), float(grasp[1]), 0.0)))
    return tuple(out)


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def build_spec(
    placements: Sequence[ArmPlacement] = PAPER_PLACEMENTS,
    load_pos: Sequence[float] = DEFAULT_LOAD_POS,
    shoulder_offset: Sequence[float] = DEFAULT_SHOULDER_OFFSET,
    timestep: float = DEFAULT_TIMESTEP,
    grasp_posture: Sequence[float] = HEBI_GRASP_POSTURE,
) -> mujoco.MjSpec:
    """The cooperative scene as an MjSpec, with welds and the ``grasp`` keyframe.

    grasp_posture: (6,) HEBI joint angles the grasp inverse kinematics starts from and
    pulls towards (J1 is turned towards the grasp point); it picks the arm's branch and
    so the welded end-effector orientation.

    The welded sites are given the orientations of the solved grasp configuration, so
    the keyframe satisfies every weld (position and orientation) to `IK_TOLERANCE`.
    """
    n = len(placements)
    if n < 2:
        raise SceneError(f"a cooperative scene needs >= 2 arms, got {n}")
    spec = mujoco.MjSpec()
    spec.modelname = f"cooperative_{n}arms"
    spec.compiler.degree = False
    spec.option.timestep = timestep
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    # Welds only: the constraint cost is quadratic, one Newton iteration solves it, and a
    # single iteration is what lets reverse-mode gradients through mjx.step.
    spec.option.iterations = 1
    spec.option.ls_iterations = 8
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    # The arm file's parts (housings, brackets) are jointless bodies with HEBI's inertial
    # values; fuse them into the moving bodies they are fixed to (seven bodies per arm).
    spec.compiler.fusestatic = True

    for i, pl in enumerate(placements, start=1):
        frame = spec.worldbody.add_frame(pos=list(pl.base_pos), quat=_yaw_quat(pl.base_yaw))
        spec.attach(mujoco.MjSpec.from_file(str(SCENES_DIR / ARM_FILE)), prefix=f"r{i}_", frame=frame)

    load_frame = spec.worldbody.add_frame(pos=list(load_pos))
    spec.attach(mujoco.MjSpec.from_file(str(SCENES_DIR / LOAD_FILE)), prefix="load_", frame=load_frame)
    load_body = spec.body("load_body")
    for i, pl in enumerate(placements, start=1):
        name = f"load_grasp_{i}"
        site = spec.site(name)
        if site is None:
            site = load_body.add_site(name=name, size=[0.012, 0, 0], rgba=[0, 0.6, 1, 1])
        site.pos = list(pl.grasp_point)

    shoulder = np.asarray(load_pos) + np.asarray(shoulder_offset)
    human_frame = spec.worldbody.add_frame(pos=shoulder.tolist(), quat=_yaw_quat(math.pi))
    spec.attach(mujoco.MjSpec.from_file(str(SCENES_DIR / HUMAN_FILE)), prefix="human_", frame=human_frame)

    model = spec.compile()
    qpos, site_quats = _grasp_configuration(model, placements, np.asarray(grasp_posture, dtype=float))
    for name, quat in site_quats.items():
        spec.site(name).quat = quat.tolist()
    for i in range(1, n + 1):
        _add_weld(spec, f"weld_r{i}", f"r{i}_ee", f"load_grasp_{i}")
    _add_weld(spec, "weld_human", "human_hand", "load_grasp_h")

    ctrl = np.zeros(model.nu)
    for j, name in enumerate(HUMAN_JOINTS):
        ctrl[model.actuator(f"human_{name}").id] = qpos[model.joint(f"human_{name}_mu").qposadr[0]]
    spec.add_key(name="grasp", qpos=qpos.tolist(), ctrl=ctrl.tolist())
    return spec


def _add_weld(spec: mujoco.MjSpec, name: str, site1: str, site2: str) -> None:
    eq = spec.add_equality()
    eq.name = name
    eq.type = mujoco.mjtEq.mjEQ_WELD
    eq.objtype = mujoco.mjtObj.mjOBJ_SITE
    eq.name1 = site1
    eq.name2 = site2
    eq.solref = list(WELD_SOLREF)
    eq.solimp = list(WELD_SOLIMP)
    data = np.zeros(len(eq.data))
    data[10] = 1.0  # torquescale: rotation and translation weighted alike
    eq.data = data


def _ik_position(model, data, site: str, target, dofs, qadr, rest, iters=400):
    """Damped least squares on the site position over `dofs`, with a posture pull to `rest`
    in the null space.  Returns the residual norm (m)."""
    sid = model.site(site).id
    jacp = np.zeros((3, model.nv))
    for it in range(iters):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err = target - data.site_xpos[sid]
        mujoco.mj_jacSite(model, data, jacp, None, sid)
        J = jacp[:, dofs]
        J_pinv = J.T @ np.linalg.inv(J @ J.T + 1e-8 * np.eye(3))
        dq = J_pinv @ err
        if it < iters // 2:  # posture pull first, then plain Gauss-Newton to convergence
            dq += 0.1 * (np.eye(len(dofs)) - J_pinv @ J) @ (rest - data.qpos[qadr])
        data.qpos[qadr] += np.clip(dq, -0.2, 0.2)
    mujoco.mj_kinematics(model, data)
    return float(np.linalg.norm(target - data.site_xpos[sid]))


def _grasp_configuration(model: mujoco.MjModel, placements: Sequence[ArmPlacement], posture: np.ndarray):
    """Joint angles that put every grasp point where the load's grasp sites are, and the
    orientations (in the load frame) the welded load sites must have to match them."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    load_quat = data.xquat[model.body("load_body").id].copy()
    load_quat_inv = np.zeros(4)
    mujoco.mju_negQuat(load_quat_inv, load_quat)
    site_quats = {}

    def site_quat_in_load(site: str) -> np.ndarray:
        world = np.zeros(4)
        mujoco.mju_mat2Quat(world, data.site_xmat[model.site(site).id])
        rel = np.zeros(4)
        mujoco.mju_mulQuat(rel, load_quat_inv, world)
        return rel

    for i, pl in enumerate(placements, start=1):
        names = [f"r{i}_j{k}" for k in range(1, 7)]
        qadr = np.array([model.joint(nm).qposadr[0] for nm in names])
        dofs = np.array([model.joint(nm).dofadr[0] for nm in names])
        target = data.site_xpos[model.site(f"load_grasp_{i}").id].copy()
        rest = posture.copy()
        # Turn J1 towards the grasp point, in the base frame.
        rest[0] = math.atan2(target[1] - pl.base_pos[1], target[0] - pl.base_pos[0]) - pl.base_yaw
        data.qpos[qadr] = rest
        res = _ik_position(model, data, f"r{i}_ee", target, dofs, qadr, rest)
        if res > IK_TOLERANCE:
            raise SceneError(f"arm {i} cannot reach its grasp point {np.round(target, 3).tolist()} (residual {res:.3g} m)")
        site_quats[f"load_grasp_{i}"] = site_quat_in_load(f"r{i}_ee")

    names = [f"human_{j}_mu" for j in HUMAN_JOINTS]
    qadr = np.array([model.joint(nm).qposadr[0] for nm in names])
    dofs = np.array([model.joint(nm).dofadr[0] for nm in names])
    # Forearm forward and down, elbow bent: a person holding a handle in front of them.
    human_rest = np.array([-0.6, 0.0, 0.0, -1.2, 0.0, 0.0, 0.0])
    data.qpos[qadr] = human_rest
    target = data.site_xpos[model.site("load_grasp_h").id].copy()
    res = _ik_position(model, data, "human_hand", target, dofs, qadr, human_rest)
    if res > IK_TOLERANCE:
        raise SceneError(f"the human hand cannot reach r_H at {np.round(target, 3).tolist()} (residual {res:.3g} m)")
    site_quats["load_grasp_h"] = site_quat_in_load("human_hand")
    return data.qpos.copy(), site_quats


def build_scene(placements: Sequence[ArmPlacement] = PAPER_PLACEMENTS, **kwargs) -> mujoco.MjModel:
    """Compile `build_spec` (same arguments) into an MjModel with a ``grasp`` keyframe."""
    return build_spec(placements, **kwargs).compile()


def write_scene_xml(path: Path | None = None, placements: Sequence[ArmPlacement] = PAPER_PLACEMENTS) -> Path:
    """Write the scene of `placements` as MJCF (default: regenerate ``scenes/cooperative.xml``,
    the paper's two-arm scene, from the part files)."""
    path = Path(path) if path is not None else SCENES_DIR / COOPERATIVE_FILE
    spec = build_spec(placements)
    model = spec.compile()
    root = ET.fromstring(spec.to_xml())
    # MjSpec writes 6 significant digits; the grasp keyframe and the welded site
    # orientations are written in full so that the file starts with no weld violation.
    full = lambda values: " ".join(repr(float(v)) for v in values)  # noqa: E731
    root.find("keyframe/key").set("qpos", full(model.key_qpos[0]))
    for site in root.iter("site"):
        if site.get("name", "").startswith("load_grasp_"):
            site.set("quat", full(model.site(site.get("name")).quat))
    # Body inertials in full too: the arms' are sums of HEBI's parts, fused by the compiler.
    for body in root.iter("body"):
        inertial = body.find("inertial")
        if inertial is not None:
            b = model.body(body.get("name"))
            inertial.set("pos", full(b.ipos))
            inertial.set("quat", full(b.iquat))
            inertial.set("mass", full(b.mass))
            inertial.set("diaginertia", full(b.inertia))
    ET.indent(root)
    outputs.write_text(path, ET.tostring(root, encoding="unicode") + "\n")
    return path


# ----------------------------------------------------------------------------- loading


@dataclasses.dataclass(frozen=True)
class SceneIndex:
    """Addresses in a cooperative MjModel (tuples, so the index is hashable and static).

    Per arm i (outer tuple of length n_arms): qpos/dof addresses and actuator ids of its N_i
    joints, its end-effector site and its load grasp site.  Human: motor (mu) and
    deflection (delta) hinge addresses in proximal-to-distal order, its 7 actuators.
    """

    n_arms: int
    arm_qpos: tuple[tuple[int, ...], ...]
    arm_dofs: tuple[tuple[int, ...], ...]
    arm_actuators: tuple[tuple[int, ...], ...]
    ee_sites: tuple[int, ...]
    grasp_sites: tuple[int, ...]
    arm_welds: tuple[int, ...]
    load_body: int
    load_qpos: tuple[int, ...]
    load_dofs: tuple[int, ...]
    human_mu_qpos: tuple[int, ...]
    human_mu_dofs: tuple[int, ...]
    human_delta_qpos: tuple[int, ...]
    human_delta_dofs: tuple[int, ...]
    human_actuators: tuple[int, ...]
    hand_site: int
    human_grasp_site: int
    human_weld: int
    grasp_key: int
    velocity_limit: tuple[tuple[float, ...], ...]
    torque_limit: tuple[tuple[float, ...], ...]

    @property
    def arm_joint_counts(self) -> tuple[int, ...]:
        return tuple(len(q) for q in self.arm_qpos)

    @property
    def robot_torque_limit(self) -> np.ndarray:
        """(N,) effort limits τ_max of all robot actuators (N m), arm 1 first (the stacking of
        γ, τ and J_R)."""
        return np.concatenate([np.asarray(a, dtype=float) for a in self.torque_limit])


def _find(model, objtype, name: str, what: str) -> int:
    i = mujoco.mj_name2id(model, objtype, name)
    if i < 0:
        raise SceneError(f"scene is missing '{name}' ({what})")
    return i


def index_scene(model: mujoco.MjModel) -> SceneIndex:
    """Resolve and check every element the plant and controller use; raise SceneError
    naming the first one that is missing or of the wrong kind."""
    J, S, A, B, E = (mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_ACTUATOR,
                     mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_EQUALITY)
    n = 0
    while mujoco.mj_name2id(model, J, f"r{n + 1}_j1") >= 0:
        n += 1
    if n < 2:
        raise SceneError(f"scene has {n} arm(s) (joints 'r<i>_j1'); a cooperative scene needs >= 2")

    def hinge(name: str, what: str) -> int:
        j = _find(model, J, name, what)
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise SceneError(f"joint '{name}' must be a hinge, got {mujoco.mjtJoint(model.jnt_type[j]).name}")
        return j

    def weld(name: str, site1: int, site2: int) -> int:
        e = _find(model, E, name, "weld")
        if model.eq_type[e] != mujoco.mjtEq.mjEQ_WELD or model.eq_objtype[e] != mujoco.mjtObj.mjOBJ_SITE:
            raise SceneError(f"equality '{name}' must be a site weld")
        if {int(model.eq_obj1id[e]), int(model.eq_obj2id[e])} != {site1, site2}:
            raise SceneError(f"weld '{name}' must join sites "
                             f"'{mujoco.mj_id2name(model, S, site1)}' and '{mujoco.mj_id2name(model, S, site2)}'")
        return e

    arm_qpos, arm_dofs, arm_act, ee, grasp, welds, vlim, tlim = [], [], [], [], [], [], [], []
    vel_numeric = {}
    for i in range(1, n + 1):
        joints = []
        while mujoco.mj_name2id(model, J, f"r{i}_j{len(joints) + 1}") >= 0:
            joints.append(hinge(f"r{i}_j{len(joints) + 1}", f"joint of arm {i}"))
        if len(joints) < 3:
            raise SceneError(f"arm {i} has {len(joints)} joints 'r{i}_j<k>'; the controller needs N_i >= 3")
        acts = []
        for k, j in enumerate(joints, start=1):
            a = _find(model, A, f"r{i}_j{k}", f"motor of arm {i}")
            if model.actuator_trnid[a, 0] != j:
                raise SceneError(f"actuator 'r{i}_j{k}' must drive joint 'r{i}_j{k}'")
            acts.append(a)
        arm_qpos.append(tuple(int(model.jnt_qposadr[j]) for j in joints))
        arm_dofs.append(tuple(int(model.jnt_dofadr[j]) for j in joints))
        arm_act.append(tuple(acts))
        ee.append(_find(model, S, f"r{i}_ee", f"end-effector site of arm {i}"))
        grasp.append(_find(model, S, f"load_grasp_{i}", f"load grasp site of arm {i}"))
        welds.append(weld(f"weld_r{i}", ee[-1], grasp[-1]))
        tlim.append(tuple(float(model.actuator_ctrlrange[a, 1]) if model.actuator_ctrllimited[a] else math.inf
                          for a in acts))
        v = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, f"r{i}_velocity_limit")
        if v >= 0:
            adr, size = model.numeric_adr[v], model.numeric_size[v]
            vel_numeric[i] = tuple(float(x) for x in model.numeric_data[adr:adr + size])
        vlim.append(vel_numeric.get(i, tuple(math.inf for _ in joints)))
        if len(vlim[-1]) != len(joints):
            raise SceneError(f"numeric 'r{i}_velocity_limit' has {len(vlim[-1])} entries, arm {i} has {len(joints)} joints")

    load_joint = _find(model, J, "load_joint", "free joint of the load")
    if model.jnt_type[load_joint] != mujoco.mjtJoint.mjJNT_FREE:
        raise SceneError("joint 'load_joint' must be a free joint")
    load_body = int(model.jnt_bodyid[load_joint])
    if np.linalg.norm(model.body_ipos[load_body]) > 1e-12:
        raise SceneError("the load body frame must sit at its centre of gravity (inertial pos 0)")

    mu = [hinge(f"human_{h}_mu", "human motor hinge") for h in HUMAN_JOINTS]
    delta = [hinge(f"human_{h}_delta", "human deflection hinge") for h in HUMAN_JOINTS]
    for h, m_, d_ in zip(HUMAN_JOINTS, mu, delta):
        if model.jnt_bodyid[m_] != model.jnt_bodyid[d_] or not np.allclose(model.jnt_axis[m_], model.jnt_axis[d_]):
            raise SceneError(f"human joint '{h}': motor and deflection hinges must be coaxial in one body")
    h_act = [_find(model, A, f"human_{h}", "human motor actuator") for h in HUMAN_JOINTS]
    hand = _find(model, S, "human_hand", "human hand site")
    grasp_h = _find(model, S, "load_grasp_h", "load grasp site of the human")
    human_weld = weld("weld_human", hand, grasp_h)
    key = _find(model, mujoco.mjtObj.mjOBJ_KEY, "grasp", "keyframe")
    _check_collisions(model)
    return SceneIndex(
        n_arms=n,
        arm_qpos=tuple(arm_qpos), arm_dofs=tuple(arm_dofs), arm_actuators=tuple(arm_act),
        ee_sites=tuple(ee), grasp_sites=tuple(grasp), arm_welds=tuple(welds),
        load_body=load_body,
        load_qpos=tuple(range(model.jnt_qposadr[load_joint], model.jnt_qposadr[load_joint] + 7)),
        load_dofs=tuple(range(model.jnt_dofadr[load_joint], model.jnt_dofadr[load_joint] + 6)),
        human_mu_qpos=tuple(int(model.jnt_qposadr[j]) for j in mu),
        human_mu_dofs=tuple(int(model.jnt_dofadr[j]) for j in mu),
        human_delta_qpos=tuple(int(model.jnt_qposadr[j]) for j in delta),
        human_delta_dofs=tuple(int(model.jnt_dofadr[j]) for j in delta),
        human_actuators=tuple(h_act), hand_site=hand, human_grasp_site=grasp_h, human_weld=human_weld,
        grasp_key=key, velocity_limit=tuple(vlim), torque_limit=tuple(tlim),
    )


def _check_collisions(model: mujoco.MjModel) -> None:
    """Refuse geom pairs that could collide and that MJX has no collision function for
    (mjx.put_model refuses them even with contacts disabled)."""
    import_mjx()
    from mujoco.mjx._src import collision_driver
    from mujoco.mjx._src.types import GeomType

    live = [g for g in range(model.ngeom) if model.geom_contype[g] or model.geom_conaffinity[g]]
    for a_i, a in enumerate(live):
        for b in live[a_i + 1:]:
            if not (model.geom_contype[a] & model.geom_conaffinity[b] or model.geom_contype[b] & model.geom_conaffinity[a]):
                continue
            if model.geom_bodyid[a] == model.geom_bodyid[b]:
                continue
            t1, t2 = sorted((int(model.geom_type[a]), int(model.geom_type[b])))
            if not collision_driver.has_collision_fn(GeomType(t1), GeomType(t2)):
                na = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, a) or f"#{a}"
                nb = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, b) or f"#{b}"
                raise SceneError(
                    f"unsupported geom pair for MJX: '{na}' ({mujoco.mjtGeom(t1).name}) and '{nb}' "
                    f"({mujoco.mjtGeom(t2).name}); set contype=\"0\" conaffinity=\"0\" on them"
                )


def load_scene(source: str | Path | mujoco.MjModel | None = None) -> tuple[mujoco.MjModel, SceneIndex]:
    """Read a cooperative scene (path, XML string or MjModel; default: the committed
    two-arm scene) and check it.  Returns the MjModel and its `SceneIndex`."""
    if source is None:
        source = SCENES_DIR / COOPERATIVE_FILE
    if isinstance(source, mujoco.MjModel):
        model = source
    else:
        try:
            if isinstance(source, Path) or (isinstance(source, str) and not source.lstrip().startswith("<")):
                model = mujoco.MjModel.from_xml_path(str(source))
            else:
                model = mujoco.MjModel.from_xml_string(source)
        except ValueError as err:
            raise SceneError(f"scene does not compile: {err}") from err
    return model, index_scene(model)


#: The largest effort scale: 10 already leaves every torque of the paper's task unsaturated
#: (the unsaturated reference), and limits 100 times an actuator's rating model no actuator.
MAX_EFFORT_SCALE = 100.0


def check_effort_scale(scale) -> float:
    """Refuse an effort scale that is not a number in (0, `MAX_EFFORT_SCALE`] (--effort-scale)."""
    if isinstance(scale, bool) or not isinstance(scale, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(scale) and 0 < scale <= MAX_EFFORT_SCALE):
        raise ValueError(f"effort_scale (--effort-scale) must be a number in (0, {MAX_EFFORT_SCALE:g}] (10: the "
                         f"unsaturated reference), got {scale!r}")
    return float(scale)


def scale_effort_limits(model: mujoco.MjModel, index: SceneIndex, scale: float) -> tuple[mujoco.MjModel, SceneIndex]:
    """The robot actuators' effort limits (``ctrlrange`` and ``forcerange``) times `scale`,
    on a copy of the model, with the index's torque limits to match.  scale 1 returns the
    inputs; scale 10 gives the unsaturated reference (nothing of the HEBI arms saturates)."""
    scale = check_effort_scale(scale)
    if scale == 1.0:
        return model, index
    model = copy.deepcopy(model)
    acts = [a for arm in index.arm_actuators for a in arm]
    model.actuator_ctrlrange[acts] *= scale
    model.actuator_forcerange[acts] *= scale
    limits = tuple(tuple(v * scale for v in arm) for arm in index.torque_limit)
    return model, dataclasses.replace(index, torque_limit=limits)
