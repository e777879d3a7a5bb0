"""Monte Carlo sampler and batch statistics (issue 5, part 1): no MJX, cheap."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from coopjax import human as H
from coopjax import montecarlo as MC


def test_same_seed_same_batch_other_seed_other_batch():
    a, b, c = MC.sample_scenarios(3, 64), MC.sample_scenarios(3, 64), MC.sample_scenarios(4, 64)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.human.stiffness, c.human.stiffness)


def test_samples_stay_in_their_documented_ranges():
    r = MC.SamplerRanges()
    s = MC.sample_scenarios(0, 4000, r)
    assert all(leaf.shape[0] == 4000 for leaf in jax.tree_util.tree_leaves(s))
    H.validate(s.human)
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
    with pytest.raises(ValueError, match=r"SamplerRanges.no_interaction_share must be in \[0, 1\]"):
        MC.SamplerRanges(no_interaction_share=1.5)
    with pytest.raises(ValueError, match="SamplerRanges.follow_time must be a finite"):
        MC.SamplerRanges(follow_time=(0.1, 0.0))
    with pytest.raises(ValueError, match="n must be >= 1"):
        MC.sample_scenarios(0, 0)


def test_batch_statistics_exclude_diverged_and_give_cvar():
    values = np.arange(1.0, 21.0)          # 20 scenarios, 1..20
    diverged = np.zeros(20, bool)
    diverged[[19, 18]] = True              # 20 and 19 diverged
    st = MC.batch_statistics(values, diverged, worst_share=0.1)
    assert st["count"] == 18 and st["diverged_share"] == pytest.approx(0.1)
    assert st["mean"] == pytest.approx(9.5) and st["max"] == 18
    assert st["cvar"] == pytest.approx((18 + 17) / 2)   # worst 10% of 18 -> 2 scenarios
    assert st["p50"] == pytest.approx(9.5)
    allbad = MC.batch_statistics(values, np.ones(20, bool))
    assert allbad["count"] == 0 and np.isnan(allbad["mean"])
    with pytest.raises(ValueError, match="one batch size"):
        MC.batch_statistics(values, np.zeros(3, bool))
