"""References (spec section 10): C² minimum-jerk load references, consistent grasp-point
references, and the refusal of references through pitch ±90° or out of reach."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coopjax import controller
from coopjax import experiments
from coopjax import references
from coopjax import scene

FD_H = 1e-5
FD_TOL = 1e-6  # central differences of smooth polynomials and trig functions, float64
ROUND_OFF = 1e-12


def _at(t):
    return references.load_reference(experiments.PAPER_WAYPOINTS, jnp.asarray(t, dtype=jnp.float64))


def test_load_reference_is_c2_and_its_derivatives_are_exact():
    w = experiments.PAPER_WAYPOINTS
    for t in np.linspace(0.05, 15.9, 41):
        vals, (hi, lo) = _at(t), (_at(t + FD_H), _at(t - FD_H))
        for q, dq in ((0, 1), (1, 2), (3, 4), (4, 5)):  # s -> ṡ -> s̈, Θ -> Θ̇ -> Θ̈
            np.testing.assert_allclose((hi[q] - lo[q]) / (2 * FD_H), vals[dq], atol=FD_TOL, err_msg=f"t={t}")
    for tk, p, a in zip(w.times, w.positions, w.rpy):  # at every waypoint: at rest, on it
        s, sd, sdd, th, thd, thdd = _at(tk)
        np.testing.assert_allclose(s, p, atol=ROUND_OFF)
        np.testing.assert_allclose(th, a, atol=ROUND_OFF)
        for v in (sd, sdd, thd, thdd):
            np.testing.assert_allclose(v, 0.0, atol=ROUND_OFF)
        for eps in (1e-7, -1e-7):  # acceleration is continuous across the waypoint
            np.testing.assert_allclose(_at(tk + eps)[2], sdd, atol=1e-5)


def test_paper_reference_is_like_the_papers():
    """About 0.85 m of load travel at about 0.1 m/s, attitude changes of 0.2-0.3 rad."""
    ref = references.sample(experiments.PAPER_WAYPOINTS, controller.PAPER_GRASP_POINTS,
                            controller.PAPER_HUMAN_GRASP_POINT, 20.0, 0.01)
    s = np.asarray(ref.refs.x[:, :3])
    path = np.linalg.norm(np.diff(s, axis=0), axis=1).sum()
    speed = np.linalg.norm(np.asarray(ref.refs.x_dot[:, :3]), axis=1).max()
    print(f"\nload path {path:.3f} m, peak speed {speed:.3f} m/s")
    assert 0.75 < path < 0.95 and 0.08 < speed < 0.13
    assert 0.15 <= np.abs(np.asarray(ref.refs.x[:, 3:6])).max() <= 0.35


def test_grasp_point_references_are_consistent_with_the_load_reference():
    """p_r,i = s_r + R(Θ_r) r_i^B, and ṗ_r,i, p̈_r,i are its derivatives (spec §10)."""
    gp = jnp.asarray(controller.PAPER_GRASP_POINTS)

    def refs(t):
        return references.consistent_references(*_at(t), gp)

    for t in (1.7, 5.2, 8.9, 13.3):
        r, hi, lo = refs(t), refs(t + FD_H), refs(t - FD_H)
        np.testing.assert_allclose((hi.x - lo.x) / (2 * FD_H), r.x_dot, atol=FD_TOL)
        np.testing.assert_allclose((hi.x_dot - lo.x_dot) / (2 * FD_H), r.x_ddot, atol=FD_TOL)
        s, th = r.x[:3], r.x[3:6]
        from coopjax.load_model import rpy_rotation
        np.testing.assert_allclose(r.x[6:].reshape(2, 3), s + gp @ rpy_rotation(th).T, atol=ROUND_OFF)


def test_references_through_pitch_90_or_out_of_reach_are_refused():
    with pytest.raises(ValueError, match=r"waypoints.rpy pitch \(column 1\) must lie inside"):
        references.Waypoints(times=(0, 1), positions=((0, 0, 0), (0, 0, 0)), rpy=((0, 0, 0), (0, np.pi / 2, 0)))
    with pytest.raises(ValueError, match="waypoints.times must start at 0 and increase strictly"):
        references.Waypoints(times=(0, 2, 1), positions=((0, 0, 0),) * 3, rpy=((0, 0, 0),) * 3)
    with pytest.raises(ValueError, match=r"waypoints.positions must be finite with shape \(2, 3\)"):
        references.Waypoints(times=(0, 1), positions=((0, 0, 0),), rpy=((0, 0, 0), (0, 0, 0)))
    model, idx = scene.load_scene()
    ws = references.workspace_of_scene(model, idx, samples=500)
    s0 = np.asarray(scene.DEFAULT_LOAD_POS)
    far = references.Waypoints(times=(0, 5), positions=(s0, s0 + [0.6, 0.0, 0.0]), rpy=((0, 0, 0), (0, 0, 0)))
    with pytest.raises(ValueError, match=r"references.x p_r,1 .* leaves the reachable workspace of arm 1"):
        references.sample(far, controller.PAPER_GRASP_POINTS, controller.PAPER_HUMAN_GRASP_POINT, 6.0, 0.01,
                          workspace=ws)
    away = references.Waypoints(times=(0, 5), positions=(s0, s0 + [-0.2, -0.1, -0.1]), rpy=((0, 0, 0), (0, 0, 0)))
    with pytest.raises(ValueError, match="hand point .* leaves the reachable workspace of the person"):
        references.sample(away, controller.PAPER_GRASP_POINTS, controller.PAPER_HUMAN_GRASP_POINT, 6.0, 0.01,
                          workspace=ws)
    references.sample(experiments.PAPER_WAYPOINTS, controller.PAPER_GRASP_POINTS, controller.PAPER_HUMAN_GRASP_POINT,
                      20.0, 0.01, workspace=ws)
    # With the wrist hanging (J4 = J3 - J2) instead of leaning back, every point of the
    # paper's reference is within reach of both shoulders, but on the sideways moves arm 1
    # comes near a singular configuration and arm 2 cannot hold its welded grasp pose at
    # all (13 s): the pose check refuses it.
    hanging = scene.build_scene(grasp_posture=(0.0, 0.6, 1.4, 0.8, np.pi / 2, 0.0))
    ws_hanging = references.workspace_of_scene(hanging, scene.index_scene(hanging), samples=500)
    with pytest.raises(ValueError, match=r"references.x \(the load pose s_r, Θ_r\) at t = \d+.\d\d s: arm [12] "
                                         r"(cannot hold its grasp pose|comes within)"):
        references.sample(experiments.PAPER_WAYPOINTS, controller.PAPER_GRASP_POINTS,
                          controller.PAPER_HUMAN_GRASP_POINT, 20.0, 0.01, workspace=ws_hanging)


# The paper's reference keeps both HEBI arms at least this far from a singular configuration
# (smallest singular value of J_i at the welded grasp pose; 0.20 at the grasp keyframe).
PAPER_REFERENCE_MIN_SINGULAR_VALUE = 0.10


def test_arm_conditioning_holds_the_welded_grasp_along_the_paper_reference():
    import mujoco

    model, idx = scene.load_scene()
    ref = references.sample(experiments.PAPER_WAYPOINTS, controller.PAPER_GRASP_POINTS,
                            controller.PAPER_HUMAN_GRASP_POINT, 20.0, 0.01)
    pose = np.asarray(ref.refs.x)[:, :6]
    sv = references.arm_conditioning(model, idx, pose, every=10)
    assert sv.shape == (200, 2) and np.all(np.isfinite(sv))
    assert sv.min() >= PAPER_REFERENCE_MIN_SINGULAR_VALUE
    # At t = 0 the solution is the keyframe itself: J_i there has the same singular values.
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, idx.grasp_key)
    mujoco.mj_forward(model, data)
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, jacr, idx.ee_sites[0])
    keyframe = np.linalg.svd(np.vstack([jacp, jacr])[:, list(idx.arm_dofs[0])], compute_uv=False)[-1]
    assert sv[0, 0] == pytest.approx(keyframe, rel=1e-6)


def test_a_held_reference_keeps_its_ticks_and_holds_its_last_sample():
    """`references.held`: the first T ticks are the reference's, every later tick its last
    sample, in every field; a length below T is refused.  Chunk programs get the reference
    held to whole `batch.REFERENCE_BLOCK`s."""
    ref = references.sample(experiments.PAPER_WAYPOINTS, controller.PAPER_GRASP_POINTS,
                            controller.PAPER_HUMAN_GRASP_POINT, 1.0, 0.01)
    n = ref.n_ticks
    held = references.held(ref, n + 7)
    assert held.n_ticks == n + 7
    for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(held)):
        assert b.shape == (n + 7, *a.shape[1:]) and b.dtype == a.dtype
        np.testing.assert_array_equal(b[:n], a)
        np.testing.assert_array_equal(b[n:], np.broadcast_to(np.asarray(a)[-1], (7, *a.shape[1:])))
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(np.array_equal, references.held(ref, n), ref))
    with pytest.raises(ValueError, match=f"n_ticks must be an integer >= the reference's {n} ticks, got {n - 1}"):
        references.held(ref, n - 1)
    from coopjax import batch

    block = batch.REFERENCE_BLOCK
    assert batch.program_reference(ref).n_ticks == block == batch.program_reference(references.held(ref, block)).n_ticks
    assert batch.program_reference(references.held(ref, block + 1)).n_ticks == 2 * block
