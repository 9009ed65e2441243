"""The verdict of a run: did the vehicle track the target? (rules in docs/verdicts.md).

:class:`VerdictCriteria` holds the thresholds (data; a scenario's optional ``[verdict]`` table
overrides them), :class:`Evidence` what a run showed (filled by
:class:`orchestrator.recorder.MetricsObserver` from its streaming KPIs and the run's end), and
:func:`decide` applies the rules in their order of precedence::

    singular > diverged > lost > interrupted > not settled > tracked

Pure Python, no FMI.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Dict, Optional, Tuple

VERDICTS = ("tracked", "not settled", "lost", "diverged", "singular", "interrupted")

LOST_RANGE_MIN = 50.0        # m: the default lost range is at least this ...
LOST_RANGE_PER_DELTA_0 = 10.0  # ... and at least this many stand-off ranges ...
LOST_RANGE_PER_INITIAL = 2.0   # ... and at least this many initial ranges

_SINGULAR = re.compile(r"pi/2")
_NON_FINITE = re.compile(r"non-finite|not finite|overflow", re.IGNORECASE)


@dataclass(frozen=True)
class VerdictCriteria:
    """Thresholds of the verdict (the keys of a scenario's ``[verdict]`` table).

    Attributes
    ----------
    band : three floats
        Settling band: |delta - delta_0| [m], |alpha| [rad], |beta| [rad]. Default: the
        paper's claim, (0.05 m, 0.01 rad, 0.01 rad).
    settle_within : float or None
        Latest acceptable settling time [s] (simulation time). Default None: the middle of
        the run (settled in the first half and held through the second), so that a run that
        enters the band only near its end is not called tracked.
    lost_range : float or None
        Range delta [m] beyond which the target is lost. Default None: max(50 m,
        10 delta_0, 2 delta(t0)), see :meth:`lost_range_for`.
    diverged_command : float
        Magnitude [N or N m] of a command tau_* or demand tau_*_demand that counts as
        divergence. Default 1e6.
    """

    band: Tuple[float, float, float] = field(
        default=(0.05, 0.01, 0.01),
        metadata={"unit": "m, rad, rad", "kind": "band",
                  "doc": "settling band |delta - delta_0|, |alpha|, |beta|"})
    settle_within: Optional[float] = field(
        default=None,
        metadata={"unit": "s", "kind": "time",
                  "doc": "latest acceptable settling time (default: the middle of the run)"})
    lost_range: Optional[float] = field(
        default=None,
        metadata={"unit": "m", "kind": "positive",
                  "doc": "range beyond which the target is lost "
                         "(default: max(50 m, 10 delta_0, 2 delta(t0)))"})
    diverged_command: float = field(
        default=1.0e6,
        metadata={"unit": "N or N.m", "kind": "positive",
                  "doc": "command or demand magnitude that counts as divergence"})

    @staticmethod
    def keys() -> Tuple[str, ...]:
        """The keys a ``[verdict]`` table may hold."""
        return tuple(f.name for f in fields(VerdictCriteria))

    def lost_range_for(self, delta_0: float, delta_initial: float) -> float:
        """The lost range [m]: as given, or max(50 m, 10 delta_0, 2 delta(t0)).

        The initial range term keeps a scenario that starts far from the target from being
        called lost at t0.
        """
        if self.lost_range is not None:
            return float(self.lost_range)
        candidates = [LOST_RANGE_MIN, LOST_RANGE_PER_DELTA_0 * delta_0]
        if delta_initial == delta_initial:  # not NaN
            candidates.append(LOST_RANGE_PER_INITIAL * delta_initial)
        return max(candidates)

    def to_dict(self) -> Dict[str, Any]:
        """Plain data (for summary.json)."""
        out = asdict(self)
        out["band"] = list(self.band)
        return out


@dataclass
class Evidence:
    """What a run showed, as far as the verdict is concerned.

    Attributes
    ----------
    status : str
        ``completed``, ``failed`` or ``interrupted``.
    end_time : float or None
        Last communication point observed [s] (None: none was).
    start_time : float
        First communication point [s] (for the default settle_within).
    judged : bool
        The tracking signals and commands were observed (otherwise only the failure rules
        apply).
    settling_time, last_exit_time : float or None
        Latest entry into the band if the errors stayed inside to the end; latest exit from
        the band [s].
    ever_inside : bool
        The errors were inside the band at some point.
    command_alarm : (time, signal, value) or None
        First command or demand beyond ``diverged_command`` or non-finite.
    lost_time, lost_value : float or None
        First time [s] the range exceeded the lost range, and that range [m].
    lost_range : float or None
        The lost range used [m].
    failure_time : float or None
        Time [s] of the failure (failed runs).
    failure_instance, failure_message : str
        Who failed and the FMU's (or the exception's) message.
    """

    status: str
    end_time: Optional[float] = None
    judged: bool = True
    start_time: float = 0.0
    settling_time: Optional[float] = None
    last_exit_time: Optional[float] = None
    ever_inside: bool = False
    command_alarm: Optional[Tuple[float, str, float]] = None
    lost_time: Optional[float] = None
    lost_value: Optional[float] = None
    lost_range: Optional[float] = None
    failure_time: Optional[float] = None
    failure_instance: str = ""
    failure_message: str = ""


@dataclass(frozen=True)
class Verdict:
    """One of :data:`VERDICTS`, the time it refers to [s] (or None) and a one-line reason."""

    verdict: str
    time: Optional[float]
    reason: str

    def to_dict(self) -> Dict[str, Any]:
        """``{"verdict", "time", "reason"}``."""
        return {"verdict": self.verdict, "time": self.time, "reason": self.reason}

    def line(self) -> str:
        """The console line, e.g. ``verdict: tracked (settled at 15.8 s, band held to 600 s)``."""
        return f"verdict: {self.verdict} ({self.reason})"


def _s(t: Optional[float]) -> str:
    return "?" if t is None else f"{t:.4g} s"


def _failure(ev: Evidence) -> str:
    who = f"{ev.failure_instance}: " if ev.failure_instance else ""
    return f"{who}{ev.failure_message}" if ev.failure_message else who.rstrip(": ") or "error"


def decide(ev: Evidence, criteria: VerdictCriteria) -> Optional[Verdict]:
    """The verdict of a run from its evidence (rules and precedence: docs/verdicts.md).

    Returns
    -------
    Verdict or None
        None only when the tracking signals were not observed and no failure rule applies
        (nothing to judge).
    """
    failed = ev.status == "failed"
    if failed and _SINGULAR.search(ev.failure_message):
        return Verdict("singular", ev.failure_time,
                       f"the run failed at {_s(ev.failure_time)}: {_failure(ev)}")
    if ev.command_alarm is not None:
        t, name, value = ev.command_alarm
        what = ("became non-finite" if value != value or abs(value) == float("inf")
                else f"exceeded {criteria.diverged_command:g} in magnitude")
        return Verdict("diverged", t, f"{name} = {value:.4g} {what} at {_s(t)}")
    if failed and _NON_FINITE.search(ev.failure_message):
        return Verdict("diverged", ev.failure_time,
                       f"the run failed with a non-finite value at {_s(ev.failure_time)}: "
                       f"{_failure(ev)}")
    if ev.lost_time is not None:
        return Verdict("lost", ev.lost_time,
                       f"range {ev.lost_value:.4g} m exceeded the lost range "
                       f"{ev.lost_range:.4g} m at {_s(ev.lost_time)}")
    if ev.status == "interrupted":
        return Verdict("interrupted", ev.end_time, f"interrupted at {_s(ev.end_time)}")
    if failed:
        t = ev.failure_time if ev.failure_time is not None else ev.end_time
        return Verdict("not settled", t, f"the run failed at {_s(t)}: {_failure(ev)}")
    if not ev.judged:
        return None
    if ev.settling_time is None:
        if not ev.ever_inside:
            return Verdict("not settled", None,
                           f"the errors never entered the band by {_s(ev.end_time)}")
        return Verdict("not settled", ev.last_exit_time,
                       f"left the band at {_s(ev.last_exit_time)} and was outside at the end "
                       f"({_s(ev.end_time)})")
    limit, which = criteria.settle_within, "settle_within"
    if limit is None and ev.end_time is not None:
        limit, which = 0.5 * (ev.start_time + ev.end_time), "the middle of the run"
    if limit is not None and ev.settling_time > limit:
        return Verdict("not settled", ev.settling_time,
                       f"settled at {_s(ev.settling_time)}, later than {which} = "
                       f"{limit:g} s")
    return Verdict("tracked", ev.settling_time,
                   f"settled at {_s(ev.settling_time)}, band held to {_s(ev.end_time)}")
