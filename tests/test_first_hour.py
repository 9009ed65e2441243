"""A newcomer's first hour (issue #32): the README's API block as a plain script, bundled names
before folders, progress lines off a terminal, typed study rows, the small API edges.
"""

from __future__ import annotations

import csv
import io
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from orchestrator.study import LocalBackend

ROOT = Path(__file__).resolve().parent.parent


def _env(**extra: str) -> dict:
    """The environment of a user's process: this checkout importable, ``extra`` set."""
    path = os.pathsep.join([str(ROOT)] + ([os.environ["PYTHONPATH"]]
                                          if os.environ.get("PYTHONPATH") else []))
    return dict(os.environ, PYTHONPATH=path, **extra)


def readme_api_block() -> str:
    """The ```python block of the README's "Python API" item, dedented."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    at = text.index("**The Python API**")
    m = re.search(r"```python\n(.*?)```", text[at:], re.S)
    assert m, "the README's API item has no ```python block"
    return textwrap.dedent(m.group(1))


# -- row 1: the API from a plain script ------------------------------------------------------
@pytest.mark.fmu
@pytest.mark.closed_loop
def test_the_readme_api_block_runs_as_a_plain_script(built_fmus, tmp_path):
    """The README's block saved as a script without a ``__main__`` guard and run with python
    in a fresh folder: it runs once (the study's workers do not run it again), exit 0, and no
    row is a worker's death (before: its run() ran 17 times, every case 'failed')."""
    block = readme_api_block()
    assert "if __name__" not in block and "study(" in block
    script = tmp_path / "first.py"
    # one line per execution of the script's body: the workers must not add any
    script.write_text('print("SCRIPT BODY RUNS", flush=True)\n' + block, encoding="utf-8")
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=900,
                          env=_env(AUV_COSIM_FMU_DIR=str(built_fmus["AuvPlant"].parent)))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("SCRIPT BODY RUNS") == 1, proc.stdout[-2000:]
    assert "building the FMUs" not in proc.stderr  # the session's FMUs, through the variable
    kpis = next(tmp_path.glob("results/*/kpis.csv"))
    with kpis.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert rows and all(r["verdict"] for r in rows), [(r["status"], r["reason"]) for r in rows]
    assert not [r for r in rows if r["status"] in ("failed", "infrastructure")
                and not r["verdict"]]
    assert (tmp_path / "figures").is_dir() and list((tmp_path / "figures").glob("*.png"))


BOOM = '''
import os
if os.getpid() != {parent}:  # a worker process: it dies while it starts
    os._exit(3)

def case(payload):
    return {{"id": payload["id"], "status": "completed"}}
'''


def test_a_worker_that_dies_while_starting_is_infrastructure(tmp_path, monkeypatch):
    """A worker that dies before its case runs (here: importing the case function kills
    every spawned child) says nothing about the case: infrastructure rows, run again next
    time, never ``failed`` (before: 'the worker process died', a verdict for good)."""
    (tmp_path / "boom_case.py").write_text(BOOM.format(parent=os.getpid()))
    monkeypatch.syspath_prepend(str(tmp_path))
    import boom_case

    backend = LocalBackend(2, case_function=boom_case.case)
    results: list = []
    backend.run([{"id": i} for i in "abc"], results.append, lambda: False)
    assert sorted(r["id"] for r in results) == ["a", "b", "c"]
    assert {r["status"] for r in results} == {"infrastructure"}, results
    assert all("while starting" in r["error"] and "before running the case" in r["error"]
               for r in results)


# -- row 2: a folder named like a bundled scenario or study ---------------------------------
def test_bundled_names_come_before_folders_of_that_name(tmp_path, monkeypatch):
    """``mkdir paper; auv-cosim run paper`` and ``study("smoke", out="smoke")`` twice: the
    folder hid the bundled file and was read as a file ('Is a directory')."""
    from orchestrator.core.scenario import SCENARIO_DIR, ScenarioError, load_scenario
    from orchestrator.study import StudyError, load_study

    monkeypatch.chdir(tmp_path)
    for name in ("paper", "smoke", "suite/line"):
        (tmp_path / name).mkdir(parents=True)
    assert load_scenario("paper").path == SCENARIO_DIR / "paper.toml"
    assert load_scenario("suite/line").path == SCENARIO_DIR / "suite" / "line.toml"
    assert load_study("smoke").path == SCENARIO_DIR / "studies" / "smoke.toml"
    # a file of that name still comes first; a folder of no bundled name is never read
    (tmp_path / "mine").mkdir()
    with pytest.raises(ScenarioError, match=r"^mine: is a folder, not a scenario file"):
        load_scenario("mine")
    with pytest.raises(StudyError, match=r"^mine: is a folder, not a study file"):
        load_study("mine")
    study = tmp_path / "s.toml"
    study.write_text('name = "s"\nscenarios = ["paper"]\n')
    assert load_study(study).scenarios == [SCENARIO_DIR / "paper.toml"]


