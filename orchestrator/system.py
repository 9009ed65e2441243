"""Load a scenario's FMUs, resolve every name to a value reference, check the wiring.

Everything here happens before the first FMI call that changes state: a wrong instance,
variable, causality or type, a missing FMU or a bad parameter value is reported with the
scenario file and line (:class:`~orchestrator.scenario.WiringError`,
:class:`~orchestrator.scenario.ScenarioError`). A damaged or unusable ``.fmu`` file (not a
zip, no or broken modelDescription.xml, no binary for this platform, a binary that does not
load) is :class:`BadFmuError`, also with the instance and the scenario line; every FMU already
extracted is freed and its folder deleted.
"""

from __future__ import annotations

import ctypes
import difflib
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from orchestrator.fmi import FmuFileError, Slave, load_slave, read_fmu
from orchestrator.scenario import Connection, Scenario, ScenarioError, WiringError, key_line

log = logging.getLogger("auv_cosim.system")

RECORDED_TYPES = ("Real", "Integer", "Boolean")


class MissingFmuError(ScenarioError, FileNotFoundError):
    """An FMU named by the scenario does not exist (names the file and the instance)."""


class BadFmuError(ScenarioError):
    """An FMU named by the scenario is not a usable .fmu file (names the file, instance, why)."""


def _article(word: str) -> str:
    """``a`` or ``an`` for ``word`` (causalities and types: an input, an Integer, a Real)."""
    return "an" if word[:1].lower() in "aeiou" else "a"


@dataclass
class Port:
    """Outputs of one type of one instance, read with one FMI call into a ctypes buffer.

    ``names`` is the recording order. The buffer order puts the ``n_hot`` outputs needed at
    every step (connection sources, observed signals) first, so a step reads only those with
    one short call; ``pos[i]`` is the buffer position of ``names[i]``.
    """

    type: str
    names: List[str]
    refs: List[int]               # value references, recording order
    vrs: Any = None               # ctypes array of value references, buffer order
    values: Any = None            # ctypes array of values (the cache), buffer order
    pos: List[int] = field(default_factory=list)
    n_hot: int = 0

    @classmethod
    def make(cls, type_: str, names: List[str], vrs: Sequence[int]) -> Port:
        """A port whose every output is read at every step (until :meth:`reorder`)."""
        port = cls(type_, list(names), list(vrs))
        port.reorder(set(names))
        return port

    def reorder(self, hot: set) -> None:
        """Put the outputs named in ``hot`` first (values already read are kept)."""
        old = None if self.values is None else {n: self.values[p]
                                                for n, p in zip(self.names, self.pos)}
        order = ([i for i, n in enumerate(self.names) if n in hot]
                 + [i for i, n in enumerate(self.names) if n not in hot])
        ctype = ctypes.c_double if self.type == "Real" else ctypes.c_int
        n = len(order)
        self.vrs = (ctypes.c_uint * n)(*[self.refs[i] for i in order])
        self.values = (ctype * n)()
        self.pos = [0] * n
        for buffer_pos, i in enumerate(order):
            self.pos[i] = buffer_pos
        self.n_hot = sum(1 for n_ in self.names if n_ in hot)
        if old:
            for name, p in zip(self.names, self.pos):
                self.values[p] = old[name]


@dataclass
class Instance:
    """One loaded FMU instance with its resolved outputs and its input transfers."""

    name: str
    fmu_path: Path
    rate: int
    model_description: Any
    slave: Optional[Slave] = None
    outputs: Dict[str, Port] = field(default_factory=dict)      # by type
    # per type: destination vrs, and (source instance, index in its port) per entry
    inputs: Dict[str, Tuple[Any, Any, List[Tuple[Instance, int]]]] = field(
        default_factory=dict)
    feedthrough: bool = False

    @property
    def variables(self) -> Dict[str, Any]:
        """ScalarVariables by name."""
        return {v.name: v for v in self.model_description.modelVariables}

    def column_names(self) -> List[str]:
        """``instance.variable`` of every recorded output, in recording order."""
        return [f"{self.name}.{n}" for t in RECORDED_TYPES if t in self.outputs
                for n in self.outputs[t].names]


@dataclass
class System:
    """The resolved system: instances in stepping order and the checked connections."""

    scenario: Scenario
    instances: Dict[str, Instance]
    order: List[str]
    connections: List[Connection]

    def columns(self) -> List[str]:
        """All recorded columns (``time`` excluded)."""
        return [c for name in self.order for c in self.instances[name].column_names()]


