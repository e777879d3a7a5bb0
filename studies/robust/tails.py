"""Whose error makes the tail: each tuned set's held-out people split by whether they hold the load.

For each run folder of `studies/robust` with held-out reports (RUN/heldout/ and RUN/beyond/,
written by `run.sh heldout` and `run.sh heldout_inside`), the steady attitude statistics
with and without the adaptive laws for the people who hold the load and for those who do
not (no interaction: the laws then estimate a human wrench that is not there), from the
report's per-person arrays through `montecarlo.summarize(..., holds=...)`.  Writes tails.md.

    python studies/robust/tails.py [DIR]      (default studies/robust)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from coopjax import montecarlo

POPULATIONS = {"heldout": "training ranges, 64 people (seed 77)",
               "beyond": "past them, one tick of delay, 32 people (seed 78)",
               # a run resumed to a larger budget keeps its earlier set's reports beside the new
               "heldout_1300s": "training ranges, 64 people (seed 77), its set after 1,300 s",
               "beyond_1300s": "past them, one tick of delay, 32 people (seed 78), its set after 1,300 s"}
GROUPS = {"holds": "hold the load", "no_interaction": "no interaction"}


def split(report: Path) -> dict:
    """The `by_interaction` summary of one Monte Carlo report folder."""
    with np.load(report / "per_scenario.npz") as f:
        metrics = {k: f[k] for k in f.files}
    return montecarlo.summarize(metrics, holds=metrics["human_holds"])["by_interaction"]


def table(folder: Path) -> str:
    lines = ["| tuned set | population | people | attitude without the laws, median / CVaR10 (mrad) "
             "| with them, median / CVaR10 (mrad) | lowered by the laws |", "|" + " --- |" * 6]
    for run in sorted(p for p in folder.iterdir() if p.is_dir()):
        for population, label in POPULATIONS.items():
            if not (run / population / "per_scenario.npz").exists():
                continue
            for group, entry in split(run / population).items():
                att = {case: entry[case]["steady_attitude_rad"] for case in ("without", "with")}
                p = entry["paired"]
                lines.append(f"| {run.name} | {label} | {GROUPS[group]} ({entry['people']}) | "
                             + " | ".join(f"{1e3 * att[c]['p50']:.1f} / {1e3 * att[c]['cvar']:.1f}"
                                          for c in ("without", "with"))
                             + f" | {100 * p['attitude_improved_share']:.0f}% |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent
    text = table(folder)
    (folder / "tails.md").write_text(text)
    print(text)
