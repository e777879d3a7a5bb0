"""The MJCF scenes: the parts, the two-arm scene, the n-arm builder and the loader."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from coopjax import scene

# MjSpec round trip of the committed XML: the file stores the keyframe and the welded
# site orientations at full precision, so it must equal the builder's model exactly up
# to float printing (1e-12) in the places that decide the weld consistency.
XML_ROUND_TRIP_TOL = 1e-12
# A weld consistent with its keyframe: position and orientation residual at t = 0.
WELD_AT_REST_TOL = 1e-9


def _weld_residual(model, key=0):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, key)
    mujoco.mj_forward(model, data)
    eq_rows = data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    return float(np.abs(data.efc_pos[eq_rows]).max()), int(eq_rows.sum())


def test_load_matches_paper():
    model, idx = scene.load_scene()
    body = idx.load_body
    assert model.body_mass[body] == pytest.approx(2.117)
    np.testing.assert_allclose(model.body_inertia[body], [0.0297, 0.0316, 0.0440])
    np.testing.assert_allclose(model.site_pos[idx.grasp_sites[0]], [0, -0.145, 0])
    np.testing.assert_allclose(model.site_pos[idx.grasp_sites[1]], [0, 0.145, 0])
    np.testing.assert_allclose(model.site_pos[idx.human_grasp_site], [0.153, 0.145, -0.085])


def test_human_arm_is_flexible_joint_model():
    model, idx = scene.load_scene()
    delta = np.asarray(idx.human_delta_dofs)
    mu = np.asarray(idx.human_mu_dofs)
    assert (model.jnt_stiffness[model.dof_jntid[delta]] > 0).all()
    assert (model.dof_damping[delta] > 0).all()
    assert (model.jnt_stiffness[model.dof_jntid[mu]] == 0).all()
    assert (model.dof_armature[mu] > 0).all()
    human_bodies = np.unique(model.dof_bodyid[delta])
    assert (model.body_gravcomp[human_bodies] == 1).all()
    # Shallow tree: shoulder, forearm and hand bodies carry all 14 hinges.
    assert len(human_bodies) == 3


def test_two_arm_scene_layout_and_grasp_consistency():
    model, idx = scene.load_scene()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, idx.grasp_key)
    mujoco.mj_forward(model, data)
    # The arm bases are fused into the world body; their J1 axes stand 0.987 m apart in y.
    bases = [data.xanchor[model.joint(f"r{i}_j1").id] for i in (1, 2)]
    np.testing.assert_allclose(bases[1] - bases[0], [0, 0.987, 0], atol=1e-12)
    residual, rows = _weld_residual(model, idx.grasp_key)
    assert rows == 18  # three welds, six rows each
    assert residual < WELD_AT_REST_TOL
    # The human holds the load where it stands beside it, with a non-singular arm (A2).
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, idx.hand_site)
    J_H = np.vstack([jacp, jacr])[:, list(idx.human_delta_dofs)]
    assert np.linalg.svd(J_H, compute_uv=False)[-1] > 0.05


def test_committed_scene_equals_builder():
    built = scene.build_scene()
    committed, _ = scene.load_scene()
    for field in ("key_qpos", "site_quat", "site_pos", "body_mass", "body_inertia", "body_pos", "dof_damping",
                  "jnt_stiffness", "eq_solref", "eq_solimp"):
        np.testing.assert_allclose(getattr(committed, field), getattr(built, field), atol=XML_ROUND_TRIP_TOL,
                                   err_msg=f"{field}: run coopjax scene --write to regenerate scenes/cooperative.xml")


@pytest.mark.parametrize("n", [3, 4])
def test_builder_makes_n_arm_scene(n):
    model = scene.build_scene(scene.placements_on_circle(n))
    idx = scene.index_scene(model)
    assert idx.n_arms == n and len(idx.arm_welds) == n
    residual, rows = _weld_residual(model, idx.grasp_key)
    assert rows == 6 * (n + 1)
    assert residual < WELD_AT_REST_TOL


def test_builder_refuses_unreachable_grasp():
    far = (scene.ArmPlacement((0, 0, 0), 0.0, (0, -0.145, 0)), scene.ArmPlacement((0, 3.0, 0), 0.0, (0, 0.145, 0)))
    with pytest.raises(scene.SceneError, match="arm 2 cannot reach"):
        scene.build_scene(far)
    with pytest.raises(scene.SceneError, match=">= 2 arms"):
        scene.build_scene(far[:1])


def _xml_with(old: str, new: str) -> str:
    text = (scene.SCENES_DIR / scene.COOPERATIVE_FILE).read_text()
    assert old in text, old
    return text.replace(old, new, 1)


@pytest.mark.parametrize(
    "old, new, message",
    [
        ('name="r2_ee"', 'name="r2_tool"', "'r2_ee' \\(end-effector site of arm 2\\)"),
        ('name="human_elbow_flexion_delta"', 'name="human_elbow_flex"', "'human_elbow_flexion_delta'"),
        ('name="weld_human"', 'name="weld_person"', "'weld_human' \\(weld\\)"),
        ('name="load_grasp_h"', 'name="load_grasp_person"', "'load_grasp_h'"),
    ],
)
def test_loader_names_missing_elements(old, new, message):
    # Renaming breaks references elsewhere in the file too; replace those as well.
    text = (scene.SCENES_DIR / scene.COOPERATIVE_FILE).read_text()
    old_name, new_name = old.split('"')[1], new.split('"')[1]
    text = text.replace(f'"{old_name}"', f'"{new_name}"')
    with pytest.raises(scene.SceneError, match=message):
        scene.load_scene(text)


def test_loader_refuses_unsupported_geom_pair():
    text = _xml_with('name="r1_link_1_tube" ', 'name="r1_link_1_tube" contype="1" conaffinity="1" ')
    text = text.replace('name="r2_j3_housing" ', 'name="r2_j3_housing" contype="1" conaffinity="1" ', 1)
    with pytest.raises(scene.SceneError, match="unsupported geom pair.*r1_link_1_tube.*CYLINDER.*r2_j3_housing.*BOX"):
        scene.load_scene(text)


def test_loader_refuses_arm_with_too_few_joints_and_bad_xml():
    with pytest.raises(scene.SceneError, match="does not compile"):
        scene.load_scene("<mujoco><worldbody><body name='x'></worldbody></mujoco>")
    with pytest.raises(scene.SceneError, match="needs >= 2"):
        scene.load_scene(str(scene.SCENES_DIR / scene.ARM_FILE))
