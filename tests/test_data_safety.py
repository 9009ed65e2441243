"""Issue #31, the third round of data safety: files read bounded, writes that never follow a
link, one kind of output per folder, a run's output budget, exact command-line values.

Each test is a row of the issue's table that failed on the main of 2026-12-25 (b416a25) and
holds now:

* row 2: a state, scenario or study file that is a device (``/dev/zero``: 7.7 GB RSS, then
  killed) or a FIFO (blocked forever) is refused at once; a file larger than its limit is
  refused while it is read, whatever ``stat`` says;
* row 3: a symlink planted at the lock, ``results.csv.part``, ``summary.json``'s or
  ``kpis.csv``'s names truncated its target: now refused, the target untouched;
* row 5: ``stop = 2147483648`` warned of a 34.4 TB results.csv and started writing: refused
  before it starts, unless ``--max-output``;
* rows 7 and 11: ``record_interval = 1e308`` / ``5e-324``, arrays nested 20,000 deep, a
  5,000-digit ``--set`` value (tracebacks), a ``--set`` value with a line break (the rest
  dropped silently): one line each;
* row 12: a run into a study's folder and a study into a run's (one folder held both);
* row 13: the algebraic-loop error listed connections that are not on the loop;
* row 14: a run stopped by a full disk was judged `not settled`: now `infrastructure`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import fmu_dir

from orchestrator.cli import main
from orchestrator.core.reading import check_depth, read_bounded
from orchestrator.core.scenario import ScenarioError, parse_value

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "scenarios" / "paper.toml").read_text()


def _one_line(capsys, *parts: str) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for part in parts:
        assert part in err, err
    return err


# -- row 2: one bounded reader ------------------------------------------------------------
def test_a_device_or_a_fifo_is_refused_at_once(tmp_path, capsys):
    """/dev/zero as a state, scenario or study file, and a FIFO with no writer as a state
    file: one line, status 2, at once (the FIFO in a subprocess with a 20 s limit: before,
    it blocked forever), and no results folder."""
    out = tmp_path / "out"
    assert main(["run", "paper", "--from-state", "/dev/zero", "--no-build", "-q",
                 "--out", str(out)]) == 2
    _one_line(capsys, "/dev/zero: is a character device, not a state file")
    assert main(["run", "/dev/zero", "--no-build", "-q", "--out", str(out)]) == 2
    _one_line(capsys, "/dev/zero: is a character device, not a scenario file")
    assert main(["study", "/dev/zero", "--out", str(out)]) == 2
    _one_line(capsys, "/dev/zero: is a character device, not a study file")
    assert not out.exists()
    fifo = tmp_path / "state.fifo"
    os.mkfifo(fifo)
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run", "paper",
                           "--from-state", str(fifo), "--no-build", "-q", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=20)
    assert proc.returncode == 2, proc.stderr
    assert f"{fifo}: is a FIFO (named pipe), not a state file" in proc.stderr
    assert time.monotonic() - t0 < 20 and not out.exists()


def test_the_limit_holds_while_reading_whatever_stat_says(tmp_path):
    """/proc files say 0 bytes and have more: the limit is counted on the bytes read; a
    sparse file over the limit is refused before a byte is read (its size is known)."""
    with pytest.raises(ScenarioError, match="has more than the 10 bytes a test file may have"):
        read_bounded(Path("/proc/self/maps"), 10, "test", ScenarioError)
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:
        fh.truncate(5 * 1024 ** 2)   # sparse: 5 MiB of zeros, no disk used
    with pytest.raises(ScenarioError, match=r"is 5242880 bytes, more than the 4194304"):
        read_bounded(big, 4 * 1024 ** 2, "scenario", ScenarioError)
    assert read_bounded(big, 6 * 1024 ** 2, "scenario", ScenarioError) == bytes(5 * 1024 ** 2)


# -- rows 7 and 11: one line for every bad value ------------------------------------------
def _with_simulation(line: str) -> str:
    text = PAPER.replace("\nrecord_interval", "\n# record_interval", 1)
    return text.replace("[simulation]\n", f"[simulation]\n{line}\n", 1)


@pytest.mark.parametrize("value", ["1e308", "5e-324"])
def test_an_absurd_record_interval_is_one_line(tmp_path, capsys, value):
    path = tmp_path / "ri.toml"
    path.write_text(_with_simulation(f"record_interval = {value}"))
    assert main(["run", str(path), "--no-build", "-q", "--out", str(tmp_path / "o")]) == 2
    _one_line(capsys, f"{path}:", f"record_interval = {float(value)!r} s must be a positive "
              "whole multiple of step")
    assert not (tmp_path / "o").exists()


def test_arrays_nested_twenty_thousand_deep_are_one_line(tmp_path, capsys):
    """tomllib recursed into a RecursionError traceback; and a tree deeper than MAX_DEPTH
    that the parser can read is refused by the iterative check (any depth, bounded stack)."""
    path = tmp_path / "deep.toml"
    path.write_text(PAPER + "\ndeep = " + "[" * 20000 + "]" * 20000 + "\n")
    assert main(["run", str(path), "--no-build", "-q", "--out", str(tmp_path / "o")]) == 2
    _one_line(capsys, f"{path}: not a scenario file: tables or arrays nested too deep")
    tree: list = []
    for _ in range(100_000):
        tree = [tree]
    with pytest.raises(ScenarioError, match="nested more than 64 deep"):
        check_depth(tree, "x.json", ScenarioError)


@pytest.mark.parametrize("text, message", [
    ("4\n[simulation]\nstop=1e9", "the value has a control character ('\\n' at 1)"),
    ("9" * 5000, "an integer of more than 4300 digits"),
    ("[" * 3000 + "]" * 3000, "the value nests arrays too deep"),
    ("4\tx", "the value has a control character ('\\t' at 1)"),
])
def test_a_set_value_is_exactly_one_value(text, message):
    with pytest.raises(ScenarioError) as exc:
        parse_value(text, "--set controller.delta_0")
    assert str(exc.value).startswith("--set controller.delta_0: ") and message in str(
        exc.value), str(exc.value)
    assert parse_value("4", "x") == 4 and parse_value("word", "x") == "word"


def test_a_set_value_with_a_line_break_is_refused_by_the_cli(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", "paper", "--no-build", "-q", "--out", str(out), "--set",
                 "controller.delta_0=4\n[simulation]\nstop=1e9"]) == 2
    _one_line(capsys, "--set controller.delta_0: the value has a control character")
    assert not out.exists()


# -- row 5: the run's output budget -------------------------------------------------------
@pytest.mark.fmu
def test_a_run_beyond_its_output_budget_is_refused_before_it_starts(built_fmus, tmp_path,
                                                                   capsys):
    """stop = 2^31 s: about 34 TB of results.csv, refused with the estimate, no folder; a
    20 s run under --max-output 10kB likewise; with --max-output 1MB it runs."""
    common = ["--fmu-dir", str(fmu_dir(built_fmus)), "--no-build", "-q", "--no-figures"]
    out = tmp_path / "o"
    assert main(["run", "paper", "--stop", "2147483648", *common, "--out", str(out)]) == 2
    _one_line(capsys, "results.csv would be about 34.4 TB", "more than the 10 GB a run may "
              "write", "--max-output SIZE allows more")
    assert not out.exists()
    assert main(["run", "paper", "--stop", "20", "--max-output", "10kB", *common,
                 "--out", str(out)]) == 2
    _one_line(capsys, "(201 rows x", "more than the 10 kB a run may write")
    assert not out.exists()
    assert main(["run", "paper", "--stop", "20", "--max-output", "1MB", *common,
                 "--out", str(out)]) in (0, 3)
    assert (out / "results.csv").stat().st_size < 1e6
    capsys.readouterr()
    assert main(["run", "paper", "--max-output", "lots", *common, "--out", str(out)]) == 2
    _one_line(capsys, "--max-output 'lots': not a size")


# -- row 3: no write follows a link -------------------------------------------------------
@pytest.mark.fmu
@pytest.mark.parametrize("name", [".auv-cosim.lock", "results.csv.part", "summary.json",
                                  "results.csv"])
def test_a_link_planted_at_a_fixed_name_is_refused_and_its_target_untouched(
        built_fmus, tmp_path, capsys, name):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / name).symlink_to(victim)
    rc = main(["run", "paper", "--stop", "2", "--fmu-dir", str(fmu_dir(built_fmus)),
               "--no-build", "-q", "--no-figures", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc in (1, 2) and "symbolic link" in err and "Traceback" not in err, err
    assert victim.read_text() == "precious\n"
    assert (out / name).is_symlink()
    assert not any(p.is_symlink() for p in out.iterdir() if p.name != name)


def test_the_atomic_writers_never_write_through_a_link(tmp_path):
    """The temporary name is the process's own, created O_EXCL | O_NOFOLLOW; a final name
    that is a link is refused (the victim keeps its bytes), and so is kpis.csv's."""
    from orchestrator.core.output import OutputWriteError, write_json_atomic, write_text_atomic
    from orchestrator.study.columns import KpiFile

    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    for name, write in (("a.json", lambda p: write_json_atomic(p, {"x": 1})),
                        ("b.md", lambda p: write_text_atomic(p, "text"))):
        (tmp_path / name).symlink_to(victim)
        with pytest.raises(OutputWriteError, match="is a symbolic link"):
            write(tmp_path / name)
    (tmp_path / "kpis.csv").symlink_to(victim)
    with pytest.raises(OutputWriteError, match="is a symbolic link"):
        KpiFile(tmp_path / "kpis.csv", ["case", "status"]).start({})
    assert victim.read_text() == "precious\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.md", "kpis.csv",
                                                         "victim.txt"]
    # the former fixed temporary names planted as links are simply not used
    (tmp_path / "c.json.tmp").symlink_to(victim)
    write_json_atomic(tmp_path / "c.json", {"y": 2})
    assert json.loads((tmp_path / "c.json").read_text()) == {"y": 2}
    assert victim.read_text() == "precious\n"


