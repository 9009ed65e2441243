"""The tracking observer: KPIs and the verdict of a run, streamed at every communication point.

:class:`MetricsObserver` reads the sensor's noise-free tracking variables and the
controller's commands through the run's role map (:mod:`orchestrator.auv.roles`), and, when
the scenario has an estimator role, the estimator's estimates and diagnostics (``delta``,
``alpha``, ``beta``, ``valid``, ``nis``, ``n_restarts``, ``r_scale`` when it has them) and the
sensor's ``sample_fresh``; it feeds the streaming KPIs (:mod:`orchestrator.auv.kpis`) and the
recovery after scenario events, and turns what the run showed into the verdict
(:mod:`orchestrator.auv.verdict`). Memory is bounded independently of the run's length; its
state is plain data (``--save-state``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

from components.variables import FAILURE_CATEGORIES
from orchestrator.auv.kpis import (
    EventRecovery,
    SettledWindow,
    TrackingAccumulator,
    wrap_angle,
)
from orchestrator.auv.roles import Roles, resolve_roles, roles_of_system
from orchestrator.auv.verdict import Evidence, VerdictCriteria, decide
from orchestrator.core.events import EventSchedule
from orchestrator.core.master import Master, MasterError
from orchestrator.core.observer import Observer, SavedPoint, reader_of
from orchestrator.core.system import System

__all__ = ["MetricsObserver", "delta_0_of", "extremes", "failure_kind_of", "parameter_value"]

TRUE_ERRORS = ("delta_true", "alpha_true", "beta_true")  # the target sensor's, noise-free (4)
COMMANDS = ("tau_u", "tau_q", "tau_r")                   # the controller's outputs (47)
DEMANDS = ("tau_u_demand", "tau_q_demand", "tau_r_demand")  # the robust mode's, unsaturated
LIMITS = ("tau_u_max", "tau_q_max", "tau_r_max")  # controller (else plant) parameters
DELTA_0_DEFAULT = 4.0  # m: the paper's stand-off range, when no instance declares delta_0
ESTIMATES = ("delta", "alpha", "beta")          # the estimator's, at each point (E8)
ESTIMATOR_DIAGNOSTICS = ("valid", "nis", "n_restarts", "r_scale")  # used when it has them
log = logging.getLogger(__name__)


def extremes(roles: Roles) -> Tuple[str, ...]:
    """The controller's commands and demands whose per-row extremes the recorder keeps."""
    return tuple(roles.column("controller", n) for n in COMMANDS + DEMANDS)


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


KIND_OF_CATEGORY = {c: k for k, c in FAILURE_CATEGORIES.items()}  # FMI log category -> kind


def failure_kind_of(error: MasterError) -> str:
    """The kind of a failed FMI call: from the FMI log category of the FMU's message.

    This project's FMUs log a failure with the category of its kind
    (:data:`components.variables.FAILURE_CATEGORIES`: ``logSingular`` -> ``singular``,
    ``logNonFinite`` -> ``non_finite``); any other FMU's failure, or a message in a status
    category, is ``error``. Never read from the message's text.
    """
    return KIND_OF_CATEGORY.get(error.fmu_category, "error")


def delta_0_of(scenario: Any, system: Any = None, roles: Optional[Roles] = None) -> float:
    """The stand-off range [m] the run is judged against: the controller's own (issue #21).

    The controller role's ``delta_0``: the scenario's value, else, with a loaded ``system``,
    the start value its FMU declares (a controller holding 6 m by default is judged against
    6 m, not 4 m). A controller without one: the first instance that has it; else
    :data:`DELTA_0_DEFAULT`.
    """
    if roles is None:
        roles = roles_of_system(system) if system is not None else resolve_roles(scenario)
    names = [roles.controller] if roles.controller else []
    names += [n for n in scenario.instances if n not in names]
    for name in names:
        spec = scenario.instances.get(name)
        if spec is not None and "delta_0" in spec.parameters:
            return float(spec.parameters["delta_0"])
        value = parameter_value(system, name, "delta_0") if system is not None else None
        if value is not None:
            return value
    return DELTA_0_DEFAULT


