"""The MJX-Warp physics backend on the CPU: what it gives a JAX program, the paper's six cases
and a small Monte Carlo against the JAX backend and MuJoCo C, and the refusals.

One Warp study (`tests/reference/make.py`'s `backend_study`: the six cases and eight sampled
people with the adaptive laws, σ = 500 with the torque-weighted allocation, 6 s: a second
of steady state) runs once for the module.  The JAX backend's side is the same study's committed run
(backend_reference.npz, written by make.py), MuJoCo C's side the `coopjax.baseline.CLoop` of
the six cases.  Warp builds its kernels once per machine (its kernel cache); a Warp step on
the CPU costs about 13 ms whatever the number of worlds (docs/backends.md), so the module
runs one 6 s study and one-step probes.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coopjax import backends, batch, montecarlo, plant
from coopjax import metrics

pytest.importorskip("warp", reason="the Warp backend needs warp-lang: pip install 'coopjax[warp]'")

REFERENCE = Path(__file__).parent / "reference"
EVERY = 50  # the committed references keep every 50th tick
# The bounds of the physics levers (docs/speed.md): RMS over the run of the load's position
# and attitude difference.  Warp steps in float32; they hold for it (docs/backends.md).
POSITION_RMS, ATTITUDE_RMS = 1e-4, 1e-3   # m, rad
N_CASES = 6


def _make():
    spec = importlib.util.spec_from_file_location("reference_make", REFERENCE / "make.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def warp_study():
    return _make().backend_study("warp")


@pytest.fixture(scope="module")
def warp_traj(warp_study):
    return batch.run_study(warp_study, progress=False)


@pytest.fixture(scope="module")
def reference():
    return np.load(REFERENCE / "backend_reference.npz")


def _pose_rms(x, x_ref) -> tuple[float, float]:
    """RMS over the ticks of the load's position (m) and attitude (rad) difference."""
    d = np.asarray(x)[..., :6] - np.asarray(x_ref)[..., :6]
    return float(np.sqrt(np.mean(np.sum(d[..., :3] ** 2, -1)))), float(np.sqrt(np.mean(np.sum(d[..., 3:6] ** 2, -1))))


def test_the_paper_cases_on_warp_match_the_jax_backend_and_mujoco_c(warp_study, warp_traj, reference):
    """The six cases over 6 s: the load pose on Warp against the JAX backend's (float64) and
    against the MuJoCo C + NumPy loop, as RMS differences over the run."""
    from coopjax import baseline

    loop = baseline.CLoop(warp_study.config)
    for i, label in enumerate(warp_study.labels[:N_CASES]):
        assert not bool(warp_traj.diverged[i]), label
        x = np.asarray(warp_traj.x[i])
        pos_j, att_j = _pose_rms(x[::EVERY], reference["x"][i])
        c = loop.rollout(warp_study.gains, jax.tree_util.tree_map(lambda a: a[i], warp_study.scenarios),
                         warp_study.reference)
        pos_c, att_c = _pose_rms(x, c["x"])
        print(f"\n{label}: Warp - JAX {pos_j:.1e} m, {att_j:.1e} rad; Warp - MuJoCo C {pos_c:.1e} m, {att_c:.1e} rad")
        assert pos_j < POSITION_RMS and att_j < ATTITUDE_RMS, label
        assert pos_c < POSITION_RMS and att_c < ATTITUDE_RMS, label


def test_a_small_monte_carlo_on_warp_gives_the_jax_backends_statistics(warp_study, warp_traj, reference):
    """Eight sampled people with the adaptive laws: each person's load pose and the batch's
    steady error statistics (median and CVaR10 of the error-norm RMSEs) on Warp agree with
    the JAX backend's within the bounds (an RMSE moves by at most the RMS of the change)."""
    rows = list(range(N_CASES, warp_study.size))
    traj = batch.take(warp_traj, rows)
    assert len(rows) == 8 and not traj.diverged.any() and not reference["diverged"][rows].any()
    for k, row in enumerate(rows):
        pos, att = _pose_rms(traj.x[k][::EVERY], reference["x"][row])
        assert pos < POSITION_RMS and att < ATTITUDE_RMS, row
    warp = montecarlo.batch_statistics(np.asarray(metrics.norm_rmse(traj)), traj.diverged)
    jax_ = montecarlo.batch_statistics(reference["norm_rmse"][rows], reference["diverged"][rows])
    for stat in ("p50", "cvar"):
        dpos, datt = np.abs(warp[stat] - jax_[stat])
        print(f"\n{stat}: Warp {warp[stat]}, JAX {jax_[stat]}")
        assert dpos < POSITION_RMS and datt < ATTITUDE_RMS, stat


