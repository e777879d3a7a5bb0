"""`coopjax bench`: how fast the batched closed loop runs on this machine, and what it costs.

It prints one table (and writes it as JSON with ``--out``):

* closed-loop throughput of the batched chunk program (`coopjax.batch`) on the paper's
  setup over sampled people (`coopjax.montecarlo`), for each batch size and float32/float64: physics
  steps per second and simulated scenarios of the paper's length (20 s) per second, with the compile time and
  the program's device memory (XLA's memory analysis; on a GPU also the allocator's peak);
* the gradient of a batch loss (mean steady-state error-norm RMSE of a `grad_ticks`
  rollout) w.r.t. the log-gains: its time, its ratio to the forward rollout, its memory;
* the baseline (`coopjax.baseline`: MuJoCo C `mj_step` and the NumPy controller, one
  scenario at a time on one CPU core) over the same kind of scenarios, and the ratio of
  each batched throughput to it.

`plant_speed` (``coopjax plant``) times the bare MJX plant against MuJoCo C at batch 1.

Every number comes from this run; the device is named.  Each precision, and the
gradient, runs in its own Python process (`jax_enable_x64` is process-wide).  The
processes start together, so their compiles overlap (programs of one process compile
`parallel_compiles` at a time in threads; XLA compiles without holding the GIL) and
compile times are wall-clock times under that concurrency.  Every timed section
(warm-up included) holds one exclusive file lock, so no two timings share the device.
The baseline runs last, alone.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import fcntl
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from coopjax import baseline as BL
from coopjax import batch as B
from coopjax import devices as D
from coopjax import experiments as E
from coopjax import gains as Gn
from coopjax import metrics as Mt
from coopjax import montecarlo as MC
from coopjax import plant as P
from coopjax import rollout as RO
from coopjax import scene

TIMED_CHUNKS = 3
# jaxlib 0.10.2's CPU runtime never finishes the gradient program at batch 16 (every thread
# idles, as the forward does at 32: `batch.CPU_GROUP`); batch 8 runs.  On a CPU the
# bench refuses a larger gradient batch instead of hanging.
CPU_GRAD_BATCH = 8


def _device_info() -> dict:
    dev = jax.devices()[0]
    return {"machine": D.machine_description(), "platform": dev.platform, "device_kind": dev.device_kind,
            "device_count": jax.device_count(), "jax": jax.__version__}


def _peak_bytes():
    stats = jax.devices()[0].memory_stats()
    return None if not stats else stats.get("peak_bytes_in_use")


def _memory(compiled) -> int | None:
    try:
        m = compiled.memory_analysis()
        return int(m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes)
    except Exception:  # noqa: BLE001 (not every backend reports it)
        return None


@contextlib.contextmanager
def _timing_lock(path: str | None):
    """Hold the bench's exclusive lock (a file shared by its worker processes) while timing."""
    if path is None:
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _compile_all(lowered: dict, parallel: int) -> dict:
    """{key: (compiled, seconds)}, compiling `parallel` programs at a time."""
    def one(item):
        key, low = item
        t0 = time.perf_counter()
        compiled = low.compile()
        return key, (compiled, time.perf_counter() - t0)

    with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, parallel)) as pool:
        return dict(pool.map(one, lowered.items()))


def _batch_inputs(setup: B.Setup, n: int, seed: int = 0):
    """A study of n sampled people (adaptive laws on) and its sharded inputs."""
    study = B.Study.of(setup, MC.sample_scenarios(seed, n, dtype=setup.dtype), (("sampled", True),) * n)
    mesh = D.batch_mesh()
    scenarios, loops = B.placed_batch(study, mesh)
    return study, mesh, scenarios, loops


