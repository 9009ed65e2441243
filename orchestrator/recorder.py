"""Observers of a run: recorder (memory and CSV), tracking metrics and verdict, progress bar.

File safety: the CSV is streamed to ``results.csv.part`` and flushed every ``flush_rows`` rows.
A completed run renames it to ``results.csv``; a failed or interrupted one to
``results.partial.csv`` (readable, every row complete). A run killed hard leaves only the
``.part`` file, which no reader mistakes for a complete result. ``summary.json`` is written
atomically (temporary file, then rename).

Per-interval extremes: a row is written every ``every`` communication points, so a peak
between two rows would be invisible. For each signal in ``extremes`` the recorder reads the
signal at every point and adds two columns, ``<column>:min`` and ``<column>:max`` (e.g.
``controller.tau_u:min``): the minimum and maximum over the points since the previous row,
this row's point included (points k - every + 1 .. k; the first row, k = 0, covers only
itself). A NaN in the interval makes both NaN.
"""

from __future__ import annotations

import json
import math
import os
from array import array
from dataclasses import replace
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from orchestrator.kpis import TrackingAccumulator, tracking_metrics
from orchestrator.master import Master, MasterError, Observer
from orchestrator.system import System
from orchestrator.verdict import Evidence, VerdictCriteria, decide

__all__ = ["CsvRecorder", "MemoryRecorder", "MetricsObserver", "ProgressObserver",
           "tracking_metrics", "write_json_atomic", "EXTREMES", "PARTIAL", "RESULTS"]

RESULTS = "results.csv"
PARTIAL = "results.partial.csv"
# control inputs (and the robust mode's unsaturated demands) whose per-row extremes are kept
EXTREMES = ("controller.tau_u", "controller.tau_q", "controller.tau_r",
            "controller.tau_u_demand", "controller.tau_q_demand", "controller.tau_r_demand")


