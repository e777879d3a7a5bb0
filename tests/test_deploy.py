"""The exported tick (`coopjax.export`, `coopjax.deploy`, `coopjax sil`): equal to the
library's tick, loadable with jax and numpy only, refused when tampered with or mismatched,
and refusing bad measurements before it runs.  The closed loop it drives on MuJoCo C
against the MJX loop, on recorded measurements of the disturbed case, is in
test_experiments (it shares that module's MJX trajectories)."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys

import _virtual
from _disk import FullDevice
from _processes import sigkill, wait_for
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coopjax import cli
import coopjax.controller
from coopjax import controllers
from coopjax import deploy
from coopjax import export
from coopjax import gains

# The exported program is the library's tick traced again on the same backend: agreement to
# round-off (measured 0 on the paper's configuration), relative to the size of each output.
EXPORT_RTOL = 1e-12


def _fields(tree) -> dict:
    return {f.name: np.asarray(getattr(tree, f.name)) for f in dataclasses.fields(tree)}


@pytest.fixture(scope="module")
def limit(mj_scene):
    return mj_scene[1].robot_torque_limit


@pytest.fixture(scope="module")
def paper_export(tmp_path_factory, limit):
    """The paper's controller with σ = 500, exported once."""
    return export.export_tick(tmp_path_factory.mktemp("export") / "paper", controllers.gain_sets()["sigma_500"],
                              torque_limit=limit)


@pytest.fixture(scope="module")
def controller(paper_export):
    return deploy.load(paper_export)


def _inputs(seed=0):
    rng = np.random.default_rng(seed)
    return _fields(_virtual.random_measurements(rng, (6, 6))), _fields(_virtual.random_references(rng, 12))


def assert_tick_equal(out: deploy.Tick, tau, new, diag, limit):
    """The export's tick equals the library's: its commanded torque to round-off, the torque
    it returns that command clipped to the effort limits, the state and diagnostics."""
    scale = max(1.0, float(np.abs(np.asarray(tau)).max()))
    np.testing.assert_allclose(out.diagnostics["commanded_torque"], np.asarray(tau), rtol=0, atol=EXPORT_RTOL * scale)
    np.testing.assert_array_equal(out.torque, np.clip(out.diagnostics["commanded_torque"], -limit, limit))
    assert np.all(np.abs(out.torque) <= limit)
    assert out.diagnostics["torque_clipped"] == bool(np.any(np.abs(out.diagnostics["commanded_torque"]) > limit))
    for f in dataclasses.fields(new):
        want = np.asarray(getattr(new, f.name))
        scale = max(1.0, np.abs(want).max(initial=0.0))  # the law's own state may be empty
        np.testing.assert_allclose(out.state[f.name], want, rtol=0, atol=EXPORT_RTOL * scale)
    for f in dataclasses.fields(diag):
        want = np.asarray(getattr(diag, f.name))
        if want.dtype == bool:
            assert out.diagnostics[f.name] == bool(want), f.name
        else:
            np.testing.assert_allclose(out.diagnostics[f.name], want, rtol=0,
                                       atol=EXPORT_RTOL * max(1.0, np.abs(want).max()), err_msg=f.name)


@pytest.mark.parametrize("allocation,law,adaptive,scheduled", [("torque_weighted", "augmented", True, False),
                                                               ("pinv", "projection", True, True),
                                                               ("pinv", "sigma", False, False)])
def test_exported_tick_equals_the_library_tick(tmp_path, limit, allocation, law, adaptive, scheduled):
    """Every allocation and law family, with and without adaptation, and a gain schedule, on
    random inputs over a few ticks of its own state."""
    config = coopjax.controller.ControllerConfig(allocation=allocation, law=law)
    gain_set, model = controllers.gain_sets()["sigma_500"], coopjax.controller.paper_model()
    if scheduled:
        offsets = np.random.default_rng(9).normal(scale=0.5, size=(gains.SCHEDULE_ROWS, 4))
        gain_set = dataclasses.replace(gain_set, schedule=jnp.asarray(offsets))
    ctl = deploy.load(export.export_tick(tmp_path / "x", gain_set, config, model, limit, adaptive=adaptive))
    assert ctl.settings["allocation"] == allocation and ctl.settings["law"] == law
    tick = jax.jit(coopjax.controller.controller_tick, static_argnums=0)
    state, lib_state = ctl.initial_state(), coopjax.controller.initial_state(model, law)
    for seed in range(3):
        meas, ref = _inputs(seed)
        meas["gamma_dot"] = meas["gamma_dot"] * 20.0  # large enough to saturate some wrists
        out = ctl(meas, ref, state)
        tau, new, diag = tick(config, model, gain_set, lib_state, coopjax.controller.Measurements(**meas),
                              coopjax.controller.References(**ref), adaptive, jnp.asarray(limit))
        assert_tick_equal(out, tau, new, diag, np.asarray(limit))
        state, lib_state = out.state, new


