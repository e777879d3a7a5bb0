"""Tracking metrics of closed-loop trajectories: the paper's Table II and error norms.

RMSE per component of x = [s; Θ; p_1; ...; p_n] over the transient (t < 5 s, the paper's
split) and the steady state (t >= 5 s), the variation with the adaptive laws in %, and the
RMSE of the position and attitude error norms.  Diverged scenarios are excluded from
every statistic (and counted), so that one bad case cannot turn a batch statistic into NaN.
Array functions are pure jnp (differentiable, usable as tuning losses); the table helpers
return plain Python for printing and files.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from coopjax.controller import wrap_angle

TRANSIENT_END = 5.0  # s, the paper's split between transient and steady state (footnote 4)


def transient_end_for(horizon: float) -> float:
    """The transient/steady split (s) for a run of `horizon` seconds: the paper's
    TRANSIENT_END for runs of at least twice that, else half the run, so that both
    windows hold ticks."""
    return TRANSIENT_END if horizon >= 2 * TRANSIENT_END else 0.5 * horizon


def component_names(n_arms: int) -> list[str]:
    """Names of the S components of x, in order."""
    names = ["s_x", "s_y", "s_z", "roll", "pitch", "yaw"]
    for i in range(1, n_arms + 1):
        names += [f"p{i}_x", f"p{i}_y", f"p{i}_z"]
    return names


def tracking_error(x: jax.Array, x_ref: jax.Array) -> jax.Array:
    """(..., T, S) e_P = x_r - x with the attitude entries wrapped to (-π, π]."""
    e = jnp.asarray(x_ref) - jnp.asarray(x)
    return e.at[..., 3:6].set(wrap_angle(e[..., 3:6]))


def _window(t, regime, transient_end):
    if regime == "transient":
        return t < transient_end
    if regime == "steady":
        return t >= transient_end
    if regime == "all":
        return jnp.ones_like(t, dtype=bool)
    raise ValueError(f"regime must be 'transient', 'steady' or 'all', got {regime!r}")


def rmse(traj, regime: str = "steady", transient_end: float = TRANSIENT_END) -> jax.Array:
    """(..., S) RMSE per component of one trajectory or a batch (leading axes kept), over
    t < transient_end ("transient"), t >= transient_end ("steady") or "all"."""
    w = _window(traj.t, regime, transient_end).astype(traj.x.dtype)
    e = tracking_error(traj.x, traj.x_ref)
    return jnp.sqrt(jnp.sum(w[..., None] * e**2, axis=-2) / jnp.sum(w, axis=-1)[..., None])


def norm_rmse(traj, regime: str = "steady", transient_end: float = TRANSIENT_END) -> jax.Array:
    """(..., 2) RMSE of |e_s| (m) and |e_Θ| (rad), the position and attitude error norms."""
    w = _window(traj.t, regime, transient_end).astype(traj.x.dtype)
    e = tracking_error(traj.x, traj.x_ref)
    sq = jnp.stack([jnp.sum(e[..., :3] ** 2, -1), jnp.sum(e[..., 3:6] ** 2, -1)], -1)
    return jnp.sqrt(jnp.sum(w[..., None] * sq, axis=-2) / jnp.sum(w, axis=-1)[..., None])


def pooled(values_sq_mean: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Pool per-scenario mean squares over the valid scenarios into one RMSE."""
    valid = np.asarray(valid, bool)
    if not valid.any():
        return np.full(values_sq_mean.shape[1:], np.nan)
    return np.sqrt(np.mean(values_sq_mean[valid], axis=0))


def table_ii(batch_without, batch_with) -> dict:
    """The paper's Table II from two batches of trajectories (the same scenarios without
    and with the adaptive laws).  RMSE per component pooled over the non-diverged
    scenarios of each batch, for the transient and the steady state, and the variation
    (with - without) / without in %.  Also the error-norm RMSEs and diverged counts."""
    out = {"components": component_names((np.shape(batch_with.x)[-1] - 6) // 3)}
    for name, batch in (("without", batch_without), ("with", batch_with)):
        valid = ~np.asarray(batch.diverged).reshape(-1)
        out[f"diverged_{name}"] = int((~valid).sum())
        for regime in ("transient", "steady"):
            r = np.asarray(rmse(batch, regime)).reshape(-1, len(out["components"]))
            out[f"{regime}_{name}"] = pooled(r**2, valid).tolist()
            nr = np.asarray(norm_rmse(batch, regime)).reshape(-1, 2)
            out[f"{regime}_norm_{name}"] = pooled(nr**2, valid).tolist()
    for regime in ("transient", "steady"):
        for key in (regime, f"{regime}_norm"):
            a, b = np.asarray(out[f"{key}_without"]), np.asarray(out[f"{key}_with"])
            out[f"{key}_variation_pct"] = (100.0 * (b - a) / a).tolist()
    return out


def format_number(value, spec: str = ".4f") -> str:
    """`value` formatted by `spec`, or "n/a" for a statistic that has none: NaN, or null in
    a results file read back (a steady state over no tick, e.g. in a run of 5 s or less)."""
    if value is None or not np.isfinite(value):
        return "n/a"
    return format(value, spec)


def format_table_ii(table: dict) -> str:
    """Table II as Markdown: RMSE [m, rad], rows transient/steady x without/with/variation."""
    comps = table["components"] + ["|e_s|", "|e_Θ|"]
    lines = ["| regime | case | " + " | ".join(comps) + " |", "|" + " --- |" * (len(comps) + 2)]
    for regime, label in (("transient", "transient (t < 5 s)"), ("steady", "steady state (t >= 5 s)")):
        for case, fmt in (("without", ".4f"), ("with", ".4f"), ("variation_pct", "+.1f")):
            vals = table[f"{regime}_{case}"] + table[f"{regime}_norm_{case}"]
            name = {"without": "without adaptive", "with": "with adaptive", "variation_pct": "variation (%)"}[case]
            lines.append(f"| {label} | {name} | " + " | ".join(format_number(v, fmt) for v in vals) + " |")
    return "\n".join(lines)
