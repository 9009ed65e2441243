"""Regenerate the interface tables of README.md from the declarations (``python -m fmus.readme``).

The tables sit between ``<!-- interface:BEGIN -->`` and ``<!-- interface:END -->``;
``tests/test_docs.py`` fails when they are out of date.
"""

from __future__ import annotations

import sys
from pathlib import Path

from fmus.build import ROOT, SPECS, FmuSpec, interface_rows

BEGIN, END = "<!-- interface:BEGIN -->", "<!-- interface:END -->"


def _table(rows) -> str:
    head = "| name | type | start | unit | range | eq. | description |\n"
    head += "|---|---|---|---|---|---|---|\n"
    return head + "".join(
        "| " + " | ".join(c.replace("|", "\\|") for c in (r[0],) + r[2:]) + " |\n"
        for r in rows)


def fmu_section(spec: FmuSpec) -> str:
    """Markdown of one FMU: inputs and outputs open, parameters folded."""
    rows = interface_rows(spec)
    by = {c: [r for r in rows if r[1] == c] for c in ("input", "output", "parameter")}
    return (f"### {spec.model_identifier}: {spec.title}\n\n"
            f"**Inputs**\n\n{_table(by['input'])}\n**Outputs**\n\n{_table(by['output'])}\n"
            f"<details><summary>Parameters ({len(by['parameter'])})</summary>\n\n"
            f"{_table(by['parameter'])}\n</details>\n")


def interface_block() -> str:
    """The whole generated block, markers included."""
    return BEGIN + "\n" + "\n".join(fmu_section(s) for s in SPECS) + END


def update(readme: Path = ROOT / "README.md") -> bool:
    """Rewrite the block in ``readme``; return True if it changed."""
    text = readme.read_text()
    start, end = text.index(BEGIN), text.index(END) + len(END)
    new = text[:start] + interface_block() + text[end:]
    if new != text:
        readme.write_text(new)
    return new != text


if __name__ == "__main__":  # pragma: no cover
    changed = update()
    print("README.md updated" if changed else "README.md already current")
    sys.exit(0)
