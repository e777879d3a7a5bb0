"""The forward closed loop's physics levers: their accuracy on the paper's six cases and their
throughput, each configuration in its own process, side by side in one run.

Per configuration: the paper's six cases (three behaviours with and without the adaptive
laws, σ = 500) over 20 s, against the base configuration (1 kHz, the scene's solver, float64:
the closed loop every other result of the toolkit runs), as the RMS difference of the load
pose x over the 20 s (position in m, attitude in rad; the worst case of the six) and whether
it stays within the accuracy bound (1e-4 m, 1e-3 rad); and the Monte Carlo chunk program of
`--batch` sampled people over `--ticks` control ticks, compiled and then timed (the fastest
of three chunks), in scenario-seconds per second.  DIR gets NAME.json per configuration,
x_NAME.npz (the six cases' x, for the differences) and table.md.

    python studies/physics/levers.py --batch 8 --ticks 50 --out docs/results/physics_levers_cpu   # this CPU
    python studies/physics/levers.py --batch 32768 --ticks 100 --out DIR                          # a GPU

The levers (`CONFIGS`): float32; the physics step (2 ms, five substeps a tick, against 1 ms
and ten); the constraint solver's line-search iterations; the conjugate-gradient solver
instead of Newton; the tick's ten physics steps fused into one unrolled body; the loop
states' buffers donated to the chunk program; MJX's own quaternion helpers instead of the
compact ones the plant traces (`coopjax._quaternions`); the MJX-Warp backend for the physics
step (`coopjax.backends`: float32 physics under a float64 or float32 loop), with the scene's
one Newton iteration or with four.  The JAX solver runs one iteration in every configuration
(the condition of reverse-mode gradients through MJX, `coopjax.plant.make_plant`), so its
tolerance never acts and is not a lever here.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

#: Accuracy bound of a physics change (RMS difference of x over the paper's 20 s cases).
POS_TOL, ATT_TOL = 1e-4, 1e-3
#: name: (dtype, physics step (s), line-search iterations (None: the scene's), solver, program)
#: program: "" (the toolkit's), "fused" (the tick's physics steps unrolled,
#: `LoopConfig.fuse_substeps`) or "donated" (the loop states' buffers donated to the chunk
#: program, `batch.chunk_program(donate=True)`) or "mjx_quaternions" (MJX's own quaternion
#: helpers in the plant's traces instead of the compact ones, `coopjax._quaternions`) or
#: "warp" / "warp_it4" (the physics stepped by MJX-Warp with one or four Newton iterations,
#: `coopjax.backends`; with four, Warp's report of an unconverged step is left on).
CONFIGS = {
    "base": ("float64", 1e-3, None, "newton", ""),
    "f32": ("float32", 1e-3, None, "newton", ""),
    "dt_2ms": ("float64", 2e-3, None, "newton", ""),
    "ls_2": ("float64", 1e-3, 2, "newton", ""),
    "ls_1": ("float64", 1e-3, 1, "newton", ""),
    "cg": ("float64", 1e-3, None, "cg", ""),
    "f32_dt_2ms": ("float32", 2e-3, None, "newton", ""),
    "fused": ("float64", 1e-3, None, "newton", "fused"),
    "donated": ("float64", 1e-3, None, "newton", "donated"),
    "f32_fused": ("float32", 1e-3, None, "newton", "fused"),
    "mjx_quaternions": ("float64", 1e-3, None, "newton", "mjx_quaternions"),
    "warp": ("float64", 1e-3, None, "newton", "warp"),
    "warp_f32": ("float32", 1e-3, None, "newton", "warp"),
    "warp_it4": ("float64", 1e-3, None, "newton", "warp_it4"),
}


def worker(name: str, batch: int, ticks: int, folder: str) -> dict:
    import dataclasses

    import jax
    import mujoco
    import numpy as np

    import coopjax.batch
    from coopjax import backends, bench, controllers, devices, experiments, plant, scene

    dtype_name, timestep, ls, solver, program_kind = CONFIGS[name]
    os.environ["COOPJAX_MJX_QUATERNIONS"] = "mjx" if program_kind == "mjx_quaternions" else "compact"
    dtype = devices.configure(dtype_name)
    model, _ = scene.load_scene()
    if ls is not None:
        model.opt.ls_iterations = ls
    model.opt.solver = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}[solver]
    setup = experiments.paper_setup(experiments.DURATION, dtype, controllers.resolve("sigma_500", dtype=dtype))
    period = setup.config.controller.dt
    physics = plant.make_plant(model, timestep=timestep, backend="warp" if program_kind == "warp" else "jax")
    if program_kind == "warp_it4":  # the Warp model built once, with four iterations
        physics = dataclasses.replace(physics, warp=backends.put_warp(with_timestep(model, timestep),
                                                                       iterations=4, warn_iterations=True))
    setup = dataclasses.replace(setup, plant=physics,
                                config=dataclasses.replace(setup.config, substeps=round(period / timestep),
                                                           fuse_substeps=program_kind == "fused"))
    out = {"config": name, "dtype": dtype_name, "timestep": timestep, "substeps": setup.config.substeps,
           "ls_iterations": int(model.opt.ls_iterations), "solver": solver, "program": program_kind,
           "batch": batch, "ticks": ticks,
           "device": bench._device_info()}

    study = experiments.paper_study(setup=setup)
    t0 = time.perf_counter()
    traj = coopjax.batch.run_study(study, progress=False)
    out["paper_cases_first_s"] = time.perf_counter() - t0
    out["diverged"] = np.asarray(traj.diverged).tolist()
    from coopjax import outputs

    outputs.write_npz(os.path.join(folder, f"x_{name}.npz"), x=np.asarray(traj.x, dtype=np.float64))

    program, args, ticks0, mesh = bench._chunk_inputs(setup, batch, ticks, donate=program_kind == "donated")
    t0 = time.perf_counter()
    run = program.lower(*args, ticks0).compile()
    out["compile_s"] = time.perf_counter() - t0
    g, sc, ref, loops = args

    def chunk(k, lp):
        span = devices.replicate(np.arange(k * ticks, (k + 1) * ticks, dtype=np.int32), mesh)
        return run(program.plant, g, sc, ref, lp, span)

    loops, res = chunk(0, loops)
    jax.block_until_ready((loops, res))
    times = []
    for k in range(1, 4):
        t0 = time.perf_counter()
        loops, res = chunk(k, loops)
        jax.block_until_ready((loops, res))
        times.append(time.perf_counter() - t0)
    seconds = min(times)
    out |= {"seconds_per_chunk": seconds, "scenario_seconds_per_s": batch * ticks * period / seconds,
            "physics_steps_per_s": batch * ticks * setup.config.substeps / seconds,
            "chunk_diverged_share": float(np.mean(np.asarray(devices.gather(loops.diverged))[:batch]))}
    return out


def with_timestep(model, timestep: float):
    """A copy of the scene's MjModel with the physics step `timestep` (s)."""
    import copy

    model = copy.deepcopy(model)
    model.opt.timestep = timestep
    return model


