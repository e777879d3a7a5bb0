"""The closed loop and the main job: the paper's six cases over 20 s on the MJX
plant, float64.  One compiled chunk program serves every test here and the CLI test."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coopjax import batch
from coopjax import controllers
from coopjax import experiments
from coopjax import gains
from coopjax import human
from coopjax import metrics
from coopjax import rollout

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
    return experiments.paper_study()


@pytest.fixture(scope="module")
def program(study):  # noqa: D103 (one compiled chunk program for the whole module)
    return batch.chunk_program(study)


@pytest.fixture(scope="module")
def results(study, program):
    """{gain set: (trajectory, summary)} for Table I and Table I with σ = 500."""
    out, sizes = {}, []
    for name, gain_set in controllers.gain_sets().items():
        s = dataclasses.replace(study, gains=gain_set)
        traj = batch.run_study(s, progress=False, program=program)
        out[name] = (traj, experiments.summarize(s, traj))
        sizes.append(program.compiled_count())
    assert sizes[0] == sizes[-1]  # new gain values reuse the compiled program
    return out


# The committed trajectories of the six cases (`tests/reference/make.py`), relative to their
# size: the same program gives them bit for bit on one machine; another CPU's vector units may
# round differently (measured: equal to the bit on the 2-core AMD EPYC).
REFERENCE_TOL = 1e-9


def test_the_six_cases_give_the_committed_trajectories(results):
    """The paper's six cases for Table I and σ = 500 against the trajectories committed before
    the controller's stages became plug-ins: every 50th tick of x and τ and the final x."""
    from pathlib import Path

    ref = np.load(Path(__file__).parent / "reference" / "paper_cases.npz")
    every = 50
    for name in ("table_i", "sigma_500"):
        traj, _ = results[name]
        got = {"x": np.asarray(traj.x)[:, ::every], "tau": np.asarray(traj.tau)[:, ::every],
               "x_final": np.asarray(traj.x)[:, -1]}
        for key, value in got.items():
            want = ref[f"{name}_{key}"]
            np.testing.assert_allclose(value, want, rtol=0, atol=REFERENCE_TOL * np.abs(want).max(),
                                       err_msg=f"{name}: {key}")


def _case(study, behaviour, adaptive):
    return study.labels.index((behaviour, adaptive))


def _errors(traj, i):
    e = np.asarray(metrics.tracking_error(jnp.asarray(traj.x[i]), jnp.asarray(traj.x_ref[i])))
    return np.linalg.norm(e[:, :3], axis=1), np.linalg.norm(e[:, 3:6], axis=1)


@pytest.mark.parametrize("gain_set", ["table_i", "sigma_500"])
def test_no_interaction_tracking_converges(study, results, gain_set):
    traj, _ = results[gain_set]
    t = np.asarray(traj.t[0])
    for adaptive in (False, True):
        i = _case(study, "no interaction", adaptive)
        assert not traj.diverged[i]
        pos, att = _errors(traj, i)
        ss, rest = t >= metrics.TRANSIENT_END, t >= 18.0
        print(f"\n{gain_set}, no interaction, adaptive {adaptive}: steady RMSE |e_s| "
              f"{np.sqrt(np.mean(pos[ss]**2)):.4f} m, |e_Θ| {np.sqrt(np.mean(att[ss]**2)):.4f} rad; "
              f"at rest max {pos[rest].max():.4f} m, {att[rest].max():.4f} rad")
        assert np.sqrt(np.mean(pos[ss] ** 2)) < STEADY_POS_NORM
        assert np.sqrt(np.mean(att[ss] ** 2)) < STEADY_ATT_NORM
        assert pos[rest].max() < REST_POS and att[rest].max() < REST_ATT


def test_adaptive_laws_lower_the_attitude_error_under_a_disturbing_human(study, results):
    """The paper: -37% in the steady-state attitude-norm RMSE (0.21 -> 0.13 rad).  With
    σ = 500 every case is stable and the adaptive laws lower the error for each behaviour."""
    _, summary = results["sigma_500"]
    for behaviour, t2 in summary["per_behaviour"].items():
        without, with_ = t2["steady_norm_without"][1], t2["steady_norm_with"][1]
        print(f"\n{behaviour}: steady-state |e_Θ| RMSE without {without:.4f} rad, with {with_:.4f} rad "
              f"({t2['steady_norm_variation_pct'][1]:+.1f}%)")
        assert t2["diverged_without"] == 0 and t2["diverged_with"] == 0
        assert with_ < without


