"""A newcomer's first hour (issue #32): the README's API block as a plain script, bundled names
before folders, progress lines off a terminal, typed study rows, the small API edges.
"""

from __future__ import annotations

import csv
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