def test_vmap_over_people_is_one_warp_call_over_their_worlds_and_has_no_derivative():
    """What Warp gives a JAX program: vmap over three people (each with their own arm
    stiffness) traces to one foreign call whose operands carry the batch, in float32, and
    no derivative passes it."""
    warp_plant = plant.make_plant(backend="warp")
    state = plant.initial_state(warp_plant)
    tau = jnp.zeros(len(warp_plant.robot_dofs), state.qpos.dtype)
    command = plant.initial_human_command(warp_plant)
    stiffness = jnp.stack([plant.human_stiffness(warp_plant) * s for s in (0.5, 1.0, 2.0)])

    def step(k, tau):
        return plant.step(plant.with_human_stiffness(warp_plant, k), state, tau, command, True).qpos

    jaxpr = jax.make_jaxpr(jax.vmap(step, in_axes=(0, None)))(stiffness, tau)
    calls = [e for e in jaxpr.jaxpr.eqns if "ffi" in e.primitive.name or "custom_vmap" in e.primitive.name]
    assert len(calls) == 1, [e.primitive.name for e in jaxpr.jaxpr.eqns]
    out = jax.jit(jax.vmap(step, in_axes=(0, None)))(stiffness, tau)
    assert out.shape == (3, warp_plant.model.nq) and out.dtype == state.qpos.dtype
    assert warp_plant.warp.model.dof_damping.dtype == jnp.float32
    assert not np.allclose(out[0], out[2])  # each world had its own person
    with pytest.raises(Exception):
        jax.grad(lambda t: step(stiffness[0], t).sum())(tau)


def test_bad_backends_are_refused_naming_the_flag(monkeypatch, capsys):
    from coopjax import bench, cli, tuning

    with pytest.raises(ValueError, match=r"backend \(backend\) must be one of \['jax', 'warp'\], got 'bullet'"):
        plant.make_plant(backend="bullet")
    assert cli.main(["montecarlo", "--backend", "bullet", "--quiet"]) == 2
    assert "invalid choice: 'bullet'" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"backend \(--backends\) must be one of"):
        bench.run(sizes=(1,), backends=("mjx",))
    with pytest.raises(ValueError, match=r"backend \(--backend\) warp gives no derivatives, and the gradient method"):
        tuning.TuneConfig(backend="warp")
    with pytest.raises(ValueError, match=r"val_margin \(--val-margin\) linearises the closed loop"):
        tuning.TuneConfig.from_flat(backend="warp", method="cmaes", val_margin=1, val_n=2)
    assert tuning.TuneConfig.from_flat(backend="warp", method="cmaes").backend == "warp"
    monkeypatch.setattr(backends, "warp_available", lambda: False)
    with pytest.raises(ValueError, match=r"needs the warp-lang package: pip install 'coopjax\[warp\]'"):
        backends.check_backend("warp", "--backend")



