"""The verdict of a run: did the vehicle track the target? (rules in docs/verdicts.md).

:class:`VerdictCriteria` holds the thresholds (data; a scenario's optional ``[verdict]`` table
overrides them), :class:`Evidence` what a run showed (filled by
:class:`orchestrator.auv.metrics.MetricsObserver` from its streaming KPIs and the run's end), and
:func:`decide` applies the rules in their order of precedence::

    singular > diverged > collided > lost > interrupted, infrastructure > not settled >
    recovered > tracked

(``tracked`` and ``recovered`` are disjoint: a run whose band held from its settling time on
is ``tracked``; ``recovered`` is only tried for a run that is not.) ``collided``: the true
range came closer than the safety radius; it beats every judgement of the tracking (a run
that hit its target did not track it, whatever its errors did afterwards) but not
``singular`` and ``diverged``, which say the simulation itself left its valid domain (the
pitch singularity of (1), commands of 1e6 N, a non-finite state): the range it showed then
is no evidence of a collision, and the reason still names a close approach seen before.
The reasons of a run that is not tracked name an estimator (with an estimator role) that
was invalid or whose NIS was inconsistent (docs/verdicts.md).

Pure Python, no FMI; :func:`parse_verdict` reads a scenario's ``[verdict]`` table.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any, Dict, Mapping, Optional, Tuple

from orchestrator.core.scenario import ScenarioError, TableContext

VERDICTS = ("tracked", "recovered", "not settled", "collided", "lost", "diverged", "singular",
            "interrupted", "infrastructure")

#: an estimator whose noise adaptation (M3) went above this factor is named in the reason: a
#: consistent filter's windows fail high by chance (at half the test's significance), which
#: starts the adaptation at the window's mean NIS / 3, below 2 for the default window of 20
#: but for about one window in 150 000 (chi-square of 60 dof above 120: 6.9e-6)
R_SCALE_NOTE = 2.0
LOST_RANGE_MIN = 50.0        # m: the default lost range is at least this ...
LOST_RANGE_PER_DELTA_0 = 10.0  # ... and at least this many stand-off ranges ...
LOST_RANGE_PER_INITIAL = 2.0   # ... and at least this many initial ranges
SAFETY_RADIUS_PER_DELTA_0 = 0.25  # the default safety radius, in stand-off ranges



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
    recover_within : float or None
        Longest acceptable excursion out of the band after the first settling [s]: a run that
        first settled by ``settle_within``, came back into the band within this time after
        each exit and is inside at the end is ``recovered``. Default None: ``recovered`` is
        never given (the verdicts are those of the runs before the key existed).
    safety_radius : float or None
        Range delta_true [m] below which the run is ``collided``. Default None: 0.25 delta_0
        (1 m for the paper's 4 m), see :meth:`safety_radius_for`.
    settle_dwell : float
        Time [s] an entry into the band must be held to count as the first settling
        (``first_settling_time``; a pass through the band during an overshoot is not one).
        Default 1 s; 0: the first point inside.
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
    recover_within: Optional[float] = field(
        default=None,
        metadata={"unit": "s", "kind": "positive",
                  "doc": "longest acceptable excursion out of the band after the first "
                         "settling (default: none, the verdict recovered is not given)"})
    safety_radius: Optional[float] = field(
        default=None,
        metadata={"unit": "m", "kind": "positive",
                  "doc": "true range below which the run is collided "
                         "(default: 0.25 delta_0)"})
    settle_dwell: float = field(
        default=1.0,
        metadata={"unit": "s", "kind": "non-negative",
                  "doc": "time an entry into the band must be held to be the first settling"})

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

    def safety_radius_for(self, delta_0: float) -> float:
        """The safety radius [m]: as given, or 0.25 delta_0.

        0.25 delta_0 is 1 m for the paper's 4 m stand-off: about the half-length of the
        plant's vehicle (REMUS 100's 1.33 m, Prestero 2001, scaled by the plant's geometric
        factor 1.42: 1.9 m, half 0.95 m), so that a range below it puts the target (a point)
        at the hull; it scales with the stand-off the mission asks for.
        """
        if self.safety_radius is not None:
            return float(self.safety_radius)
        return SAFETY_RADIUS_PER_DELTA_0 * delta_0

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
    first_settling_time : float or None
        First entry into the band [s] (None: never inside, or not known).
    band_exits : int
        Exits from the band after the first settling.
    time_out_of_band : float
        Total time [s] outside the band after the first settling (the open excursion counted
        to the end).
    worst_excursion : three floats or None
        Max |delta - delta_0| [m], |alpha|, |beta| [rad] outside the band after the first
        settling (None: never left).
    longest_recovery : float or None
        Longest time [s] from an exit to the next re-entry (None: no excursion closed).
    open_excursion_duration : float or None
        Duration [s] of the excursion still open at the end (None: inside at the end).
    command_alarm : (time, signal, value) or None
        First command or demand beyond ``diverged_command`` or non-finite.
    lost_time, lost_value : float or None
        First time [s] the range exceeded the lost range, and that range [m].
    lost_range : float or None
        The lost range used [m].
    collision_time, collision_range : float or None
        First time [s] the range was below the safety radius, and that range [m].
    safety_radius : float or None
        The safety radius used [m].
    min_range, min_range_time : float or None
        The smallest range [m] of the run and its time [s].
    estimator : dict or None
        The estimator diagnostics (:meth:`orchestrator.auv.kpis.TrackingAccumulator.
        estimator_summary`; None: no estimator role).
    failure_time : float or None
        Time [s] of the failure (failed runs).
    failure_instance, failure_message : str
        Who failed and the FMU's (or the exception's) message.
    failure_kind : str
        What kind of failure (structured, never read from the message): ``singular`` (the
        model met a singularity of its equations), ``non_finite`` (a value became non-finite
        or overflowed), ``error`` (anything else); from the FMI log category of the FMU's
        message (:func:`orchestrator.auv.metrics.failure_kind_of`); ``infrastructure`` for
        a run stopped by an output file that could not be written (a full disk).
    """

    status: str
    end_time: Optional[float] = None
    judged: bool = True
    start_time: float = 0.0
    settling_time: Optional[float] = None
    last_exit_time: Optional[float] = None
    ever_inside: bool = False
    first_settling_time: Optional[float] = None
    band_exits: int = 0
    time_out_of_band: float = 0.0
    worst_excursion: Optional[Tuple[float, float, float]] = None
    longest_recovery: Optional[float] = None
    open_excursion_duration: Optional[float] = None
    command_alarm: Optional[Tuple[float, str, float]] = None
    lost_time: Optional[float] = None
    lost_value: Optional[float] = None
    lost_range: Optional[float] = None
    collision_time: Optional[float] = None
    collision_range: Optional[float] = None
    safety_radius: Optional[float] = None
    min_range: Optional[float] = None
    min_range_time: Optional[float] = None
    estimator: Optional[Dict[str, Any]] = None
    failure_time: Optional[float] = None
    failure_instance: str = ""
    failure_message: str = ""
    failure_kind: str = "error"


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


