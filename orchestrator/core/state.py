"""System state files: the whole co-simulation at one communication point (``--save-state``).

``auv-cosim run SCENARIO --save-state T FILE`` writes, at the communication point T, what the
run needs to go on from there exactly as it would have gone on; ``--from-state FILE`` starts
from it. The file (UTF-8 JSON, written atomically) holds:

* ``format`` (``"auv-cosim system state"``) and ``version`` (1);
* ``time`` T and ``k``, the master's step counter (T = t0 + k h; the master never adds up
  time);
* ``scenario``: its ``name``, the ``identity`` (the scenario's plain data without the stop
  time and the file name: start, step, scheme, order, record interval, instances with their
  FMU, rate and parameters, connections, verdict criteria) and its SHA-256. A run from the file
  must have the same identity (its stop may differ, at or after T);
* ``instances``: for each one its FMU's model identifier and GUID, its serialized FMU state
  (``fmi2SerializeFMUstate``, base64; the FMU's own checked format, docs/controller-fmu.md
  "FMU state") and the master's cached outputs of that instance by name (the values held
  between the instances: what the next steps transfer, also the held outputs of an instance
  with ``rate`` > 1);
* ``held`` (only for a scenario with ``hold`` events): the value each hold before T read at
  its time, by its ``[[events]]`` entry (0-based, as text);
* ``observers``: the running state of the observers that have one, by class name: the metrics
  (settling, maxima, IAE, ..., the verdict's evidence: the summary of the resumed run is the
  unbroken run's) and the recorder's per-row extremes and row at T (``results.csv`` of the
  resumed run starts with the row at T, as in the unbroken run);
* ``sha256``: of the canonical JSON (sorted keys, no spaces) of all other keys.

Floats are written with ``repr`` (exact); ``Infinity`` and ``NaN`` as Python's json writes them.
Every problem with a file is a :class:`StateFileError` (a :class:`ScenarioError`: bad input,
exit status 2), one line naming the file and the problem.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
import logging
import math
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, Optional

from orchestrator.core.errors import MasterError
from orchestrator.core.observer import Observer
from orchestrator.core.output import write_json_atomic
from orchestrator.core.reading import check_depth, read_bounded
from orchestrator.core.scenario import Scenario, ScenarioError

if TYPE_CHECKING:  # type hints only: the master imports this module
    from orchestrator.core.master import Master
    from orchestrator.core.system import Instance

log = logging.getLogger("auv_cosim.state")

FORMAT = "auv-cosim system state"
VERSION = 1
MAX_STATE_BYTES = 64 * 1024 ** 2  # a state file (the paper's case: 0.46 MB; read bounded)
POINT_TOLERANCE = 1e-9  # of a step: how far a requested time may be from t0 + k h (round-off)


class StateFileError(ScenarioError):
    """A state file cannot be written, read or used (one line naming the file)."""


def canonical(data: Any) -> bytes:
    """Canonical JSON of ``data`` (sorted keys, no spaces; floats by ``repr``)."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=True).encode()


def scenario_identity(scenario: Scenario) -> Dict[str, Any]:
    """What a state file must match: the scenario's plain data without the stop and the file."""
    data = scenario.to_dict()
    data.pop("file", None)
    data["simulation"] = {k: v for k, v in data["simulation"].items() if k != "stop"}
    return json.loads(canonical(data))  # tuples -> lists, as read back from a file


def point_index(scenario: Scenario, t: float, what: str) -> int:
    """The step counter k of the communication point ``t`` (t = t0 + k h).

    Raises
    ------
    StateFileError
        If ``t`` is not a communication point of ``scenario`` between its start and stop.
    """
    t0, h = scenario.start, scenario.step
    if not math.isfinite(t):
        raise StateFileError(f"{what} {t!r}: not a finite time")
    k = round((t - t0) / h)
    if abs(t0 + k * h - t) > POINT_TOLERANCE * h:
        lo = math.floor((t - t0) / h)
        raise StateFileError(
            f"{what} {t!r}: not a communication point of {scenario.name} (t0 = {t0!r} s, "
            f"h = {h!r} s; the nearest are {t0 + lo * h:.12g} s and {t0 + (lo + 1) * h:.12g} s)")
    if not 0 <= k <= scenario.n_steps:
        raise StateFileError(f"{what} {t!r}: outside the run ({t0!r} s to "
                             f"{scenario.stop!r} s)")
    return k


