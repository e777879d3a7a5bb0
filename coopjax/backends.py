"""The physics backends that step the plant: MJX's JAX implementation or MJX-Warp.

``jax`` (the default) steps the scene with MJX's JAX implementation: float32 or float64,
differentiable, the backend of the gradient tuner.  ``warp`` steps it with MuJoCo Warp's
kernels, which MJX calls as a foreign function of the JAX program
(``mjx.put_model(..., impl="warp")``; ``pip install 'coopjax[warp]'`` brings warp-lang).
Warp runs on an NVIDIA GPU or on the CPU.  What it gives a JAX program:

* ``jax.vmap`` over people maps to Warp's worlds: MJX's Warp step is a ``custom_vmap``
  whose rule hands the whole batch to one call (nworld = batch), per-person model fields
  (the person's joint stiffness and damping) included.
* float32 only: MJX casts the Warp model to float32.  In a float64 run the controller, its
  measurements and the loop stay float64 and the plant's state is rounded to float32 at
  every physics step (`step_data`); docs/backends.md has what that costs in accuracy.
* no derivatives: neither ``jax.grad`` nor ``jax.jvp`` passes the foreign call, so the
  gradient tuner refuses the backend (CMA-ES needs only values and runs on it).

Only the physics step changes.  The controller's measurements (kinematics, Jacobians, the
joint-space inertia and bias) are computed from the measured state by MJX's JAX
implementation on either backend, as a real controller computes them from its own model.

The solver: the scene runs one Newton iteration (`coopjax.plant.make_plant`: reverse-mode
gradients need it of the JAX solver; with welds alone one Newton step solves the
constraint problem).  Warp prints a report whenever a step ends at its iteration limit
without passing its convergence test, which one iteration does from states whose welds are
far from holding (the model's qpos0).  One iteration is the scene's choice, so the step keeps
it and turns the report off (`SOLVER_ITERATIONS`); four iterations change the paper's cases
by float32 rounding only (docs/backends.md).
"""

from __future__ import annotations

import copy
import os

import jax
import jax.numpy as jnp
import mujoco

from coopjax._pytree import pytree_dataclass
from coopjax._xla import import_mjx

mjx = import_mjx()

#: The backends that can step the plant.
BACKENDS = ("jax", "warp")
#: Newton iterations of the Warp step: the scene's one (module docstring).
SOLVER_ITERATIONS = 1


#: What the command line's ``--backend`` defaults to: the fastest backend that fits the run (`resolve`).
AUTO = "auto"


def nvidia_gpu_present() -> bool:
    """Whether JAX runs on an NVIDIA GPU here (starts JAX's backends)."""
    return any(d.platform == "gpu" for d in jax.devices())


def resolve(requested: str, dtype, differentiable: bool = False, resumed: dict | None = None,
            flag: str = "--backend") -> str:
    """The backend a run steps its physics on.  ``auto`` (the command line's default): Warp
    for a float32 run that needs no derivatives where warp-lang is installed and an NVIDIA GPU
    is present (the fast path, docs/speed.md), else JAX; a resumed run (`resumed`: the
    settings of its manifest) keeps the backend it started with.  A named backend is checked
    (`check_backend`) and kept."""
    if requested != AUTO:
        return check_backend(requested, flag)
    if resumed is not None:
        return check_backend(resumed.get("backend", "jax"), flag)
    fast = (jnp.dtype(dtype) == jnp.float32 and not differentiable and warp_available() and nvidia_gpu_present())
    return "warp" if fast else "jax"


def run_settings(backend: str) -> dict:
    """What a run folder's settings record of its backend: nothing for the JAX backend (the
    settings of earlier versions, so their folders resume), else {"backend": backend}."""
    return {} if backend == "jax" else {"backend": backend}


def check_backend(backend, flag: str = "--backend") -> str:
    """`backend` if it names one of `BACKENDS`, else a ValueError naming the flag."""
    if backend not in BACKENDS:
        raise ValueError(f"backend ({flag}) must be one of {list(BACKENDS)}, got {backend!r}")
    if backend == "warp" and not warp_available():
        raise ValueError(f"backend ({flag}) warp needs the warp-lang package: pip install 'coopjax[warp]'")
    return backend


