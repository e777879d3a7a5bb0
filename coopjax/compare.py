"""`coopjax compare`: gain sets side by side on the same held-out people (the tuning study's table).

Each entry is a gain set's Monte Carlo folder (`coopjax montecarlo --gains ...`: the same
people with and without the adaptive laws) and, for a tuned set, the tuning run that made
it.  The table gives, with the adaptive laws on: the diverged share; the median, p95 and
CVaR10 of the steady attitude-norm and position-norm RMSE (over the people who stay
bounded); the saturated share of the ticks (median); the stability margin (the spectral
radius of the error dynamics at the grasp equilibrium, `coopjax.margin`, over the first
`margin_n` people; < 1 is locally stable); the paired change of the attitude-norm RMSE
against the same people without the adaptive laws; and what the tuner spent (simulated
scenario-seconds, wall time, and of it the search time: wall less compiling).  The figure
puts every run's held-out loss against its scenario-seconds on one axis and against its
search time on the other.

Every entry must hold the same people (seed, count, duration, precision): the command
refuses a mix and names the field.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np

from coopjax import batch
from coopjax import controllers
from coopjax import experiments
from coopjax import gains
import coopjax.montecarlo
from coopjax import outputs
from coopjax import plots
from coopjax import rollout
from coopjax import tuning

#: Fields of montecarlo.json that say which people a folder holds and how they ran (the
#: precision, the physics backend), with the values of folders written before a field existed.
PEOPLE_FIELDS = {"seed": None, "n_people": None, "duration_s": None, "dtype": None, "ranges": "training",
                 "delay_ticks": 0, "backend": "jax"}


@dataclasses.dataclass(frozen=True)
class Entry:
    """One gain set: its name, its Monte Carlo folder and (tuned sets) its tuning run folder."""

    name: str
    montecarlo: Path
    run: Path | None = None

    @staticmethod
    def parse(text: str) -> Entry:
        """NAME=MONTECARLO_DIR[,RUN_DIR] (the --entry syntax; the name may hold '=', as in
        "σ = 500", the folders may not)."""
        name, sep, rest = text.rpartition("=")
        name = name.strip()
        if not sep or not name or not rest:
            raise ValueError(f"--entry must be NAME=MONTECARLO_DIR[,RUN_DIR], got {text!r}")
        mc, _, run = rest.partition(",")
        return Entry(name, Path(mc), Path(run) if run else None)


def _read_montecarlo(folder: Path) -> dict:
    path = folder / "montecarlo.json"
    if not path.is_file():
        raise ValueError(f"--entry {folder}: no montecarlo.json there (run `coopjax montecarlo --out {folder}`)")
    manifest = folder / outputs.MANIFEST
    if manifest.is_file():
        record = outputs.read_json(manifest, "the Monte Carlo's manifest")
        if not record.get("complete"):
            raise ValueError(f"--entry {folder}: the Monte Carlo there is incomplete ({manifest} says complete: "
                             f"false); finish it with `coopjax montecarlo ... --resume {folder}` first")
    report = outputs.read_json(path, "the Monte Carlo's report")
    if "with" not in report.get("cases", {}) or "without" not in report["cases"]:
        raise ValueError(f"--entry {folder}: the Monte Carlo needs both cases, with and without the adaptive laws")
    return report


def _read_history(run: Path) -> list[dict]:
    path = run / "history.csv"
    if not path.is_file():
        raise ValueError(f"--entry run folder {run}: no history.csv there (a finished `coopjax tune` run)")
    with open(path) as f:
        return [{k: (float(v) if v not in ("", None) else None) for k, v in r.items()} for r in csv.DictReader(f)]


def entry_controller(name: str, report: dict, default: controllers.Choice | None = None) -> controllers.Controller:
    """The controller an entry's Monte Carlo ran, with its gains (`report_gains`, in
    `TABLE_DTYPE`): the one its montecarlo.json records, else `default` (the
    --allocation/--law/--effort-scale flags of `coopjax compare`, for folders written before
    the record existed), else the paper's."""
    gain_set = report_gains(name, report)
    if "allocation" in report:
        return controllers.from_record(gain_set, report, TABLE_DTYPE, source=str(report["gains"]))
    return (default or controllers.Choice()).resolve(gain_set, TABLE_DTYPE)


