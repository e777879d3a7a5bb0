"""The training diverged share and the loss against the step for the three estimators, the
first-order one with diverged people scored by their approach and the first-order one with
the windup precursor in the objective (studies/estimators/run.sh), and their table."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
#: The first-order run: first/ once `run.sh first` has made it, else cpu_gradient/ (the same
#: settings and people, but a 100-step schedule: its learning rate decays more slowly).
FIRST = HERE / "first" if (HERE / "first" / "history.csv").exists() else HERE.parent / "cpu_gradient"
RUNS = {f"first-order ({FIRST.name})": FIRST, "zeroth-order": HERE / "zeroth", "blend": HERE / "blend",
        "first-order, diverged scored by approach": HERE / "approach",
        "first-order, windup precursor (w_f = 0.1 /N)": HERE / "windup"}


def history(folder: Path) -> list[dict]:
    with open(folder / "history.csv") as f:
        return [r for r in csv.DictReader(f) if r["loss"] and int(r["step"]) < 10]


def main() -> None:
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    lines = ["| estimator | " + " | ".join(f"step {k}" for k in range(10)) + " |", "|---" * 11 + "|"]
    for name, folder in RUNS.items():
        if not (folder / "history.csv").exists():
            continue
        rows = history(folder)
        steps = [int(r["step"]) for r in rows]
        share = [float(r["train_diverged_share"]) for r in rows]
        ax[0].plot(steps, share, "o-", label=name)
        ax[1].plot(steps, [float(r["loss"]) for r in rows], "o-", label=name)
        lines.append(f"| {name} | " + " | ".join(f"{s:.3f}" for s in share) + " |")
    ax[0].set_xlabel("step"); ax[0].set_ylabel("training people diverged (share)"); ax[0].legend()
    ax[1].set_xlabel("step"); ax[1].set_ylabel("training loss (1)")
    fig.tight_layout()
    fig.savefig(HERE / "diverged_share.png", dpi=110)
    (HERE / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