def resolve_fmu(spec_fmu: str, scenario: Scenario, fmu_dir: Path, instance: str) -> Path:
    """Path of an instance's FMU: a built one by model identifier, or a path."""
    candidate = Path(spec_fmu)
    if candidate.suffix == ".fmu":
        if not candidate.is_absolute() and scenario.path is not None:
            candidate = scenario.path.parent / candidate
    else:
        candidate = Path(fmu_dir) / f"{spec_fmu}.fmu"
    if not candidate.is_file():
        line = scenario.instances[instance].line
        if candidate.exists():
            what = "is not a file"
        elif Path(spec_fmu).suffix == ".fmu":
            what = "does not exist"
        else:
            what = "does not exist (build it with `auv-cosim build`)"
        raise MissingFmuError(f"{scenario.path or '<scenario>'}:{line}: instance {instance!r}: "
                              f"FMU file {candidate} {what}")
    return candidate


def _suggest(name: str, options: Sequence[str]) -> str:
    close = difflib.get_close_matches(name, options, n=3)
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


def _variable(inst: Instance, var: str, where: str, what: str) -> Any:
    variables = inst.variables
    if var not in variables:
        raise WiringError(f"{where}: {what}: instance {inst.name!r} ({inst.fmu_path.name}) has "
                          f"no variable {var!r}{_suggest(var, list(variables))}")
    return variables[var]


def check_parameters(scenario: Scenario, inst: Instance) -> None:
    """Each scenario parameter exists, is a parameter, and has a value of its type."""
    spec = scenario.instances[inst.name]
    for pname, value in spec.parameters.items():
        line = key_line(scenario.text, f"instances.{inst.name}.parameters", pname)
        where = f"{scenario.path or '<scenario>'}:{line}"
        v = _variable(inst, pname, where, f"parameter instances.{inst.name}.parameters.{pname}")
        if v.causality not in ("parameter", "input") or v.variability == "constant":
            raise ScenarioError(f"{where}: instances.{inst.name}.parameters.{pname}: "
                                f"{pname!r} is {_article(v.causality)} {v.causality}, not a "
                                "parameter")
        ok = {"Real": lambda x: isinstance(x, (int, float)) and not isinstance(x, bool),
              "Integer": lambda x: isinstance(x, int) and not isinstance(x, bool),
              "Boolean": lambda x: isinstance(x, bool),
              "String": lambda x: isinstance(x, str)}[v.type](value)
        if not ok:
            raise ScenarioError(f"{where}: instances.{inst.name}.parameters.{pname} = {value!r}:"
                                f" expected {_article(v.type)} {v.type} value")


