"""Run an exported SSP in fmpy's own SSP master, ``fmpy.ssp.simulation.simulate_ssp``.

What ``simulate_ssp(ssp, start_time, stop_time, step_size, parameter_set, input)`` does
(fmpy 0.3.32, read from ``fmpy/ssp/simulation.py`` and ``fmpy/ssp/ssd.py``):

Reading
    ``read_ssd`` validates ``SystemStructure.ssd`` against the SSP 1.0 schemas (annotations are
    accepted), reads the components (in document order), their connectors and the
    connections; each ``ssd:ParameterBinding`` with a ``source`` is read (and its ``.ssv``
    validated) into ``Component.parameterBindings``. ``ssd:DefaultExperiment`` and all
    annotations (so the OSP base step) are not read.
Parameter values
    Only the ``parameter_set`` argument is applied, never the SSD's ParameterBindings: every
    parameter whose name starts with ``<component>`` is set, under the name after
    ``<component>.``, between ``fmi2SetupExperiment(startTime)`` and
    ``fmi2EnterInitializationMode``. Values are the ``.ssv`` texts: Real and Integer are
    converted with ``float`` / ``int``; a Boolean is set to ``value != 0.0``, which is True for
    the text ``"false"``; String parameters raise.
Connections
    ``get_connections`` looks, for every input connector of a component, for the connection
    that ends there; when there is none, the start connector found for the previous input is
    used again (a loop variable left over), so **an unconnected input is wired to the source
    of the input declared before it** (and a component whose first input is unconnected
    raises ``UnboundLocalError``; FMPy issues #690 and #704). SSP 1.0 allows unconnected
    input connectors (the FMU's start value holds); the export declares every input, among
    them the plant's disturbance inputs ``tau_eu`` ... ``tau_er``, which fmpy would drive with
    ``controller.tau_r``.
Initialization
    Every connector value is set to 0.0, then each FMU is instantiated, set up (start time, no
    stop time), given its parameters, and taken through initialization mode without any
    input being set or any output being read: there is no initial propagation.
Stepping (the Jacobi scheme)
    ``while time < stop_time``: for each component in document order, set its inputs from its
    connector values, ``fmi2DoStep(time, step_size)``, read its outputs into its connectors;
    then copy every connection's start value to its end. Every input therefore holds the
    outputs of the previous communication point, as in libcosim and in this project's Jacobi
    master; the order of the set/step/get calls per component does not change any value,
    the FMUs sharing no state. The first step runs on inputs of 0.0 (not on the initial
    outputs), and ``time`` is accumulated (``time += step_size``), so the loop takes one step
    more than ``(stop - start) / step`` when the sum falls short of ``stop_time`` (501 steps
    for 5 s at 0.01 s) and the communication points drift from ``t0 + k h`` by ulps.
Result
    A structured array: ``time`` and one column per connector (``<component>.<connector>``,
    inputs and parameters included; a parameter connector stays 0.0). Row k is labelled with
    t_k but holds the values after the step, at t_k+1; t0 itself is not recorded.

:func:`run_fmpy_ssp` calls ``simulate_ssp`` and undoes what is not the system: it gives fmpy
a copy of the ``.ssp`` without the unconnected input connectors
(:func:`without_unconnected_inputs`, the same system by SSP's rules), passes the SSD's own
bindings as ``parameter_set`` (:func:`binding_parameter_set`), a ``stop_time`` half a step
short of the stop so that exactly ``(stop - start) / step`` steps are taken, labels the rows
with the times their values belong to, and (``propagate=True``, the default) resolves the
initial outputs before the first step as the SSP's connections say, which simulate_ssp cannot
be told to do (:func:`initial_propagation`; docs/controller-fmu.md, "Three masters").
"""

from __future__ import annotations

import tempfile
import time as _time
import zipfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Optional, Sequence, Set

from orchestrator.core.errors import AuvCosimError
from orchestrator.interop.sampled import REPORT_COLUMNS, SampledRun, report_line


class FmpySspError(AuvCosimError, RuntimeError):
    """fmpy's SSP master could not read or run the system (names the file and the reason)."""


def _typed(type_: Optional[str], text: str, where: str) -> Any:
    """An ``.ssv`` value text as the Python value fmpy's ``set_value`` handles correctly."""
    if type_ == "Real":
        return float(text)
    if type_ in ("Integer", "Enumeration"):
        return int(text)
    if type_ == "Boolean":
        if text not in ("true", "false", "1", "0"):
            raise FmpySspError(f"{where}: {text!r} is not an xs:boolean")
        return text in ("true", "1")  # fmpy sets `value != 0.0`: True for the text "false"
    raise FmpySspError(f"{where}: fmpy's simulate_ssp cannot set a {type_} parameter")