def test_table_i_adaptation_diverges_under_the_disturbing_human_and_is_flagged(study, results):
    """With Table I's σ = 200 the disturbed run with the adaptive laws loses stability (README):
    it is flagged, its records stop as zeros (no NaN), Table II excludes it, and the other
    five cases of the batch run to the end."""
    traj, summary = results["table_i"]
    flagged = np.asarray(traj.diverged)
    bad = _case(study, "disturb", True)
    assert flagged.tolist() == [i == bad for i in range(len(study.labels))]
    k = int(traj.diverged_tick[bad])
    print(f"\nTable I, disturb with adaptive: diverged at t = {k * 0.01:.2f} s")
    assert 0.0 < k * 0.01 < 20.0  # 4.47 s on the HEBI arm (14.66 s on the previous arm model)
    assert np.all(traj.x[bad][k:] == 0.0) and np.all(traj.f_hat_h[bad][k:] == 0.0)
    assert all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves(traj))
    d = summary["per_behaviour"]["disturb"]
    assert d["diverged_with"] == 1 and np.all(np.isnan(d["steady_with"]))
    assert summary["table_ii"]["diverged_with"] == 1 and np.all(np.isfinite(summary["table_ii"]["steady_with"]))


@pytest.mark.parametrize("gain_set", ["table_i", "sigma_500"])
def test_welds_hold_torques_are_reported_and_nothing_is_nan(study, results, gain_set):
    traj, summary = results[gain_set]
    limit = np.asarray(study.plant.torque_limit)
    assert all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves(traj))
    for i, case in enumerate(summary["cases"]):
        excess = np.maximum(np.abs(traj.tau[i]) - limit, 0.0).max(axis=1)
        np.testing.assert_allclose(traj.saturation[i], excess, atol=1e-12)
        if case["diverged"]:
            continue
        assert case["max_arm_weld_m"] < ARM_WELD_POS and case["max_arm_weld_rad"] < ARM_WELD_ROT
        if study.labels[i][0] != "no interaction":
            assert case["max_hand_weld_m"] < HAND_WELD_POS


def test_the_person_acts_on_the_load(study, results):
    """The hand weld carries the behaviour: no wrench without interaction, the pulses of the
    disturbing person at 14 s and 17 s, and the estimate follows the true wrench."""
    traj, _ = results["sigma_500"]
    t = np.asarray(traj.t[0])
    none = _case(study, "no interaction", True)
    np.testing.assert_array_equal(traj.f_h[none], 0.0)
    dist = _case(study, "disturb", False)
    f = np.asarray(traj.f_h[dist])
    at14, at17, before = np.argmin(np.abs(t - 14.0)), np.argmin(np.abs(t - 17.0)), np.argmin(np.abs(t - 13.0))
    print(f"\nf_H at 13, 14, 17 s: {f[before, :3].round(2)}, {f[at14, :3].round(2)}, {f[at17, :3].round(2)} N")
    # The person means 10 N; the load and the arm give way, so 5-8 N reach the load (measured
    # +4.8 N in y at 14 s, -8.1 N in z at 17 s against 13 s).
    assert f[at14, 1] - f[before, 1] > 3.0     # +y pulse
    assert f[at17, 2] - f[before, 2] < -3.0    # -z pulse
    on = _case(study, "disturb", True)
    f_hat, f_true = np.asarray(traj.f_hat_h[on])[:, :3], np.asarray(traj.f_h[on])[:, :3]
    corr = np.sum(f_hat * f_true) / np.sqrt(np.sum(f_hat**2) * np.sum(f_true**2))
    print(f"correlation of f̂_H with f_H (forces, disturb, σ = 500): {corr:.2f}")
    assert corr > 0.0


def test_sensor_noise_is_seeded_per_scenario(study, program, results):
    """Motion-capture and encoder noise (a scenario value: the compiled program is reused):
    the same seed gives the same run, another seed another run, and tracking stays close to
    the noise-free run."""
    def noisy(seed):
        n = len(study.labels)
        full = lambda v: jnp.full(n, v, dtype=study.gains.sigma.dtype)  # noqa: E731
        noise = rollout.SensorNoise(load_pos=full(1e-3), load_rpy=full(2e-3), load_vel=full(5e-3),
                                    load_ang_vel=full(1e-2), joint_rate=full(1e-3),
                                    deflection=full(1e-3))
        keys = jnp.stack([jax.random.key_data(jax.random.PRNGKey(seed + i)) for i in range(n)])
        sc = dataclasses.replace(study.scenarios, noise=noise, key=keys)
        return batch.run_study(dataclasses.replace(study, scenarios=sc), progress=False, max_ticks=200, program=program)

    before = program.compiled_count()
    a, b, c = noisy(0), noisy(0), noisy(100)
    assert program.compiled_count() == before
    np.testing.assert_array_equal(a.x, b.x)
    assert np.abs(a.x - c.x).max() > 1e-6
    clean = results["sigma_500"][0]
    i = _case(study, "no interaction", False)
    assert not a.diverged.any()
    assert 1e-6 < np.abs(a.x[i] - clean.x[i][:200]).max() < 5e-3


