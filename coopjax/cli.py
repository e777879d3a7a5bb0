"""Command line: ``coopjax <command>``.

``coopjax scene``  summarise the cooperative scene, or rebuild ``scenes/cooperative.xml``
                   (``--write``) or an n-arm scene (``--arms N --out FILE``).
``coopjax plant``  compile the MJX plant and time it against MuJoCo C on this machine.
``coopjax experiments``  the main job: the paper's three scenarios with and without the
                   adaptive laws, Table II, Fig. 4 and the numbers, in ``experiments_out/``.
``coopjax montecarlo``  sampled people (``--n``) with and without the adaptive laws, over all
                   devices: statistics and a distribution plot in ``montecarlo_out/``.
``coopjax bench``  closed-loop throughput, gradient cost, memory and compile times against
                   the MuJoCo C + NumPy loop on one core, on this machine's device.
``coopjax tune``   tune the gains by gradients (or by CMA-ES, ``--method cmaes``) through the
                   closed loop over sampled people, validated on held-out people; resumable
                   (``--resume DIR``).
``coopjax compare``  gain sets side by side on the same held-out people (their Monte Carlo
                   folders and tuning runs): the tuning study's table and cost figure.
``coopjax export``  the controller tick with its gains as a `jax.export` program for a real-time
                   loop (``coopjax.deploy.load`` reads it with jax and numpy only).
``coopjax sil``    software in the loop: an exported tick driving a paper case on MuJoCo C at
                   100 Hz of simulated time, with the tick's latency distribution.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import sys
import threading
import typing
from pathlib import Path
from types import SimpleNamespace

import jax
import mujoco
import numpy as np

from coopjax import bench, compare, controllers, devices, experiments, montecarlo, outputs, scene, tuning
from coopjax import allocations
from coopjax import backends
from coopjax import laws
from coopjax import plugins
from coopjax import precision
from coopjax._start import INTERRUPTED  # noqa: F401  (as cli.INTERRUPTED)
from coopjax._xla import set_cpu_flags_for_short_jobs
from coopjax.scene import SceneError
from coopjax.tuning import config as tuning_config


def _numbers_may_be_negative(parser: argparse.ArgumentParser) -> None:
    """Read ``--timestep -1e-3`` as a value (then refused by the command's own check, naming
    the flag), not as an unknown option: Python < 3.13's argparse takes only plain decimals
    like -1 or -0.5 for negative numbers.  This is the rule Python 3.13 adopted."""
    if hasattr(parser, "_negative_number_matcher"):
        parser._negative_number_matcher = re.compile(r"^-\.?\d")


def _precision(args) -> str:
    return "float32" if args.f32 else "float64"


def _controller_parent() -> argparse.ArgumentParser:
    """The flags of the controller's answer to the effort limits, shared by every command that
    runs the loop: allocation, adaptive law, effort scale and the laws' numbers
    (`controllers.resolve`), from the registries (`coopjax.allocations`, `coopjax.laws`, with
    the plug-ins loaded)."""
    parent = argparse.ArgumentParser(add_help=False)
    g = parent.add_argument_group("actuator saturation")
    g.add_argument("--allocation", choices=allocations.names(), help="; ".join(
        f"{a}: {allocations.get(a).summary}" for a in allocations.names()))
    g.add_argument("--law", choices=laws.names(), help="the adaptive law: " + "; ".join(
        f"{name}: {laws.get(name).summary}" for name in laws.names()))
    g.add_argument("--effort-scale", type=float, help="the arms' effort limits times this (default 1; 10: the "
                   "unsaturated reference)")
    for name, number in laws.all_numbers().items():
        g.add_argument(number.flag, dest=name, type=float,
                       help=f"{laws.law_of_number(name)}: {number.doc} (default {number.default:g})")
    _add_plugin(g)
    return parent


def _add_plugin(container, default=argparse.SUPPRESS) -> None:
    """--plugin MODULE (repeated), on the top-level line and among a command's flags; read
    before the parser is built (`load_plugins`)."""
    container.add_argument("--plugin", action="append", metavar="MODULE", default=default,
                           help="a .py file or module that registers allocations or adaptive laws (read before the "
                                "other flags; docs/extending.md)")


def _parent(flag: str, **kwargs) -> argparse.ArgumentParser:
    """One flag that several commands share, as a parent parser (argparse's ``parents=``)."""
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument(flag, **kwargs)
    return parent


def _flag_parent(flag: str, help: str) -> argparse.ArgumentParser:
    """One on/off flag that several commands share, as a parent parser."""
    return _parent(flag, action="store_true", help=help)


def _backend_parent() -> argparse.ArgumentParser:
    """--backend: what steps the physics (`coopjax.backends`), for every command that runs the loop."""
    return _parent("--backend", choices=(backends.AUTO, *backends.BACKENDS), default=backends.AUTO,
                   help="what steps the physics: jax (MJX's JAX implementation; differentiable), warp (MJX-Warp: "
                        "float32 physics, no derivatives; pip install 'coopjax[warp]') or auto (default: warp for "
                        "float32 runs without gradients where warp-lang and an NVIDIA GPU are there, else jax; a "
                        "resumed run keeps its own)")


def _out_parent(what: str, default: str | None = None, resume: str | None = None) -> argparse.ArgumentParser:
    """--out (`what` it names, its default) and, for a run folder that a killed run continues,
    --resume DIR (`resume`: how)."""
    parent = _parent("--out", default=default, help=what + (f" (default: {default})" if default else ""))
    if resume:
        parent.add_argument("--resume", metavar="DIR", help=f"continue the {resume}")
    return parent


def _duration_parent(default: float = experiments.DURATION) -> argparse.ArgumentParser:
    return _parent("--duration", type=float, default=default,
                   help=f"simulated seconds per scenario (default {default:g})")


def _case_parent(default: str | None = None) -> argparse.ArgumentParser:
    return _parent("--case", default=default, help=f"one of the paper's behaviours: {', '.join(experiments.BEHAVIOURS)}"
                   + (f" (default {default})" if default else ""))


def _batches_parent(default: str, note: str = "") -> argparse.ArgumentParser:
    return _parent("--batch", default=default, help=f"comma-separated batch sizes (default {default}{note})")


def _shared_parents() -> SimpleNamespace:
    """The parent parsers of the flags several commands share (built anew with each parser:
    the controller's flags read the registries, plug-ins included)."""
    f32 = _flag_parent("--f32", "float32 instead of float64 (fast on a GPU)")
    quiet = _flag_parent("--quiet", "no progress bar")
    no_cache = _flag_parent("--no-cache", "no persistent compilation cache (cold compiles)")
    controller, backend = _controller_parent(), _backend_parent()
    return SimpleNamespace(
        f32=f32, no_cache=no_cache, controller=controller, backend=backend,
        loop=(f32, quiet, no_cache, controller, backend),
        duration=_duration_parent(), gains=_parent("--gains", default="sigma_500", help=GAINS_HELP),
        seed=_parent("--seed", type=int, default=0, help="the Monte Carlo sampler's seed (default 0; the same seed "
                     "gives the same people)"),
        backends=_parent("--backends", default="jax", help=f"comma-separated physics backends: "
                         f"{', '.join(backends.BACKENDS)} (default jax; warp needs pip install 'coopjax[warp]')"),
        report=_out_parent("also write the report as JSON here"))


def _folder_lock(args):
    """The write lock of the run folder --out or --resume names (`outputs.writer_lock`)."""
    return outputs.writer_lock(args.resume or args.out, "--resume" if args.resume else "--out")


def _backend(args, dtype, differentiable: bool = False) -> str:
    """The run's physics backend (`backends.resolve`): --backend, or with auto the fast path
    where it fits, or the backend of the run that --resume continues."""
    resumed = None
    if args.backend == backends.AUTO and getattr(args, "resume", None):
        old = outputs.read_manifest(Path(args.resume), "--resume")
        resumed = old.get("settings") if isinstance(old, dict) and isinstance(old.get("settings"), dict) else None
    return backends.resolve(args.backend, dtype, differentiable, resumed)


def _controller_flags(args) -> dict:
    """The controller's flags the user gave ({field: value}; the laws' numbers as
    {"numbers": {name: value}})."""
    given = {k: getattr(args, k) for k in ("allocation", "law", "effort_scale") if getattr(args, k, None) is not None}
    numbers = {k: getattr(args, k) for k in laws.all_numbers() if getattr(args, k, None) is not None}
    return given | ({"numbers": numbers} if numbers else {})


GAINS_HELP = ("sigma_500 (default), table_i, robust (the shipped robust controller: its allocation and law too, "
              "unless flags set them), or a gains .json file")


def _flags_choice(args) -> controllers.Choice | None:
    """The `controllers.Choice` the flags name, or None where no flag was given."""
    given = _controller_flags(args)
    return controllers.Choice.from_json(given) if given else None


def _choice(args, gains: str) -> controllers.Choice:
    """The controller that runs gain set `gains`, before it is resolved: the allocation and
    law its file records, each flag given overriding it (`controllers.choice_for`).  Checked
    before JAX starts; `Choice.resolve` makes the `controllers.Controller` once the precision
    is set."""
    return controllers.choice_for(gains, **_controller_flags(args))


def cmd_scene(args) -> int:
    if args.arms < 2:
        raise ValueError(f"--arms must be an integer >= 2, got {args.arms}")
    if args.write or args.out:
        placements = scene.PAPER_PLACEMENTS if args.arms == 2 else scene.placements_on_circle(args.arms)
        if args.out:
            outputs.output_file(args.out, suffixes=(".xml",))
        elif args.arms != 2:
            raise ValueError(f"--arms {args.arms} needs --out: --write rebuilds the committed two-arm scene")
        path = scene.write_scene_xml(Path(args.out) if args.out else None, placements)
        print(f"wrote {path}")
        return 0
    if args.arms != 2 and args.file:
        raise ValueError(f"--arms {args.arms} builds a scene and --file reads one: give one of them")
    built = args.arms != 2
    model, idx = scene.load_scene(scene.build_scene(scene.placements_on_circle(args.arms)) if built else args.file)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, idx.grasp_key)
    mujoco.mj_forward(model, data)
    print(f"scene of {args.arms} arms, built in memory (--out FILE writes it)" if built
          else f"scene {args.file or scene.SCENES_DIR / scene.COOPERATIVE_FILE}")
    print(f"  arms: {idx.n_arms} with joints {idx.arm_joint_counts}; nq {model.nq}, nv {model.nv}, nu {model.nu}")
    print(f"  load mass {model.body_mass[idx.load_body]:.3f} kg, inertia {model.body_inertia[idx.load_body]}")
    print(f"  welds: {idx.n_arms} robot + 1 human; residual at keyframe {abs(data.efc_pos).max():.1e}")
    print(f"  timestep {model.opt.timestep} s, solver iterations {model.opt.iterations}")
    return 0


