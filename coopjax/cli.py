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
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import coopjax  # noqa: F401  (XLA flags before JAX starts)


def _enable_cache() -> str:
    """Turn on JAX's persistent compile cache (COOPJAX_JAX_CACHE, or ~/.cache/coopjax/jax);
    returns its folder."""
    import jax

    cache = os.environ.get("COOPJAX_JAX_CACHE", str(Path.home() / ".cache" / "coopjax" / "jax"))
    os.environ["COOPJAX_JAX_CACHE"] = cache  # bench workers (subprocesses) share it
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return cache


def machine_description() -> str:
    """One line naming the CPU and the JAX device the numbers come from."""
    import jax

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    dev = jax.devices()[0]
    return f"{cpu}, {os.cpu_count()} cores; JAX {jax.__version__} on {dev.platform} ({dev.device_kind})"


def cmd_scene(args) -> int:
    import mujoco

    from coopjax import scene

    if args.write or args.out:
        placements = scene.PAPER_PLACEMENTS if args.arms == 2 else scene.placements_on_circle(args.arms)
        path = scene.write_scene_xml(Path(args.out) if args.out else None, placements)
        print(f"wrote {path}")
        return 0
    model, idx = scene.load_scene(args.file)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, idx.grasp_key)
    mujoco.mj_forward(model, data)
    print(f"scene {args.file or scene.SCENES_DIR / scene.COOPERATIVE_FILE}")
    print(f"  arms: {idx.n_arms} with joints {idx.arm_joint_counts}; nq {model.nq}, nv {model.nv}, nu {model.nu}")
    print(f"  load mass {model.body_mass[idx.load_body]:.3f} kg, inertia {model.body_inertia[idx.load_body]}")
    print(f"  welds: {idx.n_arms} robot + 1 human; residual at keyframe {abs(data.efc_pos).max():.1e}")
    print(f"  timestep {model.opt.timestep} s, solver iterations {model.opt.iterations}")
    return 0


def cmd_plant(args) -> int:
    import jax
    import jax.numpy as jnp
    import mujoco

    from coopjax import plant as P
    from coopjax import scene

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    if not args.no_cache:
        _enable_cache()
    pl = P.make_plant(timestep=args.timestep)
    s0 = P.initial_state(pl)
    cmd = P.initial_human_command(pl)
    tau = jnp.zeros(len(pl.robot_dofs), dtype=s0.qpos.dtype)
    n = args.steps
    run = jax.jit(lambda pl, s: P.simulate(pl, s, tau, cmd, True, n))
    t0 = time.perf_counter()
    compiled = run.lower(pl, s0).compile()
    t_compile = time.perf_counter() - t0
    jax.block_until_ready(compiled(pl, s0))
    t0 = time.perf_counter()
    for _ in range(args.repeat):
        out = compiled(pl, s0)
    jax.block_until_ready(out)
    mjx_rate = n * args.repeat / (time.perf_counter() - t0)

    model, idx = scene.load_scene()
    model.opt.timestep = args.timestep
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, idx.grasp_key)
    t0 = time.perf_counter()
    for _ in range(n * args.repeat):
        mujoco.mj_step(model, data)
    c_rate = n * args.repeat / (time.perf_counter() - t0)
    dtype = "float64" if args.x64 else "float32"
    print(f"machine: {machine_description()}")
    print(f"plant: {idx.n_arms} arms, nq {model.nq}, nv {model.nv}, dt {args.timestep} s, {dtype}, batch 1")
    print(f"  MJX compile of a {n}-step rollout: {t_compile:.1f} s")
    print(f"  MJX:        {mjx_rate:10.0f} physics steps/s")
    print(f"  MuJoCo C:   {c_rate:10.0f} physics steps/s (mj_step, one core)")
    print(f"  ratio MJX / C: {mjx_rate / c_rate:.3f}")
    return 0


