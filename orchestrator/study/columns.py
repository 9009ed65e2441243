"""The columns of kpis.csv, declared once, and the file itself (written row by row).

One row per case: ``case`` (the case id), the factor columns of the study
(:meth:`Study.factor_columns`), ``duration`` (stop - start [s]), ``status``, ``verdict``,
``verdict_time``, ``reason``, ``score`` and ``rank`` (:data:`DERIVED_COLUMNS`), the KPI
columns of :data:`KPIS` and ``wall_time``. Every KPI is
taken from the run's streaming metrics (``summary["metrics"]``, :mod:`orchestrator.auv.kpis`,
computed at every communication point), never recomputed from recorded rows. Numbers are
written with ``repr`` (exact); an absent value (no settling, no limit, a case that died) is
an empty cell.

:class:`KpiFile` appends each finished row at once (flushed to disk), so an interrupted study
keeps its finished cases; :meth:`KpiFile.finish` rewrites the file sorted by case id, so the
same study gives the same file whatever the order the cases finished in; it fills the
:data:`DERIVED_COLUMNS` of every row then (its ``derive`` argument).

Statuses: ``completed`` and ``failed`` (the run's own outcome: kept on a rerun, see
:data:`FINISHED`); ``infrastructure`` (:data:`INFRASTRUCTURE`, issue #18 S5: the case's files
could not be written, its worker was killed from outside, its Dask task was lost; no verdict, no
KPIs, not a result: the next run of the study runs it again). A write of kpis.csv that fails (a
full disk) raises :class:`~orchestrator.core.output.OutputWriteError` naming the file; no
temporary file stays.
"""

from __future__ import annotations

import csv
import errno
import io
import math
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Tuple

from orchestrator.auv.kpis import CONTROL_NAMES
from orchestrator.core.output import OutputWriteError, create_new, refuse_link, temporary

__all__ = ["CASE_COLUMNS", "Column", "DERIVED_COLUMNS", "KPIS", "MAIN_KPIS", "RESULT_COLUMNS",
           "FINISHED", "INFRASTRUCTURE", "KpiFile", "case_columns", "columns", "fmt", "kpi_values",
           "read_rows", "result_row", "si_unit"]


@dataclass(frozen=True)
class Column:
    """A KPI column: its name, where it is in ``summary["metrics"]``, unit and meaning.

    Attributes
    ----------
    unit : str
        In the FMUs' notation (``N.m``, ``N2.m2.s``: a dot multiplies, a digit is a power);
        :attr:`si` renders it for a reader.
    not_applicable : str
        When not empty, an empty cell means the KPI does not apply to the case (it says why:
        "no actuator limit"), not a missing value; the report shows it apart (a grey "n/a").
    """

    name: str
    path: Tuple[str, ...]
    unit: str
    meaning: str
    main: bool = False   # in report.md and the figures
    not_applicable: str = ""

    @property
    def si(self) -> str:
        """The unit in SI notation (:func:`si_unit`): ``N2.m2.s`` -> ``N² m² s``."""
        return si_unit(self.unit)


_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def si_unit(unit: str) -> str:
    """A unit of the FMUs' notation in SI notation: powers raised, a space between factors.

    ``N.m`` -> ``N m``, ``N2.m2.s`` -> ``N² m² s``, ``m.s2`` -> ``m s²``; ``1`` (a
    number) and ``""`` stay as they are.
    """
    factors = []
    for f in unit.split("."):
        m = re.fullmatch(r"([A-Za-z]+)(-?\d+)", f)
        factors.append(m.group(1) + m.group(2).translate(_SUPERSCRIPT) if m else f)
    return " ".join(factors)


_ERRORS = (("delta", "delta_minus_delta0", "m", "|delta - delta_0|"),
           ("alpha", "alpha", "rad", "|alpha|"), ("beta", "beta", "rad", "|beta|"))
_INPUT_UNIT = {"tau_u": "N", "tau_q": "N.m", "tau_r": "N.m"}
_ENERGY_UNIT = {"N": "N2.s", "N.m": "N2.m2.s"}


