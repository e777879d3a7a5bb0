"""Gradient against CMA-ES on the robust controller at each size: one table and one figure.

Reads the tuning runs of `studies/robust/run.sh` (gradient_N/ and cmaes_N/ for each size N
that ran, blend_N/ and the gradient's levers gradient_N_LEVER/ where they ran) and writes race.md (per run: search time, steps, scenario-seconds, compile time,
the best held-out validation loss and its attitude statistics, and each gradient run's best
loss relative to CMA-ES's at the same size) and race.png (`coopjax.plots.tuners_against_cost`: validation
loss against scenario-seconds and against search time).

The races on people inside the training ranges (`run.sh inside127`, `attitude127`,
`saturation127`, `val127`, `full127`) have their own tables and figures, race_inside.md / .png,
race_attitude.md / .png, race_saturation.md / .png, race_val64.md / .png and race_full.md / .png:
their validation people are another population, and the last four races' losses other
objectives or validations, or another gradient.

    python studies/robust/race.py [DIR]      (default studies/robust)
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

from coopjax import plots

TUNERS = ("gradient", "blend", "cmaes")  # blend: the gradient method with --estimator blend
#: The gradient runs with one lever changed (`run.sh lever127`): folder suffix -> what changed.
LEVERS = {"clip": "gradient, each person's share clipped to the median's norm (--person-clip 1)",
          "window01": "gradient, 0.1 s truncation windows (--window 0.1 --chunk 0.1)"}


def read_history(run: Path) -> list[dict]:
    with open(run / "history.csv", newline="") as f:
        return [{k: (float(v) if v not in ("", None) else None) for k, v in row.items()} for row in csv.DictReader(f)]


def best_row(history: list[dict]) -> dict:
    validated = [r for r in history if r.get("val_loss") is not None]
    return min(validated, key=lambda r: r["val_loss"])


def sizes(folder: Path, population: str = "") -> list[int]:
    """The sizes N with both gradient_N{population}/ and cmaes_N{population}/ finished."""
    found = {int(p.name.split("_")[1]) for p in folder.glob("*_*") if p.is_dir() and p.name.split("_")[1].isdigit()}
    return sorted(n for n in found
                  if all((folder / f"{t}_{n}{population}" / "history.csv").exists() for t in ("gradient", "cmaes")))


HEADER = ["| numbers | tuner | search (s) | steps | scenario-seconds | compile (s) | best validation loss (step) "
          "| validation attitude median / CVaR10 (mrad) | loss against CMA-ES's |", "|" + " --- |" * 9]


def row(n: int, tuner: str, history: list[dict], cmaes: float) -> str:
    """One run's line of the table: `cmaes` is CMA-ES's best validation loss at the same size."""
    last, b = history[-1], best_row(history)
    ratio = "" if tuner == "cmaes" else f"{100 * (b['val_loss'] / cmaes - 1):+.1f}%"
    return (f"| {n} | {tuner} | {last['wall_s'] - (last['compile_s'] or 0):.0f} | {int(last['step'])} | "
            f"{last['scenario_seconds']:,.0f} | {last['compile_s'] or 0:.0f} | {b['val_loss']:.4f} "
            f"({int(b['step'])}) | {1e3 * b['val_att_p50']:.1f} / {1e3 * b['val_att_cvar10']:.1f} | {ratio} |")


def write(folder: Path, name: str, lines: list[str], runs: dict) -> str:
    """NAME.md (the table) and NAME.png (`plots.tuners_against_cost` of the runs)."""
    plots.tuners_against_cost(runs, folder / f"{name}.png")
    text = "\n".join(lines) + "\n"
    (folder / f"{name}.md").write_text(text)
    return text


#: The races on people inside the training ranges, by folder suffix: `run.sh inside127`
#: (the default objective), `run.sh attitude127` (attitude weighted ten times more) and
#: `run.sh saturation127` (that, with the torque excess weighted ten times more),
#: `run.sh val127` (the attitude race validated on 64 people) and `run.sh full127` (the
#: attitude race with the gradient through the whole horizon).
INSIDE_RACES = ("inside", "attitude", "saturation", "val64", "full")


#: The gradient runs of an inside race with one lever changed, by folder suffix
#: (gradient_N_RACE_SUFFIX/; `run.sh decay127`, `run.sh fullval127`).
INSIDE_LEVERS = {"decay": "gradient, --steps 40 (learning rate decayed by step 40)",
                 "full": "gradient through the whole horizon (no truncation window)"}
#: Search times (s) at which `by_time` compares the tuners' best validation losses so far.
CHECKPOINTS = (600, 900, 1300, 1800, 2400)


def search_s(r: dict) -> float:
    return r["wall_s"] - (r["compile_s"] or 0)


def best_by(history: list[dict], seconds: float) -> float | None:
    """The best validation loss a run had reached within `seconds` of search, or None where it
    had validated nothing past its start by then."""
    rows = [r for r in history if r.get("val_loss") is not None and search_s(r) <= seconds]
    return min(r["val_loss"] for r in rows) if any(r["step"] > 0 for r in rows) else None


def by_time(runs: dict, cmaes_key: str, n: int) -> list[str]:
    """Each run's best validation loss within each of `CHECKPOINTS` seconds of search (where
    the run had got that far), and the gradient runs' against CMA-ES's at the same time."""
    cmaes = runs[cmaes_key]
    lines = []
    for name, history in runs.items():
        if not name.endswith(f", {n} numbers") or name == cmaes_key:
            continue
        for t in CHECKPOINTS:
            mine, theirs = best_by(history, t), best_by(cmaes, t)
            if search_s(history[-1]) < t or search_s(cmaes[-1]) < t or mine is None or theirs is None:
                continue
            lines.append(f"| {n} | {name.removesuffix(f', {n} numbers')} | {t} | {mine:.4f} | {theirs:.4f} "
                         f"| {100 * (mine / theirs - 1):+.1f}% |")
    return lines


def inside(folder: Path, race: str = "inside") -> str:
    """A race on people inside the training ranges (gradient_N_RACE/, cmaes_N_RACE/ for RACE
    in `INSIDE_RACES`, and the levers of `INSIDE_LEVERS`): race_RACE.md, with a second table
    of the best validation losses at equal search time (`by_time`), and race_RACE.png."""
    lines, runs, timed = list(HEADER), {}, []
    for n in sizes(folder, f"_{race}"):
        cmaes = best_row(read_history(folder / f"cmaes_{n}_{race}"))["val_loss"]
        tuners = [("gradient", f"gradient_{n}_{race}")]
        tuners += [(label, f"gradient_{n}_{race}_{suffix}") for suffix, label in INSIDE_LEVERS.items()
                   if (folder / f"gradient_{n}_{race}_{suffix}" / "history.csv").exists()]
        for tuner, run in [*tuners, ("cmaes", f"cmaes_{n}_{race}")]:
            runs[f"{tuner}, {n} numbers"] = history = read_history(folder / run)
            lines.append(row(n, tuner, history, cmaes))
        timed += by_time(runs, f"cmaes, {n} numbers", n)
    if timed:
        lines += ["", "Best validation loss within the same search time:", "",
                  "| numbers | gradient run | search (s) | its best validation loss | CMA-ES's | against CMA-ES's |",
                  "|" + " --- |" * 6, *timed]
    return write(folder, f"race_{race}", lines, runs)


def main(folder: Path) -> str:
    lines, runs = list(HEADER), {}
    for n in sizes(folder):
        tuners = [t for t in TUNERS if (folder / f"{t}_{n}" / "history.csv").exists()]
        tuners[-1:-1] = [f"gradient_{n}_{lever}" for lever in LEVERS
                         if (folder / f"gradient_{n}_{lever}" / "history.csv").exists()]
        cmaes = best_row(read_history(folder / f"cmaes_{n}"))["val_loss"]
        for tuner in tuners:
            history = read_history(folder / (tuner if tuner.startswith("gradient_") else f"{tuner}_{n}"))
            if tuner.startswith("gradient_"):
                tuner = LEVERS[tuner.rsplit("_", 1)[1]]
            runs[f"{tuner}, {n} numbers"] = history
            lines.append(row(n, tuner, history, cmaes))
    return write(folder, "race", lines, runs)


if __name__ == "__main__":
    here = Path(sys.argv[1] if len(sys.argv) > 1 else "studies/robust")
    print(main(here))
    for race in INSIDE_RACES:
        print(inside(here, race))