def cmd_plant(args) -> int:
    dtype = devices.configure("float64" if args.x64 else "float32", cache=not args.no_cache)
    print(bench.format_plant_speed(bench.plant_speed(args.steps, args.repeat, args.timestep, dtype)))
    return 0


def cmd_experiments(args) -> int:
    if args.own_process:  # a CPU spends the main job mostly compiling; before anything starts JAX
        set_cpu_flags_for_short_jobs(len(experiments.BEHAVIOURS) * 2)
    names = {Path(g).stem if g.endswith(".json") else g: g for g in args.gains or ()}
    if not names and _controller_flags(args):  # the flags' controller runs the paper's gain sets alone
        names = {name: name for name in experiments.MAIN_GAIN_SETS}
    choices = {name: _choice(args, g) for name, g in names.items()}  # none: the default runs
    dtype = devices.configure(_precision(args), cache=not args.no_cache)
    backend = _backend(args, dtype)
    print(f"machine: {devices.machine_description()}")
    print(f"the paper's scenarios (assist, no interaction, disturb) x (without, with) adaptive laws, "
          f"{args.duration:g} s each, {dtype.name}, physics on {backend}")
    runs = {name: choices[name].resolve(g, dtype) for name, g in names.items()} or None
    with _folder_lock(args):
        job = experiments.main_job(args.resume or args.out, duration=args.duration, dtype=dtype,
                                   progress=not args.quiet, runs=runs, resume=bool(args.resume), backend=backend)
    for name, summary in job.summaries.items():
        print()
        print(experiments.format_summary(name, summary))
    print(f"\ntotal {job.wall_time_s:.0f} s")
    return 0