def _kpis() -> Tuple[Column, ...]:
    out = [Column("settling_time", ("settling_time",), "s",
                  "time of the last entry into the band, held to the end (empty: not settled)",
                  True)]
    for short, key, unit, what in _ERRORS:
        out.append(Column(f"max_after_settling_{short}", ("max_after_settling", key), unit,
                          f"max {what} after the settling time", True))
    out += [
        Column("first_settling_time", ("first_settling_time",), "s",
               "time of the first entry into the band (empty: never inside)"),
        Column("band_exits", ("band_exits",), "1",
               "exits from the band after the first settling (empty: never inside)"),
        Column("time_out_of_band", ("time_out_of_band",), "s",
               "total time outside the band after the first settling, an excursion open at "
               "the end counted to the end (empty: never inside)"),
    ]
    for short, key, unit, what in _ERRORS:
        out.append(Column(f"worst_excursion_{short}", ("worst_excursion", key), unit,
                          f"max {what} outside the band after the first settling (empty: "
                          "never left)"))
    out.append(Column("longest_recovery", ("longest_recovery",), "s",
                      "longest time from an exit to the next re-entry (empty: no excursion "
                      "came back)"))
    out += [  # scenario events (issue #19, docs/events.md); empty for a scenario without
        Column("events", ("events", "count"), "1", "scenario events in the run"),
        Column("events_not_recovered", ("events", "not_recovered"), "1",
               "judged event windows not recovered: an excursion charged to it still open at "
               "the end, or back later than recover_within (from its exit or the fault's "
               "end)", True),
        Column("events_never_bound", ("events", "never_bound"), "1",
               "events whose modification never bound in their window (a limit the command "
               "stayed within, an override equal to the command); such a fault tested "
               "nothing"),
        Column("longest_event_recovery", ("events", "longest_recovery_time"), "s",
               "the longest recovery charged to a recovered event window (0: none left the "
               "band)", True),
    ]
    for kind, unit_of, main, meaning in (("iae", "{}.s", True, "int |e| dt"),
                                         ("ise", "{}2.s", False, "int e^2 dt"),
                                         ("itae", "{}.s2", False, "int (t - t0) |e| dt")):
        for short, key, unit, what in _ERRORS:
            out.append(Column(f"{kind}_{short}", (kind, key), unit_of.format(unit),
                              f"{meaning} of e = {what.strip('|')}", main))
    for name in CONTROL_NAMES:
        u = _INPUT_UNIT[name]
        out += [
            Column(f"max_abs_{name}", ("controls", name, "max_abs"), u, f"max |{name}|"),
            Column(f"rms_{name}", ("controls", name, "rms"), u, f"RMS of {name}"),
            Column(f"energy_{name}", ("controls", name, "energy"), _ENERGY_UNIT[u],
                   f"control energy int {name}^2 dt", True),
            Column(f"tv_{name}", ("controls", name, "total_variation"), u,
                   f"total variation sum |{name}_k+1 - {name}_k| (chattering)", True),
            Column(f"at_limit_{name}", ("controls", name, "fraction_at_limit"), "1",
                   f"fraction of points with |{name}| >= 0.999 of its limit (empty: no "
                   "limit)", True, not_applicable="no actuator limit"),
        ]
    out.append(Column("min_range", ("min_range",), "m", "minimum range to the target", True))
    out += [  # safety (issue #28, docs/verdicts.md)
        Column("min_range_time", ("min_range_time",), "s", "time of the minimum range"),
        Column("collision_time", ("collision_time",), "s",
               "first time the range was below the safety radius (empty: never)"),
        Column("max_abs_phi", ("max_abs_phi",), "rad",
               "largest |phi| (roll) over the run, at every communication point (issue #29; "
               "empty: a plant without roll)"),
    ]
    for short, key, unit, what in _ERRORS:  # the true tracking error after settling
        out.append(Column(f"tracking_p95_{short}", ("tracking_p95_after_settling", key), unit,
                          f"95th percentile of the true {what} from the first settling "
                          "(empty: never settled)"))
    # the estimator's diagnostics (issue #28): empty for a scenario without an estimator
    for short, unit in (("delta", "m"), ("alpha", "rad"), ("beta", "rad")):
        out.append(Column(f"est_p95_{short}", ("estimator", "error_p95_after_settling", short),
                          unit, f"95th percentile of the estimation error |estimator.{short} "
                          f"- {short}_true| from the first settling"))
    out += [
        Column("nis_mean", ("estimator", "nis_mean"), "1",
               "mean NIS over the processed measurements (3 for a consistent filter)"),
        Column("nis_consistent", ("estimator", "nis_consistent"), "",
               "the NIS mean inside its 95 % chi-square bounds (true/false)"),
        Column("est_invalid_time", ("estimator", "invalid_time"), "s",
               "time the estimator was invalid (valid < 0.5) from its first innovation"),
        Column("est_invalid_fraction", ("estimator", "invalid_fraction_after_settling"), "1",
               "share of the time after the first settling the estimator was invalid"),
        Column("n_restarts", ("estimator", "n_restarts"), "1",
               "the estimator's restarts (empty: it has no such output)"),
        Column("r_scale_max", ("estimator", "r_scale_max"), "1",
               "largest factor the estimator's noise adaptation put on its declared "
               "measurement noise (above 1: declared too small; empty: no such output)"),
    ]
    for short in ("delta", "alpha", "beta"):
        out.append(Column(f"control_share_{short}", ("control_share", short), "1",
                          f"tracking p95 over estimation p95 of {short} after settling (1: "
                          "the controller adds nothing to the estimate's error)", True))
    return tuple(out)