def test_deploy_loads_and_runs_with_mujoco_and_mjx_blocked(paper_export):
    """A fresh interpreter where importing mujoco or mujoco.mjx fails: coopjax.deploy loads
    the export and runs a tick, and neither module was imported."""
    meas, ref = _inputs()
    np.savez(paper_export.parent / "inputs.npz", **{f"m_{k}": v for k, v in meas.items()},
             **{f"r_{k}": v for k, v in ref.items()})
    script = (
        "import sys\n"
        "sys.modules['mujoco'] = None\nsys.modules['mujoco.mjx'] = None\nsys.modules['mujoco_mjx'] = None\n"
        "import numpy as np\nimport coopjax.deploy\n"
        "c = coopjax.deploy.load(sys.argv[1])\nz = np.load(sys.argv[2])\n"
        "m = {k[2:]: z[k] for k in z.files if k[0] == 'm'}\nr = {k[2:]: z[k] for k in z.files if k[0] == 'r'}\n"
        "out = c(m, r, c.initial_state())\n"
        "assert out.diagnostics['ok'] and np.isfinite(out.torque).all()\n"
        "loaded = [k for k in sys.modules if k.split('.')[0] in ('mujoco', 'mujoco_mjx') and sys.modules[k]]\n"
        "print('LOADED', loaded, 'TAU', out.torque.tolist())\n")
    proc = subprocess.run([sys.executable, "-c", script, str(paper_export), str(paper_export.parent / "inputs.npz")],
                          check=False, capture_output=True, text=True, timeout=600,
                          env=os.environ.copy())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "LOADED []" in proc.stdout
    tau = json.loads(proc.stdout.split("TAU", 1)[1])
    here = deploy.load(paper_export)
    np.testing.assert_array_equal(tau, here(meas, ref, here.initial_state()).torque)


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def _edit_json(path, edit):
    value = json.loads(path.read_text())
    edit(value)
    path.write_text(json.dumps(value))


def _forge(folder, edit_gains=None, edit_constants=None, edit_manifest=None):
    """Edit an export's files and make every hash and the digest match again, as a careless
    tool (or a hostile hand) could: what is left to refuse them is the check of the values."""
    for name, edit in (("gains.json", edit_gains), ("constants.json", edit_constants)):
        if edit:
            _edit_json(folder / name, edit)
    manifest = json.loads((folder / "manifest.json").read_text())
    for name in ("gains.json", "constants.json"):
        manifest["files"][name] = deploy.sha256(folder / name)
    manifest["gains_sha256"] = manifest["files"]["gains.json"]
    if edit_manifest:
        edit_manifest(manifest)
    manifest["digest"] = deploy.bundle_digest(manifest)
    (folder / "manifest.json").write_text(json.dumps(manifest))


#: What `load` says of a manifest that contradicts its own program.
PROGRAM_DIFFERS = r"its settings, period or layout are not those tick\.jax was exported with"


def _swap_inputs(m, a, b):
    """Swap two input fields' slices (two measurements of one shape: the tick would read one as the other)."""
    entries = {e["name"]: e for e in m["inputs"]}
    for k in ("start", "stop"):
        entries[a][k], entries[b][k] = entries[b][k], entries[a][k]
    m["inputs"].sort(key=lambda e: e["start"])


def _swap_outputs(m, a="torque", b="e_int"):
    """Swap two output fields' slices (and shapes), keeping the list in order."""
    entries = {e["name"]: e for e in m["outputs"]}
    for k in ("start", "stop", "shape"):
        entries[a][k], entries[b][k] = entries[b][k], entries[a][k]


