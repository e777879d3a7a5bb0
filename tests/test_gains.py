"""Gains: Table I, positivity, the log parametrisation and the gains file."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coopjax import gains



def _half_unit(printed: str) -> float:
    """Half a unit of the last printed digit: '-0.53' -> 0.005, '-120' -> 0.5."""
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return 0.5 * 10.0 ** (-decimals)


def test_table_i_gives_the_poles_of_spec_section_9():
    """Each axis's poles equal spec §9's to the digits printed there."""
    poles = gains.error_poles(gains.table_i(2))
    printed = {0: "-29.9 -6.0 -0.53", 3: "-120 -6.0 -1.5", 5: "-160 -0.81 -0.61",
               6: "-8.7 -4.2 -0.51", 8: "-17.9 -4.1 -0.66", 11: "-17.9 -4.1 -0.66"}
    for axis, text in printed.items():
        want = sorted(text.split(), key=float)
        for got, w in zip(poles[axis], want):
            assert abs(got - float(w)) <= _half_unit(w) + 1e-9, f"axis {axis}: pole {got:.4f} vs printed {w}"
    assert (poles < 0).all()


def test_table_i_sizes_follow_the_number_of_arms():
    for n in (2, 3, 5):
        g = gains.validate(gains.table_i(n), n_arms=n)
        assert g.gamma1.shape == (6 + 3 * n,)
    with pytest.raises(ValueError, match="n_arms must be >= 2"):
        gains.table_i(1)


def test_log_parametrisation_round_trips_and_stays_positive():
    g = gains.table_i(2)
    back = gains.from_log(gains.to_log(g))
    for f in gains.FIELDS:
        np.testing.assert_allclose(getattr(back, f), getattr(g, f), rtol=1e-12)
    stepped = jax.tree_util.tree_map(lambda x: x - 50.0, gains.to_log(g))  # a huge descent step
    gains.validate(gains.from_log(stepped), n_arms=2)


@pytest.mark.parametrize("field, value, message", [
    ("gamma2", lambda g: g.gamma2.at[4].set(0.0), r"gains.gamma2 must be positive definite.*entries \[4\]"),
    ("gamma_k", lambda g: -g.gamma_k, "gains.gamma_k must be positive definite"),
    ("sigma", lambda g: jnp.asarray(-1.0), "gains.sigma must be >= 0"),
    ("gamma1", lambda g: g.gamma1.at[0].set(jnp.nan), "gains.gamma1 must be finite"),
    ("gamma3", lambda g: g.gamma3[:10], "gains.gamma3 must have shape"),
])
def test_bad_gains_are_refused_naming_the_field(field, value, message):
    g = gains.table_i(2)
    bad = gains.Gains(**{**{f: getattr(g, f) for f in gains.FIELDS}, "law": g.law, field: value(g)})
    with pytest.raises(ValueError, match=message):
        gains.validate(bad, n_arms=2)


def test_gains_file_round_trip_and_errors(tmp_path):
    path = tmp_path / "gains.json"
    gains.save_gains(gains.table_i(2), path)
    loaded = gains.load_gains(path, n_arms=2)
    np.testing.assert_allclose(loaded.gamma2, gains.table_i(2).gamma2)
    values = json.loads(path.read_text())
    del values["gamma_d"]
    path.write_text(json.dumps(values))
    with pytest.raises(ValueError, match=r"missing key\(s\) \['gamma_d'\]"):
        gains.load_gains(path)
    values["gamma_d"], values["gamma4"] = [0.1] * 7, [1.0]
    path.write_text(json.dumps(values))
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['gamma4'\]"):
        gains.load_gains(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        gains.load_gains(path)


def test_a_gains_file_records_the_controller_it_is_for(tmp_path):
    """save_gains(..., controller=) writes the allocation and law beside the numbers; the
    gains read back unchanged, the record reads back as written, a malformed record or an
    unknown name is refused naming the file and the field, and flags override the record
    (`controllers.resolve`, and `controllers.choice_for` before any array is built)."""
    from coopjax import controllers

    path = tmp_path / "tuned.json"
    gains.save_gains(gains.table_i(2), path, controller={"allocation": "torque_weighted", "law": "freeze"})
    assert gains.gains_to_dict(gains.load_gains(path, n_arms=2)) == gains.gains_to_dict(gains.table_i(2))
    assert gains.load_controller(path) == {"allocation": "torque_weighted", "law": "freeze"}
    ran = controllers.resolve(str(path))
    assert (ran.allocation, ran.law, ran.source) == ("torque_weighted", "freeze", str(path))
    assert ran.numbers == {"r_on": pytest.approx(0.9)}  # the law's default, in the gains
    ran = controllers.resolve(str(path), law="sigma", allocation=None)
    assert (ran.allocation, ran.law, ran.numbers) == ("torque_weighted", "sigma", {})
    ran = controllers.resolve(str(path), numbers={"r_on": 0.8})  # the recorded law's number, set by its flag
    assert (ran.allocation, ran.law, ran.numbers) == ("torque_weighted", "freeze", {"r_on": pytest.approx(0.8)})
    choice = controllers.choice_for(str(path), numbers={"r_on": 0.8}, law=None)
    assert choice == controllers.Choice("torque_weighted", "freeze", 1.0, {"r_on": 0.8})
    with pytest.raises(ValueError, match=r"--r-on: the sigma law reads no number of its own"):
        controllers.resolve(str(path), law="sigma", numbers={"r_on": 0.8})
    with pytest.raises(ValueError, match=r"--r-on: the sigma law reads no number of its own"):
        controllers.choice_for(str(path), law="sigma", numbers={"r_on": 0.8})
    assert controllers.choice_for("table_i") == controllers.Choice()  # the paper's sets record no controller
    assert controllers.resolve("table_i").to_json() == {"allocation": "pinv", "law": "sigma", "effort_scale": 1.0}
    plain = tmp_path / "plain.json"
    gains.save_gains(gains.table_i(2), plain)
    assert gains.load_controller(plain) == {} and "controller" not in json.loads(plain.read_text())
    values = json.loads(path.read_text())
    for record, message in (("torque_weighted", r"gains.controller must be an object"),
                            ({"allocation": "torque_weighted", "gain": "x"}, r"gains.controller must be an object"),
                            ({"law": 3}, r"gains.controller must be an object")):
        path.write_text(json.dumps(values | {"controller": record}))
        with pytest.raises(ValueError, match=f"gains file {path}: {message}"):
            gains.load_controller(path)
        with pytest.raises(ValueError, match=message):
            gains.load_gains(path)
    path.write_text(json.dumps(values | {"controller": {"law": "clamp"}}))
    with pytest.raises(ValueError, match=r"controller: law \(--law\) must be one of"):
        controllers.resolve(str(path))


def test_the_shipped_robust_controller_is_one_file():
    """`--gains robust`: the torque-weighted allocation with the yielding law and its
    numbers, valid gains for two arms; every name --gains takes is listed in its errors."""
    from coopjax import controllers

    robust = controllers.named_gains("robust")
    assert gains.validate(robust, n_arms=2) is not None and 0 <= float(robust.law["r_on"]) < 1
    ran = controllers.resolve("robust")
    assert (ran.allocation, ran.law, ran.effort_scale) == ("torque_weighted", "yielding", 1.0)
    assert 0 < float(robust.law["yield_floor"]) < 1 and float(robust.law["yield_time"]) > 0
    assert controllers.gain_names() == ["sigma_500", "table_i", "robust"]
    assert list(controllers.PAPER_GAIN_SETS) == sorted(controllers.gain_sets())
    with pytest.raises(ValueError, match=r"--gains must be one of \['sigma_500', 'table_i', 'robust'\]"):
        controllers.named_gains("robustt")