def cmd_montecarlo(args) -> int:
    choice = _choice(args, args.gains)
    dtype = devices.configure(_precision(args), cache=not args.no_cache, distributed=args.distributed,
                              coordinator=args.coordinator, num_processes=args.num_processes,
                              process_id=args.process_id)
    controller = choice.resolve(args.gains, dtype)
    cases = {"both": ("without", "with"), "with": ("with",), "without": ("without",)}[args.cases]
    backend = _backend(args, dtype)
    print(f"machine: {devices.machine_description()}")
    print(f"Monte Carlo: {args.n} sampled people x {len(cases)} case(s) = {args.n * len(cases)} scenarios of "
          f"{args.duration:g} s, seed {args.seed}, gains {args.gains}, {dtype.name}, allocation {controller.allocation}, "
          f"law {controller.law}, effort limits x{controller.effort_scale:g}, physics on {backend}, "
          f"on {devices.describe(devices.batch_mesh())}")
    # the hosts of a distributed run share the folder (host 0 writes): no lock between them
    with _folder_lock(args) if not args.distributed else contextlib.nullcontext():
        summary = montecarlo.main_job(args.n, args.seed, args.duration, controller, cases, dtype,
                                      args.resume or args.out,
                                      progress=not args.quiet, resume=bool(args.resume), ranges=args.ranges,
                                      delay_ticks=args.delay_ticks, backend=backend)
    if "files" not in summary:  # not the writing host
        return 0
    print(montecarlo.format_summary(summary))
    print(f"{summary['wall_time_s']:.0f} s in all (compile included): "
          f"{summary['physics_steps_per_s_incl_compile']:,.0f} physics steps/s")
    print(f"wrote {', '.join(summary['files'])}")
    return 0


