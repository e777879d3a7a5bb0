"""Laws and allocations as plug-ins: the registries, and docs/extending.md run as written (a
law and an allocation from a module outside the package, through the Monte Carlo and the
tuner, from Python and from the command line)."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import _virtual
from coopjax import allocations
from coopjax import controller
from coopjax import gains
from coopjax import laws

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs" / "extending.md"
PAGE_PROGRAMS = ("CHUNK_FORWARD", "CHUNK_VJP")  # the tuner's programs the page's run compiles
BLOCK = re.compile(r"```(\w+)([^\n]*)\n(.*?)```", re.DOTALL)


def _blocks():
    """[(language, file name or '', code)] of the page's fenced blocks."""
    return [(lang, name.strip(), code) for lang, name, code in BLOCK.findall(PAGE.read_text())]


def test_the_tick_compares_no_law_or_allocation_names():
    """`controller_tick` picks its law and allocation from the registries once: no comparison
    with a string anywhere in its body (nor in `allocation_maps`)."""
    for function in (controller.controller_tick, controller.allocation_maps):
        tree = ast.parse(textwrap.dedent(inspect.getsource(function)))
        compared = [ast.unparse(node) for node in ast.walk(tree) if isinstance(node, ast.Compare)
                    and any(isinstance(c, ast.Constant) and isinstance(c.value, str) for c in node.comparators)]
        assert not compared, compared


def test_the_registries_refuse_what_would_be_ambiguous():
    """An unknown name lists the registered ones; a second law of a taken name, a number of a
    taken name declared otherwise, or named like a gain, is refused; re-registering the same
    object is allowed."""
    with pytest.raises(ValueError, match=r"law \(--law\) must be one of \['sigma', 'freeze', 'projection'"):
        laws.get("clamp")
    with pytest.raises(ValueError, match=r"allocation \(--allocation\) must be one of \['pinv', 'torque_weighted'"):
        allocations.get("weighted")

    @dataclasses.dataclass(frozen=True)
    class Other(laws.AdaptiveLaw):
        name = "freeze"

    with pytest.raises(ValueError, match="an adaptive law named 'freeze' is registered already"):
        laws.register(Other())
    assert laws.register(laws.get("freeze")) is laws.get("freeze")

    @dataclasses.dataclass(frozen=True)
    class Clash(laws.AdaptiveLaw):
        name = "clash_probe"
        numbers = (laws.Number("r_on", 0.5, 0.0, 1.0, tuner="logit"),)

    with pytest.raises(ValueError, match="the number 'r_on' is declared differently by law 'freeze'"):
        laws.register(Clash())

    @dataclasses.dataclass(frozen=True)
    class Gain(laws.AdaptiveLaw):
        name = "gain_probe"
        numbers = (laws.Number("sigma", 1.0, 0.0),)

    with pytest.raises(ValueError, match="has the name of a field of every gain set"):
        laws.register(Gain())
    assert "clash_probe" not in laws.names() and "gain_probe" not in laws.names()
    with pytest.raises(ValueError, match=r"default.*must be in \(0, inf\)|nu \(--nu\) must be in"):
        laws.Number("nu", -1.0, 0.0)


