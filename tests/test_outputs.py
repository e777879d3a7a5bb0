"""Output paths refused before any work, atomic writes, strict JSON, run folders."""

from __future__ import annotations

import functools
import json
import os
import re
import unittest.mock
from pathlib import Path

import numpy as np
import pytest

from _processes import sigkill, wait_for

from coopjax import cli, montecarlo, outputs


def test_unwritable_or_wrong_kind_outputs_are_refused_naming_the_flag(tmp_path):
    a_file = tmp_path / "taken"
    a_file.write_text("x")
    with pytest.raises(ValueError, match=r"--out .*taken is a file, not a folder"):
        outputs.output_dir(a_file)
    with pytest.raises(ValueError, match=r"--out /proc/coopjax_x cannot be written"):
        outputs.output_dir("/proc/coopjax_x")
    with pytest.raises(ValueError, match=r"--out .* is a folder: name a file"):
        outputs.output_file(tmp_path)
    with pytest.raises(ValueError, match=r"--out must end in .gif or .mp4"):
        outputs.output_file(tmp_path / "movie.avi", suffixes=(".gif", ".mp4"))
    assert outputs.output_dir(tmp_path / "new" / "folder").is_dir()


def _writers(tmp_path):
    """Each kind of file the commands write, by the function that writes it: (path, write)."""
    from coopjax import plots, render, scene

    rng = np.random.default_rng(0)
    metrics = {"adaptive": np.array([False, True, False, True]), "diverged": np.zeros(4, bool),
               "steady_norm_rmse": rng.uniform(0.01, 0.1, (4, 2))}
    frames = lambda v: np.full((2, 8, 8, 3), v, np.uint8)  # noqa: E731
    return {
        "npz": (tmp_path / "per_scenario.npz", lambda p, v: outputs.write_npz(p, compressed=True, a=np.full(3, v))),
        "png": (tmp_path / "distribution.png",
                lambda p, v: plots.montecarlo_distribution({**metrics, "steady_norm_rmse": metrics["steady_norm_rmse"] * v},
                                                           p)),
        "xml": (tmp_path / "scene.xml", lambda p, v: scene.write_scene_xml(
            p, scene.PAPER_PLACEMENTS if v == 1 else scene.placements_on_circle(3))),
        "gif": (tmp_path / "movie.gif", lambda p, v: render.write_animation(frames(40 * v), p, fps=10)),
        "json": (tmp_path / "a.json", lambda p, v: outputs.write_json(p, {"v": v})),
        "md": (tmp_path / "a.md", lambda p, v: outputs.write_text(p, f"v {v}\n")),
    }


@pytest.mark.parametrize("kind", ["npz", "png", "xml", "gif", "json", "md"])
def test_a_kill_during_a_write_leaves_the_old_file(tmp_path, kind):
    """A kill (here KeyboardInterrupt) while the new file is being written, before it is
    renamed into place: the old file stays, byte for byte, and no temporary file remains."""
    path, write = _writers(tmp_path)[kind]
    write(path, 1)
    old = path.read_bytes()

    def killed(*_args):
        raise KeyboardInterrupt

    with unittest.mock.patch.object(outputs.os, "replace", killed), pytest.raises(KeyboardInterrupt):
        write(path, 2)
    assert path.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    write(path, 2)  # and without the kill the new file replaces it
    assert path.read_bytes() != old


