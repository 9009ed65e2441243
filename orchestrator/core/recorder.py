"""Recorders of a run: its rows to memory or to results.csv, and the progress bar.

Progress (issue #32): a tqdm bar only when the stream (stderr) is a terminal; otherwise (a
file, a pipe, a CI log) :class:`ProgressLines`, a plain line every :data:`PROGRESS_STEP` %
(``paper: 40 % (24000 of 60000 steps)``), so a log holds no carriage-return bars
(:func:`progress_bar`, used by the run's :class:`ProgressObserver` and the study's bar).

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
:data:`BYTES_PER_VALUE`) is logged as a warning at its start; one that would exceed
:data:`MAX_OUTPUT_BYTES` is refused before it starts unless the run allows more
(:func:`output_budget_problem`; ``auv-cosim run --max-output``, issue #31 row 5).

Per-interval extremes: a row is written every ``every`` communication points, so a peak
between two rows would be invisible. For each signal in ``extremes`` the recorder reads the
signal at every point and adds two columns, ``<column>:min`` and ``<column>:max`` (e.g.
``controller.tau_u:min``): the minimum and maximum over the points since the previous row,
this row's point included (points k - every + 1 .. k; the first row, k = 0, covers only
itself). A NaN in the interval makes both NaN.
"""

from __future__ import annotations

import logging
import math
import os
import sys
from array import array
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, List, Optional, Sequence, Tuple

from orchestrator.core import output
from orchestrator.core.observer import Observer, SavedPoint, reader_of
from orchestrator.core.output import OutputWriteError
from orchestrator.core.system import System

if TYPE_CHECKING:  # type hints only: the master imports the observer interface, not this
    from orchestrator.core.master import Master

__all__ = ["CsvRecorder", "MemoryRecorder", "OutputWriteError", "ProgressObserver",
           "extreme_columns", "PARTIAL", "RESULTS", "SUMMARY"]

log = logging.getLogger("auv_cosim.recorder")

RESULTS = "results.csv"
PARTIAL = "results.partial.csv"
SUMMARY = "summary.json"
FLUSH_ROWS = 500          # rows buffered between writes of the CSV
WARN_BYTES = 2e9          # warn when results.csv would exceed this size [bytes]
MAX_OUTPUT_BYTES = 10e9   # refuse a run whose results.csv would exceed this [bytes]
BYTES_PER_VALUE = 20      # estimate of one CSV value (repr of a double and a comma)


def extreme_columns(column: str) -> Tuple[str, str]:
    """Names of the per-interval minimum and maximum columns of ``column``."""
    return f"{column}:min", f"{column}:max"


def output_size_warning(n_rows: int, n_columns: int, limit: float = WARN_BYTES
                        ) -> Optional[str]:
    """The warning for a ``results.csv`` estimated above ``limit`` bytes (None: below)."""
    size, about = _estimate(n_rows, n_columns)
    if size <= limit:
        return None
    return (f"{RESULTS} will be {about}, more than {_bytes(limit)}; a larger record_interval "
            "writes fewer rows")


def _estimate(n_rows: int, n_columns: int) -> Tuple[float, str]:
    """results.csv's estimated size [bytes] and its text (rows x columns x BYTES_PER_VALUE)."""
    size = float(n_rows) * n_columns * BYTES_PER_VALUE
    return size, (f"about {_bytes(size)} ({n_rows:.4g} rows x {n_columns} columns x "
                  f"~{BYTES_PER_VALUE} bytes)")


def output_budget_problem(n_rows: int, n_columns: int, limit: float = MAX_OUTPUT_BYTES
                          ) -> Optional[str]:
    """Why a run of ``n_rows`` x ``n_columns`` may not start (None: it fits ``limit``).

    The estimate is :func:`output_size_warning`'s (rows x columns x :data:`BYTES_PER_VALUE`);
    ``limit`` [bytes] is the run's budget (:data:`MAX_OUTPUT_BYTES`, or ``--max-output``).
    """
    size, about = _estimate(n_rows, n_columns)
    if size <= limit:
        return None
    return (f"{RESULTS} would be {about}, more than the {_bytes(limit)} a run may write; a "
            "larger record_interval writes fewer rows, --max-output SIZE allows more")