def row(name: str, report: dict, history: list[dict] | None = None, radius: np.ndarray | None = None,
        controller: controllers.Controller | None = None) -> dict:
    """The table's numbers for one entry (see the module docstring): its Monte Carlo
    report, the history of the run that made it (if tuned), its people's stability
    margins (if computed) and its controller (`entry_controller`)."""
    w, wo = report["cases"]["with"], report["cases"]["without"]
    controller = controller or entry_controller(name, report)
    out = {"name": name, "gains": report["gains"], "people": report["n_people"], **controller.to_json(),
           "controller": controller.label,
           "diverged_share": w["steady_attitude_rad"]["diverged_share"],
           "diverged_share_without": wo["steady_attitude_rad"]["diverged_share"]}
    for key, metric in (("att", "steady_attitude_rad"), ("pos", "steady_position_m")):
        for stat in ("p50", "p95", "cvar"):
            out[f"{key}_{stat}"] = w[metric][stat]
            out[f"{key}_{stat}_without"] = wo[metric][stat]
    out["saturated_p50"] = w["saturated_share"]["p50"]
    out["saturated_p50_without"] = wo["saturated_share"]["p50"]
    if "diverged_by_saturation_quarter" in report:
        out["diverged_by_saturation_quarter"] = report["diverged_by_saturation_quarter"]["diverged_share"]
    out |= {f"paired_{k}": v for k, v in report["paired"].items()}
    if radius is not None:
        out |= {"margin_p50": float(np.median(radius)), "margin_max": float(np.max(radius)),
                "margin_unstable_share": float(np.mean(radius >= 1.0)), "margin_people": len(radius)}
    if history is not None:
        last = history[-1]
        out |= {"scenario_seconds": last["scenario_seconds"], "wall_s": last["wall_s"]}
        if last.get("compile_s") is not None:
            out["search_s"] = last["wall_s"] - last["compile_s"]
    return out


#: The precision of the margins and the gains table, whatever precision the runs had (the
#: margin is a property of the gains and the person, and the command runs in float64).
TABLE_DTYPE = np.dtype(np.float64)


def margin_people(report: dict, n: int, controller: controllers.Controller | None = None
                  ) -> tuple[batch.Setup, object]:
    """The setup and the first n people of a report's Monte Carlo (its seed, ranges and
    delay) with `controller` (default the paper's), for their stability margins, in
    `TABLE_DTYPE`."""
    dtype = TABLE_DTYPE
    loop = rollout.LoopConfig(delay_ticks=report.get("delay_ticks", PEOPLE_FIELDS["delay_ticks"]))
    setup = experiments.paper_setup(experiments.DURATION, dtype, controller, loop=loop)
    ranges = coopjax.montecarlo.named_ranges(report.get("ranges", PEOPLE_FIELDS["ranges"]))
    people = coopjax.montecarlo.sample_scenarios(report["seed"], report["n_people"], ranges, dtype=dtype)
    return setup, batch.take(people, range(min(n, report["n_people"])))


def check_same_people(reports: dict[str, dict]) -> None:
    """Refuse entries whose Monte Carlo folders hold different people, or the same people run
    in another precision or on another physics backend."""
    first_name, first = next(iter(reports.items()))
    for name, rep in reports.items():
        for field, default in PEOPLE_FIELDS.items():
            mine, theirs = rep.get(field, default), first.get(field, default)
            if mine != theirs:
                raise ValueError(f"--entry {name} holds other people than {first_name}: {field} is {mine!r} "
                                 f"there, {theirs!r} in {first_name}")


def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}%"


def _milli(x) -> str:  # rad -> mrad, m -> mm
    return "n/a" if x is None else f"{1e3 * x:.1f}"


def _label(r: dict) -> str:
    """An entry's name, with its controller where it is not the paper's (`Controller.label`)."""
    controller = r.get("controller", "paper")
    return r["name"] if controller == "paper" else f"{r['name']} [{controller}]"


