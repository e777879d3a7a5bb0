"""Monte Carlo run folders as one Markdown table: per folder its population, gains and
controller, the people diverged with the adaptive laws, the paired change of the steady
attitude error, and the steady attitude error with and without the laws.

    python studies/robust/controllers_table.py DIR [DIR...]   (a DIR of run folders, or run folders)

Writes table.md into the first DIR when it holds run folders; prints the table.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def folders(paths: list[Path]) -> list[Path]:
    out = []
    for p in paths:
        out += [p] if (p / "montecarlo.json").exists() else sorted(q.parent for q in p.glob("*/montecarlo.json"))
    return out


def mrad(x) -> str:
    return "-" if x is None else f"{1e3 * x:.1f}"


def row(folder: Path) -> str:
    s = json.loads((folder / "montecarlo.json").read_text())
    n = s["n_people"]
    population = "past the ranges" if s.get("ranges") == "beyond" else "training ranges"
    population += f", seed {s['seed']}" + (f", {s['delay_ticks']} tick of delay" if s.get("delay_ticks") else "")
    gains = Path(str(s["gains"])).parent.name if str(s["gains"]).endswith(".json") else s["gains"]
    w, wo = s["cases"].get("with", {}), s["cases"].get("without", {})
    att = w.get("steady_attitude_rad", {})
    diverged = round(att.get("diverged_share", 0.0) * n)
    p = s.get("paired") or {}
    paired = (f"{p['attitude_change_median_pct']:+.1f}% ({p['people']}; p5 {p['attitude_change_p5_pct']:+.1f}%, "
              f"p95 {p['attitude_change_p95_pct']:+.1f}%)") if p.get("people") else "-"
    base = wo.get("steady_attitude_rad", {})
    fallback = s.get("people_in_fallback", {}).get("with", {}).get("people")
    return (f"| {population} | {gains} | {s['allocation']}, {s['law']} | {diverged} of {n} | {paired} | "
            f"{mrad(att.get('p50'))} / {mrad(att.get('cvar'))} | {mrad(base.get('p50'))} / {mrad(base.get('cvar'))} | "
            f"{'-' if fallback is None else fallback} |")


def main(paths: list[Path]) -> str:
    lines = ["| population | gains | allocation, law | diverged with the laws | paired change (people; p5, p95) | "
             "steady attitude with the laws, median / CVaR10 (mrad) | without the laws, median / CVaR10 (mrad) | "
             "people in allocation fallback |", "|" + " --- |" * 8]
    lines += [row(f) for f in folders(paths)]
    text = "\n".join(lines) + "\n"
    if not (paths[0] / "montecarlo.json").exists():
        (paths[0] / "table.md").write_text(text)
    return text


if __name__ == "__main__":
    print(main([Path(a) for a in sys.argv[1:]] or [Path("studies/robust/controllers")]))