@dataclass
class SystemState:
    """A state file's content, checked (see the module notes)."""

    path: Path
    data: Dict[str, Any]

    @property
    def k(self) -> int:
        """The master's step counter at the saved point."""
        return int(self.data["k"])

    @property
    def time(self) -> float:
        """The saved communication point [s]."""
        return float(self.data["time"])

    def instance(self, name: str) -> Dict[str, Any]:
        """The saved entry of instance ``name``."""
        return self.data["instances"][name]

    def blob(self, name: str) -> bytes:
        """The serialized FMU state of instance ``name``."""
        text = self.instance(name)["state"]
        try:
            return base64.b64decode(text.encode("ascii"), validate=True)
        except (binascii.Error, ValueError, AttributeError):
            raise StateFileError(f"{self.path}: the FMU state of instance {name!r} is not "
                                 "base64 text") from None

    def observer(self, name: str) -> Optional[Any]:
        """The saved state of the observer class ``name``, or None."""
        return self.data.get("observers", {}).get(name)

    def fail(self, problem: str) -> StateFileError:
        """A :class:`StateFileError` naming this file."""
        return StateFileError(f"{self.path}: {problem}")


def write_state(path: Path, data: Dict[str, Any]) -> None:
    """Write ``data`` (without ``sha256``) as a state file, with its checksum, atomically.

    Raises
    ------
    OutputWriteError
        The file could not be written (the previous file, if any, is unchanged).
    """
    body = dict(data, format=FORMAT, version=VERSION)
    body["sha256"] = hashlib.sha256(canonical(body)).hexdigest()
    write_json_atomic(Path(path), body)


