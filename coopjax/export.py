"""The controller tick as a program for a real-time loop (``docs/deploy.md``).

`export_tick` serialises one tick of `coopjax.controller.controller_tick` (spec §10: the
estimate (5), the virtual control (9), the allocation (12)-(14) and the adaptive laws (10))
with `jax.export`: float64, one scenario (batch 1), for the CPU.  It writes a folder:

    manifest.json    the format, the versions, the settings (allocation, adaptive law, with or
                     without adaptation, effort scale), the control period, the sizes, the
                     flat layout of the program's parameters, inputs and outputs (each field's
                     group, name, shape and slice), what each measurement is (frame, unit),
                     and the sha256 of the three files below
    tick.jax         the serialised program: (parameters (P,), inputs (I,)) -> outputs (O,)
    gains.json       the gains (`coopjax.gains` file format)
    constants.json   what the tick knows of the load, the grasp, the person's priors
                     (`ControllerModel`) and the arms' effort limits τ_max

`coopjax.deploy.load` reads it back with jax and numpy only.  The gains and constants are
inputs of the program, not constants folded into it, so the tick computes exactly what the
library's tick computes (tested to 1e-12) and the hashes guard what it runs with.
"""

from __future__ import annotations

import dataclasses
import errno
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from coopjax import controller
from coopjax import controllers
from coopjax import deploy
import coopjax.gains
from coopjax import laws
from coopjax import outputs
from coopjax import precision

#: What each measurement is, for the manifest and the user who wires the arms to it
#: (spec §10; world frame {I}: z up, the frame of the arms' bases and the motion capture).
MEASUREMENT_DOCS = {
    "gamma_dot": "(N,) joint rates γ̇ of all arms, arm after arm, in the joint order of robot_jacobian (rad/s)",
    "robot_inertia": "(N, N) joint-space inertia B_R of the arms (kg m^2), blockdiag over arms",
    "robot_bias": "(N,) b_R = C_R γ̇ + g_R, Coriolis, centrifugal and gravity torques (N m)",
    "ee_pos": "(n, 3) grasp points p_i (the arms' tool points), world frame (m)",
    "robot_jacobian": "(6n, N) J_R = blockdiag(J_i); rows of arm i: [linear velocity of p_i; angular velocity], "
                      "world frame",
    "robot_bias_acceleration": "(6n,) J̇_R γ̇, the bias acceleration of each grasp point, world frame (m/s^2, rad/s^2)",
    "load_pos": "(3,) s, the load frame's origin (its centre of mass), world frame (m)",
    "load_rpy": "(3,) Θ = (φ, θ, ψ), the load's roll-pitch-yaw, R = Rz(ψ) Ry(θ) Rx(φ) (rad)",
    "load_vel": "(3,) ṡ, world frame (m/s)",
    "load_ang_vel": "(3,) ω, the load's angular velocity, world frame (rad/s)",
    "human_delta": "(7,) δ = η - μ, the person's joint deflections, link angle minus motor angle (rad)",
    "human_jacobian": "(6, 7) J_H, the person's hand Jacobian at the link angles, world frame",
}
REFERENCE_DOCS = {
    "x": "(S,) x_r = [s_r; Θ_r; p_r1; ...; p_rn], the load pose and grasp points (m, rad)",
    "x_dot": "(S,) ẋ_r (the attitude entries are RPY rates Θ̇_r, not ω_r)",
    "x_ddot": "(S,) ẍ_r",
}


def _shapes(tree) -> dict[str, tuple[int, ...]]:
    return {f.name: tuple(np.shape(getattr(tree, f.name))) for f in dataclasses.fields(tree)}


def canonical_gains(gains: coopjax.gains.Gains, n_arms: int) -> coopjax.gains.Gains:
    """`gains` with every field at its full shape: Γ1-Γ3 (S,), Γ_d and Γ_K (7,), the schedule
    (15, B), the rest ()."""
    s = 6 + 3 * n_arms
    shapes = {"gamma1": (s,), "gamma2": (s,), "gamma3": (s,), "gamma_d": (coopjax.gains.N_HUMAN_JOINTS,),
              "gamma_k": (coopjax.gains.N_HUMAN_JOINTS,), "schedule": np.shape(gains.schedule)}
    return coopjax.gains.Gains(**{f: np.broadcast_to(np.asarray(getattr(gains, f), np.float64),
                                                     shapes.get(f, ())).copy()
                                  for f in coopjax.gains.FIELDS},
                               law={k: np.asarray(v, np.float64) for k, v in sorted(gains.law.items())})