def test_a_sigkill_during_a_write_leaves_a_temporary_that_the_next_claim_removes(tmp_path):
    """SIGKILL (nothing of Python runs) in the middle of an atomic write: the old file is whole
    and a .NAME.tmp-XXXXXXXX.ext temporary is left; claiming the folder again (a resume, a new
    run of the same command) removes it, and the files of the run are untouched.  An earlier
    version's .NAME.XXXXXXXX.ext goes too; other dot-files stay."""
    import subprocess
    import sys

    folder = tmp_path / "run"
    folder.mkdir()
    outputs.write_json(folder / "montecarlo.json", {"n": 1})
    outputs.write_manifest(folder, "coopjax montecarlo", {"n": 1}, complete=False)
    writer = ("import sys, time\nfrom coopjax import outputs\n"
              "def write(f):\n    f.write(b'{\"n\": 2')\n    f.flush()\n    time.sleep(60)\n"
              "outputs.atomic_write(sys.argv[1], write)\n")
    child = subprocess.Popen([sys.executable, "-c", writer, str(folder / "montecarlo.json")])
    try:
        left = wait_for(lambda: [p for p in folder.iterdir() if p.name.startswith(".montecarlo.tmp-") and p.stat().st_size])
        sigkill(child)
    finally:
        child.kill()
    assert len(left) == 1 and left[0].exists() and re.fullmatch(r"\.montecarlo\.tmp-\w{8}\.json", left[0].name)
    assert json.loads((folder / "montecarlo.json").read_text()) == {"n": 1}
    (folder / ".checkpoint.k3j2h1g0.npz").write_bytes(b"")  # an earlier version's temporary
    (folder / ".keep").write_text("mine")
    outputs.claim_run_folder(folder, "coopjax montecarlo", {"n": 1}, resume=True)
    assert sorted(p.name for p in folder.iterdir()) == [".keep", "manifest.json", "montecarlo.json"]
    assert json.loads((folder / "montecarlo.json").read_text()) == {"n": 1}


def test_no_command_writes_a_result_file_in_place():
    """Every file a command leaves is written through `outputs` (atomic): no direct savefig,
    np.savez, imwrite or write_text elsewhere in the package."""
    direct = re.compile(r"savefig\((?!tmp)|np\.savez|imwrite\((?!tmp)|(?<!outputs)\.write_(text|bytes)\(|open\([^)]*[\"']w")
    package = Path(outputs.__file__).parent
    found = [f"{f.name}:{i}" for f in sorted(package.glob("*.py")) if f.name != "outputs.py"
             for i, line in enumerate(f.read_text().splitlines(), 1) if direct.search(line)]
    # bench's worker hands its task and result through files of its own temporary folder
    assert [x for x in found if not x.startswith("bench.py:")] == []


