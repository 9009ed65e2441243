"""Export a scenario as an SSP package or a DNV OSP system structure (for libcosim and others).

* **SSP** (``--format ssp``): ``<name>.ssp``, a zip with ``SystemStructure.ssd``, the FMUs under
  ``resources/`` and one ``resources/<instance>.ssv`` per instance (bound with
  ``ssd:ParameterBinding source=...``). Every ``.ssv`` is a part of one parameter set named
  :data:`PARAMETER_SET` (``ssv:ParameterSet name="scenario"``): ECOS applies the bindings only
  through ``--parameterSet NAME``, one name per run, which then reaches every instance. Every
  connection end is a declared ``ssd:Connector`` (libcosim requires it); the fixed base step
  is the OSP annotation ``osp:FixedStepAlgorithm baseStepSize`` of ``ssd:DefaultExperiment``
  and a rate multiple the component annotation ``osp:StepSizeHint``. The element prefixes are
  exactly ``ssd:``, ``ssc:``, ``ssv:`` and ``osp:`` (libcosim's reader matches the literal
  prefixes).
* **OSP** (``--format osp``): a folder with ``OspSystemStructure.xml`` and the FMUs; parameters
  are ``InitialValues``, a rate multiple is the simulator's ``stepSize``.

Both formats describe libcosim's fixed-step algorithm, which steps all simulators and then
transfers the values: the Jacobi scheme. A Gauss-Seidel scenario (or one with an explicit
stepping order) cannot be expressed in them; :func:`export` refuses it (ask for the Jacobi
version with ``--scheme jacobi``), never a silently different system. The command
``auv-cosim export`` without ``--scheme`` exports the Jacobi version of a Gauss-Seidel
scenario and says so on stderr.

Units: every unit a connector or a parameter value names is defined, as SSP 1.0 requires, in
``ssd:Units`` of the SSD and ``ssv:Units`` of each ``.ssv`` that uses it, from the FMUs' own
``UnitDefinitions`` (the SI exponents, ``factor`` and ``offset`` of each); a unit no FMU
defines is left off its connector (and logged) rather than referenced undefined.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Dict

from lxml import etree

from orchestrator.core.errors import AuvCosimError
from orchestrator.core.output import (
    OutputDirError,
    create_new,
    prepare_output_dir,
    remove_created,
    temporary,
    write_json_atomic,
)
from orchestrator.core.scenario import Scenario
from orchestrator.core.system import Instance, load_system

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
OSP_NS = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"
log = logging.getLogger(__name__)
OSP_ANNOTATION = "com.opensimulationplatform"
FORMATS = ("ssp", "osp")
#: The name of the one parameter set that every ``.ssv`` of an SSP export belongs to.
PARAMETER_SET = "scenario"


class ExportError(AuvCosimError, ValueError):
    """The scenario cannot be exported: format, existing target, or an unwritable location.

    One line naming the target and the reason. Nothing is left behind: the export is staged
    beside the target and moved in place only when complete.
    """


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _value_text(type_: str, value: Any) -> str:
    if type_ == "Boolean":
        return "true" if value else "false"
    if type_ == "Real":
        return repr(float(value))
    if type_ == "Integer":
        return str(int(value))
    return str(value)


def check_expressible(scenario: Scenario, fmt: str) -> None:
    """Raise :class:`ExportError` if ``scenario`` cannot be written as ``fmt`` unchanged."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}")
    if scenario.scheme != "jacobi":
        raise ExportError(
            f"{scenario.where('scheme')}: scenario {scenario.name!r} uses the Gauss-Seidel "
            f"scheme, which {fmt.upper()} cannot express: libcosim's fixed-step algorithm steps "
            "all simulators, then transfers (Jacobi). Export with --scheme jacobi to write the "
            "Jacobi version of the system.")
    if scenario.order:
        raise ExportError(f"{scenario.where('order')}: a stepping order has no meaning in "
                          f"{fmt.upper()} (all simulators step in parallel)")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _fmu_names(instances: Dict[str, Instance]) -> Dict[str, str]:
    """File name of each instance's FMU inside the export (one copy per distinct FMU)."""
    names: Dict[str, str] = {}
    used: Dict[str, Path] = {}
    for name, inst in instances.items():
        fname = inst.fmu_path.name
        if fname in used and used[fname].resolve() != inst.fmu_path.resolve():
            fname = f"{name}_{fname}"
        used[fname] = inst.fmu_path
        names[name] = fname
    return names


