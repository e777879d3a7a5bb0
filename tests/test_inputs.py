"""Bad input is refused with a message naming the field and what is allowed, before any work."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coopjax import cli, controllers, experiments, gains, references
from coopjax import rollout


def test_gains_files_that_are_missing_or_not_numbers_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"gains file .*nowhere.json does not exist"):
        gains.load_gains(tmp_path / "nowhere.json")
    bad = tmp_path / "bad.json"
    values = gains.gains_to_dict(gains.table_i(2)) | {"sigma": "fast"}
    bad.write_text(json.dumps(values))
    with pytest.raises(ValueError, match=r"gains.sigma must be a number or a list of numbers, got 'fast'"):
        gains.load_gains(bad)


def _hostile_gains_files(folder):
    """Gains files a careless or hostile hand writes: σ as a 401-digit and a 5,000-digit
    integer, σ nested 100,000 arrays deep, Γ2 = 1e300, a file cut short."""
    text = json.dumps(gains.gains_to_dict(gains.table_i(2)) | {"sigma": "SIGMA"})
    files = {}
    for name, sigma, message in (
            ("digits401", "9" * 401, r"gains file .*digits401.json: gains.sigma must be finite \(a number beyond "
                                     r"1.8e308 reads as inf\)"),
            ("digits5000", "9" * 5000, r"gains file .*digits5000.json: gains.sigma must be finite"),
            ("deep", "[" * 100_000 + "]" * 100_000, r"gains file .*deep.json nests arrays or objects too deeply to "
                                                    r"read \(the value of 'sigma'\)"),
            ("cut", "500", r"gains file .*cut.json is not valid JSON: .*line 1 column 49")):
        path = folder / f"{name}.json"
        path.write_text(text.replace('"SIGMA"', sigma)[:49] if name == "cut" else text.replace('"SIGMA"', sigma))
        files[path] = message
    good = gains.gains_to_dict(gains.table_i(2))
    twice = folder / "twice.json"  # σ = -1, then σ = 500: JSON readers differ on which counts
    twice.write_text(json.dumps(good).replace('"sigma":', '"sigma": -1, "sigma":'))
    files[twice] = r"gains file .*twice.json names the key 'sigma' twice: keep one"
    latin = folder / "latin1.json"
    latin.write_bytes(json.dumps(good | {"name": "SIGMA"}).encode().replace(b"SIGMA", bytes([0xE9])))  # Latin-1 é
    files[latin] = r"gains file .*latin1.json is not UTF-8 text \(byte [0-9]+\)"
    zero = folder / "zero.json"  # a link to a device that never ends
    zero.symlink_to("/dev/zero")
    files[zero] = r"gains file .*zero.json is not a regular file"
    big = folder / "big.json"  # sparse: its size, not its bytes, is what is refused
    with open(big, "wb") as f:
        f.truncate(17 * 2**20)
    files[big] = r"gains file .*big.json is 17,825,792 bytes; an input file may hold at most 16,777,216"
    where = folder / "folder.json"
    where.mkdir()
    files[where] = r"gains file .*folder.json is a folder; a file was expected"
    fast = folder / "gamma2_1e300.json"
    fast.write_text(json.dumps(gains.gains_to_dict(gains.table_i(2)) | {"gamma2": [1e300] * 12}))
    files[fast] = (r"gains file .*gamma2_1e300.json: gains: the error dynamics' fastest pole is [0-9.]+e\+300 rad/s "
                   r"\(axis [0-9]+ of gamma1, gamma2, gamma3\), not below the control loop's sampling rate 2pi/dt = 628.3")
    return files


@pytest.mark.parametrize("command", [["montecarlo", "--n", "2", "--gains"], ["export", "--gains"], ["tune", "--init"]])
def test_hostile_gains_files_are_refused_naming_the_file_and_the_field(tmp_path, capsys, command):
    import re

    for path, message in _hostile_gains_files(tmp_path).items():
        out = tmp_path / "out"
        assert cli.main([*command, str(path), "--out", str(out)]) == 2, path.name
        err = capsys.readouterr().err
        assert re.search(message, err), (path.name, err)
        assert "Traceback" not in err and not out.exists()


def test_every_committed_gain_set_is_inside_the_physical_bounds():
    """The fastest error pole of every shipped set, the set each shipped one came from and the
    tuned set of the test fixtures is below the sampling rate of the 100 Hz loop (the bound
    `gains.check_error_poles` applies), so the bound refuses no set that ran."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    files = sorted(root.glob("coopjax/gainsets/**/*.json")) + sorted(root.glob("tests/reference/**/gains.json"))
    files = [f for f in files if f.name != "config.json"]
    assert len(files) >= 3
    for path in files:
        gains.load_gains(path, n_arms=2)


