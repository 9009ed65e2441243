"""The checks a serious master makes (issue #21 item 3), each failing without it.

* units of connected variables: the same, fine; convertible (the FMUs' UnitDefinitions give
  the same SI base): converted, a x + b, and reported; else one line naming both sides;
* an FMU's capabilities before they are used: ``--save-state`` / ``--from-state`` refused for
  an FMU that declares ``canGetAndSetFMUstate="false"``;
* the stand-off the run is judged against is the controller's own ``delta_0``.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import pytest
from helpers import fmu_dir

from orchestrator.auv.metrics import delta_0_of
from orchestrator.core.master import Master
from orchestrator.core.scenario import WiringError, load_scenario
from orchestrator.core.system import free_system, load_system

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "scenarios" / "paper.toml").read_text()
DEG = '<Unit name="deg"><BaseUnit rad="1" factor="0.017453292519943295"/></Unit>'


def _edited(src: Path, dst: Path, edit) -> Path:
    """A copy of the FMU ``src`` with its modelDescription.xml text changed by ``edit``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = edit(data.decode("utf-8")).encode("utf-8")
            zout.writestr(item, data)
    return dst


def _scenario(tmp_path: Path, fmu: Path, drop_delta_0: bool = False) -> Path:
    text = PAPER.replace('fmu = "AntsmcController"', f'fmu = "{fmu}"')
    if drop_delta_0:
        text = "\n".join(ln for ln in text.splitlines()
                         if not ln.strip().startswith("delta_0")) + "\n"
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


def _attribute(text: str, name: str, key: str, value: str) -> str:
    """``key="value"`` in the <Real> element of the ScalarVariable ``name``."""
    head = text.index(f'name="{name}"')
    real = text.index("<Real", head)
    at = text.index(f'{key}="', real)
    stop = text.index('"', at + len(key) + 2)
    return text[:at] + f'{key}="{value}' + text[stop:]


def _alpha_in(text: str, unit: str, definition: str = "") -> str:
    text = text.replace("<UnitDefinitions>", f"<UnitDefinitions>{definition}", 1)
    return _attribute(text, "alpha", "unit", unit)


def test_a_convertible_unit_is_converted(built_fmus, tmp_path, caplog):
    fmu = _edited(built_fmus["AntsmcController"], tmp_path / "C.fmu",
                  lambda t: _alpha_in(t, "deg", DEG))
    sc = load_scenario(_scenario(tmp_path, fmu), {"stop": 0.2})
    with caplog.at_level("WARNING"):
        system = load_system(sc, fmu_dir(built_fmus))
    try:
        assert any("target.alpha is in 'rad'" in r.getMessage()
                   and "in 'deg': converted" in r.getMessage() for r in caplog.records)
        master = Master(system)
        master.initialize()  # the inputs at t0 are set (no step: a controller reading degrees
        ctrl = system.instances["controller"]  # as radians would drive the plant wild)
        alpha_in = ctrl.slave.fmu.getReal([ctrl.variables["alpha"].valueReference])[0]
        alpha = master.value("target.alpha")
        assert abs(alpha) > 1e-3
        assert alpha_in == pytest.approx(math.degrees(alpha), rel=1e-12)  # one a x + b
    finally:
        free_system(system)


def test_units_that_do_not_convert_are_one_line_naming_both(built_fmus, tmp_path):
    fmu = _edited(built_fmus["AntsmcController"], tmp_path / "C.fmu",
                  lambda t: _alpha_in(t, "m"))
    sc = load_scenario(_scenario(tmp_path, fmu), {"stop": 0.2})
    with pytest.raises(WiringError, match=r"s.toml:\d+: connection target.alpha -> "
                       r"controller.alpha: units differ: target.alpha is in 'rad', "
                       r"controller.alpha in 'm', and their dimensions differ"):
        load_system(sc, fmu_dir(built_fmus), instantiate=False)


def test_state_files_are_refused_for_an_fmu_that_cannot_get_its_state(built_fmus, tmp_path,
                                                                        capsys):
    from orchestrator.cli import main

    fmu = _edited(built_fmus["AntsmcController"], tmp_path / "C.fmu",
                  lambda t: t.replace('canGetAndSetFMUstate="true"',
                                      'canGetAndSetFMUstate="false"'))
    rc = main(["run", str(_scenario(tmp_path, fmu)), "--stop", "2", "--fmu-dir",
               str(fmu_dir(built_fmus)), "--no-build", "-q", "--no-figures", "--out",
               str(tmp_path / "out"), "--save-state", "1", str(tmp_path / "state.json")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert ("--save-state: instance 'controller' (C.fmu) declares canGetAndSetFMUstate="
            '"false"') in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "state.json").exists()


def test_the_stand_off_is_the_controllers_own(built_fmus, tmp_path):
    six = _edited(built_fmus["AntsmcController"], tmp_path / "C6.fmu",
                  lambda t: _attribute(t, "delta_0", "start", "6.0"))
    sc = load_scenario(_scenario(tmp_path, six, drop_delta_0=True))
    assert all("delta_0" not in s.parameters for s in sc.instances.values())
    system = load_system(sc, fmu_dir(built_fmus), instantiate=False)
    assert delta_0_of(sc, system) == 6.0  # the controller's declaration, not the 4 m default
    assert delta_0_of(sc) == 4.0  # the scenario's tables alone (the old rule) say 4 m


def test_every_error_of_the_project_has_the_one_base():
    """``except AuvCosimError`` catches every error the project raises on purpose."""
    import importlib
    import inspect
    import pkgutil

    import orchestrator
    from orchestrator.core.errors import AuvCosimError

    names = ["fmus.build"] + [m.name for m in pkgutil.walk_packages(orchestrator.__path__,
                                                                      "orchestrator.")
                              if not m.name.endswith("__main__")]
    found = []
    for name in names:
        module = importlib.import_module(name)
        for _, cls in inspect.getmembers(module, inspect.isclass):
            if issubclass(cls, Exception) and cls.__module__ == name:
                found.append(cls)
    assert len(found) >= 15
    assert [c.__qualname__ for c in found if not issubclass(c, AuvCosimError)] == []
