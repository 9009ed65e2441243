"""Bringing a controller of one's own (issue #32 item 8, docs/byo-controller.md).

The example of ``examples/my_controller/`` (a pythonfmu controller, standard library only) is
built into a temporary folder with its own build script, run in its study against the ANTSMC
and tuned with its tune file, through the Python API; the master's info line names an FMU
whose connected variables declare no unit; the guide's contract table agrees with what the
bundled scenarios connect to the controller.
"""

from __future__ import annotations

import logging
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest
import tomllib
from helpers import fmu_dir

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "my_controller"
GUIDE = ROOT / "docs" / "byo-controller.md"


def _build(out: Path, *extra: str) -> Path:
    """The example's build script, in its own process (pythonfmu's builder imports it)."""
    proc = subprocess.run([sys.executable, str(EXAMPLE / "build.py"), "--out", str(out),
                           *extra], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return Path(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The example's study and tune files with its FMU built next to them (build/)."""
    folder = tmp_path_factory.mktemp("my_controller")
    for name in ("study.toml", "tune.toml"):
        shutil.copy(EXAMPLE / name, folder / name)
    fmu = _build(folder / "build")
    assert fmu == folder / "build" / "MyController.fmu"
    return folder


def _units(fmu: Path) -> dict:
    """Variable name -> its declared unit (Reals that declare one)."""
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    return {sv.get("name"): sv.find("Real").get("unit") for sv in root.iter("ScalarVariable")
            if sv.find("Real") is not None and sv.find("Real").get("unit")}


@pytest.mark.fmu
def test_the_example_declares_the_contract_units(example):
    units = _units(example / "build" / "MyController.fmu")
    assert units["delta"] == "m" and units["alpha"] == "rad" and units["u"] == "m/s"
    assert units["tau_u"] == "N" and units["tau_q"] == "N.m" and units["delta_0"] == "m"


@pytest.mark.fmu
def test_the_example_runs_in_its_study_and_is_tuned(example, built_fmus):
    from orchestrator.api import study, tune

    res = study(example / "study.toml", example / "study", workers=2,
                fmu_dir=fmu_dir(built_fmus), build=False)
    rows = {r["controller"]: r for r in res.rows}
    assert sorted(rows) == ["antsmc", "mine"]
    assert all(r["status"] == "completed" and r["verdict"] for r in rows.values()), res.rows
    assert rows["antsmc"]["verdict"] == "tracked"
    assert float(rows["mine"]["iae_delta"]) > 0.0
    assert (example / "study" / "report.md").is_file()

    result = tune(example / "tune.toml", example / "tune", trials=2, workers=2,
                  fmu_dir=fmu_dir(built_fmus), build=False)
    assert result.best is not None and "k_delta" in result.best["params"]
    assert 0.1 <= result.best["params"]["k_delta"] <= 2.0
    best = tomllib.loads((example / "tune" / "best.toml").read_text())
    table = best["controllers"]["mine-tuned"]
    assert table["fmu"].endswith("MyController.fmu") and table["carry"] == ["delta_0"]


def _case_of_mine(study_file: Path):
    from orchestrator.study.cases import expand
    from orchestrator.study.spec import load_study

    cases = expand(load_study(study_file))
    return next(c for c in cases if c.factors["controller"] == "mine")


@pytest.mark.fmu
def test_an_fmu_without_units_gets_one_info_line(example, built_fmus, tmp_path, caplog):
    from orchestrator.core.system import load_system

    bare = tmp_path / "bare"
    shutil.copy(example / "study.toml", bare.mkdir() or bare / "study.toml")
    _build(bare / "build", "--no-units")
    assert _units(bare / "build" / "MyController.fmu") == {}

    caplog.set_level(logging.INFO, logger="auv_cosim.system")
    load_system(_case_of_mine(bare / "study.toml").scenario, fmu_dir(built_fmus),
                instantiate=False)
    lines = [r.getMessage() for r in caplog.records if "declare no unit" in r.getMessage()]
    assert len(lines) == 1, lines
    assert "'controller' (MyController.fmu)" in lines[0]
    assert "delta, alpha, beta, chi1, chi2, chi3, u, v, w, q, r, theta, tau_u, tau_q, " \
           "tau_r;" in lines[0]
    assert "paper.toml:" in lines[0]  # where: the instance's line

    caplog.clear()  # the same with the units declared: no line
    load_system(_case_of_mine(example / "study.toml").scenario, fmu_dir(built_fmus),
                instantiate=False)
    assert not [r for r in caplog.records if "declare no unit" in r.getMessage()]


def _contract() -> dict:
    """The guide's contract table: name -> (causality, unit, required)."""
    text = GUIDE.read_text(encoding="utf-8")
    block = text.split("<!-- contract -->", 2)[1]
    out = {}
    for line in block.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 5 and cells[0].startswith("`"):
            for name in re.findall(r"`([^`]+)`", cells[0]):
                out[name] = (cells[1], cells[2].strip("`"), cells[4])
    return out


def test_the_guide_names_what_the_bundled_scenarios_connect():
    """Every variable of the controller a bundled scenario connects is in the contract."""
    from orchestrator.core.scenario import bundled, load_scenario

    contract = _contract()
    connected = {}
    for path in bundled("scenarios").values():
        sc = load_scenario(path)
        for c in sc.connections:
            if c.dst == "controller":
                connected[c.dst_var] = "input"
            if c.src == "controller":
                connected[c.src_var] = "output"
    assert connected, "no bundled scenario connects a controller"
    for name, causality in connected.items():
        assert name in contract, f"{name} ({causality}) is not in the contract"
        assert contract[name][0] == causality, name
    for name in ("delta_0", "tau_u_max", "tau_u_demand"):  # read by the metrics
        assert name in contract, name


@pytest.mark.fmu
def test_the_contract_units_are_this_projects_controllers(built_fmus):
    """The guide's units are the units the ANTSMC controller declares."""
    units = _units(fmu_dir(built_fmus) / "AntsmcController.fmu")
    for name, (_, unit, _) in _contract().items():
        if name in units:
            assert unit == units[name], name


@pytest.mark.fmu
def test_a_study_named_by_a_relative_path_finds_its_fmu(example, monkeypatch):
    """``auv-cosim study study.toml`` from the study's folder: the FMU path is the study's.

    It was left relative to ``.`` and then read from the base scenario's folder
    (``scenarios/suite/build/MyController.fmu ... does not exist``).
    """
    from orchestrator.study.spec import load_study

    monkeypatch.chdir(example)
    fmu = Path(load_study(Path("study.toml")).controllers["mine"].fmu)
    assert fmu.is_absolute() and fmu == example / "build" / "MyController.fmu"
    case = _case_of_mine(Path("study.toml"))
    assert Path(case.scenario.instances["controller"].fmu) == fmu