def tune_config(args, dtype: str) -> tuning.TuneConfig:
    """The run's settings from the parsed flags, each by its flag's name (`TuneConfig.from_flat`;
    the flags are the settings', `tuning_config.flag_settings`); the controller's choice from
    the initial gains' record and the controller's flags (`controllers.choice_for`)."""
    settings = {name: getattr(args, name) for name in tuning_config.flag_settings()}
    # values alone (CMA-ES, no margin term) may take the fast path; a gradient stays on JAX
    settings["backend"] = _backend(args, dtype, differentiable=args.method != "cmaes" or bool(args.val_margin))
    return tuning.TuneConfig.from_flat(**settings, dtype=dtype,
                                       variant=controllers.choice_for(args.init, **_controller_flags(args)))


def cmd_tune(args) -> int:
    dtype = devices.configure(_precision(args), cache=not args.no_cache)
    config = tune_config(args, dtype.name)
    out = Path(args.resume or args.out)
    print(f"machine: {devices.machine_description()}")
    with _folder_lock(args):
        state = tuning.tune(config, out, resume=bool(args.resume), progress=not args.quiet,
                            time_budget_s=args.time_budget)
    print((out / "summary.md").read_text())
    print(f"best gains on validation: step {state.best_step}; wrote {out}/gains.json, history.csv, "
          "learning_curve.png, summary.md")
    return 0


def cmd_compare(args) -> int:
    choice = _flags_choice(args)
    devices.configure("float64", cache=not args.no_cache)
    with outputs.writer_lock(args.out):
        report = compare.main_job([compare.Entry.parse(e) for e in args.entry], Path(args.out), args.margin_n,
                                  choice=choice)
    print((Path(args.out) / "compare.md").read_text())
    print(f"wrote {', '.join(report['files'])}")
    return 0


def cmd_export(args) -> int:
    from coopjax import export

    from coopjax import deploy

    choice = _choice(args, args.gains)
    key = None
    if args.key_file:
        if Path(args.key_file).resolve().is_relative_to(Path(args.out).resolve()):
            raise ValueError(f"--key-file {args.key_file} is inside the export folder {args.out}: the key must never "
                             "travel with the controller it signs")
        key = deploy.read_key(args.key_file)
    export.claim_export_folder(args.out, force=args.force)  # refused now, not after the compile
    devices.configure("float64", cache=not args.no_cache)
    folder = export.export_controller(args.out, choice.resolve(args.gains, np.float64),
                                      adaptive=args.adaptive == "with", force=args.force, key=key)
    FINISHED.append(f"the export in {folder} is complete")
    manifest = json.loads((folder / "manifest.json").read_text())
    sizes = manifest["sizes"]
    print(f"wrote {folder}: the tick of {sizes['n_arms']} arms ({sizes['joints']} joints) at "
          f"{1 / manifest['period_s']:g} Hz, float64, batch 1, for the CPU")
    print(f"  settings: {manifest['settings']}")
    print(f"  program: {sizes['parameters']} parameters, {sizes['inputs']} inputs, {sizes['outputs']} outputs "
          f"(the layout is in manifest.json); gains sha256 {manifest['gains_sha256'][:16]}...")
    return 0


def cmd_sil(args) -> int:
    from coopjax import deploy, sil

    if args.cpu is not None:
        deploy.pin_to_core(args.cpu)
    devices.configure("float64", cache=not args.no_cache)
    if args.out:
        outputs.output_file(args.out, suffixes=(".json",))
    report, _ = sil.run(args.export, args.case, args.duration, key=args.key_file)
    print(sil.format_report(report))
    if args.out:
        print(f"wrote {sil.write_report(report, args.out)}")
        FINISHED.append(f"the report {args.out} is written")
    if report.over_budget:  # a real arm would have had no command for these periods
        late = list(report.over_budget)
        print(f"coopjax: {len(late)} tick(s) missed the {report.budget_s * 1e3:g} ms budget: {late[:20]}"
              f"{' ...' if len(late) > 20 else ''} (the largest took {report.latency_us.max() / 1e3:.2f} ms)",
              file=sys.stderr)
        return MISSED_BUDGET
    return 0


#: Exit status of `coopjax sil` when a tick missed its budget (the run itself completed).
MISSED_BUDGET = 3