Binding = Callable[[Callable[[str], float], Mapping[int, Any]], bool]


def binding_tests(system: System, schedule: EventSchedule) -> List[Optional[Binding]]:
    """Per event: a test of whether its modification binds at a point, or None (issue #30).

    Given the master's ``value`` (``instance.variable`` -> its value at the point) and
    ``held`` (the values the holds read, :attr:`Master.held`):

    * ``<i>.<x>_max`` of an instance with a connected input ``<x>`` (the plant's
      ``tau_u_max``): bound while the command |source of x| exceeds the limit in force
      (a limit of 0 is none: never bound);
    * a connected input: bound while the value applied differs from the source's (an
      override equal to the command, or a zero bias, does not bind; a hold binds once the
      source has moved from the value it keeps);
    * ``<i>.stuck_<x>`` set true (the plant's stuck actuators): bound while the command
      (the source of ``tau_<x>``, or of ``<x>_c``) differs from what the actuator delivers
      (``tau_<x>_act``, or ``<x>``);
    * anything else (the end of a window, a reset, a current, a sensor's noise): None.
    """
    from orchestrator.core.system import unmodified_value

    scenario = system.scenario
    sources = {(c.dst, c.dst_var): f"{c.src}.{c.src_var}" for c in scenario.connections}
    out: List[Optional[Binding]] = []
    for i, ev in enumerate(schedule.events):
        mod = schedule.modification(i)
        inst = system.instances.get(ev.instance)
        test = None
        if not ev.automatic and ev.action != "reset" and mod.kind is not None and inst:
            v = inst.variables.get(ev.variable)
            name = ev.variable[:-len("_max")] if ev.variable.endswith("_max") else None
            if v is not None and v.causality == "parameter" and name and \
                    (ev.instance, name) in sources:
                limit = float(mod.apply(unmodified_value(scenario, inst, ev.variable)))
                col = sources[(ev.instance, name)]
                test = _limit_test(col, limit)
            elif v is not None and v.causality == "input" and (ev.instance, ev.variable) in \
                    sources:
                test = _input_test(sources[(ev.instance, ev.variable)], mod)
            elif v is not None and v.type == "Boolean" and ev.variable.startswith("stuck_") \
                    and mod.value is True:   # a stuck actuator (the plant's stuck_u, ...)
                x = ev.variable[len("stuck_"):]
                # the WL-4's tau_x -> tau_x_act, the REMUS's x_c -> x (delta_r_c -> delta_r)
                for command, state in ((f"tau_{x}", f"tau_{x}_act"), (f"{x}_c", x)):
                    if (ev.instance, command) in sources and state in inst.variables:
                        test = _stuck_test(sources[(ev.instance, command)],
                                           f"{ev.instance}.{state}")
                        break
        out.append(test)
    return out


def _limit_test(col: str, limit: float) -> Binding:
    return lambda value, held: limit > 0.0 and abs(value(col)) > limit


def _input_test(col: str, mod: Any) -> Binding:
    def test(value: Callable[[str], float], held: Mapping[int, Any]) -> bool:
        if mod.kind == "hold" and mod.entry not in held:
            return False  # the hold's own point (before it acts): it keeps the source's value
        return mod.held(held).apply(value(col)) != value(col)
    return test


def _stuck_test(command: str, delivered: str) -> Binding:
    return lambda value, held: value(command) != value(delivered)


def _is_time(name: str) -> bool:
    return name == "time" or name.startswith("t_") or name.endswith("_time")


