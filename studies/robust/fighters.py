"""Who is the tail past the training ranges, and what fixed gains can do about it
(the runs of fighters.sh).

Table 1: the five largest steady attitude errors of `robust` on the people past the ranges
(seed 502, one tick of delay), with what sets them apart: the stiffest shoulder or elbow,
the person's lag, the controller's load-mass error and the share of ticks with a saturated
joint.  Table 2: `robust`, the same set with its load-translation gains scaled, and with the
yielding law, on both populations: the steady error's median and CVaR10 (mean of the
worst 10%).

    python studies/robust/fighters.py > studies/robust/fighters.md
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from coopjax import controller

D = Path(__file__).resolve().parent / "fighters"
SETS = [("robust_freeze", "robust's gains, freeze law"), ("translation_x0.5", "translation gains x 0.5"),
        ("translation_x0.35", "translation gains x 0.35"), ("translation_x0.2", "translation gains x 0.2"),
        ("yielding", "the same gains, yielding law with T_y = 0.5 s, κ = 0.3 (they yield under saturation only)")]
MASS = controller.PAPER_LOAD_MASS  # kg, the load the sampled model masses are relative to


def tail_table(folder: Path, n: int = 5) -> list[str]:
    p = np.load(folder / "per_scenario.npz")
    att, pos = 1e3 * p["steady_norm_rmse"][:, 1], 1e3 * p["steady_norm_rmse"][:, 0]
    stiff = p["human_stiffness"][:, :4].max(1)
    sat = p["saturated_share"]
    worst = np.argsort(-att)[:n]
    rest = np.setdiff1d(np.arange(len(att)), worst)
    lines = ["| person | attitude (mrad) | position (mm) | stiffest shoulder/elbow joint (N m/rad) | lag (s) "
             "| model mass error | ticks with a joint saturated |", "|" + " --- |" * 7]
    for i in worst:
        lines.append(f"| {p['person'][i]} | {att[i]:.1f} | {pos[i]:.1f} | {stiff[i]:.0f} | {p['human_follow_time'][i]:.2f} "
                     f"| {p['model_mass'][i] / MASS - 1:+.0%} | {sat[i]:.0%} |")
    lines.append(f"| the other {len(rest)}, median | {np.median(att[rest]):.1f} | {np.median(pos[rest]):.1f} "
                 f"| {np.median(stiff[rest]):.0f} | {np.median(p['human_follow_time'][rest]):.2f} "
                 f"| {np.median(p['model_mass'][rest] / MASS - 1):+.0%} | {np.median(sat[rest]):.0%} |")
    return lines


def with_laws(folder: Path) -> tuple[dict, dict, list[str], int]:
    """One Monte Carlo folder's steady attitude and position statistics with the adaptive laws,
    their table cells (median / CVaR10 in mrad and mm) and the people diverged."""
    w = json.loads((folder / "montecarlo.json").read_text())["cases"]["with"]
    a, x = w["steady_attitude_rad"], w["steady_position_m"]
    cells = [f"{1e3 * a['p50']:.1f} / {1e3 * a['cvar']:.1f}", f"{1e3 * x['p50']:.1f} / {1e3 * x['cvar']:.1f}"]
    return a, x, cells, round(a["diverged_share"] * a["count"])


def tradeoff_table() -> list[str]:
    lines = ["| gains | training ranges (seed 501): attitude median / CVaR10 (mrad) | position median / CVaR10 (mm) "
             "| past them (seed 502): attitude median / CVaR10 (mrad) | position median / CVaR10 (mm) | diverged |",
             "|" + " --- |" * 6]
    for name, label in SETS:
        if not (D / f"{name}_beyond" / "montecarlo.json").is_file():
            continue
        cells, diverged = [], 0
        for pop in ("inside", "beyond"):
            _, _, c, d = with_laws(D / f"{name}_{pop}")
            cells, diverged = cells + c, diverged + d
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {diverged} of 64 |")
    return lines


def main() -> str:
    out = ["The tail of `robust`'s gains with the freeze law past the training ranges (32 people, seed 502, one tick of delay, 20 s, "
           "float64, with the adaptive laws):", "", *tail_table(D / "robust_freeze_beyond"), "",
           "Fixed gains trade the tail for position: `robust`'s gains (freeze law) with their load-translation gains "
           "(Γ1, Γ2, Γ3 of x, y, z) scaled, and the yielding law (32 people each, 20 s, float64, with the laws):", "", *tradeoff_table()]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(main(), end="")