def cmd_render(args) -> int:
    from coopjax import render

    choice = _choice(args, args.gains)
    versus = _versus(args.versus, choice) if args.versus else None
    dtype = devices.configure(_precision(args), cache=not args.no_cache)
    width, height = _size(args.size)
    render.check_size(width, height)
    outputs.output_file(args.out, suffixes=(".gif", ".mp4"))
    adaptive = {"both": (False, True), "with": (True,), "without": (False,)}[args.adaptive]
    backend = _backend(args, dtype)
    controller = choice.resolve(args.gains, dtype)
    study = render.case_study(args.case, args.person, args.seed, controller, adaptive, args.duration, dtype,
                              backend=backend)
    second = versus.resolve(args.gains, dtype) if versus else None
    others = (render.case_study(args.case, args.person, args.seed, second, adaptive, args.duration, dtype,
                                backend=backend),) if versus else ()
    path = render.render(study, args.out, args.fps, width, height, others=others)
    panels = [f"{label} [{controller.label}]" for label in study.labels]
    panels += [f"{label} [{second.label}]" for label in study.labels] if versus else []
    print(f"wrote {path}: {', '.join(panels)} side by side, {args.duration:g} s at {args.fps:g} frames/s")
    return 0


def _versus(text: str, choice: controllers.Choice) -> controllers.Choice:
    """--versus ALLOCATION,LAW: the second controller of `coopjax render`, on the same plant."""
    allocation, sep, law = text.partition(",")
    if not sep:
        raise ValueError(f"--versus must be ALLOCATION,LAW (e.g. torque_weighted,freeze), got {text!r}")
    reads = {n.name for n in laws.get(law.strip()).numbers}  # the numbers given for the first law that it reads too
    return controllers.Choice(allocation.strip(), law.strip(), choice.effort_scale,
                              tuple((k, v) for k, v in choice.numbers if k in reads))