_BASE_UNIT = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def unit_definitions(instances: Dict[str, Instance]) -> Dict[str, Any]:
    """Each unit the FMUs define (``UnitDefinitions``): name -> fmpy's BaseUnit (or None)."""
    out: Dict[str, Any] = {}
    for inst in instances.values():
        for u in getattr(inst.model_description, "unitDefinitions", None) or ():
            out.setdefault(u.name, u.baseUnit)
    return out


def _unit_attrs(v: Any, defined: Dict[str, Any], used: set) -> Dict[str, str]:
    """The ``unit`` attribute of a Real ``v`` if its unit is defined (then noted in ``used``)."""
    if v.type != "Real" or not v.unit:
        return {}
    if v.unit not in defined:
        log.warning("unit %r of %s is defined by no FMU's UnitDefinitions: left off", v.unit,
                    v.name)
        return {}
    used.add(v.unit)
    return {"unit": v.unit}


def _units_element(tag: str, used: set, defined: Dict[str, Any]) -> Any:
    """``<tag>`` (ssd:Units or ssv:Units) with one ssc:Unit per name in ``used``."""
    units = etree.Element(tag)
    for name in sorted(used):
        unit = etree.SubElement(units, _q("ssc", "Unit"), name=name)
        base = defined[name]
        attrs: Dict[str, str] = {}
        if base is not None:
            attrs = {k: str(int(getattr(base, k))) for k in _BASE_UNIT if getattr(base, k)}
            if float(base.factor) != 1.0:
                attrs["factor"] = repr(float(base.factor))
            if float(base.offset) != 0.0:
                attrs["offset"] = repr(float(base.offset))
        etree.SubElement(unit, _q("ssc", "BaseUnit"), **attrs)
    return units