@pytest.mark.parametrize("name,edit,message", [
    ("gains.json", lambda g: g.update(sigma=400.0), r"gains\.json: the gains hash differs"),
    ("constants.json", lambda c: c.update(mass=3.0), r"constants\.json: the constants hash differs"),
    ("manifest.json", lambda m: m["versions"].update(jax="99.1.0"), r"the bundle digest differs"),
    ("manifest.json", _swap_outputs, r"the bundle digest differs"),
    ("manifest.json", lambda m: m.update(period_s=0.001), r"the bundle digest differs"),
    ("manifest.json", lambda m: m.update(format="coopjax-controller-tick/0"), r"format 'coopjax-controller-tick/0'"),
])
def test_a_tampered_or_mismatched_export_is_refused_naming_what_differs(tmp_path, paper_export, name, edit, message):
    folder = _copy(paper_export, tmp_path / "x")
    _edit_json(folder / name, edit)
    with pytest.raises(deploy.ExportError, match=message):
        deploy.load(folder)


@pytest.mark.parametrize("edits,message", [
    ({"edit_manifest": lambda m: m["versions"].update(jax="99.1.0")},
     r"made with jax 99\.1\.0, this is jax .*: load it with jax >= 99\.1\.0"),
    ({"edit_manifest": _swap_outputs}, r"outputs\[0\] \(torque\.torque\): its slice \[12, 24\) is not the next 12 "
                                       r"entries \[0, 12\)"),
    ({"edit_manifest": lambda m: m["outputs"].insert(0, m["outputs"].pop(1))},
     r"outputs\[0\] \(state\.e_int\): its slice \[12, 24\) is not the next"),
    ({"edit_manifest": lambda m: m["inputs"][-1].update(shape=[1], stop=m["inputs"][-1]["stop"] + 1)},
     r"the state the tick returns .* is not the state it takes"),
    ({"edit_manifest": lambda m: m["outputs"][-1].update(shape=[2], stop=m["outputs"][-1]["stop"] + 1)},
     r"tick\.jax returns shapes \[\(175,\)\]; the manifest's layout gives outputs \(176,\)"),
    ({"edit_manifest": lambda m: m.update(period_s=-1)}, r"period_s must be in \(0, 1\] s, got -1"),
    ({"edit_manifest": lambda m: m.update(period_s=0.05)},
     r"gains\.json: gains\.gamma_d x sigma x dt = 3\.75 must be < 1"),
    ({"edit_manifest": lambda m: m.update(files=[])}, r"'files' must be a JSON dict, got list"),
    ({"edit_manifest": lambda m: m.pop("sizes")}, r"'sizes' must be a JSON dict \(missing\)"),
    ({"edit_manifest": lambda m: m["outputs"][0].pop("flag")}, r"outputs\[0\] must be an object with keys group"),
    ({"edit_manifest": lambda m: m["inputs"][0].update(shape="3")}, r"inputs\[0\] .*: shape must be a list"),
    ({"edit_manifest": lambda m: m.update(settings={})}, r"settings\.allocation must be a JSON str, got None"),
    ({"edit_manifest": lambda m: m["versions"].update(jax="x")}, r"versions\.jax must be the version of jax"),
    ({"edit_manifest": lambda m: m["outputs"][3].update(name="x")}, r"the state the tick returns .* is not the state"),
    ({"edit_manifest": lambda m: m["outputs"][1].update(flag=True)}, r"outputs: only diagnostics may be flags"),
    ({"edit_manifest": lambda m: m.update(batch=True)}, r"dtype must be 'float64', batch 1"),
    ({"edit_gains": lambda g: g.update(gamma2=[-1.0] * 12)}, r"gains\.gamma2 must be positive definite"),
    ({"edit_gains": lambda g: g.update(sigma=1e308)}, r"gains\.gamma_d x sigma x dt = .* must be < 1"),
    ({"edit_gains": lambda g: g.update(sigma="fast")}, r"gains\.json: sigma must be numbers, got 'fast'"),
    ({"edit_constants": lambda c: c.update(mass=-2.0)}, r"constants\.json: mass must be positive and finite"),
    ({"edit_constants": lambda c: c.update(torque_limit=[0.0] * 12)},
     r"constants\.json: torque_limit must be positive and finite"),
    ({"edit_constants": lambda c: c.update(mass=1e6)}, r"mass 1e\+06 kg is more than the 20 kg two arms can carry"),
    ({"edit_manifest": lambda m: _swap_inputs(m, "load_vel", "load_ang_vel")}, PROGRAM_DIFFERS),
    ({"edit_manifest": lambda m: m["settings"].update(law="projection")}, PROGRAM_DIFFERS),
    ({"edit_manifest": lambda m: m["settings"].update(allocation="torque_weighted")}, PROGRAM_DIFFERS),
    ({"edit_manifest": lambda m: m.update(period_s=0.001)}, PROGRAM_DIFFERS),
    ({"edit_manifest": lambda m: m["settings"].update(effort_scale=10.0)},
     r"settings\.effort_scale 10\.0 says effort limits of \[200\.0, 380\.0"),
    ({"edit_constants": lambda c: c.update(inertia=[0.01, 0.01, 1.0])}, r"inertia .* is no rigid body's principal"),
    ({"edit_constants": lambda c: c.update(torque_limit=[v * 1e6 for v in c["torque_limit"]])},
     r"torque_limit\[0\] = 2e\+07 N m is above the rated peak 20 N m of that actuator \(12 joint\(s\) over\)"),
])
def test_a_forged_export_whose_hashes_match_is_refused_by_its_values(tmp_path, paper_export, edits, message):
    """An export edited and re-hashed (the digest recomputed): swapped or reordered output
    slices, a period the gains cannot run at, malformed fields, negative gains, σ = 1e308,
    a negative mass, zero effort limits; each refused by `load` naming what is wrong, as an
    ExportError (no KeyError, AttributeError or JAX error)."""
    folder = _copy(paper_export, tmp_path / "x")
    _forge(folder, **edits)
    with pytest.raises(deploy.ExportError, match=message):
        deploy.load(folder)