def _integers(text: str, flag: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated integers (e.g. 1,32,1024), got {text!r}") from None


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size must be WIDTHxHEIGHT in pixels (e.g. 320x240), got {text!r}") from None
    return w, h


def cmd_bench(args) -> int:
    choice = _flags_choice(args) or controllers.Choice()
    # float64 here for the NumPy/C baseline; each precision's worker process sets its own.
    devices.configure("float64", cache=not args.no_cache)
    if args.no_cache:
        os.environ.pop("COOPJAX_JAX_CACHE", None)
    sizes = _integers(args.batch, "--batch")
    dtypes = tuple(v for v in args.dtypes.split(",") if v)
    if sizes and not dtypes:
        raise ValueError("--dtypes must name float32 and/or float64 for the throughput rows (or pass --batch '')")
    report = bench.run(sizes=sizes, dtypes=dtypes, ticks=args.ticks, grad_batch=args.grad_batch,
                       grad_ticks=args.grad_ticks, grad_modes=tuple(v for v in args.grad_modes.split(",") if v),
                       forward_mode_ticks=args.forward_mode_ticks, compile_flags=tuple(args.compile_flags or ()),
                       compile_batch=args.compile_batch, baseline_scenarios=args.baseline_scenarios,
                       baseline_ticks=args.baseline_ticks, parallel_compiles=args.parallel_compiles,
                       out=Path(args.out) if args.out else None, controller=choice.resolve("sigma_500"),
                       backends=tuple(v for v in args.backends.split(",") if v))
    print(bench.format_report(report))
    return 0


def cmd_profile(args) -> int:
    from coopjax import profile

    dtype = devices.configure("float32" if args.f32 else "float64", cache=not args.no_cache)
    sizes = _integers(args.batch, "--batch")
    names = tuple(v for v in args.backends.split(",") if v)
    if not sizes or not names:
        raise ValueError("--batch and --backends must each name at least one value")
    for name in names:
        backends.check_backend(name, "--backends")
    if args.out:
        outputs.output_file(args.out)  # refused now, not after the run
    rows = [profile.profile_tick(n, dtype.name, name, repeats=args.repeats)
            for name in names for n in sizes]
    report = {"machine": devices.machine_description(), "matmul_precision": precision.MATMUL_PRECISION, "rows": rows}
    print(f"{report['machine']}\n\n{profile.table(rows)}")
    if args.out:
        outputs.write_json(args.out, report)
    return 0


#: What `coopjax --help` says first, in plain words.
DESCRIPTION = ("Simulate, tune and deploy the adaptive controller of robot arms and a person carrying one load "
               "together: run the paper's study, a Monte Carlo of sampled people, gradient or CMA-ES tuning, and "
               "export the tuned tick for real arms. Run 'coopjax COMMAND --help' for a command's flags.")


def build_parser() -> argparse.ArgumentParser:
    """The ``coopjax`` command's parser: one builder per command (`COMMANDS`), the flags they
    share from parent parsers (`_shared_parents`).  Building it starts nothing in JAX (its
    defaults are read from the dataclasses' fields), so a command run as a program can still
    set XLA's flags and the process's cores before JAX starts."""
    from coopjax import __version__

    parser = argparse.ArgumentParser(prog="coopjax", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"coopjax {__version__}")
    _add_plugin(parser)
    sub = parser.add_subparsers(dest="command", required=True)
    shared = _shared_parents()
    for add in COMMANDS:
        add(sub, shared)
    for each in (parser, *sub.choices.values()):
        _numbers_may_be_negative(each)
    return parser


def _command(sub, name: str, func, help: str, *parents: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The subcommand `name`, run by `func`, with the shared flags of `parents` first."""
    p = sub.add_parser(name, help=help, parents=list(parents))
    p.set_defaults(func=func)
    return p


def _add_scene(sub, shared) -> None:
    p = _command(sub, "scene", cmd_scene, "summarise or rebuild the cooperative scene",
                 _out_parent("write the n-arm scene here"))
    p.add_argument("file", nargs="?", help="scene XML to check (default: scenes/cooperative.xml)")
    p.add_argument("--write", action="store_true", help="rebuild scenes/cooperative.xml from the part files")
    p.add_argument("--arms", type=int, default=2, help="number of arms for --write/--out (>= 2)")


def _add_plant(sub, shared) -> None:
    p = _command(sub, "plant", cmd_plant, "compile the MJX plant and time it against MuJoCo C", shared.no_cache)
    p.add_argument("--steps", type=int, default=1000, help="physics steps per timed rollout")
    p.add_argument("--repeat", type=int, default=3, help="timed rollouts")
    p.add_argument("--timestep", type=float, default=1e-3, help="physics step (s)")
    p.add_argument("--x64", action="store_true", help="float64 instead of float32")


def _add_experiments(sub, shared) -> None:
    p = _command(sub, "experiments", cmd_experiments, "the main job: the paper's experiments in simulation",
                 *shared.loop, shared.duration, _out_parent("output folder", "experiments_out", resume="killed job "
                                                            "in DIR from its first gain set not written"))
    p.add_argument("--gains", action="append", help="a gain set (table_i, sigma_500, robust) or a gains .json "
                   "file, each run with the allocation and law its file records unless flags set them (repeat for "
                   "several; default: table_i and sigma_500 with the paper's controller, σ = 500 with the "
                   "torque-weighted allocation, and robust)")


def _add_montecarlo(sub, shared) -> None:
    p = _command(sub, "montecarlo", cmd_montecarlo, "sampled human behaviours, with and without the adaptive laws",
                 *shared.loop, shared.duration, shared.gains, shared.seed,
                 _out_parent("output folder", "montecarlo_out", resume="killed run in DIR (same settings)"))
    p.add_argument("--n", type=int, default=4096, help="sampled people (default 4096)")
    p.add_argument("--cases", choices=("both", "with", "without"), default="both",
                   help="run each person with and/or without the adaptive laws (default both)")
    p.add_argument("--ranges", choices=sorted(montecarlo.RANGE_PRESETS), default="training",
                   help="the sampler's ranges: training (default, the tuner's) or beyond (stiffer, slower people, "
                        "load mass off by up to 25%%)")
    p.add_argument("--delay-ticks", type=int, default=0,
                   help="control ticks (10 ms) between a measurement and its torque reaching the motors (default 0)")
    p.add_argument("--distributed", action="store_true", help="call jax.distributed.initialize() first (several hosts; "
                   "the cluster's settings where JAX detects them, else the three flags below)")
    p.add_argument("--coordinator", metavar="HOST:PORT", help="with --distributed: process 0's address")
    p.add_argument("--num-processes", type=int, help="with --distributed: how many processes run the job")
    p.add_argument("--process-id", type=int, help="with --distributed: this process's index, 0 .. N-1")


def _add_bench(sub, shared) -> None:
    p = _command(sub, "bench", cmd_bench, "closed-loop throughput and gradient cost vs MuJoCo C + NumPy",
                 shared.no_cache, shared.controller, _batches_parent("1,32,1024,8192,32768", "; '': no throughput rows"),
                 shared.backends, shared.report)
    p.add_argument("--dtypes", default="float32,float64", help="comma-separated: float32, float64")
    p.add_argument("--ticks", type=int, default=100, help="control ticks per timed chunk (default 100 = 1 s)")
    p.add_argument("--grad-batch", type=int, default=4096, help="batch of the gradient timing (0: skip)")
    p.add_argument("--grad-ticks", type=int, default=experiments.DURATION_TICKS,
                   help=f"ticks of the gradient's rollout (default {experiments.DURATION_TICKS} = "
                        f"{experiments.DURATION:g} s)")
    p.add_argument("--grad-modes", default="reverse,forward",
                   help="comma-separated gradient modes of the tuner to time (reverse, forward)")
    p.add_argument("--forward-mode-ticks", type=int, help="horizon of the forward-mode row (default: --grad-ticks)")
    p.add_argument("--compile-flags", action="append", metavar="XLA_FLAGS",
                   help="profile a cold compile of the float32 chunk program under these XLA flags ('' for the "
                        "defaults; repeat to compare; write flags as --compile-flags=--xla_...)")
    p.add_argument("--compile-batch", type=int, default=4096, help="batch of the compile profiles (default 4096)")
    p.add_argument("--baseline-scenarios", type=int, default=4, help="scenarios of the MuJoCo C + NumPy baseline")
    p.add_argument("--baseline-ticks", type=int, default=500, help="ticks per baseline scenario")
    p.add_argument("--parallel-compiles", type=int, default=4, help="programs compiled at once (threads)")


def _add_profile(sub, shared) -> None:
    p = _command(sub, "profile", cmd_profile, "where one control tick of the batched loop spends its time, stage by "
                 "stage", shared.f32, shared.no_cache, _batches_parent("8192"), shared.backends,
                 _out_parent("also write the profile as JSON here"))
    p.add_argument("--repeats", type=int, default=20, help="repetitions of each stage per timed call (default 20)")


def _add_render(sub, shared) -> None:
    p = _command(sub, "render", cmd_render, "render a case offscreen into a GIF or MP4 (with and without the adaptive "
                 "laws)", shared.f32, shared.no_cache, shared.controller, shared.backend, _case_parent(), shared.seed,
                 shared.gains, _duration_parent(10.0), _out_parent("a .gif or .mp4 file", "render.gif"))
    p.add_argument("--person", type=int, help="or a Monte Carlo person by index (with --seed), instead of --case")
    p.add_argument("--adaptive", choices=("both", "with", "without"), default="both",
                   help="with and without the adaptive laws side by side (default), or one of them")
    p.add_argument("--fps", type=float, default=20.0, help="frames per simulated second (default 20)")
    p.add_argument("--size", default="320x240", help="panel size WIDTHxHEIGHT (default 320x240)")
    p.add_argument("--versus", metavar="ALLOCATION,LAW", help="also the same case under this controller, side by side "
                   "(e.g. torque_weighted,freeze; the other flags name the first)")


def _add_export(sub, shared) -> None:
    p = _command(sub, "export", cmd_export, "the controller tick with its gains as a jax.export program for a "
                 "real-time loop", shared.no_cache, shared.controller, shared.gains,
                 _out_parent("output folder", "export_out"))
    p.add_argument("--adaptive", choices=("with", "without"), default="with",
                   help="with (default) or without the adaptive laws (d̂ and K̂ kept at their priors)")
    p.add_argument("--force", action="store_true", help="replace the export already in --out (never another "
                   "command's run), atomically")
    p.add_argument("--key-file", metavar="FILE", help="sign the export with the lab's key in FILE (32 bytes or more; "
                   "kept outside the export folder)")


def _add_sil(sub, shared) -> None:
    p = _command(sub, "sil", cmd_sil, "software in the loop: an exported tick on MuJoCo C, with its latency",
                 shared.no_cache, _case_parent("disturb"), shared.duration, shared.report)
    p.add_argument("--export", required=True, metavar="DIR", help="a folder written by `coopjax export`")
    p.add_argument("--cpu", type=int, metavar="CORE", help="run on this CPU core only, as a real-time loop pinned to "
                   "a core would (default: every core)")
    p.add_argument("--key-file", metavar="FILE", help="load only an export signed with the key in FILE (default: the "
                   "file $COOPJAX_EXPORT_KEY names, if set)")


def _add_compare(sub, shared) -> None:
    p = _command(sub, "compare", cmd_compare, "gain sets side by side on the same held-out people",
                 shared.no_cache, shared.controller, _out_parent("output folder", "compare_out"))
    p.add_argument("--entry", action="append", default=[], metavar="NAME=MONTECARLO_DIR[,RUN_DIR]",
                   help="a gain set: its `coopjax montecarlo` folder and, if tuned, its `coopjax tune` run (repeat)")
    p.add_argument("--margin-n", type=int, default=0,
                   help="held-out people (the first ones) whose stability margin is computed per entry (0: none)")


def _add_tune(sub, shared) -> None:
    p = _command(sub, "tune", cmd_tune, "tune the gains by gradients (or CMA-ES) through the closed loop", *shared.loop,
                 _out_parent("run folder", "tune_out", resume="run in DIR (same settings; a larger --steps or "
                             "--time-budget extends it)"))
    groups = {None: p}  # the run's own settings among the options, each part's in a group of its own
    for name, (part, kind, default) in tuning_config.flag_settings().items():
        if part not in groups:
            groups[part] = p.add_argument_group(part)
        how = ({"action": argparse.BooleanOptionalAction} if kind is bool
               else {"type": _names if typing.get_origin(kind) is tuple else kind})
        groups[part].add_argument(f"--{name.replace('_', '-')}", **how, default=default,
                                  help=_setting_help(name, default), choices=tuning_config.CHOICES.get(name),
                                  metavar=tuning_config.METAVARS.get(name))
    p.add_argument("--time-budget", type=float, metavar="SECONDS",
                   help="stop (outputs written, resumable) once the run's time after compilation (wall time less "
                   "compiles), summed over resumes, reaches this; the θ reached is validated first")


def _names(text: str) -> tuple[str, ...]:
    """A comma-separated list of names (--fixed gamma1,sigma)."""
    return tuple(name for name in text.split(",") if name)


def _setting_help(name: str, default) -> str:
    """The help of the tune flag of setting `name` (`tuning_config.HELP`) with its field's
    default, where the help says {default} or else at its end (None: the help says what it does)."""
    text = tuning_config.HELP[name].replace("%", "%%")
    if default is None:
        return text
    shown = (f"--{'' if default else 'no-'}{name.replace('_', '-')}" if isinstance(default, bool)
             else ",".join(default) or "none" if isinstance(default, tuple)
             else f"{default:g}" if isinstance(default, float) else str(default))
    return text.replace("{default}", shown) if "{default}" in text else f"{text} (default {shown})"


#: The commands' builders, in the order `coopjax --help` lists them.
COMMANDS = (_add_scene, _add_plant, _add_experiments, _add_montecarlo, _add_bench, _add_profile, _add_render,
            _add_export, _add_sil, _add_compare, _add_tune)


def load_plugins(argv: list[str]) -> None:
    """Import every ``--plugin MODULE`` of `argv` (anywhere on the line) before the parser is
    built, so that what they register is among the flags' choices (`coopjax.plugins`)."""
    pre = argparse.ArgumentParser(add_help=False)
    _add_plugin(pre, default=[])
    known, _ = pre.parse_known_args(argv)
    for spec in known.plugin:
        plugins.load(spec)


def main(argv=None) -> int:
    try:
        load_plugins(sys.argv[1:] if argv is None else list(argv))
    except ValueError as err:
        print(f"coopjax: error: {err}", file=sys.stderr)
        return 2
    except plugins.PluginInterrupted as stop:
        print(f"coopjax: {stop}; nothing was run", file=sys.stderr)
        return INTERRUPTED
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as stop:  # a refused flag (argparse printed why) or --help: the same status, returned
        return int(stop.code or 0)
    args.own_process = argv is None  # run as a program (not called from Python): it may set process flags
    if args.own_process:
        signal.signal(signal.SIGINT, _on_interrupt)
    try:
        with jax.default_matmul_precision(precision.MATMUL_PRECISION):  # eager work too, not only our programs
            return args.func(args)
    except (SceneError, ValueError) as err:
        print(f"coopjax: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if not outputs.is_no_space(err):
            raise
        print(f"coopjax: error: {outputs.no_space(err, err.filename or '.')}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if not args.own_process:
            raise
        _exit_interrupted()


#: What a command has finished writing, whole (what an interrupt after it says is kept).
FINISHED: list[str] = []
#: Seconds a Ctrl-C may take to reach `main` before the process ends without it.
INTERRUPT_GRACE_S = 3.0


def _exit_interrupted():
    """End the process at once with `INTERRUPTED`.  No interpreter shutdown: a compile
    abandoned by the interrupt goes on in XLA's thread, and waiting for it (then crashing on
    it) is what a normal exit did.  Nothing is lost: every file is written atomically and the
    run's manifest says incomplete until its last file is written (`--resume` continues)."""
    if FINISHED:  # the command's outputs were all written before the interrupt came
        print(f"coopjax: interrupted after the command's work was done: {'; '.join(FINISHED)}", file=sys.stderr)
    else:
        print("coopjax: interrupted; what was saved is kept (a run folder continues with --resume)", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(INTERRUPTED)


def _on_interrupt(signum, frame):
    """Ctrl-C in a command run as a program: raise KeyboardInterrupt in the main thread (it
    stops a compile too), and end the process `INTERRUPT_GRACE_S` later if the exception
    never reaches `main`: Python only prints an exception raised inside a garbage-collection
    callback (JAX registers one), so a Ctrl-C that lands there would otherwise be lost."""
    watchdog = threading.Timer(INTERRUPT_GRACE_S, _exit_interrupted)
    watchdog.daemon = True
    watchdog.start()
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(main())
