"""Observers of a run: recorder (memory and CSV), tracking metrics, progress bar.

File safety: the CSV is streamed to ``results.csv.part`` and flushed every ``flush_rows`` rows.
A completed run renames it to ``results.csv``; a failed or interrupted one to
``results.partial.csv`` (readable, every row complete). A run killed hard leaves only the
``.part`` file, which no reader mistakes for a complete result. ``summary.json`` is written
atomically (temporary file, then rename).
"""

from __future__ import annotations

import json
import math
import os
from array import array
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from orchestrator.master import Master, Observer
from orchestrator.system import System

RESULTS = "results.csv"
PARTIAL = "results.partial.csv"


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` via a temporary file and an atomic rename."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str) + "\n")
    os.replace(tmp, path)


class MemoryRecorder(Observer):
    """Keeps every ``every``-th row in memory (``time`` first, then :meth:`System.columns`)."""

    def __init__(self, every: int = 1) -> None:
        if every < 1:
            raise ValueError(f"record every {every} steps: must be >= 1")
        self.every = every
        self.columns: List[str] = []
        self.data = array("d")

    def start(self, system: System, columns: Sequence[str]) -> None:
        self.columns = ["time"] + list(columns)
        self.data = array("d")

    def wants_row(self, k: int) -> bool:
        return k % self.every == 0

    def observe(self, k: int, t: float, master: Master) -> None:
        if k % self.every == 0:
            self.data.append(t)
            self.data.extend(master.row())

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
    """Streams the recorded rows to ``out_dir/results.csv`` (see the module notes)."""

    def __init__(self, out_dir: Path, every: int = 1, flush_rows: int = 500) -> None:
        super().__init__(every)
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


class MetricsObserver(Observer):
    """Tracking metrics of the paper's case, computed at every communication point.

    The signals are the noise-free tracking variables of the sensor (``target.delta_true``,
    ``target.alpha_true``, ``target.beta_true``) and the commands ``controller.tau_*``.

    Parameters
    ----------
    delta_0 : float
        Stand-off range [m].
    band : tuple of float
        Tolerance band (|delta - delta_0| [m], |alpha| [rad], |beta| [rad]) that defines
        settling: the paper's claim of 0.05 m and 0.01 rad by default.
    """

    SIGNALS = ("target.delta_true", "target.alpha_true", "target.beta_true")
    CONTROLS = ("controller.tau_u", "controller.tau_q", "controller.tau_r")

    def __init__(self, delta_0: float = 4.0, band: Sequence[float] = (0.05, 0.01, 0.01),
                 after: float = 60.0) -> None:
        self.delta_0 = delta_0
        self.band = tuple(band)
        self.after = after
        self.enabled = False
        self.times = array("d")
        self.err = [array("d"), array("d"), array("d")]
        self.tau = [array("d"), array("d"), array("d")]

    def columns_every_step(self) -> Sequence[str]:
        return self.SIGNALS + self.CONTROLS

    def start(self, system: System, columns: Sequence[str]) -> None:
        self.enabled = all(c in columns for c in self.SIGNALS + self.CONTROLS)

    def observe(self, k: int, t: float, master: Master) -> None:
        if not self.enabled:
            return
        self.times.append(t)
        value = master.value
        d, a, b = value(self.SIGNALS[0]), value(self.SIGNALS[1]), value(self.SIGNALS[2])
        self.err[0].append(d - self.delta_0)
        self.err[1].append(a)
        self.err[2].append(b)
        for arr, c in zip(self.tau, self.CONTROLS):
            arr.append(value(c))

    def summary(self) -> Dict[str, Any]:
        """Settling time, post-settling maxima, IAE, control statistics (JSON-ready)."""
        if not self.enabled or len(self.times) < 2:
            return {}
        return tracking_metrics(list(self.times), [list(e) for e in self.err],
                                [list(x) for x in self.tau], self.band, self.after)


def tracking_metrics(times: Sequence[float], errors: Sequence[Sequence[float]],
                     taus: Sequence[Sequence[float]], band: Sequence[float],
                     after: float) -> Dict[str, Any]:
    """Metrics of a tracking run.

    Parameters
    ----------
    times : sequence of float
        Communication points [s].
    errors : three sequences
        delta - delta_0 [m], alpha [rad], beta [rad] at each point.
    taus : three sequences
        tau_u [N], tau_q, tau_r [N m].
    band : three floats
        Settling band of each error.
    after : float
        Time [s] after which the "claim" maxima are reported (the paper: 60 s).

    Returns
    -------
    dict
        ``settling_time`` [s] (first time after which all three errors stay in the band; None
        if they never do), ``max_after_settling`` and ``max_after_<after>s`` of each |error|,
        ``iae`` (trapezoidal integral of |error|), and per control input ``max_abs``, ``rms``,
        ``energy`` (integral of tau^2) and ``mean_abs_after_<after>s``.
    """
    n = len(times)
    names = ("delta_minus_delta0", "alpha", "beta")
    inside = [all(abs(e[i]) <= b for e, b in zip(errors, band)) for i in range(n)]
    settle_index: Optional[int] = None
    for i in range(n - 1, -1, -1):
        if not inside[i]:
            settle_index = i + 1 if i + 1 < n else None
            break
    else:
        settle_index = 0
    out: Dict[str, Any] = {"band": dict(zip(names, band)),
                           "settling_time": None if settle_index is None else times[settle_index]}

    def trap(values: Sequence[float]) -> float:
        return sum(0.5 * (values[i] + values[i + 1]) * (times[i + 1] - times[i])
                   for i in range(n - 1))

    i_after = next((i for i, t in enumerate(times) if t >= after - 1e-9), n)
    key_after = f"max_after_{after:g}s"
    out["max_after_settling"] = {
        nm: (max(abs(x) for x in e[settle_index:]) if settle_index is not None else None)
        for nm, e in zip(names, errors)}
    out[key_after] = {nm: (max(abs(x) for x in e[i_after:]) if i_after < n else None)
                      for nm, e in zip(names, errors)}
    out["iae"] = {nm: trap([abs(x) for x in e]) for nm, e in zip(names, errors)}
    duration = times[-1] - times[0]
    controls = {}
    for nm, x in zip(("tau_u", "tau_q", "tau_r"), taus):
        energy = trap([v * v for v in x])
        controls[nm] = {"max_abs": max(abs(v) for v in x),
                        "rms": math.sqrt(energy / duration) if duration > 0 else abs(x[0]),
                        "energy": energy,
                        f"mean_abs_after_{after:g}s": (sum(abs(v) for v in x[i_after:])
                                                       / max(1, n - i_after))}
    out["controls"] = controls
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
