"""The exported controller tick, loaded for a real-time loop (``docs/deploy.md``).

`coopjax.export` writes one control tick of the adaptive controller (equations (5), (9),
(10) and (12)-(14) in the order of spec §10) as a serialised `jax.export` program with its
gains and constants; this module loads it and calls it.  It needs only jax and numpy:
importing it imports neither mujoco nor mujoco-mjx, so it runs on the computer that drives
the arms.

    controller = coopjax.deploy.load("exported/")
    state = controller.initial_state()
    every period (controller.period, 10 ms):
        torque, state, diagnostics = controller(measurements, references, state)

measurements, references and state are mappings of field name to array (float64, one
scenario: no batch axis); their fields, shapes, frames and units are in the export's
manifest (``controller.fields``) and in ``docs/deploy.md``.  Every call checks that each
field is there with its shape and finite before the tick runs, naming the field that is
not.  The tick returns the joint torques τ (N,) to command, the next controller state and
the diagnostics (``ok`` False: the law could not run and τ is the static hold).

The program takes two flat float64 vectors, the parameters (gains, the load and grasp
constants, the effort limits) and the inputs (measurements, references, state), and
returns one (torque, next state, diagnostics); the manifest's layout names each field's
slice, so the program can be driven from any language that runs StableHLO.  `load` checks
the files against the manifest's hashes, the program's shapes against the layout and the
jax versions before it compiles anything.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

#: The layout of an export folder this module reads (`coopjax.export` writes it).
FORMAT = "coopjax-controller-tick/1"
MANIFEST = "manifest.json"
PROGRAM = "tick.jax"
GAINS = "gains.json"
CONSTANTS = "constants.json"
#: The groups of each flat vector, in order.
PARAMETER_GROUPS = ("gains", "constants")
INPUT_GROUPS = ("measurements", "references", "state")
OUTPUT_GROUPS = ("torque", "state", "diagnostics")


class ExportError(ValueError):
    """An export folder that is not the one its manifest describes (or not an export)."""


class Field(NamedTuple):
    """One entry of a flat vector: group, name, shape, [start, stop) and whether it is a flag."""

    group: str
    name: str
    shape: tuple[int, ...]
    start: int
    stop: int
    flag: bool = False


def make_layout(groups: Mapping[str, Mapping[str, tuple[int, ...]]], flags: frozenset = frozenset()) -> tuple[Field, ...]:
    """The fields of a flat vector: `groups` maps group -> field name -> shape, in order;
    `flags` names (group, name) pairs that hold booleans (0.0 or 1.0 in the vector)."""
    out, start = [], 0
    for group, fields in groups.items():
        for name, shape in fields.items():
            shape = tuple(int(s) for s in shape)
            stop = start + math.prod(shape)
            out.append(Field(group, name, shape, start, stop, (group, name) in flags))
            start = stop
    return tuple(out)


def layout_size(layout: tuple[Field, ...]) -> int:
    return layout[-1].stop if layout else 0


def unflatten(vector, layout: tuple[Field, ...]) -> dict[str, dict]:
    """group -> name -> the field's slice of `vector`, reshaped (NumPy or JAX arrays)."""
    out: dict[str, dict] = {}
    for f in layout:
        out.setdefault(f.group, {})[f.name] = vector[f.start:f.stop].reshape(f.shape)
    return out


def _layout_from_json(entries) -> tuple[Field, ...]:
    return tuple(Field(e["group"], e["name"], tuple(e["shape"]), int(e["start"]), int(e["stop"]), bool(e["flag"]))
                 for e in entries)


def layout_to_json(layout: tuple[Field, ...]) -> list[dict]:
    return [{"group": f.group, "name": f.name, "shape": list(f.shape), "start": f.start, "stop": f.stop,
             "flag": f.flag} for f in layout]


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _version_tuple(text: str) -> tuple[int, ...]:
    parts = []
    for p in str(text).split("."):
        digits = "".join(ch for ch in p if ch.isdigit())
        if not digits:
            break
        parts.append(int(digits))
    return tuple(parts)


class Tick(NamedTuple):
    """What one call returns: torque (N,) joint torques τ (N m) to command; state: the next
    controller state (pass it to the next call); diagnostics: name -> value (flags as bool)."""

    torque: np.ndarray
    state: dict
    diagnostics: dict


