"""Observers of a run: recorder (memory and CSV), tracking metrics and verdict, progress bar.

File safety: the CSV is streamed to ``results.csv.part`` and flushed every ``flush_rows`` rows;
the recorder keeps only those unflushed rows, so its memory does not grow with the run's length
(:class:`MemoryRecorder` keeps every row, for tests and direct comparisons). A completed run
renames the file to ``results.csv``; a failed or interrupted one to ``results.partial.csv``
(readable, every row complete). An earlier run's files in the folder stay untouched until
then: the rename replaces the file of the same name and only then is the other one (the
earlier ``results.partial.csv`` or ``results.csv``) removed, so a run killed hard leaves the
earlier results whole, beside a ``.part`` file that no reader mistakes for a complete result.
``summary.json`` is written atomically (temporary file, then rename). One writer per folder:
:func:`orchestrator.run.run_scenario` holds the folder's lock (orchestrator/core/lock.py).

Write errors (a full disk, ENOSPC): the recorder stops the run with :class:`OutputWriteError`
(an ``OSError``), cuts the file back to the last complete row it flushed and renames it to
``results.partial.csv``; the error's text names the file, the reason and what was kept. A
failure of the last flush, at the end of a completed run, is kept in
:attr:`CsvRecorder.write_error` (observers' ``finish`` must not raise). Output locations are
checked before a run by :func:`prepare_output_dir` (:class:`OutputDirError`). A run whose
``results.csv`` would exceed :data:`WARN_BYTES` (estimated: rows x columns x
:data:`BYTES_PER_VALUE`) is logged as a warning at its start; nothing is refused.

Per-interval extremes: a row is written every ``every`` communication points, so a peak
between two rows would be invisible. For each signal in ``extremes`` the recorder reads the
signal at every point and adds two columns, ``<column>:min`` and ``<column>:max`` (e.g.
``controller.tau_u:min``): the minimum and maximum over the points since the previous row,
this row's point included (points k - every + 1 .. k; the first row, k = 0, covers only
itself). A NaN in the interval makes both NaN.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
from array import array
from dataclasses import replace
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from orchestrator.auv.kpis import EventRecovery, TrackingAccumulator, tracking_metrics
from orchestrator.auv.verdict import Evidence, VerdictCriteria, decide
from orchestrator.core.errors import AuvCosimError
from orchestrator.core.master import Master, MasterError, Observer
from orchestrator.core.system import System

__all__ = ["CsvRecorder", "MemoryRecorder", "MetricsObserver", "OutputDirError",
           "OutputWriteError", "ProgressObserver", "prepare_output_dir", "remove_created",
           "tracking_metrics", "write_json_atomic", "EXTREMES", "PARTIAL", "RESULTS",
           "SUMMARY"]

log = logging.getLogger("auv_cosim.recorder")

RESULTS = "results.csv"
PARTIAL = "results.partial.csv"
SUMMARY = "summary.json"
FLUSH_ROWS = 500          # rows buffered between writes of the CSV
WARN_BYTES = 2e9          # warn when results.csv would exceed this size [bytes]
BYTES_PER_VALUE = 20      # estimate of one CSV value (repr of a double and a comma)
# control inputs (and the robust mode's unsaturated demands) whose per-row extremes are kept
EXTREMES = ("controller.tau_u", "controller.tau_q", "controller.tau_r",
            "controller.tau_u_demand", "controller.tau_q_demand", "controller.tau_r_demand")


class OutputDirError(AuvCosimError, ValueError):
    """An output folder cannot be created or written (names the folder and the reason)."""


class OutputWriteError(AuvCosimError, OSError):
    """Writing an output file failed (a full disk, ...); names the file and what was kept.

    ``str()`` is one line: ``cannot write <file>: <reason>[; <kept>]``; :attr:`kept` says
    what is on disk (set by the writer when it knows); :attr:`summary_written` whether the
    run's ``summary.json`` could still be written after it (None: not attempted).
    """

    def __init__(self, path: Path, cause: OSError, kept: str = "") -> None:
        super().__init__(cause.errno, cause.strerror or str(cause), str(path))
        self.path, self.kept = Path(path), kept
        self.summary_written: Optional[bool] = None

    def __str__(self) -> str:
        text = f"cannot write {self.path}: {self.strerror}"
        return f"{text}; {self.kept}" if self.kept else text


def _open_text(path: Path) -> Any:
    """Open ``path`` for writing text (one place, so tests can simulate a full disk)."""
    return open(path, "w", newline="", encoding="utf-8")


def extreme_columns(column: str) -> Tuple[str, str]:
    """Names of the per-interval minimum and maximum columns of ``column``."""
    return f"{column}:min", f"{column}:max"


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` via a temporary file and an atomic rename.

    Raises
    ------
    OutputWriteError
        The file could not be written; the temporary file is removed, ``path`` is unchanged.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    text = json.dumps(data, indent=2, default=str) + "\n"
    try:
        with _open_text(tmp) as fh:
            fh.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise OutputWriteError(path, exc) from None


def prepare_output_dir(out: Path) -> List[Path]:
    """Create the folder ``out`` (and missing parents) and check that a file can be written.

    Returns the folders created, innermost first (for :func:`remove_created` if nothing is
    written after all).

    Raises
    ------
    OutputDirError
        ``out`` or a parent is a file, a folder cannot be created, or ``out`` is not writable
        (read-only, no permission); one line naming the folder and the reason. Folders created
        by the attempt are removed.
    """
    out = Path(out)
    missing: List[Path] = []
    p = out
    while not p.exists() and not p.is_symlink() and p != p.parent:
        missing.append(p)
        p = p.parent
    if p.exists() and not p.is_dir():
        raise OutputDirError(f"{out}: is a file, not a folder" if p == out else
                             f"{out}: cannot create the folder: {p} is a file")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        remove_created(missing)
        raise OutputDirError(f"{out}: cannot create the folder: "
                             f"{exc.strerror or exc}") from None
    probe = out / f".auv-cosim-probe-{os.getpid()}"
    try:
        with open(probe, "w") as fh:
            fh.write("probe\n")
    except OSError as exc:
        remove_created(missing)
        raise OutputDirError(f"{out}: cannot write into the folder: "
                             f"{exc.strerror or exc}") from None
    finally:
        try:
            probe.unlink(missing_ok=True)
        except OSError:
            pass
    return missing


def remove_created(folders: Sequence[Path]) -> None:
    """Remove the folders :func:`prepare_output_dir` created, innermost first, if empty.

    A folder's own lock file (orchestrator/core/lock.py), left by a run that wrote nothing, does
    not count: it is removed with the folder.
    """
    from orchestrator.core.lock import LOCK_NAME

    for i, folder in enumerate(folders):
        if i == 0:
            try:
                (Path(folder) / LOCK_NAME).unlink(missing_ok=True)
            except OSError:
                pass
        try:
            folder.rmdir()
        except OSError:
            break


def output_size_warning(n_rows: int, n_columns: int, limit: float = WARN_BYTES
                        ) -> Optional[str]:
    """The warning for a ``results.csv`` estimated above ``limit`` bytes (None: below)."""
    size = float(n_rows) * n_columns * BYTES_PER_VALUE
    if size <= limit:
        return None
    return (f"{RESULTS} will be about {_bytes(size)} ({n_rows:.4g} rows x {n_columns} columns "
            f"x ~{BYTES_PER_VALUE} bytes), more than {_bytes(limit)}; a larger record_interval "
            "writes fewer rows")


def _bytes(n: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} bytes"


class _RowObserver(Observer):
    """Assembles the recorded rows (``time``, :meth:`System.columns`, extremes) for a sink.

    Subclasses receive each row, a sequence of floats, in :meth:`_row`.
    """

    def __init__(self, every: int = 1, extremes: Sequence[str] = ()) -> None:
        if every < 1:
            raise ValueError(f"record every {every} steps: must be >= 1")
        self.every = every
        self.extremes_wanted = tuple(extremes)
        self.extremes: Tuple[str, ...] = ()
        self.columns: List[str] = []
        self._lo: List[float] = []
        self._hi: List[float] = []
        self._nan: List[bool] = []
        self._last_row: Tuple[int, List[float]] = (-1, [])  # (k, row) of the newest row

    def columns_every_step(self) -> Sequence[str]:
        return self.extremes_wanted

    def start(self, system: System, columns: Sequence[str]) -> None:
        present = set(columns)
        self.extremes = tuple(c for c in self.extremes_wanted if c in present)
        self.columns = ["time"] + list(columns)
        for c in self.extremes:
            self.columns.extend(extreme_columns(c))
        self._reset_extremes()

    def _reset_extremes(self) -> None:
        n = len(self.extremes)
        self._lo, self._hi, self._nan = [math.inf] * n, [-math.inf] * n, [False] * n

    def wants_row(self, k: int) -> bool:
        return k % self.every == 0

    def observe(self, k: int, t: float, master: Master) -> None:
        if self.extremes:
            lo, hi, nan = self._lo, self._hi, self._nan
            value = master.value
            for i, c in enumerate(self.extremes):
                v = value(c)
                if v < lo[i]:
                    lo[i] = v
                if v > hi[i]:
                    hi[i] = v
                if v != v:
                    nan[i] = True
        if k % self.every == 0:
            row = [t]
            row.extend(master.row())
            if self.extremes:
                for lo_i, hi_i, nan_i in zip(self._lo, self._hi, self._nan):
                    row.append(math.nan if nan_i else lo_i)
                    row.append(math.nan if nan_i else hi_i)
                self._reset_extremes()
            self._last_row = (k, row)
            self._row(row)

    def _row(self, row: List[float]) -> None:
        raise NotImplementedError

    def state(self) -> Optional[Any]:
        """The extremes since the last row, and that row with its k (``--save-state``)."""
        k, row = self._last_row
        return {"lo": list(self._lo), "hi": list(self._hi), "nan": list(self._nan),
                "row_k": k, "row": list(row)}

    def resume(self, k: int, t: float, master: Master, state: Optional[Any]) -> None:
        """Resumed at point k: the extremes as saved, and the row of k again if it had one.

        The point itself was observed by the run that saved it; the row of k is written
        again, so the results of the resumed run start at k as the unbroken run's rows do.
        """
        if state is None:
            self.observe(k, t, master)
            return
        from orchestrator.core.state import StateFileError

        n = len(self.extremes)
        try:
            lo, hi, nan = ([float(x) for x in state["lo"]], [float(x) for x in state["hi"]],
                           [bool(x) for x in state["nan"]])
            row = [float(x) for x in state["row"]]
            row_k = int(state["row_k"])
        except (KeyError, TypeError, ValueError) as exc:
            raise StateFileError(f"the recorder's saved state is incomplete ({exc})") from None
        if not len(lo) == len(hi) == len(nan) == n or (row_k == k and
                                                      len(row) != len(self.columns)):
            raise StateFileError("the recorder's saved state has other columns than this run")
        self._lo, self._hi, self._nan = lo, hi, nan
        if row_k == k:
            self._last_row = (k, row)
            self._row(row)


class MemoryRecorder(_RowObserver):
    """Keeps every ``every``-th row in memory (``time`` first, then :meth:`System.columns`).

    For tests and direct comparisons; its memory grows with the run (``auv-cosim run`` uses
    :class:`CsvRecorder`, which does not).

    Parameters
    ----------
    every : int
        Record one row every ``every`` communication points (>= 1).
    extremes : sequence of str
        ``instance.variable`` columns whose per-interval minimum and maximum are appended to
        each row (see the module notes); names absent from the system are skipped.
    """

    def __init__(self, every: int = 1, extremes: Sequence[str] = ()) -> None:
        super().__init__(every, extremes)
        self.data = array("d")

    def start(self, system: System, columns: Sequence[str]) -> None:
        super().start(system, columns)
        self.data = array("d")

    def _row(self, row: List[float]) -> None:
        self.data.extend(row)

    @property
    def n_rows(self) -> int:
        """Number of rows recorded."""
        return len(self.data) // max(1, len(self.columns))

    def to_numpy(self) -> Any:
        """Structured numpy array with one field per column."""
        import numpy as np

        flat = np.frombuffer(self.data, dtype=float).reshape(self.n_rows, len(self.columns))
        out = np.zeros(self.n_rows, dtype=[(c, float) for c in self.columns])
        for i, c in enumerate(self.columns):
            out[c] = flat[:, i]
        return out

    def column(self, name: str) -> List[float]:
        """One column as a list."""
        i, n = self.columns.index(name), len(self.columns)
        return list(self.data[i::n])


class CsvRecorder(_RowObserver):
    """Streams the recorded rows to ``out_dir/results.csv`` (see the module notes).

    Keeps only the rows not yet flushed (at most ``flush_rows``); read the results with
    :func:`orchestrator.auv.plots.load_results`. One recorder per run.

    Parameters
    ----------
    out_dir : Path
        Results folder (created).
    every : int
        Record one row every ``every`` communication points.
    flush_rows : int, optional
        Rows buffered between writes to disk (default :data:`FLUSH_ROWS`).
    extremes : sequence of str
        Columns with per-interval ``:min`` / ``:max`` columns (default: the control inputs
        and their demands, :data:`EXTREMES`).
    warn_bytes : float
        Log a warning at the start when the file would exceed this size (estimated).

    Attributes
    ----------
    n_rows, rows_written : int
        Rows recorded, rows on disk.
    final_path : Path or None
        ``results.csv`` or ``results.partial.csv`` after the run.
    write_error : OutputWriteError or None
        The write that failed, if one did (its ``kept`` says what is on disk).
    size_warning : str or None
        The size warning logged at the start, if any.
    """

    def __init__(self, out_dir: Path, every: int = 1, flush_rows: Optional[int] = None,
                 extremes: Sequence[str] = EXTREMES, warn_bytes: float = WARN_BYTES) -> None:
        super().__init__(every, extremes)
        self.out_dir = Path(out_dir)
        self.flush_rows = flush_rows or FLUSH_ROWS
        self.warn_bytes = warn_bytes
        self.final_path: Optional[Path] = None
        self.write_error: Optional[OutputWriteError] = None
        self.size_warning: Optional[str] = None
        self.n_rows = 0
        self.rows_written = 0
        self.t_written: Optional[float] = None
        self._buffer = array("d")
        self._fh: Any = None
        self._opened = False
        self._good = 0   # bytes of the header and the complete rows on disk

    @property
    def part_path(self) -> Path:
        """The file being written."""
        return self.out_dir / (RESULTS + ".part")

    def start(self, system: System, columns: Sequence[str]) -> None:
        if self._opened:  # the master calls start again after a failed start: once only
            return
        super().start(system, columns)
        self._opened = True
        self._buffer = array("d")
        self.n_rows = self.rows_written = 0
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            # written beside an earlier run's files: those are replaced in finish(), once
            # this run's own are complete (a run killed before never cost the earlier results)
            self._fh = _open_text(self.part_path)
            self._write(",".join(self.columns) + "\n")
        except OSError as exc:
            raise self._failed(exc) from None
        scenario = getattr(system, "scenario", None)
        if scenario is not None:
            rows = scenario.n_steps // self.every + 1
            self.size_warning = output_size_warning(rows, len(self.columns), self.warn_bytes)
            if self.size_warning:
                log.warning("%s", self.size_warning)

    def _write(self, text: str) -> None:
        self._fh.write(text)
        self._fh.flush()
        self._good += len(text) if text.isascii() else len(text.encode("utf-8"))

    def _row(self, row: List[float]) -> None:
        self._buffer.extend(row)
        self.n_rows += 1
        if self.n_rows - self.rows_written >= self.flush_rows:
            self._flush()

    def _flush(self) -> None:
        if self._fh is None:
            return
        n = len(self.columns)
        data = self._buffer
        rows = len(data) // n
        if not rows:
            return
        text = "\n".join(",".join(map(repr, data[r * n:(r + 1) * n])) for r in range(rows))
        try:
            self._write(text + "\n")
        except OSError as exc:
            raise self._failed(exc) from None
        self.rows_written += rows
        self.t_written = data[(rows - 1) * n]
        del data[:]

    def _failed(self, exc: OSError) -> OutputWriteError:
        """Record a failed write, close the file and cut it back to its complete rows."""
        err = exc if isinstance(exc, OutputWriteError) else OutputWriteError(self.part_path, exc)
        if self.write_error is None:
            self.write_error = err
        fh, self._fh = self._fh, None
        if fh is not None:
            try:
                fh.close()
            except OSError:  # flushing the rest fails again; the file is closed anyway
                pass
        try:
            if self.part_path.exists():
                os.truncate(self.part_path, self._good)
        except OSError:
            pass
        self._buffer = array("d")
        return self.write_error

    def finish(self, status: str, error: Optional[BaseException]) -> None:
        if not self._opened:
            return
        if self._fh is not None:
            try:
                self._flush()
                fh, self._fh = self._fh, None
                fh.close()
            except OSError as exc:
                self._failed(exc)
        complete = status == "completed" and self.write_error is None
        final = self.out_dir / (RESULTS if complete else PARTIAL)
        try:
            os.replace(self.part_path, final)  # the swap: an earlier run's file of that name
            self.final_path = final
            # the earlier run's other results file would now be mixed with this run's
            (self.out_dir / (PARTIAL if complete else RESULTS)).unlink(missing_ok=True)
        except OSError as exc:
            if self.write_error is None:
                self.write_error = OutputWriteError(final, exc)
        if self.write_error is not None:
            where = self.final_path or self.part_path
            self.write_error.kept = (
                f"the {self.rows_written} rows up to t = {self.t_written:.6g} s are kept in "
                f"{where}" if self.rows_written else f"no rows reached {where}")


def parameter_value(system: Any, instance: str, name: str) -> Optional[float]:
    """A Real parameter of an instance: the scenario's value, else the FMU's start value.

    ``None`` if the instance or the parameter does not exist (or is not a number).
    """
    instances = getattr(system, "instances", None) or {}
    inst = instances.get(instance)
    if inst is None:
        return None
    spec = system.scenario.instances.get(instance)
    if spec is not None and name in spec.parameters:
        value = spec.parameters[name]
    else:
        var = inst.variables.get(name)
        if var is None or var.causality != "parameter":
            return None
        value = var.start
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


class MetricsObserver(Observer):
    """Tracking metrics and verdict of the paper's case, streamed at every communication point.

    The signals are the noise-free tracking variables of the sensor (``target.delta_true``,
    ``target.alpha_true``, ``target.beta_true``), the commands ``controller.tau_*`` and, when
    the controller has them, the unsaturated demands ``controller.tau_*_demand``. Memory is
    constant (:class:`orchestrator.auv.kpis.TrackingAccumulator`).

    Parameters
    ----------
    delta_0 : float
        Stand-off range [m].
    criteria : VerdictCriteria, optional
        Band and thresholds of the verdict (default: :class:`VerdictCriteria` defaults).
    after : float
        Time [s] after which the "claim" maxima are reported (the paper: 60 s).
    band : three floats, optional
        Settling band; overrides ``criteria.band`` (kept for callers of the old signature).
    """

    SIGNALS = ("target.delta_true", "target.alpha_true", "target.beta_true")
    CONTROLS = ("controller.tau_u", "controller.tau_q", "controller.tau_r")
    DEMANDS = ("controller.tau_u_demand", "controller.tau_q_demand", "controller.tau_r_demand")
    LIMITS = ("tau_u_max", "tau_q_max", "tau_r_max")  # controller (else plant) parameters

    def __init__(self, delta_0: float = 4.0, criteria: Optional[VerdictCriteria] = None,
                 after: float = 60.0, band: Optional[Sequence[float]] = None) -> None:
        criteria = criteria or VerdictCriteria()
        if band is not None:
            criteria = replace(criteria, band=tuple(band))
        self.delta_0 = delta_0
        self.criteria = criteria
        self.band = tuple(criteria.band)
        self.after = after
        self.enabled = False
        self.demands: Tuple[str, ...] = ()
        self.limits: Tuple[Optional[float], ...] = (None, None, None)
        self.kpis = TrackingAccumulator(self.band, after)
        self.recovery: Optional[EventRecovery] = None  # with scenario events (issue #19)
        self.lost_range: Optional[float] = None
        self.t_last: Optional[float] = None
        self.t_first: Optional[float] = None
        self.status = "not started"
        self.error: Optional[BaseException] = None

    def columns_every_step(self) -> Sequence[str]:
        return self.SIGNALS + self.CONTROLS + self.DEMANDS

    def start(self, system: System, columns: Sequence[str]) -> None:
        present = set(columns)
        self.enabled = all(c in present for c in self.SIGNALS + self.CONTROLS)
        self.demands = tuple(c for c in self.DEMANDS if c in present)
        # the limits known to the controller, else the plant's (a controller without them)
        self.limits = tuple(parameter_value(system, "controller", p)
                            or parameter_value(system, "plant", p) for p in self.LIMITS)
        names = tuple(c.split(".", 1)[1][:-len("_demand")] for c in self.demands)
        self.kpis = TrackingAccumulator(self.band, self.after, self.limits,
                                        self.criteria.diverged_command, names)
        events = getattr(getattr(system, "scenario", None), "events", None) or ()
        # a window that ends with the fault's own end (its duration) is not judged: the
        # fault is still on in it; the window after the end is
        self.recovery = (EventRecovery(self.band, [
            (e.time, e.name, not (i + 1 < len(events) and events[i + 1].automatic
                                  and events[i + 1].index == e.index))
            for i, e in enumerate(events)]) if events else None)
        self.lost_range = None
        self.t_last = None
        self.t_first = None

    def observe(self, k: int, t: float, master: Master) -> None:
        self.t_last = t
        if self.t_first is None:
            self.t_first = t
        if not self.enabled:
            return
        value = master.value
        s, c = self.SIGNALS, self.CONTROLS
        d = value(s[0])
        if self.lost_range is None:  # first point: the default lost range needs delta(t0)
            self.lost_range = self.criteria.lost_range_for(self.delta_0, d)
            self.kpis.range_alarm = self.lost_range
        errors = (d - self.delta_0, value(s[1]), value(s[2]))
        self.kpis.update(t, errors, (value(c[0]), value(c[1]), value(c[2])),
                         [value(x) for x in self.demands], d)
        if self.recovery is not None:
            self.recovery.update(t, errors)

    def finish(self, status: str, error: Optional[BaseException]) -> None:
        self.status, self.error = status, error

    _STATE = ("kpis", "lost_range", "t_first", "t_last", "recovery")
    _STATE_PACKAGES = ("orchestrator.auv.kpis",)
    # ErrorStats attributes added with the excursion metrics (absent from older state files)
    _ERROR_STATE = ("first_entry_time", "band_exits", "time_out_closed", "longest_recovery",
                    "worst_excursion")

    def state(self) -> Optional[Any]:
        """The running KPIs and evidence (``--save-state``): a plain-data tree."""
        from components import state as snap

        return snap.snapshot({name: getattr(self, name) for name in self._STATE},
                             self._STATE_PACKAGES)

    def resume(self, k: int, t: float, master: Master, state: Optional[Any]) -> None:
        """Resumed at point k: the KPIs as saved (they include point k already).

        Without a saved state the KPIs start at k (and cover only the resumed part).
        """
        if state is None:
            self.observe(k, t, master)
            return
        from components import state as snap
        from orchestrator.core.state import StateFileError

        try:
            values = snap.restore(state, self._STATE_PACKAGES)
        except snap.StateError as exc:
            raise StateFileError(f"the metrics' saved state: {exc}") from None
        if isinstance(values, dict) and "recovery" not in values:  # saved with no events
            values["recovery"] = None
        if not isinstance(values, dict) or sorted(values) != sorted(self._STATE) \
                or not isinstance(values["kpis"], TrackingAccumulator) \
                or (values["recovery"] is None) != (self.recovery is None):
            raise StateFileError("the metrics' saved state is incomplete")
        if not all(hasattr(values["kpis"].errors, name) for name in self._ERROR_STATE):
            raise StateFileError("the metrics' saved state has no excursion counts (saved by "
                                 "an older auv-cosim): save the state again")
        for name in self._STATE:
            setattr(self, name, values[name])

    def summary(self) -> Dict[str, Any]:
        """Settling time, maxima, IAE/ISE/ITAE, range and control statistics (JSON-ready).

        ``{}`` when the tracking signals were not observed.
        """
        if not self.enabled or self.kpis.n == 0:
            return {}
        out = self.kpis.summary()
        windows = [r for r in self.recovery_summary() or ()
                   if r["recovered"] is not None and r["judged"]]
        if self.recovery is not None:  # scenario events: the KPIs of studies (kpis.csv)
            times = [r["recovery_time"] for r in windows if r["recovered"]]
            out["events"] = {"count": len(self.recovery.times),
                             "not_recovered": sum(1 for r in windows if not r["recovered"]),
                             "longest_recovery_time": max(times) if times else None}
        return out

    def recovery_summary(self) -> Optional[List[Dict[str, Any]]]:
        """Per scenario event: peak errors and recovery time (None: no events)."""
        if self.recovery is None or not self.enabled:
            return None
        return self.recovery.summary()

    def evidence(self) -> Evidence:
        """What the run showed (for :func:`orchestrator.auv.verdict.decide`)."""
        ev = Evidence(self.status, self.t_last, judged=self.enabled and self.kpis.n > 0,
                      start_time=self.t_first if self.t_first is not None else 0.0)
        err = self.error
        if isinstance(err, MasterError):
            ev.failure_time, ev.failure_instance = err.time, err.instance
            ev.failure_message = err.fmu_message or str(err)
        elif err is not None and self.status == "failed":
            ev.failure_time = self.t_last
            ev.failure_message = str(err) or type(err).__name__
        if ev.judged:
            e, k = self.kpis.errors, self.kpis
            ev.settling_time, ev.last_exit_time = e.entry_time, e.last_exit_time
            ev.ever_inside = e.ever_inside
            ev.first_settling_time = e.first_entry_time
            ev.band_exits = e.band_exits
            ev.time_out_of_band = e.time_out_of_band() or 0.0
            ev.worst_excursion = (None if e.worst_excursion is None
                                  else tuple(e.worst_excursion))
            ev.longest_recovery = e.longest_recovery
            ev.open_excursion_duration = e.open_excursion_duration()
            ev.command_alarm = k.command_alarm()
            ev.lost_time, ev.lost_value = k.range_alarm_time, k.range_alarm_value
            ev.lost_range = self.lost_range
        return ev

    def verdict(self) -> Optional[Dict[str, Any]]:
        """The run's verdict (docs/verdicts.md), JSON-ready.

        ``{"verdict", "time", "reason", "criteria"}``, or None when there is nothing to judge
        (no tracking signals and no failure rule applies). Call after the run.
        """
        v = decide(self.evidence(), self.criteria)
        if v is None:
            return None
        out = v.to_dict()
        criteria = self.criteria.to_dict()
        if self.lost_range is not None:  # the lost range actually used (default resolved)
            criteria["lost_range"] = self.lost_range
        out["criteria"] = criteria
        missed = [r for r in self.recovery_summary() or ()
                  if r["recovered"] is False and r["judged"]]
        if missed:  # the events the run did not recover from, each by name
            out["events_not_recovered"] = [r["name"] for r in missed]
            out["reason"] += "; not back in the band after " + ", ".join(
                f"event {r['name']!r} at {r['time']:g} s (before "
                f"{r['window_end']:g} s)" for r in missed)
        return out

class ProgressObserver(Observer):
    """A tqdm progress bar updated every 1 % of the run."""

    def __init__(self, total_steps: int, desc: str = "co-simulation") -> None:
        self.total = total_steps
        self.desc = desc
        self.bar: Any = None
        self.chunk = max(1, total_steps // 100)

    def start(self, system: System, columns: Sequence[str]) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=self.total, desc=self.desc, unit="step", leave=False,
                        mininterval=0.5)

    def observe(self, k: int, t: float, master: Master) -> None:
        if k and k % self.chunk == 0 and self.bar is not None:
            self.bar.update(self.chunk)

    def resume(self, k: int, t: float, master: Master, state: Optional[Any]) -> None:
        """A resumed run: the bar starts where the point k is."""
        if self.bar is not None:
            self.bar.update(k - k % self.chunk)

    def finish(self, status: str, error: Optional[BaseException]) -> None:
        if self.bar is not None:
            self.bar.close()


class StateSaver(Observer):
    """Writes the system's state file at one communication point (``--save-state T FILE``).

    Put it last among the observers: the file carries the others' states after they have
    seen the point (:meth:`Observer.state`). The format is described in
    :mod:`orchestrator.core.state`.

    Parameters
    ----------
    path : Path
        The state file (written atomically; an existing file is replaced).
    k : int
        The master's step counter of the point (t = t0 + k h).
    scenario : Scenario
        The run's scenario (its identity goes into the file).
    """

    def __init__(self, path: Path, k: int, scenario: Any) -> None:
        self.path, self.k, self.scenario = Path(path), k, scenario
        self.saved_time: Optional[float] = None

    def observe(self, k: int, t: float, master: Master) -> None:
        if k != self.k:
            return
        from orchestrator.core.state import canonical, scenario_identity, write_state

        data = master.capture_state()
        identity = scenario_identity(self.scenario)
        data["scenario"] = {"name": self.scenario.name, "identity": identity,
                            "sha256": hashlib.sha256(canonical(identity)).hexdigest()}
        states = {}
        for obs in master.observers:
            if obs is self:
                continue
            state = obs.state()
            if state is not None:
                states[type(obs).__name__] = state
        data["observers"] = states
        write_state(self.path, data)
        self.saved_time = t
        log.info("state at t = %.6g s saved in %s", t, self.path)
