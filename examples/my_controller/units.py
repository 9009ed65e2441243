"""Declare the units of a built FMU's Real variables (pythonfmu 0.7 has no unit argument).

    from units import declare_units
    declare_units("build/MyController.fmu", {"delta": "m", "tau_u": "N", "tau_q": "N.m"})

rewrites the FMU's ``modelDescription.xml`` in place: each named Real variable gets
``unit="..."`` and the file gets the FMI 2.0 ``UnitDefinitions`` with each unit's SI base
(``BaseUnit``), which is what the co-simulation master compares on every connection: equal
units pass, units of the same dimensions are converted (``cm`` into ``m``), other dimensions
are refused before the run (docs/byo-controller.md). Standard library only; copy this file
next to your own controller. Unit names follow this project's FMUs (``m``, ``m/s``, ``rad``,
``rad/s``, ``N``, ``N.m``, ...: :data:`SI`); give others with ``bases``.
"""

from __future__ import annotations

import os
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from typing import Dict, Mapping, Optional, Union

__all__ = ["SI", "UnitError", "declare_units"]

# unit -> its SI base exponents (FMI 2.0 BaseUnit attributes; "factor"/"offset" if not 1/0)
SI: Dict[str, Dict[str, float]] = {
    "1": {},
    "m": {"m": 1}, "cm": {"m": 1, "factor": 0.01}, "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2}, "s": {"s": 1}, "1/s": {"s": -1},
    "rad": {"rad": 1}, "deg": {"rad": 1, "factor": 0.017453292519943295},
    "rad/s": {"rad": 1, "s": -1}, "kg": {"kg": 1},
    "N": {"kg": 1, "m": 1, "s": -2}, "N.m": {"kg": 1, "m": 2, "s": -2},
}


class UnitError(ValueError):
    """A unit cannot be declared: an unknown unit, a variable the FMU lacks or not a Real."""


def declare_units(fmu: Union[str, Path], units: Mapping[str, str],
                  bases: Optional[Mapping[str, Mapping[str, float]]] = None) -> None:
    """Set the ``unit`` of Real variables of ``fmu`` and write its ``UnitDefinitions``.

    Parameters
    ----------
    fmu : str or Path
        A built ``.fmu`` file (rewritten in place, atomically).
    units : mapping
        Variable name -> unit name.
    bases : mapping, optional
        More units: name -> SI base exponents (``{"m": 1, "s": -1}``, optionally ``factor``
        and ``offset``), over :data:`SI`.

    Raises
    ------
    UnitError
        A unit with no SI base, a variable the FMU does not have, or one that is not a Real.
    """
    table = {**SI, **(bases or {})}
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as z:
        entries = [(info, z.read(info)) for info in z.infolist()]
    by_name = {info.filename: i for i, (info, _) in enumerate(entries)}
    if "modelDescription.xml" not in by_name:
        raise UnitError(f"{fmu}: no modelDescription.xml")
    root = ET.fromstring(entries[by_name["modelDescription.xml"]][1])
    variables = {sv.get("name"): sv for sv in root.iter("ScalarVariable")}
    used = set()
    for name, unit in units.items():
        if unit not in table:
            raise UnitError(f"{fmu}: {name}: unit {unit!r} has no SI base; give it in bases= "
                            f"(known: {', '.join(sorted(table))})")
        sv = variables.get(name)
        if sv is None:
            raise UnitError(f"{fmu}: no variable {name!r}")
        real = sv.find("Real")
        if real is None:
            raise UnitError(f"{fmu}: {name} is not a Real: only Reals carry units")
        real.set("unit", unit)
        used.add(unit)
    for unit_elem in root.iter("Unit"):  # units the file declared already stay declared
        used.add(unit_elem.get("name"))
    old = root.find("UnitDefinitions")
    if old is not None:
        root.remove(old)
    defs = ET.Element("UnitDefinitions")
    for unit in sorted(u for u in used if u in table):
        elem = ET.SubElement(defs, "Unit", name=unit)
        exps = {k: str(v) for k, v in table[unit].items()} or {"factor": "1"}
        ET.SubElement(elem, "BaseUnit", **exps)
    # schema order: UnitDefinitions right after ModelExchange/CoSimulation
    kids = list(root)
    last = max(i for i, k in enumerate(kids) if k.tag in ("ModelExchange", "CoSimulation"))
    root.insert(last + 1, defs)
    xml = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    info, _ = entries[by_name["modelDescription.xml"]]
    entries[by_name["modelDescription.xml"]] = (info, xml)
    fd, tmp = tempfile.mkstemp(dir=fmu.parent, suffix=".fmu.part")
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            for info, data in entries:
                z.writestr(info, data)
        os.replace(tmp, fmu)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
