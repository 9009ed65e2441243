"""Generate docs/interfaces.md, the FMUs' interface tables, from the declarations.

``python -m fmus.readme`` rewrites the file; ``tests/test_docs.py`` fails when it is out of
date. The tables sit between ``<!-- interface:BEGIN -->`` and ``<!-- interface:END -->``.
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


INTERFACES = ROOT / "docs" / "interfaces.md"
HEADER = """# FMU interfaces

Generated from the declarations in `components/` by `python -m fmus.readme` (do not edit by
hand; `tests/test_docs.py` fails when this file is out of date). Units are also in each
FMU's modelDescription.xml; "eq." is the paper's equation, (R1)-(R11) the robust mode's,
(E1)-(E12), (M1)-(M5) and (T1) the estimator's (docs/equations.md).

"""


def document() -> str:
    """The whole text of docs/interfaces.md."""
    return HEADER + interface_block() + "\n"


def update(path: Path = INTERFACES) -> bool:
    """Rewrite ``path`` (default docs/interfaces.md); return True if it changed."""
    new = document()
    old = path.read_text() if path.exists() else ""
    if new != old:
        path.write_text(new)
    return new != old


if __name__ == "__main__":  # pragma: no cover
    changed = update()
    print(f"{INTERFACES} updated" if changed else f"{INTERFACES} already current")
    sys.exit(0)