#: Every KPI column of kpis.csv, in order.
KPIS: Tuple[Column, ...] = _kpis()
MAIN_KPIS: Tuple[Column, ...] = tuple(c for c in KPIS if c.main)
RESULT_COLUMNS = ("status", "verdict", "verdict_time", "reason")
#: Columns of the case itself, after the factors: ``duration`` = stop - start [s] (the
#: score's terms per second of run need it; issue #22).
CASE_COLUMNS = ("duration",)
TIMING_COLUMNS = ("wall_time",)
#: Columns derived from the rows (issue #32): ``score``, the case's score
#: (:func:`orchestrator.study.score.case_score`, the report's; lower is better), and
#: ``rank``, its controller's rank in its scenario (the report's per-scenario ranking,
#: :func:`orchestrator.study.analysis.annotate`), filled when the file is finished.
DERIVED_COLUMNS = ("score", "rank")
#: Statuses of a case that is done (kept on a rerun); ``interrupted`` and
#: :data:`INFRASTRUCTURE` cases run again.
FINISHED = ("completed", "failed")
#: Status of a case that failed for infrastructure reasons, not the controller's (#18 S5).
INFRASTRUCTURE = "infrastructure"


def columns(factor_columns: Sequence[str]) -> List[str]:
    """The header of kpis.csv for a study with these factor columns."""
    return (["case", *factor_columns, *CASE_COLUMNS, *RESULT_COLUMNS, *DERIVED_COLUMNS,
             *(c.name for c in KPIS), *TIMING_COLUMNS])


def case_columns(scenario: Any) -> Dict[str, Any]:
    """The :data:`CASE_COLUMNS` of a case from its scenario (``duration`` [s])."""
    return {"duration": scenario.stop - scenario.start}


def kpi_values(metrics: Optional[Dict[str, Any]]) -> Dict[str, Any]:
    """The KPI columns from a run's ``summary["metrics"]`` (None where absent)."""
    out: Dict[str, Any] = {}
    for col in KPIS:
        node: Any = metrics or {}
        for p in col.path:
            node = node.get(p) if isinstance(node, dict) else None
        out[col.name] = node
    return out


def result_row(case_id: str, factors: Dict[str, Any], result: Dict[str, Any]) -> Dict[str, Any]:
    """The kpis.csv row of a case from its factors and the worker's result dict."""
    verdict = result.get("verdict") or {}
    reason = verdict.get("reason") or result.get("error") or ""
    row: Dict[str, Any] = {"case": case_id, **factors, "status": result.get("status"),
                           "verdict": verdict.get("verdict"),
                           "verdict_time": verdict.get("time"), "reason": reason}
    row.update(kpi_values(result.get("metrics")))
    row["wall_time"] = result.get("wall_time")
    return row