@pytest.mark.parametrize("argv", [
    ["montecarlo", "--n", "2", "--out", "{file}", "--quiet"],
    ["experiments", "--out", "{file}", "--quiet"],
    ["bench", "--batch", "1", "--grad-batch", "0", "--out", "/proc/coopjax_x/bench.json"],
    ["scene", "--arms", "3", "--out", "/proc/coopjax_x/three.xml"],
    ["render", "--case", "disturb", "--out", "{file}/r.gif"],
    ["tune", "--steps", "1", "--out", "{file}"],
])
def test_every_command_refuses_its_output_before_any_work(argv, tmp_path, capsys):
    """Each answers in well under a second (no compile), with exit code 2 and the flag."""
    a_file = tmp_path / "taken"
    a_file.write_text("x")
    assert cli.main([a.replace("{file}", str(a_file)) for a in argv]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and ("cannot be written" in err or "not a folder" in err), err


def test_scene_arms_without_out_is_refused(capsys):
    assert cli.main(["scene", "--write", "--arms", "3"]) == 2
    assert "--arms 3 needs --out" in capsys.readouterr().err


def test_atomic_write_leaves_the_old_file_when_the_writer_fails(tmp_path):
    path = tmp_path / "results.json"
    outputs.write_text(path, "old\n")

    def broken(f):
        f.write("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        outputs.atomic_write(path, broken, binary=False)
    assert path.read_text() == "old\n"
    assert os.listdir(tmp_path) == ["results.json"]  # no temporary file left behind


def test_a_batch_where_everyone_diverged_writes_strict_json_and_says_so(tmp_path):
    metrics = {"adaptive": np.array([False, True]), "diverged": np.array([True, True]), "transient_end": 5.0,
               "steady_norm_rmse": np.ones((2, 2)), "transient_norm_rmse": np.ones((2, 2)),
               "saturated_share": np.zeros(2), "max_arm_weld": np.zeros(2)}
    summary = montecarlo.summarize(metrics)
    path = outputs.write_json(tmp_path / "montecarlo.json", summary)
    text = path.read_text()
    assert "NaN" not in text
    stats = json.loads(text)["cases"]["with"]["steady_attitude_rad"]
    assert stats["p50"] is None and stats["count"] == 0 and stats["diverged_share"] == 1.0
    assert "no statistic: every scenario diverged" in montecarlo.format_summary(summary)
    assert summary["diverged_scenarios"] == 2 and summary["nonfinite_scenarios"] == 0
    metrics["max_f_h"] = np.array([1.0, np.nan])
    assert montecarlo.summarize(metrics)["nonfinite_scenarios"] == 1


def test_a_killed_monte_carlo_resumes_to_the_same_result(tmp_path):
    """3 people x 2 cases over 6 s (the CLI test's program, which runs up to 20.48 s): a run
    stopped after 3 of its 6 chunks (as a kill would leave it: progress.npz, the manifest
    incomplete) and resumed gives the same numbers, bit for bit, as a run never stopped."""
    run = functools.partial(montecarlo.main_job, 3, duration=6.0, progress=False)
    whole = run(4, out_dir=tmp_path / "whole")

    class Killed(Exception):
        pass

    calls = []
    save = montecarlo.save_progress

    def save_then_die(path, progress):
        save(path, progress)
        calls.append(progress.first)
        if len(calls) == 3:
            raise Killed

    with unittest.mock.patch.object(montecarlo, "save_progress", save_then_die), pytest.raises(Killed):
        run(4, out_dir=tmp_path / "split")
    manifest = json.loads((tmp_path / "split" / "manifest.json").read_text())
    assert not manifest["complete"] and (tmp_path / "split" / montecarlo.PROGRESS).exists()
    with pytest.raises(ValueError, match="holds an incomplete run of these settings: pass --resume"):
        run(4, out_dir=tmp_path / "split")
    with pytest.raises(ValueError, match="holds the files of another run"):
        run(5, out_dir=tmp_path / "split", resume=True)
    resumed = run(4, out_dir=tmp_path / "split", resume=True)
    for key in ("cases", "paired"):
        assert resumed[key] == whole[key]
    a = np.load(tmp_path / "whole" / "per_scenario.npz")
    b = np.load(tmp_path / "split" / "per_scenario.npz")
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    manifest = json.loads((tmp_path / "split" / "manifest.json").read_text())
    assert manifest["complete"] and "montecarlo.json" in manifest["files"]
    assert not (tmp_path / "split" / montecarlo.PROGRESS).exists()


def test_run_folders_refuse_other_runs_and_resume_their_own(tmp_path):
    settings = {"n": 2}
    folder = outputs.claim_run_folder(tmp_path / "run", "coopjax montecarlo", settings, resume=False)
    with pytest.raises(ValueError, match="holds an incomplete run of these settings: pass --resume"):
        outputs.claim_run_folder(folder, "coopjax montecarlo", settings, resume=False)
    with pytest.raises(ValueError, match=r"holds the files of another run \('coopjax montecarlo' with \{'n': 2\}\)"):
        outputs.claim_run_folder(folder, "coopjax montecarlo", {"n": 3}, resume=True)
    outputs.claim_run_folder(folder, "coopjax montecarlo", settings, resume=True)
    outputs.write_manifest(folder, "coopjax montecarlo", settings, complete=True, files=[folder / "a.json"])
    outputs.claim_run_folder(folder, "coopjax montecarlo", settings, resume=False)  # the same run again: written over
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match=r"holds files of something else \(notes.txt\)"):
        outputs.claim_run_folder(other, "coopjax experiments", settings, resume=False)
    with pytest.raises(ValueError, match="--resume .*empty: no run there"):
        outputs.claim_run_folder(tmp_path / "empty", "coopjax experiments", settings, resume=True)
    assert not (tmp_path / "empty").exists()  # a refused resume creates nothing


def test_a_run_folder_of_another_version_or_with_an_unreadable_manifest_is_refused_saying_so(tmp_path):
    """A complete (or incomplete) run folder written by another coopjax version is neither
    recomputed silently nor resumed into a mixture: refused, naming both versions; a
    manifest that is not JSON is reported as such, naming the flag the folder came by."""
    settings = {"n": 2}
    folder = outputs.claim_run_folder(tmp_path / "run", "coopjax montecarlo", settings, resume=False)
    outputs.write_manifest(folder, "coopjax montecarlo", settings, complete=True)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["versions"]["coopjax"] = "0.0.1"
    (folder / "manifest.json").write_text(json.dumps(manifest))
    ours = outputs.versions()["coopjax"]
    for resume, flag, state in ((False, "--out", "a complete"), (True, "--resume", "a complete")):
        with pytest.raises(ValueError, match=rf"{flag} .*run holds {state} run of coopjax 0.0.1; this is coopjax "
                                             rf"{re.escape(ours)}: its files stay as they are"):
            outputs.claim_run_folder(folder, "coopjax montecarlo", settings, resume=resume)
    assert json.loads((folder / "manifest.json").read_text())["versions"]["coopjax"] == "0.0.1"  # untouched
    (folder / "manifest.json").write_text('{"command": "coopjax montecarlo", "settings": ')
    with pytest.raises(ValueError, match=r"--resume .*run: .*manifest.json is not valid JSON: .*; clear the folder"):
        outputs.claim_run_folder(folder, "coopjax montecarlo", settings, resume=True)
    with pytest.raises(ValueError, match=r"--out .*run: .*manifest.json is not valid JSON"):
        outputs.claim_run_folder(folder, "coopjax montecarlo", settings, resume=False)


SHORT_RUN_S = 1.0


def test_a_full_device_at_a_monte_carlos_last_write_loses_nothing_and_resumes(tmp_path, capsys, monkeypatch):
    """`coopjax montecarlo` whose per-scenario arrays find the device full (simulated ENOSPC):
    one line naming the folder, rc 2, no half-written file, the manifest still incomplete;
    with space again, --resume finishes from the saved chunks with the uninterrupted run's
    numbers (the shapes of test_cli's Monte Carlo)."""
    from _disk import FullDevice

    argv = ["montecarlo", "--n", "3", "--seed", "4", "--duration", "6", "--quiet"]
    assert cli.main([*argv, "--out", str(tmp_path / "whole")]) == 0
    out = tmp_path / "full"
    monkeypatch.setattr(outputs, "open", FullDevice(0, only="per_scenario"), raising=False)
    assert cli.main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"coopjax: error: no space left on the device of {out} (") and "Traceback" not in err
    assert "nothing earlier was lost" in err and len(err.strip().splitlines()) == 1
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]
    assert json.loads((out / "manifest.json").read_text())["complete"] is False
    monkeypatch.undo()
    assert cli.main([*argv, "--resume", str(out)]) == 0
    a, b = (json.loads((d / "montecarlo.json").read_text()) for d in (tmp_path / "whole", out))
    assert a["cases"] == b["cases"] and a["paired"] == b["paired"]