def table(rows: dict, folder) -> str:
    import numpy as np

    base = rows.get("base", {})
    xs = {n: np.load(os.path.join(folder, f"x_{n}.npz"))["x"] for n in rows
          if os.path.exists(os.path.join(folder, f"x_{n}.npz"))}
    header = ("| configuration | dtype | step (ms) | ls iter | solver | program | scenario-s/s | x base | compile (s) "
              "| RMS dx vs base, worst case (m, rad) | within 1e-4 m, 1e-3 rad |")
    lines = [header, "|" + " --- |" * 11]
    for name, r in rows.items():
        if "error" in r:
            lines.append(f"| {name} | {r['error']} |" + " |" * 9)
            continue
        dx, ok = "", ""
        if "base" in xs and name in xs:
            d = xs[name] - xs["base"]  # (6 cases, T, S)
            d[..., 3:6] = (d[..., 3:6] + np.pi) % (2 * np.pi) - np.pi
            pos = float(np.max(np.sqrt(np.mean(d[..., :3] ** 2, axis=(1, 2)))))
            att = float(np.max(np.sqrt(np.mean(d[..., 3:6] ** 2, axis=(1, 2)))))
            dx, ok = f"{pos:.1e}, {att:.1e}", str(pos <= POS_TOL and att <= ATT_TOL and not any(r["diverged"]))
        speed = r["scenario_seconds_per_s"]
        ratio = f"{speed / base['scenario_seconds_per_s']:.2f}" if "scenario_seconds_per_s" in base else ""
        lines.append(f"| {name} | {r['dtype']} | {r['timestep'] * 1e3:g} | {r['ls_iterations']} | {r['solver']} | "
                     f"{r.get('program') or 'loop'} | "
                     f"{speed:,.1f} | {ratio} | {r['compile_s']:.0f} | {dx} | {ok} |")
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, default=32768, help="sampled people of the timed chunk program")
    p.add_argument("--ticks", type=int, default=100, help="control ticks per timed chunk")
    p.add_argument("--configs", default=",".join(CONFIGS))
    p.add_argument("--out", required=True)
    p.add_argument("--resume", action="store_true", help="keep the configurations DIR already has")
    p.add_argument("--worker")
    args = p.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.batch, args.ticks, args.out)))
        return 0
    names = [c for c in args.configs.split(",") if c]
    unknown = [c for c in names if c not in CONFIGS]
    if unknown or "base" not in names:
        raise SystemExit(f"--configs must include base and name only {list(CONFIGS)}; got {names}")
    if args.batch < 1 or args.ticks < 1:
        raise SystemExit(f"--batch and --ticks must be >= 1, got {args.batch} and {args.ticks}")
    from coopjax import outputs

    try:
        out = outputs.output_dir(args.out)
    except ValueError as err:
        raise SystemExit(str(err)) from None
    rows = {}
    for name in names:  # one at a time: a compile never shares the cores with a timing
        path = out / f"{name}.json"
        if args.resume and path.exists():
            old = json.loads(path.read_text())
            if "error" not in old and old.get("batch") == args.batch and old.get("ticks") == args.ticks:
                rows[name] = old
                continue
        cmd = [sys.executable, __file__, "--worker", name, "--batch", str(args.batch), "--ticks", str(args.ticks),
               "--out", str(out)]
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, env=os.environ, check=False)
        rows[name] = ({"config": name, "error": f"exit {proc.returncode}"} if proc.returncode
                      else json.loads(proc.stdout.strip().splitlines()[-1]))
        outputs.write_json(path, rows[name])
        print(f"{name} done", file=sys.stderr, flush=True)
    text = table(rows, out)
    outputs.write_text(out / "table.md", text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