def test_the_pages_allocation_gives_the_load_its_wrench_and_its_law_is_sigmas_form():
    """The page's plug-ins at one tick: G f = u_L for the new allocation; the e-modification
    with ν |z2| = σ gives the σ tick."""
    namespace = {}
    (_, _, code), = [b for b in _blocks() if b[1] == "my_controllers.py"]
    exec(compile(code, "my_controllers.py", "exec"), namespace)  # registers e_mod and force_first (idempotent)
    rng = np.random.default_rng(3)
    meas = _virtual.random_measurements(rng)
    model = controller.paper_model(grasp_points=rng.normal(scale=0.15, size=(2, 3)))
    cfg = controller.ControllerConfig(allocation="force_first")
    terms = controller.model_terms(cfg, model, meas)
    maps = controller.allocation_maps(cfg, terms, meas)
    u_load = jnp.asarray(rng.normal(size=6))
    np.testing.assert_allclose(terms.grasp @ (maps.load @ u_load), u_load, rtol=0, atol=1e-12)
    assert not np.allclose(maps.load, terms.grasp_pinv)  # another split than G^+
    state, ref = _virtual.random_state(rng, 12), _virtual.random_references(rng, 12)
    g = gains.table_i(2)
    _, _, diag = controller.controller_tick(controller.ControllerConfig(), model, g, state, meas, ref)
    z2 = np.asarray(diag.z2)
    nu = 200.0 / np.sqrt(z2 @ z2 + 1e-12)  # the e-modification's leakage equals σ = 200 at this tick
    g_nu = dataclasses.replace(g, law={"nu": jnp.asarray(nu)})
    want = controller.controller_tick(controller.ControllerConfig(), model, g, state, meas, ref)[1]
    got = controller.controller_tick(controller.ControllerConfig(law="e_mod"), model, g_nu, state, meas, ref)[1]
    for f in ("e_int", "d_hat", "k_hat"):
        np.testing.assert_allclose(getattr(got, f), getattr(want, f), rtol=1e-12, atol=1e-14)


@pytest.fixture(scope="module")
def page_run(tmp_path_factory, few_runs_options):
    """The page's three blocks in one folder and one Python process, as in a notebook: the
    module, the Python session, then each command line through `coopjax.cli.main` (the
    `coopjax` command's entry point), so the command lines reuse the session's programs.
    Returns (folder, the session's stdout, the command lines' exit codes)."""
    folder = tmp_path_factory.mktemp("extending")
    blocks = _blocks()
    (_, _, module), = [b for b in blocks if b[1] == "my_controllers.py"]
    (folder / "my_controllers.py").write_text(module)
    (_, _, session), = [b for b in blocks if b[0] == "python" and not b[1]]
    (_, _, commands), = [b for b in blocks if b[0] == "bash"]
    argvs = []
    for line in commands.replace("\\\n", " ").strip().splitlines():
        argv = line.split()
        assert argv[0] == "coopjax"
        argvs.append(argv[1:])
    script = session + textwrap.dedent(f"""
        import json
        from coopjax import cli
        print("---- command lines ----")
        print(json.dumps([cli.main(argv) for argv in {argvs!r}]))
        """)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(folder), os.environ.get("PYTHONPATH", "")]))
    if few_runs_options:  # the page's programs run a few 10-tick chunks
        options = " ".join(f"{name}={value}" for name, value in few_runs_options.items())
        for program in PAGE_PROGRAMS:
            variable = "COOPJAX_XLA_OPTIONS_" + program
            env[variable] = (env.get(variable, "") + " " + options).strip()
    run = subprocess.run([sys.executable, "-c", script], cwd=folder, env=env, capture_output=True, text=True,
                         timeout=1800)
    assert run.returncode == 0, run.stderr[-3000:]
    stdout, cli = run.stdout.split("---- command lines ----\n")
    return folder, stdout, json.loads(cli.strip().splitlines()[-1])


def test_the_pages_python_runs_a_monte_carlo_and_tunes_the_new_laws_number(page_run):
    folder, stdout, _ = page_run
    diverged, losses = stdout.strip().splitlines()[-2:]
    assert int(diverged) == 0
    losses = json.loads(losses)
    assert len(losses) == 2 and all(np.isfinite(losses))
    mc = json.loads((folder / "mc_e_mod" / "manifest.json").read_text())["settings"]
    assert (mc["allocation"], mc["law"], mc["nu"]) == ("force_first", "e_mod", 300.0)
    tuned = json.loads((folder / "tune_e_mod" / "gains.json").read_text())
    assert tuned["controller"] == {"allocation": "force_first", "law": "e_mod"}
    assert tuned["nu"] != 300.0 and tuned["nu"] > 0  # ν was tuned with the paper's gains


