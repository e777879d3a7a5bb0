"""A tuning run's checkpoint: everything needed to continue it, in one file written
atomically after every step (`save_checkpoint`), and its refusal of another run's file
(`load_checkpoint`)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from coopjax import outputs
from coopjax.tuning.config import FLAT, TuneConfig



CHECKPOINT = "checkpoint.npz"


@dataclasses.dataclass
class RunState:
    """Everything a run needs to continue: θ, the optimizer state, the next step, the best θ
    on validation (and its score and step) and the history so far."""

    theta: dict
    opt_state: object
    step: int
    best_theta: dict
    best_score: float
    best_step: int
    history: list


def save_checkpoint(folder: Path, state: RunState, config: TuneConfig, searcher) -> None:
    """checkpoint.npz (arrays and the history as JSON, one file, written atomically); the
    search's state as `searcher` (`coopjax.tuning.searchers.Searcher`) stores it."""
    arrays = {f"theta.{k}": np.asarray(v) for k, v in state.theta.items()}
    arrays |= {f"best.{k}": np.asarray(v) for k, v in state.best_theta.items()}
    arrays |= searcher.state_arrays(state.opt_state)
    meta = {"step": state.step, "best_score": state.best_score if math.isfinite(state.best_score) else None, "best_step": state.best_step,
            "config": config.to_json(), "history": state.history}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    outputs.write_npz(folder / CHECKPOINT, **arrays)


def load_checkpoint(folder: Path, config: TuneConfig, theta0: dict, opt_state0, searcher) -> RunState:
    """The run state saved in folder (the search's state restored by `searcher` against
    `opt_state0`, this run's initial one); refuses a corrupt file or one of another run.

    A larger ``steps`` than the checkpoint's extends the run (the usual way to go on with a
    finished run: the step its end only validated is then made; Adam's cosine schedule
    stretches over the new length from the step reached); every other changed setting, and
    fewer steps, are refused naming the setting."""
    path = folder / CHECKPOINT
    if not path.is_file():
        raise ValueError(f"--resume {folder}: no {CHECKPOINT} there")
    data = outputs.load_npz(path)
    try:
        meta = json.loads(bytes(data.pop("meta")).decode())
    except (KeyError, ValueError) as err:
        raise ValueError(f"--resume: {path} is corrupt or incomplete ({type(err).__name__}: {err})") from err
    saved = _flatten(TuneConfig.migrate_json(meta.get("config", {})))
    now = _flatten(config.to_json())
    defaults = _flatten(TuneConfig().to_json())  # a setting added since the checkpoint was written ran at its default
    saved_steps = int(saved.get("steps", defaults["steps"]))
    if now["steps"] < saved_steps:
        raise ValueError(f"--resume {folder}: the run has steps {saved_steps}; a resume may keep or extend it "
                         f"(--steps >= {saved_steps}), got {now['steps']}")
    diff = [k for k in now if k != "steps" and saved.get(k, defaults.get(k)) != now[k]]
    if diff:
        k = diff[0]
        raise ValueError(f"--resume {folder}: the checkpoint is of another run: {_setting(k)} is {saved.get(k)!r} "
                         f"there, {now[k]!r} now" + (f" (and {len(diff) - 1} more setting(s))" if len(diff) > 1 else ""))
    try:
        opt_state = searcher.restore(data, opt_state0)
    except ValueError as err:
        raise ValueError(f"--resume {folder}: {CHECKPOINT} {err}") from None
    theta, best = {}, {}
    for k, v in theta0.items():
        if np.shape(data.get(f"theta.{k}")) != np.shape(v) or np.shape(data.get(f"best.{k}")) != np.shape(v):
            raise ValueError(f"--resume {folder}: θ[{k}] in {CHECKPOINT} does not have the shape {np.shape(v)}")
        theta[k] = jnp.asarray(data[f"theta.{k}"], v.dtype)
        best[k] = jnp.asarray(data[f"best.{k}"], v.dtype)
    step = int(meta["step"])
    if now["steps"] > saved_steps and step == saved_steps + 1:  # finished: its last step was only validated
        step = saved_steps
    return RunState(theta=theta, opt_state=opt_state, step=step, best_theta=best,
                    best_score=float("inf") if meta["best_score"] is None else float(meta["best_score"]),
                    best_step=int(meta["best_step"]), history=meta["history"])


def _flatten(settings: dict) -> dict:
    """config.json's settings as {"part.field": value} (the laws' numbers as variant.numbers.NAME)."""
    flat = {}
    for key, value in settings.items():
        if isinstance(value, dict):
            flat |= {f"{key}.{k}": v for k, v in _flatten(value).items()}
        else:
            flat[key] = value
    return flat


def _setting(path: str) -> str:
    """A setting's path with the flag that sets it ("search.lr (--lr)")."""
    flags = {f"{part}.{field}": flat for flat, (part, field) in FLAT.items()} | {"dtype": "f32"}
    flag = flags.get(path, path if "." not in path else None)
    if path.startswith("variant.numbers."):
        flag = path.rsplit(".", 1)[1]
    return f"{path} (--{flag.replace('_', '-')})" if flag else path