def forward_worker(dtype: str, sizes, ticks: int, parallel: int, lock: str | None = None) -> list[dict]:
    """Throughput rows of one precision (run inside a process of that precision)."""
    setup = E.paper_setup(E.DURATION, dtype)
    gains = E.gain_sets(setup.dtype)["sigma_500"]
    n_ticks = setup.reference.n_ticks
    if (TIMED_CHUNKS + 1) * ticks > n_ticks:
        raise ValueError(f"ticks must be <= {n_ticks // (TIMED_CHUNKS + 1)} for a {E.DURATION:g} s reference")
    inputs, lowered = {}, {}
    for n in sizes:
        study, mesh, scenarios, loops = _batch_inputs(setup, n)
        program = B.chunk_program(study, mesh)
        args = (D.replicate(gains, mesh), scenarios, D.replicate(study.reference, mesh), loops)
        ticks0 = D.replicate(np.arange(0, ticks, dtype=np.int32), mesh)
        inputs[n] = (mesh, args)
        lowered[n] = program.step.lower(*args, ticks0)
    compiled = _compile_all(lowered, parallel)
    rows = []
    for n in sizes:
        mesh, (g, sc, ref, loops) = inputs[n]
        run, t_compile = compiled[n]
        def chunk(k, lp, run=run, g=g, sc=sc, ref=ref, mesh=mesh):
            return run(g, sc, ref, lp, D.replicate(np.arange(k * ticks, (k + 1) * ticks, dtype=np.int32), mesh))

        with _timing_lock(lock):
            loops, out = chunk(0, loops)  # warm-up
            jax.block_until_ready((loops, out))
            times = []
            for k in range(1, TIMED_CHUNKS + 1):
                t0 = time.perf_counter()
                loops, out = chunk(k, loops)
                jax.block_until_ready((loops, out))
                times.append(time.perf_counter() - t0)
        t = min(times)
        steps = n * ticks * setup.config.substeps
        rows.append({"dtype": dtype, "batch": n, "ticks": ticks, "seconds_per_chunk": t,
                     "physics_steps_per_s": steps / t,
                     "scenarios_per_s": n / (t * n_ticks / ticks),
                     "compile_s": t_compile, "program_bytes": _memory(run), "peak_bytes": _peak_bytes(),
                     "diverged_share": float(np.mean(np.asarray(D.gather(loops.diverged))[:n]))})
        print(f"  {dtype} batch {n}: {steps / t:,.0f} steps/s (compile {t_compile:.0f} s)", file=sys.stderr,
              flush=True)
    return rows


