"""Replay recorded signals into one FMU: the inputs of an instance as an fmpy input CSV.

``python -m orchestrator.interop.replay RESULTS_DIR INSTANCE OUT.csv`` writes, from a results folder
(``results.csv`` and ``summary.json``), a CSV with ``time`` and one column per input of
``INSTANCE`` named after the input, filled from the output each input was connected to. fmpy
reads it (``fmpy.util.read_csv``) and drives the FMU alone with ``simulate_fmu(input=...)``,
which is also how a user tests the controller FMU against a plant of their own: write the
plant's signals in the same columns.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import List, Optional

from orchestrator.auv.plots import ResultsError, load_results

_CONN = re.compile(r"^\s*(\w+)\.(\S+)\s*->\s*(\w+)\.(\S+)\s*$")


def inputs_csv(results_dir: Path, instance: str, out: Path) -> List[str]:
    """Write the recorded inputs of ``instance`` to ``out``; return the input names.

    Raises
    ------
    ResultsError
        If the folder lacks its files, or ``instance`` has no connected inputs.
    """
    import numpy as np

    results_dir = Path(results_dir)
    try:
        summary = json.loads((results_dir / "summary.json").read_text())
        connections = summary["scenario"]["connections"]
    except (OSError, ValueError, KeyError) as exc:
        raise ResultsError(f"{results_dir}: no usable summary.json ({exc})") from None
    pairs = []
    for text in connections:
        m = _CONN.match(text)
        if m and m.group(3) == instance:
            pairs.append((m.group(4), f"{m.group(1)}.{m.group(2)}"))
    if not pairs:
        raise ResultsError(f"{results_dir}: instance {instance!r} has no connected inputs")
    data = load_results(results_dir)
    missing = [src for _, src in pairs if src not in data]
    if missing:
        raise ResultsError(f"{results_dir}: results lack {', '.join(missing)}")
    table = np.column_stack([data["time"]] + [data[src] for _, src in pairs])
    header = ",".join(["time"] + [name for name, _ in pairs])
    np.savetxt(out, table, delimiter=",", header=header, comments="", fmt="%.17g")
    return [name for name, _ in pairs]


def main(argv: Optional[List[str]] = None) -> int:
    """Command-line entry point."""
    p = argparse.ArgumentParser(prog="python -m orchestrator.interop.replay", description=__doc__)
    p.add_argument("results_dir")
    p.add_argument("instance")
    p.add_argument("out")
    args = p.parse_args(argv)
    try:
        names = inputs_csv(Path(args.results_dir), args.instance, Path(args.out))
    except ResultsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: time, {', '.join(names)}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
