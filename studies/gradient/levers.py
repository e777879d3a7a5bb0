"""The reverse-mode gradient's levers, measured side by side in one run.

Each configuration runs in its own process.  On a GPU host the processes compile at the
same time (a compile is one CPU thread) and then time their programs one at a time under a
shared lock, so the numbers of one run compare; on a CPU of few cores (``--serial``) they
run one after another, so that no compile shares the cores with a timing.  Per
configuration: the tuner's forward value and its reverse-mode gradient
(`coopjax.tuning.Engine`, the 12 tied gain coordinates at σ = 500) over `--batch` sampled
people and `--ticks` control ticks, each timed (the fastest of `--repeat` calls) after a
first call that compiles it; the ratio gradient / forward; the compile seconds; the device's peak memory;
and, for a change of the physics, the RMS difference of the load pose x from the base
configuration's forward run.  Each configuration's DIR/NAME.json is written (atomically) as
it finishes; ``--resume`` keeps those of the same settings and runs the rest.

    python studies/gradient/levers.py --batch 1024 --ticks 100 --f32 --out DIR        # a GPU
    python studies/gradient/levers.py --batch 8 --ticks 20 --serial --out DIR         # the CPU

The levers: the per-tick `jax.checkpoint` (on or off) and its policy (what it keeps from the
forward pass), the chunk length of the engine (ticks per compiled program), the constraint
solver's line-search iterations, float32 for the whole gradient (residuals included)
beside the run's float64, and MJX's own quaternion helpers in place of the compact ones the
plant traces (`coopjax._quaternions`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time

#: name: the settings that differ from `BASE`.  checkpoint: the per-tick `jax.checkpoint`;
#: policy: what that checkpoint keeps (`LoopConfig.checkpoint_policy`); chunk: ticks per
#: compiled program; ls: the solver's line-search iterations; dtype: the configuration's
#: own precision (None: the run's, `--f32` or float64); quaternions: MJX's quaternion helpers
#: in the plant's traces, "compact" (the toolkit's) or "mjx" (MJX's own,
#: ``COOPJAX_MJX_QUATERNIONS``).
BASE = {"checkpoint": True, "policy": "", "chunk": 100, "ls": 8, "dtype": None, "quaternions": "compact"}
CONFIGS = {
    "base": {},
    "no_remat": {"checkpoint": False},
    "remat_dots": {"policy": "dots_saveable"},
    "chunk_25": {"chunk": 25},
    "no_remat_chunk_25": {"checkpoint": False, "chunk": 25},
    "ls_2": {"ls": 2},
    "ls_1": {"ls": 1},
    "ls_0": {"ls": 0},
    "f32": {"dtype": "float32"},
    "mjx_quaternions": {"quaternions": "mjx"},
}


def settings_of(name: str, f32: bool) -> dict:
    """The configuration's settings, its precision resolved."""
    c = BASE | CONFIGS[name]
    return c | {"dtype": c["dtype"] or ("float32" if f32 else "float64")}