def cmd_experiments(args) -> int:
    _setup(args)
    from coopjax import experiments, metrics

    print(f"machine: {machine_description()}")
    print(f"the paper's scenarios (assist, no interaction, disturb) x (without, with) adaptive laws, "
          f"{args.duration:g} s each, {'float32' if args.f32 else 'float64'}")
    summaries = experiments.main_job(args.out, duration=args.duration, progress=not args.quiet)
    for name, summary in summaries.items():
        if not isinstance(summary, dict):
            continue
        print()
        print(f"gains {name} (σ = {summary['sigma']:g}); Table II analogue, RMSE [m, rad], pooled over the "
              f"non-diverged cases of the three behaviours:")
        print(metrics.format_table_ii(summary["table_ii"]))
        for case in summary["cases"]:
            flag = "DIVERGED" if case["diverged"] else "ok"
            print(f"  {case['behaviour']:15s} {'with' if case['adaptive'] else 'without':7s} adaptive: {flag:8s} "
                  f"saturated {100 * case['saturated_share']:5.1f}% of ticks, max |τ|/limit "
                  f"{case['max_torque_over_limit']:.2f}, arm welds <= {1e3 * case['max_arm_weld_m']:.2f} mm, "
                  f"max |f_H| {case['max_f_h_N']:.1f} N, max |f̂_H| {case['max_f_hat_h_N']:.1f} N")
        for b, tab in summary["per_behaviour"].items():
            print(f"  {b:15s} steady-state attitude-norm RMSE {tab['steady_norm_without'][1]:.4f} -> "
                  f"{tab['steady_norm_with'][1]:.4f} rad with adaptive ({tab['steady_norm_variation_pct'][1]:+.1f}%)"
                  + ("" if tab["diverged_with"] == 0 else " [the adaptive run diverged; excluded]"))
        print(f"  wrote {', '.join(summary['files'])}")
    print(f"\ntotal {summaries['total_wall_time_s']:.0f} s")
    return 0


def _setup(args) -> None:
    """Precision, compile cache and (when asked) jax.distributed, before any array exists."""
    import jax

    if getattr(args, "distributed", False):
        jax.distributed.initialize()
    if not args.f32:
        jax.config.update("jax_enable_x64", True)
    if not args.no_cache:
        _enable_cache()


def _gains_arg(value: str, dtype):
    from coopjax import experiments
    from coopjax.gains import load_gains

    sets = experiments.gain_sets(dtype)
    if value in sets:
        return sets[value]
    if Path(value).suffix == ".json":
        return load_gains(value, n_arms=2, dtype=dtype)
    raise ValueError(f"--gains must be one of {sorted(sets)} or a gains .json file, got {value!r}")


def cmd_montecarlo(args) -> int:
    _setup(args)
    import jax

    from coopjax import devices, montecarlo

    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    cases = {"both": ("without", "with"), "with": ("with",), "without": ("without",)}[args.cases]
    dtype = jax.dtypes.canonicalize_dtype(float)
    gains = _gains_arg(args.gains, dtype)
    t0 = time.perf_counter()
    study = montecarlo.montecarlo_study(args.n, args.seed, duration=args.duration, gains=gains, cases=cases)
    mesh = devices.batch_mesh()
    print(f"machine: {machine_description()}")
    print(f"Monte Carlo: {args.n} sampled people x {len(cases)} case(s) = {len(study.labels)} scenarios of "
          f"{args.duration:g} s, seed {args.seed}, gains {args.gains}, {dtype.name}, on {devices.describe(mesh)}")
    metrics = montecarlo.run_montecarlo(study, progress=not args.quiet)
    wall = time.perf_counter() - t0
    summary = montecarlo.summarize(metrics)
    steps = len(study.labels) * study.reference.n_ticks * study.config.substeps
    summary |= {"n_people": args.n, "seed": args.seed, "duration_s": args.duration, "gains": args.gains,
                "dtype": dtype.name, "machine": machine_description(), "devices": devices.describe(mesh),
                "wall_time_s": wall, "physics_steps_per_s_incl_compile": steps / wall}
    if jax.process_index() != 0:  # several hosts: each holds every row after the gather; one writes
        return 0
    files = montecarlo.write_outputs(study, metrics, summary, Path(args.out))
    print(montecarlo.format_summary(summary))
    print(f"{wall:.0f} s in all (compile included): {steps / wall:,.0f} physics steps/s")
    print(f"wrote {', '.join(str(f) for f in files)}")
    return 0


