"""The representative case of each scenario x controller and its kept trace (issue #22).

Rule (:func:`representatives`): for each (scenario, controller) of a study, its first case in
expansion order, i.e. the first grid value, Monte Carlo sample 0 and the first seed (the
scenario's own seed where the seeds' ``if_nonzero`` rule leaves it without). The same factors
are picked for every controller, so the overlay of a scenario compares the controllers on one
and the same situation (same noise seed, same sample).

The trace is the case's own recorded run, thinned to at most :data:`MAX_POINTS` rows (every
k-th recorded row and the last), of the columns in :data:`TRACE_COLUMNS` that the run has: the
vehicle's and the target's positions, the true range and bearings, the controls. The worker
reads it from its results folder before that folder is deleted and returns it with the result
(so it arrives from a Dask worker on another machine too); the study writes it as
``DIR/traces/<case>.csv``. Numbers are ``repr`` (exact).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Sequence, Set, Tuple

from orchestrator.core.output import OutputWriteError, write_text_atomic

__all__ = ["MAX_POINTS", "TRACE_COLUMNS", "TRACES", "read_trace", "representatives",
           "trace_from_results", "write_trace"]

#: Most rows of a trace (the overlay of a 3000 s run at h = 0.01 s needs no 300 000 points).
MAX_POINTS = 1500
TRACES = "traces"
TRACE_COLUMNS = ("time", "plant.xi", "plant.eta", "plant.zeta", "target.xi_d",
                 "target.eta_d", "target.zeta_d", "target.delta_true", "target.alpha_true",
                 "target.beta_true", "controller.tau_u", "controller.tau_q", "controller.tau_r")


def representatives(cases: Iterable[Any]) -> Dict[Tuple[str, str], str]:
    """(scenario, controller) -> the id of its representative case (module notes).

    ``cases`` in expansion order (:func:`~orchestrator.study.cases.expand`), checked (ids set).
    """
    out: Dict[Tuple[str, str], str] = {}
    for c in cases:
        key = (str(c.factors.get("scenario")), str(c.factors.get("controller")))
        out.setdefault(key, c.id)
    return out


def trace_from_results(folder: Path, max_points: int = MAX_POINTS
                       ) -> Optional[Dict[str, List[float]]]:
    """The trace of the run recorded in ``folder`` (results.csv, or its partial file).

    Returns None when the folder has no readable results.
    """
    from orchestrator.core.recorder import PARTIAL, RESULTS

    for name in (RESULTS, PARTIAL):
        path = Path(folder) / name
        if path.exists():
            break
    else:
        return None
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            rows = list(reader)
    except (OSError, StopIteration, csv.Error):
        return None
    index = [(c, header.index(c)) for c in TRACE_COLUMNS if c in header]
    if not rows or not index:
        return None
    every = max(1, -(-len(rows) // max_points))  # ceil: at most max_points rows
    picked = rows[::every]
    if (len(rows) - 1) % every:
        picked.append(rows[-1])
    out: Dict[str, List[float]] = {c: [] for c, _ in index}
    for r in picked:
        if len(r) != len(header):
            continue
        try:
            values = [float(r[i]) for _, i in index]
        except ValueError:
            continue
        for (c, _), v in zip(index, values):
            out[c].append(v)
    return out


def write_trace(path: Path, trace: Dict[str, Sequence[float]]) -> Path:
    """Write a trace as CSV through a temporary file.

    Raises
    ------
    OutputWriteError
        Naming ``path`` (a full disk); no temporary file stays.
    """
    path = Path(path)
    names = list(trace)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for row in zip(*(trace[n] for n in names)):
        w.writerow([repr(float(v)) for v in row])
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputWriteError(path, exc) from None
    write_text_atomic(path, buf.getvalue())
    return path


def read_trace(path: Path) -> Optional[Dict[str, Any]]:
    """A trace written by :func:`write_trace` as numpy arrays (None if absent or unreadable)."""
    import numpy as np

    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            data = [[float(x) for x in r] for r in reader if len(r) == len(header)]
    except (OSError, StopIteration, ValueError, csv.Error):
        return None
    if not data:
        return None
    arr = np.asarray(data, dtype=float)
    return {h: arr[:, i] for i, h in enumerate(header)}


def missing_traces(out: Path, ids: Set[str]) -> Set[str]:
    """The ids among ``ids`` without a trace file in ``out/traces/``."""
    return {i for i in ids if not (Path(out) / TRACES / f"{i}.csv").exists()}