def worker(name: str, batch: int, ticks: int, f32: bool, lock: str, repeat: int = 1) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from coopjax import bench, controllers, devices, experiments, montecarlo, plant, rollout, scene, tuning
    from coopjax.objective import Objective

    c = settings_of(name, f32)
    checkpoint, chunk, ls = c["checkpoint"], c["chunk"], c["ls"]
    os.environ["COOPJAX_MJX_QUATERNIONS"] = c["quaternions"]  # read when the plant is traced
    # the same people in every configuration: drawn in float64 (a float32 draw of the same
    # seed is another population), then cast to the configuration's precision
    devices.configure("float64")
    drawn = jax.tree_util.tree_map(np.asarray, montecarlo.sample_scenarios(0, batch, dtype=np.float64))
    dtype = devices.configure(c["dtype"])
    setup = experiments.paper_setup(experiments.DURATION, dtype)
    model, _ = scene.load_scene()
    model.opt.ls_iterations = ls
    setup = dataclasses.replace(setup, plant=plant.make_plant(model),
                                config=dataclasses.replace(setup.config, checkpoint=checkpoint,
                                                           checkpoint_policy=c["policy"]))
    dt = setup.config.controller.dt
    space = tuning.GainSpace(controllers.gain_sets(setup.dtype)["sigma_500"], dt, tie=True)
    chunk = min(chunk, ticks)
    engine = tuning.Engine(setup, space, Objective(), chunk_ticks=chunk, mode="reverse")
    people = jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, setup.dtype) if np.issubdtype(a.dtype, np.floating) else jnp.asarray(a), drawn)
    theta = space.initial()
    out = {"config": name, "checkpoint": checkpoint, "policy": c["policy"], "chunk_ticks": chunk, "ls_iterations": ls,
           "quaternions": c["quaternions"], "batch": batch, "ticks": ticks, "dtype": np.dtype(setup.dtype).name,
           "device": bench._device_info()}
    for key, grad in (("forward", False), ("reverse", True)):
        t0 = time.perf_counter()
        engine.value_and_grad(theta, people, chunk, grad=grad)  # compiles, and one chunk of work
        first = time.perf_counter() - t0
        seconds = float("inf")
        with bench._timing_lock(lock):
            for _ in range(repeat):  # the fastest of `repeat` calls: a shared CPU's noise only adds
                t0 = time.perf_counter()
                res = engine.value_and_grad(theta, people, ticks, grad=grad)
                seconds = min(seconds, time.perf_counter() - t0)
        out[key] = {"seconds": seconds, "compile_s": max(first - seconds * chunk / ticks, 0.0),
                    "peak_bytes": bench._peak_bytes()}
        print(f"{name} {key}: {seconds:.3f} s, compile about {out[key]['compile_s']:.0f} s", file=sys.stderr,
              flush=True)
    out |= {"ratio": out["reverse"]["seconds"] / out["forward"]["seconds"], "loss": res.loss,
            "grad": {k: np.asarray(v).tolist() for k, v in res.grad.items()},
            "gradient_finite": bool(all(np.all(np.isfinite(np.asarray(v))) for v in res.grad.values())),
            "diverged_share": float(res.diverged.mean())}
    # the load pose over the horizon, for the trajectory difference of a physics lever
    study = experiments.paper_study(experiments.DURATION, setup=setup)
    few = jax.tree_util.tree_map(lambda a: a[:ticks], study.reference)
    traj = jax.jit(jax.vmap(lambda sc: rollout.rollout(setup.plant, setup.config, study.gains, sc, few)))(
        study.scenarios)
    out["x"] = np.asarray(traj.x).tolist()
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--ticks", type=int, default=100)
    p.add_argument("--f32", action="store_true")
    p.add_argument("--configs", default=",".join(CONFIGS))
    p.add_argument("--serial", action="store_true", help="one configuration at a time (a CPU)")
    p.add_argument("--repeat", type=int, default=1, help="timed calls per program, the fastest kept")
    p.add_argument("--out", required=True)
    p.add_argument("--resume", action="store_true", help="keep the configurations DIR already has")
    p.add_argument("--worker")
    p.add_argument("--lock")
    args = p.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.batch, args.ticks, args.f32, args.lock, args.repeat)))
        return 0
    names = [c for c in args.configs.split(",") if c]
    unknown = [c for c in names if c not in CONFIGS]
    if unknown:
        raise SystemExit(f"--configs: unknown {unknown}; allowed: {list(CONFIGS)}")
    from coopjax import outputs

    try:
        out = outputs.output_dir(args.out)
    except ValueError as err:
        raise SystemExit(str(err)) from None
    settings = {"batch": args.batch, "ticks": args.ticks, "dtype": "float32" if args.f32 else "float64"}
    rows = {}
    for name in names if args.resume else ():
        path = out / f"{name}.json"
        old = json.loads(path.read_text()) if path.exists() else {}
        want = settings | {"dtype": settings_of(name, args.f32)["dtype"]}
        if "error" not in old and all(old.get(k) == v for k, v in want.items()):
            rows[name] = old
    lock = tempfile.mkstemp()[1]
    runs = {}
    for name in (n for n in names if n not in rows):
        cmd = [sys.executable, __file__, "--worker", name, "--batch", str(args.batch), "--ticks", str(args.ticks),
               "--lock", lock, "--out", str(out), "--repeat", str(args.repeat)] + (["--f32"] if args.f32 else [])
        runs[name] = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=os.environ)
        if args.serial:
            runs[name] = (runs[name], runs[name].communicate()[0])
    for name, proc in runs.items():
        proc, text = proc if args.serial else (proc, proc.communicate()[0])
        if proc.returncode:
            rows[name] = {"config": name, "error": f"exit {proc.returncode}"}
        else:
            rows[name] = json.loads(text.strip().splitlines()[-1])
        outputs.write_json(out / f"{name}.json", rows[name])
    print(table({n: rows[n] for n in names}))
    return 0


def table(rows: dict) -> str:
    import numpy as np

    base = rows.get("base", {}).get("x")
    base_grad = rows.get("base", {}).get("grad")
    header = ("| configuration | checkpoint | chunk | ls iter | dtype | forward (s) | reverse (s) | ratio "
              "| compile fwd / rev (s) | peak memory (GB) | RMS dx vs base (m, rad) | max rel. ∇ diff vs base |")
    lines = [header, "|" + " --- |" * 12]
    for name, r in rows.items():
        if "error" in r:
            lines.append(f"| {name} |" + " |" * 10 + f" {r['error']} |")
            continue
        dx = dg = ""
        if base_grad is not None:
            g, g0 = (np.concatenate([np.ravel(v[k]) for k in sorted(v)]) for v in (r["grad"], base_grad))
            dg = f"{np.max(np.abs(g - g0)) / np.max(np.abs(g0)):.1e}"
        if base is not None:
            d = np.asarray(r["x"]) - np.asarray(base)
            dx = f"{np.sqrt(np.mean(d[..., :3] ** 2)):.1e}, {np.sqrt(np.mean(d[..., 3:] ** 2)):.1e}"
        peak = r["reverse"]["peak_bytes"]
        remat = f"{r['checkpoint']}" + (f" ({r['policy']})" if r.get("policy") else "")
        lines.append(f"| {name} | {remat} | {r['chunk_ticks']} | {r['ls_iterations']} | {r['dtype']} | "
                     f"{r['forward']['seconds']:.3f} | {r['reverse']['seconds']:.3f} | {r['ratio']:.2f} | "
                     f"{r['forward']['compile_s']:.0f} / {r['reverse']['compile_s']:.0f} | "
                     f"{'' if peak is None else f'{peak / 1e9:.1f}'} | {dx} | {dg} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