def table_markdown(rows: list[dict]) -> str:
    """The study's table (units in the header)."""
    margin = any("margin_p50" in r for r in rows)
    head = ["gains", "diverged (adaptive on)", "steady attitude RMSE median / p95 / CVaR10 (mrad)",
            "without the adaptive laws (mrad)", "steady position RMSE median / p95 / CVaR10 (mm)",
            "saturated ticks, median with (without) the laws", "paired attitude change (median; improved)"]
    head += ["stability margin median / max (unstable)"] if margin else []
    head += ["tuner's scenario-seconds", "tuner's wall time (s), of it searching"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in rows:
        change = r.get("paired_attitude_change_median_pct")
        cells = [_label(r), _pct(r["diverged_share"]),
                 f"{_milli(r['att_p50'])} / {_milli(r['att_p95'])} / {_milli(r['att_cvar'])}",
                 f"{_milli(r['att_p50_without'])} / {_milli(r['att_p95_without'])} / {_milli(r['att_cvar_without'])}",
                 f"{_milli(r['pos_p50'])} / {_milli(r['pos_p95'])} / {_milli(r['pos_cvar'])}",
                 _pct(r["saturated_p50"]) + (f" ({_pct(r['saturated_p50_without'])})" if "saturated_p50_without" in r
                                             else ""),
                 ("n/a" if change is None else f"{change:+.1f}% ({r['paired_people']} people; "
                  f"{_pct(r.get('paired_attitude_improved_share'))} improved)")]
        if margin:
            cells.append(f"{r['margin_p50']:.4f} / {r['margin_max']:.4f} ({_pct(r['margin_unstable_share'])} of "
                         f"{r['margin_people']})" if "margin_p50" in r else "n/a")
        cells += [f"{r['scenario_seconds']:,.0f}" if "scenario_seconds" in r else "-",
                  (f"{r['wall_s']:,.0f}" + (f" ({r['search_s']:,.0f})" if "search_s" in r else "")
                   if "wall_s" in r else "-")]
        lines.append("| " + " | ".join(cells) + " |")
    quarters = [r for r in rows if r.get("diverged_by_saturation_quarter")]
    if quarters:
        lines += ["", "Diverged with the adaptive laws by quarter of the people's saturated share without them "
                      "(lowest quarter first):", "",
                  "| gains | Q1 | Q2 | Q3 | Q4 |", "|" + " --- |" * 5]
        lines += [f"| {_label(r)} | "
                  + " | ".join(_pct(v) for v in r["diverged_by_saturation_quarter"]) + " |" for r in quarters]
    return "\n".join(lines)


#: Axes whose error poles the gains table shows (spec §9's axis groups): index, name.
POLE_AXES = ((0, "position"), (3, "roll/pitch"), (5, "yaw"), (6, "arm points x, y"), (8, "arm points z"))


def gains_table(gain_sets: dict, dt: float = 0.01) -> str:
    """What the gain sets are, side by side: the error poles of spec §9 per axis group
    (rad/s, the error dynamics with a perfect human-wrench estimate), σ, and the Euler
    factors Γ σ dt of the adaptive laws (their median over the joints)."""
    head = ["gains"] + [f"poles {name} (rad/s)" for _, name in POLE_AXES] + ["σ", "Γ_d σ dt", "Γ_K σ dt"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for name, g in gain_sets.items():
        poles = gains.error_poles(g)
        sigma = float(np.asarray(g.sigma))
        cells = [name] + [", ".join(f"{p:.3g}" for p in poles[i]) for i, _ in POLE_AXES]
        cells += [f"{sigma:.4g}", f"{np.median(np.asarray(g.gamma_d)) * sigma * dt:.3f}",
                  f"{np.median(np.asarray(g.gamma_k)) * sigma * dt:.3f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def tradeoff_points(rows: list[dict]) -> list[tuple[str, float, float]]:
    """(name, diverged share with the adaptive laws (%), median paired attitude change (%))
    per row of `main_job`'s table; a row with no person bounded in both runs is left out."""
    points = []
    for r in rows:
        y = r.get("paired_attitude_change_median_pct")
        if y is not None and np.isfinite(y):
            points.append((r["name"], 100.0 * r["diverged_share"], float(y)))
    return points


def report_gains(name: str, report: dict) -> gains.Gains:
    """The gain set a Monte Carlo report ran, in `TABLE_DTYPE`: the values it recorded
    (``gain_values``: they travel with the folder, e.g. from the GPU machine), else its
    ``gains`` (a name or file)."""
    if "gain_values" in report:
        return gains.gains_from_dict(report["gain_values"], n_arms=2, dtype=TABLE_DTYPE)
    try:
        return controllers.named_gains(report["gains"], TABLE_DTYPE)
    except ValueError as err:  # `load_gains` names a missing or unreadable file in a ValueError
        raise ValueError(f"--entry {name}: its montecarlo.json records no gain_values and its gains "
                         f"{report['gains']!r} cannot be read: {err}") from None


def main_job(entries: list[Entry], out: Path, margin_n: int = 0, choice: controllers.Choice | None = None) -> dict:
    """Write compare.json, compare.md, tradeoff.png (`plots.divergence_tradeoff`) and
    (where tuning runs are named) tuners.png into out.  Each entry's controller is the one
    its Monte Carlo recorded (`entry_controller`; `choice`, the flags' controller, for
    folders without the record).
    Every folder and gains file is read before the margins are computed."""
    if not entries:
        raise ValueError("--entry: name at least one gain set")
    if margin_n < 0:
        raise ValueError(f"--margin-n must be >= 0, got {margin_n}")
    names = [e.name for e in entries]
    if len(set(names)) < len(names):
        raise ValueError(f"--entry names must differ, got {names}")
    reports = {e.name: _read_montecarlo(e.montecarlo) for e in entries}
    check_same_people(reports)
    histories = {e.name: _read_history(e.run) for e in entries if e.run is not None}
    gain_sets = {name: report_gains(name, rep) for name, rep in reports.items()}
    runs = {name: entry_controller(name, rep, choice) for name, rep in reports.items()}
    # every entry read: only now is the folder claimed (another run's folder is refused, and
    # a bad entry leaves nothing behind)
    settings = {"entries": [[e.name, str(e.montecarlo), str(e.run) if e.run else None] for e in entries],
                "margin_n": margin_n, "variant": choice.to_json() if choice else None}
    out = outputs.claim_folder(out, "coopjax compare")
    outputs.write_manifest(out, "coopjax compare", settings, complete=False)
    people = next(iter(reports.values()))
    radii = {}
    if margin_n:  # every entry holds the same people (checked above)
        kinds = {name: (c.config, c.effort_scale) for name, c in runs.items()}  # what the margins' setup needs
        setups = {kind: margin_people(people, margin_n, runs[name]) for name, kind in reversed(kinds.items())}
        radii = {name: tuning.margins(setups[kinds[name]][0], gain_set, setups[kinds[name]][1])
                 for name, gain_set in gain_sets.items()}
    rows = [row(name, rep, histories.get(name), radii.get(name), runs[name]) for name, rep in reports.items()]
    report = {"entries": [{"name": e.name, "montecarlo": str(e.montecarlo), "run": str(e.run) if e.run else None}
                          for e in entries], "rows": rows}
    files = [outputs.write_json(out / "compare.json", report)]
    text = (f"Held-out people: {people['n_people']} (seed {people['seed']}, ranges {people.get('ranges', 'training')}, "
            f"delay {people.get('delay_ticks', 0)} ticks), {people['duration_s']:g} s, {people['dtype']}, physics on "
            f"{people.get('backend', 'jax')}; RMSEs over "
            "the steady window and the people who stay bounded.\n\n"
            + table_markdown(rows) + "\n\nThe gain sets (spec §9's error poles, σ and the adaptive laws' Euler "
            "factors):\n\n" + gains_table(gain_sets) + "\n")
    files.append(outputs.write_text(out / "compare.md", text))
    files.append(plots.divergence_tradeoff(tradeoff_points(rows), out / "tradeoff.png"))
    if histories:
        files.append(plots.tuners_against_cost(histories, out / "tuners.png"))
    report["files"] = [str(f) for f in files]
    outputs.write_manifest(out, "coopjax compare", settings, complete=True, files=files)
    return report