def test_a_forged_freeze_export_refuses_its_law_number_outside_its_interval(tmp_path, limit):
    config = coopjax.controller.ControllerConfig(allocation="torque_weighted", law="freeze")
    folder = export.export_tick(tmp_path / "f", controllers.gain_sets()["sigma_500"], config, torque_limit=limit)
    assert json.loads((folder / "manifest.json").read_text())["numbers"]["r_on"]["high"] == 1.0
    deploy.load(folder)
    _forge(folder, edit_gains=lambda g: g.update(r_on=5.0))
    with pytest.raises(deploy.ExportError, match=r"gains\.json: r_on = 5 is outside \[0, 1\), the interval its law"):
        deploy.load(folder)


def test_a_call_refuses_inputs_that_are_no_numbers_and_never_exceeds_the_effort_limits(controller, limit):
    """Numeric strings, complex and boolean arrays are refused naming the field; a state with
    d_hat = 1e300 (finite, accepted) commands torques near 1e300, and the call returns them
    clipped to ±τ_max with the command beside them and torque_clipped set."""
    meas, ref = _inputs()
    state = controller.initial_state()
    name = next(iter(meas))
    for bad, kind in ((meas[name].astype(str), "<U"), (meas[name].astype(complex), "complex128"),
                      (meas[name] > 0, "bool")):
        with pytest.raises(ValueError, match=rf"measurements\.{name} must hold real numbers \(float or int\), got "
                                             rf"dtype {kind}"):
            controller(meas | {name: bad}, ref, state)
    out = controller(meas, ref, state | {"d_hat": np.full(7, 1e300)})
    assert np.abs(out.diagnostics["commanded_torque"]).max() > 1e100
    np.testing.assert_array_equal(np.abs(out.torque), np.asarray(limit))
    assert out.diagnostics["torque_clipped"]
    calm = controller(meas, ref, state)
    assert np.all(np.abs(calm.torque) <= np.asarray(limit))


def test_a_changed_program_and_a_missing_folder_are_refused(tmp_path, paper_export):
    folder = _copy(paper_export, tmp_path / "x")
    with open(folder / "tick.jax", "ab") as f:
        f.write(b"\0")
    with pytest.raises(deploy.ExportError, match=r"tick\.jax: the program hash differs"):
        deploy.load(folder)
    with pytest.raises(deploy.ExportError, match="does not exist"):
        deploy.load(tmp_path / "nowhere")
    (folder / "manifest.json").unlink()
    with pytest.raises(deploy.ExportError, match="manifest.json is missing"):
        deploy.load(folder)