# -- row 12: one kind of output per folder ------------------------------------------------
@pytest.mark.fmu
def test_a_run_and_a_study_never_share_a_folder(built_fmus, tmp_path, capsys):
    common = ["--fmu-dir", str(fmu_dir(built_fmus)), "--no-build", "-q", "--no-figures"]
    run_dir, study_dir = tmp_path / "run", tmp_path / "study"
    assert main(["run", "paper", "--stop", "2", *common, "--out", str(run_dir)]) in (0, 3)
    capsys.readouterr()
    assert main(["study", "smoke", "--out", str(run_dir), "-q"]) == 2
    _one_line(capsys, f"{run_dir}: holds a run's results (results.csv, summary.json)")
    assert not (run_dir / "kpis.csv").exists()
    study_dir.mkdir()
    (study_dir / "study.json").write_text("{}")
    assert main(["run", "paper", "--stop", "2", *common, "--out", str(study_dir)]) == 2
    _one_line(capsys, f"{study_dir}: holds a study's results (study.json)")
    assert not (study_dir / "results.csv").exists()


# -- row 13: the algebraic loop named by its own connections ------------------------------
@pytest.mark.fmu
def test_the_algebraic_loop_error_lists_only_the_loop(built_fmus, tmp_path, capsys):
    """target <-> est is the loop (both have direct feed-through); a second estimator fed by
    the first hangs downstream of it and is not on it: neither it nor its connection is
    named (before, both were)."""
    text = PAPER.replace('"plant.xi -> target.xi",', '"est.delta -> target.xi",\n'
                         '  "target.delta -> est.delta_meas",\n'
                         '  "est.delta -> after.delta_meas",', 1)
    text += '\n[instances.est]\nfmu = "TargetEstimator"\n'
    text += '\n[instances.after]\nfmu = "TargetEstimator"\n'
    path = tmp_path / "loop.toml"
    path.write_text(text)
    assert main(["run", str(path), "--fmu-dir", str(fmu_dir(built_fmus)), "--no-build", "-q",
                 "--no-figures", "--out", str(tmp_path / "o")]) == 2
    err = _one_line(capsys, "algebraic loop", "est.delta -> target.xi",
                    "target.delta -> est.delta_meas")
    assert "after" not in err, err