def _gain_shapes(gains: coopjax.gains.Gains) -> dict[str, tuple[int, ...]]:
    """The gains' fields as the parameters' "gains" group lays them out: the paper's, the
    schedule, then the law's numbers by name."""
    return {f: tuple(np.shape(getattr(gains, f))) for f in coopjax.gains.FIELDS} | {k: () for k in gains.law}


def _gains_from_group(values: dict) -> coopjax.gains.Gains:
    return coopjax.gains.Gains(**{f: values[f] for f in coopjax.gains.FIELDS},
                               law={k: v for k, v in values.items() if k not in coopjax.gains.FIELDS})


@dataclasses.dataclass(frozen=True)
class TickProgram:
    """The flat program of one tick and its layout (what `export_tick` serialises)."""

    function: object
    parameters: tuple[deploy.Field, ...]
    inputs: tuple[deploy.Field, ...]
    outputs: tuple[deploy.Field, ...]
    parameter_vector: np.ndarray

    def arguments(self) -> tuple[jax.ShapeDtypeStruct, jax.ShapeDtypeStruct]:
        """The program's two arguments, (parameters (P,), inputs (I,)), as float64 shapes."""
        return (jax.ShapeDtypeStruct((deploy.layout_size(self.parameters),), jnp.float64),
                jax.ShapeDtypeStruct((deploy.layout_size(self.inputs),), jnp.float64))


def tick_program(config: controller.ControllerConfig, model: controller.ControllerModel, gains: coopjax.gains.Gains,
                 torque_limit, adaptive: bool = True) -> TickProgram:
    """The tick as f(parameters (P,), inputs (I,)) -> outputs (O,) on flat float64 vectors.

    parameters: the gains (`Gains` fields) and the constants (`ControllerModel` fields and
    torque_limit (N,) τ_max).  inputs: `Measurements`, `References`, `ControllerState`.
    outputs: τ (N,), the next `ControllerState`, the `Diagnostics` (flags as 0.0 / 1.0)."""
    model = controller.validate_model(jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), model))
    gains = canonical_gains(laws.get(config.law).complete(coopjax.gains.validate(gains, model.n_arms, dt=config.dt)),
                            model.n_arms)
    limit = np.asarray(torque_limit, np.float64).reshape(-1)
    constants = {**_shapes(model), "torque_limit": limit.shape}
    parameters = deploy.make_layout({"gains": _gain_shapes(gains), "constants": constants})
    n_joints = limit.shape[0]
    s = 6 + 3 * model.n_arms
    meas_shapes = {"gamma_dot": (n_joints,), "robot_inertia": (n_joints, n_joints), "robot_bias": (n_joints,),
                   "ee_pos": (model.n_arms, 3), "robot_jacobian": (6 * model.n_arms, n_joints),
                   "robot_bias_acceleration": (6 * model.n_arms,), "load_pos": (3,), "load_rpy": (3,),
                   "load_vel": (3,), "load_ang_vel": (3,), "human_delta": (coopjax.gains.N_HUMAN_JOINTS,),
                   "human_jacobian": (6, coopjax.gains.N_HUMAN_JOINTS)}
    state = controller.initial_state(model, config.law)
    inputs = deploy.make_layout({"measurements": meas_shapes, "references": {k: (s,) for k in ("x", "x_dot", "x_ddot")},
                                 "state": _shapes(state)})
    gain_values = {f: getattr(gains, f) for f in coopjax.gains.FIELDS} | gains.law
    vector = np.concatenate([np.ravel(gain_values[f.name]) if f.group == "gains" else
                             np.ravel(limit if f.name == "torque_limit" else getattr(model, f.name))
                             for f in parameters])

    def unpack(p, x):
        pp, xx = deploy.unflatten(p, parameters), deploy.unflatten(x, inputs)
        const = dict(pp["constants"])
        lim = const.pop("torque_limit")
        return (_gains_from_group(pp["gains"]), controller.ControllerModel(**const), lim,
                controller.ControllerState(**xx["state"]), controller.Measurements(**xx["measurements"]),
                controller.References(**xx["references"]))

    def library_tick(p, x):
        g, md, lim, st, meas, ref = unpack(p, x)
        return controller.controller_tick(config, md, g, st, meas, ref, adaptive, torque_limit=lim)

    def tick(p, x):
        tau, new, diag = library_tick(p, x)
        parts = [tau] + [getattr(new, f.name).reshape(-1) for f in dataclasses.fields(new)]
        parts += [jnp.asarray(getattr(diag, f.name), tau.dtype).reshape(-1) for f in dataclasses.fields(diag)]
        return jnp.concatenate(parts)

    x0 = jax.ShapeDtypeStruct((deploy.layout_size(inputs),), jnp.float64)
    p0 = jax.ShapeDtypeStruct((deploy.layout_size(parameters),), jnp.float64)
    _, new_s, diag_s = jax.eval_shape(library_tick, p0, x0)
    diag_shapes = {f.name: getattr(diag_s, f.name).shape for f in dataclasses.fields(diag_s)}
    flags = frozenset(("diagnostics", f.name) for f in dataclasses.fields(diag_s)
                      if getattr(diag_s, f.name).dtype == jnp.bool_)
    outs = deploy.make_layout({"torque": {"torque": (n_joints,)}, "state": _shapes(new_s), "diagnostics": diag_shapes},
                              flags)
    return TickProgram(function=tick, parameters=parameters, inputs=inputs, outputs=outs, parameter_vector=vector)


