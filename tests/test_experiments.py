"""The closed loop and the main job (issue 4): the paper's six cases over 20 s on the MJX
plant, float64.  One compiled chunk program serves every test here and the CLI test."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coopjax import experiments as E
from coopjax import gains as Gn
from coopjax import human as H
from coopjax import metrics as Mt
from coopjax import rollout as RO

# Bounds on the no-interaction case (justified in README "Main job"): while the reference
# moves (5-16 s) the load lags by about a centimetre and a few degrees in yaw, and once it
# holds still (18-20 s) the errors settle to millimetres and a fraction of a degree.
STEADY_POS_NORM = 0.03   # m, RMSE of |e_s| for t >= 5 s
STEADY_ATT_NORM = 0.10   # rad (5.7°), RMSE of |e_Θ| for t >= 5 s
REST_POS = 0.005         # m, largest |e_s| over 18-20 s
REST_ATT = 0.02          # rad (1.1°), largest |e_Θ| over 18-20 s
# Weld violations of the soft welds (solref 10 ms) under the loads of the experiment.
ARM_WELD_POS, ARM_WELD_ROT, HAND_WELD_POS = 2e-3, 2e-2, 5e-3


@pytest.fixture(scope="module")
def study():
    return E.paper_study()


@pytest.fixture(scope="module")
def program(study):
    return E.chunk_program(study)


@pytest.fixture(scope="module")
def result(study, program):
    traj = E.run_study(study, progress=False, program=program)
    return traj, E.summarize(study, traj)


def _case(study, behaviour, adaptive):
    return study.labels.index((behaviour, adaptive))


def _errors(traj, i):
    e = np.asarray(Mt.tracking_error(jnp.asarray(traj.x[i]), jnp.asarray(traj.x_ref[i])))
    return np.linalg.norm(e[:, :3], axis=1), np.linalg.norm(e[:, 3:6], axis=1)


def test_no_interaction_tracking_converges(study, result):
    traj, summary = result
    t = np.asarray(traj.t[0])
    for adaptive in (False, True):
        i = _case(study, "no interaction", adaptive)
        assert not traj.diverged[i]
        pos, att = _errors(traj, i)
        ss = t >= Mt.TRANSIENT_END
        rest = t >= 18.0
        print(f"\nno interaction, adaptive {adaptive}: steady RMSE |e_s| {np.sqrt(np.mean(pos[ss]**2)):.4f} m, "
              f"|e_Θ| {np.sqrt(np.mean(att[ss]**2)):.4f} rad; at rest max {pos[rest].max():.4f} m, "
              f"{att[rest].max():.4f} rad")
        assert np.sqrt(np.mean(pos[ss] ** 2)) < STEADY_POS_NORM
        assert np.sqrt(np.mean(att[ss] ** 2)) < STEADY_ATT_NORM
        assert pos[rest].max() < REST_POS and att[rest].max() < REST_ATT


def test_adaptive_laws_lower_the_attitude_error_under_a_disturbing_human(study, result):
    """The paper: -37% in the steady-state attitude-norm RMSE (0.21 -> 0.13 rad)."""
    _, summary = result
    t2 = summary["per_behaviour"]["disturb"]
    without, with_ = t2["steady_norm_without"][1], t2["steady_norm_with"][1]
    print(f"\ndisturbing human, steady-state |e_Θ| RMSE: without {without:.4f} rad, with {with_:.4f} rad "
          f"({t2['steady_norm_variation_pct'][1]:+.1f}%)")
    assert t2["diverged_without"] == 0 and t2["diverged_with"] == 0
    assert with_ < without


def test_welds_hold_torques_are_reported_and_nothing_is_nan(study, result):
    traj, summary = result
    limit = np.asarray(study.plant.torque_limit)
    for i, case in enumerate(summary["cases"]):
        assert all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves(traj))
        assert case["max_arm_weld_m"] < ARM_WELD_POS and case["max_arm_weld_rad"] < ARM_WELD_ROT
        if study.labels[i][0] != "no interaction":
            assert case["max_hand_weld_m"] < HAND_WELD_POS
        excess = np.maximum(np.abs(traj.tau[i]) - limit, 0.0).max(axis=1)
        np.testing.assert_allclose(traj.saturation[i], excess, atol=1e-12)
    t2 = summary["table_ii"]
    assert all(np.all(np.isfinite(t2[k])) for k in t2 if k.endswith(("_with", "_without")))


def test_the_person_acts_on_the_load(study, result):
    """The hand weld carries the behaviour: no wrench without interaction, the pulses of
    the disturbing person at 14 s and 17 s, and the estimate follows the true wrench."""
    traj, _ = result
    t = np.asarray(traj.t[0])
    none = _case(study, "no interaction", True)
    np.testing.assert_array_equal(traj.f_h[none], 0.0)
    dist = _case(study, "disturb", True)
    f = np.asarray(traj.f_h[dist])
    at14, at17, before = np.argmin(np.abs(t - 14.0)), np.argmin(np.abs(t - 17.0)), np.argmin(np.abs(t - 13.0))
    assert f[at14, 1] - f[before, 1] > 5.0     # +y pulse of 10 N
    assert f[at17, 2] - f[before, 2] < -5.0    # -z pulse of 10 N


def test_a_diverging_scenario_is_flagged_and_excluded(study, result, program):
    """A slow follower (τ_f = 0.5 s) with the adaptive laws drives the loop unstable (see
    README): the run is flagged per scenario, records stop as zeros, metrics skip it, and the
    other scenarios of the batch are untouched.  Same shapes: the compiled program is reused."""
    traj_ok, _ = result
    slow = dataclasses.replace(study.scenarios,
                               human=dataclasses.replace(study.scenarios.human,
                                                         follow_time=jnp.full(len(study.labels), 0.5)))
    before = program._cache_size()
    traj = E.run_study(dataclasses.replace(study, scenarios=slow), progress=False, max_ticks=400, program=program)
    assert program._cache_size() == before  # no recompilation for new scenario values
    flagged = np.asarray(traj.diverged)
    print(f"\nslow follower: diverged {[lbl for lbl, d in zip(study.labels, flagged) if d]} at ticks "
          f"{np.asarray(traj.diverged_tick)[flagged].tolist()}")
    assert flagged.any()
    assert all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves(traj))
    i = int(np.flatnonzero(flagged)[0])
    assert np.all(traj.x[i][int(traj.diverged_tick[i]):] == 0.0)
    none = _case(study, "no interaction", False)  # the weld is off: the follower does not matter
    assert not flagged[none]
    np.testing.assert_allclose(traj.x[none], traj_ok.x[none][:400], atol=1e-12)
    table = Mt.table_ii(jax.tree_util.tree_map(lambda a: np.asarray(a)[[i]], traj),
                        jax.tree_util.tree_map(lambda a: np.asarray(a)[[none]], traj))
    assert table["diverged_without"] == 1 and np.all(np.isnan(table["transient_without"]))
    assert np.all(np.isfinite(table["transient_with"]))


def test_bad_behaviour_and_loop_settings_are_refused(study):
    with pytest.raises(ValueError, match="human.follow_time must be > 0 s"):
        RO.make_scenario(H.assist(follow_time=-1.0))
    with pytest.raises(ValueError, match="LoopConfig.substeps must be an integer >= 1"):
        RO.LoopConfig(substeps=0)
    with pytest.raises(ValueError, match=r"substeps x plant timestep = 5 x 0.001 s must equal the control period"):
        RO.advance(study.plant, RO.LoopConfig(substeps=5), study.gains,
                   jax.tree_util.tree_map(lambda a: a[0], study.scenarios), study.reference, None, jnp.arange(1))
    with pytest.raises(ValueError, match="unknown behaviour"):
        E.paper_study(duration=1.0, behaviours=("dance",))


# ------------------------------------------------------------------ gradients

GRAD_TICKS = 30     # 0.3 s of closed loop (300 physics steps)
GRAD_SPLIT = 0.1    # s: the "steady state" of the short rollout
GRAD_EPS = 1e-4     # central differences in log-gain
GRAD_RTOL = 2e-3    # FD truncation and the physics' one Newton iteration


def test_gradient_of_steady_state_rmse_wrt_gains_matches_finite_differences(study):
    """jax.grad of the steady-state RMSE (attitude norm + position norm) of a short closed
    loop with a disturbing person and the adaptive laws, w.r.t. the log-gains."""
    reference = jax.tree_util.tree_map(lambda a: a[:GRAD_TICKS], study.reference)
    scenario = jax.tree_util.tree_map(lambda a: a[_case(study, "disturb", True)], study.scenarios)
    scenario = dataclasses.replace(scenario, human=dataclasses.replace(scenario.human,
                                                                       shake_force=jnp.asarray(20.0)))

    def loss(log_gains):
        traj = RO.rollout(study.plant, study.config, Gn.from_log(log_gains), scenario, reference)
        norms = Mt.norm_rmse(traj, "steady", transient_end=GRAD_SPLIT)
        return norms[0] + norms[1]

    value_and_grad = jax.jit(jax.value_and_grad(loss))
    lg = Gn.to_log(study.gains)
    value, grad = value_and_grad(lg)
    assert np.isfinite(float(value)) and float(value) > 0
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree_util.tree_leaves(grad))
    checks = [("gamma2", 4), ("gamma3", 3), ("gamma1", 0), ("gamma_d", 2), ("sigma", ())]
    for field, k in checks:
        value_k = getattr(lg, field)
        bump = lambda e: dataclasses.replace(lg, **{field: value_k.at[k].add(e)})  # noqa: E731
        fd = (value_and_grad(bump(GRAD_EPS))[0] - value_and_grad(bump(-GRAD_EPS))[0]) / (2 * GRAD_EPS)
        g = float(getattr(grad, field)[k])
        print(f"\nd loss / d log {field}[{k}]: grad {g:+.6e}, central difference {float(fd):+.6e}")
        assert abs(g - float(fd)) <= GRAD_RTOL * max(abs(float(fd)), 1e-3 * float(value))
