"""Where the tuner's reverse-mode gradient spends its time, stage by stage.

Every part of one control tick runs as its own program over `--batch` people at a state of
the closed loop `--warm` ticks into the paper's task, each vmapped over the people and timed
after a first call that compiles it: its forward, and its vector-Jacobian product (the
forward it differentiates and the backward pass, w.r.t. every floating input), with the
bytes XLA's cost analysis says each program reads and writes (it counts a loop's body once,
so the loop's row reads as one step's).  The parts, in the order a tick
runs them:

* the seven stages of one MJX physics step, in `mjx.step`'s order: kinematics (and the
  centres of mass), the mass matrix (composite rigid bodies), its factorisation, the
  constraint rows (the welds' Jacobians and the transmission), the smooth forces (velocity,
  actuation, the unconstrained acceleration), the constraint solve (one Newton iteration and
  its line search) and the integration (semi-implicit Euler with its own factorisation);
  their chain reproduces `mjx.step` (checked);
* the whole physics step (`mjx.step`, one program) and the tick's loop of `substeps` steps,
  as the plant runs it and with each step under `jax.checkpoint` (its VJP then keeps the
  step's inputs only and recomputes the step);
* the measurement (`rollout.measure`: kinematics, Jacobians, the load's and the person's
  terms) and the controller tick (`controller.controller_tick`).

Then the tuner's own chunk programs (`tuning.Engine`, the 12 tied gain coordinates at
σ = 500, chunks of `--chunk` ticks): the forward value and the reverse-mode gradient over
`--ticks` ticks (each the fastest of `--repeat` calls, as every part above), so that the
per-tick sum of the parts can be set against the programs the tuner runs.

    python studies/gradient/tick_profile.py --batch 2 --out DIR             # the CPU (its gradient group), float64
    python studies/gradient/tick_profile.py --batch 1024 --f32 --out DIR    # a GPU

Writes DIR/profile.json (atomically, after every part; ``--resume`` keeps the parts it has)
and prints the table (markdown).
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def _stages():
    from mujoco.mjx._src import collision_driver, constraint, sensor, smooth, solver
    from mujoco.mjx._src import forward as mjx_forward

    from coopjax._quaternions import compact_quaternions

    def chain(*fns):
        def run(m, d):
            for fn in fns:
                d = fn(m, d)
            return d
        return run

    stages = {  # mjx.forward's fwd_position split in four, then the rest of mjx.step
        "kinematics": chain(smooth.kinematics, smooth.com_pos, smooth.camlight, smooth.tendon),
        "mass matrix": chain(smooth.crb, smooth.tendon_armature),
        "factorisation": smooth.factor_m,
        "constraint rows": chain(collision_driver.collision, constraint.make_constraint, smooth.transmission,
                                 sensor.sensor_pos),
        "smooth forces": chain(mjx_forward.fwd_velocity, sensor.sensor_vel, mjx_forward.fwd_actuation,
                               mjx_forward.fwd_acceleration),
        "constraint solve": chain(solver.solve, sensor.sensor_acc),
        "integration": mjx_forward.euler,
    }
    return {name: compact_quaternions(fn) for name, fn in stages.items()}  # as the plant traces them


def _time(fn, *args, repeat: int):
    """(the fastest of `repeat` calls after the first, the first call's seconds, bytes accessed)."""
    import jax

    compiled = jax.jit(fn).lower(*args).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t0)
    return best, first, float((cost or {}).get("bytes accessed", float("nan")))


def _forward_and_vjp(f, x, repeat: int) -> dict:
    """Time f(x) and its VJP (w.r.t. x's floating leaves, cotangent ones) on a batch x."""
    import jax
    import jax.numpy as jnp

    from coopjax._pytree import split_floats

    floats, others, rebuild = split_floats(x)

    def in_floats(fl, ot):
        return split_floats(f(rebuild(fl, ot)))[0]

    def vjp(fl, ot):
        out, pull = jax.vjp(lambda a: in_floats(a, ot), fl)
        return pull(jax.tree_util.tree_map(jnp.ones_like, out))

    fwd = _time(jax.vmap(in_floats), floats, others, repeat=repeat)
    rev = _time(jax.vmap(vjp), floats, others, repeat=repeat)
    return {"forward_s": fwd[0], "vjp_s": rev[0], "forward_bytes": fwd[2], "vjp_bytes": rev[2]}