def parse_size(text: str) -> float:
    """A size in bytes from ``"20GB"``, ``"500 MB"``, ``"1e9"`` (kB, MB, GB, TB: powers of 1000).

    Raises
    ------
    ValueError
        Not a positive finite size.
    """
    t = text.strip().upper().replace(" ", "")
    scale = 1.0
    for unit, factor in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("KB", 1e3), ("B", 1.0)):
        if t.endswith(unit):
            t, scale = t[:-len(unit)], factor
            break
    value = float(t) * scale
    if not (value > 0.0 and value < float("inf")):
        raise ValueError(f"{text!r} is not a positive size")
    return value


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
        self._read: Optional[Tuple[Any, Any]] = None  # (master, reader of the extremes)

    def columns_every_step(self) -> Sequence[str]:
        return self.extremes_wanted

    def start(self, system: System, columns: Sequence[str]) -> None:
        present = set(columns)
        self.extremes = tuple(c for c in self.extremes_wanted if c in present)
        self.columns = ["time"] + list(columns)
        for c in self.extremes:
            self.columns.extend(extreme_columns(c))
        self._reset_extremes()
        self._read = None

    def _reset_extremes(self) -> None:
        n = len(self.extremes)
        self._lo, self._hi, self._nan = [math.inf] * n, [-math.inf] * n, [False] * n

    def wants_row(self, k: int) -> bool:
        return k % self.every == 0

    def observe(self, k: int, t: float, master: Master) -> None:
        if self.extremes:
            read = self._read
            if read is None or read[0] is not master:  # the master's reader, made once
                read = self._read = (master, reader_of(master, self.extremes))
            values = read[1]()
            lo, hi = self._lo, self._hi
            i = 0
            for v in values:
                if v < lo[i]:
                    lo[i] = v
                if v > hi[i]:
                    hi[i] = v
                i += 1
            total = sum(values)
            if total != total:  # a NaN among them (or inf - inf): which ones
                nan = self._nan
                for i, v in enumerate(values):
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

    def finish(self, status: str, error: Optional[BaseException]) -> None:
        self._read = None  # the run's master is not kept

    def state(self) -> Optional[Any]:
        """The extremes since the last row, and that row with its k (``--save-state``)."""
        k, row = self._last_row
        return {"lo": list(self._lo), "hi": list(self._hi), "nan": list(self._nan),
                "row_k": k, "row": list(row)}

    STATE_KEYS = ("hi", "lo", "nan", "row", "row_k")

    @classmethod
    def state_problem(cls, state: Any, point: SavedPoint) -> str:
        """Why ``state`` is not a recorder's state at ``point`` (see :func:`row_state_problem`)."""
        sc = point.scenario
        return row_state_problem(state, point.k, sc.start, sc.step, sc.record_every)

    def resume_problem(self, k: int, t: float, master: Master, columns: Sequence[str],
                       state: Any) -> str:
        """Why this recorder could not resume from ``state`` (before :meth:`start`), or "".

        Besides :func:`row_state_problem` with this run's columns: a row of point k is the
        restored system's row (bit for bit), and each extreme of the open interval includes
        the restored value of its signal at k.
        """
        present = set(columns)
        extremes = [c for c in self.extremes_wanted if c in present]
        n_columns = 1 + len(columns) + 2 * len(extremes)
        sc = master.system.scenario
        problem = row_state_problem(state, k, sc.start, sc.step, self.every, len(extremes),
                                    n_columns)
        if problem:
            return problem
        if state["row_k"] == k:
            values = master.row()
            for name, a, b in zip(columns, state["row"][1:], values):
                if not (type(a) is type(b) and a == b
                        and math.copysign(1.0, a) == math.copysign(1.0, b)):
                    return (f"its row at t = {t!r} s has {name} = {a!r}, the saved outputs "
                            f"{b!r}")
        for i, c in enumerate(extremes if k % self.every else ()):  # (reset at a row)
            v = master.value(c)
            if not state["nan"][i] and not state["lo"][i] <= v <= state["hi"][i]:
                return (f"the extremes of {c} since the last row, [{state['lo'][i]!r}, "
                        f"{state['hi'][i]!r}], do not include its saved value {v!r} at "
                        f"t = {t!r} s")
        return ""

    def resume(self, k: int, t: float, master: Master, state: Optional[Any]) -> None:
        """Resumed at point k: the extremes as saved, and the row of k again if it had one.

        The point itself was observed by the run that saved it; the row of k is written
        again, so the results of the resumed run start at k as the unbroken run's rows do.
        ``state`` was checked (:meth:`resume_problem`, by the master before the start).
        """
        if state is None:
            self.observe(k, t, master)
            return
        from orchestrator.core.state import StateFileError

        sc = getattr(getattr(master, "system", None), "scenario", None)
        problem = (row_state_problem(state, k, sc.start, sc.step, self.every,
                                     len(self.extremes), len(self.columns))
                   if sc is not None else "no scenario")
        if problem:
            raise StateFileError(f"the recorder's saved state: {problem}")
        self._lo, self._hi = list(state["lo"]), list(state["hi"])
        self._nan = list(state["nan"])
        if state["row_k"] == k:
            row = [float(x) for x in state["row"]]
            self._last_row = (k, row)
            self._row(row)