# -- row 14: a full disk is infrastructure, not a verdict ---------------------------------
def test_a_run_stopped_by_a_full_disk_is_infrastructure_not_judged():
    """The verdict rules: a failed run whose error is an output write (OSError) is
    `infrastructure`; a collision seen before it still wins (precedence)."""
    from orchestrator.auv.verdict import Evidence, VerdictCriteria, decide

    ev = Evidence("failed", 12.0, judged=True, start_time=0.0)
    ev.failure_time, ev.failure_kind = 12.0, "infrastructure"
    ev.failure_message = "cannot write out/results.csv.part: No space left on device"
    v = decide(ev, VerdictCriteria())
    assert v.verdict == "infrastructure" and "No space left on device" in v.reason
    ev.collision_time, ev.collision_range, ev.safety_radius = 5.0, 0.5, 1.0
    assert decide(ev, VerdictCriteria()).verdict == "collided"


# -- the acceptance campaign, a sample ---------------------------------------------------
@pytest.mark.fmu
def test_a_sample_of_the_bad_input_campaign(built_fmus, tmp_path):
    """40 generated cases of benchmarks/bad_inputs.py (10 of each kind, seed 31; the full
    1,000 are run by hand, docs/reliability.md): no traceback, no signal, no hang, no folder
    for a refused input. Most cases are refused; a mutation that happens to be valid runs."""
    from benchmarks.bad_inputs import run_campaign

    summary = run_campaign(40, tmp_path, fmu_dir(built_fmus), seed=31)
    assert summary["failing"] == [], json.dumps(summary["failing"], indent=1)[:4000]
    assert sum(by.get("refused", 0) for by in summary["counts"].values()) >= 30
    assert set(summary["counts"]) == {"scenario", "study", "state", "set"}