def gradient_worker(batch: int, grad_ticks: int, parallel: int, repeats: int = 1, lock: str | None = None) -> dict:
    """Time of the forward rollout and of value_and_grad of the batch loss w.r.t. the
    log-gains, over `grad_ticks` ticks and `batch` sampled people (float32 process)."""
    setup = E.paper_setup(E.DURATION, "float32")
    n_ticks = min(grad_ticks, setup.reference.n_ticks)
    setup = dataclasses.replace(setup, reference=jax.tree_util.tree_map(lambda a: a[:n_ticks], setup.reference))
    study, mesh, scenarios, loops = _batch_inputs(setup, batch)
    dt = setup.config.controller.dt
    split = Mt.transient_end_for(n_ticks * dt)
    t = study.reference.t
    padded = D.padded_size(batch, mesh)
    weight = jnp.asarray(np.arange(padded) < batch, t.dtype)  # the padding copies do not count

    def loss(log_gains, scenarios, reference, loops):
        gains = Gn.from_log(log_gains)
        final, rec = jax.vmap(lambda sc, lp: RO.advance(study.plant, study.config, gains, sc, reference, lp,
                                                        jnp.arange(n_ticks, dtype=jnp.int32)))(scenarios, loops)
        rmse = Mt.norm_rmse(RO.trajectory(reference.t, final, rec), "steady", split)  # (B, 2)
        counted = weight * (~final.diverged).astype(weight.dtype)
        return jnp.sum(jnp.sum(rmse, -1) * counted) / jnp.maximum(jnp.sum(counted), 1.0)

    batch_s, whole = D.batch_sharding(mesh), D.replicated(mesh)
    shard = dict(in_shardings=(whole, batch_s, whole, batch_s), out_shardings=whole)
    lg = D.replicate(Gn.to_log(E.gain_sets(t.dtype)["sigma_500"]), mesh)
    args = (lg, scenarios, D.replicate(study.reference, mesh), loops)
    lowered = {"forward": jax.jit(loss, **shard).lower(*args),
               "gradient": jax.jit(jax.value_and_grad(loss), in_shardings=shard["in_shardings"],
                                   out_shardings=(whole, whole)).lower(*args)}
    compiled = _compile_all(lowered, parallel)
    out = {"batch": batch, "ticks": n_ticks, "simulated_s": n_ticks * dt, "dtype": str(t.dtype)}
    for key, (run, t_compile) in compiled.items():
        times = []  # one timed call each after the ahead-of-time compile (a 20 s rollout is long)
        with _timing_lock(lock):
            for _ in range(repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(res := run(*args))
                times.append(time.perf_counter() - t0)
        out[key] = {"seconds": min(times), "compile_s": t_compile, "program_bytes": _memory(run),
                    "peak_bytes": _peak_bytes()}
        if key == "gradient":
            value, grad = res
            out["loss"] = float(value)
            out["gradient_finite"] = bool(all(np.all(np.isfinite(np.asarray(g)))
                                              for g in jax.tree_util.tree_leaves(grad)))
        print(f"  {key}: {min(times):.2f} s (compile {t_compile:.0f} s)", file=sys.stderr, flush=True)
    out["ratio"] = out["gradient"]["seconds"] / out["forward"]["seconds"]
    return out


def baseline_rate(scenarios: int, ticks: int, seed: int = 0) -> dict:
    """Physics steps per second of the MuJoCo C + NumPy loop (`coopjax.baseline`) on one
    CPU core, over `scenarios` sampled people (the bench's first ones) for `ticks` ticks
    each."""
    if scenarios < 1 or ticks < 1:
        raise ValueError(f"baseline scenarios and ticks must be >= 1, got {scenarios} and {ticks}")
    setup = E.paper_setup(E.DURATION)  # the process's precision; NumPy computes in float64
    gains = E.gain_sets(setup.dtype)["sigma_500"]
    people = MC.sample_scenarios(seed, scenarios, dtype=setup.dtype)
    loop = BL.CLoop(setup.config)
    pinned = hasattr(os, "sched_setaffinity")
    if pinned:
        cores = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(cores)})
    try:
        steps, t0 = 0, time.perf_counter()
        for i in range(scenarios):
            sc = jax.tree_util.tree_map(lambda a, i=i: np.asarray(a)[i], people)
            steps += loop.rollout(gains, sc, setup.reference, n_ticks=ticks, seed=i)["physics_steps"]
        seconds = time.perf_counter() - t0
    finally:
        if pinned:
            os.sched_setaffinity(0, cores)
    return {"scenarios": scenarios, "ticks": ticks, "physics_steps": steps, "seconds": seconds,
            "physics_steps_per_s": steps / seconds,
            "scenarios_per_s": steps / seconds / (setup.reference.n_ticks * setup.config.substeps),
            "one_core": pinned}


def plant_speed(steps: int = 1000, repeat: int = 3, timestep: float = scene.DEFAULT_TIMESTEP, dtype=None) -> dict:
    """`coopjax plant`: physics steps per second of the bare MJX plant (batch 1, jitted
    `plant.simulate` of `steps` steps, best of `repeat` runs after its compile) against
    MuJoCo C `mj_step` on one core, on the same scene and timestep."""
    if steps < 1 or repeat < 1:
        raise ValueError(f"--steps and --repeat must be >= 1, got {steps} and {repeat}")
    dtype = B.float_dtype(dtype)
    pl = P.make_plant(timestep=timestep)
    s0 = P.initial_state(pl)
    cmd = P.initial_human_command(pl)
    tau = jnp.zeros(len(pl.robot_dofs), dtype=dtype)
    run = jax.jit(lambda pl, s: P.simulate(pl, s, tau, cmd, True, steps))
    t0 = time.perf_counter()
    compiled = run.lower(pl, s0).compile()
    t_compile = time.perf_counter() - t0
    jax.block_until_ready(compiled(pl, s0))
    t0 = time.perf_counter()
    for _ in range(repeat):
        out = compiled(pl, s0)
    jax.block_until_ready(out)
    mjx_rate = steps * repeat / (time.perf_counter() - t0)

    model, idx = scene.load_scene()
    model.opt.timestep = timestep
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, idx.grasp_key)
    t0 = time.perf_counter()
    for _ in range(steps * repeat):
        mujoco.mj_step(model, data)
    c_rate = steps * repeat / (time.perf_counter() - t0)
    return {"machine": D.machine_description(), "n_arms": idx.n_arms, "nq": model.nq, "nv": model.nv,
            "timestep": timestep, "dtype": dtype.name, "steps": steps, "repeat": repeat, "compile_s": t_compile,
            "mjx_steps_per_s": mjx_rate, "c_steps_per_s": c_rate}