def _tuner(setup, gains, people, ticks: int, chunk: int, repeat: int) -> dict:
    """The tuner's forward value and reverse-mode gradient over `ticks` (`tuning.Engine`,
    chunks of `chunk`), each the fastest of `repeat` calls after one that compiles it."""
    from coopjax import tuning
    from coopjax.objective import Objective

    space = tuning.GainSpace(gains, setup.config.controller.dt, tie=True)
    engine = tuning.Engine(setup, space, Objective(), chunk_ticks=chunk, mode="reverse")
    theta = space.initial()
    seconds = {}
    for key, grad in (("forward", False), ("reverse", True)):
        engine.value_and_grad(theta, people, chunk, grad=grad)  # compiles
        seconds[key] = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            engine.value_and_grad(theta, people, ticks, grad=grad)
            seconds[key] = min(seconds[key], time.perf_counter() - t0)
        print(f"tuner {key}: {seconds[key]:.3f} s over {ticks} ticks", file=sys.stderr, flush=True)
    return {"ticks": ticks, "chunk_ticks": chunk, "forward_s": seconds["forward"], "reverse_s": seconds["reverse"]}


def profile(batch: int, f32: bool, warm: int, ticks: int, chunk: int, repeat: int, save,
            done: dict | None = None) -> dict:
    """The report (`main` writes it).  save(report) is called after every part; `done`: an
    earlier report of the same settings, whose parts are kept rather than measured again."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mujoco import mjx

    import coopjax.plant
    from coopjax import bench, controller, controllers, devices, experiments, montecarlo, rollout
    from coopjax._quaternions import compact_quaternions

    dtype = devices.configure("float32" if f32 else "float64")
    setup = experiments.paper_setup(experiments.DURATION, dtype)
    plant, config, ref = setup.plant, setup.config, setup.reference
    people = montecarlo.sample_scenarios(0, batch, dtype=setup.dtype)
    gains = controllers.gain_sets(setup.dtype)["sigma_500"]

    # the closed loop `warm` ticks in: the states every part starts from
    def warm_up(sc):
        loop = rollout.initial_loop_state(plant, config, sc, ref.n_ticks)
        return rollout.advance(plant, config, gains, sc, ref, loop, jnp.arange(warm, dtype=jnp.int32))
    loops, records = jax.jit(jax.vmap(warm_up))(people)
    tau = records.tau[:, -1]
    command = jax.vmap(lambda s: coopjax.plant.initial_human_command(plant))(people.adaptive)
    holds = people.human.holds
    d0 = jax.jit(jax.vmap(lambda *a: coopjax.plant.step_input(plant, *a)))(loops.plant, tau, command, holds)
    model = plant.model
    substeps = config.substeps
    report = {"device": bench._device_info(), "batch": batch, "dtype": np.dtype(dtype).name, "warm_ticks": warm,
              "substeps": substeps, "parts": {}, "date": time.strftime("%Y-%m-%d")}
    rows = report["parts"]
    previous = done or {}
    done = previous.get("parts", {})

    def part(name, f, x):  # one part's row, from a resumed report if it has it; saved at once
        rows[name] = done[name] if name in done else _forward_and_vjp(f, x, repeat)
        print(f"{name}: {rows[name]}", file=sys.stderr, flush=True)
        save(report)

    d = d0
    for name, stage in _stages().items():
        part(name, lambda x, stage=stage: stage(model, x), d)
        d = jax.jit(jax.vmap(lambda x, stage=stage: stage(model, x)))(d)
    step = compact_quaternions(mjx.step)
    whole = jax.jit(jax.vmap(lambda x: step(model, x)))(d0)
    chain_error = max(float(jnp.max(jnp.abs(getattr(d, f) - getattr(whole, f)))) for f in ("qpos", "qvel"))
    if not chain_error < (1e-9 if np.dtype(dtype) == np.float64 else 1e-4):  # else the times mean nothing
        raise RuntimeError(f"the stages' chain differs from mjx.step by {chain_error:.3g} (an MJX change?)")
    report["chain_error"] = chain_error
    part("physics step (mjx.step)", lambda x: step(model, x), d0)

    loop_in = (loops.plant, tau, command, holds)
    part(f"{substeps} physics steps (one tick)",
         lambda a: coopjax.plant.simulate_with_human_wrench(plant, a[0], a[1], a[2], a[3], substeps), loop_in)

    def checkpointed_steps(a):  # the same loop with each step under jax.checkpoint
        body = jax.checkpoint(lambda _, c: coopjax.plant.step_with_human_wrench(plant, c[0], a[1], a[2], a[3]))
        return jax.lax.fori_loop(0, substeps, body, (a[0], jnp.zeros(6, dtype=a[0].qpos.dtype)))
    part(f"{substeps} physics steps, each checkpointed", checkpointed_steps, loop_in)

    noise = rollout.no_noise(dtype)
    key = jax.random.PRNGKey(0)
    part("measurement", lambda s: rollout.measure(plant, s, noise, key)[0], loops.plant)
    meas = jax.jit(jax.vmap(lambda s: rollout.measure(plant, s, noise, key)[0]))(loops.plant)
    refs = jax.tree_util.tree_map(lambda a: a[warm], ref.refs)
    limit = jnp.asarray(plant.torque_limit, dtype)
    ccfg = config.controller

    def tick(a):
        state, m, model_c, adaptive = a
        return controller.controller_tick(ccfg, model_c, gains, state, m, refs, adaptive, torque_limit=limit)[:2]
    part("controller tick", tick, (loops.controller, meas, people.model, people.adaptive))

    # the tuner's chunk programs
    kept = previous.get("tuner", {})
    report["tuner"] = kept if (kept.get("ticks"), kept.get("chunk_ticks")) == (ticks, chunk) else \
        _tuner(setup, gains, people, ticks, chunk, repeat)
    save(report)
    return report


def table(report: dict) -> str:
    parts, sub = report["parts"], report["substeps"]
    stage_names = list(_stages())
    step_vjp = sum(parts[n]["vjp_s"] for n in stage_names)
    step_bytes = sum(parts[n]["vjp_bytes"] for n in stage_names)
    lines = [f"device: {report['device']['machine']}; {report['batch']} people, {report['dtype']}; "
             f"the stages' chain reproduces mjx.step to {report['chain_error']:.1e}", "",
             "| part | forward (ms) | VJP (ms) | VJP / forward | forward MB | VJP MB | VJP / forward bytes "
             "| share of the stages' VJP: time, bytes |",
             "|" + " --- |" * 8]
    for name, r in parts.items():
        share = f"{r['vjp_s'] / step_vjp:.0%}, {r['vjp_bytes'] / step_bytes:.0%}" if name in stage_names else ""
        lines.append(f"| {name} | {1e3 * r['forward_s']:.3f} | {1e3 * r['vjp_s']:.3f} | "
                     f"{r['vjp_s'] / r['forward_s']:.1f} | {r['forward_bytes'] / 1e6:,.1f} | "
                     f"{r['vjp_bytes'] / 1e6:,.1f} | {r['vjp_bytes'] / r['forward_bytes']:.1f} | {share} |")
    loop = parts[f"{sub} physics steps (one tick)"]
    tick_f = loop["forward_s"] + parts["measurement"]["forward_s"] + parts["controller tick"]["forward_s"]
    tick_v = loop["vjp_s"] + parts["measurement"]["vjp_s"] + parts["controller tick"]["vjp_s"]
    tu = report["tuner"]
    n = tu["ticks"]
    lines += ["", f"one tick from its parts (the {sub}-step loop + measurement + controller): forward "
                  f"{1e3 * tick_f:.3f} ms, VJP {1e3 * tick_v:.3f} ms ({tick_v / tick_f:.1f}x)",
              f"the tuner over {n} ticks (chunks of {tu['chunk_ticks']}): forward {1e3 * tu['forward_s'] / n:.3f} "
              f"ms a tick, reverse-mode gradient {1e3 * tu['reverse_s'] / n:.3f} ms a tick "
              f"({tu['reverse_s'] / tu['forward_s']:.1f}x)"]
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, default=2, help="people (default 2, the CPU's gradient group)")
    p.add_argument("--f32", action="store_true", help="float32 (a GPU); default float64")
    p.add_argument("--warm", type=int, default=50, help="ticks of the closed loop before the profiled state")
    p.add_argument("--ticks", type=int, default=20, help="the tuner's horizon (ticks)")
    p.add_argument("--chunk", type=int, default=10, help="the tuner's chunk (ticks)")
    p.add_argument("--repeat", type=int, default=5, help="timed calls per program (the fastest is kept)")
    p.add_argument("--out", required=True)
    p.add_argument("--resume", action="store_true", help="keep the parts DIR/profile.json already has")
    args = p.parse_args()
    for name in ("batch", "warm", "ticks", "chunk", "repeat"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be a positive integer, got {getattr(args, name)}")
    from coopjax import outputs

    try:
        path = outputs.output_dir(args.out) / "profile.json"
    except ValueError as err:
        raise SystemExit(str(err)) from None
    done = None
    if args.resume and path.exists():
        done = json.loads(path.read_text())
        settings = {"batch": args.batch, "dtype": "float32" if args.f32 else "float64", "warm_ticks": args.warm}
        other = {k: (done.get(k), v) for k, v in settings.items() if done.get(k) != v}
        if other:
            raise SystemExit(f"--resume {path}: another profile's settings (there, here): {other}")
    report = profile(args.batch, args.f32, args.warm, args.ticks, args.chunk, args.repeat,
                     save=lambda r: outputs.write_json(path, r), done=done)
    print(table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