def row_state_problem(state: Any, k: int, t0: float, h: float, every: int,
                      n_extremes: Optional[int] = None, n_columns: Optional[int] = None
                      ) -> str:
    """Why ``state`` is not what a recorder saves at point k, or "" (``--from-state``).

    The state is a table of exactly ``lo``, ``hi`` (floats, never NaN: ``inf`` and ``-inf``
    for an interval without points), ``nan`` (bools), one each per extreme signal, ``row_k``
    (an int) and ``row`` (floats). ``row_k`` is the point of the newest row, ``k - k % every``
    (or -1 with an empty row, for a run resumed between two rows that has written none
    since); the row's time is ``t0 + row_k h`` exactly (NaN is never a time) and its values
    finite (a row with NaN is one of a failed run). At a row point the extremes were just
    reset; between rows each interval holds points. ``n_extremes`` and ``n_columns`` (the
    row's length, time included) are checked when given.
    """
    if not isinstance(state, dict) or sorted(state) != sorted(_RowObserver.STATE_KEYS):
        got = sorted(state) if isinstance(state, dict) else _found(state)
        return (f"expected a table of {', '.join(_RowObserver.STATE_KEYS)}, found {got}")
    lo, hi, nan, row_k, row = (state[key] for key in ("lo", "hi", "nan", "row_k", "row"))
    for key, value, want in (("lo", lo, (float,)), ("hi", hi, (float,)), ("nan", nan, (bool,)),
                             ("row", row, (float, int, bool))):
        if type(value) is not list:
            return f"{key}: expected a list, found {_found(value)}"
        for i, x in enumerate(value):
            if type(x) not in want or x != x:
                what = {"lo": "a float, not NaN", "hi": "a float, not NaN", "nan": "a bool",
                        "row": "a number (a float, an integer or a bool), not NaN"}[key]
                return f"{key}[{i}]: expected {what}, found {_found(x)}"
    if not len(lo) == len(hi) == len(nan):
        return f"lo, hi and nan have {len(lo)}, {len(hi)} and {len(nan)} items: one each per signal"
    if n_extremes is not None and len(lo) != n_extremes:
        return (f"lo has {len(lo)} items, expected {n_extremes} (one per signal with "
                "extremes in this run)")
    if type(row_k) is not int:
        return f"row_k: expected an integer, found {_found(row_k)}"
    newest = k - k % every
    if row_k == -1 and not row and k % every:
        pass  # resumed between two rows and saved before the next one: no row written yet
    elif row_k != newest:
        return (f"row_k: expected {newest} (the newest row at k = {k}, one row every "
                f"{every} steps), found {row_k}")
    else:
        if n_columns is not None and len(row) != n_columns:
            return (f"row: expected {n_columns} values (the time and this run's columns), "
                    f"found {len(row)}")
        if not row:
            return "row: expected the row at row_k, found an empty list"
        t_row = t0 + row_k * h
        if type(row[0]) is not float or row[0] != t_row:
            return f"row[0]: expected the time of row_k, {t_row!r} s, found {_found(row[0])}"
        for i, x in enumerate(row):
            if not math.isfinite(x):
                return (f"row[{i}]: expected a finite value (a row with NaN or inf is one of a "
                        f"failed run), found {x!r}")
    if k % every == 0:
        if any(x != math.inf for x in lo) or any(x != -math.inf for x in hi) or any(nan):
            return ("lo, hi, nan: expected the extremes reset after the row at k = "
                    f"{k} (inf, -inf, false), found {lo}, {hi}, {nan}")
    else:
        for i, (a, b, n) in enumerate(zip(lo, hi, nan)):
            if not n and not a <= b:
                return f"lo[{i}] = {a!r} is above hi[{i}] = {b!r}"
    return ""