def ssd_document(scenario: Scenario, instances: Dict[str, Instance],
                 fmu_files: Dict[str, str], system_outputs: bool = False) -> bytes:
    """The SystemStructure.ssd of the scenario.

    With ``system_outputs``, every output of every instance is also a system connector
    ``<instance>.<output>`` fed by a connection from the component (see the module notes).
    """
    root = etree.Element(_q("ssd", "SystemStructureDescription"), nsmap=NS,
                         name=scenario.name, version="1.0")
    system = etree.SubElement(root, _q("ssd", "System"), name=scenario.name,
                              description=f"exported from {scenario.path or scenario.name}")
    outputs = [(name, v) for name, inst in instances.items()
               for v in inst.model_description.modelVariables if v.causality == "output"]
    defined, used = unit_definitions(instances), set()
    if system_outputs:
        sys_connectors = etree.SubElement(system, _q("ssd", "Connectors"))
        for name, v in outputs:
            con = etree.SubElement(sys_connectors, _q("ssd", "Connector"),
                                   name=f"{name}.{v.name}", kind="output")
            etree.SubElement(con, _q("ssc", v.type), **_unit_attrs(v, defined, used))
    elements = etree.SubElement(system, _q("ssd", "Elements"))
    for name, inst in instances.items():
        comp = etree.SubElement(elements, _q("ssd", "Component"), name=name,
                                source=f"resources/{fmu_files[name]}",
                                type="application/x-fmu-sharedlibrary")
        connectors = etree.SubElement(comp, _q("ssd", "Connectors"))
        params = scenario.instances[name].parameters
        for v in inst.model_description.modelVariables:
            if v.causality in ("input", "output") or (v.causality == "parameter"
                                                      and v.name in params):
                con = etree.SubElement(connectors, _q("ssd", "Connector"), name=v.name,
                                       kind=v.causality)
                etree.SubElement(con, _q("ssc", v.type), **_unit_attrs(v, defined, used))
        if params:
            bindings = etree.SubElement(comp, _q("ssd", "ParameterBindings"))
            etree.SubElement(bindings, _q("ssd", "ParameterBinding"),
                             source=f"resources/{name}.ssv")
        rate = scenario.instances[name].rate
        if rate != 1:
            ann = etree.SubElement(etree.SubElement(comp, _q("ssd", "Annotations")),
                                   _q("ssc", "Annotation"), type=OSP_ANNOTATION)
            etree.SubElement(ann, _q("osp", "StepSizeHint"), value=repr(rate * scenario.step))
    connections = etree.SubElement(system, _q("ssd", "Connections"))
    for c in scenario.connections:
        etree.SubElement(connections, _q("ssd", "Connection"), startElement=c.src,
                         startConnector=c.src_var, endElement=c.dst, endConnector=c.dst_var)
    if system_outputs:
        for name, v in outputs:
            etree.SubElement(connections, _q("ssd", "Connection"), startElement=name,
                             startConnector=v.name, endConnector=f"{name}.{v.name}")
    if used:  # after System, before DefaultExperiment (the schema's order)
        root.append(_units_element(_q("ssd", "Units"), used, defined))
    de = etree.SubElement(root, _q("ssd", "DefaultExperiment"), startTime=repr(scenario.start),
                          stopTime=repr(scenario.stop))
    ann = etree.SubElement(etree.SubElement(de, _q("ssd", "Annotations")),
                           _q("ssc", "Annotation"), type=OSP_ANNOTATION)
    alg = etree.SubElement(ann, _q("osp", "Algorithm"))
    etree.SubElement(alg, _q("osp", "FixedStepAlgorithm"), baseStepSize=repr(scenario.step))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def ssv_document(name: str, inst: Instance, params: Dict[str, Any]) -> bytes:
    """The scenario's values for the instance ``name`` (.ssv), a part of :data:`PARAMETER_SET`."""
    root = etree.Element(_q("ssv", "ParameterSet"), nsmap={"ssv": NS["ssv"], "ssc": NS["ssc"]},
                         version="1.0", name=PARAMETER_SET)
    plist = etree.SubElement(root, _q("ssv", "Parameters"))
    variables = inst.variables
    defined, used = unit_definitions({name: inst}), set()
    for pname, value in params.items():
        v = variables[pname]
        p = etree.SubElement(plist, _q("ssv", "Parameter"), name=pname)
        attrs = {"value": _value_text(v.type, value), **_unit_attrs(v, defined, used)}
        etree.SubElement(p, _q("ssv", v.type), **attrs)
    if used:  # after Parameters (the schema's order)
        root.append(_units_element(_q("ssv", "Units"), used, defined))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def osp_document(scenario: Scenario, instances: Dict[str, Instance],
                 fmu_files: Dict[str, str]) -> bytes:
    """OspSystemStructure.xml of the scenario."""
    root = etree.Element(f"{{{OSP_NS}}}OspSystemStructure", nsmap={None: OSP_NS},
                         version="0.1")

    def sub(parent: Any, tag: str, **attrs: str) -> Any:
        return etree.SubElement(parent, f"{{{OSP_NS}}}{tag}", **attrs)

    sub(root, "StartTime").text = repr(scenario.start)
    sub(root, "BaseStepSize").text = repr(scenario.step)
    sub(root, "Algorithm").text = "fixedStep"
    sims = sub(root, "Simulators")
    for name, inst in instances.items():
        spec = scenario.instances[name]
        sim = sub(sims, "Simulator", name=name, source=fmu_files[name],
                  stepSize=repr(spec.rate * scenario.step))
        if spec.parameters:
            ivs = sub(sim, "InitialValues")
            variables = inst.variables
            for pname, value in spec.parameters.items():
                v = variables[pname]
                iv = sub(ivs, "InitialValue", variable=pname)
                sub(iv, v.type, value=_value_text(v.type, value))
    conns = sub(root, "Connections")
    for c in scenario.connections:
        vc = sub(conns, "VariableConnection")
        sub(vc, "Variable", simulator=c.src, name=c.src_var)
        sub(vc, "Variable", simulator=c.dst, name=c.dst_var)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def export(scenario: Scenario, fmt: str, out: Path, fmu_dir: Path, force: bool = False,
           system_outputs: bool = False) -> Path:
    """Write ``scenario`` as ``fmt`` to ``out`` and return the written path.

    Parameters
    ----------
    scenario : Scenario
        Checked scenario (its wiring is checked again against the FMUs).
    fmt : str
        ``"ssp"`` (``out`` is the ``.ssp`` file; a folder gets ``<name>.ssp`` inside) or
        ``"osp"`` (``out`` is the folder).
    out : Path
        Target; an existing target is an error unless ``force``.
    fmu_dir : Path
        Folder of the built FMUs.
    force : bool
        Replace an existing target.
    system_outputs : bool
        SSP only: declare every output as a connector of the system (module notes).

    Raises
    ------
    ExportError
        If the scenario cannot be expressed in ``fmt``, the target exists, or it cannot be
        written (an existing target is then unchanged).
    BadFmuError, ScenarioError
        An FMU is not a usable .fmu file, or the wiring is wrong (before anything is written).
    """
    check_expressible(scenario, fmt)
    if system_outputs and fmt != "ssp":
        raise ExportError(f"system outputs are an SSP feature; {fmt.upper()} has none")
    system = load_system(scenario, fmu_dir, instantiate=False)
    instances = system.instances
    files = _fmu_names(instances)
    # issue #19: the same events for libcosim, beside the system (made first: an event it
    # cannot express is refused before anything is written)
    events = libcosim_scenario(scenario, instances) if scenario.events else None
    out = Path(out)
    if fmt == "ssp" and out.suffix != ".ssp":
        out = out / f"{scenario.name}.ssp"
    if (out.exists() or out.is_symlink()) and not force:
        raise ExportError(f"{out} exists; use --force to overwrite it")
    try:
        created = prepare_output_dir(out.parent)
    except OutputDirError as exc:
        raise ExportError(f"cannot export to {out}: {exc}") from None
    try:
        if fmt == "ssp":
            _write_ssp(scenario, instances, files, out, system_outputs)
        else:
            _write_osp(scenario, instances, files, out)
        if events is not None:
            write_json_atomic(scenario_path(out), events)
    except OSError as exc:
        remove_created(created)
        raise ExportError(f"{out}: cannot write the export: {exc.strerror or exc} (nothing "
                          "written; an existing target is unchanged)") from None
    return out