def _first_difference(a: Any, b: Any, where: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in list(a) + [k for k in b if k not in a]:
            if key not in a or key not in b:
                return f"{where}{key}"
            diff = _first_difference(a[key], b[key], f"{where}{key}.")
            if diff:
                return diff
        return ""
    return "" if a == b else where.rstrip(".") or "(top level)"


def read_state(path: Path, scenario: Scenario) -> SystemState:
    """Read and check a state file against ``scenario`` (its FMUs are checked by the master).

    Raises
    ------
    StateFileError
        The file is missing, unreadable, not UTF-8 JSON, not a state file, of another version,
        altered (checksum), of another scenario or settings, or at a time the scenario does
        not have.
    """
    path = Path(path)
    raw = read_bounded(path, MAX_STATE_BYTES, "state", StateFileError)  # issue #31 row 2
    if not raw:
        raise StateFileError(f"{path}: is empty (0 bytes), not a state file")
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise StateFileError(f"{path}: not UTF-8 text (byte {exc.start}): not a state "
                             "file") from None
    except RecursionError:
        raise StateFileError(f"{path}: not a state file: arrays or objects nested too deep "
                             "for the JSON parser") from None
    except ValueError as exc:
        raise StateFileError(f"{path}: not JSON ({exc}; truncated, or not a state "
                             "file)") from None
    check_depth(data, str(path), StateFileError)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise StateFileError(f"{path}: not an auv-cosim state file (no format "
                             f"{FORMAT!r})")
    if data.get("version") != VERSION:
        raise StateFileError(f"{path}: state file version {data.get('version')!r}; this "
                             f"auv-cosim reads version {VERSION}")
    body = {k: v for k, v in data.items() if k != "sha256"}
    if data.get("sha256") != hashlib.sha256(canonical(body)).hexdigest():
        raise StateFileError(f"{path}: the checksum does not match: the file was altered "
                             "or damaged")
    state = SystemState(path, data)
    try:
        saved = data["scenario"]
        t, k = float(data["time"]), int(data["k"])
        instances = data["instances"]
        if not isinstance(instances, dict) or not isinstance(saved, dict):
            raise TypeError("instances and scenario must be tables")
    except (KeyError, TypeError, ValueError) as exc:
        raise state.fail(f"incomplete state file ({exc})") from None
    identity = scenario_identity(scenario)
    if saved.get("identity") != identity:
        diff = _first_difference(saved.get("identity") or {}, identity)
        raise state.fail(f"was saved from scenario {saved.get('name')!r} with other settings "
                         f"than {scenario.name!r} (first difference: {diff}); a run from a "
                         "state must have the same scenario, step, scheme and parameters "
                         "(the stop may differ)")
    try:
        index = point_index(scenario, t, "its time")
    except StateFileError as exc:
        raise state.fail(str(exc)) from None
    if index != k:
        raise state.fail(f"its time {t!r} s and step counter {k} disagree")
    return state


# -- capture and restore: the system's state at a point, through the master's FMI calls -------
def _save_instance(master: Master, inst: Instance, t: float) -> bytes:
    """The serialized FMU state of ``inst`` (the state is freed again)."""
    fmu, call = inst.slave.fmu, master.fmi_call
    state = call(inst, "fmi2GetFMUstate", fmu.getFMUstate, t)
    try:
        return bytes(call(inst, "fmi2SerializeFMUstate", partial(fmu.serializeFMUstate, state),
                          t))
    finally:
        call(inst, "fmi2FreeFMUstate", partial(fmu.freeFMUstate, state), t)


def _load_instance(master: Master, inst: Instance, blob: bytes, t: float) -> None:
    """Deserialize ``blob`` into ``inst`` and set it (the state is freed again)."""
    fmu, call = inst.slave.fmu, master.fmi_call
    state = call(inst, "fmi2DeSerializeFMUstate", partial(fmu.deSerializeFMUstate, blob), t)
    try:
        call(inst, "fmi2SetFMUstate", partial(fmu.setFMUstate, state), t)
    finally:
        call(inst, "fmi2FreeFMUstate", partial(fmu.freeFMUstate, state), t)


def capture(master: Master) -> Dict[str, Any]:
    """The system at the master's current point: FMU states and the outputs held between them.

    Returns
    -------
    dict
        ``{"time", "k", "instances": {name: {"fmu", "guid", "state" (base64),
        "outputs": {type: {name: value}}}}}`` (the file format above).

    Raises
    ------
    MasterError
        An FMU refused ``fmi2GetFMUstate`` or the serialization (its message named).
    """
    t = master.t0 + master.k * master.h
    instances: Dict[str, Any] = {}
    for inst in master.order:
        blob = _save_instance(master, inst, t)
        md = inst.model_description
        instances[inst.name] = {
            "fmu": md.coSimulation.modelIdentifier, "guid": md.guid,
            "state": base64.b64encode(blob).decode("ascii"),
            "outputs": {type_: {name: port.values[p] for name, p in zip(port.names, port.pos)}
                        for type_, port in inst.outputs.items()}}
    out = {"time": t, "k": master.k, "instances": instances}
    if any(ev.action == "hold" for ev in master.schedule.events):
        out["held"] = {str(i): value for i, value in sorted(master.held.items())}
    return out


def _restore_held(master: Master, state: SystemState) -> None:
    """The values the ``hold`` events before the saved point read (file format: ``held``)."""
    if not any(ev.action == "hold" for ev in master.schedule.events):
        return
    holds = {ev.index: ev for ev in master.schedule.events
             if ev.action == "hold" and not ev.automatic and ev.k < state.k}
    saved = state.data.get("held")
    expected = sorted(str(i) for i in holds)
    if not isinstance(saved, dict) or sorted(saved) != expected:
        got = sorted(saved) if isinstance(saved, dict) else "none"
        raise state.fail(f"its held values (entries {got}) are not those of the scenario's "
                         f"hold events before t = {state.time!r} s (entries {expected})")
    master.held = {}
    for i, ev in holds.items():
        value = saved[str(i)]
        v = master.system.instances[ev.instance].variables[ev.variable]
        ok = {"Real": isinstance(value, (int, float)) and not isinstance(value, bool)
              and math.isfinite(value),
              "Integer": isinstance(value, int) and not isinstance(value, bool),
              "Boolean": isinstance(value, bool)}.get(v.type, False)
        if not ok:
            want = "a finite number" if v.type == "Real" else f"a {v.type}"
            raise state.fail(f"the value held by event {i + 1} ({ev.name!r}, {ev.target}) "
                             f"is {value!r}, not {want}")
        master.held[i] = float(value) if v.type == "Real" else value


def restore(master: Master, state: SystemState) -> None:
    """Set every instance to ``state`` (after initialization) and the master to its point.

    Raises
    ------
    StateFileError
        The file does not fit this system: other instances, another FMU or build (GUID),
        other outputs, or an FMU refused its state (the FMU's message named).
    """
    saved = state.data["instances"]
    names = [inst.name for inst in master.order]
    if sorted(saved) != sorted(names):
        raise state.fail(f"has the instances {sorted(saved)}, the system has {sorted(names)}")
    t = state.time
    for inst in master.order:
        entry = state.instance(inst.name)
        md = inst.model_description
        ident = md.coSimulation.modelIdentifier
        if not isinstance(entry, dict) or entry.get("fmu") != ident \
                or entry.get("guid") != md.guid:
            got = entry.get("fmu") if isinstance(entry, dict) else None
            guid = entry.get("guid") if isinstance(entry, dict) else None
            raise state.fail(
                f"instance {inst.name!r} was saved with FMU {got} (GUID {guid}); "
                f"{inst.fmu_path} is {ident} (GUID {md.guid}): a state needs the same "
                "FMU build (rebuilt FMUs get new GUIDs)")
        try:
            _load_instance(master, inst, state.blob(inst.name), t)
        except MasterError as exc:
            raise state.fail(f"instance {inst.name!r}: {exc.call} refused the saved "
                             f"state: {exc.fmu_message or exc.status}") from None
        outputs = entry.get("outputs")
        for type_, port in inst.outputs.items():
            values = outputs.get(type_) if isinstance(outputs, dict) else None
            if not isinstance(values, dict) or sorted(values) != sorted(port.names):
                raise state.fail(f"instance {inst.name!r}: the saved {type_} outputs are "
                                 "not this FMU's")
            cast = float if type_ == "Real" else int if type_ == "Integer" else bool
            try:
                for name, p in zip(port.names, port.pos):
                    port.values[p] = cast(values[name])
            except (TypeError, ValueError):
                raise state.fail(f"instance {inst.name!r}: a saved {type_} output is not "
                                 f"{'a number' if type_ != 'Boolean' else 'a boolean'}") \
                    from None
    _restore_held(master, state)
    master.k = state.k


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
        data = capture(master)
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
