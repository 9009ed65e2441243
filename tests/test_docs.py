"""Documentation stays true: generated README tables are current, documented commands exist."""

from __future__ import annotations

from pathlib import Path

from fmus.readme import BEGIN, END, interface_block
from orchestrator.cli import make_parser

ROOT = Path(__file__).resolve().parent.parent


def test_readme_interface_tables_are_current():
    text = (ROOT / "README.md").read_text()
    block = text[text.index(BEGIN):text.index(END) + len(END)]
    assert block == interface_block(), "run: python -m fmus.readme"


def test_readme_commands_exist():
    text = (ROOT / "README.md").read_text()
    assert ".venv/bin/python -m pytest" in text
    ci = (ROOT / ".ci" / "run").read_text()
    assert ".venv/bin/python -m pytest" in ci
    sub = make_parser()._subparsers._group_actions[0].choices
    for cmd in ("build", "validate", "run", "plot"):
        assert f"auv-cosim {cmd}" in text and cmd in sub