def distinct(a: float, b: float, digits: int = 4) -> Tuple[str, str]:
    """``a`` and ``b`` as text that differs when the numbers do (50.01 vs 50, 60.004 vs 60).

    Both in ``%g`` with the same number of significant digits: at least ``digits``, more
    until the two texts differ (``repr`` if 17 digits do not tell them apart).

    A value compared with a limit in a reason is written with this, so that rounding never
    makes it look equal to (or on the wrong side of) the limit.
    """
    for p in range(digits, 18):
        sa, sb = f"{a:.{p}g}", f"{b:.{p}g}"
        if sa != sb or a == b or a != a or b != b:
            return sa, sb
    return repr(a), repr(b)


def _exits(n: int) -> str:
    return f"{n} exit{'s' * (n != 1)}"


def _worst(ev: Evidence, band: Tuple[float, float, float]) -> str:
    """``worst 0.71 m / 0.12 rad / 0.03 rad`` (each shown distinct from its band value)."""
    if ev.worst_excursion is None:
        return "worst ?"
    parts = [f"{distinct(w, b, 3)[0]} {u}"
             for w, b, u in zip(ev.worst_excursion, band, ("m", "rad", "rad"))]
    return "worst " + " / ".join(parts)


def _excursions(ev: Evidence, criteria: VerdictCriteria, count: bool = True) -> str:
    """What the excursions were, as a phrase for a reason.

    ``9 exits, 22 s out of band, worst 0.71 m / 0.12 rad / 0.03 rad, longest recovery 6.8 s``
    (without the number of exits if not ``count``; the longest recovery written against
    ``recover_within`` when one is declared).
    """
    text = (f"{_exits(ev.band_exits) + ', ' if count else ''}{_s(ev.time_out_of_band)} out "
            f"of band, {_worst(ev, criteria.band)}")
    if ev.longest_recovery is not None:
        r = ev.longest_recovery
        if criteria.recover_within is not None:
            text += f", longest recovery {distinct(r, criteria.recover_within)[0]} s"
        else:
            text += f", longest recovery {_s(r)}"
    return text