def _write_ssp(scenario: Scenario, instances: Dict[str, Instance], files: Dict[str, str],
               out: Path, system_outputs: bool = False) -> None:
    """Write the .ssp next to ``out``, then put it in place (replacing an old target)."""
    tmp = temporary(out, hidden=True)  # created new: never a planted file or a link
    try:
        with os.fdopen(create_new(tmp), "w+b") as fh, \
                zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("SystemStructure.ssd",
                        ssd_document(scenario, instances, files, system_outputs))
            for name, inst in instances.items():
                params = scenario.instances[name].parameters
                if params:
                    zf.writestr(f"resources/{name}.ssv", ssv_document(name, inst, params))
            for fname in sorted(set(files.values())):
                src = next(instances[n].fmu_path for n, f in files.items() if f == fname)
                zf.write(src, f"resources/{fname}")
        if out.is_dir() and not out.is_symlink():
            shutil.rmtree(out)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)


def _write_osp(scenario: Scenario, instances: Dict[str, Instance], files: Dict[str, str],
               out: Path) -> None:
    """Stage the OSP folder beside ``out``, then move it in place (replacing an old target)."""
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.") as tmpd:
        stage = Path(tmpd) / "stage"
        stage.mkdir()
        (stage / "OspSystemStructure.xml").write_bytes(osp_document(scenario, instances, files))
        for name, fname in files.items():
            if not (stage / fname).exists():
                shutil.copy2(instances[name].fmu_path, stage / fname)
        _remove(out)
        os.replace(stage, out)


def scenario_path(system: Path) -> Path:
    """Where the libcosim scenario of an exported ``system`` (.ssp or OSP folder) is."""
    system = Path(system)
    return (system.with_name(system.stem + "_scenario.json") if system.suffix == ".ssp"
            else system / "scenario.json")