def binding_parameter_set(path: Path) -> Any:
    """The SSD's ParameterBindings of every component as one fmpy ``ParameterSet``.

    Names are ``<component>.<parameter>`` (what ``simulate_ssp``'s ``parameter_set`` expects)
    and values typed (Real, Integer, Boolean), since ``simulate_ssp`` itself ignores the
    bindings and would set a Boolean ``"false"`` to True.

    Parameters
    ----------
    path : Path
        An exported ``.ssp``.

    Returns
    -------
    fmpy.ssp.ssd.ParameterSet

    Raises
    ------
    FmpySspError
        A binding with a ``prefix`` or an inline ParameterMapping (not supported here), or a
        value fmpy cannot set.
    """
    from fmpy.ssp.ssd import Parameter, ParameterSet, find_components, read_ssd

    ssd = read_ssd(str(path))
    out = ParameterSet(name=f"{ssd.name} bindings")
    for comp in find_components(ssd.system):
        for binding in comp.parameterBindings:
            if binding.prefix or binding.parameterMapping:
                raise FmpySspError(f"{path}: component {comp.name!r}: a ParameterBinding with "
                                   "a prefix or a mapping is not supported")
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    where = f"{path}: {comp.name}.{p.name}"
                    out.parameters.append(Parameter(name=f"{comp.name}.{p.name}", type=p.type,
                                                    value=_typed(p.type, p.value, where),
                                                    unit=p.unit))
    return out


def without_unconnected_inputs(path: Path, out: Path) -> int:
    """Copy the ``.ssp`` at ``path`` to ``out`` without input connectors no connection ends at.

    By SSP's rules the copy is the same system (an unconnected input keeps its start value);
    fmpy's ``get_connections`` wires an unconnected input to another input's source (module
    notes). Every other entry of the archive is copied unchanged.

    Parameters
    ----------
    path, out : Path
        The exported ``.ssp`` and the copy to write.

    Returns
    -------
    int
        The number of connectors removed.

    Raises
    ------
    FmpySspError
        If the system has sub-systems (not supported here).
    """
    from lxml import etree

    from orchestrator.interop.export import NS

    removed = 0
    with zipfile.ZipFile(path) as src:
        ssd = etree.fromstring(src.read("SystemStructure.ssd"))
        system = ssd.find("ssd:System", NS)
        if system.find("ssd:Elements/ssd:System", NS) is not None:
            raise FmpySspError(f"{path}: sub-systems are not supported")
        ends = {(c.get("endElement"), c.get("endConnector"))
                for c in system.iterfind("ssd:Connections/ssd:Connection", NS)}
        for comp in system.iterfind("ssd:Elements/ssd:Component", NS):
            for con in comp.findall("ssd:Connectors/ssd:Connector", NS):
                if con.get("kind") == "input" and (comp.get("name"), con.get("name")) not in ends:
                    con.getparent().remove(con)
                    removed += 1
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                data = src.read(info.filename)
                if info.filename == "SystemStructure.ssd":
                    data = etree.tostring(ssd, xml_declaration=True, encoding="UTF-8")
                dst.writestr(info.filename, data)
    return removed


def _propagate(root: Any) -> None:
    """Set every input from its source's initial output, in document order, twice.

    The second pass carries the connections into earlier components (the loop-closing
    controller -> plant edge), as :meth:`orchestrator.core.master.Master.propagate` does.
    """
    from fmpy.ssp.simulation import get_value, set_value
    from fmpy.ssp.ssd import System, find_components, get_connections

    if any(isinstance(e, System) for e in root.elements):
        raise FmpySspError("the initial propagation supports flat systems only")
    components = find_components(root)
    connections = get_connections(root)
    for _ in range(2):
        for comp in components:
            for start, end in connections:
                if end.parent is comp:
                    end.value = start.value
            for c in comp.connectors:
                if c.kind == "input":
                    set_value(comp, c.name, c.value)
            for c in comp.connectors:
                if c.kind == "output":
                    c.value = get_value(comp, c.name)
    for start, end in connections:
        end.value = start.value


@contextmanager
def initial_propagation() -> Iterator[None]:
    """While active, ``simulate_ssp`` resolves the initial outputs before its first step.

    Wraps ``fmpy.ssp.simulation.do_step`` (the module global ``simulate_ssp`` calls): before
    the first step of a system, after every FMU has left initialization mode, each input is
    set from its source's output at t0 (:func:`_propagate`). Not thread-safe (it replaces a
    module attribute for the duration).
    """
    import fmpy.ssp.simulation as sim

    original: Callable[..., None] = sim.do_step
    done: Set[int] = set()

    def do_step(component: Any, time: float, step_size: float) -> None:
        root = component.parent
        while getattr(root, "parent", None) is not None:
            root = root.parent
        if id(root) not in done:
            done.add(id(root))
            _propagate(root)
        original(component, time, step_size)

    sim.do_step = do_step
    try:
        yield
    finally:
        sim.do_step = original