def test_a_sampled_batch_runs_through_the_same_program(study, program, results):
    """Monte Carlo scenarios (`coopjax.montecarlo`) of the same batch size reuse the compiled
    program, through a second `chunk_program` too: only values change.  Each diverged scenario is flagged, never NaN."""
    from coopjax import montecarlo

    sampled = montecarlo.sample_scenarios(11, len(study.labels))
    before = program.compiled_count()
    fresh = batch.chunk_program(study)  # a second program of the same settings shares the jitted step
    assert fresh.step is program.step
    traj = batch.run_study(dataclasses.replace(study, scenarios=sampled), progress=False, max_ticks=200,
                           program=fresh)
    assert program.compiled_count() == before
    assert all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree_util.tree_leaves(traj))
    stats = montecarlo.batch_statistics(np.asarray(metrics.norm_rmse(traj, "all"))[:, 1], traj.diverged)
    print(f"\nsampled batch, attitude-norm RMSE over 2 s: {stats}")
    assert stats["count"] + round(stats["diverged_share"] * len(study.labels)) == len(study.labels)


def test_bad_behaviour_and_loop_settings_are_refused(study):
    with pytest.raises(ValueError, match="human.follow_time must be > 0 s"):
        rollout.make_scenario(human.assist(follow_time=-1.0))
    with pytest.raises(ValueError, match="LoopConfig.substeps must be an integer >= 1"):
        rollout.LoopConfig(substeps=0)
    with pytest.raises(ValueError, match=r"substeps x plant timestep = 5 x 0.001 s must equal the control period"):
        rollout.advance(study.plant, rollout.LoopConfig(substeps=5), study.gains,
                        jax.tree_util.tree_map(lambda a: a[0], study.scenarios), study.reference, None, jnp.arange(1))
    with pytest.raises(ValueError, match="unknown behaviour"):
        experiments.paper_study(duration=1.0, behaviours=("dance",))


# ------------------------------------------------------------------ gradients

GRAD_TICKS = 30     # 0.3 s of closed loop (300 physics steps)
GRAD_SPLIT = 0.1    # s: the "steady state" of the short rollout
GRAD_EPS = 1e-4     # central differences in log-gain
GRAD_RTOL = 2e-3    # FD truncation and the physics' one Newton iteration


def test_gradient_of_steady_state_rmse_wrt_gains_matches_finite_differences(study, few_runs_options):
    """jax.grad of the steady-state RMSE (attitude norm + position norm) of a short closed
    loop with a disturbing person and the adaptive laws, w.r.t. the log-gains."""
    reference = jax.tree_util.tree_map(lambda a: a[:GRAD_TICKS], study.reference)
    scenario = jax.tree_util.tree_map(lambda a: a[_case(study, "disturb", True)], study.scenarios)
    scenario = dataclasses.replace(scenario, human=dataclasses.replace(scenario.human,
                                                                       shake_force=jnp.asarray(20.0)))

    def loss(log_gains):
        traj = rollout.rollout(study.plant, study.config, gains.from_log(log_gains), scenario, reference)
        norms = metrics.norm_rmse(traj, "steady", transient_end=GRAD_SPLIT)
        return norms[0] + norms[1]

    value_and_grad = jax.jit(jax.value_and_grad(loss), compiler_options=few_runs_options)  # it runs 11 times
    lg = gains.to_log(study.gains)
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


@pytest.mark.slow
def test_a_one_tick_measurement_delay_keeps_the_loop_stable():
    """`delay_ticks`: the torque of tick k acts during tick k + 1 (a static setting: its own
    compiled program, hence slow).  The no-interaction case still tracks, and differs from
    the undelayed run."""
    st = experiments.paper_study(duration=6.0, behaviours=("no interaction",), loop=rollout.LoopConfig(delay_ticks=1))
    st = dataclasses.replace(st, gains=controllers.gain_sets()["sigma_500"])
    traj = batch.run_study(st, progress=False)
    ref = dataclasses.replace(st, config=rollout.LoopConfig())
    undelayed = batch.run_study(ref, progress=False)
    assert not traj.diverged.any()
    pos, att = _errors(traj, 0)
    assert pos.max() < 0.01 and att.max() < 0.05
    assert np.abs(traj.x - undelayed.x).max() > 1e-6


