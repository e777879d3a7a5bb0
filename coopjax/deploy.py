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
not.  The tick returns the joint torques τ (N,) to command, never beyond the effort limits
the export was built with (the tick's own command is in the diagnostics beside it), the
next controller state and the diagnostics (``ok`` False: the law could not run and τ is the
static hold).

The program takes two flat float64 vectors, the parameters (gains, the load and grasp
constants, the effort limits) and the inputs (measurements, references, state), and
returns one (torque, next state, diagnostics); the manifest's layout names each field's
slice, so the program can be driven from any language that runs StableHLO.  `load` checks,
before it compiles anything, the manifest's digest over the whole bundle, the files against
the manifest's hashes, the layout (contiguous, in order, the torque first), the program's
shapes against it, the gains and constants against the checks every command applies, and
the jax versions.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import hashlib
import hmac
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from coopjax._checks import in_interval, is_integer, is_real

#: The layout of an export folder this module reads (`coopjax.export` writes it).
FORMAT = "coopjax-controller-tick/2"
MANIFEST = "manifest.json"
PROGRAM = "tick.jax"
GAINS = "gains.json"
CONSTANTS = "constants.json"
#: The groups of each flat vector, in order.
PARAMETER_GROUPS = ("gains", "constants")
INPUT_GROUPS = ("measurements", "references", "state")
OUTPUT_GROUPS = ("torque", "state", "diagnostics")


@dataclasses.dataclass
class LoopQuiet:
    """What ran inside a `realtime` block besides the loop: collections of Python's garbage
    collector and XLA compilations (both 0 in a loop that keeps its deadlines)."""

    collections: int = 0
    compiles: int = 0


@contextlib.contextmanager
def realtime():
    """Keep Python's garbage collector and the compiler out of a control loop: collect once,
    freeze what is alive (the collector never scans it again) and turn automatic collection
    off for the block; restored after.  A full collection over what a loop keeps alive took
    0.4-0.6 s in a 20 s run, 40-60 ticks with no command.  Yields a `LoopQuiet` that counts
    the collections and compilations inside the block (compile the tick before it: `load`
    does)."""
    from coopjax._xla import compile_count

    quiet = LoopQuiet()

    def count(phase, info):
        if phase == "start":
            quiet.collections += 1
    enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    compiles = compile_count()
    gc.callbacks.append(count)
    try:
        yield quiet
    finally:
        gc.callbacks.remove(count)
        quiet.compiles = compile_count() - compiles
        gc.unfreeze()
        if enabled:
            gc.enable()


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


def layout_to_json(layout: tuple[Field, ...]) -> list[dict]:
    return [{"group": f.group, "name": f.name, "shape": list(f.shape), "start": f.start, "stop": f.stop,
             "flag": f.flag} for f in layout]


def sha256(path: Path) -> str:
    return hashlib.sha256(_read_bytes(Path(path))).hexdigest()


def bundle_digest(manifest: Mapping) -> str:
    """The sha256 of the manifest's canonical JSON, its "digest" left out: with the files'
    hashes inside it, one digest over the whole bundle (layout, period, settings, sizes)."""
    body = {k: v for k, v in manifest.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()).hexdigest()


#: What the program itself fixes, of its manifest: the settings compiled into it, its period and
#: sizes, and the layout of its flat vectors (a measurement's slice, a state's, an output's).
PROGRAM_FIXES = ("settings.allocation", "settings.law", "settings.adaptive", "settings.min_cos_pitch",
                 "settings.min_singular_value", "period_s", "sizes", "parameters", "inputs", "outputs")


def program_fixes(manifest: Mapping) -> dict:
    """The entries of `manifest` named by `PROGRAM_FIXES` ({} entries missing as None)."""
    out = {}
    for key in PROGRAM_FIXES:
        value = manifest
        for part in key.split("."):
            value = value.get(part) if isinstance(value, Mapping) else None
        out[key] = value
    return out


def program_name(fixes: Mapping) -> str:
    """The name the exported program carries (`jax.export`'s ``fun_name``, inside tick.jax):
    a hash of what it fixes (`program_fixes`), so a manifest that contradicts its own program
    (a law, an allocation, a period or a layout it was not compiled with) is refused whatever
    its digest or signature."""
    body = json.dumps(fixes, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return "coopjax_tick_" + hashlib.sha256(body.encode()).hexdigest()[:40]


#: The signature file of a signed export: an HMAC-SHA256 of the bundle digest under the lab's key.
SIGNATURE = "signature.json"
#: The shortest key a signature takes (bytes): 256 bits, as HMAC-SHA256's own strength.
KEY_MIN_BYTES = 32
#: Environment variable naming the key file `load` checks signatures with when it is given none.
KEY_ENV = "COOPJAX_EXPORT_KEY"


def read_key(path) -> bytes:
    """The signing key in file `path` (its bytes, at least `KEY_MIN_BYTES`; ``head -c 32
    /dev/urandom > lab.key`` makes one), or an ExportError naming the file."""
    from coopjax import outputs

    try:
        key = outputs.read_input_bytes(path, "a signing key", limit=4096)
    except ValueError as err:
        raise ExportError(f"key file: {err}") from None
    if len(key) < KEY_MIN_BYTES:
        raise ExportError(f"key file {path} holds {len(key)} bytes; a key needs at least {KEY_MIN_BYTES} "
                          "(head -c 32 /dev/urandom > lab.key)")
    return key


def key_id(key: bytes) -> str:
    """A public name of `key` (16 hex digits of a hash of it): which key signed an export."""
    return hashlib.sha256(b"coopjax export key\0" + key).hexdigest()[:16]


def signature(manifest: Mapping, key: bytes) -> dict:
    """The signature of an export whose manifest is `manifest`: HMAC-SHA256 under `key` of
    its bundle digest (which covers every file's hash, the layout, the period and the
    settings), with the key's public id."""
    mac = hmac.new(key, bundle_digest(manifest).encode(), hashlib.sha256).hexdigest()
    return {"algorithm": "hmac-sha256", "key_id": key_id(key), "mac": mac}


def _check_signature(folder: Path, manifest: dict, key: bytes | None) -> bool:
    """Whether the export is signed and its signature verified by `key`: refused where a key
    is given and the export is unsigned, signed with another key, or changed after signing."""
    path = folder / SIGNATURE
    if key is None:
        return False
    if not path.exists() and not path.is_symlink():
        raise ExportError(f"{folder} is not signed, and a key was given: a lab that signs its controllers loads "
                          "only signed exports (export again with --key-file)")
    signed = _read_json(path, "the export's signature")
    if signed.get("algorithm") != "hmac-sha256" or not isinstance(signed.get("mac"), str):
        raise ExportError(f"{path}: not a signature of this format (algorithm hmac-sha256 and a mac)")
    if signed.get("key_id") != key_id(key):
        raise ExportError(f"{path}: signed with another key (id {signed.get('key_id')!r}; the key given has id "
                          f"{key_id(key)!r})")
    if not hmac.compare_digest(signed["mac"], signature(manifest, key)["mac"]):
        raise ExportError(f"{path}: the signature does not match the export: it was changed after it was signed")
    return True


#: Physical bounds of what an export may carry: a load two HEBI arms can lift, and the
#: rated peak torques of the HEBI A-2085-06 arm's actuators in joint order (X8-9, X8-16, X8-9,
#: X5-1 x3, N m), which no effort limit may exceed.
MAX_LOAD_MASS_KG = 20.0
MAX_LOAD_INERTIA_KG_M2 = 5.0
RATED_PEAK_TORQUE_NM = (20.0, 38.0, 20.0, 2.5, 2.5, 2.5)


def rated_torques(n_arms: int) -> np.ndarray:
    """(6 n,) the rated peak torques of n HEBI A-2085-06 arms, arm after arm (N m)."""
    return np.tile(RATED_PEAK_TORQUE_NM, n_arms)


def _check_physics(constants: dict, n_arms: int) -> None:
    """The load and the effort limits inside what the arms can be (`MAX_LOAD_MASS_KG`,
    `MAX_LOAD_INERTIA_KG_M2`, principal moments that satisfy the triangle inequality, no
    effort limit above its actuator's rated peak), naming the constant."""
    mass = float(np.asarray(constants["mass"], dtype=float))
    if mass > MAX_LOAD_MASS_KG:
        raise ExportError(f"{CONSTANTS}: mass {mass:g} kg is more than the {MAX_LOAD_MASS_KG:g} kg two arms can carry")
    moments = np.sort(np.asarray(constants["inertia"], dtype=float).reshape(-1))
    if moments.shape != (3,) or moments[-1] > MAX_LOAD_INERTIA_KG_M2 or moments[0] + moments[1] < moments[2] * (1 - 1e-9):
        raise ExportError(f"{CONSTANTS}: inertia {moments.tolist()} kg m^2 is no rigid body's principal moments of at "
                          f"most {MAX_LOAD_INERTIA_KG_M2:g} kg m^2 (each below the sum of the other two)")
    limit = np.asarray(constants["torque_limit"], dtype=float).reshape(-1)
    rated = rated_torques(n_arms)
    if limit.shape != rated.shape:
        raise ExportError(f"{CONSTANTS}: torque_limit has {limit.size} joints; the arms' rated torques are known for "
                          f"{n_arms} HEBI A-2085-06 arms of {len(RATED_PEAK_TORQUE_NM)} joints ({rated.size})")
    over = np.flatnonzero(limit > rated * (1 + 1e-9))
    if over.size:
        j = int(over[0])
        raise ExportError(f"{CONSTANTS}: torque_limit[{j}] = {limit[j]:g} N m is above the rated peak {rated[j]:g} "
                          f"N m of that actuator ({over.size} joint(s) over): an export drives real arms")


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
    law and the rest of what the tick was exported with.  signed: whether `load` verified
    its signature with the lab's key.
    """

    def __init__(self, folder: Path, manifest: dict, layouts: dict[str, tuple[Field, ...]], exported,
                 parameters: np.ndarray):
        self.folder = folder
        self.manifest = manifest
        self.signed = False  # whether `load` verified the export's signature with the lab's key
        self.period = float(manifest["period_s"])
        self.settings = dict(manifest["settings"])
        self._inputs, self._outputs = layouts["inputs"], layouts["outputs"]
        self._input_size = layout_size(self._inputs)
        self._groups = {g: [f for f in self._inputs if f.group == g] for g in INPUT_GROUPS}
        self._flags = [f.name for f in self._outputs if f.flag]
        self._constants = unflatten(parameters, layouts["parameters"])["constants"]
        self._torque_limit = np.asarray(self._constants["torque_limit"], dtype=float)
        self._parameters = jax.device_put(parameters)
        self._call = jax.jit(exported.call)
        self._buffer = np.zeros(self._input_size)
        try:  # compile now, not at the first tick; a program that hashes right can still be broken
            self._call(self._parameters, self._buffer).block_until_ready()
        except Exception as err:  # noqa: BLE001  (XLA raises its runtime errors for a malformed program)
            raise ExportError(f"{folder / PROGRAM} does not compile on this CPU ({type(err).__name__}: "
                              f"{str(err).splitlines()[0] if str(err) else ''}); export again") from None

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
                array = np.asarray(value)
                if array.dtype.kind not in "fiu":  # a bool, complex, string or object array is no measurement
                    raise ValueError(f"{group}.{f.name} must hold real numbers (float or int), got dtype "
                                     f"{array.dtype}")
                if array.shape != f.shape:
                    raise ValueError(f"{group}.{f.name} must have shape {f.shape}, got {array.shape}")
                buf[f.start:f.stop] = np.ravel(array)
        if not np.isfinite(buf).all():
            bad = int(np.flatnonzero(~np.isfinite(buf))[0])
            f = next(f for f in self._inputs if f.start <= bad < f.stop)
            index = np.unravel_index(bad - f.start, f.shape) if f.shape else ()
            raise ValueError(f"{f.group}.{f.name} must be finite; entry {tuple(int(i) for i in index)} is "
                             f"{buf[bad]}")
        return buf

    def __call__(self, measurements: Mapping, references: Mapping, state: Mapping) -> Tick:
        """One control tick: (measurements, references, state) -> `Tick`.  Refuses a field
        that is missing, of the wrong shape, not of real numbers or not finite before the
        tick runs.  The torque returned never exceeds the effort limits τ_max the export was
        built with: the tick's own torque is clipped to ±τ_max and returned beside it as
        ``diagnostics["commanded_torque"]``, with ``diagnostics["torque_clipped"]`` True
        where any joint was clipped (a non-finite command gives zero there and ``ok``
        False)."""
        out = np.asarray(self._call(self._parameters, self.pack(measurements, references, state)))
        parts = unflatten(out, self._outputs)
        diagnostics = parts["diagnostics"]
        for name in self._flags:
            diagnostics[name] = bool(diagnostics[name])
        commanded = parts["torque"]["torque"]
        limit = self._torque_limit
        torque = np.clip(np.nan_to_num(commanded, nan=0.0, posinf=0.0, neginf=0.0), -limit, limit)
        diagnostics["commanded_torque"] = commanded
        diagnostics["torque_clipped"] = bool(np.any(torque != commanded))
        if not np.all(np.isfinite(commanded)):
            diagnostics["ok"] = False
        return Tick(torque, parts["state"], diagnostics)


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


#: The largest export file deploy reads (the tick's program is about 1 MB).
MAX_EXPORT_FILE_BYTES = 256 * 2**20


def _read_bytes(path: Path) -> bytes:
    """The bytes of an export file: a regular file under `MAX_EXPORT_FILE_BYTES`, or an ExportError."""
    from coopjax import outputs

    try:
        return outputs.read_input_bytes(path, limit=MAX_EXPORT_FILE_BYTES)
    except ValueError as err:
        raise ExportError(str(err)) from None


def _read_json(path: Path, what: str) -> dict:
    """The JSON object of `path` through the package's one strict reader (`outputs.read_json`:
    a regular file under the size cap, UTF-8, no duplicate key, bounded depth), or an
    ExportError naming the file and `what` it is."""
    from coopjax import outputs

    if not path.exists() and not path.is_symlink():
        raise ExportError(f"{path} is missing: {what}")
    try:
        value = outputs.read_json(path)
    except ValueError as err:
        raise ExportError(f"{err}: {what}") from None
    return value


#: What each key of a manifest must be (`_check_manifest`).
_MANIFEST_KEYS = {"format": str, "digest": str, "files": dict, "versions": dict, "parameters": list, "inputs": list,
                  "outputs": list, "period_s": float, "settings": dict, "sizes": dict, "numbers": dict}


def _check_manifest(manifest: dict, path: Path) -> None:
    """Every key the loader reads is there and of its kind, naming the first that is not."""
    for key, kind in _MANIFEST_KEYS.items():
        value = manifest.get(key)
        ok = is_real(value) and math.isfinite(value) if kind is float else isinstance(value, kind)
        if not ok:
            raise ExportError(f"{path}: {key!r} must be a JSON {'number' if kind is float else kind.__name__}"
                              f"{' (missing)' if key not in manifest else f', got {type(value).__name__}'}")
    if not 0.0 < manifest["period_s"] <= 1.0:
        raise ExportError(f"{path}: period_s must be in (0, 1] s, got {manifest['period_s']}")
    for key in ("n_arms", "joints", "S"):
        value = manifest["sizes"].get(key)
        if not (is_integer(value) and value >= 1):
            raise ExportError(f"{path}: sizes.{key} must be a positive integer, got {value!r}")
    if not all(isinstance(v, str) for v in manifest["files"].values()):
        raise ExportError(f"{path}: files must map each file to its sha256 (a string)")
    if manifest.get("dtype") != "float64" or type(manifest.get("batch")) is not int or manifest["batch"] != 1 \
            or manifest.get("gains_sha256") != manifest["files"].get(GAINS):
        raise ExportError(f"{path}: dtype must be 'float64', batch 1 and gains_sha256 the sha256 of {GAINS}, got "
                          f"{manifest.get('dtype')!r}, {manifest.get('batch')!r}, {str(manifest.get('gains_sha256')):.16}")
    jax_version = manifest["versions"].get("jax")
    if not (isinstance(jax_version, str) and len(_version_tuple(jax_version)) >= 2):
        raise ExportError(f"{path}: versions.jax must be the version of jax that made the export, got {jax_version!r}")
    settings = manifest["settings"]
    for key, kind in (("allocation", str), ("law", str), ("adaptive", bool), ("min_cos_pitch", float),
                      ("min_singular_value", float)):
        value = settings.get(key)
        ok = (is_real(value) and math.isfinite(value) and value > 0
              if kind is float else isinstance(value, kind))
        if not ok:
            raise ExportError(f"{path}: settings.{key} must be "
                              f"{'a positive number' if kind is float else f'a JSON {kind.__name__}'}, got {value!r}")
    for name, interval in manifest["numbers"].items():
        if not (isinstance(interval, dict) and isinstance(interval.get("low"), (int, float))
                and (interval.get("high") is None or isinstance(interval.get("high"), (int, float)))
                and all(isinstance(interval.get(k), bool) for k in ("low_open", "high_open"))):
            raise ExportError(f"{path}: numbers.{name} must be the interval its law declares "
                              "({low, high, low_open, high_open})")


def _layout(entries: list, key: str, groups: tuple[str, ...], path: Path) -> tuple[Field, ...]:
    """The layout `entries` of manifest[key], checked: every entry an object of group, name,
    shape, start, stop and flag of their kinds; the groups in the order `groups`; the
    slices contiguous from 0, each as long as its shape."""
    out, start, order = [], 0, []
    for i, e in enumerate(entries):
        where = f"{path}: {key}[{i}]"
        if not isinstance(e, dict) or set(e) != {"group", "name", "shape", "start", "stop", "flag"}:
            raise ExportError(f"{where} must be an object with keys group, name, shape, start, stop, flag")
        if e["group"] not in groups or not isinstance(e["name"], str) or not isinstance(e["flag"], bool):
            raise ExportError(f"{where}: group must be one of {list(groups)}, name a string, flag true or false; "
                              f"got {e['group']!r}, {e['name']!r}, {e['flag']!r}")
        shape = e["shape"]
        if not (isinstance(shape, list) and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                                for s in shape)):
            raise ExportError(f"{where} ({e['group']}.{e['name']}): shape must be a list of integers >= 0")
        if e["start"] != start or e["stop"] != start + math.prod(shape):
            raise ExportError(f"{where} ({e['group']}.{e['name']}): its slice [{e['start']}, {e['stop']}) is not the "
                              f"next {math.prod(shape)} entries [{start}, {start + math.prod(shape)}) of the vector: "
                              "the layout was changed after export")
        if not order or order[-1] != e["group"]:
            order.append(e["group"])
        out.append(Field(e["group"], e["name"], tuple(shape), start, e["stop"], e["flag"]))
        start = e["stop"]
    if order != [g for g in groups if g in order] or len(order) != len(set(order)):
        raise ExportError(f"{path}: {key} must hold its groups in the order {list(groups)}, got {order}")
    return tuple(out)


def _check_layouts(layouts: dict, manifest: dict, path: Path) -> None:
    """The fields whose shape the sizes fix: the torque first, (joints,); the effort limits."""
    joints = manifest["sizes"]["joints"]
    first = layouts["outputs"][0] if layouts["outputs"] else None
    if first is None or (first.group, first.name, first.shape) != ("torque", "torque", (joints,)):
        raise ExportError(f"{path}: outputs must start with torque.torque of shape ({joints},) (sizes.joints), got "
                          f"{first and (first.group, first.name, first.shape)}")
    limit = [f for f in layouts["parameters"] if (f.group, f.name) == ("constants", "torque_limit")]
    if [f.shape for f in limit] != [(joints,)]:
        raise ExportError(f"{path}: parameters must hold constants.torque_limit of shape ({joints},)")
    state_in = [(f.name, f.shape) for f in layouts["inputs"] if f.group == "state"]
    state_out = [(f.name, f.shape) for f in layouts["outputs"] if f.group == "state"]
    if state_in != state_out:
        raise ExportError(f"{path}: the state the tick returns {state_out} is not the state it takes {state_in}")
    for key, layout in layouts.items():
        names = [(f.group, f.name) for f in layout]
        if len(names) != len(set(names)):
            raise ExportError(f"{path}: {key} names a field twice")
        if any(f.flag and f.group != "diagnostics" for f in layout):
            raise ExportError(f"{path}: {key}: only diagnostics may be flags")


def _check_parameters(values: dict, manifest: dict) -> None:
    """The gains and constants an export carries meet the checks every command applies:
    the gains those of `coopjax.gains.validate` at the export's period (positive definite,
    finite, adaptation Euler factors below 1, error poles below the sampling rate 2π/dt), each law
    number inside the interval the law declares (recorded in the manifest), the load's mass
    and inertia and the arms' effort limits positive and finite."""
    from coopjax import gains

    gain_values = values["gains"]
    numbers = {k: v for k, v in gain_values.items() if k not in gains.FIELDS}
    declared = manifest["numbers"]
    if set(numbers) != set(declared):
        raise ExportError(f"{GAINS}: the law's numbers {sorted(numbers)} are not the manifest's {sorted(declared)}")
    arrays = {}
    for f in gains.FIELDS:
        try:
            arrays[f] = np.asarray(gain_values[f], dtype=float)
        except KeyError:
            raise ExportError(f"{GAINS} has no field {f!r}") from None
        except (TypeError, ValueError):
            raise ExportError(f"{GAINS}: {f} must be numbers, got {gain_values[f]!r:.60}") from None
    try:
        gains.validate(gains.Gains(**arrays, law={}), manifest["sizes"]["n_arms"], dt=manifest["period_s"])
    except (TypeError, ValueError) as err:
        raise ExportError(f"{GAINS}: {err}") from None
    for name, value in numbers.items():
        low, high, low_open, high_open = (declared[name].get(k) for k in ("low", "high", "low_open", "high_open"))
        try:
            v = float(np.asarray(value, dtype=float))
        except (TypeError, ValueError):
            raise ExportError(f"{GAINS}: {name} must be one number, got {value!r:.60}") from None
        if not in_interval(v, low, math.inf if high is None else high, low_open, high_open):
            raise ExportError(f"{GAINS}: {name} = {v:g} is outside {'(' if low_open else '['}{low:g}, "
                              f"{'inf' if high is None else f'{high:g}'}{')' if high_open else ']'}, the interval "
                              "its law declares")
    constants = values["constants"]
    for name in ("mass", "inertia", "torque_limit"):
        try:
            value = np.asarray(constants.get(name, np.nan), dtype=float)
        except (TypeError, ValueError):
            value = np.asarray(np.nan)
        if not (np.all(np.isfinite(value)) and np.all(value > 0)):
            raise ExportError(f"{CONSTANTS}: {name} must be positive and finite, got {value.tolist()}")
    n_arms = int(manifest["sizes"]["n_arms"])
    _check_physics(constants, n_arms)
    effort = manifest["settings"].get("effort_scale")
    if effort is not None:  # the scale the settings record must be the one the limits were built with
        scaled, limit = rated_torques(n_arms) * float(effort), np.asarray(constants["torque_limit"], dtype=float)
        if limit.shape != scaled.shape or not np.allclose(limit, scaled, rtol=1e-9, atol=0.0):
            raise ExportError(f"{MANIFEST}: settings.effort_scale {effort!r} says effort limits of "
                              f"{scaled[:6].tolist()}... N m; {CONSTANTS} holds {limit[:6].tolist()}...")


