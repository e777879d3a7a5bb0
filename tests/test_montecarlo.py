"""Monte Carlo sampler and batch statistics: no MJX, cheap."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from coopjax import human
from coopjax import montecarlo


def test_same_seed_same_batch_other_seed_other_batch():
    a, b, c = montecarlo.sample_scenarios(3, 64), montecarlo.sample_scenarios(3, 64), montecarlo.sample_scenarios(4, 64)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.human.stiffness, c.human.stiffness)


def test_samples_stay_in_their_documented_ranges():
    r = montecarlo.SamplerRanges()
    s = montecarlo.sample_scenarios(0, 4000, r)
    assert all(leaf.shape[0] == 4000 for leaf in jax.tree_util.tree_leaves(s))
    human.validate(s.human)
    k = np.asarray(s.human.stiffness)
    assert r.stiffness_shoulder_elbow[0] <= k[:, :4].min() and k[:, :4].max() <= r.stiffness_shoulder_elbow[1]
    assert r.stiffness_wrist[0] <= k[:, 4:].min() and k[:, 4:].max() <= r.stiffness_wrist[1]
    holds = np.asarray(s.human.holds)
    assert abs((~holds).mean() - r.no_interaction_share) < 0.03
    assists = np.asarray(s.human.assist_gain) > 0
    assert np.all(np.asarray(s.human.pulse_forces)[assists] == 0)  # assisting people do not push
    assert abs(assists.mean() - r.assist_share) < 0.03
    mass = np.asarray(s.model.mass) / 2.117 - 1
    assert r.mass_error[0] <= mass.min() and mass.max() <= r.mass_error[1]
    assert np.all(np.diff(np.asarray(s.human.pulse_times), axis=1) >= 0)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(s.human.pulse_directions), axis=-1), 1.0, atol=1e-12)


def test_bad_ranges_are_refused():
    with pytest.raises(ValueError, match=r"SamplerRanges.no_interaction_share must be a number in \[0, 1\], got 1.5"):
        montecarlo.SamplerRanges(no_interaction_share=1.5)
    with pytest.raises(ValueError, match="SamplerRanges.follow_time must be a finite"):
        montecarlo.SamplerRanges(follow_time=(0.1, 0.0))
    with pytest.raises(ValueError, match=r"SamplerRanges.mass_error must have low > -1"):
        montecarlo.SamplerRanges(mass_error=(-1.5, 0.1))  # a negative load mass in the controller's model
    with pytest.raises(ValueError, match=r"SamplerRanges.inertia_error must have low > -1"):
        montecarlo.SamplerRanges(inertia_error=(-1.0, 0.0))
    with pytest.raises(ValueError, match=r"SamplerRanges.noise_scale must have low >= 0"):
        montecarlo.SamplerRanges(noise_scale=(-0.5, 1.0))
    with pytest.raises(ValueError, match=r"SamplerRanges.stiffness_wrist must have low > 0"):
        montecarlo.SamplerRanges(stiffness_wrist=(0.0, 10.0))
    with pytest.raises(ValueError, match=r"seed \(--seed\) must be an integer in \[0, 2\^32\)"):
        montecarlo.sample_scenarios(2**32, 2)
    with pytest.raises(ValueError, match=r"n \(--n\) must be an integer >= 1"):
        montecarlo.sample_scenarios(0, 2.5)
    with pytest.raises(ValueError, match=r"n \(--n\) must be an integer >= 1"):
        montecarlo.sample_scenarios(0, 0)


def test_batch_statistics_exclude_diverged_and_give_cvar():
    values = np.arange(1.0, 21.0)          # 20 scenarios, 1..20
    diverged = np.zeros(20, bool)
    diverged[[19, 18]] = True              # 20 and 19 diverged
    st = montecarlo.batch_statistics(values, diverged, worst_share=0.1)
    assert st["count"] == 18 and st["diverged_share"] == pytest.approx(0.1)
    assert st["mean"] == pytest.approx(9.5) and st["max"] == 18
    assert st["cvar"] == pytest.approx((18 + 17) / 2)   # worst 10% of 18 -> 2 scenarios
    assert st["p50"] == pytest.approx(9.5)
    allbad = montecarlo.batch_statistics(values, np.ones(20, bool))
    assert allbad["count"] == 0 and np.isnan(allbad["mean"])
    with pytest.raises(ValueError, match="one batch size"):
        montecarlo.batch_statistics(values, np.zeros(3, bool))


def test_summary_table_and_plot_of_a_batch_with_diverged_and_zero_errors(tmp_path):
    """`summarize`, `format_summary` and the distribution plot on per-scenario metrics of 3
    people x (without, with): one adaptive run diverged, one error exactly zero (a run
    that never leaves its reference); nothing divides by zero or fails on a log axis."""
    from coopjax import plots

    b = 6
    norms = np.array([[0.01, 0.1], [0.02, 0.2], [0.0, 0.0], [0.005, 0.05], [0.0, 0.0], [0.01, 0.02]])
    metrics = {"steady_norm_rmse": norms, "transient_norm_rmse": norms / 2, "saturated_share": np.zeros(b),
               "fallback_share": np.array([0.0, 0.0, 0.0, 0.25, 0.5, 0.0]), "max_arm_weld": np.full(b, 1e-4), "diverged": np.array([False, False, False, False, True, False]),
               "adaptive": np.array([False] * 3 + [True] * 3), "transient_end": np.asarray(5.0)}
    summary = montecarlo.summarize(metrics)
    assert summary["cases"]["with"]["steady_attitude_rad"]["diverged_share"] == pytest.approx(1 / 3)
    assert summary["cases"]["without"]["steady_attitude_rad"]["count"] == 3
    # people 0 and 2 are paired (person 1's adaptive run diverged): 0.1 -> 0.05 and 0 -> 0.02
    assert summary["paired"]["people"] == 2 and summary["paired"]["attitude_improved_share"] == 0.5
    # the fallback share is a statistic of the bounded people; the count names every person who fell back
    assert summary["cases"]["with"]["fallback_share"]["max"] == 0.25
    assert summary["people_in_fallback"] == {"without": {"people": 0, "of": 3}, "with": {"people": 2, "of": 3}}
    text = montecarlo.format_summary(summary)
    assert "| with adaptive | steady_attitude_rad |" in text and "t >= 5 s" in text
    assert "on at least one tick: without adaptive 0 of 3, with adaptive 2 of 3." in text
    assert plots.montecarlo_distribution(metrics, tmp_path / "d.png").stat().st_size > 0


def test_statistics_by_interaction_split_the_people_who_hold_from_those_who_do_not():
    """With `holds`, the summary repeats the steady statistics and the paired comparison for
    the people who hold the load and those who do not: 4 people x (without, with), people 1
    and 3 hold nothing; the laws help the holders and hurt the others."""
    att_without = np.array([0.04, 0.004, 0.05, 0.005])
    att_with = np.array([0.002, 0.012, 0.003, 0.006])
    norms = np.stack([np.full(8, 0.001), np.concatenate([att_without, att_with])], -1)
    metrics = {"steady_norm_rmse": norms, "transient_norm_rmse": norms, "saturated_share": np.zeros(8),
               "max_arm_weld": np.zeros(8), "diverged": np.zeros(8, bool),
               "adaptive": np.array([False] * 4 + [True] * 4), "transient_end": np.asarray(5.0)}
    holds = np.tile([True, False, True, False], 2)
    summary = montecarlo.summarize(metrics, holds=holds)
    groups = summary["by_interaction"]
    assert groups["holds"]["people"] == 2 and groups["no_interaction"]["people"] == 2
    assert groups["holds"]["with"]["steady_attitude_rad"]["p50"] == pytest.approx(0.0025)
    assert groups["no_interaction"]["with"]["steady_attitude_rad"]["max"] == pytest.approx(0.012)
    assert groups["no_interaction"]["without"]["steady_attitude_rad"]["p50"] == pytest.approx(0.0045)
    assert groups["holds"]["paired"]["attitude_improved_share"] == 1.0
    assert groups["no_interaction"]["paired"]["attitude_improved_share"] == 0.0
    assert groups["no_interaction"]["paired"]["attitude_change_median_pct"] == pytest.approx(100 * (2 + 0.2) / 2)
    assert summary["paired"]["attitude_improved_share"] == 0.5  # the whole batch, as without `holds`
    text = montecarlo.format_summary(summary)
    assert "| no interaction (2) | with adaptive | 0.009 / 0.012 |" in text and "0.0% of 2" in text
    assert "by_interaction" not in montecarlo.summarize(metrics)
    with pytest.raises(ValueError, match=r"holds must have one entry per scenario \(8\)"):
        montecarlo.summarize(metrics, holds=holds[:4])


def test_diverged_share_by_quarter_of_saturated_share():
    """8 people ranked by their saturated share without the laws (ties split by rank): the
    diverged share with the laws per quarter, as the saturation study tabulates it."""
    saturated = np.array([0.5, 0.0, 0.1, 0.0, 0.3, 0.2, 0.7, 0.6])
    diverged = np.array([True, False, False, False, True, False, True, False])
    q = montecarlo.saturation_quarters(saturated, diverged)
    # ranks: 0.0, 0.0 | 0.1, 0.2 | 0.3, 0.5 | 0.6, 0.7 -> diverged 0, 0 | 0, 0 | 1, 1 | 0, 1
    assert q["people"] == [2, 2, 2, 2] and q["diverged_share"] == [0.0, 0.0, 1.0, 0.5]
    assert q["edges"][0] == 0.0 and q["edges"][-1] == 0.7
    assert montecarlo.saturation_quarters(saturated[:3], diverged[:3])["people"] == []
    metrics = {"steady_norm_rmse": np.full((16, 2), 0.1), "transient_norm_rmse": np.full((16, 2), 0.1),
               "saturated_share": np.concatenate([saturated, np.zeros(8)]), "max_arm_weld": np.zeros(16),
               "diverged": np.concatenate([np.zeros(8, bool), diverged]),
               "adaptive": np.array([False] * 8 + [True] * 8), "transient_end": np.asarray(5.0)}
    summary = montecarlo.summarize(metrics)
    assert summary["diverged_by_saturation_quarter"]["diverged_share"] == [0.0, 0.0, 1.0, 0.5]
    assert "per quarter of saturated share without them" in montecarlo.format_summary(summary)


def test_the_beyond_ranges_and_the_delay_reach_the_study(tmp_path, monkeypatch):
    """`--ranges beyond --delay-ticks 1`: the study's people come from the wider ranges and
    its loop carries the delay (the run itself is stopped before any compile)."""
    seen = {}

    def stop(study, **kw):
        seen["study"] = study
        raise KeyboardInterrupt

    monkeypatch.setattr(montecarlo, "run_montecarlo", stop)
    with pytest.raises(KeyboardInterrupt):
        montecarlo.main_job(n=400, seed=3, duration=1.0, out_dir=tmp_path / "mc", ranges="beyond", delay_ticks=1)
    study = seen["study"]
    assert study.config.delay_ticks == 1
    k = np.asarray(study.scenarios.human.stiffness)[:, :4]
    lag = np.asarray(study.scenarios.human.follow_time)
    mass = np.asarray(study.scenarios.model.mass) / 2.117 - 1
    assert 60.0 < k.max() <= 100.0 and 0.08 < lag.max() <= 0.3 and 0.1 < np.abs(mass).max() <= 0.25
    with pytest.raises(ValueError, match=r"--ranges must be one of \['beyond', 'training'\]"):
        montecarlo.main_job(n=2, out_dir=tmp_path / "x", ranges="wide")
    with pytest.raises(ValueError, match=r"--delay-ticks must be an integer >= 0"):
        montecarlo.main_job(n=2, out_dir=tmp_path / "y", delay_ticks=-1)