def format_plant_speed(r: dict) -> str:
    return "\n".join([
        f"machine: {r['machine']}",
        f"plant: {r['n_arms']} arms, nq {r['nq']}, nv {r['nv']}, dt {r['timestep']} s, {r['dtype']}, batch 1",
        f"  MJX compile of a {r['steps']}-step rollout: {r['compile_s']:.1f} s",
        f"  MJX:        {r['mjx_steps_per_s']:10.0f} physics steps/s",
        f"  MuJoCo C:   {r['c_steps_per_s']:10.0f} physics steps/s (mj_step, one core)",
        f"  ratio MJX / C: {r['mjx_steps_per_s'] / r['c_steps_per_s']:.3f}"])


def _worker_process(task: dict, env: dict) -> dict:
    """Run one task in a fresh Python process with its own precision; returns its JSON."""
    with tempfile.TemporaryDirectory() as tmp:
        spec, result = Path(tmp) / "task.json", Path(tmp) / "result.json"
        spec.write_text(json.dumps(task))
        proc = subprocess.run([sys.executable, "-m", "coopjax.bench", str(spec), str(result)], env=env)
        if proc.returncode != 0 or not result.exists():
            raise RuntimeError(f"bench worker {task['task']} ({task.get('dtype')}) failed with exit code "
                               f"{proc.returncode}")
        return json.loads(result.read_text())


def run(sizes=(1, 32, 1024, 8192, 32768), dtypes=("float32", "float64"), ticks: int = 100, grad_batch: int = 4096,
        grad_ticks: int = E.DURATION_TICKS, baseline_scenarios: int = 4, baseline_ticks: int = 500, parallel_compiles: int = 4,
        out: Path | None = None) -> dict:
    """The whole benchmark (see the module docstring); returns the report.  The report
    is saved to `out` as each worker finishes; a failed worker is named after the others
    have finished and been saved."""
    for d in dtypes:
        if d not in ("float32", "float64"):
            raise ValueError(f"dtypes must be float32 and/or float64, got {d!r}")
    if any(n < 1 for n in sizes):
        raise ValueError(f"batch sizes must be >= 1, got {sizes}")
    report = {"device": _device_info(), "throughput": [], "sizes": list(sizes)}
    if report["device"]["platform"] == "cpu" and grad_batch > CPU_GRAD_BATCH * report["device"]["device_count"]:
        raise ValueError(f"grad_batch (--grad-batch) must be <= {CPU_GRAD_BATCH} per CPU device, got {grad_batch}: "
                         "larger gradient programs hang in this jaxlib's CPU runtime")
    with tempfile.TemporaryDirectory() as tmp:
        common = {"parallel": parallel_compiles, "cache": os.environ.get("COOPJAX_JAX_CACHE"),
                  "lock": str(Path(tmp) / "timing.lock")}
        tasks = {d: {"task": "forward", "dtype": d, "sizes": list(sizes), "ticks": ticks, **common}
                 for d in (dtypes if sizes else ())}
        if grad_batch:
            tasks["gradient"] = {"task": "gradient", "dtype": "float32", "batch": grad_batch, "ticks": grad_ticks,
                                 **common}
        env = os.environ.copy()
        if len(tasks) > 1:  # several processes share one accelerator: allocate on demand
            env.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
        rows, failures = {}, []
        with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, len(tasks))) as pool:
            futures = {pool.submit(_worker_process, task, env): key for key, task in tasks.items()}
            for done in concurrent.futures.as_completed(futures):
                key = futures[done]
                try:
                    result = done.result()
                except RuntimeError as err:
                    failures.append(str(err))
                    continue
                if key == "gradient":
                    report["gradient"] = result
                else:
                    rows[key] = result
                    report["throughput"] = [r for d in dtypes if d in rows for r in rows[d]]
                _save(report, out)
    if failures:
        raise RuntimeError("; ".join(failures) + (f" (the other results are in {out})" if out else ""))
    if baseline_scenarios:
        base = baseline_rate(baseline_scenarios, baseline_ticks)
        report["baseline"] = base
        for row in report["throughput"]:
            row["ratio_to_baseline"] = row["physics_steps_per_s"] / base["physics_steps_per_s"]
    _save(report, out)
    return report