def test_bad_measurements_are_refused_before_the_tick_naming_the_field(controller):
    meas, ref = _inputs()
    state = controller.initial_state()
    bad = dict(meas, robot_jacobian=meas["robot_jacobian"][:, :11])
    with pytest.raises(ValueError, match=r"measurements\.robot_jacobian must have shape \(12, 12\), got \(12, 11\)"):
        controller(bad, ref, state)
    bad = dict(meas, load_rpy=np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"measurements\.load_rpy must be finite; entry \(1,\) is nan"):
        controller(bad, ref, state)
    with pytest.raises(ValueError, match=r"references\.x_dot must be finite; entry \(4,\) is inf"):
        controller(meas, dict(ref, x_dot=np.where(np.arange(12) == 4, np.inf, ref["x_dot"])), state)
    with pytest.raises(ValueError, match=r"measurements: missing \['human_delta'\]"):
        controller({k: v for k, v in meas.items() if k != "human_delta"}, ref, state)
    with pytest.raises(ValueError, match=r"state: missing \['law_state'\]; unknown \['z'\]"):
        controller(meas, ref, {**{k: v for k, v in state.items() if k != "law_state"}, "z": 0.0})
    assert controller(meas, ref, state).diagnostics["ok"]


def test_export_and_sil_commands(tmp_path, capsys):
    """`coopjax export` then `coopjax sil` for 2 s of the disturbed case: the report's
    latency distribution and tracking, and the flags refused before any work."""
    out = tmp_path / "exp"
    assert cli.main(["export", "--gains", "sigma_500", "--allocation", "torque_weighted", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["settings"]["allocation"] == "torque_weighted" and manifest["period_s"] == 0.01
    assert set(manifest["measurements"]) == {f.name for f in dataclasses.fields(coopjax.controller.Measurements)}
    report = tmp_path / "sil.json"
    status = cli.main(["sil", "--export", str(out), "--case", "disturb", "--duration", "2", "--out", str(report)])
    captured = capsys.readouterr()
    text = captured.out
    assert "tick latency (µs): p50" in text and "over the 10 ms budget" in text
    rep = json.loads(report.read_text())
    # a tick over its budget is a failed real-time run: rc 3, naming the ticks (0 when none was late)
    assert status == (cli.MISSED_BUDGET if rep["over_budget_ticks"] else 0)
    assert ("missed the 10 ms budget" in captured.err) == bool(rep["over_budget_ticks"])
    # the loop keeps the garbage collector and the compiler out of its ticks
    assert rep["loop_collections"] == 0 and rep["loop_compiles"] == 0
    assert "inside the loop: 0 garbage collection(s), 0 compile(s)" in text
    lat = rep["latency_us"]
    assert rep["ticks"] == 200 and not rep["diverged"] and rep["settings"]["allocation"] == "torque_weighted"
    assert 0 < lat["p50"] <= lat["p99"] <= lat["max"] and all(0 <= i < 200 for i in rep["over_budget_ticks"])
    assert cli.main(["sil", "--export", str(out), "--case", "dance", "--duration", "2"]) == 2
    assert "--case must be one of ['assist', 'no interaction', 'disturb']" in capsys.readouterr().err
    assert cli.main(["sil", "--export", str(tmp_path / "none")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert cli.main(["export", "--gains", str(tmp_path / "missing.json"), "--out", str(tmp_path / "y")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_sil_pins_itself_to_a_core_before_jax_starts(paper_export, tmp_path):
    """In a fresh process: building the command's parser starts nothing in JAX (so a command
    can still set XLA's flags and its cores), and `coopjax sil --cpu 0` runs on core 0 only.
    Once JAX has started, pinning is refused (XLA has sized its thread pool)."""
    report = tmp_path / "sil.json"
    script = ("import sys\nfrom jax._src import xla_bridge\nfrom coopjax import cli\ncli.build_parser()\n"
              "print('STARTED', xla_bridge.backends_are_initialized())\n"
              "sys.exit(cli.main(['sil', '--export', sys.argv[1], '--cpu', '0', '--duration', '0.5', '--out', "
              "sys.argv[2]]))\n")
    proc = subprocess.run([sys.executable, "-c", script, str(paper_export), str(report)], check=False,
                          capture_output=True, text=True, timeout=600, env=os.environ.copy())
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "STARTED False" in proc.stdout and "running on core(s) [0]" in proc.stdout
    rep = json.loads(report.read_text())
    assert rep["cores"] == [0] and rep["ticks"] == 50 and not rep["diverged"]
    with pytest.raises(ValueError, match=r"--cpu must be one of this process's CPU cores"):
        deploy.pin_to_core(10_000)
    with pytest.raises(RuntimeError, match="before JAX starts its backends"):
        deploy.pin_to_core(min(os.sched_getaffinity(0)))


def test_export_never_writes_over_another_run_and_replaces_an_export_only_with_force(tmp_path, paper_export, capsys):
    """`coopjax export --out` over a finished Monte Carlo run or a tuning run is refused before
    any work and leaves their files as they were; over an export it is refused without
    --force; with --force it replaces the export whole (the new one loads, nothing of the
    old one is left beside it)."""
    from coopjax import outputs

    mc = tmp_path / "mc"
    mc.mkdir()
    outputs.write_json(mc / "montecarlo.json", {"n_people": 2})
    outputs.write_manifest(mc, "coopjax montecarlo", {"n": 2}, complete=True, files=[mc / "montecarlo.json"])
    tuned = tmp_path / "tuned"
    tuned.mkdir()
    gains.save_gains(gains.table_i(2), tuned / "gains.json")
    outputs.write_manifest(tuned, "coopjax tune", {}, complete=True)
    before = {p: p.read_bytes() for folder in (mc, tuned) for p in folder.iterdir()}
    for folder, command in ((mc, "coopjax montecarlo"), (tuned, "coopjax tune")):
        for force in ([], ["--force"]):
            assert cli.main(["export", "--out", str(folder), *force]) == 2
            assert f"--out {folder} holds the files of another run ({command!r} with " in capsys.readouterr().err
    assert {p: p.read_bytes() for folder in (mc, tuned) for p in folder.iterdir()} == before
    other = tmp_path / "notes"
    other.mkdir()
    (other / "todo.txt").write_text("mine")
    assert cli.main(["export", "--out", str(other), "--force"]) == 2
    assert "holds files of something else (todo.txt)" in capsys.readouterr().err

    ours = tmp_path / "ours"
    shutil.copytree(paper_export, ours)
    made = json.loads((ours / "manifest.json").read_text())["created"]
    assert cli.main(["export", "--out", str(ours)]) == 2
    assert f"--out {ours} holds an export already (made {made}): pass --force" in capsys.readouterr().err
    assert cli.main(["export", "--gains", "table_i", "--out", str(ours), "--force"]) == 0
    assert json.loads((ours / "manifest.json").read_text())["settings"]["gains_source"] == "table_i"
    assert deploy.load(ours).settings["gains_source"] == "table_i"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_a_kill_mid_export_leaves_the_earlier_export_whole(tmp_path, paper_export):
    """SIGKILL of `coopjax export --force` with its new folder written beside the old one and
    not yet renamed into place: the earlier export is untouched and loads; the next export
    clears the left sibling."""
    ours = tmp_path / "ours"
    shutil.copytree(paper_export, ours)
    before = {p.name: p.read_bytes() for p in ours.iterdir()}
    # the export stopped where a kill hurts most: its new folder whole beside the old, not yet renamed
    held = ("import sys, time\nfrom coopjax import cli, export\n"
            "export._replace_folder = lambda new, folder: time.sleep(600)\nsys.exit(cli.main(sys.argv[1:]))\n")
    run = subprocess.Popen([sys.executable, "-c", held, "export", "--gains", "table_i", "--out", str(ours), "--force"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: any((p / "manifest.json").exists() for p in tmp_path.glob(".ours.tmp-*"))
                 or run.poll() is not None, timeout_s=300)
        sigkill(run)
    finally:
        run.kill()
    assert list(tmp_path.glob(".ours.tmp-*")), "the kill came after the export finished"
    assert {p.name: p.read_bytes() for p in ours.iterdir()} == before
    deploy.load(ours)
    export.export_tick(ours, controllers.gain_sets()["table_i"], force=True)
    assert not list(tmp_path.glob(".ours.tmp-*"))
    deploy.load(ours)


def test_the_exported_program_multiplies_at_full_precision_whatever_the_users_setting(paper_export):
    """The serialised tick carries full float32 precision on every matrix product (read from
    the program itself, as a GPU would honour it), and its manifest says so."""
    from coopjax import precision
    from jax import export as jax_export

    exported = jax_export.deserialize(bytearray((paper_export / deploy.PROGRAM).read_bytes()))
    found = precision.dot_precisions(exported.mlir_module())
    assert found and set(found) == {"HIGHEST"}
    assert json.loads((paper_export / "manifest.json").read_text())["matmul_precision"] == "HIGHEST"


def test_unreadable_export_files_are_refused_naming_the_file(tmp_path, paper_export, capsys):
    """What the package's strict reader refuses in an export (not UTF-8, nested 100,000 deep, a
    key given twice, a 401-digit number, a link to a device), a file where the folder should
    be, and a program whose hash matches but which is not a program: an ExportError naming
    the file, never a raw error; `coopjax sil` says it with rc 2."""
    manifest = (paper_export / "manifest.json").read_bytes()
    cases = {
        "latin1": (lambda f: (f / "manifest.json").write_bytes(manifest.replace(b'"format"', b'"f' + bytes([0xE9])
                                                                               + b'rmat"', 1)), r"is not UTF-8 text"),
        "deep": (lambda f: (f / "manifest.json").write_text("[" * 100_000 + "]" * 100_000),
                 r"nests arrays or objects too deeply"),
        "twice": (lambda f: (f / "manifest.json").write_bytes(manifest.replace(b'"format":', b'"format": 1, "format":', 1)),
                  r"names the key 'format' twice"),
        "digits": (lambda f: _forge(f, edit_gains=lambda g: g.update(sigma=10 ** 400)), r"sigma"),
        "device": (lambda f: ((f / "gains.json").unlink(), (f / "gains.json").symlink_to("/dev/zero")),
                   r"gains.json is not a regular file"),
    }
    for name, (spoil, message) in cases.items():
        folder = _copy(paper_export, tmp_path / name)
        spoil(folder)
        with pytest.raises(deploy.ExportError, match=message):
            deploy.load(folder)
        assert cli.main(["sil", "--export", str(folder), "--duration", "0.1"]) == 2, name
        err = capsys.readouterr().err
        assert "Traceback" not in err and re.search(message, err), (name, err)
    a_file = tmp_path / "a_file"
    a_file.write_text("not an export")
    with pytest.raises(deploy.ExportError, match=r"a_file is a file; an export is a folder"):
        deploy.load(a_file)
    flipped = _copy(paper_export, tmp_path / "flipped")
    program = bytearray((flipped / deploy.PROGRAM).read_bytes())
    program[len(program) // 2] ^= 0xFF
    (flipped / deploy.PROGRAM).write_bytes(bytes(program))
    _forge(flipped, edit_manifest=lambda m: m["files"].update({deploy.PROGRAM: deploy.sha256(flipped / deploy.PROGRAM)}))
    with pytest.raises(deploy.ExportError, match=r"tick\.jax (cannot be deserialised|does not compile)"):
        deploy.load(flipped)


def test_two_exports_into_one_folder_at_once_are_refused_one_of_them(tmp_path, capsys):
    """A second `coopjax export --out X` while the first holds X's write lock is refused at
    once (rc 2, nothing written), and one whose claim no longer holds at the swap (another
    export landed there meanwhile) keeps the first and says so."""
    from coopjax import outputs

    out = tmp_path / "X"
    with outputs.writer_lock(out):
        assert cli.main(["export", "--gains", "sigma_500", "--out", str(out)]) == 2
        assert "another coopjax command is writing this folder now" in capsys.readouterr().err
        with pytest.raises(ValueError, match="another coopjax command is writing"):
            export.export_tick(out, controllers.gain_sets()["sigma_500"])
    assert not out.exists() and not list(tmp_path.iterdir())  # nothing written, the lock file gone
    first = export.export_tick(out, controllers.gain_sets()["sigma_500"])
    before = {p.name: p.read_bytes() for p in first.iterdir()}

    real = export.claim_export_folder
    def claim_then_lose_the_race(folder, force=False, flag="--out"):
        claimed = real(folder, True, flag)  # as if X were still empty at the claim
        return claimed
    import unittest.mock

    with unittest.mock.patch.object(export, "claim_export_folder", claim_then_lose_the_race):
        with pytest.raises(ValueError, match=r"another export was written there while this one ran"):
            export.export_tick(out, controllers.gain_sets()["table_i"])
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_a_full_device_and_a_linked_export_folder_end_in_one_line_and_leave_nothing(tmp_path, paper_export, capsys,
                                                                                    monkeypatch):
    """An export onto a full device (simulated: every write past the first 1000 bytes fails
    with ENOSPC) says so in one line naming the folder and the space it needs, leaves no
    sibling folder and keeps the earlier export; so does `sil --out`.  `export --force --out
    LINK` replaces the export the link names and keeps the link."""
    from coopjax import outputs

    ours = _copy(paper_export, tmp_path / "ours")
    before = {p.name: p.read_bytes() for p in ours.iterdir()}
    monkeypatch.setattr(outputs, "open", FullDevice(1000), raising=False)
    assert cli.main(["export", "--gains", "sigma_500", "--force", "--out", str(ours)]) == 2
    err = capsys.readouterr().err
    assert re.search(rf"no space left on the device of {re.escape(str(tmp_path))} \([0-9,]+ bytes free; it needs "
                     r"about [0-9,]+ bytes\): nothing earlier was lost", err) and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert {p.name: p.read_bytes() for p in ours.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ours"]  # no .ours.tmp-* sibling
    assert cli.main(["sil", "--export", str(ours), "--duration", "0.1", "--out", str(tmp_path / "sil.json")]) == 2
    assert "no space left on the device of" in capsys.readouterr().err and not (tmp_path / "sil.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ours"]
    monkeypatch.undo()
    link = tmp_path / "link"
    link.symlink_to(ours, target_is_directory=True)
    assert cli.main(["export", "--gains", "table_i", "--force", "--out", str(link)]) == 0
    assert link.is_symlink() and json.loads((ours / "gains.json").read_text())["sigma"] != json.loads(
        before["gains.json"])["sigma"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "ours"]
    deploy.load(link)


def test_a_signed_export_loads_only_with_its_key_and_only_unchanged(tmp_path, capsys):
    """`export --key-file` signs the bundle (HMAC-SHA256 of its digest); `load` with the key
    verifies it: one byte changed anywhere (the hashes and digest recomputed, as a hostile
    hand would) is refused, an unsigned export is refused when a key is required (also
    through $COOPJAX_EXPORT_KEY), another lab's key is named; without a key it loads and says
    that no signature was checked; a key inside the export folder or a short key is refused."""
    key = tmp_path / "lab.key"
    key.write_bytes(bytes(range(32)))
    signed = tmp_path / "signed"
    assert cli.main(["export", "--gains", "sigma_500", "--key-file", str(key), "--out", str(signed)]) == 0
    assert json.loads((signed / deploy.SIGNATURE).read_text())["key_id"] == deploy.key_id(key.read_bytes())
    assert deploy.load(signed, key=key).signed
    with pytest.warns(UserWarning, match="loaded without checking a signature"):
        assert not deploy.load(signed).signed
    forged = _copy(signed, tmp_path / "forged")
    _forge(forged, edit_manifest=lambda m: m.update(period_s=0.01 + 1e-15))
    with pytest.raises(deploy.ExportError, match=r"signature.json: the signature does not match the export"):
        deploy.load(forged, key=key)
    swapped = _copy(signed, tmp_path / "swapped")
    _forge(swapped, edit_constants=lambda c: c.update(mass=c["mass"] * 1.01))
    with pytest.raises(deploy.ExportError, match=r"the signature does not match"):
        deploy.load(swapped, key=key.read_bytes())
    plain = tmp_path / "plain"
    assert cli.main(["export", "--gains", "sigma_500", "--out", str(plain)]) == 0
    with pytest.raises(deploy.ExportError, match=r"plain is not signed, and a key was given"):
        deploy.load(plain, key=key)
    os.environ[deploy.KEY_ENV] = str(key)
    try:
        with pytest.raises(deploy.ExportError, match=r"is not signed, and a key was given"):
            deploy.load(plain)
        assert cli.main(["sil", "--export", str(plain), "--duration", "0.1"]) == 2
        assert "is not signed" in capsys.readouterr().err
    finally:
        del os.environ[deploy.KEY_ENV]
    other = tmp_path / "other.key"
    other.write_bytes(bytes(range(1, 33)))
    with pytest.raises(deploy.ExportError, match=r"signed with another key \(id '[0-9a-f]{16}'; the key given"):
        deploy.load(signed, key=other)
    short = tmp_path / "short.key"
    short.write_bytes(b"secret")
    assert cli.main(["export", "--gains", "sigma_500", "--key-file", str(short), "--out", str(tmp_path / "s")]) == 2
    assert "holds 6 bytes; a key needs at least 32" in capsys.readouterr().err
    inside = tmp_path / "inside"
    inside.mkdir()
    (inside / "lab.key").write_bytes(bytes(range(32)))
    assert cli.main(["export", "--gains", "sigma_500", "--key-file", str(inside / "lab.key"), "--out",
                     str(inside)]) == 2
    assert "is inside the export folder" in capsys.readouterr().err
