"""Figures of closed-loop trajectories (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coopjax import outputs

COLOURS = ("tab:red", "tab:green", "tab:blue")  # x / y / z and roll / pitch / yaw


def _matplotlib():
    """pyplot, without choosing a backend: matplotlib falls back to Agg where there is no
    display, and a notebook keeps its inline backend (the figures here are saved to files
    and closed, so they never show up in the notebook)."""
    import matplotlib.pyplot as plt

    return plt


def figure_4(labels, traj, path: Path) -> Path:
    """A figure like the paper's Fig. 4: one column per case (behaviour x adaptive), rows
    s (m), Θ (rad), p_1 (solid) and p_2 (dashed) (m), and f̂_H force (N) with the true f_H
    (thin).  References are thin black-edged lines of the same colour."""
    plt = _matplotlib()
    cols = len(labels)
    fig, axes = plt.subplots(4, cols, figsize=(3.1 * cols, 9.0), sharex=True, squeeze=False)
    t = np.asarray(traj.t)[0]
    for c, (behaviour, adaptive) in enumerate(labels):
        stop = int(np.asarray(traj.diverged_tick)[c]) if traj.diverged[c] else len(t)

        def cut(a):  # nothing is drawn after a scenario is flagged diverged
            a = np.array(a, dtype=float)
            a[stop:] = np.nan
            return a

        x, xr, f_hat, f_true = cut(traj.x[c]), np.asarray(traj.x_ref[c]), cut(traj.f_hat_h[c]), cut(traj.f_h[c])
        ax = axes[:, c]
        ax[0].set_title(f"{behaviour}\n{'with' if adaptive else 'without'} adaptive", fontsize=9)
        for k in range(3):
            ax[0].plot(t, x[:, k], color=COLOURS[k], lw=1.2)
            ax[0].plot(t, xr[:, k], color=COLOURS[k], lw=0.6, ls=":")
            ax[1].plot(t, x[:, 3 + k], color=COLOURS[k], lw=1.2)
            ax[1].plot(t, xr[:, 3 + k], color=COLOURS[k], lw=0.6, ls=":")
            for arm, ls in ((0, "-"), (1, "--")):
                ax[2].plot(t, x[:, 6 + 3 * arm + k], color=COLOURS[k], lw=1.0, ls=ls)
            ax[3].plot(t, f_hat[:, k], color=COLOURS[k], lw=1.2)
            ax[3].plot(t, f_true[:, k], color=COLOURS[k], lw=0.5, alpha=0.6)
        if traj.diverged[c]:
            for a in ax:
                a.axvline(t[min(stop, len(t) - 1)], color="k", lw=0.8, ls="--")
            ax[0].text(0.98, 0.95, f"diverged at {t[min(stop, len(t) - 1)]:.2f} s", transform=ax[0].transAxes,
                       ha="right", va="top", fontsize=8)
        ax[3].set_xlabel("t (s)")
    for r, name in enumerate(("s (m)", "Θ (rad)", "p₁ —, p₂ - - (m)", "f̂_H, f_H thin (N)")):
        axes[r, 0].set_ylabel(name)
    handles = [plt.Line2D([], [], color=COLOURS[k], label=lab) for k, lab in enumerate(("x / R", "y / P", "z / Y"))]
    handles.append(plt.Line2D([], [], color="gray", ls=":", label="reference"))
    fig.legend(handles=handles, loc="lower center", ncol=4, frameon=False)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    outputs.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def montecarlo_distribution(metrics: dict, path: Path) -> Path:
    """Distributions over a Monte Carlo batch: histograms of the steady-state RMSE of |e_s|
    and |e_Θ| without and with the adaptive laws (diverged scenarios left out and counted),
    and the paired attitude RMSE per person (with vs without; below the diagonal the
    adaptive laws helped)."""
    plt = _matplotlib()
    adaptive, diverged = np.asarray(metrics["adaptive"]), np.asarray(metrics["diverged"])
    norms = np.asarray(metrics["steady_norm_rmse"])
    cases = [(lbl, on, c) for lbl, on, c in (("without adaptive", False, "tab:grey"), ("with adaptive", True,
                                                                                         "tab:blue"))
             if (adaptive == on).any()]
    paired = len(cases) == 2
    fig, axes = plt.subplots(1, 3 if paired else 2, figsize=(13.5 if paired else 9.0, 3.8))
    for j, (ax, unit, name) in enumerate(zip(axes, ("m", "rad"), ("|e_s|", "|e_Θ|"))):
        ok_all = norms[~diverged, j]
        positive = ok_all[ok_all > 0]
        bins = np.geomspace(positive.min(), positive.max() * 1.01, 40) if positive.size > 1 else 10
        for lbl, on, c in cases:
            rows = (adaptive == on) & ~diverged
            n_div = int(((adaptive == on) & diverged).sum())
            ax.hist(norms[rows, j], bins=bins, alpha=0.55, color=c,
                    label=f"{lbl} (median {np.median(norms[rows, j]):.3g} {unit}; {n_div} diverged)")
        if positive.size > 1:
            ax.set_xscale("log")
        ax.set_xlabel(f"steady-state RMSE of {name} ({unit})")
        ax.set_ylabel("scenarios")
        ax.legend(fontsize=7)
    if paired:
        off, on = ~adaptive, adaptive
        both = ~diverged[off] & ~diverged[on]
        a, b = norms[off][both, 1], norms[on][both, 1]
        keep = (a > 0) & (b > 0)
        a, b = a[keep], b[keep]
        ax = axes[2]
        ax.scatter(a, b, s=3, alpha=0.4)
        lim = [min(a.min(), b.min()), max(a.max(), b.max())] if a.size else [1e-3, 1]
        ax.plot(lim, lim, "k--", lw=0.8)
        ax.set_xscale("log"), ax.set_yscale("log")
        ax.set_xlabel("|e_Θ| RMSE without adaptive (rad)")
        ax.set_ylabel("with adaptive (rad)")
        ax.set_title(f"per person: lower with adaptive for {100 * np.mean(b < a):.0f}%", fontsize=9)
    fig.tight_layout()
    outputs.save_figure(fig, path, dpi=120)
    plt.close(fig)
    return Path(path)


def learning_curve(history: list[dict], path: Path) -> Path:
    """A tuning run: the training loss and the held-out validation loss against the step
    and against the simulated scenario-seconds, and the validation diverged share and steady
    attitude-norm RMSE (median, p95) against the step."""
    plt = _matplotlib()
    fig, axes = plt.subplots(1, 3, figsize=(14.0, 3.8))
    steps = np.array([r["step"] for r in history], float)
    secs = np.array([r["scenario_seconds"] for r in history], float)

    def col(key):
        return np.array([np.nan if r.get(key) is None else r[key] for r in history], float)

    loss, val = col("loss"), col("val_loss")
    for ax, x, label in ((axes[0], steps, "step"), (axes[1], secs, "simulated scenario-seconds (s)")):
        ax.plot(x, loss, ".-", lw=1, label="training batch")
        ok = ~np.isnan(val)
        ax.plot(x[ok], val[ok], "o-", lw=1.5, label="held-out validation")
        ax.set_xlabel(label)
        ax.set_ylabel("objective (dimensionless)")
        ax.legend(fontsize=8)
    ok = ~np.isnan(col("val_diverged_share"))
    ax = axes[2]
    ax.plot(steps[ok], 100 * col("val_diverged_share")[ok], "o-", color="tab:red", label="diverged (%)")
    ax.set_xlabel("step")
    ax.set_ylabel("validation diverged share (%)", color="tab:red")
    ax2 = ax.twinx()
    ax2.plot(steps[ok], col("val_att_p50")[ok], "s-", color="tab:blue", label="median")
    ax2.plot(steps[ok], col("val_att_p95")[ok], "s--", color="tab:blue", label="p95")
    ax2.set_ylabel("steady attitude-norm RMSE (rad)", color="tab:blue")
    ax2.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    outputs.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def tuners_against_cost(runs: dict[str, list[dict]], path: Path) -> Path:
    """Tuning runs side by side: each run's held-out validation loss against the simulated
    scenario-seconds it had spent (training and validation), on one axis, and against its
    search time (wall time less compiling, what `--time-budget` counts; the wall time of a
    history that did not record its compiling)."""
    plt = _matplotlib()
    rows = -(-max(len(runs), 1) // 2)  # the legend's rows below the axes, two runs a row
    axes_h, legend_h = 3.8, 0.25 * rows + 0.2  # inches
    fig, axes = plt.subplots(1, 2, figsize=(10.0, axes_h + legend_h))
    for name, history in runs.items():
        pts = [(r["scenario_seconds"], r["wall_s"] - (r.get("compile_s") or 0.0), r["val_loss"])
               for r in history if r.get("val_loss") is not None]
        if not pts:
            continue
        secs, wall, val = (np.array(c, float) for c in zip(*pts))
        axes[0].plot(secs, val, "o-", lw=1.5, label=name)
        axes[1].plot(wall, val, "o-", lw=1.5, label=name)
    for ax, label in ((axes[0], "simulated scenario-seconds (s)"), (axes[1], "search time: wall less compiling (s)")):
        ax.set_xlabel(label)
        ax.set_ylabel("held-out validation loss")
        ax.set_yscale("log")
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:  # one legend for both axes, below them, so that it covers no curve
        fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, legend_h / (axes_h + legend_h), 1, 1))
    outputs.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def coincident_points(points: list[tuple[str, float, float]], tol: float = 0.5) -> list[tuple[str, float, float]]:
    """Points of `divergence_tradeoff` that lie within `tol` percentage points of an earlier
    one on both axes join it, their names joined by " ≈ " (one dot and one label, not two
    labels printed over each other); the first point of a group keeps its place."""
    groups: list[list] = []
    for name, x, y in points:
        for g in groups:
            if abs(x - g[1]) <= tol and abs(y - g[2]) <= tol:
                g[0].append(name)
                break
        else:
            groups.append([[name], x, y])
    return [(" ≈ ".join(names), x, y) for names, x, y in groups]


def divergence_tradeoff(points: list[tuple[str, float, float]], path: Path) -> Path:
    """The trade-off of a study's gain sets on the same held-out people (`compare.tradeoff_points`):
    per set (name, the % of people diverging with the adaptive laws, the median paired
    change (%) of the steady attitude-norm RMSE that the laws give the people who stay
    bounded; lower is a larger benefit)."""
    plt = _matplotlib()
    fig, ax = plt.subplots(figsize=(5.6, 4.0))
    merged = coincident_points(points)
    for name, x, y in merged:
        ax.plot(x, y, "o", ms=7)
        # a point just below another gets its label below it, so that no label sits between the two
        below = any(abs(x - px) < 8.0 and 0.0 < py - y < 4.0 for _, px, py in merged)
        ax.annotate(name, (x, y), textcoords="offset points", xytext=(6, -10 if below else 4), fontsize=8)
    ax.set_xlabel("diverged with the adaptive laws (% of people)")
    ax.set_ylabel("paired attitude change, median (%)")
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlim(-5, 105)
    fig.tight_layout()
    outputs.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path