class Controller:
    """The loaded tick.  Call it as ``controller(measurements, references, state)``.

    manifest: the export's manifest.  period: the control period (s).  fields: group ->
    name -> shape of what a call takes and returns.  settings: the allocation, the adaptive
    law and the rest of what the tick was exported with.
    """

    def __init__(self, folder: Path, manifest: dict, layouts: dict[str, tuple[Field, ...]], exported,
                 parameters: np.ndarray):
        self.folder = folder
        self.manifest = manifest
        self.period = float(manifest["period_s"])
        self.settings = dict(manifest["settings"])
        self._inputs, self._outputs = layouts["inputs"], layouts["outputs"]
        self._input_size = layout_size(self._inputs)
        self._groups = {g: [f for f in self._inputs if f.group == g] for g in INPUT_GROUPS}
        self._flags = [f.name for f in self._outputs if f.flag]
        self._constants = unflatten(parameters, layouts["parameters"])["constants"]
        self._parameters = jax.device_put(parameters)
        self._call = jax.jit(exported.call)
        self._buffer = np.zeros(self._input_size)
        self._call(self._parameters, self._buffer).block_until_ready()  # compile now, not at the first tick

    @property
    def fields(self) -> dict[str, dict[str, tuple[int, ...]]]:
        out: dict[str, dict] = {}
        for f in self._inputs:
            out.setdefault(f"input {f.group}", {})[f.name] = f.shape
        for f in self._outputs:
            out.setdefault(f"output {f.group}", {})[f.name] = f.shape
        return out

    def initial_state(self) -> dict[str, np.ndarray]:
        """e_I = 0, d̂ = d_0, K̂ = K_0 (the constants' priors), ε = 0 (spec §7)."""
        shapes = {f.name: f.shape for f in self._groups["state"]}
        state = {name: np.zeros(shape) for name, shape in shapes.items()}
        state["d_hat"] = np.array(self._constants["disturbance_prior"])
        state["k_hat"] = np.array(self._constants["stiffness_prior"])
        return state

    def pack(self, measurements: Mapping, references: Mapping, state: Mapping) -> np.ndarray:
        """The flat input vector, after checking every field's presence, shape and finiteness."""
        buf = self._buffer.copy()
        for group, values in (("measurements", measurements), ("references", references), ("state", state)):
            fields = self._groups[group]
            if not isinstance(values, Mapping):
                raise TypeError(f"{group} must be a mapping of field name to array, got {type(values).__name__}")
            if len(values) != len(fields):
                raise _fields_differ(group, values, fields)
            for f in fields:
                try:
                    value = values[f.name]
                except KeyError:
                    raise _fields_differ(group, values, fields) from None
                if np.shape(value) != f.shape:
                    raise ValueError(f"{group}.{f.name} must have shape {f.shape}, got {np.shape(value)}")
                buf[f.start:f.stop] = np.ravel(value)
        if not np.isfinite(buf).all():
            bad = int(np.flatnonzero(~np.isfinite(buf))[0])
            f = next(f for f in self._inputs if f.start <= bad < f.stop)
            index = np.unravel_index(bad - f.start, f.shape) if f.shape else ()
            raise ValueError(f"{f.group}.{f.name} must be finite; entry {tuple(int(i) for i in index)} is "
                             f"{buf[bad]}")
        return buf

    def __call__(self, measurements: Mapping, references: Mapping, state: Mapping) -> Tick:
        """One control tick: (measurements, references, state) -> `Tick`.  Refuses a field
        that is missing, of the wrong shape or not finite before the tick runs."""
        out = np.asarray(self._call(self._parameters, self.pack(measurements, references, state)))
        parts = unflatten(out, self._outputs)
        diagnostics = parts["diagnostics"]
        for name in self._flags:
            diagnostics[name] = bool(diagnostics[name])
        return Tick(parts["torque"]["torque"], parts["state"], diagnostics)


def _fields_differ(group: str, values: Mapping, fields: list[Field]) -> ValueError:
    known = {f.name for f in fields}
    extra, missing = sorted(set(values) - known), sorted(known - set(values))
    return ValueError(f"{group}: " + "; ".join(([f"missing {missing}"] if missing else [])
                                               + ([f"unknown {extra}"] if extra else [])
                                               + [f"expected exactly the fields {[f.name for f in fields]}"]))


def pin_to_core(core: int) -> None:
    """Run this process (and so XLA's CPU threads) on CPU core `core` only; call it before
    JAX starts (before anything runs on JAX), as a real-time loop pinned to a core of its
    own would.  XLA's CPU runtime then runs the tick's independent operations one after the
    other on that core instead of handing them between threads, which is faster for a
    program this small (``docs/deploy.md`` has the latencies)."""
    from jax._src import xla_bridge

    allowed = sorted(os.sched_getaffinity(0))
    if not isinstance(core, int) or isinstance(core, bool) or core not in allowed:
        raise ValueError(f"--cpu must be one of this process's CPU cores {allowed}, got {core!r}")
    if xla_bridge.backends_are_initialized():
        raise RuntimeError("pin_to_core must be called before JAX starts its backends (XLA sizes its CPU thread "
                           "pool when it starts)")
    os.sched_setaffinity(0, {core})