def claim_export_folder(out_dir, force: bool = False, flag: str = "--out") -> Path:
    """Check that `out_dir` may receive an export, before any work: a new or empty folder, or
    (with `force`) an earlier export.  Another command's run folder, files of something else,
    and an export without `force` are refused, naming them; nothing is created."""
    folder = Path(out_dir)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{flag} {folder} is a file, not a folder: name a folder")
    manifest = outputs.read_manifest(folder)
    if manifest is not None and manifest.get("format") == deploy.FORMAT:
        if not force:
            raise ValueError(f"{flag} {folder} holds an export already (made {manifest.get('created')}): pass "
                             "--force to replace it, or name another folder")
    else:  # another command's run, or files of something else (exports write no "command")
        outputs.refuse_foreign(folder, manifest, "coopjax export", flag)
    outputs.output_dir(folder.parent if str(folder.parent) else Path("."), flag=f"{flag} {folder}: its folder")
    return folder


def _replace_folder(new: Path, folder: Path) -> None:
    """Put the finished folder `new` (a sibling) in the place of `folder`: a rename where there
    is none; else an atomic exchange (Linux renameat2 RENAME_EXCHANGE) and the old one removed,
    or, where the exchange is not offered, two renames (the old folder kept beside until the
    second is done)."""
    if not folder.exists():
        os.rename(new, folder)
        return
    if _exchange(new, folder):
        shutil.rmtree(new)
        return
    old = folder.with_name(f".{folder.name}{outputs.TEMPORARY}old")
    shutil.rmtree(old, ignore_errors=True)
    os.rename(folder, old)
    os.rename(new, folder)
    shutil.rmtree(old)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 with RENAME_EXCHANGE); False where not offered."""
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except AttributeError:
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def export_controller(out_dir, resolved: controllers.Controller, adaptive: bool = True, force: bool = False,
                      key: bytes | None = None) -> Path:
    """`export_tick` of a `controllers.Controller`: its gains and configuration, the scene's
    effort limits times its effort scale, and the manifest's settings recording the effort
    scale and the gain set's source."""
    from coopjax import scene

    limit = scene.load_scene()[1].robot_torque_limit * resolved.effort_scale
    return export_tick(out_dir, resolved.gains, resolved.config, torque_limit=limit, adaptive=adaptive,
                       settings={"effort_scale": resolved.effort_scale, "gains_source": resolved.source},
                       force=force, key=key)


