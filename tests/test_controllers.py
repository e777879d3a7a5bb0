"""`coopjax.controllers`: one description of the controller that runs, resolved once."""

import dataclasses

import numpy as np
import pytest

from coopjax import controllers
from coopjax import experiments
from coopjax import gains
from coopjax import rollout


def test_a_shipped_set_resolves_to_its_recorded_controller_with_the_numbers_in_the_gains_once():
    """`resolve("robust")`: the allocation and law its file records, the law's numbers in
    gains.law (the only copy: `numbers` reads them there); a flag overrides the record, a
    number given overrides the file's, and a number the law does not read is refused."""
    robust = controllers.resolve("robust", dtype=np.float64)
    recorded = gains.load_controller(controllers.SHIPPED_GAINS["robust"])
    assert (robust.allocation, robust.law) == (recorded["allocation"], recorded["law"]) == ("torque_weighted",
                                                                                           "yielding")
    assert robust.source == "robust" and robust.effort_scale == 1.0
    on_file = controllers.named_gains("robust", np.float64)
    assert robust.numbers == {k: float(v) for k, v in sorted(on_file.law.items())}
    assert sorted(robust.gains.law) == ["r_on", "yield_floor", "yield_time"]
    assert not hasattr(robust, "overrides")  # no second copy of the numbers
    assert robust.to_json() == {"allocation": "torque_weighted", "law": "yielding", "effort_scale": 1.0}
    assert robust.label == "torque_weighted_yielding"

    given = controllers.resolve("robust", law="freeze", allocation="pinv", effort_scale=10.0,
                                numbers={"r_on": 0.5}, dtype=np.float64)
    assert (given.allocation, given.law, given.effort_scale) == ("pinv", "freeze", 10.0)
    assert given.numbers == {"r_on": 0.5} and given.label == "freeze_effort_x10"
    assert controllers.resolve("robust", numbers={"yield_floor": 0.5}, dtype=np.float64).numbers == (
        robust.numbers | {"yield_floor": 0.5})
    assert controllers.resolve("robust", law="sigma", dtype=np.float64).numbers == {}
    with pytest.raises(ValueError, match=r"--r-on: the sigma law reads no number of its own"):
        controllers.resolve("robust", law="sigma", numbers={"r_on": 0.8})
    with pytest.raises(ValueError, match=r"effort_scale \(--effort-scale\) must be a number"):
        controllers.resolve("sigma_500", effort_scale=-1.0)
    with pytest.raises(ValueError, match=r"--gains must be one of \['sigma_500', 'table_i', 'robust'\]"):
        controllers.resolve("robustt")

    paper = controllers.resolve("sigma_500", dtype=np.float64)
    assert (paper.allocation, paper.law, paper.numbers, paper.label) == ("pinv", "sigma", {}, "paper")
    assert float(paper.gains.sigma) == 500.0
    # a Choice resolved against the gains gives the same controller as the flags
    choice = controllers.choice_for("robust", numbers={"r_on": 0.5})
    assert choice == controllers.Choice("torque_weighted", "yielding", 1.0, {"r_on": 0.5})
    assert choice.resolve("robust", np.float64).numbers == robust.numbers | {"r_on": 0.5}
    # another process rebuilds it from its portable record, in its own precision
    again = controllers.from_portable(robust.portable(), np.float32)
    assert again.config == robust.config and again.source == "robust" and again.dtype == np.float32
    assert again.numbers == pytest.approx(robust.numbers)


def test_paper_setup_takes_the_controller_once():
    """`paper_setup(controller=...)`: the loop's controller, the plant's effort limits and the
    gains all come from it; a loop whose controller field is set too is refused (the
    controller given twice)."""
    chosen = controllers.resolve("sigma_500", allocation="torque_weighted", law="freeze", numbers={"r_on": 0.7},
                                 effort_scale=2.0, dtype=np.float64)
    setup = experiments.paper_setup(1.0, np.float64, chosen, loop=rollout.LoopConfig(delay_ticks=2))
    assert setup.config.controller == chosen.config and setup.config.delay_ticks == 2
    assert setup.gains is chosen.gains and float(setup.gains.law["r_on"]) == 0.7
    default = experiments.paper_setup(1.0, np.float64)
    assert float(default.gains.sigma) == 200.0 and default.config.controller == controllers.ControllerConfig()
    twice = rollout.LoopConfig(controller=dataclasses.replace(chosen.config, law="sigma"))
    with pytest.raises(ValueError, match="the controller is given twice"):
        experiments.paper_setup(1.0, np.float64, chosen, loop=twice)
    with pytest.raises(ValueError, match="Controller.gains must carry the freeze law's numbers"):
        controllers.Controller(chosen.config, controllers.named_gains("sigma_500", np.float64))