def load_system(scenario: Scenario, fmu_dir: Path, instantiate: bool = True) -> System:
    """Resolve and check the whole system; optionally instantiate the FMUs.

    Parameters
    ----------
    scenario : Scenario
        The parsed scenario.
    fmu_dir : Path
        Folder of the built FMUs (for ``fmu = "<model identifier>"``).
    instantiate : bool
        Also call ``fmi2Instantiate`` (False: only check).

    Raises
    ------
    WiringError, ScenarioError, MissingFmuError
        Naming the file, line and the culprit.
    """
    instances: Dict[str, Instance] = {}
    for name, spec in scenario.instances.items():
        path = resolve_fmu(spec.fmu, scenario, fmu_dir, name)
        try:
            md = read_fmu(path)
        except FmuFileError as exc:
            raise BadFmuError(f"{_instance_where(scenario, name)}: instance {name!r}: {exc}"
                              ) from None
        inst = Instance(name, path, spec.rate, md)
        by_type: Dict[str, List[Any]] = {t: [] for t in RECORDED_TYPES}
        for v in md.modelVariables:
            if v.causality == "output" and v.type in by_type:
                by_type[v.type].append(v)
        inst.outputs = {t: Port.make(t, [v.name for v in vs], [v.valueReference for v in vs])
                        for t, vs in by_type.items() if vs}
        inst.feedthrough = any(u.dependencies is None or len(u.dependencies) > 0
                               for u in md.outputs)
        check_parameters(scenario, inst)
        instances[name] = inst
    # connections: existence, causality, type
    pending: Dict[str, Dict[str, List[Tuple[int, Instance, int]]]] = {
        n: {t: [] for t in RECORDED_TYPES} for n in instances}
    for c in scenario.connections:
        where = f"{scenario.path or '<scenario>'}:{c.line}"
        src, dst = instances[c.src], instances[c.dst]
        sv = _variable(src, c.src_var, where, f"connection {c}")
        dv = _variable(dst, c.dst_var, where, f"connection {c}")
        if sv.causality != "output":
            raise WiringError(f"{where}: connection {c}: the source {c.src}.{c.src_var} is "
                              f"{_article(sv.causality)} {sv.causality}, expected an output")
        if dv.causality != "input":
            raise WiringError(f"{where}: connection {c}: the destination {c.dst}.{c.dst_var} "
                              f"is {_article(dv.causality)} {dv.causality}, expected an input")
        if sv.type != dv.type:
            raise WiringError(f"{where}: connection {c}: type mismatch, {c.src}.{c.src_var} is "
                              f"{sv.type} but {c.dst}.{c.dst_var} is {dv.type}")
        if sv.type not in RECORDED_TYPES:
            raise WiringError(f"{where}: connection {c}: {sv.type} connections are not "
                              "supported")
        index = src.outputs[sv.type].names.index(c.src_var)
        pending[c.dst][sv.type].append((dv.valueReference, src, index))
    for name, types in pending.items():
        inst = instances[name]
        for t, entries in types.items():
            if entries:
                n = len(entries)
                ctype = ctypes.c_double if t == "Real" else ctypes.c_int
                inst.inputs[t] = ((ctypes.c_uint * n)(*[e[0] for e in entries]), (ctype * n)(),
                                  [(e[1], e[2]) for e in entries])
        unconnected = [v.name for v in inst.model_description.modelVariables
                       if v.causality == "input"
                       and not any(c.dst == name and c.dst_var == v.name
                                   for c in scenario.connections)]
        if unconnected:
            log.info("%s: inputs left at their start values: %s", name, ", ".join(unconnected))
    order = scenario.order or stepping_order(instances, scenario.connections)
    system = System(scenario, instances, order, list(scenario.connections))
    if instantiate:
        name = ""
        try:
            for name in order:
                inst = instances[name]
                inst.slave = load_slave(inst.fmu_path, name,
                                        model_description=inst.model_description)
        except FmuFileError as exc:
            free_system(system)
            raise BadFmuError(f"{_instance_where(scenario, name)}: instance {name!r}: {exc}"
                              ) from None
        except BaseException:
            free_system(system)
            raise
    return system


def _instance_where(scenario: Scenario, name: str) -> str:
    """``file:line`` of an instance's table (or just the file)."""
    line = scenario.instances[name].line if name in scenario.instances else 0
    file = scenario.path or "<scenario>"
    return f"{file}:{line}" if line else str(file)


def stepping_order(instances: Dict[str, Instance], connections: Sequence[Connection]
                   ) -> List[str]:
    """Gauss-Seidel stepping order.

    A topological order of the connection graph in which the edges into instances without
    direct feed-through are dropped (their outputs at t_{k+1} do not depend on inputs at
    t_{k+1}), so the loop plant -> sensor -> controller -> plant is cut at the plant. Ties keep
    the scenario's order.
    """
    names = list(instances)
    edges = {n: set() for n in names}
    for c in connections:
        if c.src != c.dst and instances[c.dst].feedthrough:
            edges[c.src].add(c.dst)
    indeg = {n: 0 for n in names}
    for dsts in edges.values():
        for d in dsts:
            indeg[d] += 1
    order: List[str] = []
    ready = [n for n in names if indeg[n] == 0]
    while ready:
        n = ready.pop(0)
        order.append(n)
        for d in sorted(edges[n], key=names.index):
            indeg[d] -= 1
            if indeg[d] == 0:
                ready.append(d)
        ready.sort(key=names.index)
    if len(order) != len(names):
        cyc = [n for n in names if n not in order]
        raise WiringError(f"algebraic loop through instances with direct feed-through: "
                          f"{', '.join(cyc)}")
    return order


def free_system(system: System) -> None:
    """Free every instantiated FMU (idempotent)."""
    for inst in system.instances.values():
        if inst.slave is not None:
            inst.slave.free()
            inst.slave = None
