"""The command line, run as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from coopjax import cli, montecarlo, scene, tuning
from coopjax import controllers
from coopjax import gains


def test_scene_summary(capsys):
    assert cli.main(["scene"]) == 0
    out = capsys.readouterr().out
    assert "arms: 2 with joints (6, 6)" in out and "load mass 2.117 kg" in out


def test_scene_writes_n_arm_scene_without_weld_violation(tmp_path, capsys):
    path = tmp_path / "three.xml"
    assert cli.main(["scene", "--arms", "3", "--out", str(path)]) == 0
    model, idx = scene.load_scene(path)
    assert idx.n_arms == 3
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, idx.grasp_key)
    mujoco.mj_forward(model, data)
    assert np.abs(data.efc_pos).max() < 1e-9


def test_bad_scene_is_an_error_not_a_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.xml"
    bad.write_text((scene.SCENES_DIR / scene.COOPERATIVE_FILE).read_text().replace('"r1_ee"', '"r1_tool"'))
    assert cli.main(["scene", str(bad)]) == 2
    assert "'r1_ee'" in capsys.readouterr().err


def test_plant_timing_command_runs_as_console_script():
    out = subprocess.run([sys.executable, "-m", "coopjax.cli", "plant", "--steps", "20", "--repeat", "1"],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "MJX:" in out.stdout and "MuJoCo C:" in out.stdout and "machine:" in out.stdout


def test_experiments_main_job_writes_table_figure_and_numbers(tmp_path, capsys):
    """`coopjax experiments`, the README's main command (20 s, the default duration, so that
    the compiled program is the one test_experiments uses)."""

    out_dir = tmp_path / "exp"
    assert cli.main(["experiments", "--out", str(out_dir), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "Table II analogue" in printed and "| steady state (t >= 5 s) | variation (%) |" in printed
    from matplotlib.image import imread

    for gain_set_name in ("table_i", "sigma_500"):
        folder = out_dir / gain_set_name
        for name in ("table_ii.md", "table_ii.csv", "results.json", "trajectories.npz", "fig4.png"):
            assert (folder / name).stat().st_size > 0, name
        results = json.loads((folder / "results.json").read_text())
        assert len(results["cases"]) == 6
        assert set(results["per_behaviour"]) == {"assist", "no interaction", "disturb"}
        csv = (folder / "table_ii.csv").read_text().splitlines()
        assert csv[0].startswith("regime,case,s_x,s_y,s_z,roll,pitch,yaw,p1_x") and len(csv) == 7
        assert imread(folder / "fig4.png").shape[1] > 1000  # six columns
        assert (results["allocation"], results["law"], results["effort_scale"]) == ("pinv", "sigma", 1.0)
    # beside Table II: σ = 500 with the torque-weighted allocation, which saturates less
    aware = json.loads((out_dir / "sigma_500_torque_weighted" / "results.json").read_text())
    paper = json.loads((out_dir / "sigma_500" / "results.json").read_text())
    assert (aware["allocation"], aware["law"]) == ("torque_weighted", "sigma") and len(aware["cases"]) == 6
    assert "allocation torque_weighted, law sigma" in printed
    share = lambda r: sum(c["saturated_share"] for c in r["cases"])  # noqa: E731
    assert share(aware) < share(paper)
    manifest = json.loads((out_dir / "manifest.json").read_text())
    assert manifest["settings"]["variants"]["sigma_500_torque_weighted"]["allocation"] == "torque_weighted"
    # the shipped robust controller runs with the allocation and law its file records, and holds in all six cases
    robust = json.loads((out_dir / "robust" / "results.json").read_text())
    assert (robust["allocation"], robust["law"]) == ("torque_weighted", "yielding")
    assert not any(c["diverged"] for c in robust["cases"]) and "allocation torque_weighted, law yielding" in printed
    assert manifest["settings"]["gains"]["robust"] == gains.gains_to_dict(controllers.named_gains("robust", np.float64))


def test_a_short_experiments_run_resumes_and_prints_its_missing_statistics(tmp_path, capsys):
    """A 1 s run has no steady state (it starts at 5 s): its statistics are null in
    results.json, and `--resume` of the finished run reads them back and prints them as n/a
    (exit 0).  A kill right after a resume starts keeps the record of the gain sets done."""

    out_dir = tmp_path / "short"
    argv = ["experiments", "--duration", "1", "--gains", "sigma_500", "--quiet"]
    assert cli.main([*argv, "--out", str(out_dir)]) == 0
    first = capsys.readouterr().out
    results = json.loads((out_dir / "sigma_500" / "results.json").read_text())
    assert results["per_behaviour"]["assist"]["steady_norm_with"][1] is None
    assert cli.main([*argv, "--resume", str(out_dir)]) == 0
    resumed = capsys.readouterr().out
    assert "steady-state attitude-norm RMSE n/a -> n/a rad" in resumed
    table = lambda text: text[text.index("Table II analogue"):text.index("\n  assist")]  # noqa: E731
    assert table(resumed) == table(first)
    manifest = json.loads((out_dir / "manifest.json").read_text())
    assert manifest["complete"] and manifest["done"] == ["sigma_500"]
    # the claim of a resume (the first thing a resume writes) keeps what was done
    from coopjax import outputs

    outputs.claim_run_folder(out_dir, manifest["command"], manifest["settings"], resume=True)
    claimed = json.loads((out_dir / "manifest.json").read_text())
    assert claimed["done"] == ["sigma_500"] and not claimed["complete"] and claimed["files"] == manifest["files"]


def test_experiments_refuses_a_bad_duration(capsys):
    assert cli.main(["experiments", "--duration", "-1", "--quiet"]) == 2
    assert "duration (--duration) must be a finite number of seconds" in capsys.readouterr().err


MC_DURATION = 6.0  # s: the steady state starts at 5 s; runs up to 20.48 s share one program


def test_montecarlo_writes_statistics_and_distribution_plot(tmp_path, capsys):
    """`coopjax montecarlo` on 3 sampled people x (without, with) adaptive = 6 scenarios of
    6 s (a second of steady state): the batch shape of test_experiments, so the 20 s
    study's compiled program runs it."""

    out_dir = tmp_path / "mc"
    assert cli.main(["montecarlo", "--n", "3", "--seed", "4", "--duration", str(MC_DURATION), "--out", str(out_dir),
                     "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "3 sampled people x 2 case(s) = 6 scenarios" in printed and "| with adaptive | steady_attitude_rad |" in printed
    summary = json.loads((out_dir / "montecarlo.json").read_text())
    assert set(summary["cases"]) == {"without", "with"} and summary["seed"] == 4
    assert summary["gains"] == "sigma_500"  # the default
    assert summary["gain_values"] == gains.gains_to_dict(
        controllers.named_gains("sigma_500", np.float64))  # the folder carries them
    assert summary["scenarios"] == 6 and summary["nonfinite_scenarios"] == 0  # a divergence is flagged, never NaN
    assert summary["backend"] == "jax"  # the settings of a JAX run carry no backend: earlier folders resume
    assert "backend" not in json.loads((out_dir / "manifest.json").read_text())["settings"]
    for case in summary["cases"].values():
        s = case["steady_attitude_rad"]
        assert s["count"] + round(3 * s["diverged_share"]) == 3
        if s["count"]:
            assert 0 < s["p5"] <= s["p50"] <= s["p95"] <= s["max"] and s["p50"] <= s["cvar"] <= s["max"]
    per = np.load(out_dir / "per_scenario.npz")
    assert per["steady_norm_rmse"].shape == (6, 2) and per["human_stiffness"].shape == (6, 7)
    assert np.all(np.isfinite(per["steady_norm_rmse"]))
    np.testing.assert_array_equal(per["person"], [0, 1, 2, 0, 1, 2])
    from matplotlib.image import imread

    assert imread(out_dir / "distribution.png").shape[1] > 1000


def test_montecarlo_records_the_controller_it_ran(tmp_path, capsys):
    """A gains file that records its controller (torque_weighted, freeze) runs it, a flag
    overriding one part (--law sigma): 3 people x 2 cases of 6 s, the batch of the main
    job's torque-aware run (its compiled program); montecarlo.json records the controller."""

    gains_file = tmp_path / "tuned.json"
    gains.save_gains(controllers.named_gains("sigma_500", np.float64), gains_file,
                     controller={"allocation": "torque_weighted", "law": "freeze"})
    out_dir = tmp_path / "mc"
    assert cli.main(["montecarlo", "--n", "3", "--seed", "4", "--duration", str(MC_DURATION), "--gains",
                     str(gains_file), "--law", "sigma", "--out", str(out_dir), "--quiet"]) == 0
    assert "allocation torque_weighted, law sigma, effort limits x1" in capsys.readouterr().out
    summary = json.loads((out_dir / "montecarlo.json").read_text())
    assert (summary["allocation"], summary["law"], summary["effort_scale"]) == ("torque_weighted", "sigma", 1.0)
    assert summary["nonfinite_scenarios"] == 0
    # the allocation's fallback per person: these arms stay away from their singularities
    assert summary["cases"]["with"]["fallback_share"]["max"] == 0.0
    assert summary["people_in_fallback"] == {"without": {"people": 0, "of": 3}, "with": {"people": 0, "of": 3}}
    assert "| with adaptive | fallback_share |" in (out_dir / "montecarlo.md").read_text()
    manifest = json.loads((out_dir / "manifest.json").read_text())
    assert manifest["settings"]["allocation"] == "torque_weighted"


@pytest.mark.parametrize("command", ["experiments", "montecarlo", "tune", "render", "bench", "compare", "export"])
@pytest.mark.parametrize("flags,message", [
    (["--allocation", "weighted"],
     r"--allocation: invalid choice: 'weighted' \(choose from .?pinv.?, .?torque_weighted"),
    (["--law", "clamp"], r"--law: invalid choice: 'clamp' \(choose from .?sigma.?, .?freeze.?, .?projection.?, "
                         r".?augmented"),
    (["--effort-scale", "0"], r"effort_scale \(--effort-scale\) must be a number in \(0, 100\]"),
    (["--effort-scale", "-2"], r"effort_scale \(--effort-scale\) must be a number in \(0, 100\]"),
    (["--effort-scale", "1e308"], r"effort_scale \(--effort-scale\) must be a number in \(0, 100\]"),
    (["--law", "freeze", "--r-on", "1"], r"r_on \(--r-on\) must be in \[0, 1\)"),
    (["--law", "projection", "--d-max", "0"], r"d_max \(--d-max\) must be in \(0, inf\)"),
    (["--law", "projection", "--k-max", "-5"], r"k_max \(--k-max\) must be in \(0, inf\)"),
    (["--law", "projection", "--proj-tol", "1.5"], r"proj_tol \(--proj-tol\) must be in \(0, 1\)"),
    (["--r-on", "0.5"], r"--r-on: the sigma law reads no number of its own; r_on is a number of the freeze and yielding laws"),
    (["--law", "freeze", "--d-max", "5"], r"--d-max: the freeze law reads \['r_on'\]; d_max is a number of the "
                                          r"projection law")])
def test_every_command_refuses_a_bad_controller_variant_before_any_work(tmp_path, capsys, command, flags, message):
    import re

    extra = {"render": ["--case", "disturb"], "compare": ["--entry", f"a={tmp_path}"]}.get(command, [])
    out = tmp_path / "out"
    assert cli.main([command, *extra, *flags, "--out", str(out / ("a.gif" if command == "render" else "x"))]) == 2
    assert re.search(message, capsys.readouterr().err)
    assert not out.exists()


def test_montecarlo_refuses_bad_arguments(tmp_path, capsys):
    assert cli.main(["montecarlo", "--n", "0", "--quiet"]) == 2
    assert "--n must be >= 1" in capsys.readouterr().err
    missing = tmp_path / "gains.json"
    missing.write_text('{"gamma1": [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]}')
    assert cli.main(["montecarlo", "--n", "2", "--gains", str(missing), "--quiet"]) == 2
    assert "gains are missing key(s)" in capsys.readouterr().err
    assert cli.main(["montecarlo", "--gains", "fastest", "--quiet"]) == 2
    assert "--gains must be one of" in capsys.readouterr().err


TUNE_SMALL = ["--steps", "2", "--batch", "2", "--horizon", "0.2", "--chunk", "0.1", "--val-n", "2", "--val-horizon",
              "0.2", "--val-every", "1", "--group", "2", "--quiet"]  # the programs of tests/test_tune.py


def test_every_tune_flag_reaches_its_part_of_the_settings():
    """Each flag of `coopjax tune`, set away from its default, lands in the field its name maps
    to (`tuning.FLAT`), and nothing else moves: the settings equal `TuneConfig.from_flat` of
    the same names."""
    given = {"init": "table_i", "schedule": 3, "steps": 7, "batch": 3, "horizon": 0.7, "chunk": 0.35, "seed": 5,
             "beyond_share": 0.25, "delay_ticks": 2, "group": 3, "objective": "cvar", "alpha": 0.3,
             "margin_weight": 0.5, "diverged_score": "approach", "windup_weight": 0.01, "position_weight": 50.0,
             "attitude_weight": 40.0, "saturation_weight": 2.0, "divergence_weight": 5.0, "method": "gradient",
             "estimator": "blend", "mode": "forward", "window": 0.2, "lr": 0.2, "warmup": 2, "clip": 3.0,
             "person_clip": 4.0, "zo_pairs": 3, "zo_scale": 0.1, "es_sigma": 0.4, "val_every": 3, "val_n": 5,
             "val_horizon": 2.0, "val_seed": 9, "val_margin": 1, "allocation": "torque_weighted", "law": "freeze",
             "r_on": 0.7}
    argv = ["tune", "--no-tie", "--fixed", "gamma1,sigma", "--popsize", "6"]
    for name, value in given.items():
        argv += [f"--{name.replace('_', '-')}", str(value)]
    config = cli.tune_config(cli.build_parser().parse_args(argv), "float64")
    expected = tuning.TuneConfig.from_flat(**given, tie=False, fixed=("gamma1", "sigma"), popsize=6)
    assert config == expected
    assert (config.search.lr, config.validation.n, config.objective.aggregate, config.variant.overrides) == (
        0.2, 5, "cvar", {"r_on": 0.7})
    assert (config.objective.position, config.objective.attitude) == (50.0, 40.0)


def test_tune_flags_are_the_settings_fields(capsys):
    """`coopjax tune`'s flags are made from the settings' fields (`tuning.config.flag_settings`):
    one flag per setting, named by its flat name (`tuning.FLAT`), with its field's default and
    the help of `tuning.config.HELP` (every entry used, the default shown once); no flags give
    the default settings."""
    from coopjax.tuning import config

    settings = config.flag_settings()
    assert set(settings) == set(config.HELP)
    for name, (_, _, default) in settings.items():
        assert ("{default}" in config.HELP[name]) <= (default is not None), name
        assert (default is not None) or "default" in config.HELP[name], f"{name}: the help says what None does"
    args = cli.build_parser().parse_args(["tune"])
    assert {name: getattr(args, name) for name in settings} == {name: d for name, (_, _, d) in settings.items()}
    assert {name: d for name, (_, _, d) in settings.items()}.items() <= tuning.flat_defaults().items()
    assert cli.tune_config(args, "float64") == tuning.TuneConfig()
    assert cli.main(["tune", "--help"]) == 0
    printed = " ".join(capsys.readouterr().out.split())
    for flag in ("--objective", "--margin-weight", "--val-n", "--val-every", "--attitude-weight", "--lr", "--method",
                 "--tie, --no-tie", "--schedule", "--fixed", "--time-budget", "--popsize", "--es-sigma",
                 "--person-clip K"):
        assert f" {flag} " in printed, flag
    assert "validate every k steps (default 10)" in printed and "{default}" not in printed
    assert "(default --tie)" in printed and "start values: gamma1, ..., sigma, schedule (default none)" in printed


def test_tune_runs_writes_every_output_and_resumes(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["tune", *TUNE_SMALL, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "# Tuning run (gradient): 2 steps from sigma_500" in printed and "| best (step" in printed
    for name in ("gains.json", "history.csv", "learning_curve.png", "summary.md", "checkpoint.npz"):
        assert (out / name).stat().st_size > 0, name
    rows = (out / "history.csv").read_text().splitlines()
    assert rows[0].startswith("step,loss,grad_norm") and len(rows) == 1 + 3
    assert cli.main(["tune", *TUNE_SMALL, "--resume", str(out)]) == 0  # already complete: the outputs again
    assert cli.main(["tune", *TUNE_SMALL, "--lr", "0.2", "--resume", str(out)]) == 2
    assert "the checkpoint is of another run: search.lr (--lr) is 0.05 there, 0.2 now" in capsys.readouterr().err
    assert cli.main(["tune", *TUNE_SMALL, "--lr", "0", "--out", str(tmp_path / "x")]) == 2
    assert "lr (--lr) must be > 0" in capsys.readouterr().err
    assert cli.main(["tune", *TUNE_SMALL, "--objective", "median", "--out", str(tmp_path / "x")]) == 2
    assert "objective (--objective) must be one of" in capsys.readouterr().err
    assert cli.main(["tune", *TUNE_SMALL, "--person-clip", "-1", "--out", str(tmp_path / "x")]) == 2
    assert "person_clip (--person-clip) must be a positive number" in capsys.readouterr().err


def test_tune_cmaes_runs_the_baseline(tmp_path, capsys):
    out = tmp_path / "es"
    assert cli.main(["tune", *TUNE_SMALL, "--method", "cmaes", "--popsize", "2", "--out", str(out)]) == 0
    assert "# Tuning run (cmaes): 2 steps from sigma_500" in capsys.readouterr().out
    rows = (out / "history.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 and "es_step_size" in rows[0]
    assert cli.main(["tune", *TUNE_SMALL, "--method", "cmaes", "--popsize", "1", "--out", str(tmp_path / "y")]) == 2
    assert "popsize (--popsize) must be an integer >= 2" in capsys.readouterr().err
    assert cli.main(["tune", *TUNE_SMALL, "--method", "cmaes", "--estimator", "blend", "--out", str(tmp_path / "z")]) == 2
    assert "estimator (--estimator) 'blend' is a setting of the gradient method" in capsys.readouterr().err


def test_tune_runs_the_zeroth_order_estimator(tmp_path, capsys):
    out = tmp_path / "zo"
    assert cli.main(["tune", *TUNE_SMALL, "--estimator", "zeroth", "--zo-pairs", "2", "--out", str(out)]) == 0
    assert "zeroth-order, 2 antithetic pairs of scale 0.05" in capsys.readouterr().out
    assert json.loads((out / "config.json").read_text())["search"]["estimator"] == "zeroth"
    assert cli.main(["tune", *TUNE_SMALL, "--zo-pairs", "1", "--out", str(tmp_path / "y")]) == 2
    assert "zo_pairs (--zo-pairs) must be an integer >= 2" in capsys.readouterr().err


def test_experiments_runs_a_gains_file(tmp_path, capsys):
    """`coopjax experiments --gains FILE` (the tuner's gains.json): the six cases with those
    gains, in a folder named after the file (1 s, through the main job's compiled program)."""
    path = tmp_path / "tuned.json"
    gains.save_gains(controllers.gain_sets()["sigma_500"], path)
    argv = ["experiments", "--duration", "1", "--gains", str(path), "--out", str(tmp_path / "exp"), "--quiet"]
    assert cli.main(argv) == 0
    assert "gains tuned (σ = 500)" in capsys.readouterr().out
    results = json.loads((tmp_path / "exp" / "tuned" / "results.json").read_text())
    assert results["sigma"] == 500 and len(results["cases"]) == 6
    assert not (tmp_path / "exp" / "table_i").exists()


def test_experiments_runs_a_scheduled_gains_file(tmp_path, capsys):
    """A gain set with a schedule (what `coopjax tune --schedule` writes) loads, validates and
    runs the six cases (1 s): its adaptive cases differ from the same set with zero offsets,
    its cases without adaptation do not, and the results record the schedule."""
    import dataclasses

    flat = gains.with_schedule(controllers.gain_sets()["sigma_500"], 3)
    gains.save_gains(flat, tmp_path / "flat.json")
    gains.save_gains(dataclasses.replace(flat, schedule=flat.schedule - 2.0), tmp_path / "slow.json")
    argv = ["experiments", "--duration", "1", "--gains", str(tmp_path / "flat.json"), "--gains", str(tmp_path / "slow.json"),
            "--out", str(tmp_path / "exp"), "--quiet"]
    assert cli.main(argv) == 0
    capsys.readouterr()
    results = {n: json.loads((tmp_path / "exp" / n / "results.json").read_text()) for n in ("flat", "slow")}
    cases = {n: {(c["behaviour"], c["adaptive"]): c for c in r["cases"]} for n, r in results.items()}
    assert len(cases["slow"]) == 6
    for key, case in cases["slow"].items():
        assert (case != cases["flat"][key]) == key[1], key  # only the adaptive cases read the schedule
    manifest = json.loads((tmp_path / "exp" / "manifest.json").read_text())
    assert manifest["settings"]["gains"]["slow"]["schedule"]["sigma"] == [-2.0, -2.0, -2.0]
    (tmp_path / "bad.json").write_text(json.dumps(gains.gains_to_dict(flat) | {"schedule": {"knots": [0, 2]}}))
    assert cli.main(["experiments", "--gains", str(tmp_path / "bad.json"), "--quiet"]) == 2
    assert "gains.schedule must be an object with keys" in capsys.readouterr().err


def test_the_main_job_splits_its_scenarios_over_the_cores_before_jax_starts():
    """`coopjax experiments`, run as a program, sets one XLA host device per core (at most
    one per scenario) and the fast-compile flag in a fresh process, keeps a user's own
    choice, and does nothing once JAX's backends are up (XLA would not read the flags).
    Called from Python (`cli.main([...])`, as these tests do) it leaves the process alone."""
    import os

    code = ("import os, jax; from coopjax._xla import set_cpu_flags_for_short_jobs; "
            "a = set_cpu_flags_for_short_jobs({n}); "
            "print(a, len(jax.devices()), os.environ['XLA_FLAGS'], set_cpu_flags_for_short_jobs({n}))")
    env = dict(os.environ, XLA_FLAGS="")
    cores = len(os.sched_getaffinity(0))
    out = subprocess.run([sys.executable, "-c", code.format(n=6)], capture_output=True, text=True, env=env,
                         timeout=300, check=True).stdout.split()
    assert out[0] == "True" and int(out[1]) == min(cores, 6)
    assert "--xla_llvm_disable_expensive_passes=true" in out and out[-1] == "False"
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1"
    out = subprocess.run([sys.executable, "-c", code.format(n=6)], capture_output=True, text=True, env=env,
                         timeout=300, check=True).stdout.split()
    assert int(out[1]) == 1


def test_a_two_process_distributed_run_gives_the_one_process_statistics(tmp_path):
    """`coopjax montecarlo --distributed` as two processes on this CPU (JAX's coordinator on
    localhost, gloo collectives): each process runs its half of the people on its own device,
    the first writes the folder, the second writes nothing, and the statistics equal a
    one-process run's to 1e-12."""
    import socket
    import subprocess
    import sys

    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    common = ["--n", "2", "--duration", "0.5", "--cases", "with", "--quiet", "--distributed",
              "--coordinator", f"localhost:{port}", "--num-processes", "2"]
    runs = [subprocess.Popen([sys.executable, "-m", "coopjax.cli", "montecarlo", *common, "--process-id", str(i),
                              "--out", str(tmp_path / f"host{i}")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True) for i in (0, 1)]
    logs = [r.communicate(timeout=600)[0] for r in runs]
    assert [r.returncode for r in runs] == [0, 0], logs
    assert "on 2 devices (cpu: cpu) on 2 hosts" in logs[0]
    assert not (tmp_path / "host1").exists()
    two = json.loads((tmp_path / "host0" / "montecarlo.json").read_text())
    one = montecarlo.main_job(n=2, duration=0.5, cases=("with",), out_dir=tmp_path / "one", progress=False)
    for stat in ("steady_attitude_rad", "steady_position_m"):
        for k, v in one["cases"]["with"][stat].items():
            if isinstance(v, float):
                assert two["cases"]["with"][stat][k] == pytest.approx(v, rel=1e-12, abs=1e-15), (stat, k)


def test_version_and_a_top_level_help_in_plain_words(capsys):
    from coopjax import __version__

    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"coopjax {__version__}"
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "Simulate, tune and deploy the adaptive controller" in out and "``" not in out
