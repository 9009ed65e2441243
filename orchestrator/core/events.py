"""Scenario events: timed changes of parameters and inputs during a run (issue #19).

A scenario's ``[[events]]`` (the actions of libcosim's scenario files)::

    [[events]]
    time = 120.0                    # s: a communication point, start < time < stop
    variable = "plant.tau_u_max"    # instance.variable: a tunable parameter or an input
    action = "override"             # "override" (set), "bias" (add), "hold" (keep), "reset"
    value = 50.0                    # override/bias: the value (a number, or true/false)
    duration = 30.0                 # optional, s: then reset (if before the stop)
    name = "thruster at half"       # optional label (summary, console, figures)

Semantics (as libcosim's modifiers, with windows that stack): an ``override`` makes a variable
``value``; a ``bias`` makes it the unmodified value plus ``value`` (for a parameter the
unmodified value is the scenario's, or the FMU's start value; for a connected input the value
its source gives at each step; for an unconnected input its start value); a ``hold`` keeps
the value the variable has at the event's time, as an override of that value (a parameter's
value in force; an unconnected input's last value; a connected input's value at t_k, its
source's output at t_k through the unit conversion and any modification in force: what a
Jacobi step from t_k would set). Each variable has a stack of modifications: an override, a
bias or a hold is pushed and is in force from its time; the end of an entry's ``duration``
removes that entry only, and the variable then has the latest modification still in force
(an earlier override's value, or the value an earlier hold read at its own time, if its
window is still open; else its unmodified value); a written ``reset`` removes every
modification of the variable. So an override from 7 s for 5 s inside another from 5 s for
5 s holds to 12 s, and the first one's end at 10 s changes nothing. Two written events on one
variable at one instant are refused (which one was meant?), as are two events with the same
name; an event's default name is its action, variable and file line. An event at t_k acts
on the step from t_k: the master applies it between two steps, before the inputs of the step
from t_k are set; the outputs at t_k were computed before it. A parameter changed during the
run must be ``variability="tunable"`` in its FMU's modelDescription (this project's FMUs keep
their state and rebuild what they make of the parameter: fmus/slave_base.py ``_retune``).

Everything follows from the event list: :class:`EventSchedule` computes, for every point, the
value each modified variable has, so a run resumed from a state file (``--from-state``) knows
which modifications are active without having saved them (only the values the holds read are
saved, :mod:`orchestrator.core.state`), and an exporter can write the same events for another
master.

Roles: this module parses and schedules (the algorithm's side); the checks against the FMUs
are :func:`orchestrator.core.system.check_events`; the recovery after each event is measured by
:class:`orchestrator.auv.kpis.EventRecovery` (the metrics' side).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

__all__ = ["ACTIONS", "Event", "EventSchedule", "Modification", "event_lines", "parse_events"]

ACTIONS = ("override", "bias", "hold", "reset")
KEYS = {"time", "variable", "action", "value", "duration", "name"}
POINT_TOLERANCE = 1e-6  # of a step: how far a time may be from a communication point
_VARIABLE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)\.([\w.\[\]]+)\Z")


@dataclass(frozen=True)
class Event:
    """One timed action of a scenario (a ``duration`` is expanded into its own reset).

    Attributes
    ----------
    time : float
        Communication point [s].
    k : int
        Its step count (time = start + k step).
    instance, variable : str
        What it changes.
    action : str
        ``override``, ``bias``, ``hold`` or ``reset``.
    value : float, int, bool or None
        The override or bias value (None for a hold and a reset).
    name : str
        Label (default: ``"<action> <instance>.<variable>"``).
    line : int
        Line of its ``[[events]]`` table in the scenario file (0 if unknown).
    index : int
        Which ``[[events]]`` entry (0-based) it comes from.
    automatic : bool
        A reset made from an entry's ``duration``.
    """

    time: float
    k: int
    instance: str
    variable: str
    action: str
    value: Any
    name: str
    line: int = 0
    index: int = 0
    automatic: bool = False

    @property
    def target(self) -> str:
        """``instance.variable``."""
        return f"{self.instance}.{self.variable}"

    def to_dict(self) -> Dict[str, Any]:
        """Plain data (summary.json, the scenario's identity, exports)."""
        return {"name": self.name, "time": self.time, "variable": self.target,
                "action": self.action, "value": self.value, "automatic": self.automatic}


def event_lines(text: str) -> List[Tuple[int, Dict[str, int]]]:
    """For each ``[[events]]`` table of ``text``: its header line and its keys' lines."""
    out: List[Tuple[int, Dict[str, int]]] = []
    current: Optional[Dict[str, int]] = None
    for i, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if s.startswith("["):
            if s.replace(" ", "").startswith("[[events]]"):
                current = {}
                out.append((i, current))
            else:
                current = None
            continue
        if current is not None and "=" in s and not s.startswith("#"):
            current.setdefault(s.split("=", 1)[0].strip(), i)
    return out


def parse_events(raw: Any, *, file: str, text: str, start: float, stop: float, step: float,
                 instances: Sequence[str], error: type) -> List[Event]:
    """Check a scenario's ``events`` and expand them into a time-ordered list.

    Parameters
    ----------
    raw : list of mappings
        The parsed ``[[events]]`` tables.
    file, text : str
        The scenario file's name and text (for ``file:line`` in the messages).
    start, stop, step : float
        The run's times [s].
    instances : sequence of str
        The instance names.
    error : type
        The exception to raise (the scenario's error type).

    Returns
    -------
    list of Event
        Ordered by time, then by their order in the file (an entry's automatic reset at its
        end time after the events written for that time).

    Raises
    ------
    error
        One line naming the file and line: an unknown key, an unknown instance, an action that
        is not one of :data:`ACTIONS`, a time that is not a communication point strictly
        between start and stop, a missing or superfluous value, a bad duration, two written
        events on one variable at one instant, two events with one name.
    """
    if not isinstance(raw, list) or not all(isinstance(e, Mapping) for e in raw):
        raise error(f"{file}: events must be [[events]] tables")
    lines = event_lines(text)
    out: List[Tuple[float, int, int, Event]] = []
    for i, entry in enumerate(raw):
        header, keys = lines[i] if i < len(lines) else (0, {})

        def at(key: str = "", header: int = header, keys: Dict[str, int] = keys) -> str:
            line = keys.get(key, header)
            return f"{file}:{line}" if line else file

        unknown = sorted(set(entry) - KEYS)
        if unknown:
            raise error(f"{at(unknown[0])}: event {i + 1}: unknown key {unknown[0]!r}; "
                        f"expected {', '.join(sorted(KEYS))}")
        for key in ("time", "variable", "action"):
            if key not in entry:
                raise error(f"{at()}: event {i + 1}: needs {key}")
        variable = entry["variable"]
        m = _VARIABLE.match(variable) if isinstance(variable, str) else None
        if m is None:
            raise error(f"{at('variable')}: event {i + 1}: variable = {variable!r} must be "
                        "\"instance.variable\"")
        if m.group(1) not in instances:
            raise error(f"{at('variable')}: event {i + 1}: unknown instance {m.group(1)!r}; "
                        f"instances are {', '.join(instances)}")
        action = entry["action"]
        if action not in ACTIONS:
            raise error(f"{at('action')}: event {i + 1}: action = {action!r}; expected one of "
                        f"{', '.join(ACTIONS)}")
        k = _point(entry["time"], start, stop, step, f"{at('time')}: event {i + 1}: time",
                   error)
        value = entry.get("value")
        if action in ("reset", "hold"):
            if "value" in entry:
                raise error(f"{at('value')}: event {i + 1}: a {action} takes no value"
                            + (" (it keeps the value the variable has at its time)"
                               if action == "hold" else ""))
        else:
            if "value" not in entry:
                raise error(f"{at()}: event {i + 1}: an {action} needs a value")
            if isinstance(value, bool) and action == "bias":
                raise error(f"{at('value')}: event {i + 1}: a bias of a Boolean is not "
                            "defined; use an override")
            if not isinstance(value, (bool, int, float)) or (
                    isinstance(value, float) and not math.isfinite(value)):
                raise error(f"{at('value')}: event {i + 1}: value = {value!r} must be a "
                            "finite number or true/false")
        default = f"{action} {variable} (line {header})" if header else \
            f"{action} {variable} (event {i + 1})"
        name = entry.get("name", default)
        if not isinstance(name, str) or not name or len(name) > 100 or "\n" in name:
            raise error(f"{at('name')}: event {i + 1}: name = {name!r} must be one line of at "
                        "most 100 characters")
        ev = Event(start + k * step, k, m.group(1), m.group(2), action, value, name,
                   header, i)
        out.append((ev.time, 0, i, ev))
        if "duration" in entry:
            duration = entry["duration"]
            if action == "reset":
                raise error(f"{at('duration')}: event {i + 1}: a reset has no duration")
            if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not (
                    math.isfinite(duration) and duration > 0.0):
                raise error(f"{at('duration')}: event {i + 1}: duration = {duration!r} s must "
                            "be a positive number")
            end = ev.time + duration
            if end < stop:  # restored before the stop; else it lasts to the end
                k_end = _point(end, start, stop, step, f"{at('duration')}: event {i + 1}: "
                               f"its end (time + duration = {end!r} s)", error)
                out.append((start + k_end * step, 1, i, Event(
                    start + k_end * step, k_end, ev.instance, ev.variable, "reset", None,
                    f"end of {name}", header, i, True)))
    out.sort(key=lambda item: item[:3])
    events = [item[3] for item in out]
    _check_unique(events, file, error)
    return events


def _check_unique(events: Sequence[Event], file: str, error: type) -> None:
    """Refuse two written events on one variable at one instant, and two events of one name."""
    def at(ev: Event) -> str:
        return f"{file}:{ev.line}" if ev.line else file

    written: Dict[Tuple[int, str], Event] = {}
    names: Dict[str, Event] = {}
    for ev in sorted(events, key=lambda e: (e.index, e.automatic)):
        if not ev.automatic:
            other = written.setdefault((ev.k, ev.target), ev)
            if other is not ev:
                raise error(f"{at(ev)}: event {ev.index + 1}: {ev.target} has another event at "
                            f"t = {ev.time:g} s (event {other.index + 1}, {at(other)}); one "
                            "variable takes one written event per instant")
        other = names.setdefault(ev.name, ev)
        if other is not ev:
            raise error(f"{at(ev)}: event {ev.index + 1}: name {ev.name!r} is also event "
                        f"{other.index + 1}'s ({at(other)}); each event needs its own name "
                        "(the summary, the report and the figures tell them apart by it)")


def _point(t: Any, start: float, stop: float, step: float, what: str, error: type) -> int:
    """The step count of the communication point ``t``, strictly between start and stop."""
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
        raise error(f"{what} = {t!r} must be a finite number of seconds")
    k = round((t - start) / step)
    if abs(start + k * step - t) > POINT_TOLERANCE * step:
        lo = math.floor((t - start) / step)
        raise error(f"{what} = {t!r} s is not a communication point (start {start!r} s, step "
                    f"{step!r} s; the nearest are {start + lo * step:.12g} s and "
                    f"{start + (lo + 1) * step:.12g} s)")
    if not start < start + k * step < stop:
        raise error(f"{what} = {t!r} s must be after the start ({start!r} s) and before the "
                    f"stop ({stop!r} s)")
    return int(k)


@dataclass(frozen=True)
class Modification:
    """The state of one variable after an event.

    ``kind`` None (unmodified), ``override`` (``value``), ``bias`` (the unmodified value +
    ``value``) or ``hold`` (the value the variable had at the time of the ``[[events]]``
    entry ``entry``: known only during a run, which resolves it into an override with
    :meth:`held`).
    """

    kind: Optional[str]
    value: Any = None
    entry: int = -1

    def apply(self, unmodified: Any) -> Any:
        """The variable's value given its unmodified one (a hold must be resolved first)."""
        if self.kind == "override":
            return self.value
        if self.kind == "bias":
            return unmodified + self.value
        if self.kind == "hold":
            raise ValueError(f"the hold of event {self.entry + 1} has no value before the "
                             "run reads it (Modification.held)")
        return unmodified

    def held(self, held: Mapping[int, Any]) -> Modification:
        """The same modification with a hold resolved: an override of the value it keeps.

        Parameters
        ----------
        held : mapping of int to value
            The value each hold read at its time, by its entry (the master's ``held``).
        """
        if self.kind != "hold":
            return self
        return Modification("override", held[self.entry])


class EventSchedule:
    """The events of a run as changes per point (see the module notes).

    Parameters
    ----------
    events : sequence of Event
        Time-ordered (:func:`parse_events`).
    """

    def __init__(self, events: Sequence[Event]) -> None:
        self.events = list(events)
        self._mods = self._stacked(self.events)
        self._at: Dict[int, List[Tuple[Event, Modification]]] = {}
        for ev, mod in zip(self.events, self._mods):
            self._at.setdefault(ev.k, []).append((ev, mod))
        self.points = sorted(self._at)

    @staticmethod
    def _stacked(events: Sequence[Event]) -> List[Modification]:
        """The modification in force after each event, by the stacking rule (module notes)."""
        stacks: Dict[str, List[Tuple[int, Modification]]] = {}
        out = []
        for ev in events:
            stack = stacks.setdefault(ev.target, [])
            if ev.automatic:        # the end of entry ev.index: that entry only
                stack[:] = [item for item in stack if item[0] != ev.index]
            elif ev.action == "reset":
                stack.clear()
            else:
                stack.append((ev.index, Modification(
                    ev.action, ev.value, ev.index if ev.action == "hold" else -1)))
            out.append(stack[-1][1] if stack else Modification(None))
        return out

    def __bool__(self) -> bool:
        return bool(self.events)

    def at(self, k: int) -> List[Tuple[Event, Modification]]:
        """The events of point ``k`` with the modification each leaves (in order)."""
        return self._at.get(k, [])

    def active_before(self, k: int) -> Dict[str, Modification]:
        """Each variable's modification after every event before point ``k``.

        For a run resumed at ``k``: what is active when it starts.
        """
        out: Dict[str, Modification] = {}
        for ev, mod in zip(self.events, self._mods):
            if ev.k >= k:
                break
            out[ev.target] = mod
        return out

    def judged(self) -> List[bool]:
        """For each event, whether the window from it to the next event is judged.

        A window is not judged while a fault is still on at its end: an entry with a
        ``duration`` (one that ends before the stop) that began at or before the window and
        ends at or after its end. The window after the last such end is judged.
        """
        faults = [(a.k, b.k) for a, b in self._fault_events()]
        out: List[bool] = []
        for i, ev in enumerate(self.events):
            k_next = self.events[i + 1].k if i + 1 < len(self.events) else None
            on = k_next is not None and any(a <= ev.k and b >= k_next for a, b in faults)
            out.append(not on)
        return out

    def fault_windows(self) -> List[Tuple[float, float]]:
        """(start, end) [s] of each entry with a ``duration`` that ends before the stop."""
        return [(a.time, b.time) for a, b in self._fault_events()]

    def _fault_events(self) -> List[Tuple[Event, Event]]:
        """(its event, its end) of each entry with a ``duration`` that ends before the stop."""
        starts = {ev.index: ev for ev in self.events if not ev.automatic}
        return [(starts[ev.index], ev) for ev in self.events if ev.automatic]

    def modification(self, i: int) -> Modification:
        """The modification in force after event ``i`` (of :attr:`events`)."""
        return self._mods[i]

    def values(self, target: str, unmodified: Any) -> List[Tuple[int, Any]]:
        """``(k, value)`` of ``target`` after each of its events.

        Given its unmodified value: a parameter's timeline (each must be a value the FMU
        accepts), or an unconnected input's. A hold keeps the value in force before it (these
        variables change only through the events; a connected input's hold is known only
        during the run).
        """
        held: Dict[int, Any] = {}
        value = unmodified
        out = []
        for ev, mod in zip(self.events, self._mods):
            if ev.target != target:
                continue
            if ev.action == "hold" and not ev.automatic:
                held[ev.index] = value
            value = mod.held(held).apply(unmodified)
            out.append((ev.k, value))
        return out

    def next_point(self, k: int) -> Optional[int]:
        """The first point with events at or after ``k`` (None: no more)."""
        for p in self.points:
            if p >= k:
                return p
        return None
