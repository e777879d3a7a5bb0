"""`coopjax compare` (the tuning study's table): the rows are the Monte Carlo folders'
numbers, entries of other people are refused, the cost figure is drawn from the runs.
Reads a CPU tuning run and its held-out Monte Carlo folders kept as a fixture
(tests/reference/compare: the run's gains and history, the two folders' reports); no compile."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from coopjax import compare
from coopjax import gains
from coopjax.cli import main
from coopjax.plots import coincident_points

RUN = Path(__file__).resolve().parent / "reference" / "compare"


@pytest.fixture(autouse=True)
def _in_the_repository(monkeypatch):
    """montecarlo.json names a gains file as the command was given it (relative to the root)."""
    monkeypatch.chdir(RUN.parent.parent.parent)


def test_the_table_holds_each_folders_numbers_and_the_tuners_costs(tmp_path):
    entries = [compare.Entry.parse(f"σ = 500={RUN / 'heldout_sigma_500'}"),
               compare.Entry.parse(f"tuned={RUN / 'heldout_tuned'},{RUN}")]
    report = compare.main_job(entries, tmp_path / "out")
    rows = {r["name"]: r for r in report["rows"]}
    for name, folder in (("σ = 500", "heldout_sigma_500"), ("tuned", "heldout_tuned")):
        mc = json.loads((RUN / folder / "montecarlo.json").read_text())
        w = mc["cases"]["with"]
        assert rows[name]["diverged_share"] == w["steady_attitude_rad"]["diverged_share"]
        assert rows[name]["att_cvar"] == w["steady_attitude_rad"]["cvar"]
        assert rows[name]["pos_p95"] == w["steady_position_m"]["p95"]
        assert rows[name]["att_p50_without"] == mc["cases"]["without"]["steady_attitude_rad"]["p50"]
        assert rows[name]["paired_attitude_change_median_pct"] == mc["paired"]["attitude_change_median_pct"]
    assert "scenario_seconds" not in rows["σ = 500"]
    assert rows["tuned"]["scenario_seconds"] == 2480.0 and rows["tuned"]["wall_s"] > 0
    md = (tmp_path / "out" / "compare.md").read_text()
    assert "| tuned | 0.0% | 32.1 / 59.0 / 59.1 |" in md and "| σ = 500 | 43.8% |" in md
    assert (tmp_path / "out" / "tuners.png").stat().st_size > 0
    assert str(tmp_path / "out" / "tradeoff.png") in report["files"]
    points = {name: (x, y) for name, x, y in compare.tradeoff_points(report["rows"])}
    assert points["tuned"] == (0.0, rows["tuned"]["paired_attitude_change_median_pct"])
    assert points["σ = 500"][0] == pytest.approx(43.75)  # 7 of 16
    assert coincident_points([("a", 59.4, -60.4), ("b", 0.1, -12.8), ("a again", 59.45, -60.46)]) == [
        ("a ≈ a again", 59.4, -60.4), ("b", 0.1, -12.8)]
    assert compare.tradeoff_points([{"name": "all diverged", "diverged_share": 1.0,
                                     "paired_attitude_change_median_pct": None}]) == []
    # the gains table: σ = 500 keeps Table I's Γ1..Γ3, so spec §9's position poles; its Euler factor 0.15·500·0.01
    assert "| σ = 500 | -29.9, -6.04, -0.534 | -120, -6.01, -1.51 | -160, -0.806, -0.606 |" in md
    assert "| 500 | 0.750 | 0.750 |" in md


def test_entries_of_other_people_and_bad_entries_are_refused(tmp_path):
    other = tmp_path / "other"
    shutil.copytree(RUN / "heldout_tuned", other)
    mc = json.loads((other / "montecarlo.json").read_text())
    (other / "montecarlo.json").write_text(json.dumps(mc | {"seed": 78}))
    with pytest.raises(ValueError, match=r"--entry b holds other people than a: seed is 78 there, 77 in a"):
        compare.main_job([compare.Entry.parse(f"a={RUN / 'heldout_tuned'}"), compare.Entry.parse(f"b={other}")],
                         tmp_path / "o")
    with pytest.raises(ValueError, match=r"--entry names must differ"):
        compare.main_job([compare.Entry.parse(f"a={RUN / 'heldout_tuned'}")] * 2, tmp_path / "o")
    with pytest.raises(ValueError, match=r"--entry must be NAME=MONTECARLO_DIR\[,RUN_DIR\]"):
        compare.Entry.parse("just-a-folder")
    with pytest.raises(ValueError, match="no montecarlo.json there"):
        compare.main_job([compare.Entry.parse(f"a={tmp_path}")], tmp_path / "o")
    with pytest.raises(ValueError, match="no history.csv there"):
        compare.main_job([compare.Entry.parse(f"a={RUN / 'heldout_tuned'},{tmp_path}")], tmp_path / "o")


def test_an_incomplete_or_truncated_monte_carlo_is_refused_naming_the_file(tmp_path, capsys):
    """An entry whose manifest says complete: false (a killed run) is refused, pointing at
    --resume; a truncated montecarlo.json is refused naming the file, the parser's line and
    column, and what the file is; no traceback, nothing written."""
    killed = tmp_path / "killed"
    shutil.copytree(RUN / "heldout_tuned", killed)
    manifest = json.loads((killed / "manifest.json").read_text())
    (killed / "manifest.json").write_text(json.dumps(manifest | {"complete": False}))
    out = tmp_path / "o"
    assert main(["compare", "--entry", f"a={killed}", "--out", str(out)]) == 2
    assert (f"--entry {killed}: the Monte Carlo there is incomplete ({killed / 'manifest.json'} says complete: false); "
            f"finish it with `coopjax montecarlo ... --resume {killed}` first") in capsys.readouterr().err
    cut = tmp_path / "cut"
    shutil.copytree(RUN / "heldout_tuned", cut)
    text = (cut / "montecarlo.json").read_text()
    (cut / "montecarlo.json").write_text(text[:len(text) // 2])
    assert main(["compare", "--entry", f"a={cut}", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{cut / 'montecarlo.json'} is not valid JSON: " in err and "Traceback" not in err
    assert not out.exists()


def test_a_moved_folder_is_read_with_the_gains_it_recorded(tmp_path):
    """A folder that came from another machine names a gains file that is not here: its
    recorded gain_values give the gain set; without them the entry is refused by name."""
    moved = tmp_path / "moved"
    shutil.copytree(RUN / "heldout_tuned", moved)
    mc = json.loads((moved / "montecarlo.json").read_text())
    tuned = gains.load_gains(mc["gains"], n_arms=2)
    gone = {"gains": "/elsewhere/gains.json"}
    (moved / "montecarlo.json").write_text(json.dumps(mc | gone | {"gain_values": gains.gains_to_dict(tuned)}))
    here = compare.main_job([compare.Entry.parse(f"tuned={RUN / 'heldout_tuned'}")], tmp_path / "here")
    there = compare.main_job([compare.Entry.parse(f"tuned={moved}")], tmp_path / "there")
    assert [r | {"gains": None} for r in there["rows"]] == [r | {"gains": None} for r in here["rows"]]
    poles = [line for line in (tmp_path / "here" / "compare.md").read_text().splitlines() if line.startswith("| tuned | -")]
    assert poles and poles[0] in (tmp_path / "there" / "compare.md").read_text()
    (moved / "montecarlo.json").write_text(json.dumps(mc | gone))
    with pytest.raises(ValueError, match=r"--entry tuned: its montecarlo.json records no gain_values and its gains "
                                         r"'/elsewhere/gains.json' cannot be read: gains file /elsewhere/gains.json"):
        compare.main_job([compare.Entry.parse(f"tuned={moved}")], tmp_path / "o")


def test_the_command_prints_the_table(tmp_path, capsys):
    assert main(["compare", "--entry", f"tuned={RUN / 'heldout_tuned'}", "--out", str(tmp_path / "c")]) == 0
    assert "| tuned | 0.0% |" in capsys.readouterr().out


def test_the_command_refuses_a_monte_carlo_folder_as_its_output(tmp_path, capsys):
    """`--out` naming a Monte Carlo run (here the entry's own folder, copied) is another
    run's folder: refused after the entries are read and before anything is written."""
    mc = tmp_path / "mc"
    shutil.copytree(RUN / "heldout_sigma_500", mc)
    before = {p.name: p.read_bytes() for p in mc.iterdir()}
    assert main(["compare", "--entry", f"a={mc}", "--out", str(mc)]) == 2
    assert f"--out {mc} holds the files of another run ('coopjax montecarlo'" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in mc.iterdir()} == before