def test_auto_takes_warp_for_float32_forward_runs_on_an_nvidia_gpu_only(monkeypatch):
    """`--backend auto`: Warp where warp-lang and an NVIDIA GPU are there, for float32 runs that
    need no derivatives; JAX for float64, for the gradient and without a GPU; a resumed run
    keeps the backend its manifest names (none: JAX, as earlier versions wrote); a named
    backend is kept."""
    monkeypatch.setattr(backends, "nvidia_gpu_present", lambda: True)
    assert backends.resolve("auto", np.float32) == "warp"
    assert backends.resolve("auto", np.float64) == "jax"
    assert backends.resolve("auto", np.float32, differentiable=True) == "jax"
    assert backends.resolve("auto", np.float32, resumed={"n": 3}) == "jax"
    assert backends.resolve("jax", np.float32) == "jax"
    monkeypatch.setattr(backends, "warp_available", lambda: False)
    assert backends.resolve("auto", np.float32) == "jax"
    monkeypatch.setattr(backends, "warp_available", lambda: True)
    monkeypatch.setattr(backends, "nvidia_gpu_present", lambda: False)
    assert backends.resolve("auto", np.float32) == "jax"
    assert backends.resolve("auto", np.float64, resumed={"backend": "warp"}) == "warp"
    monkeypatch.undo()
    assert backends.nvidia_gpu_present() is False  # this CPU machine: auto is jax
    import warp

    assert backends.graph_mode("NONE") == warp.JaxCallableGraphMode.NONE and backends.graph_mode() is None
    monkeypatch.setenv(backends.GRAPH_MODE_ENV, "EVERY_STEP")
    with pytest.raises(ValueError, match=r"the Warp graph mode \(COOPJAX_WARP_GRAPH_MODE\) must be one of \['NONE'"):
        backends.graph_mode()
    with pytest.raises(ValueError, match=r"backend \(--backend\) must be one of"):
        backends.resolve("auto", np.float32, resumed={"backend": "bullet"})


def test_cmaes_tunes_on_warp_and_the_run_records_its_backend(tmp_path, capsys):
    """CMA-ES needs only values, so `tune --backend warp --method cmaes` runs (one generation
    of two candidates on two people over 0.2 s), and its settings record the backend (a
    resume on the other backend is refused)."""
    import json

    from coopjax import cli

    out = tmp_path / "run"
    small = ["--method", "cmaes", "--popsize", "2", "--steps", "1", "--batch", "2", "--horizon", "0.2", "--chunk",
             "0.1", "--val-n", "2", "--val-horizon", "0.2", "--val-every", "1", "--group", "2", "--quiet"]
    assert cli.main(["tune", "--backend", "warp", *small, "--out", str(out)]) == 0
    assert json.loads((out / "config.json").read_text())["backend"] == "warp"
    history = (out / "history.csv").read_text().splitlines()
    assert len(history) == 3 and "nan" not in history[-1]
    capsys.readouterr()
    assert cli.main(["tune", *small, "--backend", "jax", "--steps", "2", "--resume", str(out)]) == 2
    assert "backend (--backend) is 'warp' there, 'jax' now" in capsys.readouterr().err
    # --backend auto (the default) on a machine without a GPU would pick jax; a resume keeps warp
    assert cli.main(["tune", *small, "--steps", "2", "--resume", str(out)]) == 0
    assert len((out / "history.csv").read_text().splitlines()) == 4
    assert json.loads((out / "config.json").read_text())["backend"] == "warp"


def test_the_commands_run_on_warp_and_record_it(tmp_path, capsys):
    """`montecarlo` and `experiments` with `--backend warp` (1 s, one person; the six cases)
    run and record the backend in their outputs and settings; `render` builds its case on
    the Warp plant."""
    import json

    from coopjax import cli, render

    mc = tmp_path / "mc"
    assert cli.main(["montecarlo", "--backend", "warp", "--n", "1", "--cases", "with", "--duration", "1",
                     "--quiet", "--out", str(mc)]) == 0
    assert "physics on warp" in capsys.readouterr().out
    summary = json.loads((mc / "montecarlo.json").read_text())
    assert summary["backend"] == "warp" and summary["nonfinite_scenarios"] == 0
    assert json.loads((mc / "manifest.json").read_text())["settings"]["backend"] == "warp"
    main = tmp_path / "main"
    assert cli.main(["experiments", "--backend", "warp", "--gains", "sigma_500", "--duration", "1", "--quiet",
                     "--out", str(main)]) == 0
    assert json.loads((main / "sigma_500" / "results.json").read_text())["backend"] == "warp"
    assert json.loads((main / "manifest.json").read_text())["settings"]["backend"] == "warp"
    assert render.case_study("disturb", backend="warp").plant.backend == "warp"