# ------------------------------------------------------------------ devices, the MuJoCo C baseline

SHARD_ROWS = [1, 4, 5]   # assist / disturb with adaptive, disturb without: 3 rows, padded to 4
SHARD_TICKS = 30
SHARD_SCRIPT = """
import os, sys
os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
import coopjax, dataclasses, jax, numpy as np
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", sys.argv[2])
from coopjax import batch, controllers, devices, experiments
assert jax.device_count() == 2, jax.devices()
rows = {rows}
st = experiments.paper_study()
st = dataclasses.replace(st, gains=controllers.gain_sets()["sigma_500"], labels=tuple(st.labels[i] for i in rows),
                         scenarios=jax.tree_util.tree_map(lambda a: a[np.asarray(rows)], st.scenarios))
program = batch.chunk_program(st)
assert program.mesh.devices.size == 2 and devices.padded_size(len(rows), program.mesh) == 4
# groups of one scenario per device: rows [0, 1] and [2] (padded)
groups, per = batch.batch_groups(len(rows), program.mesh, cpu_group=1)
assert [list(g) for g in groups] == [[0, 1], [2]] and per == 2, (groups, per)
traj = batch.run_study(st, progress=False, max_ticks={ticks}, program=program, cpu_group=1)
np.savez(sys.argv[1], x=traj.x, tau=traj.tau, diverged=traj.diverged, f_hat_h=traj.f_hat_h)
"""


def test_a_batch_sharded_over_two_devices_gives_the_one_device_results(results, tmp_path):
    """The batch split over a one-axis mesh of 2 (forced) CPU devices, in groups through
    one program with a padded last group, reproduces the single-device rows (a fresh
    process: the device count is fixed when JAX starts)."""
    import os
    import subprocess
    import sys

    from conftest import CACHE_DIR

    out = tmp_path / "sharded.npz"
    script = SHARD_SCRIPT.format(rows=SHARD_ROWS, ticks=SHARD_TICKS)
    proc = subprocess.run([sys.executable, "-c", script, str(out), str(CACHE_DIR)], capture_output=True, text=True,
                          timeout=1800, env=os.environ.copy())
    assert proc.returncode == 0, proc.stderr[-3000:]
    sharded = np.load(out)
    single = results["sigma_500"][0]
    for k in ("x", "tau", "f_hat_h"):
        want = np.asarray(getattr(single, k))[SHARD_ROWS, :SHARD_TICKS]
        np.testing.assert_allclose(sharded[k], want, rtol=0, atol=1e-9 * max(1.0, np.abs(want).max()))
    assert not sharded["diverged"].any()


# MuJoCo C + NumPy against MJX over the whole 20 s (σ = 500): measured 1.3e-5 (m, rad) and
# 1.1e-3 N m at most (the MJX plant and C differ in round-off and the solver's single
# Newton iteration; the closed loop keeps the differences from growing).
C_LOOP_X_TOL, C_LOOP_TAU_TOL = 1e-4, 1e-2


def test_mujoco_c_and_numpy_loop_reproduces_the_mjx_closed_loop(study, results):
    """`coopjax.baseline.CLoop` (mj_step, the NumPy controller, MuJoCo C's own
    Jacobians, inertia and bias) over the six paper cases for 20 s against the MJX loop:
    an independent check of the plant interface, the measurements and the tick."""
    from coopjax import baseline

    traj = results["sigma_500"][0]
    loop = baseline.CLoop(study.config)
    gain_set = controllers.gain_sets()["sigma_500"]
    for i, label in enumerate(study.labels):
        sc = jax.tree_util.tree_map(lambda a: a[i], study.scenarios)
        out = loop.rollout(gain_set, sc, study.reference)
        assert not out["diverged"] and out["ok"].all(), label
        dx = np.abs(out["x"] - traj.x[i]).max()
        dtau = np.abs(out["tau"] - traj.tau[i]).max()
        print(f"\n{label}: max |x_C - x_MJX| {dx:.2e}, max |τ_C - τ_MJX| {dtau:.2e} N m")
        assert dx < C_LOOP_X_TOL and dtau < C_LOOP_TAU_TOL


