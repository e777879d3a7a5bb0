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

import coopjax.backends
from coopjax import baseline
from coopjax import controllers
import coopjax.batch
from coopjax import devices
from coopjax import experiments
from coopjax import montecarlo
from coopjax import outputs
from coopjax import plant
from coopjax import precision
from coopjax import scene
from coopjax import tuning
from coopjax._checks import is_integer
from coopjax._workers import watch_parent
from coopjax.objective import Objective

TIMED_CHUNKS = 3


def _device_info() -> dict:
    dev = jax.devices()[0]
    return {"machine": devices.machine_description(), "platform": dev.platform, "device_kind": dev.device_kind,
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


def _chunk_inputs(setup: coopjax.batch.Setup, n: int, ticks: int, seed: int = 0, donate: bool = False):
    """The forward chunk program of n sampled people (adaptive laws on, the setup's gains;
    the loop states donated with `donate`), its placed
    arguments (gains, scenarios, reference, loop states) and the first chunk's ticks, and
    the mesh."""
    study = coopjax.batch.Study.of(setup, montecarlo.sample_scenarios(seed, n, dtype=setup.dtype),
                                   (("sampled", True),) * n)
    mesh = devices.batch_mesh()
    scenarios, loops = coopjax.batch.placed_batch(study, mesh)
    args = (devices.replicate(setup.gains, mesh), scenarios,
            devices.replicate(coopjax.batch.program_reference(study.reference), mesh), loops)
    ticks0 = devices.replicate(np.arange(0, ticks, dtype=np.int32), mesh)
    return coopjax.batch.chunk_program(study, mesh, donate=donate), args, ticks0, mesh


def _controller(controller: controllers.Controller | None, dtype) -> controllers.Controller:
    """The bench's controller (default: the paper's with σ = 500) in precision `dtype`."""
    return controllers.resolve("sigma_500", dtype=dtype) if controller is None else controller.astype(dtype)


def forward_worker(dtype: str, sizes, ticks: int, parallel: int, lock: str | None = None,
                   controller: controllers.Controller | None = None, backend: str = "jax") -> list[dict]:
    """Throughput rows of one precision and physics backend (run inside a process of that
    precision), for `controller` (default: the paper's with σ = 500)."""
    setup = experiments.paper_setup(experiments.DURATION, dtype, _controller(controller, dtype), backend=backend)
    n_ticks = setup.reference.n_ticks
    if (TIMED_CHUNKS + 1) * ticks > n_ticks:
        raise ValueError(f"ticks must be <= {n_ticks // (TIMED_CHUNKS + 1)} for a {experiments.DURATION:g} s reference")
    inputs, lowered = {}, {}
    for n in sizes:
        program, args, ticks0, mesh = _chunk_inputs(setup, n, ticks)
        inputs[n] = (mesh, (program.plant, *args))
        lowered[n] = program.lower(*args, ticks0)
    compiled = _compile_all(lowered, parallel)
    rows = []
    for n in sizes:
        mesh, (pl, g, sc, ref, loops) = inputs[n]
        run, t_compile = compiled[n]
        def chunk(k, lp, run=run, pl=pl, g=g, sc=sc, ref=ref, mesh=mesh):
            return run(pl, g, sc, ref, lp,
                       devices.replicate(np.arange(k * ticks, (k + 1) * ticks, dtype=np.int32), mesh))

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
        rows.append({"dtype": dtype, "batch": n, "ticks": ticks, "backend": backend, "seconds_per_chunk": t,
                     "physics_steps_per_s": steps / t,
                     "scenario_seconds_per_s": n * ticks * setup.config.controller.dt / t,
                     "scenarios_per_s": n / (t * n_ticks / ticks),
                     "matmul_precision": precision.lowered_precision(lowered[n]),
                     "compile_s": t_compile, "program_bytes": _memory(run), "peak_bytes": _peak_bytes(),
                     "diverged_share": float(np.mean(np.asarray(devices.gather(loops.diverged))[:n]))})
        print(f"  {dtype} {backend} batch {n}: {steps / t:,.0f} steps/s (compile {t_compile:.0f} s)", file=sys.stderr,
              flush=True)
    return rows


def gradient_worker(batch: int, grad_ticks: int, mode: str, lock: str | None = None,
                    controller: controllers.Controller | None = None) -> dict:
    """The tuner's gradient (`coopjax.tuning.Engine`: the objective over `batch` sampled
    people and `grad_ticks` ticks w.r.t. the 12 tied gain coordinates at σ = 500, in
    `mode`) against the forward value of the same rollout (float32 process).

    Each program is first called over one chunk (its compile, plus one chunk of work:
    ``compile_s`` = that call minus a chunk's share of the timed call), then timed once
    over the whole horizon.  The process's allocator peak after each timed call is that
    mode's device memory (each mode runs in its own process)."""
    controller = _controller(controller, "float32")
    setup = experiments.paper_setup(experiments.DURATION, "float32", controller)
    dt = setup.config.controller.dt
    space = tuning.GainSpace(controller.gains, dt, tie=True, law=controller.law)
    engine = tuning.Engine(setup, space, Objective(), mode=mode)
    ticks = min(grad_ticks, setup.reference.n_ticks)
    chunk = min(engine.chunk_ticks, ticks)
    people = montecarlo.sample_scenarios(0, batch, dtype=setup.dtype)
    theta = space.initial()
    out = {"mode": mode, "batch": batch, "ticks": ticks, "simulated_s": ticks * dt,
           "dtype": setup.dtype.name, "chunk_ticks": chunk, "tuned_numbers": space.size,
           "ls_iterations": int(setup.plant.model.opt.ls_iterations)}
    for key, grad in (("forward", False), ("gradient", True)):
        t0 = time.perf_counter()
        engine.value_and_grad(theta, people, chunk, grad=grad)
        first = time.perf_counter() - t0
        with _timing_lock(lock):
            t0 = time.perf_counter()
            res = engine.value_and_grad(theta, people, ticks, grad=grad)
            seconds = time.perf_counter() - t0
        out[key] = {"seconds": seconds, "compile_s": max(first - seconds * chunk / ticks, 0.0),
                    "peak_bytes": _peak_bytes()}
        print(f"  {mode} {key}: {seconds:.2f} s (compile about {out[key]['compile_s']:.0f} s)", file=sys.stderr,
              flush=True)
    out |= {"loss": res.loss, "grad_norm": res.grad_norm, "diverged_share": float(res.diverged.mean()),
            "gradient_finite": bool(all(np.all(np.isfinite(g)) for g in jax.tree_util.tree_leaves(res.grad))),
            "ratio": out["gradient"]["seconds"] / out["forward"]["seconds"]}
    return out


def compile_profile(batch: int, ticks: int, dtype: str, controller: controllers.Controller | None = None) -> dict:
    """The forward chunk program (`batch.chunk_program`) of `batch` people and `ticks`
    ticks: its StableHLO size, its lowering and compile times (run with the persistent
    cache off, so the compile is cold) and one timed chunk, under this process's
    ``XLA_FLAGS``."""
    setup = experiments.paper_setup(experiments.DURATION, dtype, _controller(controller, dtype))
    program, args, span, _ = _chunk_inputs(setup, batch, ticks)
    t0 = time.perf_counter()
    lowered = program.lower(*args, span)
    t_lower = time.perf_counter() - t0
    text = lowered.as_text()
    t0 = time.perf_counter()
    run = lowered.compile()
    t_compile = time.perf_counter() - t0
    jax.block_until_ready(run(program.plant, *args, span))
    t0 = time.perf_counter()
    jax.block_until_ready(run(program.plant, *args, span))
    seconds = time.perf_counter() - t0
    return {"batch": batch, "ticks": ticks, "dtype": dtype, "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "hlo_chars": len(text), "hlo_lines": text.count("\n"), "lower_s": t_lower, "compile_s": t_compile,
            "seconds_per_chunk": seconds,
            "physics_steps_per_s": batch * ticks * setup.config.substeps / seconds}


def baseline_rate(scenarios: int, ticks: int, seed: int = 0, controller: controllers.Controller | None = None) -> dict:
    """Physics steps per second of the MuJoCo C + NumPy loop (`coopjax.baseline`) on one
    CPU core, over `scenarios` sampled people (the bench's first ones) for `ticks` ticks
    each.  The NumPy controller has the paper's law (10) only: a `controller` with another law
    is refused (pass baseline scenarios 0)."""
    if scenarios < 1 or ticks < 1:
        raise ValueError(f"baseline scenarios and ticks must be >= 1, got {scenarios} and {ticks}")
    if controller is not None and controller.law != "sigma":
        raise ValueError(f"the MuJoCo C + NumPy baseline runs the adaptive law 'sigma' only, not {controller.law!r}: "
                         "pass --baseline-scenarios 0 with --law")
    # the process's precision; NumPy computes in float64
    controller = _controller(controller, coopjax.batch.float_dtype(None))
    setup = experiments.paper_setup(experiments.DURATION, controller=controller)
    gains = setup.gains
    people = montecarlo.sample_scenarios(seed, scenarios, dtype=setup.dtype)
    loop = baseline.CLoop(setup.config, effort_scale=controller.effort_scale)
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
    return {"scenarios": scenarios, "ticks": ticks, "backend": "mujoco-c", "physics_steps": steps, "seconds": seconds,
            "physics_steps_per_s": steps / seconds,
            "scenario_seconds_per_s": steps * float(loop.model.opt.timestep) / seconds,
            "scenarios_per_s": steps / seconds / (setup.reference.n_ticks * setup.config.substeps),
            "one_core": pinned}


def plant_speed(steps: int = 1000, repeat: int = 3, timestep: float = scene.DEFAULT_TIMESTEP, dtype=None) -> dict:
    """`coopjax plant`: physics steps per second of the bare MJX plant (batch 1, jitted
    `plant.simulate` of `steps` steps, best of `repeat` runs after its compile) against
    MuJoCo C `mj_step` on one core, on the same scene and timestep."""
    if steps < 1 or repeat < 1:
        raise ValueError(f"--steps and --repeat must be >= 1, got {steps} and {repeat}")
    if not (np.isfinite(timestep) and timestep > 0):
        raise ValueError(f"timestep (--timestep) must be a positive number of seconds, got {timestep}")
    dtype = coopjax.batch.float_dtype(dtype)
    pl = plant.make_plant(timestep=timestep)
    s0 = plant.initial_state(pl)
    cmd = plant.initial_human_command(pl)
    tau = jnp.zeros(len(pl.robot_dofs), dtype=dtype)
    run = precision.jit(lambda pl, s: plant.simulate(pl, s, tau, cmd, True, steps))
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
    return {"machine": devices.machine_description(), "n_arms": idx.n_arms, "nq": model.nq, "nv": model.nv,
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
        if task.get("xla_flags"):
            env = env | {"XLA_FLAGS": f"{env.get('XLA_FLAGS', '')} {task['xla_flags']}".strip()}
        proc = subprocess.run([sys.executable, "-m", "coopjax.bench", str(spec), str(result), str(os.getpid())],
                              env=env)
        if proc.returncode != 0 or not result.exists():
            raise RuntimeError(f"bench worker {task['task']} ({task.get('dtype')}) failed with exit code "
                               f"{proc.returncode}")
        return json.loads(result.read_text())


def run(sizes=(1, 32, 1024, 8192, 32768), dtypes=("float32", "float64"), ticks: int = 100, grad_batch: int = 4096,
        grad_ticks: int = experiments.DURATION_TICKS, grad_modes=("reverse", "forward"),
        forward_mode_ticks: int | None = None, baseline_scenarios: int = 4, baseline_ticks: int = 500,
        parallel_compiles: int = 4, compile_flags=(), compile_batch: int = 4096, out: Path | None = None,
        controller: controllers.Controller | None = None, backends=("jax",)) -> dict:
    """The whole benchmark (see the module docstring); returns the report.

    backends: the physics backends of the throughput rows (`coopjax.backends`), each
    precision of each in its own process; the gradient rows are the JAX backend's (Warp
    gives no derivatives).  The report
    is saved to `out` as each worker finishes; a failed worker is named after the others
    have finished and been saved.

    grad_modes: the tuner's gradient modes to time (`tuning.MODES`), each in its own
    process; the report's "gradients" lists one row each.  forward_mode_ticks: the
    horizon of the forward-mode rows (default
    `grad_ticks`; its cost grows with the 12 tangents it carries).  compile_flags: for each
    entry (an ``XLA_FLAGS`` string, "" for the defaults) one cold-compile profile
    (`compile_profile`) of the float32 chunk program at `compile_batch`, run after the
    rest, two at a time."""
    controller = _controller(controller, coopjax.batch.float_dtype(None))
    if baseline_scenarios and controller.law != "sigma":
        raise ValueError(f"the MuJoCo C + NumPy baseline runs the adaptive law 'sigma' only, not {controller.law!r}: "
                         "pass --baseline-scenarios 0 with --law")
    for d in dtypes:
        if d not in ("float32", "float64"):
            raise ValueError(f"dtypes must be float32 and/or float64, got {d!r}")
    if not backends:
        raise ValueError(f"backends (--backends) must name at least one of {list(coopjax.backends.BACKENDS)}")
    for b in backends:
        coopjax.backends.check_backend(b, "--backends")
    if any(n < 1 for n in sizes):
        raise ValueError(f"batch sizes must be >= 1, got {sizes}")
    unknown = [m for m in grad_modes if m not in tuning.MODES]
    if unknown:
        raise ValueError(f"grad_modes (--grad-modes) must be among {tuning.MODES}, got {unknown}")
    if grad_batch < 0 or grad_ticks < 1 or (forward_mode_ticks is not None and forward_mode_ticks < 1):
        raise ValueError(f"grad_batch must be >= 0 and the gradient ticks >= 1, got {grad_batch}, {grad_ticks}, "
                         f"{forward_mode_ticks}")
    counts = {"ticks (--ticks)": (ticks, 1), "parallel_compiles (--parallel-compiles)": (parallel_compiles, 1),
              "compile_batch (--compile-batch)": (compile_batch, 1),
              "baseline_scenarios (--baseline-scenarios)": (baseline_scenarios, 0),
              "baseline_ticks (--baseline-ticks)": (baseline_ticks, 1)}
    for name, (value, low) in counts.items():
        if not (is_integer(value) and value >= low):
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    if out is not None:
        outputs.output_file(out)  # refused now, not after the run
    report = {"device": _device_info(), "throughput": [], "sizes": list(sizes), "date": time.strftime("%Y-%m-%d"),
              "matmul_precision": precision.MATMUL_PRECISION,
              **controller.to_json()}
    with tempfile.TemporaryDirectory() as tmp:
        common = {"parallel": parallel_compiles, "cache": os.environ.get("COOPJAX_JAX_CACHE"),
                  "lock": str(Path(tmp) / "timing.lock"), "controller": controller.portable()}
        tasks = {f"{d}|{b}": {"task": "forward", "dtype": d, "backend": b, "sizes": list(sizes), "ticks": ticks,
                              **common}
                 for b in backends for d in (dtypes if sizes else ())}
        for m in (grad_modes if grad_batch else ()):
            horizon = forward_mode_ticks if (m == "forward" and forward_mode_ticks) else grad_ticks
            tasks[f"gradient_{m}"] = {"task": "gradient", "dtype": "float32", "batch": grad_batch, "ticks": horizon,
                                      "mode": m, **common}
        env = os.environ.copy()
        if len(tasks) > 1:  # several processes share one accelerator: allocate on demand
            env.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
        rows = {}

        def file(key, task, result):
            if task["task"] == "gradient":  # in the order asked for, whichever finishes first
                rows_g = report.setdefault("gradients", [])
                rows_g.append(result)
                rows_g.sort(key=lambda r: grad_modes.index(r["mode"]))
            elif task["task"] == "compile":
                report.setdefault("compile", []).append(result)
            else:
                rows[key] = result
                report["throughput"] = [r for b in backends for d in dtypes if f"{d}|{b}" in rows
                                        for r in rows[f"{d}|{b}"]]
            _save(report, out)
        failures = _run_tasks(tasks, env, file)
        if compile_flags:
            profiles = {f"compile_{i}": {"task": "compile", "dtype": "float32", "batch": compile_batch,
                                         "ticks": ticks, "xla_flags": flags, "controller": common["controller"]}
                        for i, flags in enumerate(compile_flags)}
            failures += _run_tasks(profiles, env, file, parallel=2)
    if failures:
        saved = out is not None and Path(out).exists()
        raise RuntimeError("; ".join(failures) + (f" (the other results are in {out})" if saved else ""))
    if baseline_scenarios:
        base = baseline_rate(baseline_scenarios, baseline_ticks, controller=controller)
        report["baseline"] = base
        for row in report["throughput"]:
            row["ratio_to_baseline"] = row["physics_steps_per_s"] / base["physics_steps_per_s"]
    _save(report, out)
    return report


def _run_tasks(tasks: dict, env: dict, file, parallel: int | None = None) -> list[str]:
    """Run bench worker processes side by side (`parallel` at a time; default all),
    handing each result to ``file(key, task, result)`` as it arrives; returns the
    failures' messages."""
    failures = []
    with concurrent.futures.ThreadPoolExecutor(max_workers=parallel or max(1, len(tasks))) as pool:
        futures = {pool.submit(_worker_process, task, env): key for key, task in tasks.items()}
        for done in concurrent.futures.as_completed(futures):
            key = futures[done]
            try:
                file(key, tasks[key], done.result())
            except RuntimeError as err:
                if tasks[key]["task"] == "compile":  # e.g. a flag this XLA does not know: a row, not a failure
                    file(key, tasks[key], {"xla_flags": tasks[key]["xla_flags"], "error": str(err)})
                else:
                    failures.append(str(err))
    return failures


def _save(report: dict, out: Path | None) -> None:
    if out is not None:
        outputs.write_json(out, report)


def _mb(b) -> str:
    return "n/a" if b is None else f"{b / 2**20:,.0f}"


def format_report(report: dict) -> str:
    """The report as text: the device, the throughput table, the gradient line, the
    baseline."""
    dev = report["device"]
    controller = (f"controller: allocation {report['allocation']}, law {report['law']}, effort limits "
                  f"x{report['effort_scale']:g}" if "allocation" in report else "controller: the paper's")
    lines = [f"device: {dev['machine']} ({dev['device_count']} device(s) in the batch mesh)", controller, "",
             f"| backend | dtype | batch | physics steps/s | scenario-seconds/s | {experiments.DURATION:g} s scenarios/s | "
             "x MuJoCo C + NumPy | compile (s) | program memory (MiB) | peak device memory (MiB) |",
             "|" + " --- |" * 10]
    for r in report["throughput"]:
        ratio = r.get("ratio_to_baseline")
        lines.append(f"| {r.get('backend', 'jax')} | {r['dtype']} | {r['batch']} | {r['physics_steps_per_s']:,.0f} | "
                     f"{r.get('scenario_seconds_per_s', float('nan')):,.1f} | {r['scenarios_per_s']:,.2f} | "
                     f"{'n/a' if ratio is None else f'{ratio:,.1f}'} | {r['compile_s']:.0f} | "
                     f"{_mb(r['program_bytes'])} | {_mb(r['peak_bytes'])} |")
    if report.get("gradients"):
        g0 = report["gradients"][0]
        lines += ["", f"the tuner's gradient w.r.t. the {g0['tuned_numbers']} tied gain coordinates against the "
                      f"forward value of the same rollout, {g0['dtype']}:", "",
                  "| mode | line-search iterations | batch x ticks | gradient (s) | forward (s) | "
                  "ratio | compile gradient / forward (s) | peak device memory (MiB) | gradient finite |",
                  "|" + " --- |" * 9]
        for g in report["gradients"]:
            grad = g["gradient"]
            lines.append(f"| {g['mode']} | {g['ls_iterations']} | "
                         f"{g['batch']} x {g['ticks']} | {grad['seconds']:.2f} | {g['forward']['seconds']:.2f} | "
                         f"{g['ratio']:.2f} | {grad['compile_s']:.0f} / {g['forward']['compile_s']:.0f} | "
                         f"{_mb(grad['peak_bytes'])} | {g['gradient_finite']} |")
    if report.get("compile"):
        lines += ["", "cold compile of the float32 forward chunk program:", "",
                  "| XLA_FLAGS | batch x ticks | StableHLO lines | lower (s) | compile (s) | physics steps/s |",
                  "|" + " --- |" * 6]
        for c in report["compile"]:
            flags = c["xla_flags"] or "(defaults)"
            if "error" in c:
                lines.append(f"| {flags} | failed: {c['error']} | | | | |")
            else:
                lines.append(f"| {flags} | {c['batch']} x {c['ticks']} | {c['hlo_lines']:,} | {c['lower_s']:.1f} | "
                             f"{c['compile_s']:.1f} | {c['physics_steps_per_s']:,.0f} |")
    ref = report.get("baseline")
    if ref:
        lines += ["", f"baseline: MuJoCo C mj_step + NumPy controller, {ref['scenarios']} scenarios x {ref['ticks']} "
                      f"ticks on {'one pinned' if ref['one_core'] else 'one'} CPU core: "
                      f"{ref['physics_steps_per_s']:,.0f} physics steps/s, "
                      f"{ref.get('scenario_seconds_per_s', float('nan')):.2f} scenario-seconds/s "
                      f"({ref['scenarios_per_s']:.3f} scenarios/s)"]
    return "\n".join(lines)


def _main(spec_path: str, result_path: str, parent_pid: str) -> None:
    watch_parent(int(parent_pid))  # a killed bench leaves no worker computing
    task = json.loads(Path(spec_path).read_text())
    jax.config.update("jax_enable_x64", task.get("dtype") == "float64")
    if task.get("cache"):
        jax.config.update("jax_compilation_cache_dir", task["cache"])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    controller = controllers.from_portable(task["controller"], task["dtype"]) if "controller" in task else None
    if task["task"] == "forward":
        result = forward_worker(task["dtype"], task["sizes"], task["ticks"], task["parallel"], lock=task.get("lock"),
                                controller=controller, backend=task.get("backend", "jax"))
    elif task["task"] == "gradient":
        result = gradient_worker(task["batch"], task["ticks"], task["mode"], lock=task.get("lock"),
                                 controller=controller)
    elif task["task"] == "compile":
        result = compile_profile(task["batch"], task["ticks"], task["dtype"], controller=controller)
    else:
        raise ValueError(f"unknown bench task {task['task']!r}")
    Path(result_path).write_text(json.dumps(result))


if __name__ == "__main__":
    _main(sys.argv[1], sys.argv[2], sys.argv[3])