def fmt(value: Any) -> str:
    """A cell: ``repr`` of a float (exact), ``true``/``false``, empty for None."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return " ".join(str(value).split())  # one line


def _open_append(path: Path) -> Any:
    """Open kpis.csv to append rows (one place, so tests can simulate a full disk).

    Never through a link, only a regular file (issue #31 row 3: ``O_NOFOLLOW``).
    """
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
                 | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0), 0o644)
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise OSError(errno.EINVAL, "is not a regular file")
    return os.fdopen(fd, "a", newline="", encoding="utf-8")


def _open_write(path: Path) -> Any:
    """Open a new file to write it whole (one place, so tests can simulate a full disk).

    Created new: never an existing file, never through a link (:func:`create_new`).
    """
    return os.fdopen(create_new(path), "w", newline="", encoding="utf-8")


MAX_KPI_BYTES = 256 * 1024 ** 2  # a kpis.csv (10,000 cases of 120 columns: about 20 MB)


def read_rows(path: Path) -> List[Dict[str, str]]:
    """The rows of a kpis.csv (strings; complete rows only; none if there is no file).

    Raises
    ------
    StudyError
        One line naming the file: not a regular file, over :data:`MAX_KPI_BYTES`, not UTF-8
        or not CSV (issue #31 row 2: read bounded, like every file the project reads).
    """
    from orchestrator.core.reading import read_bounded
    from orchestrator.study.spec import StudyError

    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return []
    raw = read_bounded(path, MAX_KPI_BYTES, "kpis.csv", StudyError)
    try:
        reader = csv.DictReader(io.StringIO(raw.decode("utf-8"), newline=""))
        header = reader.fieldnames or []
        return [r for r in reader
                if None not in r and all(r.get(h) is not None for h in header)]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise StudyError(f"{path}: not a kpis.csv of this project ({exc}); move it away or "
                         "choose another --out") from None


class KpiFile:
    """kpis.csv of a study: earlier rows kept, new rows appended and flushed, sorted at the end.

    Parameters
    ----------
    path : Path
        The file (``DIR/kpis.csv``).
    header : sequence of str
        Its columns (:func:`columns`).
    """

    def __init__(self, path: Path, header: Sequence[str]) -> None:
        self.path = Path(path)
        self.header = list(header)
        self.rows: Dict[str, Dict[str, str]] = {}
        self._fh: Any = None
        self._writer: Any = None

    def earlier(self, factors_by_id: Dict[str, Dict[str, Any]]) -> Dict[str, Dict[str, str]]:
        """Rows of finished cases (status in :data:`FINISHED`) already in the file.

        Only cases of this study are kept; their factor columns are rewritten from
        ``factors_by_id`` (a label may have changed, the case is the same simulation).
        """
        kept: Dict[str, Dict[str, str]] = {}
        for r in read_rows(self.path):
            cid = r.get("case", "")
            if cid in factors_by_id and r.get("status") in FINISHED:
                row = {h: r.get(h, "") for h in self.header}
                row.update({k: fmt(v) for k, v in factors_by_id[cid].items()})
                kept[cid] = row
        return kept

    def start(self, kept: Dict[str, Dict[str, str]]) -> None:
        """Rewrite the file with the ``kept`` rows, then open it to append.

        Raises
        ------
        OutputWriteError
            The file cannot be written (names it; the earlier file is unchanged).
        """
        self.rows = dict(kept)
        self._rewrite("the file is unchanged")
        try:
            self._fh = _open_append(self.path)
        except OSError as exc:
            raise OutputWriteError(self.path, exc) from None
        self._writer = csv.writer(self._fh, lineterminator="\n")

    def add(self, row: Dict[str, Any]) -> None:
        """Append one row and flush it to disk.

        Raises
        ------
        OutputWriteError
            The row could not be written (a full disk): names the file and says how many rows
            it holds; the file is closed (:meth:`finish` still tries to write it whole).
        """
        cells = {h: fmt(row.get(h)) for h in self.header}
        self.rows[cells["case"]] = cells
        try:
            self._writer.writerow([cells[h] for h in self.header])
            self._fh.flush()
            os.fsync(self._fh.fileno())
        except OSError as exc:  # issue #18 S5: one line naming the file, not "[Errno 28]"
            self._close()
            raise OutputWriteError(self.path, exc, kept=(
                f"the rows of the {len(self.rows) - 1} case(s) finished before are in it")
            ) from None

    def finish(self, derive: Optional[Callable[[List[Dict[str, str]]], None]] = None) -> None:
        """Close the file and rewrite it sorted by case id.

        ``derive(rows)``, if given, first fills the cells of the :data:`DERIVED_COLUMNS` of
        every row (kept and new) in place.

        Raises
        ------
        OutputWriteError
            The sorted file could not be written: the appended one stays as it is.
        """
        self._close()
        if derive is not None:
            derive(list(self.rows.values()))
        self._rewrite("its rows stay as they were appended (unsorted)")

    def _close(self) -> None:
        fh, self._fh = self._fh, None
        if fh is not None:
            try:
                fh.close()
            except OSError:  # its last bytes could not be flushed: the rewrite has them
                pass

    def _rewrite(self, kept: str) -> None:
        tmp = temporary(self.path)
        created = False
        try:
            refuse_link(self.path)
            with _open_write(tmp) as fh:
                created = True
                w = csv.writer(fh, lineterminator="\n")
                w.writerow(self.header)
                for cid in sorted(self.rows):
                    w.writerow([self.rows[cid].get(h, "") for h in self.header])
            os.replace(tmp, self.path)
        except OSError as exc:  # issue #18 S5: no kpis.csv.tmp stays, the file is named
            try:
                if created:
                    tmp.unlink(missing_ok=True)
            except OSError:
                pass
            if isinstance(exc, OutputWriteError):
                raise
            raise OutputWriteError(self.path, exc,
                                   kept=kept if self.path.exists() else "") from None

    def sorted_rows(self) -> Iterable[Dict[str, str]]:
        """The rows so far, sorted by case id."""
        return (self.rows[c] for c in sorted(self.rows))