def _failure(ev: Evidence) -> str:
    who = f"{ev.failure_instance}: " if ev.failure_instance else ""
    return f"{who}{ev.failure_message}" if ev.failure_message else who.rstrip(": ") or "error"


def _collision(ev: Evidence) -> str:
    """``range 0.41 m within the safety radius 1 m at 12.3 s (closest 0.2 m at 12.9 s)``."""
    value, radius = distinct(ev.collision_range, ev.safety_radius)
    text = f"range {value} m within the safety radius {radius} m at {_s(ev.collision_time)}"
    if (ev.min_range is not None and ev.min_range_time is not None
            and ev.min_range < ev.collision_range):
        text += f" (closest {ev.min_range:.4g} m at {_s(ev.min_range_time)})"
    return text


def _close_approach(ev: Evidence, t: Optional[float]) -> str:
    """For ``singular`` and ``diverged``: a collision seen by the time ``t`` [s], or ""."""
    if ev.collision_time is None or (t is not None and ev.collision_time > t):
        return ""
    return f"; before that, {_collision(ev)}"


def _percent(x: float) -> str:
    return f"{100.0 * x:.3g} %"


def estimator_note(ev: Evidence, after_settling: bool) -> str:
    """What was wrong with the estimator, as a clause for a reason ("" if nothing).

    Names an estimator that was invalid (``valid`` < 0.5) some of the time, after the first
    settling when ``after_settling`` and the run settled, else from its first innovation,
    and one whose NIS mean is outside its 95 % bounds (docs/verdicts.md), e.g. ``the
    estimator was invalid 23 % of the time after settling; NIS mean 31.8 against 3 (95 %
    bounds 2.94-3.06 over 5987 measurements)`` (with the seconds after "settling"), and one
    that never had an innovation (one measurement, then none).
    """
    est = ev.estimator
    if not est:
        return ""
    parts = []
    frac = est.get("invalid_fraction_after_settling")
    judged, invalid = est.get("judged_time"), est.get("invalid_time")
    if after_settling and frac is not None:
        if frac > 0.0:
            parts.append(f"the estimator was invalid {_percent(frac)} of the time after "
                         f"settling ({est['invalid_time_after_settling']:.4g} s of "
                         f"{est['time_after_settling']:.4g} s)")
    elif invalid is not None and invalid > 0.0 and judged:
        parts.append(f"the estimator was invalid {_percent(invalid / judged)} of the time "
                     f"({invalid:.4g} s of {judged:.4g} s from its first innovation)")
    elif invalid is not None and est.get("first_innovation_time") is None:
        # a valid output, and never a measurement to compare with a prediction: the whole
        # run was the initialisation's dead reckoning (one sample, then none)
        parts.append("the estimator had no innovation (no measurement after its first): "
                     "it only predicted")
    scale = est.get("r_scale_max")
    if scale is not None and scale > R_SCALE_NOTE:
        parts.append(f"{'' if parts else 'the estimator '}scaled its declared measurement "
                     f"noise by up to {scale:.3g} (its innovations were larger than it "
                     "expected: a noise declared too small, a latency not declared, or a "
                     "prediction worse than its covariance)")
    if est.get("nis_consistent") is False:
        lo, hi = est["nis_bounds"]
        who = "" if parts else "the estimator's "
        parts.append(f"{who}NIS mean {est['nis_mean']:.3g} against {est['nis_dof']} (95 % "
                     f"bounds {lo:.3g}-{hi:.3g} over {est['nis_count']} measurements)")
    return "; " + "; ".join(parts) if parts else ""


