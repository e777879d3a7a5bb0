"""Controller gains: positive-definite diagonal blocks, Table I by default (spec sections 3, 9).

`Gains` holds the diagonals of Γ1, Γ2, Γ3 (one entry per axis of x = [s; Θ; p_1; ...; p_n],
S = 6 + 3n), of the adaptation gains Γ_d, Γ_K (7 entries, one per human joint) and the
σ-modification leakage σ, the numbers an adaptive law reads beyond those (`law`: e.g. the
freeze onset r_on, declared by each law, `coopjax.laws`) and the gain schedule of the
adaptive laws (`schedule`: offsets of σ, Γ_d and Γ_K at knots of the saturation ratio,
`coopjax.laws.schedule`; none by default).  Gradient-based tuning works on `LogGains`
(logarithms, and logits for the numbers that live in (0, 1)), so every gain stays valid
under any step.  Pure pytrees; callers jit and vmap.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from coopjax import _registry, outputs
from coopjax._checks import is_integer, is_real
from coopjax._pytree import pytree_dataclass

#: Table I as read in spec section 9, axis order [s_x s_y s_z | φ θ ψ | p_i x y z].
TABLE_I_LOAD = {
    "gamma1": (0.5, 0.5, 0.5, 1.5, 1.5, 0.6),
    "gamma2": (30.0, 30.0, 30.0, 120.0, 120.0, 160.0),
    "gamma3": (6.0, 6.0, 6.0, 6.0, 6.0, 0.8),
}
TABLE_I_ARM = {"gamma1": (0.4, 0.4, 0.6), "gamma2": (9.0, 9.0, 18.0), "gamma3": (4.0, 4.0, 4.0)}
TABLE_I_ADAPTIVE = {"gamma_d": 0.15, "gamma_k": 0.15, "sigma": 200.0}
N_HUMAN_JOINTS = 7
#: Every adaptation Euler factor ρ_j = Γ_j σ dt (Γ_d and Γ_K, each joint) must stay below
#: this: the laws (10) advance by forward Euler over dt, and their σ-leakage step
#: d̂ ← d̂ - dt Γ_d σ (d̂ - d̂_0) overshoots beyond ρ = 1 and is unstable beyond 2.
EULER_BOUND = 1.0
#: The control period (s) the Euler factors are checked at: the controller's default.
CONTROL_DT = 0.01
#: The paper's gains (Table I, σ).
PAPER_FIELDS = ("gamma1", "gamma2", "gamma3", "gamma_d", "gamma_k", "sigma")
#: The gain schedule (`laws.schedule.scheduled_gains`): its rows are the offsets of σ, then of
#: Γ_d and Γ_K joint by joint, at B knots of the saturation ratio spread evenly over
#: [0, SCHEDULE_R_MAX]; B = 0 is no schedule.
SCHEDULE_ROWS = 1 + 2 * N_HUMAN_JOINTS
SCHEDULE_R_MAX = 2.0
#: The gain each row of the schedule offsets.
SCHEDULE_ROW_FIELDS = ("sigma",) + ("gamma_d",) * N_HUMAN_JOINTS + ("gamma_k",) * N_HUMAN_JOINTS
#: The array fields of every gain set: the paper's and the schedule (the laws' numbers are
#: in `Gains.law`).
FIELDS = PAPER_FIELDS + ("schedule",)
#: A gains file may name the controller it is for: {"allocation": ..., "law": ...}.
CONTROLLER_KEY = "controller"
CONTROLLER_FIELDS = ("allocation", "law")


@pytree_dataclass
class Gains:
    """Diagonals of the gain matrices.

    gamma1, gamma2, gamma3: (S,) Γ1, Γ2, Γ3 of the backstepping errors (spec §3).
    gamma_d, gamma_k: (7,) adaptation gains Γ_d, Γ_K of d̂ and K̂ (spec §7).
    sigma: () σ-modification leakage (Ioannou form, spec §7 and slip 18).
    law: {name: ()} the numbers of adaptive laws (`coopjax.laws`, each law's `Number`s, e.g.
      "r_on" of the "freeze" law); a law takes its default for a number not here.
    schedule: (SCHEDULE_ROWS, B) the offsets of log σ and of the log-odds of the Euler
      factors Γ_d σ dt and Γ_K σ dt at the B knots `schedule_knots(B)` (rows: σ, Γ_d's 7
      joints, Γ_K's 7); B = 0: none (`laws.schedule.scheduled_gains`).
    """

    gamma1: jax.Array
    gamma2: jax.Array
    gamma3: jax.Array
    gamma_d: jax.Array
    gamma_k: jax.Array
    sigma: jax.Array
    law: dict[str, jax.Array]
    schedule: jax.Array


@pytree_dataclass
class LogGains:
    """The same fields as `Gains`, unconstrained: natural logarithms, each law number in its
    declared coordinate (`laws.Number.tuner`), and the schedule's offsets as they are."""

    gamma1: jax.Array
    gamma2: jax.Array
    gamma3: jax.Array
    gamma_d: jax.Array
    gamma_k: jax.Array
    sigma: jax.Array
    law: dict[str, jax.Array]
    schedule: jax.Array


def table_i(n_arms: int = 2, dtype=None) -> Gains:
    """The paper's gains (Table I as read in spec §9) for `n_arms` arms."""
    if n_arms < 2:
        raise ValueError(f"n_arms must be >= 2, got {n_arms}")
    # An explicit dtype: a weakly typed σ would make a different program from a strong one.
    dtype = jax.dtypes.canonicalize_dtype(np.float64) if dtype is None else dtype

    def block(name):
        return jnp.asarray(TABLE_I_LOAD[name] + TABLE_I_ARM[name] * n_arms, dtype=dtype)

    a = TABLE_I_ADAPTIVE
    return Gains(
        gamma1=block("gamma1"), gamma2=block("gamma2"), gamma3=block("gamma3"),
        gamma_d=jnp.full(N_HUMAN_JOINTS, a["gamma_d"], dtype=dtype),
        gamma_k=jnp.full(N_HUMAN_JOINTS, a["gamma_k"], dtype=dtype),
        sigma=jnp.asarray(a["sigma"], dtype=dtype), law={}, schedule=no_schedule(dtype),
    )


def no_schedule(dtype=None) -> jax.Array:
    """(SCHEDULE_ROWS, 0): no gain schedule."""
    dtype = jax.dtypes.canonicalize_dtype(np.float64) if dtype is None else dtype
    return jnp.zeros((SCHEDULE_ROWS, 0), dtype)


def with_schedule(gains: Gains, n_knots: int) -> Gains:
    """`gains` with a schedule of `n_knots` knots: zero offsets (the same gains) where they
    have none, their own where they have one of `n_knots` (anything else is refused)."""
    have = np.shape(gains.schedule)[-1]
    if have == n_knots:
        return gains
    if have:
        raise ValueError(f"the initial gains have a schedule of {have} knots; --schedule {n_knots} asks for "
                         f"{n_knots} (pass --schedule {have} or 0 to tune theirs)")
    return dataclasses.replace(gains, schedule=jnp.zeros((SCHEDULE_ROWS, n_knots), gains.sigma.dtype))


def schedule_knots(n_knots: int) -> np.ndarray:
    """(B,) the saturation ratios of the schedule's knots, evenly spread over [0, SCHEDULE_R_MAX]."""
    return np.linspace(0.0, SCHEDULE_R_MAX, n_knots)


def to_log(gains: Gains) -> LogGains:
    return LogGains(**{f: jnp.log(getattr(gains, f)) for f in PAPER_FIELDS}, schedule=gains.schedule,
                    law={k: _registry.law_number(k).to_free(v) for k, v in gains.law.items()})


def from_log(log_gains: LogGains) -> Gains:
    return Gains(**{f: jnp.exp(getattr(log_gains, f)) for f in PAPER_FIELDS}, schedule=log_gains.schedule,
                 law={k: _registry.law_number(k).from_free(v) for k, v in log_gains.law.items()})


def shift_euler_factor(gamma, sigma, new_sigma, dt: float, offset):
    """The adaptation gain Γ' whose Euler factor, at leakage σ', is Γ's shifted by `offset` in
    log-odds: logit(Γ' σ' dt / EULER_BOUND) = logit(Γ σ dt / EULER_BOUND) + offset.  The
    coordinate of the tuner's space and of the gain schedule (S1): Γ' σ' dt stays inside
    (0, EULER_BOUND) for any offset.  gamma, offset: (7,) or broadcastable; dt: s."""
    rho0 = gamma * sigma * dt / EULER_BOUND
    return EULER_BOUND * jax.nn.sigmoid(jnp.log(rho0) - jnp.log1p(-rho0) + offset) / (new_sigma * dt)


def check_euler_factors(gains: Gains, dt: float = CONTROL_DT) -> None:
    """Refuse adaptation gains whose Euler factor Γ_j σ dt reaches `EULER_BOUND`, naming the
    field (the one check every command and the tuner's gain space share)."""
    sigma = float(np.asarray(gains.sigma))
    for f in ("gamma_d", "gamma_k"):
        rho = np.asarray(getattr(gains, f), float) * sigma * dt
        if not np.all(rho < EULER_BOUND):
            raise ValueError(f"gains.{f} x sigma x dt = {rho.max():.3g} must be < {EULER_BOUND:g} (forward Euler "
                             f"of the adaptive law (10) stays stable and does not overshoot); lower {f} or sigma")


def validate(gains: Gains, n_arms: int | None = None, dt: float | None = CONTROL_DT) -> Gains:
    """Refuse gains that are not positive definite, have the wrong length, are not finite,
    or (with `dt`, the control period: None skips it) whose adaptation Euler factors reach
    `EULER_BOUND` (`check_euler_factors`), naming the field.  Call it where gains enter
    (not inside jit)."""
    if n_arms is not None and not is_integer(n_arms):
        raise TypeError(f"n_arms must be an integer >= 2 or None, got {n_arms!r}")
    if n_arms is not None and n_arms < 2:
        raise ValueError(f"n_arms must be >= 2 (the controller shares the load between at least 2 arms), got {n_arms}")
    shapes = {"sigma": (), "gamma_d": (N_HUMAN_JOINTS,), "gamma_k": (N_HUMAN_JOINTS,)}
    if n_arms is not None:
        shapes.update({f"gamma{k}": (6 + 3 * n_arms,) for k in (1, 2, 3)})
    check_schedule(gains.schedule)
    check_law_numbers(gains.law)
    for f in PAPER_FIELDS:
        value = np.asarray(getattr(gains, f), dtype=float)
        want = shapes.get(f)
        if want is not None and value.shape != want:
            raise ValueError(f"gains.{f} must have shape {want}, got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"gains.{f} must be finite (a number beyond 1.8e308 reads as inf), got {value.tolist()}")
        if f == "sigma":
            if value < 0:
                raise ValueError(f"gains.sigma must be >= 0, got {float(value)}")
        elif not np.all(value > 0):
            bad = np.flatnonzero(value <= 0).tolist()
            raise ValueError(f"gains.{f} must be positive definite (every diagonal entry > 0); entries {bad} are "
                             f"{value[bad].tolist()}")
    sizes = {np.shape(gains.gamma1), np.shape(gains.gamma2), np.shape(gains.gamma3)}
    if len(sizes) != 1:
        raise ValueError(f"gains.gamma1, gamma2, gamma3 must have one length S = 6 + 3n, got {sorted(sizes)}")
    (s,) = sizes.pop()
    if (s - 6) % 3 or s < 12:
        raise ValueError(f"gains.gamma1 has {s} entries; allowed: S = 6 + 3n with n >= 2 arms")
    if dt is not None:
        check_euler_factors(gains, dt)
        check_error_poles(gains, dt)
    return gains


def check_error_poles(gains: Gains, dt: float = CONTROL_DT) -> None:
    """Refuse feedback gains Γ1, Γ2, Γ3 whose fastest error pole (the largest |root| of
    `error_poles`' polynomials, rad/s) is not below the sampling rate 2π/dt of the control
    loop (628 rad/s at 100 Hz).  The poles are real to within about 1 rad/s (they sit near
    -Γ1, -Γ2, -Γ3), so nothing oscillates fast enough to alias; what a loop that acts once a
    tick cannot realise is a decay that ends within the tick: a mode at 2π/dt falls by
    e^{-2π} (0.2%) in one tick, and more gain there only feeds measurement noise into the
    torque.  The paper's Table I has 160 rad/s, the tuned sets of this toolkit up to 406
    (each holds every held-out person)."""
    gi, gp, gd = (np.asarray(x, dtype=float) for x in compositions(gains))
    speed = np.array([np.abs(np.roots([1.0, d, p, i])).max() if np.isfinite([i, p, d]).all() else np.inf
                      for i, p, d in zip(gi, gp, gd)])
    fastest = float(speed.max())
    if not fastest < 2 * np.pi / dt:
        axis = int(np.argmax(speed))
        raise ValueError(f"gains: the error dynamics' fastest pole is {fastest:.4g} rad/s (axis {axis} of gamma1, "
                         f"gamma2, gamma3), not below the control loop's sampling rate 2pi/dt = {2 * np.pi / dt:.4g} "
                         "rad/s; lower gamma1, gamma2 or gamma3 there")


def check_law_numbers(numbers) -> None:
    """Refuse a `Gains.law` that is not {name: number} of numbers the registered laws declare,
    each inside its interval (`laws.Number.check`), naming the number."""
    if not isinstance(numbers, dict):
        raise ValueError(f"gains.law must be a mapping of the laws' numbers, got {type(numbers).__name__}")
    if not numbers:
        return  # nothing to look up (and no registry to import: coopjax.deploy runs without MuJoCo)
    for name, value in numbers.items():
        declared = _registry.law_number(name)
        if np.shape(value) != ():
            raise ValueError(f"gains.{name} must be one number, got shape {np.shape(value)}")
        declared.check(float(np.asarray(value, dtype=float)))


def check_schedule(schedule) -> None:
    """Refuse a schedule that is not (SCHEDULE_ROWS, B) with B = 0 or B >= 2, or not finite."""
    value = np.asarray(schedule, dtype=float)
    if value.ndim != 2 or value.shape[0] != SCHEDULE_ROWS or value.shape[1] == 1:
        raise ValueError(f"gains.schedule must have shape ({SCHEDULE_ROWS}, B) with B = 0 (no schedule) or B >= 2 "
                         f"knots (rows: sigma, gamma_d x {N_HUMAN_JOINTS}, gamma_k x {N_HUMAN_JOINTS}), "
                         f"got {value.shape}")
    if not np.all(np.isfinite(value)):
        raise ValueError("gains.schedule must be finite")


def compositions(gains: Gains):
    """Diagonals of Γ_I = Γ1 + Γ3Γ2Γ1 + Γ3, Γ_P = Γ2Γ1 + Γ3Γ1 + Γ3Γ2 + 2I and
    Γ_D = Γ1 + Γ2 + Γ3 (spec §3; diagonal gains commute).  Each (S,)."""
    g1, g2, g3 = gains.gamma1, gains.gamma2, gains.gamma3
    return g1 + g3 * g2 * g1 + g3, g2 * g1 + g3 * g1 + g3 * g2 + 2.0, g1 + g2 + g3


def error_poles(gains: Gains) -> np.ndarray:
    """(S, 3) closed-loop poles of each axis of the error dynamics
    e_I''' + Γ_D e_I'' + Γ_P e_I' + Γ_I e_I = 0 (spec §8 with f̃_H = 0), sorted."""
    gi, gp, gd = (np.asarray(x) for x in compositions(gains))
    return np.array([np.sort(np.roots([1.0, d, p, i]).real) for i, p, d in zip(gi, gp, gd)])


def gains_to_dict(gains: Gains) -> dict:
    """The JSON form: every field as numbers; the schedule (if any) as its knots and each
    gain's offsets (`schedule_to_dict`)."""
    out = {f: np.asarray(getattr(gains, f)).tolist() for f in PAPER_FIELDS}
    out |= {k: float(np.asarray(v)) for k, v in sorted(gains.law.items())}
    if np.shape(gains.schedule)[-1]:
        out["schedule"] = schedule_to_dict(gains.schedule)
    return out


def schedule_to_dict(schedule) -> dict:
    """{"knots": (B,), "sigma": (B,), "gamma_d": (7, B), "gamma_k": (7, B)} of a schedule."""
    value, j = np.asarray(schedule, dtype=float), N_HUMAN_JOINTS
    return {"knots": schedule_knots(value.shape[-1]).tolist(), "sigma": value[0].tolist(),
            "gamma_d": value[1:1 + j].tolist(), "gamma_k": value[1 + j:].tolist()}


def schedule_from_dict(values) -> np.ndarray:
    """(SCHEDULE_ROWS, B) from the form of `schedule_to_dict`, refusing what it is not, naming
    the key."""
    keys = ("knots", "sigma", "gamma_d", "gamma_k")
    if not isinstance(values, dict) or sorted(values) != sorted(keys):
        got = sorted(values) if isinstance(values, dict) else type(values).__name__
        raise ValueError(f"gains.schedule must be an object with keys {list(keys)}, got {got}")
    try:
        at = np.asarray(values["knots"], dtype=float)
        rows = {k: np.asarray(values[k], dtype=float) for k in keys[1:]}
    except (TypeError, ValueError):
        raise ValueError(f"gains.schedule entries must be numbers (knots and sigma: lists of B; gamma_d and "
                         f"gamma_k: {N_HUMAN_JOINTS} lists of B)") from None
    n = at.size
    if at.ndim != 1 or n < 2 or not np.allclose(at, schedule_knots(n)):
        raise ValueError(f"gains.schedule.knots must be B >= 2 saturation ratios evenly spread over "
                         f"[0, {SCHEDULE_R_MAX:g}] (e.g. {schedule_knots(5).tolist()}), got {values['knots']}")
    for k, want in (("sigma", (n,)), ("gamma_d", (N_HUMAN_JOINTS, n)), ("gamma_k", (N_HUMAN_JOINTS, n))):
        if rows[k].shape != want:
            raise ValueError(f"gains.schedule.{k} must have shape {want} (one offset per knot), "
                             f"got {rows[k].shape}")
    out = np.concatenate([rows["sigma"][None], rows["gamma_d"], rows["gamma_k"]])
    check_schedule(out)
    return out


def controller_from_dict(values: dict) -> dict[str, str]:
    """The controller a gains file records (`CONTROLLER_KEY`): {} where it records none, else
    {"allocation": name, "law": name} (either may be left out; the names are checked where
    they are used, `controllers.Choice`)."""
    record = values.get(CONTROLLER_KEY, {})
    if not isinstance(record, dict) or sorted(set(record) - set(CONTROLLER_FIELDS)) \
            or not all(isinstance(v, str) for v in record.values()):
        raise ValueError(f"gains.{CONTROLLER_KEY} must be an object with string entries among "
                         f"{list(CONTROLLER_FIELDS)}, e.g. {{\"allocation\": \"torque_weighted\", "
                         f"\"law\": \"freeze\"}}, got {record!r}")
    return dict(record)


def gains_from_dict(values: dict, n_arms: int | None = None, dtype=None) -> Gains:
    """Gains from a mapping of the fields; a missing or unknown key is an error naming it.
    The adaptive laws' numbers (`coopjax.laws`, e.g. "r_on") sit beside the paper's fields
    and may be left out (each law then takes its default), and so may the schedule (none)
    and the controller the gains are for (`controller_from_dict`)."""
    controller_from_dict(values)
    values = {k: v for k, v in values.items() if k != CONTROLLER_KEY}
    missing = [f for f in PAPER_FIELDS if f not in values]
    if missing:
        raise ValueError(f"gains are missing key(s) {missing}; required: {list(PAPER_FIELDS)}")
    numbers = _registry.law_numbers()
    unknown = sorted(set(values) - set(FIELDS) - set(numbers))
    if unknown:
        raise ValueError(f"gains have unknown key(s) {unknown}; allowed: {list(FIELDS) + [CONTROLLER_KEY]} and the "
                         f"adaptive laws' numbers {sorted(numbers)}")
    arrays = {"schedule": schedule_from_dict(values["schedule"]) if "schedule" in values else no_schedule()}
    for f in PAPER_FIELDS:
        if not _numbers(values[f]):
            raise ValueError(f"gains.{f} must be a number or a list of numbers, got {values[f]!r}")
        arrays[f] = np.asarray(values[f], dtype=float)
    law = {k: numbers[k].check(v) for k, v in values.items() if k in numbers}
    gains = Gains(**{f: jnp.asarray(a, dtype=dtype) for f, a in arrays.items()},
                  law={k: jnp.asarray(v, dtype=dtype) for k, v in law.items()})
    return validate(gains, n_arms)


def _numbers(value) -> bool:
    """A real number (not a bool) or a flat list of them."""
    if isinstance(value, (list, tuple, np.ndarray)):
        return all(is_real(v) for v in np.asarray(value, dtype=object).reshape(-1)) and np.ndim(value) <= 1
    return is_real(value)


def save_gains(gains: Gains, path: str | Path, controller: dict[str, str] | None = None) -> None:
    """The gains as JSON (`gains_to_dict`), with the controller they are for where given
    ({"allocation": ..., "law": ...}: a tuned controller is one file)."""
    record = {CONTROLLER_KEY: controller_from_dict({CONTROLLER_KEY: controller})} if controller else {}
    outputs.write_json(path, gains_to_dict(gains) | record)


def read_gains_file(path: str | Path) -> dict:
    """The JSON object of a gains file, or an error naming the file and what is wrong."""
    try:
        return outputs.read_json(path, f"a gains file: a JSON object with keys {list(FIELDS)}")
    except ValueError as err:
        raise ValueError(f"gains file {err}") from None


def load_gains(path: str | Path, n_arms: int | None = None, dtype=None) -> Gains:
    """Read a gains JSON file written by `save_gains` (or by hand) and validate it."""
    values = read_gains_file(path)
    try:
        return gains_from_dict(values, n_arms, dtype)
    except (TypeError, ValueError) as err:
        raise ValueError(f"gains file {path}: {err}") from None


def load_controller(path: str | Path) -> dict[str, str]:
    """The controller a gains file records (`controller_from_dict`; {} where none)."""
    values = read_gains_file(path)
    try:
        return controller_from_dict(values)
    except (TypeError, ValueError) as err:
        raise ValueError(f"gains file {path}: {err}") from None