def export_tick(out_dir, gains: coopjax.gains.Gains, config: controller.ControllerConfig | None = None,
                model: controller.ControllerModel | None = None, torque_limit=None, adaptive: bool = True,
                settings: dict | None = None, force: bool = False, key: bytes | None = None) -> Path:
    """Write the export folder of one tick (module docstring) into `out_dir` and return it.
    The folder must be new or empty, or hold an earlier export and `force` be given
    (`claim_export_folder`); the export is written into a sibling folder and renamed into
    place when whole, so a kill leaves the earlier export (or none), never a mixture.

    config: the tick's static settings (default `ControllerConfig()`: 100 Hz, the paper's
    allocation and law).  model: what the tick knows of the load and grasp (default
    `paper_model()`).  torque_limit: (N,) the arms' effort limits τ_max (N m) (default: the
    scene's).  adaptive: False exports the tick without adaptation (d̂, K̂ kept).  settings:
    more entries for the manifest's settings (e.g. the effort scale).  key: the lab's signing
    key (`deploy.read_key`): the export is signed (`deploy.SIGNATURE`), and a `deploy.load`
    given the key refuses it once anything in it changes."""
    if jax.dtypes.canonicalize_dtype(np.float64) != np.float64:
        raise RuntimeError("exporting the tick needs float64: call coopjax.configure('float64') first")
    if Path(out_dir).is_symlink():  # a link to an export: replace the folder it names, keep the link
        out_dir = Path(os.path.realpath(out_dir))
    with outputs.writer_lock(out_dir):  # one writer at a time: a second export is refused, not mixed in
        target = claim_export_folder(out_dir, force)
        config = config or controller.ControllerConfig()
        model = model or controller.paper_model()
        if torque_limit is None:
            from coopjax import scene

            torque_limit = scene.load_scene()[1].robot_torque_limit
        program = tick_program(config, model, gains, torque_limit, adaptive)
        fixes = _fixes(config, model, torque_limit, adaptive, program, settings)
        program.function.__name__ = deploy.program_name(deploy.program_fixes(fixes))  # the program says what it fixes
        from jax import export

        exported = export.export(precision.jit(program.function), platforms=("cpu",))(*program.arguments())

        for stale in target.parent.glob(f".{target.name}{outputs.TEMPORARY}*"):  # what a killed export left
            shutil.rmtree(stale, ignore_errors=True)
        serialized = exported.serialize()
        try:
            folder = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}{outputs.TEMPORARY}"))
        except OSError as err:
            if outputs.is_no_space(err):
                raise outputs.no_space(err, target.parent, len(serialized)) from None
            raise
        try:
            manifest = _write_folder(folder, serialized, exported, program, config, fixes)
            if key is not None:
                outputs.write_json(folder / deploy.SIGNATURE, deploy.signature(manifest, key))
        except BaseException as err:
            shutil.rmtree(folder, ignore_errors=True)  # no half-written sibling is left
            if isinstance(err, outputs.NoSpace):
                raise outputs.no_space(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), target.parent,
                                       len(serialized) + 2**16) from None
            raise
        if not force and target.exists() and any(target.iterdir()):  # the claim, checked again at the swap
            shutil.rmtree(folder, ignore_errors=True)
            raise ValueError(f"--out {target}: another export was written there while this one ran; this one is "
                             "not kept (pass --force to replace it, or name another folder)")
        _replace_folder(folder, target)
        return target


def _fixes(config, model, torque_limit, adaptive, program, settings) -> dict:
    """The manifest's entries that the program fixes (`deploy.PROGRAM_FIXES`) and the settings."""
    n_arms = int(np.shape(model.grasp_points)[0])
    return {
        "period_s": config.dt,
        "sizes": {"n_arms": n_arms, "joints": int(np.size(torque_limit)), "S": 6 + 3 * n_arms,
                  "parameters": deploy.layout_size(program.parameters), "inputs": deploy.layout_size(program.inputs),
                  "outputs": deploy.layout_size(program.outputs)},
        "settings": {"allocation": config.allocation, "law": config.law, "adaptive": bool(adaptive),
                     "min_cos_pitch": config.min_cos_pitch, "min_singular_value": config.min_singular_value,
                     **(settings or {})},
        "parameters": deploy.layout_to_json(program.parameters),
        "inputs": deploy.layout_to_json(program.inputs),
        "outputs": deploy.layout_to_json(program.outputs),
    }


def _write_folder(folder: Path, serialized: bytes, exported, program, config, fixes: dict) -> dict:
    """The export's files and manifest, written into the temporary sibling `folder`; returns the manifest."""
    pars = deploy.unflatten(program.parameter_vector, program.parameters)
    outputs.atomic_write(folder / deploy.PROGRAM, lambda f: f.write(serialized), needs=len(serialized))
    outputs.write_json(folder / deploy.GAINS, {k: np.asarray(v).tolist() for k, v in pars["gains"].items()})
    outputs.write_json(folder / deploy.CONSTANTS, {k: np.asarray(v).tolist() for k, v in pars["constants"].items()})
    manifest = {
        "format": deploy.FORMAT,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "versions": {**outputs.versions(), "python": platform.python_version()},
        "platforms": list(exported.platforms),
        "calling_convention_version": exported.calling_convention_version,
        "dtype": "float64",
        "matmul_precision": precision.module_precision(exported.mlir_module()),
        "batch": 1,
        **fixes,
        "gains_sha256": deploy.sha256(folder / deploy.GAINS),
        "files": {name: deploy.sha256(folder / name) for name in (deploy.PROGRAM, deploy.GAINS, deploy.CONSTANTS)},
        "measurements": MEASUREMENT_DOCS,
        "references": REFERENCE_DOCS,
        "numbers": {n.name: {"low": n.low, "high": n.high if np.isfinite(n.high) else None, "low_open": n.low_open,
                             "high_open": n.high_open} for n in laws.get(config.law).numbers},
    }
    manifest = outputs.strict_json(manifest)
    manifest["digest"] = deploy.bundle_digest(manifest)
    outputs.write_json(folder / deploy.MANIFEST, manifest)
    os.chmod(folder, outputs.usual_mode(0o777))
    return manifest