def _read_json(path: Path, what: str) -> dict:
    try:
        value = json.loads(path.read_text())
    except FileNotFoundError:
        raise ExportError(f"{path} is missing: {what}") from None
    except (OSError, json.JSONDecodeError) as err:
        raise ExportError(f"{path} cannot be read as JSON ({err}): {what}") from None
    if not isinstance(value, dict):
        raise ExportError(f"{path} must hold a JSON object: {what}")
    return value


def _parameter_vector(folder: Path, layout: tuple[Field, ...]) -> np.ndarray:
    values = {"gains": _read_json(folder / GAINS, "the gains of the export"),
              "constants": _read_json(folder / CONSTANTS, "the load, grasp and actuator constants of the export")}
    vector = np.zeros(layout_size(layout))
    for f in layout:
        file = GAINS if f.group == "gains" else CONSTANTS
        if f.name not in values[f.group]:
            raise ExportError(f"{file} has no field {f.name!r} (the manifest's parameters name it)")
        value = np.asarray(values[f.group][f.name], dtype=float)
        if value.shape != f.shape:
            raise ExportError(f"{file}: {f.name} has shape {value.shape}, the manifest says {f.shape}")
        vector[f.start:f.stop] = value.reshape(-1)
    if not np.isfinite(vector).all():
        raise ExportError(f"the parameters in {GAINS} and {CONSTANTS} must be finite")
    return vector


def load(folder) -> Controller:
    """Load the tick `coopjax.export` wrote into `folder` and compile it for this CPU.

    Refused, naming what differs, before anything compiles: a folder without a manifest of
    this format; a program, gains or constants file whose sha256 is not the manifest's (a
    file changed after export); a program whose input or output shapes are not the
    manifest's layout; an export made by a newer jax than this one (older jax cannot read
    the programs newer jax writes).  The tick is float64: this turns on ``jax_enable_x64``.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ExportError(f"export folder {folder} does not exist (write one with `coopjax export`)")
    manifest = _read_json(folder / MANIFEST, "not an export folder of `coopjax export`")
    if manifest.get("format") != FORMAT:
        raise ExportError(f"{folder / MANIFEST}: format {manifest.get('format')!r}, this coopjax reads {FORMAT!r}")
    for key in ("files", "versions", "parameters", "inputs", "outputs", "period_s", "settings"):
        if key not in manifest:
            raise ExportError(f"{folder / MANIFEST} has no {key!r}")
    for name in (PROGRAM, GAINS, CONSTANTS):
        want = manifest["files"].get(name)
        if not (folder / name).is_file():
            raise ExportError(f"{folder / name} is missing")
        got = sha256(folder / name)
        if got != want:
            what = {GAINS: "the gains hash", CONSTANTS: "the constants hash", PROGRAM: "the program hash"}[name]
            raise ExportError(f"{name}: {what} differs from the manifest's (sha256 {got[:16]}..., manifest "
                              f"{str(want)[:16]}...): the file was changed after export; export again")
    exported_with, here = manifest["versions"].get("jax"), jax.__version__
    if exported_with is None or _version_tuple(exported_with) > _version_tuple(here):
        raise ExportError(f"the export was made with jax {exported_with}, this is jax {here}: load it with "
                          f"jax >= {exported_with} (or export again with this one)")
    layouts = {k: _layout_from_json(manifest[k]) for k in ("parameters", "inputs", "outputs")}
    parameters = _parameter_vector(folder, layouts["parameters"])

    jax.config.update("jax_enable_x64", True)
    from jax import export

    try:
        exported = export.deserialize(bytearray((folder / PROGRAM).read_bytes()))
    except Exception as err:  # noqa: BLE001  (jax raises several kinds for an unreadable program)
        raise ExportError(f"{folder / PROGRAM} cannot be deserialised by jax {here}: {err}") from None
    sizes = {k: layout_size(layout) for k, layout in layouts.items()}
    got_in = [tuple(a.shape) for a in exported.in_avals]
    if got_in != [(sizes["parameters"],), (sizes["inputs"],)]:
        raise ExportError(f"{PROGRAM} takes vectors of shapes {got_in}; the manifest's layout gives "
                          f"parameters ({sizes['parameters']},) and inputs ({sizes['inputs']},)")
    got_out = [tuple(a.shape) for a in exported.out_avals]
    if got_out != [(sizes["outputs"],)]:
        raise ExportError(f"{PROGRAM} returns shapes {got_out}; the manifest's layout gives outputs "
                          f"({sizes['outputs']},)")
    if any(str(a.dtype) != "float64" for a in (*exported.in_avals, *exported.out_avals)):
        raise ExportError(f"{PROGRAM} is not a float64 program; the manifest's layout is float64")
    return Controller(folder, manifest, layouts, exported, parameters)
