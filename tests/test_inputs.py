"""Bad input is refused with a message naming the field and what is allowed (issue #17)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from coopjax import cli, experiments, gains, references
from coopjax import rollout as RO


def test_gains_files_that_are_missing_or_not_numbers_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"gains file .*nowhere.json does not exist"):
        gains.load_gains(tmp_path / "nowhere.json")
    bad = tmp_path / "bad.json"
    values = gains.gains_to_dict(gains.table_i(2)) | {"sigma": "fast"}
    bad.write_text(json.dumps(values))
    with pytest.raises(ValueError, match=r"gains.sigma must be a number or a list of numbers, got 'fast'"):
        gains.load_gains(bad)


def test_loop_counts_accept_numpy_integers_and_refuse_the_rest():
    assert RO.LoopConfig(substeps=np.int64(10)) == RO.LoopConfig()
    assert hash(RO.LoopConfig(substeps=np.int64(10))) == hash(RO.LoopConfig())
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="LoopConfig.substeps must be an integer >= 1"):
            RO.LoopConfig(substeps=bad)


@pytest.mark.parametrize("duration", [float("inf"), 0.001, -1.0])
def test_durations_below_one_tick_or_infinite_are_refused(duration):
    with pytest.raises(ValueError, match=r"duration \(--duration\) must be a finite number of seconds"):
        references.sample(experiments.PAPER_WAYPOINTS, np.zeros((2, 3)), np.zeros(3), duration, 0.01)


@pytest.mark.parametrize("argv, message", [
    (["bench", "--batch", "abc"], "--batch must be comma-separated integers"),
    (["bench", "--batch", "2", "--dtypes", ""], "--dtypes must name float32 and/or float64"),
    (["plant", "--steps", "-5"], "--steps and --repeat must be >= 1"),
    (["montecarlo", "--n", "2", "--seed", "-1", "--quiet"], r"seed (--seed) must be an integer in [0, 2^32)"),
    (["montecarlo", "--n", "2", "--duration", "inf", "--quiet"], "duration (--duration) must be a finite"),
    (["experiments", "--gains", "missing.json", "--quiet"], "gains file missing.json does not exist"),
])
def test_bad_command_lines_are_refused_before_any_work(argv, message, tmp_path, capsys):
    assert cli.main(argv + (["--out", str(tmp_path / "out")] if argv[0] in ("montecarlo", "experiments") else [])) == 2
    assert message in capsys.readouterr().err