def decide(ev: Evidence, criteria: VerdictCriteria) -> Optional[Verdict]:
    """The verdict of a run from its evidence (rules and precedence: docs/verdicts.md).

    Returns
    -------
    Verdict or None
        None only when the tracking signals were not observed and no failure rule applies
        (nothing to judge).
    """
    failed = ev.status == "failed"
    if failed and ev.failure_kind == "singular":
        return Verdict("singular", ev.failure_time,
                       f"the run failed at {_s(ev.failure_time)}: {_failure(ev)}"
                       + _close_approach(ev, ev.failure_time))
    if ev.command_alarm is not None:
        t, name, value = ev.command_alarm
        what = ("became non-finite" if value != value or abs(value) == float("inf")
                else f"exceeded {criteria.diverged_command:g} in magnitude")
        return Verdict("diverged", t, f"{name} = {value:.4g} {what} at {_s(t)}"
                       + _close_approach(ev, t))
    if failed and ev.failure_kind == "non_finite":
        return Verdict("diverged", ev.failure_time,
                       f"the run failed with a non-finite value at {_s(ev.failure_time)}: "
                       f"{_failure(ev)}" + _close_approach(ev, ev.failure_time))
    if ev.collision_time is not None:
        return Verdict("collided", ev.collision_time,
                       _collision(ev) + estimator_note(ev, False))
    if ev.lost_time is not None:
        value, limit = distinct(ev.lost_value, ev.lost_range)
        return Verdict("lost", ev.lost_time,
                       f"range {value} m exceeded the lost range {limit} m at "
                       f"{_s(ev.lost_time)}" + estimator_note(ev, False))
    if ev.status == "interrupted":
        return Verdict("interrupted", ev.end_time, f"interrupted at {_s(ev.end_time)}")
    if failed and ev.failure_kind == "infrastructure":  # issue #31 row 14: not the controller
        t = ev.failure_time if ev.failure_time is not None else ev.end_time
        return Verdict("infrastructure", t, f"the run stopped at {_s(t)} for a reason outside "
                       f"the simulation (not judged): {ev.failure_message}")
    if failed:
        t = ev.failure_time if ev.failure_time is not None else ev.end_time
        return Verdict("not settled", t, f"the run failed at {_s(t)}: {_failure(ev)}")
    if not ev.judged:
        return None
    v = _settling(ev, criteria)
    if v.verdict == "tracked":
        return v
    return Verdict(v.verdict, v.time, v.reason + estimator_note(ev, True))


