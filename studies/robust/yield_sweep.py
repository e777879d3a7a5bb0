"""The yielding law's numbers against robust's attitude targets, on fighters.sh's populations
(the runs of yield_sweep.sh).  For each (T_y, κ): the steady attitude median and CVaR10 (mean
of the worst 10%) with the adaptive laws in the training ranges (seed 501) and past them
(seed 502), the position's, and the worst ratio to the targets (inside 3 / 5 mrad, past 10 /
30 mrad); the pair with the smallest worst ratio is marked.

    python studies/robust/yield_sweep.py > studies/robust/yield_sweep.md
"""

from __future__ import annotations

from pathlib import Path

from fighters import with_laws  # the same cells as fighters.md's table (this folder is on sys.path)

D = Path(__file__).resolve().parent / "yield_sweep"
TARGETS = {"inside": (3e-3, 5e-3), "beyond": (10e-3, 30e-3)}  # rad: median, CVaR10


def row(folder_of) -> tuple[float, list[str], int]:
    cells, worst, diverged = [], 0.0, 0
    for pop, (median_target, tail_target) in TARGETS.items():
        a, _, c, d = with_laws(folder_of(pop))
        worst = max(worst, a["p50"] / median_target, a["cvar"] / tail_target)
        cells, diverged = cells + c, diverged + d
    return worst, cells, diverged


def main() -> None:
    rows = []
    for inside in sorted(D.glob("T*_K*_inside")):
        name = inside.name.removesuffix("_inside")
        if not (D / f"{name}_beyond" / "montecarlo.json").is_file() or not (inside / "montecarlo.json").is_file():
            continue
        t, k = name[1:].split("_K")
        worst, cells, diverged = row(lambda pop, n=name: D / f"{n}_{pop}")
        rows.append((float(t), float(k), worst, cells, diverged))
    best = min(rows, key=lambda r: r[2])
    print("`robust`'s gains with the yielding law at each yield_time T_y and yield_floor κ (32 people each, 20 s, "
          "float64, with the adaptive laws; `bash studies/robust/yield_sweep.sh`):\n")
    print("| T_y (s) | κ | training ranges (seed 501): attitude median / CVaR10 (mrad) | position median / CVaR10 (mm) "
          "| past them (seed 502): attitude median / CVaR10 (mrad) | position median / CVaR10 (mm) | diverged "
          "| worst ratio to the targets |")
    print("|" + " --- |" * 8)
    for t, k, worst, cells, diverged in sorted(rows):
        mark = "**" if (t, k) == best[:2] else ""
        print(f"| {mark}{t:g}{mark} | {mark}{k:g}{mark} | " + " | ".join(cells) + f" | {diverged} of 64 | {worst:.2f} |")
    print(f"\nSmallest worst ratio to the targets (inside 3 / 5 mrad, past 10 / 30 mrad): T_y = {best[0]:g} s, "
          f"κ = {best[1]:g} ({best[2]:.2f}).")


if __name__ == "__main__":
    main()