def _time_problem(value: Any, where: str, depth: int) -> str:
    """Why a restored KPI object holds a time that is not None nor a finite float, or "".

    The times are the attributes ``time``, ``t_*`` and ``*_time`` (and the lists ``times``,
    ``t_end``, ``entry`` of :class:`EventRecovery`), through the objects of the tree.
    """
    if depth > 20 or value is None or type(value) in (bool, int, float, str):
        return ""
    if isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            problem = _time_problem(item, f"{where}[{i}]", depth + 1)
            if problem:
                return problem
        return ""
    names = getattr(type(value), "__slots__", ()) or ()
    attrs = {n: getattr(value, n) for n in names if hasattr(value, n)}
    attrs.update(getattr(value, "__dict__", {}))
    for name, item in attrs.items():
        times = ([item] if _is_time(name) and not isinstance(item, (list, tuple)) else
                 list(item) if isinstance(item, (list, tuple))
                 and (_is_time(name) or name in ("times", "entry")) else None)
        if times is not None:
            for x in times:
                if x is not None and (type(x) is not float or not math.isfinite(x)):
                    return (f"{where}.{name}: expected a finite time (a float) or None, "
                            f"found {x!r}")
        else:
            problem = _time_problem(item, f"{where}.{name}", depth + 1)
            if problem:
                return problem
    return ""