def test_the_pages_command_lines_run_the_same_through_the_plugin_flag(page_run):
    """`coopjax --plugin my_controllers.py ...`: the new names are choices and --nu a flag; the
    tuned run gives the Python run's losses (same settings, same people)."""
    folder, stdout, codes = page_run
    assert codes == [0, 0]
    assert (folder / "mc_e_mod_cli" / "montecarlo.json").is_file()
    history = (folder / "tune_e_mod_cli" / "history.csv").read_text()
    python_losses = json.loads(stdout.strip().splitlines()[-1])
    cli_tuned = json.loads((folder / "tune_e_mod_cli" / "gains.json").read_text())
    assert cli_tuned == json.loads((folder / "tune_e_mod" / "gains.json").read_text())
    assert history and len(python_losses) == 2
    from coopjax import cli

    assert cli.main(["--plugin", str(folder / "nowhere.py"), "montecarlo"]) == 2


BAD_LAW = '''
import dataclasses
import jax.numpy as jnp
from coopjax import laws


@dataclasses.dataclass(frozen=True)
class Short(laws.AdaptiveLaw):
    name = "short_rates"
    summary = "returns a disturbance rate of three entries instead of seven"

    def rates(self, inputs, h):
        return jnp.zeros(3, h.dtype), jnp.zeros_like(inputs.state.k_hat)


@dataclasses.dataclass(frozen=True)
class Broken(laws.AdaptiveLaw):
    name = "broken_weight"
    summary = "its weight has a bug"

    def weight(self, inputs):
        return inputs.no_such_field


laws.register(Short())
laws.register(Broken())
'''


def test_a_plug_ins_failure_is_reported_as_its_own_naming_the_file_and_the_law(tmp_path, capsys):
    """A plug-in that calls sys.exit at import, or is interrupted there, or a law whose step
    returns the wrong shapes or raises: a message that names the plug-in's file (and the law
    and its step), never a silent exit 0 or a traceback into the package."""
    from coopjax import cli

    leaves = tmp_path / "leaves.py"
    leaves.write_text("import sys\nsys.exit(0)\n")
    assert cli.main(["--plugin", str(leaves), "montecarlo", "--n", "1", "--quiet"]) == 2
    assert f"--plugin {leaves} called sys.exit(0) while it was imported" in capsys.readouterr().err
    stops = tmp_path / "stops.py"
    stops.write_text("raise KeyboardInterrupt\n")
    assert cli.main(["--plugin", str(stops), "montecarlo", "--n", "1", "--quiet"]) == cli.INTERRUPTED
    assert f"--plugin {stops}: interrupted while it was imported; nothing was run" in capsys.readouterr().err

    bad = tmp_path / "bad_laws.py"
    bad.write_text(BAD_LAW)
    from coopjax import plugins

    plugins.load(str(bad))
    try:
        _run_the_bad_laws(bad)
    finally:  # broken on purpose: out of the registry again, so no later test of this worker runs them
        from coopjax.laws import base

        for name in ("short_rates", "broken_weight"):
            base._LAWS._items.pop(name, None)


def _run_the_bad_laws(bad):
    rng = np.random.default_rng(0)
    meas = _virtual.random_measurements(rng, (6, 6))
    model = controller.paper_model()
    state = _virtual.random_state(rng, 12, False)
    ref = _virtual.random_references(rng, 12)
    limits = jnp.full(12, 20.0)
    for law, message in (("short_rates", r"its rates returned shape\(s\) \(\(3,\), \(7, 7\)\); the tick needs "
                                         r"\(7,\) and \(7, 7\)"),
                         ("broken_weight", r"its weight raised AttributeError: .*no_such_field")):
        config = controller.ControllerConfig(law=law)
        state = dataclasses.replace(state, law_state=jnp.zeros(laws.get(law).state_shape(12)))
        with pytest.raises(ValueError, match=rf"adaptive law '{law}' \({re.escape(str(bad))}\): {message}"):
            controller.controller_tick(config, model, gains.table_i(2), state, meas, ref, True, limits)