def test_a_shorter_run_goes_through_the_same_program_and_is_the_start_of_the_longer(study, program, results):
    """Chunk programs take the reference held at its last sample to whole blocks of ticks
    (`batch.program_reference`), so a 1 s study runs through the 20 s study's compiled
    program.  Its records are the first second of the 20 s run, bitwise, except where the
    assisting person's 0.5 s look-ahead passes the end of the 1 s reference (the 20 s one
    starts to move at 1 s); there the held last sample is what the C + NumPy loop's own
    look-ahead, clipped to the last tick, reads."""
    from coopjax import baseline

    gain_set = controllers.gain_sets()["sigma_500"]
    short = dataclasses.replace(experiments.paper_study(duration=1.0), gains=gain_set)
    n = short.reference.n_ticks
    compiled = program.compiled_count()
    traj = batch.run_study(short, progress=False, program=program)
    assert program.compiled_count() == compiled
    longer = results["sigma_500"][0]
    loop = baseline.CLoop(short.config)
    for i, (behaviour, adaptive) in enumerate(short.labels):
        lead = int(round(float(short.scenarios.human.assist_lead[i]) / short.config.controller.dt))
        same = n - lead if behaviour == "assist" else n
        for name in ("x", "tau", "f_h", "f_hat_h"):
            np.testing.assert_array_equal(getattr(traj, name)[i, :same], getattr(longer, name)[i, :same], err_msg=name)
        if behaviour == "assist":
            out = loop.rollout(gain_set, jax.tree_util.tree_map(lambda a: a[i], short.scenarios), short.reference)
            dx, dtau = np.abs(out["x"] - traj.x[i]).max(), np.abs(out["tau"] - traj.tau[i]).max()
            print(f"\n1 s, assist, adaptive {adaptive}: same as the 20 s run for {same} of {n} ticks; "
                  f"max |x_C - x_MJX| {dx:.2e}, max |τ_C - τ_MJX| {dtau:.2e} N m")
            assert 0 < same < n and dx < C_LOOP_X_TOL and dtau < C_LOOP_TAU_TOL


def test_exported_tick_drives_mujoco_c_like_the_mjx_loop_and_equals_the_library_tick(study, results, tmp_path):
    """`coopjax export` of the σ = 500 controller, run by `coopjax.sil` on MuJoCo C through the
    disturbed case (with the adaptive laws, 20 s): it tracks the MJX closed loop within the
    baseline's tolerances, and on the measurements it recorded (every 10th tick) its ticks
    equal `controller_tick` to 1e-12."""
    from test_deploy import assert_tick_equal

    from coopjax import controller
    from coopjax import export
    from coopjax import sil

    gain_set = controllers.gain_sets()["sigma_500"]
    folder = export.export_tick(tmp_path / "export", gain_set, torque_limit=study.plant.torque_limit)
    report, timed = sil.run(folder, "disturb", record_every=10)
    traj = results["sigma_500"][0]
    row = study.labels.index(("disturb", True))
    out = report.trajectory
    assert not report.diverged and out["ok"].all() and len(out["x"]) == experiments.DURATION_TICKS
    dx, dtau = np.abs(out["x"] - traj.x[row]).max(), np.abs(out["tau"] - traj.tau[row]).max()
    print(f"\nexported tick on MuJoCo C: max |x - x_MJX| {dx:.2e}, max |τ - τ_MJX| {dtau:.2e} N m; "
          f"latency p50 {report.percentiles()['p50']:.0f} µs")
    assert dx < C_LOOP_X_TOL and dtau < C_LOOP_TAU_TOL

    tick = jax.jit(controller.controller_tick, static_argnums=0)
    model, limit = controller.paper_model(), jnp.asarray(study.plant.torque_limit)
    assert len(timed.records) == experiments.DURATION_TICKS // 10
    for meas, ref, state, got in timed.records:
        want = tick(controller.ControllerConfig(), model, gain_set, controller.ControllerState(**state),
                    controller.Measurements(**meas), controller.References(**ref), True, limit)
        assert_tick_equal(got, *want, np.asarray(limit))


def test_cpu_batches_run_in_groups_of_cpu_group_per_device():
    from coopjax import devices

    mesh = devices.batch_mesh()
    groups, per = batch.batch_groups(40, mesh)
    assert per == batch.CPU_GROUP * mesh.devices.size == 16
    assert [(g.start, g.stop) for g in groups] == [(0, 16), (16, 32), (32, 40)]
    assert batch.batch_groups(6, mesh) == ([range(0, 6)], 6)