def _parameter_vector(folder: Path, layout: tuple[Field, ...], manifest: dict) -> np.ndarray:
    values = {"gains": _read_json(folder / GAINS, "the gains of the export"),
              "constants": _read_json(folder / CONSTANTS, "the load, grasp and actuator constants of the export")}
    _check_parameters(values, manifest)
    vector = np.zeros(layout_size(layout))
    for f in layout:
        file = GAINS if f.group == "gains" else CONSTANTS
        if f.name not in values[f.group]:
            raise ExportError(f"{file} has no field {f.name!r} (the manifest's parameters name it)")
        try:
            value = np.asarray(values[f.group][f.name], dtype=float)
        except (TypeError, ValueError):
            raise ExportError(f"{file}: {f.name} must be numbers, got {values[f.group][f.name]!r:.60}") from None
        if value.shape != f.shape:
            raise ExportError(f"{file}: {f.name} has shape {value.shape}, the manifest says {f.shape}")
        vector[f.start:f.stop] = value.reshape(-1)
    if not np.isfinite(vector).all():
        raise ExportError(f"the parameters in {GAINS} and {CONSTANTS} must be finite")
    return vector


def load(folder, key: bytes | str | Path | None = None) -> Controller:
    """Load the tick `coopjax.export` wrote into `folder` and compile it for this CPU.

    key: the lab's signing key (its bytes, or the path of its file; default: the file
    ``$COOPJAX_EXPORT_KEY`` names, if set).  With a key, only an export signed with it and
    unchanged since loads; without one, an export loads unverified and `load` says so
    (a warning; ``Controller.signed`` is False).

    Refused, naming what differs, before anything compiles: a folder without a manifest of
    this format; a program, gains or constants file whose sha256 is not the manifest's (a
    file changed after export); a signature that the key does not verify; a program whose
    input or output shapes are not the manifest's layout; gains or constants outside the
    checks every command applies or outside what the arms can be (`_check_physics`); an
    export made by a newer jax than this one (older jax cannot read the programs newer jax
    writes).  The tick is float64: this turns on ``jax_enable_x64``.
    """
    if key is None and os.environ.get(KEY_ENV):
        key = os.environ[KEY_ENV]
    if key is not None and not isinstance(key, bytes):
        key = read_key(key)
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ExportError(f"{folder} is a file; an export is a folder (write one with `coopjax export`)")
    if not folder.is_dir():
        raise ExportError(f"export folder {folder} does not exist (write one with `coopjax export`)")
    manifest = _read_json(folder / MANIFEST, "not an export folder of `coopjax export`")
    if manifest.get("format") != FORMAT:
        raise ExportError(f"{folder / MANIFEST}: format {manifest.get('format')!r}, this coopjax reads {FORMAT!r} "
                          "(export again with this coopjax)")
    _check_manifest(manifest, folder / MANIFEST)
    if bundle_digest(manifest) != manifest["digest"]:
        raise ExportError(f"{folder / MANIFEST}: the bundle digest differs from the manifest's contents (the manifest "
                          "was changed after export: its layout, period, settings or hashes); export again")
    for name in (PROGRAM, GAINS, CONSTANTS):
        want = manifest["files"].get(name)
        if not (folder / name).exists() and not (folder / name).is_symlink():
            raise ExportError(f"{folder / name} is missing")
        got = sha256(folder / name)
        if got != want:
            what = {GAINS: "the gains hash", CONSTANTS: "the constants hash", PROGRAM: "the program hash"}[name]
            raise ExportError(f"{name}: {what} differs from the manifest's (sha256 {got[:16]}..., manifest "
                              f"{str(want)[:16]}...): the file was changed after export; export again")
    signed = _check_signature(folder, manifest, key)
    if not signed:
        import warnings

        warnings.warn(f"{folder}: loaded without checking a signature (no key given): anyone who can write this "
                      f"folder decides what the tick commands; sign exports with --key-file and load them with the "
                      f"key (docs/deploy.md)", stacklevel=2)
    exported_with, here = manifest["versions"].get("jax"), jax.__version__
    if exported_with is None or _version_tuple(exported_with) > _version_tuple(here):
        raise ExportError(f"the export was made with jax {exported_with}, this is jax {here}: load it with "
                          f"jax >= {exported_with} (or export again with this one)")
    layouts = {k: _layout(manifest[k], k, groups, folder / MANIFEST)
               for k, groups in (("parameters", PARAMETER_GROUPS), ("inputs", INPUT_GROUPS),
                                 ("outputs", OUTPUT_GROUPS))}
    _check_layouts(layouts, manifest, folder / MANIFEST)
    parameters = _parameter_vector(folder, layouts["parameters"], manifest)

    jax.config.update("jax_enable_x64", True)
    from jax import export

    try:
        exported = export.deserialize(bytearray(_read_bytes(folder / PROGRAM)))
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
    if exported.fun_name != program_name(program_fixes(manifest)):
        raise ExportError(f"{folder / MANIFEST}: its settings, period or layout are not those {PROGRAM} was exported "
                          f"with (it carries {exported.fun_name!r}); export again")
    controller = Controller(folder, manifest, layouts, exported, parameters)
    controller.signed = signed
    return controller