def warp_available() -> bool:
    """Whether warp-lang is installed (MJX vendors MuJoCo Warp itself)."""
    try:
        import warp  # noqa: F401
    except ImportError:
        return False
    return True


@pytree_dataclass
class WarpPhysics:
    """The scene as MJX-Warp holds it: model (float32, `mjx.Model` with impl warp) and data
    (an `mjx.Data` template of one world; vmap makes the worlds)."""

    model: mjx.Model
    data: mjx.Data


#: Environment variable naming the CUDA graph mode of MJX's Warp call (`put_warp`).
GRAPH_MODE_ENV = "COOPJAX_WARP_GRAPH_MODE"


def graph_mode(name: str | None = None):
    """The `warp.JaxCallableGraphMode` named `name` (default: ``$COOPJAX_WARP_GRAPH_MODE``),
    or None (MJX's default: a CUDA graph per call on a GPU) where neither names one."""
    import warp

    name = name or os.environ.get(GRAPH_MODE_ENV) or None
    if name is None:
        return None
    modes = [m.name for m in warp.JaxCallableGraphMode]
    if name not in modes:
        raise ValueError(f"the Warp graph mode ({GRAPH_MODE_ENV}) must be one of {modes}, got {name!r}")
    return warp.JaxCallableGraphMode[name]


def put_warp(model: mujoco.MjModel, device=None, iterations: int = SOLVER_ITERATIONS,
             warn_iterations: bool = False, graph: str | None = None) -> WarpPhysics:
    """`model` (with its final timestep and limits) for the Warp step on `device`.
    iterations: Newton iterations of its solver; warn_iterations: let Warp print when a
    step ends at that limit unconverged (off: with welds alone one iteration solves the
    step, module docstring); graph: the CUDA graph mode of the call (`graph_mode`)."""
    import mujoco.mjx.third_party.mujoco_warp as mjw
    import warp

    warp.config.log_level = warp.LOG_WARNING  # no line per kernel module built or loaded
    model = copy.deepcopy(model)  # the caller's MjModel keeps its solver settings
    model.opt.iterations = int(iterations)
    mx = mjx.put_model(model, impl="warp", device=device, graph_mode=graph_mode(graph))
    flags = int(mx.opt._impl.warn_overflow)
    if not warn_iterations:
        flags &= ~int(mjw.OverflowType.ITERATIONS)
    mx = mx.replace(opt=mx.opt.replace(_impl=mx.opt._impl.replace(warn_overflow=flags)))
    data = mjx.make_data(model, impl="warp", device=device)
    if data._impl.efc__J.ndim != 2:
        raise ValueError("the Warp backend reads the human wrench from a dense constraint Jacobian; "
                         f"this scene's is sparse (nv = {model.nv})")
    return WarpPhysics(model=mx, data=data)


def step_data(physics: WarpPhysics, qpos, qvel, qacc_warmstart, ctrl, eq_active) -> mjx.Data:
    """One Warp physics step from the state (qpos, qvel, warm start; any float dtype,
    rounded to float32) with the actuator inputs `ctrl` and the equalities `eq_active`.
    Returns Warp's float32 `mjx.Data` after the step."""
    d = physics.data
    f32 = d.qpos.dtype
    d = d.replace(qpos=qpos.astype(f32), qvel=qvel.astype(f32), qacc_warmstart=qacc_warmstart.astype(f32),
                  ctrl=ctrl.astype(f32), eq_active=eq_active)
    return mjx.step(physics.model, d)


def equality_generalized_force(d: mjx.Data, eq_id: int) -> jax.Array:
    """(nv,) J^T f of the constraint rows of equality `eq_id` in a Warp step's data: the rows
    whose type is an equality and whose id is `eq_id`, among the step's nefc rows (Warp
    orders the rows as its kernels emit them, so they are found by type and id).  float32."""
    impl = d._impl
    rows = jnp.arange(impl.efc__type.shape[-1])
    mine = ((impl.efc__type == int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)) & (impl.efc__id == eq_id)
            & (rows < jnp.reshape(impl.nefc, ())))
    return jnp.where(mine, impl.efc__force, 0.0) @ impl.efc__J