def run_fmpy_ssp(path: Path, stop: float, step: float, variables: Sequence[str] = (),
                 start: float = 0.0, bindings: bool = True, propagate: bool = True,
                 connected_only: bool = True) -> SampledRun:
    """Simulate an exported ``.ssp`` with ``fmpy.ssp.simulation.simulate_ssp``.

    Parameters
    ----------
    path : Path
        The ``.ssp`` file.
    stop, step, start : float
        Stop time, communication step and start time [s]; ``stop - start`` a whole number of
        steps.
    variables : sequence of str
        ``instance.variable`` columns to return (empty: every Real and Integer connector).
    bindings : bool
        Pass the SSD's ParameterBindings as ``parameter_set`` (False: fmpy's own behaviour,
        the FMUs' start values).
    propagate : bool
        Resolve the initial outputs before the first step (:func:`initial_propagation`;
        False: fmpy's own behaviour, every input 0.0 during the first step).
    connected_only : bool
        Run a copy without the unconnected input connectors
        (:func:`without_unconnected_inputs`; False: the file as it is).

    Returns
    -------
    SampledRun
        Values at t_1 ... t_n (t_k = start + k step).

    Raises
    ------
    FmpySspError
        If fmpy cannot read or run the system, takes another number of steps, or a variable
        is not a connector of the system.
    """
    from fmpy.ssp.simulation import simulate_ssp

    path = Path(path)
    n = int(round((stop - start) / step))
    if n < 1 or abs(start + n * step - stop) > 1e-9 * max(1.0, abs(stop)):
        raise FmpySspError(f"{path}: stop - start = {stop - start} s is not a whole number of "
                           f"{step} s steps")
    pset = binding_parameter_set(path) if bindings else None
    with tempfile.TemporaryDirectory(prefix="fmpy-ssp-") as tmp:
        system = path
        if connected_only:
            system = Path(tmp) / path.name
            without_unconnected_inputs(path, system)
        t0 = _time.perf_counter()
        try:
            if propagate:
                with initial_propagation():
                    rows = simulate_ssp(str(system), start_time=start,
                                        stop_time=stop - 0.5 * step, step_size=step,
                                        parameter_set=pset)
            else:
                rows = simulate_ssp(str(system), start_time=start, stop_time=stop - 0.5 * step,
                                    step_size=step, parameter_set=pset)
        except FmpySspError:
            raise
        except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exception (schema, FMI)
            raise FmpySspError(f"{path}: fmpy's simulate_ssp failed: {exc}") from None
        wall = _time.perf_counter() - t0
    if len(rows) != n:
        raise FmpySspError(f"{path}: fmpy took {len(rows)} steps, expected {n}")
    names = [c for c in rows.dtype.names if c != "time"]
    cols = list(variables) or [c for c in names if rows.dtype[c].kind in "fi"]
    missing = [c for c in cols if c not in names]
    if missing:
        raise FmpySspError(f"{path}: no connector {', '.join(missing)} in the system")
    times = [start + (k + 1) * step for k in range(n)]
    result = SampledRun(steps=n, wall_time=wall)
    for c in cols:
        result.columns[c] = rows[c].tolist()
        result.times[c] = times
    return result


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m orchestrator.interop.fmpy_ssp_run SYSTEM.ssp --stop T [--step H]``."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m orchestrator.interop.fmpy_ssp_run",
                                description="Run an exported .ssp in fmpy's simulate_ssp.")
    p.add_argument("system", help="the .ssp file")
    p.add_argument("--stop", type=float, required=True, help="stop time [s]")
    p.add_argument("--step", type=float, default=0.01, help="communication step [s] "
                   "(default 0.01; fmpy does not read the SSD's OSP base step)")
    p.add_argument("--as-is", action="store_true",
                   help="run the file as it is (fmpy wires unconnected inputs wrongly)")
    p.add_argument("--fmpy-start", action="store_true",
                   help="fmpy's own start: inputs 0.0 during the first step (no propagation)")
    args = p.parse_args(argv)
    try:
        res = run_fmpy_ssp(Path(args.system), args.stop, args.step, REPORT_COLUMNS,
                           propagate=not args.fmpy_start, connected_only=not args.as_is)
    except FmpySspError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(report_line("fmpy simulate_ssp", args.system, args.stop, res, "steps"))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