def _found(value: Any) -> str:
    from orchestrator.core.state import found

    return found(value)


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
        and their demands, :data:`orchestrator.auv.metrics.EXTREMES`).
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
                 extremes: Sequence[str] = (), warn_bytes: float = WARN_BYTES) -> None:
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
        self._part_created = False  # the .part file is ours (never rename what we refused)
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
            # issue #31 row 3: no name of ours is a link (refused before anything is
            # written), and the .part file is created new (a stale one of a killed run is
            # removed; a link planted there in between is refused, never followed)
            for name in (RESULTS, PARTIAL):
                output.refuse_link(self.out_dir / name)
            output.fresh(self.part_path)
            # written beside an earlier run's files: those are replaced in finish(), once
            # this run's own are complete (a run killed before never cost the earlier results)
            self._fh = output._open_text(self.part_path)
            self._part_created = True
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
        try:  # through the file itself, never a link put in its place
            fd = os.open(self.part_path, os.O_WRONLY | getattr(os, "O_NOFOLLOW", 0))
            try:
                os.ftruncate(fd, self._good)
            finally:
                os.close(fd)
        except OSError:
            pass
        self._buffer = array("d")
        return self.write_error

    def finish(self, status: str, error: Optional[BaseException]) -> None:
        super().finish(status, error)
        if not self._opened:
            return
        if self._fh is not None:
            try:
                self._flush()
                fh, self._fh = self._fh, None
                fh.close()
            except OSError as exc:
                self._failed(exc)
        if not self._part_created:  # refused at its start: there is nothing of ours to keep
            return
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


#: Off a terminal, a progress line every this many percent.
PROGRESS_STEP = 10


class ProgressLines:
    """A progress display for a stream that is not a terminal: a line every 10 %.

    The part of tqdm's interface the project uses (:meth:`update`, :meth:`set_postfix_str`,
    :meth:`close`). A line says the description, the percentage, the count and the postfix:
    ``smoke: 50 % (4 of 8 cases; completed 3, failed 1)``. A jump over several marks gives
    one line; the starting count (a resumed run or study) gives none.

    Parameters
    ----------
    total : int
        The count at 100 %.
    desc : str
        What progresses (the scenario's or the study's name).
    unit : str
        The counted thing, singular (``step``, ``case``).
    initial : int
        The count at the start.
    stream : file, optional
        Where the lines go (default ``sys.stderr``, where tqdm writes).
    """

    def __init__(self, total: int, desc: str, unit: str, initial: int = 0,
                 stream: Optional[IO[str]] = None) -> None:
        self.total, self.desc, self.unit = max(0, int(total)), desc, unit
        self.n = int(initial)
        self.stream = stream
        self.postfix = ""
        self.mark = self._mark()

    def _mark(self) -> int:
        return (100 * self.n // self.total) // PROGRESS_STEP if self.total else 0

    def update(self, n: int = 1) -> None:
        """Count ``n`` more; a line when a new 10 % mark is passed."""
        self.n += n
        mark = self._mark()
        if mark > self.mark:
            self.mark = mark
            self._line()

    def set_postfix_str(self, text: str = "", refresh: bool = True) -> None:
        """What the next line adds after the count (``completed 3, failed 1``)."""
        self.postfix = text

    def _line(self) -> None:
        percent = min(100, 100 * self.n // self.total) if self.total else 100
        unit = self.unit if self.total == 1 else f"{self.unit}s"
        tail = f"; {self.postfix}" if self.postfix else ""
        try:
            stream = self.stream or sys.stderr
            stream.write(f"{self.desc}: {percent} % ({self.n} of {self.total} {unit}{tail})\n")
            stream.flush()
        except (OSError, ValueError):  # a closed or full stream costs the line, not the run
            pass

    def close(self) -> None:
        """Nothing to clear: the lines stay."""


def is_terminal(stream: Any) -> bool:
    """Whether ``stream`` is a terminal (a file, a pipe, a closed stream: no)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, OSError, ValueError):
        return False


def progress_bar(total: int, desc: str, unit: str, initial: int = 0,
                 stream: Optional[IO[str]] = None, **tqdm_options: Any) -> Any:
    """A tqdm bar on a terminal, else :class:`ProgressLines` (issue #32).

    Parameters
    ----------
    total, desc, unit, initial
        As :class:`ProgressLines`.
    stream : file, optional
        Where it is shown (default ``sys.stderr``).
    **tqdm_options
        For the bar only (``leave``, ``mininterval``, ``dynamic_ncols``).
    """
    stream = stream or sys.stderr
    if not is_terminal(stream):
        return ProgressLines(total, desc, unit, initial, stream)
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, initial=initial, file=stream,
                **tqdm_options)


class ProgressObserver(Observer):
    """The run's progress, updated every 1 % of it (:func:`progress_bar`).

    A tqdm bar on a terminal, a line every 10 % otherwise; ``stream``: default stderr.
    """

    def __init__(self, total_steps: int, desc: str = "co-simulation",
                 stream: Optional[IO[str]] = None) -> None:
        self.total = total_steps
        self.desc = desc
        self.stream = stream
        self.bar: Any = None
        self.chunk = max(1, total_steps // 100)

    def start(self, system: System, columns: Sequence[str]) -> None:
        self.bar = progress_bar(self.total, self.desc, "step", stream=self.stream,
                                leave=False, mininterval=0.5)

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


