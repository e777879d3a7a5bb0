"""Metrics: RMSE per component and of the error norms, Table II's variation, diverged runs."""

from __future__ import annotations

import numpy as np
import pytest

from coopjax import metrics
from coopjax.rollout import Trajectory


def _traj(errors, diverged=False):
    """A Trajectory whose tracking error is `errors` (T, 12) at 100 Hz over 10 s."""
    t = np.arange(errors.shape[0]) * 0.01
    z = np.zeros(errors.shape[0])
    return Trajectory(t=t, x=np.zeros_like(errors), x_ref=errors, tau=np.zeros((len(t), 12)), saturation=z,
                      f_hat_h=np.zeros((len(t), 6)), f_h=np.zeros((len(t), 6)), weld=np.zeros((len(t), 3, 2)),
                      lyapunov=np.zeros((len(t), 3)), ok=np.ones(len(t), bool), fallback=np.zeros(len(t), bool),
                      diverged=np.asarray(diverged),
                      diverged_tick=np.asarray(len(t)))


def test_rmse_per_component_and_norms_have_their_closed_forms():
    t = np.arange(1000) * 0.01
    e = np.zeros((1000, 12))
    e[:, 0] = np.where(t < 5, 0.3, 0.02)          # s_x: 0.3 m in the transient, 0.02 m after
    e[:, 1] = 0.01 * np.sin(2 * np.pi * t)        # s_y: RMSE 0.01 / sqrt(2)
    e[:, 4] = np.where(t < 5, 0.0, 0.1)           # pitch
    e[:, 5] = 2 * np.pi + 0.05                    # yaw: wrapped to 0.05
    tr = _traj(e)
    ss, trn = np.asarray(metrics.rmse(tr, "steady")), np.asarray(metrics.rmse(tr, "transient"))
    assert ss[0] == pytest.approx(0.02) and trn[0] == pytest.approx(0.3)
    assert ss[1] == pytest.approx(0.01 / np.sqrt(2), rel=1e-3)
    assert ss[4] == pytest.approx(0.1) and trn[4] == pytest.approx(0.0, abs=1e-15)
    assert ss[5] == pytest.approx(0.05)
    norms = np.asarray(metrics.norm_rmse(tr, "steady"))
    assert norms[0] == pytest.approx(np.sqrt(0.02**2 + 0.01**2 / 2), rel=1e-3)
    assert norms[1] == pytest.approx(np.sqrt(0.1**2 + 0.05**2))


def test_table_ii_variation_and_diverged_runs_are_excluded():
    base = np.full((1000, 12), 0.02)
    a = _traj(base)
    b = _traj(0.5 * base)
    bad = _traj(np.full((1000, 12), 1e3), diverged=True)
    stack = lambda *ts: Trajectory(**{k: np.stack([getattr(t, k) for t in ts]) for k in Trajectory.__dataclass_fields__})  # noqa: E731,E501
    table = metrics.table_ii(stack(a, bad), stack(b, b))
    assert table["diverged_without"] == 1 and table["diverged_with"] == 0
    np.testing.assert_allclose(table["steady_without"], 0.02)
    np.testing.assert_allclose(table["steady_variation_pct"], -50.0)
    md = metrics.format_table_ii(table)
    assert "| steady state (t >= 5 s) | variation (%) | -50.0 |" in md
    with pytest.raises(ValueError, match="regime must be"):
        metrics.rmse(a, "late")


def test_transient_end_is_the_papers_split_or_half_a_short_run():
    assert metrics.transient_end_for(20.0) == metrics.TRANSIENT_END
    assert metrics.transient_end_for(10.0) == metrics.TRANSIENT_END
    assert metrics.transient_end_for(4.0) == 2.0
