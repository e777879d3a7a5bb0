"""Command line: ``coopjax <command>``.

``coopjax scene``  summarise the cooperative scene, or rebuild ``scenes/cooperative.xml``
                   (``--write``) or an n-arm scene (``--arms N --out FILE``).
``coopjax plant``  compile the MJX plant and time it against MuJoCo C on this machine.
``coopjax experiments``  the main job: the paper's three scenarios with and without the
                   adaptive laws, Table II, Fig. 4 and the numbers, in ``experiments_out/``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import coopjax  # noqa: F401  (XLA flags before JAX starts)


def _enable_cache() -> None:
    import jax

    cache = os.environ.get("COOPJAX_JAX_CACHE", str(Path.home() / ".cache" / "coopjax" / "jax"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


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
    import jax

    if not args.f32:
        jax.config.update("jax_enable_x64", True)
    if not args.no_cache:
        _enable_cache()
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

    args = parser.parse_args(argv)
    from coopjax.scene import SceneError

    try:
        return args.func(args)
    except (SceneError, ValueError) as err:
        print(f"coopjax: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
