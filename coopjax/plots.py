"""Figures of closed-loop trajectories (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

COLOURS = ("tab:red", "tab:green", "tab:blue")  # x / y / z and roll / pitch / yaw


def _matplotlib():
    import matplotlib

    matplotlib.use("Agg")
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
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
