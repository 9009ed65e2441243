"""Documentation stays true: generated README tables are current, documented commands exist."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from fmus.readme import INTERFACES, document
from orchestrator.cli import make_parser

ROOT = Path(__file__).resolve().parent.parent


def test_interface_tables_are_current():
    """docs/interfaces.md is what the declarations generate, and the README links to it."""
    assert INTERFACES.read_text() == document(), "run: python -m fmus.readme"
    assert "docs/interfaces.md" in (ROOT / "README.md").read_text()


def test_readme_commands_exist():
    text = (ROOT / "README.md").read_text()
    assert ".venv/bin/python -m pytest" in text
    ci = (ROOT / ".ci" / "run").read_text()
    assert ".venv/bin/python -m pytest" in ci
    sub = make_parser()._subparsers._group_actions[0].choices
    for cmd in ("build", "validate", "run", "plot"):
        assert f"auv-cosim {cmd}" in text and cmd in sub


def _recipes(path: Path) -> list:
    text = path.read_text()
    blocks = []
    for part in text.split("<!-- recipe -->")[1:]:
        start = part.index("```bash\n") + len("```bash\n")
        blocks.append(part[start:part.index("```", start)])
    return blocks


@pytest.mark.fmu
def test_controller_fmu_recipes_run_as_written():
    """docs/controller-fmu.md's recipes, run verbatim with bash from the repository root.

    They use `.venv/bin/...` as the README's set-up creates it (CI's .ci/run does).
    """
    if not (ROOT / ".venv" / "bin" / "auv-cosim").exists():
        pytest.fail("the recipes need the README's set-up: .venv with the project installed")
    blocks = _recipes(ROOT / "docs" / "controller-fmu.md")
    assert len(blocks) == 4
    for block in blocks:
        proc = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=ROOT,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, (block, proc.stdout[-2000:], proc.stderr[-2000:])
    assert (ROOT / "build" / "recipe" / "controller.csv").exists()
    out = (ROOT / "build" / "recipe" / "controller.csv").read_text().splitlines()
    assert out[0].startswith('"time","tau_u"') or out[0].startswith("time,tau_u")
    assert len(out) == 2002  # the header, then 0 to 20 s every 0.01 s (--output-interval)