def _settling(ev: Evidence, criteria: VerdictCriteria) -> Verdict:
    """``tracked``, ``recovered`` or ``not settled``: a completed run, judged on its band."""
    first = ev.first_settling_time
    excursions = first is not None and ev.band_exits > 0
    limit, which = criteria.settle_within, "settle_within"
    if limit is None and ev.end_time is not None:
        limit, which = 0.5 * (ev.start_time + ev.end_time), "the middle of the run"
    if ev.settling_time is None:
        if not ev.ever_inside:
            return Verdict("not settled", None,
                           f"the errors never entered the band by {_s(ev.end_time)}")
        reason = (f"left the band at {_s(ev.last_exit_time)} and was outside at the end "
                  f"({_s(ev.end_time)})")
        if excursions:
            reason += f"; after settling at {_s(first)}: {_excursions(ev, criteria)}"
        return Verdict("not settled", ev.last_exit_time, reason)
    late = limit is not None and ev.settling_time > limit
    if not late:
        return Verdict("tracked", ev.settling_time,
                       f"settled at {_s(ev.settling_time)}, band held to {_s(ev.end_time)}")
    if not excursions:  # settled once, too late, and held
        t, lim = distinct(ev.settling_time, limit)
        return Verdict("not settled", ev.settling_time,
                       f"settled at {t} s, later than {which} = {lim} s")
    # settled first at `first`, left the band, and is inside again at the end
    first_late = first > limit
    recover = criteria.recover_within
    in_time = (recover is not None and ev.longest_recovery is not None
               and ev.longest_recovery <= recover)
    if not first_late and in_time:
        return Verdict("recovered", first,
                       f"settled at {_s(first)}, then {_excursions(ev, criteria)} "
                       f"(recover_within = {distinct(recover, ev.longest_recovery)[0]} s)")
    t, lim = distinct(ev.settling_time, limit)
    back = f"back in the band for good at {t} s, later than {which} = {lim} s"
    if first_late:
        f, lim = distinct(first, limit)
        return Verdict("not settled", ev.settling_time,
                       f"settled first at {f} s, later than {which} = {lim} s, then "
                       f"{_excursions(ev, criteria)}; {back}")
    why = ("no recover_within declared" if recover is None else
           f"longer than recover_within = {distinct(recover, ev.longest_recovery)[0]} s")
    return Verdict("not settled", ev.settling_time,
                   f"left the band {ev.band_exits} time{'s' * (ev.band_exits != 1)} after "
                   f"settling at {_s(first)}: {_excursions(ev, criteria, False)} ({why}); {back}")


def parse_verdict(raw: Any, ctx: TableContext) -> VerdictCriteria:
    """Check a scenario's optional ``[verdict]`` table (keys: the fields of VerdictCriteria).

    Raises
    ------
    ScenarioError
        At the key's file:line: not a table, an unknown key, a band that is not three positive
        numbers, a time or threshold that is not positive (``settle_within`` after start,
        ``settle_dwell`` 0 or positive).
    """
    if raw is None:
        return VerdictCriteria()
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"{ctx.at()}: verdict must be a table [verdict]")
    ctx.unknown(raw, set(VerdictCriteria.keys()))
    values: Dict[str, Any] = {}
    if "band" in raw:
        band = raw["band"]
        if not isinstance(band, list) or len(band) != 3:
            raise ScenarioError(f"{ctx.at('band')}: verdict.band = {band!r} must be a list of "
                                "three numbers [|delta - delta_0| m, |alpha| rad, |beta| rad]")
        nums = tuple(ctx.number(b, "band") for b in band)
        if not all(b > 0.0 for b in nums):
            raise ScenarioError(f"{ctx.at('band')}: verdict.band = {band!r}: each value must "
                                "be positive")
        values["band"] = nums
    if "settle_dwell" in raw:
        x = ctx.number(raw["settle_dwell"], "settle_dwell")
        if not x >= 0.0:
            raise ScenarioError(f"{ctx.at('settle_dwell')}: verdict.settle_dwell = "
                                f"{raw['settle_dwell']!r} s must be 0 or positive")
        values["settle_dwell"] = x
    for key in ("settle_within", "lost_range", "diverged_command", "recover_within",
                "safety_radius"):
        if key in raw:
            x = ctx.number(raw[key], key)
            unit = VerdictCriteria.__dataclass_fields__[key].metadata["unit"]
            if key == "settle_within" and not x > ctx.start:
                raise ScenarioError(f"{ctx.at(key)}: verdict.{key} = {raw[key]!r} s must be "
                                    f"after start = {ctx.start!r} s")
            if not x > 0.0:
                raise ScenarioError(f"{ctx.at(key)}: verdict.{key} = {raw[key]!r} {unit} must "
                                    "be positive")
            values[key] = x
    return VerdictCriteria(**values)