def extreme_columns(column: str) -> Tuple[str, str]:
    """Names of the per-interval minimum and maximum columns of ``column``."""
    return f"{column}:min", f"{column}:max"


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` via a temporary file and an atomic rename."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str) + "\n")
    os.replace(tmp, path)


class MemoryRecorder(Observer):
    """Keeps every ``every``-th row in memory (``time`` first, then :meth:`System.columns`).

    Parameters
    ----------
    every : int
        Record one row every ``every`` communication points (>= 1).
    extremes : sequence of str
        ``instance.variable`` columns whose per-interval minimum and maximum are appended to
        each row (see the module notes); names absent from the system are skipped.
    """

    def __init__(self, every: int = 1, extremes: Sequence[str] = ()) -> None:
        if every < 1:
            raise ValueError(f"record every {every} steps: must be >= 1")
        self.every = every
        self.extremes_wanted = tuple(extremes)
        self.extremes: Tuple[str, ...] = ()
        self.columns: List[str] = []
        self.data = array("d")
        self._lo: List[float] = []
        self._hi: List[float] = []
        self._nan: List[bool] = []

    def columns_every_step(self) -> Sequence[str]:
        return self.extremes_wanted

    def start(self, system: System, columns: Sequence[str]) -> None:
        present = set(columns)
        self.extremes = tuple(c for c in self.extremes_wanted if c in present)
        self.columns = ["time"] + list(columns)
        for c in self.extremes:
            self.columns.extend(extreme_columns(c))
        self.data = array("d")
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
            self.data.append(t)
            self.data.extend(master.row())
            if self.extremes:
                for lo_i, hi_i, nan_i in zip(self._lo, self._hi, self._nan):
                    self.data.append(math.nan if nan_i else lo_i)
                    self.data.append(math.nan if nan_i else hi_i)
                self._reset_extremes()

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


class CsvRecorder(MemoryRecorder):
    """Streams the recorded rows to ``out_dir/results.csv`` (see the module notes).

    Parameters
    ----------
    out_dir : Path
        Results folder (created).
    every : int
        Record one row every ``every`` communication points.
    flush_rows : int
        Rows buffered between writes to disk.
    extremes : sequence of str
        Columns with per-interval ``:min`` / ``:max`` columns (default: the control inputs
        and their demands, :data:`EXTREMES`).
    """

    def __init__(self, out_dir: Path, every: int = 1, flush_rows: int = 500,
                 extremes: Sequence[str] = EXTREMES) -> None:
        super().__init__(every, extremes)
        self.out_dir = Path(out_dir)
        self.flush_rows = flush_rows
        self.final_path: Optional[Path] = None
        self._fh: Any = None
        self._written = 0

    @property
    def part_path(self) -> Path:
        """The file being written."""
        return self.out_dir / (RESULTS + ".part")

    def start(self, system: System, columns: Sequence[str]) -> None:
        super().start(system, columns)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        for stale in (RESULTS, PARTIAL):
            (self.out_dir / stale).unlink(missing_ok=True)
        self._fh = open(self.part_path, "w", newline="")
        self._fh.write(",".join(self.columns) + "\n")
        self._written = 0

    def _flush(self) -> None:
        n = len(self.columns)
        rows = self.n_rows
        lines = []
        data = self.data
        for r in range(self._written, rows):
            lines.append(",".join(repr(x) for x in data[r * n:(r + 1) * n]))
        if lines:
            self._fh.write("\n".join(lines) + "\n")
            self._fh.flush()
        self._written = rows

    def observe(self, k: int, t: float, master: Master) -> None:
        super().observe(k, t, master)
        if self.n_rows - self._written >= self.flush_rows:
            self._flush()

    def finish(self, status: str, error: Optional[BaseException]) -> None:
        if self._fh is None:
            return
        self._flush()
        self._fh.close()
        self._fh = None
        self.final_path = self.out_dir / (RESULTS if status == "completed" else PARTIAL)
        os.replace(self.part_path, self.final_path)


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
    constant (:class:`orchestrator.kpis.TrackingAccumulator`).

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
    LIMITS = ("tau_u_max", "tau_q_max", "tau_r_max")  # controller parameters [N, N m]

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
        self.lost_range: Optional[float] = None
        self.t_last: Optional[float] = None
        self.status = "not started"
        self.error: Optional[BaseException] = None

    def columns_every_step(self) -> Sequence[str]:
        return self.SIGNALS + self.CONTROLS + self.DEMANDS

    def start(self, system: System, columns: Sequence[str]) -> None:
        present = set(columns)
        self.enabled = all(c in present for c in self.SIGNALS + self.CONTROLS)
        self.demands = tuple(c for c in self.DEMANDS if c in present)
        self.limits = tuple(parameter_value(system, "controller", p) for p in self.LIMITS)
        names = tuple(c.split(".", 1)[1][:-len("_demand")] for c in self.demands)
        self.kpis = TrackingAccumulator(self.band, self.after, self.limits,
                                        self.criteria.diverged_command, names)
        self.lost_range = None
        self.t_last = None

    def observe(self, k: int, t: float, master: Master) -> None:
        self.t_last = t
        if not self.enabled:
            return
        value = master.value
        s, c = self.SIGNALS, self.CONTROLS
        d = value(s[0])
        if self.lost_range is None:  # first point: the default lost range needs delta(t0)
            self.lost_range = self.criteria.lost_range_for(self.delta_0, d)
            self.kpis.range_alarm = self.lost_range
        self.kpis.update(t, (d - self.delta_0, value(s[1]), value(s[2])),
                         (value(c[0]), value(c[1]), value(c[2])),
                         [value(x) for x in self.demands], d)

    def finish(self, status: str, error: Optional[BaseException]) -> None:
        self.status, self.error = status, error

    def summary(self) -> Dict[str, Any]:
        """Settling time, maxima, IAE/ISE/ITAE, range and control statistics (JSON-ready).

        ``{}`` when the tracking signals were not observed.
        """
        if not self.enabled or self.kpis.n == 0:
            return {}
        return self.kpis.summary()

    def evidence(self) -> Evidence:
        """What the run showed (for :func:`orchestrator.verdict.decide`)."""
        ev = Evidence(self.status, self.t_last, judged=self.enabled and self.kpis.n > 0)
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

    def finish(self, status: str, error: Optional[BaseException]) -> None:
        if self.bar is not None:
            self.bar.close()