class MetricsObserver(Observer):
    """Tracking metrics and verdict of the paper's case, streamed at every communication point.

    The signals are the noise-free tracking variables of the target role's sensor
    (``delta_true``, ``alpha_true``, ``beta_true``), the controller role's commands
    ``tau_*`` and, when the controller has them, its unsaturated demands ``tau_*_demand``;
    the instances come from the role map, so renaming an instance changes nothing. Memory is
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
    roles : Roles, optional
        Who plays target and controller (default: today's names, ``target``, ``controller``;
        :func:`orchestrator.auv.roles.roles_of_system` gives a system's).
    """

    def __init__(self, delta_0: float = DELTA_0_DEFAULT,
                 criteria: Optional[VerdictCriteria] = None, after: float = 60.0,
                 band: Optional[Sequence[float]] = None, roles: Optional[Roles] = None
                 ) -> None:
        criteria = criteria or VerdictCriteria()
        if band is not None:
            criteria = replace(criteria, band=tuple(band))
        self.delta_0 = delta_0
        self.roles = roles or Roles()
        self.signals = tuple(self.roles.column("target", n) for n in TRUE_ERRORS)
        self.controls = tuple(self.roles.column("controller", n) for n in COMMANDS)
        self.demand_columns = tuple(self.roles.column("controller", n) for n in DEMANDS)
        self.estimate_columns = tuple(self.roles.column("estimator", n) for n in ESTIMATES)
        self.diagnostic_columns = tuple(self.roles.column("estimator", n)
                                        for n in ESTIMATOR_DIAGNOSTICS)
        self.fresh_column = self.roles.column("target", "sample_fresh")
        #: the plant's roll angle, when it has one (a 6-DOF plant: Remus100Plant) [rad]
        self.phi_column = self.roles.column("plant", "phi")
        #: what the plant's actuators deliver (a stuck actuator's binding, issue #30): the
        #: WL-4's forces, the REMUS's fin angles and propeller speed
        self.delivered_columns = tuple(self.roles.column("plant", n) for n in (
            "tau_u_act", "tau_q_act", "tau_r_act", "delta_r", "delta_s", "n"))
        self.phi: Optional[str] = None
        self.max_abs_phi: Optional[float] = None
        self.with_estimator = False
        self.diagnostics: Tuple[Optional[str], ...] = (None, None, None, None)
        self.fresh: Optional[str] = None
        self.nis_last: Optional[float] = None
        self.criteria = criteria
        self.band = tuple(criteria.band)
        self.after = after
        self.enabled = False
        self.demands: Tuple[str, ...] = ()
        self.limits: Tuple[Optional[float], ...] = (None, None, None)
        self.kpis = TrackingAccumulator(self.band, after)
        self.recovery: Optional[EventRecovery] = None  # with scenario events (issue #19)
        self.binding: List[Optional[Binding]] = []
        self.lost_range: Optional[float] = None
        self.t_last: Optional[float] = None
        self.t_first: Optional[float] = None
        self.status = "not started"
        self.error: Optional[BaseException] = None
        #: (master, reader of the signals, the commands and the demands), made at the first
        #: point a master is seen (not state)
        self._read: Optional[Tuple[Any, Any]] = None

    def columns_every_step(self) -> Sequence[str]:
        base = self.signals + self.controls + self.demand_columns + (self.phi_column,) \
            + self.delivered_columns
        if self.roles.estimator is None:
            return base
        return base + self.estimate_columns + self.diagnostic_columns + (self.fresh_column,)

    def start(self, system: System, columns: Sequence[str]) -> None:
        present = set(columns)
        self.enabled = all(c in present for c in self.signals + self.controls)
        self.demands = tuple(c for c in self.demand_columns if c in present)
        # the limits known to the controller, else the plant's (a controller without them)
        ctrl, plant = self.roles.controller or "", self.roles.plant or ""
        self.limits = tuple(parameter_value(system, ctrl, p) or parameter_value(system, plant, p)
                            for p in LIMITS)
        names = tuple(c.split(".", 1)[1][:-len("_demand")] for c in self.demands)
        self.with_estimator = (self.roles.estimator is not None
                               and all(c in present for c in self.estimate_columns))
        self.diagnostics = tuple(c if c in present else None for c in self.diagnostic_columns)
        self.fresh = self.fresh_column if self.fresh_column in present else None
        self.phi = self.phi_column if self.phi_column in present else None
        self.max_abs_phi = None
        self.nis_last = None
        events = getattr(getattr(system, "scenario", None), "events", None) or ()
        schedule = EventSchedule(events)
        # a fault's own duration never counts against recover_within (issue #30): recoveries
        # are counted from its end (kpis.recovery_time)
        self.faults = schedule.fault_windows()
        self.kpis = TrackingAccumulator(self.band, self.after, self.limits,
                                        self.criteria.diverged_command, names,
                                        dwell=self.criteria.settle_dwell,
                                        estimator=self.with_estimator,
                                        safety_radius=self.criteria.safety_radius_for(
                                            self.delta_0), faults=self.faults)
        # a window that ends while a fault (an entry with a duration) is still on is not
        # judged; the window after the last fault's end is (EventSchedule.judged)
        judged = schedule.judged() if events else []
        self.recovery = (EventRecovery(self.band, [
            (e.time, e.name, j) for e, j in zip(events, judged)], self.faults,
            self.criteria.recover_within) if events else None)
        self.binding = binding_tests(system, schedule) if events else []
        self.lost_range = None
        self.t_last = None
        self.t_first = None
        self._read = None

    def observe(self, k: int, t: float, master: Master) -> None:
        self.t_last = t
        if self.t_first is None:
            self.t_first = t
        if not self.enabled:
            return
        value = master.value
        read = self._read
        if read is None or read[0] is not master:  # the master's reader, made once
            read = self._read = (master, reader_of(
                master, self.signals + self.controls + self.demands))
        values = read[1]()  # delta, alpha, beta, the three commands, the demands
        d = values[0]
        if self.lost_range is None:  # first point: the default lost range needs delta(t0)
            self.lost_range = self.criteria.lost_range_for(self.delta_0, d)
            self.kpis.range_alarm = self.lost_range
        alpha, beta = values[1], values[2]
        errors = (d - self.delta_0, alpha, beta)
        estimate = self._estimate(value, d, alpha, beta) if self.with_estimator else None
        if self.phi is not None:
            phi = abs(value(self.phi))
            if self.max_abs_phi is None or phi > self.max_abs_phi or phi != phi:
                self.max_abs_phi = phi
        self.kpis.update(t, errors, values[3:6], values[6:], d, estimate)
        if self.recovery is not None:
            rec = self.recovery
            rec.update(t, errors)
            if 0 <= rec.current < len(self.binding) and self.binding[rec.current] is not None:
                rec.note_binding(self.binding[rec.current](value, getattr(master, "held", {})))

    def _estimate(self, value: Any, delta: float, alpha: float, beta: float
                  ) -> Tuple[Any, ...]:
        """The estimation errors and diagnostics of this point (for the accumulator)."""
        e = self.estimate_columns
        col_valid, col_nis, col_restarts, col_scale = self.diagnostics
        nis: Optional[float] = None
        if col_nis is not None:
            x = value(col_nis)
            if self.fresh is not None:  # a measurement processed at this point
                nis = x if value(self.fresh) >= 0.5 else None
            elif x != self.nis_last:    # no sensor flag: the held NIS changed
                nis = x
            self.nis_last = x
        return (value(e[0]) - delta, wrap_angle(value(e[1]) - alpha),
                wrap_angle(value(e[2]) - beta),
                None if col_valid is None else value(col_valid) >= 0.5, nis,
                None if col_restarts is None else value(col_restarts),
                None if col_scale is None else value(col_scale))

    def finish(self, status: str, error: Optional[BaseException]) -> None:
        self.status, self.error = status, error
        self._read = None  # the run's master is not kept

    _STATE = ("kpis", "lost_range", "t_first", "t_last", "recovery", "nis_last", "max_abs_phi")
    _STATE_PACKAGES = ("orchestrator.auv.kpis",)
    # ErrorStats attributes added with the excursion metrics (absent from older state files)
    _ERROR_STATE = ("first_entry_time", "band_exits", "time_out_closed", "longest_recovery",
                    "worst_excursion")
    # entries added later: an older state file without them is accepted (issue #28; the
    # accumulator's own additions: TrackingAccumulator.upgrade)
    _OPTIONAL_STATE = {"recovery": None, "nis_last": None, "max_abs_phi": None}

    def state(self) -> Optional[Any]:
        """The running KPIs and evidence (``--save-state``): a plain-data tree."""
        from components import state as snap

        return snap.snapshot({name: getattr(self, name) for name in self._STATE},
                             self._STATE_PACKAGES)

    @classmethod
    def state_problem(cls, state: Any, point: SavedPoint) -> str:
        """Why ``state`` is not the metrics' state at ``point``, from the file alone, or "".

        A tree of the allowed classes (:mod:`components.state`) holding exactly the entries
        of :attr:`_STATE` (the optional ones may be missing: older files), the accumulator a
        :class:`TrackingAccumulator`, and every time in it finite (see :meth:`_times_problem`).
        """
        values, problem = cls._decoded(state)
        return problem or cls._times_problem(values, point.scenario.start, point.k, point.t)

    @classmethod
    def _decoded(cls, state: Any) -> Tuple[Any, str]:
        """The restored tree of a saved state, with the optional entries defaulted, or why not."""
        from components import state as snap

        try:
            values = snap.restore(state, cls._STATE_PACKAGES)
        except snap.StateError as exc:
            return None, str(exc)
        if isinstance(values, dict):  # saved with no events, or before an entry existed
            for name, default in cls._OPTIONAL_STATE.items():
                values.setdefault(name, default)
        if not isinstance(values, dict) or set(values) != set(cls._STATE):
            # (keys of any type: a crafted tree may hold an integer key)
            got = sorted(values, key=repr) if isinstance(values, dict) else \
                type(values).__name__
            return None, f"expected the entries {', '.join(cls._STATE)}, found {got}"
        if not isinstance(values["kpis"], TrackingAccumulator):
            return None, (f"kpis: expected a TrackingAccumulator, found "
                          f"{type(values['kpis']).__name__}")
        if not all(hasattr(values["kpis"].errors, name) for name in cls._ERROR_STATE):
            return None, ("it has no excursion counts (saved by an older auv-cosim): save the "
                          "state again")
        return values, ""

    @staticmethod
    def _times_problem(values: Dict[str, Any], t0: float, k: int, t: float) -> str:
        """Why the times of restored ``values`` are not those of a run at point k, or "".

        NaN is never a time: every time and duration in the tree (an attribute ``t_*``,
        ``*_time``, ``time``, and the lists ``times``, ``t_end``, ``entry``) is None or a
        finite float; the metrics saw the point last (``t_last`` is ``t``) and first at or
        after t0.
        """
        if type(values["t_last"]) is not float or values["t_last"] != t:
            return f"t_last: expected the saved point's time {t!r} s, found {values['t_last']!r}"
        t_first = values["t_first"]
        if type(t_first) is not float or not t0 <= t_first <= t:
            return (f"t_first: expected a time from t0 = {t0!r} s to {t!r} s, found "
                    f"{t_first!r}")
        for name in ("lost_range", "nis_last", "max_abs_phi"):
            if values[name] is not None and type(values[name]) is not float:
                return f"{name}: expected a float or None, found {values[name]!r}"
        return _time_problem(values["kpis"], "kpis", 0) or (
            _time_problem(values["recovery"], "recovery", 0) if values["recovery"] else "")

    def _restored(self, state: Any, t: float) -> Tuple[Any, str, List[str]]:
        """The saved values as :meth:`resume` sets them, why they cannot be, and warnings."""
        values, problem = self._decoded(state)
        if problem:
            return None, problem, []
        if (values["recovery"] is None) != (self.recovery is None) or (
                values["recovery"] is not None
                and not isinstance(values["recovery"], EventRecovery)):
            return None, ("recovery: expected " + ("the events' recovery" if self.recovery
                                                   is not None else "None (no events)")
                          + f", found {type(values['recovery']).__name__}"), []
        warnings = []
        kpis = values["kpis"]
        missing = kpis.upgrade(self.criteria.settle_dwell, self.with_estimator,
                               self.criteria.safety_radius_for(self.delta_0))
        if missing:
            warnings.append(f"the metrics' saved state has no {', '.join(missing)} (saved by "
                            f"an older auv-cosim): those quantities cover only the run from "
                            f"t = {t:g} s")
        # the faults follow from the scenario (whose identity the state file carries), never
        # from the file; an older state's excursions after the events count from here
        kpis.errors.faults = tuple(self.faults)
        recovery = values["recovery"]
        if recovery is not None and recovery.upgrade(self.faults, self.criteria.recover_within):
            warnings.append("the metrics' saved state has no event excursions (saved by an "
                            "older auv-cosim): the events' recovery covers only the run from "
                            f"t = {t:g} s")
        return values, "", warnings

    def resume_problem(self, k: int, t: float, master: Master, columns: Sequence[str],
                       state: Any) -> str:
        """Why the metrics could not resume from ``state`` at point k (before start), or "".

        The schema is this run's own (:func:`components.state.shape_problem`): the entries a
        new observer of the run has after its start (same classes, attribute names, exact
        scalar types, list lengths, the parameters' values such as the band and the limits
        equal; an accumulator's windows optional, a sketch's buckets variable), every time
        finite (:meth:`_times_problem`), the samples counted those of points 0 to k.
        """
        from components import state as snap

        scratch = MetricsObserver(self.delta_0, self.criteria, self.after, roles=self.roles)
        scratch.start(master.system, columns)
        values, problem, _ = scratch._restored(state, t)
        if problem:
            return problem
        template = {name: getattr(scratch, name) for name in self._STATE}
        kpis = template["kpis"]
        kpis.settled = kpis.pending = SettledWindow(6 if kpis.estimator is not None else 3,
                                                    0.0)
        problem = snap.shape_problem(template, values, "state")
        if problem:
            return problem.replace("this FMU", "this run's metrics")
        problem = self._times_problem(values, master.t0, k, t)
        if problem:
            return problem
        n = values["kpis"].n
        if n != (k + 1 if scratch.enabled else 0):
            return (f"kpis: {n} samples, expected {k + 1 if scratch.enabled else 0} (the "
                    f"points 0 to {k})")
        return ""

    def resume(self, k: int, t: float, master: Master, state: Optional[Any]) -> None:
        """Resumed at point k: the KPIs as saved (they include point k already).

        Without a saved state the KPIs start at k (and cover only the resumed part); a run
        from a state file always has one (the master checks: :meth:`resume_problem`).
        """
        if state is None:
            self.observe(k, t, master)
            return
        from orchestrator.core.state import StateFileError

        values, problem, warnings = self._restored(state, t)
        if problem:
            raise StateFileError(f"the metrics' saved state: {problem}")
        for text in warnings:
            log.warning("%s", text)
        for name in self._STATE:
            setattr(self, name, values[name])

    def summary(self) -> Dict[str, Any]:
        """Settling time, maxima, IAE/ISE/ITAE, range and control statistics (JSON-ready).

        ``{}`` when the tracking signals were not observed.
        """
        if not self.enabled or self.kpis.n == 0:
            return {}
        out = self.kpis.summary()
        if self.phi is not None:      # a plant with roll: its largest |phi| [rad] (issue #29)
            out["max_abs_phi"] = self.max_abs_phi
        windows = [r for r in self.recovery_summary() or ()
                   if r["recovered"] is not None and r["judged"]]
        if self.recovery is not None:  # scenario events: the KPIs of studies (kpis.csv)
            times = [r["recovery_time"] for r in windows if r["recovered"]]
            tested = [r for r in self.recovery_summary() or () if r["bound_share"] is not None]
            out["events"] = {"count": len(self.recovery.times),
                             "not_recovered": sum(1 for r in windows if not r["recovered"]),
                             "longest_recovery_time": max(times) if times else None,
                             "never_bound": sum(1 for r in tested if r["bound_share"] == 0.0)}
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
            ev.failure_kind = failure_kind_of(err)
        elif err is not None and self.status == "failed":
            ev.failure_time = self.t_last
            ev.failure_message = str(err) or type(err).__name__
            if isinstance(err, OSError):  # a full disk (OutputWriteError): infrastructure
                ev.failure_kind = "infrastructure"
        if ev.judged:
            e, k = self.kpis.errors, self.kpis
            ev.settling_time, ev.last_exit_time = e.entry_time, e.last_exit_time
            ev.ever_inside = e.ever_inside
            ev.first_settling_time = e.first_settling()
            ev.band_exits = e.band_exits
            ev.time_out_of_band = e.time_out_of_band() or 0.0
            ev.worst_excursion = (None if e.worst_excursion is None
                                  else tuple(e.worst_excursion))
            ev.longest_recovery = e.longest_recovery
            ev.open_excursion_duration = e.open_excursion_duration()
            ev.command_alarm = k.command_alarm()
            ev.lost_time, ev.lost_value = k.range_alarm_time, k.range_alarm_value
            ev.lost_range = self.lost_range
            ev.collision_time, ev.collision_range = k.collision_time, k.collision_value
            ev.safety_radius = k.safety_radius
            ev.min_range, ev.min_range_time = k.min_range, k.min_range_time
            ev.estimator = k.estimator_summary() if k.estimator is not None else None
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
        criteria["safety_radius"] = self.criteria.safety_radius_for(self.delta_0)
        out["criteria"] = criteria
        idle = [r for r in self.recovery_summary() or () if r["bound_share"] == 0.0]
        if idle:  # a fault that never bound tested nothing: say so (issue #30)
            out["events_never_bound"] = [r["name"] for r in idle]
            out["reason"] += "; " + ", ".join(
                f"event {r['name']!r} at {r['time']:g} s never bound (the command stayed "
                "within the limit, or the value it set was the one it replaced)" for r in idle)
        missed = [r for r in self.recovery_summary() or ()
                  if r["recovered"] is False and r["judged"]]
        if missed:  # the events the run did not recover from, each by name
            out["events_not_recovered"] = [r["name"] for r in missed]
            out["reason"] += "; not recovered from " + ", ".join(
                f"event {r['name']!r} at {r['time']:g} s ("
                + ("still out of the band at the end" if r["recovery_time"] is None else
                   f"back in the band {r['recovery_time']:.4g} s after its exit or the "
                   "fault's end, longer than recover_within")
                + ")" for r in missed)
        return out