def test_a_killed_main_job_resumes_from_its_first_gain_set_not_written(tmp_path):
    """The main job of two gain sets (Table I and σ = 500, the paper's controller), killed
    while it writes the second: the resume runs only that one and leaves the first as it
    was.  1 s runs: the bookkeeping does not depend on the length, and they go through the
    20 s study's compiled program (`batch.program_reference`)."""
    from coopjax import controllers, experiments

    sets = {name: controllers.resolve(name) for name in experiments.MAIN_GAIN_SETS}

    calls = []
    write = experiments.write_outputs

    def write_then_die(*args):
        calls.append(args[-1].name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return write(*args)

    with unittest.mock.patch.object(experiments, "write_outputs", write_then_die), pytest.raises(KeyboardInterrupt):
        experiments.main_job(tmp_path / "exp", duration=SHORT_RUN_S, progress=False, runs=sets)
    manifest = json.loads((tmp_path / "exp" / "manifest.json").read_text())
    assert manifest["done"] == ["table_i"] and not manifest["complete"]
    first = (tmp_path / "exp" / "table_i" / "table_ii.md").read_text()
    with unittest.mock.patch.object(experiments.batch, "run_study", wraps=experiments.batch.run_study) as runs:
        job = experiments.main_job(tmp_path / "exp", duration=SHORT_RUN_S, progress=False, resume=True, runs=sets)
    assert runs.call_count == 1  # sigma_500, not table_i again
    manifest = json.loads((tmp_path / "exp" / "manifest.json").read_text())
    runs_all = ["table_i", "sigma_500"]
    assert manifest["complete"] and manifest["done"] == runs_all
    assert (tmp_path / "exp" / "table_i" / "table_ii.md").read_text() == first
    assert set(job.summaries) == set(runs_all) and "table_i/table_ii.md" in manifest["files"]


# ------------------------------------------------------------------ Ctrl-C


def test_ctrl_c_during_the_first_compile_stops_the_run_at_once(tmp_path):
    """SIGINT to `coopjax montecarlo` while its program compiles (no compile cache, so the
    compile is under way): exit status 130 within seconds, the folder's manifest says
    incomplete, and the message says how to continue."""
    import signal
    import subprocess
    import sys
    import time

    out_dir = tmp_path / "mc"
    run = subprocess.Popen([sys.executable, "-m", "coopjax.cli", "montecarlo", "--n", "2", "--duration", "1",
                            "--out", str(out_dir), "--quiet", "--no-cache"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    while not (out_dir / "manifest.json").exists() and run.poll() is None:
        time.sleep(0.1)
    time.sleep(5.0)  # tracing and compiling the chunk program, a minute of work on this CPU
    assert run.poll() is None
    sent = time.perf_counter()
    run.send_signal(signal.SIGINT)
    _, err = run.communicate(timeout=60)
    assert run.returncode == 130, err[-2000:]
    assert time.perf_counter() - sent < 5.0
    assert "interrupted" in err and "--resume" in err
    assert json.loads((out_dir / "manifest.json").read_text())["complete"] is False


@pytest.mark.parametrize("command", [["montecarlo", "--n", "1"], ["export", "--gains", "sigma_500"]])
def test_ctrl_c_while_the_command_imports_ends_it_in_one_line(tmp_path, command):
    """SIGINT half a second into `python -m coopjax.cli` (the imports take seconds): exit
    status 130 and one line, no traceback, nothing written."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    run = subprocess.Popen([sys.executable, "-m", "coopjax.cli", *command, "--out", str(out)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(0.5)
    assert run.poll() is None
    run.send_signal(signal.SIGINT)
    _, err = run.communicate(timeout=60)
    assert run.returncode == 130, err[-2000:]
    assert err.strip() == "coopjax: interrupted while starting; nothing was done"
    assert not out.exists()


def test_an_interrupt_after_the_work_is_done_says_what_was_written():
    """A Ctrl-C that comes after a command wrote its outputs (an export, sil's report): rc 130
    and the line names what is complete."""
    import subprocess
    import sys

    code = ("from coopjax import cli; cli.FINISHED.append('the export in X is complete'); "
            "cli._exit_interrupted()")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 130
    assert run.stderr.strip() == ("coopjax: interrupted after the command's work was done: the export in X is "
                                  "complete")


def test_a_ctrl_c_lost_in_a_garbage_collection_callback_still_ends_the_run():
    """Python only prints an exception raised inside a gc callback: a Ctrl-C landing there
    is lost to the program.  The command's handler ends the process anyway, with 130."""
    import subprocess
    import sys
    import time

    code = ("import gc, os, signal, time\n"
            "from coopjax import cli\n"
            "signal.signal(signal.SIGINT, cli._on_interrupt)\n"
            "def kill_once(phase, info, done=[]):\n"
            "    if not done:\n"
            "        done.append(1)\n"
            "        os.kill(os.getpid(), signal.SIGINT)  # the handler runs here, inside the callback\n"
            "gc.callbacks.append(kill_once)\n"
            "gc.collect()\n"
            "print('still running', flush=True)\n"
            "time.sleep(30)\n")
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "still running" in out.stdout  # the interrupt was swallowed, as without the handler
    assert out.returncode == 130 and "interrupted" in out.stderr
    assert time.perf_counter() - t0 < 20


# ------------------------------------------------------------------ folders of other runs


def test_tune_and_compare_refuse_another_runs_folder_and_leave_nothing_when_refused(tmp_path, capsys):
    mc = tmp_path / "mc"
    outputs.claim_run_folder(mc, "coopjax montecarlo", {"n": 2}, resume=False)
    (mc / "montecarlo.json").write_text("{}")
    before = sorted(p.name for p in mc.iterdir())
    assert cli.main(["tune", "--steps", "1", "--out", str(mc)]) == 2
    assert f"--out {mc} holds the files of another run ('coopjax montecarlo'" in capsys.readouterr().err
    assert sorted(p.name for p in mc.iterdir()) == before
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "todo.txt").write_text("mine")
    assert cli.main(["tune", "--steps", "1", "--out", str(notes)]) == 2
    assert f"--out {notes} holds files of something else (todo.txt)" in capsys.readouterr().err
    # a resume of a folder that is not there, and a compare with a missing entry, create nothing
    assert cli.main(["tune", "--resume", str(tmp_path / "gone")]) == 2
    assert "--resume" in capsys.readouterr().err
    assert cli.main(["compare", "--entry", f"a={tmp_path / 'nowhere'}", "--out", str(tmp_path / "cmp")]) == 2
    assert "no montecarlo.json there" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mc", "notes"]


def test_compare_refuses_a_monte_carlo_folder_as_its_output(tmp_path):
    """The claim itself (the entries read first): a Monte Carlo folder is another run's."""
    mc = tmp_path / "mc"
    outputs.claim_run_folder(mc, "coopjax montecarlo", {"n": 2}, resume=False)
    with pytest.raises(ValueError, match=r"holds the files of another run \('coopjax montecarlo'"):
        outputs.claim_folder(mc, "coopjax compare")
    own = outputs.claim_folder(tmp_path / "cmp", "coopjax compare")
    outputs.write_manifest(own, "coopjax compare", {}, complete=True)
    assert outputs.claim_folder(own, "coopjax compare") == own  # its own earlier output is written over


@pytest.mark.parametrize("command", [["experiments"], ["montecarlo", "--n", "1"], ["tune"],
                                     ["compare", "--entry", "a=nowhere"]])
def test_a_second_writer_of_a_folder_is_refused_while_the_first_writes(tmp_path, capsys, command):
    """Every command that writes a folder holds its write lock (`outputs.writer_lock`) for the
    run: a second one started on the same folder meanwhile is refused at once, rc 2, and the
    folder is left to the first."""
    out = tmp_path / "run"
    with outputs.writer_lock(out):
        assert cli.main([*command, "--quiet", "--out", str(out)] if command[0] != "compare"
                        else [*command, "--out", str(out)]) == 2
    assert "another coopjax command is writing this folder now" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_a_checkpoint_that_is_no_regular_file_is_refused_before_it_is_read(tmp_path):
    link = tmp_path / "progress.npz"
    link.symlink_to("/dev/zero")
    with pytest.raises(ValueError, match=r"--resume: .*progress.npz is not a checkpoint this package wrote"):
        outputs.load_npz(link)