def test_every_shipped_gain_set_keeps_the_run_that_made_it():
    """Beside each shipped set, its provenance: the tuning run's configuration (readable as a
    `TuneConfig`, the run's own allocation), its history and the set it found, whose gains the
    shipped file holds number for number."""
    from pathlib import Path

    from coopjax import tuning

    shipped = sorted((Path(gains.__file__).parent / "gainsets").glob("*.json"))
    assert [p.stem for p in shipped] == sorted(controllers.SHIPPED_GAINS)
    for path in shipped:
        run = path.with_suffix("")
        config = tuning.TuneConfig.from_json(json.loads((run / "config.json").read_text()))
        history = (run / "history.csv").read_text().splitlines()
        assert history[0].startswith("step,loss") and len(history) > 2
        made, kept = json.loads((run / "gains.json").read_text()), json.loads(path.read_text())
        assert config.variant.allocation == made["controller"]["allocation"] == kept["controller"]["allocation"]
        assert {k: made[k] for k in kept if k in made and k != "controller"} == \
            {k: kept[k] for k in kept if k in made and k != "controller"}
        assert (run / "README.md").read_text().startswith(f"# Provenance of `{path.stem}`")


def test_loop_counts_accept_numpy_integers_and_refuse_the_rest():
    assert rollout.LoopConfig(substeps=np.int64(10)) == rollout.LoopConfig()
    assert hash(rollout.LoopConfig(substeps=np.int64(10))) == hash(rollout.LoopConfig())
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="LoopConfig.substeps must be an integer >= 1"):
            rollout.LoopConfig(substeps=bad)


def test_the_checkpoint_policy_is_named_from_the_allowed_ones_and_leaves_the_gradient_unchanged():
    """`LoopConfig.checkpoint_policy` names a `jax.checkpoint_policies` member; `checkpointed`
    puts it on the tick's checkpoint, and every policy (and no checkpoint) gives the same
    gradient of a scanned tick with a matrix product in it."""
    with pytest.raises(ValueError, match=r"LoopConfig.checkpoint_policy must be '' or one of \('dots_saveable'"):
        rollout.LoopConfig(checkpoint_policy="dots")
    a = jnp.array([[0.9, 0.2], [-0.3, 1.1]])

    def tick(x, _):
        return jnp.sin(a @ x) + 0.1 * x, jnp.sum(x ** 2)

    def loss(x, config):
        return jnp.sum(jax.lax.scan(rollout.checkpointed(tick, config), x, None, length=5)[1])

    x0 = jnp.array([0.3, -0.7])
    configs = [rollout.LoopConfig(checkpoint=False), rollout.LoopConfig()] + [rollout.LoopConfig(checkpoint_policy=p)
                                                                     for p in rollout.CHECKPOINT_POLICIES]
    grads = [jax.grad(loss)(x0, c) for c in configs]
    for g in grads[1:]:
        np.testing.assert_allclose(g, grads[0], rtol=1e-14)
    for c in configs[2:]:
        remat = [e for e in jax.make_jaxpr(rollout.checkpointed(tick, c))(x0, None).eqns if "policy" in e.params]
        assert remat and remat[0].params["policy"] is getattr(jax.checkpoint_policies, c.checkpoint_policy)


@pytest.mark.parametrize("duration", [float("inf"), 0.001, -1.0])
def test_durations_below_one_tick_or_infinite_are_refused(duration):
    with pytest.raises(ValueError, match=r"duration \(--duration\) must be a finite number of seconds"):
        references.sample(experiments.PAPER_WAYPOINTS, np.zeros((2, 3)), np.zeros(3), duration, 0.01)


@pytest.mark.parametrize("argv, message", [
    (["bench", "--batch", "abc"], "--batch must be comma-separated integers"),
    (["bench", "--batch", "2", "--dtypes", ""], "--dtypes must name float32 and/or float64"),
    (["plant", "--steps", "-5"], "--steps and --repeat must be >= 1"),
    (["montecarlo", "--n", "2", "--seed", "-1", "--quiet"], r"seed (--seed) must be an integer in [0, 2^32)"),
    (["montecarlo", "--n", "2", "--duration", "inf", "--quiet"], "duration (--duration) must be a finite"),
    (["experiments", "--gains", "missing.json", "--quiet"], "gains file missing.json does not exist"),
    (["scene", "--arms", "1"], "--arms must be an integer >= 2, got 1"),
    (["montecarlo", "--coordinator", "localhost:1", "--quiet"],
     "--coordinator, --num-processes and --process-id go together, with --distributed"),
    (["montecarlo", "--distributed", "--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "2",
      "--quiet"], "--process-id must be in [0, --num-processes), got 2 of 2"),
    (["scene", "--arms", "3", "scenes/cooperative.xml"], "--arms 3 builds a scene and --file reads one"),
    (["plant", "--timestep", "-1e-3"], "timestep (--timestep) must be a positive number of seconds, got -0.001"),
    (["bench", "--batch", "1", "--ticks", "-5"], "ticks (--ticks) must be an integer >= 1, got -5"),
    (["bench", "--batch", "1", "--ticks", "0"], "ticks (--ticks) must be an integer >= 1, got 0"),
    (["bench", "--parallel-compiles", "0"], "parallel_compiles (--parallel-compiles) must be an integer >= 1"),
    (["bench", "--baseline-ticks", "0"], "baseline_ticks (--baseline-ticks) must be an integer >= 1"),
    (["tune", "--group", "0"], "group (--group) must be an integer >= 1, got 0"),
    (["tune", "--time-budget", "-5"], "time budget (--time-budget) must be a finite number of seconds >= 0, got -5.0"),
    (["render", "--case", "disturb", "--size", "0x0"], "--size: width and height must be >= 16 pixels, got 0x0"),
])
def test_bad_command_lines_are_refused_before_any_work(argv, message, tmp_path, capsys):
    out = {"montecarlo": "out", "experiments": "out", "tune": "out", "render": "out/a.gif"}.get(argv[0])
    assert cli.main(argv + (["--out", str(tmp_path / out)] if out else [])) == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # nothing written, no folder made