# -- row 5: progress off a terminal -----------------------------------------------------------
@pytest.mark.fmu
def test_progress_off_a_terminal_is_a_line_per_ten_percent(built_fmus, tmp_path):
    """Output piped to a file or a CI log: no carriage-return bars (before: tqdm's bars filled
    the log unless -q), a plain line per 10 %, for a run and for a study."""
    fmu_dir = str(built_fmus["AuvPlant"].parent)
    cmd = [sys.executable, "-m", "orchestrator"]
    run = subprocess.run(cmd + ["run", "paper", "--stop", "4", "--no-figures", "--no-build",
                                "--fmu-dir", fmu_dir, "--out", str(tmp_path / "run")],
                         cwd=tmp_path, env=_env(), capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 3, run.stderr  # completed, not settled in 4 s
    assert "\r" not in run.stderr and "\x1b" not in run.stderr
    lines = [ln for ln in run.stderr.splitlines() if ln.startswith("paper: ")]
    assert lines == [f"paper: {p} % ({4 * p} of 400 steps)" for p in range(10, 101, 10)]
    spec = tmp_path / "tiny.toml"
    spec.write_text('name = "tiny"\nscenarios = ["paper"]\n[set]\n"simulation.stop" = 1.0\n'
                    '[grid]\n"instances.plant.parameters.V_c_xi" = [0.2, 0.4]\n')
    study = subprocess.run(cmd + ["study", str(spec), "--out", str(tmp_path / "tiny"),
                                  "--no-build", "--fmu-dir", fmu_dir, "--workers", "1"],
                           cwd=tmp_path, env=_env(), capture_output=True, text=True,
                           timeout=300)
    assert study.returncode == 0, study.stderr
    assert "\r" not in study.stderr and "\x1b" not in study.stderr
    lines = [ln for ln in study.stderr.splitlines() if ln.startswith("tiny: ")]
    assert lines == ["tiny: 50 % (1 of 2 cases; not settled 1)",
                     "tiny: 100 % (2 of 2 cases; not settled 2)"], study.stderr


def test_progress_lines_one_per_mark_and_a_bar_on_a_terminal():
    from orchestrator.core.recorder import ProgressLines, progress_bar

    out = io.StringIO()
    bar = progress_bar(8, "smoke", "case", initial=3, stream=out)
    assert isinstance(bar, ProgressLines)
    bar.update(1)  # 4 of 8: past 40 % and 50 %, one line
    bar.set_postfix_str("tracked 4")
    bar.update(4)
    bar.close()
    assert out.getvalue() == ("smoke: 50 % (4 of 8 cases)\n"
                              "smoke: 100 % (8 of 8 cases; tracked 4)\n")

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    assert not isinstance(progress_bar(8, "smoke", "case", stream=Tty()), ProgressLines)


# -- row 6: typed study results ---------------------------------------------------------------
def test_typed_rows_numbers_none_and_text():
    from orchestrator.api import typed_rows

    rows = [{"case": "12e456789012", "scenario": "paper", "seed": "1", "band_exits": "0",
             "settling_time": "15.8", "score": "", "reason": "settled at 15.8 s",
             "scheme": "gs"},
            {"case": "2b98fe3890b5", "scenario": "line", "seed": "", "band_exits": "3",
             "settling_time": "", "score": "2.5", "reason": "", "scheme": "jacobi"}]
    a, b = typed_rows(rows)
    assert a == {"case": "12e456789012", "scenario": "paper", "seed": 1, "band_exits": 0,
                 "settling_time": 15.8, "score": None, "reason": "settled at 15.8 s",
                 "scheme": "gs"}
    assert b["seed"] is None and b["settling_time"] is None and b["score"] == 2.5
    assert b["reason"] is None and b["band_exits"] == 3 and isinstance(b["band_exits"], int)


@pytest.mark.fmu
def test_study_rows_are_typed_and_reprs_short(built_fmus, tmp_path, monkeypatch):
    """``StudyResult.rows`` held raw CSV strings ('15.8', '' for missing), ``to_pandas()``
    without pandas was a bare ModuleNotFoundError, ``RunResult``'s repr the whole summary."""
    from orchestrator.api import run, study

    fmu_dir = built_fmus["AuvPlant"].parent
    spec = tmp_path / "tiny.toml"
    spec.write_text('name = "tiny"\nscenarios = ["paper"]\n[set]\n"simulation.stop" = 2.0\n'
                    '[grid]\n"instances.plant.parameters.V_c_xi" = [0.2, 0.4]\n')
    s = study(spec, tmp_path / "tiny", fmu_dir=fmu_dir, build=False, workers=1)
    row = s.rows[0]
    assert isinstance(row["instances.plant.parameters.V_c_xi"], float)
    assert isinstance(row["iae_delta"], float) and isinstance(row["duration"], float)
    assert row["settling_time"] is None  # not settled in 2 s: no value
    assert isinstance(row["case"], str) and row["verdict"] == "not settled"
    assert len(repr(s)) < 200 and "tiny" in repr(s)
    r = run("paper", stop=1.0, fmu_dir=fmu_dir, build=False)
    assert len(repr(r)) < 300 and "verdict='not settled'" in repr(r)
    assert "metrics" not in repr(r)
    monkeypatch.setitem(sys.modules, "pandas", None)  # as if pandas were not installed
    for obj in (s, r):
        with pytest.raises(ImportError, match=r"needs pandas.*pip install") as info:
            obj.to_pandas()
        assert "\n" not in str(info.value)


# -- row 11: the small edges -------------------------------------------------------------------
@pytest.mark.fmu
def test_api_errors_name_the_api_argument(built_fmus):
    from orchestrator.api import run
    from orchestrator.core.scenario import ScenarioError

    fmu_dir = built_fmus["AuvPlant"].parent
    with pytest.raises(ScenarioError) as info:
        run("paper", set={"plant.V_c_xii": 0.3}, stop=1.0, fmu_dir=fmu_dir, build=False)
    assert "set['plant.V_c_xii']" in str(info.value) and "--set" not in str(info.value)
    with pytest.raises(ScenarioError) as info:
        run("paper", set={"plnt.V_c_xi": 0.3}, stop=1.0, fmu_dir=fmu_dir, build=False)
    assert str(info.value).startswith("set['plnt.V_c_xi']: ")
    with pytest.raises(ScenarioError) as info:
        run("paper", stop=-1.0, fmu_dir=fmu_dir, build=False)
    assert "command line" not in str(info.value) and "argument of run()" in str(info.value)


@pytest.mark.fmu
def test_set_simulation_keys_on_the_command_line(built_fmus, tmp_path, capsys):
    """``--set simulation.stop=5`` failed ('no instance simulation') though study files take
    that key; now stop, step, record_interval and scheme, checked like the file's own."""
    import json

    from orchestrator.cli import main

    fmu_dir = str(built_fmus["AuvPlant"].parent)
    out = tmp_path / "o"
    assert main(["run", "paper", "--set", "simulation.stop=2", "--set", "simulation.step=0.02",
                 "--set", "simulation.record_interval=0.04", "--set",
                 "simulation.scheme=jacobi", "--fmu-dir", fmu_dir, "--no-build",
                 "--no-figures", "-q", "--out", str(out)]) == 3  # completed, not settled
    sim = json.loads((out / "summary.json").read_text())["scenario"]["simulation"]
    assert (sim["stop"], sim["step"], sim["record_interval"], sim["scheme"]) == (
        2.0, 0.02, 0.04, "jacobi")
    capsys.readouterr()
    for arg, expect in (("simulation.stopp=5", "did you mean 'stop'?"),
                        ("simulation.stop=-1", "given by --set simulation.stop"),
                        ("simulation.scheme=jaco", "expected one of gs, jacobi")):
        assert main(["run", "paper", "--set", arg, "--fmu-dir", fmu_dir, "--no-build",
                     "--no-figures", "-q", "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and expect in err, err


def test_study_help_says_bundled_names(capsys):
    from orchestrator.cli import main

    with pytest.raises(SystemExit):
        main(["study", "--help"])
    assert "bundled" in capsys.readouterr().out