def libcosim_scenario(scenario: Scenario, instances: Dict[str, Instance]) -> Dict[str, Any]:
    """The scenario's events as a libcosim scenario file (JSON), the same effect at each point.

    libcosim's actions are ours (``override``, ``bias``, ``reset``; ``hold`` is below) with one
    difference: a ``reset`` removes the modifier and libcosim then sets nothing, so a
    parameter would keep its modified value. A parameter's events are therefore written as
    overrides with the values our master sets (:meth:`EventSchedule.values`: a bias added to
    the unmodified value, a reset back to it); an input's as the modification in force after
    each (:meth:`EventSchedule.modification`: the end of a window inside another restores
    the other's override or bias; a bias of an input adds to the connection's value in both).
    libcosim has no ``hold``: a hold of a parameter or of an unconnected input is written as
    the override of the value in force before it (known from the events alone); a hold of a
    connected input keeps a value known only during the run and is refused. Times in
    seconds, ``end`` the stop.

    Raises
    ------
    ExportError
        A hold of a connected input (naming the event's file and line).
    """
    from orchestrator.core.events import EventSchedule
    from orchestrator.core.system import unmodified_value

    schedule = EventSchedule(scenario.events)
    connected = {(c.dst, c.dst_var) for c in scenario.connections}
    values: Dict[str, Dict[int, Any]] = {}
    events = []
    for i, ev in enumerate(scenario.events):
        v = instances[ev.instance].variables[ev.variable]
        item: Dict[str, Any] = {"time": ev.time, "model": ev.instance, "variable": ev.variable}
        held = ev.target in {e.target for e in scenario.events if e.action == "hold"}
        if ev.action == "hold" and (ev.instance, ev.variable) in connected:
            where = f"{scenario.path}:{ev.line}" if scenario.path and ev.line else \
                str(scenario.path or scenario.name)
            raise ExportError(
                f"{where}: event {ev.index + 1} ({ev.name}): libcosim's scenario files have "
                f"no hold, and the value a hold of the connected input {ev.target} keeps is "
                "known only during the run; export an override of the value instead (its "
                "value at the event's time is in results.csv of a run)")
        if v.causality == "parameter" or held:
            if ev.target not in values:
                values[ev.target] = dict(schedule.values(ev.target, unmodified_value(
                    scenario, instances[ev.instance], ev.variable)))
            item.update(action="override", value=values[ev.target][ev.k])
        else:  # the modification in force after it (stacked windows: an end may restore
            mod = schedule.modification(i)   # an earlier override, not the source's value)
            item["action"] = mod.kind or "reset"
            if mod.kind is not None:
                item["value"] = mod.value
        events.append(item)
    return {"description": f"scenario events of {scenario.name} (auv-cosim export)",
            "events": events, "end": scenario.stop}


def read_ssp_parameters(path: Path) -> Dict[str, Dict[str, str]]:
    """Parameter values of an exported ``.ssp`` as text, by instance (for round-trip checks)."""
    out: Dict[str, Dict[str, str]] = {}
    with zipfile.ZipFile(path) as zf:
        ssd = etree.fromstring(zf.read("SystemStructure.ssd"))
        for comp in ssd.iter(_q("ssd", "Component")):
            name = comp.get("name")
            out[name] = {}
            for binding in comp.iter(_q("ssd", "ParameterBinding")):
                ssv = etree.fromstring(zf.read(binding.get("source")))
                for p in ssv.iter(_q("ssv", "Parameter")):
                    val = p[0]
                    out[name][p.get("name")] = val.get("value")
    return out


def scenario_parameter_texts(scenario: Scenario, fmu_dir: Path) -> Dict[str, Dict[str, str]]:
    """The scenario's parameter values formatted as the export writes them."""
    system = load_system(scenario, fmu_dir, instantiate=False)
    out: Dict[str, Dict[str, str]] = {}
    for name, spec in scenario.instances.items():
        variables = system.instances[name].variables
        out[name] = {p: _value_text(variables[p].type, v) for p, v in spec.parameters.items()}
    return out


__all__ = ["ExportError", "FORMATS", "PARAMETER_SET", "check_expressible", "export", "osp_document",
           "read_ssp_parameters", "scenario_parameter_texts", "ssd_document", "ssv_document"]