def test_scene_summarises_the_n_arm_scene_it_is_asked_for(capsys):
    assert cli.main(["scene", "--arms", "3"]) == 0
    printed = capsys.readouterr().out
    assert "scene of 3 arms, built in memory" in printed and "welds: 3 robot + 1 human" in printed


def test_one_gains_check_serves_every_command(tmp_path, capsys):
    """A gains file whose adaptation Euler factor Γ_d σ dt is 7.5 (every scenario would
    diverge) is refused by every command that reads gains, naming the file and the field."""
    path = tmp_path / "hot.json"
    gains.save_gains(dataclasses.replace(gains.table_i(2), gamma_d=jnp.full(7, 1.5)), path)  # 1.5 x 500 x 0.01
    values = json.loads(path.read_text()) | {"sigma": 500.0}
    path.write_text(json.dumps(values))
    want = f"gains file {path}: gains.gamma_d x sigma x dt = 7.5 must be < 1"
    for argv in (["montecarlo", "--n", "2", "--gains", str(path), "--out", str(tmp_path / "mc"), "--quiet"],
                 ["experiments", "--gains", str(path), "--out", str(tmp_path / "exp"), "--quiet"],
                 ["render", "--case", "disturb", "--gains", str(path), "--out", str(tmp_path / "r.gif")],
                 ["tune", "--init", str(path), "--out", str(tmp_path / "tune")]):
        assert cli.main(argv) == 2, argv
        assert want in capsys.readouterr().err, argv
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hot.json"]


@pytest.mark.parametrize("values, error, message", [
    ({"sigma": True}, ValueError, r"gains.sigma must be a number or a list of numbers, got True"),
    ({"gamma_d": "0.1"}, ValueError, r"gains.gamma_d must be a number or a list of numbers, got '0.1'"),
    ({"gamma1": [[0.5] * 12]}, ValueError, r"gains.gamma1 must be a number or a list of numbers"),
])
def test_gains_fields_must_be_numbers(values, error, message):
    with pytest.raises(error, match=message):
        gains.gains_from_dict(gains.gains_to_dict(gains.table_i(2)) | values)


def test_gains_need_at_least_two_arms():
    values = gains.gains_to_dict(gains.table_i(2))
    with pytest.raises(ValueError, match=r"n_arms must be >= 2 \(the controller shares the load"):
        gains.gains_from_dict(values, n_arms=1)
    with pytest.raises(TypeError, match="n_arms must be an integer >= 2 or None, got '2'"):
        gains.gains_from_dict(values, n_arms="2")


def test_api_settings_of_the_wrong_kind_are_refused_naming_the_field():
    from coopjax import human, montecarlo

    with pytest.raises(ValueError, match=r"human.holds must be booleans"):
        human.validate(dataclasses.replace(human.assist(), holds=jnp.asarray(0.3)))
    for bad in (float("inf"), float("nan"), "1", None, True, 0.0):
        with pytest.raises(ValueError, match=r"LoopConfig.max_error must be a finite number > 0"):
            rollout.LoopConfig(max_error=bad)
    assert rollout.LoopConfig(max_error=2).max_error == 2
    with pytest.raises(ValueError, match=r"SamplerRanges.damping_ratio must be a pair of numbers \(low, high\), got 0.1"):
        montecarlo.SamplerRanges(damping_ratio=0.1)
    with pytest.raises(ValueError, match=r"SamplerRanges.follow_time must be a pair of numbers \(low, high\), got 'ab'"):
        montecarlo.SamplerRanges(follow_time="ab")
    with pytest.raises(ValueError, match=r"SamplerRanges.assist_share must be a number in \[0, 1\], got '0.5'"):
        montecarlo.SamplerRanges(assist_share="0.5")
