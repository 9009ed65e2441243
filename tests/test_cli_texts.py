"""What the command line prints and where what it names is (issue #32, row 11).

* ``auv-cosim list``: no description of a bundled scenario or study mentions an issue
  number (a reader of the list has no issue tracker at hand);
* a failed run prints the FMU's message once (it came three times: the FMU's log line, the
  error line and the verdict line);
* every ``docs/*.md`` the help, the messages and the reports name is in the wheel, where
  ``auv-cosim --help`` says the documents are.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from helpers import fmu_dir

ROOT = Path(__file__).resolve().parents[1]
ISSUE = re.compile(r"issue\s*#?\s*\d+|#\d+", re.I)


def test_no_listed_description_mentions_an_issue_number(capsys):
    from orchestrator.cli import main
    from orchestrator.core.scenario import bundled, description

    for kind in ("scenarios", "studies"):
        for name, path in bundled(kind).items():
            assert not ISSUE.search(description(path)), f"{kind} {name}: {description(path)}"
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "suite/paper" in out and not ISSUE.search(out)


@pytest.mark.fmu
def test_a_failed_run_prints_the_fmus_message_once(built_fmus, tmp_path):
    """The paper's law goes singular in a lateral current (the plant's pitch limit, 19.74 s)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, "-m", "orchestrator", "run",
         str(ROOT / "scenarios" / "suite" / "lateral-current.toml"), "--set", "controller.mode=0",
         "--stop", "20", "--out", str(tmp_path / "out"), "--fmu-dir", str(fmu_dir(built_fmus)),
         "--no-build", "--no-figures", "-q"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 1, text
    message = "passed the limit theta_limit"  # a piece of the plant's message
    assert text.count(message) == 1, text
    assert "error: the run failed: instance 'plant': fmi2DoStep" in proc.stderr
    assert message in proc.stderr.split("error: the run failed:", 1)[1]
    verdict = next(line for line in proc.stdout.splitlines() if line.startswith("verdict:"))
    assert verdict.startswith("verdict: singular (the run failed at 19.74 s: plant: the FMU's "
                              "message above; before that"), verdict


def _named_docs() -> set:
    """The docs/*.md named by the help of every command, the messages and the reports."""
    from orchestrator.cli import make_parser

    parser = make_parser()
    texts = [parser.format_help()]
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    texts += [p.format_help() for p in sub.choices.values()]
    for path in sorted((ROOT / "orchestrator").rglob("*.py")):  # messages and report texts
        texts.append(path.read_text(encoding="utf-8"))
    return set(re.findall(r"docs/([a-z0-9_-]+\.md)", "\n".join(texts)))


def test_every_named_document_exists():
    named = _named_docs()
    assert {"studies.md", "verdicts.md", "errors.md", "byo-controller.md"} <= named
    assert sorted(n for n in named if not (ROOT / "docs" / n).is_file()) == []


@pytest.mark.fmu
def test_the_wheel_ships_the_named_documents(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-q",
                           "-w", str(tmp_path / "wheel")], capture_output=True, text=True,
                          timeout=600)
    if proc.returncode != 0 and "setuptools" in proc.stderr and "No matching" in proc.stderr:
        pytest.skip(f"no build backend to build the wheel with: {proc.stderr[-300:]}")
    assert proc.returncode == 0, proc.stderr[-3000:]
    wheel = next((tmp_path / "wheel").glob("antsmc_auv-*.whl"))
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        z.extractall(site)
    missing = sorted(n for n in _named_docs() if f"orchestrator/docs/{n}" not in names)
    assert missing == []
    # the installed package says where they are: its own copy (not a checkout's docs/)
    out = subprocess.run([sys.executable, "-c", "from orchestrator.cli import docs_dir; "
                          "print(docs_dir())"], capture_output=True, text=True, cwd=tmp_path,
                         env=dict(os.environ, PYTHONPATH=str(site)), timeout=120)
    assert out.returncode == 0, out.stderr
    folder = Path(out.stdout.strip())
    assert folder == site / "orchestrator" / "docs"
    assert all((folder / n).is_file() for n in _named_docs())