def _save(report: dict, out: Path | None) -> None:
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=2) + "\n")


def _mb(b) -> str:
    return "n/a" if b is None else f"{b / 2**20:,.0f}"


def format_report(report: dict) -> str:
    """The report as text: the device, the throughput table, the gradient line, the
    baseline."""
    dev = report["device"]
    lines = [f"device: {dev['machine']} ({dev['device_count']} device(s) in the batch mesh)", "",
             f"| dtype | batch | physics steps/s | {E.DURATION:g} s scenarios/s | x MuJoCo C + NumPy | compile (s) | "
             "program memory (MiB) | peak device memory (MiB) |",
             "|" + " --- |" * 8]
    for r in report["throughput"]:
        ratio = r.get("ratio_to_baseline")
        lines.append(f"| {r['dtype']} | {r['batch']} | {r['physics_steps_per_s']:,.0f} | {r['scenarios_per_s']:,.2f} | "
                     f"{'n/a' if ratio is None else f'{ratio:,.1f}'} | {r['compile_s']:.0f} | "
                     f"{_mb(r['program_bytes'])} | {_mb(r['peak_bytes'])} |")
    g = report.get("gradient")
    if g:
        lines += ["", f"gradient of the batch loss w.r.t. the log-gains, {g['batch']} scenarios x {g['ticks']} ticks "
                      f"({g['simulated_s']:g} s), {g['dtype']}: {g['gradient']['seconds']:.2f} s vs forward "
                      f"{g['forward']['seconds']:.2f} s = {g['ratio']:.2f}x; compile {g['gradient']['compile_s']:.0f} s "
                      f"(forward {g['forward']['compile_s']:.0f} s); program memory {_mb(g['gradient']['program_bytes'])} "
                      f"MiB, peak {_mb(g['gradient']['peak_bytes'])} MiB; gradient finite: {g['gradient_finite']}"]
    ref = report.get("baseline")
    if ref:
        lines += ["", f"baseline: MuJoCo C mj_step + NumPy controller, {ref['scenarios']} scenarios x {ref['ticks']} "
                      f"ticks on {'one pinned' if ref['one_core'] else 'one'} CPU core: "
                      f"{ref['physics_steps_per_s']:,.0f} physics steps/s ({ref['scenarios_per_s']:.3f} scenarios/s)"]
    return "\n".join(lines)


def _main(spec_path: str, result_path: str) -> None:
    task = json.loads(Path(spec_path).read_text())
    jax.config.update("jax_enable_x64", task.get("dtype") == "float64")
    if task.get("cache"):
        jax.config.update("jax_compilation_cache_dir", task["cache"])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    if task["task"] == "forward":
        result = forward_worker(task["dtype"], task["sizes"], task["ticks"], task["parallel"], lock=task.get("lock"))
    elif task["task"] == "gradient":
        result = gradient_worker(task["batch"], task["ticks"], task["parallel"], lock=task.get("lock"))
    else:
        raise ValueError(f"unknown bench task {task['task']!r}")
    Path(result_path).write_text(json.dumps(result))


if __name__ == "__main__":
    _main(sys.argv[1], sys.argv[2])