def cmd_bench(args) -> int:
    # float64 here for the NumPy/C reference loop; each precision's worker sets its own.
    _setup(argparse.Namespace(f32=False, no_cache=args.no_cache, distributed=False))
    if args.no_cache:
        os.environ.pop("COOPJAX_JAX_CACHE", None)
    from coopjax import bench

    sizes = tuple(int(v) for v in args.batch.split(",") if v)
    dtypes = tuple(v for v in args.dtypes.split(",") if v)
    report = bench.run(sizes=sizes, dtypes=dtypes, ticks=args.ticks, grad_batch=args.grad_batch,
                       grad_ticks=args.grad_ticks, reference_scenarios=args.reference_scenarios,
                       reference_ticks=args.reference_ticks, parallel_compiles=args.parallel_compiles,
                       out=Path(args.out) if args.out else None)
    print(bench.format_report(report))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="coopjax", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("scene", help="summarise or rebuild the cooperative scene")
    p.add_argument("file", nargs="?", help="scene XML to check (default: scenes/cooperative.xml)")
    p.add_argument("--write", action="store_true", help="rebuild scenes/cooperative.xml from the part files")
    p.add_argument("--arms", type=int, default=2, help="number of arms for --write/--out (>= 2)")
    p.add_argument("--out", help="write the n-arm scene here")
    p.set_defaults(func=cmd_scene)

    p = sub.add_parser("plant", help="compile the MJX plant and time it against MuJoCo C")
    p.add_argument("--steps", type=int, default=1000, help="physics steps per timed rollout")
    p.add_argument("--repeat", type=int, default=3, help="timed rollouts")
    p.add_argument("--timestep", type=float, default=1e-3, help="physics step (s)")
    p.add_argument("--x64", action="store_true", help="float64 instead of float32")
    p.add_argument("--no-cache", action="store_true", help="no persistent compilation cache (cold compile)")
    p.set_defaults(func=cmd_plant)

    p = sub.add_parser("experiments", help="the main job: the paper's experiments in simulation")
    p.add_argument("--out", default="experiments_out", help="output folder (default: experiments_out)")
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds per scenario (default 20)")
    p.add_argument("--f32", action="store_true", help="float32 instead of float64")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-cache", action="store_true", help="no persistent compilation cache")
    p.set_defaults(func=cmd_experiments)

    p = sub.add_parser("montecarlo", help="sampled human behaviours, with and without the adaptive laws")
    p.add_argument("--n", type=int, default=4096, help="sampled people (default 4096)")
    p.add_argument("--seed", type=int, default=0, help="sampler seed (the same seed gives the same batch)")
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds per scenario (default 20)")
    p.add_argument("--gains", default="sigma_500", help="sigma_500 (default), table_i, or a gains .json file")
    p.add_argument("--cases", choices=("both", "with", "without"), default="both",
                   help="run each person with and/or without the adaptive laws (default both)")
    p.add_argument("--out", default="montecarlo_out", help="output folder (default: montecarlo_out)")
    p.add_argument("--f32", action="store_true", help="float32 instead of float64 (fast on a GPU)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-cache", action="store_true", help="no persistent compilation cache")
    p.add_argument("--distributed", action="store_true", help="call jax.distributed.initialize() first (several hosts)")
    p.set_defaults(func=cmd_montecarlo)

    p = sub.add_parser("bench", help="closed-loop throughput and gradient cost vs MuJoCo C + NumPy")
    p.add_argument("--batch", default="1,32,1024,8192,32768", help="comma-separated batch sizes ('': no throughput rows)")
    p.add_argument("--dtypes", default="float32,float64", help="comma-separated: float32, float64")
    p.add_argument("--ticks", type=int, default=100, help="control ticks per timed chunk (default 100 = 1 s)")
    p.add_argument("--grad-batch", type=int, default=4096, help="batch of the gradient timing (0: skip)")
    p.add_argument("--grad-ticks", type=int, default=2000, help="ticks of the gradient's rollout (2000 = 20 s)")
    p.add_argument("--reference-scenarios", type=int, default=4, help="scenarios of the MuJoCo C + NumPy loop")
    p.add_argument("--reference-ticks", type=int, default=500, help="ticks per reference scenario")
    p.add_argument("--parallel-compiles", type=int, default=4, help="programs compiled at once (threads)")
    p.add_argument("--out", help="also write the report as JSON here")
    p.add_argument("--no-cache", action="store_true", help="no persistent compilation cache (cold compiles)")
    p.set_defaults(func=cmd_bench)

    args = parser.parse_args(argv)
    from coopjax.scene import SceneError

    try:
        return args.func(args)
    except (SceneError, ValueError) as err:
        print(f"coopjax: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
