"""Where a control tick of the batched closed loop spends its time, stage by stage.

One tick of `coopjax.rollout.advance` is: the controller's measurements (MJX's kinematics,
site Jacobians, the joint-space inertia and bias, `rollout.measure`), the controller tick
(`controller.controller_tick`: equations (5), (9), (10), (12)-(14)), the person's command,
the ten physics steps of the zero-order hold (`plant.simulate_with_human_wrench`) and the
loop's bookkeeping (divergence flags, the tick's record, the scan carry).  Each stage is
timed alone as a jitted, vmapped program over B people that runs it `repeats` times in a
`lax.scan`, each repetition fed by the last (so the compiler can hoist nothing out), and
divided by `repeats`; the whole tick is `advance` over `repeats` ticks.  What the whole
tick costs beyond the stages timed alone is the bookkeeping.

On the Warp backend the physics stage is MJX's foreign call into MuJoCo Warp; beside it,
with an NVIDIA GPU, the same ten steps of the same B worlds in Warp alone (its arrays, no
JAX program), with and without a CUDA graph of the ten: the physics stage minus Warp alone
is what the crossing between the frameworks costs (the copies of the state in and out and
the call itself).

``coopjax profile --batch 32768 --backends jax,warp`` prints the table and writes it as
JSON; docs/speed.md has the breakdown on one GPU.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from coopjax import backends
from coopjax import batch
from coopjax import controllers
from coopjax import controller
from coopjax import devices
from coopjax import experiments
from coopjax import montecarlo
from coopjax import plant
from coopjax import precision
from coopjax import rollout

#: The stages of a tick, in the order data flows through it.
STAGES = ("measurements", "controller", "physics", "bookkeeping")


def _timed(run, args, repeats: int, trials: int) -> tuple[float, float]:
    """(seconds per repetition, best of `trials` calls after a warm-up; compile seconds)."""
    t0 = time.perf_counter()
    compiled = run.lower(*args).compile()
    t_compile = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    best = np.inf
    for _ in range(trials):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t0)
    return best / repeats, t_compile


def _nudge(tree, by: jax.Array):
    """`tree` with `by` (a scalar that is ~0 but unknown to the compiler) added to each float
    leaf: makes a repeated stage depend on the last repetition."""
    return jax.tree_util.tree_map(lambda a: a + by.astype(a.dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a,
                                  tree)


def stage_programs(setup: batch.Setup, repeats: int):
    """{stage: jitted (plant, gains, scenarios, reference, loops) -> output} of one tick's
    stages over a batch, each repeated `repeats` times (module docstring), and "tick", the
    whole tick."""
    config = setup.config
    ccfg = config.controller

    def per_person(fn):
        def run(shared_plant, gains, scenarios, reference, loops):
            return jax.vmap(lambda sc, lp: fn(shared_plant, gains, sc, reference, lp))(scenarios, loops)
        return precision.jit(run)

    def first(shared_plant, sc, lp):
        pl = rollout._person_plant(shared_plant, sc)
        meas, human, _ = rollout.measure(pl, lp.plant, sc.noise, jax.random.PRNGKey(0))
        return pl, meas, human

    def measurements(shared_plant, gains, sc, reference, lp):
        pl = rollout._person_plant(shared_plant, sc)

        def body(state, k):
            kin = plant.kinematics(pl, state.qpos)
            meas, _, x = rollout.measure(pl, state, sc.noise, jax.random.PRNGKey(0), kin)
            return _nudge(state, 1e-30 * jnp.sum(meas.robot_inertia)), x[0]
        return jax.lax.scan(body, lp.plant, jnp.arange(repeats))[1]

    def controller_stage(shared_plant, gains, sc, reference, lp):
        _, meas, _ = first(shared_plant, sc, lp)
        ref = jax.tree_util.tree_map(lambda a: a[0], reference.refs)
        limit = jnp.asarray(shared_plant.torque_limit, lp.plant.qpos.dtype)

        def body(state, k):
            tau, new, _ = controller.controller_tick(ccfg, sc.model, gains, state, _nudge(meas, 1e-30 * k), ref,
                                                     sc.adaptive, torque_limit=limit)
            return new, tau[0]
        return jax.lax.scan(body, lp.controller, jnp.arange(repeats))[1]

    def physics(shared_plant, gains, sc, reference, lp):
        pl, meas, human = first(shared_plant, sc, lp)
        tau = controller.static_hold_torque(controller.model_terms(ccfg, sc.model, meas), meas)
        command = lp.follow

        def body(state, k):
            new, f_h = plant.simulate_with_human_wrench(pl, state, tau, command, sc.human.holds, config.substeps,
                                                        fuse=config.fuse_substeps)
            return new, f_h[0]
        return jax.lax.scan(body, lp.plant, jnp.arange(repeats))[1]

    def tick(shared_plant, gains, sc, reference, lp):
        new, rec = rollout.advance(shared_plant, config, gains, sc, reference, lp, jnp.arange(repeats, dtype=jnp.int32))
        return rec.x[:, 0]

    return {"measurements": per_person(measurements), "controller": per_person(controller_stage),
            "physics": per_person(physics), "tick": per_person(tick)}


def warp_alone(setup: batch.Setup, n: int, repeats: int, trials: int) -> dict:
    """Seconds per tick of the ten physics steps of n worlds in MuJoCo Warp alone, without
    and with a CUDA graph of the ten (NVIDIA GPU only: {} elsewhere)."""
    import mujoco
    import mujoco.mjx.third_party.mujoco_warp as mjw
    import warp as wp

    from coopjax.scene import load_scene

    if not any(d.platform == "gpu" for d in jax.devices()):
        return {}
    mj_model, _ = load_scene()
    mj_model.opt.timestep = float(setup.plant.model.opt.timestep)
    mj_model.opt.iterations = backends.SOLVER_ITERATIONS
    mj_data = mujoco.MjData(mj_model)
    mujoco.mj_resetDataKeyframe(mj_model, mj_data, 0)
    m = mjw.put_model(mj_model)
    d = mjw.put_data(mj_model, mj_data, nworld=n)
    steps = setup.config.substeps

    def ten():
        for _ in range(steps):
            mjw.step(m, d)
    out = {}
    ten()  # builds the kernels
    wp.synchronize()
    best = np.inf
    for _ in range(trials):
        t0 = time.perf_counter()
        for _ in range(repeats):
            ten()
        wp.synchronize()
        best = min(best, time.perf_counter() - t0)
    out["warp_alone"] = best / repeats
    with wp.ScopedCapture() as capture:
        ten()
    best = np.inf
    for _ in range(trials):
        t0 = time.perf_counter()
        for _ in range(repeats):
            wp.capture_launch(capture.graph)
        wp.synchronize()
        best = min(best, time.perf_counter() - t0)
    out["warp_alone_graph"] = best / repeats
    return out


def profile_tick(n: int, dtype: str = "float32", backend: str = "jax", repeats: int = 20, trials: int = 3,
                 seed: int = 0) -> dict:
    """The seconds of each stage of one tick for n sampled people (σ = 500 gains, the laws on)
    on `backend`, as a report row: {"stages": {stage: s}, "tick_s": s, "compile_s": {...},
    "sum_of_stages_s": ...}.  Every stage of `STAGES` but the bookkeeping is timed alone; the
    bookkeeping is the whole tick minus the others (module docstring)."""
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"batch (--batch) must be an integer >= 1, got {n!r}")
    if not (isinstance(repeats, int) and repeats >= 1) or not (isinstance(trials, int) and trials >= 1):
        raise ValueError(f"repeats and trials must be integers >= 1, got {repeats!r} and {trials!r}")
    backends.check_backend(backend)
    setup = experiments.paper_setup(experiments.DURATION, dtype, controllers.resolve("sigma_500", dtype=dtype),
                                    backend=backend)
    if repeats > setup.reference.n_ticks:
        raise ValueError(f"repeats must be <= {setup.reference.n_ticks} (the reference's ticks), got {repeats}")
    study = batch.Study.of(setup, montecarlo.sample_scenarios(seed, n, dtype=setup.dtype), (("sampled", True),) * n)
    mesh = devices.batch_mesh()
    scenarios, loops = batch.placed_batch(study, mesh)
    args = (devices.replicate(setup.plant, mesh), devices.replicate(setup.gains, mesh), scenarios,
            devices.replicate(study.reference, mesh), loops)
    seconds, compile_s = {}, {}
    for name, run in stage_programs(setup, repeats).items():
        seconds[name], compile_s[name] = _timed(run, args, repeats, trials)
    tick = seconds.pop("tick")
    for stage in ("controller", "physics"):  # each measured its inputs once: one measurement per call
        seconds[stage] -= seconds["measurements"] / repeats
    seconds["bookkeeping"] = tick - sum(seconds.values())
    row = {"batch": n, "dtype": np.dtype(setup.dtype).name, "backend": backend, "repeats": repeats,
           "matmul_precision": precision.MATMUL_PRECISION, "tick_s": tick,
           "stages": {s: seconds[s] for s in STAGES}, "compile_s": compile_s,
           "physics_steps_per_s": n * setup.config.substeps / tick}
    if backend == "warp":
        alone = warp_alone(setup, n, repeats, trials)
        row["warp"] = alone
        if alone:
            row["crossing_s"] = seconds["physics"] - alone["warp_alone"]
    return row


def table(rows: list[dict]) -> str:
    """The profile as a Markdown table: ms per tick of each stage and its share of the tick."""
    head = "| backend | batch | " + " | ".join(STAGES) + " | tick (ms) | physics steps/s |"
    lines = [head, "|" + " --- |" * (len(STAGES) + 4)]
    for r in rows:
        cells = [f"{1e3 * r['stages'][s]:.2f} ({100 * r['stages'][s] / r['tick_s']:.0f}%)" for s in STAGES]
        lines.append(f"| {r['backend']} | {r['batch']} | " + " | ".join(cells)
                     + f" | {1e3 * r['tick_s']:.2f} | {r['physics_steps_per_s']:,.0f} |")
    warp = [r for r in rows if r.get("warp")]
    if warp:
        lines += ["", "| batch | Warp physics through MJX (ms) | Warp alone | Warp alone, CUDA graph | crossing |",
                  "| --- | --- | --- | --- | --- |"]
        for r in warp:
            w = r["warp"]
            lines.append(f"| {r['batch']} | {1e3 * r['stages']['physics']:.2f} | {1e3 * w['warp_alone']:.2f} | "
                         f"{1e3 * w['warp_alone_graph']:.2f} | {1e3 * r['crossing_s']:.2f} |")
    return "\n".join(lines)
